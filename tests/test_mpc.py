"""Tube MPC (reachbox.mpc): exact gradients of the solver's functions, re-verification, a real
solve checked against the true system, bad input."""

from __future__ import annotations

import numpy as np
import pytest

import reachbox as rb
from reachbox.gp import GaussianProcess
from reachbox.models import bicycle
from reachbox.montecarlo import disturbance_signals, monte_carlo_escape
from reachbox.mpc import Avoid, CenterStd, CenterSum, FinalIn, FinalInAny, GoalDistance, StayIn, TubeMPC
from reachbox.mpc.constraints import AvoidAll

W = rb.ConstantBounds([-0.3], [0.3])
U_BOUNDS = ([-600.0, -np.pi / 3], [600.0, np.pi / 3])
OBSTACLE = Avoid([0.8, -0.5], [2.0, 0.5], dims=[0, 1])


@pytest.fixture(scope="module")
def bike():
    return bicycle()


def problem(bike, **kw):
    """The icy-road setting (4 moves of 7 steps of 0.05 / 7 s) at speed, an obstacle ahead."""
    cons = kw.pop("constraints", [OBSTACLE, StayIn([-5, -5], [10, 5], dims=[0, 1])])
    return TubeMPC(bike, W, 0.05 / 7, 7, 4, U_BOUNDS, cons, kw.pop("cost", GoalDistance([6.0, 0.0], dims=[0, 1])), **kw)


BOX0 = rb.Box.from_center([-0.5, 0.0, 0.0, 10.0], [0.02, 0.02, 0.005, 0.05])


def test_gradients_equal_finite_differences(bike):
    """The smooth objective and margins the solver sees: gradients from the tube sensitivities
    against central differences (relative 1e-5) at random plans."""
    mpc = problem(bike, constraints=[OBSTACLE, FinalInAny([FinalIn([1.0, -1.0], [3.0, 1.0], dims=[0, 1]),
                                                          FinalIn([0.0, 1.0], [3.0, 2.0], dims=[0, 1])]),
                                     StayIn([-5, -5], [10, 5], dims=[0, 1])],
                  cost=GoalDistance([6.0, 0.0], dims=[0, 1]) + 0.1 * CenterSum(1, -1.0), tau=0.05)
    rng = np.random.default_rng(0)
    for _ in range(3):
        z = np.column_stack([rng.uniform(-50, 50, 4), rng.uniform(-0.3, 0.3, 4)])
        J, dJ, g, G = mpc.evaluate(mpc.tube(BOX0, z, sensitivity=True), smooth=True, derivatives=True)
        h = 1e-5 * np.maximum(1, np.abs(z.ravel()))
        for k in range(z.size):
            zp, zm = z.ravel().copy(), z.ravel().copy()
            zp[k] += h[k]
            zm[k] -= h[k]
            Jp, _, gp, _ = mpc.evaluate(mpc.tube(BOX0, zp), smooth=True)
            Jm, _, gm, _ = mpc.evaluate(mpc.tube(BOX0, zm), smooth=True)
            fd, fdg = (Jp - Jm) / (2 * h[k]), (gp - gm) / (2 * h[k])
            assert abs(dJ[k] - fd) <= 1e-5 * max(1.0, abs(fd)), (k, dJ[k], fd)
            err = np.abs(G[:, k] - fdg) / np.maximum(1.0, np.abs(fdg))
            # the step hulls switch their active end where two boxes tie: skip those few rows
            smooth = np.abs(gp + gm - 2 * g) < 1e-3 * h[k] * np.maximum(1, np.abs(fdg)) + 1e-12
            assert smooth.mean() > 0.9 and err[smooth].max() < 1e-5, (k, err[smooth].max())


def test_exploration_cost_of_a_gp_equals_its_callable_form(bike):
    """Eq. 3.18's cost with the GP given directly (one solve for all box centres) is the per-point
    callable's, and its gradient w.r.t. the moves equals central differences."""
    rng = np.random.default_rng(5)
    gp = GaussianProcess([1.0, 1.0], 0.1, 1e-4).fit(rng.uniform(-1, 4, (9, 2)), rng.normal(size=9))
    batched = CenterStd(gp, dims=[0, 1], goal=[6.0, 0.0], alpha=5.0)
    single = CenterStd(lambda c: gp.std_gradient(c), dims=[0, 1], goal=[6.0, 0.0], alpha=5.0)
    mpc = problem(bike, constraints=[OBSTACLE], cost=batched)
    z = np.column_stack([rng.uniform(-50, 50, 4), rng.uniform(-0.3, 0.3, 4)])
    t = mpc.tube(BOX0, z, sensitivity=True)
    b = np.arange(0, mpc.steps + 1, mpc.spm)
    dlo, dhi = mpc._move_derivatives(t)
    J, dJ = batched.value(t.lower[b], t.upper[b], dlo[b], dhi[b])
    J1, dJ1 = single.value(t.lower[b], t.upper[b], dlo[b], dhi[b])
    np.testing.assert_allclose([J, *dJ], [J1, *dJ1], rtol=1e-12, atol=1e-12)
    h = 1e-5 * np.maximum(1, np.abs(z.ravel()))
    for k in range(z.size):
        zp, zm = z.ravel().copy(), z.ravel().copy()
        zp[k] += h[k]
        zm[k] -= h[k]
        fd = (mpc.evaluate(mpc.tube(BOX0, zp), smooth=True)[0] - mpc.evaluate(mpc.tube(BOX0, zm), smooth=True)[0]) / (2 * h[k])
        assert abs(dJ[k] - fd) <= 1e-5 * max(1.0, abs(fd)), (k, dJ[k], fd)
    with pytest.raises(TypeError, match="CenterStd: std must be a GaussianProcess or a callable"):
        CenterStd(3.0, dims=[0, 1], goal=[6.0, 0.0])


