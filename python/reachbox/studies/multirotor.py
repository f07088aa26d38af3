"""Ch. 2.6.3: a planar multirotor explores an unknown wind field inside invariant safety sets.

The model (eq. 2.83, unit mass and inertia): ``y'' = -tau sin(th) + g1(y)``,
``z'' = tau cos(th) - a_g + g2(z)``, ``th' = u2``, with unknown winds g1(y), g2(z). Feedback
linearization with dynamic extension (the thrust tau becomes a state, its rate zeta an input)
turns each axis into a triple integrator whose nominal acceleration ``a_y = -tau sin th``,
``a_z = tau cos th - a_g`` is a state (``xi = (y, v_y, a_y, z, v_z, a_z)``):

    y' = v_y,   v_y' = a_y + g1(y),   a_y' = v1        (and the same for z with g2(z))

with ``(zeta, u2) = M(th, tau)^-1 v`` (det M = tau: exact while tau > 0). The safety controller
is PD to the origin, ``v = K xi`` with K = [-100, -68, -17]; the operational controller is PID to
a target (integral gain -40), saturated by ``sat(v) = 100 atan(0.01 v)``. The eigenvector
transformation ``xi = T z`` (real Jordan form of ``A + B K``) makes each axis's linear part
``diag(l1, [[a, b], [-b, a]])``; in z the safety loop is

    z' = Lam z + T^-1 e2 g(y) + T^-1 e3 h(K T z),    y = T[0] . z,

with g bounded by GP tables over the linear output y (``rb.LinearCoord``). ``h`` is 0 for the
thesis's linear safety controller (the default); with ``saturated=True`` the safety controller is
``sat(K xi)`` and ``h = sat(v) - v`` is bounded exactly by a table over the output ``K T z``. The
safety set is a cube ``c +- r`` in z around the equilibrium for the GP means, grown until
Theorem 6 (bounds over each face) or Theorem 3 (bounds over the box) fails or its (y, z)
projection meets an obstacle. Each round the vehicle flies (operational controller, with a
runtime-assurance switch to the safety controller) towards the corners of the set's (y, z)
rectangle shrunk to 0.85x, observes the wind where it gets to, and the sets are recomputed.

Two things the thesis leaves implicit, measured by the study: the sets are for the linearized
system, which the multirotor realises only while the thrust ``tau = |(a_y, a_z + a_g)|`` stays
positive (the cube of several metres contains ``tau = 0``; the flights report the least thrust
they needed); and with the saturated safety controller far smaller cubes are invariant (the study
prints them), since ``sat(v)`` is 20 % below ``v`` already at ``|v| = 100``, a 1 m offset.
"""

from __future__ import annotations

import pathlib
import time
from dataclasses import dataclass

import numpy as np

from ..bounds import GridBounds, GridTable, LinearCoord
from ..box import Box
from ..gp import GaussianProcess, GPBounds
from ..invariance import is_forward_invariant, largest_invariant_box, project_box
from ..system import System

A_G = 9.8
K = np.array([-100.0, -68.0, -17.0])
K_I = -40.0
SAT = 100.0
OBSTACLES = (Box([6.0, 0.0], [7.0, 6.0]), Box([-10.0, 6.0], [10.0, 7.0]))
ROUNDS = 20
SQRT_BETA = 2.0
SHRINK = 0.85
NOISE = 0.1


def sat(v):
    """The input saturation ``100 atan(0.01 v)``."""
    return SAT * np.arctan(v / SAT)


def true_winds() -> tuple[GaussianProcess, GaussianProcess]:
    """The true winds: GP means (sf = 30, l = 5, sn = 0.1) through the case study's points."""
    g1 = GaussianProcess(5.0, 30.0, 0.1**2).fit([[-10.0], [0.0], [10.0]], [-5.0, -5.0, -6.0])
    g2 = GaussianProcess(5.0, 30.0, 0.1**2).fit([[-10.0], [0.0], [10.0]], [0.0, 5.0, 6.0])
    return g1, g2


def _wind(gp: GaussianProcess):
    return lambda s: gp.predict(np.asarray(s, dtype=np.float64).reshape(-1, 1), return_std=False).reshape(np.shape(s))


