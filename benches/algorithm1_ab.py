"""Study step times, two code trees side by side on a noisy machine: every seed of the icy-road
or multirotor study (Algorithm 1's MPC steps) or of the rta-landing / rta-tv-landing study (ch. 6 /
ch. 7 recomputations, ``TrackingRTA.replan``) runs in a fresh process once per tree per round, the trees alternating;
each step's time is its minimum over the rounds (the trees take the same steps when their plans
are the same bits, which the script checks: the MPC trajectories, or a digest of every RTA plan's
tube and reference).

    python benches/algorithm1_ab.py --a /tmp/base_site --b python --study icy --seeds 20 --rounds 2

``--a`` / ``--b``: directories put first on PYTHONPATH (a tree's ``python/`` directory with its
extension built, or a wheel unpacked with ``pip install --target``); ``""`` for the installed
package. Prints per tree the median / worst / mean step time (and for the MPC studies the tube /
sensitivity evaluations per step), and the ratio b / a (per step median, and of the sums).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

import numpy as np

ONE = r"""
import json, sys
import numpy as np
from reachbox.mpc import safe_learning as sl
from reachbox.studies.icy_road import run_icy_road
from reachbox.studies.multirotor_mpc import run_multirotor
rec = []
step = sl.SafeLearningController.step
def timed(self, box):
    d = step(self, box)
    if d.mode != "goal-plan":
        rs = d.results.values()
        rec.append([d.mode, d.solve_time, sum(r.tube_evaluations for r in rs), sum(r.sensitivity_evaluations for r in rs)])
    return d
sl.SafeLearningController.step = timed
if sys.argv[1] in ("rta", "rta-tv"):
    import hashlib
    from reachbox.studies import rta_landing, rta_tv_landing
    rta = {"rta": rta_landing, "rta-tv": rta_tv_landing}[sys.argv[1]].fly(int(sys.argv[2]))["_rta"]
    h = hashlib.sha256()
    for p in rta.plans:
        for a in (p.tube.lower, p.tube.upper, p.tube.times, p.tube.reference.x, p.tube.reference.u,
                  getattr(p.tube, "margin", None), [p.t_exit]):
            if a is not None:
                h.update(np.ascontiguousarray(a, dtype=float).tobytes())
    # (the first plan traces the models: outside the timing)
    print(json.dumps({"steps": [["plan", p.seconds, 0, 0] for p in rta.plans[1:]], "trajectory": h.hexdigest()}))
    sys.exit()
run = {"icy": run_icy_road, "multirotor": run_multirotor}[sys.argv[1]]
run(0, max_steps=1)  # (tracing and first calls outside the timing)
rec.clear()
r = run(int(sys.argv[2]))
print(json.dumps({"steps": rec, "trajectory": r["trajectory"].tolist()}))
"""


def once(path: str, study: str, seed: int) -> dict:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (path, os.environ.get("PYTHONPATH", "")) if p))
    out = subprocess.run([sys.executable, "-c", ONE, study, str(seed)], env=env, check=True, capture_output=True, text=True)
    return json.loads(out.stdout)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--a", required=True)
    ap.add_argument("--b", required=True)
    ap.add_argument("--study", choices=("icy", "multirotor", "rta", "rta-tv"), default="icy")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    runs: dict = {"a": {}, "b": {}}
    for rnd in range(args.rounds):
        for s in range(args.seeds):
            for tree in ("a", "b") if (s + rnd) % 2 == 0 else ("b", "a"):  # (which runs first alternates)
                runs[tree].setdefault(s, []).append(once(getattr(args, tree), args.study, s))
    times = {}
    for tree in ("a", "b"):
        t, ev = [], []
        for s, reps in runs[tree].items():
            t += list(np.min([[r[1] for r in rep["steps"]] for rep in reps], axis=0))
            ev += [r[2:] for r in reps[0]["steps"]]
        times[tree] = np.array(t)
        e = np.median(np.array(ev), axis=0)
        work = "" if args.study.startswith("rta") else f"; per step median {e[0]:.0f} tube / {e[1]:.0f} sensitivity evaluations"
        print(f"{tree} ({getattr(args, tree) or 'installed'}): {len(t)} steps, median {np.median(t) * 1e3:.3f} ms, "
              f"worst {np.max(t) * 1e3:.2f} ms, mean {np.mean(t) * 1e3:.3f} ms{work}")
    same = all(runs["a"][s][0]["trajectory"] == runs["b"][s][0]["trajectory"] for s in runs["a"])
    print(f"same trajectories in every seed: {same}")
    if same:
        r = times["b"] / times["a"]
        print(f"b / a: per step median {np.median(r):.3f}, sums {times['b'].sum() / times['a'].sum():.3f}")
    else:  # (other steps: only the medians and sums compare)
        print(f"b / a: medians {np.median(times['b']) / np.median(times['a']):.3f}, "
              f"sums {times['b'].sum() / times['a'].sum():.3f}")


if __name__ == "__main__":
    main()
