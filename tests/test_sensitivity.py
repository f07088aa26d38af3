"""Tube sensitivities (reach(..., sensitivity=True)): the same tube bits as without, derivatives
equal to finite differences where the embedding is smooth along the perturbation, a one-sided
derivative at a kink, bad input."""

from __future__ import annotations

import numpy as np
import pytest

import reachbox as rb
from reachbox.gp import GaussianProcess, GPBounds


def fd_check(s, box, u, w, steps, dt, tube, rel=1e-5, h=1e-6, params=None, bounds_at=None, **kw):
    """Every derivative against central differences where the one-sided ones agree as the step
    shrinks; returns (entries checked, entries at kinks). ``bounds_at(name, shift)`` rebuilds the
    bounds with a bound parameter shifted."""
    run = lambda b, uu, p=None, ww=w: s.reach(b, u=uu, w=ww, dt=dt, steps=steps, params=p or params, **kw)
    base = run(box, u)
    checked = kinks = 0

    def compare(got, plus, minus, plus2, minus2, hh):
        nonlocal checked, kinks
        for f, g in (("lower", got[0]), ("upper", got[1])):
            c = getattr(base, f)
            right, left = (getattr(plus, f) - c) / hh, (c - getattr(minus, f)) / hh
            right2, left2 = (getattr(plus2, f) - c) / (hh / 10), (c - getattr(minus2, f)) / (hh / 10)
            central = (getattr(plus, f) - getattr(minus, f)) / (2 * hh)
            gap = np.abs(right - left)
            kink = (gap > 1e-7 * np.maximum(1, np.abs(central))) & (np.abs(right2 - left2) > 0.5 * gap)
            err = np.abs(g - central) / np.maximum(1, np.abs(central))
            assert (err[~kink] < rel).all(), f"{f}: max relative error {err[~kink].max():.2e}"
            near = np.minimum(np.abs(g - right2), np.abs(g - left2)) / np.maximum(1, np.abs(central))
            assert (near[kink] < 1e-3).all()
            checked += int((~kink).sum())
            kinks += int(kink.sum())

    ua = np.array(u, dtype=float)
    for k in range(steps):
        for l in range(s.m):
            def shifted(d):
                v = np.broadcast_to(ua, (steps, s.m)).copy()
                v[k, l] += d
                return run(box, v)
            compare((tube.dlower_du[:, :, k, l], tube.dupper_du[:, :, k, l]), shifted(h), shifted(-h), shifted(h / 10),
                    shifted(-h / 10), h)
    for j in range(2 * s.n):
        def shifted(d):
            lo, hi = box.lower.copy(), box.upper.copy()
            (lo if j < s.n else hi)[j % s.n] += d
            return run(rb.Box(lo, hi), u)
        compare((tube.dlower_dx0[:, :, j], tube.dupper_dx0[:, :, j]), shifted(h), shifted(-h), shifted(h / 10),
                shifted(-h / 10), h)
    for q, name in enumerate(tube.param_names):
        def shifted(d):
            p = dict(s.params)
            p.update(params or {})
            if name not in p:
                return run(box, u, p, bounds_at(name, d))
            p[name] += d
            return run(box, u, p)
        compare((tube.dlower_dparams[:, :, q], tube.dupper_dparams[:, :, q]), shifted(h), shifted(-h), shifted(h / 10),
                shifted(-h / 10), h)
    return checked, kinks


def test_icy_road_bicycle_28_steps_four_moves(bike):
    """The icy-road MPC setting: 28 steps of 0.1 s, 4 moves of 7 steps (56 input values)."""
    moves = np.array([[-1.0, 0.05], [0.5, -0.1], [-2.0, 0.08], [1.0, 0.02]])
    u = np.repeat(moves, 7, axis=0)
    box = rb.Box.from_center([0.0, 0.0, 0.0, 10.0], [0.2, 0.3, 0.05, 0.25])
    w = rb.ConstantBounds([-0.5], [0.8])
    tube = bike.reach(box, u=u, w=w, dt=0.1, steps=28, sensitivity=True)
    plain = bike.reach(box, u=u, w=w, dt=0.1, steps=28)
    np.testing.assert_array_equal(tube.lower, plain.lower)
    np.testing.assert_array_equal(tube.upper, plain.upper)
    assert tube.dlower_du.shape == (29, 4, 28, 2) and tube.dlower_dx0.shape == (29, 4, 8)
    # causality: an input of step k moves no box before k + 1
    for k in range(28):
        assert not tube.dlower_du[: k + 1, :, k].any() and not tube.dupper_du[: k + 1, :, k].any()
    checked, kinks = fd_check(bike, box, u, w, 28, 0.1, tube)
    assert checked > 0.9 * (checked + kinks)


