"""Soundness by Monte Carlo: 10^4 sampled true trajectories per system and disturbance mode stay
inside the RK4 tube at every step.

Initial states are uniform in the box with its vertices included; disturbance signals are uniform
noise, bang-bang and vertex-constant signals inside the bounds, switching on a grid 10x finer than
the tube's step; the true system is integrated with RK4 at that finer step.

Tolerance: a tube is compared with trajectories at ``TOL = 1e-9``. Where the embedding is exact
(linear parts such as y' = vy, trajectories from a vertex under vertex disturbances) the tube and
the trajectory are one curve computed by two RK4 discretisations, which differ by about 1e-12;
``TOL`` is that with margin, 10^6 times below the smallest box width. Tubes use the default
``inflate=True``: without it, the random-expression family has a trajectory 2e-7 outside the
plain RK4 tube at dt = 0.01, where the embedding has a kink (``test_plain_rk4_misses_at_a_kink``).
"""

from __future__ import annotations

import numpy as np
import pytest

import reachbox as rb
from reachbox.studies.vehicle import maneuver
from reachbox.models import equilibrium_example, planar_quadrotor, traffic_chain
from reachbox.montecarlo import disturbance_signals, monte_carlo_escape

TOL = 1e-9
COUNT = 10_000
FINE = 10
MODES = ("box", "face")


def signals(lo, hi, nfine):
    return lambda k, g: disturbance_signals(lo, hi, k, nfine, g)


def check(tube, true_sys, box, u, sig, dt, count=COUNT, seed=0):
    r = monte_carlo_escape(tube, true_sys, box, u=u, signals=sig, dt=dt, fine=FINE, count=count, rng=seed, tol=TOL)
    assert r.count == count
    assert r.escapes == 0, f"{r.escapes} of {count} trajectories leave the tube (worst by {r.worst:.3e})"
    return r


# ------------------------------------------------------------------ planar quadrotor, eq. 3.19

QBOX = rb.Box.from_center(np.zeros(6), [0.2, 0.2, 0.2, 0.2, 0.1, 0.1])
QT = np.arange(100) * 0.01
QU = np.stack([9.81 + 0.5 * np.sin(QT), 0.3 * np.cos(2 * QT)], -1)


@pytest.mark.parametrize("mode,method", [("box", "rk4"), ("face", "rk4"), ("face", "euler")])
def test_quadrotor_interval_wind(mode, method, quadrotor):
    q = quadrotor
    lo, hi = np.array([-0.5, -0.5]), np.array([0.5, 0.5])
    tube = q.reach(QBOX, u=QU, w=rb.ConstantBounds(lo, hi), dt=0.01, steps=100, disturbance=mode, method=method)
    check(tube, q, QBOX, QU, signals(lo, hi, 100 * FINE), 0.01)


def wind_table(noise: float):
    """Bounds for g1(z) = 0.5 sin(2 z), g2(z) = 0.3 cos(3 z) + 0.1 z plus noise in [-noise, noise]:
    node values -/+ (Lipschitz constant * half the spacing + noise), sound on every cell."""
    z = np.linspace(-2, 2, 81)
    half = 0.5 * (z[1] - z[0])
    g1, g2 = 0.5 * np.sin(2 * z), 0.3 * np.cos(3 * z) + 0.1 * z
    m1, m2 = 1.0 * half + noise, 1.0 * half + noise  # |g1'| <= 1, |g2'| <= 0.9 + 0.1
    return rb.GridBounds([rb.GridTable("x2", z, g1 - m1, g1 + m1), rb.GridTable("x2", z, g2 - m2, g2 + m2)])


def true_quadrotor_wind():
    def f(x, u, w, t):
        y, vy, z, vz, th, om = x
        g1 = 0.5 * rb.sin(2 * z) + w[0]
        g2 = 0.3 * rb.cos(3 * z) + 0.1 * z + w[1]
        return [vy, -u[0] * rb.sin(th) + g1, vz, u[0] * rb.cos(th) - 9.81 + g2, om, u[1]]

    return rb.System(f, n=6, m=2, p=2)


