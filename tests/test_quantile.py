"""Multi-quantile tubes and MPC (thesis ch. 5): nested levels give nested tubes (Proposition 2),
each level's tube holds the true runs whose friction lies in its bounds, the cost's gradient is
the finite differences' (for both overlap measures), the one-shot study reproduces Table 5.1's
ordering, and the closed loops on the code's frictions reach the goal safely."""

from __future__ import annotations

import numpy as np
import pytest

import reachbox as rb
from reachbox.mpc.quantile import QuantileMPC, _overlap
from reachbox.studies import quantile as q


@pytest.fixture(scope="module", params=["depth", "area"])
def full(request):
    return q.planner(q.LEVELS, overlap=request.param)


def test_nested_levels_give_nested_tubes_and_each_holds_its_true_runs(full):
    box0 = rb.Box(*q.BOX0)
    rng = np.random.default_rng(3)
    u = np.column_stack([rng.uniform(-10, 10, q.MOVES), rng.uniform(-1.5, 1.5, q.MOVES)])
    tubes = full.tubes(box0, u)
    for k in range(1, len(q.LEVELS)):  # Proposition 2: a higher level's tube contains the lower's
        assert (tubes.lower[k] <= tubes.lower[k - 1]).all() and (tubes.upper[k] >= tubes.upper[k - 1]).all()
    escapes, inside = np.zeros(4, int), np.zeros(4, int)
    for _ in range(2000):
        x0, mu = rng.uniform(*q.BOX0), q.draw_mu(rng)
        xs = q.euler_run(u, x0, mu)
        for k in range(4):
            if q.MU_LOWER[k] <= mu <= q.MU_UPPER[k]:
                inside[k] += 1
                escapes[k] += int(((xs < tubes.lower[k]) | (xs > tubes.upper[k])).any())
    assert escapes.tolist() == [0, 0, 0, 0] and inside[-1] == 2000
    # the levels are probabilities of the friction's bounds (eq. 5.13's density)
    assert np.allclose(inside / 2000, q.LEVELS, atol=0.04)


def test_the_cost_gradient_is_the_finite_differences(full):
    box0 = rb.Box(*q.BOX0)
    # at the solved plan, nudged (its boxes meet the goal, so the overlap terms take part; no input
    # exactly 0: (1 - mu) u1 has a kink there, where the derivative is one-sided)
    u = full.solve(box0).u + 1e-3 * np.sin(np.arange(2 * q.MOVES)).reshape(q.MOVES, 2)
    J, g, _ = full.cost(box0, u, smooth=True, gradient=True)
    fd = np.zeros(g.size)
    for k in range(g.size):
        e = np.zeros(g.size)
        e[k] = 1e-6
        fd[k] = (full.cost(box0, u + e.reshape(u.shape), smooth=True)[0]
                 - full.cost(box0, u - e.reshape(u.shape), smooth=True)[0]) / 2e-6
    assert np.abs(g - fd).max() <= 1e-5 * np.abs(fd).max()
    assert any(p["goal"] > 0 for p in full.cost(box0, u)[2])  # the goal terms take part
    # the exact and smooth costs agree as the temperature goes to 0
    exact = full.cost(box0, u)[0]
    full.tau = 1e-5
    try:
        assert abs(full.cost(box0, u, smooth=True)[0] - exact) < 1e-2
    finally:
        full.tau = 0.02


