"""Cost-aware MPC with optimised confidence levels (thesis ch. 4, Algorithms 2-3) on the ch. 4.5
multirotor: exact gradients w.r.t. inputs and multipliers, an optimistic plan where the
pessimistic problem has none (re-verified, its probability constraint exact), true runs with
winds inside the chosen bounds staying in the plan's tube, bad input."""

from __future__ import annotations

import numpy as np
import pytest

import reachbox as rb
from reachbox.gp import GaussianProcess, GPBounds
from reachbox.models import planar_quadrotor
from reachbox.mpc import FinalIn
from reachbox.mpc.optimistic import ForceL1, OptimisticMPC, coverage

A = np.array([[1.0, 1.0], [0.25, -0.25]])  # [u1, u2] = A [F1, F2], L = 1/2
GOAL = FinalIn(np.array([-1, -8, 0, -8, -np.pi, -np.pi]), np.array([1, 8, 10, 8, np.pi, np.pi]))
U_BOUNDS = ([-100.0, -6 * np.pi], [100.0, 6 * np.pi])
X0 = np.array([0.0, 0.0, 3.0, 0.0, 0.0, 0.0])
HOVER = np.column_stack([np.full(7, 9.81), np.zeros(7)])


@pytest.fixture(scope="module")
def setting():
    """One of ch. 4.5's seeded winds: GP means through z = -2:2:12 (values U(-4, 4), U(-2, 2)),
    learned from observations at z = 0, 1, 2, 3 (sf = 5, l = 2, sn = 0.1)."""
    rng = np.random.default_rng(0)
    nodes = np.arange(-2, 13, 2.0)
    true = [GaussianProcess(2.0, 25.0, 0.01).fit(nodes[:, None], rng.uniform(-a, a, nodes.size)) for a in (4, 2)]
    zs = np.array([0.0, 1.0, 2.0, 3.0])
    learned = [GaussianProcess(2.0, 25.0, 0.01).fit(zs[:, None], g.predict(zs[:, None])[0]) for g in true]
    grid = np.linspace(-4, 16, 201)
    gpb = GPBounds(learned, ["x2", "x2"], [grid, grid], s_lo=3.0, s_hi=3.0, multipliers=("beta_lo", "beta_hi"))
    return planar_quadrotor(), gpb, learned


def _mpc(setting, p, **kw):
    q, gpb, _ = setting
    return OptimisticMPC(q, gpb, dt=0.1, steps_per_move=2, moves=7, u_bounds=U_BOUNDS, constraints=[GOAL], p=p,
                         input_cost=ForceL1(A, scale=0.2), **kw)


def test_gradients_in_inputs_and_multipliers_are_the_finite_differences(setting):
    mpc = _mpc(setting, 0.3)
    box0 = rb.Box(X0 - 0.01, X0 + 0.01)
    u = np.column_stack([np.full(7, 12.0), 0.3 * np.sin(np.arange(7))])
    beta = (1.2, 0.7)
    J, dJ, g, G = mpc.evaluate(box0, u, beta)
    fd, fg = np.zeros_like(dJ), np.zeros_like(G)
    for k in range(dJ.size):
        e = np.zeros(dJ.size)
        e[k] = 1e-6
        up = mpc.evaluate(box0, u + e[:-2].reshape(7, 2), (beta[0] + e[-2], beta[1] + e[-1]))
        dn = mpc.evaluate(box0, u - e[:-2].reshape(7, 2), (beta[0] - e[-2], beta[1] - e[-1]))
        fd[k], fg[:, k] = (up[0] - dn[0]) / 2e-6, (up[2] - dn[2]) / 2e-6
    assert np.abs(dJ - fd).max() <= 1e-5 * np.abs(fd).max()
    # the multipliers' columns (the tables' slopes through the engine) and the probability row
    assert np.abs(G[:, -2:] - fg[:, -2:]).max() <= 1e-5 * np.abs(fg[:, -2:]).max()
    assert np.isclose(g[-1], coverage(*beta) - 0.3)
    # the inputs' columns: equal where the embedding is smooth along the perturbation (the
    # roll input reaches sin / cos decompositions with kinks)
    rel = np.abs(G[:, :-2] - fg[:, :-2]).max(axis=0) / np.maximum(np.abs(fg[:, :-2]).max(axis=0), 1e-12)
    assert np.median(rel) < 1e-5
    # a wider level only widens the tube: the goal margins fall as a multiplier grows
    assert (G[:-1, -2:] <= 1e-9).all()


