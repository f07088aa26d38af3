"""Validated tubes against the inflate=True RK4 tube (issue 17), side by side in one process, from
Python: `python benches/validated_bench.py [rounds]`. 100 steps of 0.01 on the planar quadrotor
(interval wind) and the bicycle (interval disturbance), face mode; rounds alternate the two
methods; medians of the rounds' best-of-3. The engine-only ratio (no Python call overhead) is
`cargo run --release -p reachbox-bench --example validated`. Then the Jacobian-based embedding
(`embedding="mixed-jacobian"`, 100 steps of 0.01): the quadrotor with its wind table (test
settings of tests/test_mixed_tubes.py) and the bicycle, against its inflate=True RK4 tube."""

import sys
import timeit

import numpy as np

import reachbox as rb
from reachbox.models import bicycle, planar_quadrotor
from reachbox.studies.vehicle import maneuver

rounds = int(sys.argv[1]) if len(sys.argv) > 1 else 15
t = np.arange(100) * 0.01
cases = {
    "quadrotor": (planar_quadrotor(), rb.Box.from_center(np.zeros(6), [0.2, 0.2, 0.2, 0.2, 0.1, 0.1]),
                  np.stack([9.81 + 0.5 * np.sin(t), 0.3 * np.cos(2 * t)], -1), rb.ConstantBounds([-0.5] * 2, [0.5] * 2)),
    "bicycle": (bicycle(), rb.Box.from_center([0.0, 0.0, 0.0, 20.0], [0.5, 0.5, 0.05, 0.0]), maneuver(t),
                rb.ConstantBounds([-3.0], [3.0])),
}
sys.path.insert(0, "tests")
import test_mixed_tubes as MT  # noqa: E402

mixed = {
    "quadrotor, mixed-jacobian": (planar_quadrotor(), MT.QBOX, MT.QU, MT.wind_table(0.05)),
    "bicycle, mixed-jacobian": (bicycle(), MT.BBOX, maneuver(t), rb.ConstantBounds([-2.0], [2.0])),
}
for name, (sys_, box, u, w) in {**cases, **mixed}.items():
    kw = dict(u=u, w=w, dt=0.01, steps=100)
    if "mixed" in name:
        kw["embedding"] = "mixed-jacobian"
    rk = lambda: sys_.reach(box, **kw)
    va = lambda: sys_.reach(box, **kw, method="validated")
    a, b = [], []
    for _ in range(rounds):
        a.append(min(timeit.repeat(rk, number=40, repeat=3)) / 40)
        b.append(min(timeit.repeat(va, number=10, repeat=3)) / 10)
    ta, tb = np.median(a), np.median(b)
    wr = rk().upper[-1] - rk().lower[-1]
    wv = va().upper[-1] - va().lower[-1]
    ratio = np.max(np.where(wr > 0, wv / np.where(wr > 0, wr, 1), 1))
    print(f"{name}: inflate=True RK4 {ta * 1e6:.1f} us, validated {tb * 1e6:.1f} us per 100-step tube: "
          f"{tb / ta:.2f}x (per step {ta * 1e4:.2f} / {tb * 1e4:.2f} us); widest final-width ratio {ratio:.5f}")