@dataclass(frozen=True)
class Transform:
    """The real Jordan form of one axis's closed loop ``A + B K``: ``xi = T z``, ``z' = Lam z``."""

    T: np.ndarray
    Tinv: np.ndarray
    Lam: np.ndarray

    @classmethod
    def of(cls, k: np.ndarray, normalization: str = "unit") -> "Transform":
        """Columns: the real eigenvector and the real / imaginary parts of the complex one. Their
        scale (and the complex one's phase) is free and decides which cubes ``c +- r`` exist:

        * ``"unit"``: unit-norm eigenvectors as ``numpy.linalg.eig`` (and MATLAB's ``eig``)
          return them; the thesis's cube.
        * ``"balanced"``: scales and phase such that the wind input ``T^-1 e2`` moves every face
          of the unit cube by that face's decay rate (``|l1|`` for the real mode, ``|a| - |b|``
          for the rotating pair), so the cube meets the wind's push equally on all faces.
        """
        if normalization not in ("unit", "balanced"):
            raise ValueError(f"normalization must be 'unit' or 'balanced', got {normalization!r}")
        A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], list(k)])
        ev, V = np.linalg.eig(A)
        real = int(np.argmin(np.abs(ev.imag)))
        cplx = int(np.argmax(ev.imag))  # the eigenvalue a + ib with b > 0
        l1, a, b = ev[real].real, ev[cplx].real, ev[cplx].imag
        if not (l1 < 0 and a < 0 and abs(b) < abs(a)):
            raise ValueError("the gains must give l1 < 0 and a complex pair with |b| < |a| (else no cube is invariant)")
        vr, vc = np.real(V[:, real]), V[:, cplx]
        T = np.column_stack([vr / np.linalg.norm(vr), *(lambda v: (v.real, v.imag))(vc / np.linalg.norm(vc))])
        if normalization == "balanced":
            d = np.linalg.solve(T, np.array([0.0, 1.0, 0.0]))  # the wind's direction in z
            phi = np.arctan2(d[2], d[1]) - np.pi / 4  # rotate the pair so both get |d| / sqrt 2
            c_, s_ = np.cos(phi), np.sin(phi)
            T[:, 1:] = T[:, 1:] @ np.array([[c_, -s_], [s_, c_]])
            d = np.linalg.solve(T, np.array([0.0, 1.0, 0.0]))
            T = T * np.array([abs(d[0]) / abs(l1), abs(d[1]) / (abs(a) - abs(b)), abs(d[2]) / (abs(a) - abs(b))])
        Lam = np.array([[l1, 0.0, 0.0], [0.0, a, b], [0.0, -b, a]])
        Tinv = np.linalg.inv(T)
        assert np.allclose(Tinv @ A @ T, Lam, atol=1e-9 * np.abs(Lam).max())
        return cls(T, Tinv, Lam)

    def full(self) -> tuple[np.ndarray, np.ndarray]:
        """The 6-state (y axis, z axis) block-diagonal T and T^-1."""
        Z = np.zeros((3, 3))
        return np.block([[self.T, Z], [Z, self.T]]), np.block([[self.Tinv, Z], [Z, self.Tinv]])


def closed_loop(tr: Transform) -> System:
    """The safety closed loop in eigen-coordinates z = (z_y, z_z); disturbances
    ``w = (g1(y), g2(z), h(v_y), h(v_z))``."""
    L, Ti = tr.Lam, tr.Tinv

    def f(z, u, w, t):
        out = []
        for ax in range(2):
            zb = z[3 * ax:3 * ax + 3]
            g, h = w[ax], w[2 + ax]
            for i in range(3):
                lin = sum(L[i, j] * zb[j] for j in range(3) if L[i, j] != 0.0)
                out.append(lin + Ti[i, 1] * g + Ti[i, 2] * h)
        return out

    return System(f, n=6, p=4, name="multirotor_safety_loop")


def outputs(tr: Transform) -> dict[str, np.ndarray]:
    """Rows of the linear outputs in z: positions y, z and the controller's raw inputs v = K T z."""
    T6, _ = tr.full()
    kt = np.concatenate([K @ tr.T, np.zeros(3)])
    return {"y": T6[0], "z": T6[3], "v_y": kt, "v_z": np.roll(kt, 3)}


