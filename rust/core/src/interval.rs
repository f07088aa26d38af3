//! Closed real intervals `[lo, hi]` with sound outward rounding.
//!
//! Every operation returns an interval that contains the exact image of its arguments:
//!
//! * `+ - * /`, `sqr` and `sqrt`: the rounded-to-nearest result is moved outward by one to two
//!   ulps (`x -/+ (|x| 2^-52 + 2^-1074)`, branch-free). IEEE 754 guarantees the nearest result is
//!   within half an ulp, so this is sound. Integer powers round each product in the needed
//!   direction exactly (fused multiply-add residual).
//! * `exp log sin cos tan atan tanh` and real powers call the platform libm, which is accurate to
//!   about one ulp but not correctly rounded; their results are widened by [`ELEM_ULPS`] ulps.
//! * `neg abs min max` are exact.
//!
//! Domain edges are documented per function and are always sound: the part of an argument outside
//! the real domain is ignored (`sqrt([-1, 4]) = [0, 2]`, `log([0, 1]) = [-inf, 0]`); an argument
//! wholly outside the domain, or a division by `[0, 0]`, yields [`Interval::ENTIRE`] ("no
//! information"), which integrators report as an unbounded tube rather than returning garbage.
//! Infinite endpoints are allowed (`[-inf, 3]`), NaN endpoints and `lo > hi` are not.

use std::f64::consts::{FRAC_PI_2, PI, TAU};
use std::fmt;

/// Ulps by which results of libm elementary functions are widened outward (glibc documents at most
/// 1-2 ulps of error for these functions on x86_64 and aarch64; we take twice that).
pub const ELEM_ULPS: u32 = 4;

/// Beyond this magnitude sin/cos/tan return their full range: the float nearest a multiple of
/// pi/2 is then too far from it for the critical-point test to stay tight.
pub const TRIG_MAX_ARG: f64 = 1.0e9;

/// A closed interval `[lo, hi]` with `lo <= hi`, neither NaN.
#[derive(Clone, Copy, PartialEq, Debug)]
pub struct Interval {
    pub lo: f64,
    pub hi: f64,
}

/// Why an interval could not be built.
#[derive(Clone, Copy, PartialEq, Debug)]
pub enum IntervalError {
    Nan,
    Reversed { lo: f64, hi: f64 },
    Empty { lo: f64, hi: f64 },
}

impl fmt::Display for IntervalError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            IntervalError::Nan => write!(f, "interval endpoint is NaN"),
            IntervalError::Reversed { lo, hi } => {
                write!(f, "invalid interval: lower end {lo} is above upper end {hi}")
            }
            IntervalError::Empty { lo, hi } => {
                write!(f, "invalid interval [{lo}, {hi}]: contains no real number")
            }
        }
    }
}

impl std::error::Error for IntervalError {}

/// `|x| * 2^-52 + 2^-1074` is at least one ulp of x, so `x - step(x)` rounds to at most
/// `next_down(x)` (and `x + step(x)` to at least `next_up(x)`), at most two ulps away: branch-free
/// outward rounding, several times cheaper than `next_down` / `next_up` on mixed signs.
#[inline(always)]
fn step(x: f64) -> f64 {
    x.abs() * f64::EPSILON + f64::from_bits(1)
}
#[inline(always)]
fn dn(x: f64) -> f64 {
    let r = x - step(x);
    // inf - inf: a lower end that overflowed to +inf is bounded below by MAX
    if r.is_nan() { f64::MAX } else { r }
}
#[inline(always)]
fn up(x: f64) -> f64 {
    let r = x + step(x);
    if r.is_nan() { -f64::MAX } else { r }
}
/// Single ends of the endpoint-separable ops (one end of the result from one end of each
/// operand), bit for bit the corresponding end of the full [`Interval`] op. Used where only one end
/// of a face's value is needed (face programs of monotone structure).
pub(crate) mod ends {
    use super::{dn, fmax, fmin, mul0, up};
    #[inline(always)]
    pub fn add_lo(a: f64, b: f64) -> f64 {
        dn(a + b)
    }
    #[inline(always)]
    pub fn add_hi(a: f64, b: f64) -> f64 {
        up(a + b)
    }
    /// `a` the lower end of the minuend, `b` the upper end of the subtrahend.
    #[inline(always)]
    pub fn sub_lo(a: f64, b: f64) -> f64 {
        dn(a - b)
    }
    #[inline(always)]
    pub fn sub_hi(a: f64, b: f64) -> f64 {
        up(a - b)
    }
    #[inline(always)]
    pub fn min(a: f64, b: f64) -> f64 {
        fmin(a, b)
    }
    #[inline(always)]
    pub fn max(a: f64, b: f64) -> f64 {
        fmax(a, b)
    }
    /// Lower end of `k * o` for the point `k`: `o`'s lower end if `k >= 0`, its upper end if not.
    #[inline(always)]
    pub fn mul_k_lo(k: f64, o: f64) -> f64 {
        if k >= 0.0 && o >= 0.0 {
            dn(mul0(k, o)).max(0.0)
        } else {
            dn(mul0(k, o))
        }
    }
    /// Upper end of `k * o`: `o`'s upper end if `k >= 0`, its lower end if not.
    #[inline(always)]
    pub fn mul_k_hi(k: f64, o: f64) -> f64 {
        up(mul0(k, o))
    }
}

