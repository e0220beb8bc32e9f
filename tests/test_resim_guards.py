"""The re-simulation's guards, on synthetic rooms with a stand-in for G: the launch is never moved,
the energy check's reference is the launch, and a correction never carries the ball out through
an open edge of the mesh (the escaping clip of the paper split's evaluation)."""
from __future__ import annotations

import numpy as np
import pytest

from bouncecomp.camera import Intrinsics
from bouncecomp.config import GeometrySettings, PhysicsSettings, ShotConfig
from bouncecomp.depth.base import DepthMap
from bouncecomp.geometry import scene_geometry
from bouncecomp.physics import Launch, simulate
from bouncecomp.resim import resimulate as rs
from bouncecomp.resim.clip import HZ, T
from bouncecomp.trajectory import midair_events

K = Intrinsics(fx=110.0, fy=110.0, cx=80.0, cy=60.0, width=160, height=120)
CAMERA_HEIGHT = 1.2
BACK_WALL = 4.0


def room_depth(scale: float = 1.0) -> np.ndarray:
    """(120, 160) float32 metres: a level floor CAMERA_HEIGHT below the camera and a wall facing it at
    BACK_WALL, seen by K, every distance times ``scale``."""
    v, u = np.mgrid[0:K.height, 0:K.width].astype(np.float64) + 0.5
    y = (v - K.cy) / K.fy  # y down: the floor is where a ray meets y = CAMERA_HEIGHT first
    with np.errstate(divide="ignore"):
        floor = np.where(y > 1e-6, CAMERA_HEIGHT / y, np.inf)
    return (np.minimum(floor, BACK_WALL) * scale).astype(np.float32)


def geometry(z: np.ndarray):
    return scene_geometry(z, np.ones(z.shape, bool), K, GeometrySettings(), ShotConfig().camera, seed=0)


def config(mode: str = "full") -> ShotConfig:
    return ShotConfig(resim=mode, physics=PhysicsSettings(duration=(T - 1) / HZ))


@pytest.fixture
def stand_ins(monkeypatch):
    """resimulate without networks: H's range and G's output are whatever a test sets."""
    from bouncecomp.depth import learned

    state = {"range": None, "G": lambda x: x}
    monkeypatch.setattr(learned, "weights_available", lambda: True)
    monkeypatch.setattr(rs, "load_models", lambda folder=None: None)
    monkeypatch.setattr(rs, "correct_depth_range", lambda models, enc, z, valid, x0: state["range"])
    monkeypatch.setattr(rs, "update_trajectory", lambda models, enc, x, z: state["G"](np.array(x, np.float64)))
    return state


def throw(cfg, z, launch, state, z_range=None):
    """The plain simulation on depth ``z``, then ``resimulate`` as the shot runs it."""
    depth = DepthMap(z, np.ones(z.shape, bool), "metric", "learned")
    geo = geometry(z)
    sim, launch = simulate(geo, cfg.ball, cfg.surface, launch, cfg.physics)
    state["range"] = z_range or (float(z.min()), float(z.max()))
    rgb = np.zeros((K.height, K.width, 3), np.uint8)
    final, geo1, _, info = rs.resimulate(cfg, rgb, K, depth, geo, launch, sim, encoding=np.zeros(8))
    return launch, sim, final, geo1, info


