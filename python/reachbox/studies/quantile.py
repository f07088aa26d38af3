"""Ch. 5.5: multi-quantile plans for the bicycle on an uncertain friction: one-shot (5.5.1,
Table 5.1) and in closed loop (5.5.2, Table 5.2).

Three plans from the same initial box, each minimising eq. 5.9 over its levels' tubes: Full
(rho = 0.25, 0.5, 0.75, 1.0), Conservative (1.0 only), Reckless (0.25 only). Each plan is then
run open loop on the true system (the thesis's forward-Euler discretisation, dt = 0.1) in a
seeded campaign: per trial an initial state in the box and a friction mu from the known density
(5 on [0.1, 0.2), 1.25 on [0.2, 0.6)); goal hit: a sample in X [3.9, 4.9] x Y [-0.5, 0.5];
obstacle hit: a sample with X > 5 (the code's rule; the obstacle is X [5, 6] x Y [-5, 5]).
Soundness check: every trajectory whose mu lies in a level's bounds stays in that level's tube.

Closed loop (Table 5.2): from x0 = [1, 2, 0, 0] (a box of +-0.01 around the measured state at
every step, the code's ``emb_buffer``), obstacle X [5, 6] x Y [-10, 10], the plan re-solved at
every step (warm start: the previous plan shifted) and its first move applied to the true system,
until the state is in the goal. Trial ``k``'s friction is the code's k-th draw (numpy's legacy
generator seeded 269, mapped onto the density as its ``calculate_friction`` does), so the default
10 trials are the thesis's 10 frictions; the same for the three strategies. Reported per
strategy: the moves applied until the state is in the goal (the code prints its loop index at
that point, one less: ``code_steps``) and the total ``|a|`` of the applied moves.
"""

from __future__ import annotations

import functools
import math
import pathlib
import time
from typing import Any

import numpy as np

from .. import campaign
from ..bounds import ConstantBounds
from ..box import Box
from ..models import bicycle
from ..mpc.quantile import QuantileMPC

LEVELS = (0.25, 0.5, 0.75, 1.0)
MU_LOWER = (0.175, 0.15, 0.125, 0.1)
MU_UPPER = (0.3, 0.4, 0.5, 0.6)
STRATEGIES = {"Conservative": (1.0,), "Reckless": (0.25,), "Full": LEVELS}
BOX0 = ([1.0, -2.01, 0.0, 0.0], [1.01, -2.0, 0.0, 0.0])  # the code's (the text: (0.5, -2.51)...)
GOAL = ([3.9, -0.5], [4.9, 0.5])
UNSAFE = ([5.0, -5.0], [6.0, 5.0])
DT, MOVES = 0.1, 15
U_BOUNDS = ([-10.0, -1.5], [10.0, 1.5])
#: Table 5.1 (1000 runs): goal hits, obstacle hits, seconds per plan
THESIS = {"Conservative": (580, 0, 162.0), "Reckless": (719, 256, 154.0), "Full": (651, 0, 527.0)}
MPC_X0 = np.array([1.0, 2.0, 0.0, 0.0])
MPC_HALF = 0.01
MPC_UNSAFE = ([5.0, -10.0], [6.0, 10.0])
MPC_MAX_STEPS = 40
#: Table 5.2 (10 runs): steps to the goal, total acceleration, seconds per step
THESIS_MPC = {"Conservative": (16.2, 40.15, 11.6), "Reckless": (13.9, 57.38, 21.0), "Full": (12.3, 63.02, 75.3)}

_MODEL = None


def _model():
    global _MODEL
    if _MODEL is None:
        _MODEL = bicycle(disturbance="friction")
    return _MODEL


def level_bounds(rho: float) -> ConstantBounds:
    k = LEVELS.index(rho)
    return ConstantBounds([MU_LOWER[k]], [MU_UPPER[k]])


#: the studies' overlap measure: the thesis code's (``QuantileMPC(overlap="depth")``, more than the
#: area for a box inside the set), with which Tables 5.1-5.2 were computed. With the exact area
#: (``"area"``) Reckless's one-shot plan hits the obstacle in 6 of 1000 trials instead of 58 (thesis
#: 256) and Reckless needs the fewest closed-loop moves (10.9 / 12.8 / 13.1 for Reckless / Full /
#: Conservative on the code's 10 frictions); with the depth the three need about the same (14.4 /
#: 14.1 / 14.1; thesis, its count + 1: 14.9 / 13.3 / 17.2)
OVERLAP = "depth"


