"""Procedural rooms: the training world that replaces SUNCG.

``generate_room(seed, scene_id)`` draws one room: a rectangular or L-shaped
floor plan (2.5-8 m sides, 2.4-3.2 m high), walls with windows (openings onto a
bright sky recess) and doors (inset leaves in a frame), skirting, a ceiling with
light fittings, and furniture from a vocabulary of real-sized pieces placed
against the walls and free-standing without overlapping. Every surface gets a
procedural material (``textures.py``) in realistic colours and a surface preset
for the contact model; the lighting is ceiling spots, a sun through a window by
day, a fill light and ambient.

Frame: room metres, y up, floor at y = 0, the floor plan inside the rectangle
[0, width] x [0, depth] in (x, z). Everything is a ``shapes.Part``; furniture
pieces are ``Item`` records (a footprint and a height range) used to keep them
apart and to keep cameras out of them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from . import textures as tx
from .shapes import Part, footprint, polygons_overlap

WALL_THICKNESS = 0.12
"""Metres; walls, floor and ceiling slabs are this thick."""
SKY_GAP = 0.45
"""Distance from a wall's outer face to the sky panel behind a window (room for the sun lamp)."""
ITEM_GAP = 0.05
"""Smallest gap kept between two furniture footprints (metres)."""
WALL_GAP = 0.03
"""Gap between a piece pushed against a wall and the wall (clears the skirting)."""
MAX_FLOOR_COVER = 0.42
"""Stop furnishing once this share of the floor is covered: cameras and balls need room."""


# ---------------------------------------------------------------------------
# Records
# ---------------------------------------------------------------------------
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


# ---------------------------------------------------------------------------
# Building helpers
# ---------------------------------------------------------------------------
class _Builder:
    """Collects parts in an item's own frame (x right, y up, front +z, centred, floor y = 0)."""

    def __init__(self):
        self.parts: list[tuple[str, tuple, tuple, float, str]] = []

    def add(self, size, center, mat: str, shape: str = "box", yaw: float = 0.0):
        size = tuple(float(max(s, 1e-3)) for s in size)
        self.parts.append((shape, size, tuple(float(c) for c in center), float(yaw), mat))

    def box_on(self, size, x, y0, z, mat, shape="box", yaw=0.0):
        """A part whose bottom is at height y0."""
        self.add(size, (x, y0 + size[1] / 2, z), mat, shape, yaw)


@dataclass(frozen=True)
class Piece:
    """A built piece of furniture in its own frame, before placement."""

    name: str
    parts: list
    width: float
    """Footprint along local x (metres)."""
    depth: float
    """Footprint along local z (metres)."""
    height: float
    placement: str
    """wall (back against a wall), free (anywhere), or both."""
    kind: str = "furniture"
    y0: float = 0.0


def _u(rng, lo, hi):
    return float(rng.uniform(lo, hi))


def _finish(name: str, b: _Builder, placement: str, kind: str = "furniture") -> Piece:
    """Centre the parts over the origin in x, z and measure the footprint and height range they span."""
    xs, zs, ys = [], [], []
    for _, size, cen, yaw, _ in b.parts:
        c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
        ex = 0.5 * (c * size[0] + s * size[2])
        ez = 0.5 * (s * size[0] + c * size[2])
        xs += [cen[0] - ex, cen[0] + ex]
        zs += [cen[2] - ez, cen[2] + ez]
        ys += [cen[1] - size[1] / 2, cen[1] + size[1] / 2]
    mx, mz = 0.5 * (min(xs) + max(xs)), 0.5 * (min(zs) + max(zs))
    parts = [(sh, size, (cen[0] - mx, cen[1], cen[2] - mz), yaw, m) for sh, size, cen, yaw, m in b.parts]
    return Piece(name, parts, max(xs) - min(xs) + 0.01, max(zs) - min(zs) + 0.01, max(ys), placement, kind,
                 y0=max(0.0, min(ys)))


# -- the vocabulary: each builder (rng) -> Piece; material names are the room's slots ---------------
def _legs(b: _Builder, w, d, h, t, inset, mat):
    for sx in (-1, 1):
        for sz in (-1, 1):
            b.box_on((t, h, t), sx * (w / 2 - inset - t / 2), 0.0, sz * (d / 2 - inset - t / 2), mat)


def chair(rng, mat="wood2", seat_mat=None) -> Piece:
    b = _Builder()
    w, d = _u(rng, 0.42, 0.5), _u(rng, 0.42, 0.5)
    sh, st = _u(rng, 0.43, 0.48), 0.04
    total = _u(rng, 0.82, 1.0)
    leg = _u(rng, 0.03, 0.045)
    _legs(b, w, d, sh - st, leg, 0.0, mat)
    b.box_on((w, st, d), 0, sh - st, 0, seat_mat or mat)
    b.box_on((w, total - sh, 0.03), 0, sh, -d / 2 + 0.015, mat)
    return _finish("chair", b, "free")


