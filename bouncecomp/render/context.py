"""The one place that chooses the offscreen GL platform and patches pyrender.

pyrender 0.1.45 is unmaintained; every workaround the product needs for it
lives here, each with the reason:

1. **The platform is fixed before OpenGL is imported.** PyOpenGL binds its
   function loader (EGL, OSMesa, GLX) when ``OpenGL`` is first imported, from
   the environment variable ``PYOPENGL_PLATFORM``; it cannot be switched later
   in the same process. So nothing in ``bouncecomp`` imports pyrender or OpenGL
   at module level: :func:`import_pyrender` sets the variable, then imports.
   Choice order: ``PYOPENGL_PLATFORM`` if the user set it, else
   ``BOUNCECOMP_GL``, else ``RenderSettings.platform``; "auto" means EGL if an
   EGL context can be made, else OSMesa. The choice is left in
   ``PYOPENGL_PLATFORM``, so child processes inherit it (``diagnose`` clears
   it for its probes).
2. **"auto" probes with ctypes, not PyOpenGL.** Trying EGL through PyOpenGL
   would commit the process to EGL even when it then fails. The probe loads
   libEGL / libOSMesa with ctypes and creates (and destroys) a real context the
   way pyrender will, so a machine with the library but no working driver
   (glvnd without a vendor, a GPU device node the container cannot open) falls
   through to OSMesa instead of failing at the first frame.
3. **EGL device.** pyrender opens EGL device ``EGL_DEVICE_ID`` (default 0).
   When that device cannot be initialised but another can (a listed GPU whose
   driver is not usable here, next to Mesa's software device), the probe sets
   ``EGL_DEVICE_ID`` to the first one that works, unless the user set it.
4. **NumPy 2 removed ``np.infty``**, which ``pyrender.Mesh.bounds`` uses; the
   alias is restored before pyrender is imported.
5. **PyOpenGL >= 3.1.7 is required.** pyrender pins 3.1.0, whose OSMesa binding
   lacks ``OSMesaCreateContextAttribs`` and whose EGL path fails with Mesa; the
   project installs pyrender ``--no-deps`` with a newer PyOpenGL. We check the
   installed version up front so the user gets the fix, not a ctypes error.
6. **OSMesa resizes without a new context.** pyrender's OSMesa platform has no
   framebuffer objects, so ``OffscreenRenderer.render`` destroys and re-creates
   the whole context (and recompiles every shader, ~0.5 s) whenever the size
   changes. OSMesa can rebind a context to a buffer of another size, so
   :func:`get_renderer` swaps the buffer in place.
7. **OSMesa has no RGBA read-back and no MSAA.** Without framebuffers pyrender
   reads the front buffer as RGB only, ignoring ``RenderFlags.RGBA``, and the
   default OSMesa buffer is single-sampled. Callers derive coverage from depth
   (see ``ball.py``); :func:`has_alpha` says which case applies.
8. **pyrender's colour output is gamma-2.2 encoded 8-bit**, not linear and not
   the sRGB curve: its fragment shader ends with ``pow(color, 1/2.2)``.
   :func:`decode_pyrender_rgb` inverts exactly that.
9. **Clean exit.** The cached renderer is deleted at interpreter exit while its
   libraries are still loaded; left to the garbage collector, EGL teardown can
   run after libEGL is unloaded.
10. **One renderer per process.** Two ``OffscreenRenderer`` objects on EGL share
    one display; when either is deleted it calls ``eglTerminate`` and the other
    fails with ``EGL_BAD_DISPLAY``. Use :func:`get_renderer`, never a second
    ``OffscreenRenderer``.
11. **Depth-only passes cull back faces regardless.** ``RenderFlags.DEPTH_ONLY``
    (and ``SEG``) ignore ``SKIP_CULL_FACES`` and ``doubleSided``, so a mesh of
    unknown winding is drawn with both windings: :func:`two_sided_faces`.
12. **Normal maps ignore the mesh's tangents.** The fragment shader tests
    ``HAS_TANGENTS``, which the renderer never defines, so it always builds its
    tangent frame from screen-space derivatives: T = dP/du orthogonalised
    against the interpolated normal, B = N x T. ``textures.py`` draws its normal
    maps in exactly that frame, and the ball's primitive carries no tangents.
    The normal texture is sampled as linear data (only base colour and
    emissive are decoded from sRGB).
13. **pyrender is imported without trimesh's package, FreeType and pyglet's viewer.**
    ``import pyrender`` imports all of trimesh (SciPy's spatial and sparse
    modules, and more: about 0.8 s of its 1.2-1.4 s on two cores) for one
    pure-NumPy module, ``trimesh.transformations``, and a few functions a shot
    never calls (``Mesh.from_trimesh``, ``Scene.bounds``); FreeType, for its
    text (0.1 s); and its windowed viewer, which imports pyglet (0.1 s).
    :func:`_import_lean` loads ``trimesh.transformations`` on its own and gives
    pyrender a stand-in for each of the two packages that imports the real one
    on first use, then takes the stand-ins out of ``sys.modules``: an ``import
    trimesh`` anywhere after gets the real package, and pyrender's own uses of
    either still work. The viewer is replaced by a class that says it is not
    there (we render offscreen).

The renderer is cached per process and is not thread-safe (a GL context is
current in one thread); render from one thread.
"""
from __future__ import annotations

