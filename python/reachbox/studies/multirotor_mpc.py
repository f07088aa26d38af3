"""Ch. 3.4.2: Algorithm 1 on the planar multirotor in a wind field (Figure 3.2).

The true winds ``g1(z)``, ``g2(z)`` (GP means through the case study's points) push the vehicle
of eq. 3.19 (``planar_quadrotor``: w = [g1, g2]). Two GPs learn them from one noisy observation
per move (sn = 0.1), their ``mu -/+ 3 sigma`` tables over z bound the tube, and
:class:`SafeLearningController` plans 5 moves of 8 RK4 steps (0.2 s per move): a goal plan
(eq. 3.17, ending in the goal box) when one is certified, run to its end; else exploration
(``-sum of the box centres' altitudes``, ending in the safe set); else the stored plan and the
safety controller. Every integration step's box avoids the three unsafe boxes in (y, z).
Exploration plans end in ``SAFE_END``: the safe set's (y, z) (y within 0.5 of its walls) with
|vy|, |vz| <= 3, |th| <= 0.5, |om| <= 2 (the case study's safe set allows 30 m/s and any roll,
from which no controller keeps the vehicle off the walls).

Deviation, stated: the code's safety controller ``u = [0, sat(-50 th, 2 pi)]`` cuts the thrust,
so the vehicle falls out of the safe set (z in [-2, 0]) within a second; ours holds the position
(z = -1.5, below the walls; y clipped into [-4, 4]) against the GP mean wind: desired
accelerations ``a_y = -2 (y - y_c) - 3 vy - mu_1(z)``, ``a_z = -4 (z + 1.5) - 4 vz - mu_2(z) + a_g``, thrust
``u1 = (-sin th, cos th) . a``, roll ``u2 = -50 (th - atan2(-a_y, a_z)) - 14 om`` (the error
wrapped into [-pi, pi)), both
saturated at U. It is not certified (no invariance proof of the safe set
under it): as in the icy-road study, the true states inside unsafe boxes and outside the certified
tubes are counted on the true plant, with the number of moves the safety controller ran.
"""

from __future__ import annotations

import math
import pathlib

import numpy as np

from ..gp import GaussianProcess, GPBounds
from . import algorithm1
from ..models import planar_quadrotor
from ..mpc import Avoid, CenterSum, FinalIn, GoalDistance, SafeLearningController, TubeMPC, run_closed_loop
from ..system import System
from .. import trace as _t

G = 9.81
SF, LS, SN = 5.0, 2.0, 0.1  # signal variance, length scale, noise std (case_studies.md conventions)
G1_POINTS = np.array([(-3, 3), (0, 1), (2, 4), (5, 4), (8, 5), (10, 3)], dtype=float)
G2_POINTS = np.array([(10, 3), (5, 1), (2, 4), (0, 5), (-2, 5), (-7, 1), (-10, 6)], dtype=float)
UNSAFE = [((-6.0, -1.0), (-5.0, 10.0)), ((5.0, -1.0), (6.0, 10.0)), ((-1.0, 4.0), (1.0, 7.0))]  # (y, z)
PI = math.pi
SAFE = ([-5.0, -30.0, -2.0, -30.0, -2 * PI, -2 * PI], [5.0, 30.0, 0.0, 30.0, 2 * PI, 2 * PI])  # eq. of 3.4.2
# where exploration plans end: the safe set's (y, z) with the vehicle slow and near level, so that
# the safety controller can hold it there (at |vy| = 30 at y = 4.9 nothing stops it before the wall)
SAFE_END = ([-4.5, -3.0, -2.0, -3.0, -0.5, -2.0], [4.5, 3.0, 0.0, 3.0, 0.5, 2.0])
Z_HOLD = -1.5  # the safety controller's altitude: inside the safe set, below the walls (z >= -1)
GOAL_CENTER = np.array([0.0, 0.0, 10.0, 0.0, 0.0, 0.0])
GOAL = (list(GOAL_CENTER - [5, 8, 1, 8, PI, PI]), list(GOAL_CENTER + [5, 8, 1, 8, PI, PI]))
X0 = np.array([-3.0, 0.0, -0.25, 0.0, 0.0, 0.0])
TS, SPM, MOVES = 0.2, 8, 5
U_BOUNDS = ([-40.0, -2 * PI], [40.0, 2 * PI])
GRID = np.arange(-6.0, 16.001, 0.05)  # z nodes of the bound tables
THESIS_STEP_TIME = 9 * 60.0


