"""Gaussian-process bounds: exact posterior (against scikit-learn), incremental updates, Theorem 7
coverage by simulation, the case-study sanity values, the icy-road reach set that shrinks as
observations arrive, and clear errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

import reachbox as rb
from reachbox.studies.vehicle import maneuver
from reachbox.gp import (GaussianProcess, GPBounds, asymmetric_probability, beta_t, grid_bounds, nested_bounds,
                         sampled_box_bounds, theorem7_grid, z_scores)
from reachbox.models import bicycle
from reachbox.montecarlo import monte_carlo_escape

sklearn = pytest.importorskip("sklearn")
from sklearn.gaussian_process import GaussianProcessRegressor  # noqa: E402
from sklearn.gaussian_process.kernels import RBF, ConstantKernel  # noqa: E402


@pytest.mark.parametrize("d,ls", [(1, 1.3), (2, [0.7, 2.0]), (3, 1.1)])
def test_posterior_matches_sklearn(d, ls):
    rng = np.random.default_rng(d)
    X = rng.uniform(-3, 3, (40, d))
    y = np.sin(X).sum(1) + 0.1 * rng.normal(size=40)
    Q = rng.uniform(-4, 4, (300, d))
    gp = GaussianProcess(ls, 2.5, 0.04).fit(X, y)
    sk = GaussianProcessRegressor(ConstantKernel(2.5, "fixed") * RBF(ls, "fixed"), alpha=0.04, optimizer=None).fit(X, y)
    m, s = gp.predict(Q)
    ms, ss = sk.predict(Q, return_std=True)
    np.testing.assert_allclose(m, ms, atol=1e-9)
    np.testing.assert_allclose(s, ss, atol=1e-9)


def test_incremental_updates_match_refit():
    rng = np.random.default_rng(3)
    X = rng.uniform(-5, 5, (60, 2))
    y = np.cos(X[:, 0]) * X[:, 1]
    gp = GaussianProcess([1.0, 2.0], 1.5, 0.01).fit(X[:20], y[:20])
    for i in range(20, 60, 7):
        gp.add(X[i:i + 7], y[i:i + 7])
    ref = GaussianProcess([1.0, 2.0], 1.5, 0.01).fit(X, y)
    Q = rng.uniform(-5, 5, (200, 2))
    for a, b in zip(gp.predict(Q), ref.predict(Q)):
        np.testing.assert_allclose(a, b, atol=1e-9)
    # the grid cache follows added observations row by row and matches a rebuild
    bounds = GPBounds([gp], [["x0", "x1"]], [[np.linspace(-5, 5, 21), np.linspace(-5, 5, 17)]], sqrt_beta=2.0)
    bounds.update()
    gp.add(X[:3] + 0.1, y[:3])
    post = bounds.parts[0][1]
    mu, sd = post.update()
    m2, s2 = gp.predict(post.nodes)
    np.testing.assert_allclose(mu.ravel(), m2, atol=1e-9)
    np.testing.assert_allclose(sd.ravel(), s2, atol=1e-9)


def test_conventions_and_window():
    a = GaussianProcess.from_std(1.0, 2.0, 0.1)
    assert a.signal_variance == 4.0 and math.isclose(a.noise_variance, 0.01)
    X = np.linspace(0, 5, 30)[:, None]
    y = np.sin(X[:, 0])
    w = GaussianProcess(1.0, 1.0, 0.01, window=10).fit(X[:5], y[:5])
    for i in range(5, 30):
        w.add(X[i:i + 1], y[i:i + 1])
    assert w.n_observations == 10
    ref = GaussianProcess(1.0, 1.0, 0.01).fit(X[-10:], y[-10:])
    np.testing.assert_allclose(w.predict(X)[0], ref.predict(X)[0], atol=1e-12)


def test_time_varying_kernel_matches_eqs_7_7_to_7_11():
    rng = np.random.default_rng(4)
    eps, sf, l, sn2 = 0.25, 5.0, 2.0, 1e-4
    X = rng.uniform(-2, 12, (9, 1))
    y = rng.normal(size=9)
    times = np.arange(9) * 0.3
    gp = GaussianProcess(l, sf, sn2, time_decay=eps).fit(X, y, times=times)
    Q = np.linspace(-2, 12, 50)[:, None]
    tq = 3.0
    k = lambda A, B: sf * np.exp(-((A[:, None, 0] - B[None, :, 0]) ** 2) / (2 * l * l))
    Kt = k(X, X) * (1 - eps) ** (np.abs(times[:, None] - times[None, :]) / 2)
    kt = k(X, Q) * ((1 - eps) ** ((tq - times) / 2))[:, None]
    A = np.linalg.inv(Kt + sn2 * np.eye(9))
    mu = kt.T @ A @ y
    var = sf - np.einsum("ij,ik,kj->j", kt, A, kt)
    m, s = gp.predict(Q, t=tq)
    np.testing.assert_allclose(m, mu, atol=1e-8)
    np.testing.assert_allclose(s, np.sqrt(var), atol=1e-8)
    with pytest.raises(ValueError, match="queried at a time"):
        gp.predict(Q)


def test_grid_posterior_at_later_times_scales_without_rebuild():
    """A time-varying GP's grid posterior asked for later times (no observation since, none later
    than the build) equals the posterior rebuilt at each time, and an earlier time or a new
    observation rebuilds."""
    from reachbox.gp import GridPosterior

    rng = np.random.default_rng(7)
    gp = GaussianProcess(2.0, 5.0, 1e-4, time_decay=0.25, window=9)
    gp.fit(rng.uniform(0, 8, (5, 1)), rng.normal(size=5), np.arange(5) * 0.2)
    axes = [np.linspace(-1, 9, 101)]
    post = GridPosterior(gp, axes)
    for t in (0.8, 0.9, 1.3, 2.0, 1.0, 5.0):
        mu, sd = post.update(t)
        fresh_mu, fresh_sd = GridPosterior(gp, axes).update(t)
        np.testing.assert_allclose(mu, fresh_mu, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(sd, fresh_sd, rtol=1e-12, atol=1e-12)
        exact_mu, exact_sd = gp.predict(axes[0][:, None], t=t)
        np.testing.assert_allclose(mu, exact_mu, atol=1e-9)
        np.testing.assert_allclose(sd, exact_sd, atol=1e-9)
    gp.add([[3.0]], [0.5], [5.0])
    mu, sd = post.update(5.5)
    np.testing.assert_allclose(sd, gp.predict(axes[0][:, None], t=5.5)[1], atol=1e-9)


def test_case_study_sanity_values():
    """Ch. 6 wind: GP mean through z = -2, 0, ..., 12 (sf = 5, l = 2, sn = 0.01)."""
    z = np.arange(-2.0, 13.0, 2.0)
    v = [-0.66005468347438, 1.71910828159421, -2.73909534657961, 3.76474225408493, 3.65733558594356,
         -0.116994810217270, 2.40224375111040, -2.86490929098228]
    g = GaussianProcess(2.0, 5.0, 0.01**2).fit(z[:, None], v)
    m = g.predict([[8.0], [6.0]], return_std=False)
    assert round(float(m[0]), 5) == -0.11678
    assert round(float(m[1]), 5) == 3.65729


def test_hyperparameter_fit_improves_likelihood():
    rng = np.random.default_rng(5)
    X = rng.uniform(0, 10, (50, 1))
    y = np.sin(X[:, 0]) + 0.1 * rng.normal(size=50)
    gp = GaussianProcess(5.0, 0.2, 0.5).fit(X, y)
    before = gp.log_marginal_likelihood()
    gp.optimize()
    assert gp.log_marginal_likelihood() > before + 10
    assert 0.3 < gp.length_scale[0] < 3.0


def test_beta_t_is_eq_2_55():
    t, eta, n, p, a, b, r = 7, 0.1, 2, 3, 1.5, 2.0, 10.0
    expect = 2 * math.log(p * t * t * math.pi**2 / (3 * eta)) + 2 * n * math.log(
        t * t * n * b * r * math.sqrt(math.log(2 * p * n * a / eta)))
    assert beta_t(t, eta, n, p, a, b, r) == pytest.approx(expect, rel=1e-15)
    g = theorem7_grid(3, 0.1, [0.0], 10.0, 1, 2.0, 1.0)
    assert len(g.axes[0]) == math.ceil(1 * 9 * 1.0 * 10.0 * math.sqrt(math.log(2 * 1 * 1 * 2.0 / 0.1)))
    assert g.margin == pytest.approx(1 / 9)


def prior_draws(count: int, xs: np.ndarray, sf: float, l: float, rng: np.random.Generator) -> np.ndarray:
    K = sf * np.exp(-((xs[:, None] - xs[None, :]) ** 2) / (2 * l * l))
    w, V = np.linalg.eigh(K)
    return (V * np.sqrt(np.maximum(w, 0))) @ rng.normal(size=(xs.size, count))


def coverage(bounds_for, draws, xs, obs_idx, noise, rng, queries):
    held = 0
    for j in range(draws.shape[1]):
        f = draws[:, j]
        y = f[obs_idx] + math.sqrt(noise) * rng.normal(size=obs_idx.size)
        table = bounds_for(xs[obs_idx], y)
        ok = True
        for a, b in queries:
            sel = (xs >= a) & (xs <= b)
            lo, hi = table.query([[a]], [[b]])
            if not (lo[0, 0] <= f[sel].min() and f[sel].max() <= hi[0, 0]):
                ok = False
                break
        held += ok
    return held / draws.shape[1]


def test_theorem7_coverage_and_3_sigma_report(capsys):
    """200 functions from the prior, observed with noise at 10 points; the Theorem 7 bounds
    (eta = 0.1) must hold on every query box for at least 90% of the draws."""
    rng = np.random.default_rng(6)
    sf, l, noise, r = 1.0, 1.0, 0.01, 10.0
    xs = np.linspace(0, r, 1501)
    draws = prior_draws(200, xs, sf, l, rng)
    obs = rng.choice(xs.size, 10, replace=False)
    qa = rng.uniform(0, r, 40)
    queries = [(a, min(r, a + w)) for a, w in zip(qa, rng.uniform(0, 2, 40))]
    t = 10
    grid = theorem7_grid(t, 0.1, [0.0], r, p=1, a=10.0, b=2.0)

    def thm7(X, y):
        gp = GaussianProcess(l, sf, noise).fit(X[:, None], y)
        return grid_bounds([gp], ["x0"], [grid.axes], sqrt_beta=grid.sqrt_beta, margin=grid.margin)

    def three_sigma(X, y):
        gp = GaussianProcess(l, sf, noise).fit(X[:, None], y)
        return grid_bounds([gp], ["x0"], [np.linspace(0, r, 201)], sqrt_beta=3.0)

    c7 = coverage(thm7, draws, xs, obs, noise, np.random.default_rng(7), queries)
    c3 = coverage(three_sigma, draws, xs, obs, noise, np.random.default_rng(7), queries)
    print(f"Theorem 7 (eta = 0.1, sqrt(beta_t) = {grid.sqrt_beta:.2f}) coverage {c7:.3f}; 3-sigma + Lipschitz {c3:.3f}")
    assert c7 >= 0.9
    assert 0.0 <= c3 <= 1.0


def test_levels_nested_and_asymmetric():
    assert np.all(np.diff(z_scores([0.25, 0.5, 0.75, 0.99])) > 0)
    gp = GaussianProcess(1.0, 1.0, 0.01).fit([[0.0], [1.0]], [0.0, 1.0])
    ax = np.linspace(-2, 3, 51)
    levels = nested_bounds([gp], ["x0"], [ax], [0.5, 0.9, 0.99])
    for inner, outer in zip(levels, levels[1:]):
        a, b = inner.components[0], outer.components[0]
        assert np.all(b.lower <= a.lower) and np.all(a.upper <= b.upper)
    assert asymmetric_probability(3, 3) == pytest.approx(0.9973, abs=1e-4)
    assert asymmetric_probability(0, 1) == pytest.approx(0.3413, abs=1e-4)
    lo, hi = sampled_box_bounds(gp, [0.0], [1.0], samples=11, sqrt_beta=3.0)
    assert lo < 0 < 1 < hi


@pytest.mark.parametrize("call,match", [
    (lambda: GaussianProcess(1.0, 1.0, 0.1).fit([[0.0], [1.0]], [1.0]), "2 rows but y has 1"),
    (lambda: GaussianProcess(1.0, 1.0, 0.1).fit([[0.0], [1.0]], [1.0, math.nan]), "y contains NaN"),
    (lambda: GaussianProcess(1.0, 1.0, 0.1).fit([[math.nan]], [1.0]), "X contains NaN"),
    (lambda: GaussianProcess(-1.0, 1.0, 0.1), "length_scale must be positive"),
    (lambda: GaussianProcess(1.0, 0.0, 0.1), "signal_variance must be a positive"),
    (lambda: GaussianProcess(1.0, 1.0, -0.1), "noise_variance must be a positive"),
    (lambda: GaussianProcess([1.0, 2.0], 1.0, 0.1).fit([[0.0, 1.0, 2.0]], [1.0]), "d = 2 columns"),
    (lambda: beta_t(1, 1.5, 1, 1, 1.0, 1.0, 1.0), r"eta must be in \(0, 1\)"),
    (lambda: beta_t(0, 0.1, 1, 1, 1.0, 1.0, 1.0), "t must be an integer >= 1"),
    (lambda: z_scores([0.5, 0.25]), "strictly increasing"),
    (lambda: z_scores([0.5, 1.0]), r"in \(0, 1\)"),
    (lambda: GaussianProcess(1.0, 1.0, 0.1, time_decay=1.5), "time_decay"),
    (lambda: grid_bounds([GaussianProcess(1.0, 1.0, 0.1)], ["x0"], [np.linspace(0, 1, 5)]), "sqrt_beta"),
    (lambda: grid_bounds([GaussianProcess(1.0, 1.0, 0.1)], ["x0"], [np.linspace(0, 1, 5)], sqrt_beta=-1.0), ">= 0"),
    (lambda: grid_bounds([GaussianProcess(1.0, 1.0, 0.1)], ["x0", "x1"], [np.linspace(0, 1, 5)], sqrt_beta=1.0),
     "one entry of on and grids per GP"),
])
def test_bad_input(call, match):
    with pytest.raises((ValueError, TypeError), match=match):
        call()


# ------------------------------------------------------------------ ch. 2.6.1 icy road, Theorem 2

def test_icy_road_tube_shrinks_as_observations_arrive():
    """GP sf = 45, l = 11, sn = 0.1, mu +- 3 sigma over u1; observations of g(a) = -0.8 a at
    a = u1(0.1 k). With monotone bounds each new tube lies inside the previous (Theorem 2), and
    true trajectories stay inside every tube."""
    dt, steps = 0.01, 160
    U = maneuver(np.arange(steps) * dt)
    box = rb.Box.from_center([0.0, 0.0, 0.0, 20.0], [0.5, 0.5, 0.05, 0.0])
    sys = bicycle()
    rng = np.random.default_rng(8)
    gp = GaussianProcess(11.0, 45.0, 0.1**2)
    a_grid = np.linspace(-30.0, 5.0, 351)
    bounds = None
    prev = None
    widths = []

    def true_bike(x, u, w, t):
        X, Y, psi, v = x
        beta = rb.atan(3.3 / 5.5 * rb.tan(u[1]))
        return [v * rb.cos(psi + beta), v * rb.sin(psi + beta), v / 3.3 * rb.sin(beta), u[0] - 0.8 * u[0]]

    true_sys = rb.System(true_bike, n=4, m=2)
    for k in range(16):
        a = maneuver(np.array([0.1 * k]))[0, 0]
        gp.add([[a]], [-0.8 * a + 0.1 * rng.normal()])
        if bounds is None:
            bounds = GPBounds([gp], ["u0"], [a_grid], sqrt_beta=3.0, monotone=True)
        tube = sys.reach(box, u=U, w=bounds.update(), dt=dt, steps=steps)
        if prev is not None:
            assert np.all(tube.lower >= prev.lower - 1e-9) and np.all(tube.upper <= prev.upper + 1e-9)
        widths.append(tube.final.width[:2].prod())
        if k in (0, 5, 15):
            r = monte_carlo_escape(tube, true_sys, box, u=U, dt=dt, count=1000, rng=k, tol=1e-9)
            assert r.escapes == 0, r
        prev = tube
    assert widths[-1] < 0.2 * widths[0]


@pytest.mark.parametrize("ls", [0.9, [0.7, 1.6]])
def test_std_gradients_are_the_derivatives_of_the_posterior_std(ls):
    """The exploration cost's std and gradient (eq. 3.18): batched, per point, and against
    central differences of the posterior std."""
    rng = np.random.default_rng(8)
    gp = GaussianProcess(ls, 0.4, 1e-3).fit(rng.uniform(-2, 2, (15, 2)), rng.normal(size=15))
    Q = rng.uniform(-3, 3, (40, 2))
    sd, grad = gp.std_gradients(Q)
    np.testing.assert_allclose(sd, gp.predict(Q)[1], rtol=1e-12, atol=1e-12)
    h = 1e-6
    for k in range(2):
        e = np.zeros(2)
        e[k] = h
        fd = (gp.predict(Q + e)[1] - gp.predict(Q - e)[1]) / (2 * h)
        np.testing.assert_allclose(grad[:, k], fd, rtol=1e-5, atol=1e-8)
    s0, g0 = gp.std_gradient(Q[3])  # (one point: the same formula, other BLAS blocking)
    np.testing.assert_allclose([s0, *g0], [sd[3], *grad[3]], rtol=1e-12)
    # without the gradients: the same stds, bit for bit; the scaled data it keeps follow new
    # observations and refits
    only, none = gp.std_gradients(Q, gradients=False)
    assert none is None and np.array_equal(only, sd)
    gp.add(Q[:3], rng.normal(size=3))
    np.testing.assert_allclose(gp.std_gradients(Q, gradients=False)[0], gp.predict(Q)[1], rtol=1e-12, atol=1e-12)
    after = gp.std_gradients(Q[:3])[0]  # observed there now: at most the noise std
    assert (after < sd[:3]).all() and after.max() <= math.sqrt(1e-3)
    gp.fit(Q[10:20], rng.normal(size=10))
    np.testing.assert_allclose(gp.std_gradients(Q)[0], gp.predict(Q)[1], rtol=1e-12, atol=1e-12)
    # no observations: the prior std, slope 0
    s, g = GaussianProcess(ls, 0.4, 1e-3).std_gradients(Q[:2])
    np.testing.assert_allclose(s, math.sqrt(0.4))
    assert (g == 0).all()
    with pytest.raises(ValueError, match=r"std_gradients: Q must be finite points of dimension 2"):
        gp.std_gradients(Q[:, :1])
    with pytest.raises(ValueError, match=r"std_gradient: q must be finite points of dimension 2"):
        gp.std_gradient([0.0, np.nan])


def test_gp_bounds_update_reuses_its_tables_until_something_changes():
    """update() with nothing new returns the same tables; an observation, a refit of the same
    size, another time or other levels give new ones (and the values follow the data)."""
    gp = GaussianProcess([1.0], 1.0, 0.01)
    gp.fit(np.array([[0.0], [1.0]]), [0.0, 1.0])
    b = GPBounds([gp], ["x0"], [np.linspace(-2, 3, 51)], sqrt_beta=2.0)
    t1 = b.update()
    assert b.update() is t1
    gp.add(np.array([[2.0]]), [0.5])
    t2 = b.update()
    assert t2 is not t1 and b.update() is t2
    q = np.array([[2.0]])
    assert not np.array_equal(t1.query(q, q)[0], t2.query(q, q)[0])
    gp.fit(np.array([[0.0], [1.0], [2.0]]), [0.0, 1.0, -3.0])  # same size, new data
    t3 = b.update()
    assert t3 is not t2 and t3.query(q, q)[0][0, 0] < t2.query(q, q)[0][0, 0]
    assert b.update(s_hi=1.0) is not t3
    tv = GaussianProcess([1.0], 1.0, 0.01, time_decay=0.25)
    tv.fit(np.array([[0.0]]), [1.0], np.array([0.0]))
    bt = GPBounds([tv], ["x0"], [np.linspace(-2, 3, 51)], sqrt_beta=3.0)
    a = bt.update(0.5)
    assert bt.update(0.5) is a and bt.update(1.0) is not a
