"""Every interval function contains the exact range and is within a few ulps of it (hypothesis
property tests against mpmath), plus the documented domain-edge results."""

from __future__ import annotations

import math

import mpmath as mp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from reachbox import _core

from exact import (check_range, cos_range, div_range, monotone, mul_range, powi_range, sin_range,
                   sqr_range, tan_range)

E = _core.ELEM_ULPS + 2  # our widening plus up to 2 ulps of libm error
ARITH = 3  # up to two ulps of outward widening plus the half ulp of rounding
SETTINGS = settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def op(name, a, b, c=None, d=None, k=0.0):
    arr = lambda v: np.array([v], dtype=np.float64)
    if c is None:
        lo, hi = _core.interval_op(name, arr(a), arr(b), k=k)
    else:
        lo, hi = _core.interval_op(name, arr(a), arr(b), arr(c), arr(d), k=k)
    return float(lo[0]), float(hi[0])


def interval(lo=-1e6, hi=1e6):
    f = st.floats(lo, hi, allow_nan=False, allow_infinity=False)
    return st.tuples(f, f).map(sorted).map(tuple)


# Endpoints near multiples of pi/2 stress the critical-point logic of sin / cos / tan.
near_half_pi = st.builds(lambda k, e: k * math.pi / 2 + e, st.integers(-40, 40),
                         st.one_of(st.just(0.0), st.floats(-1e-9, 1e-9), st.floats(-1e-3, 1e-3)))
trig_interval = st.one_of(
    interval(-50, 50),
    st.tuples(near_half_pi, near_half_pi).map(sorted).map(tuple),
    st.tuples(near_half_pi, st.floats(0, 8)).map(lambda t: (t[0], t[0] + t[1])),
)


@SETTINGS
@given(trig_interval)
def test_sin(iv):
    a, b = iv
    check_range(*op("sin", a, b), sin_range(a, b), E, f"sin[{a!r}, {b!r}]")


@SETTINGS
@given(trig_interval)
def test_cos(iv):
    a, b = iv
    check_range(*op("cos", a, b), cos_range(a, b), E, f"cos[{a!r}, {b!r}]")


def test_sin_cos_kernel_points_against_mpmath():
    """sin / cos of points run through our own reduction and polynomial kernel (libm only within
    2^-20 of a nonzero multiple of pi/2 and beyond 1e6): every result holds the 200-bit value and
    is within E ulps of it. The points stress the kernel: quadrant counts up to 6e5, arguments just
    outside the libm band around k pi/2, tiny and mid-size magnitudes."""
    rng = np.random.default_rng(11)
    k = rng.integers(-600000, 600000, 1500).astype(float)
    near = k * (math.pi / 2) + rng.choice([-1, 1], 1500) * 2.0 ** rng.uniform(-19.9, -2, 1500)
    tiny = np.array([5e-324, -5e-324, 1e-310, -2.2250738585072014e-308, 1e-200, -3e-150, 0.0, -0.0])
    xs = np.concatenate([rng.uniform(-1e6, 1e6, 1500), near,
                         rng.choice([-1, 1], 1500) * 10.0 ** rng.uniform(-12, 6, 1500),
                         rng.uniform(-7, 7, 1500), tiny, 1e6 * (1 - 2.0 ** -52) * np.array([1.0, -1.0])])
    for name, f in (("sin", mp.sin), ("cos", mp.cos)):
        lo, hi = _core.interval_op(name, xs, xs)
        for x, a, b in zip(xs, lo, hi):
            x = float(x)
            check_range(float(a), float(b), (f(mp.mpf(x)), f(mp.mpf(x))), E, f"{name}({x!r})")