import atexit
import ctypes
import ctypes.util
import importlib
import importlib.util
import json
import os
import subprocess
import sys
import types
from importlib import metadata
from typing import Any

import numpy as np

from ..errors import BackendUnavailable

PLATFORMS = ("egl", "osmesa")
"""The offscreen platforms we support, in the order "auto" tries them."""

HINTS = {
    "egl": "Install Mesa's EGL and software driver: `sudo apt-get install libegl1 libgl1-mesa-dri` "
           "(and PyOpenGL>=3.1.7), or use OSMesa with BOUNCECOMP_GL=osmesa.",
    "osmesa": "Install Mesa's off-screen library: `sudo apt-get install libosmesa6` "
              "(and PyOpenGL>=3.1.7), or use EGL with BOUNCECOMP_GL=egl.",
}
_PYOPENGL_HINT = ("pyrender pins PyOpenGL 3.1.0, which cannot make an offscreen context here: "
                  "`pip install 'PyOpenGL>=3.1.7'` and install pyrender with `pip install --no-deps pyrender`.")

_state: dict[str, Any] = {"platform": None, "renderer": None, "pyrender": None}


# ---------------------------------------------------------------------------
# Platform choice
# ---------------------------------------------------------------------------
def requested_platform(setting: str = "auto") -> str:
    """The platform the user asked for: PYOPENGL_PLATFORM > BOUNCECOMP_GL > ``setting``."""
    for var in ("PYOPENGL_PLATFORM", "BOUNCECOMP_GL"):
        value = os.environ.get(var, "").strip().lower()
        if value:
            return value
    return (setting or "auto").strip().lower()


def active_platform() -> str | None:
    """The platform this process committed to, or None before the first render."""
    return _state["platform"]


def has_alpha() -> bool:
    """Whether colour read-back includes alpha and multisampling (EGL yes, OSMesa no)."""
    return _state["platform"] == "egl"


def _check_pyopengl() -> None:
    try:
        version = metadata.version("PyOpenGL")
    except metadata.PackageNotFoundError:
        raise BackendUnavailable("PyOpenGL", "`pip install 'PyOpenGL>=3.1.7'`.") from None
    parts = tuple(int(p) for p in version.split(".")[:3] if p.isdigit())
    if parts < (3, 1, 7):
        raise BackendUnavailable(f"PyOpenGL {version}", _PYOPENGL_HINT)


