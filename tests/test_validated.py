"""Validated tubes (``method="validated"``, issue 17): every box proven, not estimated.

Monte Carlo on every model of ``test_soundness.py`` (10^4 true trajectories per model, uniform /
bang-bang / vertex signals), checked at the sample times and at the 9 points inside every step and
its two ends against the step's enclosure (``tube.step_lower`` / ``step_upper``); the kink case
where a plain RK4 tube misses; exact tubes of linear systems contained; the width against the
``inflate=True`` RK4 tube on the quadrotor, bicycle and icy-road settings; bad input.
"""

from __future__ import annotations

import numpy as np
import pytest

import reachbox as rb
import test_soundness as S
from reachbox.montecarlo import monte_carlo_escape
from reachbox.studies.vehicle import maneuver
import test_mixed_tubes as MT

V = "validated"
MODES = ("box", "face")


def check(tube, true_sys, box, u, sig, dt, count=S.COUNT, seed=0, **kw):
    assert tube.step_lower is not None and tube.step_lower.shape == (tube.steps, tube.lower.shape[1])
    r = monte_carlo_escape(tube, true_sys, box, u=u, signals=sig, dt=dt, fine=S.FINE, count=count, rng=seed,
                           tol=S.TOL, **kw)
    assert r.count == count
    assert r.escapes == 0, f"{r.escapes} of {count} trajectories leave the validated tube (worst by {r.worst:.3e})"
    # the step enclosures hold both ends of their step
    assert (tube.step_lower <= np.minimum(tube.lower[:-1], tube.lower[1:])).all()
    assert (tube.step_upper >= np.maximum(tube.upper[:-1], tube.upper[1:])).all()
    return r


@pytest.mark.parametrize("mode", MODES)
def test_quadrotor_interval_wind(mode, quadrotor):
    lo, hi = np.array([-0.5, -0.5]), np.array([0.5, 0.5])
    tube = quadrotor.reach(S.QBOX, u=S.QU, w=rb.ConstantBounds(lo, hi), dt=0.01, steps=100, disturbance=mode,
                           method=V)
    check(tube, quadrotor, S.QBOX, S.QU, S.signals(lo, hi, 100 * S.FINE), 0.01)


@pytest.mark.parametrize("mode", MODES)
def test_quadrotor_state_dependent_wind_grid(mode, quadrotor):
    noise = 0.05
    tube = quadrotor.reach(S.QBOX, u=S.QU, w=S.wind_table(noise), dt=0.01, steps=100, disturbance=mode, method=V)
    check(tube, S.true_quadrotor_wind(), S.QBOX, S.QU, S.signals([-noise] * 2, [noise] * 2, 100 * S.FINE), 0.01)


