"""The one place that chains the stages: photo + ShotConfig -> Shot.

Every stage is a plain function of arrays and small dataclasses; this module
only passes their outputs along, times them and collects the notes for the log.
Nothing here touches the disk except reading the photo (and a depth file when
asked), and the scene cache when ``compose(..., cache=True)`` asks for it
(cache.py); writing the shot is export's job.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Iterator, Optional

import numpy as np

from .camera import Intrinsics
from .calibrate import angles_from_down, calibrate, down_from_angles
from .config import SCENE_SETTINGS, CameraSettings, ShotConfig
from .depth import DepthMap, select_backend
from .errors import InputError
from .geometry import CameraUsed, SceneGeometry, Upright, scene_geometry
from .image import Photo, load_photo, photo_intrinsics, working_copy
from .physics import Launch, World, resolve_throw, simulate
from .render.ball import BallCrop, ShadowCrop
from .render.lighting import LightRig
from .trajectory import Trajectory, pixel_track

log = logging.getLogger("bouncecomp")

STAGES = ("load", "calibrate", "depth", "geometry", "physics", "resim", "render")
NO_FLOOR = "no floor found"
"""How a shot's note starts when the scene has no floor and gravity is the camera's guess."""


def is_warning(note: str) -> bool:
    """Whether a shot's note is shown as a warning (by ``bouncecomp PHOTO`` and by a batch's shots): the
    bounces are only as right as the camera's guess when there is no floor."""
    return note.startswith(NO_FLOOR)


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
    """Per output frame, the rendered window the ball touches (full frames would not fit in memory for long 4K
    shots)."""
    shadow: list[ShadowCrop] = field(default_factory=list)
    """Per output frame, the shadow matte over the window it touches (empty crops when shadows are off)."""
    lighting: Optional[LightRig] = None
    """The light rig the ball was shaded and its shadow cast with (from the photo and --light); None if not rendered."""
    visible: Optional[np.ndarray] = None
    """(T,) bool, the ball seen in each output frame, for a ``--preview`` (whose ``ball`` and ``shadow``
    hold only the frames the strobe shows; the others are empty crops); None: ``coverage`` says."""
    resim: dict = field(default_factory=dict)
    """What re-simulation did: mode, corrected depth range, how far the ball was pushed out of the mesh."""
    timings: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    scene_cache: str = "off"
    """Where the scene came from: "hit" (the scene cache), "stored" / "miss" (estimated, and stored or
    not), "off" (estimated, the cache not asked); see cached_scene. Not an output: the shot is
    the same bytes either way."""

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

    def seen(self, i: int) -> bool:
        """Whether the ball is seen in frame ``i`` (of a rendered shot, a preview's too)."""
        return bool(self.visible[i]) if self.visible is not None else self.coverage(i) > 0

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


def _check_throw_fits(cfg: ShotConfig, photo: Photo) -> None:
    """What of the throw can be checked against the photo alone, before any depth is estimated."""
    uv = cfg.throw.start_uv  # (an aim off the photo is fine: a throw towards something out of frame)
    if uv is not None and not (0 <= uv[0] <= photo.width - 1 and 0 <= uv[1] <= photo.height - 1):
        raise InputError(f"--start {uv[0]:.0f},{uv[1]:.0f} is outside the photo ({photo.width}x{photo.height})")


def _throw_in_working_pixels(cfg: ShotConfig, scale: float):
    """Throw pixels are given in the full photo; the physics sees the processed copy."""
    t = cfg.throw
    if scale == 1.0:
        return t

    def s(uv):
        return None if uv is None else ((uv[0] + 0.5) * scale - 0.5, (uv[1] + 0.5) * scale - 0.5)
    return replace(t, start_uv=s(t.start_uv), aim_uv=s(t.aim_uv))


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
            notes.append(f"calibration failed ({exc}); the lines do not set the camera")
    use = calib is not None and calib.usable
    if calib is not None and not use:
        notes.append(f"calibration: {calib.note or 'the lines are not confident'}; the lines do not set the camera "
                     "(--pitch/--roll can)")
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


