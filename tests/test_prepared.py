"""Prepared tube calls (System.prepare): the same tubes as reach, bit for bit; checks of what
changes per call; the fixed arguments validated once."""

from __future__ import annotations

import numpy as np
import pytest

import reachbox as rb


@pytest.mark.parametrize("substeps,method,mode", [(0, "rk4", "face"), (2, "rk4", "box"), (1, "euler", "face")])
def test_prepared_equals_reach(quadrotor, substeps, method, mode):
    w = rb.ConstantBounds([-0.2, -0.1], [0.2, 0.1])
    steps = 40
    step = quadrotor.prepare(dt=0.01, steps=steps, w=w, method=method, disturbance=mode, substeps=substeps)
    rng = np.random.default_rng(0)
    for k in range(5):
        c = rng.normal(size=6) * 0.1
        box = rb.Box.from_center(c, np.full(6, 0.05))
        for u in (np.array([9.81, 0.1]), np.column_stack([9.81 + rng.normal(size=steps), rng.normal(size=steps)]),
                  (np.array([9.0, -0.1]), np.array([10.0, 0.1]))):
            a = step(box.lower, box.upper, u)
            b = quadrotor.reach(box, u=u, w=w, dt=0.01, steps=steps, method=method, disturbance=mode, substeps=substeps)
            for f in ("lower", "upper", "inner_lower", "inner_upper", "times", "inner_times"):
                np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
            assert (a.method, a.disturbance) == (method, mode)
    # lists are accepted too
    t = step(list(box.lower), list(box.upper), [9.81, 0.0])
    assert t.lower.shape == (steps + 1, 6)


def test_prepared_fixes_bounds_and_parameters():
    s = rb.System(lambda x, u, w, t: [rb.param("k", 1.0) * x[0] + w[0]], n=1, p=1)
    w = rb.ConstantBounds([-0.1], [0.1])
    step = s.prepare(dt=0.1, steps=10, w=w, params={"k": -2.0})
    a = step(np.array([1.0]), np.array([1.5]))
    s.set_params(k=5.0)  # a later change does not reach the prepared call
    b = step(np.array([1.0]), np.array([1.5]))
    np.testing.assert_array_equal(a.upper, b.upper)
    np.testing.assert_array_equal(a.upper, s.reach(rb.Box([1.0], [1.5]), w=w, dt=0.1, steps=10, params={"k": -2.0}).upper)


def test_prepared_bad_input(quadrotor):
    w = rb.ConstantBounds([-0.2, -0.1], [0.2, 0.1])
    with pytest.raises(ValueError, match="dt must be a positive"):
        quadrotor.prepare(dt=-1.0, steps=10, w=w)
    with pytest.raises(ValueError, match="unknown method"):
        quadrotor.prepare(dt=0.1, steps=10, w=w, method="rk5")
    with pytest.raises(ValueError, match="disturbance|bounds"):
        quadrotor.prepare(dt=0.1, steps=10, w=rb.ConstantBounds([0.0], [0.0]))
    step = quadrotor.prepare(dt=0.01, steps=10, w=w)
    lo, hi, u = np.zeros(6), np.ones(6), np.array([9.81, 0.0])
    with pytest.raises(ValueError, match=r"lower must have shape \(6,\)"):
        step(np.zeros(5), hi, u)
    with pytest.raises(ValueError, match="box: lower 1 > upper 0 at entry 0"):
        step(hi, lo, u)
    with pytest.raises(ValueError, match=r"box: entry 0 is not finite \(NaN"):
        step(np.full(6, np.nan), hi, u)
    with pytest.raises(ValueError, match="not finite"):
        step(np.full(6, -np.inf), hi, u)
    with pytest.raises(ValueError, match="u contains NaN"):
        step(lo, hi, np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match=r"u has shape \(3, 2\)"):
        step(lo, hi, np.zeros((3, 2)))
    with pytest.raises(ValueError, match="u is required"):
        step(lo, hi)