@pytest.mark.parametrize("mode", ["face", "box"])
def test_quadrotor_with_a_wind_table_and_a_parameter(mode):
    def f(x, u, w, t):
        y, vy, z, vz, th, om = x
        return [vy, -u[0] * rb.sin(th) - rb.param("drag", 0.3) * vy + w[0], vz,
                u[0] * rb.cos(th) - 9.81 + w[1], om, u[1]]

    s = rb.System(f, n=6, m=2, p=2)
    zg = np.linspace(-3, 3, 61)
    w = rb.GridBounds([rb.GridTable("x2", zg, 0.5 * np.sin(2 * zg) - 0.1, 0.5 * np.sin(2 * zg) + 0.1), (-0.1, 0.1)])
    box = rb.Box.from_center([0.0, 0.1, 0.5, 0.0, 0.1, 0.0], [0.05, 0.05, 0.05, 0.05, 0.02, 0.02])
    t = np.arange(20) * 0.05
    u = np.stack([9.81 + 0.5 * np.sin(t), 0.3 * np.cos(2 * t)], -1)
    tube = s.reach(box, u=u, w=w, dt=0.05, steps=20, disturbance=mode, sensitivity=True)
    assert tube.param_names == ("drag",) and tube.dlower_dparams.shape == (21, 6, 1)
    assert np.abs(tube.dlower_dparams).max() > 0
    fd_check(s, box, u, w, 20, 0.05, tube, disturbance=mode)


@pytest.mark.parametrize("names", [("beta_lo", "beta_hi"), ("beta", "beta")])
def test_gp_table_multipliers(names):
    """Chapter 4's confidence levels as parameters: the wind tables ``mu - beta_lo sigma`` /
    ``mu + beta_hi sigma`` (Lipschitz margins included) of a GP; derivatives with respect to the
    multipliers against finite differences of tubes over rebuilt tables."""
    def f(x, u, w, t):
        y, vy, z, vz, th, om = x
        return [vy, -u[0] * rb.sin(th) - 0.3 * vy + w[0], vz, u[0] * rb.cos(th) - 9.81 + w[1], om, u[1]]

    s = rb.System(f, n=6, m=2, p=2)
    rng = np.random.default_rng(3)
    zs = rng.uniform(-2.5, 2.5, 12)
    gp = GaussianProcess(0.8, 0.25, 1e-4).fit(zs[:, None], 0.5 * np.sin(2 * zs))
    gpb = GPBounds([gp, (-0.1, 0.1)], ["x2", None], [np.linspace(-3, 3, 61), None], s_lo=1.5, s_hi=2.0,
                      multipliers=names)
    w = gpb.update()
    assert w.param_names == tuple(dict.fromkeys(names))
    box = rb.Box.from_center([0.0, 0.1, 0.5, 0.0, 0.1, 0.0], [0.05, 0.05, 0.05, 0.05, 0.02, 0.02])
    t = np.arange(15) * 0.05
    u = np.stack([9.81 + 0.5 * np.sin(t), 0.3 * np.cos(2 * t)], -1)
    tube = s.reach(box, u=u, w=w, dt=0.05, steps=15, sensitivity=True)
    assert tube.param_names == w.param_names and tube.dlower_dparams.shape == (16, 6, len(w.param_names))
    # a wider confidence level only widens the tube: lower ends fall, upper ends rise
    assert (tube.dlower_dparams[1:, 1] < 0).any() and (tube.dlower_dparams <= 1e-12).all()
    assert (tube.dupper_dparams >= -1e-12).all()

    def bounds_at(name, d):
        lo, hi = 1.5, 2.0
        return gpb.update(s_lo=lo + d if name == names[0] else lo, s_hi=hi + d if name == names[1] else hi)

    checked, kinks = fd_check(s, box, u, w, 15, 0.05, tube, bounds_at=bounds_at)
    assert checked > 0.9 * (checked + kinks)


