"""The package surface: the .pyi stub matches the compiled module, batches agree with single
calls, concurrent batches from two Python threads agree with serial ones, and grid queries match a
brute-force scan."""

from __future__ import annotations

import ast
import pathlib
import threading

import numpy as np
import pytest

import reachbox as rb
from reachbox import _core
from reachbox.models import planar_quadrotor

STUB = pathlib.Path(rb.__file__).with_name("_core.pyi")


def test_stub_matches_compiled_module():
    tree = ast.parse(STUB.read_text())
    declared: dict[str, set[str]] = {}
    for node in tree.body:
        if isinstance(node, ast.ClassDef):
            declared[node.name] = {n.name for n in node.body if isinstance(n, ast.FunctionDef)}
        elif isinstance(node, ast.FunctionDef):
            declared[node.name] = set()
        elif isinstance(node, ast.AnnAssign):
            declared[node.target.id] = set()
    public = {k for k in dir(_core) if not k.startswith("_")} | {"__version__"}
    assert public - {"F64"} <= set(declared), f"compiled names missing from the stub: {public - set(declared)}"
    for name, members in declared.items():
        if name == "F64":
            continue
        assert hasattr(_core, name), f"stub declares {name}, the module does not have it"
        for m in members:
            assert hasattr(getattr(_core, name), m), f"stub declares {name}.{m}"
    assert (STUB.parent / "py.typed").exists()


def test_public_names():
    for name in ["Box", "System", "ConstantBounds", "GridBounds", "GridTable", "d_sin", "d_cos", "d_mul", "sin", "cos",
                 "tan", "atan", "exp", "log", "sqrt", "abs", "minimum", "maximum", "clip", "param", "Tube"]:
        assert hasattr(rb, name)


def batch_problem(count=256):
    q = planar_quadrotor()
    lo, hi = rb.Box.from_center(np.zeros(6), np.full(6, 0.2)).partition([4, 4, 2, 2, 2, 1])
    lo, hi = lo[:count], hi[:count]
    t = np.arange(100) * 0.01
    u = np.stack([9.81 + np.sin(t), 0.2 * np.cos(t)], -1)
    return q, lo, hi, u


def test_batch_equals_single_calls():
    q, lo, hi, u = batch_problem(64)
    w = rb.ConstantBounds([-0.2, -0.2], [0.2, 0.2])
    tb = q.reach_batch(lo, hi, u=u, w=w, dt=0.01, steps=100, substeps=2)
    assert tb.lower.shape == (64, 101, 6) and tb.inner_lower.shape == (64, 100, 2, 6)
    # the batch runs 32 problems in lock-step lanes (vector instructions): every tube is bit for
    # bit the single call's, samples and inner boxes
    for i in range(64):
        single = q.reach(rb.Box(lo[i], hi[i]), u=u, w=w, dt=0.01, steps=100, substeps=2)
        for a, b in zip((tb[i].lower, tb[i].upper, tb[i].inner_lower, tb[i].inner_upper),
                        (single.lower, single.upper, single.inner_lower, single.inner_upper)):
            np.testing.assert_array_equal(a, b)
    # gridded bounds re-queried on every face, in the lanes too
    z = np.linspace(-1, 1, 41)
    grid = rb.GridBounds([rb.GridTable("x2", z, -0.3 + 0.1 * np.sin(3 * z), 0.3 + 0.1 * z),
                          rb.GridTable("x4", z, -0.2 + 0 * z, 0.2 + 0.05 * z * z)])
    tg = q.reach_batch(lo[:40], hi[:40], u=u, w=grid, dt=0.01, steps=100, method="euler")
    for i in range(40):
        single = q.reach(rb.Box(lo[i], hi[i]), u=u, w=grid, dt=0.01, steps=100, method="euler")
        np.testing.assert_array_equal(tg[i].lower, single.lower)
        np.testing.assert_array_equal(tg[i].upper, single.upper)
    # per-problem bounds and inputs
    ws = [rb.ConstantBounds([-0.01 * k] * 2, [0.01 * k] * 2) for k in range(64)]
    tb2 = q.reach_batch(lo, hi, u=np.repeat(u[None], 64, 0), w=ws, dt=0.01, steps=100)
    single = q.reach(rb.Box(lo[5], hi[5]), u=u, w=ws[5], dt=0.01, steps=100)
    np.testing.assert_array_equal(tb2[5].upper, single.upper)


