"""The depth network at inference, in NumPy and OpenCV: a shot estimates depth without importing torch.

``net.DepthNet`` is small (about a million weights) and runs on a 128-pixel input, so its forward
pass is a few dozen float32 matrix products. Importing torch costs more than the pass itself (about
2 s of a cold shot on two cores), so the product runs the network here; training, the evaluation's
encoder and the tests keep the torch module of ``net``, and ``tests/test_depth_net.py`` holds the two
within float32 rounding.

The layers, as ``net.DepthNet`` builds them: every convolution is followed by an eval-mode batch norm,
which is folded into the convolution's weights and bias when the weights are read. Feature maps are
(H, W, C) float32, so a 3x3 convolution is one matrix product over the nine shifted copies of its
padded input. Bilinear upsampling uses OpenCV's, which samples at pixel centres as PyTorch does
with ``align_corners=False``.
"""
from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from .. import weights
from ..errors import InputError

BN_EPS = 1e-5  # torch.nn.BatchNorm2d's default
# fx / width of a 60 degree horizontal field of view: the data set's default camera (as net.py).
CANONICAL_FX_NORM = 0.5 / math.tan(math.radians(30.0))
STRIDE = 32


class Conv:
    """A convolution with its batch norm folded in: (H, W, Cin) -> (H', W', Cout)."""

    def __init__(self, w: np.ndarray, b: np.ndarray, stride: int = 1, relu6: bool = True):
        cout, cin, kh, kw = w.shape
        self.k, self.stride, self.relu6 = kh, stride, relu6
        # (Cout, Cin, kh, kw) -> (kh * kw * Cin, Cout), rows in the order the shifted copies are stacked.
        self.w = np.ascontiguousarray(w.transpose(2, 3, 1, 0).reshape(kh * kw * cin, cout), np.float32)
        self.b = b.astype(np.float32)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        H, W, C = x.shape
        k, s = self.k, self.stride
        if k == 1:
            y = x[::s, ::s].reshape(-1, C) @ self.w
            ho, wo = (H - 1) // s + 1, (W - 1) // s + 1
        else:
            p = k // 2
            xp = np.pad(x, ((p, p), (p, p), (0, 0)))
            ho, wo = (H + 2 * p - k) // s + 1, (W + 2 * p - k) // s + 1
            cols = np.concatenate([xp[dy:dy + s * (ho - 1) + 1:s, dx:dx + s * (wo - 1) + 1:s]
                                   for dy in range(k) for dx in range(k)], axis=2)
            y = cols.reshape(ho * wo, k * k * C) @ self.w
        y += self.b
        if self.relu6:
            np.clip(y, 0.0, 6.0, out=y)
        return y.reshape(ho, wo, -1)


def _conv_bn(t: dict, prefix: str, stride: int = 1, relu6: bool = True) -> Conv:
    """``net._conv_bn`` at ``prefix`` (``prefix.0`` the convolution, ``prefix.1`` the batch norm)."""
    w = t[f"{prefix}.0.weight"].astype(np.float64)
    gamma, beta = t[f"{prefix}.1.weight"].astype(np.float64), t[f"{prefix}.1.bias"].astype(np.float64)
    mean, var = t[f"{prefix}.1.running_mean"].astype(np.float64), t[f"{prefix}.1.running_var"].astype(np.float64)
    scale = gamma / np.sqrt(var + BN_EPS)
    return Conv(w * scale[:, None, None, None], beta - mean * scale, stride, relu6)


