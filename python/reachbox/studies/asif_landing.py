"""Ch. 7.5.3: an uncertified landing controller behind the implicit ASIF (Figure 7.4).

The world-frame multirotor (eq. 7.45, x = (y, vy, z, vz, th)) in the ch. 6 wind g(z) of seed s
(:func:`~reachbox.studies.rta_landing.true_wind`: the thesis's wind for seed 0, random node values
for the others) starts at ``X0`` = (0, 0, 5, 0, 0), inside the safety set eq. 7.48, ``h = z - 10
(y^2 - 0.0625) >= 0`` (a funnel onto the pad, 0.25 m wide at the ground). The desired controller
is the code's ``u_des = K x + (9.0, 0)``: the LQR to the pad (Q, R of rta-tv-landing) that ignores
the wind (no trim tilt: the wind pushes it sideways out of the funnel) with too little thrust (it
sinks). :class:`~reachbox.rta.ImplicitASIF` filters it every 0.05 s with validated tubes of the
learned model: the input held over the period, then from its final box the backup (the LQR loop
``u = u_r + K (x - x_r)`` that stops and hovers at the same altitude, halfway towards the funnel's
axis, eq. 7.41 tube with the GP's residual table, -/+ 4 sigma) over 0.5 s must stay inside S. A
GP (sf = 5, l = 2, sn = 0.01) learns the wind from one noisy observation at the start and one
whenever no input is certified.

Checked on the true plant (RK4, 5 ms steps; the held input held over its whole period, the backup
law evaluated at every stage): h(x) >= 0 at every step, the state inside the active certificate's
tube at every control instant (the tube of the certificate in force until then), the certificate's
horizon never exhausted, inputs inside u0 +- 10, the true wind inside the GP's band (counted: the
certificates hold with the band's probability);
landing: the state in the landing box eq. 7.46. The same desired controller without the filter is
flown as the baseline (it leaves S).

Deviations, stated: x0 lies inside S (the thesis's start is not given; the acceptance asks for h >=
0 throughout); 4 sigma instead of 3 (see ``SQRT_BETA``); the filter searches the segment from u_des to the backup input instead of solving
the thesis's QP, and certifies finite horizons (see :mod:`reachbox.rta.asif`).
"""

from __future__ import annotations

import math
import pathlib
import time

import numpy as np

from ..gp import GaussianProcess, GPBounds
from ..models import world_frame_multirotor
from ..rta import ImplicitASIF, LQRReference, ParabolicSafeSet
from .rta_landing import (A_G, ERROR_CLIP, GRID, LAND, LS, OUTSIDE, SF, SN, _rk4, first_kept, hover_trim,
                          true_wind)
from .rta_tv_landing import U0, U_BOUNDS, Q, R, world_rhs

X0 = np.array([0.0, 0.0, 5.0, 0.0, 0.0])
PAD = np.zeros(5)
DES_THRUST = 9.0
PERIOD, SIM_DT, T_MAX = 0.05, 0.005, 20.0
HORIZON = 0.5
#: the GP band the certificates assume (4 sigma: with the thesis's 3 the true wind left the band
#: at 25 control instants in 2 of the 20 winds and the state left its tube there, by up to 1.9 cm)
SQRT_BETA = 4.0
SAFE = ParabolicSafeSet(10.0, 0.0625, (0, 2))
#: how far the backup's hover target lies towards the funnel's axis y = 0 (of the way from y)
CENTRING = 0.5


def hold_position(x: np.ndarray) -> np.ndarray:
    """The backup's target from its start state: stop and hover at the same altitude, ``CENTRING``
    of the way towards the axis of the funnel S (where h is largest at that altitude)."""
    return np.array([(1.0 - CENTRING) * x[0], 0.0, x[2], 0.0, 0.0])


def make_asif(horizon: float = HORIZON, method: str = "validated") -> ImplicitASIF:
    model = world_frame_multirotor(A_G)
    gp = GaussianProcess([LS], SF, SN ** 2)
    bounds = GPBounds([gp], ["x2"], [GRID], sqrt_beta=SQRT_BETA, outside=(-OUTSIDE, OUTSIDE), residual=True)
    backup = LQRReference(model, hold_position(X0), U0, Q, R, U_BOUNDS, reserve=0.25, trim=hover_trim,
                          error_clip=ERROR_CLIP)
    return ImplicitASIF(model, bounds, backup, SAFE, U_BOUNDS, period=PERIOD, horizon=horizon,
                        backup_target=hold_position, method=method)


