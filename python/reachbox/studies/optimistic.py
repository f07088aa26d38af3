"""Ch. 4.5: optimistic vs pessimistic cost-aware MPC (Algorithms 2 and 3) on the planar
multirotor, Monte Carlo over seeded wind fields (Table 4.1).

Per seed: true winds g1, g2 are GP means (sf = 5, l = 2) through z = -2:2:12 with values U(-4, 4)
and U(-2, 2); the learned GP starts from noisy observations (sn = 0.1) at z = 0, 1, 2, 3 and gets
one more after every move. From x0 = [-4.5, 0, 3, 0, 0, 0] the vehicle must reach the goal
y [-1, 1] x z [0, 10] (vy, vz in [-8, 8], th, om in [-pi, pi]); each MPC step plans 7 moves of
0.2 s (2 RK4 steps of 0.1 s), the first step's plan must end in the goal and later plans must
reach it at some move boundary (the code's ``hit_goal``). Cost: ``sum |F1| + |F2|`` over the
applied moves, ``[F1, F2] = A^-1 [u1, u2]``. The first plan is the cheapest certified one from three
starts (:data:`FIRST_STARTS`); later plans start from the stored one. A step without a certified plan applies the stored
plan's next move (a run without any is aborted and reported). Strategies: Pessimism (bounds at 3
sigma), Opt_p (multipliers chosen under ``Phi(b_hi) - Phi(-b_lo) >= p``), and the oracle
(pessimism on the true wind, known everywhere).

Deviations, stated: the disturbance bounds are the sound ``mu -/+ beta sigma`` tables of
:class:`~reachbox.gp.GPBounds` (Lipschitz margins over 0.02 cells, face mode) where the thesis's
code took the min / max of ``mu -/+ beta sigma`` at 12 samples of the box (not a bound between the
samples); a seed counts in the table when every strategy reached the goal on it (the thesis
reports 113 of 122 runs).
"""

from __future__ import annotations

import pathlib
import time
from typing import Any

import numpy as np

from .. import campaign
from ..box import Box
from ..gp import GaussianProcess, GPBounds
from ..models import planar_quadrotor
from ..mpc.constraints import FinalIn, Margins, _Inclusion, smooth_max, smooth_min
from ..mpc.optimistic import ForceL1, OptimisticMPC

LEVELS = (0.5, 0.4, 0.3, 0.2, 0.1, 0.05, 0.01)
#: Table 4.1 (113 runs): mean and standard deviation of the cost
THESIS = {"Pessimism": (140.97, 77.88), "Opt5": (144.72, 85.69), "Opt4": (136.20, 70.70), "Opt3": (136.34, 70.89),
          "Opt2": (124.44, 57.60), "Opt1": (136.50, 81.89), "Opt05": (139.72, 85.01), "Opt01": (140.21, 84.11),
          "Oracle": (51.65, None)}
#: the thesis code's result files (multirotor/results/results_0-1.txt, 121 complete runs) before the
#: selection of its collect_opt_results.m, which keeps a run only when the oracle cost less than
#: both Opt4 and pessimism (113 runs: Table 4.1's 140.97 / 136.20 / 51.65): mean cost over all 121
THESIS_ALL_RUNS = {"Pessimism": 139.80, "Opt4": 135.65, "Oracle": 64.45}
X0 = np.array([-4.5, 0.0, 3.0, 0.0, 0.0, 0.0])
GOAL_LO = np.array([-1.0, -8.0, 0.0, -8.0, -np.pi, -np.pi])
GOAL_HI = np.array([1.0, 8.0, 10.0, 8.0, np.pi, np.pi])
A = np.array([[1.0, 1.0], [0.25, -0.25]])
U_BOUNDS = ([-100.0, -6 * np.pi], [100.0, 6 * np.pi])
DT, SPM, MOVES = 0.1, 2, 7
# (cells of 0.02: the tables' Lipschitz margins, slope x half a cell, stay near 0.1 m/s^2; with the
# thesis-like 0.2 cells they are ~1.2 m/s^2 per side and no pessimistic first plan of seed 0 fits
# the 2 m goal)
GRID = np.linspace(-12.0, 24.0, 1801)
HALF = 1e-3  # the measured state's box
#: the first plan's starts: hover; tilt towards the goal (+y) over the first move and back over
#: the last, at two thrusts and roll rates
FIRST_STARTS = (np.column_stack([np.full(MOVES, 9.81), np.zeros(MOVES)]),
                np.array([[10.5, -1.5]] + [[10.5, 0.0]] * (MOVES - 2) + [[10.5, 1.5]]),
                np.array([[12.0, -2.5]] + [[12.0, 0.0]] * (MOVES - 3) + [[12.0, 2.5], [12.0, 0.0]]))
