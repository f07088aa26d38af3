"""Multi-quantile tube MPC (thesis ch. 5): K tubes of one plan under nested bounds that hold with
probabilities rho_1 < ... < rho_K (Assumption 6), weighed by probability in the cost of eq. 5.9.

The K tubes are one batch call; the solver's gradient comes from the K tubes' exact input
sensitivities. The cost's overlaps are areas of intersection of a tube's box with the goal and
the unsafe set over two coordinates, as fractions of the box's area; the solver sees a smooth
version (every ``max(0, .)`` a softplus, every min / max a log-sum-exp, temperature ``tau`` in
state units), the result reports the exact one. Ch. 5 puts the obstacle in the cost only (no
constraint), so nothing here certifies avoidance: the Monte Carlo of the study counts hits.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize

from ..bounds import ConstantBounds, as_bounds
from ..box import Box
from ..system import System, TubeBatch
from .._blas import one_blas_thread

F64 = NDArray[np.float64]

__all__ = ["QuantileMPC", "QuantileResult", "check_nested"]


def check_nested(levels: Sequence[float], bounds: Sequence[Any], p: int) -> tuple[tuple[float, ...], list]:
    """Levels in (0, 1], strictly increasing, with bounds that widen with the level (Assumption 6:
    each level's bounds contain the previous level's, checked on constant bounds)."""
    lv = tuple(float(v) for v in levels)
    if not lv:
        raise ValueError("levels: give at least one probability level")
    for v in lv:
        if not (0.0 < v <= 1.0):
            raise ValueError(f"levels must lie in (0, 1], got {v}")
    if any(b <= a for a, b in zip(lv, lv[1:])):
        raise ValueError(f"levels must be strictly increasing, got {list(lv)}")
    bs = list(bounds)
    if len(bs) != len(lv):
        raise ValueError(f"give one bounds object per level: {len(lv)} levels, {len(bs)} bounds")
    bs = [as_bounds(b, p, f"bounds[{k}]") for k, b in enumerate(bs)]
    for k in range(1, len(bs)):
        a, b = bs[k - 1], bs[k]
        if isinstance(a, ConstantBounds) and isinstance(b, ConstantBounds):
            if (b.lower > a.lower).any() or (b.upper < a.upper).any():
                raise ValueError(f"the bounds are not nested: level {lv[k]}'s {b.lower.tolist()}..{b.upper.tolist()} "
                                 f"does not contain level {lv[k - 1]}'s {a.lower.tolist()}..{a.upper.tolist()} "
                                 f"(Assumption 6)")
    return lv, bs


def _softplus(x: F64, tau: float) -> tuple[F64, F64]:
    """tau log(1 + e^(x / tau)) >= max(0, x) and its derivative."""
    z = x / tau
    return tau * np.logaddexp(0.0, z), 0.5 * (1.0 + np.tanh(0.5 * z))


def _softmin2(a: F64, b: float, tau: float) -> tuple[F64, F64]:
    """-tau log(e^(-a/tau) + e^(-b/tau)) <= min(a, b) and its derivative in a."""
    v = -tau * np.logaddexp(-a / tau, -b / tau)
    return v, 0.5 * (1.0 + np.tanh(0.5 * (b - a) / tau))


#: the overlap measures of eq. 5.9's terms (``QuantileMPC(overlap=...)``)
OVERLAPS = ("area", "depth")


def _overlap(lo: F64, hi: F64, glo: F64, ghi: F64, tau: float | None,
             kind: str = "area") -> tuple[F64, F64, F64]:
    """Overlap of the boxes [lo, hi] (rows, over the overlap's dims) with [glo, ghi] as a fraction
    of each box's area, with its derivatives in lo and hi (exact where the overlap is positive and
    the box is not on a kink; smooth with tau).

    ``kind="area"``: the intersection's area, per axis ``min(hi, ghi) - max(lo, glo)`` (a fraction
    in [0, 1]). ``kind="depth"``: the thesis code's formula (kinbike_distribution_mpc.ipynb,
    ``intersection``), per axis ``min(hi - glo, ghi - lo)``, the depth the box reaches into the set
    from its nearer side: the intersection's length while neither interval holds the other, more
    than the box's width when the box lies inside (the fraction then exceeds 1 and grows as the
    box shrinks: about 25 per axis for a 0.02 box at the centre of a 1 m goal)."""
    w = hi - lo
    if kind == "area":
        if tau is None:
            top, dtop = np.minimum(hi, ghi), (hi < ghi).astype(float)
            bot, dbot = np.maximum(lo, glo), (lo > glo).astype(float)
            ov = top - bot
            pos = ov > 0
            ln, dln = np.where(pos, ov, 0.0), pos.astype(float)
        else:
            top, dtop = _softmin2(hi, ghi, tau)
            nb, dnb = _softmin2(-lo, -glo, tau)  # max(lo, glo) = -min(-lo, -glo)
            bot, dbot = -nb, dnb
            ln, dln = _softplus(top - bot, tau)
        dlen_lo, dlen_hi = -dln * dbot, dln * dtop
    elif kind == "depth":
        a, b = hi - glo, ghi - lo
        if tau is None:
            d, da = np.minimum(a, b), (a < b).astype(float)
            pos = d > 0
            ln, dln = np.where(pos, d, 0.0), pos.astype(float)
        else:
            d, da = _softmin2(a, b, tau)
            ln, dln = _softplus(d, tau)
        dlen_lo, dlen_hi = -dln * (1.0 - da), dln * da
    else:
        raise ValueError(f"overlap must be one of {OVERLAPS}, got {kind!r}")
    frac = np.prod(ln / w, axis=1)
    # frac = prod_j ln_j / w_j: d / d lo_j = rest_j d ln_j / d lo_j + frac / w_j and
    # d / d hi_j = rest_j d ln_j / d hi_j - frac / w_j, rest_j = prod_{k != j} (ln_k / w_k) / w_j
    # (no division by ln_j, which is 0 outside the set)
    rest = np.empty_like(ln)
    for j in range(ln.shape[1]):
        rest[:, j] = np.prod(np.delete(ln / w, j, axis=1), axis=1) / w[:, j]
    dfl = rest * dlen_lo + frac[:, None] / w
    dfh = rest * dlen_hi - frac[:, None] / w
    return frac, dfl, dfh


@dataclass
class QuantileResult:
    """One multi-quantile plan: ``u`` (moves, m), its K ``tubes`` (a TubeBatch, level order), the
    exact eq. 5.9 ``cost`` and its parts, the solver's ``status`` / ``iterations``, ``time``."""
    u: F64
    tubes: TubeBatch
    cost: float
    parts: dict
    status: str
    iterations: int
    time: float
    solver_success: bool
    evaluations: int


