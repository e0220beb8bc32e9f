"""The strobe still: every k-th ball of a shot composited into one picture over the plate.

This is the paper's figure (a multiple exposure of the throw), and the first
picture anyone looks at: it has to show at a glance where the ball went and in
which order. Each copy keeps its own rendered shading (so it still reads as a
lit sphere, occluded where the scene is nearer) but takes its hue from a
warm-to-cool ramp by time: red and orange early, cyan and blue late. Shadows,
when the shot has them, are laid down faintly first, so every copy sits on its
own shadow without the overlapping shadows turning into a black smear.

Everything works on the per-frame crops (``BallCrop``, ``ShadowCrop``), so the
cost follows the ball's size on screen, not the photo's resolution.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .ball import BallCrop, ShadowCrop
from .composite import decode_srgb8, encode_srgb8, over, srgb_to_linear

TARGET_COPIES = 12
"""How many copies the strobe shows when no step is given: enough to read the path,
few enough that the copies of a ball rolling slowly do not pile into a tube."""

# sRGB anchors of the ramp, early (t = 0) to late (t = 1). Every anchor is
# saturated, so no copy reads as a grey ball or a shadow; the middle passes
# through yellow and green rather than the grey of a diverging map, so
# neighbouring copies differ in hue, not only in lightness.
_RAMP = np.array([
    (0.86, 0.16, 0.10),   # red
    (0.98, 0.50, 0.10),   # orange
    (0.93, 0.82, 0.22),   # yellow
    (0.35, 0.80, 0.60),   # sea green
    (0.18, 0.70, 0.90),   # cyan
    (0.22, 0.36, 0.95),   # blue
], dtype=np.float32)

_LUMA = np.array([0.2126, 0.7152, 0.0722], np.float32)  # Rec. 709 luminance of linear RGB
_SHADE_FLOOR = 0.12
"""Share of the tint a copy keeps on its darkest side, so the unlit side still says which copy it is."""
_SHADOW_STRENGTH = 0.55
"""How much of each copy's shadow is laid down; several overlap where the ball rolls."""
_PATH_OPACITY = 0.55
"""Opacity of the thin path line joining the copies, drawn under them."""


def warm_to_cool(t) -> np.ndarray:
    """(..., 3) float32 sRGB-encoded colours in [0, 1] of the ramp at times ``t`` in [0, 1] (any shape)."""
    t = np.clip(np.asarray(t, np.float32), 0.0, 1.0)
    x = t * (len(_RAMP) - 1)
    i = np.minimum(np.floor(x).astype(int), len(_RAMP) - 2)
    f = (x - i)[..., None]
    return (1 - f) * _RAMP[i] + f * _RAMP[i + 1]


def strobe_indices(coverage: np.ndarray, every: int = 0, target: int = TARGET_COPIES) -> np.ndarray:
    """Frame indices the strobe shows.

    coverage: (T,) largest alpha of each frame (0 where the ball is out of view
    or hidden). every: step between copies in frames; 0 picks the step so that
    about ``target`` copies span the frames where the ball is seen. Returns a
    sorted (n,) int array of visible frames, the first visible frame first.
    """
    coverage = np.asarray(coverage, np.float64).reshape(-1)
    seen = np.flatnonzero(coverage > 0)
    if seen.size == 0:
        return np.zeros(0, int)
    first, last = int(seen[0]), int(seen[-1])
    if every <= 0:
        every = max(1, math.ceil((last - first + 1) / max(int(target), 1)))
    picked = np.arange(first, last + 1, int(every))
    return picked[coverage[picked] > 0]


def _tint(rgba: np.ndarray, color_srgb: np.ndarray) -> np.ndarray:
    """(h, w, 4) linear straight-alpha crop -> the same crop recoloured to ``color_srgb``, shading kept.

    The shading is the copy's luminance relative to its own bright side (95th
    percentile over its solid pixels), so a dark bowling ball and a white
    table-tennis ball both show their tint, while the ball's own light and dark
    sides (and seams, panels, dimples) still modulate it. Highlights above the
    reference lift the tint towards white, like a specular highlight would.
    """
    rgb, a = rgba[..., :3], rgba[..., 3]
    luma = rgb @ _LUMA
    solid = a > 0.5
    ref = float(np.percentile(luma[solid], 95)) if solid.any() else float(luma.max(initial=0.0))
    shade = luma / max(ref, 1e-4)
    tint = srgb_to_linear(color_srgb).astype(np.float32)
    base = np.clip(shade, 0.0, 1.0)[..., None]
    lift = np.clip(shade - 1.0, 0.0, 1.0)[..., None]
    out = tint * (_SHADE_FLOOR + (1.0 - _SHADE_FLOOR) * base)
    out = out + (1.0 - out) * lift
    return np.concatenate([np.clip(out, 0.0, 1.0), a[..., None]], axis=-1).astype(np.float32)


def _darken(canvas: np.ndarray, crop: ShadowCrop, strength: float) -> None:
    """Multiply ``canvas`` (H, W, 3) uint8 sRGB in place by a faded copy of the matte, in linear light."""
    win = crop.window.clip(canvas.shape[1], canvas.shape[0])
    m = np.clip(crop.matte[win.slices(crop.window)], 0.0, 1.0)
    if (m >= 1.0).all():  # also when the shadow falls outside the canvas
        return
    region = canvas[win.slices()]
    factor = (1.0 - strength * (1.0 - m))[..., None]
    canvas[win.slices()] = np.where(factor < 1.0, encode_srgb8(decode_srgb8(region) * factor), region)


