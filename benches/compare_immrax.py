"""Side-by-side benchmark: reachbox vs immrax 0.3.8 (JAX) on the same workloads, in one process.

Run with ``bash benches/run_compare.sh`` (it makes a virtual environment with immrax and this
checkout's wheel, then runs this file). Both sides: float64 (``jax_enable_x64``), compiled / jitted
before timing, the same dt, steps, classic RK4 on the same face-based natural-inclusion embedding
(immrax's ``natemb``; immrax has no classic RK4, so it is written here with ``lax.scan``).
reachbox runs with ``inflate=False`` so both compute the same plain RK4 tube; the inflated
default is timed too.

Workloads:
  W1  kinematic bicycle (eq. 3.9), interval disturbance on v', 100 steps, dt = 0.01
  W2  planar quadrotor (eq. 3.19), interval wind on both accelerations, 100 and 1000 steps
  W3  W2 (100 steps) over a batch of 4096 initial boxes (a uniform partition of one box)
  W4  W2 (100 steps) with a gridded wind bound that depends on z (immrax evaluates the same
      table query, min / max over the grid cells meeting the z interval, inside its jitted field)
  W5  mixed-Jacobian tube of the body-frame multirotor (eq. 6.17) under the feedback u1 = g - 2 v,
      u2 = -2 th, wind in [-0.05, 0.05], 1000 Euler steps of 0.01 (issue 13's workload): reachbox
      `embedding="mixed-jacobian", feedback=K` against immrax's `mjacemb` of the closed-loop field
      (both around the equilibrium reference; the embeddings differ in detail, so the final
      widths are printed instead of a difference of boxes)
plus the floor (tube vs two point rollouts of the same tape) and a 10-300 state traffic chain.

Prints a markdown table; ``--json FILE`` also writes the numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import numpy as np

import reachbox as rb
from reachbox.models import bicycle, body_frame_multirotor, planar_quadrotor, traffic_chain

try:
    import jax

    jax.config.update("jax_enable_x64", True)
    import immrax
    import jax.numpy as jnp
    from jax import lax
except ImportError:  # pragma: no cover - the comparison needs the bench environment
    jax = immrax = None


def median_time(fn, reps: int, inner: int = 1) -> float:
    fn()
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        ts.append((time.perf_counter() - t0) / inner)
    return statistics.median(ts)


def interleaved(fa, fb, reps: int, inner: int = 1, settle: float = 0.0) -> tuple[float, float]:
    """Median times of fa and fb measured alternately (the machine is shared and noisy).
    ``settle`` seconds of idling before each timing let the other side's worker threads (XLA's
    pool, rayon's) go to sleep, so that a multi-threaded call does not share the two cores with
    threads still spinning from the previous call."""
    fa(), fb()
    ta, tb = [], []
    for _ in range(reps):
        for f, acc in ((fa, ta), (fb, tb)):
            if settle:
                time.sleep(settle)
            t0 = time.perf_counter()
            for _ in range(inner):
                f()
            acc.append((time.perf_counter() - t0) / inner)
    return statistics.median(ta), statistics.median(tb)


# ------------------------------------------------------------------ the models on the immrax side

G = 9.81
LR, LF = 3.3, 2.2


if immrax is not None:

    class ImmQuad(immrax.OpenLoopSystem):
        def __init__(self):
            self.evolution = "continuous"
            self.xlen = 6

        def f(self, t, x, u, w):
            y, vy, z, vz, th, om = x
            return jnp.array([vy, -u[0] * jnp.sin(th) + w[0], vz, u[0] * jnp.cos(th) - G + w[1], om, u[1]])

    class ImmBike(immrax.OpenLoopSystem):
        def __init__(self):
            self.evolution = "continuous"
            self.xlen = 4

        def f(self, t, x, u, w):
            X, Y, psi, v = x
            beta = jnp.arctan(LR / (LF + LR) * jnp.tan(u[1]))
            return jnp.array([v * jnp.cos(psi + beta), v * jnp.sin(psi + beta), v / LR * jnp.sin(beta), u[0] + w[0]])

    class ImmClosedLoopMultirotor(immrax.OpenLoopSystem):
        """Eq. 6.17 with u = u0 + K x written into the field (the disturbance is the input)."""

        def __init__(self, u0, K):
            self.evolution = "continuous"
            self.xlen = 5
            self.u0, self.K = jnp.asarray(u0), jnp.asarray(K)

        def f(self, t, x, w):
            y, h, z, v, th = x
            u = self.u0 + self.K @ x
            return jnp.array([h * jnp.cos(th) - v * jnp.sin(th), -G * jnp.sin(th) + w[0] * jnp.cos(th),
                              h * jnp.sin(th) + v * jnp.cos(th), u[0] - G * jnp.cos(th) - w[0] * jnp.sin(th), u[1]])

    def rk4_rollout(emb, dt, wfun):
        """Classic RK4 on immrax's embedding E(t, x_ut, u_interval, w_interval) with lax.scan.
        ``wfun(x_ut)`` returns the disturbance interval for the current box."""

        def E(t, x, u):
            ui = immrax.interval(u, u)
            return emb.E(t, x, ui, wfun(x))

        def step(carry, u):
            x, t = carry
            k1 = E(t, x, u)
            k2 = E(t + dt / 2, x + dt / 2 * k1, u)
            k3 = E(t + dt / 2, x + dt / 2 * k2, u)
            k4 = E(t + dt, x + dt * k3, u)
            xn = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            return (xn, t + dt), xn

        def rollout(x0, U):
            _, xs = lax.scan(step, (x0, 0.0), U)
            return jnp.concatenate([x0[None], xs])

        return rollout


def const_w(lo, hi):
    wi = immrax.interval(jnp.asarray(lo), jnp.asarray(hi))
    return lambda x: wi


def grid_w(z_axis, lo_tables, hi_tables, n, zidx):
    """The reachbox GridTable query in JAX: min / max over the nodes of every cell that meets the
    box's z interval (same semantics, so the boxes agree)."""
    ax = jnp.asarray(z_axis)
    lo_t = jnp.asarray(lo_tables)
    hi_t = jnp.asarray(hi_tables)
    left = jnp.concatenate([ax[:1], ax[:-1]])
    right = jnp.concatenate([ax[1:], ax[-1:]])

    def w(x):
        zl, zh = x[zidx], x[n + zidx]
        mask = (right >= zl) & (left <= zh)
        lo = jnp.min(jnp.where(mask[None], lo_t, jnp.inf), axis=1)
        hi = jnp.max(jnp.where(mask[None], hi_t, -jnp.inf), axis=1)
        return immrax.interval(lo, hi)

    return w


