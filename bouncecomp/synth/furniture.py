"""Furniture: a vocabulary of real-sized pieces, each drawn by a builder ``(rng) -> Piece``.

A ``Piece`` is built in its own frame (x right, y up, front +z, centred over
the origin, floor y = 0) from boxes, wedges, cylinders and spheres; its
material names are the room's slots (wood1, fabric1, ...: ``materials.py``).
``ROOM_KINDS`` says which pieces furnish which kind of room; ``placement.py``
puts them in it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .records import uniform


class Builder:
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


def finish(name: str, b: Builder, placement: str, kind: str = "furniture") -> Piece:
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
def _legs(b: Builder, w, d, h, t, inset, mat):
    for sx in (-1, 1):
        for sz in (-1, 1):
            b.box_on((t, h, t), sx * (w / 2 - inset - t / 2), 0.0, sz * (d / 2 - inset - t / 2), mat)


def chair(rng, mat="wood2", seat_mat=None) -> Piece:
    b = Builder()
    w, d = uniform(rng, 0.42, 0.5), uniform(rng, 0.42, 0.5)
    sh, st = uniform(rng, 0.43, 0.48), 0.04
    total = uniform(rng, 0.82, 1.0)
    leg = uniform(rng, 0.03, 0.045)
    _legs(b, w, d, sh - st, leg, 0.0, mat)
    b.box_on((w, st, d), 0, sh - st, 0, seat_mat or mat)
    b.box_on((w, total - sh, 0.03), 0, sh, -d / 2 + 0.015, mat)
    return finish("chair", b, "free")


def dining_table(rng) -> Piece:
    b = Builder()
    length, width, h = uniform(rng, 1.2, 2.0), uniform(rng, 0.75, 1.0), uniform(rng, 0.72, 0.77)
    top = uniform(rng, 0.03, 0.05)
    _legs(b, length, width, h - top, uniform(rng, 0.05, 0.08), 0.05, "wood1")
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
        r = uniform(rng, 0.08, 0.15)
        b.box_on((2 * r, uniform(rng, 0.08, 0.3), 2 * r), uniform(rng, -0.3, 0.3), h, 0, "accent", "cylinder")
    return finish("dining-table", b, "free")


def coffee_table(rng) -> Piece:
    b = Builder()
    w, d, h = uniform(rng, 0.8, 1.3), uniform(rng, 0.45, 0.7), uniform(rng, 0.35, 0.48)
    top = uniform(rng, 0.03, 0.06)
    if rng.random() < 0.5:
        _legs(b, w, d, h - top, uniform(rng, 0.04, 0.07), 0.03, "wood1")
        b.box_on((w - 0.1, 0.02, d - 0.1), 0, 0.12, 0, "wood1")  # lower shelf
    else:
        b.box_on((w - 0.12, h - top, d - 0.12), 0, 0, 0, "wood1")  # solid base
    b.box_on((w, top, d), 0, h - top, 0, "wood1")
    if rng.random() < 0.6:  # books
        b.box_on((0.3, 0.04, 0.22), uniform(rng, -0.2, 0.2), h, uniform(rng, -0.05, 0.05), "books",
                 yaw=uniform(rng, -0.4, 0.4))
    return finish("coffee-table", b, "free")


def desk(rng) -> Piece:
    b = Builder()
    w, d, h = uniform(rng, 1.0, 1.6), uniform(rng, 0.55, 0.8), uniform(rng, 0.72, 0.76)
    top = 0.03
    _legs(b, w, d, h - top, 0.05, 0.02, "metal" if rng.random() < 0.5 else "wood1")
    b.box_on((w, top, d), 0, h - top, 0, "wood1")
    if rng.random() < 0.6:  # a drawer unit
        b.box_on((0.4, h - top - 0.02, d - 0.06), w / 2 - 0.25, 0, 0, "wood2")
    if rng.random() < 0.6:  # a monitor
        b.box_on((0.2, 0.02, 0.15), 0, h, -d / 4, "dark")
        b.box_on((0.04, 0.25, 0.04), 0, h + 0.02, -d / 4, "dark")
        b.box_on((uniform(rng, 0.5, 0.65), 0.33, 0.03), 0, h + 0.2, -d / 4 + 0.02, "dark")
    if rng.random() < 0.7:  # its chair, pulled out a little, facing the desk
        c = chair(rng, "dark" if rng.random() < 0.5 else "wood2")
        for shape, size, cen, yaw, m in c.parts:
            b.add(size, (-cen[0], cen[1], d / 2 + c.depth / 2 - 0.1 - cen[2]), m, shape, yaw + math.pi)
    return finish("desk", b, "wall")


def bed(rng) -> Piece:
    b = Builder()
    w = uniform(rng, 0.9, 1.0) if rng.random() < 0.35 else uniform(rng, 1.4, 1.8)
    length = uniform(rng, 1.95, 2.15)
    frame, mattress = uniform(rng, 0.2, 0.35), uniform(rng, 0.18, 0.26)
    head = uniform(rng, 0.85, 1.2)
    b.box_on((w, frame, length), 0, 0, 0.04, "wood1")
    b.box_on((w - 0.04, mattress, length - 0.08), 0, frame, 0.06, "linen")
    b.box_on((w + 0.04, 0.06, 0.62 * length), 0, frame + mattress - 0.02, length * 0.19 + 0.04, "fabric1")
    b.box_on((w + 0.04, head, 0.06), 0, 0, -length / 2 + 0.0, "wood1")
    n_pillows = 1 if w < 1.2 else 2
    for k in range(n_pillows):
        x = 0 if n_pillows == 1 else (k - 0.5) * w / 2
        b.box_on((min(0.65, w / n_pillows - 0.1), 0.12, 0.4), x, frame + mattress, -length / 2 + 0.3, "linen")
    return finish("bed", b, "wall")


def sofa(rng, armchair: bool = False) -> Piece:
    b = Builder()
    w = uniform(rng, 0.75, 0.95) if armchair else uniform(rng, 1.6, 2.4)
    d = uniform(rng, 0.82, 1.0)
    seat_h, back_h = uniform(rng, 0.40, 0.47), uniform(rng, 0.78, 0.95)
    arm_w, arm_h = uniform(rng, 0.12, 0.24), uniform(rng, 0.55, 0.68)
    base = seat_h - 0.14
    legs = uniform(rng, 0.0, 0.12)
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
                     yaw=uniform(rng, -0.3, 0.3))
    return finish("armchair" if armchair else "sofa", b, "both")


def bookshelf(rng) -> Piece:
    b = Builder()
    w, d, h = uniform(rng, 0.6, 1.2), uniform(rng, 0.28, 0.4), uniform(rng, 1.0, 2.2)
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
            bw = uniform(rng, 0.02, 0.05)
            bh = min(gap - t - 0.02, uniform(rng, 0.17, 0.3))
            if bh > 0.1:
                b.box_on((bw, bh, uniform(rng, 0.14, d - 0.04)), x + bw / 2, y + t, 0.0, "books")
            x += bw + (0.0 if rng.random() < 0.85 else uniform(rng, 0.05, 0.2))
    return finish("bookshelf", b, "wall")


def cabinet(rng, name="cabinet") -> Piece:
    b = Builder()
    if name == "wardrobe":
        w, d, h = uniform(rng, 1.0, 2.0), uniform(rng, 0.55, 0.65), uniform(rng, 1.9, 2.2)
    elif name == "nightstand":
        w, d, h = uniform(rng, 0.4, 0.55), uniform(rng, 0.35, 0.45), uniform(rng, 0.45, 0.6)
    else:
        w, d, h = uniform(rng, 0.8, 1.8), uniform(rng, 0.4, 0.55), uniform(rng, 0.7, 1.0)
    mat = "wood2" if rng.random() < 0.6 else "paint_trim"
    plinth = uniform(rng, 0.0, 0.1)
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
            tw = min(w - 0.1, uniform(rng, 0.8, 1.3))
            b.box_on((0.3, 0.03, 0.2), 0, h, 0, "dark")
            b.box_on((tw, tw * 0.58, 0.05), 0, h + 0.06, 0, "screen")
        elif choice < 0.75:
            b.box_on((0.14, 0.3, 0.14), w / 2 - 0.2, h, 0, "accent", "cylinder")
            b.box_on((0.3, 0.22, 0.3), w / 2 - 0.2, h + 0.3, 0, "linen", "cylinder")
        else:
            b.box_on((0.16, uniform(rng, 0.2, 0.4), 0.16), -w / 4, h, 0, "accent", "cylinder")
    return finish(name, b, "wall")


def boxes(rng) -> Piece:
    b = Builder()
    w, d = uniform(rng, 0.3, 0.6), uniform(rng, 0.3, 0.6)
    y, top_w, top_d = 0.0, w, d
    n = int(rng.integers(1, 4))
    for k in range(n):
        bw, bd, bh = top_w * uniform(rng, 0.75, 1.0), top_d * uniform(rng, 0.75, 1.0), uniform(rng, 0.2, 0.45)
        b.box_on((bw, bh, bd), uniform(rng, -0.03, 0.03), y, uniform(rng, -0.03, 0.03),
                 "cardboard" if k % 2 == 0 else "accent2", yaw=uniform(rng, -0.15, 0.15))
        y += bh
        top_w, top_d = bw, bd
    return finish("boxes", b, "both")


def steps(rng) -> Piece:
    """Solid block steps up to a landing (a split-level, a stage, a loft stair start)."""
    b = Builder()
    n = int(rng.integers(2, 6))
    rise, tread, w = uniform(rng, 0.15, 0.19), uniform(rng, 0.26, 0.32), uniform(rng, 0.8, 1.3)
    landing = uniform(rng, 0.3, 0.9)
    depth = n * tread + landing
    mat = "stair"
    for k in range(n):
        hk = rise * (k + 1)
        zk = depth / 2 - (k + 0.5) * tread
        b.box_on((w, hk, tread), 0, 0, zk, mat)
    b.box_on((w, rise * n, landing), 0, 0, -depth / 2 + landing / 2, mat)
    return finish("steps", b, "wall")


def ramp(rng) -> Piece:
    b = Builder()
    length, w, h = uniform(rng, 0.8, 1.8), uniform(rng, 0.6, 1.2), uniform(rng, 0.12, 0.4)
    b.add((w, h, length), (0, h / 2, 0), "stair", shape="wedge")
    return finish("ramp", b, "both")


def rug(rng) -> Piece:
    b = Builder()
    w, d, t = uniform(rng, 1.2, 3.0), uniform(rng, 0.8, 2.4), uniform(rng, 0.008, 0.02)
    b.box_on((w, t, d), 0, 0, 0, "rug")
    return finish("rug", b, "free", kind="rug")


def counter(rng, island: bool = False) -> Piece:
    b = Builder()
    length = uniform(rng, 1.2, 2.4) if island else uniform(rng, 1.4, 3.0)
    d, h = (uniform(rng, 0.8, 1.0) if island else 0.6), uniform(rng, 0.88, 0.93)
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
        y0 = h + uniform(rng, 0.5, 0.6)
        b.box_on((length, uniform(rng, 0.6, 0.8), 0.34), 0, y0, -d / 2 + 0.17, "cabinet")
    if rng.random() < 0.5:
        b.box_on((0.3, 0.25, 0.25), length / 2 - 0.3, h, 0, "metal" if rng.random() < 0.5 else "accent")
    return finish("island" if island else "counter", b, "free" if island else "wall")


def low_wall(rng) -> Piece:
    b = Builder()
    length, t, h = uniform(rng, 1.0, 2.5), uniform(rng, 0.1, 0.16), uniform(rng, 0.9, 1.2)
    b.box_on((length, h, t), 0, 0, 0, "wall")
    b.box_on((length + 0.04, 0.03, t + 0.04), 0, h, 0, "paint_trim")
    return finish("low-wall", b, "free")


def plant(rng) -> Piece:
    b = Builder()
    r, ph = uniform(rng, 0.12, 0.22), uniform(rng, 0.25, 0.45)
    b.box_on((2 * r, ph, 2 * r), 0, 0, 0, "pot", "cylinder")
    fr = uniform(rng, 0.22, 0.4)
    n = int(rng.integers(2, 5))
    for k in range(n):
        s = fr * uniform(rng, 0.6, 1.0)
        y = ph + uniform(rng, 0.0, 0.5) + s * 0.3
        b.add((1.6 * s, 2.0 * s, 1.6 * s), (uniform(rng, -0.08, 0.08), y, uniform(rng, -0.08, 0.08)), "leaf", "sphere")
    return finish("plant", b, "both")


def floor_lamp(rng) -> Piece:
    b = Builder()
    h = uniform(rng, 1.4, 1.75)
    b.box_on((0.3, 0.03, 0.3), 0, 0, 0, "dark", "cylinder")
    b.box_on((0.03, h - 0.3, 0.03), 0, 0.03, 0, "metal", "cylinder")
    b.box_on((0.4, 0.3, 0.4), 0, h - 0.3, 0, "shade", "cylinder")
    return finish("floor-lamp", b, "both")


def picture(rng) -> Piece:
    """A framed picture or mirror hung on a wall (a decor item: it sits on the wall, not the floor)."""
    b = Builder()
    w, h = uniform(rng, 0.35, 1.2), uniform(rng, 0.3, 0.9)
    y0 = uniform(rng, 1.1, 1.6)
    b.box_on((w, h, 0.025), 0, y0, 0, "frame")
    b.box_on((w - 0.08, h - 0.08, 0.01), 0, y0 + 0.04, 0.015, "art")
    return finish("picture", b, "wall", kind="decor")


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
