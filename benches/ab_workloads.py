"""Two builds of reachbox side by side on the W1-W4 workloads (see compare_immrax.py): each round
runs every workload in a fresh process of build A, then of build B (order alternating by round),
and the table gives the medians over rounds and their ratio B / A.

    python benches/ab_workloads.py --a /tmp/base_site --b python --rounds 7

``--a`` / ``--b`` are directories put first on PYTHONPATH (an unpacked wheel, or a checkout's
python/ with its editable build). A shared, noisy machine moves both sides alike; read ratios,
not times.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

WORKER = r"""
import json, sys, time
import numpy as np
import reachbox as rb
from reachbox.models import bicycle, planar_quadrotor
G = 9.81
q, bk = planar_quadrotor(), bicycle()
wq = rb.ConstantBounds([-0.5, -0.5], [0.5, 0.5])
wb = rb.ConstantBounds([-0.1], [0.1])

def quad(steps):
    t = np.arange(steps) * 0.01
    return rb.Box.from_center(np.zeros(6), [0.1, 0.1, 0.1, 0.1, 0.05, 0.05]), np.stack([G + 0.5 * np.sin(t), 0.3 * np.cos(2 * t)], -1)

def bike(steps):
    t = np.arange(steps) * 0.01
    return rb.Box.from_center([0.0, 0.0, 0.0, 20.0], [0.5, 0.5, 0.05, 0.0]), np.stack([-2.0 - 10 * t, 0.3 * np.sin(3 * t)], -1)

def median(fn, reps, inner=1):
    fn()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        for _ in range(inner):
            fn()
        ts.append((time.perf_counter() - t) / inner)
    return float(np.median(ts))

out = {}
box, u = bike(100)
out["W1"] = median(lambda: bk.reach(box, u, wb, dt=0.01, steps=100), 30, 50)
for steps in (100, 1000):
    box, u = quad(steps)
    out[f"W2-{steps}"] = median(lambda: q.reach(box, u, wq, dt=0.01, steps=steps), 30, 50 if steps == 100 else 5)
box, u = quad(100)
lo, hi = box.partition([4, 4, 4, 4, 4, 4])
out["W3"] = median(lambda: q.reach_batch(lo, hi, u=u, w=wq, dt=0.01, steps=100, inflate=False), 15)
tb = q.reach_batch(lo, hi, u=u, w=wq, dt=0.01, steps=100, inflate=False)
out["W3-out"] = median(lambda: q.reach_batch(lo, hi, u=u, w=wq, dt=0.01, steps=100, inflate=False, out=tb), 15)
z = np.linspace(-2, 2, 81)
half = 0.5 * (z[1] - z[0])
g1, g2 = 0.5 * np.sin(2 * z), 0.3 * np.cos(3 * z) + 0.1 * z
m = half + 0.05
grid = rb.GridBounds([rb.GridTable("x2", z, g1 - m, g1 + m), rb.GridTable("x2", z, g2 - m, g2 + m)])
out["W4"] = median(lambda: q.reach(box, u, grid, dt=0.01, steps=100, disturbance="box"), 30, 50)
print(json.dumps(out))
"""


def run(site: str) -> dict[str, float]:
    env = dict(os.environ, PYTHONPATH=os.path.abspath(site) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    res = subprocess.run([sys.executable, "-c", WORKER], env=env, capture_output=True, text=True, check=True,
                         cwd="/")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--a", required=True, help="PYTHONPATH entry of build A (the baseline)")
    ap.add_argument("--b", required=True, help="PYTHONPATH entry of build B")
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    runs: dict[str, list[dict[str, float]]] = {"a": [], "b": []}
    for r in range(args.rounds):
        for side in ("ab" if r % 2 == 0 else "ba"):
            runs[side].append(run(getattr(args, side)))
    import numpy as np
    print(f"{'workload':10s} {'A (us)':>10s} {'B (us)':>10s} {'B / A':>7s}   per-round ratios")
    for k in runs["a"][0]:
        a = [x[k] for x in runs["a"]]
        b = [x[k] for x in runs["b"]]
        ratios = " ".join(f"{y / x:.3f}" for x, y in zip(a, b))
        print(f"{k:10s} {1e6 * np.median(a):10.1f} {1e6 * np.median(b):10.1f} {np.median(b) / np.median(a):7.3f}   {ratios}")


if __name__ == "__main__":
    main()