def _draw_path(canvas: np.ndarray, uv: np.ndarray, seen: np.ndarray, first: int, last: int) -> None:
    """Draw the ball centre's path from frame ``first`` to ``last`` on ``canvas`` (H, W, 3) uint8, in place.

    uv: (T, 2) pixel centres ((0, 0) = centre of the top-left pixel); seen: (T,)
    bool, the ball visible. A segment is drawn only between two visible frames,
    so the line does not run across what hides the ball. Coloured by the same
    ramp as the copies; antialiased, about 2 px wide at 720p.
    """
    import cv2

    H, W = canvas.shape[:2]
    thickness = max(1, round(min(H, W) / 360))
    scale = 16  # cv2 draws at 1/16 px with shift=4
    span = max(last - first, 1)
    segments = []
    for i in range(first, last):
        if not (seen[i] and seen[i + 1] and np.isfinite(uv[i:i + 2]).all()):
            continue
        p0, p1 = (tuple(int(round(c * scale)) for c in uv[j]) for j in (i, i + 1))
        color = tuple(float(c) for c in 255.0 * warm_to_cool((i + 0.5 - first) / span))
        segments.append((p0, p1, color))
    if not segments:
        return
    # Drawn and mixed inside the path's box only (a whole 4K frame in float64 is 200 MB): outside it no
    # line touches a pixel. The box is whole pixels, so the lines' 1/16 px coordinates shift exactly.
    ends = np.array([p for p0, p1, _ in segments for p in (p0, p1)], np.float64) / scale
    margin = thickness + 4
    x0, y0 = (max(0, int(np.floor(ends[:, k].min())) - margin) for k in (0, 1))
    x1 = min(W, int(np.ceil(ends[:, 0].max())) + margin + 1)
    y1 = min(H, int(np.ceil(ends[:, 1].max())) + margin + 1)
    if x0 >= x1 or y0 >= y1:
        return
    region = canvas[y0:y1, x0:x1]
    overlay = region.copy()
    # cv2 clips a line to the image it draws on: drawn on the region alone, a line the frame's edge
    # cuts would be cut at the region's edge too, which is the frame's edge there (the box stops
    # short of the frame only where no line comes within the margin).
    for p0, p1, color in segments:
        cv2.line(overlay, (p0[0] - x0 * scale, p0[1] - y0 * scale), (p1[0] - x0 * scale, p1[1] - y0 * scale),
                 color, thickness, cv2.LINE_AA, shift=4)
    changed = (overlay != region).any(axis=-1, keepdims=True)
    mixed = region * (1.0 - _PATH_OPACITY) + overlay * _PATH_OPACITY
    canvas[y0:y1, x0:x1] = np.where(changed, np.round(mixed), region).astype(np.uint8)


def strobe_image(plate: np.ndarray, balls: Sequence[BallCrop], shadows: Sequence[ShadowCrop] = (),
                 distance: np.ndarray | None = None, path_uv: np.ndarray | None = None, *, every: int = 0,
                 target: int = TARGET_COPIES, seen: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The strobe still of a shot.

    plate: (H, W, 3) uint8 sRGB photo. balls: per frame, the rendered ball crop
    (linear RGB, straight alpha). shadows: per frame, the shadow matte crop
    (1 = no shadow); missing or empty means no shadow. distance: (T,) metres
    from the camera to the ball's centre per frame, for the painting order
    (None: later copies on top). path_uv: (T, 2) pixel centres of the ball per
    frame; when given, a thin line along the path joins the copies, so the
    order reads even where the copies bunch up (None: no line).
    every / target: see ``strobe_indices``. seen: (T,) bool, the ball seen in
    each frame, when known without every frame's crop (a preview renders only
    the frames shown and leaves the others empty); None: a crop with any alpha.

    Returns ((H, W, 3) uint8 sRGB image, (n,) int frame indices shown). The
    copies are painted far to near, so a nearer copy hides a farther one as in
    a real multiple exposure; at equal distance the later copy is on top.
    """
    plate = np.asarray(plate)
    if plate.ndim != 3 or plate.shape[2] != 3 or plate.dtype != np.uint8:
        raise ValueError(f"plate must be (H, W, 3) uint8, got {plate.shape} {plate.dtype}")
    H, W = plate.shape[:2]
    if seen is None:
        coverage = np.array([float(b.rgba[..., 3].max()) if b.rgba.size else 0.0 for b in balls])
    else:
        coverage = np.asarray(seen, bool).astype(np.float64)
    shown = strobe_indices(coverage, every, target)
    canvas = plate.copy()
    if shown.size == 0:
        return canvas, shown

    for i in shown:
        if i < len(shadows):
            _darken(canvas, shadows[i], _SHADOW_STRENGTH)
    first, last = int(shown[0]), int(shown[-1])
    if path_uv is not None:
        _draw_path(canvas, np.asarray(path_uv, np.float64).reshape(-1, 2), coverage > 0, first, last)

    # Hue by time over the shown span, not over the whole shot: the first copy
    # is always the warmest and the last the coolest, whatever the span.
    colors = warm_to_cool((shown - first) / max(last - first, 1))
    if distance is None:
        order = np.arange(len(shown))
    else:
        d = np.asarray(distance, np.float64)[shown]
        order = np.lexsort((np.arange(len(shown)), -d))  # far first; ties keep time order
    for j in order:
        b = balls[shown[j]]
        win = b.window.clip(W, H)
        crop = _tint(b.rgba[win.slices(b.window)], colors[j])
        canvas[win.slices()] = over(canvas[win.slices()], crop)
    return canvas, shown
