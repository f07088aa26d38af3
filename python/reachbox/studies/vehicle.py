"""Ch. 2.6.1: reachable set of a vehicle whose acceleration suffers an unknown disturbance g(u1)
(an icy road), learned by a GP from observations collected every 0.1 s."""

from __future__ import annotations

import pathlib
import time

import numpy as np

from ..box import Box
from ..gp import GaussianProcess, GPBounds
from ..models import bicycle
from ..montecarlo import monte_carlo_escape
from ..system import System
from ..trace import atan, cos, sin, tan

LR, LF = 3.3, 2.2
DT = 0.01
T_END = 1.6
HALF = np.array([0.5, 0.5, 0.05, 0.0])
X0 = np.array([0.0, 0.0, 0.0, 20.0])


def maneuver(t: np.ndarray) -> np.ndarray:
    """The braking and turning inputs of fig. 2.2 (case_studies.md), steering sign flipped as the
    code does."""
    t = np.asarray(t, dtype=np.float64)
    u1 = np.select([t < 0.5, t < 0.7], [-40 * t - 2, -22 + 20 * (t - 0.5) / 0.2], -2.0)
    u2 = np.select([t < 0.3, t < 0.5, t < 0.7, t < 0.9, t < 1.4, t < 1.6],
                   [0.5 * t / 0.3, 0.5, 0.5 - 0.5 * (t - 0.5) / 0.2, -0.5 * (t - 0.7) / 0.2, -0.5,
                    -0.5 + 0.5 * (t - 1.4) / 0.2], 0.0)
    return np.stack([u1, -u2], -1)


def true_g(a):
    return -0.8 * a


def true_vehicle() -> System:
    """The bicycle with the true disturbance g(u1) = -0.8 u1 inside."""

    def f(x, u, w, t):
        X, Y, psi, v = x
        beta = atan(LR / (LF + LR) * tan(u[1]))
        return [v * cos(psi + beta), v * sin(psi + beta), v / LR * sin(beta), u[0] + true_g(u[0])]

    return System(f, n=4, m=2, name="true_vehicle")


def nominal_vehicle() -> System:
    def f(x, u, w, t):
        X, Y, psi, v = x
        beta = atan(LR / (LF + LR) * tan(u[1]))
        return [v * cos(psi + beta), v * sin(psi + beta), v / LR * sin(beta), u[0]]

    return System(f, n=4, m=2, name="nominal_vehicle")