def test_batch_out_reuses_the_arrays():
    q, lo, hi, u = batch_problem(40)
    w = rb.ConstantBounds([-0.2, -0.2], [0.2, 0.2])
    first = q.reach_batch(lo, hi, u=u, w=w, dt=0.01, steps=100, substeps=2)
    keep = [a.copy() for a in (first.lower, first.upper, first.inner_lower, first.inner_upper)]
    w2 = rb.ConstantBounds([-0.3, -0.1], [0.1, 0.3])
    again = q.reach_batch(lo, hi, u=u, w=w2, dt=0.01, steps=100, substeps=2, out=first)
    fresh = q.reach_batch(lo, hi, u=u, w=w2, dt=0.01, steps=100, substeps=2)
    for name in ("lower", "upper", "inner_lower", "inner_upper"):
        got = getattr(again, name)
        assert np.shares_memory(got, getattr(first, name)), name
        np.testing.assert_array_equal(got, getattr(fresh, name))
    assert not np.array_equal(keep[1], again.upper)  # overwritten, not merely returned
    # a single problem and no substeps through the same path
    one = q.reach_batch(lo[:1], hi[:1], u=u, w=w, dt=0.01, steps=100)
    np.testing.assert_array_equal(q.reach_batch(lo[:1], hi[:1], u=u, w=w, dt=0.01, steps=100, out=one).upper,
                                  q.reach(rb.Box(lo[0], hi[0]), u=u, w=w, dt=0.01, steps=100).upper[None])


def test_big_batches_recycle_dropped_results_only():
    # results of >= 1 MiB per array get memory of dropped results of the same size (no fresh
    # pages to fault in); a result still referenced, or a view of it, must never be overwritten
    q, lo, hi, _ = batch_problem()
    u = np.array([9.81, 0.0])
    w = rb.ConstantBounds([-0.2, -0.2], [0.2, 0.2])
    w2 = rb.ConstantBounds([-0.3, -0.1], [0.1, 0.3])
    reach = lambda w: q.reach_batch(lo, hi, u=u, w=w, dt=0.01, steps=250)  # 128 x 251 x 6: 1.5 MiB
    addr = lambda a: a.__array_interface__["data"][0]
    first = reach(w)
    assert first.upper.nbytes >= 2**20 and first.upper.base is not None  # on recycled memory
    assert first.upper.flags.writeable and first.upper.flags.c_contiguous
    want = first.upper.copy()
    view = first.upper[3:7]
    held = addr(first.upper)
    del first
    other = reach(w2)
    assert held not in {addr(other.lower), addr(other.upper)}  # the view keeps the buffer alive
    np.testing.assert_array_equal(view, want[3:7])
    del view
    expect = other.upper.copy()
    mine = {addr(other.lower), addr(other.upper)}
    del other
    again = reach(w)
    assert {addr(again.lower), addr(again.upper)} <= mine | {held}  # dropped buffers reused
    np.testing.assert_array_equal(again.upper, want)  # every element rewritten
    third = reach(w2)
    np.testing.assert_array_equal(third.upper, expect)
    np.testing.assert_array_equal(again.upper, want)  # untouched by the later call


def test_tube_times_are_shared_and_read_only():
    q, lo, hi, u = batch_problem(1)
    w = rb.ConstantBounds([-0.2, -0.2], [0.2, 0.2])
    a = q.reach(rb.Box(lo[0], hi[0]), u=u[:50], w=w, dt=0.01, steps=50, substeps=1, t0=2.0)
    b = q.reach(rb.Box(lo[0], hi[0]), u=u[:50], w=w, dt=0.01, steps=50, substeps=1, t0=2.0)
    np.testing.assert_allclose(a.times, 2.0 + 0.01 * np.arange(51))
    np.testing.assert_allclose(a.inner_times, 2.0 + 0.01 * np.arange(50)[:, None] + 0.005)
    assert a.times is b.times and not a.times.flags.writeable
    with pytest.raises(ValueError):
        a.times[0] = 1.0
    c = q.reach(rb.Box(lo[0], hi[0]), u=u[:50], w=w, dt=0.02, steps=50, t0=2.0)
    assert c.times[-1] == pytest.approx(3.0) and c.inner_times.shape == (50, 0)


