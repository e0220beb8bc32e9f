"""Every setting of a shot, one frozen dataclass per stage, nested in ShotConfig.

Resolution order: CLI flag > preset / shot file > the defaults written here.
Ball and surface presets are TOML data in ``presets/``; they are validated at
load time and an error names the file, the field and the choices.
"""
from __future__ import annotations

import dataclasses
import math
import os
import sys
from dataclasses import dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any, Optional

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from .errors import InputError, PresetError

Vec3 = tuple[float, float, float]
Vec2 = tuple[float, float]


# ---------------------------------------------------------------------------
# Presets
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Ball:
    """A ball preset. Units SI; restitution as measured against a rigid floor."""

    name: str
    """Short name, as given to ``--ball``."""
    radius: float
    """Radius in metres."""
    mass: float
    """Mass in kilograms."""
    restitution: float
    """Coefficient of restitution against a rigid reference floor (rebound / impact speed), drag excluded:
    the physics applies air drag itself, so a rule-book drop test is converted with drag accounted for."""
    lateral_friction: float = 0.5
    """Coulomb sliding friction coefficient of the ball's cover (combined with the surface's as a geometric mean)."""
    rolling_friction: float = 0.01
    """Rolling-resistance coefficient C_rr = resisting force / normal force (dimensionless; the surface's is added)."""
    spinning_friction: float = 0.001
    """Torsional friction: resisting torque / (normal force x radius), dimensionless (the surface's is added)."""
    drag_coefficient: float = 0.47
    """Quadratic air drag coefficient C_d of the sphere."""
    color: Vec3 = (0.8, 0.8, 0.8)
    """Base colour, linear RGB in [0, 1]."""
    secondary_color: Vec3 = (1.0, 1.0, 1.0)
    """Colour of seams, lines or stripes, linear RGB in [0, 1]."""
    pattern: str = "plain"
    """Surface pattern drawn on the ball (plain, tennis, basketball, soccer, golf, stripes, ...)."""
    roughness: float = 0.6
    """PBR roughness in [0, 1]."""
    metallic: float = 0.0
    """PBR metalness in [0, 1]."""
    description: str = ""
    """One line for ``bouncecomp presets``."""
    source: str = ""
    """Where the physical numbers come from."""

    @property
    def area(self) -> float:
        return math.pi * self.radius ** 2


@dataclass(frozen=True)
class Surface:
    """What the scene is made of, for the contact model."""

    name: str
    restitution: float = 1.0
    """Factor on the ball's restitution: 1 = the rigid floor the ball presets were measured on."""
    lateral_friction: float = 0.6
    """Coulomb friction coefficient of the surface (combined with the ball's as a geometric mean)."""
    rolling_friction: float = 0.0
    """Rolling resistance C_rr the surface adds to the ball's (soft carpet adds a lot, tile nearly none)."""
    spinning_friction: float = 0.0
    """Torsional friction the surface adds to the ball's."""
    description: str = ""
    source: str = ""


def _resource_dir(kind: str) -> Path:
    """``presets`` or ``models``: the top-level folder in a checkout, the packaged copy in a wheel."""
    checkout = Path(__file__).resolve().parent.parent / kind
    if checkout.is_dir():
        return checkout
    packaged = Path(str(resources.files("bouncecomp") / "_data" / kind))
    return packaged


def presets_dir() -> Path:
    return _resource_dir("presets")


MODELS_ENV = "BOUNCECOMP_MODELS"
"""Environment variable naming another models folder (a studio's own trained networks)."""


def models_dir() -> Path:
    if os.environ.get(MODELS_ENV):
        return Path(os.environ[MODELS_ENV])
    return _resource_dir("models")


