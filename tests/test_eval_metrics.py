"""Trajectory metrics (bouncecomp.evaluate.trajectory_metrics) on synthetic inputs with known answers.

Scene used throughout: a 10 m x 10 m floor square at y = +1.0 in camera space (1 m below the
camera, +y is down), so "up" is -y and gravity is (0, 9.81, 0).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from bouncecomp.camera import Intrinsics
from bouncecomp.evaluate.trajectory_metrics import (
    SCALE, aggregate, bootstrap_ci, energy, first_bounce, first_bounce_diff, l2_2d, l2_3d,
    midair_bounce_rate, outside_bounds, outside_room, penetration_rate, project, speed_gain,
    surface_clearance, velocity_events,
)

G = 9.81
GRAV = np.array([0.0, G, 0.0])
HZ = 20.0
R = 0.033
FLOOR_Y = 1.0
FLOOR_PLANE = (np.array([0.0, -1.0, 0.0]), 1.0)  # height = -y + 1: zero at y = 1, positive above


def floor_mesh(flip: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Two triangles covering x in [-5, 5], z in [-2, 8] at y = 1, wound so normals point up (-y)."""
    V = np.array([[-5, FLOOR_Y, -2], [5, FLOOR_Y, -2], [5, FLOOR_Y, 8], [-5, FLOOR_Y, 8]], dtype=np.float64)
    F = np.array([[0, 1, 2], [0, 2, 3]])
    return V, (F[:, ::-1].copy() if flip else F)


def drop(height: float = 1.0, e: float = 0.7, T: int = 30, v_xz=(0.0, 0.0), start=(0.0, 3.0),
         rest_speed: float = 0.2) -> np.ndarray:
    """Analytic bounce on the floor: the ball's bottom starts ``height`` above it at rest vertically,
    moves with constant horizontal velocity and bounces with restitution ``e`` (rests once the
    rebound is slower than ``rest_speed``). Sampled at 20 Hz; the centre never goes below R above the floor."""
    t = np.arange(T) / HZ
    s = np.zeros(T)  # height of the contact gap (centre height above floor minus R)
    t0, s0, v0, resting = 0.0, height, 0.0, False
    for i, ti in enumerate(t):
        while not resting:
            tc = (v0 + math.sqrt(v0 * v0 + 2 * G * s0)) / G
            if ti < t0 + tc:
                break
            v_in = v0 - G * tc
            t0, s0, v0 = t0 + tc, 0.0, -e * v_in
            resting = v0 < rest_speed
        if resting:
            s[i] = 0.0
        else:
            dtt = ti - t0
            s[i] = max(s0 + v0 * dtt - 0.5 * G * dtt * dtt, 0.0)
    x = start[0] + v_xz[0] * t
    z = start[1] + v_xz[1] * t
    return np.stack([x, FLOOR_Y - R - s, z], axis=1)


def reversal(T: int = 20, t_rev: float = 0.52, y_shift: float = 0.0) -> np.ndarray:
    """Free flight from (0, 0, 3) with v = (1, -2.5, 0.5) whose velocity flips sign at ``t_rev``."""
    t = np.arange(T) / HZ
    p0, v0 = np.array([0.0, 0.0, 3.0]), np.array([1.0, -2.5, 0.5])
    pr = p0 + v0 * t_rev + 0.5 * GRAV * t_rev ** 2
    vr = -(v0 + GRAV * t_rev)
    out = np.empty((T, 3))
    for i, ti in enumerate(t):
        if ti < t_rev:
            out[i] = p0 + v0 * ti + 0.5 * GRAV * ti ** 2
        else:
            d = ti - t_rev
            out[i] = pr + vr * d + 0.5 * GRAV * d * d
    out[:, 1] += y_shift
    return out


def rolling(T: int = 30) -> np.ndarray:
    t = np.arange(T) / HZ
    return np.stack([-1.0 + 1.5 * t, np.full(T, FLOOR_Y - R), np.full(T, 3.0)], axis=1)


# --------------------------------------------------------------------------- L2 distances