def true_winds() -> tuple[GaussianProcess, GaussianProcess]:
    """The true g1(z), g2(z) as GP means through the case study's points."""
    return (GaussianProcess(LS, SF, SN ** 2).fit(G1_POINTS[:, :1], G1_POINTS[:, 1]),
            GaussianProcess(LS, SF, SN ** 2).fit(G2_POINTS[:, :1], G2_POINTS[:, 1]))


def true_plant(g1: GaussianProcess, g2: GaussianProcess) -> System:
    """Eq. 3.19 with the true winds traced in (the GP means as sums of kernels): the plant the
    closed loop runs on, by fine RK4."""
    (a1, z1), (a2, z2) = ((gp._alpha.copy(), gp.X[:, 0].copy()) for gp in (g1, g2))

    def f(x, u, w, t):
        y, vy, z, vz, th, om = x
        w1 = sum(a * SF * _t.exp(-0.5 * ((z - c) / LS) ** 2) for a, c in zip(a1, z1))
        w2 = sum(a * SF * _t.exp(-0.5 * ((z - c) / LS) ** 2) for a, c in zip(a2, z2))
        return [vy, -u[0] * _t.sin(th) + w1, vz, u[0] * _t.cos(th) - G + w2, om, u[1]]

    return System(f, n=6, m=2, name="planar_quadrotor_true")


def _mean(gp: GaussianProcess, z: float) -> float:
    return float(gp.predict(np.array([[z]]), return_std=False)[0])