def _resolve(setting: str) -> str:
    """Turn the request into "egl" or "osmesa", probing when it is "auto"."""
    want = requested_platform(setting)
    if want not in ("auto",) + PLATFORMS:
        raise BackendUnavailable(f"GL platform '{want}'",
                                 "Choose one of: auto, egl, osmesa (PYOPENGL_PLATFORM / BOUNCECOMP_GL / "
                                 "[render] platform).")
    if want != "auto":
        return want
    errors = {}
    for name in PLATFORMS:
        error = _probe_egl() if name == "egl" else _probe_osmesa()
        if error is None:
            return name
        errors[name] = error
    raise BackendUnavailable(
        "An offscreen OpenGL context",
        f"EGL failed ({errors['egl']}); OSMesa failed ({errors['osmesa']}). "
        f"{HINTS['egl']} Or: {HINTS['osmesa']} `bouncecomp doctor` tests each.")


def import_pyrender(setting: str = "auto"):
    """Commit this process to a GL platform and return the (patched) ``pyrender`` module.

    ``setting`` is ``RenderSettings.platform`` ("auto", "egl", "osmesa"); the
    environment overrides it. Raises BackendUnavailable with the fix when no
    platform works or when a different platform was already committed to.
    """
    if _state["pyrender"] is not None:
        want = requested_platform(setting)
        if want not in ("auto", _state["platform"]):
            raise BackendUnavailable(
                f"GL platform '{want}'",
                f"This process already renders with '{_state['platform']}' and a GL platform cannot be "
                "switched inside one process; start a new process (or set BOUNCECOMP_GL).")
        return _state["pyrender"]
    _check_pyopengl()
    platform = _resolve(setting)
    loaded = sys.modules.get("OpenGL")
    if loaded is not None and os.environ.get("PYOPENGL_PLATFORM", "").lower() != platform:
        raise BackendUnavailable(
            f"GL platform '{platform}'",
            "OpenGL was imported before bouncecomp chose a platform; set PYOPENGL_PLATFORM="
            f"{platform} before starting Python, or import bouncecomp.render first.")
    os.environ["PYOPENGL_PLATFORM"] = platform
    if not hasattr(np, "infty"):
        np.infty = np.inf  # workaround 4: pyrender.Mesh.bounds uses np.infty
    try:
        pyrender = _import_lean()
    except Exception as exc:  # noqa: BLE001 - ImportError or a ctypes failure in PyOpenGL's loader: both mean 'fix the install'
        raise BackendUnavailable(f"pyrender on {platform} ({type(exc).__name__}: {exc})", HINTS[platform]) from None
    _state["platform"], _state["pyrender"] = platform, pyrender
    return pyrender


DEFERRED = ("trimesh", "freetype")
"""Packages pyrender imports at its start and a shot never uses (workaround 13)."""


class _Deferred(types.ModuleType):
    """What pyrender holds as one of DEFERRED (workaround 13): the real package, imported on first use."""

    def __getattr__(self, name: str):
        real = self.__dict__.get("_real")
        if real is None:
            real = sys.modules.get(self.__name__)
            if real is None or real is self:
                _drop(self.__name__)
                real = importlib.import_module(self.__name__)
            self.__dict__["_real"] = real
        return getattr(real, name)


def _drop(package: str) -> None:
    """Take ``package`` and its submodules out of ``sys.modules``."""
    for name in [n for n in sys.modules if n == package or n.startswith(package + ".")]:
        del sys.modules[name]


class _NoViewer:
    """pyrender's windowed viewer, which bouncecomp does not load (workaround 13)."""

    def __init__(self, *args, **kwargs):
        raise RuntimeError("pyrender's viewer is not loaded by bouncecomp, which renders offscreen")


class _SceneGraph:
    """The directed graph pyrender's Scene keeps its nodes in (each node's one edge points at its parent),
    with the four methods it calls: what pyrender gets instead of networkx, whose import (0.1 s, every
    algorithm it has) bought a dict of dicts (workaround 13)."""

    def __init__(self):
        self._succ: dict = {}
        self._pred: dict = {}

    def add_node(self, node) -> None:
        self._succ.setdefault(node, {})
        self._pred.setdefault(node, {})

    def add_edge(self, u, v) -> None:
        self.add_node(u)
        self.add_node(v)
        self._succ[u][v] = None
        self._pred[v][u] = None

    def neighbors(self, node):
        return iter(self._succ[node])

    def remove_node(self, node) -> None:
        for v in self._succ.pop(node):
            del self._pred[v][node]
        for u in self._pred.pop(node):
            del self._succ[u][node]