def test_smooth_margins_are_lower_bounds(bike):
    """A plan the solver finds feasible for the smooth margins is feasible for the exact ones."""
    mpc = problem(bike, constraints=[OBSTACLE, FinalInAny([FinalIn([1.0, -1.0], [3.0, 1.0], dims=[0, 1]),
                                                          FinalIn([0.0, 1.0], [3.0, 2.0], dims=[0, 1])])])
    rng = np.random.default_rng(1)
    for _ in range(20):
        tube = mpc.tube(BOX0, np.column_stack([rng.uniform(-600, 600, 4), rng.uniform(-1, 1, 4)]))
        for c in mpc.constraints:
            for tau in (1e-3, 0.05, 1.0):
                assert (c.margins(tube.lower, tube.upper, None, None, tau).g
                        <= c.margins(tube.lower, tube.upper, None, None, None).g + 1e-12).all()


def test_separation_margins_are_the_face_formulas():
    """The engine's separation margins (``AvoidAll``) against the definitions written in numpy:
    every sample box and the hull of consecutive ones, the max of the 2d face separations, its
    log-sum-exp bound and that bound's derivative (a hull's end carries its box's derivative)."""
    from reachbox.mpc.constraints import smooth_max
    rng = np.random.default_rng(7)
    for _ in range(50):
        K, n, nz, k = int(rng.integers(1, 20)), 4, int(rng.integers(1, 9)), int(rng.integers(1, 4))
        lo = rng.normal(size=(K + 1, n)) * 2
        hi = lo + rng.uniform(0, 1, size=(K + 1, n))
        dlo, dhi = rng.normal(size=(K + 1, n, nz)), rng.normal(size=(K + 1, n, nz))
        olo = rng.normal(size=(k, 2))
        ohi = olo + rng.uniform(0.1, 2.0, size=(k, 2))
        dims = rng.choice(n, 2, replace=False)
        c = AvoidAll([Avoid(a, b, dims=dims) for a, b in zip(olo, ohi)])
        pick_lo, pick_hi = lo[:-1] <= lo[1:], hi[:-1] >= hi[1:]
        L = np.concatenate([lo, np.minimum(lo[:-1], lo[1:])])
        H = np.concatenate([hi, np.maximum(hi[:-1], hi[1:])])
        dL = np.concatenate([dlo, np.where(pick_lo[..., None], dlo[:-1], dlo[1:])])
        dH = np.concatenate([dhi, np.where(pick_hi[..., None], dhi[:-1], dhi[1:])])
        a = np.concatenate([olo[None] - H[:, None, dims], L[:, None, dims] - ohi[None]], axis=2)  # (B, k, 2d)
        np.testing.assert_array_equal(c.margins(lo, hi, None, None, None).g, a.max(axis=2).ravel())
        tau = float(rng.choice([0.01, 0.3]))
        v, w = smooth_max(a, tau)
        da = np.concatenate([-dH[:, dims], dL[:, dims]], axis=1)  # (B, 2d, nz)
        m = c.margins(lo, hi, dlo, dhi, tau)
        np.testing.assert_allclose(m.g, v.ravel(), rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(m.G, np.einsum("bkj,bjz->bkz", w, da).reshape(-1, nz), rtol=1e-12, atol=1e-12)


def test_a_solve_avoids_the_obstacle_on_the_true_system(bike):
    mpc = problem(bike)
    res = mpc.solve(BOX0)
    assert res.feasible and res.solver_success, res.status
    assert res.margin > 0 and res.u.shape == (4, 2)
    assert res.sensitivity_evaluations > 0 and res.tube_evaluations >= 1
    # the plan goes around (or stops before) the obstacle: 2000 true trajectories (vertex /
    # bang-bang / uniform disturbances) stay in the tube and never touch the obstacle, checked at
    # every fine step (10 per integration step)
    sched = mpc.schedule(res.u)
    sig = lambda k, g: disturbance_signals(W.lower, W.upper, k, mpc.steps * 10, g)
    # (tol: the vertex trajectories run on the tube's edge; 1e-9 absorbs the simulation's rounding)
    mc = monte_carlo_escape(res.tube, bike, BOX0, u=sched, signals=sig, dt=mpc.dt, count=2000, rng=3, tol=1e-9)
    assert mc.escapes == 0, mc
    g = np.random.default_rng(4)
    x0 = BOX0.sample(2000, g, corners=True)
    traj = bike.simulate(x0, u=np.repeat(sched, 10, axis=0), w=sig(2000, g), dt=mpc.dt / 10, steps=mpc.steps * 10)
    xy = traj[:, :, :2]
    inside = ((xy >= OBSTACLE.lower) & (xy <= OBSTACLE.upper)).all(axis=2)
    assert not inside.any()
    # without the obstacle constraint the straight run goes through it: the constraint did work
    free = problem(bike, constraints=[]).solve(BOX0)
    assert OBSTACLE.margins(free.tube.lower, free.tube.upper, None, None, None).g.min() <= 0


def test_a_working_set_grows_until_the_plan_meets_every_margin(bike):
    """SLSQP sees a few margins at a time: from a start far from the obstacle, the plan that
    heads for the goal violates margins the solver did not see; they join and the final plan is
    feasible (re-verified against all), as is the plan of the full problem."""
    # past the first obstacle two more flank the way to the goal
    cons = [OBSTACLE, Avoid([2.5, 0.4], [3.5, 2.0], dims=[0, 1]), Avoid([2.5, -2.0], [3.5, -0.4], dims=[0, 1])]
    full = problem(bike, constraints=cons, working_set=None).solve(BOX0)
    small = problem(bike, constraints=cons, working_set=2).solve(BOX0)
    assert full.feasible and small.feasible and small.margin > 0, (full.status, small.status)
    assert full.solver_rounds == 1 and small.solver_rounds > 1
    # the grown problem is the same problem: costs agree to the solver's tolerance
    assert abs(small.cost - full.cost) <= 0.05 * abs(full.cost)
    with pytest.raises(ValueError, match="working_set must be an integer >= 1 or None"):
        problem(bike, working_set=0)


def test_re_verification_rejects_a_violation_of_1e_9(bike, monkeypatch):
    mpc = problem(bike)
    res = mpc.solve(BOX0)
    assert res.feasible
    # a final-set constraint exactly 1e-9 too tight for this plan: the fresh tube decides
    fin = res.tube.final
    tight = FinalIn(fin.lower[:2] + 1e-9, fin.upper[:2] + 1.0, dims=[0, 1])
    mpc2 = problem(bike, constraints=[OBSTACLE, tight])
    ok, worst, _, _ = mpc2.verify(BOX0, res.u)
    assert not ok and -2e-9 < worst < 0
    ok, worst, _, _ = problem(bike, constraints=[OBSTACLE, FinalIn(fin.lower[:2], fin.upper[:2], dims=[0, 1])]).verify(BOX0, res.u)
    assert ok and worst == 0.0
    # a solver that reports success for that plan: the result is infeasible, with a status
    import reachbox.mpc.problem as P

    from reachbox.mpc._slsqp import Result

    # (the solver works on the inputs scaled to [-1, 1]: hand it this plan in those units)
    lo, hi = np.tile(mpc2.u_lower, 4), np.tile(mpc2.u_upper, 4)
    scaled = (res.u.ravel() - 0.5 * (lo + hi)) / (0.5 * (hi - lo))
    monkeypatch.setattr(P, "slsqp", lambda *a, **kw: Result(scaled, 1, 0, "Optimization terminated successfully", True))
    out = mpc2.solve(BOX0)
    np.testing.assert_allclose(out.u, res.u, rtol=1e-12)
    assert out.solver_success and not out.feasible and "rejected by re-verification" in out.status
    assert -2e-9 < out.margin < 0


def test_a_solver_failure_is_a_status(bike):
    # an unreachable final set: the solver fails, nothing raises, the plan is not feasible
    mpc = problem(bike, constraints=[OBSTACLE, FinalIn([50.0, 50.0], [51.0, 51.0], dims=[0, 1])], max_iter=5)
    res = mpc.solve(BOX0)
    assert not res.feasible and res.status and res.margin < 0


def test_a_hopeless_start_is_abandoned_by_the_screen_and_a_reachable_one_is_not(bike):
    """``screen=(k, d)``: a start whose smallest margin stays below -d for k iterations is
    abandoned (a status, an infeasible plan, k iterations); a problem that becomes feasible is
    solved exactly as without the screen."""
    far = [OBSTACLE, FinalIn([50.0, 50.0], [51.0, 51.0], dims=[0, 1])]  # 45 m beyond reach
    plain = problem(bike, constraints=far, max_iter=40).solve(BOX0)
    screened = problem(bike, constraints=far, max_iter=40, screen=(5, 1.0)).solve(BOX0)
    assert not plain.feasible and not screened.feasible
    assert screened.status.startswith("abandoned") and screened.iterations == 5, screened.status
    assert plain.iterations > 5 and not plain.status.startswith("abandoned")
    # (deeper than the start ever is: never abandoned)
    assert not problem(bike, constraints=far, max_iter=8, screen=(5, 1e6)).solve(BOX0).status.startswith("abandoned")
    # the reachable problem: the same plan, bit for bit, with and without the screen
    a = problem(bike).solve(BOX0)
    b = problem(bike, screen=(5, 1.0)).solve(BOX0)
    assert a.feasible and b.feasible and np.array_equal(a.u, b.u) and a.iterations == b.iterations
    for bad in (0, (0, 1.0), (5, -1.0), (5,), (5, float("nan"))):
        with pytest.raises(ValueError, match="screen must be None or"):
            problem(bike, screen=bad)


def test_the_solvers_tube_calls_give_the_tubes_numbers(bike):
    """The solver's prepared tube calls (one per solve) and :meth:`TubeMPC.tube`: the same
    boxes and move derivatives bit for bit, and the same cost and margins; the bounds and
    parameters are those of the solve (a new solve takes new bounds)."""
    mpc = problem(bike)
    rng = np.random.default_rng(11)
    ends, sensitive = mpc._tube_calls(BOX0)
    for _ in range(5):
        u = np.column_stack([rng.uniform(-600, 600, 4), rng.uniform(-1, 1, 4)])
        t, ts = mpc.tube(BOX0, u), mpc.tube(BOX0, u, sensitivity=True)
        L, U = ends(u)
        assert np.array_equal(L, t.lower) and np.array_equal(U, t.upper)
        L2, U2, dL, dU = sensitive(u)
        dl, du = mpc._move_derivatives(ts)
        assert np.array_equal(L2, ts.lower) and np.array_equal(dL, dl) and np.array_equal(dU, du)
        a, b = mpc._evaluate(L2, U2, dL, dU, smooth=True), mpc.evaluate(ts, smooth=True, derivatives=True)
        assert a[0] == b[0] and all(np.array_equal(x, y) for x, y in zip(a[1:], b[1:]))
    mpc.w = rb.ConstantBounds([-0.6], [0.6])
    wide = mpc._tube_calls(BOX0)[0](u)
    assert np.array_equal(wide[0], mpc.tube(BOX0, u).lower) and (wide[0] < L).any()


def test_the_margin_program_gives_the_constraints_margins(bike):
    """The engine's margin program (one call per solver point) and the constraints' own
    ``margins`` concatenated: the same numbers bit for bit (smooth with and without derivatives,
    exact), for obstacles over two coordinate sets, a final box with an unbounded side and a
    stay-in box; a constraint the engine has no part for (FinalInAny) keeps the per-constraint
    path; bad parts are a ValueError."""
    cons = [OBSTACLE, Avoid([2.0, 1.0], [3.0, 2.0], dims=[0, 1]), Avoid([-1.0, 5.0], [0.0, 6.0], dims=[1, 3]),
            FinalIn([0.0, -np.inf, -1.0], [np.inf, 2.0, 1.0], dims=[0, 1, 2]), StayIn([-5, -5], [10, 5], dims=[0, 1])]
    mpc = problem(bike, constraints=cons, tau=0.05)
    assert mpc._program is not None and mpc._program.count(mpc.steps + 1) > 0
    ends, sensitive = mpc._tube_calls(BOX0)
    rng = np.random.default_rng(4)
    for _ in range(4):
        u = np.column_stack([rng.uniform(-300, 300, 4), rng.uniform(-0.5, 0.5, 4)])
        L, U, dL, dU = sensitive(u)
        for d, smooth in (((dL, dU), True), ((None, None), True), ((None, None), False)):
            tau = mpc.tau if smooth else None
            parts = [c.margins(L, U, *d, tau) for c in mpc._checked]
            g, G, _, _ = mpc._program.evaluate(L, U, *d, tau)
            assert np.array_equal(g, np.concatenate([p.g for p in parts]))
            if d[0] is None:
                assert G is None
            else:
                assert np.array_equal(G, np.concatenate([p.G for p in parts]))
        # (and what the solver sees: the same as without the program)
        with_program = mpc._evaluate(L, U, dL, dU, True)
        program, mpc._program = mpc._program, None
        without = mpc._evaluate(L, U, dL, dU, True)
        mpc._program = program
        # (the cost's gradient to rounding: its terms follow numpy's einsum order, which depends on
        # the arrays' layouts; the studies' runs are bit for bit the same)
        assert with_program[0] == without[0] and np.allclose(with_program[1], without[1], rtol=1e-13, atol=1e-300)
        assert all(np.array_equal(a, b) for a, b in zip(with_program[2:], without[2:]))
    # the costs the engine has: the same value bit for bit at the move boundaries, the gradient
    for cost in (GoalDistance([6.0, 0.5], dims=[0, 1]), GoalDistance([6.0, 0.0, 0.1, 20.0]), CenterSum(1, -1.5)):
        mc = problem(bike, constraints=cons, cost=cost)
        assert mc._program_cost
        for d in ((dL, dU), (None, None)):
            b = slice(0, None, mc.spm)
            want = cost.value(L[b], U[b], *(None if a is None else a[b] for a in d))
            _, _, J, dJ = mc._program.evaluate(L, U, *d, mc.tau)
            assert J == want[0] and (dJ is None if d[0] is None else np.allclose(dJ, want[1], rtol=1e-13, atol=1e-300))
    gp = GaussianProcess(1.0, 0.1, 1e-4).fit(np.zeros((1, 2)), [0.0])
    assert not problem(bike, constraints=cons, cost=CenterStd(gp, dims=[0, 1], goal=[6.0, 0.0]))._program_cost
    anyof = FinalInAny([FinalIn([1.0, -1.0], [3.0, 1.0], dims=[0, 1])])
    assert problem(bike, constraints=[OBSTACLE, anyof])._program is None
    assert problem(bike, constraints=[OBSTACLE], aggregate=True)._program is None

    class Later(FinalIn):  # (a subclass with its own margins keeps its own path)
        def margins(self, lo, hi, dlo, dhi, tau):
            return super().margins(lo[:-1], hi[:-1], None if dlo is None else dlo[:-1], None if dhi is None else dhi[:-1], tau)

    class Far(GoalDistance):
        pass

    assert problem(bike, constraints=[OBSTACLE, Later([0.0], [9.0], dims=[0])])._program is None
    assert not problem(bike, cost=Far([6.0, 0.0], dims=[0, 1]))._program_cost
    with pytest.raises(ValueError, match="unknown kind"):
        rb._core.MarginProgram([("round", 1)], 4)
    with pytest.raises(ValueError, match="dims below n"):
        rb._core.MarginProgram([("avoid", np.zeros((1, 2)), np.ones((1, 2)), [0, 7])], 4)
    with pytest.raises(ValueError, match="give tau"):
        mpc._program.evaluate(L, U, dL, dU, None)
    with pytest.raises(ValueError, match="cost: unknown kind"):
        rb._core.MarginProgram([], 4, ("far", 1))


def test_the_lean_slsqp_takes_minimizes_steps(bike, monkeypatch):
    """TubeMPC's SLSQP loop over scipy's kernel and ``scipy.optimize.minimize(method="SLSQP")``:
    the same iterates, iteration counts and exit messages, on a constrained test function (with
    a callback that stops it) and on a tube MPC solve (the same plan bit for bit)."""
    import functools

    import reachbox.mpc.problem as P
    from reachbox.mpc._slsqp import _kernel, slsqp

    if _kernel is None:
        pytest.skip("this scipy has no SLSQP kernel of the known convention")
    f = lambda x: float((1 - x[0]) ** 2 + 100 * (x[1] - x[0] ** 2) ** 2)
    df = lambda x: np.array([-2 * (1 - x[0]) - 400 * x[0] * (x[1] - x[0] ** 2), 200 * (x[1] - x[0] ** 2)])
    c = lambda x: np.array([1.0 - x[0] ** 2 - x[1] ** 2, x[0] + 0.5])
    dc = lambda x: np.array([[-2 * x[0], -2 * x[1]], [1.0, 0.0]])
    lo, hi = np.array([-2.0, -2.0]), np.array([2.0, 2.0])
    for cons, jac in ((c, dc), (None, None)):
        runs = []
        for lean in (True, False):
            path = []
            r = slsqp(f, df, cons, jac, np.array([-1.2, 1.0]), lo, hi, 100, 1e-9, path.append, lean=lean)
            runs.append((r, path))
        (a, pa), (b, pb) = runs
        assert np.array_equal(a.x, b.x) and a.nit == b.nit and a.message == b.message and a.success
        assert len(pa) == len(pb) > 3 and all(np.array_equal(u, v) for u, v in zip(pa, pb))
        if cons is not None:
            constrained = pa

    def stop(x, seen=[]):
        seen.append(x)
        if len(seen) == 3:
            raise StopIteration

    r = slsqp(f, df, c, dc, np.array([-1.2, 1.0]), lo, hi, 100, 1e-9, stop)
    assert r.nit == 3 and np.array_equal(r.x, constrained[2])
    lean = problem(bike).solve(BOX0)
    monkeypatch.setattr(P, "slsqp", functools.partial(slsqp, lean=False))
    scipy_ = problem(bike).solve(BOX0)
    assert np.array_equal(lean.u, scipy_.u) and lean.iterations == scipy_.iterations and lean.status == scipy_.status


def test_stop_feasible_ends_at_the_first_certified_iterate(bike, monkeypatch):
    """``stop_feasible=True``: the solve ends at the first iterate of the full solve whose smooth
    margins all hold and whose plan passes re-verification: the same iterates up to there, that
    plan, certified; a problem with no feasible iterate runs as before."""
    import reachbox.mpc.problem as P

    real, seen = P.slsqp, []

    def recording(*a):
        callback = a[9]

        def cb(vk):
            seen.append(vk.copy())
            if callback is not None:
                callback(vk)
        return real(*a[:9], cb)

    monkeypatch.setattr(P, "slsqp", recording)
    full = problem(bike).solve(BOX0)
    iterates = list(seen)
    monkeypatch.setattr(P, "slsqp", real)
    mpc = problem(bike, stop_feasible=True)
    early = mpc.solve(BOX0)
    assert full.feasible and early.feasible and early.status == "feasible iterate", early.status
    assert early.iterations < full.iterations
    # the first iterate of the full solve that the smooth margins and the fresh tube both accept
    lo, hi = np.tile(mpc.u_lower, 4), np.tile(mpc.u_upper, 4)
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    first = None
    for k, v in enumerate(iterates):
        u = np.clip(mid + half * v, lo, hi).reshape(4, 2)
        g = mpc.evaluate(mpc.tube(BOX0, u), smooth=True)[2]
        if (g >= 0).all() and mpc.verify(BOX0, u)[0]:
            first = (k + 1, u)
            break
    assert first is not None and early.iterations == first[0]
    np.testing.assert_array_equal(early.u, first[1])
    assert mpc.verify(BOX0, early.u)[0] and early.margin > 0
    # never feasible: no early end
    far = [OBSTACLE, FinalIn([50.0, 50.0], [51.0, 51.0], dims=[0, 1])]
    assert problem(bike, constraints=far, max_iter=8, stop_feasible=True).solve(BOX0).status != "feasible iterate"
    with pytest.raises(TypeError, match="stop_feasible must be True or False"):
        problem(bike, stop_feasible=1)


def test_bad_input(bike):
    with pytest.raises(ValueError, match="inverted box"):
        Avoid([1.0, 0.0], [0.0, 1.0], dims=[0, 1])
    with pytest.raises(ValueError, match="out of range"):
        problem(bike, constraints=[Avoid([0, 0], [1, 1], dims=[0, 7])])
    with pytest.raises(ValueError, match="dims"):
        Avoid([0, 0], [1, 1], dims=[0])
    with pytest.raises(ValueError, match="u_bounds"):
        TubeMPC(bike, W, 0.01, 7, 4, ([-1.0], [1.0]), [], None)
    with pytest.raises(ValueError, match="u_bounds"):
        TubeMPC(bike, W, 0.01, 7, 4, ([1.0, 1.0], [-1.0, 1.0]), [], None)
    with pytest.raises(ValueError, match="steps_per_move"):
        TubeMPC(bike, W, 0.01, 0, 4, U_BOUNDS, [], None)
    with pytest.raises(TypeError, match="constraints"):
        TubeMPC(bike, W, 0.01, 7, 4, U_BOUNDS, ["not a constraint"], None)
    with pytest.raises(ValueError, match="give dims"):
        TubeMPC(bike, W, 0.01, 7, 4, U_BOUNDS, [FinalIn([0, 0], [1, 1])], None)
    with pytest.raises(ValueError, match="warm_start"):
        problem(bike).solve(BOX0, warm_start=np.zeros(3))


# ---------------------------------------------------------------------- Algorithm 1

from reachbox.mpc import SafeLearningController, apply_move  # noqa: E402

SAFE = FinalIn([-5.0, -5.0], [0.6, 5.0], dims=[0, 1])
BRAKE = lambda x: np.array([np.clip(-x[3] / 0.05, -600, 600), 0.0])  # a = -v / Ts, delta = 0


def controller(bike):
    goal = problem(bike, constraints=[OBSTACLE, FinalIn([5.0, -1.0], [7.0, 1.0], dims=[0, 1])])
    safe = problem(bike, constraints=[OBSTACLE, SAFE], cost=CenterSum(0, -1.0))
    return SafeLearningController(goal, safe, BRAKE)


def run(bike, ctrl, x0, moves, fail_at=()):
    """The closed loop on the true plant (the bicycle with a true disturbance inside the
    bounds); returns (trajectory at the integration steps, decisions, states outside their
    certified tube)."""
    true_w = lambda t, x: [0.25 * np.sin(7 * t)]
    x, traj, outside = np.array(x0, dtype=float), [np.array(x0, dtype=float)], 0
    for k in range(moves):
        if k in fail_at:  # the solvers fail at these steps (Theorem 8's case)
            for mp in (ctrl.goal_mpc, ctrl.safe_mpc):
                mp._failing = True
        d = ctrl.step(rb.Box(x, x))
        for mp in (ctrl.goal_mpc, ctrl.safe_mpc):
            mp._failing = False
        seg = apply_move(bike, x, d, dt=ctrl.goal_mpc.dt, steps=ctrl.goal_mpc.spm, t0=k * 0.05, w=true_w)
        if d.tube is not None:  # the true states of this move inside the certified tube
            s = d.move * ctrl.goal_mpc.spm
            box_lo, box_hi = d.tube.lower[s:s + seg.shape[0]], d.tube.upper[s:s + seg.shape[0]]
            outside += int(((seg < box_lo - 1e-9) | (seg > box_hi + 1e-9)).any(axis=1).sum())
        x = seg[-1]
        traj.extend(seg[1:])
    return np.array(traj), ctrl.log, outside


@pytest.fixture
def failing(monkeypatch):
    """TubeMPC.solve that returns an infeasible result while ``mpc._failing`` is set."""
    real = TubeMPC.solve

    def solve(self, box0, warm_start=None):
        r = real(self, box0, warm_start)
        if getattr(self, "_failing", False):
            r.feasible, r.status = False, "injected failure"
        return r

    monkeypatch.setattr(TubeMPC, "solve", solve)


def hits(traj):
    xy = traj[:, :2]
    return int(((xy >= OBSTACLE.lower) & (xy <= OBSTACLE.upper)).all(axis=1).sum())


def test_algorithm_1_explores_then_runs_a_certified_goal_plan(bike, failing):
    ctrl = controller(bike)
    traj, log, outside = run(bike, ctrl, [-1.0, 0.0, 0.0, 2.0], 5)
    # too slow to reach the goal in one horizon: explore (ending in the safe set), then a goal plan
    # around the obstacle, run to its end without re-solving
    assert [d.mode for d in log] == ["explore", "goal", "goal-plan", "goal-plan", "goal-plan"]
    assert all(not d.results for d in log[2:])
    assert hits(traj) == 0 and outside == 0
    assert 5.0 <= traj[-1, 0] <= 7.0 and -1.0 <= traj[-1, 1] <= 1.0  # in the goal


def test_theorem_8_injected_failures_fall_back_to_the_stored_plan_and_the_safety_controller(bike, failing):
    ctrl = controller(bike)
    traj, log, outside = run(bike, ctrl, [-1.0, 0.0, 0.0, 2.0], 9, fail_at=range(1, 9))
    modes = [d.mode for d in log]
    assert modes == ["explore"] + ["fallback"] * 8
    # the stored plan's 3 unexecuted moves first (inside its tube), then the safety controller
    assert all(d.u is not None and d.tube is log[0].tube and d.move == k + 1 for k, d in enumerate(log[1:4]))
    assert all(d.u is None and d.law is not None for d in log[4:])
    assert hits(traj) == 0 and outside == 0
    assert abs(traj[-1, 3]) < 0.05  # the safety controller stopped the car in the safe set
    assert traj[-1, 0] <= 0.6 + 1e-6


def test_a_safety_controller_outside_the_input_bounds_is_an_error(bike):
    goal = problem(bike)
    ctrl = SafeLearningController(goal, goal, lambda x: np.array([1e4, 0.0]))
    with pytest.raises(ValueError, match="outside the input bounds"):
        ctrl.safety(np.zeros(4))
    with pytest.raises(TypeError, match="TubeMPC"):
        SafeLearningController(goal, "safe", BRAKE)


# ---------------------------------------------------------------------- ch. 3.4.1 study (reduced)

def test_icy_road_run_reaches_the_goal_safely():
    """One seed of the mpc-icy-road study (the full study runs 20): explore, then a certified
    goal plan; the true trajectory never enters an unsafe box nor leaves the tube of the move
    being run."""
    from reachbox.studies.icy_road import run_icy_road

    r = run_icy_road(seed=0, max_steps=15)
    assert r["steps_to_goal"] is not None and r["steps_to_goal"] <= 15, r["modes"]
    assert r["unsafe_violations"] == 0 and r["outside_tubes"] == 0
    assert "explore" in r["modes"] and r["modes"][-1] in ("goal", "goal-plan")
    assert r["observations"] == 9 + len(r["steps"])


def test_multirotor_run_explores_then_reaches_the_goal_safely():
    """One seed of the mpc-multirotor study (ch. 3.4.2; the full study runs 20): exploration
    (altitude) plans first, then a certified goal plan run to its end; on the true plant (the
    winds traced in, fine RK4) no state enters an unsafe box or leaves the tube of its move."""
    from reachbox.studies.multirotor_mpc import run_multirotor

    r = run_multirotor(seed=1, max_steps=25)
    assert r["steps_to_goal"] is not None, r["modes"]
    assert r["unsafe_violations"] == 0 and r["outside_tubes"] == 0
    assert "explore" in r["modes"] and r["modes"][-1] in ("goal", "goal-plan")
    assert r["modes"].index("explore") < r["modes"].index("goal")
    assert r["observations"] == 3 + len(r["steps"])


def test_start_iterations_caps_a_start_over_its_working_set_rounds(bike):
    """``max_iter`` bounds each solver call, so a start whose working set grows may take several
    times as many iterations; ``start_iterations`` caps the start's total (and the plan it ends
    with is still re-verified)."""
    cons = [OBSTACLE, Avoid([2.5, 0.4], [3.5, 2.0], dims=[0, 1]), Avoid([2.5, -2.0], [3.5, -0.4], dims=[0, 1])]
    free = problem(bike, constraints=cons, working_set=2, max_iter=8).solve(BOX0)
    assert free.solver_rounds > 1 and free.iterations > 8, (free.solver_rounds, free.iterations)
    capped = problem(bike, constraints=cons, working_set=2, max_iter=8, start_iterations=8).solve(BOX0)
    assert capped.iterations <= 8 and capped.solver_rounds <= free.solver_rounds
    assert not capped.feasible or capped.margin >= 0
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="start_iterations must be an integer >= 1 or None"):
            problem(bike, start_iterations=bad)


