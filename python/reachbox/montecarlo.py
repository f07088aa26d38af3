"""Reachable sets and their Monte Carlo check against the true system.

:meth:`System.reach` computes the tube (Theorem 1 with ``disturbance="box"``, Theorem 5 with
``"face"``). This module checks a tube the only way a user can trust it: simulate many true
trajectories from sampled initial states under sampled disturbance signals, with a finer RK4, and
report the worst distance by which any leaves the tube.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .box import Box
from .system import System, Tube

__all__ = ["MonteCarloResult", "disturbance_signals", "monte_carlo_escape", "closed_loop_escape"]

F64 = NDArray[np.float64]


def disturbance_signals(lower: ArrayLike, upper: ArrayLike, count: int, steps: int,
                        rng: np.random.Generator) -> F64:
    """``count`` piecewise-constant signals of ``steps`` samples inside ``[lower, upper]`` (shape
    (count, steps, p)): a third uniform noise, a third bang-bang between the bounds with random
    switching times, a third constant at a random vertex (the usual worst cases)."""
    lo = np.asarray(lower, dtype=np.float64)
    hi = np.asarray(upper, dtype=np.float64)
    p = lo.shape[0]
    kind = rng.integers(0, 3, count)
    out = rng.uniform(lo, hi, (count, steps, p))
    switch = rng.random((count, steps, p)) < 0.05
    level = np.cumsum(switch, axis=1) % 2 == 1
    start = rng.random((count, 1, p)) < 0.5
    bang = np.where(level ^ start, hi, lo)
    vertex = np.where(rng.random((count, 1, p)) < 0.5, hi, lo) * np.ones((1, steps, 1))
    out[kind == 1] = bang[kind == 1]
    out[kind == 2] = vertex[kind == 2]
    return out


@dataclass(frozen=True)
class MonteCarloResult:
    """Worst escape of ``count`` sampled true trajectories from a tube."""

    worst: float
    escapes: int
    count: int
    tol: float

    @property
    def contained(self) -> bool:
        return self.escapes == 0


def monte_carlo_escape(tube: Tube, true_system: System, box: Box, *, u: ArrayLike | None = None,
                       signals: Callable[[int, np.random.Generator], ArrayLike] | None = None,
                       inputs: Callable[[int, np.random.Generator], ArrayLike] | None = None,
                       dt: float, fine: int = 10, count: int = 1000, rng: int | np.random.Generator | None = 0,
                       corners: bool = True, tol: float = 0.0, chunk: int = 2000,
                       substeps: int = 2) -> MonteCarloResult:
    """Simulate ``count`` true trajectories and measure how far they leave ``tube``.

    The true system is integrated with steps of ``dt / fine`` (``substeps`` RK4 steps each), with
    ``u`` (a point (m,) or zero-order-hold (steps, m) schedule of the tube's steps) held over each
    tube step and disturbance values from ``signals(k, rng)`` of shape (k, steps * fine, p) held
    over each fine step. For a tube computed with interval inputs, ``inputs(k, rng)`` gives sampled
    input signals of shape (k, steps * fine, m) instead of ``u``. Initial states are uniform in
    ``box`` (its vertices first with ``corners``). Trajectories are compared with the tube at its
    sample times, and for a tube with step enclosures (``method="validated"``: ``tube.step_lower``
    / ``step_upper``) also at the ``fine - 1`` points inside every step and at its ends against the
    enclosure of that step.
    """
    g = np.random.default_rng(rng)
    steps = tube.steps
    nfine = steps * fine
    if u is None:
        uf = None
    else:
        ua = np.asarray(u, dtype=np.float64)
        uf = np.repeat(ua, fine, axis=0) if ua.ndim == 2 else ua
    x0 = box.sample(count, g, corners=corners)
    worst = 0.0
    escapes = 0
    for s in range(0, count, chunk):
        xb = x0[s:s + chunk]
        k = xb.shape[0]
        if true_system.p:
            if signals is None:
                raise ValueError("the true system has disturbances: give signals(k, rng)")
            w = np.asarray(signals(k, g), dtype=np.float64)
            if w.shape != (k, nfine, true_system.p):
                raise ValueError(f"signals must return shape ({k}, {nfine}, {true_system.p}), got {w.shape}")
        else:
            w = None
        uk = uf if inputs is None else np.asarray(inputs(k, g), dtype=np.float64)
        traj = true_system.simulate(xb, u=uk, w=w, dt=dt / fine, steps=nfine, substeps=substeps)
        sampled = traj[:, ::fine, :]
        gap = np.maximum(tube.lower - sampled, sampled - tube.upper).max(axis=(1, 2))
        if tube.step_lower is not None:
            if tube.step_lower.shape[0] != steps:
                raise ValueError("step enclosures are checked on tubes that keep every step (record='all')")
            # points 0..fine of step k against step k's enclosure
            inside = np.stack([traj[:, j:j + nfine:fine, :] for j in range(fine + 1)], axis=2)
            lo, hi = tube.step_lower[None, :, None, :], tube.step_upper[None, :, None, :]
            gap = np.maximum(gap, np.maximum(lo - inside, inside - hi).max(axis=(1, 2, 3)))
        worst = max(worst, float(gap.max()))
        escapes += int((gap > tol).sum())
    return MonteCarloResult(worst=max(worst, 0.0), escapes=escapes, count=count, tol=tol)


def closed_loop_escape(tube: Tube, true_f: Callable[..., Any], box: Box, *, m: int, p: int,
                       feedback: ArrayLike | None, u: ArrayLike,
                       signals: Callable[[int, np.random.Generator], ArrayLike] | None = None,
                       dt: float, fine: int = 10, count: int = 1000, rng: int | np.random.Generator | None = 0,
                       tol: float = 0.0) -> MonteCarloResult:
    """:func:`monte_carlo_escape` for a mixed-Jacobian tube (``System.reach(embedding=
    "mixed-jacobian")``): the true system ``true_f(x, u, w, t)`` (a traceable function) driven by
    ``u = u_r + K (x - x_r(t))`` with ``u_r`` the schedule ``u`` (held over each step), ``K =
    feedback`` (None: open loop, ``u = u_r``) and ``x_r(t)`` linear between the samples of
    ``tube.reference``, as the tube assumed. The loop is simulated as one traced system over
    ``(x, x_r)`` whose inputs are ``u_r`` and the reference's slope on each step, so the reference
    part is followed exactly; it is checked against ``tube.reference`` like the state against the
    tube (and, for a validated tube, against its step enclosures at the points inside every step)."""
    if tube.reference is None:
        raise ValueError("tube has no reference: it is not a mixed-Jacobian tube")
    ref = tube.reference
    steps, n = ref.shape[0] - 1, ref.shape[1]
    K = None if feedback is None else np.asarray(feedback, dtype=np.float64)
    if K is not None and K.shape != (m, n):
        raise ValueError(f"feedback must have shape ({m}, {n}), got {K.shape}")
    ua = np.asarray(u, dtype=np.float64)
    ur = np.broadcast_to(ua, (steps, m)) if ua.ndim == 1 else ua
    if ur.shape != (steps, m):
        raise ValueError(f"u must be a point ({m},) or a schedule ({steps}, {m}), got {ua.shape}")

    def loop(z: Any, v: Any, w: Any, t: Any) -> list:
        x, xr, uref, slope = z[:n], z[n:], v[:m], v[m:]
        uu = [uref[i] + sum(K[i, j] * (x[j] - xr[j]) for j in range(n)) for i in range(m)] if K is not None else uref
        return list(true_f(x, uu, w, t)) + [slope[j] for j in range(n)]

    aug = System(loop, n=2 * n, m=m + n, p=p, name="closed_loop")
    empty = np.empty((steps, 0, 2 * n))
    steps_hull = {}
    if tube.step_lower is not None:
        # (the reference is linear on each step: its ends bound it there)
        steps_hull = dict(step_lower=np.hstack([tube.step_lower, np.minimum(ref[:-1], ref[1:])]),
                          step_upper=np.hstack([tube.step_upper, np.maximum(ref[:-1], ref[1:])]))
    aug_tube = Tube(np.hstack([tube.lower, ref]), np.hstack([tube.upper, ref]), tube.times, empty, empty,
                    tube.inner_times, tube.method, tube.disturbance, **steps_hull)
    abox = Box(np.r_[box.lower, ref[0]], np.r_[box.upper, ref[0]])
    return monte_carlo_escape(aug_tube, aug, abox, u=np.hstack([ur, np.diff(ref, axis=0) / dt]), signals=signals,
                              dt=dt, fine=fine, count=count, rng=rng, tol=tol)
