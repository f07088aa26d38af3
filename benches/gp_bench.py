"""GP update + table rebuild latency (issue: GP bounds fast enough for the hot loop).

For a GP with 200 observations: add one observation and rebuild the GridBounds table, on a 1-D
grid of 2048 nodes and on a 2-D grid of 128 x 128 nodes. Also the ch. 2.6.1 update (GP update,
table, 1.6 s tube). Run: ``python benches/gp_bench.py``.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

import reachbox as rb
from reachbox.gp import GaussianProcess, GPBounds
from reachbox.models import bicycle


def timed(setup, fn, reps=50):
    ts = []
    for _ in range(reps):
        state = setup()
        t0 = time.perf_counter()
        fn(state)
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def add_and_rebuild(X, y, gp, on, axes, reps):
    """Median time of: add the last observation to a GP of the others, rebuild its table."""

    def setup():
        g = GaussianProcess(gp.length_scale, gp.signal_variance, gp.noise_variance).fit(X[:-1], y[:-1])
        b = GPBounds([g], [on], [axes], sqrt_beta=3.0)
        b.update()
        return g, b

    def step(s):
        g, b = s
        g.add(X[-1:], y[-1:])
        b.update()

    return timed(setup, step, reps)


def one_d():
    rng = np.random.default_rng(0)
    X = rng.uniform(-10, 10, (201, 1))
    y = np.sin(X[:, 0]) + 0.1 * rng.normal(size=201)
    return add_and_rebuild(X, y, GaussianProcess(1.5, 2.0, 0.01), "x2", [np.linspace(-10, 10, 2048)], 50)


def two_d():
    rng = np.random.default_rng(1)
    X = rng.uniform(-5, 5, (201, 2))
    y = np.sin(X[:, 0]) * np.cos(X[:, 1])
    ax = np.linspace(-5, 5, 128)
    return add_and_rebuild(X, y, GaussianProcess([1.5, 1.5], 0.01, 1e-6), ["x0", "x1"], [ax, ax], 20)


def vehicle_update():
    """One ch. 2.6.1 update: add an observation of g(a), rebuild the table, recompute the tube."""
    sysm = bicycle()
    t = np.arange(160) * 0.01
    U = np.stack([np.where(t < 0.5, -40 * t - 2, -2.0), 0.3 * np.sin(3 * t)], -1)
    box = rb.Box.from_center([0.0, 0.0, 0.0, 20.0], [0.5, 0.5, 0.05, 0.0])

    def setup():
        gp = GaussianProcess(11.0, 45.0, 0.01).fit([[-2.0], [-6.0], [-10.0]], [1.6, 4.8, 8.0])
        b = GPBounds([gp], ["u0"], [np.linspace(-30, 5, 351)], sqrt_beta=3.0, monotone=True)
        b.update()
        return gp, b

    def step(s):
        gp, b = s
        gp.add([[-14.0]], [11.2])
        sysm.reach(box, u=U, w=b.update(), dt=0.01, steps=160)

    return timed(setup, step)


def multirotor_sets():
    """One ch. 2.6.3 round: rebuild the wind tables, then the Theorem 6 and Theorem 3 safety cubes
    (each about 230 invariance checks of the 6-state closed loop)."""
    from reachbox.studies import multirotor as mr

    tr = mr.Transform.of(mr.K)
    winds = tuple(mr._wind(g) for g in mr.true_winds())
    ex = mr.Explorer(tr, np.linspace(-40.0, 40.0, 1601))
    for p in (-1.0, 0.0, 1.0):
        ex.observe(p, p, float(winds[0](p)), float(winds[1](p)))
    ex.update_bounds()
    t6 = statistics.median(ex.safety_set("face")[2] for _ in range(10))
    t3 = statistics.median(ex.safety_set("box")[2] for _ in range(10))
    return t6, t3


if __name__ == "__main__":
    print(f"| GP n = 200, add 1 + rebuild 1-D table of 2048 nodes | {one_d() * 1e3:.2f} ms |")
    print(f"| GP n = 200, add 1 + rebuild 2-D table of 128 x 128 nodes | {two_d() * 1e3:.2f} ms |")
    print(f"| ch. 2.6.1 update: GP add + table (351 nodes) + 160-step tube | {vehicle_update() * 1e3:.3f} ms |")
    t6, t3 = multirotor_sets()
    print(f"| ch. 2.6.3 safety set search, Theorem 6 / Theorem 3 | {t6 * 1e3:.1f} ms / {t3 * 1e3:.1f} ms |")