def test_the_launch_stays_where_it_was_thrown_from_when_the_corrected_room_encloses_it(stand_ins):
    """H shrinks the room to half its size: its back wall (2 m) now stands in front of a throw
    from 3 m. The corrected scene would have to move the start; the start is kept, exactly."""
    cfg = config("full")
    z = room_depth()
    launch = Launch(np.array([0.1, 0.2, 3.0]), np.array([0.3, 0.0, -0.5]), np.zeros(3))
    half = (float(z.min()) * 0.5, float(z.max()) * 0.5)
    # The premise: the plain simulation starts at the launch, the corrected room's would not.
    _, placed = simulate(geometry(rs.rescale_depth(z, *half).astype(np.float32)), cfg.ball, cfg.surface,
                         launch, cfg.physics)
    assert np.linalg.norm(placed.position - launch.position) > 0.5
    stand_ins["G"] = lambda x: x + np.r_[0.0, np.full(len(x) - 1, 0.02)][:, None]  # G moves every later state
    start, sim, final, geo1, info = throw(cfg, z, launch, stand_ins, half)
    assert np.array_equal(start.position, launch.position)
    assert np.array_equal(final.position[0], launch.position)
    assert "encloses the launch" in info["depth_range"]
    assert "depth_range_m" in info and np.array_equal(geo1.vertices, geometry(z).vertices)  # the room as it was
    # Every mode starts there too.
    for mode in ("depth", "traj"):
        _, _, final, _, _ = throw(config(mode), z, launch, stand_ins, half)
        assert np.array_equal(final.position[0], launch.position)


def test_a_rescaled_scene_whose_floor_search_misses_the_floor_is_not_used(stand_ins, monkeypatch):
    """H rescales the room by 10%, and the floor search of the rescaled map finds no floor (a stand-in
    for a small floor at the edge of its thresholds: product10k's test sample 182 fell 10 m so).
    A scale cannot take a floor away: the shot's scene, with its floor, is kept."""
    from dataclasses import replace

    build = rs.scene_geometry
    monkeypatch.setattr(rs, "scene_geometry", lambda *a, **k: replace(build(*a, **k), floor=None))
    cfg = config("depth")
    z = room_depth()
    launch = Launch(np.array([0.0, 0.0, 2.5]), np.array([0.2, 0.0, 0.3]), np.zeros(3))
    _, sim, final, geo1, info = throw(cfg, z, launch, stand_ins, (float(z.min()) * 1.1, float(z.max()) * 1.1))
    assert "no floor is found in the rescaled depth" in info["depth_range"]
    assert geo1.floor is not None and np.array_equal(geo1.vertices, geometry(z).vertices)
    assert np.array_equal(final.position, sim.position)
    assert final.position[:, 1].max() < CAMERA_HEIGHT  # y is down: the ball stays above the floor
    # Without the stand-in the rescaled room keeps its floor and is used.
    monkeypatch.setattr(rs, "scene_geometry", build)
    _, _, _, geo1, info = throw(cfg, z, launch, stand_ins, (float(z.min()) * 1.1, float(z.max()) * 1.1))
    assert "depth_range" not in info and geo1.floor is not None and not np.array_equal(geo1.vertices,
                                                                                       geometry(z).vertices)


def test_push_out_never_moves_the_first_state_even_inside_the_mesh(stand_ins):
    """The launch sits 1 cm off the floor, well within the ball's radius: a push-out of state 0
    would lift it; it is the launch, so it stays, and only the later states are pushed out."""
    cfg = config("traj")
    z = room_depth()
    geo = geometry(z)
    floor_y = CAMERA_HEIGHT  # where the level floor is below the camera
    launch = Launch(np.array([0.0, floor_y - 0.01, 2.5]), np.array([0.4, 0.0, 0.0]), np.zeros(3))
    sim = rs.Trajectory(np.arange(T) / HZ, np.tile(launch.position, (T, 1)), np.tile([0, 0, 0, 1.0], (T, 1)),
                        np.zeros(T, bool), {})
    depth = DepthMap(z, np.ones(z.shape, bool), "metric", "learned")
    final, _, _, info = rs.resimulate(cfg, np.zeros((120, 160, 3), np.uint8), K, depth, geo, launch, sim,
                                      encoding=np.zeros(8))
    assert np.array_equal(final.position[0], launch.position)
    assert info["pushed_out_m"] > 0.01  # the later states, as deep in the floor, were lifted
    from bouncecomp.geometry import closest_points

    _, d, _ = closest_points(geo.vertices, geo.faces, final.position[1:])
    assert (d >= cfg.ball.radius - 1e-6).all() and closest_points(geo.vertices, geo.faces, launch.position)[1][0] < 0.02


