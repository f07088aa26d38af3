"""Controlled-invariant tubes around a reference and the assurance law (thesis ch. 6.3.2).

The tube (eqs. 6.7-6.10) is the embedding in which the controller's full authority ``[u_lo, u_hi]``
plays against the disturbance bounds: on the lower face of a state its inputs take the value that
pushes it up, on the upper face the one that pushes it down; faces never cross the reference (kept
``band`` away from it). The assurance law (eq. 6.19) drives each input from its own state's place
in the tube, reaching full authority on the faces, so it satisfies eq. 6.11 and keeps every state
in the tube (Theorem 10's argument, [76] Theorem 1).

The construction needs each input to act on exactly one state and monotonically there
(Assumption 9 in the form eq. 6.17 has it): checked with the interval Jacobian of ``f`` over the
whole tube; a ValueError says which input breaks it.

Eq. 6.19 as printed pushes the wrong way (at the upper face it gives ``2 u_r - u_lo``); the law here
gives ``u_lo`` (for an input that raises its state) on the upper face and ``u_hi`` on the lower
face, which is what eq. 6.11 asks.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..bounds import as_bounds
from ..system import DisturbanceMode, Method, System
from .reference import Reference, _vector

__all__ = ["Authority", "TubeView", "ControlledTube", "controlled_tube", "authority", "check_authority", "hold_margin",
           "join"]

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class Authority:
    """Which state each input acts on (``state[k]``, -1: none) and the input values pushing that
    state up (``up``) and down (``down``)."""

    state: tuple[int, ...]
    up: F64
    down: F64


def _jacobian_over(system: System, lower: ArrayLike, upper: ArrayLike, u_bounds: tuple[F64, F64],
                   w: Any) -> tuple[F64, F64]:
    """The core's interval Jacobian ``(lower, upper)``, n x (n + m + p), over the state box, all
    inputs in ``u_bounds`` and ``w``'s bounds on the box (the model's time taken as 0)."""
    lo = np.ascontiguousarray(lower, dtype=np.float64)[None]
    hi = np.ascontiguousarray(upper, dtype=np.float64)[None]
    u_lo, u_hi = u_bounds
    w_lo, w_hi = as_bounds(w, system.p)._core.query(lo, hi, np.ascontiguousarray(u_lo, dtype=np.float64)[None],
                                                     np.ascontiguousarray(u_hi, dtype=np.float64)[None])
    zlo = np.concatenate([lo[0], u_lo, w_lo[0]])[None]
    zhi = np.concatenate([hi[0], u_hi, w_hi[0]])[None]
    if not (np.isfinite(zlo).all() and np.isfinite(zhi).all()):
        raise ValueError("the check needs finite bounds of x, u and w over the tube")
    mlo, mhi = system._tape.jacobian_bounds(zlo, zhi, np.zeros(1), system._params.vector(None))
    return mlo[0], mhi[0]


def authority(system: System, lower: ArrayLike, upper: ArrayLike, u_bounds: tuple[F64, F64], w: Any) -> Authority:
    """The :class:`Authority` of ``system`` over the box ``[lower, upper]`` (inputs over
    ``u_bounds``, disturbances over ``w``'s bounds on the box), from the interval Jacobian ``df/du``:
    each input must change exactly one state's derivative and with one sign over the box (for a
    model that reads the time, at t = 0)."""
    return _authority_from(system, *_jacobian_over(system, lower, upper, u_bounds, w), u_bounds)


def _authority_from(system: System, mlo: F64, mhi: F64, u_bounds: tuple[F64, F64]) -> Authority:
    """:func:`authority` from the interval Jacobian (lower, upper) over the box."""
    u_lo, u_hi = u_bounds
    n, m = system.n, system.m
    mu_lo, mu_hi = mlo[:, n:n + m], mhi[:, n:n + m]
    state, up, down = [], u_hi.copy(), u_lo.copy()
    for k in range(m):
        rows = [i for i in range(n) if not (mu_lo[i, k] == 0.0 and mu_hi[i, k] == 0.0)]
        if len(rows) > 1:
            raise ValueError(f"input {k} acts on states {rows}: a controlled-invariant tube needs each input to act "
                             "on one state only (Assumption 9, eq. 6.17's form)")
        if not rows:
            state.append(-1)
            up[k] = down[k] = 0.5 * (u_lo[k] + u_hi[k])
            continue
        i = rows[0]
        if mu_lo[i, k] >= 0:
            pass
        elif mu_hi[i, k] <= 0:
            up[k], down[k] = u_lo[k], u_hi[k]
        else:
            raise ValueError(f"the effect of input {k} on state {i} changes sign over the tube (d f_{i} / d u_{k} in "
                             f"[{mu_lo[i, k]:.3g}, {mu_hi[i, k]:.3g}])")
        state.append(i)
    return Authority(tuple(state), up, down)


@dataclass(frozen=True)
class TubeView:
    """A tube around a reference: boxes ``lower`` / ``upper`` (steps + 1, n) at ``times``; what
    Algorithm 4 / 5 read off it (eq. 6.13's exit, landing, the boxes between samples)."""

    lower: F64
    upper: F64
    times: F64
    reference: Reference

    @property
    def steps(self) -> int:
        return int(self.times.shape[0] - 1)

    def deviation(self, sample: int | None = None) -> Any:
        """Per sample the largest distance of a tube end from the reference (steps + 1,), or at
        one ``sample`` (a float)."""
        if sample is not None:
            x = self.reference.x[sample]
            return float(max((x - self.lower[sample]).max(), (self.upper[sample] - x).max()))
        x = self.reference.x
        return np.maximum(x - self.lower, self.upper - x).max(axis=1)

    def valid_until(self, eps: float) -> int:
        """The last sample before eq. 6.13's ``t_r`` (the first sample at which an end of the tube
        is ``eps`` or more from the reference), at least 1; ``steps`` if the tube stays within
        ``eps`` over the whole horizon."""
        eps = float(eps)
        if not (np.isfinite(eps) and eps > 0):
            raise ValueError(f"eps must be a positive number, got {eps}")
        out = np.flatnonzero(self.deviation() >= eps)
        return max(int(out[0]) - 1, 1) if out.size else self.steps

    def first_inside(self, lower: ArrayLike, upper: ArrayLike, until: int | None = None) -> int | None:
        """The first sample (up to ``until``) whose box lies inside ``[lower, upper]``, or None."""
        lo, hi = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
        last = self.steps if until is None else until
        ok = np.all((self.lower[: last + 1] >= lo) & (self.upper[: last + 1] <= hi), axis=1)
        idx = np.flatnonzero(ok)
        return int(idx[0]) if idx.size else None

    def enclosure_at(self, t: float) -> tuple[F64, F64]:
        """The box the tube holds every trajectory in at time ``t``: the sample's box at a sample
        time (to 1e-9 relative), else the hull over the step around ``t`` (a validated tube's step
        enclosure ``step_lower`` / ``step_upper``; otherwise the hull of the two samples, which is
        not a proof between samples). ``t`` outside the tube's times: ValueError."""
        t = float(t)
        times = self.times
        tol = 1e-9 * max(1.0, abs(t))
        if not (times[0] - tol <= t <= times[-1] + tol):
            raise ValueError(f"t = {t} is outside the tube's times [{times[0]}, {times[-1]}]")
        k = int(np.searchsorted(times, t))  # the first sample at or after t
        for j in (k - 1, k):
            if 0 <= j < times.shape[0] and abs(times[j] - t) <= tol:
                return self.lower[j], self.upper[j]
        j = k - 1  # the step from sample j to j + 1
        step_lower = getattr(self, "step_lower", None)
        if step_lower is not None:
            return step_lower[j], self.step_upper[j]
        return np.minimum(self.lower[j], self.lower[j + 1]), np.maximum(self.upper[j], self.upper[j + 1])

    def box_at(self, t: ArrayLike, step_of: float | None = None) -> tuple[F64, F64]:
        """The tube's ends at times ``t`` (scalar or (N,)), linear between samples: (..., n)."""
        k, a = self.reference.segment(t, step_of)
        lo = self.lower[k] + a * (self.lower[k + 1] - self.lower[k])
        hi = self.upper[k] + a * (self.upper[k + 1] - self.upper[k])
        return lo, hi


@dataclass(frozen=True)
class ControlledTube(TubeView):
    """A controlled-invariant tube around ``reference``, valid under :meth:`control` (eq. 6.19)
    with the inputs in ``u_bounds``."""

    authority: Authority
    u_bounds: tuple[F64, F64]
    band: F64
    #: per state, the distance from a face within which the law already pushes with full authority
    #: (a sampled law: see :func:`hold_margin`); zeros for the continuous law
    margin: F64 | None = None

    def control(self, t: ArrayLike, x: ArrayLike, step_of: float | None = None) -> F64:
        """The assurance input (eq. 6.19, sign as in the module docs) at time ``t`` for states ``x``
        (n,) or (N, n): ``u_r`` plus, per input, the cube of its state's fraction of the way from
        the reference to the face it moves towards (less ``margin``) times the way to the full
        push back (``step_of``: see :meth:`Reference.segment`)."""
        xx = np.asarray(x, dtype=np.float64)
        xr, ur = self.reference.at_many(t, step_of)
        lo, hi = self.box_at(t, step_of)
        u = np.array(np.broadcast_to(ur, xx.shape[:-1] + (ur.shape[-1],)), dtype=np.float64)
        au = self.authority
        for j, i in enumerate(au.state):
            if i < 0:
                continue
            d = xx[..., i] - xr[..., i]
            m_i = 0.0 if self.margin is None else float(self.margin[i])
            above, below = hi[..., i] - m_i - xr[..., i], xr[..., i] - m_i - lo[..., i]
            with np.errstate(divide="ignore", invalid="ignore"):
                f_up = np.where(above > 0, d / above, np.inf)
                f_dn = np.where(below > 0, -d / below, np.inf)
            f_up = np.clip(np.where(d > 0, f_up, 0.0), 0.0, 1.0) ** 3
            f_dn = np.clip(np.where(d < 0, f_dn, 0.0), 0.0, 1.0) ** 3
            uj = u[..., j]  # (one of f_up, f_dn is 0; written so that a face gives the bound exactly)
            u[..., j] = (1.0 - f_up - f_dn) * uj + f_up * au.down[j] + f_dn * au.up[j]
        return u


def controlled_tube(system: System, reference: Reference, u_bounds: tuple[ArrayLike, ArrayLike], w: Any, *,
                    x0: Any = None, band: ArrayLike | None = None, disturbance: DisturbanceMode = "face",
                    method: Method = "rk4", substeps: int = 0, inflate: bool = True, stop: float | None = None,
                    authority_: Authority | None = None, verify: bool = True,
                    hold: float | None = None) -> ControlledTube:
    """The controlled-invariant tube of ``system`` around ``reference`` (eqs. 6.7-6.10) from the box
    ``x0`` (default: the point ``reference.x[0]``), with the inputs in ``u_bounds`` against the
    disturbance bounds ``w``, keeping ``band`` (n,) around the reference (default 0).

    ``stop=eps`` ends the tube (and its reference) at eq. 6.13's ``t_r``, the first sample at which
    an end is ``eps`` or more from the reference.

    The authority structure is worked out on the reference's hull (or given as ``authority_``) and
    checked again on the finished tube's hull (ValueError if an input stops acting on one state
    with one sign there; ``verify=False`` leaves that check to the caller, e.g. for a tube computed
    in pieces: :func:`check_authority`). ``hold=T_s``: the law will be sampled every ``T_s`` and held;
    the tube carries the margins of :func:`hold_margin`."""
    if not isinstance(reference, Reference):
        raise TypeError(f"reference must be a reachbox.rta.Reference, got {type(reference).__name__}")
    n, m = system.n, system.m
    if reference.x.shape[1] != n or reference.u.shape[1] != m:
        raise ValueError(f"reference is for n = {reference.x.shape[1]}, m = {reference.u.shape[1]}; the system has "
                         f"n = {n}, m = {m}")
    u_lo, u_hi = (_vector(v, m, "u_bounds") for v in u_bounds)
    if np.any(u_lo > u_hi):
        raise ValueError("u_bounds must have lower <= upper")
    if np.any(reference.u < u_lo) or np.any(reference.u > u_hi):
        raise ValueError("the reference's inputs leave u_bounds")
    bd = np.zeros(n) if band is None else _vector(band, n, "band")
    if np.any(bd < 0):
        raise ValueError("band must be >= 0")
    if x0 is None:
        lo0 = hi0 = reference.x[0]
    else:
        box = system._box(x0)
        lo0, hi0 = box.lower, box.upper
    if stop is not None and not (np.isfinite(stop) and stop > 0):
        raise ValueError(f"stop must be a positive number (eps) or None, got {stop}")
    bounds = as_bounds(w, system.p)
    tube = _controlled_tube(system, reference, (u_lo, u_hi), bd, lo0, hi0, bounds, disturbance, method, substeps, inflate,
                            stop, authority_)
    return _checked(system, tube, hold, bounds, verify) if verify or hold is not None else tube


def _controlled_tube(system: System, reference: Reference, ub: tuple[F64, F64], bd: F64, lo0: F64, hi0: F64,
                     bounds: Any, disturbance: DisturbanceMode, method: Method, substeps: int, inflate: bool,
                     stop: float | None, authority_: Authority | None) -> ControlledTube:
    """:func:`controlled_tube` on checked arguments (input bounds and band arrays, the initial
    box's ends, a bounds object), without the final checks."""
    first = authority_ if authority_ is not None else authority(
        system, np.minimum(reference.x.min(0) - bd, lo0), np.maximum(reference.x.max(0) + bd, hi0), ub, bounds)
    L, U, _, _ = system._tape.reach_controlled(
        np.ascontiguousarray(lo0, dtype=np.float64), np.ascontiguousarray(hi0, dtype=np.float64), first.up, first.down,
        bounds._core, system._params.vector(None), reference.dt, reference.steps, int(substeps), method, disturbance,
        float(reference.times[0]), bool(inflate), np.ascontiguousarray(reference.x), np.ascontiguousarray(bd),
        None if stop is None else float(stop))
    k = L.shape[0] - 1
    if k < reference.steps:
        reference = Reference(reference.times[: k + 1], reference.x[: k + 1], reference.u[:k])
    return ControlledTube(L, U, reference.times.copy(), reference, first, ub, bd)


def hold_margin(system: System, tube: ControlledTube, hold: float, w: Any) -> ControlledTube:
    """The tube with the margins that make eq. 6.19 sound when it is sampled every ``hold`` seconds
    and held: within ``margin_i = hold V_i`` of a face the law pushes with full authority, where
    ``V_i`` bounds how fast state i and its faces move apart: both velocities lie in the range of
    ``f_i`` over each step's boxes, all inputs in ``u_bounds`` and the disturbance bounds (a clamped
    face moves with the reference's slope), so V_i is that range's width (with 1 % slack for the
    integrator's stages).
    Farther from a face at a sample, the state cannot reach it within the hold; nearer, the held
    input is the full push, and since an actuated ``f_i`` must not depend on ``x_i`` itself (checked)
    the state then moves no faster than the face. ValueError if a margin is not below the band
    (the law needs room between the reference and the saturation zones)."""
    return _hold_margin(system, tube, hold, w, _jacobian_over(system, tube.lower.min(0), tube.upper.max(0),
                                                               tube.u_bounds, w))


def _hold_margin(system: System, tube: ControlledTube, hold: float, w: Any, jacobian: tuple[F64, F64]) -> ControlledTube:
    """:func:`hold_margin` with the interval Jacobian over the tube's hull given."""
    hold = float(hold)
    if not (np.isfinite(hold) and hold > 0):
        raise ValueError(f"hold must be a positive number of seconds, got {hold}")
    n = system.n
    ref = tube.reference
    u_lo, u_hi = tube.u_bounds
    # (per state the largest speed over the steps, in the engine)
    c = np.ascontiguousarray
    speed = system._tape.hold_speeds(c(tube.lower), c(tube.upper), c(ref.x), c(ref.times), c(u_lo), c(u_hi),
                                     as_bounds(w, system.p)._core, system._params.vector(None), ref.dt)
    margin = np.zeros(n)
    mlo, mhi = jacobian
    for i in sorted({i for i in tube.authority.state if i >= 0}):
        if not (mlo[i, i] == 0.0 and mhi[i, i] == 0.0):
            raise ValueError(f"a sampled assurance law needs the derivative of actuated state {i} not to depend on "
                             f"x_{i} itself (d f_{i} / d x_{i} in [{mlo[i, i]:.3g}, {mhi[i, i]:.3g}])")
        margin[i] = hold * speed[i] * 1.01
        if not margin[i] < tube.band[i]:
            raise ValueError(f"the hold's margin {margin[i]:.3g} of state {i} is not below its band {tube.band[i]:.3g}: "
                             "widen the band or shorten the hold")
    return dataclasses.replace(tube, margin=margin)


def check_authority(system: System, expected: Authority, lower: F64, upper: F64, u_bounds: tuple[F64, F64],
                    w: Any) -> None:
    """ValueError unless the authority structure over the hull of the boxes ``lower`` / ``upper``
    (rows) is ``expected`` (the one a tube was computed with)."""
    _same_authority(expected, authority(system, lower.min(0), upper.max(0), u_bounds, w))


def _checked(system: System, tube: ControlledTube, hold: float | None, w: Any, verify: bool = True) -> ControlledTube:
    """:func:`check_authority` of ``tube`` (with ``verify``) and :func:`hold_margin` (with a
    ``hold``) from one interval Jacobian over the tube's hull."""
    jac = _jacobian_over(system, tube.lower.min(0), tube.upper.max(0), tube.u_bounds, w)
    if verify:
        _same_authority(tube.authority, _authority_from(system, *jac, tube.u_bounds))
    return tube if hold is None else _hold_margin(system, tube, hold, w, jac)


def _same_authority(expected: Authority, check: Authority) -> None:
    if check.state != expected.state or not (np.array_equal(check.up, expected.up)
                                             and np.array_equal(check.down, expected.down)):
        raise ValueError("the inputs' authority structure changes over the tube (an input acts on another state or "
                         "with another sign there); the tube would not be controlled invariant")


def join(parts: list) -> Any:
    """Tubes computed in pieces (each starting from the last box of the one before) as one, of the
    first piece's kind (its other fields taken from the first piece)."""
    if len(parts) == 1:
        return parts[0]
    cat = lambda xs: np.concatenate([xs[0]] + [v[1:] for v in xs[1:]])  # noqa: E731
    ref = Reference(cat([p.reference.times for p in parts]), cat([p.reference.x for p in parts]),
                    np.concatenate([p.reference.u for p in parts]))
    extra = {}
    if getattr(parts[0], "step_lower", None) is not None:
        # (one row per step: the pieces' rows follow each other)
        extra = {k: np.concatenate([getattr(p, k) for p in parts]) for k in ("step_lower", "step_upper")}
    return dataclasses.replace(parts[0], lower=cat([p.lower for p in parts]), upper=cat([p.upper for p in parts]),
                               times=ref.times.copy(), reference=ref, **extra)