def saturation_table(coord: LinearCoord, vmax: float = 4000.0, nodes: int = 8001) -> GridTable:
    """Bounds of ``h(v) = sat(v) - v`` over ``v = coord(z)``: h is decreasing, so a cell's corner
    values are its exact range; the margin covers the rounding of the node values."""
    v = np.linspace(-vmax, vmax, nodes)
    h = sat(v) - v
    m = 1e-12 * (1.0 + np.abs(v))
    return GridTable(coord, v, h - m, h + m)


class Explorer:
    """The learning GPs, their bounds, and the invariant-set search. ``saturated``: the safety
    controller is ``sat(K xi)`` (certified through the residual table) instead of ``K xi``."""

    def __init__(self, tr: Transform, grid: np.ndarray, saturated: bool = False) -> None:
        self.tr, self.saturated = tr, saturated
        self.sys = closed_loop(tr)
        out = outputs(tr)
        self.C = np.vstack([out["y"], out["z"]])
        self.gps = [GaussianProcess(8.0, 60.0, 0.1**2), GaussianProcess(8.0, 60.0, 0.1**2)]
        self.grid = grid
        self.gpb = GPBounds(self.gps, [LinearCoord(out["y"]), LinearCoord(out["z"])], [grid, grid],
                            sqrt_beta=SQRT_BETA, monotone=True)
        # h = sat(v) - v is exactly 0 for the linear safety controller
        self.sat_tables = ([saturation_table(LinearCoord(out["v_y"])), saturation_table(LinearCoord(out["v_z"]))]
                           if saturated else [(0.0, 0.0), (0.0, 0.0)])
        self.bounds: GridBounds | None = None

    def observe(self, y: float, z: float, g1: float, g2: float) -> None:
        self.gps[0].add([[y]], [g1])
        self.gps[1].add([[z]], [g2])

    def update_bounds(self) -> GridBounds:
        gpb = self.gpb.update()
        self.bounds = GridBounds(list(gpb.components) + self.sat_tables)
        return self.bounds

    def bounds_hold(self, winds, rect: Box, samples: int = 801) -> bool:
        """Do the true winds lie inside the current tables over the (y, z) rectangle? (The sets
        are invariant with the probability that this holds.)"""
        ok = True
        for k in range(2):
            s = np.linspace(rect.lower[k], rect.upper[k], samples)
            z = np.linalg.lstsq(self.C[k:k + 1], s[None], rcond=None)[0].T  # states with output s
            lo, hi = self.bounds.query(z, z)
            g = winds[k](s)
            ok &= bool(np.all(lo[:, k] <= g) and np.all(g <= hi[:, k]))
        return ok

    def center(self) -> np.ndarray:
        """z of the equilibrium for the GP means: v_* = 0, a_* = -mu(p_*), p_* = 0.17 mu(p_*)."""
        xi = []
        for gp in self.gps:
            p = 0.0
            for _ in range(100):
                mu = float(gp.predict([[p]], return_std=False)[0])
                p_new = K[2] / -K[0] * -mu
                if abs(p_new - p) < 1e-13:
                    break
                p = p_new
            xi.append([p, 0.0, -mu])
        _, T6i = self.tr.full()
        return T6i @ np.concatenate(xi)

    def safety_set(self, mode: str, scale_max: float = 40.0) -> tuple[Box | None, float, float]:
        """The largest invariant hypercube meeting no obstacle; returns (box, r, seconds)."""
        t0 = time.perf_counter()
        box, r = largest_invariant_box(self.sys, self.center(), np.ones(6), self.bounds, disturbance=mode,
                                       obstacles=OBSTACLES, output=self.C, scale_max=scale_max)
        return box, r, time.perf_counter() - t0

    def blocked_set(self, mode: str, r_safe: float, scale_max: float = 40.0, samples: int = 200) -> Box | None:
        """The smallest invariant cube larger than the safety set that meets an obstacle (the
        thesis's dashed set), or None when every larger cube on the scan fails invariance."""
        c = self.center()
        for s in np.geomspace(max(r_safe, 1e-3) * 1.0001, scale_max, samples):
            b = Box(c - s, c + s)
            if not any(project_box(b, self.C).intersects(o) for o in OBSTACLES):
                continue
            try:
                if is_forward_invariant(self.sys, b, self.bounds, disturbance=mode):
                    return b
            except ValueError:  # the cube left the bounds' grid
                return None
        return None


