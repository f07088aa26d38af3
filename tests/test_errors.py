"""Bad input gives a clear ValueError / TypeError naming the problem; no Rust panic reaches Python."""

from __future__ import annotations

import dataclasses

import math

import numpy as np
import pytest

import reachbox as rb
from reachbox import _core
from reachbox.models import equilibrium_example, planar_quadrotor

Q = planar_quadrotor()
BOX = rb.Box.from_center(np.zeros(6), np.full(6, 0.1))
W = rb.ConstantBounds([-0.1, -0.1], [0.1, 0.1])
U = [9.81, 0.0]


def reach(**kw):
    args = dict(box=BOX, u=U, w=W, dt=0.01, steps=10)
    args.update(kw)
    return Q.reach(args.pop("box"), **args)


@pytest.mark.parametrize("kw,exc,match", [
    (dict(box=rb.Box(np.zeros(3), np.ones(3))), ValueError, "n = 6"),
    (dict(box=[0, 1]), TypeError, "rb.Box"),
    (dict(u=[1.0, 2.0, 3.0]), ValueError, r"u has shape \(3,\)"),
    (dict(u=np.zeros((7, 2))), ValueError, r"u has shape \(7, 2\)"),
    (dict(u=[math.nan, 0.0]), ValueError, "u contains NaN"),
    (dict(u=[math.inf, 0.0]), ValueError, "u must be finite"),
    # float64 arrays take the fast path: the engine checks them, with the same messages
    (dict(u=np.array([math.nan, 0.0])), ValueError, r"u contains NaN \(at input 0\)"),
    (dict(u=np.array([0.0, -math.inf])), ValueError, r"u must be finite \(at input 1"),
    (dict(u=np.where(np.arange(20).reshape(10, 2) == 13, math.nan, 1.0)), ValueError, r"u contains NaN \(at step 6, input 1\)"),
    (dict(u=np.full((10, 2), math.inf)[::-1]), ValueError, "u must be finite"),
    (dict(u=(np.array([1.0, 1.0]), np.array([0.0, 0.0]))), ValueError, "lower end above upper"),
    (dict(u=(np.ones((10, 2)), np.where(np.arange(20).reshape(10, 2) == 7, 0.0, 1.0))), ValueError,
     r"u: lower end above upper end \(at step 3, input 1"),
    (dict(u=(np.array([0.0, math.nan]), np.array([1.0, 1.0]))), ValueError, r"u contains NaN \(at input 1\)"),
    # a (lower, upper) pair of float64 arrays is passed to the engine as it is: its checks
    (dict(box=(np.zeros(6), np.where(np.arange(6) == 4, -1.0, 1.0))), ValueError,
     "initial box: lower 0 > upper -1 at entry 4"),
    (dict(box=(np.full(6, math.nan), np.ones(6))), ValueError, "initial lower contains NaN"),
    (dict(box=(np.zeros(6), np.full(6, math.inf))), ValueError, "initial box: entry 0 is not finite"),
    (dict(box=(np.zeros(5), np.ones(5))), ValueError, "n = 6"),
    (dict(box=([0.0] * 6, [math.nan] * 6)), ValueError, "upper contains NaN"),
    (dict(u=None), ValueError, "u is required"),
    (dict(w=None), ValueError, "p = 2 disturbances"),
    (dict(w=rb.ConstantBounds([0.0], [1.0])), ValueError, "bounds have 1"),
    (dict(w="wind"), TypeError, "ConstantBounds"),
    (dict(method="rk45"), ValueError, "unknown method 'rk45'"),
    (dict(disturbance="faces"), ValueError, "unknown disturbance 'faces'"),
    (dict(method=4), TypeError, "method must be a string, one of .rk4., .euler."),
    (dict(disturbance=None), TypeError, "disturbance must be a string"),
    (dict(dt=0.0), ValueError, "dt must be a positive"),
    (dict(dt=math.nan), ValueError, "dt must be a positive"),
    (dict(dt=None), TypeError, "dt must be a number"),
    (dict(steps=-1), ValueError, "steps must be >= 0"),
    (dict(steps=2.5), TypeError, "steps must be an integer"),
    (dict(substeps=-2), ValueError, "substeps must be >= 0"),
    (dict(inflate="yes"), TypeError, "inflate must be True or False"),
    (dict(params={"k": 1.0}), ValueError, "unknown parameter 'k'"),
])
def test_reach_arguments(kw, exc, match):
    with pytest.raises(exc, match=match):
        reach(**kw)