def test_cached_embedding_plans_follow_the_bounds():
    """A system keeps the embedding plans of recent calls (they depend on the bounds' structure,
    the parameter values and the mode): calls that alternate bounds of one structure, of another
    structure and modes give exactly what a fresh system gives for each call alone."""
    q, lo, hi, u = batch_problem(1)
    box = rb.Box(lo[0], hi[0])
    z = np.linspace(-1, 1, 41)

    def grid(shift, on="x2"):
        return rb.GridBounds([rb.GridTable(on, z, -0.3 + shift + 0.1 * z, 0.3 + shift + 0.1 * z,
                                           outside=(-5.0, 5.0)),
                              rb.GridTable(on, z, -0.2 - shift + 0 * z, 0.2 + 0 * z, outside=(-5.0, 5.0))])

    calls = [(grid(0.0), "face"), (grid(0.1), "face"), (rb.ConstantBounds([-0.3, -0.2], [0.3, 0.2]), "face"),
             (grid(0.05, "x4"), "face"), (grid(0.1), "box"), (grid(0.2), "face")]
    shared = planar_quadrotor()
    for w, mode in calls:
        got = shared.reach(box, u=u, w=w, dt=0.01, steps=100, disturbance=mode)
        alone = planar_quadrotor().reach(box, u=u, w=w, dt=0.01, steps=100, disturbance=mode)
        np.testing.assert_array_equal(got.lower, alone.lower)
        np.testing.assert_array_equal(got.upper, alone.upper)