def test_aggregated_margins_are_lower_bounds_and_solve(bike):
    mpc = problem(bike, aggregate=True)
    rng = np.random.default_rng(5)
    for _ in range(10):
        tube = mpc.tube(BOX0, np.column_stack([rng.uniform(-600, 600, 4), rng.uniform(-1, 1, 4)]), sensitivity=True)
        _, _, g, G = mpc.evaluate(tube, smooth=True, derivatives=True)
        exact = mpc.evaluate(tube, smooth=False)[2]
        assert g.size == G.shape[0] <= 4 * len(mpc._checked) and g.min() <= exact.min() + 1e-12
    res = mpc.solve(BOX0)
    assert res.feasible and res.margin > 0


def test_re_verification_by_a_validated_tube(bike):
    """verify_method="validated": the certificate comes from a proven tube, its step enclosures
    checked against the obstacle too; an obstacle inside one step's enclosure rejects the plan."""
    # (the solver plans on the RK4 tube: a plan that grazes an obstacle by less than the proven
    # tube's extra width is refused, so the obstacle here is not in the way)
    clear = Avoid([0.8, 2.0], [2.0, 3.0], dims=[0, 1])
    mpc = problem(bike, constraints=[clear, StayIn([-5, -5], [10, 5], dims=[0, 1])], verify_method="validated")
    res = mpc.solve(BOX0)
    assert res.feasible, res.status
    assert res.tube.method == "validated" and res.tube.step_lower.shape == (mpc.steps, 4)
    assert clear.margins(res.tube.step_lower, res.tube.step_upper, None, None, None).g.min() > 0
    straight = np.zeros((4, 2))
    tube = mpc.tube(BOX0, straight, method="validated")
    hit = Avoid(tube.step_lower[10, :2] + 1e-6, tube.step_upper[10, :2] - 1e-6, dims=[0, 1])
    strict = problem(bike, constraints=[hit], verify_method="validated")
    assert not strict.verify(BOX0, straight)[0]
    with pytest.raises(ValueError, match="verify_method"):
        problem(bike, verify_method="exact")