@pytest.mark.parametrize("lo,hi,match", [
    ([0.0, 1.0], [1.0, 0.0], r"lower\[1\] = 1.0 is above upper\[1\] = 0.0"),
    ([math.nan], [1.0], "lower contains NaN"),
    ([0.0, 0.0], [1.0], "upper must have 2 entries"),
    ([[0.0]], [[1.0]], "lower must be 1-D"),
    ([math.inf], [math.inf], "contains no point"),
    (["a"], [1.0], "lower must be an array of numbers"),
])
def test_box_validation(lo, hi, match):
    with pytest.raises((ValueError, TypeError), match=match):
        rb.Box(lo, hi)


def test_bounds_validation():
    z = np.linspace(0, 1, 5)
    with pytest.raises(ValueError, match=r"lower\[0\] = 1.0 > upper\[0\] = 0.0"):
        rb.ConstantBounds([1.0], [0.0])
    with pytest.raises(ValueError, match="strictly increasing"):
        rb.GridTable("x0", z[::-1], z, z)
    with pytest.raises(ValueError, match="shape"):
        rb.GridTable("x0", z, z[:4], z[:4])
    with pytest.raises(ValueError, match="NaN"):
        rb.GridTable("x0", z, np.full(5, math.nan), z)
    with pytest.raises(ValueError, match="lower > upper at node"):
        rb.GridTable("x0", z, z + 1, z)
    with pytest.raises(ValueError, match="coordinate 'y2'"):
        rb.GridTable("y2", z, z, z)
    with pytest.raises(ValueError, match="2 coordinates but 1 grid axes"):
        rb.GridTable(["x0", "x1"], [z], z, z)
    with pytest.raises(TypeError, match="component 0"):
        rb.GridBounds(["nope"])
    table = rb.GridBounds([rb.GridTable("x9", z, z - 1, z + 1), (-1.0, 1.0)])
    with pytest.raises(ValueError, match="out of range"):
        reach(w=table)


def test_leaving_the_grid_is_an_error_not_a_silent_bound():
    z = np.linspace(-0.05, 0.05, 11)
    table = rb.GridBounds([rb.GridTable("x2", z, z * 0 - 0.1, z * 0 + 0.1), (-0.1, 0.1)])
    with pytest.raises(ValueError, match="unbounded at step 1: the bounds of disturbance 0 are infinite.*left the grid"):
        reach(w=table)


def test_too_large_step_is_reported():
    fast = rb.System(lambda x, u, w, t: [-300.0 * x[0]], n=1)
    with pytest.raises(ValueError, match="lower end passed its upper end.*reduce dt"):
        fast.reach(rb.Box([-1.0], [1.0]), dt=0.1, steps=5, method="euler", inflate=False)


def test_domain_error_is_reported():
    s = rb.System(lambda x, u, w, t: [rb.sqrt(x[0])], n=1)
    with pytest.raises(ValueError, match="unbounded"):
        s.reach(rb.Box([-3.0], [-2.0]), dt=0.01, steps=3)
    with pytest.raises(ValueError, match="NaN or infinite in state 0 at step 1"):
        s.simulate([-3.0], dt=0.01, steps=3)


