"""Tube MPC solve times (reachbox.mpc.TubeMPC, SLSQP with exact sensitivities): the icy-road
setting (bicycle, 4 moves of 7 RK4 steps of 0.05 / 7 s) at 10 m/s with an obstacle ahead, from 20
perturbed initial boxes: `python benches/mpc_bench.py [TOL]` (TOL: SLSQP's ftol). Prints median / worst solve time, iterations
and tube / sensitivity evaluations per solve. `problem` and `solves` are shared with
benches/ipopt_compare.py."""

import sys
import time

import numpy as np

import reachbox as rb
from reachbox.models import bicycle
from reachbox.mpc import Avoid, GoalDistance, StayIn, TubeMPC


def problem(**kw) -> TubeMPC:
    """The bench's MPC problem (options of TubeMPC in ``kw``)."""
    w = rb.ConstantBounds([-0.3], [0.3])
    return TubeMPC(bicycle(), w, 0.05 / 7, 7, 4, ([-600.0, -np.pi / 3], [600.0, np.pi / 3]),
                   [Avoid([0.8, -0.5], [2.0, 0.5], dims=[0, 1]), StayIn([-5, -5], [10, 5], dims=[0, 1])],
                   GoalDistance([6.0, 0.0], dims=[0, 1]), **kw)


def solves(mpc: TubeMPC, count: int = 20) -> list:
    """``count`` solves from perturbed boxes (seeded), after one warm-up solve: [(seconds, result)]."""
    rng = np.random.default_rng(0)
    mpc.solve(rb.Box.from_center([-0.5, 0.0, 0.0, 10.0], [0.02, 0.02, 0.005, 0.05]))  # warm up
    out = []
    for _ in range(count):
        c = np.array([-0.5, 0.0, 0.0, 10.0]) + rng.normal(0, [0.05, 0.05, 0.01, 0.3])
        t = time.perf_counter()
        r = mpc.solve(rb.Box.from_center(c, [0.02, 0.02, 0.005, 0.05]))
        out.append((time.perf_counter() - t, r))
    return out


if __name__ == "__main__":
    runs = solves(problem(tol=float(sys.argv[1]) if len(sys.argv) > 1 else 1e-6))
    t = np.array([s for s, _ in runs]) * 1e3
    its = [r.iterations for _, r in runs]
    evals = [r.sensitivity_evaluations + r.tube_evaluations for _, r in runs]
    feas = sum(r.feasible for _, r in runs)
    print(f"20 solves: median {np.median(t):.1f} ms, worst {t.max():.1f} ms; iterations median {int(np.median(its))}, "
          f"tube + sensitivity evaluations median {int(np.median(evals))}; feasible (re-verified) {feas}/20")
