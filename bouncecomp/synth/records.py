"""The records a procedural room is made of: materials, furniture footprints, lights, the room.

Frame: room metres, y up, floor at y = 0, the floor plan inside the rectangle
[0, width] x [0, depth] in (x, z). Every solid is a ``shapes.Part``; furniture
pieces are ``Item`` records (a footprint and a height range) used to keep them
apart and to keep cameras out of them.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .shapes import Part


@dataclass(frozen=True)
class Material:
    """How a surface looks, and what it is made of for the contact model."""

    name: str
    pattern: Optional[str]
    """Texture generator in ``textures.GENERATORS`` (or "sky"), None for a flat colour."""
    colour: tuple[float, float, float]
    """sRGB in [0, 1]: the texture's base colour, or the flat colour."""
    tile_m: tuple[float, float] = (1.0, 1.0)
    """Metres covered by one texture tile along u and v."""
    roughness: float = 0.7
    metallic: float = 0.0
    emissive: Optional[tuple[float, float, float]] = None
    """Linear RGB emission (light fittings, the sky behind a window)."""
    surface: str = "wood"
    """Surface preset (presets/surfaces) for a ball bouncing on it."""
    texture_seed: int = 0
    colour2: Optional[tuple[float, float, float]] = None
    """A second colour some patterns use (checkered tiles)."""
    stretch: bool = False
    """Map the texture once over every face (a rug, a picture, the sky) instead of tiling it in metres."""


@dataclass(frozen=True)
class Item:
    """One placed piece of furniture (or a reserved zone), seen from above."""

    name: str
    corners: np.ndarray = field(compare=False)
    """(4, 2) x, z footprint corners in metres."""
    y_range: tuple[float, float] = (0.0, 1.0)
    """Lowest and highest point in metres."""
    kind: str = "furniture"
    """furniture, rug, decor (on a wall), zone (kept free: door swing, window) or outside (not room)."""


@dataclass(frozen=True)
class Light:
    kind: str
    """spot or point."""
    position: tuple[float, float, float]
    direction: tuple[float, float, float] = (0.0, -1.0, 0.0)
    """Where a spot shines (unit, room frame)."""
    colour: tuple[float, float, float] = (1.0, 1.0, 1.0)
    intensity: float = 5.0
    inner: float = 0.4
    outer: float = 0.9
    """Spot cone half-angles in radians."""
    shadows: bool = True


@dataclass
class Room:
    seed: int
    scene_id: int
    kind: str
    """living, bedroom, dining, office, kitchen or playroom."""
    width: float
    """Extent along x, metres."""
    depth: float
    """Extent along z, metres."""
    height: float
    notch: Optional[tuple[float, float, float, float]]
    """(x0, z0, x1, z1) of the rectangle cut out of an L-shaped plan, else None."""
    lighting: str
    """day or night."""
    parts: list[Part] = field(default_factory=list)
    materials: list[Material] = field(default_factory=list)
    items: list[Item] = field(default_factory=list)
    lights: list[Light] = field(default_factory=list)
    ambient: tuple[float, float, float] = (0.15, 0.15, 0.15)
    floor_surface: str = "wood"
    slots: dict[str, int] = field(default_factory=dict)
    """Material slot name (wall, floor, wood1, ...) -> index into ``materials`` (two slots may share one)."""

    @property
    def shape(self) -> str:
        return "rect" if self.notch is None else "L"

    def contains(self, xz: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(n, 2) x, z points -> (n,) bool: inside the floor plan, at least ``margin`` from every wall."""
        p = np.asarray(xz, dtype=np.float64).reshape(-1, 2)
        ok = ((p[:, 0] >= margin) & (p[:, 0] <= self.width - margin)
              & (p[:, 1] >= margin) & (p[:, 1] <= self.depth - margin))
        if self.notch is not None:
            x0, z0, x1, z1 = self.notch
            ok &= ~((p[:, 0] > x0 - margin) & (p[:, 0] < x1 + margin)
                    & (p[:, 1] > z0 - margin) & (p[:, 1] < z1 + margin))
        return ok

    @property
    def floor_area(self) -> float:
        a = self.width * self.depth
        if self.notch is not None:
            x0, z0, x1, z1 = self.notch
            a -= (x1 - x0) * (z1 - z0)
        return a

    def furniture(self) -> list[Item]:
        return [it for it in self.items if it.kind == "furniture"]


def uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    """One draw in [lo, hi): every size, position and share of a room is drawn this way."""
    return float(rng.uniform(lo, hi))
