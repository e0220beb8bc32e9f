"""One data-set sample: a room, a view of it rendered to RGB-D, a throw, and the true trajectory.

The ground truth is simulated by ``physics.simulate`` on the room's TRUE
geometry (every part of the room, in the view's camera space) with gravity from
the camera's pitch, then sampled at 20 Hz: the paper's 30 states over 1.5 s
(t = 0, 0.05, ..., 1.45 s), contacts included.

Seeding: a room is a function of (seed, scene id), a sample of (seed, index);
``index // views_per_scene`` is its scene. Nothing else goes in, so a sample is
the same whichever process makes it and in which order.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from ..config import Ball, PhysicsSettings, Surface, Throw, load_ball, load_surface, preset_names
from ..errors import InputError, ShotError
from ..geometry import SceneGeometry
from ..physics import resolve_throw, simulate
from .render import RoomScene
from .clutter import lived_in_room
from .records import Room
from .rooms import generate_room
from .shapes import closest_surface_points, inside, raycast, solid_mesh
from .views import View, sample_view

CONFIG_NAMES = ("paper", "product", "cluttered")


@dataclass(frozen=True)
class SynthConfig:
    """Everything that decides what a data set's samples look like (saved in its manifest)."""

    name: str = "paper"
    """paper (the paper's throws), product (varied throws, cameras and balls) or cluttered (product's throws
    in lived-in rooms)."""
    width: int = 160
    """Image width in pixels."""
    height: int = 120
    """Image height in pixels."""
    fov_deg: tuple[float, float] = (60.0, 60.0)
    """Range of the horizontal field of view, degrees."""
    pitch_deg: tuple[float, float] = (10.0, 30.0)
    """Range of the camera's downward pitch, degrees."""
    camera_height: tuple[float, float] = (1.2, 1.8)
    """Range of the camera's height above the floor, metres."""
    views_per_scene: int = 5
    """Samples per room (the paper used at most five cameras per room)."""
    fps: float = 20.0
    """Rate the trajectory is recorded at (the paper's 20 Hz)."""
    states: int = 30
    """Trajectory states per sample (the paper's 30: 1.5 s at 20 Hz)."""
    duration: float = 1.5
    """Seconds simulated."""
    substep_hz: float = 240.0
    """Physics rate: pybullet's default 240 Hz, as the paper used, for its 5 cm ball; the product's small fast
    balls need 480 Hz (at 240 Hz a golf ball at 7 m/s moves 3 cm a step and can pass through a table top)."""
    speed: tuple[float, float] = (0.6, 0.6)
    """Range of the launch speed, m/s."""
    balls: tuple[str, ...] = ()
    """Ball presets to draw from; empty = the paper's ball (restitution and friction 0.5)."""
    depth_dtype: str = "float16"
    """Stored depth precision: float16 (0.05% relative, half the disk) or float32."""
    clutter: bool = False
    """Lived-in rooms (``clutter.py``): props on the floor and on every top, rougher finishes, joists and ducts."""


def synth_config(name: str, width: int = 160, height: int = 120) -> SynthConfig:
    """The named configuration at an image size."""
    if name == "paper":
        return SynthConfig("paper", width, height)
    if name in ("product", "cluttered"):
        return SynthConfig(name, width, height, fov_deg=(45.0, 75.0), pitch_deg=(0.0, 35.0),
                           camera_height=(0.9, 1.9), speed=(0.3, 4.0), balls=tuple(preset_names("balls")),
                           substep_hz=480.0, clutter=name == "cluttered")
    raise InputError(f"unknown data set config '{name}' (choices: {', '.join(CONFIG_NAMES)})")


def config_to_dict(cfg: SynthConfig) -> dict:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(cfg).items()}


def config_from_dict(data: dict) -> SynthConfig:
    return SynthConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})


# The paper gives restitution and friction (0.5 each) but not the ball's size: a 5 cm radius,
# a light ball's mass, and pybullet's defaults otherwise (no rolling or spinning friction, no drag).
PAPER_BALL = Ball(name="paper", radius=0.05, mass=0.1, restitution=0.5, lateral_friction=0.5,
                  rolling_friction=0.0, spinning_friction=0.0, drag_coefficient=0.0)
PAPER_SURFACE = Surface(name="paper", restitution=1.0, lateral_friction=0.5, rolling_friction=0.0,
                        spinning_friction=0.0, description="neutral: the ball carries the paper's 0.5 and 0.5")


def sample_rng(seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), 2, int(index)]))


