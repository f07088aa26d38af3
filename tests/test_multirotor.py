"""Ch. 2.6.3 (multirotor exploring a wind field): the transform, the feedback linearization, and
the safety sets' invariance against the true closed loop by Monte Carlo, for the thesis's
configuration (unit eigenvectors, linear safety controller) and for the saturated controller."""

from __future__ import annotations

import pathlib

import numpy as np
import pytest

import reachbox as rb
from reachbox.invariance import is_forward_invariant, project_box
from reachbox.studies import multirotor as mr

A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], list(mr.K)])
WINDS = tuple(mr._wind(g) for g in mr.true_winds())
CORNERS = np.array(np.meshgrid(*[[0.0, 1.0]] * 6)).reshape(6, -1).T


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    return mr.multirotor_explore_study(tmp_path_factory.mktemp("fig"), rounds=2, leg_seconds=2.0)


def mc_worst_escape(tr, box, saturated, n=10_000, seconds=5.0, seed=11):
    """Worst escape of n true trajectories (the 64 vertices + uniform) of the safety loop."""
    T6, T6i = tr.full()
    rng = np.random.default_rng(seed)
    u = np.vstack([CORNERS, rng.uniform(0, 1, (n - CORNERS.shape[0], 6))])
    zs = mr.simulate_safety_loop((box.lower + u * box.width) @ T6.T, WINDS, seconds, saturated=saturated) @ T6i.T
    return float(np.max(np.maximum(box.lower - zs, zs - box.upper))), zs


@pytest.mark.parametrize("normalization", ["unit", "balanced"])
def test_transform_is_a_real_jordan_form(normalization):
    tr = mr.Transform.of(mr.K, normalization)
    np.testing.assert_allclose(tr.Tinv @ A @ tr.T, tr.Lam, atol=1e-10)
    l1, a, b = tr.Lam[0, 0], tr.Lam[1, 1], tr.Lam[1, 2]
    assert l1 < 0 and a < 0 and 0 < b < -a and tr.Lam[2, 1] == -b
    # s^3 + 17 s^2 + 68 s + 100: the closed loop's characteristic polynomial
    np.testing.assert_allclose(np.poly(np.linalg.eigvals(tr.Lam)), [1, 17, 68, 100], rtol=1e-12)
    if normalization == "unit":
        np.testing.assert_allclose(np.linalg.norm(tr.T[:, 0]), 1.0)
        np.testing.assert_allclose(np.linalg.norm(tr.T[:, 1]) ** 2 + np.linalg.norm(tr.T[:, 2]) ** 2, 1.0)
    else:  # the wind's direction: each face pushed by its decay rate
        np.testing.assert_allclose(np.abs(tr.Tinv @ [0.0, 1.0, 0.0]), [-l1, -a - b, -a - b], rtol=1e-12)
    with pytest.raises(ValueError, match="complex pair"):
        mr.Transform.of(np.array([-1.0, -1.0, -0.1]))
    with pytest.raises(ValueError, match="normalization"):
        mr.Transform.of(mr.K, "nope")


@pytest.mark.parametrize("saturated", [False, True])
def test_feedback_linearization_is_exact(saturated):
    """The multirotor itself (th, tau; (zeta, u2) = M^-1 v) traces the triple integrators."""
    xi0 = mr.equilibrium_xi(WINDS) + [0.3, -0.2, 0.5, -0.25, 0.1, -0.4]
    path = mr.simulate_physical(mr.physical_state(xi0), WINDS, 2.0, dt=0.002, saturated=saturated)
    xi = mr.simulate_safety_loop(xi0[None], WINDS, 2.0, dt=0.002, saturated=saturated)[:, 0]
    np.testing.assert_allclose(mr.xi_of_states(path), xi, atol=1e-7)
    assert path[:, 5].min() > 1.0  # thrust stays away from the singular tau = 0
    np.testing.assert_allclose(mr.thrust(xi), path[:, 5], atol=1e-7)


def test_saturation_table_bounds_the_residual_exactly():
    t = rb.GridBounds([mr.saturation_table(rb.LinearCoord([1.0]))])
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
    assert study["bounds_hold"] and study["min_thrust"] > 0
    rounds = study["rounds"]
    assert len(rounds) == 3 and all(r["r6"] > 0 for r in rounds)
    assert rounds[0]["r6"] > 1.5 * rounds[0]["r3"]  # fig. 2.7: Theorem 3's set is visibly smaller at first
    assert rounds[-1]["r6"] > 1.3 * rounds[0]["r6"]  # observations near the corners let the set grow
    assert rounds[-1]["rect6"].upper[1] > 5.9  # ... up to the obstacle above
    for r in rounds:
        for o in mr.OBSTACLES:
            assert not r["rect6"].intersects(o) and not r["rect3"].intersects(o)
        assert r["seconds6"] < 5.0 and r["seconds3"] < 5.0


def test_figure_is_written(study):
    (path,) = study["figures"]
    assert pathlib.Path(path).stat().st_size > 50_000


def test_safety_set_holds_true_trajectories(study):
    """10^4 true trajectories of the safety loop in the true winds stay in the final Theorem 6
    cube for 5 s; the true winds lie inside the GP bounds over the set."""
    tr, box, ex = study["transform"], study["final_box6"], study["explorer"]
    assert is_forward_invariant(ex.sys, box, study["final_bounds"], disturbance="face")
    assert ex.bounds_hold(WINDS, project_box(box, ex.C))
    worst, zs = mc_worst_escape(tr, box, saturated=False)
    assert worst <= 1e-9, f"a true trajectory leaves the safety set by {worst:.3e}"
    assert np.max(np.abs(zs - box.center) / (0.5 * box.width)) > 0.9  # they do reach the faces


def test_saturated_safety_controller_is_certified_exactly():
    """With sat(K xi) in the loop the residual table keeps the certificate sound: the balanced
    cube holds 10^4 trajectories of the saturated loop; the unsaturated loop's (bigger) cube is
    not invariant for the saturated controller."""
    tr = mr.Transform.of(mr.K, "balanced")
    ex = mr.Explorer(tr, np.linspace(-40, 40, 1601), saturated=True)
    for p in (-1.0, 0.0, 1.0):
        ex.observe(p, p, float(WINDS[0](p)), float(WINDS[1](p)))
    ex.update_bounds()
    box, r, _ = ex.safety_set("face")
    assert box is not None and r > 0.5
    worst, _ = mc_worst_escape(tr, box, saturated=True)
    assert worst <= 1e-9, f"a true trajectory leaves the saturated safety set by {worst:.3e}"
    lin = mr.Explorer(tr, ex.grid, saturated=False)
    lin.gps, lin.gpb = ex.gps, ex.gpb
    lin.update_bounds()
    big, r_lin, _ = lin.safety_set("face")
    assert r_lin > 2 * r and not is_forward_invariant(ex.sys, big, ex.bounds, disturbance="face")


def test_a_larger_cube_is_rejected_on_a_face(study):
    """Twice the final cube fails Theorem 6: the embedding points out of some face (its wind
    bounds are wider there; the true wind need not push a trajectory out, so no MC claim)."""
    ex, box = study["explorer"], study["final_box6"]
    big = rb.Box.from_center(box.center, box.width)  # half-widths doubled
    chk = is_forward_invariant(ex.sys, big, study["final_bounds"], disturbance="face")
    assert not chk.invariant and (chk.failing_lower or chk.failing_upper)
    assert all(chk.d_lower[i] < 0 for i in chk.failing_lower) and all(chk.d_upper[i] > 0 for i in chk.failing_upper)