def _rk4(rhs, x, dt):
    k1 = rhs(x)
    k2 = rhs(x + 0.5 * dt * k1)
    k3 = rhs(x + 0.5 * dt * k2)
    k4 = rhs(x + dt * k3)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def _rk4_path(rhs, x0: np.ndarray, seconds: float, dt: float) -> np.ndarray:
    """The states at every step of fixed-step RK4 from x0, stacked on a new first axis."""
    x = np.array(x0, dtype=np.float64)
    out = [x.copy()]
    for _ in range(int(round(seconds / dt))):
        x = _rk4(rhs, x, dt)
        out.append(x.copy())
    return np.array(out)


def _triple_integrators(x: np.ndarray, winds, v: np.ndarray) -> np.ndarray:
    """xi' for xi = (y, vy, a_y, z, vz, a_z) (last axis) and jerks v (..., 2)."""
    d = np.empty_like(x)
    for ax in range(2):
        d[..., 3 * ax] = x[..., 3 * ax + 1]
        d[..., 3 * ax + 1] = x[..., 3 * ax + 2] + winds[ax](x[..., 3 * ax])
        d[..., 3 * ax + 2] = v[..., ax]
    return d


def safety_input(xi: np.ndarray, saturated: bool = False) -> np.ndarray:
    """The safety controller: PD to the origin, ``v = K xi`` per axis (saturated if asked)."""
    v = np.stack([xi[..., :3] @ K, xi[..., 3:6] @ K], -1)
    return sat(v) if saturated else v


def fly(xi0: np.ndarray, target: tuple[float, float], winds, tr: Transform, rta_box: Box | None,
        seconds: float = 3.0, dt: float = 0.005, margin_frac: float = 0.02, saturated: bool = False) -> np.ndarray:
    """One exploration leg of the feedback-linearized vehicle, RK4 with continuous control laws.
    The operational controller is PID to ``target`` (saturated). With ``rta_box`` a runtime
    assurance switch takes each step with it only if the step ends inside the box shrunk by
    ``margin_frac`` of its half width (in z = T^-1 xi), else with the safety controller, for which
    the box is invariant. Returns rows ``(xi (6), integrals (2), safety steps so far)``."""
    _, T6i = tr.full()
    tgt = np.array([target[0], 0.0, 0.0, target[1], 0.0, 0.0])
    if rta_box is not None:
        shrink = margin_frac * 0.5 * rta_box.width
        lo_in, hi_in = rta_box.lower + shrink, rta_box.upper - shrink

    def operational(s):
        e = s[:6] - tgt
        v = sat(np.array([K @ e[:3] + K_I * s[6], K @ e[3:] + K_I * s[7]]))
        return np.concatenate([_triple_integrators(s[:6], winds, v), [e[0], e[3], 0.0]])

    def safety(s):
        return np.concatenate([_triple_integrators(s[:6], winds, safety_input(s[:6], saturated)), [0.0, 0.0, 0.0]])

    s = np.concatenate([np.asarray(xi0, dtype=np.float64), [0.0, 0.0, 0.0]])
    path = [s.copy()]
    for _ in range(int(round(seconds / dt))):
        nxt = _rk4(operational, s, dt)
        if rta_box is not None:
            zn = T6i @ nxt[:6]
            if np.any(zn < lo_in) or np.any(zn > hi_in):
                nxt = _rk4(safety, s, dt)  # integrals frozen: no wind-up while it acts
                nxt[8] = s[8] + 1
        s = nxt
        path.append(s.copy())
    return np.array(path)


def thrust(xi: np.ndarray) -> np.ndarray:
    """The thrust tau = |(a_y, a_z + a_g)| the feedback linearization needs at xi (..., 6); the
    linearization is singular where it reaches 0."""
    return np.hypot(xi[..., 2], xi[..., 5] + A_G)


def equilibrium_xi(winds) -> np.ndarray:
    """xi at rest under the safety controller in the winds: p = 0.17 g(p), v = 0, a = -g(p)."""
    xi = []
    for g in winds:
        q = 0.0
        for _ in range(200):
            q = K[2] / K[0] * float(g(q))
        xi += [q, 0.0, -float(g(q))]
    return np.array(xi)


