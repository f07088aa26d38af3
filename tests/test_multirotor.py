"""Ch. 2.6.3 (multirotor exploring a wind field): the transform, the feedback linearization, and
the safety sets' invariance against the true saturated closed loop by Monte Carlo."""

from __future__ import annotations

import numpy as np
import pytest

import reachbox as rb
from reachbox.invariance import is_forward_invariant, project_box
from reachbox.studies import multirotor as mr


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    return mr.multirotor_explore_study(tmp_path_factory.mktemp("fig"), rounds=2, leg_seconds=2.0)


def test_figure_is_written(study):
    import pathlib

    (path,) = study["figures"]
    assert pathlib.Path(path).stat().st_size > 50_000


def test_transform_is_the_balanced_real_jordan_form():
    tr = mr.Transform.of(mr.K)
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], list(mr.K)])
    np.testing.assert_allclose(tr.Tinv @ A @ tr.T, tr.Lam, atol=1e-10)
    l1, a, b = tr.Lam[0, 0], tr.Lam[1, 1], tr.Lam[1, 2]
    assert l1 < 0 and a < 0 and 0 < b < -a and tr.Lam[2, 1] == -b
    # s^3 + 17 s^2 + 68 s + 100: the closed loop's characteristic polynomial
    np.testing.assert_allclose(np.poly(np.linalg.eigvals(tr.Lam)), [1, 17, 68, 100], rtol=1e-12)
    d = tr.Tinv @ np.array([0.0, 1.0, 0.0])  # the wind's direction: each face pushed by its decay rate
    np.testing.assert_allclose(np.abs(d), [-l1, -a - b, -a - b], rtol=1e-12)
    with pytest.raises(ValueError, match="complex pair"):
        mr.Transform.of(np.array([-1.0, -1.0, -0.1]))


def test_feedback_linearization_is_exact():
    """The physical model (th, tau, with (zeta, u2) = M^-1 v) traces the triple integrators."""
    tr = mr.Transform.of(mr.K)
    winds = tuple(mr._wind(g) for g in mr.true_winds())
    s0 = mr.equilibrium_state(tr, winds)
    s0[[0, 1, 2, 3]] += [0.3, -0.2, -0.25, 0.1]
    path = mr.fly(s0, None, winds, tr, None, seconds=2.0, dt=0.002)
    xi = mr.simulate_safety_loop(mr.xi_of_states(s0)[None], winds, 2.0, dt=0.002)[:, 0]
    np.testing.assert_allclose(mr.xi_of_states(path), xi, atol=1e-7)
    assert path[:, 5].min() > 1.0  # thrust stays away from the singular tau = 0


def test_saturation_table_bounds_the_residual_exactly():
    coord = rb.LinearCoord([1.0])
    t = rb.GridBounds([mr.saturation_table(coord)])
    rng = np.random.default_rng(3)
    for _ in range(200):
        a, b = np.sort(rng.uniform(-300, 300, 2))
        lo, hi = t.query([a], [b])
        v = np.linspace(a, b, 2001)
        h = mr.sat(v) - v
        assert lo[0, 0] <= h.min() and h.max() <= hi[0, 0]
        assert h.min() - lo[0, 0] < 1.0 + 1e-6 and hi[0, 0] - h.max() < 1.0 + 1e-6  # one cell of slack at most


def test_sets_avoid_obstacles_and_theorem6_is_never_smaller(study):
    assert study["obstacle_free"] and study["theorem6_at_least_theorem3"] and study["flights_inside"]
    rounds = study["rounds"]
    assert len(rounds) == 3 and all(r["r6"] > 0 for r in rounds)
    assert rounds[-1]["r6"] > rounds[0]["r6"]  # observations near the corners let the set grow
    for r in rounds:
        for o in mr.OBSTACLES:
            assert not r["rect6"].intersects(o)
        assert r["seconds6"] < 5.0 and r["seconds3"] < 5.0


def test_safety_set_holds_true_trajectories(study):
    """10^4 true trajectories (vertices + uniform) of the saturated loop in the true winds stay in
    the final Theorem 6 cube for 5 s; the true winds lie inside the GP bounds over the set."""
    tr, box, bounds = study["transform"], study["final_box6"], study["final_bounds"]
    ex, winds = study["explorer"], study["winds"]
    assert is_forward_invariant(ex.sys, box, bounds, disturbance="face")
    rect = project_box(box, ex.C)
    for k in range(2):
        s = np.linspace(rect.lower[k], rect.upper[k], 400)
        x = np.zeros((s.size, 6))
        x[:, 3 * k] = s  # any z with this output: query the table at the output value itself
        q = np.linalg.lstsq(ex.C[k:k + 1], s[None], rcond=None)[0].T
        lo, hi = bounds.query(q, q)
        assert np.all(lo[:, k] <= winds[k](s)) and np.all(winds[k](s) <= hi[:, k])
    T6, T6i = tr.full()
    rng = np.random.default_rng(11)
    n = 10_000
    corners = np.array(np.meshgrid(*[[0.0, 1.0]] * 6)).reshape(6, -1).T
    u = np.vstack([corners, rng.uniform(0, 1, (n - corners.shape[0], 6))])
    z0 = box.lower + u * box.width
    traj = mr.simulate_safety_loop(z0 @ T6.T, winds, 5.0)
    zs = traj @ T6i.T
    worst = float(np.max(np.maximum(box.lower - zs, zs - box.upper)))
    assert worst <= 1e-9, f"a true trajectory leaves the safety set by {worst:.3e}"
    # and the trajectories do explore the set: they are not all pinned at its centre
    assert np.max(np.abs(zs - box.center) / (0.5 * box.width)) > 0.9


def test_a_larger_cube_is_rejected_on_a_face(study):
    """Twice the safety cube fails Theorem 6: the embedding points out of some face."""
    ex, box = study["explorer"], study["final_box6"]
    big = rb.Box.from_center(box.center, box.width)  # half-widths doubled
    chk = is_forward_invariant(ex.sys, big, study["final_bounds"], disturbance="face")
    assert not chk.invariant
    assert all(chk.d_lower[i] < 0 for i in chk.failing_lower) and all(chk.d_upper[i] > 0 for i in chk.failing_upper)
    assert chk.failing_lower or chk.failing_upper
