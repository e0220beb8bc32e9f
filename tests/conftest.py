"""Shared synthetic scenes with known answers."""
from __future__ import annotations

import signal
from pathlib import Path

import numpy as np
import pytest

from bouncecomp.camera import Intrinsics, pixel_grid

REPO = Path(__file__).resolve().parent.parent


def default_sigint() -> None:
    """``preexec_fn`` for a child a test presses Ctrl-C on: SIGINT does what it does in a terminal. A test
    run started in the background by a shell (``cmd &``, a backgrounded ``make``) ignores SIGINT, a child
    inherits that, and Python then never raises KeyboardInterrupt in it."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def real_nyu_dir() -> Path | None:
    """The real NYU RGB-D samples that sit beside the repository (not shipped with it)."""
    for cand in (REPO.parent / "shared" / "data" / "real-nyu", REPO / "shared" / "data" / "real-nyu"):
        if (cand / "rgb_00000.jpg").is_file():
            return cand
    return None


def room_photo(path: Path) -> Path:
    """A 160x120 'room' photo at ``path``: a lit wall above a darker floor, with seeded sensor noise."""
    from PIL import Image

    rng = np.random.default_rng(0)
    img = np.zeros((120, 160, 3), np.uint8)
    img[:64] = (200, 190, 170)
    img[64:] = (120, 90, 60)
    Image.fromarray(np.clip(img + rng.normal(0, 6, img.shape), 0, 255).astype(np.uint8)).save(path)
    return path


def plane_depth(K: Intrinsics, normal, offset: float, far: float = 8.0) -> np.ndarray:
    """(H, W) z of the plane normal . x + offset = 0 seen from the origin, capped at ``far``.

    Pixels whose ray misses the plane (or hits it beyond ``far``) get ``far``: a back wall.
    """
    n = np.asarray(normal, dtype=np.float64)
    uv = pixel_grid(K)
    rays = np.stack([(uv[..., 0] - K.cx) / K.fx, (uv[..., 1] - K.cy) / K.fy, np.ones(uv.shape[:2])], -1)
    denom = rays @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(denom < -1e-9, -offset / denom, np.inf)
    return np.minimum(z, far).astype(np.float32)


@pytest.fixture
def small_K() -> Intrinsics:
    return Intrinsics.from_fov(320, 240, 60.0)


@pytest.fixture
def floor_depth(small_K):
    """A level camera 1.5 m above an infinite floor, a back wall at 8 m."""
    return plane_depth(small_K, (0.0, -1.0, 0.0), 1.5)


@pytest.fixture(scope="session", autouse=True)
def _private_scene_cache(tmp_path_factory):
    """No test, fixture or subprocess they start reads or writes the user's scene cache: it points at
    a folder of this session (``_own_scene_cache`` then gives each test its own)."""
    import os

    saved = {k: os.environ.get(k) for k in ("BOUNCECOMP_CACHE", "BOUNCECOMP_CACHE_SIZE")}
    os.environ["BOUNCECOMP_CACHE"] = str(tmp_path_factory.mktemp("scene-cache"))
    os.environ.pop("BOUNCECOMP_CACHE_SIZE", None)
    yield
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


@pytest.fixture(autouse=True)
def _own_scene_cache(_private_scene_cache, tmp_path_factory, monkeypatch):
    """Each test starts with an empty scene cache: a scene one test stored (perhaps with a stage
    monkeypatched) is never another test's. Within a test a second shot of a photo hits, as for a user."""
    monkeypatch.setenv("BOUNCECOMP_CACHE", str(tmp_path_factory.mktemp("scene-cache")))
    yield


@pytest.fixture(autouse=True)
def _quiet_gl(monkeypatch):
    # Tests must not depend on the developer's GL choice.
    monkeypatch.delenv("BOUNCECOMP_GL", raising=False)
    yield


@pytest.fixture(scope="module")
def gl():
    """Skip the GL tests, with the reason, when this machine has no offscreen platform."""
    from bouncecomp.errors import BackendUnavailable
    from bouncecomp.render import context

    try:
        context.get_renderer(8, 8)
    except BackendUnavailable as exc:
        pytest.skip(f"no offscreen GL platform: {exc}")
    return context.active_platform()
