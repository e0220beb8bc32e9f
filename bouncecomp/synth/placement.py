"""Placement: furniture against the walls and free-standing, kept apart, inside the plan.

Every placed piece leaves an ``Item`` (its footprint and height range) in the
room; a new piece is placed only where its footprint keeps ``ITEM_GAP`` from
every item it could touch, and a room stops being furnished once
``MAX_FLOOR_COVER`` of its floor is covered.
"""
from __future__ import annotations

import math

import numpy as np

from .furniture import ROOM_KINDS, VOCABULARY, Piece
from .records import Item, Room, uniform
from .shapes import Part, footprint, polygons_overlap
from .shell import WallSegment

ITEM_GAP = 0.05
"""Smallest gap kept between two furniture footprints (metres)."""
WALL_GAP = 0.03
"""Gap between a piece pushed against a wall and the wall (clears the skirting)."""
MAX_FLOOR_COVER = 0.42
"""Stop furnishing once this share of the floor is covered: cameras and balls need room."""


class Placer:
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


def place(rng, room: Room, placer: Placer, piece: Piece, walls: list[WallSegment], mats, tries: int = 40) -> bool:
    """Put ``piece`` against a wall or in the open where ``placer`` says it fits (up to ``tries`` draws); placed?"""
    for _ in range(tries):
        mode = piece.placement if piece.placement != "both" else ("wall" if rng.random() < 0.6 else "free")
        if mode == "wall":
            lengths = np.array([w.length for w in walls])
            ok = lengths > piece.width + 0.1
            if not ok.any():
                return False
            w = walls[int(rng.choice(len(walls), p=ok * lengths / (ok * lengths).sum()))]
            s = uniform(rng, piece.width / 2 + 0.02, w.length - piece.width / 2 - 0.02)
            centre = w.point(s, piece.depth / 2 + WALL_GAP)
            yaw = w.yaw
        else:
            centre = np.array([uniform(rng, 0, room.width), uniform(rng, 0, room.depth)])
            if rng.random() < 0.5:
                yaw = uniform(rng, 0, 2 * math.pi)
            else:
                yaw = rng.integers(4) * math.pi / 2 + uniform(rng, -0.2, 0.2)
        corners = footprint(centre, (piece.width, piece.depth), yaw)
        if placer.fits(corners, (piece.y0, piece.height), piece.kind):
            _add_item(room, piece, centre, yaw, mats)
            return True
    return False


def covered(room: Room) -> float:
    """The share of the floor that furniture footprints cover."""
    area = 0.0
    for it in room.items:
        if it.kind == "furniture":
            e1, e2 = it.corners[1] - it.corners[0], it.corners[3] - it.corners[0]
            area += abs(e1[0] * e2[1] - e1[1] * e2[0])
    return float(area) / room.floor_area


def furnish(rng: np.random.Generator, room: Room, walls: list[WallSegment], mats: dict[str, int]) -> None:
    """Furnish ``room`` for its kind (``ROOM_KINDS``) until ``MAX_FLOOR_COVER``; walls: ``walls_of(room)``."""
    placer = Placer(room)
    must, extra = ROOM_KINDS[room.kind]
    for name in must:
        place(rng, room, placer, VOCABULARY[name](rng), walls, mats)
    budget = int(3 + room.floor_area / 3.0)
    names = list(extra)
    chances = np.array([extra[n] for n in names])
    for _ in range(budget):
        if covered(room) > MAX_FLOOR_COVER:
            break
        name = names[int(rng.choice(len(names), p=chances / chances.sum()))]
        if rng.random() < extra[name] + 0.2:
            place(rng, room, placer, VOCABULARY[name](rng), walls, mats)
    # A piece or two in the open, so free-standing geometry is common in every room kind.
    loose = ["boxes", "plant", "ramp", "steps", "chair"]
    for k in rng.permutation(len(loose))[: int(rng.integers(0, 3))]:
        name = loose[int(k)]
        if covered(room) < MAX_FLOOR_COVER:
            place(rng, room, placer, VOCABULARY[name](rng), walls, mats, tries=15)
