"""Box rooms from a renderer that is not ProcRooms': for measuring the scene on rooms the networks never saw.

Deliberately simple and deliberately different from ``synth/``: a ray caster in
numpy, a room that is one box with a few boxes standing in it, flat or tiled or
striped surfaces in colours of its own, one point light plus an ambient term,
and cameras placed by yaw, pitch, roll and height. Depth is exact, so every
view comes with its true depth, floor, camera height and gravity.

World frame: +Y up, the floor at Y = 0. Camera space is the product's (OpenCV).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..camera import Intrinsics


@dataclass(frozen=True)
class BoxView:
    """One rendered view and what is true about it."""

    rgb: np.ndarray
    """(H, W, 3) uint8."""
    depth: np.ndarray
    """(H, W) float32 metres along +z."""
    intrinsics: Intrinsics
    pitch: float
    """Degrees down."""
    roll: float
    """Degrees; positive when the horizon rises to the right."""
    camera_height: float
    """Metres above the floor."""
    down: np.ndarray
    """(3,) unit gravity in camera space."""
    floor_mask: np.ndarray
    """(H, W) bool: pixels that see the floor."""


def camera_rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """(3, 3) camera-to-world rotation (columns: the camera's x, y, z axes in the world), degrees."""
    y, p, r = math.radians(yaw), -math.radians(pitch), math.radians(roll)
    # Level camera looking along +Z: x right = +X, y down = -Y, z forward = +Z.
    base = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0]])
    # Pitch down: turn about the camera's x axis so that forward dips towards -Y.
    Rp = np.array([[1, 0, 0], [0, math.cos(p), -math.sin(p)], [0, math.sin(p), math.cos(p)]])
    # Roll about the optical axis (camera z).
    Rr = np.array([[math.cos(r), -math.sin(r), 0], [math.sin(r), math.cos(r), 0], [0, 0, 1]])
    Ry = np.array([[math.cos(y), 0, math.sin(y)], [0, 1, 0], [-math.sin(y), 0, math.cos(y)]])
    return Ry @ base @ Rp @ Rr


