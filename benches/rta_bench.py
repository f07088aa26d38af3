"""Algorithm 4 recomputation times (reachbox.rta.TrackingRTA.replan: GP bounds, LQR reference in
the engine, controlled-invariant tube until eq. 6.13's t_r), in the rta-landing setting:
`python benches/rta_bench.py [SEEDS]`. Prints median / worst over the recomputations of SEEDS
landings (default 5) and, for a quiet number, 200 repeated replans from one state with 8
observations; the thesis quotes 0.08-0.2 s for reference + tube."""

import sys
import time

import numpy as np

from reachbox.studies import rta_landing as L

seeds = int(sys.argv[1]) if len(sys.argv) > 1 else 5
secs, steps = [], []
for s in range(seeds):
    run = L.fly(s)
    rta = run["_rta"]
    secs += [p.seconds for p in rta.plans]
    steps += [p.tube.steps for p in rta.plans]
t = np.array(secs) * 1e3
print(f"{len(t)} recomputations over {seeds} landings: median {np.median(t):.2f} ms, worst {t.max():.2f} ms "
      f"(tube steps median {int(np.median(steps))}); thesis 80-200 ms: {80 / np.median(t):.0f}-{200 / np.median(t):.0f}x")

_, g = L.true_wind(0)
rta = L.make_rta()
for z in (6.0, 5.5, 5.0, 4.2, 3.1, 2.0, 1.0, 0.0):
    x = L.X0.copy()
    x[2] = z
    rta.observe(0.0, x, [g(z)])
rta.replan(0.0, L.X0)
rep = []
for _ in range(200):
    t0 = time.perf_counter()
    p = rta.replan(0.0, L.X0)
    rep.append(time.perf_counter() - t0)
r = np.array(rep) * 1e3
print(f"200 replans from x0 with 8 observations ({p.tube.steps} tube steps, valid until {p.t_exit:.2f} s): "
      f"median {np.median(r):.3f} ms, worst {r.max():.3f} ms")