def test_energy_reference_is_the_launch_so_a_first_step_that_gains_is_caught():
    """G's output flies at twice the launch speed from its first step on: measured against its own
    first step (nets.energy_excess) it never gains; against the launch it gains at once."""
    g = np.array([0.0, 9.81, 0.0])
    launch = Launch(np.array([0.0, 0.0, 2.0]), np.array([0.5, -1.0, 0.0]), np.zeros(3))
    n = 10  # 0.45 s, before it would reach a floor
    t = np.arange(n)[:, None] / HZ
    fast = launch.position + 2 * launch.velocity * t + 0.5 * g * t ** 2
    true = launch.position + launch.velocity * t + 0.5 * g * t ** 2
    assert rs.energy_excess_of(fast, g).max() == 0  # the old reference misses it
    excess = rs.energy_excess_of(fast, g, launch)
    # 0.5 (4 - 1) |v0|^2 = 1.875 J/kg more than the launch, less the tolerance (5% of 0.6 m of fall).
    assert excess.shape == (n - 1,) and excess[0] > 1.0
    # The true flight gains nothing against its launch (chord energies fall 0.03 J/kg short of it).
    assert rs.energy_excess_of(true, g, launch).max() == 0


def gains(x, g, launch):
    """The largest energy gain (J/kg) of 20 Hz states over the launch or over their own first interval."""
    return float(max(rs.energy_excess_of(x, g, launch).max(), rs._excess_over_first(x, g).max()))


def test_a_first_step_that_gains_energy_is_weighted_down_until_nothing_gains(stand_ins):
    """Through resimulate: G's correction jumps 60 cm sideways in its first step and then follows the
    simulated path. Against its own first step nothing after it gains (the old check passed it);
    against the launch it gains at once. The weighting lowers the correction where it gains, so the
    clip shown gains nothing, and it starts at the launch."""
    cfg = config("full")
    z = room_depth()
    launch = Launch(np.array([0.0, 0.3, 2.5]), np.array([0.6, -0.8, 0.0]), np.zeros(3))
    jump = np.r_[0.0, np.full(T - 1, 0.6)][:, None] * np.array([1.0, 0.0, 0.0])
    stand_ins["G"] = lambda x: x + jump
    _, sim, final, _, info = throw(cfg, z, launch, stand_ins)
    g = np.array([0.0, 9.81, 0.0])
    s1 = rs.network_states(sim)
    assert rs.energy_excess_of(s1 + jump, g).max() == 0 and gains(s1 + jump, g, launch) > 1.0  # the premise
    x = rs.network_states(final)
    assert gains(x, g, launch) <= rs.ENERGY_ATOL
    assert info["correction_weight_min"] < 1 and "smaller weight" in info["fallback"]
    np.testing.assert_array_equal(final.position[0], launch.position)


def own_scene_midair(x, geo, radius):
    """How many of the clip's velocity changes happen with no surface of its own scene in reach."""
    return sum(off for _, off in midair_events(x, geo.gravity, radius, lambda q: rs._clearance(q, geo), HZ))


