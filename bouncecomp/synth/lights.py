"""The lights of a room: a fixed rig of one shadowed key spot and one point light, emissive fittings, ambient."""
from __future__ import annotations

import math

import numpy as np

from . import textures as tx
from .records import Light, Room, uniform
from .shapes import Part
from .shell import SKY_GAP, WALL_THICKNESS

KEY_LIGHTS = 1
"""Every room has exactly one shadow-casting spot light (the key: the sun through a window, else the main
ceiling fitting) and one point light (the other fitting, standing in for the light bounced around the room).
pyrender compiles a shader per light count, so a fixed rig compiles once per process; its shadow look-ups
(3x3 PCF of bilinear taps per light and fragment) are the largest cost of a frame on llvmpipe, so one shadowed
light keeps a frame near 25 ms at 160x120; and with one light of each kind nothing depends on the order in
which pyrender's sets hand the lights to the shader."""


def add_lights(rng, room: Room, walls, sun_window, mats):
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
        p = np.array([uniform(rng, 0.5, room.width - 0.5), uniform(rng, 0.5, room.depth - 0.5)])
        if not room.contains(p[None], 0.5)[0] or any(np.linalg.norm(p - q) < spacing for q in placed):
            continue
        placed.append(p)
    while len(placed) < 2:  # nowhere else: beside the first fitting
        placed.append(placed[0] + 0.3 if placed else np.array([room.width / 2, room.depth / 2]))
    total = (uniform(rng, 8.0, 16.0) if day else uniform(rng, 14.0, 28.0)) * (H / 2.7) ** 2
    if sun:
        placed = placed[:1]
    for k, p in enumerate(placed):
        r = uniform(rng, 0.12, 0.25)
        room.parts.append(Part("cylinder", (2 * r, 0.04, 2 * r), (p[0], H - 0.02, p[1]), 0.0, mats["fixture"]))
        power = 0.5 * total * uniform(rng, 0.8, 1.2)
        if k == 0 and not sun:
            room.lights.append(Light("spot", (p[0], H - 0.08, p[1]), (0.0, -1.0, 0.0), tuple(warm), power,
                                     uniform(rng, 0.3, 0.6), uniform(rng, 0.95, 1.15), True))
        else:
            # A point light spreads over a sphere, a spot over its cone: less intensity lights the same floor;
            # this one also stands in for the light the walls bounce around (no global illumination here).
            room.lights.append(Light("point", (p[0], H - 0.15, p[1]), colour=tuple(warm),
                                     intensity=0.3 * power + uniform(rng, 1.0, 3.0) * room.floor_area / 15.0,
                                     shadows=False))
    if sun:
        k, s0, s1, y0, y1 = sun_window
        w = walls[k]
        outside = w.point(0.5 * (s0 + s1), -WALL_THICKNESS - 0.5 * SKY_GAP)
        elev = math.radians(uniform(rng, 25, 55))
        side = math.radians(uniform(rng, -30, 30))
        n = np.array([w.inward[0], 0.0, w.inward[1]])
        along = np.array([w.direction[0], 0.0, w.direction[1]])
        horiz = math.cos(side) * n + math.sin(side) * along
        d = math.cos(elev) * horiz + np.array([0.0, -math.sin(elev), 0.0])
        colour = tx.jitter_colour(rng, (1.0, 0.95, 0.85), 0.03, 0.15, 0.0)
        room.lights.append(Light("spot", (outside[0], 0.5 * (y0 + y1) + 0.2, outside[1]), tuple(d / np.linalg.norm(d)),
                                 tuple(colour), uniform(rng, 12.0, 30.0), uniform(rng, 0.25, 0.4),
                                 uniform(rng, 0.6, 0.8), True))
    a = uniform(rng, 0.10, 0.22) if day else uniform(rng, 0.06, 0.14)
    tint = tx.jitter_colour(rng, (1.0, 0.98, 0.95), 0.03, 0.05, 0.0)
    room.ambient = tuple(float(a * c) for c in tint)