def network_up(camera: CameraUsed, encoding: Optional[np.ndarray], cfg: ShotConfig) -> CameraUsed:
    """The camera with gravity from the depth network's up head (``depth/up.py``) where nothing better gave
    it: no --pitch/--roll, the photo's lines not usable, a learned depth pass (``encoding``), the head in
    the models folder, and calibration not turned off (``--no-calibrate`` keeps the depth's own floor, as
    before the lines). Otherwise ``camera`` as it is. The geometry holds only a floor the depth shows
    near the head's down to it (``geometry.scene_geometry``)."""
    if camera.upright is not None or encoding is None or not cfg.camera.calibrate:
        return camera
    from .depth.up import CONFIDENCE, MAX_TILT_DEG, load_head

    head = load_head()
    if head is None:
        return camera
    try:
        down = head(encoding)
    except ValueError:
        return camera
    if down[1] < math.cos(math.radians(MAX_TILT_DEG)):
        return camera
    pitch, roll = angles_from_down(down)
    note = (f"camera's down from the depth network (the lines give none): pitch {pitch:.1f}, roll {roll:.1f} deg, "
            f"held only to a floor the depth shows near it")
    return replace(camera, settings=replace(camera.settings, pitch=pitch, roll=roll),
                   upright=Upright(down, CONFIDENCE, "network"),
                   sources={**camera.sources, "pitch": "network", "roll": "network"}, notes=[*camera.notes, note])


def _consistent(depth: DepthMap, geo: SceneGeometry) -> DepthMap:
    """The depth map the geometry stage made consistent with its upright floor (occlusion and shadows
    then use the scene the physics bounces in)."""
    if geo.depth_z is None:
        return depth
    return replace(depth, z=geo.depth_z, source=f"{depth.source}, made consistent with the upright floor")


def build_geometry(depth: DepthMap, Kw: Intrinsics, cfg: ShotConfig, camera: CameraSettings,
                   upright: Optional[Upright], *, measured: bool) -> tuple[SceneGeometry, DepthMap]:
    """The geometry stage of a shot: the backend's depth (at the processed size, intrinsics ``Kw``) ->
    the scene mesh, floor and gravity, and the depth made consistent with that floor.

    ``camera`` is the shot's camera with pitch and roll as used (``CameraUsed.settings``), ``upright``
    gravity from the lines or the user (None: the depth's floor decides), ``measured`` whether the depth
    is a measurement (``--depth``: its floor is trusted and the map kept). ``cfg`` gives the geometry
    settings (the scale rule), the camera height, gravity's magnitude and the RANSAC seed. The
    annotation of the re-simulation networks' training data (``dataset annotate --scene product``)
    builds its scenes with this too, so that they learn on the scene a shot bounces in.
    """
    geo = scene_geometry(depth.z, depth.valid, Kw, cfg.geometry, camera, g=cfg.physics.gravity,
                         seed=cfg.seed, upright=upright, measured=measured,
                         scale=cfg.geometry.scale, camera_height=cfg.camera.height_or_default)
    return geo, _consistent(depth, geo)


ESTIMATED_MAX_SIDE = 1920
"""An estimated depth (``learned``, ``prior``, ``hf``) is processed at most this many pixels on the long side."""
ESTIMATED_BACKENDS = ("learned", "prior", "hf")


def processing_side(cfg: ShotConfig, backend: str) -> int:
    """The long side (pixels) above which a photo is processed downscaled: ``depth.max_side`` (4096), and
    for an estimated depth at most ESTIMATED_MAX_SIDE. The networks see 128 (``learned``) to about 518
    (``hf``) pixels and the prior is a box, so a larger working copy holds no more of the room and only
    costs time: on a 3840x2160 shot the geometry and the re-simulation took 3.4 s at full size and 0.8 s
    at 1920 (README, "Speed"). A measured depth (``file``, ``embedded``) keeps its detail up to
    ``max_side``: its edges are what hides the ball."""
    side = int(cfg.depth.max_side)
    return min(side, ESTIMATED_MAX_SIDE) if backend in ESTIMATED_BACKENDS else side


def calibrate_photo(photo: str | Path | Photo, config: Optional[ShotConfig] = None
                    ) -> tuple[Photo, np.ndarray, CameraUsed]:
    """The calibration stage alone (``bouncecomp calibrate``): the photo, the processed copy the lines
    were found on, and the camera a shot of it would use."""
    cfg = config or ShotConfig()
    if not isinstance(photo, Photo):
        photo = load_photo(photo)
    K = photo_intrinsics(photo.width, photo.height, photo.focal_35mm, cfg.camera)
    backend_name, _ = select_backend(cfg.depth, photo.path)
    work, _ = working_copy(photo.rgb, processing_side(cfg, backend_name))
    if not cfg.camera.calibrate:
        raise InputError("calibrate with --no-calibrate reads nothing from the photo")
    return photo, work, resolve_camera(work, K, cfg)


