"""Exact ranges of elementary functions over intervals, with mpmath at 200 bits.

Used as the reference for the interval and decomposition tests: a range is computed from endpoint
values and the critical points inside the interval, so it is exact up to mpmath's precision.
"""

from __future__ import annotations

import math

import mpmath as mp
import numpy as np

mp.mp.prec = 200
PI = mp.pi
INF = mp.inf


def mpf(x: float) -> mp.mpf:
    return mp.mpf(x)  # exact conversion of a double


def _crit_inside(a: mp.mpf, b: mp.mpf, phase: mp.mpf, period: mp.mpf) -> bool:
    k = mp.ceil((a - phase) / period)
    return phase + k * period <= b


def periodic_range(f, a: float, b: float, pmax: mp.mpf, pmin: mp.mpf) -> tuple[mp.mpf, mp.mpf]:
    """Range of a 2 pi-periodic f in [-1, 1] with maxima at pmax + 2k pi and minima at pmin + 2k pi."""
    A, B = mpf(a), mpf(b)
    if B - A >= 2 * PI:
        return mp.mpf(-1), mp.mpf(1)
    vals = [f(A), f(B)]
    lo, hi = min(vals), max(vals)
    if _crit_inside(A, B, pmax, 2 * PI):
        hi = mp.mpf(1)
    if _crit_inside(A, B, pmin, 2 * PI):
        lo = mp.mpf(-1)
    return lo, hi


def sin_range(a: float, b: float) -> tuple[mp.mpf, mp.mpf]:
    return periodic_range(mp.sin, a, b, PI / 2, -PI / 2)


def cos_range(a: float, b: float) -> tuple[mp.mpf, mp.mpf]:
    return periodic_range(mp.cos, a, b, mp.mpf(0), PI)


def monotone(f, a: float, b: float) -> tuple[mp.mpf, mp.mpf]:
    return f(mpf(a)), f(mpf(b))


def tan_range(a: float, b: float) -> tuple[mp.mpf, mp.mpf] | None:
    """None where the interval contains a pole."""
    A, B = mpf(a), mpf(b)
    if B - A >= PI or _crit_inside(A, B, PI / 2, PI):
        return None
    return mp.tan(A), mp.tan(B)


def sqr_range(a: float, b: float) -> tuple[mp.mpf, mp.mpf]:
    A, B = mpf(a), mpf(b)
    if A >= 0:
        return A * A, B * B
    if B <= 0:
        return B * B, A * A
    return mp.mpf(0), max(A * A, B * B)


def powi_range(a: float, b: float, k: int) -> tuple[mp.mpf, mp.mpf]:
    A, B = mpf(a), mpf(b)
    if k % 2 == 1:
        return A**k, B**k
    if A >= 0:
        return A**k, B**k
    if B <= 0:
        return B**k, A**k
    return mp.mpf(0), max(A**k, B**k)


def mul_range(a, b, c, d):
    ps = [mpf(a) * mpf(c), mpf(a) * mpf(d), mpf(b) * mpf(c), mpf(b) * mpf(d)]
    return min(ps), max(ps)


def div_range(a, b, c, d):
    """Hull of x / y over y != 0; None = unbounded on both sides."""
    A, B, C, D = map(mpf, (a, b, c, d))
    if C > 0 or D < 0:
        qs = [A / C, A / D, B / C, B / D]
        return min(qs), max(qs)
    if (C == 0 and D == 0) or (A <= 0 <= B) or (C < 0 < D):
        return -INF, INF
    if C == 0:
        return (A / D, INF) if A > 0 else (-INF, B / D)
    return (-INF, A / C) if A > 0 else (B / C, INF)


def nd(x: float, k: int) -> float:
    for _ in range(k):
        x = np.nextafter(x, -np.inf)
    return float(x)


def nu(x: float, k: int) -> float:
    for _ in range(k):
        x = np.nextafter(x, np.inf)
    return float(x)


def check_range(lo: float, hi: float, exact: tuple[mp.mpf, mp.mpf], ulps: int, what: str) -> None:
    """``[lo, hi]`` contains the exact range and is within ``ulps`` ulps of it."""
    elo, ehi = exact
    assert not (math.isnan(lo) or math.isnan(hi)), f"{what}: NaN result"
    assert mpf(lo) <= elo, f"{what}: lower {lo!r} above exact {mp.nstr(elo, 25)}"
    assert mpf(hi) >= ehi, f"{what}: upper {hi!r} below exact {mp.nstr(ehi, 25)}"
    if elo != -INF:
        assert lo >= nd(float(elo), ulps), f"{what}: lower {lo!r} more than {ulps} ulps below {mp.nstr(elo, 25)}"
    if ehi != INF:
        assert hi <= nu(float(ehi), ulps), f"{what}: upper {hi!r} more than {ulps} ulps above {mp.nstr(ehi, 25)}"
