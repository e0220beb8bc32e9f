"""The scene as the renderer sees it: one depth image aligned with the photo. Pure numpy.

The ball is hidden where the scene is nearer, and the shadow falls on the
visible scene surface; both need, per pixel of the photo, the depth of what the
photo shows there. That is exactly the depth map the scene was reconstructed
from (the pipeline passes it), or, for a caller with only a mesh, the mesh
rendered once to a depth image of the photo's size (``ball.py``).

Why not the scene mesh itself: the mesh is the depth map sampled every few
pixels (7 px at 720p under the default 40k-triangle budget) with the triangles
across occlusion edges cut away, so its silhouettes are staircases a grid cell
high and stand back from the true edge by up to a cell. Behind a chair leg the
ball would show through the notches. The depth map has the edge where the
photo has it, to the pixel.

Antialiasing against it (:meth:`SceneDepth.hidden`): at every supersample of
the ball, the four depth pixels around it each say "nearer than the ball here"
or not, and the share hidden is their bilinear blend. That puts the edge
half-way between a nearer and a farther pixel (on the photo's pixel boundary)
with a one-pixel ramp across it: no stair-steps a supersample wide along a
slanted edge, and no halo (the ball's colour is never mixed with anything; only
its coverage ramps).
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from ..camera import Intrinsics
from . import shadow
from .composite import Window

PROBE_SIDE = 480
"""Long side in pixels of the small copy the shadow window is found with."""


def supersample_positions(K: Intrinsics, win: Window, s: int) -> tuple[np.ndarray, np.ndarray]:
    """(w s,) u and (h s,) v photo-pixel coordinates of the supersamples of photo window ``win``.

    Sample i of pixel x sits at x - 0.5 + (i + 0.5) / s: the centres of an s x s grid over the pixel's area.
    """
    u = win.x0 - 0.5 + (np.arange(win.w * s) + 0.5) / s
    v = win.y0 - 0.5 + (np.arange(win.h * s) + 0.5) / s
    return u, v


@dataclass(frozen=True)
class SceneDepth:
    """A depth image of the scene seen by the photo's camera.

    z: (h, w) float32 metres along +z of the visible surface, 0 where there is
    none. K: its intrinsics: the photo's camera at any resolution (the
    processed copy's, when the photo was downscaled for the depth stage).
    """

    z: np.ndarray
    K: Intrinsics

    def __post_init__(self):
        if self.z.shape != (self.K.height, self.K.width):
            raise ValueError(f"scene depth {self.z.shape} does not match its intrinsics {self.K.height}x{self.K.width}")

    @classmethod
    def from_depth_map(cls, z: np.ndarray, valid: np.ndarray, K: Intrinsics, max_depth: float = np.inf) -> "SceneDepth":
        """From a DepthMap's z and valid mask (H, W): what is invalid, non-finite or beyond max_depth is no surface."""
        z = np.asarray(z, np.float32)
        ok = np.asarray(valid, bool) & np.isfinite(z) & (z > 0) & (z < max_depth)
        return cls(np.where(ok, z, 0.0).astype(np.float32), K)

    def _to_depth_pixels(self, K: Intrinsics, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Photo pixel coordinates (seen through K) -> this image's pixel coordinates, along the same rays."""
        Kd = self.K
        return Kd.fx * (u - K.cx) / K.fx + Kd.cx, Kd.fy * (v - K.cy) / K.fy + Kd.cy

    def sample(self, K: Intrinsics, win: Window, s: int = 1) -> np.ndarray:
        """(h s, w s) float32 depth at the supersamples of photo window ``win`` (nearest pixel; 0 = none)."""
        u, v = supersample_positions(K, win, s)
        ud, vd = self._to_depth_pixels(K, u, v)
        cols = np.clip(np.round(ud).astype(np.int64), 0, self.K.width - 1)
        rows = np.clip(np.round(vd).astype(np.int64), 0, self.K.height - 1)
        out = self.z[np.ix_(rows, cols)]
        outside = (((ud < -0.5) | (ud > self.K.width - 0.5))[None, :]
                   | ((vd < -0.5) | (vd > self.K.height - 0.5))[:, None])
        return np.where(outside, 0.0, out).astype(np.float32)

    def hidden(self, K: Intrinsics, win: Window, s: int, ball_z: np.ndarray, eps: np.ndarray | float) -> np.ndarray:
        """(h s, w s) share in [0, 1] of each ball supersample that the scene hides.

        ball_z: (h s, w s) metres of the ball's surface at the supersamples of
        photo window ``win``; eps: metres (scalar or per sample) the scene must
        be nearer by to count (depth noise, the mesh's chords). See the module
        doc for the bilinear vote.
        """
        u, v = supersample_positions(K, win, s)
        ud, vd = self._to_depth_pixels(K, u, v)
        c0 = np.floor(ud).astype(np.int64)
        r0 = np.floor(vd).astype(np.int64)
        fx = (ud - c0).astype(np.float32)[None, :]
        fy = (vd - r0).astype(np.float32)[:, None]
        W, H = self.K.width, self.K.height
        limit = np.asarray(ball_z, np.float32) - np.asarray(eps, np.float32)
        out = np.zeros(limit.shape, np.float32)
        for dr, wy in ((0, 1.0 - fy), (1, fy)):
            rows = np.clip(r0 + dr, 0, H - 1)
            for dc, wx in ((0, 1.0 - fx), (1, fx)):
                cols = np.clip(c0 + dc, 0, W - 1)
                z = self.z[np.ix_(rows, cols)]
                out += (wy * wx) * ((z > 0) & (z < limit))
        return out

    def receivers(self, K: Intrinsics, win: Window) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``shadow.receivers`` of this depth at photo window ``win`` seen through K (one sample a pixel):
        the same bits, from tiles kept per K, so a pixel shared by the windows of many frames is done once."""
        cache = self._receivers.get(K)
        if cache is None:
            cache = self._receivers[K] = shadow.Receivers(lambda w: self.sample(K, w, 1), K)
        return cache.window(win)

    @functools.cached_property
    def _receivers(self) -> dict:
        return {}

    @functools.cached_property
    def probe(self) -> "SceneDepth":
        """A copy at most PROBE_SIDE pixels on its long side (every k-th pixel; cached), for ray marching."""
        step = max(1, math.ceil(max(self.K.width, self.K.height) / PROBE_SIDE))
        if step == 1:
            return self
        off = step // 2
        z = np.ascontiguousarray(self.z[off::step, off::step])
        Kd = self.K
        Kp = Intrinsics(Kd.fx / step, Kd.fy / step, (Kd.cx - off) / step, (Kd.cy - off) / step,
                        z.shape[1], z.shape[0], Kd.source)
        return SceneDepth(z, Kp)