def estimate_depth(photo: str | Path | Photo, config: Optional[ShotConfig] = None) -> tuple[Photo, DepthMap]:
    """The depth stage alone, at the photo's full size (``bouncecomp depth``)."""
    cfg = config or ShotConfig()
    if not isinstance(photo, Photo):
        photo = load_photo(photo)
    K = photo_intrinsics(photo.width, photo.height, photo.focal_35mm, cfg.camera)
    _, backend = select_backend(cfg.depth, photo.path)
    return photo, backend.estimate(photo.rgb, K, cfg.camera)


@dataclass
class Scene:
    """What every throw into one photo shares: the photo, its camera, depth and geometry.

    It depends only on the photo and the scene settings (``SCENE_SETTINGS``), not on the
    throw, the ball or ``resim``: ``bouncecomp place`` estimates it once and throws into it
    many times (``throw_into``).
    """

    config: ShotConfig
    """The config the scene was estimated with (its photo resolved to an absolute path)."""
    photo: Photo
    work: np.ndarray
    """(h, w, 3) uint8: the processed copy of the photo (the photo itself below depth.max_side)."""
    scale: float
    """Processed width over full width (1.0 when the photo is processed at full size)."""
    intrinsics: Intrinsics
    """Of the full-size photo."""
    work_intrinsics: Intrinsics
    """Of the processed copy."""
    camera: CameraUsed
    depth_backend: str
    """The backend actually used (``auto`` resolved)."""
    raw_depth: DepthMap
    """The backend's depth, before the geometry made it consistent with the upright floor."""
    depth: DepthMap
    """The depth the geometry made consistent with its floor (what occlusion and shadows use)."""
    geometry: SceneGeometry
    timings: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    encoding: Optional[np.ndarray] = None
    """(C,) float32: the learned depth network's image encoding of ``work``, from the same pass as the
    depth (None with another backend); the re-simulation networks read it."""
    cache: str = "off"
    """"hit" when read from the scene cache, else how it was estimated (see cached_scene)."""


def same_scene(a: ShotConfig, b: ShotConfig) -> bool:
    """Whether a scene estimated with ``a`` is the scene of ``b`` (the throw, ball and resim may differ)."""
    return (all(getattr(a, name) == getattr(b, name) for name in SCENE_SETTINGS)
            and a.physics.gravity == b.physics.gravity)


def estimate_scene(photo: str | Path | Photo, config: Optional[ShotConfig] = None, *,
                   on_stage: Optional[StageCallback] = None) -> Scene:
    """The stages before the throw: load, calibrate, depth, geometry (``on_stage`` as in ``compose``)."""
    cfg = (config or ShotConfig()).validate()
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
    _check_throw_fits(cfg, photo)
    notes += list(photo.notes)
    K = photo_intrinsics(photo.width, photo.height, photo.focal_35mm, cfg.camera)
    backend_notes: list[str] = []
    backend_name, backend = select_backend(cfg.depth, photo.path, backend_notes)  # auto: the photo's own map first
    work, scale = working_copy(photo.rgb, processing_side(cfg, backend_name))
    if scale != 1.0:
        notes.append(f"photo {photo.width}x{photo.height} is processed at {work.shape[1]}x{work.shape[0]}; "
                     "the output keeps the full resolution")
    done("load", t0)

    t0 = time.perf_counter()
    camera = resolve_camera(work, K, cfg)
    K = camera.intrinsics
    Kw = K if scale == 1.0 else K.scaled(work.shape[1], work.shape[0])
    notes += camera.notes
    done("calibrate", t0)

    t0 = time.perf_counter()
    notes += backend_notes
    encoding = None
    if hasattr(backend, "estimate_with_encoding"):  # the learned network: keep what re-simulation reads
        depth, encoding = backend.estimate_with_encoding(work, Kw, camera.settings)
    else:
        depth = backend.estimate(work, Kw, camera.settings)
    done("depth", t0)

    t0 = time.perf_counter()
    raw_depth = depth
    head = camera if depth.measured else network_up(camera, encoding, cfg)
    geo, depth = build_geometry(raw_depth, Kw, cfg, camera.settings, head.upright, measured=depth.measured)
    if head is not camera and geo.gravity_source == "network":  # else the depth decided: the camera as it was
        camera = head
        notes.append(camera.notes[-1])
    notes += list(geo.notes)
    if geo.gravity_source == "pitch":  # neither lines nor --pitch/--roll (those hold gravity themselves)
        notes.append(f"{NO_FLOOR}: gravity from a level camera (give --pitch if it looks up or down)")
    done("geometry", t0)
    return Scene(cfg, photo, work, scale, K, Kw, camera, backend_name, raw_depth, depth, geo, timings, notes,
                 encoding)


