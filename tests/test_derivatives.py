"""Derivatives through the tape: point Jacobians against finite differences and hand-derived
Jacobians; interval and mixed Jacobians (thesis eqs. 7.17, 7.20-7.22) against sampled partials and
eq. 7.26, for the natural and random orderings; bad input."""

from __future__ import annotations

import numpy as np
import pytest

import reachbox as rb
from reachbox.models import bicycle, equilibrium_example, planar_quadrotor

POINTS = 100_000  # sampled points per (system, box) case
ORDERINGS = 20  # random orderings per case, besides the natural one


def random_model(rng: np.random.Generator, inputs: bool = True) -> rb.System:
    """x_i' = -c_i x_i + 0.5 g_i(x, u, w), g_i a random expression of depth <= 3 over every op of the
    table (kinks included: abs, minimum, maximum, clip), its arguments kept inside the domains."""
    n = int(rng.integers(2, 5))
    m = int(rng.integers(1, 3)) if inputs else 0
    p = int(rng.integers(1, 3))
    unary = [rb.sin, rb.cos, rb.tanh, rb.atan, rb.abs, lambda e: e * e / (1 + e * e), lambda e: rb.sqrt(1 + e * e),
             lambda e: rb.exp(-e * e), lambda e: rb.log(1 + e * e), lambda e: rb.clip(e, -0.5, 0.7),
             lambda e: rb.tan(0.5 * rb.tanh(e)), lambda e: rb.sinh(0.5 * e), lambda e: rb.cosh(0.3 * e),
             lambda e: (1 + e * e) ** 0.7, lambda e: e**3, lambda e: 1 / (2 + rb.cos(e)), lambda e: -e]
    binary = [lambda a, b: a + b, lambda a, b: a - b, lambda a, b: a * b, rb.minimum, rb.maximum,
              lambda a, b: a / (2 + rb.cos(b))]
    seeds = rng.integers(0, 10**9, size=n)
    c = rng.uniform(0.2, 1.5, n)

    def expr(x, u, w, r, depth):
        kind = r.integers(0, 10)
        if depth == 0 or kind < 3:
            leaf = r.integers(0, n + m + p + 1)
            if leaf < n:
                return x[leaf]
            if leaf < n + m:
                return u[leaf - n]
            if leaf < n + m + p:
                return w[leaf - n - m]
            return float(r.uniform(-1, 1))
        if kind < 6:
            return unary[r.integers(len(unary))](expr(x, u, w, r, depth - 1))
        return binary[r.integers(len(binary))](expr(x, u, w, r, depth - 1), expr(x, u, w, r, depth - 1))

    def f(x, u, w, t):
        return [-c[i] * x[i] + 0.5 * expr(x, u, w, np.random.default_rng(seeds[i]), 3) for i in range(n)]

    s = rb.System(f, n=n, m=m, p=p, name="random")
    s.model_function = f  # (tests compose it into closed loops)
    return s


def models() -> list[tuple[str, rb.System, np.ndarray]]:
    """(name, system, a typical point z = (x, u, w)) for the thesis's models."""
    return [
        ("quadrotor", planar_quadrotor(), np.array([0.3, -0.2, 1.0, 0.1, 0.4, -0.3, 9.5, 0.2, 0.3, -0.1])),
        ("bicycle", bicycle(), np.array([1.0, 2.0, 0.6, 4.0, 1.5, 0.2, 0.1])),
        ("bicycle-friction", bicycle(disturbance="friction"), np.array([1.0, 2.0, 0.6, 4.0, 1.5, 0.2, 0.1])),
        ("equilibrium", equilibrium_example(), np.array([0.4, -0.7, 0.2])),
    ]


