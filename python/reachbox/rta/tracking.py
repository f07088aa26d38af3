"""Algorithm 4 (thesis ch. 6.3): runtime assurance of reference tracking with tubes recomputed as
the disturbance is learned.

:class:`TrackingRTA` holds the current plan: a reference from the current state (LQR on the
linearisation, rolled out with the GP means), its controlled-invariant tube from the point state,
and the time ``t_r`` of eq. 6.13 at which the tube first reaches ``eps`` from the reference. Until
``t_r`` the assurance law keeps the state in the tube, hence within ``eps`` of the reference
(Theorem 10); at ``t_r`` it takes an observation of the disturbance, updates the GPs and plans
again from the state reached. Sign convention: ``u = u_r + K (x - x_r)`` (the reference's LQR).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..bounds import GridBounds
from ..box import Box
from ..gp import GPBounds
from ..system import DisturbanceMode, System
from .feedback import FeedbackTube, current_model, feedback_tube
from .invariant import ControlledTube, TubeView, _checked, _controlled_tube, join
from ._history import append_bounded, checked_keep
from .reference import GPMeans, LQRReference, _vector
from .._blas import one_blas_thread

__all__ = ["Plan", "TrackingRTA"]

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class Plan:
    """One planning of Algorithm 4 / 5: made at ``t`` from state ``x`` with ``observations`` in
    the GPs; ``tube`` (a :class:`ControlledTube` or :class:`FeedbackTube`, with its reference),
    ``t_exit`` (the last sample before eq. 6.13's ``t_r``; the horizon's end if the tube stays
    within eps), ``t_land`` (the first tube box inside the landing box up to ``t_exit``, or None),
    ``width`` the tube's largest width up to ``t_exit``, ``bounds`` the disturbance bounds at the
    planning time (for ``mode="feedback"`` the residual's; with a time-varying GP those of the
    tube's first piece, taken at that piece's end), ``seconds`` the time planning took and
    ``table_seconds`` the part of it spent updating the GP tables (the rest is the reference and
    its tube: what the thesis times)."""

    t: float
    x: F64
    observations: int
    tube: TubeView
    t_exit: float
    t_land: float | None
    width: float
    bounds: GridBounds
    seconds: float
    table_seconds: float = 0.0


@dataclass
class TrackingRTA:
    """Runtime assurance of reference tracking (Algorithms 4 and 5).

    ``system`` is the model with the unknown parts as disturbances ``w``; ``bounds`` a
    :class:`~reachbox.gp.GPBounds` whose GPs learn them (observations are added to those GPs);
    ``reference`` an :class:`LQRReference` towards the target; ``eps`` the tracking threshold;
    ``land`` an optional landing box (the reference's target must lie inside it); the tube runs
    ``horizon`` seconds in steps of ``dt`` keeping ``band`` around the reference (see
    :func:`controlled_tube`). Ch. 7's sliding window of observations is the GPs' own ``window``.

    ``mode="controlled"`` (ch. 6, Algorithm 4): controlled-invariant tubes and the assurance law
    eq. 6.19 on the ``mu -/+ s sigma`` tables of ``bounds``. ``mode="feedback"`` (ch. 7, Algorithm
    5): eq. 7.41's tubes of the closed loop ``u = u_r + K (x - x_r)`` with the reference's LQR gain,
    the GP means traced into the model (:func:`with_means`, exact in time) and ``bounds`` built
    with ``residual=True`` (``-/+ s sigma``); for time-varying GPs the tube runs in pieces of
    ``tv_chunk`` steps, each with the residual table at its end (sigma only grows while no
    observation arrives, so that table holds over the piece), as many pieces per engine call as
    the last plan needed. ``hold=T_s``: the controller samples
    the state every ``T_s`` and holds its input; the plans then cover the hold too (ch. 7: inputs
    widened by the hold's error, :func:`feedback_tube`; ch. 6: the law saturates a hold's travel
    before the faces, :func:`hold_margin`); without it they assume the law acts continuously.

    Use :meth:`step` in the control loop: it plans when needed (taking an observation through
    ``measure(t, x) -> w`` at every ``t_r``) and returns the assurance input. ``keep``: how many
    plans ``plans`` keeps, the newest (default None: all; a long-running loop should bound it)."""

    system: System
    bounds: GPBounds
    reference: LQRReference
    eps: float
    land: Box | None = None
    horizon: float = 10.0
    dt: float = 0.01
    band: ArrayLike | None = None
    disturbance: DisturbanceMode = "face"
    chunk: int = 100
    mode: str = "controlled"
    tv_chunk: int = 10
    hold: float | None = None
    keep: int | None = None
    plans: list[Plan] = field(default_factory=list, init=False)

    def __post_init__(self) -> None:
        if not isinstance(self.system, System):
            raise TypeError(f"system must be a reachbox.System, got {type(self.system).__name__}")
        if not isinstance(self.bounds, GPBounds):
            raise TypeError(f"bounds must be a reachbox.gp.GPBounds, got {type(self.bounds).__name__}")
        if not isinstance(self.reference, LQRReference):
            raise TypeError(f"reference must be an LQRReference, got {type(self.reference).__name__}")
        if self.reference.system is not self.system:
            raise ValueError("reference must be built for the same system")
        n = self.system.n
        self.eps = float(self.eps)
        if not (np.isfinite(self.eps) and self.eps > 0):
            raise ValueError(f"eps must be a positive number, got {self.eps}")
        self.band = np.zeros(n) if self.band is None else _vector(self.band, n, "band")
        if np.any(self.band < 0) or np.any(self.band >= self.eps):
            raise ValueError(f"band must lie in [0, eps) = [0, {self.eps})")
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be positive, got {self.dt}")
        self.steps = int(round(self.horizon / self.dt))
        if self.steps < 1:
            raise ValueError(f"horizon must be at least one step dt, got {self.horizon}")
        if not (isinstance(self.chunk, (int, np.integer)) and self.chunk >= 1):
            raise ValueError(f"chunk must be a positive number of steps, got {self.chunk}")
        if self.land is not None:
            if not isinstance(self.land, Box) or self.land.lower.shape != (n,):
                raise ValueError(f"land must be a reachbox.Box of {n} states")
            if not self.land.contains(self.reference.target):
                raise ValueError("the landing box does not contain the reference's end (the LQR target)")
        if len(self.bounds.parts) != self.system.p:
            raise ValueError(f"bounds have {len(self.bounds.parts)} disturbances, the system has p = {self.system.p}")
        self.means = GPMeans(self.bounds)
        if self.mode not in ("controlled", "feedback"):
            raise ValueError(f"mode must be 'controlled' or 'feedback', got {self.mode!r}")
        if (self.mode == "feedback") != self.bounds.residual:
            raise ValueError("mode='feedback' needs GPBounds(..., residual=True) (the model carries the means); "
                             "mode='controlled' needs the full mu -/+ s sigma tables")
        self.keep = checked_keep(self.keep)
        if not (isinstance(self.tv_chunk, (int, np.integer)) and self.tv_chunk >= 1):
            raise ValueError(f"tv_chunk must be a positive number of steps, got {self.tv_chunk}")
        self._models: dict = {}  # (current_model: the traced models by capacity, and their data)
        self._rate: F64 | None = None  # the last held-law piece's rate bound (see _feedback)
        self._batch = 4  # tv_chunk pieces per engine call (see _feedback)
        self._table_seconds = 0.0  # (the plan being made's GP table updates)

    # -------------------------------------------------------------- the learned disturbance
    @property
    def plan(self) -> Plan | None:
        return self.plans[-1] if self.plans else None

    @property
    def observations(self) -> int:
        return sum(gp.n_observations for _, _, gp in self.means.parts)

    @one_blas_thread
    def observe(self, t: float, x: ArrayLike, w: ArrayLike) -> None:
        """Add the observed disturbance values ``w`` (p,) at state ``x`` (time ``t``) to the GPs."""
        self.means.observe(t, _vector(x, self.system.n, "x"), w)

    # -------------------------------------------------------------- Algorithm 4
    @one_blas_thread
    def replan(self, t: float, x: ArrayLike) -> Plan:
        """A new reference from ``x`` at ``t``, its tube from the point ``x``, ``t_r`` (eq. 6.13)."""
        start = time.perf_counter()
        self._table_seconds = 0.0
        x = _vector(x, self.system.n, "x")
        tv = self.means.time_varying
        if self.mode == "controlled":
            w = self._tables(float(t) if tv else None)
            tube = self._controlled(x, float(t), w)
        else:
            # (time-varying: the pieces make their own tables; the plan keeps its first piece's)
            w = None if tv else self._tables(None)
            tube, w = self._feedback(x, float(t), w, tv)
        k = tube.valid_until(self.eps)
        land = None
        if self.land is not None:
            j = tube.first_inside(self.land.lower, self.land.upper, until=k)
            land = None if j is None else float(tube.times[j])
        width = float((tube.upper[: k + 1] - tube.lower[: k + 1]).max())
        plan = Plan(float(t), x, self.observations, tube, float(tube.times[k]), land, width, w, time.perf_counter() - start,
                    self._table_seconds)
        append_bounded(self.plans, plan, self.keep)
        return plan

    def _tables(self, t: float | None) -> GridBounds:
        """The GP tables at ``t`` (``bounds.update``), timed into the plan's ``table_seconds``."""
        start = time.perf_counter()
        w = self.bounds.update(t)
        self._table_seconds += time.perf_counter() - start
        return w

    def _pieces(self, x: F64, t: float, size: int, piece: Callable[..., Any]) -> Any:
        """The reference and its tube in pieces of ``size`` steps, each from the last box of the
        one before, until the tube reaches eps (eq. 6.13) or the horizon ends: only what the plan
        uses is computed. ``piece(ref, box, t_from, steps)`` computes one piece's tube."""
        parts: list = []
        done, x_from, t_from, box = 0, x, t, None
        while done < self.steps:
            k = min(size, self.steps - done)
            ref = self.reference.generate(x_from, t0=t_from, dt=self.dt, steps=k, w_mean=self.means, retrim=not parts)
            part = piece(ref, box, t_from, k)
            parts.append(part)
            done += part.steps
            if part.steps < k or part.deviation(-1) >= self.eps:
                break
            x_from, t_from, box = ref.x[-1], float(ref.times[-1]), (part.lower[-1], part.upper[-1])
        return join(parts)

    def _controlled(self, x: F64, t: float, w: Any) -> ControlledTube:
        # the previous plan's authority structure, checked again on the whole tube below
        au = [self.plan.tube.authority if self.plan is not None else None]

        def piece(ref, box, t_from, k):
            # (controlled_tube's arguments checked once: the reference's inputs lie in its u_bounds
            # by construction, the band in __post_init__)
            lo0, hi0 = (ref.x[0], ref.x[0]) if box is None else box
            part = _controlled_tube(self.system, ref, self.reference.u_bounds, self.band, lo0, hi0, w, self.disturbance,
                                    "rk4", 0, True, self.eps, au[0])
            au[0] = part.authority
            return part

        return _checked(self.system, self._pieces(x, t, self.chunk, piece), self.hold, w)

    def _feedback(self, x: F64, t: float, w: Any, tv: bool) -> tuple[FeedbackTube, GridBounds]:
        """The plan's tube and the bounds of its first piece (``w`` unless time-varying)."""
        model = current_model(self.system, self.means, self._models)  # (parameters set once per plan)
        size = self.tv_chunk
        first: list = [w]

        def piece(ref, box, t_from, k):
            # time-varying: the residual table at the end of each piece of tv_chunk steps, the
            # pieces in one engine call
            resid = [self._tables(t_from + min(i + size, k) * self.dt) for i in range(0, k, size)] if tv else w
            if first[0] is None:
                first[0] = resid[0]
            part = feedback_tube(model, ref, self.reference.K, resid, x0=box, disturbance=self.disturbance,
                                 stop=self.eps, hold=self.hold, rate=self._rate, piece=size if tv else None)
            if part.rate is not None and part.steps:
                # the next call (or plan) starts from this one's bound: one tube per call while
                # it holds
                self._rate = part.rate.max(axis=0)
            return part

        if not tv:
            return self._pieces(x, t, self.chunk, piece), w
        # as many pieces per call as the last plan used (tables for pieces past eps are wasted),
        # at most 8 (a plan that ran to the horizon would otherwise ask the next for its whole
        # horizon's tables up front)
        tube = self._pieces(x, t, size * self._batch, piece)
        self._batch = min(max(1, -(-tube.steps // size)), 8)
        return tube, first[0]

    def due(self, t: float) -> bool:
        """Is a new plan due at ``t`` (no plan yet, or ``t`` past the plan's last sample before
        t_r)? A plan that certifies a landing also ends there: the vehicle is expected to have
        touched down by ``t_land``; flying on plans again."""
        p = self.plan
        return p is None or t >= p.t_exit

    def step(self, t: float, x: ArrayLike, measure: Callable[[float, F64], ArrayLike] | None = None) -> F64:
        """The assurance input at ``t`` for state ``x``; at ``t_r`` (or first) an observation
        ``measure(t, x)`` is added to the GPs and the plan is made again from ``x``."""
        xx = _vector(x, self.system.n, "x")
        if self.due(t):
            if measure is not None:
                self.observe(t, xx, measure(t, xx))
            self.replan(t, xx)
        return self.control(t, xx)

    def control(self, t: float, x: ArrayLike) -> F64:
        """Eq. 6.19 on the current plan's tube."""
        if self.plan is None:
            raise ValueError("no plan yet: call step() or replan() first")
        return self.plan.tube.control(t, x)
