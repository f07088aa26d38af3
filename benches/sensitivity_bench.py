"""Sensitivity of the icy-road bicycle tube (28 steps, 56 input values) against one tube, side by
side in one process: `python benches/sensitivity_bench.py`."""

import timeit

import numpy as np

import reachbox as rb
from reachbox.models import bicycle

bike = bicycle()
u = np.repeat(np.array([[-1.0, 0.05], [0.5, -0.1], [-2.0, 0.08], [1.0, 0.02]]), 7, axis=0)
box = rb.Box.from_center([0.0, 0.0, 0.0, 10.0], [0.2, 0.3, 0.05, 0.25])
w = rb.ConstantBounds([-0.5], [0.8])
kw = dict(u=u, w=w, dt=0.1, steps=28)
tube = lambda: bike.reach(box, **kw)
sens = lambda: bike.reach(box, **kw, sensitivity=True)
sens_u = lambda: bike.reach(box, **kw, sensitivity=("u",))
a, b, c = [], [], []
for _ in range(15):  # alternate the three
    a.append(min(timeit.repeat(tube, number=50, repeat=3)) / 50)
    b.append(min(timeit.repeat(sens, number=5, repeat=3)) / 5)
    c.append(min(timeit.repeat(sens_u, number=5, repeat=3)) / 5)
ta, tb, tc = np.median(a), np.median(b), np.median(c)
print(f"one tube {ta * 1e6:.1f} us; with sensitivities (56 inputs + 8 initial ends) {tb * 1e6:.1f} us: {tb / ta:.1f}x; "
      f"(56 inputs only, sensitivity=('u',)) {tc * 1e6:.1f} us: {tc / ta:.1f}x")
