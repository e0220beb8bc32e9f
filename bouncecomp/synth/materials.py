"""Materials: the palette a room is finished in, one ``Material`` per slot.

The slots are what the furniture (``furniture.py``) and the shell
(``shell.py``) name: floor, wall, wall_accent, ceiling, paint_trim, wood1,
fabric1, ..., and the sky, window frames, door and light fittings. Colours
come from the paint charts of ``textures.py``, jittered; every material also
names a surface preset for a ball bouncing on it.
"""
from __future__ import annotations

import numpy as np

from . import textures as tx
from .records import Material, uniform


def palette(rng: np.random.Generator, kind: str, day: bool) -> dict[str, Material]:
    """The room's materials by slot name, for a room of ``kind`` lit by ``day`` (else night)."""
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
        mat("floor", "wood_planks", tx.pick(rng, tx.WOODS), tile=uniform(rng, 0.9, 1.6), rough=uniform(rng, 0.35, 0.7))
    elif floor == "tile":
        checker = tx.pick(rng, tx.TILES) if rng.random() < 0.2 else None
        mat("floor", "tiles", tx.pick(rng, tx.TILES), tile=uniform(rng, 0.8, 2.4), rough=uniform(rng, 0.2, 0.5),
            surface="tile", colour2=checker)
    elif floor == "carpet":
        mat("floor", "carpet", tx.pick(rng, tx.CARPETS), tile=uniform(rng, 0.6, 1.2), rough=0.95, surface="carpet")
    else:
        mat("floor", "concrete", tx.jitter_colour(rng, (0.6, 0.6, 0.58), 0.03, 0.05, 0.15), tile=uniform(rng, 1.5, 3.0),
            rough=uniform(rng, 0.4, 0.8), surface="concrete")
    wall_colour = tx.pick(rng, tx.PAINTS)
    wall_pattern = "paint" if rng.random() < 0.7 else "wallpaper"
    mat("wall", wall_pattern, wall_colour, tile=uniform(rng, 0.6, 1.2) if wall_pattern == "wallpaper" else 2.0,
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
    mat("wood1", "wood_grain", tx.pick(rng, tx.WOODS), tile=uniform(rng, 0.6, 1.2), rough=uniform(rng, 0.35, 0.7))
    mat("wood2", "wood_grain", tx.pick(rng, tx.WOODS), tile=uniform(rng, 0.6, 1.2), rough=uniform(rng, 0.4, 0.7))
    mat("fabric1", "fabric", tx.pick(rng, tx.FABRICS), tile=uniform(rng, 0.3, 0.6), rough=0.95, surface="carpet")
    mat("fabric2", "fabric", tx.pick(rng, tx.FABRICS), tile=uniform(rng, 0.3, 0.6), rough=0.95, surface="carpet")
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
    # Sky behind windows: bright by day, a dark evening blue by night.
    sky_glow = uniform(rng, 1.2, 2.2) if day else uniform(rng, 0.03, 0.08)
    m["sky"] = Material("sky", "sky", (1, 1, 1), (1, 1), 1.0, 0.0,
                        (sky_glow, sky_glow, sky_glow) if day else (0.3 * sky_glow, 0.4 * sky_glow, sky_glow),
                        "concrete", int(rng.integers(2 ** 31)), stretch=True)
    m["window_frame"] = Material("window_frame", None, m["paint_trim"].colour, (1, 1), 0.4, 0.0, None, "wood", 0)
    m["door"] = Material("door", "wood_grain" if rng.random() < 0.5 else None,
                         tuple(float(c) for c in (tx.pick(rng, tx.WOODS) if rng.random() < 0.5
                                                  else m["paint_trim"].colour)),
                         (0.8, 0.8), 0.5, 0.0, None, "wood", int(rng.integers(2 ** 31)))
    fixture = tx.jitter_colour(rng, (1.0, 0.93, 0.82), 0.02, 0.1, 0.0)
    m["fixture"] = Material("fixture", None, (0.95, 0.95, 0.95), (1, 1), 0.5, 0.0,
                            tuple(float(c) * uniform(rng, 1.5, 3.0) for c in fixture), "concrete", 0)
    return m