def _shortest_path(graph: _SceneGraph, source, target) -> list:
    """The fewest-edges path from ``source`` to ``target`` along the edges' direction (breadth first)."""
    came_from = {source: None}
    frontier = [source]
    while frontier and target not in came_from:
        step = []
        for node in frontier:
            for nxt in graph.neighbors(node):
                if nxt not in came_from:
                    came_from[nxt] = node
                    step.append(nxt)
        frontier = step
    if target not in came_from:
        raise ValueError(f"no path from {source!r} to {target!r} in the scene graph")
    path = [target]
    while path[-1] != source:
        path.append(came_from[path[-1]])
    return path[::-1]


def _lean_networkx() -> types.ModuleType:
    """The stand-in pyrender imports as networkx (workaround 13): the scene graph and its one path query."""
    module = types.ModuleType("networkx", "bouncecomp's stand-in for the part of networkx pyrender uses")
    module.DiGraph = _SceneGraph
    module.shortest_path = _shortest_path
    return module


def _import_lean():
    """``import pyrender`` without DEFERRED's packages, networkx or the viewer (workaround 13), where none
    is loaded yet."""
    if "pyrender" in sys.modules or any(name in sys.modules for name in (*DEFERRED, "networkx")):
        import pyrender
        return pyrender
    stand_ins = {name: _Deferred(name) for name in DEFERRED}
    stand_ins["networkx"] = _lean_networkx()
    spec = importlib.util.find_spec("trimesh")
    # Where trimesh.transformations, and the two small modules it imports, are found.
    stand_ins["trimesh"].__path__ = list(spec.submodule_search_locations) if spec is not None else []
    viewer = types.ModuleType("pyrender.viewer")
    viewer.Viewer = _NoViewer
    sys.modules.update(stand_ins)
    sys.modules.setdefault("pyrender.viewer", viewer)
    try:
        import pyrender
    finally:
        for name, stand_in in stand_ins.items():
            if sys.modules.get(name) is stand_in:
                stand_in.__dict__.pop("__path__", None)
                _drop(name)
    return pyrender


# ---------------------------------------------------------------------------
# The cached renderer
# ---------------------------------------------------------------------------
def get_renderer(width: int, height: int, platform: str = "auto"):
    """The process's one ``pyrender.OffscreenRenderer``, sized ``width`` x ``height`` pixels.

    Created on the first call; later calls resize it in place (EGL reallocates
    its framebuffers lazily at the next render, OSMesa rebinds its buffer),
    never re-create the context.
    """
    width, height = int(width), int(height)
    if width < 1 or height < 1:
        raise ValueError(f"renderer size must be positive, got {width}x{height}")
    pyrender = import_pyrender(platform)
    renderer = _state["renderer"]
    if renderer is None:
        try:
            renderer = pyrender.OffscreenRenderer(width, height)
        except Exception as exc:  # noqa: BLE001 - EGL/OSMesa fail as AssertionError, GLError or ctypes errors
            detail = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
            raise BackendUnavailable(f"An offscreen {_state['platform']} context ({detail})",
                                     HINTS[_state["platform"]]) from None
        _state["renderer"] = renderer
        atexit.register(_release)  # workaround 9
        return renderer
    if (renderer.viewport_width, renderer.viewport_height) != (width, height):
        renderer.viewport_width, renderer.viewport_height = width, height
        platform_obj = renderer._platform
        if not platform_obj.supports_framebuffers():
            _rebind_osmesa(platform_obj, width, height)  # workaround 6
    return renderer


