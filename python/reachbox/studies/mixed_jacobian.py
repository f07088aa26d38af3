"""Ch. 7.5.1: the first-order disturbance interaction in the mixed-Jacobian tube (Figure 7.1).

``x' = x + u + w`` with the disturbance ``w = g(x) = -x`` known to within 1 (bounds 7.43-7.44),
the reference controller ``u_r = -x_r`` and the feedback ``u = u_r - (x - x_r)``, from the box
[4.75, 5.25] for 2 s. Eq. 7.30 treats ``w`` as an interval bounded over the box; eq. 7.41 writes
the model with ``w = g(x) + d``, ``d in [-1, 1]``, so the mixed Jacobian sees ``dg/dx = -1`` and the
loop ``x' = -x + d`` contracts. The thesis's eq. 7.30 bounds ``w`` over the whole box
(``disturbance="box"``); bounding it over each face (``"face"``, Theorem 5) is shown beside.
"""

from __future__ import annotations

import pathlib
import time

import numpy as np

from ..bounds import ConstantBounds, GridBounds, GridTable
from ..box import Box
from ..montecarlo import closed_loop_escape, disturbance_signals
from ..system import System


def example_742(dt: float = 0.01, steps: int = 200):
    """(reference x_r = 5 e^-t at the samples, u_r = -x_r held per step, the eq. 7.30 model and
    its bounds table over x, the eq. 7.41 model, the true system ``x' = x + u + (-x + d)``)."""
    xr = 5.0 * np.exp(-dt * np.arange(steps + 1))
    ur = -xr[:-1, None]
    grid = np.linspace(-20.0, 20.0, 4001)
    eq730 = System(lambda x, u, w, t: [x[0] + u[0] + w[0]], n=1, m=1, p=1, name="eq_7_42")
    bounds730 = GridBounds([GridTable("x0", grid, -grid - 1.0, -grid + 1.0)])  # eqs. 7.43-7.44
    eq741 = System(lambda x, u, d, t: [x[0] + u[0] + (-x[0] + d[0])], n=1, m=1, p=1, name="eq_7_42_mean")

    def true_f(x, u, d, t):
        return [x[0] + u[0] + (-x[0] + d[0])]

    return xr, ur, eq730, bounds730, eq741, true_f


def mixed_jacobian_example_study(out: str | pathlib.Path = "out", plot: bool = True, count: int = 2000) -> dict:
    dt, steps = 0.01, 200
    xr, ur, eq730, b730, eq741, true_f = example_742(dt, steps)
    box = Box([4.75], [5.25])
    K = np.array([[-1.0]])
    kw = dict(u=ur, dt=dt, steps=steps, embedding="mixed-jacobian", feedback=K, reference=xr[:, None])
    cases = {
        "eq_7_30": (eq730, b730, "box", "eq. 7.30 (w bounded over the box, as the thesis)"),
        "eq_7_30_face": (eq730, b730, "face", "eq. 7.30 with w bounded over each face (Theorem 5)"),
        "eq_7_41": (eq741, ConstantBounds([-1.0], [1.0]), "face", "eq. 7.41 (w = g(x) + d, d in [-1, 1])"),
    }
    tubes, res = {}, {"reference_final": float(xr[-1])}
    sig = lambda k, g: disturbance_signals([-1.0], [1.0], k, steps * 10, g)
    for name, (sys, w, mode, label) in cases.items():
        t0 = time.perf_counter()
        tube = sys.reach(box, w=w, disturbance=mode, **kw)
        ms = 1e3 * (time.perf_counter() - t0)
        mc = closed_loop_escape(tube, true_f, box, m=1, p=1, feedback=K, u=ur, signals=sig, dt=dt, count=count,
                                rng=1, tol=1e-9)
        width = tube.upper[:, 0] - tube.lower[:, 0]
        tubes[name] = tube
        res[name] = {"label": label, "width_at": {f"{t:g}": float(width[int(round(t / dt))]) for t in (0.5, 1.0, 1.5, 2.0)},
                     "width_final": float(width[-1]), "time_ms": ms, "mc_trajectories": mc.count,
                     "mc_escapes": mc.escapes, "mc_worst": mc.worst}
    res["closed_form_width_final"] = {"eq_7_30": 2.5 * np.exp(2.0) - 2.0, "eq_7_41": 2.0 - 1.5 * np.exp(-2.0)}
    res["ratio_7_30_over_7_41"] = res["eq_7_30"]["width_final"] / res["eq_7_41"]["width_final"]
    res["ratio_at_least_5"] = bool(res["ratio_7_30_over_7_41"] >= 5.0)
    res["escapes_total"] = sum(res[c]["mc_escapes"] for c in cases)
    print("ch. 7.5.1 mixed-Jacobian tubes, x' = x + u + w, g(x) = -x, box [4.75, 5.25], 2 s, K = -1")
    print(f"  {'tube':<54} {'w(0.5)':>8} {'w(1)':>8} {'w(1.5)':>8} {'w(2)':>8} {'escapes':>10} {'ms':>6}")
    for c in cases:
        r = res[c]
        wa = r["width_at"]
        print(f"  {r['label']:<54} {wa['0.5']:8.3f} {wa['1']:8.3f} {wa['1.5']:8.3f} {wa['2']:8.3f} "
              f"{r['mc_escapes']:>4} / {r['mc_trajectories']:<5} {r['time_ms']:6.2f}")
    print(f"  width at 2 s, eq. 7.30 / eq. 7.41: {res['ratio_7_30_over_7_41']:.2f} (closed forms "
          f"{res['closed_form_width_final']['eq_7_30']:.3f} and {res['closed_form_width_final']['eq_7_41']:.3f})")
    if plot:
        res["figures"] = [_figure(tubes, xr, dt, pathlib.Path(out), true_f, ur, K)]
    return res


def _figure(tubes: dict, xr: np.ndarray, dt: float, out: pathlib.Path, true_f, ur, K) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..plot import save_figure

    fig, ax = plt.subplots(figsize=(6.5, 4))
    t = dt * np.arange(len(xr))
    for name, color, label in (("eq_7_30", "tab:red", "eq. 7.30 (no first-order interaction)"),
                               ("eq_7_41", "tab:blue", "eq. 7.41 (with it)")):
        tb = tubes[name]
        ax.fill_between(t, tb.lower[:, 0], tb.upper[:, 0], color=color, alpha=0.25, label=label)
    # true closed-loop trajectories from the box's ends with d = -1, 0, 1: u = u_r - (x - x_r(t)),
    # x_r linear on each step, Euler at dt / 20
    fine = 20
    h = dt / fine
    for d in (-1.0, 0.0, 1.0):
        for x0 in (4.75, 5.25):
            x, path = x0, [x0]
            for k in range(len(xr) - 1):
                for j in range(fine):
                    xrt = xr[k] + (xr[k + 1] - xr[k]) * j / fine
                    u = ur[k, 0] + K[0, 0] * (x - xrt)
                    x += h * true_f([x], [u], [d], 0.0)[0]
                path.append(x)
            ax.plot(t, path, color="k", lw=0.5, alpha=0.7)
    ax.plot(t, xr, "k--", lw=1.2, label="reference $x_r$")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("x")
    ax.set_title("Figure 7.1: first-order disturbance interaction")
    ax.legend(loc="upper left", fontsize=8)
    return save_figure(fig, out, "fig_7_1_mixed_jacobian.png")