def test_slack_hints_over_a_sequence_of_natural_tubes(quadrotor, bike):
    """Natural validated tubes with ``hints`` carried over five nearby boxes at 0.05 s steps with
    substeps (the ASIF's held-period setting, here the quadrotor in its interval wind): each holds
    10^4 true trajectories, the later ones make fewer checks than their cold twins (here 30
    against 31: the carried slack already suits the next micro-step, hints save the cold start's
    failing first check) and their widths stay within 10 % of the cold ones' (here 1e-7). Copies
    and pickles of hints start empty; hints of another problem (another n) are ignored: the
    bicycle's tube with the quadrotor's hints is the cold tube bit for bit, and sound."""
    lo, hi = np.array([-0.5, -0.5]), np.array([0.5, 0.5])
    w = rb.ConstantBounds(lo, hi)
    hints = rb.SlackHints()
    cold_checks, warm_checks = 0, 0
    for i in range(5):
        box = rb.Box(S.QBOX.lower + 0.002 * i, S.QBOX.upper + 0.002 * i)
        fresh = rb.SlackHints()
        kw = dict(u=S.QU[:6], w=w, dt=0.05, steps=6, substeps=4, method=V)
        cold = quadrotor.reach(box, hints=fresh, **kw)
        warm = quadrotor.reach(box, hints=hints, **kw)
        assert len(hints) == 6 * 5  # (one per micro-step)
        if i:
            cold_checks += fresh.checks
            warm_checks += hints.checks
        r = widths(warm) / widths(cold)
        assert (np.abs(r - 1) < 0.1).all(), r
        check(warm, quadrotor, box, S.QU[:6], S.signals(lo, hi, 6 * S.FINE), 0.05, seed=i)
    assert warm_checks < cold_checks, (warm_checks, cold_checks)
    # copies start empty (a cache of the work); hints of another problem (another n) are ignored
    import copy
    import pickle
    assert len(copy.deepcopy(hints)) == 0 and len(pickle.loads(pickle.dumps(hints))) == 0 and len(hints) == 30
    bw = rb.ConstantBounds([-3.0], [3.0])
    kw = dict(u=S.BU[:6], w=bw, dt=0.05, steps=6, substeps=4, method=V)
    cold = bike.reach(S.BBOX, **kw)
    mixed_up = bike.reach(S.BBOX, hints=hints, **kw)  # (the quadrotor's hints: n = 6, not 4)
    np.testing.assert_array_equal(mixed_up.lower, cold.lower)
    np.testing.assert_array_equal(mixed_up.upper, cold.upper)
    check(mixed_up, bike, S.BBOX, S.BU[:6], S.signals(bw.lower, bw.upper, 6 * S.FINE), 0.05, count=2000)


def test_bicycle_interval_disturbance_table_and_inputs(bike):
    lo, hi = np.array([-3.0]), np.array([3.0])
    tube = bike.reach(S.BBOX, u=S.BU, w=rb.ConstantBounds(lo, hi), dt=0.01, steps=160, method=V)
    check(tube, bike, S.BBOX, S.BU, S.signals(lo, hi, 160 * S.FINE), 0.01, count=4000)
    # the icy road's input-dependent table (face mode)
    a = np.linspace(-30, 5, 71)
    margin = 0.8 * 0.5 * (a[1] - a[0]) + 0.2
    table = rb.GridBounds([rb.GridTable("u0", a, -0.8 * a - margin, -0.8 * a + margin)])
    tube = bike.reach(S.BBOX, u=S.BU, w=table, dt=0.01, steps=160, method=V)

    def f(x, u, w, t):
        X, Y, psi, v = x
        beta = rb.atan(3.3 / 5.5 * rb.tan(u[1]))
        return [v * rb.cos(psi + beta), v * rb.sin(psi + beta), v / 3.3 * rb.sin(beta), u[0] - 0.8 * u[0] + w[0]]

    check(tube, rb.System(f, n=4, m=2, p=1), S.BBOX, S.BU, S.signals([-0.2], [0.2], 160 * S.FINE), 0.01, count=3000,
          seed=1)
    # inputs known to intervals only
    ulo, uhi = S.BU - [1.0, 0.05], S.BU + [1.0, 0.05]
    lo, hi = np.array([-1.0]), np.array([1.0])
    tube = bike.reach(S.BBOX, u=(ulo, uhi), w=rb.ConstantBounds(lo, hi), dt=0.01, steps=160, method=V)
    ulo_f, uhi_f = np.repeat(ulo, S.FINE, 0), np.repeat(uhi, S.FINE, 0)

    def inputs(k, g):
        s = rb.montecarlo.disturbance_signals(np.zeros(2), np.ones(2), k, 160 * S.FINE, g)
        return ulo_f + s * (uhi_f - ulo_f)

    check(tube, bike, S.BBOX, None, S.signals(lo, hi, 160 * S.FINE), 0.01, count=3000, seed=2, inputs=inputs)


