import math

import numpy as np
import pytest

from bouncecomp.config import Ball, CameraSettings, GeometrySettings, PhysicsSettings, Surface, Throw
from bouncecomp.geometry import scene_geometry
from bouncecomp.physics import Launch, resolve_throw, simulate

H = 1.5  # camera height above the floor


@pytest.fixture
def floor_geo(small_K, floor_depth):
    return scene_geometry(floor_depth, np.ones_like(floor_depth, bool), small_K, GeometrySettings(), CameraSettings())


def _ball(**kw):
    base = dict(name="test", radius=0.033, mass=0.057, restitution=0.75, drag_coefficient=0.0)
    base.update(kw)
    return Ball(**base)


def _drop(geo, ball, surface, height, duration=2.5, hz=240.0):
    start = np.array([0.0, H - height - ball.radius, 3.0])
    traj, _ = simulate(geo, ball, surface, Launch(start, np.zeros(3), np.zeros(3)),
                       PhysicsSettings(duration=duration, substep_hz=hz))
    return traj


def _apexes(traj, ball):
    h = (H - ball.radius) - traj.position[:, 1]  # height of the centre above its resting height
    return np.array([h[i] for i in range(1, len(h) - 1) if h[i] > h[i - 1] and h[i] >= h[i + 1] and h[i] > 0.005])


def test_drop_lands_at_the_analytic_time_within_one_frame(floor_geo):
    ball = _ball()
    traj = _drop(floor_geo, ball, Surface(name="rigid"), 1.0)
    t_land = traj.t[traj.bounces()[0]]
    assert abs(t_land - math.sqrt(2 * 1.0 / 9.81)) < 1 / 30


@pytest.mark.parametrize("e_ball,e_surface", [(0.75, 1.0), (0.75, 0.8), (0.9, 1.0), (0.5, 1.0)])
def test_apex_ratio_matches_square_of_effective_restitution(floor_geo, e_ball, e_surface):
    ball = _ball(restitution=e_ball)
    traj = _drop(floor_geo, ball, Surface(name="s", restitution=e_surface), 1.0)
    apex = np.r_[1.0, _apexes(traj, ball)]
    assert len(apex) >= 3
    ratios = apex[1:3] / apex[:2]
    expected = (e_ball * e_surface) ** 2
    assert np.all(np.abs(ratios / expected - 1) < 0.10), (ratios, expected)


def test_drag_slows_a_beach_ball_not_a_bowling_ball(floor_geo):
    beach = _ball(radius=0.25, mass=0.15, drag_coefficient=0.47)
    bowling = _ball(radius=0.109, mass=7.26, drag_coefficient=0.47)
    t_vacuum = math.sqrt(2 * 1.0 / 9.81)
    t_beach = _drop(floor_geo, beach, Surface(name="r"), 1.0).t
    tb = _drop(floor_geo, beach, Surface(name="r"), 1.0)
    tw = _drop(floor_geo, bowling, Surface(name="r"), 1.0)
    land_beach = tb.t[tb.bounces()[0]]
    land_bowling = tw.t[tw.bounces()[0]]
    assert land_beach > t_vacuum * 1.05  # visibly floaty
    assert abs(land_bowling - t_vacuum) < 1 / 60
    assert len(t_beach) == len(tb.t)


def test_same_throw_twice_is_identical_and_clients_do_not_leak(floor_geo):
    import pybullet

    import bouncecomp.physics as physics

    ball = _ball()
    a = _drop(floor_geo, ball, Surface(name="r"), 0.8, duration=1.0)
    b = _drop(floor_geo, ball, Surface(name="r"), 0.8, duration=1.0)
    np.testing.assert_array_equal(a.position, b.position)
    # Closed Worlds' clients are kept, reset, for the next (a few at most), and hold nothing. (Another
    # test's World still alive holds its client: only what these Worlds leave connected is counted.)
    def connected():
        return {k for k in range(1024) if pybullet.getConnectionInfo(k)["isConnected"]}

    before = connected()
    for _ in range(2 * physics._IDLE_MAX + 1):
        with physics.World(floor_geo, PhysicsSettings()):
            pass
    kept = {c._client for _, c in physics._IDLE}
    assert len(kept) <= physics._IDLE_MAX and connected() - before <= kept
    assert all(pybullet.getNumBodies(physicsClientId=k) == 0 for k in kept)


