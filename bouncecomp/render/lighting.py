"""The lights the ball is shaded with and its shadow is cast by, matched to the photo.

A rig is one directional key light plus a uniform ambient term, in camera
space (OpenCV axes: +x right, +y down, +z forward). :func:`estimate_rig`
reads it off the photo with a few robust statistics (pure numpy, a few ms at
any resolution: it looks at a strided copy of at most ~400 px on the long side):

- **Exposure.** The ball must sit in the photo's range: a white diffuse ball
  facing the key light should read like the brightest diffuse surface of the
  photo, not brighter. That surface is taken as the 98th percentile of the
  luminance of the pixels that are not clipped (clipped pixels are light
  sources and windows, not surfaces), divided by a white albedo of 0.8. A
  dim room therefore gives a dim ball.
- **Key / ambient split.** The ambient share of that white level follows the
  photo's contrast: sqrt(p20 / p98) of the luminance, clipped to [0.25, 0.7]
  (a flat, overcast photo is mostly ambient; a contrasty one mostly key).
- **Ambient colour.** The mean linear colour of the photo (grey world: the
  indirect light is the light the room reflects), half desaturated, because a
  room painted one colour would otherwise tint the ball too strongly.
- **Key direction.** The brightest region of the photo (luminance averaged
  over blocks of ~1/24 of the long side, the brightest block, then the
  luminance-weighted centroid of its bright pixels) is taken as where the key
  light is: a window, a lamp, a lit wall next to a lamp. The light comes from
  along that pixel's ray, raised to at least ``MIN_ELEVATION_DEG`` above the
  horizon (a light in the photo near eye level would otherwise cast shadows
  metres long; real rooms are lit from above). When no region stands out (the
  brightest block is less than ``MIN_PEAK_RATIO`` times the median), the key
  comes from above and behind the camera (``default_rig``). ``--light AZ,EL``
  replaces the estimated direction.
- **Key colour.** The mean colour of the bright pixels of that region, 30 %
  desaturated (a clipped window is white, a lamp warm).

Azimuth and elevation are measured against the scene's up direction (minus
gravity; the camera's -y when it is not known): elevation is degrees above the
horizontal plane, azimuth degrees around up from the camera's forward
direction (projected onto that plane), positive to the right. So (0, 45) is a
light ahead of the camera, behind the scene, shining back towards it;
(180, 60) a light above and behind the camera; (90, 30) a low light from the
right.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .composite import decode_srgb8

Vec3 = tuple[float, float, float]

LUMA = np.array([0.2126, 0.7152, 0.0722])
"""Rec. 709 luminance weights of linear RGB."""
WHITE_ALBEDO = 0.8
"""Albedo assumed for the photo's brightest diffuse surface."""
MIN_ELEVATION_DEG = 45.0
MAX_ELEVATION_DEG = 85.0
MIN_PEAK_RATIO = 2.0
CLIPPED_SRGB = 250
"""An 8-bit sRGB channel at or above this is clipped: a light, not a lit surface."""
_DEFAULT_UP = (0.0, -1.0, 0.0)


@dataclass(frozen=True)
class LightRig:
    """Lights in camera space (OpenCV axes: +x right, +y down, +z forward). Plain numbers, so it serialises as is."""

    key_direction: Vec3 = (0.35, 0.6, 0.72)
    """Unit direction the key light travels (not where it is): by default forward, down and a little to the right."""
    key_intensity: float = 3.0
    """pyrender directional intensity; its BRDF divides diffuse by pi, so 3 lights a white ball facing it to ~0.95."""
    key_color: Vec3 = (1.0, 1.0, 1.0)
    """Linear RGB of the key light (luminance 1; the strength is ``key_intensity``)."""
    ambient: Vec3 = (0.22, 0.22, 0.24)
    """Linear RGB irradiance added as base colour x ambient, so the unlit side is not black."""
    azimuth: float = -154.075
    """Degrees; where the key light is, around up from the camera's forward direction, positive to the right."""
    elevation: float = 36.851
    """Degrees above the horizontal plane of where the key light is."""
    source: str = "default"
    """"estimated" (from the photo), "given" (direction from --light, levels estimated) or "default"."""

    @property
    def to_light(self) -> np.ndarray:
        """(3,) unit vector from the scene towards the key light."""
        d = np.asarray(self.key_direction, dtype=np.float64)
        return -d / np.linalg.norm(d)

    @property
    def ambient_luminance(self) -> float:
        return float(np.asarray(self.ambient) @ LUMA)

    @property
    def key_luminance(self) -> float:
        """Irradiance luminance the key light gives a surface facing it, in the units of ``ambient``."""
        return float(self.key_intensity / math.pi * (np.asarray(self.key_color) @ LUMA))

    @property
    def white_level(self) -> float:
        """Linear luminance of a white (albedo 1) diffuse surface facing the key light: ambient + key / pi."""
        return self.ambient_luminance + self.key_luminance

    def to_dict(self) -> dict:
        """Plain JSON-ready numbers (for trajectory.json), ``white_level`` included."""
        out = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}
        out["white_level"] = self.white_level
        return out


