"""What the Algorithm 1 studies (ch. 3.4) share: the seeded campaign with its summary, and the
figure of one run's certified tubes and true trajectory in two state coordinates."""

from __future__ import annotations

import pathlib
import time
from typing import Callable, Sequence

import numpy as np


def campaign(run: Callable[..., dict], seeds: int, max_steps: int, thesis_step_time: float | None,
             thesis: str) -> tuple[dict, list[dict]]:
    """``run(seed, max_steps, verbose=...)`` over ``seeds`` seeds, each printed; the summary:
    steps to goal, the true plant's counts (states in unsafe boxes, outside the certified tubes,
    safety-controller moves), MPC step times (goal and explore attempts) with their tube and
    sensitivity evaluations, and the ratio to the thesis's ``thesis_step_time`` (said as
    ``thesis``; None: the thesis quotes none), and the runs themselves."""
    t0 = time.perf_counter()
    runs = []
    for s in range(seeds):
        r = run(s, max_steps, verbose=(s == 0))
        runs.append(r)
        print(f"  seed {s:2d}: steps to goal {r['steps_to_goal']}, modes {''.join(m[0] for m in r['modes'])}, "
              f"unsafe {r['unsafe_violations']}, outside tubes {r['outside_tubes']}, step median "
              f"{r['median_step_time'] * 1e3:.0f} ms worst {r['worst_step_time'] * 1e3:.0f} ms")
    reached = [r["steps_to_goal"] for r in runs if r["steps_to_goal"] is not None]
    solves = [s for r in runs for s in r["steps"] if s["mode"] != "goal-plan"]
    times = [s["solve_time"] for s in solves]
    res = {"seeds": seeds, "reached": len(reached), "steps_to_goal": [r["steps_to_goal"] for r in runs],
           "steps_to_goal_median": float(np.median(reached)) if reached else None,
           "unsafe_violations": sum(r["unsafe_violations"] for r in runs),
           "outside_tubes": sum(r["outside_tubes"] for r in runs),
           "safety_controller_steps": sum(r["safety_controller_steps"] for r in runs),
           "step_time_median": float(np.median(times)), "step_time_worst": float(np.max(times)),
           "tube_evaluations_median": float(np.median([s["tube_evaluations"] for s in solves])),
           "sensitivity_evaluations_median": float(np.median([s["sensitivity_evaluations"] for s in solves])),
           "thesis_step_time": thesis_step_time,
           "runs": [{k: v for k, v in r.items() if k not in ("trajectory", "plans")} for r in runs],
           "wall_time": time.perf_counter() - t0}
    res["speedup_vs_thesis_median"] = None if thesis_step_time is None else thesis_step_time / res["step_time_median"]
    ratio = "" if thesis_step_time is None else f" ({thesis}: {res['speedup_vs_thesis_median']:.0f}x)"
    print(f"  reached the goal in {len(reached)}/{seeds} runs (median {res['steps_to_goal_median']} steps); unsafe "
          f"violations {res['unsafe_violations']}, true states outside their tubes {res['outside_tubes']}, safety "
          f"controller used {res['safety_controller_steps']} times; MPC step median "
          f"{res['step_time_median'] * 1e3:.0f} ms, worst {res['step_time_worst'] * 1e3:.0f} ms{ratio}")
    return res, runs


def figure(run: dict, out: pathlib.Path, *, dims: Sequence[int], unsafe: Sequence, regions: Sequence,
           limits: tuple[tuple[float, float], tuple[float, float]], labels: tuple[str, str], title: str, name: str,
           size: tuple[float, float], loc: str) -> str:
    """The run's certified tubes (the boxes at every integration step), its true trajectory, the
    unsafe boxes (given in the two coordinates ``dims``) and the ``regions`` ``((lower, upper),
    color, label)`` (full states), in the coordinates ``dims``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    from ..plot import save_figure

    a, b = dims
    fig, ax = plt.subplots(figsize=size)
    for lo, hi in unsafe:
        ax.add_patch(Rectangle(lo, hi[0] - lo[0], hi[1] - lo[1], fill=False, ec="tab:red", ls="--"))
    for (lo, hi), color, label in regions:
        ax.add_patch(Rectangle((lo[a], lo[b]), hi[a] - lo[a], hi[b] - lo[b], fc=color, alpha=0.15, label=label))
    for k, (lo, hi) in enumerate(run["plans"]):
        for i, (p, q) in enumerate(zip(lo, hi)):
            ax.add_patch(Rectangle((p[a], p[b]), q[a] - p[a], q[b] - p[b], fill=False, ec="tab:orange", lw=0.4,
                                   alpha=0.6, label="certified tubes" if k == i == 0 else None))
    tr = run["trajectory"]
    ax.plot(tr[:, a], tr[:, b], "k-", lw=1, label="true trajectory")
    ax.set_xlim(*limits[0])
    ax.set_ylim(*limits[1])
    ax.set_xlabel(labels[0])
    ax.set_ylabel(labels[1])
    ax.set_title(title)
    ax.legend(fontsize=8, loc=loc)
    return save_figure(fig, out, name)