/// `k` ulps down (`k` times `next_down`), by integer arithmetic on the bits in the common range.
#[inline]
fn dn_k(x: f64, k: u32) -> f64 {
    let a = x.abs();
    if a > 1e-300 && a < 1e300 {
        let b = x.to_bits();
        return f64::from_bits(if x > 0.0 { b - k as u64 } else { b + k as u64 });
    }
    let mut y = x;
    for _ in 0..k {
        y = y.next_down();
    }
    y
}
/// `k` ulps up (`k` times `next_up`).
#[inline]
fn up_k(x: f64, k: u32) -> f64 {
    -dn_k(-x, k)
}
/// `ceil` without the libm call baseline x86-64 makes (no SSE4.1 `roundsd`); for |x| < 2^62.
#[inline(always)]
fn fast_ceil(x: f64) -> f64 {
    let t = x as i64 as f64;
    if t < x {
        t + 1.0
    } else {
        t
    }
}
/// `f` at both ends, once for a point (an input held over a step is one; -0 == +0 is harmless
/// here: the outward widening maps both zeros to the same ends).
#[inline(always)]
fn at_ends(a: f64, b: f64, f: impl Fn(f64) -> f64) -> (f64, f64) {
    let fa = f(a);
    (fa, if b == a { fa } else { f(b) })
}
/// Minimum / maximum by compare-and-select: intervals hold no NaN, so the NaN rules of
/// `f64::min` (several instructions) are not needed.
#[inline(always)]
fn fmin(a: f64, b: f64) -> f64 {
    if a < b {
        a
    } else {
        b
    }
}
#[inline(always)]
fn fmax(a: f64, b: f64) -> f64 {
    if a > b {
        a
    } else {
        b
    }
}

/// Product with the interval convention `0 * inf = 0` (an infinite endpoint is a bound, not a value).
#[inline(always)]
fn mul0(a: f64, b: f64) -> f64 {
    let p = a * b;
    if p.is_nan() {
        0.0
    } else {
        p
    }
}

/// Does `[a, b]` possibly contain `phase + k * period` for an integer k? Errs towards "yes" within
/// the rounding error of the computed critical point, which keeps the result sound; where it errs,
/// the function is within ~tol^2 of its extremum, far below an ulp, so tightness is kept.
#[inline]
fn may_contain_critical(a: f64, b: f64, phase: f64, period: f64) -> bool {
    let k0 = fast_ceil((a - phase) * (1.0 / period));
    for dk in [-1.0, 0.0, 1.0] {
        let c = phase + (k0 + dk) * period;
        let tol = 1e-14 * c.abs().max(1.0);
        if c >= a - tol && c <= b + tol {
            return true;
        }
    }
    false
}

/// Interval ops on rows of lanes (one problem per lane, the lower and the upper ends in separate
/// slices): bit for bit the [`Interval`] methods lane by lane, written without branches so that
/// the compiler vectorizes the loops. The lock-step batch engine ([`crate::tape::Tape::eval_lanes`])
/// runs on these; ops without a row form go through [`rows::map1`] / [`rows::map2`].
pub(crate) mod rows {
    use super::{dn, dn_k, extrema_branch_free, fmax, sin_and_cos_reduced, sin_cos_point, Trig, FRAC_PI_2, PI, fmin, mul0, up, Interval, ELEM_ULPS, TAU, TRIG_MAX_ARG};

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
}

impl Interval {
    /// The whole real line: "no information".
    pub const ENTIRE: Interval = Interval { lo: f64::NEG_INFINITY, hi: f64::INFINITY };

    /// A validated interval.
    pub fn new(lo: f64, hi: f64) -> Result<Interval, IntervalError> {
        if lo.is_nan() || hi.is_nan() {
            Err(IntervalError::Nan)
        } else if lo > hi {
            Err(IntervalError::Reversed { lo, hi })
        } else if lo == f64::INFINITY || hi == f64::NEG_INFINITY {
            Err(IntervalError::Empty { lo, hi })
        } else {
            Ok(Interval { lo, hi })
        }
    }

    /// The degenerate interval `[x, x]`.
    #[inline(always)]
    pub const fn point(x: f64) -> Interval {
        Interval { lo: x, hi: x }
    }

    /// The smallest interval containing `a` and `b` in either order (NaN-free inputs assumed).
    #[inline(always)]
    pub fn hull_of(a: f64, b: f64) -> Interval {
        if a <= b {
            Interval { lo: a, hi: b }
        } else {
            Interval { lo: b, hi: a }
        }
    }

    #[inline]
    pub fn is_valid(&self) -> bool {
        Interval::new(self.lo, self.hi).is_ok()
    }
    #[inline]
    pub fn width(&self) -> f64 {
        self.hi - self.lo
    }
    #[inline]
    pub fn mid(&self) -> f64 {
        0.5 * (self.lo + self.hi)
    }
    #[inline]
    pub fn contains(&self, x: f64) -> bool {
        self.lo <= x && x <= self.hi
    }
    #[inline]
    pub fn contains_interval(&self, o: &Interval) -> bool {
        self.lo <= o.lo && o.hi <= self.hi
    }
    #[inline]
    pub fn is_finite(&self) -> bool {
        self.lo.is_finite() && self.hi.is_finite()
    }
    #[inline]
    pub fn hull(self, o: Interval) -> Interval {
        Interval { lo: self.lo.min(o.lo), hi: self.hi.max(o.hi) }
    }

    // ---------------------------------------------------------------- arithmetic

    #[inline(always)]
    pub fn add(self, o: Interval) -> Interval {
        Interval { lo: dn(self.lo + o.lo), hi: up(self.hi + o.hi) }
    }

    #[inline(always)]
    pub fn sub(self, o: Interval) -> Interval {
        Interval { lo: dn(self.lo - o.hi), hi: up(self.hi - o.lo) }
    }

    #[inline(always)]
    pub fn neg(self) -> Interval {
        Interval { lo: -self.hi, hi: -self.lo }
    }

