"""Equation 3 of the paper, in the pipeline: X' = G(I, S(H(I, Z0, X0), rho)).

Modes: ``full`` (H, re-simulate, then G), ``depth`` (H and re-simulate: the
paper's DepNet), ``traj`` (G on X0: TrajNet), ``off`` (plain simulation).
The networks see 1.5 s at 20 Hz; a longer clip is corrected for its first
1.5 s and re-simulated on from the corrected state.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path
from typing import Optional

import numpy as np

from .. import weights
from ..camera import Intrinsics
from ..config import CameraSettings, ShotConfig
from ..depth.base import DepthMap
from ..errors import BackendUnavailable, ShotError
from ..geometry import (SceneGeometry, Upright, closest_points, scaled_geometry, scene_geometry, segments_cross,
                        upright_scale)
from ..physics import Launch, World, simulate
from ..trajectory import Trajectory, midair_events
from . import infer
from .clip import HZ, T, ResimConfig, depth_scale, rescale_depth


MODES = ("full", "traj", "depth", "off")
WEIGHT_STEP = 0.1
"""How much ``bounded_correction`` lowers a state's weight at a time, and how far apart neighbouring
states' weights may be (the blend bends over at least 1 / WEIGHT_STEP states)."""
ENERGY_ATOL = 0.01
"""J/kg (about a millimetre of height) an interval may have above the reference before it counts as a
gain (``bounded_correction``), as in the evaluation's speed-gain test."""
MIDAIR = True
"""Whether ``bounded_correction`` also weights down a correction where it turns the ball in mid-air."""
NAMES = {"G": "resim_G.safetensors", "H": "resim_H.safetensors"}


def models_available() -> bool:
    return all((weights.models_dir() / n).is_file() for n in NAMES.values())


@dataclass(frozen=True)
class ResimModels:
    G: infer.TrajectoryUpdate | infer.MeanTrajectoryUpdate
    H: infer.DepthCorrection | infer.MeanDepthCorrection
    config: ResimConfig


@lru_cache(maxsize=1)
def load_models(folder: Optional[str] = None) -> ResimModels:
    """G and H from ``models/`` (loaded once per process), for NumPy inference (``infer``)."""
    root = Path(folder) if folder else weights.models_dir()
    if not all((root / n).is_file() for n in NAMES.values()):
        raise BackendUnavailable("the re-simulation networks",
                                 f"their weights ({', '.join(NAMES.values())}) are not in {root}; use --resim off")
    card = weights.read_card("resim", root)
    # Other seeds of the same training, when the card names them: their outputs are averaged with its own run's.
    runs = [NAMES] + card.get("ensemble", {}).get("members", [])
    missing = [run[k] for run in runs[1:] for k in ("G", "H") if not (root / run[k]).is_file()]
    if missing:
        raise BackendUnavailable("the re-simulation networks",
                                 f"the card's ensemble names {', '.join(missing)}, not in {root}; use --resim off")
    Gs = [infer.TrajectoryUpdate(weights.load_safetensors(root / run["G"], numpy=True)) for run in runs]
    Hs = [infer.DepthCorrection(weights.load_safetensors(root / run["H"], numpy=True)) for run in runs]
    if len(runs) == 1:
        return ResimModels(Gs[0], Hs[0], ResimConfig(**card["config"]))
    return ResimModels(infer.MeanTrajectoryUpdate(Gs), infer.MeanDepthCorrection(Hs), ResimConfig(**card["config"]))


def network_states(traj: Trajectory) -> np.ndarray:
    """A physics-rate trajectory -> (T, 3): its first 1.5 s at 20 Hz, as the networks see it."""
    r = traj.resample(HZ, duration=(T - 1) / HZ)
    pos = r.position
    if len(pos) < T:  # a clip shorter than 1.5 s: hold the last state
        pos = np.concatenate([pos, np.repeat(pos[-1:], T - len(pos), 0)])
    return pos[:T]


