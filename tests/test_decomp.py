"""The oriented decompositions d_sin, d_cos (eqs. 2.76, 2.77) and d^{b1 b2}: tight up to a few ulps
and always containing the exact min / max, on 10^4 random intervals per function; and the
thesis's case table of eq. 2.76 agrees wherever one of its rules applies."""

from __future__ import annotations

import math

import mpmath as mp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import reachbox as rb
from reachbox import _core

from exact import check_range, cos_range, mul_range, nd, sin_range

ULPS = _core.ELEM_ULPS + 2


def random_pairs(rng: np.random.Generator, count: int) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (x, xhat) in both orders: a quarter each of small widths, widths above 2 pi, endpoints
    near k pi / 2 (exactly the float, or a few ulps / 1e-9 / 1e-4 off), and wide random ones."""
    q = count // 4
    centre = rng.uniform(-30, 30, count)
    k = rng.integers(-20, 21, count) * (math.pi / 2)
    offs = rng.choice([0.0, 1e-15, -1e-15, 1e-9, -1e-9, 1e-4, -1e-4], count)
    a = np.empty(count)
    b = np.empty(count)
    a[:q] = centre[:q]
    b[:q] = centre[:q] + rng.uniform(0, 1.0, q)
    a[q:2 * q] = centre[q:2 * q]
    b[q:2 * q] = centre[q:2 * q] + rng.uniform(2 * math.pi, 3 * math.pi, q)
    a[2 * q:3 * q] = k[2 * q:3 * q] + offs[2 * q:3 * q]
    b[2 * q:3 * q] = np.where(rng.random(q) < 0.5, k[2 * q:3 * q] + rng.choice([1, 2, 3, 4], q) * (math.pi / 2)
                              + offs[:q], a[2 * q:3 * q] + rng.uniform(0, 7, q))
    a[3 * q:] = rng.uniform(-100, 100, count - 3 * q)
    b[3 * q:] = rng.uniform(-100, 100, count - 3 * q)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    flip = rng.random(count) < 0.5
    return np.where(flip, hi, lo), np.where(flip, lo, hi)


@pytest.mark.parametrize("name,fn,exact", [("d_sin", rb.d_sin, sin_range), ("d_cos", rb.d_cos, cos_range)])
def test_trig_decomposition_tight_and_sound(name, fn, exact):
    rng = np.random.default_rng(2024)
    x, xh = random_pairs(rng, 10_000)
    d = fn(x, xh)
    rev = fn(xh, x)
    assert d.shape == x.shape
    for i in range(x.shape[0]):
        lo, hi = min(x[i], xh[i]), max(x[i], xh[i])
        emin, emax = exact(lo, hi)
        dmin, dmax = (d[i], rev[i]) if x[i] <= xh[i] else (rev[i], d[i])
        check_range(float(dmin), float(dmax), (emin, emax), ULPS, f"{name}({x[i]!r}, {xh[i]!r})")


def test_d_mul_tight_and_sound():
    rng = np.random.default_rng(7)
    n = 10_000
    b = rng.uniform(-10, 10, (n, 2)) * rng.choice([1e-3, 1, 1e3], (n, 1))
    w = rng.uniform(0, 5, (n, 2)) * (rng.random((n, 2)) < 0.9)
    bh = b + w
    lo = rb.d_mul(b, bh)
    hi = rb.d_mul(bh, b)
    for i in range(n):
        ex = mul_range(b[i, 0], bh[i, 0], b[i, 1], bh[i, 1])
        if (b[i] == bh[i]).all():
            # b == bhat: both cases apply and ties resolve to the min branch (a lower bound)
            assert mp.mpf(float(lo[i])) <= ex[0] and lo[i] >= nd(float(ex[0]), 3)
            assert lo[i] == hi[i]
            continue
        check_range(float(lo[i]), float(hi[i]), ex, 3, f"d_mul({b[i]}, {bh[i]})")


def test_d_mul_unordered_is_an_error():
    with pytest.raises(ValueError, match="not ordered"):
        rb.d_mul([0.0, 1.0], [1.0, 0.0])
    with pytest.raises(ValueError, match="last axis of length 2"):
        rb.d_mul([0.0, 1.0, 2.0], [1.0, 2.0, 3.0])


def test_broadcasting_and_bad_input():
    assert rb.d_sin(0.0, [1.0, 2.0]).shape == (2,)
    assert rb.d_cos([[0.0]], [1.0, 2.0]).shape == (1, 2)
    with pytest.raises(ValueError, match="NaN"):
        rb.d_sin(math.nan, 1.0)
    with pytest.raises(ValueError, match="broadcast"):
        rb.d_sin([1.0, 2.0], [1.0, 2.0, 3.0])


# ---------------------------------------------------------------- the thesis's case table (eq. 2.76)

def thesis_rules(x: float, xh: float) -> list[float]:
    """Values of every rule of eq. 2.76 whose condition holds at (x, xhat)."""
    cx, ch, dist = math.cos(x), math.cos(xh), abs(x - xh)
    sgn = float(np.sign(x - xh))
    out = []
    if cx >= 0 and ch >= 0 and dist <= math.pi:
        out.append(math.sin(x))
    if cx <= 0 and ch <= 0 and dist <= math.pi:
        out.append(math.sin(xh))
    if dist >= 2 * math.pi:
        out.append(sgn)
    if cx <= 0 <= ch and dist <= 2 * math.pi:
        out.append(sgn)
    if cx * ch >= 0 and math.pi <= dist <= 2 * math.pi:
        out.append(sgn)
    if x <= xh and cx >= 0 >= ch and dist <= 2 * math.pi:
        out.append(min(math.sin(x), math.sin(xh)))
    if x >= xh and cx >= 0 >= ch and dist <= 2 * math.pi:
        out.append(max(math.sin(x), math.sin(xh)))
    return out


def near_boundary(x: float, xh: float, eps: float = 1e-9) -> bool:
    """Conditions of eq. 2.76 evaluated in floats are unreliable within eps of their boundaries."""
    d = abs(x - xh)
    return (abs(math.cos(x)) < eps or abs(math.cos(xh)) < eps or abs(d - math.pi) < eps
            or abs(d - 2 * math.pi) < eps or d < eps)


def test_thesis_rules_agree_where_they_apply():
    rng = np.random.default_rng(11)
    x, xh = random_pairs(rng, 10_000)
    ours = rb.d_sin(x, xh)
    applied = 0
    for i in range(x.shape[0]):
        if near_boundary(x[i], xh[i]):
            continue
        for v in thesis_rules(float(x[i]), float(xh[i])):
            applied += 1
            assert abs(v - ours[i]) <= 1e-14, f"eq. 2.76 gives {v} at ({x[i]!r}, {xh[i]!r}), d_sin gives {ours[i]}"
    assert applied > 5_000  # rules applied (about 9,000 of the 10,000 pairs)


@settings(max_examples=500, deadline=None)
@given(st.floats(-20, 20), st.floats(-20, 20))
def test_thesis_rules_property(x, xh):
    if near_boundary(x, xh):
        return
    ours = float(rb.d_sin(x, xh))
    for v in thesis_rules(x, xh):
        assert abs(v - ours) <= 1e-14
