//! The sin / cos kernel: our own reduction by pi/2 and polynomials (see `sincos.md` for its
//! error bound), the two-lane SSE2 copy, and the range of a periodic function over an interval.
//!
#![doc = include_str!("sincos.md")]

use super::*;

/// Which of the two functions [`sin_cos_point`] serves.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub(super) enum Trig {
    Sin,
    Cos,
}

/// Largest |x| the [`sin_cos_point`] kernel takes (its quadrant count k stays below 2^20).
pub(super) const KERNEL_MAX_ARG: f64 = 1.0e6;

/// pi / 2 in three parts: `C1` and `C2` with at most 32 significant bits, so `k * C1` and
/// `k * C2` are exact for |k| < 2^20; `C3` the rest rounded to 53 bits (|pi/2 - C1 - C2 - C3|
/// < 2^-122).
pub(super) const PIO2_1: f64 = f64::from_bits(0x3FF9_21FB_5440_0000); // 0x1.921fb544p+0
pub(super) const PIO2_2: f64 = f64::from_bits(0x3DD0_B461_1A60_0000); // 0x1.0b4611a6p-34
pub(super) const PIO2_3: f64 = f64::from_bits(0x3BA3_198A_2E03_7073); // 0x1.3198a2e037073p-69

/// `sin(x)` or `cos(x)` from our own branch-free kernel, with `None` where the kernel does not
/// apply (|x| > 1e6, or x within 2^-20 of a nonzero multiple of pi/2); there the caller uses libm.
///
/// Error bound: `sincos.md` (included in this module's docs).
#[inline(always)]
pub(super) fn sin_cos_point(x: f64, which: Trig) -> Option<f64> {
    // one point: only the polynomial its quadrant needs
    let (rh, rl, quadrant, ok) = reduce_pio2(x);
    if !ok {
        return None;
    }
    let q = if which == Trig::Cos { (quadrant + 1) & 3 } else { quadrant };
    let v = if q & 1 == 0 { sin_poly(rh, rl) } else { cos_poly(rh, rl) };
    Some(if q & 2 == 0 { v } else { -v })
}

/// Where `x` lies between the multiples of pi/2: `x = k pi/2 + r` (r to 2^-96).
#[derive(Clone, Copy)]
pub(super) struct Reduction {
    pub(super) r: f64,
    pub(super) k: f64,
    pub(super) quadrant: u64,
    pub(super) ok: bool,
}

/// `(sin x, cos x)` from one reduction, branch-free, with the reduction (valid where `ok`; see
/// [`sin_cos_point`]).
#[inline(always)]
pub(super) fn sin_and_cos_reduced(x: f64) -> (f64, f64, Reduction) {
    let (rh, rl, quadrant, k, ok) = reduce_pio2_k(x);
    let (s, c) = (sin_poly(rh, rl), cos_poly(rh, rl));
    // sin x by quadrant: s, c, -s, -c; cos x: c, -s, -c, s
    let by_quadrant = |q: u64| {
        let v = if q & 1 == 0 { s } else { c };
        if q & 2 == 0 { v } else { -v }
    };
    (by_quadrant(quadrant), by_quadrant((quadrant + 1) & 3), Reduction { r: rh, k, quadrant, ok })
}

/// The extrema of sin and cos inside `[a, b]` from the reductions of its ends, exactly the
/// answers of [`may_contain_critical`] (`[sin min, sin max, cos min, cos max]`), or `None` where
/// an end is too close to a multiple of pi/2 to tell without it.
///
/// Why they agree: the extrema of sin and cos are the multiples j pi/2 (sin: max at j = 1 mod 4,
/// min at 3; cos: max at 0, min at 2). `may_contain_critical` tests the float candidates
/// `phase + j 2pi`, within 1e-15 max(|c|, 1) of the true ones, against `[a - tol, b + tol]` with
/// `tol = 1e-14 max(|c|, 1)`, and its three candidates include the first extremum of the phase at
/// or above a (the argument is narrower than 2 pi). When both ends are more than
/// `delta = 1e-13 max(|a|, |b|, 1)` from every multiple of pi/2 (their r, exact to 2^-96, say so),
/// a true extremum is either inside `[a + delta, b - delta]`, and its candidate hits, or farther
/// than `delta` outside, and no candidate hits. The multiples inside are then
/// `k_a + [r_a > 0] ..= k_b - [r_b < 0]`.
#[inline(always)]
pub(super) fn extrema_from_reductions(a: f64, b: f64, ra: Reduction, rb: Reduction) -> Option<[bool; 4]> {
    let (e, known) = extrema_branch_free(a, b, ra, rb);
    known.then_some(e)
}

