"""Mixed-Jacobian tubes (thesis ch. 7.4, eqs. 7.27 / 7.29 / 7.30 / 7.41): Monte Carlo containment
with the closed loop ``u = u_r + K (x - x_r(t))`` applied to the true system
(:func:`reachbox.montecarlo.closed_loop_escape`), the ch. 7.5.1 example, and bad input.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import solve_continuous_are

import reachbox as rb
from reachbox.montecarlo import closed_loop_escape, disturbance_signals
from reachbox.system import Tube

TOL = 1e-9
COUNT = 10_000
FINE = 10
G = 9.81


def signals(lo, hi, nfine):
    return lambda k, g: disturbance_signals(lo, hi, k, nfine, g)


def check_closed_loop(tube: Tube, f, n, m, p, K, box: rb.Box, u: np.ndarray, sig, dt: float, count=COUNT, seed=0):
    r = closed_loop_escape(tube, f, box, m=m, p=p, feedback=K, u=u, signals=sig, dt=dt, fine=FINE, count=count,
                           rng=seed, tol=TOL)
    assert r.count == count
    assert r.escapes == 0, f"{r.escapes} of {count} trajectories leave the tube (worst by {r.worst:.3e})"
    return r


# ------------------------------------------------------------------ planar quadrotor with a wind table

def wind(z):
    return 0.5 * np.sin(2 * z), 0.3 * np.cos(3 * z) + 0.1 * z


def wind_table(noise: float) -> rb.GridBounds:
    z = np.linspace(-3, 3, 121)
    half = 0.5 * (z[1] - z[0])
    g1, g2 = wind(z)
    m1 = m2 = 1.0 * half + noise
    return rb.GridBounds([rb.GridTable("x2", z, g1 - m1, g1 + m1), rb.GridTable("x2", z, g2 - m2, g2 + m2)])


def quad_true(x, u, w, t):
    y, vy, z, vz, th, om = x
    return [vy, -u[0] * rb.sin(th) + 0.5 * rb.sin(2 * z) + w[0], vz,
            u[0] * rb.cos(th) - G + 0.3 * rb.cos(3 * z) + 0.1 * z + w[1], om, u[1]]


QBOX = rb.Box.from_center(np.zeros(6), [0.1, 0.1, 0.1, 0.1, 0.05, 0.05])
QT = np.arange(100) * 0.01
QU = np.stack([G + 0.5 * np.sin(QT), 0.3 * np.cos(2 * QT)], -1)


@pytest.mark.parametrize("mode", ["box", "face"])
def test_quadrotor_wind_table(mode, quadrotor):
    noise = 0.05
    tube = quadrotor.reach(QBOX, u=QU, w=wind_table(noise), dt=0.01, steps=100, disturbance=mode,
                           embedding="mixed-jacobian")
    check_closed_loop(tube, quad_true, 6, 2, 2, None, QBOX, QU, signals([-noise] * 2, [noise] * 2, 100 * FINE), 0.01)


def test_quadrotor_both_is_never_looser(quadrotor):
    w = wind_table(0.05)
    kw = dict(u=QU, w=w, dt=0.01, steps=100)
    nat = quadrotor.reach(QBOX, **kw)
    mix = quadrotor.reach(QBOX, **kw, embedding="mixed-jacobian")
    both = quadrotor.reach(QBOX, **kw, embedding="both")
    for t in (nat, mix):
        assert (both.lower >= t.lower - 1e-9).all() and (both.upper <= t.upper + 1e-9).all()
    assert both.embedding == "both" and nat.reference is None
    np.testing.assert_array_equal(both.reference, mix.reference)


# ------------------------------------------------------------------ kinematic bicycle

BBOX = rb.Box.from_center([0.0, 0.0, 0.0, 20.0], [0.5, 0.5, 0.05, 0.2])


@pytest.mark.parametrize("mode,embedding", [("box", "mixed-jacobian"), ("face", "mixed-jacobian"), ("face", "both")])
def test_bicycle(mode, embedding, bike):
    from reachbox.studies.vehicle import maneuver

    u = maneuver(np.arange(100) * 0.01)
    lo, hi = np.array([-2.0]), np.array([2.0])
    tube = bike.reach(BBOX, u=u, w=rb.ConstantBounds(lo, hi), dt=0.01, steps=100, disturbance=mode, embedding=embedding)

    def f(x, u, w, t):
        X, Y, psi, v = x
        beta = rb.atan(3.3 / 5.5 * rb.tan(u[1]))
        return [v * rb.cos(psi + beta), v * rb.sin(psi + beta), v / 3.3 * rb.sin(beta), u[0] + w[0]]

    check_closed_loop(tube, f, 4, 2, 1, None, BBOX, u, signals(lo, hi, 100 * FINE), 0.01, seed=1)


# ------------------------------------------------------------------ body-frame quadrotor, eq. 6.17, LQR

def body_frame(g_of_z):
    """x = [y, h, z, v, th]: eq. 6.17 with the wind force g(z) + w (or w alone for the model)."""

    def f(x, u, w, t):
        y, h, z, v, th = x
        g = w[0] if g_of_z is None else g_of_z(z) + w[0]
        return [h * rb.cos(th) - v * rb.sin(th), -G * rb.sin(th) + g * rb.cos(th), h * rb.sin(th) + v * rb.cos(th),
                u[0] - G * rb.cos(th) - g * rb.sin(th), u[1]]

    return f


def lqr_gain() -> np.ndarray:
    """K of u = u_r + K (x - x_r): the LQR of eq. 6.17 linearised at hover, Q, R of ch. 6.5."""
    A = np.zeros((5, 5))
    A[0, 1] = A[2, 3] = 1.0
    A[1, 4] = -G
    B = np.zeros((5, 2))
    B[3, 0] = B[4, 1] = 1.0
    Q, R = np.diag([1000.0, 500, 20, 500, 1]), np.diag([20.0, 20])
    P = solve_continuous_are(A, B, Q, R)
    return -np.linalg.solve(R, B.T @ P)


def lqr_reference(model: rb.System, x0: np.ndarray, K: np.ndarray, w_mean, dt: float, steps: int):
    """The nominal closed loop u_r = [g, 0] + K x_r from x0 (the mean wind), step by step."""
    xs, us = [x0], []
    for _ in range(steps):
        x = xs[-1]
        u = np.array([G, 0.0]) + K @ x
        us.append(u)
        xs.append(model.simulate(x, u=u, w=np.array([w_mean(x[2])]), dt=dt, steps=1, substeps=4)[-1])
    return np.array(xs), np.array(us)


@pytest.mark.parametrize("mode,embedding", [("box", "mixed-jacobian"), ("face", "mixed-jacobian"), ("face", "both")])
def test_body_frame_quadrotor_with_lqr_feedback(mode, embedding):
    """The LQR closed loop of eq. 6.17 (wind g(z) = 0.5 sin 2z known to a table) over 0.6 s.

    The tube grows (about 1.7x per 0.1 s): the box embedding of the closed loop is governed by the
    Metzler bound of A + B K, whose abscissa is positive in these coordinates although A + B K is
    stable; tight feedback-aware tubes need a change of coordinates or a gain chosen for it."""
    K = lqr_gain()
    model = rb.System(body_frame(None), n=5, m=2, p=1)
    z = np.linspace(-10, 10, 401)
    noise = 0.05
    margin = 0.5 * (z[1] - z[0]) * 1.0 + noise
    table = rb.GridBounds([rb.GridTable("x2", z, 0.5 * np.sin(2 * z) - margin, 0.5 * np.sin(2 * z) + margin)])
    box = rb.Box.from_center([0.5, 0.0, 1.0, 0.0, 0.1], [0.05, 0.05, 0.05, 0.05, 0.02])
    dt, steps = 0.01, 60
    xr, ur = lqr_reference(model, box.center, K, lambda zz: 0.5 * np.sin(2 * zz), dt, steps)
    tube = model.reach(box, u=ur, w=table, dt=dt, steps=steps, disturbance=mode, embedding=embedding,
                       feedback=K, reference=xr)
    np.testing.assert_array_equal(tube.reference, xr)
    f_true = body_frame(lambda zz: 0.5 * rb.sin(2 * zz))
    check_closed_loop(tube, f_true, 5, 2, 1, K, box, ur, signals([-noise], [noise], steps * FINE), dt, seed=2)


# ------------------------------------------------------------------ random systems with feedback

def random_feedback_problems(seed: int, count: int = 10):
    """(k, system, K, box, disturbance bounds lo, hi, input schedule (100, m)) of random traced
    systems with random feedback gains, for the closed-loop Monte Carlo tests."""
    from test_derivatives import random_model

    rng = np.random.default_rng(seed)
    for k in range(count):
        s = random_model(rng)
        n, m, p = s.n, s.m, s.p
        K = rng.uniform(-0.3, 0.3, (m, n))
        box = rb.Box.from_center(rng.uniform(-1, 1, n), rng.uniform(0.01, 0.2, n))
        lo, hi = -rng.uniform(0, 0.3, p), rng.uniform(0, 0.3, p)
        yield k, s, K, box, lo, hi, rng.uniform(-0.5, 0.5, (100, m))


@pytest.mark.parametrize("method", ["euler", "rk4"])
def test_the_default_reference_is_the_nominal_trajectory(method):
    """reference=None: the box centre's trajectory under the nominal input and the disturbance
    bounds' midpoint, by the tube's own method (Euler without substeps integrates it with the box
    from the sweep's f(c): the same up to rounding)."""
    model = rb.models.body_frame_multirotor()
    K = np.array([[0.0, 0.0, 0.0, -2.0, 0.0], [0.0, 0.0, 0.0, 0.0, -2.0]])
    w = rb.ConstantBounds([0.01], [0.05])  # midpoint 0.03
    box = rb.Box(np.full(5, -0.01), np.full(5, 0.01))
    u = np.array([9.81, 0.1])
    dt, steps = 0.01, 300
    tube = model.reach(box, u=u, w=w, dt=dt, steps=steps, method=method, embedding="mixed-jacobian", feedback=K)
    f = lambda x: model.eval(x, u=u, w=[0.03])
    x, ref = np.zeros(5), [np.zeros(5)]
    for _ in range(steps):
        if method == "euler":
            x = x + dt * f(x)
        else:
            k1 = f(x); k2 = f(x + dt / 2 * k1); k3 = f(x + dt / 2 * k2); k4 = f(x + dt * k3)
            x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        ref.append(x)
    np.testing.assert_allclose(tube.reference, np.array(ref), rtol=1e-12, atol=1e-13)
    assert (tube.lower <= tube.reference).all() and (tube.reference <= tube.upper).all()


def test_random_systems_with_feedback():
    for k, s, K, box, lo, hi, u in random_feedback_problems(8):
        mode = ("box", "face")[k % 2]
        tube = s.reach(box, u=u, w=rb.ConstantBounds(lo, hi), dt=0.01, steps=100, disturbance=mode,
                       embedding=("mixed-jacobian", "both")[k // 5], feedback=K)
        check_closed_loop(tube, s.model_function, s.n, s.m, s.p, K, box, u, signals(lo, hi, 100 * FINE), 0.01,
                          count=1_000, seed=k)


# ------------------------------------------------------------------ ch. 7.5.1, eq. 7.42

def example_742(steps=200, dt=0.01):
    xr = 5 * np.exp(-dt * np.arange(steps + 1))
    ur = -xr[:-1, None]
    x = np.linspace(-20, 20, 4001)
    eq730 = rb.System(lambda x, u, w, t: [x[0] + u[0] + w[0]], n=1, m=1, p=1)
    bounds730 = rb.GridBounds([rb.GridTable("x0", x, -x - 1, -x + 1)])
    eq741 = rb.System(lambda x, u, d, t: [x[0] + u[0] + (-x[0] + d[0])], n=1, m=1, p=1)
    return xr, ur, eq730, bounds730, eq741


def test_example_742_widths_and_containment():
    xr, ur, eq730, b730, eq741 = example_742()
    box = rb.Box([4.75], [5.25])
    kw = dict(u=ur, dt=0.01, steps=200, embedding="mixed-jacobian", feedback=[[-1.0]], reference=xr[:, None])
    t730 = eq730.reach(box, w=b730, disturbance="box", **kw)
    t741 = eq741.reach(box, w=rb.ConstantBounds([-1.0], [1.0]), **kw)
    w730, w741 = t730.upper[-1, 0] - t730.lower[-1, 0], t741.upper[-1, 0] - t741.lower[-1, 0]
    assert w730 >= 5 * w741, (w730, w741)
    assert abs(w741 - (2 - 1.5 * np.exp(-2))) < 1e-3 and abs(w730 / (2.5 * np.exp(2) - 2) - 1) < 0.01
    # the true system w = -x + d, d in [-1, 1], with u = u_r - (x - x_r)
    f_true = lambda x, u, d, t: [x[0] + u[0] - x[0] + d[0]]
    for t in (t730, t741):
        check_closed_loop(t, f_true, 1, 1, 1, np.array([[-1.0]]), box, ur, signals([-1.0], [1.0], 200 * FINE), 0.01,
                          count=2_000)


def test_bad_input(quadrotor):
    kw = dict(u=QU, w=wind_table(0.05), dt=0.01, steps=100)
    with pytest.raises(ValueError, match="unknown embedding 'jacobian'"):
        quadrotor.reach(QBOX, **kw, embedding="jacobian")
    with pytest.raises(TypeError, match="embedding must be a string"):
        quadrotor.reach(QBOX, **kw, embedding=1)
    with pytest.raises(ValueError, match="belong to embedding='mixed-jacobian'"):
        quadrotor.reach(QBOX, **kw, feedback=np.zeros((2, 6)))
    with pytest.raises(ValueError, match=r"feedback must have shape \(m, n\) = \(2, 6\), got \(6, 2\)"):
        quadrotor.reach(QBOX, **kw, embedding="mixed-jacobian", feedback=np.zeros((6, 2)))
    with pytest.raises(ValueError, match="feedback contains NaN"):
        quadrotor.reach(QBOX, **kw, embedding="mixed-jacobian", feedback=np.full((2, 6), np.nan))
    with pytest.raises(ValueError, match=r"reference must be a state \(6,\) or a trajectory"):
        quadrotor.reach(QBOX, **kw, embedding="mixed-jacobian", reference=np.zeros((5, 6)))
    with pytest.raises(ValueError, match="order must be a permutation"):
        quadrotor.reach(QBOX, **kw, embedding="mixed-jacobian", order=[0, 1])


def test_mixed_jacobian_example_study(tmp_path):
    """`python -m reachbox study mixed-jacobian-example` writes its numbers: eq. 7.41's tube is at
    least 5x narrower than eq. 7.30's at 2 s, and no sampled closed-loop trajectory escapes."""
    import json
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "reachbox", "study", "mixed-jacobian-example", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    res = json.loads((tmp_path / "mixed-jacobian-example.json").read_text())["results"]
    assert res["ratio_7_30_over_7_41"] >= 5 and res["ratio_at_least_5"] is True
    assert res["escapes_total"] == 0
    assert abs(res["eq_7_41"]["width_final"] - res["closed_form_width_final"]["eq_7_41"]) < 1e-3
    assert (tmp_path / "fig_7_1_mixed_jacobian.png").exists()