def test_two_threads_match_serial():
    q, lo, hi, u = batch_problem(256)
    w = rb.ConstantBounds([-0.2, -0.2], [0.2, 0.2])
    serial = [q.reach_batch(lo, hi, u=u, w=w, dt=0.01, steps=100).upper for _ in range(2)]
    results: dict[int, np.ndarray] = {}

    def work(k):
        for _ in range(5):
            results[k] = q.reach_batch(lo, hi, u=u, w=w, dt=0.01, steps=100).upper

    ts = [threading.Thread(target=work, args=(k,)) for k in range(2)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    for k in range(2):
        np.testing.assert_array_equal(results[k], serial[k])


def test_substeps_are_finer_integration_of_the_same_tube():
    q, lo, hi, u = batch_problem(1)
    w = rb.ConstantBounds([-0.2, -0.2], [0.2, 0.2])
    box = rb.Box(lo[0], hi[0])
    plain = q.reach(box, u=u, w=w, dt=0.01, steps=100)
    sub = q.reach(box, u=u, w=w, dt=0.01, steps=100, substeps=3)
    np.testing.assert_allclose(sub.lower, plain.lower, atol=1e-5)
    times, dl, du = sub.dense()
    assert dl.shape == (401, 6) and np.all(np.diff(times) > 0)
    np.testing.assert_allclose(times[4::4], plain.times[1:])
    # boxes between samples are consistent with the samples around them
    assert np.all(dl[1:4] <= np.maximum(sub.lower[0], sub.lower[1]) + 1e-9)


def test_grid_query_matches_brute_force():
    rng = np.random.default_rng(3)
    ax0 = np.sort(rng.uniform(-2, 2, 9))
    ax1 = np.linspace(0, 1, 6)
    lo = rng.normal(size=(9, 6))
    hi = lo + rng.uniform(0, 1, (9, 6))
    g = rb.GridBounds([rb.GridTable(["x0", "u1"], [ax0, ax1], lo, hi)])
    for _ in range(300):
        a, b = np.sort(rng.uniform(ax0[0], ax0[-1], 2))
        c, d = np.sort(rng.uniform(0, 1, 2))
        ql, qh = g.query([a, 0.0], [b, 0.0], [0.0, c], [0.0, d])
        i0 = max(np.searchsorted(ax0, a, "left") - 1, 0)
        i1 = min(np.searchsorted(ax0, b, "right"), 8)
        j0 = max(np.searchsorted(ax1, c, "left") - 1, 0)
        j1 = min(np.searchsorted(ax1, d, "right"), 5)
        assert ql[0, 0] == lo[i0:i1 + 1, j0:j1 + 1].min()
        assert qh[0, 0] == hi[i0:i1 + 1, j0:j1 + 1].max()


def test_simulate_matches_scipy():
    from scipy.integrate import solve_ivp

    q = planar_quadrotor()
    x0 = np.array([0.1, 0.2, -0.1, 0.3, 0.2, -0.4])
    u = np.array([10.5, 0.7])
    w = np.array([0.3, -0.2])
    tr = q.simulate(x0, u=u, w=w, dt=0.05, steps=20, substeps=20)
    ref = solve_ivp(lambda t, x: q.eval(x, u, w), (0, 1.0), x0, rtol=1e-12, atol=1e-12, t_eval=np.arange(21) * 0.05)
    np.testing.assert_allclose(tr, ref.y.T, atol=1e-9)


def test_box_helpers():
    b = rb.Box([0.0, 0.0], [2.0, 1.0])
    assert b.contains([1.0, 0.5]) and not b.contains([3.0, 0.5])
    assert b.contains_box(rb.Box([0.5, 0.5], [1.0, 1.0])) and not b.contains_box(rb.Box([0.5, 0.5], [3.0, 1.0]))
    assert b.intersects(rb.Box([2.0, 1.0], [3.0, 3.0])) and not b.intersects(rb.Box([2.1, 0.0], [3.0, 3.0]))
    lo, hi = b.partition(2)
    assert lo.shape == (4, 2) and np.isclose(np.prod(hi - lo, axis=1).sum(), b.volume())
    assert b.vertices().shape == (4, 2)
    with pytest.raises(ValueError, match="different dimension"):
        b.intersects(rb.Box([0.0], [1.0]))


def test_systems_pickle_without_the_python_function():
    import pickle

    s = rb.System(lambda x, u, w, t: [rb.param("k", 2.0) * rb.sin(x[0]) + w[0]], n=1, p=1)
    s.set_params(k=3.0)
    s2 = pickle.loads(pickle.dumps(s))
    assert s2.params == {"k": 3.0}
    np.testing.assert_array_equal(s2.eval([0.4], None, [0.1]), s.eval([0.4], None, [0.1]))
    w = rb.ConstantBounds([-0.1], [0.1])
    a = s.reach(rb.Box([0.0], [0.5]), w=w, dt=0.01, steps=20)
    b = s2.reach(rb.Box([0.0], [0.5]), w=w, dt=0.01, steps=20)
    np.testing.assert_array_equal(a.upper, b.upper)


def test_bounds_pickle():
    """Bounds cross process boundaries (multiprocessing) and give the same tubes."""
    import pickle

    t = rb.GridTable(rb.LinearCoord([0.5, -1.0]), np.linspace(-3, 3, 13), -np.ones(13), np.ones(13))
    g = rb.GridBounds([t, (0.0, 0.5)])
    c = rb.ConstantBounds([-1.0, 0.0], [1.0, 0.5])
    s = rb.System(lambda x, u, w, t: [-x[0] + w[0], -x[1] + w[1] * x[0]], n=2, p=2)
    box = rb.Box([0.0, 0.0], [0.5, 0.5])
    for b in (g, c):
        b2 = pickle.loads(pickle.dumps(b))
        assert type(b2) is type(b) and b2.p == b.p
        np.testing.assert_array_equal(s.reach(box, w=b2, dt=0.01, steps=10).upper,
                                      s.reach(box, w=b, dt=0.01, steps=10).upper)


def test_option_names_come_from_the_engine():
    """The Literal types are the engine's names (the engine checks and owns them), and each
    disturbance mode answers the theorem it stands for."""
    from typing import get_args

    from reachbox import system

    assert get_args(system.Method) == system.METHODS == tuple(rb._core.METHODS)
    assert get_args(system.DisturbanceMode) == system.DISTURBANCE_MODES == tuple(rb._core.DISTURBANCE_MODES)
    assert [system.theorem(m) for m in ("box", "face")] == ["Theorem 1", "Theorem 5"]
    assert [system.theorem(m, "invariance") for m in ("box", "face")] == ["Theorem 3", "Theorem 6"]
    with pytest.raises(ValueError, match="unknown disturbance"):
        system.theorem("faces")