def test_fewer_derivatives_are_the_same_columns(quadrotor_gp_case):
    """``sensitivity=("u",)`` / ``("u", "params")`` / ``("u", "x0")``: the same tube and the same
    derivatives as ``True`` along the directions kept (a GP table with multipliers, a model
    parameter, move blocking), the others absent."""
    s, box, u, w = quadrotor_gp_case
    full = s.reach(box, u=u, w=w, dt=0.05, steps=15, sensitivity=True, hold=5)
    for wrt in [("u",), ("u", "params"), ("u", "x0"), ["x0", "u", "params"]]:
        t = s.reach(box, u=u, w=w, dt=0.05, steps=15, sensitivity=wrt, hold=5)
        np.testing.assert_array_equal(t.lower, full.lower)
        np.testing.assert_array_equal(t.upper, full.upper)
        np.testing.assert_array_equal(t.dlower_du, full.dlower_du)
        np.testing.assert_array_equal(t.dupper_du, full.dupper_du)
        if "params" in wrt:
            assert t.param_names == full.param_names == ("k", "beta_lo", "beta_hi")
            np.testing.assert_array_equal(t.dlower_dparams, full.dlower_dparams)
            np.testing.assert_array_equal(t.dupper_dparams, full.dupper_dparams)
        else:
            assert t.dlower_dparams is None and t.param_names == ()
        if "x0" in wrt:
            np.testing.assert_array_equal(t.dlower_dx0, full.dlower_dx0)
            np.testing.assert_array_equal(t.dupper_dx0, full.dupper_dx0)
        else:
            assert t.dlower_dx0 is None and t.dupper_dx0 is None
    assert np.abs(full.dlower_dparams[-1]).max() > 0 and np.abs(full.dupper_du[-1]).max() > 0
    with pytest.raises(TypeError, match="sensitivity must be True, False or a collection"):
        s.reach(box, u=u, w=w, dt=0.05, steps=15, sensitivity="u")
    with pytest.raises(ValueError, match="must include 'u'"):
        s.reach(box, u=u, w=w, dt=0.05, steps=15, sensitivity=("x0",))
    with pytest.raises(ValueError, match=r"unknown names \['dx'\]"):
        s.reach(box, u=u, w=w, dt=0.05, steps=15, sensitivity=("u", "dx"))


@pytest.fixture
def quadrotor_gp_case():
    def f(x, u, w, t):
        y, vy, z, vz, th, om = x
        return [vy, -u[0] * rb.sin(th) - rb.param("k", 0.3) * vy + w[0], vz, u[0] * rb.cos(th) - 9.81 + w[1], om, u[1]]

    s = rb.System(f, n=6, m=2, p=2)
    rng = np.random.default_rng(4)
    zs = rng.uniform(-2.5, 2.5, 12)
    gp = GaussianProcess(0.8, 0.25, 1e-4).fit(zs[:, None], 0.5 * np.sin(2 * zs))
    gpb = GPBounds([gp, (-0.1, 0.1)], ["x2", None], [np.linspace(-3, 3, 61), None], s_lo=1.5, s_hi=2.0,
                   multipliers=("beta_lo", "beta_hi"))
    box = rb.Box.from_center([0.0, 0.1, 0.5, 0.0, 0.1, 0.0], [0.05, 0.05, 0.05, 0.05, 0.02, 0.02])
    u = np.repeat([[9.81, 0.2], [10.3, -0.1], [9.5, 0.0]], 5, axis=0)
    return s, box, u, gpb.update()