def test_simulate_arguments():
    with pytest.raises(TypeError, match="not bounds"):
        Q.simulate(np.zeros(6), u=U, w=W, dt=0.01, steps=3)
    with pytest.raises(ValueError, match="x0 contains NaN"):
        Q.simulate(np.full(6, math.nan), u=U, w=[0.0, 0.0], dt=0.01, steps=3)
    with pytest.raises(ValueError, match=r"x0 must have shape \(6,\)"):
        Q.simulate(np.zeros(5), u=U, w=[0.0, 0.0], dt=0.01, steps=3)
    with pytest.raises(ValueError, match="w has 3 trajectories"):
        Q.simulate(np.zeros((2, 6)), u=U, w=np.zeros((3, 3, 2)), dt=0.01, steps=3)
    with pytest.raises(ValueError, match="substeps must be >= 1"):
        Q.simulate(np.zeros(6), u=U, w=[0.0, 0.0], dt=0.01, steps=3, substeps=0)
    with pytest.raises(ValueError, match="w is required"):
        Q.simulate(np.zeros(6), u=U, dt=0.01, steps=3)


def test_eval_arguments():
    with pytest.raises(ValueError, match="x must have a last axis of length 6"):
        Q.eval(np.zeros(5), U, [0.0, 0.0])
    with pytest.raises(ValueError, match="cannot broadcast"):
        Q.eval(np.zeros((3, 6)), np.zeros((2, 2)), [0.0, 0.0])
    with pytest.raises(ValueError, match="u is required"):
        Q.eval(np.zeros(6))


@pytest.mark.parametrize("u,match", [
    (np.array([math.nan, 0.0]), r"u contains NaN \(at input 0\)"),
    (np.array([0.0, -math.inf]), r"u must be finite \(at input 1"),
    ([math.nan, 0.0], "u contains NaN"),
])
def test_embedding_inputs_are_checked(u, match):
    with pytest.raises(ValueError, match=match):
        Q.embedding(np.zeros(6), np.ones(6), u=u, w=W)


def test_batch_arguments():
    lo = np.zeros((3, 6))
    with pytest.raises(ValueError, match=r"shape \(B, 6\)"):
        Q.reach_batch(lo[:, :5], lo[:, :5] + 1, u=U, w=W, dt=0.01, steps=2)
    with pytest.raises(ValueError, match="one per problem"):
        Q.reach_batch(lo, lo + 0.1, u=U, w=[W, W], dt=0.01, steps=2)
    with pytest.raises(ValueError, match="u has 2 problems"):
        Q.reach_batch(lo, lo + 0.1, u=np.zeros((2, 2, 2)), w=W, dt=0.01, steps=2)
    per_problem = np.ones((3, 2, 2))
    per_problem[2, 1, 0] = math.nan
    with pytest.raises(ValueError, match=r"u contains NaN \(at problem 2, step 1, input 0\)"):
        Q.reach_batch(lo, lo + 0.1, u=per_problem, w=W, dt=0.01, steps=2)


def test_batch_out_arguments():
    lo = np.zeros((3, 6))
    call = lambda out, steps=2, b=3: Q.reach_batch(lo[:b], lo[:b] + 0.1, u=U, w=W, dt=0.01, steps=steps, out=out)
    good = call(None)
    with pytest.raises(TypeError, match="out must be a TubeBatch"):
        call((good.lower, good.upper))
    with pytest.raises(ValueError, match=r"out.lower must be a float64 array of shape \(3, 4, 6\)"):
        call(good, steps=3)
    with pytest.raises(ValueError, match=r"out.lower must be a float64 array of shape \(2, 3, 6\)"):
        call(good, b=2)
    frozen = call(None)
    frozen.upper.setflags(write=False)
    with pytest.raises(ValueError, match="out.upper must be C-contiguous and writeable"):
        call(frozen)
    strided = dataclasses.replace(call(None), lower=np.zeros((3, 3, 12))[:, :, ::2])
    with pytest.raises(ValueError, match="out.lower must be C-contiguous"):
        call(strided)
    aliased = dataclasses.replace(call(None), upper=good.lower)
    aliased = dataclasses.replace(aliased, lower=good.lower)
    with pytest.raises(ValueError, match="out:"):
        call(aliased)


# ------------------------------------------------------------------ no panic crosses the boundary

def codes(*names):
    return [_core.OPCODES[n][0] for n in names]