def cached_scene(photo, config=None, *, use_cache: bool = True, on_stage=None):
    """:func:`estimate_scene` through the per-photo scene cache (cache.py): the stored scene when there is
    one, else the estimated scene (then stored). ``photo``: a path (a ``Photo`` already in memory is estimated as it
    is: there are no file bytes to key it by). ``scene.cache`` says what happened: "hit", "stored",
    "miss" (estimated, not stored: the folder could not be written, or the entry is over the bound)
    or "off" (not asked, or no key could be made; the stage that cannot read its input says so).

    On a hit ``on_stage`` hears "load" and then "cache" (the read) instead of calibrate, depth and
    geometry; the log gets one note either way.
    """
    from .cache import SUFFIX, pack, read_entry, scene_key, scenes_dir, size_limit, write_entry
    from .errors import BouncecompError

    cfg = (config or ShotConfig()).validate()

    def uncached() -> Scene:
        scene = estimate_scene(photo, cfg, on_stage=on_stage)
        scene.cache = "off"
        return scene

    limit = size_limit() if use_cache else 0
    if isinstance(photo, Photo) or limit == 0:
        return uncached()
    try:
        key = scene_key(photo, cfg)
    except (OSError, BouncecompError) as exc:  # estimate_scene names the unreadable input
        log.debug(f"scene cache not used: {exc}")
        return uncached()
    folder = scenes_dir()

    t0 = time.perf_counter()
    stored = read_entry(folder, key)
    t_read = time.perf_counter() - t0
    if stored is not None:
        t0 = time.perf_counter()
        loaded = load_photo(photo)
        cfg = replace(cfg, photo=str(Path(loaded.path).resolve()))
        _check_throw_fits(cfg, loaded)
        Kw = stored["work_intrinsics"]
        # The processed copy at the size the scene was estimated at (pipeline.processing_side's): its long
        # side is that size exactly, so the same call remakes it.
        work, scale = working_copy(loaded.rgb, max(Kw.width, Kw.height))
        t_load = time.perf_counter() - t0
        if (Kw.width, Kw.height) != (work.shape[1], work.shape[0]):  # the checksum passed: cannot happen
            log.info(f"{folder / (key + SUFFIX)}: scene cache entry ignored (it is not of this photo's size); "
                     "estimating the scene again")
            stored = None
    if stored is None:
        scene = estimate_scene(photo, cfg, on_stage=on_stage)
        stored_ok = write_entry(folder, key, pack(scene, key), limit)
        scene.cache = "stored" if stored_ok else "miss"
        if stored_ok:
            log.info(f"scene stored in the cache ({key[:12]}): the next throw into this photo skips "
                     "calibrate, depth and geometry")
        return scene
    timings = {"load": t_load, "cache": t_read}
    if on_stage:
        on_stage("load", timings["load"])
        on_stage("cache", timings["cache"])
    log.info(f"scene from the cache ({key[:12]}): calibrate, depth and geometry skipped")
    notes = list(loaded.notes) + list(stored["notes"])
    return Scene(cfg, loaded, work, scale, stored["intrinsics"], Kw, stored["camera"], stored["depth_backend"],
                 stored["raw_depth"], stored["depth"], stored["geometry"], timings, notes, stored["encoding"],
                 cache="hit")