def test_overlap_fractions():
    glo, ghi = np.array([0.0, 0.0]), np.array([1.0, 1.0])
    lo = np.array([[0.5, 0.0], [2.0, 2.0], [0.25, 0.25], [-1.0, -1.0]])
    hi = np.array([[1.5, 1.0], [3.0, 3.0], [0.75, 0.75], [2.0, 2.0]])
    frac, dl, dh = _overlap(lo, hi, glo, ghi, None)
    assert np.allclose(frac, [0.5, 0.0, 1.0, 1.0 / 9.0])
    # derivative of the half-in box in its lower X end: d/dlo (1 - lo) / (1.5 - lo) at lo = 0.5
    assert np.isclose(dl[0, 0], (-(1.0) * 1.0 + 0.5) / 1.0)
    # the thesis code's depth: per axis min(hi - glo, ghi - lo) / width, the area while neither
    # interval holds the other (the first box), more for a box inside (0.75 / 0.5 per axis) or
    # around the set (2 / 3 per axis), 0 apart
    frac, dl, dh = _overlap(lo, hi, glo, ghi, None, "depth")
    assert np.allclose(frac, [0.5, 0.0, 2.25, 4.0 / 9.0])
    # a box inside, off the kink in x (ghi - lo = 0.7 < hi - glo = 0.8): fx = (ghi - lo) / w, so
    # d fx / d lo = -1 / w + fx / w, times the y factor (y sits on the kink: both depths 0.75)
    lo2, hi2 = np.array([[0.3, 0.25]]), np.array([[0.8, 0.75]])
    frac, dl, dh = _overlap(lo2, hi2, glo, ghi, None, "depth")
    fx, fy = (ghi[0] - lo2[0, 0]) / 0.5, 0.75 / 0.5  # x: ghi - lo = 0.7 < hi - glo = 0.8
    assert np.isclose(frac[0], fx * fy)
    assert np.isclose(dl[0, 0], (-1.0 / 0.5 + fx / 0.5) * fy)
    with pytest.raises(ValueError, match="overlap must be one of"):
        _overlap(lo, hi, glo, ghi, None, "volume")


def test_study_reproduces_table_5_1_ordering_the_same_on_a_process_pool():
    serial = q.quantile_oneshot_study(plot=False, trials=300, executor="serial")
    assert serial["tube_escapes"] == 0
    o = serial["ordering"]
    assert o["reckless_most_goals"] and o["reckless_hits_obstacle"] and o["full_beats_conservative"] \
        and o["full_and_conservative_safe"]
    for name in q.STRATEGIES:
        assert serial["strategies"][name]["plan_seconds"] < 10.0
    pooled = q.quantile_oneshot_study(plot=False, trials=300, executor="process")
    for name in q.STRATEGIES:
        for key in ("goal_hits", "obstacle_hits", "tube_escapes"):
            assert pooled["strategies"][name][key] == serial["strategies"][name][key]


def test_bad_input():
    sys_ = q._model()
    b = [rb.ConstantBounds([0.175], [0.3]), rb.ConstantBounds([0.1], [0.6])]
    kw = dict(dt=0.1, moves=5, u_bounds=q.U_BOUNDS, goal=q.GOAL, unsafe=q.UNSAFE)
    with pytest.raises(ValueError, match=r"levels must lie in \(0, 1\]"):
        QuantileMPC(sys_, (0.0, 1.0), b, **kw)
    with pytest.raises(ValueError, match=r"levels must lie in \(0, 1\]"):
        QuantileMPC(sys_, (0.5, 1.2), b, **kw)
    with pytest.raises(ValueError, match="strictly increasing"):
        QuantileMPC(sys_, (1.0, 0.25), b[::-1], **kw)
    with pytest.raises(ValueError, match="not nested"):
        QuantileMPC(sys_, (0.25, 1.0), [b[1], b[0]], **kw)
    with pytest.raises(ValueError, match="one bounds object per level"):
        QuantileMPC(sys_, (0.25, 0.5, 1.0), b, **kw)
    with pytest.raises(ValueError, match="dims"):
        QuantileMPC(sys_, (0.25, 1.0), b, dims=(0, 7), **kw)
    with pytest.raises(ValueError, match="goal must be a box.*above"):
        QuantileMPC(sys_, (0.25, 1.0), b, **{**kw, "goal": ([1.0, 0.0], [0.0, 1.0])})
    with pytest.raises(ValueError, match="u_bounds"):
        QuantileMPC(sys_, (0.25, 1.0), b, **{**kw, "u_bounds": ([0.0], [1.0])})
    with pytest.raises(ValueError, match="overlap must be one of"):
        QuantileMPC(sys_, (0.25, 1.0), b, **{**kw, "overlap": "volume"})
    with pytest.raises(ValueError, match="overlap must be one of"):
        q.quantile_mpc_study(plot=False, trials=1, overlap="volume")
    with pytest.raises(ValueError, match="unknown executor"):
        q.quantile_oneshot_study(plot=False, trials=2, executor="grid")
    with pytest.raises(ValueError, match="has no option 'trials'"):
        rb.studies.run("vehicle-reach", "/tmp/never", trials=3)


