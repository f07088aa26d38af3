"""Algorithm 4 / 5 recomputation times (reachbox.rta.TrackingRTA.replan: bounds, LQR reference in
the engine, tube until eq. 6.13's t_r) in the rta-landing (ch. 6, controlled-invariant tube) and
rta-tv-landing (ch. 7, eq. 7.41 tube with a time-varying GP) settings:
`python benches/rta_bench.py [SEEDS]`. Prints median / worst over the recomputations of SEEDS
landings (default 5), with and without the GP table updates (``Plan.table_seconds``), and, for a
quieter number, 200 repeated replans from one state; the thesis quotes 0.08-0.2 s (ch. 6) and
0.04 s (ch. 7) for reference + tube. Then the ASIF's filter steps (asif-landing, both methods) and
its certificates' backup tubes of one landing replayed warm (the engine part, quietest)."""

import sys
import time

import numpy as np

from reachbox.studies import rta_landing as L
from reachbox.studies import rta_tv_landing as T

seeds = int(sys.argv[1]) if len(sys.argv) > 1 else 5
for name, study, thesis in (("ch. 6 rta-landing", L, (80.0, 200.0)), ("ch. 7 rta-tv-landing", T, (40.0, 40.0))):
    secs, tables, steps = [], [], []
    for s in range(seeds):
        rta = study.fly(s)["_rta"]
        secs += [p.seconds for p in rta.plans[1:]]  # (the first plan traces the models)
        tables += [p.table_seconds for p in rta.plans[1:]]
        steps += [p.tube.steps for p in rta.plans[1:]]
    t, rt = np.array(secs) * 1e3, (np.array(secs) - np.array(tables)) * 1e3
    print(f"{name}: {len(t)} recomputations over {seeds} landings: median {np.median(t):.2f} ms, worst {t.max():.2f} ms "
          f"(tube steps median {int(np.median(steps))}); reference + tube alone (the thesis's figure, without the GP "
          f"tables) median {np.median(rt):.2f} ms, worst {rt.max():.2f} ms; thesis {thesis[0]:.0f}-{thesis[1]:.0f} ms: "
          f"{thesis[0] / np.median(rt):.0f}-{thesis[1] / np.median(rt):.0f}x")
    rta = study.make_rta()
    wind = study.TimeVaryingWind(0) if study is T else (lambda g: (lambda t, z: g(z)))(L.true_wind(0)[1])
    x0 = study.X0
    for z in (x0[2], x0[2] - 0.5, x0[2] - 1.0, x0[2] - 1.5):
        x = x0.copy()
        x[2] = z
        rta.observe(0.0, x, [wind(0.0, z)])
    rta.replan(0.0, x0)
    rep = []
    for _ in range(200):
        t0 = time.perf_counter()
        p = rta.replan(0.0, x0)
        rep.append(time.perf_counter() - t0)
    r = np.array(rep) * 1e3
    print(f"  200 replans from x0 with 4 observations ({p.tube.steps} tube steps, valid until {p.t_exit:.2f} s): "
          f"median {np.median(r):.3f} ms, worst {r.max():.3f} ms")

# ch. 7.5.3: the implicit ASIF's filter step (asif-landing's filter on its landings)
from reachbox.studies import asif_landing as A  # noqa: E402

for method in ("validated", "rk4"):
    secs, cands = [], []
    for s in range(seeds):
        log = A.fly(s, method=method)["_asif"].log[1:]  # (the first step traces the models)
        secs += [e["seconds"] for e in log]
        cands += [e["candidates"] for e in log]
    t, c = np.array(secs) * 1e3, np.array(cands)
    one = t[c == 1]
    print(f"ch. 7.5.3 asif-landing ({method} tubes): {len(t)} filter steps over {seeds} landings: median "
          f"{np.median(t):.2f} ms, worst {t.max():.2f} ms; thesis ~10 ms: {10.0 / np.median(t):.1f}x; inputs tried "
          f"per step median {int(np.median(c))} (max {c.max()}); steps where u_des was certified at once: "
          f"{one.size}, median {np.median(one):.2f} ms")

# the certificates' backup tubes (eq. 7.41 over the 0.5 s horizon) of landing 0 replayed warm, one
# after another, five rounds: the engine part of a filter step without the simulation between
import reachbox.rta.asif as AS  # noqa: E402

for method in ("validated", "rk4"):
    calls, tube_of = [], AS.feedback_tube

    def recording(*a, **k):
        calls.append((a, k))
        return tube_of(*a, **k)

    AS.feedback_tube = recording
    try:
        A.fly(0, t_max=4.0, method=method)
    finally:
        AS.feedback_tube = tube_of
    rounds = []
    for _ in range(5):
        per = []
        for a, k in calls:
            t0 = time.perf_counter()
            try:
                tube_of(*a, **k)
            except ValueError:  # (a candidate whose tube fails: the filter's "no certificate")
                pass
            per.append(time.perf_counter() - t0)
        rounds.append(np.median(per))
    print(f"  {method} backup tubes of landing 0 replayed ({len(calls)} tubes, 5 rounds): median per tube "
          f"{np.median(rounds) * 1e6:.0f} us (rounds {min(rounds) * 1e6:.0f}-{max(rounds) * 1e6:.0f})")