def run_multirotor(seed: int = 0, max_steps: int = 60, verbose: bool = False, max_iter: int = 40) -> dict:
    """One closed-loop run of Algorithm 1 (seeded: observation noise, initial-state perturbation)."""
    rng = np.random.default_rng(seed)
    g1, g2 = true_winds()
    model, plant = planar_quadrotor(G), true_plant(g1, g2)

    learn = [GaussianProcess(LS, SF, SN ** 2), GaussianProcess(LS, SF, SN ** 2)]
    init = np.array([[-2.0], [-1.0], [0.0]])
    for gp, true in zip(learn, (g1, g2)):
        gp.fit(init, [_mean(true, z) + SN * rng.normal() for z in init[:, 0]])
    gpb = GPBounds(learn, ["x2", "x2"], [GRID, GRID], sqrt_beta=3.0)
    w = gpb.update()
    avoid = [Avoid(lo, hi, dims=[0, 2]) for lo, hi in UNSAFE]
    dt = TS / SPM
    # hovering against the wind at the start (g2 ~ 5 near the ground), climbing on either side of
    # the wall at y in [-1, 1], and straight up
    hover = np.array([[G - _mean(learn[1], X0[2]), 0.0]] * MOVES)
    sides = [hover] + [hover + [[4.0, d]] for d in (0.4, -0.4)] + [hover + [[10.0, 0.0]]]
    kw = dict(max_iter=max_iter, restarts=sides, restart_margin=1.0)
    # the goal problem's screen (TubeMPC(screen=), as the icy road's): 72 % of the hopeless goal
    # attempts are more than 1 from feasible after 20 iterations (MPC step median 280 -> 176 ms over
    # the 20 seeds); seed 19 then reaches the goal in 21 moves instead of 18, the other 19 runs are
    # the same. After 10 iterations instead of 20 (session 22, one BLAS thread, 20 seeds): step
    # median 75 -> 65.5 ms, solving time 36.3 -> 33.1 s; seed 2 reaches the goal in 29 moves instead
    # of 22, the other 19 runs are the same (after 5: 55 ms, but median 31.5 moves instead of 20;
    # with a screen depth of 0.5: 64 ms, seeds 5 and 19 7-9 moves longer).
    # (start_iterations: a goal start that stays within 1 of feasible takes max_iter iterations in
    # all, not max_iter per working-set round; the steps over 0.3 s were such starts, 0.26-0.42 s.
    # Session 22, 20 seeds: worst step 474 -> 244 ms, median 23 ms either way, median moves 15 ->
    # 15.5: seeds 4 and 17 take 24 and 26 moves instead of 16 and 15, seeds 11 and 16 one more,
    # the other 16 the same. Not the icy road's: with every problem capped it lost a landing)
    # (stop_feasible, as the icy road's: SLSQP otherwise ran on past certified goal plans and
    # ended outside; seeds 10 and 17 then reach the goal in 15 and 23 moves instead of 25 and 33)
    goal_mpc = TubeMPC(model, w, dt, SPM, MOVES, U_BOUNDS, avoid + [FinalIn(*GOAL)], GoalDistance(GOAL_CENTER),
                       screen=(10, 1.0), stop_feasible=True, start_iterations=max_iter, **kw)
    # the explore problem screened too (session 22, 20 seeds, goal screen (10, 1.0)): an explore
    # start more than 1 from feasible for 15 iterations is abandoned and the move falls back to the
    # stored plan (Algorithm 1's fallback, safe either way): step median 65.5 -> 23 ms, solving
    # time 33 -> 15 s, median moves to the goal 20 -> 15 (every seed reaches it; 0 unsafe, 0
    # outside). After 10 iterations: 39 ms, seed 4 no longer reaches the goal in 60 moves; after
    # 20: 29 ms, worst 553 ms; after 30: 38 ms; depth 2 after 20: 33 ms, worst 610 ms.
    safe_mpc = TubeMPC(model, w, dt, SPM, MOVES, U_BOUNDS, avoid + [FinalIn(*SAFE_END)], CenterSum(2, -1.0),
                       screen=(15, 1.0), **kw)

    def safety(x):
        # hold the position (y clipped into the safe set, z = -1) against the GP mean wind:
        # desired accelerations, the thrust along them and the roll towards them
        y, vy, z, vz, th, om = (float(v) for v in x)
        ay = -2.0 * (y - min(max(y, -4.0), 4.0)) - 3.0 * vy - _mean(learn[0], z)
        az = -4.0 * (z - Z_HOLD) - 4.0 * vz - _mean(learn[1], z) + G
        u1 = -ay * math.sin(th) + az * math.cos(th)
        err = (th - math.atan2(-ay, az) + PI) % (2 * PI) - PI  # the roll error, wrapped
        u2 = -50.0 * err - 14.0 * om
        return np.array([min(max(u1, -40.0), 40.0), min(max(u2, -2 * PI), 2 * PI)])

    ctrl = SafeLearningController(goal_mpc, safe_mpc, safety)
    x0 = X0 + rng.normal(0, [0.02, 0.0, 0.02, 0.0, 0.0, 0.0])

    def observe(x):
        for gp, true in zip(learn, (g1, g2)):
            gp.add(np.array([[x[2]]]), [_mean(true, x[2]) + SN * rng.normal()])
        return gpb.update()

    r = run_closed_loop(ctrl, plant, x0, max_steps=max_steps, observe=observe,
                        unsafe=[(lo, hi, [0, 2]) for lo, hi in UNSAFE], goal=GOAL, goal_center=GOAL_CENTER[[0, 2]],
                        goal_dims=[0, 2], fine=4, verbose=verbose)
    r["seed"] = seed
    r["observations"] = learn[0].n_observations
    return r


def mpc_multirotor_study(out: str | pathlib.Path = "out", plot: bool = True, seeds: int = 20,
                         max_steps: int = 60) -> dict:
    """Algorithm 1 over ``seeds`` seeded runs: steps to goal, unsafe / outside-tube counts on the
    true plant, MPC step times with their tube and sensitivity evaluations; Figure 3.2 of seed 0."""
    print("ch. 3.4.2 planar multirotor, Algorithm 1: winds g1(z), g2(z) learned by GPs, mu +- 3 sigma, "
          "5 moves of 8 RK4 steps")
    res, runs = algorithm1.campaign(run_multirotor, seeds, max_steps, THESIS_STEP_TIME, "thesis ~9 min")
    if plot:
        res["figures"] = [algorithm1.figure(
            runs[0], pathlib.Path(out), dims=[0, 2], unsafe=UNSAFE,
            regions=[(GOAL, "tab:green", "goal"), (SAFE, "tab:blue", "safe")], limits=((-7, 7), (-3, 12)),
            labels=("y", "z"), title="Figure 3.2: Algorithm 1 on the planar multirotor", name="fig_3_2_multirotor.png",
            size=(6, 6), loc="upper right")]
    return res
