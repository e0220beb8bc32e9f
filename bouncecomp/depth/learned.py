"""The ``learned`` depth backend: the project's own network, trained on ProcRooms.

Weights ship as ``models/depth_net.safetensors`` with the card
``models/depth_net.json`` (architecture, training data, metrics, how to
reproduce). ``auto`` resolves to this backend when they are present. A shot runs the
network in NumPy (``infer.py``: no torch to import); ``LearnedDepth.net`` is the torch
module, for the evaluation's encoder and the tools that need gradients or batches.
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from .. import weights
from ..camera import Intrinsics
from ..config import CameraSettings, DepthSettings
from ..errors import BackendUnavailable, InputError
from .base import DepthBackend, DepthMap, register

WEIGHTS_NAME = "depth_net.safetensors"


def weights_path() -> Path:
    return weights.models_dir() / WEIGHTS_NAME


def weights_available() -> bool:
    """True when ``models/depth_net.safetensors`` is shipped."""
    return weights_path().is_file()


@lru_cache(maxsize=2)
def _load(path: str):
    # Loaded once per process and reused for every photo (batch workers included).
    from .infer import load

    return load(path)


@lru_cache(maxsize=2)
def _load_torch(path: str):
    from .net import load_weights

    return load_weights(path)


class LearnedDepth:
    """The shipped depth network as a backend; also gives the image encoding for re-simulation."""

    name = "learned"

    def __init__(self, path: Path | str):
        self.path = Path(path)
        self.numpy_net = _load(str(path))

    @property
    def net(self):
        """The torch ``DepthNet`` of the same weights (imports torch)."""
        return _load_torch(str(self.path))

    def estimate(self, rgb: np.ndarray, K: Intrinsics, camera: CameraSettings) -> DepthMap:
        return self.estimate_with_encoding(rgb, K, camera)[0]

    def estimate_with_encoding(self, rgb: np.ndarray, K: Intrinsics,
                               camera: CameraSettings) -> tuple[DepthMap, np.ndarray]:
        """The depth map and the image encoding, from one pass of the network."""
        z, encoding = self.predict(rgb, K)
        return DepthMap(z, np.ones(z.shape, bool), "metric", f"learned:{self.path.name}"), encoding

    def predict(self, rgb: np.ndarray, K: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
        """-> (depth (H, W) float32 metres, image encoding (C,) float32)."""
        from .infer import predict

        if min(rgb.shape[:2]) < 2:
            raise InputError(f"a {rgb.shape[1]}x{rgb.shape[0]} image is too small for the depth network")
        return predict(self.numpy_net, rgb, K.fx)


@register("learned")
def make_learned_backend(settings: DepthSettings) -> DepthBackend:
    if not weights_available():
        raise BackendUnavailable("the learned depth network",
                                 f"its weights models/{WEIGHTS_NAME} are not shipped yet; "
                                 "use --depth-backend prior or file")
    return LearnedDepth(weights_path())