def throw_into(scene: Scene, config: ShotConfig, *, world: Optional[World] = None,
               on_stage: Optional[StageCallback] = None) -> Shot:
    """The stages after the scene: physics and resim. The Shot it returns has no ball frames yet
    (``render_shot`` adds them). ``config`` must be ``scene``'s but for the throw, ball, surface,
    physics, render, export and resim settings (``same_scene``). ``world``: a ``physics.World`` of
    ``scene.geometry`` kept between throws (the same trajectory, without rebuilding the mesh)."""
    cfg = replace(config.validate(), photo=scene.config.photo)
    if not same_scene(scene.config, cfg):
        raise ValueError("the config's scene settings differ from those the scene was estimated with")
    _check_throw_fits(cfg, scene.photo)
    timings = dict(scene.timings)
    notes = list(scene.notes)

    def done(name: str, t0: float):
        timings[name] = time.perf_counter() - t0
        if on_stage:
            on_stage(name, timings[name])

    Kw, geo, depth = scene.work_intrinsics, scene.geometry, scene.depth
    t0 = time.perf_counter()
    launch = resolve_throw(_throw_in_working_pixels(cfg, scene.scale), Kw, depth.z, cfg.ball, geo.floor)
    simulated, launch = simulate(geo, cfg.ball, cfg.surface, launch, cfg.physics, world=world)
    notes += list(launch.notes)
    done("physics", t0)

    t0 = time.perf_counter()
    final, resim_info = simulated, {"mode": "off"}
    if cfg.resim != "off":
        from .resim.resimulate import resimulate  # the networks only when asked for

        final, geo, depth, resim_info = resimulate(cfg, scene.work, Kw, depth, geo, launch, simulated,
                                                   raw=scene.raw_depth, upright=scene.camera.upright,
                                                   camera=scene.camera.settings, encoding=scene.encoding)
        notes.append(f"re-simulation {cfg.resim}: " + ", ".join(f"{k} {v}" for k, v in resim_info.items()
                                                                 if k != "mode"))
    done("resim", t0)

    fps = cfg.export.fps
    frames = final.frames(fps, cfg.physics.duration)
    sim_frames = simulated.frames(fps, cfg.physics.duration)
    return Shot(cfg, scene.photo, scene.intrinsics, depth, Kw, scene.depth_backend, geo, scene.camera, launch,
                simulated, final, frames, sim_frames, resim=resim_info, timings=timings, notes=notes,
                scene_cache=scene.cache)


def render_shot(shot: Shot, *, on_stage: Optional[StageCallback] = None) -> Shot:
    """The render stage: fill the shot's ball and shadow layers (from one thread only: see render/context.py)."""
    for _ in render_frames(shot, on_stage=on_stage):
        pass
    return shot


def render_frames(shot: Shot, *, on_stage: Optional[StageCallback] = None, renderer=None) -> Iterator[int]:
    """The render stage a frame at a time: yields each frame's index once its ball and shadow layers
    are in ``shot.ball`` and ``shot.shadow``, so a writer can store frame i while frame i + 1 renders
    (``export.write_shot(frames=...)``). ``shot.timings["render"]`` counts the time spent rendering,
    not the time the consumer spends between frames.

    One light rig per shot, one render per output frame. With motion blur each frame's sub-frame
    states are interpolated from the physics-rate trajectory (never across a contact), not from the
    output-rate frames. A ``--preview`` renders only the strobe's frames (``_render_strobe_frames``),
    all before the first index is yielded.

    renderer: a ``render.process.RenderProcess`` to render in (started before the scene was built, so
    its imports, GL context and textures are ready); the frames it cannot give are rendered here, and
    so is a preview.
    """
    from .render.ball import render_frame, shadow_layer
    from .render.lighting import estimate_rig
    from .render.motion import shutter_times, states_at
    from .render.process import RenderFailed
    from .render.textures import ball_texture

    t0 = time.perf_counter()
    cfg, frames, geo, final = shot.config, shot.frames, shot.geometry, shot.trajectory
    remote = renderer if renderer is not None and renderer.alive and not cfg.export.preview else None

    def draw_texture():
        # The ball's maps, drawn now (render_frame reuses them); a shot that uses the cache keeps them there.
        if shot.scene_cache != "off":
            from .cache import cached_arrays

            ball_texture(cfg.ball, store=cached_arrays)
        else:
            ball_texture(cfg.ball)

    if remote is None:
        draw_texture()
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

    def render(i: int):
        return render_frame(shot.intrinsics, positions[i], orientations[i], cfg.ball, mesh, rs,
                            lights=shot.lighting, scene_depth=scene)

    def remote_call(call):
        """``call(remote)``, or None once the render process has failed (this process renders from then on)."""
        nonlocal remote
        if remote is None:
            return None
        try:
            return call(remote)
        except RenderFailed:
            remote = None
            draw_texture()
            return None

    if cfg.export.preview:
        if scene is None:  # occlusion by the mesh: the depth image render_frame would make of it, made once
            from .render.ball import mesh_scene_depth

            scene = mesh_scene_depth(shot.intrinsics, mesh, rs.platform)
        _render_strobe_frames(shot, positions, scene, render)
        _rendered(shot, time.perf_counter() - t0, on_stage)
        yield from range(len(frames))
        return
    # With the scene's depth here, the render process draws the ball alone and this process computes the
    # shadow (NumPy, no GL) meanwhile: the two halves of a frame on the two cores. Without it the shadow
    # falls on the mesh's depth, which only GL makes, so the process renders the whole frame.
    split = scene is not None and rs.shadow
    remote_call(lambda r: r.render(shot.intrinsics, positions, orientations, cfg.ball, mesh,
                                   replace(rs, shadow=False) if split else rs, shot.lighting, scene, len(frames)))
    spent = time.perf_counter() - t0
    for i in range(len(frames)):
        t0 = time.perf_counter()
        # The shadow first: the render process draws this frame's ball meanwhile.
        shadow = (shadow_layer(shot.intrinsics, positions[i], cfg.ball.radius, rs, shot.lighting, scene)
                  if split and remote is not None else None)
        got = remote_call(lambda r: r.next_frame(i))
        if got is None:
            ball, shadow = render(i)
        else:
            ball, shadow = got[0], shadow if split else got[1]
        shot.ball.append(ball)
        shot.shadow.append(shadow)
        spent += time.perf_counter() - t0
        yield i
    _rendered(shot, spent, on_stage)