def split(s: rb.System, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return z[..., :s.n], z[..., s.n:s.n + s.m], z[..., s.n + s.m:]


def full(s: rb.System, parts) -> np.ndarray:
    return np.concatenate(parts, axis=-1)


def finite_difference(s: rb.System, z: np.ndarray, h: float) -> np.ndarray:
    """Central differences of f at the points z (K, N): (K, n, N)."""
    N = z.shape[-1]
    out = np.empty(z.shape[:-1] + (s.n, N))
    for j in range(N):
        step = h * np.maximum(1.0, np.abs(z[..., j]))
        zp, zm = z.copy(), z.copy()
        zp[..., j] += step
        zm[..., j] -= step
        out[..., j] = (s.eval(*split(s, zp)) - s.eval(*split(s, zm))) / (2 * step[..., None])
    return out


def check_finite_differences(s: rb.System, z: np.ndarray) -> int:
    """Jacobian == central differences (relative 1e-6) wherever two step sizes agree (away from
    kinks); returns the number of entries checked."""
    jac = full(s, s.jacobian(*split(s, z)))
    fd1, fd2 = finite_difference(s, z, 1e-5), finite_difference(s, z, 2.5e-6)
    smooth = np.abs(fd1 - fd2) <= 1e-8 * np.maximum(1.0, np.abs(fd2))
    err = np.abs(jac - fd2) / np.maximum(1.0, np.abs(fd2))
    assert (err[smooth] <= 1e-6).all(), f"{s}: max relative error {err[smooth].max():.2e}"
    return int(smooth.sum())


@pytest.mark.parametrize("name,s,z", models(), ids=[m[0] for m in models()])
def test_point_jacobian_is_the_finite_difference_on_the_thesis_models(name, s, z):
    rng = np.random.default_rng(1)
    pts = z + rng.uniform(-0.3, 0.3, (200, z.size))
    assert check_finite_differences(s, pts) == pts.size * s.n


def test_point_jacobian_is_the_finite_difference_on_random_systems():
    rng = np.random.default_rng(2)
    checked = total = 0
    for _ in range(20):
        s = random_model(rng)
        pts = rng.uniform(-1.5, 1.5, (200, s.n + s.m + s.p))
        checked += check_finite_differences(s, pts)
        total += pts.size * s.n
    assert checked >= 0.95 * total, f"only {checked} of {total} entries away from kinks"


def test_point_jacobian_broadcasts_like_eval(quadrotor):
    rng = np.random.default_rng(3)
    x = rng.normal(size=(4, 3, 6))
    u = rng.normal(size=(3, 2))
    w = np.array([0.1, -0.2])
    jx, ju, jw = quadrotor.jacobian(x, u, w)
    assert jx.shape == (4, 3, 6, 6) and ju.shape == (4, 3, 6, 2) and jw.shape == (4, 3, 6, 2)
    one = quadrotor.jacobian(x[2, 1], u[1], w)
    assert all(np.array_equal(a[2, 1], b) for a, b in zip((jx, ju, jw), one))


def test_quadrotor_jacobian_is_the_hand_derived_one(quadrotor):
    """eq. 3.19: f = [vy, -u1 sin th + w1, vz, u1 cos th - g + w2, om, u2]."""
    rng = np.random.default_rng(4)
    for _ in range(50):
        x, u, w = rng.normal(size=6), rng.normal(size=2) + 9.0, rng.normal(size=2)
        th = x[4]
        jx = np.zeros((6, 6))
        jx[0, 1] = jx[2, 3] = jx[4, 5] = 1.0
        jx[1, 4] = -np.cos(th) * u[0]
        jx[3, 4] = -np.sin(th) * u[0]
        ju = np.zeros((6, 2))
        ju[1, 0], ju[3, 0], ju[5, 1] = -np.sin(th), np.cos(th), 1.0
        jw = np.zeros((6, 2))
        jw[1, 0] = jw[3, 1] = 1.0
        for got, want in zip(quadrotor.jacobian(x, u, w), (jx, ju, jw)):
            assert np.array_equal(got, want)


def test_bicycle_jacobian_is_the_hand_derived_one(bike):
    """f = [v cos(psi + b), v sin(psi + b), v / lr sin b, a + w] with b = atan(k tan delta),
    k = lr / (lf + lr); the chain rule written in the order the tape applies it."""
    lr, lf = 3.3, 2.2
    k = lr / (lf + lr)
    rng = np.random.default_rng(5)
    for _ in range(50):
        x, u, w = rng.normal(size=4), rng.normal(size=2), rng.normal(size=1)
        psi, v, d = x[2], x[3], u[1]
        t = np.tan(d)
        b = np.arctan(k * t)
        db = (1 + t * t) * k / (1 + (k * t) ** 2)
        s = psi + b
        jx = np.zeros((4, 4))
        jx[0, 2], jx[0, 3] = -np.sin(s) * v, np.cos(s)
        jx[1, 2], jx[1, 3] = np.cos(s) * v, np.sin(s)
        jx[2, 3] = (1 / lr) * np.sin(b)  # the tape computes (v / lr) sin b
        ju = np.zeros((4, 2))
        ju[0, 1] = db * -np.sin(s) * v
        ju[1, 1] = db * np.cos(s) * v
        ju[2, 1] = db * np.cos(b) * (v / lr)
        ju[3, 0] = 1.0
        jw = np.array([[0.0], [0.0], [0.0], [1.0]])
        for got, want in zip(bike.jacobian(x, u, w), (jx, ju, jw)):
            np.testing.assert_array_equal(got, want)


# ------------------------------------------------------------------ enclosures over boxes

def interval_matvec(lo: np.ndarray, hi: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """[lo, hi] @ d for one interval matrix (n, N) and point vectors d (K, N): the interval
    product's ends (K, n), by the signs of d."""
    dp, dm = np.maximum(d, 0.0), np.minimum(d, 0.0)
    return dp @ lo.T + dm @ hi.T, dp @ hi.T + dm @ lo.T


def check_case(s: rb.System, c0: np.ndarray, width: float, rng: np.random.Generator, tightness: list[float]) -> None:
    N = s.n + s.m + s.p
    half = width * rng.uniform(0.2, 1.0, N)
    lo, hi = c0 - half, c0 + half
    box = tuple(rb.Box(a, b) if k else None for a, b, k in zip(split(s, lo), split(s, hi), (s.n, s.m, s.p)))
    args = [b if b is not None else np.zeros(0) for b in box]
    z = lo + (hi - lo) * rng.uniform(size=(POINTS, N))
    z[: POINTS // 10] = np.where(rng.uniform(size=(POINTS // 10, N)) < 0.5, lo, hi)  # corners too
    # every partial at every point lies in the interval Jacobian
    blo, bhi = (full(s, e) for e in zip(*s.jacobian_bounds(*args)))
    jac = full(s, s.jacobian(*split(s, z)))
    assert ((blo <= jac) & (jac <= bhi)).all(), f"{s}, width {width}: a partial escapes jacobian_bounds"
    sampled = jac.max(0) - jac.min(0)
    wide = (bhi - blo) > 1e-9 * (1 + np.abs(blo) + np.abs(bhi))  # not just rounding
    if wide.any():
        tightness.append(float(np.mean(sampled[wide] / (bhi - blo)[wide])))
    fz = s.eval(*split(s, z))
    orders = [np.arange(N)] + [rng.permutation(N) for _ in range(ORDERINGS)]
    for order in orders:
        center = lo + (hi - lo) * rng.uniform(size=N)
        mlo, mhi = (full(s, e) for e in zip(*s.mixed_jacobian(*args, center=tuple(split(s, center)), order=order)))
        # eq. 7.26 at every point (slack for the float evaluation of f(z) - f(c))
        fc = s.eval(*split(s, center))
        rlo, rhi = interval_matvec(mlo, mhi, z - center)
        diff = fz - fc
        slack = 1e-10 * (1 + np.abs(fz) + np.abs(fc))
        bad = ~((rlo - slack <= diff) & (diff <= rhi + slack))
        assert not bad.any(), f"{s}, width {width}, order {order}: eq. 7.26 fails at {bad.sum()} points"
        # column order[k]: the partial at points whose variables order[:k+1] vary, the rest at c
        for k, j in enumerate(order):
            pts = np.broadcast_to(center, (POINTS // (10 * N), N)).copy()
            free = order[: k + 1]
            pts[:, free] = lo[free] + (hi[free] - lo[free]) * rng.uniform(size=(len(pts), k + 1))
            col = full(s, s.jacobian(*split(s, pts)))[:, :, j]
            assert ((mlo[:, j] <= col) & (col <= mhi[:, j])).all(), f"{s}, order {order}: column {j} misses a partial"


@pytest.mark.parametrize("name,s,z", models(), ids=[m[0] for m in models()])
def test_interval_and_mixed_jacobians_enclose_on_the_thesis_models(name, s, z):
    rng = np.random.default_rng(6)
    tight: list[float] = []
    for width in (1e-8, 1e-3, 0.1, 1.0):
        check_case(s, z, width, rng, tight)
    print(f"{name}: mean sampled / enclosure width of the non-point entries of jacobian_bounds per box width: {np.round(tight, 3)}")


def test_interval_and_mixed_jacobians_enclose_on_random_systems():
    rng = np.random.default_rng(7)
    tight: list[float] = []
    for k in range(10):
        s = random_model(rng)
        c0 = rng.uniform(-1, 1, s.n + s.m + s.p)
        for width in ((1e-6, 0.05)[k % 2], 0.5):  # tiny or medium, and wide
            check_case(s, c0, width, rng, tight)
    print(f"random systems: mean sampled / enclosure width of non-point entries {np.mean(tight):.3f} (min over cases {np.min(tight):.3f})")


def test_kinks_one_sided_at_points_hull_over_boxes():
    s = rb.System(lambda x, u, w, t: [rb.abs(x[0]), rb.minimum(x[0], x[1]), rb.clip(x[2], -1.0, 1.0)], n=3)
    jx, _, _ = s.jacobian([0.0, 0.0, 1.0])
    assert jx[0, 0] == 1.0, "abs at 0: the right derivative"
    assert (jx[1, 0], jx[1, 1]) == (1.0, 0.0), "minimum at a tie: the first operand"
    (mlo, mhi), _, _ = s.jacobian_bounds(rb.Box([-1.0, -0.5, 0.5], [1.0, 0.5, 1.5]))
    assert mlo[0, 0] <= -1.0 and mhi[0, 0] >= 1.0
    assert mlo[1, 0] <= 0.0 and mhi[1, 0] >= 1.0 and mlo[1, 1] <= 0.0 and mhi[1, 1] >= 1.0
    assert mlo[2, 2] <= 0.0 and mhi[2, 2] >= 1.0
    # away from the kinks the entries are points
    (mlo, mhi), _, _ = s.jacobian_bounds(rb.Box([0.5, 2.0, -0.5], [1.0, 3.0, 0.5]))
    np.testing.assert_allclose(np.diag(mlo), [1.0, 0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(np.diag(mhi), [1.0, 0.0, 1.0], atol=1e-15)


def test_pole_gives_the_whole_line():
    """tan across its pole: no slope bounds the jump, so the entry is unbounded both ways."""
    s = rb.System(lambda x, u, w, t: [rb.tan(x[0]), 1 / x[1]], n=2)
    (mlo, mhi), _, _ = s.mixed_jacobian(rb.Box([1.0, -1.0], [2.0, 1.0]), center=([1.2, 0.5], None, None))
    assert mlo[0, 0] == -np.inf and mhi[0, 0] == np.inf
    assert mlo[1, 1] == -np.inf and mhi[1, 1] == np.inf


def test_mixed_jacobian_default_center_and_order(quadrotor):
    X = rb.Box(np.full(6, -0.2), np.full(6, 0.3))
    U = rb.Box([8.0, -1.0], [10.0, 1.0])
    W = (np.array([-0.1, -0.2]), np.array([0.1, 0.2]))
    a = quadrotor.mixed_jacobian(X, U, W)
    mid = (X.center, U.center, 0.5 * (W[0] + W[1]))
    b = quadrotor.mixed_jacobian(X, U, W, center=mid, order=list(range(10)))
    assert all(np.array_equal(p, q) for pa, pb in zip(a, b) for p, q in zip(pa, pb))
    # the reversed order takes u before x: its columns then see x at the centre (narrower), and
    # x's columns see all of U (wider)
    (xl, xh), (ul, uh), _ = quadrotor.mixed_jacobian(X, U, W, order=list(range(10))[::-1])
    (nl, nh), (vl, vh), _ = a
    assert (uh - ul <= vh - vl + 1e-15).all() and (xh - xl >= nh - nl - 1e-15).all()
    assert (uh - ul < vh - vl).any() and (xh - xl > nh - nl).any()
    # leading axes broadcast: two boxes at once
    lo2 = np.stack([X.lower, X.lower - 1]), np.stack([X.upper, X.upper - 1])
    two = quadrotor.mixed_jacobian(lo2, U, W)
    assert two[0][0].shape == (2, 6, 6)
    assert np.array_equal(two[0][0][0], a[0][0])


def test_bad_input_names_the_argument(quadrotor):
    X = rb.Box(np.zeros(6), np.ones(6))
    U, W = np.array([9.0, 0.0]), np.zeros(2)
    with pytest.raises(ValueError, match="x must have a last axis of length 6"):
        quadrotor.jacobian(np.zeros(5), U, W)
    with pytest.raises(ValueError, match="u is required"):
        quadrotor.jacobian(np.zeros(6))
    with pytest.raises(ValueError, match="cannot broadcast"):
        quadrotor.jacobian(np.zeros((3, 6)), np.zeros((2, 2)), W)
    with pytest.raises(TypeError, match="X must be an rb.Box"):
        quadrotor.jacobian_bounds(np.zeros(6), U, W)
    with pytest.raises(ValueError, match=r"x\[2\]: lower 1.0 above upper 0.0"):
        quadrotor.jacobian_bounds((np.where(np.arange(6) == 2, 1.0, 0.0), np.where(np.arange(6) == 2, 0.0, 1.0)), U, W)
    with pytest.raises(ValueError, match="order must be a permutation"):
        quadrotor.mixed_jacobian(X, U, W, order=[0, 1, 2, 3, 4, 5, 6, 7, 8, 8])
    with pytest.raises(ValueError, match="order must be a permutation"):
        quadrotor.mixed_jacobian(X, U, W, order=[0, 1, 2])
    with pytest.raises(TypeError, match="order must be a 1-d sequence of integers"):
        quadrotor.mixed_jacobian(X, U, W, order=np.arange(10) * 1.0)
    with pytest.raises(ValueError, match=r"center: u\[0\] = 8.0 lies outside the box \[9.0, 9.0\]"):
        quadrotor.mixed_jacobian(X, U, W, center=(None, [8.0, 0.0], None))
    with pytest.raises(ValueError, match=r"center: x\[0\] = 2.0 lies outside"):
        quadrotor.mixed_jacobian(X, U, W, center=np.r_[2.0, np.zeros(9)])
    with pytest.raises(ValueError, match="center as a tuple must be"):
        quadrotor.mixed_jacobian(X, U, W, center=(np.zeros(6),))
    with pytest.raises(ValueError, match="X lower contains NaN"):
        quadrotor.jacobian_bounds((np.where(np.arange(6) == 1, np.nan, 0.0), np.ones(6)), U, W)
    s = rb.System(lambda x, u, w, t: [rb.log(x[0])], n=1)
    with pytest.raises(ValueError, match=r"the Jacobian at point 1: f\[0\] is NaN"):
        s.jacobian([[1.0], [-1.0]])