def test_l2_3d_of_a_1cm_shift_is_1e4():
    rng = np.random.default_rng(1)
    gt = rng.normal(size=(5, 30, 3)) + [0, 0, 3]
    pred = gt + [0.01, 0.0, 0.0]
    np.testing.assert_allclose(l2_3d(pred, gt), np.full(5, 1e-4), rtol=1e-9)
    assert isinstance(l2_3d(pred[0], gt[0]), float)
    assert l2_3d(pred[0], gt[0]) == pytest.approx(1e-4, rel=1e-9)
    assert l2_3d(gt, gt).tolist() == [0.0] * 5
    assert SCALE == {"l2_2d": 1e4, "l2_3d": 1e4, "perceptual": 1e2}
    with pytest.raises(ValueError):
        l2_3d(pred[:, :10], gt)


def test_project_optical_axis_and_behind_camera():
    fx, fy, cx, cy, w, h = 500.0, 480.0, 319.5, 239.5, 640, 480
    uv = project(np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 7.5]]), fx, fy, cx, cy, w, h)
    np.testing.assert_allclose(uv, [[cx / w, cy / h]] * 2)
    # one metre right and half a metre down at z = 2: (fx / 2 + cx) / w, (fy / 4 + cy) / h
    np.testing.assert_allclose(project([1.0, 0.5, 2.0], fx, fy, cx, cy, w, h), [(250 + cx) / w, (120 + cy) / h])
    assert np.all(np.isfinite(project([0.3, 0.2, -1.0], fx, fy, cx, cy, w, h)))


def test_l2_2d_of_a_known_pixel_shift():
    K = (500.0, 500.0, 319.5, 239.5, 640, 480)
    rng = np.random.default_rng(2)
    gt = np.stack([rng.uniform(-1, 1, 30), rng.uniform(-0.5, 0.8, 30), rng.uniform(2, 5, 30)], axis=1)
    du, dv = 3.0, -4.0  # pixels
    pred = gt.copy()
    pred[:, 0] += du * gt[:, 2] / K[0]
    pred[:, 1] += dv * gt[:, 2] / K[1]
    expect = (du / 640) ** 2 + (dv / 480) ** 2
    assert l2_2d(pred, gt, K) == pytest.approx(expect, rel=1e-9)
    assert l2_2d(pred, gt, Intrinsics(*K)) == pytest.approx(expect, rel=1e-9)
    # per-sample cameras: the same pixel shift, different image sizes
    K2 = np.array([K, (500.0, 500.0, 159.5, 119.5, 320, 240)])
    out = l2_2d(np.stack([pred, pred]), np.stack([gt, gt]), K2)
    np.testing.assert_allclose(out, [expect, (du / 320) ** 2 + (dv / 240) ** 2], rtol=1e-9)


# --------------------------------------------------------------------------- first bounce

def test_first_bounce_of_the_analytic_drop():
    x = drop(1.0, e=0.7)
    steps = math.sqrt(2 * 1.0 / G) * HZ  # 9.03: contact just after sample 9
    assert first_bounce(x, GRAV) == math.floor(steps) == int(np.argmin(x[:15] @ -GRAV))
    assert first_bounce(x, GRAV, refine=True) == pytest.approx(steps, abs=1e-6)
    # lands and stays (e = 0): the refined index still finds the contact time
    x0 = drop(1.0, e=0.0)
    assert first_bounce(x0, GRAV) in (9.0, 10.0)
    assert first_bounce(x0, GRAV, refine=True) == pytest.approx(steps, abs=1e-6)
    # never reaches the floor in 0.25 s, or never falls: T
    assert first_bounce(drop(1.0, T=5), GRAV) == 5.0
    assert first_bounce(rolling(), GRAV) == 30.0


def test_first_bounce_diff_batch():
    a, b = drop(1.0), drop(1.5)  # contacts at 9.03 and 11.06 steps
    assert first_bounce(np.stack([a, b]), GRAV).tolist() == [9.0, 11.0]
    np.testing.assert_allclose(first_bounce_diff(np.stack([a, b]), np.stack([b, b]), GRAV), [2.0, 0.0])
    assert first_bounce_diff(a, b, GRAV, refine=True) == pytest.approx(
        (math.sqrt(3.0 / G) - math.sqrt(2.0 / G)) * HZ, abs=1e-6)


# --------------------------------------------------------------------------- bootstrap

