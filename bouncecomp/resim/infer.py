"""G and H at inference, in NumPy: a shot runs the re-simulation networks without importing torch.

They are small MLPs (``nets.mlp``: linear layers with LeakyReLU(0.2) between them), so the forward
pass is a few float32 matrix products. Training and the baselines keep the torch modules of ``nets``;
this module reads the same safetensors files and computes what ``nets.TrajectoryUpdate`` and
``nets.DepthCorrection`` compute (tests/test_resim.py holds the two within float32 rounding). A
second throw into a cached scene then needs no torch at all: torch's import alone is about 1.5 s of
a cold shot on two cores.
"""
from __future__ import annotations

import numpy as np

from .clip import DEPTH_STATS, T

LEAK = np.float32(0.2)


class MLP:
    """``nets.mlp`` as weights: (W, b) per linear layer, LeakyReLU between."""

    def __init__(self, tensors: dict[str, np.ndarray], prefix: str):
        idx = sorted({int(k[len(prefix):].split(".")[0]) for k in tensors if k.startswith(prefix)})
        if not idx:
            raise KeyError(f"no layers named {prefix}*")
        self.layers = [(np.ascontiguousarray(tensors[f"{prefix}{i}.weight"].T, np.float32),
                        tensors[f"{prefix}{i}.bias"].astype(np.float32)) for i in idx]

    @property
    def in_features(self) -> int:
        return self.layers[0][0].shape[0]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        for k, (w, b) in enumerate(self.layers):
            x = x @ w + b
            if k < len(self.layers) - 1:
                x = np.where(x >= 0, x, x * LEAK)
        return x


def _relative(x: np.ndarray) -> np.ndarray:
    """(T, 3) -> (T * 3,) float32: positions relative to the first state, as ``nets.relative``."""
    return (x - x[:1]).reshape(-1)


class TrajectoryUpdate:
    """G_z(I, X) of ``nets.TrajectoryUpdate`` (3D, with noise) for one clip."""

    def __init__(self, tensors: dict[str, np.ndarray]):
        self.encode, self.decode = MLP(tensors, "encode."), MLP(tensors, "decode.")
        # ResimConfig.g_sees_start, read off the first layer's width: the shape and z, and the start with it.
        self.sees_start = self.encode.in_features == T * 3 + 4
        if not (self.sees_start or self.encode.in_features == T * 3 + 1):
            raise KeyError(f"G's first layer takes {self.encode.in_features} numbers, not {T * 3 + 1} or {T * 3 + 4}")

    def __call__(self, image: np.ndarray, x: np.ndarray, z: float) -> np.ndarray:
        """image (C,), x (T, 3), z ~ N(0, 1) -> X' (T, 3), all float32."""
        x = np.asarray(x, np.float32)
        h = self.encode(np.concatenate([_relative(x), np.float32([z])] + ([x[0]] if self.sees_start else [])))
        delta = self.decode(np.concatenate([h, np.asarray(image, np.float32)])).reshape(T, 3)
        return x + (delta - delta[:1])  # the start state is known: never move it


class DepthCorrection:
    """H(I, Z0, X0) of ``nets.DepthCorrection`` for one clip: -> (Z_min, Z_max) in metres."""

    def __init__(self, tensors: dict[str, np.ndarray]):
        self.net = MLP(tensors, "net.")

    def __call__(self, image: np.ndarray, depth_stats: np.ndarray, g_x0: np.ndarray) -> tuple[float, float]:
        g_x0 = np.asarray(g_x0, np.float32)
        out = self.net(np.concatenate([np.asarray(image, np.float32), np.asarray(depth_stats, np.float32),
                                       _relative(g_x0), g_x0[0]]))
        lo = depth_stats[-2] + out[0]
        hi = max(depth_stats[-1] + out[1], lo + np.float32(1e-3))
        return float(np.exp(np.float32(lo))), float(np.exp(np.float32(hi)))


class MeanTrajectoryUpdate:
    """G of several training runs alike but for their seed: the mean of their outputs for one z."""

    def __init__(self, members: list[TrajectoryUpdate]):
        self.members = members

    def __call__(self, image: np.ndarray, x: np.ndarray, z: float) -> np.ndarray:
        return np.mean([g(image, x, z) for g in self.members], axis=0, dtype=np.float32)


class MeanDepthCorrection:
    """H of several training runs: the geometric mean of their (Z_min, Z_max), H's outputs being log depths."""

    def __init__(self, members: list[DepthCorrection]):
        self.members = members

    def __call__(self, image: np.ndarray, depth_stats: np.ndarray, g_x0: np.ndarray) -> tuple[float, float]:
        lo, hi = np.log([h(image, depth_stats, g_x0) for h in self.members]).mean(axis=0)
        return float(np.exp(lo)), float(np.exp(hi))


def depth_statistics(z: np.ndarray) -> np.ndarray:
    """(N,) valid depths in metres -> (DEPTH_STATS,) float32, as ``nets.depth_statistics``."""
    lz = np.log(np.maximum(np.asarray(z, np.float32), np.float32(1e-3)))
    q = np.quantile(lz, np.linspace(0.02, 0.98, DEPTH_STATS - 2, dtype=np.float32))
    return np.concatenate([q, [lz.min(), lz.max()]]).astype(np.float32)