MAX_STEPS = 30


def strategy_name(p: float | None) -> str:
    """Table 4.1's names: Pessimism, Opt5 (p = 0.5), ..., Opt1, Opt05 (p = 0.05), Opt01."""
    return "Pessimism" if p is None else "Opt" + f"{p:g}"[2:]


class ReachIn(_Inclusion):
    """Some box at a move boundary (rows ``every`` apart) inside ``[lower, upper]``: the max over
    those boxes of their inclusion margins (smooth: a soft max, a lower bound again)."""

    def __init__(self, lower, upper, every: int, dims=None) -> None:
        super().__init__(lower, upper, dims)
        self.every = int(every)

    def _boxes(self, lo, hi, dlo, dhi):
        s = slice(self.every, None, self.every)
        return lo[s], hi[s], None if dlo is None else dlo[s], None if dhi is None else dhi[s]

    def margins(self, lo, hi, dlo, dhi, tau):
        L, H, dL, dH = self._boxes(lo, hi, dlo, dhi)
        i = self._idx(lo.shape[1])
        a, b = np.isfinite(self.lower), np.isfinite(self.upper)
        g = np.concatenate([(L[:, i] - self.lower)[:, a], (self.upper - H[:, i])[:, b]], axis=1)  # (boxes, faces)
        if tau is None:
            return Margins(np.array([g.min(axis=1).max()]), None)
        mins, w = smooth_min(g, tau, axis=1)
        top, v = smooth_max(mins, tau)
        if dL is None:
            return Margins(np.array([top]), None)
        Gf = np.concatenate([dL[:, i][:, a], -dH[:, i][:, b]], axis=1)  # (boxes, faces, nz)
        return Margins(np.array([top]), (v @ np.einsum("kf,kfz->kz", w, Gf))[None])


def winds(seed: int) -> tuple[list[GaussianProcess], list[GaussianProcess]]:
    """The true winds (GP means through seeded values) and the learned GPs (4 noisy observations)."""
    rng = np.random.default_rng(seed)
    nodes = np.arange(-2.0, 13.0, 2.0)
    true = [GaussianProcess.from_std(2.0, 5.0, 0.1).fit(nodes[:, None], rng.uniform(-a, a, nodes.size))
            for a in (4.0, 2.0)]
    z0 = np.array([0.0, 1.0, 2.0, 3.0])
    learned = [GaussianProcess.from_std(2.0, 5.0, 0.1).fit(z0[:, None], g.predict(z0[:, None])[0]
                                                            + rng.normal(0, 0.1, z0.size)) for g in true]
    return true, learned


def _true_wind(true: list[GaussianProcess], z: np.ndarray) -> np.ndarray:
    return np.column_stack([g.predict(np.atleast_1d(z)[:, None], return_std=False) for g in true])


