"""The room's shell: its floor plan's walls with a door and windows, skirting, floor and ceiling slabs.

A window is a hole onto a bright sky panel set back outside the wall (room for
the sun lamp behind it), with a frame, mullions and a sill; a door is an inset
leaf in a casing. Walls are ``WALL_THICKNESS`` thick, outside the plan.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .records import Item, Room, uniform
from .shapes import Part, footprint

WALL_THICKNESS = 0.12
"""Metres; walls, floor and ceiling slabs are this thick."""
SKY_GAP = 0.45
"""Distance from a wall's outer face to the sky panel behind a window (room for the sun lamp)."""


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


def slab_rects(room: Room) -> list[tuple[float, float, float, float]]:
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


def add_shell(rng: np.random.Generator, room: Room, walls: list[WallSegment], mats: dict[str, int]):
    """Add the walls of ``room`` with a door and windows, its skirting, floor and ceiling slabs.

    walls: ``walls_of(room)``; mats: slot name -> material index. Returns the
    window the sun shines through, (wall index, s0, s1, y0, y1) metres along
    the wall and up, or None (no window).
    """
    H = room.height
    day = room.lighting == "day"
    accent_wall = int(rng.integers(len(walls)))
    # Openings: a door on one wall, windows on others.
    openings: dict[int, list] = {k: [] for k in range(len(walls))}
    door_wall = int(rng.integers(len(walls)))
    candidates = [k for k in range(len(walls)) if walls[k].length > 1.4]
    if door_wall in candidates:
        w = walls[door_wall]
        dw, dh = uniform(rng, 0.8, 0.95), uniform(rng, 2.0, min(2.15, H - 0.15))
        s0 = uniform(rng, 0.15, w.length - dw - 0.15)
        openings[door_wall].append((s0, s0 + dw, 0.0, dh, "door"))
    n_windows = int(rng.integers(0, 4)) if day else int(rng.integers(0, 3))
    sun_window = None
    for _ in range(n_windows):
        k = candidates[int(rng.integers(len(candidates)))] if candidates else None
        if k is None:
            break
        w = walls[k]
        ww = uniform(rng, 0.7, min(2.2, w.length - 0.5))
        sill = uniform(rng, 0.5, 1.0)
        top = min(H - 0.2, sill + uniform(rng, 0.9, 1.6))
        s0 = uniform(rng, 0.25, w.length - ww - 0.25)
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
        _skirting(room, w, [o for o in openings[k] if o[4] == "door"], mats)
    T = WALL_THICKNESS
    for x0, z0, x1, z1 in slab_rects(room):
        c = ((x0 + x1) / 2, -T / 2, (z0 + z1) / 2)
        room.parts.append(Part("box", (x1 - x0, T, z1 - z0), c, 0.0, mats["floor"]))
        room.parts.append(Part("box", (x1 - x0, T, z1 - z0), (c[0], H + T / 2, c[2]), 0.0, mats["ceiling"]))
    return sun_window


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


def _skirting(room: Room, w: WallSegment, doors, mats):
    h, t = 0.09, 0.015
    cuts = sorted((d[0] - 0.07, d[1] + 0.07) for d in doors)
    s = 0.0
    for a, b in cuts + [(w.length, w.length)]:
        if a - s > 0.05:
            c = w.point(0.5 * (s + a), t / 2)
            room.parts.append(Part("box", (a - s, h, t), (c[0], h / 2, c[1]), w.yaw, mats["paint_trim"]))
        s = b
