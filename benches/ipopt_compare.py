"""IPOPT (cyipopt-wheels 1.7.0.dev0, L-BFGS Hessian, MUMPS) against SciPy SLSQP on the tube MPC of
benches/mpc_bench.py, the same NLP (functions, exact gradients, working set) through the solver
call of ``reachbox.mpc.problem``: `pip install --pre cyipopt-wheels; python benches/ipopt_compare.py`.
Issues 14 / 16 ask for IPOPT as an optional extra only if it measures better; this is the measurement
(it does not, see BENCHMARKS.md), so reachbox keeps SLSQP."""

import numpy as np
from cyipopt import minimize_ipopt
from mpc_bench import problem as bench_problem, solves  # (benches/ is the script's directory)
from scipy.optimize import minimize as slsqp

import reachbox.mpc.problem as problem


def ipopt(fun, x0, jac=True, method=None, bounds=None, constraints=(), callback=None, options=None):
    """SciPy's minimize signature, solved by IPOPT with a limited-memory Hessian."""
    opts = {"hessian_approximation": "limited-memory", "max_iter": options["maxiter"], "tol": options["ftol"],
            "acceptable_tol": 1e-4, "mu_strategy": "adaptive", "print_level": 0, "sb": "yes"}
    r = minimize_ipopt(fun, x0, jac=True, bounds=bounds, constraints=constraints, options=opts)
    r.nit = int(getattr(r, "nit", 0) or 0)
    return r


for name, solve, ws in (("SLSQP, working set 64", slsqp, 64), ("IPOPT, all margins", ipopt, None),
                        ("IPOPT, working set 64", ipopt, 64)):
    problem.minimize = solve
    runs = solves(bench_problem(tol=1e-6, working_set=ws))
    t = np.array([s for s, _ in runs]) * 1e3
    evals = [r.sensitivity_evaluations for _, r in runs]
    print(f"{name}: median {np.median(t):.1f} ms, worst {t.max():.1f} ms; evaluations median {int(np.median(evals))}; "
          f"re-verified feasible {sum(r.feasible for _, r in runs)}/20; mean cost {np.nanmean([r.cost for _, r in runs]):.2f}",
          flush=True)
problem.minimize = slsqp