def _rebind_osmesa(platform_obj, width: int, height: int) -> None:
    """Give the live OSMesa context a buffer of the new size instead of a new context."""
    from OpenGL import arrays

    platform_obj._buffer = arrays.GLubyteArray.zeros((height, width, 4))
    platform_obj.viewport_width, platform_obj.viewport_height = width, height
    platform_obj.make_current()  # OSMesaMakeCurrent accepts a different buffer size for a bound context


def _release() -> None:
    renderer = _state["renderer"]
    _state["renderer"] = None
    if renderer is not None:
        try:
            renderer.delete()
        except Exception:  # noqa: BLE001, S110 - teardown at exit: nothing useful to report
            pass


def two_sided_faces(faces: np.ndarray) -> np.ndarray:
    """(m, 3) triangle indices -> (2m, 3): each triangle in both windings (workaround 11)."""
    faces = np.asarray(faces).reshape(-1, 3)
    return np.concatenate([faces, faces[:, ::-1]])


def decode_pyrender_rgb(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) uint8 pyrender colour -> (..., 3) float32 linear RGB (inverts its gamma 2.2, workaround 8)."""
    return (np.asarray(rgb, dtype=np.float32) / 255.0) ** 2.2


# ---------------------------------------------------------------------------
# ctypes probes (workaround 2): make and destroy a context without PyOpenGL
# ---------------------------------------------------------------------------
_EGL = {
    "SURFACE_TYPE": 0x3033, "PBUFFER_BIT": 0x0001, "BLUE_SIZE": 0x3022, "GREEN_SIZE": 0x3023,
    "RED_SIZE": 0x3024, "DEPTH_SIZE": 0x3025, "COLOR_BUFFER_TYPE": 0x303F, "RGB_BUFFER": 0x308E,
    "RENDERABLE_TYPE": 0x3040, "OPENGL_BIT": 0x0008, "CONFORMANT": 0x3042, "NONE": 0x3038,
    "OPENGL_API": 0x30A2, "CONTEXT_MAJOR_VERSION": 0x3098, "CONTEXT_MINOR_VERSION": 0x30FB,
    "CONTEXT_OPENGL_PROFILE_MASK": 0x30FD, "CONTEXT_OPENGL_CORE_PROFILE_BIT": 0x1,
    "PLATFORM_DEVICE_EXT": 0x313F,
}


def _load(names: tuple[str, ...], what: str):
    for name in names:
        try:
            return ctypes.CDLL(name)
        except OSError:
            continue
    found = ctypes.util.find_library(what)
    if found:
        try:
            return ctypes.CDLL(found)
        except OSError as exc:
            raise OSError(f"cannot load {found}: {exc}") from None
    raise OSError(f"lib{what} not found")


def _egl_try_display(lib, display) -> str | None:
    """Initialise ``display`` and make a core 4.1 context on it as pyrender does; None on success."""
    e = _EGL
    c_int_p = ctypes.POINTER(ctypes.c_int)
    lib.eglInitialize.argtypes = [ctypes.c_void_p, c_int_p, c_int_p]
    lib.eglChooseConfig.argtypes = [ctypes.c_void_p, c_int_p, ctypes.POINTER(ctypes.c_void_p), ctypes.c_int, c_int_p]
    lib.eglCreateContext.restype = ctypes.c_void_p
    lib.eglCreateContext.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, c_int_p]
    lib.eglMakeCurrent.argtypes = [ctypes.c_void_p] * 4
    lib.eglDestroyContext.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
    lib.eglTerminate.argtypes = [ctypes.c_void_p]
    if not display:
        return "no EGL display"
    major, minor = ctypes.c_int(), ctypes.c_int()
    if not lib.eglInitialize(display, ctypes.byref(major), ctypes.byref(minor)):
        return "eglInitialize failed"
    try:
        cfg = [e["SURFACE_TYPE"], e["PBUFFER_BIT"], e["BLUE_SIZE"], 8, e["RED_SIZE"], 8, e["GREEN_SIZE"], 8,
               e["DEPTH_SIZE"], 24, e["COLOR_BUFFER_TYPE"], e["RGB_BUFFER"], e["RENDERABLE_TYPE"],
               e["OPENGL_BIT"], e["CONFORMANT"], e["OPENGL_BIT"], e["NONE"]]
        cfg_arr = (ctypes.c_int * len(cfg))(*cfg)
        config, n = ctypes.c_void_p(), ctypes.c_int()
        if not lib.eglChooseConfig(display, cfg_arr, ctypes.byref(config), 1, ctypes.byref(n)) or n.value < 1:
            return "no EGL config with OpenGL, 8-bit RGB and 24-bit depth"
        if not lib.eglBindAPI(e["OPENGL_API"]):
            return "eglBindAPI(EGL_OPENGL_API) failed"
        attrs = [e["CONTEXT_MAJOR_VERSION"], 4, e["CONTEXT_MINOR_VERSION"], 1,
                 e["CONTEXT_OPENGL_PROFILE_MASK"], e["CONTEXT_OPENGL_CORE_PROFILE_BIT"], e["NONE"]]
        ctx = lib.eglCreateContext(display, config, None, (ctypes.c_int * len(attrs))(*attrs))
        if not ctx:
            return "eglCreateContext (OpenGL 4.1 core) failed"
        ok = lib.eglMakeCurrent(display, None, None, ctx)  # surfaceless, as pyrender renders
        lib.eglMakeCurrent(display, None, None, None)
        lib.eglDestroyContext(display, ctx)
        return None if ok else "eglMakeCurrent without a surface failed (no EGL_KHR_surfaceless_context)"
    finally:
        lib.eglTerminate(display)


def _probe_egl() -> str | None:
    """None if pyrender's EGL path will work here (choosing EGL_DEVICE_ID if needed), else why not."""
    try:
        lib = _load(("libEGL.so.1", "libEGL.so"), "EGL")
    except OSError as exc:
        return str(exc)
    lib.eglGetProcAddress.restype = ctypes.c_void_p
    lib.eglGetProcAddress.argtypes = [ctypes.c_char_p]
    lib.eglGetDisplay.restype = ctypes.c_void_p
    lib.eglGetDisplay.argtypes = [ctypes.c_void_p]
    query_addr = lib.eglGetProcAddress(b"eglQueryDevicesEXT")
    display_addr = lib.eglGetProcAddress(b"eglGetPlatformDisplayEXT")
    if not (query_addr and display_addr):
        # pyrender then falls back to the default display (device 0 only)
        return _egl_try_display(lib, lib.eglGetDisplay(None))
    query = ctypes.CFUNCTYPE(ctypes.c_uint, ctypes.c_int, ctypes.POINTER(ctypes.c_void_p),
                             ctypes.POINTER(ctypes.c_int))(query_addr)
    get_display = ctypes.CFUNCTYPE(ctypes.c_void_p, ctypes.c_uint, ctypes.c_void_p,
                                   ctypes.POINTER(ctypes.c_int))(display_addr)
    devices, count = (ctypes.c_void_p * 16)(), ctypes.c_int()
    if not query(16, devices, ctypes.byref(count)) or count.value < 1:
        return "EGL lists no devices"
    user_choice = os.environ.get("EGL_DEVICE_ID")
    order = [int(user_choice)] if user_choice and user_choice.isdigit() else range(count.value)
    error = "no usable EGL device"
    for index in order:  # workaround 3
        if index >= count.value:
            return f"EGL_DEVICE_ID={index} but EGL lists {count.value} device(s)"
        error = _egl_try_display(lib, get_display(_EGL["PLATFORM_DEVICE_EXT"], devices[index], None))
        if error is None:
            if user_choice is None and index != 0:
                os.environ["EGL_DEVICE_ID"] = str(index)
            return None
    return error


