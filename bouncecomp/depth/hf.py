"""The ``hf`` depth backend: any transformers depth-estimation model.

``--depth-model`` names a local folder (or a hub id, where a hub is reachable)
holding a model that ``AutoModelForDepthEstimation`` loads: Depth Anything,
DPT / MiDaS, GLPN, ZoeDepth, Depth Pro, ... The prediction is resized to the
photo with the model's own post-processing when it has one.

Metres, by one of two rules:

- **metric** models -- the config says ``depth_estimation_type == "metric"``
  (Depth Anything's metric variants), or the architecture predicts metres by
  design (GLPN, ZoeDepth, Depth Pro) -- are used as they come; kind "metric".
- **relative** models (most: Depth Anything, DPT/MiDaS) predict an
  inverse-depth (disparity) map d known only up to scale. We take
  ``z = c / d`` with ``c`` chosen so that the median depth of the photo's valid
  pixels is ``RELATIVE_MEDIAN_DEPTH`` = 3.0 m, a typical indoor distance;
  kind "relative". Pixels whose disparity is not finite or is below
  ``DISPARITY_FLOOR`` x the largest disparity (sky, windows, "infinitely" far)
  are invalid. These models' disparity is also up to an unknown shift, which
  this rule takes to be zero; the re-simulation's scale correction (H) exists
  for exactly this uncertainty.
"""
from __future__ import annotations

import inspect
from functools import lru_cache

import numpy as np

from ..camera import Intrinsics
from ..config import CameraSettings, DepthSettings
from ..errors import BackendUnavailable, InputError, ShotError
from .base import DepthMap, register
from .file import fill_invalid, valid_depth

RELATIVE_MEDIAN_DEPTH = 3.0
"""Metres: the median depth a relative model's photo is scaled to."""
DISPARITY_FLOOR = 0.01
"""Disparities below this fraction of the largest are "too far to tell" (caps depth at 100x the nearest)."""

# Architectures whose output is metres whatever their config says.
_METRIC_MODEL_TYPES = frozenset({"glpn", "zoedepth", "depth_pro"})


def is_metric_config(config) -> bool:
    """Whether a transformers model config predicts metres (see the module docstring)."""
    return (getattr(config, "depth_estimation_type", None) == "metric"
            or getattr(config, "model_type", None) in _METRIC_MODEL_TYPES)


def disparity_to_depth(disparity: np.ndarray,
                       median_depth: float = RELATIVE_MEDIAN_DEPTH) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) relative inverse depth -> ((H, W) float32 metres, (H, W) bool valid).

    ``z = c / d`` with ``c`` such that median(z[valid]) == median_depth.
    Raises ValueError when no pixel has a usable disparity.
    """
    d = np.asarray(disparity, dtype=np.float64)
    finite = np.isfinite(d)
    if not finite.any() or d[finite].max() <= 0:
        raise ValueError("the model predicted no positive disparity")
    valid = finite & (d > DISPARITY_FLOOR * d[finite].max())
    z = np.zeros_like(d)
    z[valid] = 1.0 / d[valid]
    z[valid] *= median_depth / np.median(z[valid])
    return fill_invalid(z, valid), valid


class HFDepth:
    """A loaded transformers depth model; build once, call ``estimate`` per photo."""

    name = "hf"

    def __init__(self, model: str):
        import torch
        from transformers import AutoImageProcessor, AutoModelForDepthEstimation

        self.model_id = model
        try:
            self.processor = AutoImageProcessor.from_pretrained(model)
            self.model = AutoModelForDepthEstimation.from_pretrained(model)
        except (OSError, ValueError, KeyError) as exc:
            reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise InputError(f"cannot load a transformers depth model ({reason})", path=model) from None
        self.device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
        self.model.to(self.device).eval()
        self.metric = is_metric_config(self.model.config)

    def predict(self, rgb: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 -> (H, W) float32: the model's raw prediction at the photo's size."""
        import torch
        from PIL import Image

        height, width = rgb.shape[:2]
        # A PIL image, so the processor never has to guess which axis holds the channels.
        inputs = self.processor(images=Image.fromarray(np.ascontiguousarray(rgb)), return_tensors="pt").to(self.device)
        with torch.inference_mode():
            outputs = self.model(**inputs)
        post = getattr(self.processor, "post_process_depth_estimation", None)
        if post is not None:
            kwargs = {"target_sizes": [(height, width)]}
            if "source_sizes" in inspect.signature(post).parameters:  # ZoeDepth removes its padding
                kwargs["source_sizes"] = [(height, width)]
            pred = post(outputs, **kwargs)[0]["predicted_depth"]
        else:  # transformers too old for post-processing: plain bilinear, which cannot overshoot below zero
            pred = torch.nn.functional.interpolate(outputs.predicted_depth[:, None], size=(height, width),
                                                   mode="bilinear", align_corners=False)[0, 0]
        return pred.detach().float().cpu().numpy().reshape(height, width)

    def estimate(self, rgb: np.ndarray, K: Intrinsics, camera: CameraSettings) -> DepthMap:
        """(H, W, 3) uint8 -> DepthMap (H, W) in metres by the module docstring's rule."""
        pred = self.predict(rgb)
        if self.metric:
            valid = valid_depth(pred)
            if not valid.any():
                raise ShotError("the depth model predicted no positive depth", path=self.model_id)
            return DepthMap(z=fill_invalid(pred, valid), valid=valid, kind="metric",
                            source=f"hf:{self.model_id} (metric)")
        try:
            z, valid = disparity_to_depth(pred)
        except ValueError as exc:
            raise ShotError(str(exc), path=self.model_id) from None
        return DepthMap(z=z, valid=valid, kind="relative",
                        source=f"hf:{self.model_id} (relative disparity d; z = c/d, c sets the median "
                               f"depth to {RELATIVE_MEDIAN_DEPTH:g} m)")


@register("hf")
def make_hf_backend(settings: DepthSettings) -> HFDepth:
    if not settings.model:
        raise InputError("--depth-model is required for the hf backend")
    try:
        import transformers  # noqa: F401
    except ImportError:
        raise BackendUnavailable("the hf depth backend", "pip install 'bouncecomp[hf]'") from None
    return _loaded(settings.model)


@lru_cache(maxsize=2)
def _loaded(model: str) -> HFDepth:
    # Loaded once per process and reused for every photo (batch workers included); a failed load
    # raises and is not cached.
    return HFDepth(model)
