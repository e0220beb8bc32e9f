"""The one place that chains the stages: photo + ShotConfig -> Shot.

Every stage is a plain function of arrays and small dataclasses; this module
only passes their outputs along, times them and collects the notes for the log.
Nothing here touches the disk except reading the photo (and a depth file when
asked); writing is export's job.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from .camera import Intrinsics
from .calibrate import Calibration, calibrate, down_from_angles
from .config import CameraSettings, ShotConfig
from .depth import DepthMap, get_backend, resolve_name
from .errors import BackendUnavailable, InputError, ShotError
from .geometry import SceneGeometry, Upright, scene_geometry
from .image import Photo, load_photo, photo_intrinsics, working_copy
from .physics import Launch, resolve_throw, simulate
from .render.ball import BallCrop, ShadowCrop
from .render.lighting import LightRig
from .trajectory import Trajectory, pixel_track

log = logging.getLogger("bouncecomp")

STAGES = ("load", "calibrate", "depth", "geometry", "physics", "resim", "render")
StageCallback = Callable[[str, float], None]


@dataclass
class Shot:
    """Everything a shot produced, in memory."""

    config: ShotConfig
    photo: Photo
    intrinsics: Intrinsics
    """Of the full-size photo."""
    depth: DepthMap
    """At the processing resolution (the photo, or its downscaled copy above max_side)."""
    depth_intrinsics: Intrinsics
    depth_backend: str
    """The backend actually used (``auto`` resolved)."""
    geometry: SceneGeometry
    camera: "CameraUsed"
    """Pitch, roll and focal length the shot used, and where each came from."""
    launch: Launch
    simulated: Trajectory
    """Plain simulation on the estimated depth, at the physics rate."""
    trajectory: Trajectory
    """The final trajectory at the physics rate (after re-simulation, when on)."""
    frames: Trajectory
    """The final trajectory sampled at the output fps."""
    simulated_frames: Trajectory
    """The uncorrected trajectory sampled at the output fps."""
    ball: list[BallCrop] = field(default_factory=list)
    """Per output frame, the rendered window the ball touches (full frames would not fit in memory for long 4K shots)."""
    shadow: list[ShadowCrop] = field(default_factory=list)
    """Per output frame, the shadow matte over the window it touches (empty crops when shadows are off)."""
    lighting: Optional[LightRig] = None
    """The light rig the ball was shaded and its shadow cast with (from the photo and --light); None if not rendered."""
    resim: dict = field(default_factory=dict)
    """What re-simulation did: mode, corrected depth range, how far the ball was pushed out of the mesh."""
    timings: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def stem(self) -> str:
        return Path(self.photo.path).stem

    def track(self) -> dict:
        """Pixel centre, radius and in-view flag of every output frame."""
        return pixel_track(self.frames, self.intrinsics, self.config.ball.radius)

    def coverage(self, i: int) -> float:
        """Largest alpha of frame ``i``: 0 when the ball is out of view or hidden."""
        a = self.ball[i].rgba[..., 3]
        return float(a.max()) if a.size else 0.0

    def ball_layer(self, i: int) -> np.ndarray:
        """(H, W, 4) float32 straight-alpha ball layer of frame ``i`` at full size."""
        return self.ball[i].paste(self.intrinsics.width, self.intrinsics.height).rgba

    def comp_frame(self, i: int) -> np.ndarray:
        """(H, W, 3) uint8 composite of frame ``i``: the plate darkened by the shadow matte, then the ball over it.

        Both in linear light; pixels neither layer touches keep the photo's bytes.
        """
        from .render.ball import composite_frame

        shadow = self.shadow[i] if i < len(self.shadow) else ShadowCrop.empty()
        return composite_frame(self.photo.rgb, self.ball[i], shadow)


def _throw_in_working_pixels(cfg: ShotConfig, scale: float):
    """Throw pixels are given in the full photo; the physics sees the processed copy."""
    t = cfg.throw
    if scale == 1.0:
        return t

    def s(uv):
        return None if uv is None else ((uv[0] + 0.5) * scale - 0.5, (uv[1] + 0.5) * scale - 0.5)
    return replace(t, start_uv=s(t.start_uv), aim_uv=s(t.aim_uv))


def _resimulate(cfg: ShotConfig, rgb, Kw: Intrinsics, depth: DepthMap, geo: SceneGeometry, launch: Launch,
                simulated: Trajectory, camera: Optional["CameraUsed"] = None, raw: Optional[DepthMap] = None):
    """Equation 3, X' = G(I, S(H(I, Z0, X0), rho)), or the part of it ``cfg.resim`` asks for.

    ``camera`` (the shot's) holds the rescaled floor upright as the first geometry did; without it
    (the evaluation's samples) the floor is the depth's own. ``raw`` is the network's depth before the
    geometry made it consistent with the floor: H rescales that one, as in training.

    In ``full``, a correction by G that gains the ball energy is kept only up to
    where the gain starts, and the ball is simulated on from there; ``info`` says so.

    Returns the final trajectory (physics rate past 1.5 s), the geometry and depth
    it lives in (the corrected ones, when H ran) and a record of what changed.
    """
    from .depth.learned import LearnedDepth, weights_available, weights_path
    from .resim import resimulate as rs

    info: dict = {"mode": cfg.resim}
    # A depth map given with --depth is a measurement (a sensor, a render, a hand-made map): the method
    # corrects simulations on estimated depth, and rescaling a measurement would only move occlusion and
    # shadows off the photo. Asked for explicitly (--resim traj / depth), a network still runs.
    measured = cfg.depth.backend == "file"
    if measured and cfg.resim == "full":
        info.update(depth_range="kept: the depth map was given (--depth)",
                    trajectory="kept: simulated on the given depth map (ask for --resim traj to correct it)")
        return simulated, geo, depth, info
    if not weights_available():
        raise BackendUnavailable("the re-simulation", "it needs the image encoder of the learned depth network, "
                                 "whose weights are not in the models folder; use --resim off")
    models = rs.load_models()
    _, encoding = LearnedDepth(weights_path()).predict(rgb, Kw)
    x0 = rs.network_states(simulated)
    geo1, sim1, depth1 = geo, simulated, depth
    if cfg.resim == "depth" and measured:
        info["depth_range"] = "kept: the depth map was given (--depth), so H does not rescale it"
    elif cfg.resim in ("full", "depth"):
        # H corrects the range of the network's own depth (what it was trained on), not of the map the
        # upright floor already changed; the rescaled map is then made upright again.
        z0 = raw if raw is not None else depth
        z_min, z_max = rs.correct_depth_range(models, encoding, z0.z, z0.valid, x0)
        info["depth_range_m"] = [round(z_min, 3), round(z_max, 3)]
        z1 = rs.rescale_depth(z0.z, z_min, z_max).astype(np.float32)
        try:
            # The floor is held upright again; H's range is the depth's own scale in the shot's scale rule.
            geo_c = scene_geometry(z1, depth.valid, Kw, cfg.geometry, camera.settings if camera else cfg.camera,
                                   g=cfg.physics.gravity, seed=cfg.seed,
                                   upright=camera.upright if camera else None, measured=False,
                                   scale=cfg.geometry.scale,
                                   camera_height=cfg.camera.height_or_default)
            if geo_c.depth_z is not None:
                z1 = geo_c.depth_z
            sim1, _ = simulate(geo_c, cfg.ball, cfg.surface, launch, cfg.physics)
            # The shot shows the corrected scene: occlusion and shadows use this depth too.
            geo1 = geo_c
            depth1 = replace(depth, z=z1,
                             source=f"{depth.source}, range rescaled by H to [{z_min:.2f}, {z_max:.2f}] m")
        except ShotError as exc:  # e.g. the rescaled scene now lies in front of the throw's start
            info["depth_range"] = f"kept: the throw cannot run in the rescaled scene ({exc})"
    if cfg.resim == "depth":
        return sim1, geo1, depth1, info
    rng = np.random.default_rng(cfg.seed)
    x = rs.update_trajectory(models, encoding, rs.network_states(sim1), float(rng.standard_normal()))
    x, moved = rs.push_out_of_mesh(x, geo1.vertices, geo1.faces, cfg.ball.radius, geo1.floor)
    info["pushed_out_m"] = round(float(moved.max()), 4)
    excess = rs.energy_excess_of(x, geo1.gravity)
    rise = float(excess.sum())
    info["energy_rise_J_per_kg"] = round(rise, 3)
    if cfg.resim == "full" and rise > rs.ENERGY_RISE_LIMIT:
        # A ball cannot gain energy: past the point where G's correction starts to, it is not physical
        # (a throw unlike those G was trained on, say). Keep the motion up to there and simulate on.
        keep = rs.physical_prefix(excess)
        if keep < 3:
            info["fallback"] = (f"G's correction gains {rise:.2f} J/kg of energy from its start: the simulation "
                                "on H's corrected depth is kept")
            return sim1, geo1, depth1, info
        x = x[:keep]
        info["fallback"] = (f"G's correction gains {rise:.2f} J/kg of energy (limit {rs.ENERGY_RISE_LIMIT}): it is "
                            f"kept to {(keep - 1) / rs.HZ:.2f} s, where the gain starts, and simulated on from there")
    corrected = rs.corrected_trajectory(x, geo1.gravity, cfg.ball.radius, sim1.orientation[0], launch.spin)
    if cfg.physics.duration > corrected.t[-1] + 1e-9:
        rest = replace(cfg.physics, duration=cfg.physics.duration - float(corrected.t[-1]))
        try:
            tail, _ = simulate(geo1, cfg.ball, cfg.surface, rs.continue_launch(corrected, launch.spin), rest)
        except ShotError as exc:
            if "fallback" not in info:
                raise
            info["fallback"] += f"; that failed ({exc}), so the simulation on H's corrected depth is kept"
            return sim1, geo1, depth1, info
        corrected = rs.concat(corrected, tail)
    return corrected, geo1, depth1, info


@dataclass(frozen=True)
class CameraUsed:
    """The camera a shot ran with: each value with where it came from (the user, EXIF, the lines, a default)."""

    intrinsics: Intrinsics
    """Of the full-size photo."""
    settings: CameraSettings
    """cfg.camera with pitch and roll filled in as used (what the depth backends and the geometry see)."""
    upright: Optional[Upright]
    """Gravity for the geometry from the user's angles or the lines; None: the depth's floor decides."""
    sources: dict
    """{"pitch": "user"|"lines"|"default", "roll": ..., "focal": "exif"|"focal-px"|"fov"|"lines"|"default"}."""
    calibration: Optional[Calibration]
    notes: list = field(default_factory=list)

    def to_dict(self) -> dict:
        out = {"pitch_deg": round(self.settings.pitch_or_level, 3),
               "roll_deg": round(0.0 if self.settings.roll is None else self.settings.roll, 3),
               "focal_px": round(self.intrinsics.fx, 3), "sources": dict(self.sources)}
        if self.calibration is not None:
            out["lines"] = self.calibration.to_dict()
        return out


def resolve_camera(work: np.ndarray, K: Intrinsics, cfg: ShotConfig) -> CameraUsed:
    """Pitch, roll and focal length for the shot: the user's > EXIF (focal only) > the photo's lines
    (when confident) > level and DEFAULT_FOV. ``work`` is the processed copy of the photo, ``K`` the
    full-size intrinsics from EXIF or the flags."""
    cam = cfg.camera
    scale = work.shape[1] / K.width
    focal_known = K.source != "fov" or cam.fov is not None
    calib, notes, sources = None, [], {}
    if cam.calibrate and (cam.pitch is None or cam.roll is None or not focal_known):
        try:
            calib = calibrate(work, K.fx * scale if focal_known else None, seed=cfg.seed, fallback_fov=K.fov_deg)
        except (ValueError, np.linalg.LinAlgError) as exc:  # a degenerate fit must not fail the shot
            notes.append(f"calibration failed ({exc}); the camera is taken level")
    use = calib is not None and calib.usable
    if calib is not None and not use:
        notes.append(f"calibration: {calib.note or 'the lines are not confident'}; the camera is taken level "
                     "unless --pitch/--roll say otherwise")
    if not focal_known and use and calib.focal_px is not None:
        K = Intrinsics.from_focal(K.width, K.height, calib.focal_px / scale, source="lines")
        sources["focal"] = "lines"
    else:
        sources["focal"] = {"fov": "fov" if cam.fov is not None else "default"}.get(K.source, K.source)
    angles = {}
    for name in ("pitch", "roll"):
        given = getattr(cam, name)
        if given is not None:
            angles[name], sources[name] = float(given), "user"
        elif use:
            angles[name], sources[name] = float(getattr(calib, name)), "lines"
        else:
            angles[name], sources[name] = 0.0, "default"
    upright = None
    if "user" in (sources["pitch"], sources["roll"]):  # the user's angles are taken as certain
        upright = Upright(down_from_angles(angles["pitch"], angles["roll"]), 1.0, "user")
    elif use:
        upright = Upright(calib.down, calib.confidence, "lines")
    if use:
        notes.append(f"camera from the photo's lines: pitch {calib.pitch:.1f}, roll {calib.roll:.1f} deg, "
                     f"confidence {calib.confidence:.2f}" + (f", focal {K.fx:.0f} px" if sources["focal"] == "lines"
                                                             else ""))
    settings = replace(cam, pitch=angles["pitch"], roll=angles["roll"])
    return CameraUsed(K, settings, upright, sources, calib, notes)


def _consistent(depth: DepthMap, geo: SceneGeometry) -> DepthMap:
    """The depth map the geometry stage made consistent with its upright floor (occlusion and shadows
    then use the scene the physics bounces in)."""
    if geo.depth_z is None:
        return depth
    return replace(depth, z=geo.depth_z, source=f"{depth.source}, made consistent with the upright floor")


def calibrate_photo(photo: str | Path | Photo, config: Optional[ShotConfig] = None
                    ) -> tuple[Photo, np.ndarray, CameraUsed]:
    """The calibration stage alone (``bouncecomp calibrate``): the photo, the processed copy the lines
    were found on, and the camera a shot of it would use."""
    cfg = config or ShotConfig()
    if not isinstance(photo, Photo):
        photo = load_photo(photo)
    K = photo_intrinsics(photo.width, photo.height, photo.focal_35mm, cfg.camera)
    work, _ = working_copy(photo.rgb, cfg.depth.max_side)
    if not cfg.camera.calibrate:
        raise InputError("calibrate with --no-calibrate reads nothing from the photo")
    return photo, work, resolve_camera(work, K, cfg)


def estimate_depth(photo: str | Path | Photo, config: Optional[ShotConfig] = None) -> tuple[Photo, DepthMap]:
    """The depth stage alone, at the photo's full size (``bouncecomp depth``)."""
    cfg = config or ShotConfig()
    if not isinstance(photo, Photo):
        photo = load_photo(photo)
    K = photo_intrinsics(photo.width, photo.height, photo.focal_35mm, cfg.camera)
    backend = get_backend(replace(cfg.depth, backend=resolve_name(cfg.depth.backend)))
    return photo, backend.estimate(photo.rgb, K, cfg.camera)


def compose(photo: str | Path | Photo, config: Optional[ShotConfig] = None, *,
            on_stage: Optional[StageCallback] = None, render: bool = True) -> Shot:
    """Run every stage of one shot in memory and return the Shot.

    ``on_stage(name, seconds)`` is called as each stage finishes (for progress display).
    ``render=False`` stops after the trajectory (no ball frames), for callers that only
    need the motion.
    """
    cfg = config or ShotConfig()
    timings: dict[str, float] = {}
    notes: list[str] = []

    def done(name: str, t0: float):
        timings[name] = time.perf_counter() - t0
        if on_stage:
            on_stage(name, timings[name])

    t0 = time.perf_counter()
    if not isinstance(photo, Photo):
        photo = load_photo(photo)
    cfg = replace(cfg, photo=str(Path(photo.path).resolve()) if photo.path else cfg.photo)
    notes += list(photo.notes)
    K = photo_intrinsics(photo.width, photo.height, photo.focal_35mm, cfg.camera)
    work, scale = working_copy(photo.rgb, cfg.depth.max_side)
    Kw = K if scale == 1.0 else K.scaled(work.shape[1], work.shape[0])
    if scale != 1.0:
        notes.append(f"photo {photo.width}x{photo.height} is processed at {work.shape[1]}x{work.shape[0]}; "
                     "the output keeps the full resolution")
    done("load", t0)

    t0 = time.perf_counter()
    camera = resolve_camera(work, K, cfg)
    K, upright = camera.intrinsics, camera.upright
    Kw = K if scale == 1.0 else K.scaled(work.shape[1], work.shape[0])
    notes += camera.notes
    done("calibrate", t0)

    t0 = time.perf_counter()
    backend_name = resolve_name(cfg.depth.backend)
    if cfg.depth.backend == "auto":
        notes.append(f"depth backend auto -> {backend_name}")
    depth = get_backend(replace(cfg.depth, backend=backend_name)).estimate(work, Kw, camera.settings)
    done("depth", t0)

    t0 = time.perf_counter()
    geo = scene_geometry(depth.z, depth.valid, Kw, cfg.geometry, camera.settings, g=cfg.physics.gravity,
                         seed=cfg.seed, upright=upright, measured=backend_name == "file",
                         scale=cfg.geometry.scale, camera_height=cfg.camera.height_or_default)
    raw_depth, depth = depth, _consistent(depth, geo)
    notes += list(geo.notes)
    if geo.gravity_source == "pitch":
        notes.append(f"no floor found: gravity from --pitch {camera.settings.pitch_or_level:g} deg")
    done("geometry", t0)

    t0 = time.perf_counter()
    launch = resolve_throw(_throw_in_working_pixels(cfg, scale), Kw, depth.z, cfg.ball, geo.floor)
    simulated, launch = simulate(geo, cfg.ball, cfg.surface, launch, cfg.physics)
    notes += list(launch.notes)
    done("physics", t0)

    t0 = time.perf_counter()
    final, resim_info = simulated, {"mode": "off"}
    if cfg.resim != "off":
        final, geo, depth, resim_info = _resimulate(cfg, work, Kw, depth, geo, launch, simulated, camera,
                                                      raw_depth)
        notes.append(f"re-simulation {cfg.resim}: " + ", ".join(f"{k} {v}" for k, v in resim_info.items()
                                                                 if k != "mode"))
    done("resim", t0)

    fps = cfg.export.fps
    frames = final.resample(fps, cfg.physics.duration)
    sim_frames = simulated.resample(fps, cfg.physics.duration)
    shot = Shot(cfg, photo, K, depth, Kw, backend_name, geo, camera, launch, simulated, final, frames, sim_frames,
                resim=resim_info, timings=timings, notes=notes)
    if render:
        t0 = time.perf_counter()
        _render_layers(shot, final)
        done("render", t0)
    return shot


def _render_layers(shot: Shot, final: Trajectory) -> None:
    """Fill ``shot.lighting``, ``shot.ball`` and ``shot.shadow``: one rig per shot, one render per output frame.

    With motion blur each frame's sub-frame states are interpolated from the
    physics-rate trajectory ``final`` (never across a contact), not from the
    output-rate frames.
    """
    from .render.ball import render_frame
    from .render.lighting import estimate_rig
    from .render.motion import shutter_times, states_at

    cfg, frames, geo = shot.config, shot.frames, shot.geometry
    rs = cfg.render
    g = np.asarray(geo.gravity, dtype=np.float64)
    up = -g / np.linalg.norm(g) if np.linalg.norm(g) > 0 else None
    shot.lighting = estimate_rig(shot.photo.rgb, shot.intrinsics, light=rs.light, up=up)
    if rs.motion_blur > 1:
        positions, orientations = states_at(final, shutter_times(frames.t, rs.motion_blur, rs.shutter,
                                                                 cfg.export.fps))
    else:
        positions, orientations = frames.position[:, None], frames.orientation[:, None]
    scene = _scene_depth(shot)
    mesh = (geo.vertices, geo.faces)
    for i in range(len(frames)):
        ball, shadow = render_frame(shot.intrinsics, positions[i], orientations[i], cfg.ball, mesh, rs,
                                    lights=shot.lighting, scene_depth=scene)
        shot.ball.append(ball)
        shot.shadow.append(shadow)


def _scene_depth(shot: Shot):
    """The depth map the scene mesh was built from, as the renderer's SceneDepth; None if the mesh is not its.

    The ball is hidden by, and casts its shadow on, this depth map rather than
    the mesh: its edges are the photo's, to the pixel, where the mesh's are a
    grid cell's staircase. Only if the mesh's vertices sit on it (they are its
    samples): a re-simulation that rescaled the depth builds its mesh from a
    depth map the Shot does not keep, and then the renderer uses the mesh.
    """
    from .render.scene import SceneDepth

    d, Kd, geo = shot.depth, shot.depth_intrinsics, shot.geometry
    v = geo.vertices[:: max(1, len(geo.vertices) // 2000)]
    if not len(v) or np.any(v[:, 2] <= 0):
        return None
    cols = np.clip(np.round(Kd.fx * v[:, 0] / v[:, 2] + Kd.cx).astype(int), 0, Kd.width - 1)
    rows = np.clip(np.round(Kd.fy * v[:, 1] / v[:, 2] + Kd.cy).astype(int), 0, Kd.height - 1)
    if np.median(np.abs(d.z[rows, cols] - v[:, 2]) / v[:, 2]) > 1e-3:
        return None
    return SceneDepth.from_depth_map(d.z, d.valid, Kd, shot.config.geometry.max_depth)