/// [`extrema_from_reductions`] without branches (for the lanes): the answers, and whether they
/// hold (garbage where not).
#[inline(always)]
pub(super) fn extrema_branch_free(a: f64, b: f64, ra: Reduction, rb: Reduction) -> ([bool; 4], bool) {
    let delta = 1e-13 * a.abs().max(b.abs()).max(1.0);
    let known = ra.ok & rb.ok & (ra.r.abs() > delta) & (rb.r.abs() > delta);
    let up = (ra.r > 0.0) as u64;
    let first = ra.k + up as f64;
    let last = rb.k - (rb.r < 0.0) as u64 as f64;
    let count = last - first + 1.0;
    let first_mod4 = (ra.quadrant + up) & 3;
    let has = |j_mod4: u64| (count >= 4.0) | ((((j_mod4 + 4 - first_mod4) & 3) as f64) < count);
    ([has(3), has(1), has(2), has(0)], known)
}

/// `x = k pi/2 + rh + rl` (to 2^-96): `(rh, rl, k mod 4, whether the kernel applies)`.
#[inline(always)]
pub(super) fn reduce_pio2(x: f64) -> (f64, f64, u64, bool) {
    let (rh, rl, quadrant, _, ok) = reduce_pio2_k(x);
    (rh, rl, quadrant, ok)
}
/// [`reduce_pio2`] with k itself (an integer below 2^20 in magnitude where the kernel applies):
/// `(rh, rl, k mod 4, k, whether the kernel applies)`.
#[inline(always)]
pub(super) fn reduce_pio2_k(x: f64) -> (f64, f64, u64, f64, bool) {
    // k = round-to-nearest-even(x 2/pi) by the 1.5 2^52 shift, which also leaves k mod 4 in the
    // low bits (no float-to-int conversion, no libm call: the same bits on every target)
    const SHIFT: f64 = 6755399441055744.0;
    let kk = x * std::f64::consts::FRAC_2_PI + SHIFT;
    let quadrant = kk.to_bits() & 3;
    let k = kk - SHIFT;
    let r1 = x - k * PIO2_1;
    let w = k * PIO2_2;
    // two-sum: r1 - w == r2 + e2 exactly
    let r2 = r1 - w;
    let bb = r2 - r1;
    let e2 = (r1 - (r2 - bb)) - (w + bb);
    let tail = e2 - k * PIO2_3;
    let rh = r2 + tail;
    let rl = (r2 - rh) + tail;
    let ok = x.abs() <= KERNEL_MAX_ARG && (k == 0.0 || rh.abs() >= 1.0 / 1048576.0);
    (rh, rl, quadrant, k, ok)
}

/// Taylor coefficients of [`sin_poly`] (r^3 .. r^17) and [`cos_poly`] (r^4 .. r^16): 1/n!
/// correctly rounded.
pub(super) const SIN_COEFFS: [f64; 8] = [
    -1.0 / 6.0,
    1.0 / 120.0,
    -1.0 / 5040.0,
    1.0 / 362880.0,
    -1.0 / 39916800.0,
    1.0 / 6227020800.0,
    -1.0 / 1307674368000.0,
    1.0 / 355687428096000.0,
];
pub(super) const COS_COEFFS: [f64; 7] = [
    1.0 / 24.0,
    -1.0 / 720.0,
    1.0 / 40320.0,
    -1.0 / 3628800.0,
    1.0 / 479001600.0,
    -1.0 / 87178291200.0,
    1.0 / 20922789888000.0,
];

/// [`sin_and_cos_reduced`] of two arguments in one pass, bit for bit: the same operations in the
/// same order, lane by lane, in SSE2 (every x86-64 has it) where available. A single interval's
/// [`Interval::sin_cos`] takes its two ends here: half the instructions of two scalar passes.
#[inline(always)]
pub(super) fn sin_and_cos_reduced2(a: f64, b: f64) -> ([f64; 2], [f64; 2], [Reduction; 2]) {
    #[cfg(target_arch = "x86_64")]
    {
        two_lanes::sin_and_cos_reduced2(a, b)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let ((sa, ca, ra), (sb, cb, rb)) = (sin_and_cos_reduced(a), sin_and_cos_reduced(b));
        ([sa, sb], [ca, cb], [ra, rb])
    }
}