def planner(levels: tuple[float, ...], unsafe=UNSAFE, overlap: str = OVERLAP, **solver: Any) -> QuantileMPC:
    return QuantileMPC(_model(), levels, [level_bounds(r) for r in levels], dt=DT, moves=MOVES, u_bounds=U_BOUNDS,
                       goal=GOAL, unsafe=unsafe, overlap=overlap, **solver)


#: the closed loop's solver settings: warm-started steps need fewer iterations (the same steps to
#: the goal as tol 1e-9 / 300 iterations in 4 frictions, a third of the time)
MPC_SOLVER = {"tol": 1e-7, "max_iter": 100}


#: the code's seed for Table 5.2's frictions (``np.random.seed(269); fr = np.random.rand(10)``)
MPC_FRICTION_SEED = 269


def code_friction(k: int) -> float:
    """Table 5.2's k-th friction as the thesis's code drew it: the k-th uniform draw r of numpy's
    legacy generator seeded 269, ``0.2 + 0.4 (2r - 1)`` above r = 0.5 and ``0.2 + 0.1 (2r - 1)``
    below (the density of eq. 5.13: half the mass on [0.1, 0.2], half on (0.2, 0.6])."""
    if not isinstance(k, (int, np.integer)) or isinstance(k, bool) or k < 0:
        raise ValueError(f"k must be an integer >= 0, got {k!r}")
    r = float(np.random.RandomState(MPC_FRICTION_SEED).rand(int(k) + 1)[-1])
    f = 2.0 * (r - 0.5)
    return 0.2 + (0.4 if f > 0 else 0.1) * f


def draw_mu(rng: np.random.Generator) -> float:
    """The known density of eq. 5.13: half the mass on [0.1, 0.2), half on [0.2, 0.6)."""
    return float(rng.uniform(0.1, 0.2) if rng.random() < 0.5 else rng.uniform(0.2, 0.6))


def euler_run(u: np.ndarray, x0: np.ndarray, mu: float) -> np.ndarray:
    """The true discrete-time system x+ = x + dt f(x, u, mu): the samples (MOVES + 1, 4)."""
    sys_ = _model()
    xs = [np.asarray(x0, dtype=float)]
    for k in range(MOVES):
        xs.append(xs[-1] + DT * sys_.eval(xs[-1], u[k], [mu]))
    return np.array(xs)


def trial(seed: int, plans: dict[str, list], tubes: dict[str, dict]) -> dict[str, Any]:
    """One Monte Carlo trial of every plan: the same initial state and friction for all three."""
    rng = np.random.default_rng(seed)
    x0 = rng.uniform(BOX0[0], BOX0[1])
    mu = draw_mu(rng)
    out: dict[str, Any] = {"mu": mu}
    for name, u in plans.items():
        xs = euler_run(np.asarray(u), x0, mu)
        X, Y = xs[:, 0], xs[:, 1]
        out[f"{name}_goal"] = bool(((X >= GOAL[0][0]) & (X <= GOAL[1][0]) & (Y >= GOAL[0][1]) & (Y <= GOAL[1][1])).any())
        out[f"{name}_obstacle"] = bool((X > UNSAFE[0][0]).any())
        out[f"{name}_obstacle_box"] = bool(((X >= UNSAFE[0][0]) & (X <= UNSAFE[1][0]) & (Y >= UNSAFE[0][1])
                                            & (Y <= UNSAFE[1][1])).any())
        # soundness: inside every level's tube whose bounds hold mu
        escapes = 0
        for rho, t in tubes[name].items():
            k = LEVELS.index(float(rho))
            if MU_LOWER[k] <= mu <= MU_UPPER[k]:
                lo, hi = np.asarray(t["lower"]), np.asarray(t["upper"])
                escapes += int(((xs < lo) | (xs > hi)).any())
        out[f"{name}_tube_escapes"] = escapes
    return out