def test_closed_loop_reaches_the_goal_safely_and_inside_its_predictions():
    # one friction inside every level's bounds (0.2) and one outside the Reckless level's (0.485,
    # Fig. 5.3's): every strategy reaches the goal, no obstacle hit, no true state outside the
    # predicted box of a level whose bounds hold mu
    for mu in (0.2, 0.485):
        for name, levels in q.STRATEGIES.items():
            r = q.mpc_run(levels, mu)
            assert r["steps"] is not None and r["steps"] <= 25, (name, mu, r["steps"])
            assert r["obstacle_hits"] == 0 and r["outside_predicted"] == 0
            assert q._in(q.GOAL, *r["states"][-1, :2])
            # the total |a| (Table 5.2's column), recovered from the speeds: v+ = v + dt a (1 - mu)
            dv = np.diff(r["states"][:, 3])
            assert r["total_acceleration"] == pytest.approx(np.abs(dv).sum() / (q.DT * (1 - mu)), rel=1e-9)


def test_closed_loop_study_on_the_codes_frictions():
    # Table 5.2's setting (the code's 10 frictions and overlap measure): every closed loop reaches
    # the goal, nobody hits the obstacle or leaves a predicted box whose bounds hold mu; the
    # code's step count is ours minus one. (The thesis's ordering, Full fewest, is not asserted:
    # on these 10 frictions Full ties Conservative, and rounding-level changes swap them; over 100
    # frictions Full needs 0.16 +- 0.07 moves fewer, BENCHMARKS.md.)
    res = q.quantile_mpc_study(plot=False)
    assert res["overlap"] == "depth" and res["obstacle_hits"] == 0
    for name in q.STRATEGIES:
        st = res["strategies"][name]
        assert st["reached"] == 10 and st["outside_predicted"] == 0
        assert st["code_steps_mean"] == pytest.approx(st["steps_mean"] - 1)
        assert 0 < st["total_acceleration_mean"] <= 10.0 * st["steps_mean"]  # |a| <= 10 per move
    assert sorted(r["mu"] for r in res["runs"]) == sorted(q.code_friction(k) for k in range(10))
    for n, v in res["full_minus"].items():  # the paired comparison is the runs'
        d = [r["Full"]["steps"] - r[n]["steps"] for r in res["runs"]]
        assert v["mean_difference"] == pytest.approx(np.mean(d)) and v["fewer"] + v["same"] + v["more"] == 10
        assert v["fewer"] == sum(x < 0 for x in d) and v["standard_error"] >= 0


def test_closed_loop_frictions_are_the_codes_draws():
    # the code: np.random.seed(269); fr = np.random.rand(10); trial 7 (its "ex 8") is Fig. 5.3's
    # mu = 0.485; every draw lies on the density's support, half of them below 0.2 on average
    mus = [q.code_friction(k) for k in range(10)]
    assert q.code_friction(7) == pytest.approx(0.48514, abs=1e-5)
    assert all(0.1 <= m <= 0.6 for m in mus) and q.code_friction(3) == mus[3]
    many = np.array([q.code_friction(k) for k in range(0, 400, 7)])
    assert 0.3 < (many <= 0.2).mean() < 0.7
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="k must be an integer"):
            q.code_friction(bad)