_DES_GAIN: list[np.ndarray] = []


def desired(x: np.ndarray) -> np.ndarray:
    """The uncertified landing controller ``K x + (9.0, 0)`` (module docs), position errors clipped
    to 1 m as the references' LQR."""
    if not _DES_GAIN:
        _DES_GAIN.append(LQRReference(world_frame_multirotor(A_G), PAD, U0, Q, R, U_BOUNDS, reserve=0.25).K)
    e = np.clip(x - PAD, -ERROR_CLIP, ERROR_CLIP)
    return np.array([DES_THRUST, 0.0]) + _DES_GAIN[0] @ e


def fly(seed: int, t_max: float = T_MAX, filtered: bool = True, method: str = "validated") -> dict:
    """One landing in the wind of ``seed``, behind the filter (its tubes by ``method``, see
    :class:`~reachbox.rta.ImplicitASIF`) or, ``filtered=False``, the desired controller alone (the
    baseline)."""
    _, wind = true_wind(seed)
    g = lambda t, z: wind(z)  # noqa: E731
    noise = np.random.default_rng(seed)
    asif = make_asif(method=method)

    def measure(t, x):
        return [g(t, float(x[2])) + SN * noise.normal()]

    asif.observe(0.0, X0, measure(0.0, X0))
    x = X0.copy()
    per = int(round(PERIOD / SIM_DT))
    h_viol, escapes, u_out, landed, land_t = 0, 0, 0, False, None
    worst_h = float(SAFE.h(x))
    worst_escape = -math.inf  # the largest distance of a state outside its tube (<= 0: inside)
    outside_band = 0
    path = [x.copy()]
    for i in range(int(round(t_max / SIM_DT))):
        t = i * SIM_DT
        if not filtered:
            u_at = desired(x) if i % per == 0 else u_at
        else:
            if i % per == 0:
                c = asif.certificate
                if c is not None and c.t + 1e-12 < t <= c.t_end + 1e-12:
                    # the state inside the tube of the certificate in force until now (its held
                    # period's end box, or its backup tube's box at t: a sample, or the enclosure
                    # of the step around t when the backup's dt is not the period)
                    lo_t, hi_t = c.backup.enclosure_at(t)
                    out = max(float((lo_t - x).max()), float((x - hi_t).max()))
                    escapes += out > 0
                    worst_escape = max(worst_escape, out)
                # the wind against the GP's band here (the certificates assume it inside)
                gp = asif.means.parts[0][2]
                mu, sd = gp.predict(x[None, 2:3])
                outside_band += abs(wind(float(x[2])) - float(mu[0])) > SQRT_BETA * float(sd[0])
                asif.filter(t, x, desired(x), measure)
            c = asif.certificate
            if c is not None and t < c.t + PERIOD - 1e-12:
                u_at = c.u  # the held input over its whole period (the step's last stage too)
            else:
                u_at = asif.control if c is not None else (lambda tt, xx: asif.backup.policy(xx))
        u0 = u_at(t, x) if callable(u_at) else u_at
        u_out += bool(np.any(u0 < U_BOUNDS[0] - 1e-9) or np.any(u0 > U_BOUNDS[1] + 1e-9))
        x = _rk4(world_rhs, x, u_at, g, t, SIM_DT)
        hx = float(SAFE.h(x))
        worst_h = min(worst_h, hx)
        h_viol += hx < 0
        if i % 4 == 0:
            path.append(x.copy())
        if LAND.contains(x):
            landed, land_t = True, (i + 1) * SIM_DT
            break
    path.append(x.copy())
    out = {"seed": seed, "filtered": filtered, "landed": landed, "landing_time": land_t,
           "h_violations": int(h_viol), "min_h": worst_h, "input_outside_bounds": int(u_out), "_path": np.array(path)}
    if not filtered:
        return out
    log = asif.log
    secs = np.array([e["seconds"] for e in log])
    out.update({
        "tube_escapes": int(escapes), "worst_escape": worst_escape, "wind_outside_band": int(outside_band),
        "filter_steps": len(log),
        "modified": sum(e["modified"] for e in log), "backup_used": sum(e["backup"] for e in log),
        "exhausted": sum(e["exhausted"] for e in log), "observations": sum(e["observed"] for e in log) + 1,
        "filter_median_ms": 1e3 * float(np.median(secs)), "filter_worst_ms": 1e3 * float(secs.max()),
        "_asif": asif, "_wind": wind, "_seconds": secs,
    })
    return out