@pytest.mark.parametrize("mode", MODES)
def test_equilibrium_example(mode, equilibrium_system):
    lo, hi = np.array([-0.5]), np.array([0.5])
    tube = equilibrium_system.reach(S.EBOX, w=rb.ConstantBounds(lo, hi), dt=0.01, steps=200, disturbance=mode,
                                    method=V)
    check(tube, equilibrium_system, S.EBOX, None, S.signals(lo, hi, 200 * S.FINE), 0.01, count=5000)
    m = 2.0
    x = np.linspace(-3, 3, 121)
    table = rb.GridBounds([rb.GridTable("x0", x, -m * np.abs(x), m * np.abs(x))])
    tube = equilibrium_system.reach(S.EBOX, w=table, dt=0.01, steps=200, disturbance=mode, method=V)

    def f(xs, u, s, t):
        x1, x2 = xs
        w = m * x1 * s[0]
        return [-x1 - x1**3 - x2 - w, -x2 - x2**3 + x1 + w**3]

    check(tube, rb.System(f, n=2, p=1), S.EBOX, None, S.signals([-1.0], [1.0], 200 * S.FINE), 0.01, count=5000,
          seed=1)


@pytest.mark.parametrize("mode", MODES)
def test_bounds_over_a_linear_output(mode):
    noise = 0.02
    tube = S.rotated_system(False).reach(S.LBOX, w=S.output_table(noise), dt=0.01, steps=200, disturbance=mode,
                                         method=V)
    check(tube, S.rotated_system(True), S.LBOX, None, S.signals([-noise], [noise], 200 * S.FINE), 0.01)


def test_traffic_chain():
    n = 10
    s = S.traffic_chain(n)
    box = rb.Box(50.0 + np.arange(n) % 7, 55.0 + np.arange(n) % 7)
    wl, wh = np.array([20.0]), np.array([30.0])
    tube = s.reach(box, w=rb.ConstantBounds(wl, wh), dt=0.01, steps=200, method=V)
    check(tube, s, box, None, S.signals(wl, wh, 200 * S.FINE), 0.01, count=2000)


@pytest.mark.parametrize("mode", MODES)
def test_random_expressions(mode):
    """The random-expression family (kinks of abs, min, max, clip, products changing sign)."""
    rng = np.random.default_rng(99)
    for k in range(10):
        s, n, p = S.random_system(rng)
        box = rb.Box.from_center(rng.uniform(-1, 1, n), rng.uniform(0.0, 0.3, n))
        lo, hi = -rng.uniform(0, 0.5, p), rng.uniform(0, 0.5, p)
        tube = s.reach(box, w=rb.ConstantBounds(lo, hi), dt=0.01, steps=100, disturbance=mode, method=V)
        check(tube, s, box, None, S.signals(lo, hi, 100 * S.FINE), 0.01, count=1000, seed=k)


def test_the_kink_case_where_plain_rk4_misses():
    """System 7 of the random family at dt = 0.01 (``test_plain_rk4_misses_at_a_kink``): the plain
    RK4 tube misses a true trajectory by ~2e-7; the validated tube contains all of them, at the
    samples and inside every step, and is barely wider than RK4's."""
    rng = np.random.default_rng(99)
    for _ in range(8):
        s, n, p = S.random_system(rng)
        box = rb.Box.from_center(rng.uniform(-1, 1, n), rng.uniform(0.0, 0.3, n))
        lo, hi = -rng.uniform(0, 0.5, p), rng.uniform(0, 0.5, p)
    w = rb.ConstantBounds(lo, hi)
    sig = S.signals(lo, hi, 100 * S.FINE)
    plain = s.reach(box, w=w, dt=0.01, steps=100, inflate=False)
    r = monte_carlo_escape(plain, s, box, signals=sig, dt=0.01, fine=S.FINE, count=1000, rng=7, tol=S.TOL)
    assert r.escapes >= 1, "the pinned case: plain RK4 misses"
    tube = s.reach(box, w=w, dt=0.01, steps=100, method=V)
    check(tube, s, box, None, sig, 0.01, count=S.COUNT, seed=7)
    inflated = s.reach(box, w=w, dt=0.01, steps=100)
    ratio = (tube.upper[-1] - tube.lower[-1]) / (inflated.upper[-1] - inflated.lower[-1])
    print(f"kink case: validated / inflate=True RK4 final widths {np.round(ratio, 6)}, plain RK4 missed by "
          f"{r.worst:.2e}")
    assert (ratio >= 1 - 1e-6).all() and (ratio < 1.01).all()