# ------------------------------------------------------------------ workloads

def quad_problem(steps):
    box = rb.Box.from_center(np.zeros(6), [0.1, 0.1, 0.1, 0.1, 0.05, 0.05])
    t = np.arange(steps) * 0.01
    u = np.stack([G + 0.5 * np.sin(t), 0.3 * np.cos(2 * t)], -1)
    return box, u


def bike_problem(steps):
    box = rb.Box.from_center([0.0, 0.0, 0.0, 20.0], [0.5, 0.5, 0.05, 0.0])
    t = np.arange(steps) * 0.01
    u = np.stack([-2.0 - 10 * t, 0.3 * np.sin(3 * t)], -1)
    return box, u


def wind_grid():
    z = np.linspace(-2, 2, 81)
    half = 0.5 * (z[1] - z[0])
    g1, g2 = 0.5 * np.sin(2 * z), 0.3 * np.cos(3 * z) + 0.1 * z
    m = half + 0.05
    return z, np.stack([g1 - m, g2 - m]), np.stack([g1 + m, g2 + m])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=30)
    ap.add_argument("--json", default=None)
    ap.add_argument("--quick", action="store_true", help="fewer repetitions (smoke run)")
    ap.add_argument("--only", default="", help="comma-separated sections to run: W1,W2,W3,W4,W5,floor,scale")
    args = ap.parse_args()
    only = {x.strip() for x in args.only.split(",") if x.strip()}
    want = lambda section: not only or section in only
    reps = 5 if args.quick else args.reps
    rows = []
    results: dict[str, object] = {"machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.processor() or ''}".strip(", ")}
    have_immrax = immrax is not None
    if have_immrax:
        results["versions"] = {"immrax": getattr(immrax, "__version__", "0.3.8"), "jax": jax.__version__}

    def row(name, ours, theirs=None, agree=None, note=""):
        r = {"workload": name, "reachbox_s": ours, "immrax_s": theirs,
             "ratio": (theirs / ours) if theirs else None, "max_abs_diff": agree, "note": note}
        rows.append(r)
        ratio = f"{theirs / ours:.1f}x" if theirs else "-"
        th = f"{theirs * 1e6:.0f} us" if theirs else "-"
        ag = f"{agree:.1e}" if agree is not None else "-"
        print(f"| {name} | {ours * 1e6:.1f} us | {th} | {ratio} | {ag} | {note} |", flush=True)

    print("| workload | reachbox | immrax | immrax / reachbox | max abs diff of boxes | note |")
    print("|---|---|---|---|---|---|")

    q = planar_quadrotor()
    bk = bicycle()
    wq = rb.ConstantBounds([-0.5, -0.5], [0.5, 0.5])
    wb = rb.ConstantBounds([-1.0], [1.0])

    def compare(name, sysm, imm_sys, box, u, w_rb, w_imm, steps, disturbance="face", note=""):
        ours = lambda: sysm.reach(box, u=u, w=w_rb, dt=0.01, steps=steps, inflate=False, disturbance=disturbance)
        tube = ours()
        theirs = agree = None
        if have_immrax:
            emb = immrax.natemb(imm_sys)
            roll = jax.jit(rk4_rollout(emb, 0.01, w_imm))
            x0 = jnp.concatenate([jnp.asarray(box.lower), jnp.asarray(box.upper)])
            U = jnp.asarray(u)
            fi = lambda: roll(x0, U).block_until_ready()
            out = np.asarray(fi())
            n = box.n
            agree = float(max(np.abs(out[:, :n] - tube.lower).max(), np.abs(out[:, n:] - tube.upper).max()))
            t_ours, theirs = interleaved(ours, fi, reps)
        else:
            t_ours = median_time(ours, reps)
        row(name, t_ours, theirs, agree, note)
        t_infl = median_time(lambda: sysm.reach(box, u=u, w=w_rb, dt=0.01, steps=steps, disturbance=disturbance), reps)
        row(name + " (reachbox inflate=True)", t_infl, None, None, "default, error-estimate widening")
        return tube

    box, u = bike_problem(100)
    if want("W1"):
        compare("W1 bicycle, 100 steps", bk, ImmBike() if have_immrax else None, box, u, wb,
            const_w([-1.0], [1.0]) if have_immrax else None, 100)
    for steps in (100, 1000) if want("W2") else ():
        box, u = quad_problem(steps)
        compare(f"W2 quadrotor, {steps} steps", q, ImmQuad() if have_immrax else None, box, u, wq,
                const_w([-0.5, -0.5], [0.5, 0.5]) if have_immrax else None, steps)

    # W3: batch of 4096 boxes
    if want("W3"):
        box, u = quad_problem(100)
        lo, hi = box.partition([4, 4, 4, 4, 4, 4])
        ours = lambda: q.reach_batch(lo, hi, u=u, w=wq, dt=0.01, steps=100, inflate=False)
        tb = ours()
        theirs = agree = None
        if have_immrax:
            emb = immrax.natemb(ImmQuad())
            roll = rk4_rollout(emb, 0.01, const_w([-0.5, -0.5], [0.5, 0.5]))
            vroll = jax.jit(jax.vmap(roll, in_axes=(0, None)))
            X0 = jnp.concatenate([jnp.asarray(lo), jnp.asarray(hi)], axis=1)
            U = jnp.asarray(u)
            fi = lambda: vroll(X0, U).block_until_ready()
            out = np.asarray(fi())
            agree = float(max(np.abs(out[:, :, :6] - tb.lower).max(), np.abs(out[:, :, 6:] - tb.upper).max()))
            t_ours, theirs = interleaved(ours, fi, max(3, reps // 5))
        else:
            t_ours = median_time(ours, max(3, reps // 5))
        row("W3 quadrotor x 4096 boxes, 100 steps", t_ours, theirs, agree,
            f"throughput {4096 / t_ours:,.0f} tubes/s (reachbox)")
        # a control loop reusing its result arrays (XLA reuses its buffers on the other side)
        ours_out = lambda: q.reach_batch(lo, hi, u=u, w=wq, dt=0.01, steps=100, inflate=False, out=tb)
        if have_immrax:
            t_out, theirs_out = interleaved(ours_out, fi, max(3, reps // 5))
        else:
            t_out, theirs_out = median_time(ours_out, max(3, reps // 5)), None
        row("W3, reachbox out= (result arrays reused)", t_out, theirs_out, None,
            f"throughput {4096 / t_out:,.0f} tubes/s (reachbox)")

    # W4: gridded wind depending on z
    if want("W4"):
        z, glo, ghi = wind_grid()
        grid = rb.GridBounds([rb.GridTable("x2", z, glo[0], ghi[0]), rb.GridTable("x2", z, glo[1], ghi[1])])
        box, u = quad_problem(100)
        compare("W4 quadrotor, z-dependent grid wind, 100 steps", q, ImmQuad() if have_immrax else None, box, u, grid,
                grid_w(z, glo, ghi, 6, 2) if have_immrax else None, 100, disturbance="box",
                note="Theorem 1 bounds on both sides")

    # W5: mixed-Jacobian tubes under feedback
    if want("W5"):
        bf = body_frame_multirotor()
        K = np.array([[0.0, 0.0, 0.0, -2.0, 0.0], [0.0, 0.0, 0.0, 0.0, -2.0]])
        box = rb.Box(np.full(5, -0.01), np.full(5, 0.01))
        u0 = np.array([G, 0.0])
        w5 = rb.ConstantBounds([-0.05], [0.05])
        ours = lambda: bf.reach(box, u=u0, w=w5, dt=0.01, steps=1000, method="euler", inflate=False,
                                embedding="mixed-jacobian", feedback=K)
        tube = ours()
        theirs, note = None, f"final width (sum) {float((tube.upper[-1] - tube.lower[-1]).sum()):.4g}"
        if have_immrax:
            emb = immrax.mjacemb(ImmClosedLoopMultirotor(u0, K))
            wi = immrax.interval(jnp.array([-0.05]), jnp.array([0.05]))

            def step(x, _):
                xn = x + 0.01 * emb.E(0.0, x, wi)
                return xn, xn

            roll = jax.jit(lambda x0: jnp.concatenate([x0[None], lax.scan(step, x0, None, length=1000)[1]]))
            x0 = jnp.concatenate([jnp.asarray(box.lower), jnp.asarray(box.upper)])
            fi = lambda: roll(x0).block_until_ready()
            out = np.asarray(fi())
            note += f" (immrax {float((out[-1, 5:] - out[-1, :5]).sum()):.4g})"
            t_ours, theirs = interleaved(ours, fi, max(5, reps // 3))
        else:
            t_ours = median_time(ours, max(5, reps // 3))
        row("W5 body-frame multirotor, mixed-Jacobian tube with feedback, 1000 Euler steps", t_ours, theirs, None, note)

    # Floor: tube vs two point rollouts of the same tape (same steps, one RK4 step per dt)
    floors = (("bicycle", bk, bike_problem(100), [0.0]), ("quadrotor", q, quad_problem(100), [0.0, 0.0]))
    for name, sysm, (box, u), w_pt in floors if want("floor") else ():
        x2 = np.stack([box.lower, box.upper])
        t_tube, t_pts = interleaved(lambda: sysm.reach(box, u=u, w=wq if sysm is q else wb, dt=0.01, steps=100, inflate=False),
                                    lambda: sysm.simulate(x2, u=u, w=w_pt, dt=0.01, steps=100, substeps=1), reps)
        t_infl = median_time(lambda: sysm.reach(box, u=u, w=wq if sysm is q else wb, dt=0.01, steps=100), reps)
        print(f"| floor {name}: tube / two point rollouts | {t_tube * 1e6:.1f} us / {t_pts * 1e6:.1f} us | | "
              f"{t_tube / t_pts:.2f} (inflate: {t_infl / t_pts:.2f}) | | from Python |")
        results[f"floor_{name}"] = {"tube_s": t_tube, "points_s": t_pts, "ratio": t_tube / t_pts,
                                    "ratio_inflate": t_infl / t_pts}

    # Scale: traffic chain, 1000 RK4 steps
    scale = {}
    for n in (10, 30, 100, 300) if want("scale") else ():
        s = traffic_chain(n)
        lo0 = 50.0 + (np.arange(n) % 7)
        b = rb.Box(lo0, lo0 + 5.0)
        w = rb.ConstantBounds([20.0], [30.0])
        t_plain = median_time(lambda: s.reach(b, w=w, dt=0.01, steps=1000, inflate=False), max(3, reps // 5))
        t_infl = median_time(lambda: s.reach(b, w=w, dt=0.01, steps=1000), max(3, reps // 5))
        scale[n] = (t_plain, t_infl)
        print(f"| traffic chain n = {n}, 1000 RK4 steps | {t_plain * 1e3:.2f} ms (inflate {t_infl * 1e3:.2f} ms) | | "
              f"| | {t_plain / n * 1e6:.1f} us per state |")
    results["scale"] = {str(k): {"plain_s": v[0], "inflate_s": v[1]} for k, v in scale.items()}
    results["rows"] = rows
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2)


if __name__ == "__main__":
    main()