def asif_landing_study(out: str | pathlib.Path = "out", plot: bool = True, seeds: int = 20,
                       t_max: float = T_MAX) -> dict:
    """Filtered landings over ``seeds`` winds (and the unfiltered baseline); prints the per-seed
    checks, writes Figure 7.4 (seed 0)."""
    start = time.perf_counter()
    runs = first_kept((fly(s, t_max) for s in range(seeds)), "_asif")
    base = [fly(s, t_max, filtered=False) for s in range(seeds)]
    # the same landings behind the filter with RK4 tubes (the thesis's kind: estimates, not proofs
    # between samples), for its speed beside the validated default's
    fast = first_kept((fly(s, t_max, method="rk4") for s in range(seeds)), "_asif")
    total = lambda key: sum(r[key] for r in runs)  # noqa: E731
    result = {
        "seeds": seeds,
        "landed": total("landed"),
        "h_violations": total("h_violations"),
        "tube_escapes": total("tube_escapes"),
        "worst_escape": max(r["worst_escape"] for r in runs),
        "wind_outside_band": total("wind_outside_band"),
        "sqrt_beta": SQRT_BETA,
        "exhausted": total("exhausted"),
        "input_outside_bounds": total("input_outside_bounds"),
        "filter_steps": total("filter_steps"),
        "modified": total("modified"),
        "backup_used": total("backup_used"),
        "observations": total("observations"),
        "min_h": min(r["min_h"] for r in runs),
        "landing_time_median": float(np.median([r["landing_time"] for r in runs if r["landed"]] or [math.nan])),
        "filter_median_ms": float(np.median(np.concatenate([r["_seconds"] for r in runs])) * 1e3),
        # (the thesis's ~10 ms is an average)
        "filter_mean_ms": float(np.mean(np.concatenate([r["_seconds"] for r in runs])) * 1e3),
        "filter_worst_ms": max(r["filter_worst_ms"] for r in runs),
        "thesis_filter_ms": 10.0,
        "rk4": {k: sum(r[k] for r in fast) for k in ("landed", "h_violations", "tube_escapes", "exhausted",
                                                      "modified", "backup_used", "filter_steps")}
        | {"worst_escape": max(r["worst_escape"] for r in fast), "min_h": min(r["min_h"] for r in fast),
           "filter_median_ms": float(np.median(np.concatenate([r["_seconds"] for r in fast])) * 1e3),
           "filter_mean_ms": float(np.mean(np.concatenate([r["_seconds"] for r in fast])) * 1e3),
           "filter_worst_ms": max(r["filter_worst_ms"] for r in fast)},
        "unfiltered": {"seeds_leaving_S": sum(r["h_violations"] > 0 for r in base),
                       "h_violations": sum(r["h_violations"] for r in base), "min_h": min(r["min_h"] for r in base),
                       "landed": sum(r["landed"] for r in base)},
        "runs": [{k: v for k, v in r.items() if not k.startswith("_")} for r in runs],
    }
    for r in runs:
        print(f"seed {r['seed']:2d}: landed {r['landed']} at {r['landing_time']:.2f} s, min h {r['min_h']:.3f}, "
              f"h < 0 {r['h_violations']}, outside tube {r['tube_escapes']}, wind outside the band "
              f"{r['wind_outside_band']}, exhausted {r['exhausted']}, "
              f"modified {r['modified']} / {r['filter_steps']}, backup {r['backup_used']}, "
              f"observations {r['observations']}, filter median {r['filter_median_ms']:.1f} ms "
              f"(worst {r['filter_worst_ms']:.1f})" if r["landed"] else f"seed {r['seed']:2d}: not landed, {r}")
    u = result["unfiltered"]
    print(f"filtered: {result['landed']} / {seeds} landed, h < 0 at {result['h_violations']} steps, "
          f"{result['tube_escapes']} control instants outside the tube in force (worst by "
          f"{max(result['worst_escape'], 0.0):.2g}), the wind outside the GP's {SQRT_BETA:g} sigma at "
          f"{result['wind_outside_band']}, {result['exhausted']} exhausted certificates, "
          f"min h {result['min_h']:.3f}; input modified at {result['modified']} of {result['filter_steps']} filter "
          f"steps, backup followed at {result['backup_used']}; filter median {result['filter_median_ms']:.2f} ms, "
          f"mean {result['filter_mean_ms']:.2f} ms, worst {result['filter_worst_ms']:.1f} ms "
          f"(thesis ~10 ms on average)")
    f = result["rk4"]
    print(f"with RK4 tubes (method='rk4'): {f['landed']} / {seeds} landed, h < 0 at {f['h_violations']} steps, "
          f"{f['tube_escapes']} control instants outside the tube in force, {f['exhausted']} exhausted, min h "
          f"{f['min_h']:.3f}; modified at {f['modified']} of {f['filter_steps']}, backup at {f['backup_used']}; "
          f"filter median {f['filter_median_ms']:.2f} ms, mean {f['filter_mean_ms']:.2f} ms, "
          f"worst {f['filter_worst_ms']:.1f} ms")
    print(f"unfiltered desired controller: {u['seeds_leaving_S']} / {seeds} seeds leave S (min h {u['min_h']:.2f}), "
          f"{u['landed']} land")
    result["study_seconds"] = time.perf_counter() - start
    if plot:
        result["figure"] = str(_figure(runs[0], base[0], pathlib.Path(out)))
    return result