# ---------------------------------------------------------------------------
# Per-process cache: the current room and its GPU scene
# ---------------------------------------------------------------------------
@dataclass
class RoomCache:
    """Keeps the last room built (its scene on the GPU and its solid mesh) for the next views of it."""

    key: tuple | None = None
    room: Room | None = None
    scene: RoomScene | None = None
    mesh: tuple | None = field(default=None, repr=False)

    def get(self, cfg: SynthConfig, seed: int, scene_id: int) -> tuple[Room, RoomScene, tuple]:
        if self.key != (seed, scene_id):
            self.room = usable_room(cfg, seed, scene_id)
            self.scene = RoomScene(self.room)
            self.mesh = solid_mesh(self.room.parts)
            self.key = (seed, scene_id)
        return self.room, self.scene, self.mesh


def usable_room(cfg: SynthConfig, seed: int, scene_id: int, variants: int = 20) -> Room:
    """Room ``scene_id``, redrawn (deterministically) in the rare case no camera fits in it."""
    for variant in range(variants):
        room = (lived_in_room if cfg.clutter else generate_room)(seed, scene_id, variant)
        probe = np.random.default_rng(np.random.SeedSequence([int(seed), 3, int(scene_id), variant]))
        if _draw_view(room, probe, cfg, tries=200) is not None:
            return room
    raise ShotError(f"scene {scene_id}: no room variant admits a camera")


def _draw_view(room: Room, rng, cfg: SynthConfig, tries: int = 400) -> View | None:
    return sample_view(room, rng, width=cfg.width, height=cfg.height, fov_deg=cfg.fov_deg,
                       pitch_deg=cfg.pitch_deg, camera_height=cfg.camera_height, tries=tries)


# ---------------------------------------------------------------------------
# Throws
# ---------------------------------------------------------------------------
def surface_below(room: Room, view: View, point_cam: np.ndarray) -> str:
    """Surface preset of the part straight below a camera-space point (what the ball lands on first)."""
    p = np.asarray(view.position) + view.rotation @ np.asarray(point_cam)
    _, idx = raycast(p[None], np.array([[0.0, -1.0, 0.0]]), room.parts)
    if idx[0] < 0:
        return room.floor_surface
    return room.materials[room.parts[int(idx[0])].material].surface


def draw_throw(cfg: SynthConfig, rng: np.random.Generator, view: View) -> tuple[Throw, Ball]:
    """The throw settings and the ball: the paper's fixed throw, or a varied one (product)."""
    if not cfg.balls:
        return Throw(speed=float(cfg.speed[0])), PAPER_BALL
    ball = load_ball(cfg.balls[int(rng.integers(len(cfg.balls)))])
    K = view.K
    u = float(rng.uniform(0.2, 0.8) * (K.width - 1))
    v = float(rng.uniform(0.1, 0.6) * (K.height - 1))
    # Direction: around "away from the camera" in the horizontal plane, tilted up or down.
    az = math.radians(rng.uniform(-70, 70))
    el = math.radians(rng.uniform(-15, 45))
    R = view.rotation
    fwd = R[:, 2].copy()
    fwd[1] = 0.0
    fwd /= np.linalg.norm(fwd)
    side = np.cross([0.0, 1.0, 0.0], fwd)
    d_room = math.cos(el) * (math.cos(az) * fwd + math.sin(az) * side) + math.sin(el) * np.array([0.0, 1.0, 0.0])
    d_cam = R.T @ d_room
    start_depth = None if rng.random() < 0.5 else float(rng.uniform(0.8, 3.5))
    speed = float(rng.uniform(*cfg.speed))
    spin = tuple(float(s) for s in rng.normal(0.0, 8.0, 3))
    return Throw(start_uv=(u, v), start_depth=start_depth, speed=speed, direction=tuple(d_cam), spin=spin), ball


# ---------------------------------------------------------------------------
# The sample
# ---------------------------------------------------------------------------
MAX_PUSHOUT_FRACTION = 0.5
"""A recorded state sunk deeper than this share of the radius means the simulation went wrong: redraw."""


def push_out(positions: np.ndarray, radius: float, vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, float]:
    """Move recorded ball centres (T, 3) that sink into the mesh back to touching it, along the surface normal.

    pybullet resolves an impact one sub-step late, so the state recorded at that
    step can have the ball sunk by up to a step's travel (mm at 480 Hz); the
    continuous motion it stands for touches the surface there. Returns the
    corrected positions and the largest correction in metres (inf when a centre
    is inside a solid or sunk by more than MAX_PUSHOUT_FRACTION of the radius).
    """
    out = np.asarray(positions, dtype=np.float64).copy()
    moved = 0.0
    for _ in range(3):  # a corner can need a second push from the other face
        d, cp = closest_surface_points(out, vertices, faces, radius)
        sunk = d < radius - 1e-6
        if not sunk.any():
            break
        if (d[sunk] < (1 - MAX_PUSHOUT_FRACTION) * radius).any():
            return out, float("inf")
        normal = (out[sunk] - cp[sunk]) / np.maximum(d[sunk, None], 1e-12)
        out[sunk] = cp[sunk] + normal * radius
        moved = max(moved, float((radius - d[sunk]).max()))
    return out, moved