def correct_depth_range(models: ResimModels, encoding: np.ndarray, z0: np.ndarray, valid: np.ndarray,
                        x0: np.ndarray) -> tuple[float, float]:
    """H(I, Z0, G(I, X0) at z = 0) -> (Z_min, Z_max) in metres."""
    encoding = _as_read(models, encoding)
    g = models.G(encoding, x0, 0.0)
    return models.H(encoding, infer.depth_statistics(z0[valid]), g)


def update_trajectory(models: ResimModels, encoding: np.ndarray, x: np.ndarray, z: float) -> np.ndarray:
    """G_z(I, X): (T, 3) -> (T, 3)."""
    return models.G(_as_read(models, encoding), x, float(z)).astype(np.float64)


def _as_read(models: ResimModels, encoding: np.ndarray) -> np.ndarray:
    """The image encoding as the networks were trained to read it: zeros for networks trained without it."""
    return encoding if models.config.reads_image else np.zeros_like(encoding)


def energy_excess_of(x: np.ndarray, gravity: np.ndarray, launch: Optional[Launch] = None,
                     tol: float = 0.05) -> np.ndarray:
    """(T, 3) 20 Hz states -> per interval, by how much (J/kg) its mechanical energy exceeds the reference.

    Without ``launch``: ``nets.energy_excess`` (the training loss's measure), (T - 2,) values for
    intervals 1 ... T - 2 against the first interval. With ``launch``: (T - 1,) values for every
    interval 0 ... T - 2 against the launch's own energy, 0.5 |v0|^2 + |g| h0 along the shot's
    gravity, so a correction that gains energy in its very first step is caught too (G keeps the
    start, so its first step is where a wrong speed shows first). Energy is an interval's chord
    velocity and the mean height of its ends (free flight from the launch comes out 0.125 |g|^2 dt^2,
    0.03 J/kg, below the launch's); ``tol`` of the energy above the clip's lowest point is allowed,
    as in ``nets.energy_excess``.
    """
    if launch is None:
        import torch

        from .nets import energy_excess

        return energy_excess(torch.as_tensor(x[None], dtype=torch.float64),
                             torch.as_tensor(np.asarray(gravity)[None], dtype=torch.float64))[0].numpy()
    x = np.asarray(x, dtype=np.float64)
    e, h, g, up = _interval_energy(x, gravity)
    v0 = np.asarray(launch.velocity, dtype=np.float64)
    e0 = 0.5 * float(v0 @ v0) + g * float(np.asarray(launch.position, dtype=np.float64) @ up)
    return np.maximum(e - e0 - tol * abs(e0 - g * h.min()), 0.0)


