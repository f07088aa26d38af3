"""Ch. 6.4: runtime assurance of a multirotor landing in a wind field (Algorithm 4, Figure 6.2).

The body-frame multirotor (eq. 6.17, :func:`~reachbox.models.body_frame_multirotor`) flies from
x0 = (y, h, z, v, th) = (-4, 0, 6, 0, 0.1) to the landing box eq. 7.46 under the wind force g(z),
a GP mean through eight values (seed 0: case_studies.md's table; seed s > 0: the eight values
drawn from N(0, 1.5^2), ch. 7.5.2's redraw of the wind). A GP (sf = 5, l = 2, sn = 0.01) learns g from one noisy
observation per recomputation; its ``mu -/+ 3 sigma`` table over z (Lipschitz margins) bounds the
controlled-invariant tube (eqs. 6.7-6.10) around an LQR reference (Q = diag(1000, 20, 500, 500, 1)
in this state order, i.e. case_studies.md's code values for (y, z, h, v, th); R = diag(20, 20))
rolled out with the GP mean. :class:`~reachbox.rta.TrackingRTA` applies eq. 6.19 at 1 kHz
(zero-order hold; the law saturates a hold's travel before the faces, ``hold=0.001``, which makes
the held law keep the state in the tube) and recomputes when the tube reaches eps = 0.3 from the
reference (eq. 6.13).

Deviations from the thesis, stated: the LQR target is the centre of the landing box (z = -0.5): the
thesis's origin lies on the box's upper z face, where no tube around a reference converging to it
from above can ever lie inside the box. The LQR hovers at the trim of the mean wind there (tilt
atan(w / g), thrust |(g, w)|; without it a steady wind leaves an offset that can keep the vehicle
out of the box) and sees the position errors clipped to 1 m (from 4 m away the plain LQR asks for
attitudes that flip the vehicle on some winds).

Theorem 10 holds where the bounds do (``mu +- 3 sigma`` is a high-probability bound, and none of
these winds has an RKHS norm below 3): the study also counts the tube samples at which the true
wind at the true state lay outside ``mu +- 3 sigma`` of the GP the active tube used (the tables
add Lipschitz margins, so this count is an upper bound on the bound failures).

Checked on the true plant at every 1 ms step: the distance from the active reference (<= eps,
Theorem 10) and, at every tube sample, containment in the active tube; landing: the first tube box
inside the landing box, and the true state inside it then.
"""

from __future__ import annotations

import copy
import math
import pathlib
import time
from typing import Iterable

import numpy as np

from ..box import Box
from ..gp import GaussianProcess, GPBounds
from ..models import body_frame_multirotor
from ..rta import LQRReference, TrackingRTA

A_G = 9.81
NODES = np.arange(-2.0, 13.0, 2.0)
WIND = np.array([-0.66005468347438, 1.71910828159421, -2.73909534657961, 3.76474225408493, 3.65733558594356,
                 -0.116994810217270, 2.40224375111040, -2.86490929098228])
SF, LS, SN = 5.0, 2.0, 0.01
X0 = np.array([-4.0, 0.0, 6.0, 0.0, 0.1])
TARGET = np.array([0.0, 0.0, -0.5, 0.0, 0.0])
LAND = Box([-0.5, -0.1, -1.0, -0.1, -math.pi / 6], [0.5, 0.1, 0.0, 0.1, math.pi / 6])  # eq. 7.46
U_BOUNDS = (np.array([-5.0, -5.0]), np.array([15.0, 5.0]))
Q = np.diag([1000.0, 20.0, 500.0, 500.0, 1.0])
R = np.diag([20.0, 20.0])
EPS = 0.3
BAND = np.array([0.0, 0.0, 0.0, 0.05, 0.02])  # around v and th, where the sampled law acts
ERROR_CLIP = np.array([1.0, np.inf, 1.0, np.inf, np.inf])  # the LQR's view of the deviation (no extreme tilts)
GRID = np.linspace(-6.0, 16.0, 881)
OUTSIDE = 3.0 * math.sqrt(SF) + 20.0  # beyond the grid: the prior's range, generously
DRAW_STD = 1.5  # seeds > 0: node values N(0, 1.5^2), ch. 7.5.2's redraw of the wind
SIM_DT, TUBE_DT, HORIZON, T_MAX = 0.001, 0.01, 10.0, 40.0


