"""Bit-identity fingerprint of the engine's tubes: sha256 over the benchmark workloads.

Run the same file against two wheels (e.g. the commit before a refactor in its own venv and the
current one) and compare the printed digests; any changed bit in any tube changes a digest.
    python benches/bitcheck.py            # one digest per workload and the total
"""

from __future__ import annotations

import hashlib

import numpy as np

import reachbox as rb
from reachbox.models import bicycle, planar_quadrotor, traffic_chain


def quad_problem(steps):
    box = rb.Box.from_center(np.zeros(6), [0.1, 0.1, 0.1, 0.1, 0.05, 0.05])
    t = np.arange(steps) * 0.01
    return box, np.stack([9.81 + 0.5 * np.sin(t), 0.3 * np.cos(2 * t)], -1)


def bike_problem(steps):
    box = rb.Box.from_center([0.0, 0.0, 0.0, 20.0], [0.5, 0.5, 0.05, 0.0])
    t = np.arange(steps) * 0.01
    return box, np.stack([-2.0 - 10 * t, 0.3 * np.sin(3 * t)], -1)


def tubes():
    q, bk = planar_quadrotor(), bicycle()
    wq = rb.ConstantBounds([-0.5, -0.5], [0.5, 0.5])
    wb = rb.ConstantBounds([-1.0], [1.0])
    z = np.linspace(-2, 2, 81)
    half = 0.5 * (z[1] - z[0])
    g1, g2 = 0.5 * np.sin(2 * z), 0.3 * np.cos(3 * z) + 0.1 * z
    grid = rb.GridBounds([rb.GridTable("x2", z, g1 - half - 0.05, g1 + half + 0.05),
                          rb.GridTable("x2", z, g2 - half - 0.05, g2 + half + 0.05)])
    for mode in ("face", "box"):
        for inflate in (False, True):
            for sub in (0, 3):
                tag = f"{mode}/inflate={inflate}/substeps={sub}"
                box, u = bike_problem(100)
                yield f"W1 {tag}", bk.reach(box, u=u, w=wb, dt=0.01, steps=100, disturbance=mode, inflate=inflate, substeps=sub)
                for steps in (100, 1000):
                    box, u = quad_problem(steps)
                    yield f"W2/{steps} {tag}", q.reach(box, u=u, w=wq, dt=0.01, steps=steps, disturbance=mode, inflate=inflate, substeps=sub)
                box, u = quad_problem(100)
                yield f"W4 {tag}", q.reach(box, u=u, w=grid, dt=0.01, steps=100, disturbance=mode, inflate=inflate, substeps=sub)
        box, u = quad_problem(100)
        lo, hi = box.partition([4, 4, 4, 4, 4, 4])
        for inflate in (False, True):
            yield f"W3 {mode}/inflate={inflate}", q.reach_batch(lo, hi, u=u, w=wq, dt=0.01, steps=100, disturbance=mode, inflate=inflate)
    s = traffic_chain(30)
    lo0 = 50.0 + (np.arange(30) % 7)
    for inflate in (False, True):
        yield f"traffic30 inflate={inflate}", s.reach(rb.Box(lo0, lo0 + 5.0), w=rb.ConstantBounds([20.0], [30.0]), dt=0.01, steps=1000, inflate=inflate)


def main() -> None:
    total = hashlib.sha256()
    for name, tube in tubes():
        h = hashlib.sha256()
        for a in (tube.lower, tube.upper, getattr(tube, "inner_lower", None), getattr(tube, "inner_upper", None)):
            if a is not None:
                h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
        total.update(h.digest())
        print(f"{h.hexdigest()[:16]}  {name}")
    print(f"{total.hexdigest()}  total")


if __name__ == "__main__":
    main()