@pytest.mark.parametrize("args,match", [
    ((codes("add"), [0], [1], [0.0], [0], 1, 0, 0, 0), "not an earlier op"),
    ((codes("x"), [4], [0], [0.0], [0], 1, 0, 0, 0), r"reads x\[4\]"),
    (([99], [0], [0], [0.0], [0], 1, 0, 0, 0), "unknown opcode 99"),
    ((codes("x"), [0], [0], [0.0], [5], 1, 0, 0, 0), "beyond the end"),
    ((codes("x"), [0], [0], [0.0], [0, 0], 1, 0, 0, 0), "2 outputs but n = 1"),
    ((codes("const"), [0], [0], [math.inf], [0], 1, 0, 0, 0), "not finite"),
    ((codes("x", "powi"), [0, 0], [0, 0], [0.0, 2.5], [1], 1, 0, 0, 0), "exponent"),
    (([], [], [], [], [], 0, 0, 0, 0), "no ops"),
    ((codes("x"), [0, 1], [0], [0.0], [0], 1, 0, 0, 0), "differ in length"),
])
def test_malformed_tapes_are_value_errors(args, match):
    with pytest.raises(ValueError, match=match):
        _core.Tape(*args)


def test_random_wire_data_never_panics():
    rng = np.random.default_rng(5)
    all_codes = [c for c, _ in _core.OPCODES.values()] + [7, 99, 255]
    for _ in range(3000):
        k = int(rng.integers(1, 8))
        args = ([int(rng.choice(all_codes)) for _ in range(k)], rng.integers(0, 6, k).tolist(),
                rng.integers(0, 6, k).tolist(), rng.choice([0.0, 2.0, -1.5, 1e308], k).tolist(),
                rng.integers(0, 8, int(rng.integers(1, 3))).tolist(), int(rng.integers(1, 3)),
                int(rng.integers(0, 2)), int(rng.integers(0, 2)), int(rng.integers(0, 2)))
        try:
            tape = _core.Tape(*args)
        except ValueError:
            continue
        n, m, p, q = tape.n, tape.m, tape.p, tape.n_params
        x = rng.normal(size=(3, n))
        try:
            tape.eval_point(x, np.zeros((3, m)), np.zeros((3, p)), np.zeros(3), np.zeros(q))
            lo = x - 1
            tape.reach(lo, x + 1, np.zeros((1, 1, m)), np.zeros((1, 1, m)),
                       [_core.Bounds([(-1.0, 1.0)] * p)], np.zeros(q), 0.01, 5, 1, "rk4", "face", 0.0, True)
        except ValueError:
            pass