def node_mean(vals: np.ndarray):
    """g(z): the mean of the case studies' GP (sf = 5, l = 2, sn = 0.01) through ``vals`` at the
    nodes z = -2, 0, ..., 12 (how case_studies.md defines the true winds)."""
    gp = GaussianProcess([LS], SF, SN ** 2).fit(NODES[:, None], vals)
    alpha, zs = gp._alpha.copy(), gp.X[:, 0].copy()

    def g(z: float) -> float:
        return float(SF * np.dot(alpha, np.exp(-0.5 * ((z - zs) / LS) ** 2)))

    return g


def true_wind(seed: int) -> tuple[np.ndarray, callable]:
    """(the eight node values, g(z)): the GP mean through them (seed 0: the thesis's table)."""
    vals = WIND if seed == 0 else np.random.default_rng(1000 + seed).normal(0.0, DRAW_STD, NODES.size)
    return vals, node_mean(vals)


def body_rhs(x: np.ndarray, u: np.ndarray, w: float) -> np.ndarray:
    """Eq. 6.17 at one state (the true plant)."""
    y, hh, z, v, th = x
    c, si = math.cos(th), math.sin(th)
    return np.array([hh * c - v * si, -A_G * si + w * c, hh * si + v * c, u[0] - A_G * c - w * si, u[1]])


def _rk4(rhs, x: np.ndarray, u, g, t: float, h: float) -> np.ndarray:
    """One RK4 step of the true plant under the wind g(t, z) and the input u: an array held over
    the step, or a law u(t, x) evaluated at every stage (continuous feedback)."""
    law = u if callable(u) else (lambda tt, xx: u)
    k1 = rhs(x, law(t, x), g(t, x[2]))
    s = x + 0.5 * h * k1
    k2 = rhs(s, law(t + 0.5 * h, s), g(t + 0.5 * h, s[2]))
    s = x + 0.5 * h * k2
    k3 = rhs(s, law(t + 0.5 * h, s), g(t + 0.5 * h, s[2]))
    s = x + h * k3
    k4 = rhs(s, law(t + h, s), g(t + h, s[2]))
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def run_landing(rta: TrackingRTA, g, rhs, x0: np.ndarray, seed: int, t_max: float,
                u_bounds: tuple[np.ndarray, np.ndarray] | None = None, continuous: bool = False) -> dict:
    """Algorithm 4 / 5 against the true plant ``x' = rhs(x, u, g(t, z))``: the input from
    ``rta.step`` at every 1 ms step, held over the step (zero-order hold) or, with ``continuous``,
    the plan's law evaluated at every RK4 stage; an observation ``g + N(0, sn^2)`` at every
    recomputation. Checked: the distance from the active reference at every step, containment in
    the active tube at its samples, the true wind within 3 sigma of the GP the plan used (the
    premise of the guarantee), inputs within ``u_bounds``; landing when the plan certifies it."""
    noise = np.random.default_rng(seed)
    eps = rta.eps

    def measure(t, x):
        return [g(t, float(x[2])) + SN * noise.normal()]

    x = np.array(x0, dtype=np.float64)
    worst_dev, outside_tube, over_eps, wind_out, u_out, i0 = 0.0, 0, 0, 0, 0, 0
    landed, land_t, in_land, snap = False, None, False, None
    steps = int(round(t_max / SIM_DT))
    per_tube = int(round(rta.dt / SIM_DT))
    path = [x.copy()]
    for i in range(steps):
        t = i * SIM_DT
        before = rta.plan
        u = rta.step(t, x, measure)
        plan = rta.plan
        if plan is not before:
            i0, snap = i, copy.deepcopy(rta.means.parts[0][2])
        xr, _ = plan.tube.reference.at(t)
        dev = float(np.abs(x - xr).max())
        worst_dev = max(worst_dev, dev)
        over_eps += dev > eps
        if u_bounds is not None:
            u_out += bool(np.any(u < u_bounds[0]) or np.any(u > u_bounds[1]))
        if (i - i0) % per_tube == 0:
            k = (i - i0) // per_tube
            outside_tube += bool(np.any(x < plan.tube.lower[k]) or np.any(x > plan.tube.upper[k]))
            mu, sd = snap.predict(np.array([[x[2]]]), t=t if snap.time_decay is not None else None)
            wind_out += not abs(g(t, float(x[2])) - float(mu[0])) <= 3.0 * float(sd[0])
        if plan.t_land is not None and t >= plan.t_land - 1e-12:
            landed, land_t, in_land = True, t, bool(rta.land.contains(x))
            break
        law = (lambda tt, xx, t=t, c=plan.tube.control: c(tt, xx, step_of=t)) if continuous else u
        x = _rk4(rhs, x, law, g, t, SIM_DT)
        if i % 20 == 0:
            path.append(x.copy())
    return {
        "seed": seed, "landed": landed, "landing_time": land_t, "state_in_landing_box": in_land,
        "worst_deviation": worst_dev, "steps_over_eps": int(over_eps), "tube_escapes": int(outside_tube),
        "wind_outside_3_sigma": int(wind_out), "input_outside_bounds": int(u_out),
        "recomputations": [{"t": p.t, "observations": p.observations, "tube_width": p.width, "valid_until": p.t_exit,
                            "t_land": p.t_land, "seconds": p.seconds, "table_seconds": p.table_seconds}
                           for p in rta.plans],
        "_rta": rta, "_path": np.array(path),
    }


