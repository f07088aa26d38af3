"""Feedback-aware tubes for Algorithm 5 (thesis ch. 7.4, eq. 7.41): the mixed-Jacobian embedding
of the closed loop ``u = u_r + K (x - x_r)`` with the disturbance written as the GP mean plus a
residual, ``w = mu_t(x) + d``, ``|d| <= s sigma_t``: the mean enters the model as a traced
expression (its mixed Jacobian is eq. 7.41's ``M_w M_x^mu`` term, the first-order interaction of
the disturbance with the state) and the residual as a table of ``-/+ s sigma_t`` over the box
(``sigma_MAX``). For a time-varying GP, sigma only grows while no observation arrives, so the
table of a piece of tube is taken at the piece's end.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._core import SlackHints
from ..bounds import as_bounds
from ..system import DisturbanceMode, Method, System
from .invariant import TubeView
from .reference import GPMeans, Reference

__all__ = ["FeedbackTube", "current_model", "feedback_tube", "with_means"]

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class FeedbackTube(TubeView):
    """A tube of the closed loop ``u = u_r + K (x - x_r)`` around ``reference`` (eq. 7.41);
    ``method="validated"`` tubes also carry the hull of their boxes over each step (steps, n)."""

    K: F64
    step_lower: F64 | None = None
    step_upper: F64 | None = None
    #: with a held law (``hold=``): the bound of ``|x' - x_r'|`` per step (steps, n) its inputs
    #: were widened by (a guess for the next piece, see :func:`feedback_tube`'s ``rate``)
    rate: F64 | None = None

    def control(self, t: ArrayLike, x: ArrayLike, step_of: float | None = None) -> F64:
        """``u_r(t) + K (x - x_r(t))`` for states ``x`` (n,) or (N, n), the law the tube assumed
        (``step_of``: see :meth:`Reference.segment`)."""
        xr, ur = self.reference.at_many(t, step_of)
        return ur + (np.asarray(x, dtype=np.float64) - xr) @ self.K.T


def with_means(system: System, means: GPMeans, cap: int) -> System:
    """The model with each learned disturbance replaced by its GP mean plus a residual input:
    ``f(x, u, mu_t(x) + d, t)`` (the means' data as parameters, see :class:`GPMeans`)."""
    learned = {k for k, _, _ in means.parts}

    def f(x, u, w, t):
        mu = means.expressions(x, t, cap)
        return system.traced(x, u, [mu[k] + w[k] if k in learned else w[k] for k in range(system.p)], t)

    return System(f, n=system.n, m=system.m, p=system.p, name=f"{system.name}_mean_plus_residual")


def current_model(system: System, means: GPMeans, cache: dict) -> System:
    """:func:`with_means` at the means' current capacity (traced once per capacity, kept in
    ``cache``) with its parameters set to the current data (once per data version)."""
    cap = means.capacity()
    model = cache.get(cap)
    if model is None:
        model = cache[cap] = with_means(system, means, cap)
    key = (cap, means.data_version())
    if cache.get("data") != key:  # (the parameters already hold these data otherwise)
        model._params.assign(means.param_names(cap), means.param_values(cap))
        cache["data"] = key
    return model


def feedback_tube(model: System, reference: Reference, K: ArrayLike, residual: Any, *, x0: Any = None,
                  params: dict | None = None, disturbance: DisturbanceMode = "face", method: Method = "rk4",
                  inflate: bool = True, stop: float | None = None, hold: float | None = None,
                  rounds: int = 6, rate: ArrayLike | None = None, piece: int | None = None,
                  hints: SlackHints | None = None) -> FeedbackTube:
    """The eq. 7.41 tube of ``model`` (typically :func:`with_means`) from the box ``x0`` (default the
    point ``reference.x[0]``) around ``reference`` under ``u = u_r + K (x - x_r)``, the residual
    disturbances bounded by ``residual``; ``stop=eps`` ends it (and its reference) at the first
    sample ``eps`` or more from the reference.

    ``hold=T_s``: the law is sampled every ``T_s`` (a divisor of the step, samples on the step
    grid) and held, ``u = u_r + K (x(t_i) - x_r(t_i))``. It differs from the continuous law by at
    most ``|K| T_s V``, V a bound of ``|x' - x_r'|`` over the step, so the tube is computed with
    the inputs widened by that much. V comes from the tube itself (the interval extension of f over
    each step's boxes, inputs and times, minus the reference's slope): assumed, the tube computed,
    measured, and repeated with the larger bound until the measured V is within the assumed one
    (at most ``rounds``; ValueError if it does not settle, e.g. a hold too long for the gain).
    ``rate`` (n,) or (steps, n): the first assumption (e.g. the previous piece's ``tube.rate``),
    which saves the tube that measures it; the check is the same, so a low guess costs a round
    and a high one only width (``T_s |K|`` times the excess).

    ``piece=k``: ``residual`` is a list of bounds, one per piece of k steps (the last may be
    shorter), each holding over its piece (ch. 7: the residual table at the piece's end); one
    engine call for the whole tube. ``hints``: a :class:`reachbox.SlackHints` for
    ``method="validated"`` (see :meth:`reachbox.System.reach`)."""
    K = np.asarray(K, dtype=np.float64)
    if stop is not None and not (np.isfinite(stop) and stop > 0):
        raise ValueError(f"stop must be a positive number (eps) or None, got {stop}")
    if piece is not None:
        if not (isinstance(piece, (int, np.integer)) and piece >= 1):
            raise ValueError(f"piece must be a number of steps >= 1, got {piece!r}")
        pieces = -(-reference.steps // piece) if reference.steps else 1
        if not isinstance(residual, (list, tuple)) or len(residual) != pieces:
            raise ValueError(f"with piece={piece}, residual must be a list of {pieces} bounds (one per piece of the "
                             f"{reference.steps} steps)")
    box = (reference.x[0], reference.x[0]) if x0 is None else x0

    def tube_with(delta: F64 | None, V: F64 | None = None) -> FeedbackTube:
        u = reference.u if delta is None else (reference.u - delta, reference.u + delta)
        tube = model._reach_mixed(box, u, residual, reference.dt, reference.steps, method, disturbance, 0,
                                  float(reference.times[0]), inflate, params, "mixed-jacobian", reference.x, K, None,
                                  stop=None if stop is None else float(stop), piece=piece,
                                  hints=hints)
        k = tube.lower.shape[0] - 1
        ref = reference if k == reference.steps else Reference(reference.times[: k + 1], reference.x[: k + 1],
                                                               reference.u[:k])
        return FeedbackTube(tube.lower, tube.upper, ref.times.copy(), ref, K, tube.step_lower, tube.step_upper,
                            None if V is None else V[:k])

    if hold is None:
        return tube_with(None)
    hold = float(hold)
    per = reference.dt / hold if hold > 0 else 0.0
    if not (np.isfinite(hold) and hold > 0 and abs(per - round(per)) < 1e-9 and round(per) >= 1):
        raise ValueError(f"hold must be a positive divisor of the step {reference.dt}, got {hold}")
    steps, n = reference.steps, reference.x.shape[1]
    if rate is None:
        tube = tube_with(None)
        V = _rate_bound(model, tube, np.zeros_like(tube.reference.u), K, residual, params, piece)
    else:
        V = np.array(rate, dtype=np.float64)  # (a copy: the tube keeps it as its rate)
        if V.shape not in ((n,), (steps, n)) or not (V >= 0).all():
            raise ValueError(f"rate must be a bound >= 0 of shape ({n},) or (steps, n) = ({steps}, {n}), "
                             f"got shape {V.shape}")
        if V.ndim == 1:
            V = np.repeat(V[None], steps, axis=0)
    absK_T = np.abs(K).T
    for _ in range(rounds):
        if V.shape[0] < steps:  # (measured on a tube stopped early: its last bound for the rest)
            V = np.vstack([V, np.repeat(V[-1:], steps - V.shape[0], axis=0)])
        delta = hold * V @ absK_T  # (steps, m)
        tube = tube_with(delta, V)
        seen = _rate_bound(model, tube, delta[: tube.steps], K, residual, params, piece)
        if (seen <= tube.rate).all():
            return tube
        V = np.maximum(V, np.vstack([seen, V[tube.steps:]])) * 1.05
    raise ValueError(f"the hold's error bound did not settle in {rounds} rounds (hold {hold} too long for this gain?)")


def _rate_bound(model: System, tube: FeedbackTube, delta: F64, K: F64, residual: Any, params: dict | None,
                piece: int | None = None) -> F64:
    """Per step a bound of ``|x' - x_r'|`` (steps, n): the interval extension of the model over the
    hull of the step's two boxes, the closed-loop inputs over it (widened by ``delta``), the
    residual's bounds over it (each piece's, see :func:`feedback_tube`) and the step's time
    interval, against the reference's slope."""
    ref = tube.reference
    if tube.steps == 0:
        return np.zeros((0, model.n))
    c = np.ascontiguousarray
    core = as_bounds(residual, model.p)._core if piece is None else [as_bounds(b, model.p)._core for b in residual]
    return model._tape.feedback_rates(c(tube.lower), c(tube.upper), c(ref.x), c(ref.times), c(ref.u), c(delta, dtype=np.float64),
                                      c(K, dtype=np.float64), core, model._params.vector(params), ref.dt, piece)