def test_core_entry_points_reject_bad_shapes():
    tape = Q._tape
    b = _core.Bounds([(-1.0, 1.0)] * 2)
    z = np.zeros
    with pytest.raises(ValueError, match="initial boxes must have shape"):
        tape.reach(z((1, 5)), z((1, 5)), z((1, 1, 2)), z((1, 1, 2)), [b], z(0), 0.01, 3, 0, "rk4", "face", 0.0, True)
    with pytest.raises(ValueError, match="inputs must have shape"):
        tape.reach(z((1, 6)), z((1, 6)), z((1, 2, 2)), z((1, 2, 2)), [b], z(0), 0.01, 3, 0, "rk4", "face", 0.0, True)
    with pytest.raises(ValueError, match="expected 0 parameter values"):
        tape.reach(z((1, 6)), z((1, 6)), z((1, 1, 2)), z((1, 1, 2)), [b], z(2), 0.01, 3, 0, "rk4", "face", 0.0, True)
    with pytest.raises(ValueError, match="eval_point: expected"):
        tape.eval_point(z((2, 6)), z((3, 2)), z((2, 2)), z(2), z(0))
    with pytest.raises(TypeError, match="bounds component 0: expected a GridTable or a \\(lo, hi\\) pair"):
        _core.Bounds([("spline", 0.0, 1.0)])
    with pytest.raises(ValueError, match="coordinate 'z0'"):
        _core.Coord.parse("z0")
    with pytest.raises(ValueError, match="bounds component 0: .*no real number"):
        _core.Bounds([(math.inf, math.inf)])
    with pytest.raises(ValueError, match="the model has p = 2 disturbances"):
        tape.reach(z((1, 6)), z((1, 6)), z((1, 1, 2)), z((1, 1, 2)), [_core.Bounds([])], z(0), 0.01, 3, 0, "rk4", "face", 0.0, True)
    # the result arrays come in their final shapes; `single` is for one problem without `out`
    args = (z((1, 1, 2)), z((1, 1, 2)), [b], z(0), 0.01, 3, 2, "rk4", "face", 0.0, True)
    one = tape.reach(z((1, 6)), z((1, 6)), *args, None, True)
    assert [a.shape for a in one[:4]] == [(4, 6), (4, 6), (3, 2, 6), (3, 2, 6)] and one[4] is None
    two = tape.reach(z((2, 6)), z((2, 6)), *args)
    assert [a.shape for a in two[:4]] == [(2, 4, 6), (2, 4, 6), (2, 3, 2, 6), (2, 3, 2, 6)]
    # validated tubes also give their step enclosures, (B, steps, n)
    val = tape.reach(z((2, 6)), z((2, 6)), *args[:7], "validated", *args[8:])
    assert [a.shape for a in val[4]] == [(2, 3, 6), (2, 3, 6)]
    with pytest.raises(ValueError, match="single needs one problem, got 2"):
        tape.reach(z((2, 6)), z((2, 6)), *args, None, True)
    outs = tuple(z(shape) for shape in [(1, 4, 6), (1, 4, 6), (1, 6, 6), (1, 6, 6)])
    with pytest.raises(ValueError, match="single and out exclude each other"):
        tape.reach(z((1, 6)), z((1, 6)), *args, outs, True)


def test_unknown_method_at_the_core():
    e = equilibrium_example()
    with pytest.raises(ValueError, match="unknown method 'rk2'"):
        e._tape.reach(np.zeros((1, 2)), np.ones((1, 2)), np.zeros((1, 1, 0)), np.zeros((1, 1, 0)),
                      [_core.Bounds([(0.0, 0.0)])], np.zeros(0), 0.01, 3, 0, "rk2", "box", 0.0, True)


@pytest.mark.parametrize("bad,msg", [([0, 0], "nonzero"), ([[1, 2]], "1-D"), ({-1: 1.0}, "state indices"),
                                     ([np.inf, 1], "finite")])
def test_linear_coord_rejects_bad_weights(bad, msg):
    with pytest.raises(ValueError, match=msg):
        rb.LinearCoord(bad)


def test_linear_coord_reading_a_missing_state_is_a_clear_error():
    t = rb.GridTable(rb.LinearCoord({1: 1.0}), [0.0, 1.0], [0.0, 0.0], [1.0, 1.0])
    s = rb.System(lambda x, u, w, t: [w[0] * x[0]], n=1, p=1)
    with pytest.raises(ValueError, match="out of range"):
        s.reach(rb.Box([0.0], [1.0]), w=rb.GridBounds([t]), dt=0.1, steps=2)


def test_grid_tables_are_checked_by_the_engine_at_construction():
    """The engine validates a table when rb.GridTable is built (one place for the rules); its
    messages name the node by its index along each axis and the shapes."""
    ax0, ax1 = np.linspace(0, 1, 3), np.linspace(0, 2, 4)
    lo = np.zeros((3, 4))
    hi = np.ones((3, 4))
    bad = hi.copy()
    bad[1, 2] = -1.0
    with pytest.raises(ValueError, match=r"GridTable: lower > upper at node \(1, 2\)"):
        rb.GridTable(["x0", "u1"], [ax0, ax1], lo, bad)
    nan = lo.copy()
    nan[2, 3] = math.nan
    with pytest.raises(ValueError, match=r"GridTable: lower is NaN at node \(2, 3\)"):
        rb.GridTable(["x0", ("u", 1)], [ax0, ax1], nan, hi)
    with pytest.raises(ValueError, match=r"GridTable: upper has shape \[4, 3\], the grid has \[3, 4\]"):
        rb.GridTable(["x0", "x1"], [ax0, ax1], lo, hi.T)
    with pytest.raises(ValueError, match="GridTable: grid axis 1: needs at least 2 nodes"):
        rb.GridTable(["x0", "x1"], [ax0, [0.0]], lo[:, :1], hi[:, :1])
    with pytest.raises(ValueError, match="GridTable: outside"):
        rb.GridTable("x0", ax0, lo[:, 0], hi[:, 0], outside=(1.0, -1.0))
    with pytest.raises(ValueError, match="coordinate 'x-1'"):
        rb.GridTable("x-1", ax0, lo[:, 0], hi[:, 0])