def test_the_weights_fall_where_the_correction_gains_and_stay_whole_elsewhere(stand_ins):
    """bounded_correction on a simulated throw: G's states are the simulation's with a blip of 20 cm up
    at state 11 alone, in flight. The weights fall around the blip, change by at most WEIGHT_STEP from
    state to state, and stay 1 far from it; no interval gains and nothing turns in mid-air. A
    correction that agrees with the simulation is taken whole."""
    cfg = config("full")
    z = room_depth()
    launch = Launch(np.array([0.0, 0.3, 2.5]), np.array([0.3, -3.0, 0.5]), np.zeros(3))  # lands at 0.8 s
    _, sim, _, geo, _ = throw(cfg, z, launch, stand_ins)
    g, r = np.array([0.0, 9.81, 0.0]), cfg.ball.radius
    s1 = rs.network_states(sim)
    x_g = s1.copy()
    x_g[11, 1] -= 0.2
    assert own_scene_midair(x_g, geo, r) > 0 and own_scene_midair(s1, geo, r) == 0  # the premise
    x, w, _ = rs.bounded_correction(s1, x_g, launch, geo, r)
    assert gains(x, g, launch) <= rs.ENERGY_ATOL and own_scene_midair(x, geo, r) == 0
    assert w[11] < 1 and w[1] == 1 and w[-1] == 1
    assert np.abs(np.diff(w[1:])).max() <= rs.WEIGHT_STEP + 1e-12
    np.testing.assert_allclose(x, s1 + w[:, None] * (x_g - s1), atol=1e-12)
    x, w, _ = rs.bounded_correction(s1, s1, launch, geo, r)
    assert (w == 1).all() and np.allclose(x[1:], s1[1:])


def test_a_correction_that_turns_in_mid_air_is_weighted_down_there(stand_ins, monkeypatch):
    """G's states stop moving sideways at state 6, in flight: the ball loses energy (so the energy
    bound lets it be) but turns with nothing in reach. The shown clip has no such turn; without the
    mid-air rule it keeps it."""
    cfg = config("full")
    z = room_depth()
    launch = Launch(np.array([0.0, 0.3, 2.5]), np.array([0.8, -0.5, 0.5]), np.zeros(3))

    def stops_sideways(x):
        out = x.copy()
        out[6:, 0] = x[6, 0]
        return out

    stand_ins["G"] = stops_sideways
    _, sim, final, geo, info = throw(cfg, z, launch, stand_ins)
    r = cfg.ball.radius
    assert own_scene_midair(stops_sideways(rs.network_states(sim)), geo, r) > 0  # the premise
    assert own_scene_midair(rs.network_states(final), geo, r) == 0 and "smaller weight" in info["fallback"]
    monkeypatch.setattr(rs, "MIDAIR", False)
    _, _, final, geo, info = throw(cfg, z, launch, stand_ins)
    assert own_scene_midair(rs.network_states(final), geo, r) > 0 and "fallback" not in info


def test_a_correction_heading_out_through_an_open_edge_is_not_shown(stand_ins, monkeypatch):
    """The escaping clip, in essentials: the mesh covers the photo's view and ends at its border; G's
    correction carries the ball sideways out through the left border while the simulation on the
    same scene stays in view. The guard holds even with the energy bound lifted."""
    monkeypatch.setattr(rs, "ENERGY_ATOL", np.inf)
    cfg = config("full")
    z = room_depth()
    launch = Launch(np.array([0.0, 0.3, 2.5]), np.array([0.2, -0.5, 0.0]), np.zeros(3))
    drift = np.linspace(0.0, -4.0, T)[:, None] * np.array([1.0, 0.0, 0.0])  # 4 m to the left in 1.45 s
    stand_ins["G"] = lambda x: x + drift
    _, sim, final, geo1, info = throw(cfg, z, launch, stand_ins)
    assert rs.leaves_view(sim.position, geo1.vertices, cfg.ball.radius) is None  # the premise
    assert rs.leaves_view(rs.network_states(sim) + drift, geo1.vertices, cfg.ball.radius) is not None
    assert "out of the scene's view" in info["fallback"]
    assert rs.leaves_view(final.position, geo1.vertices, cfg.ball.radius) is None
    np.testing.assert_array_equal(final.position, rs.starting_at(sim, launch).position)
    # A correction that stays in view is kept.
    stand_ins["G"] = lambda x: x + 0.1 * drift
    _, _, final, _, info = throw(cfg, z, launch, stand_ins)
    assert "fallback" not in info and final.meta.get("stage") == "resim"


