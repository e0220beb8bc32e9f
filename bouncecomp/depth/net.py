"""The project's depth network: a compact residual encoder with a U-Net decoder.

Plain 3x3 convolutions rather than MobileNet's depthwise ones: on a laptop CPU
the depthwise blocks' memory traffic at high resolution costs more than the
FLOPs they save (in a quick measurement on a 2-core machine, a MobileNetV2-style
variant with fewer parameters took many times longer per training step).

One backbone, used twice: the decoder predicts depth, and the encoder's pooled
bottleneck features are the image encoding the re-simulation networks consume
(the paper used an ImageNet Inception-ResNet, which cannot be had offline).

Depth is predicted for a *canonical camera*: metric depth from one image is
only defined up to the focal length (the same picture taken with a longer lens
shows things farther away), so targets are scaled to a camera with horizontal
focal length CANONICAL_FX_NORM x width, and predictions are scaled back with
the photo's own intrinsics.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .. import weights
from ..errors import InputError
# The canonical camera and the input stride are shared with the NumPy forward pass (infer.py).
from .infer import CANONICAL_FX_NORM, STRIDE  # noqa: F401


@dataclass(frozen=True)
class DepthNetConfig:
    """Architecture and input settings, stored in the weights' card so they load back exactly."""

    widths: tuple[int, ...] = (16, 32, 48, 96, 160)
    """Channels of the stem and of the four stride-2 stages."""
    repeats: tuple[int, ...] = (1, 1, 1, 1)
    """Residual blocks per stage after its stride-2 convolution."""
    decoder_width: int = 32
    """Channels of every decoder level."""
    min_depth: float = 0.1
    max_depth: float = 25.0
    """Output range in metres (canonical camera); the head is a sigmoid in log depth."""
    input_long_side: int = 128
    """Photos are resized so their long side is this before the network (then padded to STRIDE).
    It must match the training crop: a CNN is not scale-invariant, and at twice the training
    scale this network's AbsRel on ProcRooms more than doubled (0.14 -> 0.34)."""

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> "DepthNetConfig":
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def _conv_bn(cin, cout, k=3, s=1, groups=1, act=True):
    layers = [nn.Conv2d(cin, cout, k, s, k // 2, groups=groups, bias=False), nn.BatchNorm2d(cout)]
    if act:
        layers.append(nn.ReLU6(inplace=True))
    return nn.Sequential(*layers)


class ResidualBlock(nn.Module):
    """Two 3x3 convolutions with an identity shortcut (ResNet's basic block)."""

    def __init__(self, c: int):
        super().__init__()
        self.body = nn.Sequential(_conv_bn(c, c, 3), _conv_bn(c, c, 3, act=False))

    def forward(self, x):
        return F.relu6(x + self.body(x))


class DecoderBlock(nn.Module):
    """Upsample x2, concatenate the skip, two 3x3 convolutions."""

    def __init__(self, cin: int, cskip: int, cout: int):
        super().__init__()
        self.fuse = nn.Sequential(_conv_bn(cin + cskip, cout, 3), _conv_bn(cout, cout, 3))

    def forward(self, x, skip):
        x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
        return self.fuse(torch.cat([x, skip], 1))


class DepthNet(nn.Module):
    """(B, 3, H, W) sRGB in [0, 1], H and W multiples of 32 -> canonical depth (B, 1, H, W) metres."""

    def __init__(self, cfg: DepthNetConfig = DepthNetConfig()):
        super().__init__()
        self.cfg = cfg
        w = cfg.widths
        self.stem = _conv_bn(3, w[0], 3, 2)
        self.stages = nn.ModuleList()
        for i, n in enumerate(cfg.repeats):
            blocks = [_conv_bn(w[i], w[i + 1], 3, 2)] + [ResidualBlock(w[i + 1]) for _ in range(n)]
            self.stages.append(nn.Sequential(*blocks))
        d = cfg.decoder_width
        self.bottleneck = _conv_bn(w[-1], d, 1)
        self.decoder = nn.ModuleList([DecoderBlock(d, w[i], d) for i in range(len(w) - 2, -1, -1)])
        self.head = nn.Conv2d(d, 1, 3, padding=1)
        self.register_buffer("mean", torch.tensor([0.45, 0.42, 0.38]).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor([0.25, 0.25, 0.25]).view(1, 3, 1, 1))

    @property
    def encoding_size(self) -> int:
        """Length of the pooled image encoding."""
        return self.cfg.widths[-1]

    def _encode(self, x):
        x = (x - self.mean) / self.std
        skips = [self.stem(x)]
        for stage in self.stages:
            skips.append(stage(skips[-1]))
        return skips

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) -> (B, encoding_size): global-average-pooled bottleneck features."""
        return self._encode(x)[-1].mean(dim=(2, 3))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """-> (depth (B, 1, H, W) canonical metres, encoding (B, encoding_size))."""
        skips = self._encode(x)
        y = self.bottleneck(skips[-1])
        for block, skip in zip(self.decoder, reversed(skips[:-1])):
            y = block(y, skip)
        y = F.interpolate(self.head(y), size=x.shape[-2:], mode="bilinear", align_corners=False)
        lo, hi = math.log(self.cfg.min_depth), math.log(self.cfg.max_depth)
        depth = torch.exp(lo + (hi - lo) * torch.sigmoid(y))
        return depth, skips[-1].mean(dim=(2, 3))


def parameter_count(net: nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())


def network_input(rgb: np.ndarray, long_side: int) -> tuple[torch.Tensor, tuple[int, int]]:
    """(H, W, 3) uint8 -> (1, 3, h', w') float tensor resized to ``long_side`` and padded to STRIDE.

    Returns the tensor and the (h, w) of the resized image inside the padding.
    """
    from .infer import network_input as padded

    x, hw = padded(rgb, long_side)
    return torch.from_numpy(x).permute(2, 0, 1)[None].contiguous(), hw


@torch.no_grad()
def predict(net: DepthNet, rgb: np.ndarray, fx: float) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) uint8 photo with horizontal focal length ``fx`` px -> (depth (H, W) float32 m, encoding (C,)).

    Runs at any aspect ratio: resized to the network's long side, padded, and the
    prediction cropped and resized back to the photo.
    """
    import cv2

    net.eval()
    H, W = rgb.shape[:2]
    x, (h, w) = network_input(rgb, net.cfg.input_long_side)
    depth, enc = net(x)
    d = depth[0, 0, :h, :w].numpy()
    d = cv2.resize(d, (W, H), interpolation=cv2.INTER_LINEAR)
    d *= (fx / W) / CANONICAL_FX_NORM  # canonical camera -> this photo's camera
    return d.astype(np.float32), enc[0].numpy()


def save_weights(net: DepthNet, path: str | Path, card: dict) -> Path:
    """The weights as safetensors plus the JSON card beside them (config needed to rebuild the net)."""
    path = Path(path)
    card = dict(card, net_config=net.cfg.to_dict(), parameters=parameter_count(net))
    weights.save_safetensors(net.state_dict(), path, metadata={"net_config": net.cfg.to_dict()})
    weights.write_card(card, path.name, path.parent)
    return path


def load_weights(path: str | Path) -> DepthNet:
    """Rebuild a DepthNet from safetensors weights and their card."""
    path = Path(path)
    tensors = weights.load_safetensors(path)
    card = weights.read_card(path.name, path.parent)
    try:
        cfg = DepthNetConfig.from_dict(card["net_config"])
    except (KeyError, ValueError, TypeError) as exc:
        raise InputError(f"model card without a usable net_config ({exc})",
                         path=weights.card_path(path.name, path.parent)) from None
    net = DepthNet(cfg)
    net.load_state_dict(tensors)
    net.eval()
    return net