def test_bootstrap_ci():
    rng = np.random.default_rng(3)
    small, large = rng.normal(1.0, 1.0, 20), rng.normal(1.0, 1.0, 2000)
    for v in (small, large):
        m, lo, hi = bootstrap_ci(v)
        assert m == pytest.approx(v.mean())
        assert lo < m < hi
    w_small = np.subtract(*bootstrap_ci(small)[2:0:-1])
    w_large = np.subtract(*bootstrap_ci(large)[2:0:-1])
    assert w_large < w_small
    assert w_large == pytest.approx(2 * 1.96 / math.sqrt(2000), rel=0.2)
    assert bootstrap_ci(large)[1] < 1.0 < bootstrap_ci(large)[2]
    assert bootstrap_ci(small, seed=5) == bootstrap_ci(small, seed=5)
    assert bootstrap_ci(small, seed=5) != bootstrap_ci(small, seed=6)
    assert bootstrap_ci(np.r_[small, np.nan, np.nan]) == bootstrap_ci(small)
    assert all(math.isnan(t) for t in bootstrap_ci([]))
    assert all(math.isnan(t) for t in bootstrap_ci([np.nan]))


def test_aggregate():
    rng = np.random.default_rng(4)
    per = {"l2_3d": rng.uniform(0, 1e-3, 50), "speed_gain": rng.uniform(size=50) < 0.2}
    out = aggregate(per)
    assert set(out) == {"l2_3d", "speed_gain"}
    assert out["l2_3d"]["mean"] == pytest.approx(per["l2_3d"].mean())
    assert out["speed_gain"]["mean"] == pytest.approx(per["speed_gain"].mean())
    assert out["l2_3d"]["n"] == 50
    assert aggregate(per, scaled=True)["l2_3d"]["mean"] == pytest.approx(1e4 * per["l2_3d"].mean())


# --------------------------------------------------------------------------- penetration

def test_floor_mesh_normals_point_up():
    V, F = floor_mesh()
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    assert np.all(n[:, 1] < 0) and np.allclose(n[:, [0, 2]], 0)


@pytest.mark.parametrize("use", ["mesh", "plane"])
def test_penetration_below_and_above_the_floor(use):
    V, F = floor_mesh()
    scene = dict(vertices=V, faces=F) if use == "mesh" else dict(floor=FLOOR_PLANE)
    at = lambda y: np.array([[0.3, y, 3.0]])  # noqa: E731
    assert penetration_rate(at(FLOOR_Y + 0.01), R, **scene) == 1.0   # centre 1 cm under the floor
    assert penetration_rate(at(FLOOR_Y - 0.10), R, **scene) == 0.0   # 10 cm above
    assert penetration_rate(at(FLOOR_Y - 0.02), R, **scene) == 1.0   # in front but 13 mm into it
    assert penetration_rate(at(FLOOR_Y - R), R, **scene) == 0.0      # resting on it
    c = surface_clearance(np.array([[0.3, 0.9, 3.0], [0.3, 1.01, 3.0]]), **scene)
    np.testing.assert_allclose(c, [0.1, -0.01], atol=1e-9)
    traj = np.repeat(at(FLOOR_Y - 0.1), 30, axis=0)
    traj[[4, 11, 20], 1] = FLOOR_Y + 0.01
    assert penetration_rate(traj, R, **scene) == pytest.approx(0.1)


def test_penetration_follows_the_winding():
    V, F = floor_mesh(flip=True)  # normals now point down: above the floor is "inside"
    assert penetration_rate(np.array([[0.3, FLOOR_Y - 0.1, 3.0]]), R, V, F) == 1.0
    assert penetration_rate(np.array([[0.3, FLOOR_Y + 0.1, 3.0]]), R, V, F) == 0.0
    with pytest.raises(ValueError):
        penetration_rate(np.zeros((3, 3)), R)


# --------------------------------------------------------------------------- mid-air bounces

def test_reversal_in_free_space_is_midair():
    V, F = floor_mesh()
    x = reversal()
    assert surface_clearance(x, V, F).min() > 1.0 - 1e-9  # at least 1 m from the floor
    rate, events, midair = midair_bounce_rate(x, GRAV, R, V, F, floor=FLOOR_PLANE)
    assert (events, midair, rate) == (1, 1, 1.0)
    k0, k1 = velocity_events(x, GRAV)[0]
    assert k0 <= 0.52 * HZ <= k1 + 1


