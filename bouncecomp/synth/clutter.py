"""Lived-in rooms: the clutter and rougher finishes of the ``cluttered`` data set config.

The furnished rooms of ``rooms.py`` are tidy show homes: a few large pieces,
painted walls, a clean floor. Real photos of rooms (the NYU frames are a
cluttered basement) are full of small things: crates, bins, bags and bottles on
the floor and on every table, racks of shelving, appliances, posts, pipes and
joists under the ceiling, brick, boards and bare concrete. A depth network
trained on show homes only reads such photos badly (models/README.md), so
``clutter_room`` turns a furnished room into a lived-in one:

- finishes: walls of paint, brick, boards or concrete, bare concrete floors
  more often, and colours drawn far wider than the paint charts;
- props in colours and textures of their own (``prop0`` ... ``prop7``): crates,
  bins, bags, stacks, shelving racks with things on them, appliances and posts,
  on the floor by the walls and in the open;
- small objects on the tops of tables, cabinets and boxes, set on the surface
  found by a ray cast straight down;
- under the ceiling, joists or ducts (kept clear of the light fittings);
- a wider range of ambient light.

The clutter is drawn from a stream of its own (``clutter_rng``), so a cluttered
room is its furnished twin (same plan, furniture, lights) plus clutter.
"""
from __future__ import annotations

import colorsys
import math

import numpy as np

from . import textures as tx
from .furniture import Builder, Piece, finish
from .placement import Placer, covered, place
from .records import Material, Room, uniform
from .rooms import generate_room
from .shell import slab_rects, walls_of
from .shapes import Part, raycast

PROP_SLOTS = 8
"""Materials of the props: prop0 ... prop7, each its own colour and pattern."""
MAX_CLUTTER_COVER = 0.6
"""Clutter stops once this share of the floor is covered (the furniture alone stops at MAX_FLOOR_COVER)."""
TOP_NAMES = ("dining-table", "coffee-table", "desk", "cabinet", "nightstand", "boxes", "crate", "stack")
"""Pieces whose tops collect small objects."""
FITTING_CLEARANCE = 0.35
"""Joists and ducts keep this far (metres, seen from above) from the ceiling lights."""


def clutter_rng(seed: int, scene_id: int, variant: int = 0) -> np.random.Generator:
    """The clutter's own stream: a function of the data set's seed, the scene id and the variant only."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), 4, int(scene_id), int(variant)]))


def _any_colour(rng) -> tuple[float, float, float]:
    """A colour from anywhere: mostly muted, sometimes vivid, from near black to near white."""
    h = rng.random()
    s = rng.choice([uniform(rng, 0.0, 0.15), uniform(rng, 0.1, 0.5), uniform(rng, 0.4, 0.9)], p=[0.4, 0.4, 0.2])
    v = uniform(rng, 0.08, 0.95)
    return tuple(float(c) for c in colorsys.hsv_to_rgb(h, float(s), v))


def _finishes(rng, room: Room, mats: dict[str, int]) -> None:
    """Rougher walls, floors and ceilings: replaces the room's shell materials in place."""
    def put(slot, pattern, colour, tile, rough, surface):
        old = room.materials[mats[slot]]
        room.materials[mats[slot]] = Material(slot, pattern, tuple(float(c) for c in colour), (tile, tile), rough,
                                              0.0, None, surface, int(rng.integers(2 ** 31)), None, old.stretch)

    for slot in ("wall", "wall_accent"):
        r = rng.random()
        if r < 0.3:
            put(slot, "paint", _any_colour(rng) if rng.random() < 0.5 else tx.pick(rng, tx.PAINTS), 2.0, 0.9,
                "concrete")
        elif r < 0.5:
            put(slot, "brick", tx.jitter_colour(rng, (0.58, 0.33, 0.25), 0.05, 0.2, 0.3), uniform(rng, 0.45, 0.8), 0.9,
                "concrete")
        elif r < 0.7:
            put(slot, "wood_planks", tx.pick(rng, tx.WOODS), uniform(rng, 1.0, 2.5), 0.7, "wood")
        elif r < 0.85:
            put(slot, "concrete", tx.jitter_colour(rng, (0.55, 0.55, 0.52), 0.03, 0.1, 0.35), uniform(rng, 1.0, 3.0),
                0.9, "concrete")
        else:
            put(slot, "wallpaper", _any_colour(rng), uniform(rng, 0.5, 1.2), 0.9, "concrete")
    r = rng.random()
    if r < 0.45:
        grey = uniform(rng, 0.3, 0.7)
        put("floor", "concrete", tx.jitter_colour(rng, (grey, grey, grey * 0.97), 0.05, 0.1, 0.1),
            uniform(rng, 0.8, 3.0), uniform(rng, 0.4, 0.9), "concrete")
    elif r < 0.6:
        put("floor", "tiles", tx.pick(rng, tx.TILES), uniform(rng, 0.5, 2.4), uniform(rng, 0.2, 0.6), "tile")
    elif r < 0.75:
        put("floor", "carpet", _any_colour(rng), uniform(rng, 0.6, 1.2), 0.95, "carpet")
    # else: the furnished room's floor stays
    r = rng.random()
    if r < 0.25:
        put("ceiling", "concrete", tx.jitter_colour(rng, (0.6, 0.6, 0.58), 0.03, 0.1, 0.3), 2.0, 0.95, "concrete")
    elif r < 0.45:
        put("ceiling", "wood_planks", tx.pick(rng, tx.WOODS), uniform(rng, 1.0, 2.5), 0.8, "wood")
    elif r < 0.6:
        put("ceiling", "paint", _any_colour(rng), 2.0, 0.95, "concrete")
    room.floor_surface = room.materials[mats["floor"]].surface