def quantile_oneshot_study(out: str | pathlib.Path = "out", plot: bool = True, trials: int = 1000,
                           executor: Any = "serial", overlap: str = OVERLAP) -> dict:
    """Table 5.1: the three plans, their solve times, and ``trials`` Monte Carlo runs of each (a
    campaign through ``executor``: "serial", "process", "dask", an Executor or a dask Client);
    ``overlap``: eq. 5.9's overlap measure (:data:`OVERLAP`)."""
    start = time.perf_counter()
    box0 = Box(*BOX0)
    plans, results = {}, {}
    for name, levels in STRATEGIES.items():
        r = planner(levels, overlap=overlap).solve(box0)
        plans[name] = r
        results[name] = {"levels": list(levels), "cost": r.cost, "plan_seconds": r.time, "iterations": r.iterations,
                         "status": r.status, "cost_evaluations": r.evaluations, "u": r.u,
                         "parts": {str(k): v for k, v in r.parts.items()}}
    tubes = {name: {str(rho): {"lower": r.tubes.lower[k].tolist(), "upper": r.tubes.upper[k].tolist()}
                    for k, rho in enumerate(STRATEGIES[name])} for name, r in plans.items()}
    job = functools.partial(trial, plans={k: v.u.tolist() for k, v in plans.items()}, tubes=tubes)
    mc = campaign.run(job, range(trials), executor=executor, progress=False, name="quantile-oneshot")
    rows = list(mc.ok.values())
    if mc.errors or len(rows) != trials:
        raise RuntimeError(f"quantile-oneshot: {len(mc.errors)} trials failed: {list(mc.errors.items())[:1]}")
    print(f"Table 5.1 ({trials} Monte Carlo runs of each one-shot plan, overlap {overlap!r}; thesis in brackets):")
    print("strategy      goal hits        obstacle hits (X > 5)   in the obstacle box   tube escapes   plan time")
    for name in STRATEGIES:
        g = sum(r[f"{name}_goal"] for r in rows)
        o = sum(r[f"{name}_obstacle"] for r in rows)
        ob = sum(r[f"{name}_obstacle_box"] for r in rows)
        esc = sum(r[f"{name}_tube_escapes"] for r in rows)
        tg, to, tt = THESIS[name]
        results[name].update(goal_hits=g, obstacle_hits=o, obstacle_box_hits=ob, tube_escapes=esc,
                             thesis={"goal_hits": tg, "obstacle_hits": to, "plan_seconds": tt})
        print(f"{name:12s}  {g:4d} [{tg:4d}]      {o:4d} [{to:4d}]              {ob:4d}                 {esc:4d}        "
              f"{results[name]['plan_seconds']:.2f} s [{tt:.0f} s]  ({results[name]['iterations']} iterations)")
    res = {"trials": trials, "overlap": overlap, "strategies": results, "campaign_seconds": mc.seconds,
           "ordering": {
               "reckless_most_goals": results["Reckless"]["goal_hits"] >= max(results["Full"]["goal_hits"],
                                                                               results["Conservative"]["goal_hits"]),
               "reckless_hits_obstacle": results["Reckless"]["obstacle_hits"] > 0,
               "full_beats_conservative": results["Full"]["goal_hits"] > results["Conservative"]["goal_hits"],
               "full_and_conservative_safe": results["Full"]["obstacle_hits"] == 0
               and results["Conservative"]["obstacle_hits"] == 0},
           "tube_escapes": sum(results[n]["tube_escapes"] for n in STRATEGIES)}
    print("ordering (thesis: Reckless most goals but hits the obstacle; Full more goals than Conservative, both "
          f"safe): {res['ordering']}; tube escapes {res['tube_escapes']}")
    res["study_seconds"] = time.perf_counter() - start
    if plot:
        res["figure"] = str(_figure(plans, pathlib.Path(out)))
    return res


def _figure(plans: dict, out: pathlib.Path) -> pathlib.Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.patches as patches
    import matplotlib.pyplot as plt
    out.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2), sharey=True)
    rng = np.random.default_rng(0)
    for ax, (name, r) in zip(axes, plans.items()):
        for (lo, hi), color in ((GOAL, "tab:green"), (UNSAFE, "tab:red")):
            ax.add_patch(patches.Rectangle(lo, hi[0] - lo[0], hi[1] - lo[1], color=color, alpha=0.3))
        for k, rho in enumerate(STRATEGIES[name]):
            L, U = r.tubes.lower[k], r.tubes.upper[k]
            for d in range(L.shape[0]):
                ax.add_patch(patches.Rectangle((L[d, 0], L[d, 1]), U[d, 0] - L[d, 0], U[d, 1] - L[d, 1], fill=False,
                                               lw=0.6, color=plt.cm.viridis(rho)))
        for _ in range(30):
            xs = euler_run(r.u, rng.uniform(BOX0[0], BOX0[1]), draw_mu(rng))
            ax.plot(xs[:, 0], xs[:, 1], lw=0.4, color="k", alpha=0.5)
        ax.set_title(f"{name} (levels {', '.join(map(str, STRATEGIES[name]))})", fontsize=9)
        ax.set_xlabel("X")
        ax.set_xlim(0.5, 6.5)
        ax.set_ylim(-2.5, 2.5)
    axes[0].set_ylabel("Y")
    fig.suptitle("Fig. 5.2: one-shot plans, their quantile tubes (colour = level) and true runs", fontsize=10)
    fig.tight_layout()
    path = out / "fig_5_2_quantile_oneshot.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _in(box: tuple, X: float, Y: float) -> bool:
    return bool(box[0][0] <= X <= box[1][0] and box[0][1] <= Y <= box[1][1])


