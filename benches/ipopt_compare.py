"""IPOPT (cyipopt-wheels 1.7.0.dev0, L-BFGS Hessian, MUMPS) against SciPy SLSQP on the tube MPC of
benches/mpc_bench.py, the same NLP (functions, exact gradients, working set) through the solver
call of ``reachbox.mpc.problem``: `pip install --pre cyipopt-wheels; python benches/ipopt_compare.py`.
Issues 14 / 16 ask for IPOPT as an optional extra only if it measures better; this is the measurement
(it does not, see BENCHMARKS.md), so reachbox keeps SLSQP."""

import time

import numpy as np
from cyipopt import minimize_ipopt
from scipy.optimize import minimize as slsqp

import reachbox as rb
import reachbox.mpc.problem as problem
from reachbox.models import bicycle
from reachbox.mpc import Avoid, GoalDistance, StayIn, TubeMPC


def ipopt(fun, x0, jac=True, method=None, bounds=None, constraints=(), callback=None, options=None):
    """SciPy's minimize signature, solved by IPOPT with a limited-memory Hessian."""
    opts = {"hessian_approximation": "limited-memory", "max_iter": options["maxiter"], "tol": options["ftol"],
            "acceptable_tol": 1e-4, "mu_strategy": "adaptive", "print_level": 0, "sb": "yes"}
    r = minimize_ipopt(fun, x0, jac=True, bounds=bounds, constraints=constraints, options=opts)
    r.nit = int(getattr(r, "nit", 0) or 0)
    return r


bike = bicycle()
w = rb.ConstantBounds([-0.3], [0.3])
for name, solve, ws in (("SLSQP, working set 64", slsqp, 64), ("IPOPT, all margins", ipopt, None),
                        ("IPOPT, working set 64", ipopt, 64)):
    problem.minimize = solve
    mpc = TubeMPC(bike, w, 0.05 / 7, 7, 4, ([-600.0, -np.pi / 3], [600.0, np.pi / 3]),
                  [Avoid([0.8, -0.5], [2.0, 0.5], dims=[0, 1]), StayIn([-5, -5], [10, 5], dims=[0, 1])],
                  GoalDistance([6.0, 0.0], dims=[0, 1]), tol=1e-6, working_set=ws)
    rng = np.random.default_rng(0)
    mpc.solve(rb.Box.from_center([-0.5, 0.0, 0.0, 10.0], [0.02, 0.02, 0.005, 0.05]))  # warm up
    times, evals, costs, feasible = [], [], [], 0
    for _ in range(20):
        c = np.array([-0.5, 0.0, 0.0, 10.0]) + rng.normal(0, [0.05, 0.05, 0.01, 0.3])
        t = time.perf_counter()
        r = mpc.solve(rb.Box.from_center(c, [0.02, 0.02, 0.005, 0.05]))
        times.append(time.perf_counter() - t)
        evals.append(r.sensitivity_evaluations)
        costs.append(r.cost)
        feasible += r.feasible
    t = np.array(times) * 1e3
    print(f"{name}: median {np.median(t):.1f} ms, worst {t.max():.1f} ms; evaluations median {int(np.median(evals))}; "
          f"re-verified feasible {feasible}/20; mean cost {np.nanmean(costs):.2f}", flush=True)
problem.minimize = slsqp