@pytest.mark.parametrize("mode", MODES)
def test_quadrotor_state_dependent_wind_grid(mode, quadrotor):
    q = quadrotor
    noise = 0.05
    tube = q.reach(QBOX, u=QU, w=wind_table(noise), dt=0.01, steps=100, disturbance=mode)
    check(tube, true_quadrotor_wind(), QBOX, QU, signals([-noise] * 2, [noise] * 2, 100 * FINE), 0.01)


def test_face_mode_equals_box_mode_when_no_face_reads_its_own_bound():
    """The wind depends on z, but z' = vz reads no wind: Theorem 5 cannot tighten anything."""
    q = planar_quadrotor()
    box_t = q.reach(QBOX, u=QU, w=wind_table(0.05), dt=0.01, steps=100, disturbance="box")
    face_t = q.reach(QBOX, u=QU, w=wind_table(0.05), dt=0.01, steps=100, disturbance="face")
    np.testing.assert_array_equal(face_t.lower, box_t.lower)
    np.testing.assert_array_equal(face_t.upper, box_t.upper)


# ------------------------------------------------------------------ kinematic bicycle, eq. 3.9

BBOX = rb.Box.from_center([0.0, 0.0, 0.0, 20.0], [0.5, 0.5, 0.05, 0.0])
BU = maneuver(np.arange(160) * 0.01)


@pytest.mark.parametrize("mode", MODES)
def test_bicycle_interval_disturbance(mode, bike):
    b = bike
    lo, hi = np.array([-3.0]), np.array([3.0])
    tube = b.reach(BBOX, u=BU, w=rb.ConstantBounds(lo, hi), dt=0.01, steps=160, disturbance=mode)
    check(tube, b, BBOX, BU, signals(lo, hi, 160 * FINE), 0.01)


@pytest.mark.parametrize("mode", MODES)
def test_bicycle_input_dependent_table(mode, bike):
    """Icy road of ch. 2.6.1: the disturbance g(u1) = -0.8 u1 (plus noise) is tabulated over u0."""
    a = np.linspace(-30, 5, 71)
    margin = 0.8 * 0.5 * (a[1] - a[0]) + 0.2
    table = rb.GridBounds([rb.GridTable("u0", a, -0.8 * a - margin, -0.8 * a + margin)])
    tube = bike.reach(BBOX, u=BU, w=table, dt=0.01, steps=160, disturbance=mode)

    def f(x, u, w, t):
        X, Y, psi, v = x
        beta = rb.atan(3.3 / 5.5 * rb.tan(u[1]))
        return [v * rb.cos(psi + beta), v * rb.sin(psi + beta), v / 3.3 * rb.sin(beta), u[0] - 0.8 * u[0] + w[0]]

    check(tube, rb.System(f, n=4, m=2, p=1), BBOX, BU, signals([-0.2], [0.2], 160 * FINE), 0.01)


@pytest.mark.parametrize("mode", MODES)
def test_bicycle_interval_inputs(mode, bike):
    """Acceleration and steering known only to intervals around the maneuver: the tube must hold
    every input signal inside them."""
    b = bike
    ulo, uhi = BU - [1.0, 0.05], BU + [1.0, 0.05]
    lo, hi = np.array([-1.0]), np.array([1.0])
    tube = b.reach(BBOX, u=(ulo, uhi), w=rb.ConstantBounds(lo, hi), dt=0.01, steps=160, disturbance=mode)
    ulo_f, uhi_f = np.repeat(ulo, FINE, 0), np.repeat(uhi, FINE, 0)

    def inputs(k, g):
        s = disturbance_signals(np.zeros(2), np.ones(2), k, 160 * FINE, g)
        return ulo_f + s * (uhi_f - ulo_f)

    r = monte_carlo_escape(tube, b, BBOX, inputs=inputs, signals=signals(lo, hi, 160 * FINE), dt=0.01, fine=FINE,
                           count=COUNT, rng=3, tol=TOL)
    assert r.escapes == 0, r