def fly(seed: int, p: float | None | str, max_steps: int = MAX_STEPS) -> dict[str, Any]:
    """One run of a strategy (``p``: None pessimism, a level, or "oracle") on seed's wind."""
    q = planar_quadrotor()
    true, learned = winds(seed)
    rng = np.random.default_rng(10**6 + seed)
    if p == "oracle":
        zs = np.linspace(GRID[0], GRID[-1], 145)
        learned = [GaussianProcess.from_std(2.0, 5.0, 1e-3).fit(zs[:, None], g.predict(zs[:, None], return_std=False))
                   for g in true]
    gpb = GPBounds(learned, ["x2", "x2"], [GRID, GRID], s_lo=3.0, s_hi=3.0, multipliers=("beta_lo", "beta_hi"))
    x, stored, cost, steps, fallbacks = X0.copy(), None, 0.0, 0, 0
    betas, secs, outside = [], [], 0
    force = ForceL1(A)
    status = "max steps"
    for k in range(max_steps):
        if (x >= GOAL_LO).all() and (x <= GOAL_HI).all():
            status = "goal"
            break
        goal = FinalIn(GOAL_LO, GOAL_HI) if k == 0 else ReachIn(GOAL_LO, GOAL_HI, SPM)
        mpc = OptimisticMPC(q, gpb, DT, SPM, MOVES, U_BOUNDS, [goal], None if p in (None, "oracle") else p,
                            input_cost=force, max_iter=150)
        beta0 = None if p in (None, "oracle") else (1.0, 1.0)
        if stored is not None:
            r = mpc.solve(Box(x - HALF, x + HALF), warm_start=stored, beta0=beta0)
        else:
            # the first plan from each of FIRST_STARTS, the feasible one of least cost: SLSQP ends in
            # local optima whose costs differ up to 3x (seed 8, p = 0.2: 96.6 / 46.5 / 172.9), and
            # from the hover alone no certified first plan was found for seeds 1, 3 and 7 of 10
            # (pessimism), which were then left out of the table
            tries = [mpc.solve(Box(x - HALF, x + HALF), warm_start=w0, beta0=beta0) for w0 in FIRST_STARTS]
            ok = [t for t in tries if t.feasible]
            r = min(ok, key=lambda t: t.cost) if ok else tries[0]
            r.time = sum(t.time for t in tries)
        secs.append(r.time)
        if r.feasible:
            plan, tube = r.u, r.tube
            betas.append(r.beta)
        elif stored is not None:
            plan, tube = stored, None
            fallbacks += 1
        else:
            status = "aborted: no certified first plan"
            break
        u = plan[0]
        # the true plant over the move: RK4 at 0.01 s with the wind at the current altitude
        h = 0.01
        for _ in range(int(round(SPM * DT / h))):
            f = lambda y: q.eval(y, u, _true_wind(true, y[2])[0])
            k1 = f(x)
            k2 = f(x + 0.5 * h * k1)
            k3 = f(x + 0.5 * h * k2)
            k4 = f(x + h * k3)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if tube is not None:
            outside += int(((x < tube.lower[SPM]) | (x > tube.upper[SPM])).any())
        cost += float(np.abs(np.linalg.solve(A, u)).sum())
        steps += 1
        # observe the wind here (noisy) and learn it
        obs = _true_wind(true, x[2])[0] + rng.normal(0, 0.1, 2)
        if p != "oracle":
            for gp, y in zip(learned, obs):
                gp.add(np.array([[x[2]]]), np.array([y]))
        stored = np.vstack([plan[1:], plan[-1:]])
    else:
        if (x >= GOAL_LO).all() and (x <= GOAL_HI).all():
            status = "goal"
    return {"status": status, "cost": cost, "steps": steps, "fallbacks": fallbacks, "outside_predicted": outside,
            "step_seconds": secs, "betas": betas}


def trial(seed: int) -> dict[str, Any]:
    """Every strategy on one seed's wind."""
    out: dict[str, Any] = {}
    for p in (None, *LEVELS, "oracle"):
        out["Oracle" if p == "oracle" else strategy_name(p)] = fly(seed, p)
    return out