def _ray_box(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray, inside: bool):
    """Slab test of (n, 3) rays from one origin against an axis-aligned box.

    Returns (t (n,), axis (n,) int) of the entry (``inside`` False) or exit (True) face; inf where missed."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - o) / d
        t2 = (hi - o) / d
    tmin, tmax = np.minimum(t1, t2), np.maximum(t1, t2)
    if inside:
        t = tmax.min(axis=1)
        axis = tmax.argmin(axis=1)
        return t, axis
    t_in, t_out = tmin.max(axis=1), tmax.min(axis=1)
    hit = (t_in <= t_out) & (t_in > 1e-6)
    return np.where(hit, t_in, np.inf), tmin.argmax(axis=1)


def _texture(kind: int, a: np.ndarray, b: np.ndarray, rng_val: float) -> np.ndarray:
    """Brightness multiplier (n,) of a surface pattern over its two surface coordinates (metres)."""
    if kind == 0:  # plain, a faint large-scale blotch
        return 1.0 + 0.05 * np.sin(1.3 * a + rng_val) * np.sin(1.1 * b)
    if kind == 1:  # tiles: dark grout lines on a square grid
        s = 0.3 + 0.3 * rng_val / (2 * math.pi)
        g = np.minimum(np.abs(a / s - np.round(a / s)), np.abs(b / s - np.round(b / s))) * s
        return np.where(g < 0.012, 0.55, 1.0)
    # boards: stripes along one coordinate with per-board brightness
    w = 0.12 + 0.1 * rng_val / (2 * math.pi)
    k = np.floor(a / w)
    return 0.8 + 0.2 * np.abs(np.sin(k * 12.9898 + rng_val)) - 0.25 * (np.abs(a / w - np.round(a / w)) < 0.06)


def render_box_room(seed: int, width: int = 640, height: int = 480, fov_deg: float = 60.0,
                    pitch: float | None = None, roll: float | None = None,
                    camera_height: float | None = None) -> BoxView:
    """A seeded box room: size, boxes, colours, textures, light and camera all drawn from ``seed``
    (pitch 10-28 deg down, roll within 6 deg, camera 1.1-1.6 m up unless given)."""
    rng = np.random.default_rng(seed)
    room_w, room_d, room_h = rng.uniform(3.5, 7.0), rng.uniform(4.0, 8.0), rng.uniform(2.4, 3.2)
    lo_room, hi_room = np.array([0.0, 0.0, 0.0]), np.array([room_w, room_h, room_d])
    pitch = float(rng.uniform(10, 28)) if pitch is None else float(pitch)
    roll = float(rng.uniform(-6, 6)) if roll is None else float(roll)
    cam_h = float(rng.uniform(1.1, 1.6)) if camera_height is None else float(camera_height)
    yaw = float(rng.uniform(-25, 25))
    cam = np.array([room_w * rng.uniform(0.35, 0.65), cam_h, rng.uniform(0.3, 0.8)])
    R = camera_rotation(yaw, pitch, roll)

    # Boxes standing on the floor, kept off the camera's spot.
    boxes = []
    for _ in range(int(rng.integers(2, 6))):
        size = np.array([rng.uniform(0.3, 1.6), rng.uniform(0.3, 1.2), rng.uniform(0.3, 1.2)])
        for _try in range(20):
            x, z = rng.uniform(0, room_w - size[0]), rng.uniform(1.5, room_d - size[2])
            if not (x - 0.3 < cam[0] < x + size[0] + 0.3 and z < 1.8):
                break
        boxes.append((np.array([x, 0.0, z]), np.array([x, 0.0, z]) + size))

    K = Intrinsics.from_fov(width, height, fov_deg, source="box room")
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    rays_cam = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], -1).reshape(-1, 3)
    d = rays_cam @ R.T
    t, axis = _ray_box(cam, d, lo_room, hi_room, inside=True)
    surf = axis * 2 + (np.take_along_axis(d, axis[:, None], 1)[:, 0] > 0)  # 0..5: -x,+x,-y(floor),+y,...
    for i, (lo, hi) in enumerate(boxes):
        tb, ab = _ray_box(cam, d, lo, hi, inside=False)
        closer = tb < t
        t = np.where(closer, tb, t)
        surf = np.where(closer, 6 + i * 3 + ab, surf)
        axis = np.where(closer, ab, axis)
    p = cam + d * t[:, None]
    normal = np.zeros_like(p)
    normal[np.arange(len(p)), axis] = -np.sign(np.take_along_axis(d, axis[:, None], 1)[:, 0])

    # Colours: each surface class its own, textures on floor and walls.
    palette = rng.uniform(0.25, 0.95, size=(6 + 3 * len(boxes), 3))
    palette[2] = rng.uniform(0.2, 0.7, 3)  # the floor a little darker
    albedo = palette[surf]
    floor_kind, wall_kind = int(rng.integers(0, 3)), int(rng.integers(0, 2))
    phase = rng.uniform(0, 2 * math.pi)
    is_floor = surf == 2
    albedo[is_floor] *= _texture(floor_kind, p[is_floor, 0], p[is_floor, 2], phase)[:, None]
    wall = (surf < 6) & ~is_floor & (surf != 3)
    wa = np.where(np.abs(normal[wall, 0]) > 0.5, p[wall, 2], p[wall, 0])
    albedo[wall] *= _texture(wall_kind, wa, p[wall, 1], phase)[:, None]
    # A skirting board: a darker band along the foot of the walls.
    skirt = wall & (p[:, 1] < 0.09)
    albedo[skirt] *= 0.6

    light = np.array([room_w * rng.uniform(0.3, 0.7), room_h - 0.2, room_d * rng.uniform(0.3, 0.7)])
    to_l = light - p
    dist = np.linalg.norm(to_l, axis=1)
    lam = np.clip(np.einsum("ij,ij->i", normal, to_l / dist[:, None]), 0, None)
    shade = 0.35 + 0.9 * lam * (3.0 / (1.0 + 0.15 * dist ** 2))
    rgb = albedo * shade[:, None]
    rgb += rng.normal(0, 0.01, rgb.shape)
    rgb = (np.clip(rgb, 0, 1) ** (1 / 2.2) * 255).astype(np.uint8).reshape(height, width, 3)

    z = (t[:, None] * rays_cam)[:, 2].reshape(height, width).astype(np.float32)
    down = R.T @ np.array([0.0, -1.0, 0.0])
    return BoxView(rgb, z, K, pitch, roll, cam_h, down, is_floor.reshape(height, width))