def test_boat_study_reaches_the_goal_safely_inside_its_tubes():
    # ch. 3.4.3, one seed of the study: Algorithm 1 crosses the river (explore, then a goal plan)
    # with no true state in a rock or a bank and none outside the certified tube of its move
    from reachbox.studies.boat import run_boat

    r = run_boat(0)
    assert r["steps_to_goal"] is not None and r["steps_to_goal"] <= 30
    assert r["unsafe_violations"] == 0 and r["outside_tubes"] == 0
    assert "explore" in r["modes"] and "goal" in r["modes"]


def test_boat_safety_controller_holds_the_boat_off_the_rocks():
    # the station keeping that follows an exploration plan: from every corner of the set where
    # exploration plans end (|v| <= 3, |psi| <= 0.4, x in [-1.8, 0.8]), 10 s on the true river
    # with the study's initial GPs: x stays in (-2, 2), clear of the bank and of every rock
    import itertools
    from types import SimpleNamespace

    from reachbox.gp import GaussianProcess
    from reachbox.models import boat
    from reachbox.mpc import apply_move
    from reachbox.studies import boat as B

    gx, gy = B.true_flows()
    lx = GaussianProcess(B.LS, B.SF, B.SN ** 2).fit(np.array([[-1.0], [0.0], [1.0]]),
                                                    gx.predict(np.array([[-1.0], [0.0], [1.0]]), return_std=False))
    law = SimpleNamespace(u=None, law=B.station_keeping(lx))
    flow = lambda t, x: [gx.predict([[x[2]]], return_std=False)[0], gy.predict([[x[3]]], return_std=False)[0]]
    lo, hi = B.SAFE_END
    for v, psi, x in itertools.product(*[(lo[i], hi[i]) for i in range(3)]):
        seg = apply_move(boat(), [v, psi, x, 14.0], law, dt=0.05, steps=200, w=flow, fine=2)
        assert seg[:, 2].min() > -2.0 and seg[:, 2].max() < 2.0, (v, psi, x, seg[:, 2].min(), seg[:, 2].max())
        assert abs(seg[-1, 2] - B.SAFE_X) < 0.3  # settled at its station
