//! Interval ops on rows of lanes (one problem per lane, the lower and the upper ends in separate
//! slices): bit for bit the [`Interval`] methods lane by lane, written without branches so that
//! the compiler vectorizes the loops. The lock-step batch engine ([`crate::tape::Tape::eval_lanes`])
//! runs on these; ops without a row form go through [`rows::map1`] / [`rows::map2`].

use super::sincos::{extrema_branch_free, sin_and_cos_reduced, sin_cos_point, Trig};
use super::{dn, dn_k, fmax, fmin, mul0, up, Interval, ELEM_ULPS, FRAC_PI_2, PI, TAU, TRIG_MAX_ARG};

/// Lower and upper ends of one row.
#[derive(Clone, Copy)]
pub struct Row<'a> {
    pub lo: &'a [f64],
    pub hi: &'a [f64],
}
pub struct RowMut<'a> {
    pub lo: &'a mut [f64],
    pub hi: &'a mut [f64],
}

#[inline(always)]
pub fn hull(a: &[f64], b: &[f64], o: RowMut) {
    for (((l, h), &x), &y) in o.lo.iter_mut().zip(o.hi.iter_mut()).zip(a).zip(b) {
        // Interval::hull_of
        let le = x <= y;
        *l = if le { x } else { y };
        *h = if le { y } else { x };
    }
}
/// `o[s] = f(a[s], b[s])`: one end of a row from one end of each operand row.
#[inline(always)]
fn each(o: &mut [f64], a: &[f64], b: &[f64], f: impl Fn(f64, f64) -> f64) {
    for (o, (&x, &y)) in o.iter_mut().zip(a.iter().zip(b)) {
        *o = f(x, y);
    }
}
#[inline(always)]
pub fn add(a: Row, b: Row, o: RowMut) {
    each(o.lo, a.lo, b.lo, |x, y| dn(x + y));
    each(o.hi, a.hi, b.hi, |x, y| up(x + y));
}
#[inline(always)]
pub fn sub(a: Row, b: Row, o: RowMut) {
    each(o.lo, a.lo, b.hi, |x, y| dn(x - y));
    each(o.hi, a.hi, b.lo, |x, y| up(x - y));
}
#[inline(always)]
pub fn neg(a: Row, o: RowMut) {
    each(o.lo, a.hi, a.hi, |y, _| -y);
    each(o.hi, a.lo, a.lo, |x, _| -x);
}
#[inline(always)]
pub fn min(a: Row, b: Row, o: RowMut) {
    each(o.lo, a.lo, b.lo, fmin);
    each(o.hi, a.hi, b.hi, fmin);
}
#[inline(always)]
pub fn max(a: Row, b: Row, o: RowMut) {
    each(o.lo, a.lo, b.lo, fmax);
    each(o.hi, a.hi, b.hi, fmax);
}
/// [`Interval::mul`] without its sign-case branches: the four products always, which give
/// the same bits (in its point cases two of them coincide; when both factors are >= 0 the
/// least product is `lo * lo` and its rounded-down value is clamped at 0 as there).
#[inline(always)]
pub fn mul(x: Row, y: Row, o: RowMut) {
    let n = o.lo.len();
    let (xl, xh, yl, yh) = (&x.lo[..n], &x.hi[..n], &y.lo[..n], &y.hi[..n]);
    for s in 0..n {
        let (a, b, c, d) = (xl[s], xh[s], yl[s], yh[s]);
        let (p1, p2, p3, p4) = (mul0(a, c), mul0(a, d), mul0(b, c), mul0(b, d));
        let lo = dn(fmin(fmin(p1, p2), fmin(p3, p4)));
        o.lo[s] = if a >= 0.0 && c >= 0.0 { lo.max(0.0) } else { lo };
        o.hi[s] = up(fmax(fmax(p1, p2), fmax(p3, p4)));
    }
}
/// Any op, lane by lane through its [`Interval`] method.
#[inline(always)]
pub fn map1(a: Row, o: RowMut, f: impl Fn(Interval) -> Interval) {
    for s in 0..o.lo.len() {
        let r = f(Interval { lo: a.lo[s], hi: a.hi[s] });
        o.lo[s] = r.lo;
        o.hi[s] = r.hi;
    }
}
#[inline(always)]
pub fn map2(a: Row, b: Row, o: RowMut, f: impl Fn(Interval, Interval) -> Interval) {
    for s in 0..o.lo.len() {
        let r = f(Interval { lo: a.lo[s], hi: a.hi[s] }, Interval { lo: b.lo[s], hi: b.hi[s] });
        o.lo[s] = r.lo;
        o.hi[s] = r.hi;
    }
}

/// Lanes handled per block of the trigonometric rows (stack scratch).
const BLOCK: usize = 64;