    #[inline(always)]
    pub fn mul(self, o: Interval) -> Interval {
        let (a, b, c, d) = (self.lo, self.hi, o.lo, o.hi);
        // Sign cases keep the common all-positive / point cases to two products.
        if a >= 0.0 && c >= 0.0 {
            return Interval { lo: dn(mul0(a, c)).max(0.0), hi: up(mul0(b, d)) };
        }
        // a point factor (a constant, a zero-order-hold input) needs two products, not four
        if a == b {
            let (p, q) = (mul0(a, c), mul0(a, d));
            return Interval { lo: dn(fmin(p, q)), hi: up(fmax(p, q)) };
        }
        if c == d {
            let (p, q) = (mul0(a, c), mul0(b, c));
            return Interval { lo: dn(fmin(p, q)), hi: up(fmax(p, q)) };
        }
        let p1 = mul0(a, c);
        let p2 = mul0(a, d);
        let p3 = mul0(b, c);
        let p4 = mul0(b, d);
        Interval { lo: dn(fmin(fmin(p1, p2), fmin(p3, p4))), hi: up(fmax(fmax(p1, p2), fmax(p3, p4))) }
    }

    /// `1 / self`. An argument with 0 as an endpoint maps to a half-infinite interval
    /// (`1/[0, 2] = [0.5, inf]`); one with 0 inside, or `[0, 0]`, maps to [`Interval::ENTIRE`].
    #[inline]
    pub fn recip(self) -> Interval {
        let (a, b) = (self.lo, self.hi);
        if a > 0.0 || b < 0.0 {
            Interval { lo: dn(1.0 / b), hi: up(1.0 / a) }
        } else if a == 0.0 && b > 0.0 {
            Interval { lo: dn(1.0 / b), hi: f64::INFINITY }
        } else if b == 0.0 && a < 0.0 {
            Interval { lo: f64::NEG_INFINITY, hi: up(1.0 / a) }
        } else {
            Interval::ENTIRE
        }
    }

    /// `self / o`: the hull of `{x / y : x in self, y in o, y != 0}`. When `o` contains 0 the
    /// result may be half-infinite or [`Interval::ENTIRE`]; `o = [0, 0]` gives ENTIRE.
    #[inline]
    pub fn div(self, o: Interval) -> Interval {
        let (a, b, c, d) = (self.lo, self.hi, o.lo, o.hi);
        if c > 0.0 || d < 0.0 {
            if !(self.is_finite() && o.is_finite()) {
                return self.mul(o.recip());
            }
            let q1 = a / c;
            let q2 = a / d;
            let q3 = b / c;
            let q4 = b / d;
            return Interval { lo: dn(q1.min(q2).min(q3.min(q4))), hi: up(q1.max(q2).max(q3.max(q4))) };
        }
        // o contains 0.
        if (c == 0.0 && d == 0.0) || (a <= 0.0 && b >= 0.0) {
            return Interval::ENTIRE;
        }
        if c == 0.0 {
            // o = [0, d], d > 0
            if a > 0.0 {
                Interval { lo: dn(a / d), hi: f64::INFINITY }
            } else {
                Interval { lo: f64::NEG_INFINITY, hi: up(b / d) }
            }
        } else if d == 0.0 {
            // o = [c, 0], c < 0
            if a > 0.0 {
                Interval { lo: f64::NEG_INFINITY, hi: up(a / c) }
            } else {
                Interval { lo: dn(b / c), hi: f64::INFINITY }
            }
        } else {
            Interval::ENTIRE
        }
    }

    /// `x^2`, tight across 0.
    #[inline]
    pub fn sqr(self) -> Interval {
        let (a, b) = (self.lo, self.hi);
        if a >= 0.0 {
            Interval { lo: dn(a * a).max(0.0), hi: up(b * b) }
        } else if b <= 0.0 {
            Interval { lo: dn(b * b).max(0.0), hi: up(a * a) }
        } else {
            Interval { lo: 0.0, hi: up(a.abs().max(b) * a.abs().max(b)) }
        }
    }

    /// `x^n` for an integer n, tight (up to rounding) across 0 for even n. Negative n is
    /// `1 / x^|n|` with [`Interval::recip`]'s conventions at 0. `x^0 = [1, 1]`.
    pub fn powi(self, n: i32) -> Interval {
        match n {
            0 => Interval::point(1.0),
            1 => self,
            2 => self.sqr(),
            n if n < 0 => self.powi(-n).recip(),
            n => {
                let n = n as u32;
                let (a, b) = (self.lo, self.hi);
                if n % 2 == 0 {
                    if a >= 0.0 {
                        Interval { lo: pow_dn(a, n), hi: pow_up(b, n) }
                    } else if b <= 0.0 {
                        Interval { lo: pow_dn(-b, n), hi: pow_up(-a, n) }
                    } else {
                        Interval { lo: 0.0, hi: pow_up((-a).max(b), n) }
                    }
                } else {
                    // odd powers are increasing; x^n = -(|x|^n) for x < 0
                    let lo = if a >= 0.0 { pow_dn(a, n) } else { -pow_up(-a, n) };
                    let hi = if b >= 0.0 { pow_up(b, n) } else { -pow_dn(-b, n) };
                    Interval { lo, hi }
                }
            }
        }
    }

    /// `x^p` for a real (non-integer) exponent, defined for `x >= 0`; the part of the argument
    /// below 0 is ignored, an argument wholly below 0 gives [`Interval::ENTIRE`]. For `p < 0`,
    /// `0^p = inf`.
    pub fn powf(self, p: f64) -> Interval {
        if p == p.trunc() && p.abs() < i32::MAX as f64 {
            return self.powi(p as i32);
        }
        if self.hi < 0.0 {
            return Interval::ENTIRE;
        }
        let a = self.lo.max(0.0);
        let b = self.hi;
        let (fa, fb) = at_ends(a, b, |x| x.powf(p));
        if p > 0.0 {
            Interval { lo: dn_k(fa, ELEM_ULPS).max(0.0), hi: up_k(fb, ELEM_ULPS) }
        } else {
            Interval { lo: dn_k(fb, ELEM_ULPS).max(0.0), hi: up_k(fa, ELEM_ULPS) }
        }
    }