def _prop_materials(rng, room: Room, mats: dict[str, int]) -> None:
    """prop0 ... prop7: flat or textured, matte or metal, in colours from anywhere."""
    patterns = [None, None, None, "concrete", "fabric", "wood_grain", "paint", "carpet", "tiles", "wallpaper"]
    for k in range(PROP_SLOTS):
        pattern = patterns[int(rng.integers(len(patterns)))]
        metal = rng.random() < 0.15
        mats[f"prop{k}"] = len(room.materials)
        room.materials.append(Material(f"prop{k}", pattern, _any_colour(rng), (uniform(rng, 0.2, 0.8),) * 2,
                                       uniform(rng, 0.25, 0.5) if metal else uniform(rng, 0.5, 0.95),
                                       0.8 if metal else 0.0,
                                       None, "concrete" if metal or rng.random() < 0.5 else "wood",
                                       int(rng.integers(2 ** 31))))


# -- the props: each builder (rng) -> Piece in the furniture.py style; materials are prop slots ---------------
def _slot(rng) -> str:
    return f"prop{int(rng.integers(PROP_SLOTS))}"


def crate(rng) -> Piece:
    b = Builder()
    b.box_on((uniform(rng, 0.15, 0.6), uniform(rng, 0.1, 0.6), uniform(rng, 0.15, 0.6)), 0, 0, 0, _slot(rng))
    return finish("crate", b, "both")


def stack(rng) -> Piece:
    """Two to four boxes or bins piled up, each a little smaller than the one below."""
    b = Builder()
    w, d, y = uniform(rng, 0.3, 0.7), uniform(rng, 0.3, 0.6), 0.0
    for _ in range(int(rng.integers(2, 5))):
        w, d, h = w * uniform(rng, 0.8, 1.0), d * uniform(rng, 0.8, 1.0), uniform(rng, 0.15, 0.4)
        b.box_on((w, h, d), uniform(rng, -0.04, 0.04), y, uniform(rng, -0.04, 0.04), _slot(rng),
                 yaw=uniform(rng, -0.2, 0.2))
        y += h
    return finish("stack", b, "both")


def bin_(rng) -> Piece:
    b = Builder()
    r, h = uniform(rng, 0.08, 0.3), uniform(rng, 0.15, 0.9)
    b.box_on((2 * r, h, 2 * r), 0, 0, 0, _slot(rng), "cylinder")
    return finish("bin", b, "both")


def bag(rng) -> Piece:
    """A sack, a bag or a heap of cloth: a squashed ellipsoid or two."""
    b = Builder()
    w, d, h = uniform(rng, 0.25, 0.7), uniform(rng, 0.2, 0.5), uniform(rng, 0.15, 0.5)
    b.add((w, h, d), (0, h / 2, 0), _slot(rng), "sphere")
    if rng.random() < 0.4:
        b.add((w * 0.6, h * 0.8, d * 0.7), (w * 0.3, h * 0.4, uniform(rng, -0.1, 0.1)), _slot(rng), "sphere")
    return finish("bag", b, "free")


