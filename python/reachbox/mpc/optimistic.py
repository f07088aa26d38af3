"""Cost-aware tube MPC with optimised confidence levels (thesis ch. 4, Algorithms 2 and 3).

The disturbance bounds are GP tables ``mu - beta_lo sigma`` / ``mu + beta_hi sigma``
(:class:`reachbox.gp.GPBounds` with ``multipliers``): the multipliers are decision variables in
``[0, beta_max]``, constant over the horizon, under the probability constraint
``Phi(beta_hi) - Phi(-beta_lo) >= p`` (optimism: the bounds need only hold with probability p).
The pessimistic controller (Algorithm 2) fixes them at ``beta_max``. The tube's derivatives with
respect to the multipliers come from the engine (the tables' slopes), so the solver gets exact
gradients for inputs and multipliers alike; every plan is re-verified on a fresh tube at the
chosen multipliers with the exact margins and the exact probability constraint.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize
from scipy.stats import norm

from ..box import Box
from ..gp import GPBounds, GridPosterior
from ..system import System, Tube
from .constraints import Constraint
from .costs import Cost
from .problem import TubeMPC, at_points
from .._blas import one_blas_thread

F64 = NDArray[np.float64]

#: what the solver's probability constraint keeps above p (SLSQP's accepted violations are ~1e-7)
PROBABILITY_BACKOFF = 1e-6
#: the margin a feasibility phase aims at (a little inside, so that the cost phase starts feasible)
PHASE1_TARGET = 1e-3

__all__ = ["ForceL1", "OptimisticMPC", "OptimisticResult", "coverage"]


def coverage(beta_lo: float, beta_hi: float) -> float:
    """``Phi(beta_hi) - Phi(-beta_lo)``: the probability a Gaussian lies in ``[mu - beta_lo sigma,
    mu + beta_hi sigma]``."""
    return float(norm.cdf(beta_hi) - norm.cdf(-beta_lo))


class ForceL1:
    """Ch. 4.5's input cost: ``sum over moves of ||A^-1 u||_1`` (the rotor forces ``[F1, F2] =
    A^-1 [u1, u2]``); the solver sees ``sqrt(x^2 + eps^2)`` for ``|x|``, the result the exact value.
    Summed over the moves and multiplied by the move duration ``scale`` (default 1)."""

    def __init__(self, A: ArrayLike, eps: float = 1e-3, scale: float = 1.0) -> None:
        A = np.asarray(A, dtype=np.float64)
        if A.ndim != 2 or A.shape[0] != A.shape[1] or not np.isfinite(A).all():
            raise ValueError(f"ForceL1: A must be a finite square matrix, got shape {A.shape}")
        self.Ainv = np.linalg.inv(A)
        self.eps, self.scale = float(eps), float(scale)

    def value(self, u: F64, smooth: bool) -> tuple[float, F64]:
        F = u @ self.Ainv.T  # (moves, m)
        a = np.sqrt(F * F + self.eps ** 2) if smooth else np.abs(F)
        dF = F / a if smooth else np.sign(F)
        return self.scale * float(a.sum()), self.scale * (dF @ self.Ainv).ravel()


@dataclass
class OptimisticResult:
    """One solve: ``u`` (moves, m), the multipliers ``beta`` (lo, hi) and their ``probability``,
    ``feasible`` decided on a fresh tube at those multipliers (exact margins, zero tolerance) and
    the exact probability constraint."""
    feasible: bool
    u: F64
    beta: tuple[float, float]
    probability: float
    tube: Tube | None
    cost: float
    status: str
    iterations: int
    time: float
    margin: float
    solver_success: bool
    margins: dict = field(default_factory=dict)


class OptimisticMPC:
    """Algorithm 3 (``p`` given: optimistic) or Algorithm 2 (``p=None``: pessimistic, the
    multipliers fixed at ``beta_max``) over the tube of ``system`` with the GP tables of
    ``bounds`` (a :class:`GPBounds` with two distinct ``multipliers``; its current observations).

    ``constraints`` and ``cost`` (over the tube's boxes) are those of :class:`TubeMPC`;
    ``input_cost`` (e.g. :class:`ForceL1`) is a cost of the moves themselves. Other arguments as
    for :class:`TubeMPC`."""

    def __init__(self, system: System, bounds: GPBounds, dt: float, steps_per_move: int, moves: int,
                 u_bounds: tuple[ArrayLike, ArrayLike], constraints: Sequence[Constraint], p: float | None,
                 cost: Cost | None = None, input_cost: ForceL1 | None = None, beta_max: float = 3.0,
                 tau: float = 0.01, max_iter: int = 100, tol: float = 1e-6, backoff: float = 1e-6, **tube: Any) -> None:
        if not isinstance(bounds, GPBounds) or bounds.multipliers is None:
            raise ValueError("bounds must be a GPBounds with multipliers=(lower name, upper name)")
        if bounds.multipliers[0] == bounds.multipliers[1]:
            raise ValueError("bounds: the two multipliers need distinct names (one per side)")
        if not (isinstance(beta_max, (int, float)) and math.isfinite(beta_max) and beta_max > 0):
            raise ValueError(f"beta_max must be a positive number, got {beta_max!r}")
        if p is not None:
            if not (isinstance(p, (int, float)) and 0.0 < p <= 1.0):
                raise ValueError(f"p must lie in (0, 1], got {p!r}")
            if p > coverage(beta_max, beta_max):
                raise ValueError(f"p = {p} is above what beta_max = {beta_max} allows "
                                 f"({coverage(beta_max, beta_max):.6f}): no multipliers satisfy it")
        if input_cost is not None and not isinstance(input_cost, ForceL1):
            raise TypeError(f"input_cost must be a ForceL1 or None, got {type(input_cost).__name__}")
        self.bounds, self.p, self.beta_max, self.input_cost = bounds, p, float(beta_max), input_cost
        self.mpc = TubeMPC(system, bounds.update(s_lo=beta_max, s_hi=beta_max), dt, steps_per_move, moves, u_bounds,
                           constraints, cost, tau=tau, max_iter=max_iter, tol=tol, backoff=backoff, **tube)
        self.system = system
        self._posteriors = [part[1] for part in bounds.parts if isinstance(part[1], GridPosterior)]
        self._w_key: tuple | None = None

    # the NLP's pieces at a point (inputs (moves, m), multipliers)
    def _tube(self, box0: Box, u: F64, beta: tuple[float, float], sensitivity: bool | tuple[str, ...]) -> Tube:
        # the tables are rebuilt only when the multipliers or the GPs' data change (rebuilding two
        # 1801-node tables was 70 % of a pessimistic solve, whose multipliers never change)
        key = (beta, tuple((post.gp.version, post.gp.n_observations) for post in self._posteriors))
        if key != self._w_key:
            self.mpc.w, self._w_key = self.bounds.update(s_lo=beta[0], s_hi=beta[1]), key
        return self.mpc.tube(box0, u, sensitivity=sensitivity)

    def evaluate(self, box0: Box, u: F64, beta: tuple[float, float], smooth: bool = True,
                 derivatives: bool = True):
        """(J, dJ, g, G) of the NLP at ``u``, ``beta``: cost and margins with their derivatives
        w.r.t. ``[moves * m inputs, beta_lo, beta_hi]`` (None without ``derivatives``: a plain
        tube); the probability constraint is the last margin (with ``p``)."""
        mpc = self.mpc
        nz = mpc.moves * self.system.m + 2
        t = self._tube(box0, u, beta, sensitivity=("u", "params") if derivatives else False)
        dlo = dhi = None
        if derivatives:
            dlo_u, dhi_u = mpc._move_derivatives(t)
            cols = [t.param_names.index(name) for name in self.bounds.multipliers]
            dlo = np.concatenate([dlo_u, t.dlower_dparams[:, :, cols]], axis=2)
            dhi = np.concatenate([dhi_u, t.dupper_dparams[:, :, cols]], axis=2)
        tau = mpc.tau if smooth else None
        parts = [c.margins(t.lower, t.upper, dlo, dhi, tau) for c in mpc._checked]
        g = np.concatenate([q.g for q in parts]) if parts else np.zeros(0)
        G = (np.concatenate([q.G for q in parts]) if parts else np.zeros((0, nz))) if derivatives else None
        J, dJ = 0.0, np.zeros(nz) if derivatives else None
        if mpc.cost is not None:
            b = np.arange(0, mpc.steps + 1, mpc.spm)
            J, d = mpc.cost.value(t.lower[b], t.upper[b], None if dlo is None else dlo[b],
                                  None if dhi is None else dhi[b])
            dJ = d if derivatives else None
        if self.input_cost is not None:
            ji, dji = self.input_cost.value(u, smooth)
            J = J + ji
            if derivatives:
                dJ = dJ + np.concatenate([dji, np.zeros(2)])
        if self.p is not None:
            bl, bh = beta
            g = np.append(g, coverage(bl, bh) - self.p)
            if derivatives:
                G = np.vstack([G, np.concatenate([np.zeros(nz - 2), [norm.pdf(bl), norm.pdf(bh)]])])
        return J, dJ, g, G

    @one_blas_thread
    def solve(self, box0: Box | tuple[ArrayLike, ArrayLike], warm_start: ArrayLike | None = None,
              beta0: tuple[float, float] | None = None) -> OptimisticResult:
        """Solve from ``box0`` (inputs from ``warm_start`` (moves, m), default the bounds' midpoint;
        multipliers from ``beta0``, default ``beta_max``). A solver failure is a status."""
        box0 = box0 if isinstance(box0, Box) else Box(*box0)
        mpc, m = self.mpc, self.system.m
        lo_z, hi_z = np.tile(mpc.u_lower, mpc.moves), np.tile(mpc.u_upper, mpc.moves)
        mid, half = 0.5 * (lo_z + hi_z), np.maximum(0.5 * (hi_z - lo_z), 1e-300)
        z0 = mid.copy() if warm_start is None else np.clip(np.asarray(warm_start, dtype=np.float64).ravel(), lo_z, hi_z)
        if z0.size != lo_z.size:
            raise ValueError(f"warm_start must have shape ({mpc.moves}, {m})")
        fixed_beta = self.p is None
        b0 = (self.beta_max, self.beta_max) if fixed_beta or beta0 is None else tuple(map(float, beta0))
        t0 = time.perf_counter()
        scale = np.concatenate([half, [1.0, 1.0]])

        def split(v):
            return mid + half * v[:-2], (float(v[-2]), float(v[-1]))

        def plain(v):
            # (the margins and the probability backed off: SQP accepts small violations, the
            # exact checks do not)
            u, beta = split(v)
            J, _, g, _ = self.evaluate(box0, u.reshape(mpc.moves, m), beta, derivatives=False)
            back = np.full(g.size, mpc.backoff)
            if self.p is not None:
                back[-1] = PROBABILITY_BACKOFF
            return J, g - back

        def sensitive(v):
            u, beta = split(v)
            _, dJ, _, G = self.evaluate(box0, u.reshape(mpc.moves, m), beta)
            return dJ * scale, G * scale

        value, derivative = at_points(plain), at_points(sensitive, keep=1)

        v0 = np.concatenate([(z0 - mid) / half, b0])
        bounds = [(-1.0, 1.0)] * lo_z.size + ([(self.beta_max, self.beta_max)] * 2 if fixed_beta
                                               else [(0.0, self.beta_max)] * 2)
        r0 = value(v0)
        status, iterations, success, v = "the warm start's tube is unbounded", 0, False, v0
        if r0 is not None:
            ncon = r0[1].size
            nz = v0.size
            fun = lambda v: 1e10 if value(v) is None else value(v)[0]
            grad = lambda v: np.zeros(nz) if derivative(v) is None else derivative(v)[0]
            cons = lambda v: -np.ones(ncon) if value(v) is None else value(v)[1]
            jac = lambda v: np.zeros((ncon, nz)) if derivative(v) is None else derivative(v)[1]
            opts = {"maxiter": mpc.max_iter, "ftol": mpc.tol}
            res = minimize(fun, v0, jac=grad, method="SLSQP", bounds=bounds,
                           constraints=[{"type": "ineq", "fun": cons, "jac": jac}] if ncon else [], options=opts)
            v, status, iterations, success = res.x, str(res.message), int(res.nit), bool(res.success)
            if ncon and (not success or cons(v).min() < 0):
                # no feasible point found (SQP's linearisations were incompatible): a feasibility
                # phase maximises the smallest margin t (capped a little above 0), then the cost
                # phase starts from its point
                g0 = cons(v0)
                vt0 = np.append(v0, min(float(g0.min()), PHASE1_TARGET))
                f1 = lambda vt: (-vt[-1], np.append(np.zeros(nz), -1.0))
                c1 = lambda vt: cons(vt[:-1]) - vt[-1]
                j1 = lambda vt: np.hstack([jac(vt[:-1]), -np.ones((ncon, 1))])
                r1 = minimize(f1, vt0, jac=True, method="SLSQP", bounds=bounds + [(None, PHASE1_TARGET)],
                              constraints=[{"type": "ineq", "fun": c1, "jac": j1}], options=opts)
                iterations += int(r1.nit)
                if cons(r1.x[:-1]).min() >= 0:
                    res = minimize(fun, r1.x[:-1], jac=grad, method="SLSQP", bounds=bounds,
                                   constraints=[{"type": "ineq", "fun": cons, "jac": jac}], options=opts)
                    iterations += int(res.nit)
                    v, status, success = res.x, f"after a feasibility phase: {res.message}", bool(res.success)
                    if cons(v).min() < 0:  # the cost phase lost feasibility: keep the feasible point
                        v, status = r1.x[:-1], f"the feasibility phase's point ({res.message})"
                else:
                    status = f"no feasible point (feasibility phase: {r1.message}; smallest margin {cons(r1.x[:-1]).min():.3g})"
        u, beta = split(v)
        plan = np.clip(u, lo_z, hi_z).reshape(mpc.moves, m)
        beta = (float(np.clip(beta[0], 0.0, self.beta_max)), float(np.clip(beta[1], 0.0, self.beta_max)))
        prob = coverage(*beta)
        # a fresh table for the re-verification (and the cache of _tube no longer holds)
        mpc.w, self._w_key = self.bounds.update(s_lo=beta[0], s_hi=beta[1]), None
        feasible, worst, tube, per = mpc.verify(box0, plan)
        if self.p is not None and prob < self.p:
            feasible, per["probability"] = False, prob - self.p
        J = math.nan
        if tube is not None:
            J = mpc.evaluate(tube, smooth=False)[0]
            if self.input_cost is not None:
                J += self.input_cost.value(plan, smooth=False)[0]
        if success and not feasible:
            status = f"rejected by re-verification (smallest exact margin {worst:.3g}): {status}"
        return OptimisticResult(feasible=feasible, u=plan, beta=beta, probability=prob, tube=tube, cost=J,
                                status=status, iterations=iterations, time=time.perf_counter() - t0, margin=worst,
                                solver_success=success, margins=per)