def make_sample(cfg: SynthConfig, seed: int, index: int, cache: RoomCache | None = None, tries: int = 100) -> dict:
    """Sample ``index`` of the data set with ``seed``: a dict of numpy arrays and scalars (see ``dataset.FIELDS``).

    ``tries`` draws of a view and a throw; a sample found in fewer draws is the same whatever ``tries`` is
    (the draws come from the sample's own stream), so raising it (from 30: a crowded cluttered room once
    needed 32) changed no sample that was made before.
    """
    cache = cache or RoomCache()
    scene_id = int(index) // cfg.views_per_scene
    room, scene, (verts_room, faces) = cache.get(cfg, seed, scene_id)
    rng = sample_rng(seed, index)
    physics = PhysicsSettings(substep_hz=cfg.substep_hz, duration=cfg.duration)
    for _ in range(tries):
        view = _draw_view(room, rng, cfg)
        if view is None:
            continue
        rgb, depth = scene.render(view.K, view.cam_to_room)
        if not (np.isfinite(depth).all() and (depth > 0).all()):
            continue  # a ray left the room; never expected, but a sample must have depth everywhere
        throw, ball = draw_throw(cfg, rng, view)
        floor = view.floor()
        try:
            launch = resolve_throw(throw, view.K, depth, ball, floor)
        except InputError:
            continue
        surface = PAPER_SURFACE if not cfg.balls else load_surface(surface_below(room, view, launch.position))
        geo = SceneGeometry(view.to_camera(verts_room), faces, view.gravity(physics.gravity), floor, "pitch", 0)
        try:
            traj, launch = simulate(geo, ball, surface, launch, physics)
        except ShotError:
            continue  # the start is inside the scene all the way to the camera: draw another view
        states = traj.resample(cfg.fps, cfg.duration)
        n = cfg.states
        if len(states) < n:
            raise ShotError(f"{cfg.duration} s at {cfg.fps} Hz gives {len(states)} states, fewer than {n}")
        positions, pushed = push_out(states.position[:n], ball.radius, geo.vertices, geo.faces)
        if not np.isfinite(pushed) or (inside(positions @ view.rotation.T + view.position, room.parts) >= 0).any():
            continue  # the ball went through something: a bad simulation, not ground truth
        K = view.K
        return {
            "index": np.int64(index), "scene_id": np.int64(scene_id), "view": np.int16(index % cfg.views_per_scene),
            "room_kind": room.kind, "room_shape": room.shape,
            "rgb": rgb, "depth": depth.astype(cfg.depth_dtype),
            "intrinsics": np.array([K.fx, K.fy, K.cx, K.cy]), "fov_deg": np.float64(K.fov_deg),
            "cam_to_room": view.cam_to_room, "camera_height": np.float64(view.height),
            "pitch_deg": np.float64(view.pitch_deg), "gravity": geo.gravity.astype(np.float64),
            "floor_plane": np.r_[floor.normal, floor.offset],
            "ball": ball.name, "ball_params": np.array([ball.radius, ball.mass, ball.restitution, ball.lateral_friction,
                                                       ball.rolling_friction, ball.spinning_friction,
                                                       ball.drag_coefficient]),
            "surface": surface.name, "surface_params": np.array([surface.restitution, surface.lateral_friction,
                                                                surface.rolling_friction, surface.spinning_friction]),
            "launch_position": launch.position.astype(np.float64),
            "launch_velocity": launch.velocity.astype(np.float64),
            "launch_spin": launch.spin.astype(np.float64),
            "trajectory": positions.astype(np.float32),
            "pushout_max": np.float32(pushed),
            "orientation": states.orientation[:n].astype(np.float32),
            "contacts": states.contacts[:n].astype(bool),
            "bounces": np.int16(len([i for i in traj.bounces() if traj.t[i] < n / cfg.fps])),
        }
    raise ShotError(f"sample {index}: no usable view and throw in {tries} draws (scene {scene_id})")


BALL_PARAMS = ("radius", "mass", "restitution", "lateral_friction", "rolling_friction", "spinning_friction",
               "drag_coefficient")
SURFACE_PARAMS = ("restitution", "lateral_friction", "rolling_friction", "spinning_friction")


def ball_from_params(name: str, params: np.ndarray) -> Ball:
    """The Ball a sample was simulated with, from its stored name and ``ball_params`` (7,)."""
    return Ball(name=str(name), **{k: float(v) for k, v in zip(BALL_PARAMS, params)})


def surface_from_params(name: str, params: np.ndarray) -> Surface:
    """The Surface a sample was simulated with, from its stored name and ``surface_params`` (4,)."""
    return Surface(name=str(name), **{k: float(v) for k, v in zip(SURFACE_PARAMS, params)})