def optimistic_mpc_study(out: str | pathlib.Path = "out", plot: bool = True, trials: int = 3,
                         executor: Any = "serial") -> dict:
    """Table 4.1 over ``trials`` seeded winds (a campaign through ``executor``)."""
    start = time.perf_counter()
    # (the trials are recorded under out/: a rerun resumes where an interrupted one stopped)
    mc = campaign.run(trial, range(trials), executor=executor, out=pathlib.Path(out) / "optimistic-mpc-trials",
                      progress=False, name="optimistic-mpc")
    if mc.errors:
        raise RuntimeError(f"optimistic-mpc: {len(mc.errors)} trials failed: {list(mc.errors.items())[:1]}")
    rows = list(mc.ok.values())
    names = list(rows[0])
    # a seed counts when every strategy reached the goal on it (the thesis reports 113 of 122)
    complete = [r for r in rows if all(r[n]["status"] == "goal" for n in names)]
    results = {}
    print(f"Table 4.1 ({len(complete)} of {trials} seeds where every strategy reached the goal; thesis in brackets):")
    print("strategy    mean cost        std     reached  fallbacks  outside predicted  step median / worst")
    for n in names:
        runs = [r[n] for r in rows]
        costs = np.array([r[n]["cost"] for r in complete])
        secs = [s for r in runs for s in r["step_seconds"]]
        tm, ts = THESIS[n]
        results[n] = {"mean": float(costs.mean()) if costs.size else None, "std": float(costs.std()) if costs.size else None,
                      "median": float(np.median(costs)) if costs.size else None,
                      "reached": sum(r["status"] == "goal" for r in runs), "aborted": sum(r["status"].startswith("aborted") for r in runs),
                      "fallbacks": sum(r["fallbacks"] for r in runs),
                      "outside_predicted": sum(r["outside_predicted"] for r in runs),
                      "step_seconds": {"median": float(np.median(secs)) if secs else None,
                                       "worst": float(np.max(secs)) if secs else None},
                      "thesis": {"mean": tm, "std": ts}}
        rr = results[n]
        fmt = lambda v: "   n/a" if v is None else f"{v:7.2f}"
        print(f"{n:10s}  {fmt(rr['mean'])} [{tm:6.2f}]  {fmt(rr['std'])}   {rr['reached']:3d}/{trials}   {rr['fallbacks']:5d}"
              f"      {rr['outside_predicted']:5d}            {1e3 * (rr['step_seconds']['median'] or 0):5.0f} / "
              f"{1e3 * (rr['step_seconds']['worst'] or 0):5.0f} ms")
    # Table 4.1 as the thesis's code selected its runs: the seeds where the oracle cost less than
    # both Opt4 and pessimism (8 of its 121 runs failed that: there its oracle averaged 245)
    chosen = [r for r in complete if r["Oracle"]["cost"] < min(r["Opt4"]["cost"], r["Pessimism"]["cost"])]
    selected = {"seeds": len(chosen),
                "means": {n: float(np.mean([r[n]["cost"] for r in chosen])) if chosen else None for n in names},
                "thesis_all_runs": THESIS_ALL_RUNS}
    print(f"the code's selection (oracle below Opt4 and pessimism): {len(chosen)} of {len(complete)} seeds, means "
          + ", ".join(f"{n} {v:.2f}" for n, v in selected["means"].items() if v is not None)
          + "; the thesis's code over all its 121 runs: "
          + ", ".join(f"{n} {v:.2f}" for n, v in THESIS_ALL_RUNS.items()))
    opt = {n: results[n]["mean"] for n in names if n.startswith("Opt") and results[n]["mean"] is not None}
    best = min(opt, key=opt.get) if opt else None
    res = {"trials": trials, "complete_seeds": len(complete), "strategies": results, "best_optimistic": best,
           "best_optimistic_beats_pessimism": bool(best and results["Pessimism"]["mean"] is not None
                                                   and opt[best] < results["Pessimism"]["mean"]),
           "oracle_far_below": bool(results["Oracle"]["mean"] is not None and results["Pessimism"]["mean"] is not None
                                    and results["Oracle"]["mean"] < 0.8 * min([results["Pessimism"]["mean"], *opt.values()])),
           "code_selection": selected, "campaign_seconds": mc.seconds, "runs": rows}
    print(f"best optimistic level: {best}; beats pessimism: {res['best_optimistic_beats_pessimism']}; "
          f"oracle far below both: {res['oracle_far_below']}")
    res["study_seconds"] = time.perf_counter() - start
    return res