def _upsample(x: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(h, w, C) -> (H, W, C) bilinear, pixel centres aligned (``F.interpolate(align_corners=False)``)."""
    H, W = size
    if x.shape[:2] == (H, W):
        return x
    y = cv2.resize(x, (W, H), interpolation=cv2.INTER_LINEAR)
    return y.reshape(H, W, -1)


class DepthNetNumpy:
    """``net.DepthNet``'s forward pass from its weights: (H, W, 3) sRGB in [0, 1] -> depth, encoding."""

    def __init__(self, tensors: dict[str, np.ndarray], cfg: dict):
        try:
            widths, repeats = list(cfg["widths"]), list(cfg["repeats"])
            self.min_depth, self.max_depth = float(cfg["min_depth"]), float(cfg["max_depth"])
            self.input_long_side = int(cfg["input_long_side"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"net_config incomplete ({exc})") from None
        self.mean = tensors["mean"].reshape(3).astype(np.float32)
        self.std = tensors["std"].reshape(3).astype(np.float32)
        self.stem = _conv_bn(tensors, "stem", 2)
        self.stages = []
        for i, n in enumerate(repeats):
            down = _conv_bn(tensors, f"stages.{i}.0", 2)
            blocks = [(_conv_bn(tensors, f"stages.{i}.{j}.body.0"),
                       _conv_bn(tensors, f"stages.{i}.{j}.body.1", relu6=False)) for j in range(1, n + 1)]
            self.stages.append((down, blocks))
        self.bottleneck = _conv_bn(tensors, "bottleneck")
        self.decoder = [(_conv_bn(tensors, f"decoder.{k}.fuse.0"), _conv_bn(tensors, f"decoder.{k}.fuse.1"))
                        for k in range(len(widths) - 1)]
        self.head = Conv(tensors["head.weight"], tensors["head.bias"], relu6=False)
        self.encoding_size = widths[-1]

    def __call__(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(H, W, 3) float32 in [0, 1], H and W multiples of 32 -> (depth (H, W) canonical m, encoding (C,))."""
        x = (x - self.mean) / self.std
        skips = [self.stem(x)]
        for down, blocks in self.stages:
            y = down(skips[-1])
            for a, b in blocks:
                y = np.clip(y + b(a(y)), 0.0, 6.0)
            skips.append(y)
        y = self.bottleneck(skips[-1])
        for (fuse0, fuse1), skip in zip(self.decoder, reversed(skips[:-1])):
            y = _upsample(y, skip.shape[:2])
            y = fuse1(fuse0(np.concatenate([y, skip], axis=2)))
        y = _upsample(self.head(y), x.shape[:2])[..., 0]
        lo, hi = math.log(self.min_depth), math.log(self.max_depth)
        depth = np.exp(lo + (hi - lo) / (1.0 + np.exp(-y))).astype(np.float32)
        return depth, skips[-1].mean(axis=(0, 1), dtype=np.float32)


def network_input(rgb: np.ndarray, long_side: int) -> tuple[np.ndarray, tuple[int, int]]:
    """(H, W, 3) uint8 -> (h', w', 3) float32 in [0, 1], resized to ``long_side`` and padded to STRIDE,
    as ``net.network_input`` (which gives the same pixels as a torch tensor). Returns the (h, w) of
    the resized image inside the padding too."""
    H, W = rgb.shape[:2]
    if min(H, W) < 2:
        raise ValueError(f"a {W}x{H} image is too small for depth estimation")
    s = long_side / max(H, W)
    h, w = max(2, round(H * s)), max(2, round(W * s))
    small = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    ph, pw = -h % STRIDE, -w % STRIDE
    # Reflect padding keeps image statistics at the border; needs the pad smaller than the side.
    mode = "reflect" if ph < h and pw < w else "edge"
    small = np.pad(small, ((0, ph), (0, pw), (0, 0)), mode=mode)
    return small.astype(np.float32) / np.float32(255.0), (h, w)


def predict(net: DepthNetNumpy, rgb: np.ndarray, fx: float) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) uint8 photo with horizontal focal length ``fx`` px -> (depth (H, W) float32 m, encoding (C,)),
    as ``net.predict``."""
    H, W = rgb.shape[:2]
    x, (h, w) = network_input(rgb, net.input_long_side)
    depth, enc = net(x)
    d = cv2.resize(np.ascontiguousarray(depth[:h, :w]), (W, H), interpolation=cv2.INTER_LINEAR)
    d *= (fx / W) / CANONICAL_FX_NORM  # canonical camera -> this photo's camera
    return d.astype(np.float32), enc


def load(path: str | Path) -> DepthNetNumpy:
    """The network of ``path`` (safetensors) and its card, for inference."""
    path = Path(path)
    tensors = weights.load_safetensors(path, numpy=True)
    card = weights.read_card(path.name, path.parent)
    try:
        return DepthNetNumpy(tensors, card["net_config"])
    except (KeyError, ValueError, TypeError) as exc:
        raise InputError(f"depth weights that do not match their card ({exc})", path=path) from None
