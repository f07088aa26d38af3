"""Ch. 3.4.3: Algorithm 1 on a boat crossing a river (Figure 3.3).

State [v, psi, x, y] (``models.boat``): v' = -v + u1, psi' = 0.15 v u2, x' = v cos psi + gx(x),
y' = -v sin psi - 6 + gy(y). The river's flows gx(x), gy(y) are GP means (sf = 3, l = 2) through
the case-study points; two GPs (sn = 0.01) learn them from observations at x in {-1, 0, 1} and y in
{13, 14, 15}, then one per move, and their mu +- 3 sigma tables bound the tube. Goal: x in [9, 12]
(y in [-5, 15]); obstacles (x, y) [4, 5] x [-4, -2], [7, 8] x [2, 4], [2, 3] x [10, 12] and the
banks x < -2, x > 12, avoided at every integration step's box. 5 moves of 6 RK4 steps (0.2 s per
move); both modes minimise the box centres' distance to the goal centre (10.5, 5).

Exploration plans end in ``SAFE_END``: the safe set's x (x in [-2, 1], 0.2 inside) with |v| <= 3
and |psi| <= 0.4 (the case study's safe set allows any speed and heading, from which nothing stops
the boat before the rocks). Deviation, stated: the thesis's safety controller ``u = [-50 v, 0]``
stops the boat, and the cross flow (gx ~ 3 m/s near x = 0) then carries it out of the safe set
towards the rocks; ours (:func:`station_keeping`) holds x = -0.5 against the learned cross flow and
lets the boat drift downstream. It is not certified: the true states inside unsafe boxes and
outside the certified tubes are counted on the true plant, with the moves the safety controller
ran.
"""

from __future__ import annotations

import math
import pathlib
import numpy as np

from ..gp import GaussianProcess, GPBounds
from ..models import boat
from . import algorithm1
from ..mpc import Avoid, FinalIn, GoalDistance, SafeLearningController, TubeMPC, run_closed_loop

SF, LS, SN = 3.0, 2.0, 0.01  # signal variance, length scale, noise std (case_studies.md conventions)
GX_POINTS = np.array([(10, -3), (5, -1), (2, 2), (0, 3), (-2, 0), (-7, 1), (-10, -2)], dtype=float)
GY_POINTS = np.array([(-3, 2), (0, 1), (2, -2), (5, -2), (-5, -3), (7, -1), (9, 1), (11, 3), (13, 2)], dtype=float)
BANK = 1e3  # the banks as boxes reaching this far
UNSAFE = [((4.0, -4.0), (5.0, -2.0)), ((7.0, 2.0), (8.0, 4.0)), ((2.0, 10.0), (3.0, 12.0)),
          ((-BANK, -BANK), (-2.0, BANK)), ((12.0, -BANK), (BANK, BANK))]
GOAL = ([-5000.0, -math.pi, 9.0, -5.0], [5000.0, math.pi, 12.0, 15.0])
SAFE = ([-5000.0, -6 * math.pi, -2.0, -5.0], [5000.0, 6 * math.pi, 1.0, 15.0])
GOAL_CENTER = [10.5, 5.0]
X0 = np.array([0.0, 0.0, -1.0, 14.0])
X0_HALF = np.array([0.1, 0.1, 0.0, 0.0])
TS, SPM, MOVES = 0.2, 6, 5
U_BOUNDS = ([-500.0, -math.pi / 2], [500.0, math.pi / 2])


def true_flows() -> tuple[GaussianProcess, GaussianProcess]:
    """The true gx(x), gy(y) as GP means through the case study's points."""
    gx = GaussianProcess(LS, SF, SN ** 2).fit(GX_POINTS[:, :1], GX_POINTS[:, 1])
    gy = GaussianProcess(LS, SF, SN ** 2).fit(GY_POINTS[:, :1], GY_POINTS[:, 1])
    return gx, gy


# where exploration plans end: the safe set's x (0.2 inside its edges), slow and pointing across
# the river, so that the safety controller can hold the boat off the rocks (at v = 5000 and any
# heading, the safe set of the case study, nothing stops it before x = 2)
SAFE_END = ([-3.0, -0.4, -1.8, -5.0], [3.0, 0.4, 0.8, 15.0])
SAFE_X = -0.5  # the safety controller's station across the river (the safe set's middle)


def station_keeping(lx: GaussianProcess, k_x: float = 2.0, k_v: float = 10.0, k_psi: float = 4.0):
    """The safety controller: hold the boat at ``x = SAFE_X`` across the river against the learned
    cross flow, heading straight across, and let it drift downstream (y is not constrained outside
    the rocks). Speed loop ``v' = k_v (v_d - v)`` on ``v' = -v + u1`` with ``v_d cos psi = -mu_x(x) -
    k_x (x - SAFE_X)`` (backwards when the flow pushes towards the rocks), heading loop
    ``psi' = -k_psi psi`` on ``psi' = 0.15 v u2`` where the speed allows; saturated at U."""

    def law(x: np.ndarray) -> np.ndarray:
        v, psi, px, _ = (float(c) for c in x)
        gx = float(lx.predict([[px]], return_std=False)[0])
        v_d = (-gx - k_x * (px - SAFE_X)) / max(math.cos(psi), 0.2)
        u1 = v + k_v * (v_d - v)
        u2 = -k_psi * psi / (0.15 * v) if abs(v) > 1e-3 else 0.0
        return np.array([min(max(u1, U_BOUNDS[0][0]), U_BOUNDS[1][0]), min(max(u2, U_BOUNDS[0][1]), U_BOUNDS[1][1])])

    return law