def test_table_slopes_bad_input():
    zg = np.linspace(0, 1, 5)
    with pytest.raises(ValueError, match="GridTable: slopes"):
        rb.GridTable("x0", zg, zg - 1, zg + 1, slopes={"b": (np.zeros(4), np.zeros(5))})
    with pytest.raises(ValueError, match="finite"):
        rb.GridTable("x0", zg, zg - 1, zg + 1, slopes={"b": (np.full(5, np.nan), np.zeros(5))})
    with pytest.raises(TypeError, match="pair"):
        rb.GridTable("x0", zg, zg - 1, zg + 1, slopes={"b": 1.0})
    with pytest.raises(ValueError, match="identifiers"):
        rb.GridTable("x0", zg, zg - 1, zg + 1, slopes={"not a name": (0, 0)})
    with pytest.raises(ValueError, match="multipliers"):
        GPBounds([(-1, 1)], [None], [None], sqrt_beta=2.0, multipliers=("a",))


def test_a_kink_gives_a_one_sided_derivative():
    """x' = |x| + u from [0, 0]: the lower end sits on the kink; its derivative along the initial
    lower end is 1 + h or 1 - h (Euler, one step), the right or the left one."""
    s = rb.System(lambda x, u, w, t: [rb.abs(x[0]) + u[0]], n=1, m=1)
    tube = s.reach(rb.Box([0.0], [0.0]), u=[0.0], dt=0.01, steps=1, method="euler", inflate=False, sensitivity=True)
    assert tube.dlower_dx0[1, 0, 0] in (1.01, 0.99)


def test_bad_input(bike):
    box = rb.Box.from_center([0.0, 0.0, 0.0, 10.0], [0.2, 0.3, 0.05, 0.25])
    w = rb.ConstantBounds([-0.5], [0.8])
    u = np.zeros((5, 2))
    with pytest.raises(ValueError, match="needs point inputs"):
        bike.reach(box, u=(u - 1, u + 1), w=w, dt=0.1, steps=5, sensitivity=True)
    with pytest.raises(ValueError, match="embedding='natural' only"):
        bike.reach(box, u=u, w=w, dt=0.1, steps=5, sensitivity=True, embedding="mixed-jacobian")
    with pytest.raises(TypeError, match="sensitivity must be True, False or a collection"):
        bike.reach(box, u=u, w=w, dt=0.1, steps=5, sensitivity="yes")
    with pytest.raises(ValueError, match="u contains NaN"):
        bike.reach(box, u=np.full((5, 2), np.nan), w=w, dt=0.1, steps=5, sensitivity=True)


def test_held_inputs(bike):
    """hold=7: derivatives along each move (an input held over 7 steps) are the sums of the
    per-step ones; non-constant blocks and non-dividing holds are errors."""
    moves = np.array([[-1.0, 0.05], [0.5, -0.1], [-2.0, 0.08], [1.0, 0.02]])
    u = np.repeat(moves, 7, axis=0)
    box = rb.Box.from_center([0.0, 0.0, 0.0, 10.0], [0.2, 0.3, 0.05, 0.25])
    w = rb.ConstantBounds([-0.5], [0.8])
    each = bike.reach(box, u=u, w=w, dt=0.1, steps=28, sensitivity=True)
    held = bike.reach(box, u=u, w=w, dt=0.1, steps=28, sensitivity=True, hold=7)
    assert held.dlower_du.shape == (29, 4, 4, 2)
    np.testing.assert_array_equal(held.lower, each.lower)
    np.testing.assert_allclose(held.dlower_du, each.dlower_du.reshape(29, 4, 4, 7, 2).sum(axis=3), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(held.dupper_du, each.dupper_du.reshape(29, 4, 4, 7, 2).sum(axis=3), rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(held.dlower_dx0, each.dlower_dx0)
    with pytest.raises(ValueError, match="constant over each block"):
        bike.reach(box, u=u, w=w, dt=0.1, steps=28, sensitivity=True, hold=14)
    with pytest.raises(ValueError, match="dividing steps"):
        bike.reach(box, u=u, w=w, dt=0.1, steps=28, sensitivity=True, hold=5)
    with pytest.raises(ValueError, match="hold applies"):
        bike.reach(box, u=u, w=w, dt=0.1, steps=28, hold=7)
