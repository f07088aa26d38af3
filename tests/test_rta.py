"""Runtime assurance (thesis ch. 6): controlled-invariant tubes (eqs. 6.7-6.10) checked by Monte
Carlo against the true closed loop under the assurance law eq. 6.19 and worst-case disturbance
signals inside the bounds; LQR references (engine and Python roll-outs agree); Algorithm 4's
closed loop on a landing; bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

import reachbox as rb
from reachbox.gp import GaussianProcess, GPBounds
from reachbox.models import body_frame_multirotor
from reachbox.montecarlo import disturbance_signals
from reachbox.rta import GPMeans, LQRReference, TrackingRTA, controlled_tube, lqr_gain
from reachbox.studies import rta_landing as L

G = 9.81


def wind_setup(observations=(6.0, 5.0, 4.0)):
    _, g = L.true_wind(0)
    gp = GaussianProcess([L.LS], L.SF, L.SN ** 2)
    z = np.array(observations)
    gp.fit(z[:, None], [g(v) for v in z])
    bounds = GPBounds([gp], ["x2"], [L.GRID], sqrt_beta=3.0, outside=(-L.OUTSIDE, L.OUTSIDE))
    return g, gp, bounds


def body_f(x, u, w):
    """eq. 6.17 on arrays (..., 5), (..., 2), (...,)."""
    y, h, z, v, th = np.moveaxis(x, -1, 0)
    c, s = np.cos(th), np.sin(th)
    return np.stack([h * c - v * s, -G * s + w * c, h * s + v * c, u[..., 0] - G * c - w * s, u[..., 1]], -1)


def numpy_step_ranges(model, tube, u_lo, u_hi, w):
    """The interval extension of f over each step's hull of two boxes with inputs (steps, m) and
    the reference's slope: the numpy formulas the engine's hold speeds / feedback rates replace."""
    lo, hi, ref = tube.lower, tube.upper, tube.reference
    h_lo, h_hi = np.minimum(lo[:-1], lo[1:]), np.maximum(hi[:-1], hi[1:])
    w_lo, w_hi = rb.bounds._query(rb.bounds.as_bounds(w, model.p)._core, h_lo, h_hi, u_lo, u_hi)
    f_lo, f_hi = model._tape.eval_interval(h_lo, h_hi, np.ascontiguousarray(u_lo), np.ascontiguousarray(u_hi), w_lo, w_hi,
                                           np.ascontiguousarray(ref.times[:-1]), model._params.vector(None),
                                           np.ascontiguousarray(ref.times[1:]))
    return f_lo, f_hi, np.diff(ref.x, axis=0) / ref.dt


def test_controlled_tube_contains_the_true_closed_loop():
    """10^4 true trajectories from a box under eq. 6.19 sampled every 1 ms and held (the tube's
    hold margins) with disturbance signals (uniform, bang-bang, vertex) inside the GP table's
    bounds at the true state: none leaves the tube at any of its samples."""
    _, gp, gpb = wind_setup()
    model = body_frame_multirotor(G)
    bounds = gpb.update()
    ref = LQRReference(model, L.TARGET, [G, 0.0], L.Q, L.R, L.U_BOUNDS, trim=L.hover_trim, error_clip=L.ERROR_CLIP)
    x0 = np.array([-1.0, 0.2, 5.0, -0.3, 0.05])
    steps, dt, fine = 150, 0.01, 10
    r = ref.generate(x0, t0=0.0, dt=dt, steps=steps, w_mean=GPMeans(gpb))
    box = rb.Box.from_center(x0, [0.01, 0.01, 0.01, 0.02, 0.005])
    h = dt / fine
    tube = controlled_tube(model, r, L.U_BOUNDS, bounds, x0=box, band=L.BAND, hold=h)
    assert tube.authority.state == (3, 4)
    assert np.all(tube.margin[[3, 4]] > 0) and np.all(tube.margin[[0, 1, 2]] == 0)
    k = tube.steps  # the engine's hold speeds: the numpy formula's bits
    f_lo, f_hi, slope = numpy_step_ranges(model, tube, np.tile(L.U_BOUNDS[0], (k, 1)), np.tile(L.U_BOUNDS[1], (k, 1)),
                                          bounds)
    speed = (np.maximum(f_hi, slope) - np.minimum(f_lo, slope)).max(axis=0)
    np.testing.assert_array_equal(tube.margin[[3, 4]], h * speed[[3, 4]] * 1.01)
    assert np.all(tube.margin < np.maximum(L.BAND, 1e-300))
    with pytest.raises(ValueError, match="not below its band"):
        controlled_tube(model, r, L.U_BOUNDS, bounds, x0=box, band=[0, 0, 0, 0.05, 0.004], hold=h)
    assert np.all(tube.lower <= r.x) and np.all(r.x <= tube.upper)
    width = tube.upper - tube.lower
    assert width[-1, 1] > width[0, 1]  # h has no input: its faces open with the wind's uncertainty
    count = 10_000
    rng = np.random.default_rng(3)
    x = box.sample(count, rng, corners=True)
    c = disturbance_signals([0.0], [1.0], count, steps * fine, rng)[..., 0]
    escapes, worst = 0, 0.0

    def rhs(s, u, ck):
        lo, hi = bounds.query(s, s)
        return body_f(s, u, lo[:, 0] + ck * (hi[:, 0] - lo[:, 0]))

    for k in range(steps * fine):
        if k % fine == 0:
            j = k // fine
            gap = np.maximum(tube.lower[j] - x, x - tube.upper[j]).max()
            worst = max(worst, float(gap))
            escapes += int((np.maximum(tube.lower[j] - x, x - tube.upper[j]).max(axis=1) > 1e-9).sum())
        u = tube.control(k * h, x)
        assert np.all(u >= L.U_BOUNDS[0]) and np.all(u <= L.U_BOUNDS[1])
        ck = c[:, k]
        k1 = rhs(x, u, ck)
        k2 = rhs(x + 0.5 * h * k1, u, ck)
        k3 = rhs(x + 0.5 * h * k2, u, ck)
        k4 = rhs(x + h * k3, u, ck)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    gap = np.maximum(tube.lower[-1] - x, x - tube.upper[-1]).max(axis=1)
    escapes += int((gap > 1e-9).sum())
    assert escapes == 0, f"{escapes} trajectory samples leave the tube (worst by {max(worst, gap.max()):.3e})"


def test_assurance_law_eq_6_19():
    _, _, gpb = wind_setup()
    model = body_frame_multirotor(G)
    ref = LQRReference(model, L.TARGET, [G, 0.0], L.Q, L.R, L.U_BOUNDS)
    r = ref.generate([0.0, 0.0, 1.0, 0.0, 0.0], t0=0.0, dt=0.01, steps=50, w_mean=GPMeans(gpb))
    tube = controlled_tube(model, r, L.U_BOUNDS, gpb.update(), band=L.BAND)
    t = 0.2
    lo, hi = tube.box_at(t)
    xr, ur = r.at(t)
    # on the reference: the reference input; on the faces of v / th: full authority pushing back
    np.testing.assert_allclose(tube.control(t, xr), ur)
    x = np.array([xr, xr, xr, xr])
    x[0, 3], x[1, 3], x[2, 4], x[3, 4] = hi[3], lo[3], hi[4], lo[4]
    u = tube.control(t, x)
    assert u[0, 0] == L.U_BOUNDS[0][0] and u[1, 0] == L.U_BOUNDS[1][0]
    assert u[2, 1] == L.U_BOUNDS[0][1] and u[3, 1] == L.U_BOUNDS[1][1]
    # half way to the upper face: u_r + (1/2)^3 (u_lo - u_r)
    x = xr.copy()
    x[3] = xr[3] + 0.5 * (hi[3] - xr[3])
    assert tube.control(t, x)[0] == pytest.approx(ur[0] + 0.125 * (L.U_BOUNDS[0][0] - ur[0]))


def test_engine_reference_equals_python_rollout():
    _, _, gpb = wind_setup()
    model = body_frame_multirotor(G)
    ref = LQRReference(model, L.TARGET, [G, 0.0], L.Q, L.R, L.U_BOUNDS, trim=L.hover_trim, error_clip=L.ERROR_CLIP)
    means = GPMeans(gpb)
    x0 = [-4.0, 0.0, 6.0, 0.0, 0.1]
    fast = ref.generate(x0, t0=1.0, dt=0.01, steps=300, w_mean=means)
    slow = ref.generate(x0, t0=1.0, dt=0.01, steps=300, w_mean=means.__call__)
    np.testing.assert_allclose(fast.x, slow.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.u, slow.u, rtol=0, atol=1e-9)
    assert fast.times[0] == 1.0 and fast.x.shape == (301, 5)
    # the trim shifts the target with the mean wind at it: the LQR settles on the tilted hover
    w = means(L.TARGET)
    assert ref._now[0][4] == pytest.approx(math.atan2(w[0], G))
    long = ref.generate([0.0, 0.0, -0.5, 0.0, 0.0], t0=0.0, dt=0.01, steps=3000, w_mean=means)
    np.testing.assert_allclose(long.x[-1], ref._now[0], atol=1e-3)
    # x' = x^2 + u + w from x = 10 with |u| <= 1: finite escape time, in the engine and in Python
    gp = GaussianProcess([1.0], 1.0, 0.01)
    gp.fit(np.array([[0.0]]), [0.1])
    blow = rb.System(lambda x, u, w, t: [x[0] * x[0] + u[0] + w[0]], n=1, m=1, p=1)
    bref = LQRReference(blow, [0.0], [0.0], [[1.0]], [[1.0]], ([-1.0], [1.0]))
    bmeans = GPMeans(GPBounds([gp], ["x0"], [np.linspace(-5, 5, 11)], sqrt_beta=3.0))
    for w_mean in (bmeans, bmeans.__call__):
        with pytest.raises(ValueError, match="the reference diverged"), np.errstate(over="ignore"):
            bref.generate([10.0], t0=0.0, dt=0.01, steps=100, w_mean=w_mean)


def test_native_means_are_the_traced_expressions_bit_for_bit():
    """GPMeans.native() (the engine's means of generate()) against the traced expressions at the
    same data: the same bits, for a time-invariant GP, a time-varying one over a linear coordinate
    and a constant part; rebuilt when observations arrive (no capacity, no re-tracing)."""
    from reachbox.bounds import LinearCoord

    _, g = L.true_wind(0)
    gp = GaussianProcess([L.LS], L.SF, L.SN ** 2)
    gp.fit(np.array([[6.0], [5.0], [4.0]]), [g(6.0), g(5.0), g(4.0)])
    tv = GaussianProcess([0.7], 1.3, 0.01, time_decay=0.2, window=9)
    tv.fit(np.array([[1.0], [2.5]]), [0.4, -0.3], [0.0, 0.5])
    coord = LinearCoord({0: 0.5, 2: 1.0})
    bounds = GPBounds([gp, (-1.0, 3.0), tv], ["x2", "x0", [coord]], [L.GRID, None, [np.linspace(-20, 20, 81)]],
                      sqrt_beta=3.0)
    means = GPMeans(bounds)
    rng = np.random.default_rng(0)
    for added in range(3):
        cap = means.capacity()
        traced = rb.System(lambda x, u, w, t: means.expressions(x, t, cap) + [0.0, 0.0], n=5)
        traced.set_params(**means.params(cap))
        native = means.native()
        for x, t in zip(rng.uniform(-3, 7, (20, 5)), rng.uniform(0, 3, 20)):
            got = np.array(native(x, float(t)))
            np.testing.assert_array_equal(got, traced.eval(x, t=t)[:3])
            np.testing.assert_allclose(got, means(x, t), rtol=1e-10, atol=1e-12)  # (numpy's predict)
        assert got[1] == 1.0
        gp.add(np.array([[3.0 - added]]), [g(3.0 - added)])
        tv.add(np.array([[0.5 * added]]), [0.1], [1.0 + added])
        assert means.native() is not native  # (new data: rebuilt)
    assert means.native() is means.native()
    with pytest.raises(ValueError, match="disturbance 1"):
        rb._core.PosteriorMeans(2, [(0, 1.0)], [])


def test_traced_model_replay():
    s = body_frame_multirotor(G)
    loop = rb.System(lambda x, u, w, t: s.traced(x, [G + x[3], u[0]], [0.3 * x[2]], t), n=5, m=1)
    x = np.array([0.1, 0.2, 0.3, 0.4, 0.5])
    np.testing.assert_array_equal(loop.eval(x, [0.7]), s.eval(x, [G + 0.4, 0.7], [0.3 * 0.3]))


def test_tracking_rta_lands_within_eps():
    """Algorithm 4 on one wind (reduced rta-landing): lands, never over eps, never out of its tube,
    the wind always inside the bounds in force (Theorem 10's premise)."""
    run = L.fly(1, t_max=20.0)
    assert run["landed"] and run["state_in_landing_box"], run["landing_time"]
    assert run["steps_over_eps"] == 0 and run["tube_escapes"] == 0 and run["wind_outside_3_sigma"] == 0
    assert run["worst_deviation"] < L.EPS
    rec = run["recomputations"]
    assert len(rec) >= 3 and all(b["t"] > a["t"] for a, b in zip(rec, rec[1:]))
    assert [r["observations"] for r in rec] == list(range(1, len(rec) + 1))
    assert rec[-1]["t_land"] is not None
    rta = run["_rta"]
    last = rta.plan
    assert not rta.due(last.t_land) and rta.due(last.t_exit)  # a landed plan still ends at its t_r


def test_bad_input():
    model = body_frame_multirotor(G)
    _, _, gpb = wind_setup()
    ref = LQRReference(model, L.TARGET, [G, 0.0], L.Q, L.R, L.U_BOUNDS)
    with pytest.raises(ValueError, match="eps"):
        TrackingRTA(model, gpb, ref, 0.0)
    with pytest.raises(ValueError, match="eps"):
        TrackingRTA(model, gpb, ref, -1.0)
    with pytest.raises(ValueError, match="landing box"):
        TrackingRTA(model, gpb, ref, 0.3, land=rb.Box([1, -1, -1, -1, -1], [2, 1, 0, 1, 1]))
    with pytest.raises(ValueError, match="band"):
        TrackingRTA(model, gpb, ref, 0.3, band=[0, 0, 0, 0.3, 0])
    with pytest.raises(ValueError, match="land"):
        TrackingRTA(model, gpb, ref, 0.3, land=rb.Box([0], [1]))
    # an LQR that cannot stabilise: an unstable mode the input does not reach
    with pytest.raises(ValueError, match="stabilis"):
        lqr_gain([[1.0, 0.0], [0.0, -1.0]], [[0.0], [1.0]], [1.0, 1.0], [[1.0]])
    with pytest.raises(ValueError, match="Q must have shape"):
        lqr_gain(np.zeros((2, 2)), [[0.0], [1.0]], np.eye(3), [[1.0]])
    with pytest.raises(ValueError, match="target"):
        LQRReference(model, [0.0, 0.0], [G, 0.0], L.Q, L.R, L.U_BOUNDS)
    with pytest.raises(ValueError, match="u_target"):
        LQRReference(model, L.TARGET, [20.0, 0.0], L.Q, L.R, L.U_BOUNDS)
    r = ref.generate(L.X0, t0=0.0, dt=0.01, steps=20, w_mean=GPMeans(gpb))
    other = rb.System(lambda x, u, w, t: [u[0] + w[0]], n=1, m=1, p=1)
    with pytest.raises(ValueError, match="reference is for"):
        controlled_tube(other, r, ([-1.0], [1.0]), rb.ConstantBounds([-1.0], [1.0]))
    with pytest.raises(ValueError, match="band"):
        controlled_tube(model, r, L.U_BOUNDS, gpb.update(), band=[-1, 0, 0, 0, 0])
    with pytest.raises(ValueError, match="inputs leave"):
        controlled_tube(model, r, ([0.0, -1.0], [1.0, 1.0]), gpb.update())
    # an input acting on two states, and one whose effect changes sign over the tube
    two = rb.System(lambda x, u, w, t: [u[0] + w[0], x[0] + 2 * u[0]], n=2, m=1, p=1)
    flip = rb.System(lambda x, u, w, t: [x[0] * u[0] + w[0]], n=1, m=1, p=1)
    from reachbox.rta import Reference
    r2 = Reference(np.arange(3) * 0.1, np.zeros((3, 2)), np.zeros((2, 1)))
    with pytest.raises(ValueError, match="acts on states"):
        controlled_tube(two, r2, ([-1.0], [1.0]), rb.ConstantBounds([-0.1], [0.1]))
    r1 = Reference(np.arange(3) * 0.1, np.zeros((3, 1)), np.zeros((2, 1)))
    with pytest.raises(ValueError, match="changes sign"):
        controlled_tube(flip, r1, ([-1.0], [1.0]), rb.ConstantBounds([-0.1], [0.1]), x0=rb.Box([-0.5], [0.5]))


# ------------------------------------------------------------------ ch. 7: eq. 7.41 tubes, Algorithm 5

def test_residual_tables_bound_sigma_and_grow_with_time():
    """GPBounds(residual=True): the table over any point of a cell holds -/+ 3 sigma there; for a
    time-varying GP the tables only widen after the last observation (what the pieces rely on)."""
    _, g = L.true_wind(0)
    gp = GaussianProcess([L.LS], L.SF, L.SN ** 2, window=9, time_decay=0.25)
    z = np.array([6.0, 5.0, 4.5])
    gp.fit(z[:, None], [g(v) for v in z], [0.0, 0.4, 0.8])
    grid = np.linspace(-2, 10, 121)
    b = GPBounds([gp], ["x2"], [grid], sqrt_beta=3.0, residual=True)
    zs = np.random.default_rng(0).uniform(-2, 10, 2000)
    X = np.zeros((zs.size, 5))
    X[:, 2] = zs
    prev = None
    for t in (0.8, 1.0, 1.5, 3.0):
        lo, hi = b.update(t).query(X, X)
        _, sd = gp.predict(zs[:, None], t=t)
        assert np.all(lo[:, 0] <= -3 * sd) and np.all(3 * sd <= hi[:, 0])
        if prev is not None:
            assert np.all(lo <= prev[0] + 1e-12) and np.all(hi >= prev[1] - 1e-12)
        prev = (lo, hi)
    with pytest.raises(ValueError, match="residual"):
        GPBounds([gp], ["x2"], [grid], sqrt_beta=3.0, residual=True, clip=(0, 1))


def test_means_in_the_model_equal_the_gp():
    from reachbox.models import world_frame_multirotor
    from reachbox.rta import with_means

    _, g = L.true_wind(0)
    gp = GaussianProcess([L.LS], L.SF, L.SN ** 2, window=9, time_decay=0.25)
    z = np.array([6.0, 5.0, 4.5, 3.0])
    gp.fit(z[:, None], [g(v) for v in z], [0.0, 0.4, 0.8, 1.1])
    means = GPMeans(GPBounds([gp], ["x2"], [L.GRID], sqrt_beta=3.0, residual=True))
    cap = means.capacity()
    assert cap == 9
    base = world_frame_multirotor(G)
    model = with_means(base, means, cap)
    x, u = np.array([0.3, -0.2, 4.7, 0.1, 0.05]), np.array([9.0, 0.3])
    for t in (1.1, 1.7, 4.0):
        mu = gp.predict(np.array([[x[2]]]), return_std=False, t=t)[0]
        np.testing.assert_allclose(model.eval(x, u, [0.2], t=t, params=means.params(cap)),
                                   base.eval(x, u, [mu + 0.2], t=t), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(means(x, t), [mu], rtol=1e-12)


def world_setup(steps: int):
    """Eq. 7.45 with a GP (time-invariant) of the ch. 6 wind from three observations, its mean
    traced into the model (parameters set), the LQR reference of rta-tv-landing over ``steps``
    steps of 0.01 s, and the residual bounds -/+ 0.3."""
    from reachbox.models import world_frame_multirotor
    from reachbox.rta import with_means
    from reachbox.studies import rta_tv_landing as T

    _, g = L.true_wind(0)
    gp = GaussianProcess([L.LS], L.SF, L.SN ** 2)
    z = np.array([8.0, 7.0, 6.0])
    gp.fit(z[:, None], [g(v) for v in z])
    means = GPMeans(GPBounds([gp], ["x2"], [L.GRID], sqrt_beta=3.0, residual=True))
    cap = means.capacity()
    base = world_frame_multirotor(G)
    model = with_means(base, means, cap)
    model.set_params(**means.params(cap))
    ref = LQRReference(base, L.TARGET, T.U0, T.Q, T.R, T.U_BOUNDS, reserve=0.25, trim=L.hover_trim,
                       error_clip=L.ERROR_CLIP)
    r = ref.generate(T.X0, t0=0.0, dt=0.01, steps=steps, w_mean=means)
    return gp, model, ref, r, rb.ConstantBounds([-0.3], [0.3])


def test_feedback_tube_contains_the_true_closed_loop():
    """Eq. 7.41's tube of the LQR closed loop of eq. 7.45 (GP mean traced in, residual in
    -/+ 0.3): 10^4 true trajectories driven by u = u_r + K (x - x_r) under sampled residual signals
    stay inside it, and it is feedback_tube's tube."""
    from reachbox.montecarlo import closed_loop_escape
    from reachbox.rta import feedback_tube
    from reachbox.studies import rta_tv_landing as T

    steps = 60
    gp, model, ref, r, resid = world_setup(steps)
    ft = feedback_tube(model, r, ref.K, resid)
    box = rb.Box(T.X0, T.X0)
    tube = model.reach(box, u=r.u, w=resid, dt=0.01, steps=steps, embedding="mixed-jacobian", feedback=ref.K,
                       reference=r.x)
    np.testing.assert_array_equal(ft.lower, tube.lower)
    np.testing.assert_array_equal(ft.upper, tube.upper)
    alpha, zs = gp._alpha.copy(), gp.X[:, 0].copy()

    def true_f(x, u, w, t):
        wind = sum(a * L.SF * rb.exp(-0.5 * ((x[2] - c) / L.LS) ** 2) for a, c in zip(alpha, zs))
        return [x[1], -u[0] * rb.sin(x[4]) + wind + w[0], x[3], u[0] * rb.cos(x[4]) - G, u[1]]

    res = closed_loop_escape(tube, true_f, box, m=2, p=1, feedback=ref.K, u=r.u,
                             signals=lambda k, rng: disturbance_signals([-0.3], [0.3], k, steps * 10, rng),
                             dt=0.01, fine=10, count=10_000, rng=5, tol=1e-9)
    assert res.escapes == 0, f"{res.escapes} escapes (worst {res.worst:.3e})"
    assert ft.valid_until(0.7) >= 1


def test_tracking_rta_feedback_mode_lands():
    """Algorithm 5 on one time-varying wind (reduced rta-tv-landing)."""
    from reachbox.studies import rta_tv_landing as T

    run = T.fly(0, t_max=20.0)
    assert run["landed"] and run["state_in_landing_box"], run["landing_time"]
    assert run["steps_over_eps"] == 0 and run["tube_escapes"] == 0 and run["wind_outside_3_sigma"] == 0
    assert run["input_outside_bounds"] == 0 and run["worst_deviation"] < T.THRESHOLD
    rec = run["recomputations"]
    assert len(rec) >= 5 and max(r["observations"] for r in rec) == T.WINDOW  # the window is full and slides
    # the truth changes every second: the GP's window keeps the last 9 observations only
    assert run["_rta"].means.parts[0][2].n_observations == T.WINDOW
    with pytest.raises(ValueError, match="residual"):
        TrackingRTA(run["_rta"].system, wind_setup()[2], run["_rta"].reference, 0.7, mode="feedback")


def test_feedback_tube_with_a_held_law():
    """hold=T_s: 4000 true trajectories whose law u_r + K (x(t_i) - x_r(t_i)) is sampled every 1 ms
    and held (RK4 over each hold) stay inside the tube, which the continuous-law tube does not
    guarantee; a hold that does not divide the step is refused."""
    from reachbox.rta import feedback_tube
    from reachbox.studies import rta_tv_landing as T

    steps, dt, fine = 40, 0.01, 10
    gp, model, ref, r, resid = world_setup(steps)
    tube = feedback_tube(model, r, ref.K, resid, hold=dt / fine)
    free = feedback_tube(model, r, ref.K, resid)
    assert np.all(tube.lower <= free.lower) and np.all(tube.upper >= free.upper)
    alpha, zs = gp._alpha.copy(), gp.X[:, 0].copy()
    count = 4000
    rng = np.random.default_rng(11)
    d = disturbance_signals([-0.3], [0.3], count, steps * fine, rng)[..., 0]
    x = np.repeat(T.X0[None], count, axis=0)
    h = dt / fine

    def rhs(s, u, dk):
        wind = (alpha[None, :] * L.SF * np.exp(-0.5 * ((s[:, 2:3] - zs[None, :]) / L.LS) ** 2)).sum(1) + dk
        return np.stack([s[:, 1], -u[:, 0] * np.sin(s[:, 4]) + wind, s[:, 3], u[:, 0] * np.cos(s[:, 4]) - G,
                         u[:, 1]], -1)

    escapes = 0
    for k in range(steps * fine):
        t = k * h
        u = tube.control(t, x)  # sampled at t_i, held over the millisecond
        dk = d[:, k]
        k1 = rhs(x, u, dk)
        k2 = rhs(x + 0.5 * h * k1, u, dk)
        k3 = rhs(x + 0.5 * h * k2, u, dk)
        k4 = rhs(x + h * k3, u, dk)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if (k + 1) % fine == 0:
            j = (k + 1) // fine
            escapes += int((np.maximum(tube.lower[j] - x, x - tube.upper[j]).max(axis=1) > 1e-9).sum())
    assert escapes == 0
    with pytest.raises(ValueError, match="hold"):
        feedback_tube(model, r, ref.K, resid, hold=0.003)


def test_feedback_tube_rate_guess_passes_the_same_check():
    """A held law (1 ms samples) with the rate bound guessed: from zero (too low: more rounds),
    from the measured bound (one tube), from ten times it (one tube, a little wider): every result
    carries a bound that covers the rate measured on its own tube, contains the guess-free tube's
    bound where it settled, and a bad guess is a ValueError."""
    from reachbox.rta import feedback_tube
    from reachbox.rta.feedback import _rate_bound

    steps = 30
    _, model, ref, r, resid = world_setup(steps)
    free = feedback_tube(model, r, ref.K, resid, hold=0.001)
    assert free.rate is not None and free.rate.shape == (steps, 5)
    for guess in (np.zeros(5), free.rate.max(axis=0), 10 * free.rate.max(axis=0)):
        t = feedback_tube(model, r, ref.K, resid, hold=0.001, rate=guess)
        delta = 0.001 * t.rate @ np.abs(ref.K).T
        seen = _rate_bound(model, t, delta, ref.K, resid, None)
        assert np.all(seen <= t.rate)
        # the engine's rates: the numpy formula's bits
        tr = t.reference
        d_lo = np.minimum(t.lower[:-1], t.lower[1:]) - np.maximum(tr.x[:-1], tr.x[1:])
        d_hi = np.maximum(t.upper[:-1], t.upper[1:]) - np.minimum(tr.x[:-1], tr.x[1:])
        Kp, Km = np.maximum(ref.K, 0.0), np.minimum(ref.K, 0.0)
        u_lo = tr.u - delta + np.einsum("si,ji->sj", d_lo, Kp) + np.einsum("si,ji->sj", d_hi, Km)
        u_hi = tr.u + delta + np.einsum("si,ji->sj", d_hi, Kp) + np.einsum("si,ji->sj", d_lo, Km)
        f_lo, f_hi, slope = numpy_step_ranges(model, t, u_lo, u_hi, resid)
        np.testing.assert_allclose(seen, np.maximum(f_hi - slope, slope - f_lo), rtol=1e-12, atol=1e-12)
        assert np.all(t.rate >= guess)  # the guess is never lowered
    wide = feedback_tube(model, r, ref.K, resid, hold=0.001, rate=10 * free.rate.max(axis=0))
    assert np.all(wide.lower <= free.lower) and np.all(wide.upper >= free.upper)
    with pytest.raises(ValueError, match="rate"):
        feedback_tube(model, r, ref.K, resid, hold=0.001, rate=np.ones(3))
    with pytest.raises(ValueError, match="rate"):
        feedback_tube(model, r, ref.K, resid, hold=0.001, rate=-np.ones(5))


def test_feedback_tube_in_pieces_is_the_successive_pieces():
    """piece=k: a tube whose residual bounds change every k steps (ch. 7's tables at the pieces'
    ends) in one engine call is the pieces computed one after the other from each other's last box
    (each with its own reference slice: up to the ulp by which a slice's step, the difference of
    its times, differs from dt), with a held law's rate bound measured with each piece's bounds;
    wrong lists are errors."""
    from reachbox.rta import Reference, feedback_tube
    from reachbox.rta.feedback import _rate_bound

    steps, k = 25, 10
    gp, model, ref, r, _ = world_setup(steps)
    resid = [rb.ConstantBounds([-b], [b]) for b in (0.1, 0.2, 0.3)]
    whole = feedback_tube(model, r, ref.K, resid, piece=k)
    lo, hi, box = [], [], None
    for i, b in enumerate(resid):
        a, e = i * k, min((i + 1) * k, steps)
        part = feedback_tube(model, Reference(r.times[a:e + 1], r.x[a:e + 1], r.u[a:e]), ref.K, b, x0=box)
        lo.append(part.lower[1 if i else 0:])
        hi.append(part.upper[1 if i else 0:])
        box = (part.lower[-1], part.upper[-1])
    np.testing.assert_allclose(whole.lower, np.concatenate(lo), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(whole.upper, np.concatenate(hi), rtol=1e-13, atol=1e-13)
    # the wider later bounds widen the tube faster than one table of the first piece would
    first = feedback_tube(model, r, ref.K, resid[0])
    assert np.all(whole.lower[:k + 1] == first.lower[:k + 1]) and np.all(whole.lower[k + 2:] < first.lower[k + 2:])
    # a held law: each step's rate from its own piece's bounds
    held = feedback_tube(model, r, ref.K, resid, hold=0.001, piece=k)
    delta = 0.001 * held.rate @ np.abs(ref.K).T
    seen = _rate_bound(model, held, delta, ref.K, resid, None, k)
    assert np.all(seen <= held.rate)
    one = _rate_bound(model, held, delta, ref.K, resid[0], None)
    np.testing.assert_array_equal(seen[:k], one[:k])
    # (the wind enters vy' alone: its rate grows by the extra residual, 0.1 and 0.2)
    np.testing.assert_allclose(seen[k:, 1] - one[k:, 1], np.repeat([0.1, 0.2], [k, steps - 2 * k]), atol=1e-12)
    np.testing.assert_array_equal(np.delete(seen, 1, axis=1), np.delete(one, 1, axis=1))
    with pytest.raises(ValueError, match="residual must be a list of 3"):
        feedback_tube(model, r, ref.K, resid[:2], piece=k)
    with pytest.raises(ValueError, match="piece"):
        feedback_tube(model, r, ref.K, resid, piece=0)
    with pytest.raises(TypeError, match="list of Bounds"):
        model._tape.reach_mixed(r.x[0], r.x[0], r.u, r.u, "not bounds", model._params.vector(None), 0.01, steps, 0,
                                "rk4", "face", 0.0, True, ref.K, None, r.x, False, None, k)


def test_reference_target_moves_and_trims_there():
    """generate(target=) sends the LQR to the new point (the hover trim recomputed there: the
    reference settles at it in the learned wind), keeps it for later calls, and refuses a new
    target without retrim (the state unchanged then)."""
    from reachbox.models import world_frame_multirotor
    from reachbox.studies import rta_tv_landing as T

    _, g = L.true_wind(0)
    gp = GaussianProcess([L.LS], L.SF, L.SN ** 2)
    z = np.array([4.0, 5.0, 6.0])
    gp.fit(z[:, None], [g(v) for v in z])
    means = GPMeans(GPBounds([gp], ["x2"], [L.GRID], sqrt_beta=3.0, residual=True))
    base = world_frame_multirotor(G)
    ref = LQRReference(base, L.TARGET, T.U0, T.Q, T.R, T.U_BOUNDS, reserve=0.25, trim=L.hover_trim,
                       error_clip=L.ERROR_CLIP)
    goal = np.array([0.3, 0.0, 5.0, 0.0, 0.0])
    r = ref.generate([0.0, 0.0, 5.0, 0.0, 0.0], t0=0.0, dt=0.01, steps=800, w_mean=means, target=goal)
    assert np.abs(r.x[-1, [0, 2]] - goal[[0, 2]]).max() < 0.02
    assert abs(r.x[-1, 4] - math.atan2(float(gp.predict([[5.0]], return_std=False)[0]), G)) < 0.02  # the trim tilt
    np.testing.assert_array_equal(ref.target, goal)
    with pytest.raises(ValueError, match="retrim"):
        ref.generate(goal, t0=0.0, dt=0.01, steps=2, w_mean=means, target=np.zeros(5), retrim=False)
    np.testing.assert_array_equal(ref.target, goal)


def test_keep_bounds_the_plans_kept_and_changes_no_plan():
    """``TrackingRTA(keep=2)``: a long-running loop keeps the newest two plans; the plans are
    those of the unbounded loop; bad values are a ValueError naming keep."""
    import dataclasses

    _, wind = L.true_wind(0)
    full, kept = L.make_rta(), dataclasses.replace(L.make_rta(), keep=2)
    for k in range(5):
        x = L.X0 + np.array([0.1 * k, 0.0, -0.2 * k, 0.0, 0.0])
        for rta in (full, kept):
            rta.observe(0.3 * k, x, [wind(float(x[2]))])
            rta.replan(0.3 * k, x)
    assert len(full.plans) == 5 and len(kept.plans) == 2
    for a, b in zip(full.plans[-2:], kept.plans):
        assert a.t == b.t and a.t_exit == b.t_exit
        np.testing.assert_array_equal(a.tube.lower, b.tube.lower)
        np.testing.assert_array_equal(a.tube.upper, b.tube.upper)
    assert kept.plan is kept.plans[-1]
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="keep must be None"):
            dataclasses.replace(L.make_rta(), keep=bad)