    /// Square root; the part of the argument below 0 is ignored (`sqrt([-1, 4]) = [0, 2]`), an
    /// argument wholly below 0 gives [`Interval::ENTIRE`].
    #[inline]
    pub fn sqrt(self) -> Interval {
        if self.hi < 0.0 {
            return Interval::ENTIRE;
        }
        let a = self.lo.max(0.0);
        Interval { lo: dn(a.sqrt()).max(0.0), hi: up(self.hi.sqrt()) }
    }

    #[inline]
    pub fn exp(self) -> Interval {
        let (fa, fb) = at_ends(self.lo, self.hi, f64::exp);
        Interval { lo: dn_k(fa, ELEM_ULPS).max(0.0), hi: up_k(fb, ELEM_ULPS) }
    }

    /// Natural logarithm; an argument reaching 0 or below has lower end `-inf`
    /// (`log([0, 1]) = [-inf, 0]`), an argument wholly below 0 gives [`Interval::ENTIRE`].
    #[inline]
    pub fn log(self) -> Interval {
        if self.hi < 0.0 {
            return Interval::ENTIRE;
        }
        let lo = if self.lo > 0.0 { dn_k(self.lo.ln(), ELEM_ULPS) } else { f64::NEG_INFINITY };
        let hi = up_k(self.hi.ln(), ELEM_ULPS);
        Interval { lo, hi: hi.max(lo) }
    }

    /// Sine: the endpoint values, widened, plus +-1 wherever a maximum (pi/2 + 2k pi) or minimum
    /// (-pi/2 + 2k pi) may lie inside the argument.
    #[inline]
    pub fn sin(self) -> Interval {
        periodic_range(self, f64::sin, Trig::Sin, FRAC_PI_2, -FRAC_PI_2)
    }

    /// Cosine: as [`Interval::sin`] with maxima at 2k pi and minima at pi + 2k pi.
    #[inline]
    pub fn cos(self) -> Interval {
        periodic_range(self, f64::cos, Trig::Cos, 0.0, PI)
    }

    /// `(self.sin(), self.cos())`, bit for bit, from one argument reduction per end (a model's
    /// `sin(a)` and `cos(a)` are paired by the tape). Inlined, so that it is compiled for the
    /// integrator's instruction set (see [`crate::simd`]).
    #[inline(always)]
    pub fn sin_cos(self) -> (Interval, Interval) {
        let (a, b) = (self.lo, self.hi);
        if !periodic_regular(a, b) {
            let whole = Interval { lo: -1.0, hi: 1.0 };
            return (whole, whole);
        }
        // where the kernel does not apply, `sin_cos_point` gives way to libm (as in `sin`, `cos`)
        let ends = |x: f64| match sin_and_cos_reduced(x) {
            (s, c, red) if red.ok => (s, c, red),
            (_, _, red) => (x.sin(), x.cos(), red),
        };
        let ((sa, ca, ra), (sb, cb, rb)) = if b == a {
            let e = ends(a);
            (e, e)
        } else {
            // both ends in one pass
            let (s, c, r) = sin_and_cos_reduced2(a, b);
            let end = |i: usize, x: f64| if r[i].ok { (s[i], c[i], r[i]) } else { (x.sin(), x.cos(), r[i]) };
            (end(0, a), end(1, b))
        };
        match extrema_from_reductions(a, b, ra, rb) {
            Some([smin, smax, cmin, cmax]) => (finish_with(sa, sb, smin, smax), finish_with(ca, cb, cmin, cmax)),
            None => (periodic_finish(a, b, sa, sb, FRAC_PI_2, -FRAC_PI_2), periodic_finish(a, b, ca, cb, 0.0, PI)),
        }
    }

    /// Tangent; an argument that may contain a pole (pi/2 + k pi) gives [`Interval::ENTIRE`].
    #[inline]
    pub fn tan(self) -> Interval {
        let (a, b) = (self.lo, self.hi);
        if !(a.is_finite() && b.is_finite())
            || b - a >= PI
            || a.abs().max(b.abs()) > TRIG_MAX_ARG
            || may_contain_critical(a, b, FRAC_PI_2, PI)
        {
            return Interval::ENTIRE;
        }
        let (fa, fb) = at_ends(a, b, f64::tan);
        Interval { lo: dn_k(fa, ELEM_ULPS), hi: up_k(fb, ELEM_ULPS) }
    }

    #[inline]
    pub fn atan(self) -> Interval {
        let bound = up(FRAC_PI_2); // the float FRAC_PI_2 is just below pi/2
        let (fa, fb) = at_ends(self.lo, self.hi, f64::atan);
        Interval { lo: dn_k(fa, ELEM_ULPS).max(-bound), hi: up_k(fb, ELEM_ULPS).min(bound) }
    }

    #[inline]
    pub fn tanh(self) -> Interval {
        let (fa, fb) = at_ends(self.lo, self.hi, f64::tanh);
        Interval { lo: dn_k(fa, ELEM_ULPS).max(-1.0), hi: up_k(fb, ELEM_ULPS).min(1.0) }
    }

    #[inline]
    pub fn abs(self) -> Interval {
        if self.lo >= 0.0 {
            self
        } else if self.hi <= 0.0 {
            self.neg()
        } else {
            Interval { lo: 0.0, hi: (-self.lo).max(self.hi) }
        }
    }

    #[inline(always)]
    pub fn min(self, o: Interval) -> Interval {
        Interval { lo: fmin(self.lo, o.lo), hi: fmin(self.hi, o.hi) }
    }

    #[inline(always)]
    pub fn max(self, o: Interval) -> Interval {
        Interval { lo: fmax(self.lo, o.lo), hi: fmax(self.hi, o.hi) }
    }
}

/// Which of the two functions [`sin_cos_point`] serves.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub(crate) enum Trig {
    Sin,
    Cos,
}