def test_bounds_objects_pickle_and_query_the_same():
    import pickle

    lin = rb.LinearCoord([0.0, 2.0, -1.0])
    t = rb.GridTable([lin, "u0"], [np.linspace(-3, 3, 7), np.linspace(0, 1, 3)], np.zeros((7, 3)) - 1,
                     np.arange(21.0).reshape(7, 3))
    b = rb.GridBounds([t, (-1.0, 2.0)])
    b2 = pickle.loads(pickle.dumps(b))
    args = (np.array([[0.1, 0.2, 0.3]]), np.array([[0.4, 0.5, 0.6]]), np.array([[0.2]]), np.array([[0.7]]))
    for x, y in zip(b.query(*args), b2.query(*args)):
        np.testing.assert_array_equal(x, y)
    assert pickle.loads(pickle.dumps(lin)) == lin and repr(t) == repr(pickle.loads(pickle.dumps(t)))
    c = pickle.loads(pickle.dumps(rb.ConstantBounds([-1.0], [1.0])))
    assert c.lower.tolist() == [-1.0] and c.upper.tolist() == [1.0]


@pytest.mark.parametrize("embedding", ["natural", "mixed-jacobian"])
def test_box_pairs_are_checked_in_every_embedding(embedding):
    bad = (np.zeros(6), np.where(np.arange(6) == 2, math.nan, 1.0))
    with pytest.raises(ValueError, match=r"initial (upper contains NaN|box: entry 2 is not finite)"):
        reach(box=bad, embedding=embedding)
    flipped = (np.ones(6), np.zeros(6))
    with pytest.raises(ValueError, match="lower 1 > upper 0 at entry 0"):
        reach(box=flipped, embedding=embedding)
    # and a good pair gives the tube of the same Box
    lo, hi = BOX.lower.copy(), BOX.upper.copy()
    a, b = reach(box=(lo, hi), embedding=embedding), reach(box=BOX, embedding=embedding)
    np.testing.assert_array_equal(a.lower, b.lower)
    np.testing.assert_array_equal(a.upper, b.upper)


def test_assigning_parameters_by_name_tuple():
    def f(x, u, w, t):
        return [rb.param("a") * x[0] + rb.param("b", 2.0)]

    s = rb.System(f, n=1)
    with pytest.raises(ValueError, match="parameter 'a' has no value"):
        s.eval([1.0])
    s._params.assign(("a",), np.array([3.0]))
    assert s.eval([1.0])[0] == 5.0
    v = s._params.vector(None)
    s._params.assign(("b", "a"), np.array([1.0, -1.0]))  # the cached vector is rewritten, not edited
    assert s.eval([1.0])[0] == 0.0 and s.params == {"a": -1.0, "b": 1.0}
    assert list(v) == [3.0, 2.0] and not v.flags.writeable
    with pytest.raises(ValueError, match="unknown parameter 'c'"):
        s._params.assign(("a", "c"), np.array([1.0, 2.0]))
    with pytest.raises(ValueError, match="parameter 'b' must be finite, got nan"):
        s._params.assign(("a", "b"), np.array([1.0, math.nan]))
    with pytest.raises(ValueError, match="2 parameter values expected"):
        s._params.assign(("a", "b"), np.array([1.0]))
    assert s.params == {"a": -1.0, "b": 1.0}