def test_exact_tubes_of_linear_systems_are_contained():
    """x' = A x + w with A Metzler (the exact tube in closed form) and x' = k cos(t) + w (time
    varying): the validated tube contains the exact one at every sample and within O(dt^2)."""
    from scipy.linalg import expm

    A = np.array([[-1.0, 0.5], [0.5, -1.0]])
    s = rb.System(lambda x, u, w, t: [A[0, 0] * x[0] + A[0, 1] * x[1] + w[0], A[1, 0] * x[0] + A[1, 1] * x[1] + w[1]],
                  n=2, p=2)
    box = rb.Box([0.5, -0.5], [1.0, 0.5])
    tube = s.reach(box, w=rb.ConstantBounds([-0.1, -0.1], [0.1, 0.1]), dt=0.01, steps=100, method=V)
    for k, t in enumerate(tube.times):
        E = expm(A * t)
        forced = np.linalg.solve(A, (E - np.eye(2)) @ np.array([0.1, 0.1]))
        lo, hi = E @ box.lower - forced, E @ box.upper + forced
        assert (tube.lower[k] <= lo).all() and (tube.upper[k] >= hi).all(), k
        # the slack: about dt^2 |x''| / 2 per unit time (|x''| ~ 1 here)
        assert (lo - tube.lower[k] < 6e-5).all() and (tube.upper[k] - hi < 6e-5).all()
    tv = rb.System(lambda x, u, w, t: [rb.param("k", 2.0) * rb.cos(t) + w[0]], n=1, p=1)
    tube = tv.reach(rb.Box([0.0], [0.5]), w=rb.ConstantBounds([-0.1], [0.1]), dt=0.01, steps=100, t0=0.3,
                    params={"k": 3.0}, method=V, substeps=2)
    tt = tube.times
    exact_hi = 0.5 + 3 * (np.sin(tt) - np.sin(0.3)) + 0.1 * (tt - 0.3)
    exact_lo = 3 * (np.sin(tt) - np.sin(0.3)) - 0.1 * (tt - 0.3)
    assert (tube.upper[:, 0] >= exact_hi).all() and (tube.lower[:, 0] <= exact_lo).all()
    assert (tube.upper[:, 0] - exact_hi < 1e-4).all() and (exact_lo - tube.lower[:, 0] < 1e-4).all()
    ti = tube.inner_times
    assert (tube.inner_upper[..., 0] >= 0.5 + 3 * (np.sin(ti) - np.sin(0.3)) + 0.1 * (ti - 0.3)).all()


def widths(tube):
    return tube.upper[-1] - tube.lower[-1]