def default_rig() -> LightRig:
    """The fixed rig used when no photo is given: key from above, behind and left of the camera."""
    return LightRig()


# ---------------------------------------------------------------------------
# Directions
# ---------------------------------------------------------------------------
def _horizontal_frame(up) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(forward, right, up) unit vectors: the camera's +z and +x laid into the plane normal to ``up``."""
    u = np.asarray(up, dtype=np.float64)
    u = u / np.linalg.norm(u)
    f = np.array([0.0, 0.0, 1.0]) - u[2] * u
    if np.linalg.norm(f) < 1e-6:  # camera looking straight up or down: use its +y... any horizontal works
        f = np.array([0.0, 1.0, 0.0]) - u[1] * u
    f /= np.linalg.norm(f)
    r = np.cross(f, u)
    return f, r / np.linalg.norm(r), u


def direction_from_az_el(azimuth_deg: float, elevation_deg: float, up=_DEFAULT_UP) -> np.ndarray:
    """(3,) unit camera-space vector towards a light at ``azimuth_deg``, ``elevation_deg`` (see the module doc)."""
    f, r, u = _horizontal_frame(up)
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    v = math.cos(el) * (math.cos(az) * f + math.sin(az) * r) + math.sin(el) * u
    return v / np.linalg.norm(v)


def az_el_from_direction(to_light, up=_DEFAULT_UP) -> tuple[float, float]:
    """Inverse of :func:`direction_from_az_el`: (azimuth, elevation) degrees of a vector towards the light."""
    f, r, u = _horizontal_frame(up)
    v = np.asarray(to_light, dtype=np.float64)
    v = v / np.linalg.norm(v)
    el = math.degrees(math.asin(float(np.clip(v @ u, -1.0, 1.0))))
    az = math.degrees(math.atan2(float(v @ r), float(v @ f)))
    return az, el


def _clamp_elevation(to_light: np.ndarray, up, lo: float, hi: float) -> np.ndarray:
    az, el = az_el_from_direction(to_light, up)
    return direction_from_az_el(az, float(np.clip(el, lo, hi)), up)


def direction_pose(direction: Vec3) -> np.ndarray:
    """(4, 4) pose whose -z axis is ``direction`` (pyrender lights shine along their node's -z)."""
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    z = -d
    helper = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2] = x, y, z
    return pose


# ---------------------------------------------------------------------------
# Estimation
# ---------------------------------------------------------------------------
def _unit_luminance(rgb: np.ndarray, desaturate: float) -> np.ndarray:
    """(3,) linear colour scaled to luminance 1 and moved ``desaturate`` of the way to grey."""
    c = np.maximum(np.asarray(rgb, dtype=np.float64), 0.0)
    lum = float(c @ LUMA)
    if lum <= 1e-8:
        return np.ones(3)
    c = c / lum
    return (1.0 - desaturate) * c + desaturate * np.ones(3)