def _probe_osmesa() -> str | None:
    """None if an OSMesa core-profile context can be made, else why not."""
    try:
        lib = _load(("libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so"), "OSMesa")
    except OSError as exc:
        return str(exc)
    if not hasattr(lib, "OSMesaCreateContextAttribs"):
        return "libOSMesa lacks OSMesaCreateContextAttribs (Mesa too old)"
    lib.OSMesaCreateContextAttribs.restype = ctypes.c_void_p
    lib.OSMesaCreateContextAttribs.argtypes = [ctypes.POINTER(ctypes.c_int), ctypes.c_void_p]
    lib.OSMesaDestroyContext.argtypes = [ctypes.c_void_p]
    # OSMESA_FORMAT, OSMESA_RGBA, DEPTH_BITS 24, PROFILE core, version 3.3, as pyrender asks
    attrs = [0x22, 0x1908, 0x30, 24, 0x33, 0x34, 0x36, 3, 0x37, 3, 0]
    ctx = lib.OSMesaCreateContextAttribs((ctypes.c_int * len(attrs))(*attrs), None)
    if not ctx:
        return "OSMesaCreateContextAttribs (OpenGL 3.3 core) failed"
    lib.OSMesaDestroyContext(ctx)
    return None


# ---------------------------------------------------------------------------
# Diagnosis: each platform in its own process
# ---------------------------------------------------------------------------
def diagnose(timeout: float = 60.0) -> list[dict]:
    """Try every platform in a fresh subprocess (a process cannot switch GL platform).

    Returns one dict per platform: ``platform``, ``works`` (bool), ``error``
    (str, "" when it works), ``hint`` (how to fix it, "" when it works) and,
    when it works, ``gl_renderer`` (the driver string, e.g. llvmpipe).
    """
    results = []
    env = {k: v for k, v in os.environ.items() if k not in ("PYOPENGL_PLATFORM", "BOUNCECOMP_GL")}
    for name in PLATFORMS:
        row = {"platform": name, "works": False, "error": "", "hint": HINTS[name]}
        try:
            code = ("import json; from bouncecomp.render.context import _probe_main; "
                    f"print(json.dumps(_probe_main({name!r})), flush=True)")
            proc = subprocess.run([sys.executable, "-c", code], check=False,
                                  env={**env, "BOUNCECOMP_GL": name}, capture_output=True, text=True,
                                  timeout=timeout)
            lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
            if lines:
                row.update(json.loads(lines[-1]))
            else:
                tail = (proc.stderr.strip().splitlines() or [f"exit status {proc.returncode}"])[-1]
                row["error"] = f"probe crashed: {tail}"
        except subprocess.TimeoutExpired:
            row["error"] = f"probe did not finish in {timeout:.0f} s"
        if row["works"]:
            row["hint"] = ""
        results.append(row)
    return results


def _probe_main(name: str) -> dict:
    """Run in the child: render one small lit sphere and check that it is there."""
    try:
        pyrender = import_pyrender(name)
        import trimesh
        from OpenGL import GL

        scene = pyrender.Scene(bg_color=(0, 0, 0, 0), ambient_light=(0.3, 0.3, 0.3))
        scene.add(pyrender.Mesh.from_trimesh(trimesh.creation.icosphere(2)))
        scene.add(pyrender.PerspectiveCamera(yfov=1.0), pose=np.array(
            [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 3], [0, 0, 0, 1.0]]))
        renderer = get_renderer(32, 32, name)
        color, depth = renderer.render(scene)
        if not (depth[16, 16] > 0 and color[16, 16].max() > 0 and depth[0, 0] == 0):
            return {"works": False, "error": "context made but the test render came out wrong"}
        gl_renderer = GL.glGetString(GL.GL_RENDERER)
        return {"works": True, "error": "", "gl_renderer": gl_renderer.decode() if gl_renderer else ""}
    except BackendUnavailable as exc:
        return {"works": False, "error": str(exc)}
    except Exception as exc:  # noqa: BLE001 - the child reports any failure as data for the parent
        return {"works": False, "error": f"{type(exc).__name__}: {exc}"}