def rack(rng) -> Piece:
    """Open shelving: four posts, three to five shelves, things on the shelves."""
    b = Builder()
    w, d, h = uniform(rng, 0.6, 1.6), uniform(rng, 0.3, 0.55), uniform(rng, 1.0, 2.0)
    frame = _slot(rng)
    t = 0.03
    for sx in (-1, 1):
        for sz in (-1, 1):
            b.box_on((t, h, t), sx * (w - t) / 2, 0, sz * (d - t) / 2, frame)
    n = int(rng.integers(3, 6))
    for k in range(n):
        y = 0.08 + k * (h - 0.1) / (n - 1)
        b.box_on((w, 0.025, d), 0, min(y, h - 0.025), 0, frame)
        if k == n - 1:
            break
        gap = (h - 0.1) / (n - 1) - 0.06
        x = -w / 2 + 0.04
        while x < w / 2 - 0.1:
            iw = min(uniform(rng, 0.08, 0.4), w / 2 - 0.02 - x)
            if rng.random() < 0.7 and iw > 0.05:
                ih = uniform(rng, 0.3, 0.95) * gap
                shape = "cylinder" if rng.random() < 0.3 else "box"
                idp = iw if shape == "cylinder" else uniform(rng, 0.5, 0.95) * d
                b.box_on((iw, ih, min(idp, d * 0.95)), x + iw / 2, y + 0.025, 0, _slot(rng), shape)
            x += iw + uniform(rng, 0.0, 0.08)
    return finish("rack", b, "wall")


def appliance(rng) -> Piece:
    """A washer, a boiler, a fridge, a heater: a tall box with a panel or a door."""
    b = Builder()
    w, d, h = uniform(rng, 0.45, 0.8), uniform(rng, 0.45, 0.7), uniform(rng, 0.7, 1.9)
    body = "metal" if rng.random() < 0.3 else _slot(rng)
    b.box_on((w, h, d), 0, 0, 0, body)
    if rng.random() < 0.5:
        b.box_on((w * 0.7, h * 0.25, 0.02), 0, h * uniform(rng, 0.2, 0.65), d / 2, _slot(rng))
    else:
        b.box_on((w * 0.9, 0.08, 0.02), 0, h - 0.12, d / 2, "dark")
    return finish("appliance", b, "wall")


def post(rng, height: float) -> Piece:
    """A column or a pipe from floor to ceiling."""
    b = Builder()
    r = uniform(rng, 0.03, 0.15)
    b.box_on((2 * r, height, 2 * r), 0, 0, 0, "metal" if rng.random() < 0.5 else _slot(rng),
             "cylinder" if rng.random() < 0.7 else "box")
    return finish("post", b, "free")


FLOOR_PROPS = {"crate": (crate, 0.25), "stack": (stack, 0.15), "bin": (bin_, 0.2), "bag": (bag, 0.15),
               "rack": (rack, 0.12), "appliance": (appliance, 0.08)}
"""Name -> (builder, chance of each draw)."""


def _small_thing(rng) -> tuple[str, tuple[float, float, float]]:
    """Something that sits on a table: (shape, size)."""
    r = rng.random()
    if r < 0.45:  # bottle, cup, can, vase
        d = uniform(rng, 0.04, 0.14)
        return "cylinder", (d, uniform(rng, 0.06, 0.35), d)
    if r < 0.85:  # book, box, tray
        return "box", (uniform(rng, 0.08, 0.4), uniform(rng, 0.02, 0.25), uniform(rng, 0.08, 0.3))
    s = uniform(rng, 0.08, 0.25)  # a bag, a ball of cloth, fruit
    return "sphere", (s, s * uniform(rng, 0.4, 0.9), s)


def _on_tops(rng, room: Room, mats: dict[str, int]) -> None:
    """One to six small objects on the tops of tables, cabinets and boxes."""
    for index, item in enumerate(room.items):
        if item.kind != "furniture" or item.name not in TOP_NAMES or rng.random() > 0.75:
            continue
        c = item.corners
        for _ in range(int(rng.integers(1, 7))):
            a, b = uniform(rng, 0.15, 0.85), uniform(rng, 0.15, 0.85)
            xz = c[0] + a * (c[1] - c[0]) + b * (c[3] - c[0])
            top = item.y_range[1] + 0.05
            t, _ = raycast(np.array([[xz[0], top, xz[1]]]), np.array([[0.0, -1.0, 0.0]]), room.parts)
            if not np.isfinite(t[0]) or t[0] > 0.5:
                continue
            y = top - float(t[0])
            shape, size = _small_thing(rng)
            room.parts.append(Part(shape, size, (float(xz[0]), y + size[1] / 2, float(xz[1])), uniform(rng, 0, math.pi),
                                   mats[_slot(rng)], index))