def _figure(run: dict, base: dict, out: pathlib.Path) -> pathlib.Path:
    """Figure 7.4: S, the filtered and unfiltered paths with the backup tubes of every 10th
    certificate, and the wind with the GP at the end."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    asif: ImplicitASIF = run["_asif"]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 5), gridspec_kw={"width_ratios": [1.4, 1]})
    ys = np.linspace(-1.0, 1.0, 200)
    a.fill_between(ys, 10 * (ys ** 2 - 0.0625), 6.0, color="tab:green", alpha=0.15, label="safety set S (eq. 7.48)")
    shown = [e for e in asif.history[::10]]
    for c in shown:
        lo, hi = c.backup.step_lower, c.backup.step_upper
        for j in range(0, lo.shape[0], 2):
            a.add_patch(plt.Rectangle((lo[j, 0], lo[j, 2]), hi[j, 0] - lo[j, 0], hi[j, 2] - lo[j, 2],
                                      fc="none", ec="tab:red", lw=0.4))
        a.plot(c.backup.reference.x[:, 0], c.backup.reference.x[:, 2], "b-", lw=0.5)
    p, q = run["_path"], base["_path"]
    a.plot(q[:, 0], q[:, 2], color="0.5", ls="--", lw=1.0, label="desired controller alone")
    a.plot(p[:, 0], p[:, 2], "k-", lw=1.4, label="filtered (true plant)")
    a.plot([], [], "tab:red", lw=0.6, label="backup tubes (every 10th certificate)")
    a.set_xlim(-1.0, 1.0)
    a.set_ylim(-0.7, 5.5)
    a.set_xlabel("y [m]")
    a.set_ylabel("z [m]")
    a.set_title(f"implicit ASIF, seed {run['seed']}: landed at {run['landing_time']:.2f} s, min h {run['min_h']:.2f}")
    a.legend(loc="upper right", fontsize=8)
    zz = np.linspace(-1.0, 6.0, 300)
    gp = asif.means.parts[0][2]
    mu, sd = gp.predict(zz[:, None])
    b.fill_between(zz, mu - SQRT_BETA * sd, mu + SQRT_BETA * sd, color="tab:blue", alpha=0.2,
                   label=f"GP mean -/+ {SQRT_BETA:g} sigma (the certificates' band)")
    b.plot(zz, mu, "b--", label="GP mean")
    b.plot(zz, [run["_wind"](v) for v in zz], "k", label="true wind")
    b.plot(gp.X[:, 0], gp.y, "k.", label="observations")
    b.set_xlabel("z")
    b.set_ylabel("g(z)")
    b.set_ylim(-15, 15)
    b.legend(fontsize=8)
    fig.tight_layout()
    path = out / "asif_landing.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
