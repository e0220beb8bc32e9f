import numpy as np
import pytest

from bouncecomp.camera import Intrinsics, project
from bouncecomp.trajectory import Trajectory, pchip, pixel_track


def _bounce_traj(hz=20.0):
    """A ball thrown sideways, bouncing once on y = 1 (camera y down) at a sample."""
    t = np.arange(0, 1.0 + 1e-9, 1 / hz)
    t_hit = 0.45
    y = np.where(t <= t_hit, 0.0 + 0.5 * 9.81 * t ** 2, 0.0)
    y_hit = 0.5 * 9.81 * t_hit ** 2
    v_up = 0.7 * 9.81 * t_hit
    after = t > t_hit
    y[after] = y_hit - v_up * (t[after] - t_hit) + 0.5 * 9.81 * (t[after] - t_hit) ** 2
    pos = np.stack([t, y, np.full_like(t, 3.0)], 1)
    contacts = np.isclose(t, t_hit)
    q = np.tile([0, 0, 0, 1.0], (len(t), 1))
    return Trajectory(t, pos, q, contacts), y_hit


def test_resample_never_rounds_a_bounce_corner_through_the_floor():
    traj, y_hit = _bounce_traj()
    assert traj.contacts.sum() == 1
    fine = traj.resample(240)
    assert fine.position[:, 1].max() <= y_hit + 1e-9
    # ...and keeps sample positions exactly.
    np.testing.assert_allclose(fine.position[::12], traj.position, atol=1e-9)


def test_resample_frame_count_and_times():
    traj, _ = _bounce_traj()
    r = traj.resample(30, duration=1.0)
    assert len(r) == 31
    np.testing.assert_allclose(np.diff(r.t), 1 / 30)
    assert r.contacts.sum() == 1


def test_frames_are_counted_as_editors_count_them():
    t = np.linspace(0.0, 3.0, 721)
    tr = Trajectory(t, np.stack([t, t ** 2, 3 + t], 1), np.tile([0, 0, 0, 1.0], (len(t), 1)), np.zeros(len(t), bool))
    for duration, fps, n in ((1.5, 30, 45), (3.0, 24, 72), (1.0, 29.97, 30), (0.01, 30, 1)):
        f = tr.frames(fps, duration)
        assert len(f) == n
        np.testing.assert_allclose(f.t, np.arange(n) / fps)  # frame k at k / fps
        np.testing.assert_allclose(f.position[:, 0], f.t)  # the states at those times
    np.testing.assert_array_equal(tr.frames(30, 1.5).position, tr.resample(30, 1.5).position[:45])


def test_orientation_interpolation_stays_unit():
    t = np.array([0.0, 1.0])
    q = np.array([[0, 0, 0, 1.0], [0, 0, np.sin(0.5), np.cos(0.5)]])
    tr = Trajectory(t, np.zeros((2, 3)), q, np.zeros(2, bool))
    r = tr.resample(10)
    np.testing.assert_allclose(np.linalg.norm(r.orientation, axis=1), 1.0)


def test_pixel_track_matches_project():
    K = Intrinsics.from_fov(640, 480, 60)
    pos = np.array([[0.0, 0.0, 2.0], [0.5, -0.2, 3.0], [0, 0, -1.0], [50.0, 0, 1.0]])
    tr = Trajectory(np.arange(4.0), pos, np.tile([0, 0, 0, 1.0], (4, 1)), np.zeros(4, bool))
    tk = pixel_track(tr, K, 0.1)
    np.testing.assert_allclose(tk["uv"][:2], project(pos[:2], K))
    assert np.isclose(tk["radius_px"][0], K.fx * 0.1 / 2.0)
    assert tk["in_view"].tolist() == [True, True, False, False]


def test_pchip_is_scipys_bit_for_bit():
    """trajectory.pchip replaces SciPy's PchipInterpolator (whose import costs a second throw 0.6 s) and must
    give the same float64 bits: interior slopes, flat and sign-changing steps, both end rules, two points,
    and queries on the knots and at the very end."""
    from scipy.interpolate import PchipInterpolator

    rng = np.random.default_rng(7)
    cases = 0
    for k in range(600):
        n = int(rng.integers(2, 30))
        x = np.cumsum(rng.uniform(1e-3, 0.1, n)) + rng.uniform(-1, 1)
        y = rng.normal(size=(n, 3))
        if k % 3 == 0:
            y[int(rng.integers(0, n))] = y[0]  # a flat step
        if k % 5 == 0:
            y = np.cumsum(np.abs(y), axis=0)  # monotone
        if k % 7 == 0:
            y[:, 1] = 0.0  # constant, with zeros
        if k % 11 == 0:
            y[:, 2] = np.where(np.arange(n) % 2, 1.0, -1.0)  # a sign change at every knot
        xq = np.sort(np.r_[rng.uniform(x[0], x[-1], 40), x, x[-1]])
        want = PchipInterpolator(x, y, axis=0)(xq)
        got = pchip(x, y, xq)
        assert got.shape == want.shape and np.array_equal(got.view(np.uint64), want.view(np.uint64)), k
        cases += n == 2
    assert cases > 0


def test_pchip_refuses_what_scipy_refuses():
    x = np.array([0.0, 0.1, 0.2])
    y = np.zeros((3, 3))
    for bad_x, bad_y in ((x, np.where(np.eye(3, dtype=bool), np.nan, 0.0)), (np.array([0.0, 0.2, 0.1]), y),
                         (np.array([0.0, 0.1, 0.1]), y), (x, np.zeros(3)), (x[:1], y[:1])):
        with pytest.raises(ValueError):
            pchip(bad_x, bad_y, x)