def test_optimism_finds_a_certified_plan_where_pessimism_has_none(setting):
    q, gpb, learned = setting
    box0 = rb.Box(X0 - 0.01, X0 + 0.01)
    pess = _mpc(setting, None).solve(box0, warm_start=HOVER)
    assert not pess.feasible and pess.beta == (3.0, 3.0), "3 sigma bounds leave no plan into the goal"
    opt = _mpc(setting, 0.2, max_iter=300).solve(box0, warm_start=HOVER, beta0=(0.5, 0.5))
    assert opt.feasible and opt.margin >= 0 and opt.probability >= 0.2
    assert opt.probability == coverage(*opt.beta) and all(0 <= b <= 3 for b in opt.beta)
    # the plan's tube is the fresh tube of the chosen bounds: its final box is in the goal
    assert GOAL.margins(opt.tube.lower, opt.tube.upper, None, None, None).g.min() >= 0
    # true runs with winds inside the chosen bounds (mu + s sigma, s in [-beta_lo, beta_hi], a
    # fixed s per run) stay in the tube (RK4 at a tenth of the tube's step)
    rng = np.random.default_rng(1)
    n = 300
    x = rng.uniform(box0.lower, box0.upper, (n, 6))
    s = np.column_stack([rng.uniform(-opt.beta[0], opt.beta[1], n) for _ in range(2)])
    sched = np.repeat(opt.u, 2, axis=0)

    def wind(x):
        out = np.empty((x.shape[0], 2))
        for k, gp in enumerate(learned):
            mu, sd = gp.predict(x[:, 2:3])
            out[:, k] = mu + s[:, k] * sd
        return out

    h, worst = 0.01, 0.0
    for k in range(14):
        for _ in range(10):
            f = lambda y: q.eval(y, np.broadcast_to(sched[k], (n, 2)), wind(y))
            k1 = f(x)
            k2 = f(x + 0.5 * h * k1)
            k3 = f(x + 0.5 * h * k2)
            k4 = f(x + h * k3)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        worst = max(worst, float(np.max(np.maximum(opt.tube.lower[k + 1] - x, x - opt.tube.upper[k + 1]))))
    assert worst <= 0.0, f"a true run left the tube by {worst}"


def test_a_plan_below_the_probability_level_is_rejected(setting):
    # a solver stopped at once with multipliers below p's level: not certified whatever it says
    box0 = rb.Box(X0 - 0.01, X0 + 0.01)
    r = _mpc(setting, 0.9, max_iter=1).solve(box0, warm_start=HOVER, beta0=(0.1, 0.1))
    assert r.probability < 0.9 and not r.feasible
    assert "probability" in r.margins


def test_bad_input(setting):
    q, gpb, learned = setting
    with pytest.raises(ValueError, match=r"p must lie in \(0, 1\]"):
        _mpc(setting, 0.0)
    with pytest.raises(ValueError, match=r"p must lie in \(0, 1\]"):
        _mpc(setting, 1.5)
    with pytest.raises(ValueError, match="above what beta_max"):
        _mpc(setting, 0.999)
    plain = GPBounds(learned, ["x2", "x2"], [np.linspace(-4, 16, 21)] * 2, s_lo=3.0, s_hi=3.0)
    with pytest.raises(ValueError, match="multipliers"):
        OptimisticMPC(q, plain, 0.1, 2, 7, U_BOUNDS, [GOAL], 0.5)
    same = GPBounds(learned, ["x2", "x2"], [np.linspace(-4, 16, 21)] * 2, s_lo=3.0, s_hi=3.0,
                    multipliers=("beta", "beta"))
    with pytest.raises(ValueError, match="distinct names"):
        OptimisticMPC(q, same, 0.1, 2, 7, U_BOUNDS, [GOAL], 0.5)
    with pytest.raises(ValueError, match="square"):
        ForceL1(np.ones((2, 3)))