@SETTINGS
@given(trig_interval)
def test_tan(iv):
    a, b = iv
    lo, hi = op("tan", a, b)
    exact = tan_range(a, b)
    if exact is None:
        assert (lo, hi) == (-math.inf, math.inf)
    elif (lo, hi) == (-math.inf, math.inf):
        # documented: ENTIRE when a pole lies within 1e-14 (relative) of the interval
        k = mp.ceil((mp.mpf(a) - mp.pi / 2) / mp.pi)
        pole = mp.pi / 2 + k * mp.pi
        near = min(abs(pole - mp.mpf(a)), abs(pole - mp.mpf(b)), abs(pole - mp.pi - mp.mpf(a)))
        assert near <= 1e-13 * max(1.0, abs(a), abs(b))
    else:
        check_range(lo, hi, exact, E, f"tan[{a!r}, {b!r}]")


@SETTINGS
@given(interval(-700, 700))
def test_exp(iv):
    check_range(*op("exp", *iv), monotone(mp.exp, *iv), E, f"exp{iv}")


@SETTINGS
@given(interval(1e-300, 1e300))
def test_log(iv):
    check_range(*op("log", *iv), monotone(mp.log, *iv), E, f"log{iv}")


@SETTINGS
@given(interval(0, 1e300))
def test_sqrt(iv):
    check_range(*op("sqrt", *iv), monotone(mp.sqrt, *iv), ARITH, f"sqrt{iv}")


@SETTINGS
@given(interval(-1e300, 1e300))
def test_atan(iv):
    check_range(*op("atan", *iv), monotone(mp.atan, *iv), E, f"atan{iv}")


@SETTINGS
@given(interval(-30, 30))
def test_tanh(iv):
    check_range(*op("tanh", *iv), monotone(mp.tanh, *iv), E, f"tanh{iv}")


@SETTINGS
@given(interval(-720, 720))
def test_sinh(iv):
    a, b = iv
    exact = (mp.sinh(mp.mpf(a)), mp.sinh(mp.mpf(b)))
    lo, hi = op("sinh", a, b)
    if hi == math.inf:  # overflow: the upper end is +inf, the lower end stays a true lower bound
        assert exact[1] > 1e308 and lo <= exact[0]
        return
    check_range(lo, hi, exact, E, f"sinh{iv}")


@SETTINGS
@given(st.one_of(interval(-700, 700), interval(-1, 1), interval(-1e-8, 1e-8)))
def test_cosh(iv):
    a, b = iv
    A, B = mp.mpf(a), mp.mpf(b)
    exact = (mp.mpf(1) if a <= 0 <= b else min(mp.cosh(A), mp.cosh(B)), max(mp.cosh(A), mp.cosh(B)))
    check_range(*op("cosh", a, b), exact, E, f"cosh{iv}")


def test_sinh_cosh_edges():
    assert op("cosh", -1.0, 2.0)[0] == 1.0 and op("cosh", 0.0, 0.0) == (1.0, op("cosh", 0.0, 0.0)[1])
    lo, hi = op("sinh", 0.0, 0.0)
    assert lo <= 0.0 <= hi and hi < 1e-300
    lo, hi = op("sinh", 800.0, 900.0)
    assert hi == math.inf and 1e308 < lo < math.inf  # a true lower bound, a few ulps below MAX
    lo, hi = op("cosh", -900.0, 800.0)
    assert lo == 1.0 and hi == math.inf


@SETTINGS
@given(interval())
def test_abs_neg_sqr(iv):
    a, b = iv
    A, B = mp.mpf(a), mp.mpf(b)
    absr = (mp.mpf(0), max(-A, B)) if a < 0 < b else tuple(sorted((abs(A), abs(B))))
    check_range(*op("abs", a, b), absr, 0, "abs")
    check_range(*op("neg", a, b), (-B, -A), 0, "neg")
    check_range(*op("sqr", a, b), sqr_range(a, b), ARITH, "sqr")