/// [`Interval::sin`] and / or [`Interval::cos`] of a row (the outputs wanted), from one
/// argument reduction per end: the kernel vectorized ([`super::sin_and_cos_reduced`]), libm lane by
/// lane where the kernel does not apply, the critical-point tests and the outward widening
/// vectorized, the rare widening outside the bit-arithmetic range of `dn_k` redone by `dn_k`.
#[inline(always)]
pub fn sin_cos(a: Row, mut sin: Option<RowMut>, mut cos: Option<RowMut>) {
    let n = a.lo.len();
    let mut start = 0;
    while start < n {
        let m = BLOCK.min(n - start);
        let (al, ah) = (&a.lo[start..start + m], &a.hi[start..start + m]);
        let mut f = [[0.0f64; BLOCK]; 4]; // sin a, sin b, cos a, cos b
        // the extremum tests from the reductions (sin min, sin max, cos min, cos max), for
        // the whole block unless a lane is too near a multiple of pi/2 (then `critical`)
        let mut ext = [[false; BLOCK]; 4];
        let (mut libm, mut near) = (false, false);
        for s in 0..m {
            let (sa, ca, ra) = sin_and_cos_reduced(al[s]);
            let (sb, cb, rb) = sin_and_cos_reduced(ah[s]);
            (f[0][s], f[1][s], f[2][s], f[3][s]) = (sa, sb, ca, cb);
            libm |= !(ra.ok & rb.ok);
            let (e, known) = extrema_branch_free(al[s], ah[s], ra, rb);
            (ext[0][s], ext[1][s], ext[2][s], ext[3][s]) = (e[0], e[1], e[2], e[3]);
            near |= !known;
        }
        if libm {
            // the ends the kernel does not take, as in `periodic_range`
            for s in 0..m {
                if regular(al[s], ah[s]) {
                    let end = |x: f64, which: Trig, g: fn(f64) -> f64| sin_cos_point(x, which).unwrap_or_else(|| g(x));
                    f[0][s] = end(al[s], Trig::Sin, f64::sin);
                    f[1][s] = end(ah[s], Trig::Sin, f64::sin);
                    f[2][s] = end(al[s], Trig::Cos, f64::cos);
                    f[3][s] = end(ah[s], Trig::Cos, f64::cos);
                }
            }
        }
        let [fsa, fsb, fca, fcb] = &f;
        let known = |i: usize, j: usize| (!near).then_some((&ext[i][..m], &ext[j][..m]));
        if let Some(o) = sin.as_mut() {
            finish(al, ah, fsa, fsb, &mut o.lo[start..start + m], &mut o.hi[start..start + m], FRAC_PI_2, -FRAC_PI_2, known(0, 1));
        }
        if let Some(o) = cos.as_mut() {
            finish(al, ah, fca, fcb, &mut o.lo[start..start + m], &mut o.hi[start..start + m], 0.0, PI, known(2, 3));
        }
        start += m;
    }
}
#[inline(always)]
fn regular(x: f64, y: f64) -> bool {
    x.is_finite() && y.is_finite() && y - x < TAU && x.abs().max(y.abs()) <= TRIG_MAX_ARG
}
/// The end of [`super::periodic_range`] from the function values `fa`, `fb` at the ends.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn finish(
    al: &[f64],
    ah: &[f64],
    fa: &[f64],
    fb: &[f64],
    ol: &mut [f64],
    oh: &mut [f64],
    pmax: f64,
    pmin: f64,
    known: Option<(&[bool], &[bool])>,
) {
    let m = ol.len();
    // one vectorized pass, with the extremum answers given or from `critical`
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn pass(al: &[f64], ah: &[f64], fa: &[f64], fb: &[f64], ol: &mut [f64], oh: &mut [f64], has_min: impl Fn(usize) -> bool, has_max: impl Fn(usize) -> bool) -> bool {
        let mut slow = false;
        for s in 0..ol.len() {
            let (x, y) = (al[s], ah[s]);
            let (mn, mx) = (fa[s].min(fb[s]), fa[s].max(fb[s]));
            let lo = if has_min(s) { -1.0 } else { dn_bits(mn) };
            let hi = if has_max(s) { 1.0 } else { -dn_bits(-mx) };
            let ok = regular(x, y);
            ol[s] = if ok { lo.max(-1.0) } else { -1.0 };
            oh[s] = if ok { hi.min(1.0) } else { 1.0 };
            slow |= !(in_bits_range(mn) && in_bits_range(mx));
        }
        slow
    }
    let slow = match known {
        Some((emin, emax)) => pass(al, ah, fa, fb, ol, oh, |s| emin[s], |s| emax[s]),
        None => pass(al, ah, fa, fb, ol, oh, |s| critical(al[s], ah[s], pmin), |s| critical(al[s], ah[s], pmax)),
    };
    if slow {
        for s in 0..m {
            let (x, y) = (al[s], ah[s]);
            if regular(x, y) {
                let (mn, mx) = (fa[s].min(fb[s]), fa[s].max(fb[s]));
                if !in_bits_range(mn) && !critical(x, y, pmin) {
                    ol[s] = dn_k(mn, ELEM_ULPS).max(-1.0);
                }
                if !in_bits_range(mx) && !critical(x, y, pmax) {
                    oh[s] = (-dn_k(-mx, ELEM_ULPS)).min(1.0);
                }
            }
        }
    }
}
#[inline(always)]
fn in_bits_range(x: f64) -> bool {
    let a = x.abs();
    a > 1e-300 && a < 1e300
}
/// `dn_k(x, ELEM_ULPS)` where [`in_bits_range`] holds (garbage elsewhere, fixed up after).
#[inline(always)]
fn dn_bits(x: f64) -> f64 {
    let b = x.to_bits();
    let k = ELEM_ULPS as u64;
    f64::from_bits(if x > 0.0 { b.wrapping_sub(k) } else { b.wrapping_add(k) })
}
/// [`super::may_contain_critical`] with period 2 pi, unrolled; `ceil` (one instruction where
/// the lanes run) gives the candidates `fast_ceil` gives (they differ only in the sign of a
/// zero, which `k0 + dk` drops).
#[inline(always)]
fn critical(a: f64, b: f64, phase: f64) -> bool {
    let k0 = ((a - phase) * (1.0 / TAU)).ceil();
    let hit = |dk: f64| {
        let c = phase + (k0 + dk) * TAU;
        let tol = 1e-14 * c.abs().max(1.0);
        c >= a - tol && c <= b + tol
    };
    hit(-1.0) | hit(0.0) | hit(1.0)
}