def hover_trim(target: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The hover equilibrium at the target's position in a steady wind w: tilt atan(w / g), thrust
    |(g, w)| (the same in body-frame and world-frame states: the velocities are 0)."""
    x = np.asarray(target, dtype=np.float64).copy()
    x[1] = x[3] = 0.0
    x[4] = math.atan2(float(w[0]), A_G)
    return x, np.array([math.hypot(A_G, float(w[0])), 0.0])


def make_rta() -> TrackingRTA:
    model = body_frame_multirotor(A_G)
    gp = GaussianProcess([LS], SF, SN ** 2)
    bounds = GPBounds([gp], ["x2"], [GRID], sqrt_beta=3.0, outside=(-OUTSIDE, OUTSIDE))
    ref = LQRReference(model, TARGET, [A_G, 0.0], Q, R, U_BOUNDS, trim=hover_trim, error_clip=ERROR_CLIP)
    return TrackingRTA(model, bounds, ref, EPS, land=LAND, horizon=HORIZON, dt=TUBE_DT, band=BAND, hold=SIM_DT)


def fly(seed: int, t_max: float = T_MAX) -> dict:
    """One landing: the loop of Algorithm 4 against the true plant; the checks and the plans."""
    _, g = true_wind(seed)
    return run_landing(make_rta(), lambda t, z: g(z), body_rhs, X0, seed, t_max, u_bounds=U_BOUNDS)


def report(runs: list[dict], eps: float) -> dict:
    """Print seed 0's recomputations and the per-seed checks of :func:`run_landing` runs; return
    the totals (landings, steps over eps, tube escapes, wind outside 3 sigma, inputs outside their
    bounds, timings, the runs)."""
    secs = [r["seconds"] for run in runs for r in run["recomputations"]]
    # reference + tube (what the thesis times) without the GP table updates
    ref_tube = [r["seconds"] - r["table_seconds"] for run in runs for r in run["recomputations"]]
    gaps = [b["t"] - a["t"] for run in runs for a, b in zip(run["recomputations"], run["recomputations"][1:])]
    print("seed 0 recomputations (t, observations, tube width, valid until, compute ms):")
    for r in runs[0]["recomputations"]:
        print(f"  t={r['t']:6.3f}  obs={r['observations']:3d}  width={r['tube_width']:.3f}  "
              f"until={r['valid_until']:6.3f}  {1e3 * r['seconds']:.1f} ms")
    print("seed  landed  t_land  max|x-x_r|  >eps  tube escapes  wind outside 3 sd  inputs out  recomputations")
    for run in runs:
        print(f"{run['seed']:4d}  {str(run['landed']):6s}  {run['landing_time'] or float('nan'):6.2f}  "
              f"{run['worst_deviation']:10.4f}  {run['steps_over_eps']:4d}  {run['tube_escapes']:12d}  "
              f"{run['wind_outside_3_sigma']:17d}  {run['input_outside_bounds']:10d}  {len(run['recomputations']):5d}")
    result = {
        "eps": eps, "seeds": len(runs),
        "landed": sum(r["landed"] and r["state_in_landing_box"] for r in runs),
        "steps_over_eps": sum(r["steps_over_eps"] for r in runs),
        "tube_escapes": sum(r["tube_escapes"] for r in runs),
        "wind_outside_3_sigma": sum(r["wind_outside_3_sigma"] for r in runs),
        "input_outside_bounds": sum(r["input_outside_bounds"] for r in runs),
        "worst_deviation": max(r["worst_deviation"] for r in runs),
        "landing_times": [r["landing_time"] for r in runs],
        "recomputation_seconds": {"median": float(np.median(secs)), "worst": float(np.max(secs))},
        "reference_and_tube_seconds": {"median": float(np.median(ref_tube)), "worst": float(np.max(ref_tube))},
        "seconds_between_recomputations": {"median": float(np.median(gaps)) if gaps else None,
                                           "min": float(np.min(gaps)) if gaps else None},
        "runs": [{k: v for k, v in r.items() if not k.startswith("_")} for r in runs],
    }
    print(f"landed {result['landed']}/{len(runs)}; steps over eps {result['steps_over_eps']}; tube escapes "
          f"{result['tube_escapes']}; wind samples outside 3 sigma {result['wind_outside_3_sigma']}; inputs outside "
          f"their bounds {result['input_outside_bounds']}; worst deviation {result['worst_deviation']:.4f} (eps {eps}); "
          f"recomputation median {1e3 * result['recomputation_seconds']['median']:.1f} ms, worst "
          f"{1e3 * result['recomputation_seconds']['worst']:.1f} ms (reference + tube median "
          f"{1e3 * result['reference_and_tube_seconds']['median']:.2f} ms, worst "
          f"{1e3 * result['reference_and_tube_seconds']['worst']:.2f} ms; the rest GP tables); every "
          f"{result['seconds_between_recomputations']['median']:.2f} s (median)")
    return result


def first_kept(flights: Iterable[dict], key: str) -> list[dict]:
    """A study's landings, each's loop object (``key``) dropped as the next finishes but the
    first's (the figure's): kept, their plans would pile up in the study's heap, and the garbage
    collector's passes over that heap would land in later landings' timings."""
    runs: list[dict] = []
    for r in flights:
        if runs:
            r[key] = None
        runs.append(r)
    return runs


def rta_landing_study(out: str | pathlib.Path = "out", plot: bool = True, seeds: int = 20,
                      t_max: float = T_MAX) -> dict:
    """Algorithm 4 landings over ``seeds`` winds; prints the recomputations of seed 0 and the
    per-seed checks, writes Figure 6.2 (seed 0)."""
    start = time.perf_counter()
    runs = first_kept((fly(s, t_max) for s in range(seeds)), "_rta")
    result = report(runs, EPS)
    result["study_seconds"] = time.perf_counter() - start
    if plot:
        _, g = true_wind(0)
        result["figure"] = str(_figure(runs[0], pathlib.Path(out), "rta_landing.png", lambda t, z: g(z),
                                       "Algorithm 4: references (dashed) and controlled-invariant tubes"))
    return result


def _figure(run: dict, out: pathlib.Path, name: str, wind, title: str) -> pathlib.Path:
    """The landing (y, z) with every plan's reference and tube boxes up to its recomputation, and
    the wind with the GP at the last plan."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    rta: TrackingRTA = run["_rta"]
    fig, (a, b) = plt.subplots(2, 1, figsize=(7, 8), gridspec_kw={"height_ratios": [3, 1.3]})
    every = max(1, int(round(0.05 / rta.dt)))  # (a box every 0.05 s, whatever the tube's step)
    for p in rta.plans:
        k = int(round((p.t_exit - p.t) / rta.dt))
        tube, ref = p.tube, p.tube.reference
        for j in range(0, k + 1, every):
            a.add_patch(plt.Rectangle((tube.lower[j, 0], tube.lower[j, 2]), tube.upper[j, 0] - tube.lower[j, 0],
                                      tube.upper[j, 2] - tube.lower[j, 2], fc="none", ec="tab:red", lw=0.4))
        a.plot(ref.x[: k + 1, 0], ref.x[: k + 1, 2], "k--", lw=0.8)
    path = run["_path"]
    a.plot(path[:, 0], path[:, 2], "b", lw=1.2, label="true trajectory")
    a.add_patch(plt.Rectangle((LAND.lower[0], LAND.lower[2]), 1.0, 1.0, fc="tab:green", alpha=0.3, label="landing box"))
    a.set_xlabel("y")
    a.set_ylabel("z")
    a.legend(loc="upper right")
    a.set_title(title)
    zz = np.linspace(-2, 8, 300)
    gp = rta.means.parts[0][2]
    t_last = rta.plans[-1].t
    mu, sd = gp.predict(zz[:, None], t=t_last if gp.time_decay is not None else None)
    b.fill_between(zz, mu - 3 * sd, mu + 3 * sd, color="tab:blue", alpha=0.2)
    b.plot(zz, mu, "b--", label=f"GP mean (t = {t_last:.2f} s)")
    b.plot(zz, [wind(t_last, v) for v in zz], "k", label="true wind")
    b.plot(gp.X[:, 0], gp.y, "k.", label="observations")
    b.set_xlabel("z")
    b.set_ylabel("g(z)")
    b.legend(fontsize=8)
    fig.tight_layout()
    path_out = out / name
    fig.savefig(path_out, dpi=120)
    plt.close(fig)
    return path_out