def test_tightness_against_inflated_rk4(quadrotor, bike):
    """dt = 0.01: the validated final box within 1.5x the inflate=True RK4 box, per state, on the
    README quadrotor, the bicycle manoeuvre and the icy-road GP table of ch. 2.6.1."""
    from reachbox.gp import GaussianProcess, GPBounds

    t = np.arange(200) * 0.01
    u = np.stack([9.81 + 2.0 * np.sin(np.pi * t), 0.8 * np.cos(np.pi * t)], -1)
    qbox = rb.Box.from_center(np.zeros(6), [0.1, 0.1, 0.1, 0.1, 0.05, 0.05])
    wind = rb.ConstantBounds([-0.5, -0.5], [0.5, 0.5])
    cases = {"quadrotor": (quadrotor, qbox, u, wind, 200)}
    cases["bicycle"] = (bike, S.BBOX, S.BU, rb.ConstantBounds([-3.0], [3.0]), 160)
    gp = GaussianProcess(11.0, 45.0, 0.1**2)
    U = maneuver(np.arange(160) * 0.01)
    rng = np.random.default_rng(0)
    for a in U[::10, 0][:6]:
        gp.add([[a]], [-0.8 * a + 0.1 * rng.normal()])
    table = GPBounds([gp], ["u0"], [np.linspace(-30.0, 5.0, 351)], sqrt_beta=3.0, monotone=True).update()
    cases["icy road"] = (bike, rb.Box([-0.5, -0.5, -0.05, 20.0], [0.5, 0.5, 0.05, 20.0]), U, table, 160)
    for name, (sys, box, uu, w, steps) in cases.items():
        rk = sys.reach(box, u=uu, w=w, dt=0.01, steps=steps)
        va = sys.reach(box, u=uu, w=w, dt=0.01, steps=steps, method=V)
        wr, wv = widths(rk), widths(va)
        ratio = np.where(wr > 0, wv / np.where(wr > 0, wr, 1), 1.0)
        print(f"{name}: validated / inflate=True RK4 final widths {np.round(ratio, 5)}")
        assert (va.lower[-1] <= rk.lower[-1] + 1e-6).all() and (va.upper[-1] >= rk.upper[-1] - 1e-6).all()
        assert ratio.max() <= 1.5, (name, ratio)
        assert (wv[wr == 0] < 1e-9).all()


def test_batches_and_records():
    q = S.planar_quadrotor()
    w = rb.ConstantBounds([-0.5, -0.5], [0.5, 0.5])
    lo = np.stack([S.QBOX.lower + 0.01 * i for i in range(5)])
    hi = lo + (S.QBOX.upper - S.QBOX.lower)
    batch = q.reach_batch(lo, hi, u=S.QU, w=w, dt=0.01, steps=100, method=V)
    assert batch.step_lower.shape == (5, 100, 6)
    for i in (0, 4):
        one = q.reach(rb.Box(lo[i], hi[i]), u=S.QU, w=w, dt=0.01, steps=100, method=V)
        np.testing.assert_array_equal(batch[i].lower, one.lower)
        np.testing.assert_array_equal(batch[i].step_upper, one.step_upper)
    final = q.reach(S.QBOX, u=S.QU, w=w, dt=0.01, steps=100, method=V, record="final")
    full = q.reach(S.QBOX, u=S.QU, w=w, dt=0.01, steps=100, method=V)
    np.testing.assert_array_equal(final.lower[-1], full.lower[-1])
    np.testing.assert_array_equal(final.step_lower[-1], full.step_lower[-1])
    assert q.reach(S.QBOX, u=S.QU, w=w, dt=0.01, steps=100).step_lower is None


def test_bad_input_and_unprovable_steps():
    s = rb.System(lambda x, u, w, t: [-rb.sqrt(x[0])], n=1)
    # sqrt at 0 is not Lipschitz: RK4 returns a box, the validated tube refuses, naming the step
    s.reach(rb.Box([0.0], [1.0]), dt=0.01, steps=5)
    with pytest.raises(ValueError, match="could not prove step 1"):
        s.reach(rb.Box([0.0], [1.0]), dt=0.01, steps=5, method=V)
    s.reach(rb.Box([0.5], [1.0]), dt=0.01, steps=5, method=V)
    # the Jacobian-based embedding proves it: its slope enclosure [-inf, -1/2] is unbounded on the
    # side that only lowers the lower face's bound (f(c) + M (0 - c) has a finite lower end); the
    # exact ends 0 and (1 - t / 2)^2 are inside
    t = s.reach(rb.Box([0.0], [1.0]), dt=0.01, steps=5, method=V, embedding="mixed-jacobian")
    assert (t.lower[:, 0] <= 0).all() and (t.upper[:, 0] >= (1 - t.times / 2) ** 2).all()
    q = S.planar_quadrotor()
    w = rb.ConstantBounds([-0.5, -0.5], [0.5, 0.5])
    with pytest.raises(ValueError, match="substeps <= 255"):
        q.reach(S.QBOX, u=S.QU, w=w, dt=0.01, steps=100, method=V, substeps=300)
    with pytest.raises(ValueError, match="substeps <= 255"):
        q.reach(S.QBOX, u=S.QU, w=w, dt=0.01, steps=100, method=V, substeps=300, embedding="both")
    with pytest.raises(ValueError, match="validated"):
        q.reach(S.QBOX, u=S.QU[0], w=w, dt=0.01, steps=100, method=V, sensitivity=True)
    with pytest.raises(ValueError, match="validated"):
        q.prepare(dt=0.01, steps=10, w=w, method=V)
    with pytest.raises(ValueError, match="method"):
        q.reach(S.QBOX, u=S.QU, w=w, dt=0.01, steps=100, method="validate")