def test_time_varying_model_and_parameters():
    """x' = k cos(t) + w: the exact tube is x0 + k sin(t) +- 0.1 t."""
    s = rb.System(lambda x, u, w, t: [rb.param("k", 2.0) * rb.cos(t) + w[0]], n=1, p=1)
    w = rb.ConstantBounds([-0.1], [0.1])
    tube = s.reach(rb.Box([0.0], [0.5]), w=w, dt=0.01, steps=100, t0=0.3, params={"k": 3.0})
    tt = tube.times
    np.testing.assert_allclose(tube.upper[:, 0], 0.5 + 3 * (np.sin(tt) - np.sin(0.3)) + 0.1 * (tt - 0.3), atol=1e-5)  # inflation: O(dt^3) per unit time
    np.testing.assert_allclose(tube.lower[:, 0], 0.0 + 3 * (np.sin(tt) - np.sin(0.3)) - 0.1 * (tt - 0.3), atol=1e-5)  # inflation: O(dt^3) per unit time
    assert np.all(tube.upper[:, 0] >= 0.5 + 3 * (np.sin(tt) - np.sin(0.3)) + 0.1 * (tt - 0.3) - 1e-12)
    assert np.all(tube.lower[:, 0] <= 0.0 + 3 * (np.sin(tt) - np.sin(0.3)) - 0.1 * (tt - 0.3) + 1e-12)


# ------------------------------------------------------------------ eq. 2.78 with an interval disturbance

EBOX = rb.Box([0.5, -1.0], [1.0, -0.5])


@pytest.mark.parametrize("mode", MODES)
def test_equilibrium_example_interval_disturbance(mode, equilibrium_system):
    e = equilibrium_system
    lo, hi = np.array([-0.5]), np.array([0.5])
    tube = e.reach(EBOX, w=rb.ConstantBounds(lo, hi), dt=0.01, steps=200, disturbance=mode)
    check(tube, e, EBOX, None, signals(lo, hi, 200 * FINE), 0.01)


@pytest.mark.parametrize("mode", MODES)
def test_equilibrium_example_state_dependent_bound(mode, equilibrium_system):
    """|w| <= m |x1| (eqs. 2.79-2.80) tabulated over x0; the true w = m x1 s with s in [-1, 1]."""
    m = 2.0
    x = np.linspace(-3, 3, 121)
    table = rb.GridBounds([rb.GridTable("x0", x, -m * np.abs(x), m * np.abs(x))])  # exact at the corners: |x| is convex
    tube = equilibrium_system.reach(EBOX, w=table, dt=0.01, steps=200, disturbance=mode)

    def f(xs, u, s, t):
        x1, x2 = xs
        w = m * x1 * s[0]
        return [-x1 - x1**3 - x2 - w, -x2 - x2**3 + x1 + w**3]

    check(tube, rb.System(f, n=2, p=1), EBOX, None, signals([-1.0], [1.0], 200 * FINE), 0.01)


def test_face_mode_is_tighter_when_a_face_reads_its_own_bound():
    """x1' reads w with |w| <= 2 |x1|: on the faces of x1 the bound uses the pinned x1 (Theorem 5)."""
    x = np.linspace(-3, 3, 121)
    table = rb.GridBounds([rb.GridTable("x0", x, -2 * np.abs(x), 2 * np.abs(x))])
    e = equilibrium_example()
    box_t = e.reach(EBOX, w=table, dt=0.01, steps=200, disturbance="box")
    face_t = e.reach(EBOX, w=table, dt=0.01, steps=200, disturbance="face")
    assert np.all(face_t.lower >= box_t.lower - 1e-12) and np.all(face_t.upper <= box_t.upper + 1e-12)
    assert (face_t.upper - face_t.lower < box_t.upper - box_t.lower - 1e-2).any()


# ------------------------------------------------------------------ bounds over a linear output

YC = np.array([0.8, -0.6])  # the table reads y = 0.8 z0 - 0.6 z1, a combination of both states
LBOX = rb.Box.from_center([0.5, -0.3], [0.4, 0.3])


def rotated_system(true: bool):
    """z' = [[-2, 1.5], [-1.5, -2]] z + [1, 0.5] g(y), y = YC . z, g = sin (the truth) or a
    disturbance bounded by a table over the output y (what a closed loop in eigen-coordinates
    with a position-dependent wind looks like)."""

    def f(z, u, w, t):
        g = rb.sin(YC[0] * z[0] + YC[1] * z[1]) + w[0] if true else w[0]
        return [-2 * z[0] + 1.5 * z[1] + g, -1.5 * z[0] - 2 * z[1] + 0.5 * g]

    return rb.System(f, n=2, p=1)