def test_push_out_judges_a_state_by_the_way_from_where_the_physics_had_the_ball():
    """A strip of floor (y = 1, y down) ending at x = 1. A state below the floor's level, beside its
    open edge, reached from beside the strip, is where the physics could be: it stays (judged by its
    nearest triangle's side, it was put on top of the floor, 0.45 m away). One overlapping the edge is
    moved only away from it. One that went through the strip from above is put back above it; the
    simulation's own state under the strip (it rolled round the edge) is left where it is."""
    v = np.array([[-1, 1, 1], [1, 1, 1], [1, 1, 3], [-1, 1, 3]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    r = 0.05
    beside, free = np.array([[1.3, 1.3, 2.0]]), np.array([[1.3, 0.9, 2.0]])
    out, moved = rs.push_out_of_mesh(beside, free, v, f, r)
    assert moved[0] == 0 and np.array_equal(out, beside)
    touching = np.array([[1.03, 1.01, 2.0]])  # 3.2 cm from the edge: overlaps it
    out, moved = rs.push_out_of_mesh(touching, free, v, f, r)
    d = out[0] - np.array([1.0, 1.0, 2.0])
    assert np.linalg.norm(d) == pytest.approx(r) and d[0] > 0 and d[1] > 0  # away, not across
    under = np.array([[0.0, 1.2, 2.0]])
    out, _ = rs.push_out_of_mesh(under, np.array([[0.0, 0.9, 2.0]]), v, f, r)
    assert out[0, 1] == pytest.approx(1 - r)
    out, moved = rs.push_out_of_mesh(under, under, v, f, r)
    assert moved[0] == 0 and np.array_equal(out, under)


def test_with_the_floor_upright_the_rescaled_scene_is_the_shot_scene_scaled(stand_ins, monkeypatch):
    """Gravity from the lines: H's range is a scale k of the network's depth, and the rescaled scene is the
    shot's scene made upright_scale(k) times larger (sqrt(k) under the default blended scale rule), with
    its floor; the floor is not searched for again (a second search could lose it)."""
    import math

    from bouncecomp.geometry import Upright

    cfg = config("depth")
    z = room_depth()
    valid = np.ones(z.shape, bool)
    up = Upright(np.array([0.0, 1.0, 0.0]), 0.9, "lines")
    geo = scene_geometry(z, valid, K, GeometrySettings(), ShotConfig().camera, seed=0, upright=up, measured=False,
                         scale=cfg.geometry.scale)
    assert geo.gravity_source == "lines" and geo.floor is not None and geo.depth_z is not None
    raw = DepthMap(z, valid, "metric", "learned")
    depth = DepthMap(geo.depth_z, valid, "metric", "learned")
    launch = Launch(np.array([0.0, 0.0, 2.5]), np.array([0.2, 0.0, 0.3]), np.zeros(3))
    sim, launch = simulate(geo, cfg.ball, cfg.surface, launch, cfg.physics)
    stand_ins["range"] = (float(z.min()) * 1.44, float(z.max()) * 1.44)

    def no_second_search(*args, **kwargs):
        raise AssertionError("the rescaled scene was built again")

    monkeypatch.setattr(rs, "scene_geometry", no_second_search)
    rgb = np.zeros((K.height, K.width, 3), np.uint8)
    final, geo1, depth1, info = rs.resimulate(cfg, rgb, K, depth, geo, launch, sim, raw=raw, upright=up,
                                              encoding=np.zeros(8))
    s = math.sqrt(1.44)
    assert cfg.geometry.scale == "blend" and "depth_range" not in info
    assert np.array_equal(geo1.vertices, geo.vertices * s) and np.array_equal(geo1.faces, geo.faces)
    assert geo1.floor.offset == pytest.approx(geo.floor.offset * s) and np.array_equal(geo1.gravity, geo.gravity)
    assert np.array_equal(depth1.z, geo.depth_z * np.float32(s))
    assert np.array_equal(final.position[0], launch.position)
    assert final.position[:, 1].max() < geo1.floor.offset  # y is down: the ball stays above the scaled floor