def _under_ceiling(rng, room: Room, mats: dict[str, int]) -> None:
    """Joists across the room or ducts along it, kept clear of the light fittings."""
    H = room.height
    fittings = [np.array([lt.position[0], lt.position[2]]) for lt in room.lights if lt.position[1] > H - 0.5]
    r = rng.random()
    if r < 0.35:  # joists
        axis = int(rng.integers(2))
        depth, width, spacing = uniform(rng, 0.12, 0.25), uniform(rng, 0.04, 0.1), uniform(rng, 0.35, 0.7)
        slot = "wood1" if rng.random() < 0.6 else _slot(rng)
        for x0, z0, x1, z1 in slab_rects(room):
            lo, hi = (x0, x1) if axis == 0 else (z0, z1)
            span = (z1 - z0) if axis == 0 else (x1 - x0)
            mid = 0.5 * (z0 + z1) if axis == 0 else 0.5 * (x0 + x1)
            for c in np.arange(lo + spacing / 2, hi, spacing):
                if any(abs(c - f[axis]) < FITTING_CLEARANCE for f in fittings):
                    continue
                size = (width, depth, span) if axis == 0 else (span, depth, width)
                centre = (c, H - depth / 2, mid) if axis == 0 else (mid, H - depth / 2, c)
                room.parts.append(Part("box", size, tuple(float(v) for v in centre), 0.0, mats[slot]))
    elif r < 0.65:  # ducts and pipes along one axis
        for _ in range(int(rng.integers(1, 4))):
            x0, z0, x1, z1 = slab_rects(room)[0]
            axis = int(rng.integers(2))
            w, h = uniform(rng, 0.06, 0.45), uniform(rng, 0.06, 0.35)
            drop = uniform(rng, 0.0, 0.25)
            lo, hi = (z0 + 0.3, z1 - 0.3) if axis == 0 else (x0 + 0.3, x1 - 0.3)
            if hi <= lo:
                continue
            c = uniform(rng, lo, hi)
            if any(abs(c - f[1 - axis]) < FITTING_CLEARANCE + w / 2 for f in fittings):
                continue
            y = H - drop - h / 2
            size = (x1 - x0, h, w) if axis == 0 else (w, h, z1 - z0)
            centre = (0.5 * (x0 + x1), y, c) if axis == 0 else (c, y, 0.5 * (z0 + z1))
            room.parts.append(Part("box", size, tuple(float(v) for v in centre), 0.0,
                                   mats["metal"] if rng.random() < 0.5 else mats[_slot(rng)]))


def lived_in_room(seed: int, scene_id: int, variant: int = 0) -> Room:
    """Room ``scene_id`` of the data set with ``seed`` (``rooms.generate_room``), made lived-in."""
    return clutter_room(generate_room(seed, scene_id, variant), clutter_rng(seed, scene_id, variant))


def clutter_room(room: Room, rng: np.random.Generator) -> Room:
    """Make a furnished room lived-in (in place, and returned): finishes, props, things on tops, ceiling."""
    walls = walls_of(room)
    mats = room.slots
    _finishes(rng, room, mats)
    _prop_materials(rng, room, mats)
    placer = Placer(room)
    names = list(FLOOR_PROPS)
    chances = np.array([FLOOR_PROPS[n][1] for n in names])
    for _ in range(int(room.floor_area * uniform(rng, 0.5, 1.5))):
        if covered(room) > MAX_CLUTTER_COVER:
            break
        name = names[int(rng.choice(len(names), p=chances / chances.sum()))]
        place(rng, room, placer, FLOOR_PROPS[name][0](rng), walls, mats, tries=10)
    if rng.random() < 0.3:
        for _ in range(int(rng.integers(1, 3))):
            place(rng, room, placer, post(rng, room.height), walls, mats, tries=10)
    _on_tops(rng, room, mats)
    _under_ceiling(rng, room, mats)
    a = uniform(rng, 0.3, 1.6)
    room.ambient = tuple(float(a * c) for c in room.ambient)
    return room