def physical_state(xi: np.ndarray) -> np.ndarray:
    """(y, vy, z, vz, th, tau) of the multirotor (eq. 2.83 with the thrust as a state) at xi."""
    tau = thrust(xi)
    th = np.arctan2(-xi[..., 2], xi[..., 5] + A_G)
    return np.stack([xi[..., 0], xi[..., 1], xi[..., 3], xi[..., 4], th, tau], -1)


def xi_of_states(s: np.ndarray) -> np.ndarray:
    """The linearizing coordinates xi = (y, vy, a_y, z, vz, a_z) of physical states (..., >= 6)."""
    y, vy, z, vz, th, tau = (s[..., i] for i in range(6))
    return np.stack([y, vy, -tau * np.sin(th), z, vz, tau * np.cos(th) - A_G], -1)


def simulate_physical(s0: np.ndarray, winds, seconds: float, dt: float = 0.005, saturated: bool = False) -> np.ndarray:
    """The multirotor itself (eq. 2.83, states (y, vy, z, vz, th, tau), inputs zeta = tau' and
    u2 = th') under the safety controller through the linearizing feedback
    ``(zeta, u2) = M(th, tau)^-1 v`` (det M = tau), by RK4."""

    def rhs(s):
        y, vy, z, vz, th, tau = s
        v = safety_input(xi_of_states(s), saturated)
        zeta = -np.sin(th) * v[0] + np.cos(th) * v[1]
        u2 = (-np.cos(th) * v[0] - np.sin(th) * v[1]) / tau
        return np.array([vy, -tau * np.sin(th) + winds[0](y), vz, tau * np.cos(th) - A_G + winds[1](z), u2, zeta])

    return _rk4_path(rhs, s0, seconds, dt)


def simulate_safety_loop(xi0: np.ndarray, winds, seconds: float, dt: float = 0.005,
                         saturated: bool = False) -> np.ndarray:
    """Batched RK4 of the feedback-linearized safety loop: xi0 (B, 6) -> (steps + 1, B, 6)."""
    return _rk4_path(lambda x: _triple_integrators(x, winds, safety_input(x, saturated)), xi0, seconds, dt)