@pytest.mark.parametrize("substeps", [0, 2])
def test_prepared_boxes_are_the_tube_boxes(quadrotor, substeps):
    """The fast path returns the tube's step boxes bit for bit, into given arrays when asked."""
    w = rb.ConstantBounds([-0.2, -0.1], [0.2, 0.1])
    steps = 25
    step = quadrotor.prepare(dt=0.01, steps=steps, w=w, substeps=substeps)
    rng = np.random.default_rng(1)
    L, U = np.full((steps + 1, 6), np.nan), np.full((steps + 1, 6), np.nan)
    for u in (np.array([9.81, 0.1]), np.column_stack([9.81 + rng.normal(size=steps), rng.normal(size=steps)]),
              (np.array([9.0, -0.1]), np.array([10.0, 0.1])), [9.81, 0.0]):
        c = rng.normal(size=6) * 0.1
        tube = step(c - 0.05, c + 0.05, u)
        lo, hi = step.boxes(c - 0.05, c + 0.05, u)
        np.testing.assert_array_equal(lo, tube.lower)
        np.testing.assert_array_equal(hi, tube.upper)
        got = step.boxes(list(c - 0.05), c + 0.05, u, out=(L, U))
        assert got[0] is L and got[1] is U
        np.testing.assert_array_equal(L, tube.lower)
        np.testing.assert_array_equal(U, tube.upper)
    # the boxes kept by `record` are the Tube's too
    for rec, rows in (("final", 1), (5, 6)):
        kept = quadrotor.prepare(dt=0.01, steps=steps, w=w, substeps=substeps, record=rec)
        lo, hi = kept.boxes(c - 0.05, c + 0.05, u)
        assert lo.shape == (rows, 6)
        np.testing.assert_array_equal(hi, kept(c - 0.05, c + 0.05, u).upper)
    # a Fortran-order schedule and a strided box are read as their values
    sched = np.column_stack([9.81 + rng.normal(size=steps), rng.normal(size=steps)])
    np.testing.assert_array_equal(step.boxes(c - 0.05, c + 0.05, np.asfortranarray(sched))[1], step(c - 0.05, c + 0.05, sched).upper)
    wide = np.zeros((6, 2))
    wide[:, 0] = c - 0.05
    np.testing.assert_array_equal(step.boxes(wide[:, 0], c + 0.05, u)[0], step(c - 0.05, c + 0.05, u).lower)


def test_prepared_boxes_bad_out(quadrotor):
    step = quadrotor.prepare(dt=0.01, steps=10, w=rb.ConstantBounds([-0.2, -0.1], [0.2, 0.1]))
    lo, hi, u = np.zeros(6), np.full(6, 0.1), np.array([9.81, 0.0])
    good = np.zeros((11, 6))
    with pytest.raises(ValueError, match=r"out\[0\] must have shape \(11, 6\)"):
        step.boxes(lo, hi, u, out=(np.zeros((10, 6)), good))
    with pytest.raises(TypeError, match=r"out\[1\] must be a 2-D float64"):
        step.boxes(lo, hi, u, out=(good, np.zeros((11, 6), dtype=np.float32)))
    with pytest.raises(ValueError, match=r"out\[0\] must be a C-contiguous"):
        step.boxes(lo, hi, u, out=(np.zeros((11, 6), order="F"), good))
    ro = np.zeros((11, 6))
    ro.flags.writeable = False
    with pytest.raises(ValueError, match=r"out\[0\] must be a writeable"):
        step.boxes(lo, hi, u, out=(ro, good))
    with pytest.raises(ValueError, match="two arrays"):
        step.boxes(lo, hi, u, out=(good, good))
    with pytest.raises(TypeError, match="out must be a pair"):
        step.boxes(lo, hi, u, out=good[:1])
    with pytest.raises(ValueError, match=r"lower must have shape \(6,\)"):
        step.boxes(np.zeros(5), hi, u)
    with pytest.raises(ValueError, match="box: lower 0.1 > upper 0"):
        step.boxes(hi, lo, u)
    with pytest.raises(ValueError, match="u contains NaN"):
        step.boxes(lo, hi, np.array([np.nan, 0.0]))
    # a failed call leaves no borrow behind: the same arrays work afterwards
    L, U = np.zeros((11, 6)), np.zeros((11, 6))
    with pytest.raises(ValueError):
        step.boxes(hi, lo, u, out=(L, U))
    step.boxes(lo, hi, u, out=(L, U))
    assert (U[-1] >= L[-1]).all()
