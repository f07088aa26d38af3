"""Ch. 3.4.1: Algorithm 1 on the autonomous vehicle on an icy road (Figure 3.1).

The true friction loss ``g(X, Y)`` (a GP mean through eight points, clipped to [0, 0.8]) slows the
acceleration, ``v' = (1 - g) a`` (eq. 3.11). A GP learns g from one noisy observation per step,
its ``mu -/+ 3 sigma`` table over (X, Y) (Lipschitz margins, intersected with [0, 0.8]) bounds the
tube of the bicycle (``bicycle(disturbance="friction")``), and :class:`SafeLearningController`
plans 4 moves of 7 RK4 steps (0.05 s per move): a goal plan when one is certified (run to its
end), else exploration (eq. 3.18 with alpha = 5) ending in the safe set, else the stored plan and
the braking safety controller ``a = -v / Ts``, ``delta = 0``.

Caveat, measured rather than assumed: Algorithm 1's guarantee (Theorem 8) needs the safe set to
be invariant under the safety controller. With eq. 3.13's |v| <= 50 it is not (braking at |a| <= 600
on ice with g up to 0.8 takes up to 10 m); the study therefore counts, on the true plant, the true
states inside an unsafe box and those outside the tube certified for the move being run, and
reports how often the safety controller acted. The safety controller saturates at the input bound
600 (the code's 1000 lies outside U).
"""

from __future__ import annotations

import math
import pathlib

import numpy as np

from ..gp import GaussianProcess, GPBounds
from . import algorithm1
from ..models import bicycle
from ..mpc import Avoid, CenterStd, FinalIn, GoalDistance, SafeLearningController, TubeMPC, run_closed_loop
from ..system import System
from .. import trace as _t

TRUE_POINTS = np.array([(-2, 0, -0.01), (0, 0, -0.01), (1, 0, 0.1), (2, 1, 0.2), (5, 0, 0.0), (5, 5, 0.2),
                        (5, -5, -0.01), (7, 0, 0.1)])
SF, LS, SN = 0.01, 1.5, 0.001  # signal variance, length scale, noise std (case_studies.md conventions)
UNSAFE = [((0.5, 2.0), (2.0, 3.5)), ((0.5, -3.5), (2.0, -2.0)), ((3.0, -1.0), (4.5, 1.0)), ((-2.0, 5.0), (7.0, 6.0)),
          ((-2.0, -6.0), (7.0, -5.0))]
GOAL = ([5.0, -5.0, -2 * math.pi, -15.0], [7.0, 5.0, 2 * math.pi, 15.0])  # eq. 3.14
SAFE = ([-2.0, -5.0, -2 * math.pi, -50.0], [0.0, 5.0, 2 * math.pi, 50.0])  # eq. 3.13
TS, SPM, MOVES = 0.05, 7, 4
U_BOUNDS = ([-600.0, -math.pi / 3], [600.0, math.pi / 3])


def true_friction() -> tuple[GaussianProcess, System]:
    """(the true g as a GP's mean, the true plant: eq. 3.9 with eq. 3.11)."""
    g = GaussianProcess(LS, SF, SN ** 2).fit(TRUE_POINTS[:, :2], TRUE_POINTS[:, 2])
    alpha, X = g._alpha.copy(), g.X.copy()
    lr, lf = 3.3, 2.2

    def f(x, u, w, t):
        px, py, psi, v = x
        s = 0.0
        for a, (cx, cy) in zip(alpha, X):
            s = s + a * SF * _t.exp(-0.5 * (((px - cx) / LS) ** 2 + ((py - cy) / LS) ** 2))
        gval = _t.clip(s, 0.0, 0.8)
        beta = _t.atan(lr / (lf + lr) * _t.tan(u[1]))
        return [v * _t.cos(psi + beta), v * _t.sin(psi + beta), v / lr * _t.sin(beta), (1.0 - gval) * u[0]]

    return g, System(f, n=4, m=2, name="icy_road_true")


def g_true(gp: GaussianProcess, xy: np.ndarray) -> float:
    return float(np.clip(gp.predict(np.atleast_2d(xy), return_std=False)[0], 0.0, 0.8))


