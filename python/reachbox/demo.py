"""The README demo: a planar quadrotor (eq. 3.19) climbing and banking in an interval wind.

Computes the RK4 box tube in both disturbance modes, checks it against sampled true trajectories,
prints the final box, the check and the time per tube, and writes ``quadrotor_tube.png``.
"""

from __future__ import annotations

import pathlib
import time

import numpy as np

from .bounds import ConstantBounds
from .box import Box
from .models import planar_quadrotor
from .montecarlo import disturbance_signals, monte_carlo_escape

__all__ = ["run"]


def run(out: str | pathlib.Path = "out", trajectories: int = 2000, show: bool = False) -> dict[str, object]:
    q = planar_quadrotor()
    box = Box.from_center([0, 0, 0, 0, 0, 0], [0.1, 0.1, 0.1, 0.1, 0.05, 0.05])
    steps, dt = 200, 0.01
    t = np.arange(steps) * dt
    u = np.stack([9.81 + 2.0 * np.sin(np.pi * t), 0.8 * np.cos(np.pi * t)], -1)  # climb and bank
    wind = ConstantBounds([-0.5, -0.5], [0.5, 0.5])
    tube = q.reach(box, u=u, w=wind, dt=dt, steps=steps, disturbance="face", substeps=3)
    reps = 50
    t0 = time.perf_counter()
    for _ in range(reps):
        q.reach(box, u=u, w=wind, dt=dt, steps=steps)
    per_tube = (time.perf_counter() - t0) / reps
    mc = monte_carlo_escape(tube, q, box, u=u, dt=dt, count=trajectories, rng=1, tol=1e-9,
                            signals=lambda k, g: disturbance_signals(wind.lower, wind.upper, k, steps * 10, g))
    names = ["y", "vy", "z", "vz", "th", "om"]
    print(f"planar quadrotor, {steps} RK4 steps of {dt} s, wind in [-0.5, 0.5]^2 (Theorem 5 tube)")
    print("final box at t = %.2f s:" % tube.times[-1])
    for i, nm in enumerate(names):
        print(f"  {nm:>2}  [{tube.lower[-1, i]: .6f}, {tube.upper[-1, i]: .6f}]")
    print(f"time per tube: {per_tube * 1e6:.0f} us ({steps} steps, from Python)")
    print(f"Monte Carlo: {mc.count} true trajectories (RK4 at dt/10), {mc.escapes} outside the tube by more "
          f"than {mc.tol:g} (worst gap {mc.worst:.1e}: rounding where the tube is exact)")

    import matplotlib

    if not show:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .plot import draw_trajectories, draw_tube, draw_tube_over_time

    g = np.random.default_rng(2)
    x0 = np.vstack([box.vertices()[::4], box.sample(44, g)])  # 16 vertices and 44 uniform states
    w = disturbance_signals(wind.lower, wind.upper, 60, steps * 10, g)
    tr = q.simulate(x0, u=np.repeat(u, 10, 0), w=w, dt=dt / 10, steps=steps * 10, substeps=2)[:, ::10]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    draw_tube(axes[0], tube, dims=(0, 2), every=10)
    draw_trajectories(axes[0], tr, dims=(0, 2))
    axes[0].set(xlabel="y [m]", ylabel="z [m]", title="tube in (y, z), every 0.1 s")
    draw_tube_over_time(axes[1], tube, 2, trajectories=tr)
    axes[1].set(ylabel="z [m]", title="altitude bounds")
    draw_tube_over_time(axes[2], tube, 4, trajectories=tr)
    axes[2].set(ylabel="theta [rad]", title="roll bounds")
    for ax in axes:
        ax.legend(loc="best", fontsize=8)
    fig.suptitle("reachbox: planar quadrotor (eq. 3.19) in an interval wind, RK4 embedding tube")
    fig.tight_layout()
    path = pathlib.Path(out)
    path.mkdir(parents=True, exist_ok=True)
    png = path / "quadrotor_tube.png"
    fig.savefig(png, dpi=120)
    plt.close(fig)
    print(f"figure: {png}")
    return {"final": tube.final, "per_tube_s": per_tube, "monte_carlo": mc, "figure": str(png)}
