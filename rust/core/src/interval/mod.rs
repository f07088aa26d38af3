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

mod elementary;
pub(crate) mod rows;
mod sincos;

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

/// May `x` contain a minimum / a maximum of sin (`cos = false`) or cos? Both where the critical
/// points cannot be told apart (an argument too wide or too large), as [`Interval::sin`] decides.
pub(crate) fn trig_extrema(x: Interval, cos: bool) -> (bool, bool) {
    let (a, b) = (x.lo, x.hi);
    if !sincos::periodic_regular(a, b) {
        return (true, true);
    }
    let (pmax, pmin) = if cos { (0.0, PI) } else { (FRAC_PI_2, -FRAC_PI_2) };
    (may_contain_critical(a, b, pmin, TAU), may_contain_critical(a, b, pmax, TAU))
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
    use super::sincos::*;
    use super::*;

    /// Uniform numbers in [0, 1) from a 64-bit LCG: reproducible test cases without a dependency.
    fn uniform(seed: u64) -> impl FnMut() -> f64 {
        let mut rng = crate::testing::Rng::new(seed);
        move || rng.next()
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