#[cfg(target_arch = "x86_64")]
pub(super) mod two_lanes {
    use super::{Reduction, COS_COEFFS, KERNEL_MAX_ARG, PIO2_1, PIO2_2, PIO2_3, SIN_COEFFS};
    use std::arch::x86_64::*;

    /// See [`super::sin_and_cos_reduced2`]; every line mirrors [`super::reduce_pio2_k`],
    /// [`super::sin_poly`], [`super::cos_poly`] and the quadrant choice of
    /// [`super::sin_and_cos_reduced`] (no fused multiply-add: the same roundings).
    #[inline(always)]
    pub(super) fn sin_and_cos_reduced2(a: f64, b: f64) -> ([f64; 2], [f64; 2], [Reduction; 2]) {
        const SHIFT: f64 = 6755399441055744.0;
        // SAFETY: SSE2 is part of x86-64; the intrinsics only compute on registers and the
        // stores write local arrays of the right size.
        #[allow(unused_unsafe)]
        unsafe {
            let c = |v: f64| _mm_set1_pd(v);
            let (add, sub, mul) = (|x, y| _mm_add_pd(x, y), |x, y| _mm_sub_pd(x, y), |x, y| _mm_mul_pd(x, y));
            let x = _mm_set_pd(b, a);
            // the reduction
            let kk = add(mul(x, c(std::f64::consts::FRAC_2_PI)), c(SHIFT));
            let quadrant = _mm_and_si128(_mm_castpd_si128(kk), _mm_set1_epi64x(3));
            let k = sub(kk, c(SHIFT));
            let r1 = sub(x, mul(k, c(PIO2_1)));
            let w = mul(k, c(PIO2_2));
            let r2 = sub(r1, w);
            let bb = sub(r2, r1);
            let e2 = sub(sub(r1, sub(r2, bb)), add(w, bb));
            let tail = sub(e2, mul(k, c(PIO2_3)));
            let rh = add(r2, tail);
            let rl = add(sub(r2, rh), tail);
            let abs = |v| _mm_andnot_pd(c(-0.0), v);
            let ok = _mm_and_pd(
                _mm_cmple_pd(abs(x), c(KERNEL_MAX_ARG)),
                _mm_or_pd(_mm_cmpeq_pd(k, c(0.0)), _mm_cmpge_pd(abs(rh), c(1.0 / 1048576.0))),
            );
            // the polynomials (Estrin), sin and cos of both ends
            let (s, cc) = (SIN_COEFFS, COS_COEFFS);
            let z = mul(rh, rh);
            let z2 = mul(z, z);
            let z4 = mul(mul(z, z), mul(z, z));
            let pair = |c0: f64, c1: f64| add(c(c0), mul(z, c(c1))); // c0 + z c1
            let ps = add(add(pair(s[0], s[1]), mul(z2, pair(s[2], s[3]))), mul(z4, add(pair(s[4], s[5]), mul(z2, pair(s[6], s[7])))));
            let sn = add(rh, add(mul(mul(rh, z), ps), mul(rl, sub(c(1.0), mul(c(0.5), z)))));
            let pc = add(add(pair(cc[0], cc[1]), mul(z2, pair(cc[2], cc[3]))), mul(z4, add(pair(cc[4], cc[5]), mul(z2, c(cc[6])))));
            let cs = add(c(1.0), sub(add(mul(c(-0.5), z), mul(z2, pc)), mul(rl, rh)));
            // by quadrant q: sin x is s, c, -s, -c; cos x the same at q + 1
            let pick = |q: __m128i| {
                let odd = _mm_castsi128_pd(_mm_sub_epi64(_mm_setzero_si128(), _mm_and_si128(q, _mm_set1_epi64x(1))));
                let v = _mm_or_pd(_mm_and_pd(odd, cs), _mm_andnot_pd(odd, sn));
                let sign = _mm_castsi128_pd(_mm_slli_epi64::<62>(_mm_and_si128(q, _mm_set1_epi64x(2))));
                _mm_xor_pd(v, sign)
            };
            let q1 = _mm_and_si128(_mm_add_epi64(quadrant, _mm_set1_epi64x(1)), _mm_set1_epi64x(3));
            let (mut so, mut co, mut ro, mut ko, mut qo) = ([0.0; 2], [0.0; 2], [0.0; 2], [0.0; 2], [0u64; 2]);
            _mm_storeu_pd(so.as_mut_ptr(), pick(quadrant));
            _mm_storeu_pd(co.as_mut_ptr(), pick(q1));
            _mm_storeu_pd(ro.as_mut_ptr(), rh);
            _mm_storeu_pd(ko.as_mut_ptr(), k);
            _mm_storeu_si128(qo.as_mut_ptr().cast(), quadrant);
            let okm = _mm_movemask_pd(ok);
            let red = |i: usize| Reduction { r: ro[i], k: ko[i], quadrant: qo[i], ok: okm >> i & 1 == 1 };
            (so, co, [red(0), red(1)])
        }
    }
}