@SETTINGS
@given(interval(-100, 100), st.integers(-9, 9))
def test_powi(iv, k):
    a, b = iv
    lo, hi = op("powi", a, b, k=k)
    if k < 0:
        if a <= 0 <= b:
            assert lo == -math.inf or hi == math.inf or (lo, hi) == (-math.inf, math.inf)
            return
        rl, rh = powi_range(a, b, -k)
        exact = tuple(sorted((1 / rl, 1 / rh))) if rl != 0 else None
        check_range(lo, hi, exact, 2 * -k + 4, f"[{a}, {b}]^{k}")
    elif k == 0:
        assert (lo, hi) == (1.0, 1.0)
    else:
        # each of the <= 2 log2(k) directed products errs by one ulp, and errors compound: <= 2k ulps
        check_range(lo, hi, powi_range(a, b, k), 2 * k + 2, f"[{a}, {b}]^{k}")


@SETTINGS
@given(interval(0, 1e3), st.floats(-4, 4).filter(lambda p: p != int(p)))
def test_powf(iv, p):
    a, b = iv
    lo, hi = op("powf", a, b, k=p)
    A, B = mp.mpf(a), mp.mpf(b)
    if p > 0:
        exact = (A**p, B**p)
    else:
        exact = (B**p if b > 0 else mp.inf, A**p if a > 0 else mp.inf)
    check_range(lo, hi, exact, E, f"[{a}, {b}]^{p}")


@SETTINGS
@given(interval(), interval())
def test_add_sub_mul(x, y):
    (a, b), (c, d) = x, y
    A, B, C, D = map(mp.mpf, (a, b, c, d))
    check_range(*op("add", a, b, c, d), (A + C, B + D), ARITH, "add")
    check_range(*op("sub", a, b, c, d), (A - D, B - C), ARITH, "sub")
    check_range(*op("mul", a, b, c, d), mul_range(a, b, c, d), ARITH, "mul")
    check_range(*op("minimum", a, b, c, d), (min(A, C), min(B, D)), 0, "min")
    check_range(*op("maximum", a, b, c, d), (max(A, C), max(B, D)), 0, "max")


@SETTINGS
@given(interval(), st.one_of(interval(), st.tuples(st.just(0.0), st.floats(0, 1e6)),
                             st.tuples(st.floats(-1e6, 0), st.just(0.0))))
def test_div(x, y):
    (a, b), (c, d) = x, y
    lo, hi = op("div", a, b, c, d)
    check_range(lo, hi, div_range(a, b, c, d), ARITH, f"[{a},{b}]/[{c},{d}]")


def test_domain_edges_documented():
    assert op("sqrt", -1.0, 4.0)[0] == 0.0 and 2.0 <= op("sqrt", -1.0, 4.0)[1] <= np.nextafter(2.0, 3)
    lo, hi = op("log", 0.0, 1.0)
    assert lo == -math.inf and 0.0 <= hi < 1e-300
    assert op("sqrt", -2.0, -1.0) == (-math.inf, math.inf)
    assert op("log", -2.0, -1.0) == (-math.inf, math.inf)
    assert op("div", 1.0, 2.0, 0.0, 0.0) == (-math.inf, math.inf)
    assert op("recip", 0.0, 2.0) == (0.5, math.inf) or op("recip", 0.0, 2.0)[1] == math.inf
    assert op("mul", 0.0, 0.0, -math.inf, math.inf) == (0.0, 0.0) or not any(map(math.isnan, op("mul", 0.0, 0.0, -math.inf, math.inf)))
    assert op("sin", 0.0, 1e10) == (-1.0, 1.0)
    assert op("exp", -math.inf, 0.0)[0] == 0.0


@pytest.mark.parametrize("lo,hi", [(1.0, 0.0), (math.nan, 1.0), (0.0, math.nan), (math.inf, math.inf),
                                   (-math.inf, -math.inf)])
def test_invalid_intervals_rejected(lo, hi):
    with pytest.raises(ValueError, match="interval"):
        op("sin", lo, hi)


def test_unknown_function_rejected():
    with pytest.raises(ValueError, match="unknown function"):
        op("erf", 0.0, 1.0)