def mpc_run(levels: tuple[float, ...], mu: float, x0: np.ndarray = MPC_X0, max_steps: int = MPC_MAX_STEPS,
            overlap: str = OVERLAP) -> dict:
    """One closed loop of the multi-quantile MPC against the true (Euler) system with friction
    ``mu``: the moves applied until the state is in the goal (None if not reached), the total
    ``|a|`` of those moves, the solve times, obstacle hits, and the true states outside the first
    move's predicted boxes."""
    mpc = planner(levels, MPC_UNSAFE, overlap, **MPC_SOLVER)
    sys_ = _model()
    x, warm = np.asarray(x0, dtype=float), None
    states, accel, secs, outside = [x], [], [], 0
    reached = None
    for k in range(max_steps):
        if _in(GOAL, x[0], x[1]):
            reached = k
            break
        box = Box(x - MPC_HALF, x + MPC_HALF)
        r = mpc.solve(box, warm_start=warm)
        secs.append(r.time)
        u = r.u[0]
        x_next = x + DT * sys_.eval(x, u, [mu])
        # the levels whose bounds hold mu must hold the next state in their box of step 1
        for j, rho in enumerate(levels):
            kk = LEVELS.index(rho)
            if MU_LOWER[kk] <= mu <= MU_UPPER[kk]:
                outside += int(((x_next < r.tubes.lower[j, 1]) | (x_next > r.tubes.upper[j, 1])).any())
        accel.append(abs(float(u[0])))
        warm = np.vstack([r.u[1:], np.zeros((1, r.u.shape[1]))])
        x = x_next
        states.append(x)
    else:
        if _in(GOAL, x[0], x[1]):
            reached = max_steps
    xs = np.array(states)
    return {"steps": reached, "total_acceleration": float(np.sum(accel)), "step_seconds": secs,
            "obstacle_hits": int(sum(_in(MPC_UNSAFE, a, b) for a, b in xs[:, :2])),
            "outside_predicted": outside, "states": xs}


def mpc_trial(seed: int, overlap: str = OVERLAP) -> dict[str, Any]:
    """One Table 5.2 instance: the code's friction number ``seed`` (:func:`code_friction`), the three
    strategies' closed loops."""
    mu = code_friction(seed)
    out: dict[str, Any] = {"mu": mu}
    for name, levels in STRATEGIES.items():
        r = mpc_run(levels, mu, overlap=overlap)
        out[name] = {k: v for k, v in r.items() if k != "states"}
        out[name]["path"] = r["states"][:, :2].tolist()
    return out