def bright_region(lum: np.ndarray, block: int) -> tuple[float, float, float]:
    """Where the photo is brightest: (u, v) pixel of the small copy and the peak-to-median ratio.

    lum: (h, w) linear luminance. Blocks of ``block`` x ``block`` pixels are
    averaged (a blur that ignores single specular pixels), the brightest block
    is picked, and the centroid of the pixels in it and its 8 neighbours that
    are within 80 % of their maximum, weighted by luminance, is returned.
    """
    h, w = lum.shape
    block = max(1, min(block, h, w))
    bh, bw = h // block, w // block
    blocks = lum[:bh * block, :bw * block].reshape(bh, block, bw, block).mean(axis=(1, 3))
    by, bx = np.unravel_index(int(np.argmax(blocks)), blocks.shape)
    ratio = float(blocks[by, bx] / max(float(np.median(blocks)), 1e-6))
    y0, y1 = max(by - 1, 0) * block, min(by + 2, bh) * block
    x0, x1 = max(bx - 1, 0) * block, min(bx + 2, bw) * block
    win = lum[y0:y1, x0:x1]
    weight = np.where(win >= 0.8 * win.max(), win, 0.0)
    vv, uu = np.mgrid[y0:y1, x0:x1]
    total = weight.sum()
    if total <= 0:  # a black photo: the block's centre
        return (bx + 0.5) * block - 0.5, (by + 0.5) * block - 0.5, ratio
    return float((weight * uu).sum() / total), float((weight * vv).sum() / total), ratio


def estimate_rig(rgb: np.ndarray, K, *, light=None, up=None) -> LightRig:
    """The light rig of a photo (see the module doc for the heuristics).

    rgb: (H, W, 3) uint8 sRGB photo. K: its Intrinsics (for the key light's
    ray). light: (azimuth, elevation) degrees to set the key direction, or None
    to estimate it. up: (3,) camera-space up direction (minus gravity), or
    None for the camera's -y. Returns a LightRig whose levels are in the
    photo's linear units.
    """
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"photo must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    up = np.asarray(_DEFAULT_UP if up is None else up, dtype=np.float64)
    up = up / np.linalg.norm(up)
    H, W = rgb.shape[:2]
    step = max(1, math.ceil(max(H, W) / 400))
    # Every step-th pixel from the middle of the first step; a photo thinner than half a step keeps its
    # middle row or column (a 4 px strip 3000 wide had no rows left, and no percentile).
    small8 = rgb[min(step // 2, (H - 1) // 2)::step, min(step // 2, (W - 1) // 2)::step]
    small = decode_srgb8(small8).astype(np.float64)              # (h, w, 3) linear
    lum = small @ LUMA
    clipped = (small8 >= CLIPPED_SRGB).any(axis=-1)

    surfaces = lum[~clipped] if (~clipped).sum() > 0.05 * lum.size else lum
    p20, p98 = np.percentile(surfaces, [20, 98])
    white = float(np.clip(p98 / WHITE_ALBEDO, 0.02, 1.0))
    share = float(np.clip(math.sqrt(max(p20, 0.0) / max(p98, 1e-6)), 0.25, 0.7))
    ambient = white * share * _unit_luminance(small.reshape(-1, 3).mean(axis=0), 0.5)

    block = max(2, round(max(lum.shape) / 24))
    u, v, ratio = bright_region(lum, block)
    sel = lum >= 0.8 * lum[max(int(v) - block, 0):int(v) + block + 1, max(int(u) - block, 0):int(u) + block + 1].max()
    near = np.zeros_like(sel)
    near[max(int(v) - 2 * block, 0):int(v) + 2 * block + 1, max(int(u) - 2 * block, 0):int(u) + 2 * block + 1] = True
    key_color = _unit_luminance(small[sel & near].mean(axis=0), 0.3)
    key_intensity = math.pi * white * (1.0 - share) / float(key_color @ LUMA)

    if light is not None:
        az, el = float(light[0]), float(light[1])
        to_light, source = direction_from_az_el(az, el, up), "given"
    elif ratio >= MIN_PEAK_RATIO:
        # The small copy's pixel (u, v) covers step x step photo pixels; its centre in photo pixels:
        pu, pv = u * step + step // 2, v * step + step // 2
        ray = np.array([(pu - K.cx) / K.fx, (pv - K.cy) / K.fy, 1.0])
        to_light = _clamp_elevation(ray / np.linalg.norm(ray), up, MIN_ELEVATION_DEG, MAX_ELEVATION_DEG)
        source = "estimated"
    else:
        to_light, source = default_rig().to_light, "default"
    az, el = az_el_from_direction(to_light, up)
    return LightRig(key_direction=tuple(float(c) for c in -to_light),
                    key_intensity=float(key_intensity),
                    key_color=tuple(float(c) for c in key_color),
                    ambient=tuple(float(c) for c in ambient),
                    azimuth=round(az, 3), elevation=round(el, 3), source=source)
