"""Implicit active set invariance filtering (thesis ch. 7.5.3, eqs. 7.47-7.48): a safety filter for
an uncertified controller, certified by validated tubes of the learned model.

At each control instant ``t`` (every ``period``) with state ``x`` and desired input ``u_des`` the
filter looks for the input ``u`` nearest ``u_des`` along the segment from ``u_des`` to the backup
controller's input at ``x`` (``u_des`` itself first, then the backup input, then bisection between
them) that has a **certificate**:

1. the tube of the model from the point ``x`` under ``u`` held over ``[t, t + period]`` (validated:
   its enclosure over the whole period), and
2. from its final box, the eq. 7.41 tube (validated, with its step enclosures) of the backup closed
   loop ``u = u_r + K (x - x_r)`` over ``horizon``: the reference is the backup LQR rolled out
   under the GP mean from the box's centre ``c`` towards ``backup_target(c)`` (e.g. "stop and hover
   here"; default the backup's own target),

both inside the safety set ``S = {h >= 0}`` at every time (every step enclosure's lower bound of h
>= 0), with the disturbance inside the GP's ``-/+ s sigma`` residual table. The certified ``u`` is
applied over the period. When no candidate is certified, an observation is taken (the GP is
updated), the search is tried once more, and otherwise the vehicle follows the **last certificate's
backup law** ``u_r(t) + K (x - x_r(t))``: the state is inside that certificate's tube (it was
proven to be), so it stays in S until that certificate's horizon ends (``t_end``); past it (logged
as ``exhausted``) the backup's LQR holds its last target, uncertified.

What is certified, stated: S is not shown forward invariant; each certificate proves (with the GP
bound's probability) that the state stays in S up to its ``t_end``, and renewing it every period
keeps the state in S for as long as renewals succeed, with ``horizon`` of slack when they fail. The
thesis asks less ("some slice of the tube lies in S", Figure 7.4); a terminal set invariant under
the backup would make it unconditional, but box tubes of the multirotor's LQR loop grow without
bound after ~1 s in every coordinate system tried, so no such set is used.

Deviations from the thesis (stated): the thesis's filter is the QP ``min |u - u_des|`` subject to
a CBF condition on ``Phi = max_t LSE(h over the tube's corners)`` whose gradient comes from the
tube's sensitivity to its initial box. Here the certificate is the exact (non-smooth) condition
"the whole tube stays in S", checked by fresh sound tubes for every candidate, and the search is
one-dimensional (bisection on the segment to the backup input).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._core import SlackHints
from ..gp import GPBounds
from ..system import DisturbanceMode, System
from .feedback import FeedbackTube, current_model, feedback_tube
from ._history import append_bounded, checked_keep
from .reference import GPMeans, LQRReference, _clamp, _vector
from .._blas import one_blas_thread

__all__ = ["Certificate", "ImplicitASIF", "ParabolicSafeSet"]

F64 = NDArray[np.float64]

#: the rk4 mode's widening of the held period's end box (relative, and absolute near 0): float
#: rounding of the period's RK4 steps (~100 ulps of O(1) increments), far below any tube's width
_RK4_ROUNDING = 1e-14


@dataclass(frozen=True)
class ParabolicSafeSet:
    """``h(x) = x_b - a (x_a^2 - c) >= 0`` (eq. 7.48: ``a = 10``, ``c = 0.0625``, ``x_a = y``, ``x_b
    = z``). ``box_min`` is the exact minimum of h over boxes (h falls with |x_a| and rises with
    x_b, so it sits at the box's lower x_b and its largest |x_a|)."""

    a: float = 10.0
    c: float = 0.0625
    dims: tuple[int, int] = (0, 2)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.a) and self.a > 0 and np.isfinite(self.c)):
            raise ValueError(f"a must be positive and c finite, got a = {self.a}, c = {self.c}")
        if len(self.dims) != 2 or self.dims[0] == self.dims[1]:
            raise ValueError(f"dims must be two different state indices, got {self.dims}")

    def h(self, x: ArrayLike) -> F64:
        x = np.asarray(x, dtype=np.float64)
        i, j = self.dims
        return x[..., j] - self.a * (x[..., i] ** 2 - self.c)

    def box_min(self, lower: ArrayLike, upper: ArrayLike) -> F64:
        lo, hi = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
        i, j = self.dims
        big = np.maximum(lo[..., i] ** 2, hi[..., i] ** 2)
        return lo[..., j] - self.a * (big - self.c)


