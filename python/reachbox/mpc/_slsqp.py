"""SLSQP for TubeMPC without scipy's per-call wrapping: the loop of
``scipy.optimize.minimize(method="SLSQP")`` over scipy's own SLSQP kernel, with the objective,
its gradient, the inequality margins and their Jacobian called directly (no ScalarFunction, no
constraint dictionaries). The same kernel, the same calls in the same order: the same iterates
as ``minimize`` (tested), without the wrapping that took 15-20 % of an MPC step (icy-road study:
MPC step median 0.76x, the same plans).

The kernel (``scipy.optimize._slsqplib.slsqp``, scipy >= 1.16) is private to scipy: where it is
missing or its calling convention differs, :func:`slsqp` falls back to ``minimize``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize

F64 = NDArray[np.float64]

try:  # scipy >= 1.16: the C kernel and its state dictionary
    from scipy.optimize._slsqplib import slsqp as _kernel
except ImportError:  # pragma: no cover (older scipy: the Fortran kernel, another convention)
    _kernel = None

EXIT_MODES = {-1: "Gradient evaluation required (g & a)", 0: "Optimization terminated successfully",
              1: "Function evaluation required (f & c)", 2: "More equality constraints than independent variables",
              3: "More than 3*n iterations in LSQ subproblem", 4: "Inequality constraints incompatible",
              5: "Singular matrix E in LSQ subproblem", 6: "Singular matrix C in LSQ subproblem",
              7: "Rank-deficient equality constraint subproblem HFTI",
              8: "Positive directional derivative for linesearch", 9: "Iteration limit reached"}


@dataclass
class Result:
    x: F64
    nit: int
    status: int
    message: str
    success: bool


def slsqp(fun: Callable[[F64], float], grad: Callable[[F64], F64], cons: Callable[[F64], F64] | None,
          jac: Callable[[F64], F64] | None, x0: F64, lower: F64, upper: F64, maxiter: int, ftol: float,
          callback: Callable[[F64], Any] | None = None, lean: bool = True) -> Result:
    """Minimise ``fun`` (gradient ``grad``) subject to ``cons(x) >= 0`` (Jacobian ``jac``; None:
    no constraints) and ``lower <= x <= upper`` (finite), from ``x0``; ``callback(x)`` after every
    iteration (exceptions it raises propagate). ``lean=False``, or no usable kernel: through
    ``scipy.optimize.minimize``."""
    if not lean or _kernel is None:
        return _through_minimize(fun, grad, cons, jac, x0, lower, upper, maxiter, ftol, callback)
    x = np.clip(np.array(x0, dtype=np.float64).ravel(), lower, upper)
    n = x.size
    m = 0 if cons is None else int(np.atleast_1d(cons(x.copy())).size)
    state = {"acc": ftol, "alpha": 0.0, "f0": 0.0, "gs": 0.0, "h1": 0.0, "h2": 0.0, "h3": 0.0, "h4": 0.0, "t": 0.0,
             "t0": 0.0, "tol": 10.0 * ftol, "exact": 0, "inconsistent": 0, "reset": 0, "iter": 0,
             "itermax": int(maxiter), "line": 0, "m": m, "meq": 0, "mode": 0, "n": n}
    # (the kernel's workspace, as scipy sizes it, with no equality constraints)
    size = n * (n + 1) // 2 + 3 * m * n + 9 * m + 8 * n * n + 35 * n + 28 + (2 * n * (n + 1) if m == 0 else 0)
    buffer = np.zeros(max(size, 1))
    indices = np.zeros(max(m + 2 * n + 2, 1), dtype=np.int32)
    mult = np.zeros(max(1, m + 2 * n + 2))
    C = np.zeros((max(1, m), n), order="F")
    d = np.zeros(max(1, m))
    xl, xu = np.array(lower, dtype=np.float64), np.array(upper, dtype=np.float64)
    fx, g = float(fun(x.copy())), np.array(grad(x.copy()), dtype=np.float64)
    if m:
        C[:m] = jac(x.copy())
        d[:m] = cons(x.copy())
    seen = 0
    while True:
        try:
            _kernel(state, fx, g, C, d, x, mult, xl, xu, buffer, indices)
        except TypeError:  # pragma: no cover (a kernel of another convention)
            return _through_minimize(fun, grad, cons, jac, x0, lower, upper, maxiter, ftol, callback)
        mode = state["mode"]
        if mode == 1:  # values at the line-search point
            fx = float(fun(x.copy()))
            if m:
                d[:m] = cons(x.copy())
        elif mode == -1:  # derivatives at the new iterate
            g = np.array(grad(x.copy()), dtype=np.float64)
            if m:
                C[:m] = jac(x.copy())
        if state["iter"] > seen and callback is not None:
            try:
                callback(x.copy())
            except StopIteration:  # (as minimize: the callback ends the solve)
                break
        if abs(mode) != 1:
            break
        seen = state["iter"]
    mode = state["mode"]
    return Result(x=x, nit=int(state["iter"]), status=int(mode), message=EXIT_MODES.get(mode, f"mode {mode}"),
                  success=mode == 0)


def _through_minimize(fun, grad, cons, jac, x0, lower, upper, maxiter, ftol, callback) -> Result:
    constraints = [] if cons is None else [{"type": "ineq", "fun": cons, "jac": jac}]
    res = minimize(fun, x0, jac=grad, method="SLSQP", bounds=list(zip(lower, upper)), constraints=constraints,
                   callback=callback, options={"maxiter": maxiter, "ftol": ftol})
    return Result(x=res.x, nit=int(res.nit), status=int(res.status), message=str(res.message), success=bool(res.success))