def test_large_steps_are_halved_not_swamped():
    """x' = -100 x + w at dt up to 0.1 (RK4 alone is unstable from dt ~ 0.028): the validated tube
    halves the steps it cannot prove tightly and stays sound and tight; the exact tube is
    -0.01 + (x0 + 0.01) e^{-100 t} .. 0.01 + (x0 - 0.01) e^{-100 t}."""
    s = rb.System(lambda x, u, w, t: [-100 * x[0] + w[0]], n=1, p=1)
    w = rb.ConstantBounds([-1.0], [1.0])
    for dt in (0.02, 0.05, 0.1):
        tube = s.reach(rb.Box([1.0], [2.0]), w=w, dt=dt, steps=5, method=V)
        e = np.exp(-100 * tube.times)
        lo, hi = -0.01 + 1.01 * e, 0.01 + 1.99 * e
        assert (tube.lower[:, 0] <= lo).all() and (tube.upper[:, 0] >= hi).all(), dt
        assert tube.upper[-1, 0] - hi[-1] < 0.5 * (hi[-1] - lo[-1]), (dt, tube.upper[-1, 0], hi[-1])
    rk4 = s.reach(rb.Box([1.0], [2.0]), w=w, dt=0.1, steps=5)
    assert rk4.upper[-1, 0] - rk4.lower[-1, 0] > 1e6  # RK4's amplification at -100 dt = -10 is 291


# ------------------------------------------------------------------ the Jacobian-based embedding

def check_loop(tube, f, n, m, p, K, box, u, sig, dt, count=S.COUNT, seed=0):
    """closed_loop_escape on a validated mixed-Jacobian tube (its step enclosures checked too)."""
    assert tube.step_lower is not None and tube.step_lower.shape == (tube.steps, n)
    r = MT.check_closed_loop(tube, f, n, m, p, K, box, u, sig, dt, count=count, seed=seed)
    assert (tube.step_lower <= np.minimum(tube.lower[:-1], tube.lower[1:])).all()
    assert (tube.step_upper >= np.maximum(tube.upper[:-1], tube.upper[1:])).all()
    return r


def mixed_ratio(system, box, **kw):
    """The validated tube and its final width over the inflate=True RK4 tube's, per state."""
    va = system.reach(box, method=V, **kw)
    rk = system.reach(box, **kw)
    np.testing.assert_array_equal(va.reference, rk.reference)
    return va, widths(va) / widths(rk)


# (face mode with the Jacobian-based embedding alone meets Jacobian entries of exactly [0, 0] in
# the step check: the case that once recursed forever in `Band::scale`)
PAIRS = [(mode, embedding) for embedding in ("mixed-jacobian", "both") for mode in MODES]


@pytest.mark.parametrize("mode,embedding", PAIRS)
def test_mixed_jacobian_quadrotor_wind_table(mode, embedding, quadrotor):
    noise = 0.05
    tube, ratio = mixed_ratio(quadrotor, MT.QBOX, u=MT.QU, w=MT.wind_table(noise), dt=0.01, steps=100,
                              disturbance=mode, embedding=embedding)
    assert (ratio >= 1 - 1e-9).all() and (ratio < 1.02).all(), ratio
    check_loop(tube, MT.quad_true, 6, 2, 2, None, MT.QBOX, MT.QU, MT.signals([-noise] * 2, [noise] * 2, 100 * S.FINE),
               0.01)