def _check_number(path: Path, name: str, value: Any, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise PresetError(f"field '{name}' must be a number, got {value!r}", path=path)
    if not lo <= value <= hi:
        raise PresetError(f"field '{name}' = {value} is outside [{lo}, {hi}]", path=path)
    return float(value)


def _check_color(path: Path, name: str, value: Any) -> Vec3:
    if (not isinstance(value, (list, tuple)) or len(value) != 3
            or not all(isinstance(c, (int, float)) and not isinstance(c, bool) and 0 <= c <= 1 for c in value)):
        raise PresetError(f"field '{name}' must be three numbers in [0, 1], got {value!r}", path=path)
    return tuple(float(c) for c in value)  # type: ignore[return-value]


# The surface patterns the renderer knows how to draw on a ball.
PATTERNS = ("plain", "tennis", "basketball", "soccer", "table-tennis", "golf", "stripes", "bowling")

# (low, high) for every numeric field; anything outside is a typo, not a ball.
_BALL_RANGES = {
    "radius": (0.005, 1.0), "mass": (0.001, 20.0), "restitution": (0.0, 1.0),
    "lateral_friction": (0.0, 5.0), "rolling_friction": (0.0, 1.0),
    "spinning_friction": (0.0, 1.0), "drag_coefficient": (0.0, 2.0),
    "roughness": (0.0, 1.0), "metallic": (0.0, 1.0),
}
_SURFACE_RANGES = {
    "restitution": (0.0, 1.0), "lateral_friction": (0.0, 5.0),
    "rolling_friction": (0.0, 1.0), "spinning_friction": (0.0, 1.0),
}


def _parse_preset(cls, path: Path, data: dict, ranges: dict):
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise PresetError(f"unknown field '{unknown[0]}' (fields: {', '.join(sorted(known))})", path=path)
    required = [f.name for f in fields(cls)
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    missing = [n for n in required if n not in data]
    if missing:
        raise PresetError(f"missing field '{missing[0]}'", path=path)
    values = {}
    for f in fields(cls):
        if f.name not in data:
            continue
        v = data[f.name]
        if f.name in ranges:
            v = _check_number(path, f.name, v, *ranges[f.name])
        elif f.name in ("color", "secondary_color"):
            v = _check_color(path, f.name, v)
        elif f.name == "pattern" and v not in PATTERNS:
            raise PresetError(f"field 'pattern' = {v!r} is not one of: {', '.join(PATTERNS)}", path=path)
        elif not isinstance(v, str):
            raise PresetError(f"field '{f.name}' must be a string, got {v!r}", path=path)
        values[f.name] = v
    return cls(**values)


def _read_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise InputError("file not found", path=path) from None
    except tomllib.TOMLDecodeError as exc:
        raise PresetError(f"not valid TOML ({exc})", path=path) from None
    except OSError as exc:
        raise InputError(f"cannot read ({exc.strerror})", path=path) from None


def preset_names(kind: str) -> list[str]:
    """Names of the shipped presets of ``kind`` ("balls" or "surfaces")."""
    return sorted(p.stem for p in (presets_dir() / kind).glob("*.toml"))


def _load_preset(kind: str, cls, ranges: dict, name_or_path: str):
    candidate = Path(name_or_path)
    # Only something that looks like a path is read as one: a folder called
    # "tennis" in the working directory must not shadow the preset.
    if candidate.suffix == ".toml" or "/" in name_or_path or "\\" in name_or_path:
        path = candidate
        data = _read_toml(path)
        data.setdefault("name", path.stem)
    else:
        path = presets_dir() / kind / f"{name_or_path}.toml"
        if not path.is_file():
            raise PresetError(f"unknown {kind[:-1]} '{name_or_path}' (choices: {', '.join(preset_names(kind))}, "
                              f"or a path to a .toml file)")
        data = _read_toml(path)
        data.setdefault("name", name_or_path)
    return _parse_preset(cls, path, data, ranges)


def load_ball(name_or_path: str) -> Ball:
    """A shipped ball by name (``tennis``) or a user's TOML file."""
    return _load_preset("balls", Ball, _BALL_RANGES, name_or_path)


def load_surface(name_or_path: str) -> Surface:
    """A shipped surface by name (``wood``) or a user's TOML file."""
    return _load_preset("surfaces", Surface, _SURFACE_RANGES, name_or_path)


# ---------------------------------------------------------------------------
# Stage settings
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class CameraSettings:
    fov: Optional[float] = None
    """Horizontal field of view in degrees; None: EXIF, else the photo's lines, else DEFAULT_FOV."""
    focal_px: Optional[float] = None
    """Focal length in pixels of the full-size photo; overrides EXIF and fov."""
    pitch: Optional[float] = None
    """Degrees the camera looks down (negative: up); None: from the photo's lines, else 0."""
    roll: Optional[float] = None
    """Degrees about the optical axis, positive when the horizon rises to the right; None: from the lines, else 0."""
    camera_height: Optional[float] = None
    """Camera height above the floor in metres: the prior's room (1.5 when None) and, given, the metric
    scale of an estimated depth (the camera is put this high above the fitted floor)."""
    calibrate: bool = True
    """Read pitch, roll and (without EXIF) the focal length from the photo's lines; where they give none, take
    gravity from the depth network's up head (``depth/up.py``). False: the depth's own floor decides."""

    @property
    def pitch_or_level(self) -> float:
        return 0.0 if self.pitch is None else float(self.pitch)

    @property
    def height_or_default(self) -> float:
        return DEFAULT_CAMERA_HEIGHT if self.camera_height is None else float(self.camera_height)


DEFAULT_FOV = 60.0
"""Horizontal field of view assumed when neither EXIF, the user nor the lines give one."""
DEFAULT_CAMERA_HEIGHT = 1.5
"""Camera height the prior's box room assumes when none is given."""


@dataclass(frozen=True)
class DepthSettings:
    backend: str = "auto"
    """Depth backend: auto, learned, prior, file, hf, embedded (the photo file's own depth map)."""
    path: Optional[str] = None
    """Depth file for the file backend (.npy/.npz metres, 16-bit PNG, .exr, .pfm)."""
    scale: float = 0.001
    """Metres per unit of an integer (PNG) depth file; 0.001 = millimetres."""
    model: Optional[str] = None
    """Local folder or hub id of a transformers depth model (hf backend)."""
    max_side: int = 4096
    """A photo whose long side exceeds this is processed downscaled to it (an estimated depth, from the
    learned, prior or hf backend, at most to 1920: pipeline.processing_side)."""


@dataclass(frozen=True)
class GeometrySettings:
    max_triangles: int = 40000
    """Triangle budget of the scene mesh; the grid is decimated to stay under it. The sheet that closes the
    surface behind occluders (``fill_behind``) comes on top: up to two triangles more per cell it closes
    (14-20% more on the Kinect depth of the NYU frames, 0-11% on the learned depth)."""
    discontinuity: float = 0.12
    """Cut a triangle whose depth span exceeds this fraction of its nearest depth."""
    fill_behind: bool = True
    """Close the surface an occluder hides with a sheet behind it (``geometry.fill_behind_occluders``);
    False leaves the hole the occluder's outline cuts into the wall or floor behind it."""
    solid_depth: float = 0.0
    """With fill_behind, how deep an occluder is behind its front, as a multiple of its smaller extent
    across the image (at most back to the surface behind it; ``geometry._solid_behind``); 0 keeps a
    front alone."""
    max_depth: float = 30.0
    """Depth beyond this (metres) is treated as no surface."""
    scale: str = "blend"
    """Metric scale of an estimated depth once its floor is upright: "network" (the estimate's own, or
    H's after re-simulation), "camera-height" (the camera camera_height above the floor; giving
    --camera-height asks for it) or "blend" (the geometric mean of those two camera heights: the best
    on real and other-renderer rooms in benchmarks/bench_scene.py)."""


@dataclass(frozen=True)
class Throw:
    start_uv: Optional[Vec2] = None
    """Start pixel (u, v) in the full photo; default: centre column, 40% down."""
    start_depth: Optional[float] = None
    """Start depth along +z in metres; default: the nearest depth whose landing spot on the floor is in view."""
    start_point: Optional[Vec3] = None
    """Start as a camera-space point in metres; overrides start_uv and start_depth."""
    speed: float = 0.6
    """Launch speed in m/s (the paper's 0.6)."""
    aim_uv: Optional[Vec2] = None
    """Pixel to throw towards (at the start depth); default: away from the camera centre."""
    direction: Optional[Vec3] = None
    """Camera-space launch direction; overrides aim_uv."""
    spin: Vec3 = (0.0, 0.0, 0.0)
    """Initial angular velocity in rad/s, camera space."""


@dataclass(frozen=True)
class PhysicsSettings:
    substep_hz: float = 240.0
    """Simulation rate in Hz."""
    duration: float = 1.5
    """Seconds of motion to simulate (the paper's 1.5 s)."""
    gravity: float = 9.81
    """Magnitude of gravity in m/s^2."""
    air_density: float = 1.204
    """kg/m^3, dry air at 20 C, for quadratic drag."""


@dataclass(frozen=True)
class RenderSettings:
    platform: str = "auto"
    """Offscreen GL platform: auto (EGL, then OSMesa), egl or osmesa."""
    samples: int = 2
    """Supersampling factor per axis for antialiased ball edges."""
    shadow: bool = True
    """Cast the ball's shadow onto the (invisible) scene mesh."""
    shadow_softness: float = 0.5
    """0 = hard shadow edge, 1 = very soft (the key light's apparent size)."""
    light: Optional[Vec2] = None
    """Key light azimuth, elevation in degrees, elevation measured from the floor plane (against gravity's up);
    default: estimated from the photo."""
    motion_blur: int = 1
    """Sub-frame samples across the shutter; 1 = no motion blur."""
    shutter: float = 180.0
    """Shutter angle in degrees: the share of the frame interval the shutter is open, x 360."""


@dataclass(frozen=True)
class ExportSettings:
    fps: float = 30.0
    """Frames per second of the output."""
    start_frame: int = 1
    """Number of the first frame in file names."""
    video: bool = True
    """Write <stem>.mp4 (H.264, yuv420p)."""
    frames: bool = True
    """Write the comp/ and ball/ PNG sequences."""
    debug: bool = False
    """Also write scene.ply and a coloured depth preview."""
    bit_depth: int = 8
    """Bits per channel of the ball/ PNG pass: 8 or 16."""
    exr: bool = False
    """Also write one multi-layer half-float OpenEXR per frame (ball RGBA, shadow, ball depth)."""
    prores: bool = False
    """Also write <stem>_ball.mov (ProRes 4444 with alpha) and <stem>_shadow.mov."""
    gif: bool = True
    """Write a small <stem>_preview.gif."""
    strobe: bool = True
    """Write <stem>_strobe.png: the ball at every k-th step in one still, warm early, cool late."""
    strobe_every: int = 0
    """Step between strobe copies in frames; 0 = pick so about 12 copies show."""
    usd: bool = False
    """Also write <stem>.usd: camera, scene mesh as a holdout, the ball's animated transform (needs usd-core)."""
    track: bool = False
    """Also write <stem>_track.csv (the ball's pixel track) and <stem>_track.jsx (an After Effects null)."""
    nuke: bool = False
    """Also write <stem>_camera.chan and <stem>_ball.chan for Nuke's Camera and Axis nodes."""
    preview: bool = False
    """Write only the strobe still, trajectory.json and shot.toml, rendering only the frames the strobe
    shows: for placing a throw. The other output settings are kept (for the full shot) but not written."""


SCENE_SETTINGS = ("camera", "depth", "geometry", "seed")
"""The ShotConfig fields a shot's scene depends on (and physics.gravity, which holds the floor upright):
what the per-photo scene cache keys by, and what a second throw into one scene must share."""


@dataclass(frozen=True)
class ShotConfig:
    """The whole resolved configuration of one shot; saved as shot.toml beside every output."""

    photo: str = ""
    """Path of the photo."""
    ball: Ball = field(default_factory=lambda: load_ball("tennis"))
    surface: Surface = field(default_factory=lambda: load_surface("wood"))
    camera: CameraSettings = field(default_factory=CameraSettings)
    depth: DepthSettings = field(default_factory=DepthSettings)
    geometry: GeometrySettings = field(default_factory=GeometrySettings)
    throw: Throw = field(default_factory=Throw)
    physics: PhysicsSettings = field(default_factory=PhysicsSettings)
    render: RenderSettings = field(default_factory=RenderSettings)
    export: ExportSettings = field(default_factory=ExportSettings)
    resim: str = "full"
    """Neural re-simulation: full (the paper's method), traj (G only), depth (H only) or off (plain simulation)."""
    seed: int = 0
    """Seed for everything random in the shot."""

    def to_dict(self) -> dict:
        return _to_plain(dataclasses.asdict(self))

    def validate(self) -> "ShotConfig":
        """Every range, type and finiteness check of the shot, before any stage runs.

        Raises InputError naming the flag and the shot.toml field (``--speed (throw.speed) must be ...``);
        returns the config itself, so ``cfg = ShotConfig(...).validate()`` reads naturally.
        """
        for path, flag, test, what in _RULES:
            value = self
            for name in path.split("."):
                value = getattr(value, name)
            try:
                ok = bool(test(value))
            except TypeError:
                ok = False
            if not ok:
                shown = f'"{value}"' if isinstance(value, str) else repr(value)
                raise InputError(f"{flag} ({path}) must be {what}, got {shown}")
        t = self.throw
        if t.start_depth is not None and t.start_depth <= self.ball.radius:
            raise InputError(f"--start-depth (throw.start_depth) must exceed the ball radius "
                             f"({self.ball.radius:.3f} m), got {t.start_depth}")
        if t.start_point is not None and t.start_point[2] <= self.ball.radius:
            raise InputError(f"--start-point (throw.start_point) must be in front of the camera "
                             f"(z > {self.ball.radius:.3f} m), got z = {t.start_point[2]}")
        if t.direction is not None and not any(t.direction):
            raise InputError("--direction (throw.direction) must not be zero")
        if self.export.preview and not self.export.strobe:
            raise InputError("--preview (export.preview) writes the strobe still, so it needs --strobe "
                             "(export.strobe = true)")
        return self

    @classmethod
    def from_dict(cls, data: dict, *, path: Path | None = None) -> "ShotConfig":
        """Build from a nested dict (a shot.toml), validating every section and field."""
        where = path
        known = {f.name: f for f in fields(cls)}
        for key in data:
            if key not in known:
                raise PresetError(f"unknown section or field '{key}' (known: {', '.join(known)})", path=where)
        kwargs: dict[str, Any] = {}
        for name, value in data.items():
            if name == "ball":
                kwargs[name] = _parse_preset(Ball, where or Path("shot.toml"), value, _BALL_RANGES)
            elif name == "surface":
                kwargs[name] = _parse_preset(Surface, where or Path("shot.toml"), value, _SURFACE_RANGES)
            elif dataclasses.is_dataclass(_section_types[name] if name in _section_types else None):
                kwargs[name] = _section_from_dict(_section_types[name], value, name, where)
            else:
                kwargs[name] = value
        try:
            return cls(**kwargs).validate()
        except PresetError:
            raise
        except InputError as exc:
            raise PresetError(str(exc), path=where) from None


def _num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _vec(n: int, optional: bool = True):
    def test(v) -> bool:
        return (optional and v is None) or (isinstance(v, (tuple, list)) and len(v) == n and all(_num(x) for x in v))
    return test


def _opt(test):
    return lambda v: v is None or test(v)


def _bool(v) -> bool:
    return isinstance(v, bool)


# (field, flag, test, what it must be). Speed and spin have sane upper bounds: a shot's ball is thrown,
# not fired (50 m/s is a fast baseball pitch; 500 rad/s a hard-cut table-tennis ball).
_RULES = (
    ("throw.speed", "--speed", lambda v: _num(v) and 0 <= v <= 50, "a number of m/s in [0, 50]"),
    ("throw.start_uv", "--start", _vec(2), "two finite pixel coordinates u,v"),
    ("throw.start_depth", "--start-depth", _opt(lambda v: _num(v) and v <= 1000), "a finite depth in metres"),
    ("throw.start_point", "--start-point", _vec(3), "three finite camera-space coordinates in metres"),
    ("throw.aim_uv", "--aim", _vec(2), "two finite pixel coordinates u,v"),
    ("throw.direction", "--direction", _vec(3), "three finite numbers"),
    ("throw.spin", "--spin", lambda v: _vec(3, False)(v) and max(abs(x) for x in v) <= 500,
     "three finite rad/s components, each within 500"),
    ("physics.duration", "--duration", lambda v: _num(v) and 0 < v <= 120, "a number of seconds in (0, 120]"),
    ("physics.substep_hz", "--substep-hz", lambda v: _num(v) and 30 <= v <= 10000, "a rate in [30, 10000] Hz"),
    ("physics.gravity", "physics.gravity", lambda v: _num(v) and 0 <= v <= 100, "a number of m/s^2 in [0, 100]"),
    ("physics.air_density", "physics.air_density", lambda v: _num(v) and 0 <= v <= 10, "a density in [0, 10] kg/m^3"),
    ("export.fps", "--fps", lambda v: _num(v) and 0 < v <= 1000, "a rate in (0, 1000] frames per second"),
    ("export.start_frame", "--start-frame", lambda v: _int(v) and 0 <= v <= 10 ** 8, "a whole number >= 0"),
    ("export.bit_depth", "--bit-depth", lambda v: v in (8, 16) and _int(v), "8 or 16"),
    ("export.strobe_every", "--strobe-every", lambda v: _int(v) and v >= 0, "a whole number >= 0"),
    *((f"export.{k}", f"--{k}/--no-{k}", _bool, "true or false")
      for k in ("video", "frames", "debug", "exr", "prores", "gif", "strobe", "usd", "track", "nuke", "preview")),
    ("geometry.max_triangles", "--max-triangles", lambda v: _int(v) and 100 <= v <= 10 ** 7,
     "a whole number in [100, 10000000]"),
    ("geometry.discontinuity", "geometry.discontinuity", lambda v: _num(v) and v > 0, "a positive number"),
    ("geometry.max_depth", "geometry.max_depth", lambda v: _num(v) and v > 0, "a positive number of metres"),
    ("geometry.scale", "--scale", lambda v: v in ("network", "camera-height", "blend"),
     "network, camera-height or blend"),
    ("camera.fov", "--fov", _opt(lambda v: _num(v) and 1 <= v <= 170), "in [1, 170] degrees"),
    ("camera.focal_px", "--focal-px", _opt(lambda v: _num(v) and v > 0), "a positive number of pixels"),
    ("camera.pitch", "--pitch", _opt(lambda v: _num(v) and -89 <= v <= 89), "in [-89, 89] degrees"),
    ("camera.roll", "--roll", _opt(lambda v: _num(v) and -45 <= v <= 45), "in [-45, 45] degrees"),
    ("camera.camera_height", "--camera-height", _opt(lambda v: _num(v) and 0 < v <= 100), "in (0, 100] metres"),
    ("camera.calibrate", "--calibrate/--no-calibrate", _bool, "true or false"),
    ("depth.backend", "--depth-backend", lambda v: isinstance(v, str) and v != "", "a backend name"),
    ("depth.path", "--depth", _opt(lambda v: isinstance(v, str)), "a path"),
    ("depth.scale", "--depth-scale", lambda v: _num(v) and v > 0, "a positive number of metres per unit"),
    ("depth.max_side", "depth.max_side", lambda v: _int(v) and 16 <= v <= 65536, "a whole number of pixels"),
    ("render.platform", "--gl", lambda v: v in ("auto", "egl", "osmesa"), "auto, egl or osmesa"),
    ("render.samples", "--samples", lambda v: _int(v) and 1 <= v <= 8, "a whole number in [1, 8]"),
    ("render.shadow", "--shadow/--no-shadow", _bool, "true or false"),
    ("render.shadow_softness", "--shadow-softness", lambda v: _num(v) and 0 <= v <= 1, "in [0, 1]"),
    ("render.light", "--light", lambda v: _vec(2)(v) and (v is None or -90 <= v[1] <= 90),
     "a finite azimuth,elevation with the elevation in [-90, 90] degrees"),
    ("render.motion_blur", "--motion-blur", lambda v: _int(v) and 1 <= v <= 64, "a whole number in [1, 64]"),
    ("render.shutter", "--shutter", lambda v: _num(v) and 0 < v <= 360, "in (0, 360] degrees"),
    ("resim", "--resim", lambda v: v in ("off", "full", "traj", "depth"), "full, traj, depth or off"),
    ("seed", "--seed", lambda v: _int(v) and 0 <= v < 2 ** 32, "a whole number in [0, 2^32)"),
)


def _to_plain(obj):
    if isinstance(obj, dict):
        return {k: _to_plain(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, (list, tuple)):
        return [_to_plain(v) for v in obj]
    return obj


_section_types = {"camera": CameraSettings, "depth": DepthSettings, "geometry": GeometrySettings,
                  "throw": Throw, "physics": PhysicsSettings, "render": RenderSettings,
                  "export": ExportSettings}


def _section_from_dict(cls, data: Any, section: str, path: Path | None):
    if not isinstance(data, dict):
        raise PresetError(f"[{section}] must be a table", path=path)
    known = {f.name for f in fields(cls)}
    for key in data:
        if key not in known:
            raise PresetError(f"unknown field '{section}.{key}' (fields: {', '.join(sorted(known))})", path=path)
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
    return cls(**values)


def update(cfg, **changes):
    """``dataclasses.replace`` that ignores ``None`` values (flags the user did not give)."""
    changes = {k: v for k, v in changes.items() if v is not None}
    return replace(cfg, **changes) if changes else cfg


# ---------------------------------------------------------------------------
# shot.toml
# ---------------------------------------------------------------------------
def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dumps_toml(data: dict, _prefix: str = "") -> str:
    """Write nested dicts of scalars and lists as TOML (enough for shot.toml)."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for k, v in data.items():
        if isinstance(v, dict):
            name = f"{_prefix}{k}"
            lines += ["", f"[{name}]", dumps_toml(v, name + ".").rstrip("\n")]
    return "\n".join(line for line in lines) + "\n"


def save_shot(cfg: ShotConfig, path: Path, extra: dict | None = None) -> None:
    """Write the resolved config (plus read-only facts such as the chosen depth backend)."""
    data = cfg.to_dict()
    if extra:
        data["resolved"] = extra
    Path(path).write_text("# bouncecomp shot: re-run with `bouncecomp render --config shot.toml`\n" + dumps_toml(data))


def load_shot(path: str | Path) -> ShotConfig:
    data = _read_toml(Path(path))
    data.pop("resolved", None)
    return ShotConfig.from_dict(data, path=Path(path))