def output_table(noise: float):
    y = np.linspace(-3, 3, 121)
    m = 1.0 * (y[1] - y[0]) + noise  # |sin'| <= 1: sound on every cell
    return rb.GridBounds([rb.GridTable(rb.LinearCoord(YC), y, np.sin(y) - m, np.sin(y) + m)])


@pytest.mark.parametrize("mode", MODES)
def test_bounds_over_a_linear_output(mode):
    noise = 0.02
    tube = rotated_system(False).reach(LBOX, w=output_table(noise), dt=0.01, steps=200, disturbance=mode)
    check(tube, rotated_system(True), LBOX, None, signals([-noise], [noise], 200 * FINE), 0.01)


def test_face_mode_re_queries_a_linear_output_on_each_face():
    """Each face pins one state of y's combination, so Theorem 5 narrows y and the bounds."""
    s, w = rotated_system(False), output_table(0.0)
    bl, bh = s.embedding(LBOX.lower, LBOX.upper, w=w, disturbance="box")
    fl, fh = s.embedding(LBOX.lower, LBOX.upper, w=w, disturbance="face")
    assert np.all(fl >= bl) and np.all(fh <= bh) and fl[1] > bl[1] + 0.1 and fh[1] < bh[1] - 0.1
    # the face value is the field with the bounds queried over the face itself
    for i in range(2):
        for side, lo_face in ((0, True), (1, False)):
            flo, fhi = LBOX.lower.copy(), LBOX.upper.copy()
            if lo_face:
                fhi[i] = flo[i]
            else:
                flo[i] = fhi[i]
            ql, qh = w.query(flo, fhi)
            dl, dh = s.embedding(LBOX.lower, LBOX.upper, w=rb.ConstantBounds(ql[0], qh[0]), disturbance="box")
            assert (dl[i] == fl[i]) if lo_face else (dh[i] == fh[i])


# ------------------------------------------------------------------ a chain (grouped face programs)

def test_traffic_chain_tube_and_embedding():
    """Cell i's rate reads cells i-1, i, i+1 through min-flows, so the face programs of all inner
    cells share one pattern and run as a (one-sided) group."""
    n = 10
    s = traffic_chain(n)
    box = rb.Box(50.0 + np.arange(n) % 7, 55.0 + np.arange(n) % 7)
    wl, wh = np.array([20.0]), np.array([30.0])
    # the grouped embedding is the definition, bitwise
    dl, dh = s.embedding(box.lower, box.upper, w=rb.ConstantBounds(wl, wh))
    for i in range(n):
        for lower in (True, False):
            flo, fhi = box.lower.copy(), box.upper.copy()
            if lower:
                fhi[i] = flo[i]
            else:
                flo[i] = fhi[i]
            a, b = s._tape.eval_interval(flo[None], fhi[None], np.zeros((1, 0)), np.zeros((1, 0)), wl[None], wh[None],
                                         np.zeros(1), np.zeros(0))
            assert (dl[i] == a[0, i]) if lower else (dh[i] == b[0, i])
    tube = s.reach(box, w=rb.ConstantBounds(wl, wh), dt=0.01, steps=200)
    check(tube, s, box, None, signals(wl, wh, 200 * FINE), 0.01, count=2000)


# ------------------------------------------------------------------ random expressions, 2-4 states

def random_system(rng: np.random.Generator):
    """x_i' = -c_i x_i + 0.5 g_i(x, w) with g_i a random expression of depth <= 3."""
    n = int(rng.integers(2, 5))
    p = int(rng.integers(1, 3))
    unary = [rb.sin, rb.cos, rb.tanh, rb.atan, lambda e: e * e / (1 + e * e), lambda e: rb.sqrt(1 + e * e),
             lambda e: rb.exp(-e * e), rb.abs, lambda e: rb.log(1 + e * e), lambda e: rb.clip(e, -0.5, 0.7)]
    binary = [lambda a, b: a + b, lambda a, b: a - b, lambda a, b: a * b, rb.minimum, rb.maximum,
              lambda a, b: a / (2 + rb.cos(b))]
    plan = rng.integers(0, 10**9, size=(n, 64))

    def expr(x, w, r, depth):
        kind = r.integers(0, 10)
        if depth == 0 or kind < 3:
            leaf = r.integers(0, n + p + 1)
            if leaf < n:
                return x[leaf]
            if leaf < n + p:
                return w[leaf - n]
            return float(r.uniform(-1, 1))
        if kind < 6:
            return unary[r.integers(len(unary))](expr(x, w, r, depth - 1))
        return binary[r.integers(len(binary))](expr(x, w, r, depth - 1), expr(x, w, r, depth - 1))

    c = rng.uniform(0.2, 1.5, n)

    def f(x, u, w, t):
        return [-c[i] * x[i] + 0.5 * expr(x, w, np.random.default_rng(plan[i, 0]), 3) for i in range(n)]

    return rb.System(f, n=n, p=p), n, p


