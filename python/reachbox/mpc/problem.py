"""Tube MPC (thesis eq. 3.8): single shooting over the natural-embedding tube, move-blocked
inputs, exact gradients from the tube's sensitivities, every plan re-verified on a fresh tube."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..box import Box
from ..system import System, Tube
from .constraints import Avoid, AvoidAll, Constraint, Margins, StayIn, cost_part, margin_program, smooth_min
from .costs import Cost
from ._slsqp import slsqp
from .._blas import one_blas_thread

F64 = NDArray[np.float64]

__all__ = ["TubeMPC", "MPCResult"]

SOLVERS = ("slsqp",)


@dataclass
class MPCResult:
    """One solve. ``feasible`` is decided on a fresh sound tube with the exact margins (zero
    tolerance), whatever the solver said; ``u`` (moves, m) is the plan (clipped to the input
    bounds), ``tube`` its fresh tube, ``margin`` the smallest exact constraint margin."""
    feasible: bool
    u: F64
    tube: Tube
    status: str
    iterations: int
    time: float
    cost: float
    margin: float
    solver_success: bool
    #: tube evaluations (values only, incl. re-verification) and sensitivity evaluations used
    tube_evaluations: int = 0
    sensitivity_evaluations: int = 0
    margins: dict = field(default_factory=dict)
    #: SLSQP solves of the last start (more than 1: the working set grew, see ``TubeMPC``)
    solver_rounds: int = 0


class TubeMPC:
    """Eq. 3.8 over a tube: decide ``moves`` input moves (moves x m, zero-order hold over
    ``steps_per_move`` integration steps of ``dt``) so that the tube from the initial box meets
    ``constraints`` (:mod:`reachbox.mpc.constraints`) and minimises ``cost`` (None: feasibility).

    ``w`` is any bounds object (a live ``GPBounds`` table: pass ``w`` again or set ``mpc.w``
    after an update). ``u_bounds`` is ``(lower, upper)`` (m,) each. The solver sees the smooth
    lower bounds of the margins (temperature ``tau``, in state units) and the tube's exact
    sensitivities; ``max_iter`` and ``time_limit`` (seconds, checked between iterations) bound it
    (``max_iter`` per solver call: each working-set round below may take as many;
    ``start_iterations=k`` caps a start's iterations over all its rounds at k).
    The solver's margins are backed off by ``backoff`` (SQP accepts small violations; the exact
    check does not). ``aggregate=True`` gives the solver one smooth-min margin per constraint and
    move (a lower bound again) instead of one per box. ``restarts``: further initial plans (moves, m) tried in turn while no
    feasible plan is found (obstacle avoidance is not convex: e.g. one start per side), unless the
    best plan so far misses its constraints by more than ``restart_margin`` (state units).
    ``verify_method`` (default ``method``): the tube of the re-verification; ``"validated"``
    certifies with a proven tube and its step enclosures (see :meth:`verify`).
    ``working_set=k`` (default 64) hands SLSQP only the ``k`` smallest margins (and every violated
    one) of the start, re-solving from the result with the margins it then violates added, at most
    ``WORKING_SET_ROUNDS`` times before all are given: SLSQP's subproblem costs about the square
    of its constraint count, and most margins of a tube (every box against every obstacle) are
    far from active (icy-road study: SLSQP 8.8 s of 28 s with all margins, 0.15 s with 64).
    ``None``: all margins. Only the solver's view changes; the plan is re-verified against every
    constraint. ``screen=(k, d)`` (default None: never): a start whose smallest margin (over all
    margins, not only the working set) stays below ``-d`` at every one of its first ``k``
    iterations is abandoned (status "abandoned: ..."), as a hopeless goal problem of Algorithm 1
    otherwise runs to the iteration limit in every working-set round. A heuristic: in the icy road
    10 of 11 goal attempts that became feasible were within 1.9 of it by iteration 20 and the
    hopeless ones 3.6-68 away, but one 3.7 away became feasible after 97 iterations.
    ``stop_feasible=True`` ends a solve at the first iterate whose smooth margins all hold and
    whose plan then passes re-verification (status "feasible iterate"): for a problem that only
    asks whether a certified plan exists (Algorithm 1's goal problem, run to its end whatever its
    cost), the iterations after it only lower the cost.
    """

    def __init__(self, system: System, w: Any, dt: float, steps_per_move: int, moves: int,
                 u_bounds: tuple[ArrayLike, ArrayLike], constraints: Sequence[Constraint], cost: Cost | None = None,
                 disturbance: str = "face", solver: str = "slsqp", substeps: int = 0, method: str = "rk4",
                 inflate: bool = True, tau: float = 0.01, max_iter: int = 100, time_limit: float | None = None,
                 tol: float = 1e-6, backoff: float = 1e-6, restarts: Sequence[ArrayLike] = (),
                 aggregate: bool = False, restart_margin: float = math.inf, verify_method: str | None = None,
                 working_set: int | None = 64, screen: tuple[int, float] | None = None,
                 stop_feasible: bool = False, start_iterations: int | None = None) -> None:
        if not isinstance(system, System):
            raise TypeError(f"system must be a reachbox.System, got {type(system).__name__}")
        self.system = system
        n, m = system.n, system.m
        for name, v in (("steps_per_move", steps_per_move), ("moves", moves), ("max_iter", max_iter)):
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive finite number, got {dt!r}")
        try:
            ul, uh = (np.asarray(b, dtype=np.float64) for b in u_bounds)
        except (TypeError, ValueError):
            raise ValueError("u_bounds must be a pair (lower, upper) of arrays of shape (m,)") from None
        if ul.shape != (m,) or uh.shape != (m,):
            raise ValueError(f"u_bounds: lower and upper must have shape ({m},), got {ul.shape} and {uh.shape}")
        if not (np.isfinite(ul).all() and np.isfinite(uh).all()) or (ul > uh).any():
            raise ValueError(f"u_bounds must be finite with lower <= upper, got {ul.tolist()} and {uh.tolist()}")
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
        if not (isinstance(tau, (int, float)) and tau > 0 and math.isfinite(tau)):
            raise ValueError(f"tau must be a positive number, got {tau!r}")
        constraints = list(constraints)
        for c in constraints:
            if not isinstance(c, Constraint):
                raise TypeError(f"constraints must be reachbox.mpc constraints (Avoid, FinalIn, ...), got {type(c).__name__}")
            c.check(n)
        if cost is not None:
            if not isinstance(cost, Cost):
                raise TypeError(f"cost must be a reachbox.mpc cost or None, got {type(cost).__name__}")
            cost.check(n)
        # obstacles over the same coordinates are checked in one pass
        groups: dict = {}
        for c in constraints:
            if isinstance(c, Avoid):
                groups.setdefault(tuple(c.dims.tolist()), []).append(c)
        merged = [c for c in constraints if not isinstance(c, Avoid)]
        merged += [AvoidAll(g) if len(g) > 1 else g[0] for g in groups.values()]
        self._checked = merged
        self.w, self.dt, self.spm, self.moves = w, float(dt), int(steps_per_move), int(moves)
        self.u_lower, self.u_upper = ul, uh
        self.constraints, self.cost = constraints, cost
        self.disturbance, self.solver, self.substeps, self.method, self.inflate = disturbance, solver, substeps, method, inflate
        if verify_method not in (None, "rk4", "euler", "validated"):
            raise ValueError(f"verify_method must be None, 'rk4', 'euler' or 'validated', got {verify_method!r}")
        self.verify_method = method if verify_method is None else verify_method
        self.tau, self.max_iter, self.time_limit, self.tol = float(tau), int(max_iter), time_limit, float(tol)
        if start_iterations is not None and not (isinstance(start_iterations, (int, np.integer))
                                                 and not isinstance(start_iterations, bool) and start_iterations >= 1):
            raise ValueError(f"start_iterations must be an integer >= 1 or None, got {start_iterations!r}")
        self.start_iterations = None if start_iterations is None else int(start_iterations)
        if not (isinstance(backoff, (int, float)) and backoff >= 0 and math.isfinite(backoff)):
            raise ValueError(f"backoff must be a finite number >= 0, got {backoff!r}")
        self.backoff = float(backoff)
        self.aggregate = bool(aggregate)
        # the solver's margins (and the cost, where built in) in one engine call per point where
        # every constraint is built in (the same numbers as their ``margins`` and ``value``;
        # aggregation works on the parts)
        self._program = None if self.aggregate else margin_program(merged, n, cost, int(steps_per_move))
        self._program_cost = self._program is not None and cost_part(cost, n) is not None
        if working_set is not None and (not isinstance(working_set, (int, np.integer)) or isinstance(working_set, bool)
                                        or working_set < 1):
            raise ValueError(f"working_set must be an integer >= 1 or None, got {working_set!r}")
        self.working_set = None if working_set is None else int(working_set)
        if screen is not None:
            ok = isinstance(screen, (tuple, list)) and len(screen) == 2
            k, d = screen if ok else (None, None)
            if not (ok and isinstance(k, (int, np.integer)) and not isinstance(k, bool) and k >= 1
                    and isinstance(d, (int, float)) and math.isfinite(d) and d >= 0):
                raise ValueError(f"screen must be None or (iterations >= 1, margin >= 0), got {screen!r}")
            screen = (int(k), float(d))
        self.screen = screen
        if not isinstance(stop_feasible, (bool, np.bool_)):
            raise TypeError(f"stop_feasible must be True or False, got {type(stop_feasible).__name__}")
        self.stop_feasible = bool(stop_feasible)
        if not (isinstance(restart_margin, (int, float)) and restart_margin >= 0):
            raise ValueError(f"restart_margin must be a number >= 0, got {restart_margin!r}")
        self.restart_margin = float(restart_margin)
        self.restarts = []
        for k, r in enumerate(restarts):
            r = np.asarray(r, dtype=np.float64)
            if r.shape != (self.moves, m):
                raise ValueError(f"restarts[{k}] must have shape ({self.moves}, {m}), got {r.shape}")
            self.restarts.append(r)
        self.steps = self.moves * self.spm
        self._counts = [0, 0]

    # ------------------------------------------------------------------ tubes
    def schedule(self, u: ArrayLike) -> F64:
        """The zero-order-hold input schedule (steps, m) of the moves ``u`` (moves, m)."""
        u = np.asarray(u, dtype=np.float64).reshape(self.moves, self.system.m)
        return np.repeat(u, self.spm, axis=0)

    def tube(self, box0: Box, u: ArrayLike, sensitivity: bool | tuple[str, ...] = False,
             method: str | None = None) -> Tube:
        """The tube of the moves ``u`` from ``box0`` (``method`` default the problem's); with
        ``sensitivity=True`` its derivatives w.r.t. the moves (``dlower_du`` / ``dupper_du``, what
        the NLP needs), or those named as in :meth:`reachbox.System.reach`."""
        self._counts[1 if sensitivity else 0] += 1
        # (only the moves' directions: the initial box's and the parameters' cost work unused)
        wrt = ("u",) if sensitivity is True else sensitivity
        extra = {"sensitivity": wrt, "hold": self.spm} if sensitivity else {}
        return self.system.reach(box0, u=self.schedule(u), w=self.w, dt=self.dt, steps=self.steps,
                                 method=method or self.method, disturbance=self.disturbance, substeps=self.substeps,
                                 inflate=self.inflate, **extra)

    def _move_derivatives(self, tube: Tube) -> tuple[F64, F64]:
        """d box ends / d moves: (steps + 1, n, moves * m) (the engine's move-blocked directions)."""
        K, n = self.steps, self.system.n
        return tube.dlower_du.reshape(K + 1, n, -1), tube.dupper_du.reshape(K + 1, n, -1)

    def evaluate(self, tube: Tube, smooth: bool, derivatives: bool = False):
        """(cost, its gradient, margins (c,), their Jacobian (c, moves m)) of a tube; exact
        margins with ``smooth=False``."""
        dlo, dhi = self._move_derivatives(tube) if derivatives else (None, None)
        return self._evaluate(tube.lower, tube.upper, dlo, dhi, smooth)

    def _tube_calls(self, box0: Box) -> tuple[Callable[[F64], tuple[F64, F64]], Callable[[F64], tuple]]:
        """The solver's two tube calls from ``box0`` for one solve (bounds and parameters as they
        are now): moves -> (lower, upper) ends, and moves -> (lower, upper, their derivatives
        w.r.t. the moves), the numbers of :meth:`tube` without building a Tube (checked once)."""
        kw = dict(w=self.w, dt=self.dt, steps=self.steps, method=self.method, disturbance=self.disturbance,
                  substeps=self.substeps, inflate=self.inflate)
        boxes = self.system.prepare(**kw).boxes
        sens = self.system._sensitivity_call(hold=self.spm, **kw)
        lo0, hi0 = box0.lower, box0.upper

        def plain(u: F64) -> tuple[F64, F64]:
            self._counts[0] += 1
            return boxes(lo0, hi0, self.schedule(u))

        def sensitive(u: F64) -> tuple[F64, F64, F64, F64]:
            self._counts[1] += 1
            return sens(lo0, hi0, self.schedule(u))

        return plain, sensitive

    def _evaluate(self, lo: F64, hi: F64, dlo: F64 | None, dhi: F64 | None, smooth: bool):
        derivatives = dlo is not None
        tau = self.tau if smooth else None
        if self._program is not None and (smooth or not derivatives):
            g, G, J, dJ = self._program.evaluate(lo, hi, dlo, dhi, tau)
            if self._program_cost:
                return J, np.zeros(self.moves * self.system.m) if dJ is None else dJ, g, G
        else:
            parts = [c.margins(lo, hi, dlo, dhi, tau) for c in self._checked]
            if smooth and self.aggregate:
                parts = [_aggregate(p, self.tau, self.moves) for p in parts]
            g = np.concatenate([p.g for p in parts]) if parts else np.zeros(0)
            G = np.concatenate([p.G for p in parts]) if parts and derivatives else None
        if derivatives and G is None:
            G = np.zeros((0, self.moves * self.system.m))
        J, dJ = 0.0, None
        if self.cost is not None:
            b = slice(0, None, self.spm)  # the move boundaries
            J, dJ = self.cost.value(lo[b], hi[b], None if dlo is None else dlo[b], None if dhi is None else dhi[b])
        return J, np.zeros(self.moves * self.system.m) if dJ is None else dJ, g, G

    def verify(self, box0: Box, u: ArrayLike) -> tuple[bool, float, Tube, dict]:
        """Re-verification: a fresh tube of the plan ``u`` (by ``verify_method``) and the exact
        margins with zero tolerance. With ``verify_method="validated"`` the tube is proven and
        the constraints on every box (obstacles, ``StayIn``) are also checked on its step
        enclosures, so the certificate covers the whole horizon between samples as well.
        Returns (feasible, smallest margin, tube, margins per constraint)."""
        u = np.asarray(u, dtype=np.float64).reshape(self.moves, self.system.m)
        if (u < self.u_lower).any() or (u > self.u_upper).any():
            return False, -math.inf, None, {"u_bounds": -math.inf}
        try:
            tube = self.tube(box0, u, method=self.verify_method)
        except ValueError as e:  # the tube blew up (unbounded / left a table, unprovable): not certified
            return False, -math.inf, None, {"tube": str(e)}
        ok, worst, per = True, math.inf, {}
        for c in self.constraints:
            g = c.margins(tube.lower, tube.upper, None, None, None).g
            if tube.step_lower is not None and isinstance(c, (Avoid, StayIn)):
                g = np.concatenate([g, c.margins(tube.step_lower, tube.step_upper, None, None, None).g])
            if g.size:
                mn = float(g.min())
                per[repr(c)] = mn
                worst = min(worst, mn)
                ok &= bool((g > 0).all() if c.strict else (g >= 0).all())
        return ok, worst, tube, per

    # ------------------------------------------------------------------ solve
    @one_blas_thread
    def solve(self, box0: Box, warm_start: ArrayLike | None = None) -> MPCResult:
        """Solve from the initial box; ``warm_start`` (moves, m), default the input bounds'
        midpoint, then the ``restarts`` while no plan is feasible (the feasible one of least
        cost, else the last try). A solver failure is a status, never an exception; the plan is
        feasible only if its fresh tube passes the exact constraints."""
        if not isinstance(box0, Box):
            box0 = Box(*box0)
        if box0.lower.shape != (self.system.n,):
            raise ValueError(f"box0 must have {self.system.n} states, got {box0.lower.shape[0]}")
        t0 = time.perf_counter()
        counts = [0, 0]
        best = None
        for start in [warm_start] + self.restarts:
            r = self._solve_once(box0, start)
            counts = [counts[0] + r.tube_evaluations, counts[1] + r.sensitivity_evaluations]
            if best is None or (r.feasible and (not best.feasible or r.cost < best.cost)):
                best = r
            if best.feasible or -math.inf < best.margin < -self.restart_margin:
                break  # (far from feasible: another start will not fix it; an unbounded tube says nothing)
        best.time, best.tube_evaluations, best.sensitivity_evaluations = time.perf_counter() - t0, *counts
        return best

    def _solve_once(self, box0: Box, warm_start: ArrayLike | None) -> MPCResult:
        m = self.system.m
        nz = self.moves * m
        lo_z, hi_z = np.tile(self.u_lower, self.moves), np.tile(self.u_upper, self.moves)
        # the solver works on the inputs scaled to [-1, 1] (inputs of very different ranges, as
        # an acceleration in [-600, 600] beside a steering angle in [-1, 1], stall SQP)
        mid, half, fixed = 0.5 * (lo_z + hi_z), np.maximum(0.5 * (hi_z - lo_z), 1e-300), hi_z == lo_z
        to_u = lambda v: np.where(fixed, mid, mid + half * v)
        if warm_start is None:
            z0 = mid.copy()
        else:
            z0 = np.asarray(warm_start, dtype=np.float64)
            if z0.shape != (self.moves, m):
                raise ValueError(f"warm_start must have shape ({self.moves}, {m}), got {z0.shape}")
            z0 = np.clip(z0.ravel(), lo_z, hi_z)
        self._counts = [0, 0]
        t_start = time.perf_counter()
        ends, sensitive_ends = self._tube_calls(box0)

        def plain(v):
            J, _, g, _ = self._evaluate(*ends(to_u(v)), None, None, smooth=True)
            return J, g - self.backoff

        def sensitive(v):
            _, dJ, _, G = self._evaluate(*sensitive_ends(to_u(v)), smooth=True)
            return dJ * half, G * half

        # (cost, margins) from plain tubes (SLSQP's line search asks only for values) and
        # (gradient, Jacobian) from sensitivities where it asks for them
        value, derivative = at_points(plain), at_points(sensitive, keep=1)

        v0 = np.where(fixed, 0.0, (z0 - mid) / half)
        r0 = value(v0)
        if r0 is None and warm_start is not None:  # the shifted plan's tube blew up: start in the middle
            v0 = np.zeros(nz)
            r0 = value(v0)
        status, iterations, success, z, rounds = "", 0, False, to_u(v0), 0
        if r0 is None:
            status = "the warm start's tube is unbounded"
        else:
            ncon = r0[1].size
            fun = lambda v: 1e10 if value(v) is None else value(v)[0]
            grad = lambda v: np.zeros(nz) if derivative(v) is None else derivative(v)[0]

            class _Stop(Exception):
                pass

            # the screen: the best smallest margin (every margin, not only the working set's)
            # over the iterations of this start (see the class docs)
            seen = {"iterations": 0, "best": -math.inf}

            def callback(vk, *a):
                seen["iterations"] += 1
                if self.time_limit is not None and time.perf_counter() - t_start > self.time_limit:
                    raise _Stop(vk.copy(), False, "time limit")
                r = value(vk)
                if r is not None and r[1].size:
                    seen["best"] = max(seen["best"], float(r[1].min()) + self.backoff)
                if self.stop_feasible and r is not None and (r[1] + self.backoff >= 0).all():
                    # (the smooth margins bound the exact ones from below: the check is one tube)
                    if self.verify(box0, np.clip(to_u(vk), lo_z, hi_z).reshape(self.moves, m))[0]:
                        raise _Stop(vk.copy(), True, "feasible iterate")
                if self.screen is None:
                    return
                its, depth = self.screen
                if seen["iterations"] >= its and seen["best"] < -depth:
                    raise _Stop(vk.copy(), False, f"abandoned: the smallest margin stayed below {-depth:g} for "
                                                  f"{its} iterations (best {seen['best']:.3g})")

            # the margins handed to the solver: all, or a working set grown by what it violates
            active = None if self.working_set is None or ncon <= self.working_set else _nearest(r0[1], self.working_set)
            v, rounds, sum_nit = v0, 0, 0
            for rnd in range(WORKING_SET_ROUNDS + 1):
                sel = slice(None) if active is None else active
                k = ncon if active is None else active.size
                cons = lambda v, sel=sel, k=k: -np.ones(k) if value(v) is None else value(v)[1][sel]
                jac = lambda v, sel=sel, k=k: np.zeros((k, nz)) if derivative(v) is None else derivative(v)[1][sel]
                rounds += 1
                cap = self.max_iter if self.start_iterations is None else min(self.max_iter, self.start_iterations - sum_nit)
                try:
                    res = slsqp(fun, grad, cons if ncon else None, jac, v, -np.ones(nz), np.ones(nz), cap,
                                self.tol, callback)
                    v, status, success = res.x, res.message, res.success
                    iterations += int(res.nit)
                    sum_nit += int(res.nit)
                except _Stop as e:
                    v, success, status = e.args
                    iterations += seen["iterations"] - sum_nit  # (the interrupted round's)
                    break
                r = value(v)
                if active is None or r is None or (self.start_iterations is not None and sum_nit >= self.start_iterations):
                    break
                missed = np.setdiff1d(np.flatnonzero(r[1] < 0), active)
                if missed.size == 0:
                    break
                # the violated margins join, with the nearest at the new point; the last round
                # gives them all
                grown = np.union1d(np.union1d(active, missed), _nearest(r[1], self.working_set))
                active = None if rnd + 1 == WORKING_SET_ROUNDS or grown.size >= ncon else grown
            z = to_u(v)
        plan = np.clip(z, lo_z, hi_z).reshape(self.moves, m)
        feasible, worst, tube, per = self.verify(box0, plan)
        J = math.nan if tube is None else self.evaluate(tube, smooth=False)[0]
        if success and not feasible:
            status = f"rejected by re-verification (smallest exact margin {worst:.3g}): {status}"
        return MPCResult(feasible=feasible, u=plan, tube=tube, status=status, iterations=iterations,
                         time=time.perf_counter() - t_start, cost=J, margin=worst, solver_success=success,
                         tube_evaluations=self._counts[0], sensitivity_evaluations=self._counts[1], margins=per,
                         solver_rounds=rounds)


def at_points(fn: Callable[[F64], Any], keep: int = 9) -> Callable[[F64], Any]:
    """``fn`` of the solver's scaled point, memoised by the point (the last ``keep`` points:
    SLSQP asks for the cost and the margins at the same point separately), None where ``fn``
    raises ValueError (an unbounded tube, or one that left a table): the callers then give the
    solver a large cost and violated margins."""
    store: dict = {}

    def get(v: F64) -> Any:
        key = v.tobytes()
        if key not in store:
            if len(store) >= keep:
                store.clear()
            try:
                store[key] = fn(v)
            except ValueError:
                store[key] = None
        return store[key]

    return get


#: re-solves with a grown working set before all margins are given (see TubeMPC)
WORKING_SET_ROUNDS = 3


def _nearest(g: F64, k: int) -> NDArray[np.intp]:
    """The indices of the ``k`` smallest margins and of every negative one, ascending."""
    k = min(k, g.size)
    near = np.argpartition(g, k - 1)[:k]
    return np.union1d(near, np.flatnonzero(g < 0))


def _aggregate(p: Margins, tau: float, moves: int) -> Margins:
    """One smooth-min lower bound per block of a constraint's margins (``moves`` blocks)."""
    g = p.g
    k = max(1, min(moves, g.size))
    parts = np.array_split(np.arange(g.size), k)
    vals, rows = [], []
    for idx in parts:
        v, wts = smooth_min(g[idx], tau)
        vals.append(v)
        if p.G is not None:
            rows.append(wts @ p.G[idx])
    return Margins(np.array(vals), np.array(rows) if p.G is not None else None)