def test_a_kept_client_gives_a_fresh_clients_trajectory_bit_for_bit(floor_geo, small_K, floor_depth, monkeypatch):
    """A World on a client another World used and closed (another scene, gravity and time step, a ball
    added and removed) runs a throw exactly as on a newly connected client."""
    import bouncecomp.physics as physics

    tilted = scene_geometry(floor_depth * 0.8, np.ones_like(floor_depth, bool), small_K, GeometrySettings(),
                            CameraSettings(), g=(0.0, 9.0, 2.0))
    ball, surface = _ball(drag_coefficient=0.47), Surface(name="r")
    launch = Launch(np.array([0.1, H - 0.9, 2.5]), np.array([0.8, -1.2, 1.5]), np.array([3.0, 0.0, 1.0]))

    def throw():
        return simulate(floor_geo, ball, surface, launch, PhysicsSettings(duration=1.2))[0]

    monkeypatch.setattr(physics, "_IDLE", [])
    monkeypatch.setattr(physics, "_IDLE_MAX", 0)  # every World connects anew
    fresh = throw()
    monkeypatch.setattr(physics, "_IDLE_MAX", 1)
    simulate(tilted, ball, surface, launch, PhysicsSettings(duration=0.7, substep_hz=480.0))
    assert len(physics._IDLE) == 1
    kept = physics._IDLE[0][1]
    again = throw()
    assert physics._IDLE[0][1] is kept  # the same client ran it
    np.testing.assert_array_equal(again.position, fresh.position)
    np.testing.assert_array_equal(again.orientation, fresh.orientation)
    np.testing.assert_array_equal(again.contacts, fresh.contacts)


def test_ball_started_under_the_floor_is_moved_out_with_a_note(floor_geo, small_K, floor_depth):
    ball = _ball()
    start = np.array([0.0, H + 0.3, 3.0])  # 30 cm below the floor
    traj, launch = simulate(floor_geo, ball, Surface(name="r"), Launch(start, np.zeros(3), np.zeros(3)),
                            PhysicsSettings(duration=0.5))
    assert launch.notes
    assert launch.position[1] < H - ball.radius  # above the floor now
    assert traj.position[:, 1].max() <= H - ball.radius + 0.01


def test_default_throw_is_in_view_and_moves_away_from_the_camera(small_K, floor_depth):
    ball = _ball()
    launch = resolve_throw(Throw(), small_K, floor_depth, ball)
    assert launch.position[2] > 0.5
    assert abs(np.linalg.norm(launch.velocity) - 0.6) < 1e-9
    # Parallel to the ray through the start point: away from the camera centre.
    cos = launch.velocity @ launch.position / (np.linalg.norm(launch.velocity) * np.linalg.norm(launch.position))
    assert cos > 0.999999


def test_ball_rolls_to_a_stop_on_a_floor(floor_geo):
    ball = _ball(rolling_friction=0.05)
    start = np.array([0.0, H - ball.radius, 2.0])
    traj, _ = simulate(floor_geo, ball, Surface(name="r"), Launch(start, np.array([1.0, 0, 0]), np.zeros(3)),
                       PhysicsSettings(duration=4.0))
    v = np.linalg.norm(traj.velocity[-10:], axis=1)
    assert traj.contacts[-60:].all()  # rolling, in contact
    assert v.max() < 0.05
    assert np.ptp(traj.position[:, 0]) > 0.2  # it did roll before stopping


def test_contact_flags_mark_the_lowest_states(floor_geo):
    ball = _ball()
    traj = _drop(floor_geo, ball, Surface(name="rigid"), 1.0, duration=1.2)
    y = traj.position[:, 1]
    first = traj.bounces()[0]
    lowest = int(np.argmax(y[: first + 20]))  # the deepest point of the first bounce (camera y is down)
    assert abs(first - lowest) <= 1
    # A flagged state touches the floor: its centre is within a few mm of resting height.
    assert abs(y[first] - (H - ball.radius)) < 0.012


def test_a_world_prints_nothing(tmp_path):
    """pybullet prints its build time to the C stderr when it is imported, and "argv[0]=" when it connects:
    neither reaches a shot's progress lines or its --json."""
    import subprocess
    import sys

    code = ("import numpy as np\n"
            "from bouncecomp.geometry import SceneGeometry\n"
            "from bouncecomp.config import PhysicsSettings\n"
            "from bouncecomp.physics import World\n"
            "v = np.array([[0, 1, 1], [1, 1, 1], [0, 1, 2]], float)\n"
            "geo = SceneGeometry(v, np.array([[0, 1, 2]], np.int32), np.array([0.0, 9.81, 0.0]), None, \"user\", 1)\n"
            "World(geo, PhysicsSettings()).close()\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert out.returncode == 0, out.stderr
    assert (out.stdout, out.stderr) == ("", "")