def _rendered(shot: Shot, seconds: float, on_stage: Optional[StageCallback]) -> None:
    shot.timings["render"] = seconds
    if on_stage:
        on_stage("render", seconds)


def compose(photo: str | Path | Photo, config: Optional[ShotConfig] = None, *,
            on_stage: Optional[StageCallback] = None, render: bool = True, cache: bool = False) -> Shot:
    """Run every stage of one shot in memory and return the Shot.

    ``on_stage(name, seconds)`` is called as each stage finishes (for progress display).
    ``render=False`` stops after the trajectory (no ball frames), for callers that only
    need the motion. ``cache=True`` takes the scene from the per-photo scene cache when it
    is there and stores it when not (:func:`cached_scene`; the shot is the same bytes).
    """
    cfg = (config or ShotConfig()).validate()
    if cache:
        scene = cached_scene(photo, cfg, on_stage=on_stage)
    else:
        scene = estimate_scene(photo, cfg, on_stage=on_stage)
    shot = throw_into(scene, cfg, on_stage=on_stage)
    return render_shot(shot, on_stage=on_stage) if render else shot


def _render_strobe_frames(shot: Shot, positions: np.ndarray, scene, render) -> None:
    """``--preview``: render only the frames the strobe shows; every other frame gets empty crops.

    positions: (T, N, 3) the sub-frame centres of each frame; scene: the SceneDepth that hides the
    ball; render(i) -> (BallCrop, ShadowCrop) of frame i. Which frames the strobe shows follows
    from which are seen (``strobe_indices``), and that is predicted from the trajectory
    (``predict_seen``); the few frames it cannot tell are rendered to find out. So the choice,
    and the strobe, are those of the full shot. Sets ``shot.visible``.
    """
    from .render.ball import UNSURE, BallCrop, ShadowCrop, predict_seen
    from .render.strobe import strobe_indices

    cfg = shot.config
    seen = predict_seen(shot.intrinsics, positions, cfg.ball.radius, scene, cfg.render.samples)
    layers = {}
    for i in np.flatnonzero(seen == UNSURE):
        layers[int(i)] = render(int(i))
        a = layers[int(i)][0].rgba[..., 3]
        seen[i] = a.size > 0 and float(a.max()) > 0  # what Shot.coverage(i) > 0 says of a rendered frame
    shot.visible = seen > 0
    for i in strobe_indices(shot.visible, cfg.export.strobe_every):
        if int(i) not in layers:
            layers[int(i)] = render(int(i))
    for i in range(len(seen)):
        ball, shadow = layers.get(i, (BallCrop.empty(), ShadowCrop.empty()))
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