class QuantileMPC:
    """Eq. 5.8 over K tubes (levels ``levels``, bounds ``bounds`` nested by level): decide
    ``moves`` input moves (zero-order hold over ``steps_per_move`` steps of ``dt``) minimising
    eq. 5.9: ``sum_rho sum_d a dist(C_d, C_goal) + b rho inter(B_d, goal) + c rho inter(B_d,
    unsafe)`` over the boxes B_d of every step (d = 0..D), ``inter`` the overlap area fraction
    over ``dims`` (two coordinates), ``dist`` the distance of the box centre to the goal's centre.
    ``overlap``: ``"area"`` (default; the intersection's area) or ``"depth"`` (the thesis code's
    formula, with which the thesis's tables were computed: it exceeds 1 for a box inside the set
    and so rewards small boxes deep inside the goal; see :func:`_overlap`).

    ``goal`` and ``unsafe`` are ``(lower, upper)`` over ``dims``. The default integration is
    forward Euler without inflation: the thesis's discrete-time system ``x+ = x + dt f`` (for
    which the Euler embedding is exact when each f_i does not depend on x_i, as for the bicycle).
    ``solver``: ``"L-BFGS-B"`` (default; the problem only has input bounds) or ``"SLSQP"``.
    """

    def __init__(self, system: System, levels: Sequence[float], bounds: Sequence[Any], dt: float, moves: int,
                 u_bounds: tuple[ArrayLike, ArrayLike], goal: tuple[ArrayLike, ArrayLike],
                 unsafe: tuple[ArrayLike, ArrayLike], dims: Sequence[int] = (0, 1), a: float = 0.005,
                 b: float = -10.0, c: float = 10.0, steps_per_move: int = 1, method: str = "euler",
                 disturbance: str = "face", inflate: bool = False, tau: float = 0.02, solver: str = "L-BFGS-B",
                 max_iter: int = 300, tol: float = 1e-9, overlap: str = "area") -> None:
        if not isinstance(system, System):
            raise TypeError(f"system must be a reachbox.System, got {type(system).__name__}")
        self.system = system
        n, m = system.n, system.m
        self.levels, self.bounds = check_nested(levels, bounds, system.p)
        for name, v in (("moves", moves), ("steps_per_move", steps_per_move), ("max_iter", max_iter)):
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive finite number, got {dt!r}")
        ul, uh = (np.asarray(x, dtype=np.float64) for x in u_bounds)
        if ul.shape != (m,) or uh.shape != (m,) or not (np.isfinite(ul).all() and np.isfinite(uh).all()) \
                or (ul > uh).any():
            raise ValueError(f"u_bounds must be finite (lower, upper) of shape ({m},) with lower <= upper")
        self.dims = np.asarray(dims)
        if self.dims.shape != (2,) or not np.issubdtype(self.dims.dtype, np.integer) or (self.dims < 0).any() \
                or (self.dims >= n).any() or self.dims[0] == self.dims[1]:
            raise ValueError(f"dims must be two distinct state indices below n = {n}, got {dims!r}")
        for name, pair in (("goal", goal), ("unsafe", unsafe)):
            try:
                bx = Box(*pair)
            except (TypeError, ValueError) as e:
                raise ValueError(f"{name} must be a box (lower, upper) over the two dims: {e}") from None
            if bx.n != 2:
                raise ValueError(f"{name} must be a box over the two dims, got {bx.n} coordinates")
            setattr(self, name, bx)
        if solver not in ("L-BFGS-B", "SLSQP"):
            raise ValueError(f"solver must be 'L-BFGS-B' or 'SLSQP', got {solver!r}")
        if overlap not in OVERLAPS:
            raise ValueError(f"overlap must be one of {OVERLAPS}, got {overlap!r}")
        self.overlap = overlap
        if not (isinstance(tau, (int, float)) and tau > 0):
            raise ValueError(f"tau must be a positive number, got {tau!r}")
        self.dt, self.moves, self.spm = float(dt), int(moves), int(steps_per_move)
        self.steps = self.moves * self.spm
        self.u_lower, self.u_upper = ul, uh
        self.a, self.b, self.c = float(a), float(b), float(c)
        self.method, self.disturbance, self.inflate = method, disturbance, bool(inflate)
        self.tau, self.solver, self.max_iter, self.tol = float(tau), solver, int(max_iter), float(tol)
        self._evals = 0

    def schedule(self, u: ArrayLike) -> F64:
        u = np.asarray(u, dtype=np.float64).reshape(self.moves, self.system.m)
        return np.repeat(u, self.spm, axis=0)

    def tubes(self, box0: Box, u: ArrayLike) -> TubeBatch:
        """The K tubes of the moves ``u`` from ``box0``, one batch call (level order)."""
        k = len(self.levels)
        lo, hi = np.repeat(box0.lower[None], k, 0), np.repeat(box0.upper[None], k, 0)
        return self.system.reach_batch(lo, hi, self.schedule(u), list(self.bounds), dt=self.dt, steps=self.steps,
                                       method=self.method, disturbance=self.disturbance, inflate=self.inflate)

    def _cost(self, lo: F64, hi: F64, dlo: F64 | None, dhi: F64 | None, rho: float, tau: float | None):
        """Eq. 5.9's terms of one level's tube (steps + 1, n) and their gradient."""
        i = self.dims
        L, H = lo[:, i], hi[:, i]
        e = 0.5 * (L + H) - self.goal.center
        r = np.sqrt((e * e).sum(axis=1) + 1e-18)
        fg, gl, gh = _overlap(L, H, self.goal.lower, self.goal.upper, tau, self.overlap)
        fu, ul_, uh_ = _overlap(L, H, self.unsafe.lower, self.unsafe.upper, tau, self.overlap)
        parts = {"dist": float(r.sum()), "goal": float(fg.sum()), "unsafe": float(fu.sum())}
        J = self.a * parts["dist"] + self.b * rho * parts["goal"] + self.c * rho * parts["unsafe"]
        if dlo is None:
            return J, None, parts
        dl = 0.5 * self.a * e / r[:, None] + self.b * rho * gl + self.c * rho * ul_
        dh = 0.5 * self.a * e / r[:, None] + self.b * rho * gh + self.c * rho * uh_
        grad = np.einsum("dk,dkz->z", dl, dlo[:, i]) + np.einsum("dk,dkz->z", dh, dhi[:, i])
        return J, grad, parts

    def cost(self, box0: Box, u: ArrayLike, smooth: bool = False, gradient: bool = False):
        """Eq. 5.9 of the plan ``u``: (J, gradient w.r.t. the moves or None, parts per level)."""
        self._evals += 1
        sched = self.schedule(u)
        J, G, parts = 0.0, np.zeros(self.moves * self.system.m) if gradient else None, []
        tau = self.tau if smooth else None
        if gradient:
            for rho, w in zip(self.levels, self.bounds):
                t = self.system.reach(box0, sched, w, dt=self.dt, steps=self.steps, method=self.method,
                                      disturbance=self.disturbance, inflate=self.inflate, sensitivity=("u",),
                                      hold=self.spm)
                n = self.system.n
                dlo = t.dlower_du.reshape(self.steps + 1, n, -1)
                dhi = t.dupper_du.reshape(self.steps + 1, n, -1)
                j, g, p = self._cost(t.lower, t.upper, dlo, dhi, rho, tau)
                J, G = J + j, G + g
                parts.append(p)
        else:
            J, parts = self._exact(self.tubes(box0, u), tau)
        return J, G, parts

    def _exact(self, tubes: TubeBatch, tau: float | None = None) -> tuple[float, list]:
        """Eq. 5.9 (smooth with tau) of the K tubes of a batch, and its parts per level."""
        parts = [self._cost(tubes.lower[k], tubes.upper[k], None, None, rho, tau) for k, rho in enumerate(self.levels)]
        return sum(j for j, _, _ in parts), [p for _, _, p in parts]

    @one_blas_thread
    def solve(self, box0: Box | tuple[ArrayLike, ArrayLike], warm_start: ArrayLike | None = None) -> QuantileResult:
        """The plan of least smooth cost from ``warm_start`` (moves, m; default zero inputs clipped to
        the bounds); the result reports the exact cost of its tubes. A solver failure is a status."""
        box0 = box0 if isinstance(box0, Box) else Box(*box0)
        if box0.n != self.system.n:
            raise ValueError(f"box0 must have {self.system.n} states, got {box0.n}")
        m = self.system.m
        lo_z, hi_z = np.tile(self.u_lower, self.moves), np.tile(self.u_upper, self.moves)
        mid, half = 0.5 * (lo_z + hi_z), np.maximum(0.5 * (hi_z - lo_z), 1e-300)
        z0 = np.clip(np.zeros(lo_z.size) if warm_start is None else np.asarray(warm_start, dtype=np.float64).ravel(),
                     lo_z, hi_z)
        if z0.size != lo_z.size:
            raise ValueError(f"warm_start must have shape ({self.moves}, {m})")
        self._evals = 0
        t0 = time.perf_counter()

        def fun(v):
            try:
                J, g, _ = self.cost(box0, mid + half * v, smooth=True, gradient=True)
            except ValueError:  # an unbounded tube: keep the solver away
                return 1e10, np.zeros(v.size)
            return J, g * half

        opts = {"maxiter": self.max_iter}
        opts.update({"ftol": self.tol} if self.solver == "SLSQP" else {"ftol": self.tol, "gtol": 1e-10})
        res = minimize(fun, (z0 - mid) / half, jac=True, method=self.solver, bounds=[(-1.0, 1.0)] * lo_z.size,
                       options=opts)
        u = np.clip(mid + half * res.x, lo_z, hi_z).reshape(self.moves, m)
        tubes = self.tubes(box0, u)
        J, parts = self._exact(tubes)
        return QuantileResult(u=u, tubes=tubes, cost=float(J),
                              parts={rho: p for rho, p in zip(self.levels, parts)}, status=str(res.message),
                              iterations=int(res.nit), time=time.perf_counter() - t0,
                              solver_success=bool(res.success), evaluations=self._evals)