def run_boat(seed: int = 0, max_steps: int = 40, verbose: bool = False, max_iter: int = 60) -> dict:
    """One closed-loop run of Algorithm 1 (seeded: observation noise, the initial state in its box)."""
    rng = np.random.default_rng(seed)
    gx, gy = true_flows()
    flow = lambda x: np.array([gx.predict([[x[2]]], return_std=False)[0], gy.predict([[x[3]]], return_std=False)[0]])
    model = boat()
    lx = GaussianProcess(LS, SF, SN ** 2)
    ly = GaussianProcess(LS, SF, SN ** 2)
    xs, ys = np.array([-1.0, 0.0, 1.0]), np.array([13.0, 14.0, 15.0])
    lx.fit(xs[:, None], gx.predict(xs[:, None], return_std=False) + SN * rng.normal(size=3))
    ly.fit(ys[:, None], gy.predict(ys[:, None], return_std=False) + SN * rng.normal(size=3))
    # (wide grids: a tube that leaves its table is unbounded, and a plan's tube may go far)
    grids = [np.arange(-20.0, 30.01, 0.1), np.arange(-40.0, 40.01, 0.1)]
    gpb = GPBounds([lx, ly], ["x2", "x3"], grids, sqrt_beta=3.0)
    w = gpb.update()
    avoid = [Avoid(lo, hi, dims=[2, 3]) for lo, hi in UNSAFE]
    dt = TS / SPM
    cost = GoalDistance(GOAL_CENTER, dims=[2, 3])
    # the flow pushes the boat towards the obstacles: restarts holding it back, or pushing across
    starts = [np.tile(u, (MOVES, 1)) for u in ([-2.0, 0.0], [-5.0, 0.0], [20.0, 0.0], [60.0, 0.3])]
    # (a backoff of 5 cm: SLSQP otherwise stops 1 mm short of the terminal sets and the exact
    # re-verification rejects the plan; all margins to the solver: with the 64 nearest, seed 4
    # found no plan across the river in 40 moves)
    kw = dict(max_iter=max_iter, restarts=starts, restart_margin=5.0, backoff=0.05, working_set=None)
    # (no screen of the goal problem, TubeMPC(screen=): at (20, 5) seed 4 crosses in 40 moves, not 22)
    # (stop_feasible, as the icy road's: SLSQP otherwise ran on past certified goal plans and
    # ended outside; median steps to the goal 20.5 -> 19 over the 20 seeds, seeds 2 and 4 in 8
    # instead of 25 and 22)
    goal_mpc = TubeMPC(model, w, dt, SPM, MOVES, U_BOUNDS, avoid + [FinalIn(*GOAL)], cost, stop_feasible=True, **kw)
    safe_mpc = TubeMPC(model, w, dt, SPM, MOVES, U_BOUNDS, avoid + [FinalIn(*SAFE_END)], cost, **kw)
    ctrl = SafeLearningController(goal_mpc, safe_mpc, station_keeping(lx))
    x0 = X0 + rng.uniform(-X0_HALF, X0_HALF)

    def observe(x):
        f = flow(x)
        lx.add([[x[2]]], [f[0] + SN * rng.normal()])
        ly.add([[x[3]]], [f[1] + SN * rng.normal()])
        return gpb.update()

    r = run_closed_loop(ctrl, model, x0, max_steps=max_steps, observe=observe,
                        unsafe=[(lo, hi, [2, 3]) for lo, hi in UNSAFE], goal=GOAL, goal_center=GOAL_CENTER,
                        goal_dims=[2, 3], fine=4, w=lambda t, x: flow(x), verbose=verbose)
    r["seed"] = seed
    r["observations"] = lx.n_observations
    return r


def mpc_boat_study(out: str | pathlib.Path = "out", plot: bool = True, seeds: int = 20, max_steps: int = 40) -> dict:
    """Algorithm 1 over ``seeds`` seeded runs: steps to goal, unsafe / outside-tube counts on the
    true plant, MPC step times with their tube and sensitivity evaluations; Figure 3.3 of seed 0."""
    print("ch. 3.4.3 boat on a river, Algorithm 1: flows gx(x), gy(y) learned by GPs, mu +- 3 sigma, "
          "5 moves of 6 RK4 steps")
    res, runs = algorithm1.campaign(run_boat, seeds, max_steps, None, "thesis (no step time quoted)")
    if plot:
        res["figures"] = [algorithm1.figure(
            runs[0], pathlib.Path(out), dims=[2, 3], unsafe=[(np.maximum(lo, (-3.0, -7.0)), np.minimum(hi, (13.0, 17.0)))
                                                            for lo, hi in UNSAFE],
            regions=[(GOAL, "tab:green", "goal"), (SAFE, "tab:blue", "safe")], limits=((-3, 13), (-7, 17)),
            labels=("x", "y"), title="Figure 3.3: Algorithm 1, a boat crossing a river", name="fig_3_3_boat.png",
            size=(6.5, 5.5), loc="lower right")]
    return res