@pytest.mark.parametrize("mode,embedding", PAIRS)
def test_mixed_jacobian_bicycle(mode, embedding, bike):
    u = maneuver(np.arange(100) * 0.01)
    lo, hi = np.array([-2.0]), np.array([2.0])
    tube, ratio = mixed_ratio(bike, MT.BBOX, u=u, w=rb.ConstantBounds(lo, hi), dt=0.01, steps=100,
                              disturbance=mode, embedding=embedding)
    assert (ratio >= 1 - 1e-9).all() and (ratio < 1.02).all(), ratio

    def f(x, u, w, t):
        X, Y, psi, v = x
        beta = rb.atan(3.3 / 5.5 * rb.tan(u[1]))
        return [v * rb.cos(psi + beta), v * rb.sin(psi + beta), v / 3.3 * rb.sin(beta), u[0] + w[0]]

    check_loop(tube, f, 4, 2, 1, None, MT.BBOX, u, MT.signals(lo, hi, 100 * S.FINE), 0.01, seed=1)


def lqr_wind_loop():
    """The LQR loop of eq. 6.17 (test_mixed_tubes): gain, model, its wind table (-/+ noise and the
    grid's margin), the true closed-loop field and the noise."""
    K = MT.lqr_gain()
    model = rb.System(MT.body_frame(None), n=5, m=2, p=1)
    z = np.linspace(-10, 10, 401)
    noise = 0.05
    margin = 0.5 * (z[1] - z[0]) + noise
    table = rb.GridBounds([rb.GridTable("x2", z, 0.5 * np.sin(2 * z) - margin, 0.5 * np.sin(2 * z) + margin)])
    return K, model, table, MT.body_frame(lambda zz: 0.5 * rb.sin(2 * zz)), noise


@pytest.mark.parametrize("mode,embedding", PAIRS)
def test_mixed_jacobian_lqr_closed_loop(mode, embedding):
    """The LQR closed loop of eq. 6.17 with its wind table (test_mixed_tubes): a tube that grows
    ~1.7x per 0.1 s, where the bounds over each step's hull cost most (<= 1.12x RK4's width)."""
    K, model, table, f_true, noise = lqr_wind_loop()
    box = rb.Box.from_center([0.5, 0.0, 1.0, 0.0, 0.1], [0.05, 0.05, 0.05, 0.05, 0.02])
    dt, steps = 0.01, 60
    xr, ur = MT.lqr_reference(model, box.center, K, lambda zz: 0.5 * np.sin(2 * zz), dt, steps)
    tube, ratio = mixed_ratio(model, box, u=ur, w=table, dt=dt, steps=steps, disturbance=mode,
                              embedding=embedding, feedback=K, reference=xr)
    assert (ratio >= 1 - 1e-9).all() and (ratio < 1.12).all(), ratio
    check_loop(tube, f_true, 5, 2, 1, K, box, ur, MT.signals([-noise], [noise], steps * S.FINE), dt, seed=2)