def dining_table(rng) -> Piece:
    b = _Builder()
    length, width, h = _u(rng, 1.2, 2.0), _u(rng, 0.75, 1.0), _u(rng, 0.72, 0.77)
    top = _u(rng, 0.03, 0.05)
    _legs(b, length, width, h - top, _u(rng, 0.05, 0.08), 0.05, "wood1")
    b.box_on((length, top, width), 0, h - top, 0, "wood1")
    if rng.random() < 0.8:  # chairs along both long sides, pushed in a little
        seat = "fabric2" if rng.random() < 0.4 else None
        n = max(1, int(length // 0.62))
        xs = (np.arange(n) - (n - 1) / 2) * (length / n)
        for side in (-1, 1):
            for x in xs:
                c = chair(rng, "wood2", seat)
                off = side * (width / 2 + c.depth / 2 - 0.08)
                for shape, size, cen, yaw, m in c.parts:
                    # turn the chair to face the table: its front (+z) points at the table
                    turn = math.pi if side > 0 else 0.0
                    cx, cz = (cen[0], cen[2]) if turn == 0 else (-cen[0], -cen[2])
                    b.add(size, (x + cx, cen[1], off + cz), m, shape, yaw + turn)
    if rng.random() < 0.5:  # a bowl or vase on it
        r = _u(rng, 0.08, 0.15)
        b.box_on((2 * r, _u(rng, 0.08, 0.3), 2 * r), _u(rng, -0.3, 0.3), h, 0, "accent", "cylinder")
    return _finish("dining-table", b, "free")


def coffee_table(rng) -> Piece:
    b = _Builder()
    w, d, h = _u(rng, 0.8, 1.3), _u(rng, 0.45, 0.7), _u(rng, 0.35, 0.48)
    top = _u(rng, 0.03, 0.06)
    if rng.random() < 0.5:
        _legs(b, w, d, h - top, _u(rng, 0.04, 0.07), 0.03, "wood1")
        b.box_on((w - 0.1, 0.02, d - 0.1), 0, 0.12, 0, "wood1")  # lower shelf
    else:
        b.box_on((w - 0.12, h - top, d - 0.12), 0, 0, 0, "wood1")  # solid base
    b.box_on((w, top, d), 0, h - top, 0, "wood1")
    if rng.random() < 0.6:  # books
        b.box_on((0.3, 0.04, 0.22), _u(rng, -0.2, 0.2), h, _u(rng, -0.05, 0.05), "books", yaw=_u(rng, -0.4, 0.4))
    return _finish("coffee-table", b, "free")


def desk(rng) -> Piece:
    b = _Builder()
    w, d, h = _u(rng, 1.0, 1.6), _u(rng, 0.55, 0.8), _u(rng, 0.72, 0.76)
    top = 0.03
    _legs(b, w, d, h - top, 0.05, 0.02, "metal" if rng.random() < 0.5 else "wood1")
    b.box_on((w, top, d), 0, h - top, 0, "wood1")
    if rng.random() < 0.6:  # a drawer unit
        b.box_on((0.4, h - top - 0.02, d - 0.06), w / 2 - 0.25, 0, 0, "wood2")
    if rng.random() < 0.6:  # a monitor
        b.box_on((0.2, 0.02, 0.15), 0, h, -d / 4, "dark")
        b.box_on((0.04, 0.25, 0.04), 0, h + 0.02, -d / 4, "dark")
        b.box_on((_u(rng, 0.5, 0.65), 0.33, 0.03), 0, h + 0.2, -d / 4 + 0.02, "dark")
    if rng.random() < 0.7:  # its chair, pulled out a little, facing the desk
        c = chair(rng, "dark" if rng.random() < 0.5 else "wood2")
        for shape, size, cen, yaw, m in c.parts:
            b.add(size, (-cen[0], cen[1], d / 2 + c.depth / 2 - 0.1 - cen[2]), m, shape, yaw + math.pi)
    return _finish("desk", b, "wall")


def bed(rng) -> Piece:
    b = _Builder()
    w = _u(rng, 0.9, 1.0) if rng.random() < 0.35 else _u(rng, 1.4, 1.8)
    length = _u(rng, 1.95, 2.15)
    frame, mattress = _u(rng, 0.2, 0.35), _u(rng, 0.18, 0.26)
    head = _u(rng, 0.85, 1.2)
    b.box_on((w, frame, length), 0, 0, 0.04, "wood1")
    b.box_on((w - 0.04, mattress, length - 0.08), 0, frame, 0.06, "linen")
    b.box_on((w + 0.04, 0.06, 0.62 * length), 0, frame + mattress - 0.02, length * 0.19 + 0.04, "fabric1")
    b.box_on((w + 0.04, head, 0.06), 0, 0, -length / 2 + 0.0, "wood1")
    n_pillows = 1 if w < 1.2 else 2
    for k in range(n_pillows):
        x = 0 if n_pillows == 1 else (k - 0.5) * w / 2
        b.box_on((min(0.65, w / n_pillows - 0.1), 0.12, 0.4), x, frame + mattress, -length / 2 + 0.3, "linen")
    return _finish("bed", b, "wall")


def sofa(rng, armchair: bool = False) -> Piece:
    b = _Builder()
    w = _u(rng, 0.75, 0.95) if armchair else _u(rng, 1.6, 2.4)
    d = _u(rng, 0.82, 1.0)
    seat_h, back_h = _u(rng, 0.40, 0.47), _u(rng, 0.78, 0.95)
    arm_w, arm_h = _u(rng, 0.12, 0.24), _u(rng, 0.55, 0.68)
    base = seat_h - 0.14
    legs = _u(rng, 0.0, 0.12)
    if legs > 0.03:
        _legs(b, w, d, legs, 0.04, 0.05, "dark")
    b.box_on((w, base - legs, d), 0, legs, 0, "fabric1")
    inner = w - 2 * arm_w
    n = 1 if armchair else max(2, int(round(inner / 0.7)))
    cw = inner / n
    for k in range(n):
        x = -inner / 2 + (k + 0.5) * cw
        b.box_on((cw - 0.01, 0.14, d - 0.22), x, base, 0.1, "fabric1")
        b.box_on((cw - 0.01, back_h - seat_h - 0.02, 0.2), x, seat_h, -d / 2 + 0.14 + 0.1, "fabric1")
    b.box_on((w, back_h - legs, 0.14), 0, legs, -d / 2 + 0.07, "fabric1")
    for s in (-1, 1):
        b.box_on((arm_w, arm_h - legs, d), s * (w / 2 - arm_w / 2), legs, 0, "fabric1")
    if not armchair and rng.random() < 0.6:  # throw cushions
        for s in (-1, 1):
            b.box_on((0.4, 0.38, 0.12), s * (inner / 2 - 0.25), seat_h, -d / 2 + 0.3, "fabric2",
                     yaw=_u(rng, -0.3, 0.3))
    return _finish("armchair" if armchair else "sofa", b, "both")


def bookshelf(rng) -> Piece:
    b = _Builder()
    w, d, h = _u(rng, 0.6, 1.2), _u(rng, 0.28, 0.4), _u(rng, 1.0, 2.2)
    t = 0.025
    mat = "wood2" if rng.random() < 0.6 else "paint_trim"
    for s in (-1, 1):
        b.box_on((t, h, d), s * (w / 2 - t / 2), 0, 0, mat)
    b.box_on((w, t, d), 0, h - t, 0, mat)
    b.box_on((w - 2 * t, 0.08, d), 0, 0, 0, mat)
    b.box_on((w - 2 * t, h - 0.08 - t, 0.01), 0, 0.08, -d / 2 + 0.005, mat)
    shelves = max(1, int((h - 0.1) / 0.35))
    gap = (h - 0.08 - t) / (shelves + 1)
    for k in range(shelves + 1):
        y = 0.08 + k * gap
        if k > 0:
            b.box_on((w - 2 * t, t, d - 0.01), 0, y, 0.005, mat)
        x = -w / 2 + t + 0.01
        while x < w / 2 - t - 0.06 and rng.random() < 0.93:  # a row of books, some gaps
            bw = _u(rng, 0.02, 0.05)
            bh = min(gap - t - 0.02, _u(rng, 0.17, 0.3))
            if bh > 0.1:
                b.box_on((bw, bh, _u(rng, 0.14, d - 0.04)), x + bw / 2, y + t, 0.0, "books")
            x += bw + (0.0 if rng.random() < 0.85 else _u(rng, 0.05, 0.2))
    return _finish("bookshelf", b, "wall")


def cabinet(rng, name="cabinet") -> Piece:
    b = _Builder()
    if name == "wardrobe":
        w, d, h = _u(rng, 1.0, 2.0), _u(rng, 0.55, 0.65), _u(rng, 1.9, 2.2)
    elif name == "nightstand":
        w, d, h = _u(rng, 0.4, 0.55), _u(rng, 0.35, 0.45), _u(rng, 0.45, 0.6)
    else:
        w, d, h = _u(rng, 0.8, 1.8), _u(rng, 0.4, 0.55), _u(rng, 0.7, 1.0)
    mat = "wood2" if rng.random() < 0.6 else "paint_trim"
    plinth = _u(rng, 0.0, 0.1)
    if plinth > 0.03:
        _legs(b, w, d, plinth, 0.04, 0.03, "dark")
    b.box_on((w, h - plinth, d - 0.02), 0, plinth, -0.01, mat)
    # fronts: drawers or doors, slightly proud, with handles
    cols = 1 if w < 0.7 else int(rng.integers(2, 4))
    rows = int(rng.integers(1, 4)) if name != "wardrobe" else 1
    fw, fh = (w - 0.02) / cols, (h - plinth - 0.02) / rows
    handle_mat = "metal"
    for i in range(cols):
        for j in range(rows):
            x = -w / 2 + 0.01 + (i + 0.5) * fw
            y = plinth + 0.01 + j * fh
            b.box_on((fw - 0.01, fh - 0.01, 0.015), x, y, d / 2 - 0.01, mat)
            hy = y + fh * (0.5 if rows > 1 else 0.55)
            b.add((0.12 if rows > 1 else 0.02, 0.02 if rows > 1 else 0.14, 0.025), (x, hy, d / 2 + 0.01), handle_mat)
    if name == "cabinet" and rng.random() < 0.6:  # something on top: a TV, a lamp, a vase
        choice = rng.random()
        if choice < 0.45 and w > 1.0:
            tw = min(w - 0.1, _u(rng, 0.8, 1.3))
            b.box_on((0.3, 0.03, 0.2), 0, h, 0, "dark")
            b.box_on((tw, tw * 0.58, 0.05), 0, h + 0.06, 0, "screen")
        elif choice < 0.75:
            b.box_on((0.14, 0.3, 0.14), w / 2 - 0.2, h, 0, "accent", "cylinder")
            b.box_on((0.3, 0.22, 0.3), w / 2 - 0.2, h + 0.3, 0, "linen", "cylinder")
        else:
            b.box_on((0.16, _u(rng, 0.2, 0.4), 0.16), -w / 4, h, 0, "accent", "cylinder")
    return _finish(name, b, "wall")


def boxes(rng) -> Piece:
    b = _Builder()
    w, d = _u(rng, 0.3, 0.6), _u(rng, 0.3, 0.6)
    y, top_w, top_d = 0.0, w, d
    n = int(rng.integers(1, 4))
    for k in range(n):
        bw, bd, bh = top_w * _u(rng, 0.75, 1.0), top_d * _u(rng, 0.75, 1.0), _u(rng, 0.2, 0.45)
        b.box_on((bw, bh, bd), _u(rng, -0.03, 0.03), y, _u(rng, -0.03, 0.03), "cardboard" if k % 2 == 0 else "accent2",
                 yaw=_u(rng, -0.15, 0.15))
        y += bh
        top_w, top_d = bw, bd
    return _finish("boxes", b, "both")


def steps(rng) -> Piece:
    """Solid block steps up to a landing (a split-level, a stage, a loft stair start)."""
    b = _Builder()
    n = int(rng.integers(2, 6))
    rise, tread, w = _u(rng, 0.15, 0.19), _u(rng, 0.26, 0.32), _u(rng, 0.8, 1.3)
    landing = _u(rng, 0.3, 0.9)
    depth = n * tread + landing
    mat = "stair"
    for k in range(n):
        hk = rise * (k + 1)
        zk = depth / 2 - (k + 0.5) * tread
        b.box_on((w, hk, tread), 0, 0, zk, mat)
    b.box_on((w, rise * n, landing), 0, 0, -depth / 2 + landing / 2, mat)
    return _finish("steps", b, "wall")


def ramp(rng) -> Piece:
    b = _Builder()
    length, w, h = _u(rng, 0.8, 1.8), _u(rng, 0.6, 1.2), _u(rng, 0.12, 0.4)
    b.add((w, h, length), (0, h / 2, 0), "stair", shape="wedge")
    return _finish("ramp", b, "both")


def rug(rng) -> Piece:
    b = _Builder()
    w, d, t = _u(rng, 1.2, 3.0), _u(rng, 0.8, 2.4), _u(rng, 0.008, 0.02)
    b.box_on((w, t, d), 0, 0, 0, "rug")
    return _finish("rug", b, "free", kind="rug")


def counter(rng, island: bool = False) -> Piece:
    b = _Builder()
    length = _u(rng, 1.2, 2.4) if island else _u(rng, 1.4, 3.0)
    d, h = (_u(rng, 0.8, 1.0) if island else 0.6), _u(rng, 0.88, 0.93)
    top = 0.04
    b.box_on((length - 0.04, 0.1, d - 0.08), 0, 0, -0.02, "dark")  # toe kick
    b.box_on((length, h - top - 0.1, d - 0.04), 0, 0.1, -0.02, "cabinet")
    n = max(1, int(length / 0.6))
    fw = length / n
    for k in range(n):
        x = -length / 2 + (k + 0.5) * fw
        b.box_on((fw - 0.01, h - top - 0.12, 0.018), x, 0.11, d / 2 - 0.03, "cabinet")
        b.add((0.12, 0.02, 0.025), (x, h - top - 0.08, d / 2 - 0.01), "metal")
    b.box_on((length + 0.02, top, d + 0.02), 0, h - top, 0, "worktop")
    if not island and rng.random() < 0.6:  # wall cabinets above
        y0 = h + _u(rng, 0.5, 0.6)
        b.box_on((length, _u(rng, 0.6, 0.8), 0.34), 0, y0, -d / 2 + 0.17, "cabinet")
    if rng.random() < 0.5:
        b.box_on((0.3, 0.25, 0.25), length / 2 - 0.3, h, 0, "metal" if rng.random() < 0.5 else "accent")
    return _finish("island" if island else "counter", b, "free" if island else "wall")


def low_wall(rng) -> Piece:
    b = _Builder()
    length, t, h = _u(rng, 1.0, 2.5), _u(rng, 0.1, 0.16), _u(rng, 0.9, 1.2)
    b.box_on((length, h, t), 0, 0, 0, "wall")
    b.box_on((length + 0.04, 0.03, t + 0.04), 0, h, 0, "paint_trim")
    return _finish("low-wall", b, "free")


def plant(rng) -> Piece:
    b = _Builder()
    r, ph = _u(rng, 0.12, 0.22), _u(rng, 0.25, 0.45)
    b.box_on((2 * r, ph, 2 * r), 0, 0, 0, "pot", "cylinder")
    fr = _u(rng, 0.22, 0.4)
    n = int(rng.integers(2, 5))
    for k in range(n):
        s = fr * _u(rng, 0.6, 1.0)
        y = ph + _u(rng, 0.0, 0.5) + s * 0.3
        b.add((1.6 * s, 2.0 * s, 1.6 * s), (_u(rng, -0.08, 0.08), y, _u(rng, -0.08, 0.08)), "leaf", "sphere")
    return _finish("plant", b, "both")


def floor_lamp(rng) -> Piece:
    b = _Builder()
    h = _u(rng, 1.4, 1.75)
    b.box_on((0.3, 0.03, 0.3), 0, 0, 0, "dark", "cylinder")
    b.box_on((0.03, h - 0.3, 0.03), 0, 0.03, 0, "metal", "cylinder")
    b.box_on((0.4, 0.3, 0.4), 0, h - 0.3, 0, "shade", "cylinder")
    return _finish("floor-lamp", b, "both")


def picture(rng) -> Piece:
    """A framed picture or mirror hung on a wall (a decor item: it sits on the wall, not the floor)."""
    b = _Builder()
    w, h = _u(rng, 0.35, 1.2), _u(rng, 0.3, 0.9)
    y0 = _u(rng, 1.1, 1.6)
    b.box_on((w, h, 0.025), 0, y0, 0, "frame")
    b.box_on((w - 0.08, h - 0.08, 0.01), 0, y0 + 0.04, 0.015, "art")
    return _finish("picture", b, "wall", kind="decor")


VOCABULARY: dict[str, Callable] = {
    "sofa": sofa, "armchair": lambda rng: sofa(rng, armchair=True), "coffee-table": coffee_table,
    "dining-table": dining_table, "chair": chair, "desk": desk, "bed": bed, "bookshelf": bookshelf,
    "cabinet": cabinet, "wardrobe": lambda rng: cabinet(rng, "wardrobe"),
    "nightstand": lambda rng: cabinet(rng, "nightstand"), "boxes": boxes, "steps": steps, "ramp": ramp,
    "rug": rug, "counter": counter, "island": lambda rng: counter(rng, island=True), "low-wall": low_wall,
    "plant": plant, "floor-lamp": floor_lamp, "picture": picture,
}
"""Every piece the rooms are furnished from, by name."""

# Room kinds: (pieces always tried first, {piece: chance of each extra draw})
ROOM_KINDS = {
    "living": (["sofa", "rug", "coffee-table"], {"armchair": 0.5, "cabinet": 0.6, "bookshelf": 0.5, "plant": 0.6,
                                                 "floor-lamp": 0.4, "boxes": 0.15, "steps": 0.15, "ramp": 0.08,
                                                 "low-wall": 0.15, "picture": 0.8}),
    "bedroom": (["bed"], {"nightstand": 0.8, "wardrobe": 0.6, "cabinet": 0.4, "rug": 0.5, "chair": 0.3,
                          "desk": 0.3, "plant": 0.3, "boxes": 0.3, "picture": 0.6}),
    "dining": (["dining-table"], {"cabinet": 0.6, "rug": 0.3, "plant": 0.5, "bookshelf": 0.3, "chair": 0.3,
                                  "picture": 0.7, "steps": 0.1}),
    "office": (["desk"], {"bookshelf": 0.8, "cabinet": 0.5, "boxes": 0.5, "plant": 0.4, "armchair": 0.3,
                          "chair": 0.3, "rug": 0.3, "picture": 0.5, "ramp": 0.05}),
    "kitchen": (["counter"], {"counter": 0.4, "island": 0.4, "dining-table": 0.4, "boxes": 0.2, "plant": 0.3,
                              "steps": 0.1, "picture": 0.3}),
    "playroom": (["boxes"], {"boxes": 0.8, "steps": 0.5, "ramp": 0.5, "bookshelf": 0.5, "rug": 0.5,
                             "low-wall": 0.4, "chair": 0.4, "coffee-table": 0.3, "plant": 0.3, "picture": 0.4}),
}


# ---------------------------------------------------------------------------
# Materials
# ---------------------------------------------------------------------------
def _materials(rng, kind: str) -> tuple[dict[str, Material], str]:
    """The room's palette: a Material per slot name, and the floor's surface preset."""
    seeds = iter(rng.integers(0, 2 ** 31, size=64))
    m: dict[str, Material] = {}

    def mat(slot, pattern, colour, tile=1.0, rough=0.7, metal=0.0, emissive=None, surface="wood",
            colour2=None, stretch=False):
        tile = (tile, tile) if np.isscalar(tile) else tuple(tile)
        m[slot] = Material(slot, pattern, tuple(float(c) for c in colour), tile, rough, metal,
                           emissive, surface, int(next(seeds)),
                           None if colour2 is None else tuple(float(c) for c in colour2), stretch)

    # Floor: wood boards, tiles, carpet or concrete, with kitchen / bedroom leanings.
    weights = {"wood": 0.45, "tile": 0.2, "carpet": 0.2, "concrete": 0.15}
    if kind == "kitchen":
        weights = {"wood": 0.25, "tile": 0.6, "carpet": 0.0, "concrete": 0.15}
    elif kind == "bedroom":
        weights = {"wood": 0.45, "tile": 0.05, "carpet": 0.45, "concrete": 0.05}
    names = list(weights)
    floor = names[int(rng.choice(len(names), p=np.array(list(weights.values())) / sum(weights.values())))]
    if floor == "wood":
        mat("floor", "wood_planks", tx.pick(rng, tx.WOODS), tile=_u(rng, 0.9, 1.6), rough=_u(rng, 0.35, 0.7))
    elif floor == "tile":
        checker = tx.pick(rng, tx.TILES) if rng.random() < 0.2 else None
        mat("floor", "tiles", tx.pick(rng, tx.TILES), tile=_u(rng, 0.8, 2.4), rough=_u(rng, 0.2, 0.5), surface="tile",
            colour2=checker)
    elif floor == "carpet":
        mat("floor", "carpet", tx.pick(rng, tx.CARPETS), tile=_u(rng, 0.6, 1.2), rough=0.95, surface="carpet")
    else:
        mat("floor", "concrete", tx.jitter_colour(rng, (0.6, 0.6, 0.58), 0.03, 0.05, 0.15), tile=_u(rng, 1.5, 3.0),
            rough=_u(rng, 0.4, 0.8), surface="concrete")
    wall_colour = tx.pick(rng, tx.PAINTS)
    wall_pattern = "paint" if rng.random() < 0.7 else "wallpaper"
    mat("wall", wall_pattern, wall_colour, tile=_u(rng, 0.6, 1.2) if wall_pattern == "wallpaper" else 2.0,
        rough=0.9, surface="concrete")
    accent_style = rng.random()
    if accent_style < 0.15:
        mat("wall_accent", "brick", tx.jitter_colour(rng, (0.62, 0.33, 0.25), 0.03, 0.1, 0.15), tile=0.6, rough=0.9,
            surface="concrete")
    elif accent_style < 0.45:
        mat("wall_accent", "paint", tx.pick(rng, tx.PAINTS), tile=2.0, rough=0.9, surface="concrete")
    else:
        m["wall_accent"] = m["wall"]
    mat("ceiling", "paint", tx.jitter_colour(rng, (0.95, 0.95, 0.93), 0.02, 0.03, 0.03), tile=2.0, rough=0.95,
        surface="concrete")
    trim = (0.93, 0.92, 0.89) if rng.random() < 0.7 else tx.pick(rng, tx.WOODS)
    mat("paint_trim", None, tx.jitter_colour(rng, trim, 0.01, 0.03, 0.03), rough=0.5)
    mat("wood1", "wood_grain", tx.pick(rng, tx.WOODS), tile=_u(rng, 0.6, 1.2), rough=_u(rng, 0.35, 0.7))
    mat("wood2", "wood_grain", tx.pick(rng, tx.WOODS), tile=_u(rng, 0.6, 1.2), rough=_u(rng, 0.4, 0.7))
    mat("fabric1", "fabric", tx.pick(rng, tx.FABRICS), tile=_u(rng, 0.3, 0.6), rough=0.95, surface="carpet")
    mat("fabric2", "fabric", tx.pick(rng, tx.FABRICS), tile=_u(rng, 0.3, 0.6), rough=0.95, surface="carpet")
    mat("linen", None, tx.jitter_colour(rng, (0.9, 0.89, 0.86), 0.05, 0.1, 0.06), rough=0.95, surface="carpet")
    mat("rug", "rug", tx.pick(rng, tx.FABRICS), rough=0.95, surface="carpet", stretch=True)
    mat("metal", None, tx.jitter_colour(rng, (0.7, 0.7, 0.72), 0.02, 0.05, 0.2), rough=0.35, metal=0.8,
        surface="concrete")
    mat("dark", None, tx.jitter_colour(rng, (0.12, 0.12, 0.13), 0.02, 0.05, 0.05), rough=0.5, surface="concrete")
    mat("screen", None, (0.03, 0.03, 0.035), rough=0.15, surface="concrete")
    mat("books", None, tx.pick(rng, tx.FABRICS), rough=0.7)
    mat("accent", None, tx.pick(rng, tx.FABRICS + tx.PAINTS), rough=0.4, surface="concrete")
    mat("accent2", None, tx.pick(rng, tx.FABRICS), rough=0.7)
    mat("cardboard", None, tx.jitter_colour(rng, (0.66, 0.5, 0.33), 0.02, 0.1, 0.1), rough=0.9)
    mat("pot", None, tx.pick(rng, [(0.72, 0.42, 0.28), (0.9, 0.9, 0.88), (0.2, 0.2, 0.22), (0.5, 0.55, 0.5)]),
        rough=0.6, surface="concrete")
    mat("leaf", None, tx.jitter_colour(rng, (0.22, 0.42, 0.18), 0.04, 0.15, 0.1), rough=0.7, surface="carpet")
    mat("shade", None, tx.jitter_colour(rng, (0.95, 0.9, 0.8), 0.03, 0.1, 0.05), rough=0.9,
        emissive=(0.25, 0.2, 0.12))
    mat("frame", None, tx.pick(rng, [(0.15, 0.13, 0.12), (0.85, 0.8, 0.7), (0.6, 0.45, 0.3), (0.9, 0.9, 0.9)]),
        rough=0.5)
    mat("art", "art", tx.pick(rng, tx.FABRICS + tx.PAINTS), rough=0.6, stretch=True)
    cab = tx.pick(rng, tx.PAINTS) if rng.random() < 0.5 else tx.pick(rng, tx.WOODS)
    mat("cabinet", None if rng.random() < 0.5 else "wood_grain", cab, tile=0.8, rough=0.5)
    top = rng.random()
    if top < 0.4:
        mat("worktop", "concrete", tx.jitter_colour(rng, (0.3, 0.3, 0.3), 0.02, 0.05, 0.3), tile=1.0, rough=0.3,
            surface="concrete")
    elif top < 0.7:
        mat("worktop", "wood_grain", tx.pick(rng, tx.WOODS), tile=0.8, rough=0.4)
    else:
        mat("worktop", "tiles", tx.pick(rng, tx.TILES), tile=0.4, rough=0.3, surface="tile")
    stair = rng.random()
    if stair < 0.5:
        mat("stair", "wood_grain", tx.pick(rng, tx.WOODS), tile=0.8, rough=0.5)
    elif stair < 0.75:
        mat("stair", "carpet", tx.pick(rng, tx.CARPETS), tile=0.8, rough=0.95, surface="carpet")
    else:
        mat("stair", "concrete", tx.jitter_colour(rng, (0.6, 0.6, 0.58), 0.03, 0.05, 0.15), tile=1.5, rough=0.6,
            surface="concrete")
    return m, floor


# ---------------------------------------------------------------------------
# The shell: floor plan, walls with openings, floor and ceiling slabs
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class WallSegment:
    """One straight wall: from ``a`` to ``b`` (x, z), the room on the side of ``inward``."""

    a: tuple[float, float]
    b: tuple[float, float]
    inward: tuple[float, float]

    @property
    def length(self) -> float:
        return float(math.dist(self.a, self.b))

    @property
    def direction(self) -> np.ndarray:
        d = np.subtract(self.b, self.a)
        return d / np.linalg.norm(d)

    @property
    def yaw(self) -> float:
        """Yaw that turns an item's front (+z) to face into the room from this wall."""
        return math.atan2(self.inward[0], self.inward[1])

    def point(self, s: float, off: float = 0.0) -> np.ndarray:
        """(2,) x, z at ``s`` metres along the wall, ``off`` metres into the room."""
        return np.asarray(self.a) + s * self.direction + off * np.asarray(self.inward)


def walls_of(room: Room) -> list[WallSegment]:
    """The walls of the plan, counter-clockwise polygon vertices -> segments with inward normals
    (a function of the room's size and notch alone)."""
    W, D = room.width, room.depth
    if room.notch is None:
        poly = [(0, 0), (W, 0), (W, D), (0, D)]
    else:
        x0, z0, x1, z1 = room.notch
        # The notch shares two sides with the bounding rectangle; walk around the plan.
        cut = (x0 if x0 > 0 else x1, z0 if z0 > 0 else z1)   # the plan's reflex corner
        out = (x1 if x0 > 0 else x0, z1 if z0 > 0 else z0)   # the removed corner of the rectangle
        ordered = [(0, 0), (W, 0), (W, D), (0, D)]
        i = ordered.index(out)
        prev, nxt = ordered[i - 1], ordered[(i + 1) % 4]
        # replace the removed corner by: a point on the previous edge, the reflex corner, a point on the next edge
        def on_edge(p, q):
            return (cut[0], p[1]) if p[1] == q[1] else (p[0], cut[1])
        poly = ordered[:i] + [on_edge(prev, out), cut, on_edge(out, nxt)] + ordered[i + 1:]
    segs = []
    n = len(poly)
    for k in range(n):
        a, b = np.array(poly[k], float), np.array(poly[(k + 1) % n], float)
        d = (b - a) / np.linalg.norm(b - a)
        normal = np.array([-d[1], d[0]])
        mid = 0.5 * (a + b)
        if not room.contains((mid + 0.05 * normal)[None])[0]:
            normal = -normal
        segs.append(WallSegment(tuple(a), tuple(b), tuple(normal)))
    return segs


def _outer_corner(seg: WallSegment, other: WallSegment, at_end: bool) -> bool:
    """Whether ``seg`` meets ``other`` (the wall before it, or after it when ``at_end``) at a convex corner.

    At a convex corner the other wall's room side faces back along ``seg``; there the
    wall boxes must run on by a wall's thickness to close the corner outside.
    """
    d = float(np.dot(seg.direction, other.inward))
    return d < 0 if at_end else d > 0


def _wall_parts(seg: WallSegment, prev: WallSegment, nxt: WallSegment, height: float,
                openings: list[tuple[float, float, float, float]], mat: int) -> list[Part]:
    """Boxes for one wall with rectangular holes (s0, s1, y0, y1) along it; thickness outside the room."""
    T = WALL_THICKNESS
    ext0 = T if _outer_corner(seg, prev, at_end=False) else 0.0
    ext1 = T if _outer_corner(seg, nxt, at_end=True) else 0.0
    s_lo, s_hi = -ext0, seg.length + ext1
    y_lo, y_hi = -T, height + T
    parts = []

    def box(s0, s1, y0, y1):
        if s1 - s0 < 1e-3 or y1 - y0 < 1e-3:
            return
        c = seg.point(0.5 * (s0 + s1), -T / 2)
        parts.append(Part("box", (s1 - s0, y1 - y0, T), (c[0], 0.5 * (y0 + y1), c[1]), seg.yaw, mat))

    cursor = s_lo
    for s0, s1, y0, y1 in sorted(openings):
        box(cursor, s0, y_lo, y_hi)
        box(s0, s1, y_lo, y0)
        box(s0, s1, y1, y_hi)
        cursor = s1
    box(cursor, s_hi, y_lo, y_hi)
    return parts


def _slab_rects(room: Room) -> list[tuple[float, float, float, float]]:
    """The plan as axis-aligned rectangles (x0, z0, x1, z1): one, or two for an L."""
    W, D = room.width, room.depth
    if room.notch is None:
        return [(0, 0, W, D)]
    x0, z0, x1, z1 = room.notch
    # Split along z: the band the notch sits in, minus the notch, and the full band.
    if z0 <= 0:  # notch touches z = 0
        band = [(0, z1, W, D)]
        part = (x1, 0, W, z1) if x0 <= 0 else (0, 0, x0, z1)
    else:
        band = [(0, 0, W, z0)]
        part = (x1, z0, W, D) if x0 <= 0 else (0, z0, x0, D)
    return band + [part]


class _Placer:
    """Keeps the furniture apart: footprints and height ranges of what is placed so far."""

    def __init__(self, room: Room):
        self.room = room

    def fits(self, corners: np.ndarray, y_range, kind: str, margin: float = ITEM_GAP) -> bool:
        if not self.room.contains(corners, margin=WALL_GAP * 0.5).all():
            return False
        for it in self.room.items:
            if it.kind == "outside":
                relevant = True
            elif kind == "rug" or it.kind == "rug":
                relevant = kind == it.kind  # a rug lies under furniture; it only avoids other rugs
            else:
                relevant = it.y_range[0] < y_range[1] and y_range[0] < it.y_range[1]
            if relevant and polygons_overlap(corners, it.corners, margin):
                return False
        return True


def _add_item(room: Room, piece: Piece, center_xz, yaw: float, mats: dict[str, int], y0: float = 0.0):
    item_id = len(room.items)
    R = (math.cos(yaw), math.sin(yaw))
    for shape, size, cen, pyaw, slot in piece.parts:
        # local (x, z) -> world: x' = c x + s z, z' = -s x + c z (shapes.yaw_matrix)
        wx = R[0] * cen[0] + R[1] * cen[2] + center_xz[0]
        wz = -R[1] * cen[0] + R[0] * cen[2] + center_xz[1]
        room.parts.append(Part(shape, size, (wx, cen[1] + y0, wz), yaw + pyaw, mats[slot], item_id))
    corners = footprint(center_xz, (piece.width, piece.depth), yaw)
    room.items.append(Item(piece.name, corners, (piece.y0 + y0, piece.height + y0), piece.kind))


def _place(rng, room: Room, placer: _Placer, piece: Piece, walls: list[WallSegment], mats, tries: int = 40) -> bool:
    for _ in range(tries):
        mode = piece.placement if piece.placement != "both" else ("wall" if rng.random() < 0.6 else "free")
        if mode == "wall":
            lengths = np.array([w.length for w in walls])
            ok = lengths > piece.width + 0.1
            if not ok.any():
                return False
            w = walls[int(rng.choice(len(walls), p=ok * lengths / (ok * lengths).sum()))]
            s = _u(rng, piece.width / 2 + 0.02, w.length - piece.width / 2 - 0.02)
            centre = w.point(s, piece.depth / 2 + WALL_GAP)
            yaw = w.yaw
        else:
            centre = np.array([_u(rng, 0, room.width), _u(rng, 0, room.depth)])
            yaw = _u(rng, 0, 2 * math.pi) if rng.random() < 0.5 else rng.integers(4) * math.pi / 2 + _u(rng, -0.2, 0.2)
        corners = footprint(centre, (piece.width, piece.depth), yaw)
        if placer.fits(corners, (piece.y0, piece.height), piece.kind):
            _add_item(room, piece, centre, yaw, mats)
            return True
    return False


def _covered(room: Room) -> float:
    area = 0.0
    for it in room.items:
        if it.kind == "furniture":
            e1, e2 = it.corners[1] - it.corners[0], it.corners[3] - it.corners[0]
            area += abs(e1[0] * e2[1] - e1[1] * e2[0])
    return float(area) / room.floor_area


# ---------------------------------------------------------------------------
# The room
# ---------------------------------------------------------------------------
def room_rng(seed: int, scene_id: int, variant: int = 0) -> np.random.Generator:
    """The stream a room is drawn from: a function of the data set's seed, the scene id and the variant only."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), 1, int(scene_id), int(variant)]))


def generate_room(seed: int, scene_id: int, variant: int = 0) -> Room:
    """Draw room ``scene_id`` of the data set with ``seed``: the same arguments always give the same room.

    ``variant`` > 0 draws a replacement (used when no camera fits in variant 0).
    """
    rng = room_rng(seed, scene_id, variant)
    kind = list(ROOM_KINDS)[int(rng.integers(len(ROOM_KINDS)))]
    W, D = _u(rng, 2.5, 8.0), _u(rng, 2.5, 8.0)
    if kind in ("bedroom", "office"):  # smaller rooms, more often
        W, D = _u(rng, 2.5, 5.5), _u(rng, 2.5, 5.5)
    H = _u(rng, 2.4, 3.2)
    notch = None
    if rng.random() < 0.35 and W > 4.0 and D > 4.0:
        nw, nd = _u(rng, 1.2, W - 2.5), _u(rng, 1.2, D - 2.5)
        cx, cz = int(rng.integers(2)), int(rng.integers(2))
        x0, x1 = (0.0, nw) if cx == 0 else (W - nw, W)
        z0, z1 = (0.0, nd) if cz == 0 else (D - nd, D)
        notch = (x0, z0, x1, z1)
    room = Room(seed=int(seed), scene_id=int(scene_id), kind=kind, width=W, depth=D, height=H, notch=notch,
                lighting="day" if rng.random() < 0.6 else "night")
    if notch is not None:
        x0, z0, x1, z1 = notch
        room.items.append(Item("outside", np.array([[x0, z0], [x1, z0], [x1, z1], [x0, z1]]), (-1.0, 10.0), "outside"))

    palette, floor_kind = _materials(rng, kind)
    room.floor_surface = palette["floor"].surface
    # Sky behind windows: bright by day, a dark evening blue by night.
    day = room.lighting == "day"
    sky_glow = _u(rng, 1.2, 2.2) if day else _u(rng, 0.03, 0.08)
    palette["sky"] = Material("sky", "sky", (1, 1, 1), (1, 1), 1.0, 0.0,
                              (sky_glow, sky_glow, sky_glow) if day else (0.3 * sky_glow, 0.4 * sky_glow, sky_glow),
                              "concrete", int(rng.integers(2 ** 31)), stretch=True)
    palette["window_frame"] = Material("window_frame", None, palette["paint_trim"].colour, (1, 1), 0.4, 0.0, None,
                                       "wood", 0)
    palette["door"] = Material("door", "wood_grain" if rng.random() < 0.5 else None,
                               tuple(float(c) for c in (tx.pick(rng, tx.WOODS) if rng.random() < 0.5
                                                        else palette["paint_trim"].colour)),
                               (0.8, 0.8), 0.5, 0.0, None, "wood", int(rng.integers(2 ** 31)))
    fixture = tx.jitter_colour(rng, (1.0, 0.93, 0.82), 0.02, 0.1, 0.0)
    palette["fixture"] = Material("fixture", None, (0.95, 0.95, 0.95), (1, 1), 0.5, 0.0,
                                  tuple(float(c) * _u(rng, 1.5, 3.0) for c in fixture), "concrete", 0)
    names = list(palette)
    room.materials = [palette[n] for n in names]
    mats = {n: i for i, n in enumerate(names)}
    room.slots = dict(mats)

    walls = walls_of(room)
    accent_wall = int(rng.integers(len(walls)))
    # Openings: a door on one wall, windows on others.
    openings: dict[int, list] = {k: [] for k in range(len(walls))}
    door_wall = int(rng.integers(len(walls)))
    candidates = [k for k in range(len(walls)) if walls[k].length > 1.4]
    if door_wall in candidates:
        w = walls[door_wall]
        dw, dh = _u(rng, 0.8, 0.95), _u(rng, 2.0, min(2.15, H - 0.15))
        s0 = _u(rng, 0.15, w.length - dw - 0.15)
        openings[door_wall].append((s0, s0 + dw, 0.0, dh, "door"))
    n_windows = int(rng.integers(0, 4)) if day else int(rng.integers(0, 3))
    sun_window = None
    for _ in range(n_windows):
        k = candidates[int(rng.integers(len(candidates)))] if candidates else None
        if k is None:
            break
        w = walls[k]
        ww = _u(rng, 0.7, min(2.2, w.length - 0.5))
        sill = _u(rng, 0.5, 1.0)
        top = min(H - 0.2, sill + _u(rng, 0.9, 1.6))
        s0 = _u(rng, 0.25, w.length - ww - 0.25)
        if any(s0 < o[1] + 0.3 and o[0] < s0 + ww + 0.3 for o in openings[k]):
            continue
        openings[k].append((s0, s0 + ww, sill, top, "window"))
        if sun_window is None or rng.random() < 0.3:
            sun_window = (k, s0, s0 + ww, sill, top)

    for k, w in enumerate(walls):
        mat = mats["wall_accent"] if k == accent_wall else mats["wall"]
        room.parts += _wall_parts(w, walls[k - 1], walls[(k + 1) % len(walls)], H,
                                  [o[:4] for o in openings[k]], mat)
        for s0, s1, y0, y1, what in openings[k]:
            _opening_parts(room, w, s0, s1, y0, y1, what, mats, rng)
        _skirting(room, w, [o for o in openings[k] if o[4] == "door"], mats, rng)
    T = WALL_THICKNESS
    for x0, z0, x1, z1 in _slab_rects(room):
        c = ((x0 + x1) / 2, -T / 2, (z0 + z1) / 2)
        room.parts.append(Part("box", (x1 - x0, T, z1 - z0), c, 0.0, mats["floor"]))
        room.parts.append(Part("box", (x1 - x0, T, z1 - z0), (c[0], H + T / 2, c[2]), 0.0, mats["ceiling"]))

    # Furniture.
    placer = _Placer(room)
    must, extra = ROOM_KINDS[kind]
    for name in must:
        _place(rng, room, placer, VOCABULARY[name](rng), walls, mats)
    budget = int(3 + room.floor_area / 3.0)
    names = list(extra)
    chances = np.array([extra[n] for n in names])
    for _ in range(budget):
        if _covered(room) > MAX_FLOOR_COVER:
            break
        name = names[int(rng.choice(len(names), p=chances / chances.sum()))]
        if rng.random() < extra[name] + 0.2:
            _place(rng, room, placer, VOCABULARY[name](rng), walls, mats)
    # A piece or two in the open, so free-standing geometry is common in every room kind.
    loose = ["boxes", "plant", "ramp", "steps", "chair"]
    for k in rng.permutation(len(loose))[: int(rng.integers(0, 3))]:
        name = loose[int(k)]
        if _covered(room) < MAX_FLOOR_COVER:
            _place(rng, room, placer, VOCABULARY[name](rng), walls, mats, tries=15)

    _lights(rng, room, walls, sun_window, mats)
    return room


def _opening_parts(room: Room, w: WallSegment, s0, s1, y0, y1, what, mats, rng):
    """A window: a sky panel behind the hole, a frame with mullions, a sill. A door: an inset leaf and casing."""
    T = WALL_THICKNESS
    width = s1 - s0
    mid = 0.5 * (s0 + s1)
    if what == "window":
        # The sky: a big emissive panel behind the hole, far enough back for the sun lamp.
        c = w.point(mid, -T - SKY_GAP)
        room.parts.append(Part("box", (width + 2.0, (y1 - y0) + 2.0, 0.05), (c[0], 0.5 * (y0 + y1), c[1]),
                               w.yaw, mats["sky"]))
        f = 0.05
        for s in (s0 + f / 2, s1 - f / 2):  # jambs
            c = w.point(s, -T / 2)
            room.parts.append(Part("box", (f, y1 - y0, T), (c[0], 0.5 * (y0 + y1), c[1]), w.yaw, mats["window_frame"]))
        for y in (y0 + f / 2, y1 - f / 2):  # head and bottom rail
            c = w.point(mid, -T / 2)
            room.parts.append(Part("box", (width, f, T), (c[0], y, c[1]), w.yaw, mats["window_frame"]))
        n = max(1, int(round(width / 0.6)))  # mullions
        for k in range(1, n):
            c = w.point(s0 + k * width / n, -T / 2)
            room.parts.append(Part("box", (0.035, y1 - y0, 0.05), (c[0], 0.5 * (y0 + y1), c[1]), w.yaw,
                                   mats["window_frame"]))
        if rng.random() < 0.6:
            c = w.point(mid, -T / 2)
            room.parts.append(Part("box", (width, 0.035, 0.05), (c[0], y0 + 0.55 * (y1 - y0), c[1]), w.yaw,
                                   mats["window_frame"]))
        c = w.point(mid, 0.04)  # sill, proud of the wall
        # its top 1 cm above the wall below the hole: two coincident faces of two materials would z-fight
        room.parts.append(Part("box", (width + 0.12, 0.035, 0.08 + T), (c[0], y0 + 0.01 - 0.0175, c[1]), w.yaw,
                               mats["window_frame"]))
        # Nothing tall may stand in front of a window.
        corners = footprint(w.point(mid, 0.2), (width + 0.2, 0.4), w.yaw)
        room.items.append(Item("window", corners, (y0, y1), "zone"))
    else:
        # Door leaf set back in the hole, casing around it on the room side.
        c = w.point(mid, -T + 0.04)
        room.parts.append(Part("box", (width, y1, 0.04), (c[0], y1 / 2, c[1]), w.yaw, mats["door"]))
        cw = 0.07
        for s in (s0 - cw / 2, s1 + cw / 2):
            c = w.point(s, 0.01)
            room.parts.append(Part("box", (cw, y1 + cw, 0.02), (c[0], (y1 + cw) / 2, c[1]), w.yaw, mats["paint_trim"]))
        c = w.point(mid, 0.01)
        room.parts.append(Part("box", (width + 2 * cw, cw, 0.02), (c[0], y1 + cw / 2, c[1]), w.yaw, mats["paint_trim"]))
        c = w.point(s1 - 0.08, 0.03)  # handle
        room.parts.append(Part("box", (0.12, 0.02, 0.03), (c[0], 1.0, c[1]), w.yaw, mats["metal"]))
        corners = footprint(w.point(mid, 0.5), (width + 0.3, 1.0), w.yaw)
        room.items.append(Item("door-swing", corners, (0.0, y1), "zone"))


def _skirting(room: Room, w: WallSegment, doors, mats, rng):
    h, t = 0.09, 0.015
    cuts = sorted((d[0] - 0.07, d[1] + 0.07) for d in doors)
    s = 0.0
    for a, b in cuts + [(w.length, w.length)]:
        if a - s > 0.05:
            c = w.point(0.5 * (s + a), t / 2)
            room.parts.append(Part("box", (a - s, h, t), (c[0], h / 2, c[1]), w.yaw, mats["paint_trim"]))
        s = b


KEY_LIGHTS = 1
"""Every room has exactly one shadow-casting spot light (the key: the sun through a window, else the main
ceiling fitting) and one point light (the other fitting, standing in for the light bounced around the room).
pyrender compiles a shader per light count, so a fixed rig compiles once per process; its shadow look-ups
(3x3 PCF of bilinear taps per light and fragment) are the largest cost of a frame on llvmpipe, so one shadowed
light keeps a frame near 25 ms at 160x120; and with one light of each kind nothing depends on the order in
which pyrender's sets hand the lights to the shader."""


def _lights(rng, room: Room, walls, sun_window, mats):
    """Key spot with shadows (sun by day through a window, else a ceiling fitting), a point light at the other
    ceiling fitting (or the only one, when the sun is the key), emissive fittings on the ceiling; ambient."""
    H = room.height
    day = room.lighting == "day"
    warm = tx.jitter_colour(rng, (1.0, 0.87, 0.72), 0.02, 0.1, 0.0)
    sun = day and sun_window is not None
    placed: list[np.ndarray] = []
    spacing = 1.8
    for attempt in range(60):
        if len(placed) >= 2:
            break
        if attempt == 30:
            spacing = 0.8  # a small room: fittings closer together
        p = np.array([_u(rng, 0.5, room.width - 0.5), _u(rng, 0.5, room.depth - 0.5)])
        if not room.contains(p[None], 0.5)[0] or any(np.linalg.norm(p - q) < spacing for q in placed):
            continue
        placed.append(p)
    while len(placed) < 2:  # nowhere else: beside the first fitting
        placed.append(placed[0] + 0.3 if placed else np.array([room.width / 2, room.depth / 2]))
    total = (_u(rng, 8.0, 16.0) if day else _u(rng, 14.0, 28.0)) * (H / 2.7) ** 2
    if sun:
        placed = placed[:1]
    for k, p in enumerate(placed):
        r = _u(rng, 0.12, 0.25)
        room.parts.append(Part("cylinder", (2 * r, 0.04, 2 * r), (p[0], H - 0.02, p[1]), 0.0, mats["fixture"]))
        power = 0.5 * total * _u(rng, 0.8, 1.2)
        if k == 0 and not sun:
            room.lights.append(Light("spot", (p[0], H - 0.08, p[1]), (0.0, -1.0, 0.0), tuple(warm), power,
                                     _u(rng, 0.3, 0.6), _u(rng, 0.95, 1.15), True))
        else:
            # A point light spreads over a sphere, a spot over its cone: less intensity lights the same floor;
            # this one also stands in for the light the walls bounce around (no global illumination here).
            room.lights.append(Light("point", (p[0], H - 0.15, p[1]), colour=tuple(warm),
                                     intensity=0.3 * power + _u(rng, 1.0, 3.0) * room.floor_area / 15.0,
                                     shadows=False))
    if sun:
        k, s0, s1, y0, y1 = sun_window
        w = walls[k]
        outside = w.point(0.5 * (s0 + s1), -WALL_THICKNESS - 0.5 * SKY_GAP)
        elev = math.radians(_u(rng, 25, 55))
        side = math.radians(_u(rng, -30, 30))
        n = np.array([w.inward[0], 0.0, w.inward[1]])
        along = np.array([w.direction[0], 0.0, w.direction[1]])
        horiz = math.cos(side) * n + math.sin(side) * along
        d = math.cos(elev) * horiz + np.array([0.0, -math.sin(elev), 0.0])
        colour = tx.jitter_colour(rng, (1.0, 0.95, 0.85), 0.03, 0.15, 0.0)
        room.lights.append(Light("spot", (outside[0], 0.5 * (y0 + y1) + 0.2, outside[1]), tuple(d / np.linalg.norm(d)),
                                 tuple(colour), _u(rng, 12.0, 30.0), _u(rng, 0.25, 0.4), _u(rng, 0.6, 0.8), True))
    a = _u(rng, 0.10, 0.22) if day else _u(rng, 0.06, 0.14)
    tint = tx.jitter_colour(rng, (1.0, 0.98, 0.95), 0.03, 0.05, 0.0)
    room.ambient = tuple(float(a * c) for c in tint)
