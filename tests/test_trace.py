"""Tracing: every symbolic op matches numpy on points, subexpressions are shared, parameters change
without re-tracing, and tracing mistakes give clear errors."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

import reachbox as rb
from reachbox.models import bicycle, equilibrium_example, planar_quadrotor


def every_op(x, u, w, t):
    a, b, c = x
    return [
        a + b - c * u[0] / (2.0 + b**2) + (-a) + 3 ** a,
        rb.sin(a) * rb.cos(b) + rb.tan(c / 4) - rb.atan(a) + rb.tanh(b) + np.exp(-a**2) + rb.log(1 + b**2),
        rb.sqrt(1 + c**2) + abs(a) + rb.abs(b) + rb.minimum(a, b) + rb.maximum(c, 0.5) + rb.clip(a, -0.3, 0.3)
        + a**3 + b**-2 + (1 + c**2) ** 0.5 + (2 + a**2) ** 1.7 + np.float64(2.5) * w[0] + t * rb.param("k", 0.5),
    ]


def every_op_numpy(x, u, w, t, k=0.5):
    a, b, c = x[..., 0], x[..., 1], x[..., 2]
    return np.stack([
        a + b - c * u[..., 0] / (2.0 + b**2) + (-a) + 3**a,
        np.sin(a) * np.cos(b) + np.tan(c / 4) - np.arctan(a) + np.tanh(b) + np.exp(-a**2) + np.log(1 + b**2),
        np.sqrt(1 + c**2) + np.abs(a) + np.abs(b) + np.minimum(a, b) + np.maximum(c, 0.5) + np.clip(a, -0.3, 0.3)
        + a**3 + b**-2.0 + (1 + c**2) ** 0.5 + (2 + a**2) ** 1.7 + 2.5 * w[..., 0] + t * k,
    ], -1)


def test_every_op_matches_numpy():
    s = rb.System(every_op, n=3, m=1, p=1)
    rng = np.random.default_rng(0)
    x = rng.uniform(-2, 2, (50, 3))
    u = rng.uniform(-1, 1, (50, 1))
    w = rng.uniform(-1, 1, (50, 1))
    t = rng.uniform(0, 3, 50)
    np.testing.assert_allclose(s.eval(x, u, w, t), every_op_numpy(x, u, w, t), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(s.eval(x, u, w, t, params={"k": 2.0}), every_op_numpy(x, u, w, t, 2.0), rtol=1e-13)
    s.set_params(k=-1.0)
    np.testing.assert_allclose(s.eval(x, u, w, t), every_op_numpy(x, u, w, t, -1.0), rtol=1e-13)
    assert s.params == {"k": -1.0}


@pytest.mark.parametrize("entry", rb._core.OP_INFO, ids=lambda e: e[0])
def test_every_table_op_traces_like_numpy(entry):
    """Each op of the engine's table, through rb.<name> (when exported) and every numpy ufunc that
    traces to it, on scalars and on object arrays: the point values are numpy's, the interval
    values contain them."""
    name, _code, arity, ufuncs, _comm, doc = entry
    if arity == 0 or not ufuncs:
        return  # leaves and the ops the tracer picks for ** (powi, powf) are tested elsewhere
    fns = [getattr(np, u) for u in ufuncs] + ([getattr(rb, name)] if doc else [])
    ref = getattr(np, ufuncs[0])
    x = np.array([[0.3, 1.7], [-0.8, 0.6], [1.2, -1.1]])
    want = ref(x[:, 0], x[:, 1]) if arity == 2 else ref(np.abs(x[:, 0]) + 0.1)
    for fn in fns:
        # numpy maps a unary ufunc over an object array by element methods; binary ufuncs other
        # than the operators compare elements, which symbolic values refuse (rb.<name> maps them)
        for as_array in (False, True) if arity == 1 or not isinstance(fn, np.ufunc) else (False,):
            def f(xs, u, w, t, fn=fn, as_array=as_array):
                a = np.abs(xs[0]) + 0.1 if arity == 1 else xs[0]
                if as_array:  # numpy on object arrays of expressions
                    args = (np.array([a], dtype=object),) + ((np.array([xs[1]], dtype=object),) if arity == 2 else ())
                    out = fn(*args)[0]
                else:
                    out = fn(a, xs[1]) if arity == 2 else fn(a)
                return [out, xs[1]]
            s = rb.System(f, n=2)
            np.testing.assert_allclose(s.eval(x)[:, 0], want, rtol=1e-14, err_msg=f"{name} via {fn}")
    lo, hi = s._tape.eval_interval(x.copy(), x.copy(), *([np.zeros((3, 0))] * 4), np.zeros(3), np.zeros(0))
    assert np.all(lo[:, 0] <= want) and np.all(want <= hi[:, 0])


def test_eval_broadcasts_over_leading_axes():
    q = planar_quadrotor()
    x = np.zeros((4, 3, 6))
    out = q.eval(x, [9.81, 0.0], [[0.1, 0.2]])
    assert out.shape == (4, 3, 6)
    np.testing.assert_allclose(out[..., 1], -0.0 + 0.1)
    np.testing.assert_allclose(out[..., 3], 0.2, atol=1e-15)
    assert q.eval(np.zeros(6), [9.81, 0.0], [0.0, 0.0]).shape == (6,)


def test_common_subexpressions_are_shared():
    def f(x, u, w, t):
        s = rb.sin(x[0] + x[1])
        return [s * s + rb.sin(x[0] + x[1]), rb.sin(x[1] + x[0]) * 2.0]

    sysm = rb.System(f, n=2)
    ops = [int(c) for c in sysm.traced.codes]
    sin_code = rb._core.OPCODES["sin"][0]
    add_code = rb._core.OPCODES["add"][0]
    assert ops.count(sin_code) == 1  # x0 + x1 and x1 + x0 are one node, its sine one node
    assert ops.count(add_code) == 2  # x0 + x1 once, then s*s + s
    np.testing.assert_allclose(sysm.eval([0.3, 0.4]), [math.sin(0.7) ** 2 + math.sin(0.7), 2 * math.sin(0.7)])


def test_closed_loop_is_just_a_traced_function():
    K = np.array([1.0, 1.5])

    def closed(x, u, w, t):
        ctrl = -(K[0] * x[0] + K[1] * x[1])  # a traced controller of the state
        return [x[1], ctrl + w[0]]

    s = rb.System(closed, n=2, p=1)
    np.testing.assert_allclose(s.eval([1.0, 2.0], None, [0.0]), [2.0, -4.0])


def test_models_evaluate_as_written():
    b = bicycle()
    x = np.array([1.0, 2.0, 0.3, 20.0])
    u = np.array([-2.0, 0.2])
    beta = math.atan(3.3 / 5.5 * math.tan(0.2))
    np.testing.assert_allclose(b.eval(x, u, [0.5]), [20 * math.cos(0.3 + beta), 20 * math.sin(0.3 + beta),
                                                    20 / 3.3 * math.sin(beta), -1.5])
    e = equilibrium_example()
    np.testing.assert_allclose(e.eval([1.0, 2.0], None, [0.5]), [-1 - 1 - 2 - 0.5, -2 - 8 + 1 + 0.125])


@pytest.mark.parametrize("f,exc,match", [
    (lambda x, u, w, t: [x[0]], ValueError, "returned 1 outputs, expected n = 2"),
    (lambda x, u, w, t: [x[0], x[1], x[0]], ValueError, "returned 3 outputs"),
    (lambda x, u, w, t: [x[0] if x[0] > 0 else -x[0], x[1]], TypeError, "no truth value"),
    (lambda x, u, w, t: [math.sin(x[0]), x[1]], TypeError, "cannot become a float"),
    (lambda x, u, w, t: [np.arctan2(x[0], x[1]), x[1]], TypeError, "arctan2"),
    (lambda x, u, w, t: [x[0], "a"], TypeError, "output 1"),
    (lambda x, u, w, t: [x[0] * float("inf"), x[1]], ValueError, "not finite"),
    (lambda x, u, w, t: [x[0], x[5]], IndexError, "index"),
])
def test_tracing_errors(f, exc, match):
    with pytest.raises(exc, match=match):
        rb.System(f, n=2)


def test_constructor_arguments_checked():
    with pytest.raises(TypeError, match="callable"):
        rb.System(3, n=2)
    with pytest.raises(TypeError, match="n must be an integer"):
        rb.System(lambda x, u, w, t: [x[0]], n=1.5)
    with pytest.raises(ValueError, match="n must be >= 1"):
        rb.System(lambda x, u, w, t: [], n=0)


def test_param_errors():
    def f(x, u, w, t):
        return [rb.param("k") * x[0]]

    s = rb.System(f, n=1)
    with pytest.raises(ValueError, match="parameter 'k' has no value"):
        s.eval([1.0])
    with pytest.raises(ValueError, match="unknown parameter 'q'"):
        s.set_params(q=1.0)
    with pytest.raises(ValueError, match="finite"):
        s.set_params(k=math.nan)
    s.set_params(k=3.0)
    assert s.eval([2.0])[0] == 6.0
    with pytest.raises(TypeError, match="traced"):
        rb.param("z") + 1.0  # outside a trace


def test_symbolic_values_do_not_leak_between_threads():
    errors = []

    def worker():
        try:
            for _ in range(20):
                s = rb.System(lambda x, u, w, t: [rb.sin(x[0]) * x[1], x[0]], n=2)
                assert s.eval([0.5, 2.0])[0] == pytest.approx(2 * math.sin(0.5))
        except Exception as e:  # pragma: no cover - reported below
            errors.append(e)

    th = [threading.Thread(target=worker) for _ in range(4)]
    for t in th:
        t.start()
    for t in th:
        t.join()
    assert not errors


def test_interval_tape_contains_every_point_value_of_random_expressions():
    """The tape's interval sweep over a box contains f at every sampled point of the box, for a
    family of random expressions over every op (the property the embedding rests on)."""
    import sys as _sys
    import pathlib

    _sys.path.insert(0, str(pathlib.Path(__file__).parent))
    from test_soundness import random_system

    rng = np.random.default_rng(12)
    checked = 0
    for k in range(40):
        s, n, p = random_system(rng)
        c = rng.uniform(-2, 2, n)
        r = rng.uniform(0, 1.5, n)
        wl, wh = -rng.uniform(0, 1, p), rng.uniform(0, 1, p)
        lo, hi = s._tape.eval_interval((c - r)[None], (c + r)[None], np.zeros((1, 0)), np.zeros((1, 0)),
                                       wl[None], wh[None], np.zeros(1), np.zeros(0))
        x = rng.uniform(c - r, c + r, (500, n))
        x[:2] = [c - r, c + r]
        w = rng.uniform(wl, wh, (500, p))
        f = s.eval(x, None, w)
        ok = np.isfinite(f)
        assert np.all(f[ok] >= lo[0][None].repeat(500, 0)[ok]) and np.all(f[ok] <= hi[0][None].repeat(500, 0)[ok])
        checked += int(ok.sum())
    assert checked > 40_000


def test_embedding_equals_the_naive_face_evaluation():
    """The incremental embedding (face programs, pruned box sweep) equals the definition: the
    interval extension of f_i on the lower / upper face of x_i, evaluated from scratch."""
    import sys as _sys
    import pathlib

    _sys.path.insert(0, str(pathlib.Path(__file__).parent))
    from test_soundness import random_system

    rng = np.random.default_rng(21)
    for k in range(30):
        s, n, p = random_system(rng)
        c = rng.uniform(-1, 1, n)
        r = rng.uniform(0, 1, n)
        lo, hi = c - r, c + r
        wl, wh = -rng.uniform(0, 1, p), rng.uniform(0, 1, p)
        dl, dh = s.embedding(lo, hi, w=rb.ConstantBounds(wl, wh))
        for i in range(n):
            flo, fhi = lo.copy(), hi.copy()
            fhi[i] = lo[i]
            a, _ = s._tape.eval_interval(flo[None], fhi[None], np.zeros((1, 0)), np.zeros((1, 0)), wl[None], wh[None],
                                         np.zeros(1), np.zeros(0))
            flo, fhi = lo.copy(), hi.copy()
            flo[i] = hi[i]
            _, b = s._tape.eval_interval(flo[None], fhi[None], np.zeros((1, 0)), np.zeros((1, 0)), wl[None], wh[None],
                                         np.zeros(1), np.zeros(0))
            assert dl[i] == a[0, i] and dh[i] == b[0, i], (k, i)
