"""Multi-quantile MPC (ch. 5) timings: one-shot plans (Table 5.1 setting), closed-loop steps
(Table 5.2 setting), and the 1000-trial one-shot campaign on 1 and 2 worker processes.

    python benches/quantile_bench.py [REPEATS]
"""

from __future__ import annotations

import functools
import sys
import time

import numpy as np

from reachbox import campaign
from reachbox.box import Box
from reachbox.studies import quantile as q


def main() -> None:
    reps = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    box0 = Box(*q.BOX0)
    plans = {}
    print("one-shot plan (Table 5.1 setting; thesis 154-527 s):")
    for name, levels in q.STRATEGIES.items():
        mpc = q.planner(levels)
        ts = []
        for _ in range(reps):
            r = mpc.solve(box0)
            ts.append(r.time)
        plans[name] = r
        print(f"  {name:12s} median {1e3 * np.median(ts):6.1f} ms, worst {1e3 * max(ts):6.1f} ms "
              f"({r.iterations} iterations, {r.evaluations} cost evaluations, {len(levels)} tubes with sensitivities each)")
    tubes = {n: {str(rho): {"lower": r.tubes.lower[k].tolist(), "upper": r.tubes.upper[k].tolist()}
                 for k, rho in enumerate(q.STRATEGIES[n])} for n, r in plans.items()}
    job = functools.partial(q.trial, plans={k: v.u.tolist() for k, v in plans.items()}, tubes=tubes)
    print("1000-trial one-shot campaign (3 plans per trial):")
    for label, ex, workers in (("serial", "serial", None), ("process pool, 1 worker", "process", 1),
                               ("process pool, 2 workers", "process", 2)):
        t = time.perf_counter()
        res = campaign.run(job, range(1000), executor=ex, workers=workers, progress=False)
        el = time.perf_counter() - t
        print(f"  {label:24s} {el:6.2f} s ({1000 / el:,.0f} trials/s), {len(res.ok)} ok")
    print("closed-loop step (Table 5.2 setting, mu = 0.485; thesis 11.6-75.3 s):")
    for name, levels in q.STRATEGIES.items():
        r = q.mpc_run(levels, 0.485)
        s = np.array(r["step_seconds"])
        print(f"  {name:12s} {r['steps']} steps, step median {1e3 * np.median(s):6.1f} ms, worst {1e3 * s.max():6.1f} ms")


if __name__ == "__main__":
    main()