def test_same_reversal_at_the_floor_is_not_midair():
    V, F = floor_mesh()
    x = reversal()
    pr = x[0] + np.array([1.0, -2.5, 0.5]) * 0.52 + 0.5 * GRAV * 0.52 ** 2
    x = reversal(y_shift=FLOOR_Y - R - pr[1])  # the flip now happens with the ball touching the floor
    assert penetration_rate(x, R, V, F) == 0.0
    rate, events, midair = midair_bounce_rate(x, GRAV, R, V, F)
    assert (events, midair, rate) == (1, 0, 0.0)


def test_rolling_is_not_an_event():
    V, F = floor_mesh()
    assert velocity_events(rolling(), GRAV) == []
    assert midair_bounce_rate(rolling(), GRAV, R, V, F) == (0.0, 0, 0)


# --------------------------------------------------------------------------- speed gain

def test_speed_gain():
    assert not speed_gain(rolling(), GRAV)
    assert not speed_gain(drop(1.0, e=0.7), GRAV)
    assert speed_gain(drop(1.0, e=1.1), GRAV)  # rebounds to 1.21 m from a 1 m drop
    # rolling down a 20 degree ramp (constant acceleration): the estimate stays constant
    t = np.arange(30) / HZ
    th = math.radians(20.0)
    d = np.array([math.cos(th), math.sin(th), 0.0])  # downhill: +x and down (+y)
    ramp = np.array([0.0, 0.0, 3.0]) + np.outer(0.5 * t + 0.5 * G * math.sin(th) * t ** 2, d)
    e = energy(ramp, GRAV)
    np.testing.assert_allclose(e, e[0], rtol=1e-9)
    assert not speed_gain(ramp, GRAV)
    out = speed_gain(np.stack([rolling(), drop(1.0, e=1.1)]), GRAV)
    assert out.dtype == bool and out.tolist() == [False, True]


# --------------------------------------------------------------------------- out of bounds

def test_outside_bounds():
    V, _ = floor_mesh()
    lo, hi = V.min(0) - [0, 3, 0], V.max(0)  # a 3 m tall room over the floor
    inside = rolling()
    out = inside + np.linspace(0, 6, 30)[:, None] * [1.0, 0.0, 0.0]  # ends at x = 7.175
    assert not outside_bounds(inside, lo, hi)
    assert outside_bounds(out, lo, hi)
    assert not outside_bounds(out, lo, hi, margin=2.5)
    assert outside_room(out, lo, hi)
    assert outside_bounds(np.stack([inside, out]), lo, hi).tolist() == [False, True]
    tail = out.copy()
    tail[20:] = np.nan  # the last finite state (x = 4.36) decides
    assert not outside_bounds(tail, lo, hi)


# --------------------------------------------------------------------------- ground truth scores zero

@pytest.mark.parametrize("height,v_xz", [(1.0, (0.0, 0.0)), (0.7, (1.2, -0.4)), (1.63, (0.5, 0.8)),
                                         (2.2, (-2.0, 0.3)), (0.35, (0.9, 0.0))])
def test_ground_truth_bounces_score_zero(height, v_xz):
    V, F = floor_mesh()
    x = drop(height, e=0.7, T=40, v_xz=v_xz)
    assert np.all(x[:, 1] <= FLOOR_Y - R + 1e-12)
    assert penetration_rate(x, R, V, F, floor=FLOOR_PLANE) == 0.0
    rate, events, midair = midair_bounce_rate(x, GRAV, R, V, F, floor=FLOOR_PLANE)
    assert events >= 1 and midair == 0 and rate == 0.0
    assert not speed_gain(x, GRAV)
    assert first_bounce(x, GRAV, refine=True) == pytest.approx(math.sqrt(2 * height / G) * HZ, abs=1e-6)


def test_l2_2d_counts_an_off_screen_ball_as_at_most_one_image_away():
    from bouncecomp.evaluate.trajectory_metrics import l2_2d

    cam = (100.0, 100.0, 50.0, 50.0, 100.0, 100.0)
    gt = np.tile([[0.0, 0.0, 2.0]], (4, 1))  # the image centre, (0.5, 0.5)
    near_plane = gt.copy()
    near_plane[1] = [0.5, 0.0, 1e-6]  # at the camera plane: u would be in the millions
    assert l2_2d(near_plane, gt, cam) == pytest.approx((2.0 - 0.5) ** 2 / 4)