def test_a_feasibility_phase_certifies_the_first_step_of_table_4_1(setting):
    # from x0 = [-4.5, 0, 3, ...] the first plan must end in the goal: SQP from a tilting warm
    # start ends infeasible, the feasibility phase finds a certified plan at p = 0.2
    q, gpb, _ = setting
    x0 = np.array([-4.5, 0.0, 3.0, 0.0, 0.0, 0.0])
    box0 = rb.Box(x0 - 1e-3, x0 + 1e-3)
    warm = np.column_stack([np.full(7, 12.0), np.array([-1.5, 0, 0, 1.5, 1.5, 0, -1.5])])
    r = _mpc(setting, 0.2, max_iter=300).solve(box0, warm_start=warm, beta0=(1.0, 1.0))
    assert r.feasible and r.margin >= 0 and r.probability >= 0.2
    assert GOAL.margins(r.tube.lower, r.tube.upper, None, None, None).g.min() >= 0


def test_table_4_1_runs_of_seed_0():
    """The optimistic-mpc study's runs on seed 0: pessimism and Opt0.2 reach the goal; the
    pessimistic run's true states stay in their tubes (its bounds hold the wind: 3 sigma); every
    optimistic plan's multipliers satisfy the probability constraint."""
    from scipy.stats import norm

    from reachbox.studies.optimistic import fly

    pess = fly(0, None)
    assert pess["status"] == "goal" and pess["outside_predicted"] == 0, pess
    opt = fly(0, 0.2)
    assert opt["status"] == "goal", opt
    assert opt["betas"] and all(norm.cdf(bh) - norm.cdf(-bl) >= 0.2 - 1e-9 for bl, bh in opt["betas"])
    assert all(np.isfinite(r["cost"]) and r["cost"] > 0 for r in (pess, opt))


def test_table_4_1_summary_and_the_codes_selection(tmp_path, monkeypatch):
    """The study's table from given runs: means over the seeds where every strategy reached the
    goal, and the thesis code's selection (the seeds where the oracle cost less than both Opt4 and
    pessimism)."""
    import reachbox.studies.optimistic as o

    names = ["Pessimism", *(o.strategy_name(p) for p in o.LEVELS), "Oracle"]
    costs = {0: dict.fromkeys(names, 50.0) | {"Oracle": 20.0},  # selected
             1: dict.fromkeys(names, 50.0) | {"Oracle": 60.0},  # the oracle above Opt4: not selected
             2: dict.fromkeys(names, 50.0) | {"Opt4": 10.0}}  # Opt4 below the oracle: not selected

    def trial(seed):
        return {n: {"status": "goal", "cost": c, "fallbacks": 0, "outside_predicted": 0, "step_seconds": [0.1]}
                for n, c in costs[seed].items()}

    monkeypatch.setattr(o, "trial", trial)
    res = o.optimistic_mpc_study(tmp_path, plot=False, trials=3)
    assert res["complete_seeds"] == 3 and res["strategies"]["Oracle"]["mean"] == pytest.approx(130 / 3)
    sel = res["code_selection"]
    assert sel["seeds"] == 1 and sel["means"]["Oracle"] == 20.0 and sel["means"]["Opt4"] == 50.0
    assert res["best_optimistic"] == "Opt4" and res["best_optimistic_beats_pessimism"]