def vehicle_reach_study(out: str | pathlib.Path = "out", plot: bool = True, trajectories: int = 1000,
                        seed: int = 0) -> dict:
    """Every 0.1 s: observe g at a = u1(t) (noise N(0, 0.1^2)), update the GP (sf = 45, l = 11,
    sn = 0.1, bounds mu +- 3 sigma), rebuild the table, and recompute the tube from the true state
    (known to +-[0.5, 0.5, 0.05, 0]) to the end of the 1.6 s maneuver. Checks each tube against
    ``trajectories`` true trajectories."""
    rng = np.random.default_rng(seed)
    steps_total = int(round(T_END / DT))
    t_grid = np.arange(steps_total) * DT
    U = maneuver(t_grid)
    model, truth, nominal = bicycle(LR, LF), true_vehicle(), nominal_vehicle()
    true_traj = truth.simulate(X0, u=U, dt=DT, steps=steps_total, substeps=10)
    nominal_traj = nominal.simulate(X0, u=U, dt=DT, steps=steps_total, substeps=10)
    gp = GaussianProcess(11.0, 45.0, 0.1**2)
    a_grid = np.linspace(-30.0, 5.0, 351)
    bounds = None
    updates = []
    print("ch. 2.6.1 vehicle on an icy road: reachable set at t = 1.6 s as observations of g(u1) arrive")
    print("   t [s]  obs   final X-Y area [m^2]   update [ms]   escapes", flush=True)
    for k in range(int(round(T_END / 0.1))):
        t_k = 0.1 * k
        i0 = int(round(t_k / DT))
        a = float(U[i0, 0])
        gp.add([[a]], [true_g(a) + 0.1 * rng.normal()])
        t0 = time.perf_counter()
        if bounds is None:
            bounds = GPBounds([gp], ["u0"], [a_grid], sqrt_beta=3.0, monotone=True)
        table = bounds.update()
        box = Box(true_traj[i0] - HALF, true_traj[i0] + HALF)
        tube = model.reach(box, u=U[i0:], w=table, dt=DT, steps=steps_total - i0, t0=t_k)
        elapsed = time.perf_counter() - t0
        mc = monte_carlo_escape(tube, truth, box, u=U[i0:], dt=DT, count=trajectories, rng=seed + k, tol=1e-9)
        fin = tube.final
        updates.append({"t": t_k, "observations": gp.n_observations, "final_area": float(fin.width[0] * fin.width[1]),
                        "final": fin, "seconds": elapsed, "escapes": mc.escapes, "tube": tube})
        u = updates[-1]
        print(f"   {u['t']:.1f}   {u['observations']:3d}   {u['final_area']:18.4f}   {u['seconds'] * 1e3:10.3f}   "
              f"{u['escapes']:d}/{trajectories}", flush=True)  # one row per update: the progress of the run
    res = {"updates": [{k: v for k, v in u.items() if k != "tube"} for u in updates],
           "median_update_s": float(np.median([u["seconds"] for u in updates])),
           "areas_shrink": bool(all(b["final_area"] <= a["final_area"] + 1e-12 for a, b in zip(updates, updates[1:]))),
           "escapes": int(sum(u["escapes"] for u in updates))}
    fin = updates[-1]["final"]
    print("   final box of the last update: " + ", ".join(
        f"{nm} [{a:.3f}, {b:.3f}]" for nm, a, b in zip(("X", "Y", "psi", "v"), fin.lower, fin.upper)))
    print(f"   median update (GP update + table + tube): {res['median_update_s'] * 1e3:.3f} ms "
          f"(thesis: 20 ms in MATLAB, CORA 600 s); areas shrink: {res['areas_shrink']}")
    if plot:
        res["figures"] = _figure(updates, true_traj, nominal_traj, gp, a_grid, pathlib.Path(out))
    return res


def _figure(updates, true_traj, nominal_traj, gp, a_grid, out: pathlib.Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..plot import draw_box, draw_gp, draw_tube, save_figure

    fig, axes = plt.subplots(2, 2, figsize=(12, 8.5))
    for row, k in enumerate((0, 3)):
        ax = axes[row, 0]
        u = updates[k]
        draw_tube(ax, u["tube"], dims=(0, 1), every=10, label="reachable-set over-approximation")
        draw_box(ax, u["final"], (0, 1), edgecolor="tab:red", lw=2, label="final box (t = 1.6 s)")
        ax.plot(true_traj[:, 0], true_traj[:, 1], "k-", lw=1.5, label="true trajectory")
        ax.plot(nominal_traj[:, 0], nominal_traj[:, 1], "k:", lw=1.5, label="undisturbed trajectory")
        ax.set(xlabel="X [m]", ylabel="Y [m]",
               title=f"t = {u['t']:.1f} s, {u['observations']} observation(s): area {u['final_area']:.1f} m$^2$")
        ax.legend(fontsize=7, loc="lower left")
        ax.set_aspect("equal", adjustable="datalim")
    ax = axes[0, 1]
    ax.plot([u["t"] for u in updates], [u["final_area"] for u in updates], "o-")
    ax.set(xlabel="update time [s]", ylabel="final X-Y box area [m$^2$]", yscale="log",
           title="the over-approximation shrinks as observations arrive")
    ax = axes[1, 1]
    draw_gp(ax, gp, a_grid, 3.0, truth=true_g)
    ax.set(xlabel="acceleration input a = u1", ylabel="g(a)", title="learned disturbance, g(a) = -0.8 a")
    ax.legend(fontsize=8)
    return [save_figure(fig, out, "fig_2_3_vehicle_reach.png")]