@dataclass(frozen=True)
class Certificate:
    """A certified input: ``u`` held over ``[t, t + period]`` (``first``: the validated tube of that
    period), then the backup tube ``backup`` (its reference, gain and step enclosures) to
    ``t_end``; ``margin`` the least lower bound of h over both."""

    t: float
    u: F64
    first: Any
    backup: FeedbackTube
    margin: float

    @property
    def t_end(self) -> float:
        return float(self.backup.times[-1])


@dataclass
class ImplicitASIF:
    """The implicit ASIF (module docs). ``system`` is the model with the unknown parts as
    disturbances ``w``; ``bounds`` a :class:`~reachbox.gp.GPBounds` with ``residual=True`` (the
    model carries the GP means, the tubes the ``-/+ s sigma`` residual); ``backup`` the
    :class:`LQRReference` of the backup controller; ``safe`` the safety set; ``u_bounds`` the inputs'
    range (candidates are clipped to it). The backup tube runs ``horizon`` seconds in steps of
    ``dt``; the filter acts every ``period`` (the first tube takes ``substeps`` validated micro-steps
    over it). ``search``: bisection steps between ``u_des`` and the backup input;
    ``backup_target(c) -> target state``: where the backup reference from the box centre ``c`` goes
    (the backup's gain is kept; its trim follows the target). ``method="validated"`` (default)
    proves the tubes and checks S on their step enclosures; ``"rk4"`` uses the (inflated) RK4
    tubes and checks S on the hulls of consecutive boxes, as :class:`~reachbox.mpc.TubeMPC` does
    by default: several times faster, not a proof between samples. ``keep``: how many
    certificates (``history``) and log entries (``log``) to keep, the newest (default None: all;
    a long-running loop should bound them). ``slack_hints`` (validated): each held period's and
    backup tube's steps start their proofs from the slack the same steps of the last such tube
    needed (:class:`reachbox.SlackHints`): about half the checks and no looser on the ch. 7.5.3 landings;
    the certificates then depend on the filter's history as well as on its inputs (each is proven
    all the same)."""

    system: System
    bounds: GPBounds
    backup: LQRReference
    safe: ParabolicSafeSet
    u_bounds: tuple[ArrayLike, ArrayLike]
    period: float = 0.05
    horizon: float = 0.5
    dt: float = 0.05
    substeps: int = 4
    disturbance: DisturbanceMode = "face"
    search: int = 5
    backup_target: Callable[[F64], ArrayLike] | None = None
    method: str = "validated"
    keep: int | None = None
    slack_hints: bool = True
    certificate: Certificate | None = field(default=None, init=False)
    #: every certificate made, in order (the figure's tubes)
    history: list[Certificate] = field(default_factory=list, init=False)
    log: list[dict] = field(default_factory=list, init=False)

    def __post_init__(self) -> None:
        if not isinstance(self.system, System):
            raise TypeError(f"system must be a reachbox.System, got {type(self.system).__name__}")
        if not isinstance(self.bounds, GPBounds) or not self.bounds.residual:
            raise ValueError("bounds must be a reachbox.gp.GPBounds with residual=True (the model carries the means)")
        if not isinstance(self.backup, LQRReference) or self.backup.system is not self.system:
            raise ValueError("backup must be an LQRReference built for the same system")
        if not isinstance(self.safe, ParabolicSafeSet):
            raise TypeError(f"safe must be a ParabolicSafeSet, got {type(self.safe).__name__}")
        m = self.system.m
        lo, hi = (_vector(v, m, "u_bounds") for v in self.u_bounds)
        if np.any(lo >= hi):
            raise ValueError("u_bounds must have lower < upper in every input")
        self.u_bounds = (lo, hi)
        for name in ("period", "horizon", "dt"):
            v = float(getattr(self, name))
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v}")
            setattr(self, name, v)
        self.steps = int(round(self.horizon / self.dt))
        if abs(self.steps * self.dt - self.horizon) > 1e-9 * self.horizon:
            raise ValueError(f"horizon must be a multiple of dt = {self.dt}, got {self.horizon}")
        if not (isinstance(self.search, (int, np.integer)) and self.search >= 0):
            raise ValueError(f"search must be a number of bisection steps >= 0, got {self.search}")
        if not (isinstance(self.substeps, (int, np.integer)) and self.substeps >= 1):
            raise ValueError(f"substeps must be an integer >= 1, got {self.substeps}")
        if len(self.bounds.parts) != self.system.p:
            raise ValueError(f"bounds have {len(self.bounds.parts)} disturbances, the system has p = {self.system.p}")
        if max(self.safe.dims) >= self.system.n or min(self.safe.dims) < 0:
            raise ValueError(f"safe.dims {self.safe.dims} out of range for n = {self.system.n} states")
        if self.method not in ("validated", "rk4"):
            raise ValueError(f"method must be 'validated' or 'rk4', got {self.method!r}")
        self.keep = checked_keep(self.keep)
        if not isinstance(self.slack_hints, bool):
            raise TypeError(f"slack_hints must be True or False, got {self.slack_hints!r}")
        if self.backup_target is not None and not callable(self.backup_target):
            raise TypeError("backup_target must be a callable x -> target state, or None")
        self.means = GPMeans(self.bounds)
        # the backup tubes' and the held periods' slack hints: each tube starts its steps' proofs
        # where the last one's ended (validated tubes; about half the checks, the same proofs)
        hinted = self.slack_hints and self.method == "validated"
        self._hints = SlackHints() if hinted else None
        self._first_hints = SlackHints() if hinted else None
        self._models: dict = {}  # (current_model: the traced models by capacity, and their data)
        self._calls = 0  # certify() calls (the log's "candidates" per filter step)
        self._tv = self.means.time_varying

    # -------------------------------------------------------------- learning
    @one_blas_thread
    def observe(self, t: float, x: ArrayLike, w: ArrayLike) -> None:
        """Add the observed disturbance values ``w`` (p,) at state ``x`` (time ``t``) to the GPs."""
        self.means.observe(t, _vector(x, self.system.n, "x"), w)

    def _model(self) -> System:
        """The model with the GP means traced in, the current data set."""
        return current_model(self.system, self.means, self._models)

    # -------------------------------------------------------------- certificates
    @one_blas_thread
    def certify(self, t: float, x: ArrayLike, u: ArrayLike) -> Certificate | None:
        """The certificate of holding ``u`` from state ``x`` at ``t`` (module docs), or None."""
        x = _vector(x, self.system.n, "x")
        u = _clamp(_vector(u, self.system.m, "u"), *self.u_bounds)
        t = float(t)
        self._calls += 1
        model = self._model()
        t1 = t + self.period
        # the residual table at the horizon's end: with a time-varying GP sigma only grows while no
        # observation arrives, so that table holds over the whole certificate
        w = self.bounds.update(t1 + self.horizon if self._tv else None)
        try:
            if self.method == "validated":
                first = model.reach((x, x), u=u, w=w, dt=self.period, steps=1, substeps=self.substeps,
                                    method="validated", disturbance=self.disturbance, t0=t, hints=self._first_hints)
            else:  # the period in `substeps` RK4 steps (their hulls checked)
                first = model.reach((x, x), u=u, w=w, dt=self.period / self.substeps, steps=self.substeps,
                                    method="rk4", disturbance=self.disturbance, t0=t)
        except ValueError:
            return None
        m1 = _margin(self.safe, first)
        if not m1 >= 0:
            return None
        lo, hi = first.lower[-1], first.upper[-1]
        if self.method == "rk4":
            # RK4 tubes are not rounded outward: a coordinate the held input moves exactly (the
            # tilt under a held rate: zero width, zero truncation estimate) lands where our float
            # RK4 puts it, and the plant's own integrator (other steps, other operation order) may
            # end some ulps of the increments away; the backup starts from the box widened by that
            lo, hi = lo - _RK4_ROUNDING * (1.0 + np.abs(lo)), hi + _RK4_ROUNDING * (1.0 + np.abs(hi))
        c = 0.5 * (lo + hi)
        # (checked here: inside the try below a bad target would read as "no certificate")
        target = None if self.backup_target is None else _vector(self.backup_target(c), self.system.n,
                                                                  "backup_target's result")
        try:
            ref = self.backup.generate(c, t0=t1, dt=self.dt, steps=self.steps, w_mean=self.means, target=target)
            back = feedback_tube(model, ref, self.backup.K, w, x0=(lo, hi), disturbance=self.disturbance,
                                 method=self.method, hints=self._hints)
        except ValueError:
            return None
        m2 = _margin(self.safe, back)
        if not m2 >= 0:
            return None
        return Certificate(t, u, first, back, min(m1, m2))

    @one_blas_thread
    def filter(self, t: float, x: ArrayLike, u_des: ArrayLike,
               measure: Callable[[float, F64], ArrayLike] | None = None) -> dict:
        """The filter at a control instant: makes the new certificate (or keeps the last one's
        backup, taking an observation through ``measure(t, x) -> w``) and returns what it did:
        ``u`` (the input now), ``modified`` (the certified input differs from ``u_des``), ``backup``
        (no new certificate: the last one's backup law is followed), ``exhausted`` (and its
        horizon has run out: nothing certifies the state any more), ``seconds``, ``candidates``
        (inputs tried, each a fresh pair of tubes)."""
        start = time.perf_counter()
        calls = self._calls
        x = _vector(x, self.system.n, "x")
        u_des = _clamp(_vector(u_des, self.system.m, "u_des"), *self.u_bounds)
        cert = self._search(t, x, u_des)
        observed = False
        if cert is None and measure is not None:
            self.observe(t, x, measure(t, x))
            observed = True
            cert = self._search(t, x, u_des)
        if cert is not None:
            self.certificate = cert
            append_bounded(self.history, cert, self.keep)
        active = self.certificate
        info = {
            "t": float(t), "certified": cert is not None, "observed": observed,
            "modified": cert is not None and bool((cert.u != u_des).any()),
            "backup": cert is None, "exhausted": active is None or t > active.t_end,
            "margin": None if cert is None else cert.margin, "seconds": 0.0, "candidates": self._calls - calls,
        }
        info["u"] = self.control(t, x) if active is not None else self.backup.policy(x)
        info["seconds"] = time.perf_counter() - start
        append_bounded(self.log, info, self.keep)
        return info

    def _search(self, t: float, x: F64, u_des: F64) -> Certificate | None:
        cert = self.certify(t, x, u_des)
        if cert is not None:
            return cert
        u_b = self.backup.policy(x)
        best = self.certify(t, x, u_b)
        if best is None:
            return None
        lo, hi = 0.0, 1.0  # u_des + lam (u_b - u_des): not certified at lo, certified at hi
        for _ in range(self.search):
            mid = 0.5 * (lo + hi)
            c = self.certify(t, x, u_des + mid * (u_b - u_des))
            if c is None:
                lo = mid
            else:
                hi, best = mid, c
        return best

    def control(self, t: float, x: ArrayLike) -> F64:
        """The input at ``(t, x)`` under the active certificate: its held input during its period,
        its backup law after."""
        c = self.certificate
        if c is None:
            raise ValueError("no certificate yet: call filter() first")
        if t < c.t + self.period - 1e-12:
            return c.u
        if t > c.t_end + 1e-12:
            # past the certified horizon (counted as ``exhausted``): the backup's hover, uncertified
            return self.backup.policy(x)
        return c.backup.control(t, x)


def _margin(safe: ParabolicSafeSet, tube: Any) -> float:
    """The least lower bound of h over what S is checked on: a validated tube's step enclosures,
    else the hulls of consecutive sample boxes (:meth:`ParabolicSafeSet.box_min` of those boxes,
    on the two coordinates h reads: a certificate's hot path)."""
    i, j = safe.dims
    if getattr(tube, "step_lower", None) is not None:
        return float(safe.box_min(tube.step_lower, tube.step_upper).min())
    lo_i, hi_i, lo_j = tube.lower[:, i], tube.upper[:, i], tube.lower[:, j]
    big = np.maximum(lo_i * lo_i, hi_i * hi_i)
    return float((np.minimum(lo_j[:-1], lo_j[1:]) - safe.a * (np.maximum(big[:-1], big[1:]) - safe.c)).min())