def bounded_correction(s1: np.ndarray, x_g: np.ndarray, launch: Launch, geo: SceneGeometry, radius: float,
                       step: float = WEIGHT_STEP, atol: float = ENERGY_ATOL, midair: bool = MIDAIR
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """G's correction of the simulation, weighted state by state so that the ball neither gains energy
    nor turns in mid-air.

    ``s1`` (T, 3) the simulation's 20 Hz states, ``x_g`` G's. State t is ``s1[t] + w[t] (x_g[t] - s1[t])``
    (the launch stays where it is) pushed out of the mesh (``push_out_of_mesh``, the simulation's state
    as the free reference). Every weight starts at 1. Wherever an interval has more energy than the
    launch or than the clip's own first interval (``energy_excess_of``, above ``atol`` J/kg), the weight
    of its later state is lowered by ``step`` (of its earlier one once the later is the simulation's);
    so are the weights of the states where the ball's velocity changes with no surface of the scene
    in reach (``trajectory.midair_events``: a bounce off nothing, a turn in the air; with ``midair``).
    Neighbouring weights are held within ``step`` of each other so the blend bends smoothly. This goes
    on until nothing gains or turns in mid-air, or the states that do already have weight 0 (the
    simulation itself may gain by the tolerance); every round lowers a weight, so it ends.

    Returns the states, their weights and how far each state after the launch was pushed out.
    """
    if step <= 0:
        raise ValueError(f"the weight step must be positive, got {step}")
    d = x_g - s1
    # Weights in whole steps (an integer count each), so that ten steps of 0.1 are exactly 0 and back 1.
    top = math.ceil(1.0 / step - 1e-9)
    level = np.full(len(s1), top)
    x, moved = np.empty_like(s1), np.zeros(len(s1) - 1)
    x[0] = launch.position
    todo = np.arange(1, len(s1))  # the states whose weight changed: only they are pushed out again
    while True:
        w = np.minimum(level * step, 1.0)
        x[todo], moved[todo - 1] = push_out_of_mesh(s1[todo] + w[todo, None] * d[todo], s1[todo], geo.vertices,
                                                    geo.faces, radius, geo.floor)
        excess = np.maximum(energy_excess_of(x, geo.gravity, launch), _excess_over_first(x, geo.gravity))
        bad = np.flatnonzero(excess > atol)
        lower = np.where(level[bad + 1] > 0, bad + 1, np.maximum(bad, 1))
        if midair:
            turns = [np.arange(k0, k1 + 1) for (k0, k1), off in
                     midair_events(x, geo.gravity, radius, lambda q: _clearance(q, geo), HZ) if off]
            lower = np.concatenate([lower, *turns]).astype(int)
        lower = np.unique(lower[level[lower] > 0])
        if not len(lower):
            return x, w, moved
        before = level.copy()
        level[lower] -= 1
        for t in range(2, len(level)):
            level[t] = min(level[t], level[t - 1] + 1)
        for t in range(len(level) - 2, 0, -1):
            level[t] = min(level[t], level[t + 1] + 1)
        todo = np.flatnonzero(level != before)


def _clearance(q: np.ndarray, geo: SceneGeometry) -> np.ndarray:
    """(k,) distance of each of (k, 3) centres from the scene's mesh or its floor plane, whichever is nearer."""
    d = closest_points(geo.vertices, geo.faces, q)[1]
    if geo.floor is not None:
        d = np.minimum(d, q @ geo.floor.normal + geo.floor.offset)
    return d


def _excess_over_first(x: np.ndarray, gravity: np.ndarray, tol: float = 0.05) -> np.ndarray:
    """``energy_excess_of`` without a launch, in NumPy and shaped as with one: (T - 1,), 0 for the first
    interval (the reference)."""
    e, h, g, _ = _interval_energy(x, gravity)
    return np.maximum(e - e[0] - tol * abs(e[0] - g * h.min()), 0.0)


def _interval_energy(x: np.ndarray, gravity: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """(T - 1,) mechanical energy per unit mass of each interval of (T, 3) 20 Hz states (its chord
    velocity, the mean height of its ends along "up"), the (T,) heights, |g| and "up"."""
    g = float(np.linalg.norm(gravity))
    up = -np.asarray(gravity, dtype=np.float64) / g
    h = x @ up
    v = np.diff(x, axis=0) * HZ
    return 0.5 * np.einsum("ij,ij->i", v, v) + g * 0.5 * (h[1:] + h[:-1]), h, g, up


def bounce_states(x: np.ndarray, gravity: np.ndarray) -> np.ndarray:
    """(T, 3) states -> (T,) bool: where the motion along gravity turns from falling to rising."""
    down = gravity / np.linalg.norm(gravity)
    h = -(x @ down)  # height along "up"
    v = np.diff(h)
    c = np.zeros(len(x), bool)
    c[1:-1] = (v[:-1] < -1e-4) & (v[1:] > 1e-4)
    # Resting or rolling: barely moving along gravity at the lowest height seen so far.
    low = h <= h.min() + 0.01
    c[1:][np.abs(v) < 1e-3] |= low[1:][np.abs(v) < 1e-3]
    return c


def rolling_orientation(t: np.ndarray, pos: np.ndarray, contacts: np.ndarray, gravity: np.ndarray, radius: float,
                        q0: np.ndarray, spin0: np.ndarray) -> np.ndarray:
    """Orientation consistent with the motion: rolling without slipping in contact, constant spin in flight."""
    up = -gravity / np.linalg.norm(gravity)
    q = np.empty((len(t), 4))
    q[0] = q0
    omega = np.asarray(spin0, dtype=np.float64)
    for i in range(1, len(t)):
        dt = t[i] - t[i - 1]
        v = (pos[i] - pos[i - 1]) / max(dt, 1e-9)
        if contacts[i] or contacts[i - 1]:
            omega = np.cross(up, v) / radius
        q[i] = _integrate(q[i - 1], omega, dt)
    return q


def _integrate(q: np.ndarray, omega: np.ndarray, dt: float) -> np.ndarray:
    angle = float(np.linalg.norm(omega)) * dt
    if angle < 1e-12:
        return q
    axis = omega / np.linalg.norm(omega)
    s = math.sin(angle / 2)
    dq = np.array([axis[0] * s, axis[1] * s, axis[2] * s, math.cos(angle / 2)])
    x1, y1, z1, w1 = dq
    x2, y2, z2, w2 = q
    out = np.array([w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2, w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                    w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2, w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2])
    return out / np.linalg.norm(out)


def push_out_of_mesh(pos: np.ndarray, free: np.ndarray, vertices: np.ndarray, faces: np.ndarray,
                     radius: float, floor=None) -> tuple[np.ndarray, np.ndarray]:
    """Move every state that penetrates the mesh (or the floor plane) out of it.

    G's states may sink into a surface (a bounce a little low, a roll through a slope): shown, the
    ball would vanish into the floor, and the simulation that continues from the last state would
    start inside the scene. ``free`` (n, 3) is where the physics had the ball at the same times (the
    simulation's states). A state is through a surface when the straight way from its free state to
    it crosses the mesh: it is put back in front of its nearest triangle. Any other state is where the
    physics could be (in front of a surface, behind one seen from the camera, out past an open edge
    of the mesh): it is moved only if the ball overlaps the surface, and then just away from it.
    Judging by the camera's side of each triangle instead moved the simulation's own states, rolling
    behind an occluder, by up to 1.8 m.

    (n, 3) positions in camera metres -> the corrected (n, 3) positions and the (n,) distance each
    was moved (metres).
    """
    out = np.array(pos, dtype=np.float64)
    closest, dist, tri = closest_points(vertices, faces, out)
    corners = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)[tri]]
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    through = np.einsum("ij,ij->i", out - closest, normals) < 0
    if through.any():
        through[through] = segments_cross(vertices, faces, np.asarray(free, dtype=np.float64)[through],
                                          out[through])
    depth = np.where(through, radius + dist, radius - dist)
    fix = depth > 1e-4
    radial = ~through & (dist > 1e-9)  # (a state exactly on the surface has no direction away from it)
    away = np.where(radial[:, None], (out - closest) / np.maximum(dist, 1e-12)[:, None], normals)
    out[fix] = closest[fix] + away[fix] * radius
    if floor is not None:
        h = out @ floor.normal + floor.offset
        below = h < radius
        out[below] += (radius - h[below])[:, None] * floor.normal
    moved = np.linalg.norm(out - pos, axis=1)
    return out, moved


