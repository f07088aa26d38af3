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

from ..system import DisturbanceMode, Method, System
from .invariant import TubeView
from .reference import GPMeans, Reference

__all__ = ["FeedbackTube", "feedback_tube", "with_means"]

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class FeedbackTube(TubeView):
    """A tube of the closed loop ``u = u_r + K (x - x_r)`` around ``reference`` (eq. 7.41)."""

    K: F64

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


def feedback_tube(model: System, reference: Reference, K: ArrayLike, residual: Any, *, x0: Any = None,
                  params: dict | None = None, disturbance: DisturbanceMode = "face", method: Method = "rk4",
                  inflate: bool = True, stop: float | None = None) -> FeedbackTube:
    """The eq. 7.41 tube of ``model`` (typically :func:`with_means`) from the box ``x0`` (default the
    point ``reference.x[0]``) around ``reference`` under ``u = u_r + K (x - x_r)``, the residual
    disturbances bounded by ``residual``; ``stop=eps`` ends it (and its reference) at the first
    sample ``eps`` or more from the reference."""
    K = np.asarray(K, dtype=np.float64)
    if stop is not None and not (np.isfinite(stop) and stop > 0):
        raise ValueError(f"stop must be a positive number (eps) or None, got {stop}")
    box = (reference.x[0], reference.x[0]) if x0 is None else x0
    tube = model._reach_mixed(box, reference.u, residual, reference.dt, reference.steps, method, disturbance, 0,
                              float(reference.times[0]), inflate, params, "mixed-jacobian", reference.x, K, None,
                              stop=None if stop is None else float(stop))
    k = tube.lower.shape[0] - 1
    if k < reference.steps:
        reference = Reference(reference.times[: k + 1], reference.x[: k + 1], reference.u[:k])
    return FeedbackTube(tube.lower, tube.upper, reference.times.copy(), reference, K)
