"""Long calls (issue 18): Ctrl-C latency of watched engine calls, the memory of record="final"
batches, and the cost of progress reporting.

    python benches/long_calls_bench.py [REPEATS]
"""

from __future__ import annotations

import os
import resource
import signal
import sys
import threading
import time

import numpy as np

import reachbox as rb
from reachbox.models import planar_quadrotor

q = planar_quadrotor()
W = rb.ConstantBounds([-0.2, -0.1], [0.2, 0.1])
U = np.array([9.81, 0.0])


def latency(call) -> float:
    """Seconds from SIGINT (sent 0.3 s into ``call``) to the KeyboardInterrupt."""
    sent = {}

    def send() -> None:
        sent["t"] = time.perf_counter()
        os.kill(os.getpid(), signal.SIGINT)

    threading.Timer(0.3, send).start()
    try:
        call()
    except KeyboardInterrupt:
        return time.perf_counter() - sent["t"]
    raise RuntimeError("the call ended before the signal")


def main() -> None:
    reps = int(sys.argv[1]) if len(sys.argv) > 1 else 10
    rng = np.random.default_rng(0)
    lo = rng.uniform(-0.5, 0.5, (4096, 6))
    hi = lo + 0.01
    calls = {
        "reach_batch 4096 boxes": lambda: q.reach_batch(lo, hi, U, W, dt=1e-3, steps=10**7, record="final"),
        "simulate 64 trajectories": lambda: q.simulate(lo[:64], U, [0.1, 0.0], dt=1e-3, steps=10**9,
                                                       record="final"),
        "reach, one tube": lambda: q.reach(rb.Box(lo[0], hi[0]), U, W, dt=1e-4, steps=10**9, record="final"),
    }
    for name, call in calls.items():
        ls = [latency(call) for _ in range(reps)]
        print(f"Ctrl-C latency, {name}: median {1e3 * np.median(ls):.2f} ms, max {1e3 * max(ls):.2f} ms ({reps} runs)")
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t = time.perf_counter()
    q.reach_batch(lo, hi, U, W, dt=1e-3, steps=10000, record="final")
    took = time.perf_counter() - t
    grown = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
    print(f"record='final', 4096 boxes x 10000 steps: {took:.2f} s, peak RSS grew {grown:.1f} MB "
          f"(all boxes: {4096 * 10001 * 6 * 2 * 8 / 1e9:.1f} GB)")
    # progress reporting against none, alternated
    plain = lambda: q.reach_batch(lo, hi, U, W, dt=1e-3, steps=1000, record="final")
    counted = lambda: q.reach_batch(lo, hi, U, W, dt=1e-3, steps=1000, record="final", progress=lambda d, t: None)
    a, b = [], []
    for _ in range(reps):
        for f, acc in ((plain, a), (counted, b)):
            t = time.perf_counter()
            f()
            acc.append(time.perf_counter() - t)
    print(f"progress callback, 4096 x 1000 batch: {1e3 * np.median(b):.1f} ms vs {1e3 * np.median(a):.1f} ms "
          f"without (ratio {np.median(b) / np.median(a):.3f})")


if __name__ == "__main__":
    main()
