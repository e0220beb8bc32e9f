"""The ``prior`` depth backend: a box room seen from inside, no weights needed.

The honest fallback when nothing measured or learned is available: it knows
nothing of the photo's content, only the camera's assumed height and pitch. The
room is a box with its floor ``camera_height`` below the camera, a ceiling,
a back wall straight ahead and two side walls. Every pixel's ray is intersected
with those five planes and the nearest hit in front of the camera is its depth.

Frames (camera space, OpenCV): +x right, +y down, +z forward. The camera looks
``pitch`` degrees down and has no roll, so in camera space

- down (gravity)           g = (0, cos p, sin p)
- horizontal forward       f = (0, -sin p, cos p)
- right                    r = (1, 0, 0)

The ray of pixel (u, v) is d = ((u - cx) / fx, (v - cy) / fy, 1); a hit at
X = t d has depth X_z = t, so each plane's ray parameter is the depth itself.
Because g.d and f.d depend on the row only and r.d on the column only, the
planes are intersected per row and per column and combined by broadcasting:
O(H + W) divisions and one (H, W) minimum.
"""
from __future__ import annotations

import math

import numpy as np

from ..camera import Intrinsics
from ..config import CameraSettings, DepthSettings
from ..errors import InputError
from .base import DepthMap, register

# The assumed room, in metres. A typical living room or office seen from a
# standing photographer: about 5 x 5 m, 2.7 m high (a common ceiling height),
# the camera centred between the side walls and 5 m from the wall it faces.
ROOM_HEIGHT = 2.7
"""Floor-to-ceiling height."""
BACK_WALL_DISTANCE = 5.0
"""Horizontal distance from the camera to the wall it faces."""
SIDE_WALL_DISTANCE = 2.5
"""Horizontal distance from the camera to each side wall (the room is 5 m wide)."""
MIN_CEILING_CLEARANCE = 0.3
"""When the camera is placed near or above ROOM_HEIGHT, the ceiling stays this far above it."""

# Labels of the plane every pixel hits (layout_depth's second result).
FLOOR, CEILING, BACK_WALL, LEFT_WALL, RIGHT_WALL = 0, 1, 2, 3, 4


def layout_depth(K: Intrinsics, camera_height: float = 1.5, pitch_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Depth of the box room for every pixel of ``K``'s image.

    Returns ((H, W) float32 depth along +z in metres, finite and positive;
    (H, W) uint8 label: FLOOR, CEILING, BACK_WALL, LEFT_WALL or RIGHT_WALL).
    """
    if not math.isfinite(camera_height) or camera_height <= 0:
        raise InputError(f"camera height must be a positive number of metres, got {camera_height}")
    if not math.isfinite(pitch_deg) or not -90.0 < pitch_deg < 90.0:
        raise InputError(f"camera pitch must be between -90 and 90 degrees, got {pitch_deg}")
    p = math.radians(pitch_deg)
    cos_p, sin_p = math.cos(p), math.sin(p)
    ceiling_above = max(ROOM_HEIGHT - camera_height, MIN_CEILING_CLEARANCE)

    # Per row: b = (v - cy) / fy, so g.d = cos p b + sin p and f.d = -sin p b + cos p.
    b = (np.arange(K.height, dtype=np.float64) - K.cy) / K.fy
    g_d = cos_p * b + sin_p
    f_d = -sin_p * b + cos_p
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = np.where(g_d > 0, camera_height / g_d, np.inf)
        t_ceiling = np.where(g_d < 0, -ceiling_above / g_d, np.inf)
        t_back = np.where(f_d > 0, BACK_WALL_DISTANCE / f_d, np.inf)
    # A row's ray with g.d == 0 is horizontal, and then f.d = 1 / cos p > 0: t_back is
    # finite there, so every row has a finite hit.
    t_row = np.minimum(np.minimum(t_floor, t_ceiling), t_back)
    label_row = np.where(t_back <= np.minimum(t_floor, t_ceiling), BACK_WALL,
                         np.where(t_floor <= t_ceiling, FLOOR, CEILING)).astype(np.uint8)

    # Per column: a = (u - cx) / fx = r.d.
    a = (np.arange(K.width, dtype=np.float64) - K.cx) / K.fx
    with np.errstate(divide="ignore"):
        t_col = np.where(a != 0, SIDE_WALL_DISTANCE / np.abs(a), np.inf)
    label_col = np.where(a > 0, RIGHT_WALL, LEFT_WALL).astype(np.uint8)

    side_first = t_col[None, :] < t_row[:, None]
    z = np.where(side_first, t_col[None, :], t_row[:, None]).astype(np.float32)
    label = np.where(side_first, label_col[None, :], label_row[:, None])
    return z, label


class PriorDepth:
    """The box-room layout; the photo's pixels are not looked at."""

    name = "prior"

    def estimate(self, rgb: np.ndarray, K: Intrinsics, camera: CameraSettings) -> DepthMap:
        """(H, W, 3) uint8 -> DepthMap (H, W), metric under the assumed room; valid everywhere."""
        height, width = rgb.shape[:2]
        if (K.height, K.width) != (height, width):
            raise ValueError(f"intrinsics are {K.width}x{K.height} but the photo is {width}x{height}")
        z, _ = layout_depth(K, camera.height_or_default, camera.pitch_or_level)
        source = (f"prior(camera_height={camera.height_or_default:g}m, pitch={camera.pitch_or_level:g}deg; "
                  f"assumed box room {2 * SIDE_WALL_DISTANCE:g}m wide, {ROOM_HEIGHT:g}m high, "
                  f"back wall {BACK_WALL_DISTANCE:g}m ahead)")
        return DepthMap(z=z, valid=np.ones(z.shape, bool), kind="metric", source=source)


@register("prior")
def make_prior_backend(settings: DepthSettings) -> PriorDepth:
    return PriorDepth()