def test_slack_hints_over_a_sequence_of_closed_loop_tubes():
    """``hints=rb.SlackHints()`` carried over the LQR loop's tubes from five nearby boxes at 0.05 s
    steps (the ASIF's backup setting): each hinted tube holds 10^3 true closed-loop trajectories
    (step enclosures included), and after the first they make about half the checks of their cold
    twins and are no wider."""
    K, model, table, f_true, noise = lqr_wind_loop()
    dt, steps = 0.05, 8
    hints = rb.SlackHints()
    assert len(hints) == 0 and hints.checks == 0 and "SlackHints" in repr(hints)
    cold_checks, warm_checks = 0, 0
    for i in range(5):
        box = rb.Box.from_center([0.5 + 0.01 * i, 0.0, 1.0, 0.0, 0.1], [0.02, 0.02, 0.02, 0.02, 0.01])
        xr, ur = MT.lqr_reference(model, box.center, K, lambda zz: 0.5 * np.sin(2 * zz), dt, steps)
        kw = dict(u=ur, w=table, dt=dt, steps=steps, embedding="mixed-jacobian", feedback=K, reference=xr, method=V)
        fresh = rb.SlackHints()
        cold = model.reach(box, hints=fresh, **kw)
        warm = model.reach(box, hints=hints, **kw)
        assert len(hints) == steps
        if i:
            cold_checks += fresh.checks
            warm_checks += hints.checks
        # (measured: 0.80-0.94x, the cold tube's first slacks overshoot; not a property of hints)
        assert (widths(warm) <= 1.05 * widths(cold)).all(), widths(warm) / widths(cold)
        check_loop(warm, f_true, 5, 2, 1, K, box, ur, MT.signals([-noise], [noise], steps * S.FINE), dt, count=1_000,
                   seed=i)
    assert warm_checks <= 0.6 * cold_checks, (warm_checks, cold_checks)  # (measured 34 against 76)
    hints.clear()
    assert len(hints) == 0
    # hints belong to validated tubes
    with pytest.raises(ValueError, match="hints apply"):
        model.reach(box, hints=hints, **{**kw, "method": "rk4"})
    with pytest.raises(TypeError, match="hints must be"):
        model.reach(box, hints=object(), **kw)


def test_mixed_jacobian_random_systems_with_feedback():
    for k, s, K, box, lo, hi, u in MT.random_feedback_problems(18):
        tube = s.reach(box, u=u, w=rb.ConstantBounds(lo, hi), dt=0.01, steps=100, disturbance=MODES[k % 2],
                       embedding=("mixed-jacobian", "both")[k // 5], feedback=K, method=V, substeps=k % 3)
        check_loop(tube, s.model_function, s.n, s.m, s.p, K, box, u, MT.signals(lo, hi, 100 * S.FINE), 0.01,
                   count=1_000, seed=k)


def test_mixed_jacobian_example_742_and_stop():
    xr, ur, eq730, b730, eq741 = MT.example_742()
    box = rb.Box([4.75], [5.25])
    kw = dict(u=ur, dt=0.01, steps=200, embedding="mixed-jacobian", feedback=[[-1.0]], reference=xr[:, None])
    t741, ratio = mixed_ratio(eq741, box, w=rb.ConstantBounds([-1.0], [1.0]), **kw)
    assert ratio[0] < 1.001, ratio
    # eq. 7.30 in box mode bounds w over each step's hull of a box the reference sweeps at speed 5:
    # the one first-order loss (4.3 % here at dt = 0.01, 2.4 % with substeps=1)
    t730, ratio = mixed_ratio(eq730, box, w=b730, disturbance="box", **kw)
    assert ratio[0] < 1.06, ratio
    f_true = lambda x, u, d, t: [x[0] + u[0] - x[0] + d[0]]
    for t in (t730, t741):
        check_loop(t, f_true, 1, 1, 1, np.array([[-1.0]]), box, ur, MT.signals([-1.0], [1.0], 200 * S.FINE), 0.01,
                   count=2_000)
    # stopped at eq. 6.13's exit (the RTA layer's call): the rows integrated, step enclosures with them
    cut = eq730._reach_mixed(box, ur, b730, 0.01, 200, V, "box", 0, 0.0, True, None, "mixed-jacobian",
                             xr[:, None], [[-1.0]], None, stop=1.0)
    rows = cut.lower.shape[0]
    assert rows < 201 and cut.step_lower.shape == (rows - 1, 1) and cut.reference.shape == (rows, 1)
    np.testing.assert_array_equal(cut.lower, t730.lower[:rows])