def quantile_mpc_study(out: str | pathlib.Path = "out", plot: bool = True, trials: int = 10,
                       executor: Any = "serial", overlap: str = OVERLAP) -> dict:
    """Table 5.2: ``trials`` closed loops of each strategy (a campaign through ``executor``);
    ``overlap``: eq. 5.9's overlap measure (:data:`OVERLAP`)."""
    start = time.perf_counter()
    planner((1.0,), MPC_UNSAFE, overlap)  # a bad overlap fails here, not in every trial
    mc = campaign.run(functools.partial(mpc_trial, overlap=overlap), range(trials), executor=executor, progress=False,
                      name="quantile-mpc")
    if mc.errors or len(mc.ok) != trials:
        raise RuntimeError(f"quantile-mpc: {len(mc.errors)} trials failed: {list(mc.errors.items())[:1]}")
    rows = list(mc.ok.values())
    results = {}
    print(f"Table 5.2 ({trials} closed loops per strategy, overlap {overlap!r}; thesis in brackets):")
    print("strategy      reached  moves (code's count) [thesis]   total |a|   step time median / worst   obstacle hits  "
          "outside predicted")
    for name in STRATEGIES:
        runs = [r[name] for r in rows]
        reached = [r["steps"] for r in runs if r["steps"] is not None]
        secs = [s for r in runs for s in r["step_seconds"]]
        ts, ta, tt = THESIS_MPC[name]
        results[name] = {"reached": len(reached), "steps_mean": float(np.mean(reached)) if reached else None,
                         # the code's count: its loop index when the goal is reached (moves - 1)
                         "code_steps_mean": float(np.mean(reached)) - 1.0 if reached else None,
                         "total_acceleration_mean": float(np.mean([r["total_acceleration"] for r in runs])),
                         "step_seconds": {"median": float(np.median(secs)), "worst": float(np.max(secs)),
                                          "mean": float(np.mean(secs))},
                         "obstacle_hits": sum(r["obstacle_hits"] for r in runs),
                         "outside_predicted": sum(r["outside_predicted"] for r in runs),
                         "thesis": {"steps": ts, "total_acceleration": ta, "step_seconds": tt}}
        rr = results[name]
        print(f"{name:12s}  {rr['reached']:3d}/{trials}   {rr['steps_mean'] or float('nan'):5.1f} "
              f"({(rr['code_steps_mean'] if rr['code_steps_mean'] is not None else float('nan')):4.1f}) [{ts:4.1f}]    "
              f"{rr['total_acceleration_mean']:7.2f} [{ta:6.2f}]      {1e3 * rr['step_seconds']['median']:6.0f} / "
              f"{1e3 * rr['step_seconds']['worst']:5.0f} ms [{tt:.1f} s]   {rr['obstacle_hits']:5d}          "
              f"{rr['outside_predicted']:5d}")
    steps = {n: results[n]["steps_mean"] for n in STRATEGIES}
    res = {"trials": trials, "overlap": overlap, "strategies": results, "campaign_seconds": mc.seconds,
           "full_fewest_steps": all(steps["Full"] is not None and (steps[n] is None or steps["Full"] < steps[n])
                                    for n in STRATEGIES if n != "Full"),
           "obstacle_hits": sum(results[n]["obstacle_hits"] for n in STRATEGIES),
           "runs": rows}
    # Full against each other strategy, paired by friction: the moves' mean difference and its
    # standard error (10 trials cannot separate strategies < 0.5 moves apart)
    paired = {}
    for n in STRATEGIES:
        if n == "Full":
            continue
        d = np.array([r["Full"]["steps"] - r[n]["steps"] for r in rows
                      if r["Full"]["steps"] is not None and r[n]["steps"] is not None], dtype=float)
        paired[n] = {"mean_difference": float(d.mean()) if d.size else None,
                     "standard_error": float(d.std(ddof=1) / math.sqrt(d.size)) if d.size > 1 else None,
                     "fewer": int((d < 0).sum()), "same": int((d == 0).sum()), "more": int((d > 0).sum())}
    res["full_minus"] = paired
    print(f"Full needs the fewest steps: {res['full_fewest_steps']}; obstacle hits {res['obstacle_hits']}; Full's moves "
          "minus, paired by friction: " + ", ".join(
              f"{n} {v['mean_difference']:+.2f} (se {v['standard_error'] if v['standard_error'] is not None else float('nan'):.2f}; "
              f"fewer in {v['fewer']}, more in {v['more']})" for n, v in paired.items() if v["mean_difference"] is not None))
    res["study_seconds"] = time.perf_counter() - start
    if plot:
        res["figure"] = str(_mpc_figure(rows[0], pathlib.Path(out)))
    return res


def _mpc_figure(row: dict, out: pathlib.Path) -> pathlib.Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.patches as patches
    import matplotlib.pyplot as plt
    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6, 5))
    for (lo, hi), color in ((GOAL, "tab:green"), (MPC_UNSAFE, "tab:red")):
        ax.add_patch(patches.Rectangle(lo, hi[0] - lo[0], hi[1] - lo[1], color=color, alpha=0.3))
    for name, color in zip(STRATEGIES, ("tab:blue", "tab:orange", "tab:purple")):
        p = np.asarray(row[name]["path"])
        ax.plot(p[:, 0], p[:, 1], ".-", color=color, label=f"{name} ({row[name]['steps']} steps)")
    ax.set_xlim(0.5, 6.5)
    ax.set_ylim(-2.5, 3)
    ax.set_xlabel("X")
    ax.set_ylabel("Y")
    ax.legend(fontsize=8)
    ax.set_title(f"Fig. 5.3: closed loops, mu = {row['mu']:.3f}", fontsize=10)
    fig.tight_layout()
    path = out / "fig_5_3_quantile_mpc.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
