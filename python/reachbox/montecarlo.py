"""Reachable sets and their Monte Carlo check against the true system.

:meth:`System.reach` computes the tube (Theorem 1 with ``disturbance="box"``, Theorem 5 with
``"face"``). This module checks a tube the only way a user can trust it: simulate many true
trajectories from sampled initial states under sampled disturbance signals, with a finer RK4, and
report the worst distance by which any leaves the tube.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .box import Box
from .system import System, Tube

__all__ = ["MonteCarloResult", "disturbance_signals", "monte_carlo_escape"]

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
    sample times.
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
        worst = max(worst, float(gap.max()))
        escapes += int((gap > tol).sum())
    return MonteCarloResult(worst=max(worst, 0.0), escapes=escapes, count=count, tol=tol)
