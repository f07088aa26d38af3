"""Trials for the campaign tests (a module, so that worker processes can import them)."""

from __future__ import annotations

import time

import numpy as np

import reachbox as rb
from reachbox.models import planar_quadrotor

_Q = None


def tube_escape(seed: int) -> dict:
    """A seeded soundness trial: a quadrotor tube from a random box under a random wind bound,
    500 sampled true trajectories (bang-bang wind) checked against it."""
    global _Q
    if _Q is None:
        _Q = planar_quadrotor()
    rng = np.random.default_rng(seed)
    lo = rng.uniform(-0.5, 0.5, 6)
    hi = lo + rng.uniform(0.01, 0.1, 6)
    wb = rng.uniform(0.05, 0.3)
    w = rb.ConstantBounds([-wb, -wb], [wb, wb])
    u = np.array([9.81 + rng.uniform(-1, 1), rng.uniform(-0.5, 0.5)])
    tube = _Q.reach(rb.Box(lo, hi), u, w, dt=0.02, steps=50)
    x0 = rng.uniform(lo, hi, (500, 6))
    winds = rng.choice([-wb, wb], (500, 50, 2))
    traj = _Q.simulate(x0, u, winds, dt=0.02, steps=50, substeps=10)
    return {"escape": tube.escape(traj), "final_width": float((tube.upper[-1] - tube.lower[-1]).sum()),
            "wind": wb}


def flaky(seed: int) -> dict:
    """Raises on every seed divisible by 4 (a named error with its seed)."""
    if seed % 4 == 0:
        raise RuntimeError(f"trial {seed} refuses")
    return {"square": seed * seed, "half": seed / 2}


def slow(seed: int) -> dict:
    """0.1 s of sleep, then a seeded draw."""
    time.sleep(0.1)
    return {"draw": float(np.random.default_rng(seed).normal())}
