"""Procedural rooms: the training world that replaces SUNCG.

``generate_room(seed, scene_id)`` draws one room: a rectangular or L-shaped
floor plan (2.5-8 m sides, 2.4-3.2 m high), walls with windows (openings onto a
bright sky recess) and doors (inset leaves in a frame), skirting, a ceiling with
light fittings, and furniture from a vocabulary of real-sized pieces placed
against the walls and free-standing without overlapping. Every surface gets a
procedural material (``textures.py``) in realistic colours and a surface preset
for the contact model; the lighting is ceiling spots, a sun through a window by
day, a fill light and ambient.

The parts, in the order a room is drawn: ``records`` (what a room is made of),
``materials`` (its palette), ``shell`` (walls, openings, slabs), ``furniture``
and ``placement`` (the pieces and where they go), ``lights``.
"""
from __future__ import annotations

import numpy as np

from . import materials
from .furniture import ROOM_KINDS
from .lights import add_lights
from .placement import furnish
from .records import Item, Room, uniform
from .shell import add_shell, walls_of


def room_rng(seed: int, scene_id: int, variant: int = 0) -> np.random.Generator:
    """The stream a room is drawn from: a function of the data set's seed, the scene id and the variant only."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), 1, int(scene_id), int(variant)]))


def generate_room(seed: int, scene_id: int, variant: int = 0) -> Room:
    """Draw room ``scene_id`` of the data set with ``seed``: the same arguments always give the same room.

    ``variant`` > 0 draws a replacement (used when no camera fits in variant 0).
    """
    rng = room_rng(seed, scene_id, variant)
    kind = list(ROOM_KINDS)[int(rng.integers(len(ROOM_KINDS)))]
    W, D = uniform(rng, 2.5, 8.0), uniform(rng, 2.5, 8.0)
    if kind in ("bedroom", "office"):  # smaller rooms, more often
        W, D = uniform(rng, 2.5, 5.5), uniform(rng, 2.5, 5.5)
    H = uniform(rng, 2.4, 3.2)
    notch = None
    if rng.random() < 0.35 and W > 4.0 and D > 4.0:
        nw, nd = uniform(rng, 1.2, W - 2.5), uniform(rng, 1.2, D - 2.5)
        cx, cz = int(rng.integers(2)), int(rng.integers(2))
        x0, x1 = (0.0, nw) if cx == 0 else (W - nw, W)
        z0, z1 = (0.0, nd) if cz == 0 else (D - nd, D)
        notch = (x0, z0, x1, z1)
    room = Room(seed=int(seed), scene_id=int(scene_id), kind=kind, width=W, depth=D, height=H, notch=notch,
                lighting="day" if rng.random() < 0.6 else "night")
    if notch is not None:
        x0, z0, x1, z1 = notch
        room.items.append(Item("outside", np.array([[x0, z0], [x1, z0], [x1, z1], [x0, z1]]), (-1.0, 10.0), "outside"))

    palette = materials.palette(rng, kind, room.lighting == "day")
    room.floor_surface = palette["floor"].surface
    names = list(palette)
    room.materials = [palette[n] for n in names]
    mats = {n: i for i, n in enumerate(names)}
    room.slots = dict(mats)

    walls = walls_of(room)
    sun_window = add_shell(rng, room, walls, mats)
    furnish(rng, room, walls, mats)
    add_lights(rng, room, walls, sun_window, mats)
    return room
