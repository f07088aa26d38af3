"""Per-call cost of prepared tube calls from Python (issue 13: <= 2 us per call), side by side in
one run: `python benches/prepared_bench.py [REPEATS]`. steps = 0 is the fixed cost of a call;
steps = 10 shows it beside the tube's own work. Planar quadrotor, constant wind bounds."""

from __future__ import annotations

import sys
import timeit

import numpy as np

import reachbox as rb
from reachbox.models import planar_quadrotor


def main(repeats: int = 7) -> None:
    q = planar_quadrotor()
    w = rb.ConstantBounds([-0.1, -0.1], [0.1, 0.1])
    lo, hi, u = np.full(6, -0.1), np.full(6, 0.1), np.array([9.81, 0.0])
    count = 20000
    for steps in (0, 10):
        step = q.prepare(dt=0.01, steps=steps, w=w)
        out = (np.zeros((steps + 1, 6)), np.zeros((steps + 1, 6)))
        calls = {
            "step.boxes(lower, upper, u, out=(L, U))": lambda: step.boxes(lo, hi, u, out=out),
            "step.boxes(lower, upper, u)": lambda: step.boxes(lo, hi, u),
            "step(lower, upper, u) -> Tube": lambda: step(lo, hi, u),
            "sys.reach(...) (not prepared)": lambda: q.reach(rb.Box(lo, hi), u=u, w=w, dt=0.01, steps=steps),
        }
        times = {name: [] for name in calls}
        for _ in range(repeats):  # alternated, so load changes hit every call alike
            for name, f in calls.items():
                times[name].append(timeit.timeit(f, number=count if "reach" not in name else count // 10)
                                   / (count if "reach" not in name else count // 10) * 1e6)
        for name, t in times.items():
            print(f"steps={steps:2d}  {name:42s} median {np.median(t):6.2f} us  min {min(t):6.2f} us")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 7)