def leaves_view(pos: np.ndarray, vertices: np.ndarray, radius: float) -> Optional[int]:
    """The first of (n, 3) camera-space states (metres) whose ball lies wholly outside the view the
    mesh covers (the cone of directions from the camera through its vertices, or behind the camera),
    i.e. that has gone out through the mesh's open border; None when every state stays in view.

    A grid mesh covers just the photo's frustum, so past its border there is nothing but the
    unbounded floor plane: a ball out there has left the scene.
    """
    V = np.asarray(vertices, dtype=np.float64)
    V = V[V[:, 2] > 1e-9]
    u, v = V[:, 0] / V[:, 2], V[:, 1] / V[:, 2]
    p = np.asarray(pos, dtype=np.float64)
    z = np.maximum(p[:, 2], 1e-9)
    m = radius / z  # the ball's angular radius, about
    out = ((p[:, 2] <= radius) | (p[:, 0] / z < u.min() - m) | (p[:, 0] / z > u.max() + m)
           | (p[:, 1] / z < v.min() - m) | (p[:, 1] / z > v.max() + m))
    bad = np.flatnonzero(out)
    return int(bad[0]) if len(bad) else None


def starting_at(traj: Trajectory, launch: Launch) -> Trajectory:
    """``traj`` with its first state exactly the launch's position (the physics records the ball
    through pybullet, which may round it, or set it on a surface it touches)."""
    pos = np.array(traj.position, dtype=np.float64)
    pos[0] = launch.position
    return replace(traj, position=pos)