/// Largest |x| the [`sin_cos_point`] kernel takes (its quadrant count k stays below 2^20).
const KERNEL_MAX_ARG: f64 = 1.0e6;

/// pi / 2 in three parts: `C1` and `C2` with at most 32 significant bits, so `k * C1` and
/// `k * C2` are exact for |k| < 2^20; `C3` the rest rounded to 53 bits (|pi/2 - C1 - C2 - C3|
/// < 2^-122).
const PIO2_1: f64 = f64::from_bits(0x3FF9_21FB_5440_0000); // 0x1.921fb544p+0
const PIO2_2: f64 = f64::from_bits(0x3DD0_B461_1A60_0000); // 0x1.0b4611a6p-34
const PIO2_3: f64 = f64::from_bits(0x3BA3_198A_2E03_7073); // 0x1.3198a2e037073p-69

/// `sin(x)` or `cos(x)` from our own branch-free kernel, with `None` where the kernel does not
/// apply (|x| > 1e6, or x within 2^-20 of a nonzero multiple of pi/2); there the caller uses libm.
///
/// Error bound (the reason it can replace libm under the same [`ELEM_ULPS`] widening):
///
/// * Reduction: `x = k pi/2 + r`, k the nearest integer to `x 2/pi`, `|r| <= pi/4 + 2^-30`.
///   `x - k C1` is exact (both are multiples of 2^-52 when |x| >= 1, of 2^-53 when k = +-1 and
///   |x| < 1; k = 0 leaves x), the next part is an exact two-sum, and `rh + rl` is within 2^-96
///   of r (roundings of `k C3` and of the tail, plus `k 2^-122`): within 2^-76 |rh|, since
///   |rh| >= 2^-20 when k != 0 (exact when k = 0).
/// * Polynomials: Taylor to r^17 (sin) and r^16 (cos) truncate below 2^-62 relative on
///   |r| <= 0.79; their coefficients are 1/n! correctly rounded; P and Q by Estrin's scheme.
/// * sin = `rh + (rh z P(z) + rl (1 - z/2))`: the tail is at most 0.103 |rh| with relative error
///   at most 7 2^-53 (P is dominated by its constant term -1/6, each of its terms carries at most
///   five roundings), plus the final rounding: |error| <= (1 + 0.92 / 0.899) 2^-53 |y|, under
///   2.1 2^-53 |y| (sin r / r >= 0.899 there).
/// * cos = `1 + ((-z/2 + z^2 Q(z)) - rl rh)`: at most 1.2 2^-53 absolute with y >= 0.707, so
///   under 1.7 2^-53 |y|.
///
/// Widening by ELEM_ULPS = 4 ulps moves at least 4 2^-53 |y| (subnormal results: 4 ulps of the
/// subnormal spacing, well above the error of the exact k = 0 path there).
#[inline(always)]
pub(crate) fn sin_cos_point(x: f64, which: Trig) -> Option<f64> {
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
struct Reduction {
    r: f64,
    k: f64,
    quadrant: u64,
    ok: bool,
}

/// `(sin x, cos x)` from one reduction, branch-free, with the reduction (valid where `ok`; see
/// [`sin_cos_point`]).
#[inline(always)]
fn sin_and_cos_reduced(x: f64) -> (f64, f64, Reduction) {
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
fn extrema_from_reductions(a: f64, b: f64, ra: Reduction, rb: Reduction) -> Option<[bool; 4]> {
    let (e, known) = extrema_branch_free(a, b, ra, rb);
    known.then_some(e)
}

/// [`extrema_from_reductions`] without branches (for the lanes): the answers, and whether they
/// hold (garbage where not).
#[inline(always)]
fn extrema_branch_free(a: f64, b: f64, ra: Reduction, rb: Reduction) -> ([bool; 4], bool) {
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
fn reduce_pio2(x: f64) -> (f64, f64, u64, bool) {
    let (rh, rl, quadrant, _, ok) = reduce_pio2_k(x);
    (rh, rl, quadrant, ok)
}
/// [`reduce_pio2`] with k itself (an integer below 2^20 in magnitude where the kernel applies):
/// `(rh, rl, k mod 4, k, whether the kernel applies)`.
#[inline(always)]
fn reduce_pio2_k(x: f64) -> (f64, f64, u64, f64, bool) {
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
const SIN_COEFFS: [f64; 8] = [
    -1.0 / 6.0,
    1.0 / 120.0,
    -1.0 / 5040.0,
    1.0 / 362880.0,
    -1.0 / 39916800.0,
    1.0 / 6227020800.0,
    -1.0 / 1307674368000.0,
    1.0 / 355687428096000.0,
];
const COS_COEFFS: [f64; 7] = [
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
fn sin_and_cos_reduced2(a: f64, b: f64) -> ([f64; 2], [f64; 2], [Reduction; 2]) {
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
mod two_lanes {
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
fn sin_poly(rh: f64, rl: f64) -> f64 {
    const S: [f64; 8] = SIN_COEFFS;
    // Estrin's scheme: a third of Horner's dependency chain (the kernel is latency-bound)
    let z = rh * rh;
    let (z2, z4) = (z * z, z * z * (z * z));
    let ps = (S[0] + z * S[1]) + z2 * (S[2] + z * S[3]) + z4 * ((S[4] + z * S[5]) + z2 * (S[6] + z * S[7]));
    rh + (rh * z * ps + rl * (1.0 - 0.5 * z))
}

/// cos(rh + rl) for |rh| <= 0.79: Taylor to r^16.
#[inline(always)]
fn cos_poly(rh: f64, rl: f64) -> f64 {
    const C: [f64; 7] = COS_COEFFS;
    let z = rh * rh;
    let (z2, z4) = (z * z, z * z * (z * z));
    let pc = (C[0] + z * C[1]) + z2 * (C[2] + z * C[3]) + z4 * ((C[4] + z * C[5]) + z2 * C[6]);
    1.0 + ((-0.5 * z + z2 * pc) - rl * rh)
}

/// Range of a 2 pi-periodic function with maxima at `pmax + 2k pi`, minima at `pmin + 2k pi`
/// and monotone between them, valued in [-1, 1].
#[inline(always)]
fn periodic_range(x: Interval, f: fn(f64) -> f64, which: Trig, pmax: f64, pmin: f64) -> Interval {
    let (a, b) = (x.lo, x.hi);
    if !periodic_regular(a, b) {
        return Interval { lo: -1.0, hi: 1.0 };
    }
    let (fa, fb) = at_ends(a, b, |x| sin_cos_point(x, which).unwrap_or_else(|| f(x)));
    periodic_finish(a, b, fa, fb, pmax, pmin)
}

/// Whether [`periodic_range`] bounds `[a, b]` from its end values (else it gives `[-1, 1]`).
#[inline(always)]
fn periodic_regular(a: f64, b: f64) -> bool {
    a.is_finite() && b.is_finite() && b - a < TAU && a.abs().max(b.abs()) <= TRIG_MAX_ARG
}

/// The range of sin / cos on `[a, b]` from the values `fa`, `fb` at its ends: widened outward,
/// or +-1 where an extremum (phase `pmax` / `pmin`) may lie inside.
#[inline(always)]
fn periodic_finish(a: f64, b: f64, fa: f64, fb: f64, pmax: f64, pmin: f64) -> Interval {
    finish_with(fa, fb, may_contain_critical(a, b, pmin, TAU), may_contain_critical(a, b, pmax, TAU))
}

/// [`periodic_finish`] with the answers of its extremum tests.
#[inline(always)]
fn finish_with(fa: f64, fb: f64, has_min: bool, has_max: bool) -> Interval {
    let lo = if has_min { -1.0 } else { dn_k(fa.min(fb), ELEM_ULPS) };
    let hi = if has_max { 1.0 } else { up_k(fa.max(fb), ELEM_ULPS) };
    Interval { lo: lo.max(-1.0), hi: hi.min(1.0) }
}

/// `x * y` for `x, y >= 0` rounded down (`dir < 0`) or up (`dir > 0`): the fused multiply-add
/// residual tells whether the rounded product is above or below the exact one, so exact products
/// (common in powers of small integers) are not widened and errors do not compound.
#[inline]
fn mul_directed(x: f64, y: f64, dir: i8) -> f64 {
    let p = x * y;
    if !p.is_finite() {
        return if dir < 0 { f64::MAX } else { p };
    }
    // exactly one ulp where needed (not the up-to-two of `dn` / `up`): errors compound in powers
    if p < 1e-290 {
        // near or below the subnormal range the residual itself can round away: widen always
        return if dir < 0 { p.next_down().max(0.0) } else { p.next_up() };
    }
    let r = x.mul_add(y, -p); // exact - rounded
    if dir < 0 && r < 0.0 {
        p.next_down().max(0.0)
    } else if dir > 0 && r > 0.0 {
        p.next_up()
    } else {
        p
    }
}

/// Bound of `x^n` for `x >= 0` by binary powering with directed products.
fn pow_directed(x: f64, n: u32, dir: i8) -> f64 {
    let (mut base, mut e, mut acc) = (x, n, 1.0f64);
    while e > 0 {
        if e & 1 == 1 {
            acc = mul_directed(acc, base, dir);
        }
        e >>= 1;
        if e > 0 {
            base = mul_directed(base, base, dir);
        }
    }
    acc
}

fn pow_dn(x: f64, n: u32) -> f64 {
    pow_directed(x, n, -1)
}

fn pow_up(x: f64, n: u32) -> f64 {
    pow_directed(x, n, 1)
}

impl From<f64> for Interval {
    fn from(x: f64) -> Interval {
        Interval::point(x)
    }
}

impl fmt::Display for Interval {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "[{}, {}]", self.lo, self.hi)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Uniform numbers in [0, 1) from a 64-bit LCG: reproducible test cases without a dependency.
    fn uniform(mut seed: u64) -> impl FnMut() -> f64 {
        move || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    fn iv(a: f64, b: f64) -> Interval {
        Interval::new(a, b).unwrap()
    }

    #[test]
    fn rejects_invalid() {
        assert!(Interval::new(1.0, 0.0).is_err());
        assert!(Interval::new(f64::NAN, 0.0).is_err());
        assert!(Interval::new(f64::INFINITY, f64::INFINITY).is_err());
        assert!(Interval::new(f64::NEG_INFINITY, 0.0).is_ok());
    }

    #[test]
    fn domain_edges() {
        let s = iv(-1.0, 4.0).sqrt();
        assert_eq!(s.lo, 0.0);
        assert!(s.hi >= 2.0 && s.hi <= 2.0f64.next_up());
        let l = iv(0.0, 1.0).log();
        assert_eq!(l.lo, f64::NEG_INFINITY);
        assert!(l.hi >= 0.0 && l.hi < 1e-300 * 1e10);
        assert_eq!(iv(-2.0, -1.0).sqrt(), Interval::ENTIRE);
        assert_eq!(iv(1.0, 2.0).div(iv(0.0, 0.0)), Interval::ENTIRE);
        assert_eq!(iv(1.0, 2.0).div(iv(-1.0, 1.0)), Interval::ENTIRE);
        let h = iv(1.0, 2.0).div(iv(0.0, 4.0));
        assert!(h.lo <= 0.25 && h.hi == f64::INFINITY);
        let h = iv(1.0, 2.0).div(iv(-4.0, 0.0));
        assert!(h.hi >= -0.25 && h.lo == f64::NEG_INFINITY);
    }

    #[test]
    fn even_powers_tight_across_zero() {
        let p = iv(-2.0, 1.0).powi(4);
        assert_eq!(p.lo, 0.0);
        assert!(p.hi >= 16.0 && p.hi < 16.0 + 1e-12);
        let p = iv(-2.0, 1.0).powi(3);
        assert!(p.lo <= -8.0 && p.lo > -8.0 - 1e-12 && p.hi >= 1.0 && p.hi < 1.0 + 1e-12);
        let p = iv(-2.0, -1.0).powi(-2);
        assert!(p.lo <= 0.25 && p.hi >= 1.0);
    }

    #[test]
    fn trig_extrema() {
        let s = iv(0.0, 2.0).sin();
        assert_eq!(s.hi, 1.0);
        assert!(s.lo <= 0.0 && s.lo > -1e-300);
        let c = iv(3.0, 3.5).cos();
        assert_eq!(c.lo, -1.0);
        assert_eq!(iv(-10.0, 10.0).sin(), iv(-1.0, 1.0));
        assert_eq!(iv(1.0, 2.0).tan(), Interval::ENTIRE);
        let t = iv(-1.0, 1.0).tan();
        assert!(t.lo <= (-1.0f64).tan() && t.hi >= 1.0f64.tan());
    }

    #[test]
    fn mul_with_infinities_has_no_nan() {
        let p = iv(0.0, 1.0).mul(Interval::ENTIRE);
        assert_eq!(p, Interval::ENTIRE);
        let p = iv(0.0, 0.0).mul(iv(1.0, f64::INFINITY));
        assert!(p.lo <= 0.0 && p.hi >= 0.0 && !p.lo.is_nan() && !p.hi.is_nan());
    }

    #[test]
    fn outward_rounding_contains_exact() {
        // 0.1 + 0.2 is not representable; the interval must straddle the exact sum.
        let s = Interval::point(0.1).add(Interval::point(0.2));
        assert!(s.lo < s.hi);
        assert!(s.lo <= 0.30000000000000004 && s.hi >= 0.3);
    }

    #[test]
    fn sin_cos_pair_is_sin_and_cos() {
        // bit for bit the separate functions: wide and narrow arguments, points, extrema inside,
        // the libm bands around k pi/2, beyond the kernel's range, unbounded and subnormal ends
        let mut unif = uniform(0x9e37_79b9u64);
        let mut cases = vec![
            Interval::point(0.0), Interval::point(-0.0), Interval { lo: -1e-310, hi: 5e-324 },
            Interval { lo: FRAC_PI_2, hi: FRAC_PI_2 }, Interval { lo: -PI, hi: PI }, Interval { lo: 1e6, hi: 1e6 + 1.0 },
            Interval { lo: 2e7, hi: 2e7 + 0.5 }, Interval::ENTIRE, Interval { lo: 0.0, hi: f64::INFINITY }, Interval { lo: 0.0, hi: TAU },
        ];
        for i in 0..50_000 {
            let a = match i % 3 {
                0 => (unif() - 0.5) * 40.0,
                1 => (unif() * 2e3).round() * FRAC_PI_2 + (unif() - 0.5) * 2f64.powi(-18),
                _ => (unif() - 0.5) * 2e6,
            };
            let w = if i % 5 == 0 { 0.0 } else { unif() * 10f64.powf(unif() * 8.0 - 7.0) };
            cases.push(Interval { lo: a, hi: a + w });
        }
        // ends at and around the margin where the extremum tests come from the reductions
        // (1e-13 max(|x|, 1) from a multiple of pi/2), on both sides, both ends, near 0 and far
        // out, and widths that end near the next multiples
        let mults = [0.0, 1.0, -1.0, 2.0, 3.0, -4.0, 7.0, 1e3, -1e3, 6.3e5, -6.3e5];
        let offs = [0.0, 0.001, 0.05, 0.11, 0.3, 0.9, 0.99, 1.0, 1.01, 1.1, 2.0, 10.0, 100.0, 1e4, 1e6, 1e8];
        for &j in &mults {
            let m = j * FRAC_PI_2;
            let d = 1e-13 * m.abs().max(1.0);
            for &o in &offs {
                for sgn in [-1.0, 1.0] {
                    let x = m + sgn * o * d;
                    for &w in &[0.0, d, 0.5 * d, 2.0 * d, 1e-3, 1.0, FRAC_PI_2, FRAC_PI_2 - d, FRAC_PI_2 + d, PI, PI - o * d, 4.71238898038469, TAU - 1e-9] {
                        cases.push(Interval { lo: x, hi: x + w });
                        cases.push(Interval { lo: x - w, hi: x });
                    }
                }
            }
        }
        for _ in 0..100_000 {
            let j = ((unif() - 0.5) * 4e5).round();
            let m = j * FRAC_PI_2;
            let d = 1e-13 * m.abs().max(1.0);
            let x = m + (unif() - 0.5) * d * 10f64.powf(unif() * 4.0);
            let w = match (unif() * 4.0) as u32 {
                0 => unif() * d * 4.0,
                1 => FRAC_PI_2 * (unif() * 4.0).floor() + (unif() - 0.5) * d * 4.0,
                _ => unif() * 6.0,
            };
            cases.push(Interval { lo: x, hi: x + w.max(0.0) });
        }
        for x in cases {
            let (s, c) = x.sin_cos();
            let (s1, c1) = (x.sin(), x.cos());
            assert!(s.lo.to_bits() == s1.lo.to_bits() && s.hi.to_bits() == s1.hi.to_bits(), "sin {x:?}: {s:?} vs {s1:?}");
            assert!(c.lo.to_bits() == c1.lo.to_bits() && c.hi.to_bits() == c1.hi.to_bits(), "cos {x:?}: {c:?} vs {c1:?}");
        }
    }

    #[test]
    fn row_products_are_interval_products() {
        // rows of points (either factor, both, signed zeros, infinite ends) and of intervals of
        // every sign pattern, lane by lane bit for bit `Interval::mul`
        let mut unif = uniform(0xabcd_ef01u64);
        let specials = [0.0, -0.0, 1.0, -2.5, f64::INFINITY, f64::NEG_INFINITY, 1e-310, 3e300];
        let mut value = |k: usize| if k % 7 == 0 { specials[k / 7 % specials.len()] } else { (unif() - 0.5) * 8.0 };
        for round in 0..400 {
            let lanes = 1 + round % 37;
            let mut row = |point: bool, k0: usize| {
                let (mut lo, mut hi) = (vec![0.0; lanes], vec![0.0; lanes]);
                for s in 0..lanes {
                    let (a, b) = (value(k0 + s), value(k0 + 3 * s + 1));
                    let iv = if point { Interval::point(a) } else { Interval::hull_of(a, b) };
                    (lo[s], hi[s]) = (iv.lo, iv.hi);
                }
                (lo, hi)
            };
            let (xl, xh) = row(round % 3 == 0, round);
            let (yl, yh) = row(round % 4 == 1, 2 * round + 5);
            let (mut ol, mut oh) = (vec![0.0; lanes], vec![0.0; lanes]);
            rows::mul(rows::Row { lo: &xl, hi: &xh }, rows::Row { lo: &yl, hi: &yh }, rows::RowMut { lo: &mut ol, hi: &mut oh });
            for s in 0..lanes {
                let want = Interval { lo: xl[s], hi: xh[s] }.mul(Interval { lo: yl[s], hi: yh[s] });
                assert_eq!((ol[s].to_bits(), oh[s].to_bits()), (want.lo.to_bits(), want.hi.to_bits()), "round {round} lane {s}");
            }
        }
    }

    #[test]
    fn two_lane_kernel_is_the_scalar_kernel() {
        // every output bit of both lanes, including the reductions where the kernel does not
        // apply (near k pi/2, beyond 1e6, infinite, NaN, subnormal, signed zeros)
        let mut unif = uniform(0x5eed_1234u64);
        let mut xs = vec![0.0, -0.0, 5e-324, -1e-310, 1e6, -1e6, 1e6 + 1.0, 2e9, f64::INFINITY, f64::NEG_INFINITY, f64::NAN, FRAC_PI_2, -PI];
        for i in 0..40_000 {
            xs.push(match i % 4 {
                0 => (unif() - 0.5) * 20.0,
                1 => (unif() * 4e5).round() * FRAC_PI_2 + (unif() - 0.5) * 2f64.powi(-(unif() * 30.0) as i32),
                2 => (unif() - 0.5) * 2.2e6,
                _ => (unif() - 0.5) * 10f64.powf(unif() * 16.0 - 12.0),
            });
        }
        let bits = |r: Reduction| (r.r.to_bits(), r.k.to_bits(), r.quadrant, r.ok);
        for w in xs.windows(2) {
            let (s2, c2, r2) = sin_and_cos_reduced2(w[0], w[1]);
            for i in 0..2 {
                let (s, c, r) = sin_and_cos_reduced(w[i]);
                assert_eq!(bits(r2[i]), bits(r), "reduction of {:e}", w[i]);
                if r.ok {
                    assert_eq!((s2[i].to_bits(), c2[i].to_bits()), (s.to_bits(), c.to_bits()), "sin, cos of {:e}", w[i]);
                }
            }
        }
    }

    #[test]
    fn sin_cos_kernel_is_within_its_error_bound_of_libm() {
        // libm is within 1 ulp; the kernel claims < 2.1 2^-53 |y|: together < 3.1 2^-53 |y|
        let mut unif = uniform(0x1234_5678u64);
        let (mut checked, mut fallback) = (0, 0);
        for i in 0..200_000 {
            let x = match i % 4 {
                0 => (unif() - 0.5) * 2e6,
                1 => (unif() - 0.5) * 10f64.powf(unif() * 12.0 - 8.0),
                // just outside the fallback band around k pi/2, where the reduction is hardest
                2 => (unif() * 2e5).round() * FRAC_PI_2 + (unif() - 0.5) * 2f64.powi(-(unif() * 24.0) as i32),
                _ => (unif() - 0.5) * 8.0,
            };
            for (which, f) in [(Trig::Sin, f64::sin as fn(f64) -> f64), (Trig::Cos, f64::cos)] {
                match sin_cos_point(x, which) {
                    Some(y) => {
                        let exact = f(x);
                        assert!((y - exact).abs() <= 3.1 * f64::EPSILON / 2.0 * exact.abs() + 1e-300, "{which:?}({x:e}) = {y:e}, libm {exact:e}");
                        checked += 1;
                    }
                    None => fallback += 1,
                }
            }
        }
        assert!(checked > 350_000 && fallback > 100, "{checked} checked, {fallback} fell back to libm");
        assert_eq!(sin_cos_point(2e6, Trig::Sin), None);
        assert_eq!(sin_cos_point(0.0, Trig::Cos), Some(1.0));
        assert_eq!(sin_cos_point(1e-300, Trig::Sin), Some(1e-300));
    }

    #[test]
    fn pi_over_2_parts() {
        // C1 and C2 have at most 32 significant bits; the three parts sum to pi/2 (double-double
        // check against FRAC_PI_2 and its known correction 6.123233995736766e-17)
        for c in [PIO2_1, PIO2_2] {
            assert!(c.to_bits() & ((1u64 << 21) - 1) == 0, "{c:e} has more than 32 significant bits");
        }
        assert_eq!(PIO2_1 + PIO2_2 + PIO2_3, FRAC_PI_2);
        let rest = ((PIO2_1 - FRAC_PI_2) + PIO2_2) + PIO2_3;
        assert!((rest - 6.123233995736766e-17).abs() < 1e-32, "{rest:e}");
    }
}