def run_icy_road(seed: int = 0, max_steps: int = 40, verbose: bool = False, max_iter: int = 40) -> dict:
    """One closed-loop run of Algorithm 1 (seeded: observation noise, initial-state perturbation)."""
    rng = np.random.default_rng(seed)
    true_gp, plant = true_friction()
    model = bicycle(disturbance="friction")
    learn = GaussianProcess(LS, SF, SN ** 2)
    init = np.array([(x, y) for x in (-2.0, -1.0, 0.0) for y in (0.0, -2.0, 2.0)])
    learn.fit(init, [g_true(true_gp, p) + SN * rng.normal() for p in init])
    grid = [np.arange(-3.0, 9.01, 0.25), np.arange(-7.0, 7.01, 0.25)]
    gpb = GPBounds([learn], [["x0", "x1"]], [grid], sqrt_beta=3.0, clip=(0.0, 0.8), outside=(0.0, 0.8))
    w = gpb.update()
    avoid = [Avoid(lo, hi, dims=[0, 1]) for lo, hi in UNSAFE]
    dt = TS / SPM
    # obstacle avoidance is not convex: restart on either side (steering left / right)
    sides = [np.array([[a, dl]] * MOVES) for a in (150.0, 0.0) for dl in (0.25, -0.25)]
    # (a 1 cm backoff: without it SLSQP can end exploration plans a hair short of the safe set, the
    # exact re-verification rejects them, and seed 1 explores for 40 steps; with 2 cm seed 10 does)
    kw = dict(max_iter=max_iter, restarts=sides, restart_margin=1.0, backoff=0.01)
    # the goal problem's screen (TubeMPC(screen=)): while exploring, the goal problem is hopeless and
    # would run to the iteration limit in every working-set round (MPC step median 189 -> 114 ms over
    # the 20 seeds). It costs seed 13 a move (6 instead of 5: a goal attempt 3.7 from feasible after
    # 40 iterations became feasible after 97); the other 19 runs are the same. Not the explore
    # problem: a slow success abandoned there becomes a fallback move.
    # (stop_feasible: a certified goal plan is run to its end whatever its cost, so its solve ends
    # at the first certified iterate: MPC step median 104 -> 73 ms over the 20 seeds, the same
    # steps to the goal in every one)
    goal_mpc = TubeMPC(model, w, dt, SPM, MOVES, U_BOUNDS, avoid + [FinalIn(*GOAL)], GoalDistance([6.0, 0.0, 0.0, 0.0]),
                       screen=(20, 3.0), stop_feasible=True, **kw)
    explore = CenterStd(learn, dims=[0, 1], goal=[6.0, 0.0], alpha=5.0)
    # (the explore problem at 25 iterations, not max_iter: its plans ran to the limit while
    # feasible, refining the information gain. Session 22, 20 seeds: step median 46 -> 37 ms,
    # solving time 3.7 -> 2.5 s, median moves to the goal 6 -> 5, every seed reaching it, 0 unsafe,
    # 0 outside; at 30: 38 ms, the same median)
    safe_mpc = TubeMPC(model, w, dt, SPM, MOVES, U_BOUNDS, avoid + [FinalIn(*SAFE)], explore,
                       **{**kw, "max_iter": min(max_iter, 25)})
    brake = lambda x: np.array([float(np.clip(-x[3] / TS, -600.0, 600.0)), 0.0])
    ctrl = SafeLearningController(goal_mpc, safe_mpc, brake)
    x0 = np.array([-1.5, 0.0, 0.0, 0.0]) + rng.normal(0, [0.02, 0.02, 0.005, 0.0])

    def observe(x):
        learn.add(x[None, :2], [g_true(true_gp, x[:2]) + SN * rng.normal()])
        return gpb.update()

    r = run_closed_loop(ctrl, plant, x0, max_steps=max_steps, observe=observe,
                        unsafe=[(lo, hi, [0, 1]) for lo, hi in UNSAFE], goal=GOAL, goal_center=[6.0, 0.0],
                        goal_dims=[0, 1], fine=4, verbose=verbose)
    r["seed"] = seed
    r["observations"] = learn.n_observations
    return r


def mpc_icy_road_study(out: str | pathlib.Path = "out", plot: bool = True, seeds: int = 20, max_steps: int = 40) -> dict:
    print("ch. 3.4.1 icy road, Algorithm 1: bicycle, GP friction loss mu +- 3 sigma, 4 moves of 7 RK4 steps")
    res, runs = algorithm1.campaign(run_icy_road, seeds, max_steps, 18 * 60.0, "thesis ~18 min")
    if plot:
        res["figures"] = [algorithm1.figure(
            runs[0], pathlib.Path(out), dims=[0, 1], unsafe=UNSAFE,
            regions=[(GOAL, "tab:green", "goal"), (SAFE, "tab:blue", "safe")], limits=((-2.5, 8), (-6.5, 6.5)),
            labels=("X", "Y"), title="Figure 3.1: Algorithm 1 on the icy road", name="fig_3_1_icy_road.png",
            size=(7, 4.5), loc="upper left")]
    return res