def corrected_trajectory(x_corr: np.ndarray, gravity: np.ndarray, radius: float, q0, spin0) -> Trajectory:
    """(T, 3) corrected 20 Hz states -> a Trajectory with bounce contacts and rolling orientation."""
    t = np.arange(len(x_corr)) / HZ
    contacts = bounce_states(x_corr, gravity)
    q = rolling_orientation(t, x_corr, contacts, gravity, radius, np.asarray(q0, float), np.asarray(spin0, float))
    return Trajectory(t, x_corr, q, contacts, {"stage": "resim"})


def concat(a: Trajectory, b: Trajectory) -> Trajectory:
    """``b`` continues ``a`` from a's last time (b's own t starts at 0)."""
    tb = b.t[1:] + a.t[-1]
    return Trajectory(np.r_[a.t, tb], np.r_[a.position, b.position[1:]], np.r_[a.orientation, b.orientation[1:]],
                      np.r_[a.contacts, b.contacts[1:]], dict(a.meta))


def continue_launch(traj: Trajectory, spin: np.ndarray):
    """The state at the end of ``traj`` as a Launch (for re-simulating on past 1.5 s)."""
    v = (traj.position[-1] - traj.position[-2]) / (traj.t[-1] - traj.t[-2])
    return Launch(traj.position[-1].copy(), v, np.asarray(spin, float), continued=True)


def resimulate(cfg: ShotConfig, rgb: np.ndarray, Kw: Intrinsics, depth: DepthMap, geo: SceneGeometry,
               launch: Launch, simulated: Trajectory, *, raw: Optional[DepthMap] = None,
               upright: Optional[Upright] = None, camera: Optional[CameraSettings] = None,
               encoding: Optional[np.ndarray] = None):
    """Equation 3, X' = G(I, S(H(I, Z0, X0), rho)), or the part of it ``cfg.resim`` asks for.

    ``rgb`` (H, W, 3) uint8 and ``Kw`` are the processed photo's; ``depth`` and ``geo`` the scene the
    plain simulation ``simulated`` ran in. ``upright`` and ``camera`` (the shot's gravity from the
    lines or the user, and its camera settings) hold the rescaled floor upright as the first geometry
    did; without them (the evaluation's samples) the floor is the depth's own. ``raw`` is the
    network's depth before the geometry made it consistent with the floor: H rescales that one, as in
    training. ``encoding`` is the depth network's image encoding of ``rgb`` when the shot's depth pass
    already made it (else it runs here).

    The returned trajectory starts exactly at ``launch.position``: when H's rescaled scene encloses
    the launch (its simulation would have to move the ball), the depth range is kept (as it is when
    the rescaled scene shows no floor where the shot's scene has one; a scene held upright to the
    lines or the user is rescaled as a whole, floor and all), and the push-out
    of G's states leaves the first one alone. In ``full``, G's correction is weighted state by state so
    that the ball never gains energy over the launch's (0.5 |v0|^2 + |g| h0) or its first interval's,
    nor changes its velocity away from any surface (``bounded_correction``); one that carries the ball
    out of the mesh's view, where the simulation on the same scene stays in, is dropped for that
    simulation; ``info`` says so.

    Returns the final trajectory (physics rate past 1.5 s), the geometry and depth
    it lives in (the corrected ones, when H ran) and a record of what changed.
    """
    # The physics of H's rescaled scene is built once: the simulation in it and the continuation
    # after G's correction share one World (the same trajectory, bit for bit, as a fresh one).
    # Keyed by the geometry itself, not its id(): a geometry dropped on a fallback could free its id.
    worlds: list[tuple[SceneGeometry, World]] = []

    def world_of(g: SceneGeometry) -> World:
        for known, world in worlds:
            if known is g:
                return world
        worlds.append((g, World(g, cfg.physics)))
        return worlds[-1][1]

    try:
        return _resimulate(cfg, rgb, Kw, depth, geo, launch, simulated, raw, upright, camera, encoding, world_of)
    finally:
        for _, world in worlds:
            world.close()