/// sin(rh + rl) for |rh| <= 0.79: Taylor to r^17, coefficients 1/n! correctly rounded.
#[inline(always)]
pub(super) fn sin_poly(rh: f64, rl: f64) -> f64 {
    const S: [f64; 8] = SIN_COEFFS;
    // Estrin's scheme: a third of Horner's dependency chain (the kernel is latency-bound)
    let z = rh * rh;
    let (z2, z4) = (z * z, z * z * (z * z));
    let ps = (S[0] + z * S[1]) + z2 * (S[2] + z * S[3]) + z4 * ((S[4] + z * S[5]) + z2 * (S[6] + z * S[7]));
    rh + (rh * z * ps + rl * (1.0 - 0.5 * z))
}

/// cos(rh + rl) for |rh| <= 0.79: Taylor to r^16.
#[inline(always)]
pub(super) fn cos_poly(rh: f64, rl: f64) -> f64 {
    const C: [f64; 7] = COS_COEFFS;
    let z = rh * rh;
    let (z2, z4) = (z * z, z * z * (z * z));
    let pc = (C[0] + z * C[1]) + z2 * (C[2] + z * C[3]) + z4 * ((C[4] + z * C[5]) + z2 * C[6]);
    1.0 + ((-0.5 * z + z2 * pc) - rl * rh)
}

/// Range of a 2 pi-periodic function with maxima at `pmax + 2k pi`, minima at `pmin + 2k pi`
/// and monotone between them, valued in [-1, 1].
#[inline(always)]
pub(super) fn periodic_range(x: Interval, f: fn(f64) -> f64, which: Trig, pmax: f64, pmin: f64) -> Interval {
    let (a, b) = (x.lo, x.hi);
    if !periodic_regular(a, b) {
        return Interval { lo: -1.0, hi: 1.0 };
    }
    let (fa, fb) = at_ends(a, b, |x| sin_cos_point(x, which).unwrap_or_else(|| f(x)));
    periodic_finish(a, b, fa, fb, pmax, pmin)
}

/// Whether [`periodic_range`] bounds `[a, b]` from its end values (else it gives `[-1, 1]`).
#[inline(always)]
pub(super) fn periodic_regular(a: f64, b: f64) -> bool {
    a.is_finite() && b.is_finite() && b - a < TAU && a.abs().max(b.abs()) <= TRIG_MAX_ARG
}

/// The range of sin / cos on `[a, b]` from the values `fa`, `fb` at its ends: widened outward,
/// or +-1 where an extremum (phase `pmax` / `pmin`) may lie inside.
#[inline(always)]
pub(super) fn periodic_finish(a: f64, b: f64, fa: f64, fb: f64, pmax: f64, pmin: f64) -> Interval {
    finish_with(fa, fb, may_contain_critical(a, b, pmin, TAU), may_contain_critical(a, b, pmax, TAU))
}

/// [`periodic_finish`] with the answers of its extremum tests.
#[inline(always)]
pub(super) fn finish_with(fa: f64, fb: f64, has_min: bool, has_max: bool) -> Interval {
    let lo = if has_min { -1.0 } else { dn_k(fa.min(fb), ELEM_ULPS) };
    let hi = if has_max { 1.0 } else { up_k(fa.max(fb), ELEM_ULPS) };
    Interval { lo: lo.max(-1.0), hi: hi.min(1.0) }
}