@pytest.mark.parametrize("mode", MODES)
def test_random_expressions(mode):
    rng = np.random.default_rng(99)
    systems = 0
    per = 1_000
    for k in range(10):
        s, n, p = random_system(rng)
        box = rb.Box.from_center(rng.uniform(-1, 1, n), rng.uniform(0.0, 0.3, n))
        lo, hi = -rng.uniform(0, 0.5, p), rng.uniform(0, 0.5, p)
        tube = s.reach(box, w=rb.ConstantBounds(lo, hi), dt=0.01, steps=100, disturbance=mode)
        check(tube, s, box, None, signals(lo, hi, 100 * FINE), 0.01, count=per, seed=k)
        systems += 1
    assert systems * per >= COUNT


# ------------------------------------------------------------------ the tolerance is integration error

def test_tolerance_is_integration_error():
    """x' = A x + w with A = [[-1, 0.5], [0.5, -1]] (Metzler, so its exact tube is known in closed
    form): the plain RK4 tube matches it to 1e-11, and the inflated tube contains it and is within
    5e-6 of it."""
    from scipy.linalg import expm

    A = np.array([[-1.0, 0.5], [0.5, -1.0]])
    s = rb.System(lambda x, u, w, t: [A[0, 0] * x[0] + A[0, 1] * x[1] + w[0], A[1, 0] * x[0] + A[1, 1] * x[1] + w[1]],
                  n=2, p=2)
    box = rb.Box([0.5, -0.5], [1.0, 0.5])
    w = rb.ConstantBounds([-0.1, -0.1], [0.1, 0.1])
    E = expm(A * 1.0)
    forced = np.linalg.solve(A, (E - np.eye(2)) @ np.array([0.1, 0.1]))
    exact_lo, exact_hi = E @ box.lower - forced, E @ box.upper + forced  # forced = int e^{As} ds w_hi >= 0
    plain = s.reach(box, w=w, dt=0.01, steps=100, inflate=False)
    np.testing.assert_allclose(plain.upper[-1], exact_hi, atol=1e-11)
    np.testing.assert_allclose(plain.lower[-1], exact_lo, atol=1e-11)
    inflated = s.reach(box, w=w, dt=0.01, steps=100)
    assert np.all(inflated.lower[-1] <= exact_lo) and np.all(inflated.upper[-1] >= exact_hi)
    assert np.all(inflated.upper[-1] - exact_hi < 5e-6) and np.all(exact_lo - inflated.lower[-1] < 5e-6)


def test_plain_rk4_misses_at_a_kink():
    """Why inflation is on by default: system 7 of the random family, plain RK4 at dt = 0.01."""
    rng = np.random.default_rng(99)
    for _ in range(8):
        s, n, p = random_system(rng)
        box = rb.Box.from_center(rng.uniform(-1, 1, n), rng.uniform(0.0, 0.3, n))
        lo, hi = -rng.uniform(0, 0.5, p), rng.uniform(0, 0.5, p)
    sig = signals(lo, hi, 100 * FINE)
    plain = s.reach(box, w=rb.ConstantBounds(lo, hi), dt=0.01, steps=100, inflate=False)
    r = monte_carlo_escape(plain, s, box, signals=sig, dt=0.01, fine=FINE, count=1000, rng=7, tol=TOL)
    assert r.escapes >= 1 and 1e-8 < r.worst < 1e-5
    check(s.reach(box, w=rb.ConstantBounds(lo, hi), dt=0.01, steps=100), s, box, None, sig, 0.01, count=1000, seed=7)