def multirotor_explore_study(out: str | pathlib.Path = "out", plot: bool = True, rounds: int = ROUNDS,
                             seed: int = 0, leg_seconds: float = 3.0, saturated: bool = False,
                             normalization: str = "unit") -> dict:
    """Twenty rounds of: Theorem 6 and Theorem 3 safety sets from the current GP bounds, then a
    flight to the four corners of the Theorem 6 set's (y, z) rectangle shrunk to 0.85x with one
    noisy wind observation at each.

    The defaults are the thesis's computation: the cube in unit-norm eigen-coordinates and the
    safety controller ``K xi`` unsaturated (its sets reach several metres, where
    ``100 atan(0.01 v)`` would be far from ``v``; every simulation here then uses that safety
    controller, so the certificate and the truth agree). ``saturated=True`` certifies the
    saturated safety controller ``sat(K xi)`` instead (exactly, through the residual table); the
    study always reports what that gives with the final bounds."""
    rng = np.random.default_rng(seed)
    tr = Transform.of(K, normalization)
    T6, T6i = tr.full()
    w1, w2 = true_winds()
    winds = (_wind(w1), _wind(w2))
    ex = Explorer(tr, np.linspace(-40.0, 40.0, 1601), saturated=saturated)
    for p in (-1.0, 0.0, 1.0):  # observations near the start
        ex.observe(p, p, float(winds[0](p)) + NOISE * rng.normal(), float(winds[1](p)) + NOISE * rng.normal())
    xi = equilibrium_xi(winds)
    min_thrust = float(thrust(xi))
    print("ch. 2.6.3 planar multirotor exploring a wind field: invariant safety sets (cube c +- r in the "
          f"{normalization} eigen-coordinates, safety controller {'sat(K xi)' if saturated else 'K xi'})")
    print("  round  obs   r (Thm 6)  r (Thm 3)   Thm 6 set in (y, z)                    t6 [ms]  t3 [ms]  flight",
          flush=True)
    history = []
    for k in range(rounds + 1):
        ex.update_bounds()
        b6, r6, t6 = ex.safety_set("face")
        b3, r3, t3 = ex.safety_set("box")
        if b6 is None:
            raise RuntimeError(f"round {k}: no invariant safety set found")
        rect6 = project_box(b6, ex.C)
        rect3 = project_box(b3, ex.C) if b3 is not None else None
        blocked = ex.blocked_set("face", r6)
        row = {"round": k, "observations": ex.gps[0].n_observations, "r6": r6, "r3": r3, "box6": b6, "box3": b3,
               "rect6": rect6, "rect3": rect3, "blocked6": None if blocked is None else project_box(blocked, ex.C),
               "seconds6": t6, "seconds3": t3, "bounds": ex.bounds, "bounds_hold": ex.bounds_hold(winds, rect6)}
        if k == rounds:
            history.append(row)
            print(f"  {k:5d}  {row['observations']:3d}   {r6:9.4f}  {r3:9.4f}   {_fmt(rect6):38s} "
                  f"{t6 * 1e3:7.1f}  {t3 * 1e3:7.1f}", flush=True)
            break
        c, hw = rect6.center, 0.5 * rect6.width * SHRINK
        targets = [(c[0] + sy * hw[0], c[1] + sz * hw[1]) for sy in (-1, 1) for sz in (-1, 1)]
        paths, inside, switched = [], True, 0
        for tgt in targets:
            path = fly(xi, tgt, winds, tr, b6, seconds=leg_seconds, saturated=saturated)
            zs = path[:, :6] @ T6i.T
            inside &= bool(np.all(zs >= b6.lower - 1e-9) and np.all(zs <= b6.upper + 1e-9))
            switched += int(path[-1, 8])
            min_thrust = min(min_thrust, float(thrust(path[:, :6]).min()))
            xi = path[-1, :6].copy()
            paths.append(path)
            ex.observe(xi[0], xi[3], float(winds[0](xi[0])) + NOISE * rng.normal(),
                       float(winds[1](xi[3])) + NOISE * rng.normal())
        row.update(targets=targets, paths=paths, flights_inside=inside, rta_switches=switched)
        history.append(row)
        print(f"  {k:5d}  {row['observations']:3d}   {r6:9.4f}  {r3:9.4f}   {_fmt(rect6):38s} "
              f"{t6 * 1e3:7.1f}  {t3 * 1e3:7.1f}  {'inside' if inside else 'LEFT THE SET'}, "
              f"{switched} safety steps", flush=True)
    res = {
        "rounds": [{k: v for k, v in h.items() if k not in ("paths", "bounds")} for h in history],
        "median_seconds_theorem6": float(np.median([h["seconds6"] for h in history])),
        "median_seconds_theorem3": float(np.median([h["seconds3"] for h in history])),
        "theorem6_at_least_theorem3": bool(all(h["r6"] >= h["r3"] for h in history)),
        "obstacle_free": bool(all(not any(h["rect6"].intersects(o) for o in OBSTACLES) and
                                  (h["rect3"] is None or not any(h["rect3"].intersects(o) for o in OBSTACLES))
                                  for h in history)),
        "flights_inside": bool(all(h.get("flights_inside", True) for h in history)),
        "bounds_hold": bool(all(h["bounds_hold"] for h in history)),
        "min_thrust": min_thrust,
        "transform": tr, "final_box6": history[-1]["box6"], "final_bounds": history[-1]["bounds"],
        "explorer": ex, "winds": winds, "saturated": saturated,
    }
    # the other controller's certificate with the same final observations, for comparison
    other = {}
    for norm in ("unit", "balanced"):
        alt = Explorer(Transform.of(K, norm), ex.grid, saturated=not saturated)
        alt.gps = ex.gps
        alt.gpb = GPBounds(ex.gps, [LinearCoord(outputs(alt.tr)["y"]), LinearCoord(outputs(alt.tr)["z"])],
                           [ex.grid, ex.grid], sqrt_beta=SQRT_BETA)
        alt.update_bounds()
        b, r, _ = alt.safety_set("face")
        other[norm] = (r, None if b is None else project_box(b, alt.C))
    res["other_controller"] = other
    print(f"  median time per set: Theorem 6 {res['median_seconds_theorem6'] * 1e3:.1f} ms, Theorem 3 "
          f"{res['median_seconds_theorem3'] * 1e3:.1f} ms (thesis, MATLAB: 1.8 s and 0.8 s)")
    print(f"  Theorem 6 set >= Theorem 3 set in every round: {res['theorem6_at_least_theorem3']}; sets meet no "
          f"obstacle: {res['obstacle_free']}; every flight stayed in its safety set: {res['flights_inside']}")
    print(f"  true winds inside the GP bounds over every set: {res['bounds_hold']}; smallest thrust the "
          f"linearizing feedback asked for on the flights: {min_thrust:.2f} (singular at 0)")
    name = "K xi (unsaturated)" if saturated else "sat(K xi) = 100 atan(0.01 K xi)"
    for norm, (r, rect) in other.items():
        print(f"  with the safety controller {name} instead, final bounds, {norm} cube: "
              + (f"r = {r:.3f}, {_fmt(rect)}" if rect is not None else "no invariant cube"))
    if plot:
        res["figures"] = _figure(history, winds, ex, pathlib.Path(out))
    return res