def _resimulate(cfg, rgb, Kw, depth, geo, launch, simulated, raw, upright, camera, encoding, world_of):
    """``resimulate``'s body; ``world_of(geometry)`` gives the one World of that geometry."""
    from ..depth.learned import LearnedDepth, weights_available, weights_path

    info: dict = {"mode": cfg.resim}
    # A depth map given with --depth is a measurement (a sensor, a render, a hand-made map): the method
    # corrects simulations on estimated depth, and rescaling a measurement would only move occlusion and
    # shadows off the photo. Asked for explicitly (--resim traj / depth), a network still runs. A
    # phone's stored depth in metres (the embedded backend) is a measurement too.
    given = "--depth" if cfg.depth.backend == "file" else "the photo's own depth map"
    measured = (raw if raw is not None else depth).measured
    if measured and cfg.resim == "full":
        info.update(depth_range=f"kept: the depth map was given ({given})",
                    trajectory="kept: simulated on the given depth map (ask for --resim traj to correct it)")
        return simulated, geo, depth, info
    if not weights_available():
        raise BackendUnavailable("the re-simulation", "it needs the image encoder of the learned depth network, "
                                 "whose weights are not in the models folder; use --resim off")
    models = load_models()
    if encoding is None:
        _, encoding = LearnedDepth(weights_path()).predict(rgb, Kw)
    x0 = network_states(simulated)
    geo1, sim1, depth1 = geo, simulated, depth
    if cfg.resim == "depth" and measured:
        info["depth_range"] = f"kept: the depth map was given ({given}), so H does not rescale it"
    elif cfg.resim in ("full", "depth"):
        # H corrects the range of the network's own depth (what it was trained on), not of the map the
        # upright floor already changed.
        z0 = raw if raw is not None else depth
        z_min, z_max = correct_depth_range(models, encoding, z0.z, z0.valid, x0)
        info["depth_range_m"] = [round(z_min, 3), round(z_max, 3)]
        try:
            if geo.gravity_source in ("lines", "user", "network"):
                # With the floor held upright, the range is applied as a scale, which keeps the scene's
                # planes planar, and the upright scene of a scaled depth is the shot's scene scaled
                # (geometry.upright_scale): the same floor, the same pixels on it, the same mesh. It is
                # scaled, not built again: a second floor search on the scaled map could differ at the
                # edge of its absolute thresholds, and lose the floor.
                k = depth_scale(z0.z, z_min, z_max)
                s = upright_scale(k, cfg.geometry.scale) if geo.depth_z is not None else k
                geo_c = scaled_geometry(geo, s, f"re-simulation: H's range scales the network's depth by {k:.3f} "
                                                f"and the scene by {s:.3f}")
                z1 = depth.z * np.float32(s)
            else:
                z1 = rescale_depth(z0.z, z_min, z_max).astype(np.float32)
                geo_c = scene_geometry(z1, depth.valid, Kw, cfg.geometry, camera or cfg.camera,
                                       g=cfg.physics.gravity, seed=cfg.seed, upright=upright, measured=False,
                                       scale=cfg.geometry.scale, camera_height=cfg.camera.height_or_default)
                if geo_c.floor is None and geo.floor is not None:
                    # H's range moves the floor but does not take it away: the floor search missed it on the
                    # rescaled map (a small floor at the edge of its thresholds), and in a scene without
                    # a floor the ball falls for ever. The scene with the floor is kept.
                    raise ShotError("no floor is found in the rescaled depth, where the shot's scene has one")
                if geo_c.depth_z is not None:
                    z1 = geo_c.depth_z
            sim_c, placed = simulate(geo_c, cfg.ball, cfg.surface, launch, cfg.physics,
                                     world=world_of(geo_c))
            if not np.array_equal(placed.position, launch.position):
                # The rescaled scene encloses the start (or hides it from the camera): the user threw
                # from there, in free space the photo shows, so it is H's range that is wrong here.
                # The start is never moved; the scene is kept as it was.
                moved = float(np.linalg.norm(placed.position - launch.position))
                raise ShotError(f"the rescaled scene encloses the launch; the simulation there would move it "
                                f"{moved:.2f} m")
            sim1 = sim_c
            # The shot shows the corrected scene: occlusion and shadows use this depth too.
            geo1 = geo_c
            depth1 = replace(depth, z=z1,
                             source=f"{depth.source}, range rescaled by H to [{z_min:.2f}, {z_max:.2f}] m")
        except ShotError as exc:  # e.g. the rescaled scene now lies in front of the throw's start
            info["depth_range"] = f"kept: the throw cannot run in the rescaled scene ({exc})"
    sim1 = starting_at(sim1, launch)
    if cfg.resim == "depth":
        return sim1, geo1, depth1, info
    rng = np.random.default_rng(cfg.seed)
    s1 = network_states(sim1)
    x_g = update_trajectory(models, encoding, s1, float(rng.standard_normal()))
    if cfg.resim == "full":
        # The launch is where the user threw from: G keeps it, and the weighting never moves it.
        x, w, moved = bounded_correction(s1, x_g, launch, geo1, cfg.ball.radius, WEIGHT_STEP, ENERGY_ATOL, MIDAIR)
        if w.min() < 1.0:
            info["correction_weight_min"] = round(float(w.min()), 2)
            info["fallback"] = (f"G's correction would gain the ball energy or turn it in mid-air: it is taken at a "
                                f"smaller weight there (in full on {int((w[1:] == 1.0).sum())} of {len(w) - 1} "
                                f"states, down to {w.min():g} of its size)")
    else:
        x = x_g.copy()
        x[0] = launch.position
        x[1:], moved = push_out_of_mesh(x[1:], s1[1:], geo1.vertices, geo1.faces, cfg.ball.radius, geo1.floor)
    info["pushed_out_m"] = round(float(moved.max()), 4)
    corrected = corrected_trajectory(x, geo1.gravity, cfg.ball.radius, sim1.orientation[0], launch.spin)
    if cfg.physics.duration > corrected.t[-1] + 1e-9:
        rest = replace(cfg.physics, duration=cfg.physics.duration - float(corrected.t[-1]))
        try:
            tail, _ = simulate(geo1, cfg.ball, cfg.surface, continue_launch(corrected, launch.spin), rest,
                               world=world_of(geo1))
        except ShotError as exc:
            if "fallback" not in info:
                raise
            info["fallback"] += f"; that failed ({exc}), so the simulation on H's corrected depth is kept"
            return sim1, geo1, depth1, info
        corrected = concat(corrected, tail)
    if cfg.resim == "full":
        # The mesh covers only the photo's view: a correction that takes the ball out past its border,
        # where the simulation on the same scene stays in, has carried it off through an open edge
        # (too fast, or pushed across the edge): that is not the scene's motion, so it is not shown.
        out = leaves_view(corrected.position, geo1.vertices, cfg.ball.radius)
        if out is not None and leaves_view(sim1.position, geo1.vertices, cfg.ball.radius) is None:
            info["fallback"] = (info["fallback"] + "; then" if "fallback" in info else "G's correction") + (
                f" carries the ball out of the scene's view at {corrected.t[out]:.2f} s, through an open edge of "
                "the mesh, where the simulation on H's corrected depth stays in: that simulation is kept")
            return sim1, geo1, depth1, info
    return corrected, geo1, depth1, info


__all__ = ["ENERGY_ATOL", "MIDAIR", "MODES", "WEIGHT_STEP", "ResimModels", "bounce_states", "bounded_correction",
           "concat", "continue_launch", "correct_depth_range", "corrected_trajectory", "energy_excess_of",
           "leaves_view", "load_models", "models_available", "network_states", "push_out_of_mesh", "rescale_depth",
           "resimulate", "rolling_orientation", "starting_at", "update_trajectory"]