def _fmt(b: Box) -> str:
    return f"y [{b.lower[0]:6.2f}, {b.upper[0]:5.2f}] z [{b.lower[1]:6.2f}, {b.upper[1]:5.2f}]"


def _figure(history, winds, ex: Explorer, out: pathlib.Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..plot import draw_box, draw_regions, save_figure

    first, last = history[0], history[-1]
    fig, axes = plt.subplots(2, 2, figsize=(12, 10))
    Y, Z = np.meshgrid(np.linspace(-9, 9, 13), np.linspace(-5, 9, 11))
    flown = history[-2] if len(history) > 1 else first  # the final set's round has no flights
    for col, h in enumerate((first, last)):
        ax = axes[0, col]
        ax.quiver(Y, Z, winds[0](Y), winds[1](Z), color="0.6", width=0.003, label="true wind (g1(y), g2(z))")
        draw_regions(ax, OBSTACLES, kind="obstacle", label="obstacles")
        draw_box(ax, h["rect6"], edgecolor="tab:blue", lw=2, label="safety set, Theorem 6")
        if h["blocked6"] is not None and h["blocked6"].width[0] > 1.02 * h["rect6"].width[0]:  # else it coincides
            draw_box(ax, h["blocked6"], edgecolor="tab:blue", ls="--", lw=1.5,
                     label="smallest larger invariant set (meets an obstacle)")
        if h["rect3"] is not None:
            draw_box(ax, h["rect3"], edgecolor="tab:green", ls="--", lw=1.5, label="safety set, Theorem 3")
        fl = h if "paths" in h else flown
        for p in fl.get("paths", []):
            ax.plot(p[:, 0], p[:, 3], "k-", lw=0.7, alpha=0.6)
        if "targets" in fl:
            t = np.array(fl["targets"])
            ax.plot(t[:, 0], t[:, 1], "k*", ms=9, label=f"round {fl['round']} targets (corners x 0.85), flights")
        ax.set(xlim=(-10, 10), ylim=(-6, 9), xlabel="y [m]", ylabel="z [m]", aspect="equal",
               title=f"round {h['round']} ({h['observations']} observations per GP): r6 = {h['r6']:.3f}, "
                     f"r3 = {h['r3']:.3f}")
        ax.legend(fontsize=6.5, loc="lower right", framealpha=0.9)
    grid = np.linspace(-10, 10, 401)
    for k, (name, lab) in enumerate((("g1", "y"), ("g2", "z"))):
        ax = axes[1, k]
        gp = ex.gps[k]
        mu, sd = gp.predict(grid[:, None])
        ax.fill_between(grid, mu - SQRT_BETA * sd, mu + SQRT_BETA * sd, alpha=0.3, label="$\\mu \\pm 2\\sigma$")
        ax.plot(grid, mu, label="GP mean (final)")
        ax.plot(grid, winds[k](grid), "k--", label=f"true {name}")
        ax.plot(gp.X[:, 0], gp.y, "ko", ms=3, label="observations")
        ax.set(xlabel=f"{lab} [m]", ylabel=f"{name}({lab})", ylim=(-15, 15), title=f"wind {name} after the last round")
        ax.legend(fontsize=8)
    return [save_figure(fig, out, "fig_2_7_multirotor_explore.png")]
