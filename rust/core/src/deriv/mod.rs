//! Forward-mode derivatives through the tape: dual numbers over points and over intervals, and
//! the Jacobians built from them (point, interval, mixed; thesis eqs. 7.15-7.22).
//!
//! A [`Dual`] carries a value and its derivative along one direction. Every op's derivative rule
//! lives in [`rules`] and is named by its row of the op table, so the same rule serves `f64`
//! (exact Jacobians at points) and [`Interval`] (enclosures of a partial derivative's range over a
//! box, each step outward rounded by the interval rules it is written with).
//!
//! Poles: where an op's value over a box is unbounded (tan across a pole, a division by an
//! interval containing 0), a nonzero derivative is the whole line ([`Tangent::guard`]): the mixed
//! Jacobian's enclosure `f(z) - f(c) in M (z - c)` is a mean-value argument, which a jump breaks.
//!
//! Kinks (`abs`, `minimum`, `maximum`, and `clip`, which traces to them): over an interval that
//! reaches the kink the rule returns the hull of the one-sided derivatives, so the result encloses
//! Clarke's generalized Jacobian. At a point on the kink it returns one one-sided derivative:
//! `abs` at 0 has slope +1 (the right derivative), `minimum` / `maximum` at a tie take the
//! derivative of their first operand.

pub mod jacobian;
pub mod rules;
pub mod sensitivity;

use crate::interval::Interval;
use crate::ops::TapeValue;

/// A value `v` and its derivative `d` along one direction.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Dual<T> {
    pub v: T,
    pub d: T,
}

/// A number type derivatives are computed in: what the derivative rules need beyond the op rules.
pub trait Tangent: TapeValue {
    /// `tangent + other`; intervals skip the outward rounding when one side is exactly 0 (most
    /// tangents are: an op reached from the direction through one operand only).
    fn tadd(self, o: Self) -> Self;
    /// `tangent - other`, as [`Tangent::tadd`].
    fn tsub(self, o: Self) -> Self;
    /// `tangent * factor` with a zero tangent staying zero (`0 * inf = 0`): an op that does not
    /// depend on the direction has derivative 0 even where its local slope is infinite.
    fn tmul(self, factor: Self) -> Self;
    /// `tangent / divisor`, a zero tangent staying zero (`0 / 0 = 0`), as [`Tangent::tmul`].
    fn tdiv(self, divisor: Self) -> Self;
    /// The slope of `abs` at `self`: the sign; on an interval reaching 0, `[-1, 1]`; at 0, +1.
    fn abs_slope(self) -> Self;
    /// The derivative of `minimum(a, b)` (of `maximum` with `max = true`).
    fn pick(a: Dual<Self>, b: Dual<Self>, max: bool) -> Self;
    /// An op's value and derivative `r`, made safe for enclosures: over an interval
    /// where the value is unbounded the op may have a pole (`tan`, a division by an interval
    /// containing 0, a negative power), across which no slope bounds the change, so a nonzero
    /// derivative becomes the whole line. Points keep `d`.
    fn guard(r: Dual<Self>) -> Dual<Self>;
    /// `(sin x, cos x)` from one argument reduction.
    fn sin_cos(self) -> (Self, Self);
    /// `x^(k - 1)`, the factor of `d(x^k)/dx = k x^(k-1)`, for a real exponent `k`.
    fn pow_less_one(self, k: f64) -> Self;
}

impl Tangent for f64 {
    #[inline(always)]
    fn tadd(self, o: f64) -> f64 {
        self + o
    }
    #[inline(always)]
    fn tsub(self, o: f64) -> f64 {
        self - o
    }
    #[inline(always)]
    fn tmul(self, factor: f64) -> f64 {
        if self == 0.0 {
            0.0
        } else {
            self * factor
        }
    }
    #[inline(always)]
    fn tdiv(self, divisor: f64) -> f64 {
        if self == 0.0 {
            0.0
        } else {
            self / divisor
        }
    }
    #[inline(always)]
    fn abs_slope(self) -> f64 {
        if self >= 0.0 {
            1.0
        } else {
            -1.0
        }
    }
    #[inline(always)]
    fn pick(a: Dual<f64>, b: Dual<f64>, max: bool) -> f64 {
        // a tie takes the first operand
        let first = if max { a.v >= b.v } else { a.v <= b.v };
        if first {
            a.d
        } else {
            b.d
        }
    }
    #[inline(always)]
    fn guard(r: Dual<f64>) -> Dual<f64> {
        r
    }
    #[inline(always)]
    fn sin_cos(self) -> (f64, f64) {
        f64::sin_cos(self)
    }
    #[inline(always)]
    fn pow_less_one(self, k: f64) -> f64 {
        self.powf(k - 1.0)
    }
}

const ZERO: Interval = Interval::point(0.0);

/// `t == [0, 0]` (either zero's sign) and `t == [1, 1]` on the bits: one integer test instead of
/// two float compares, the same answer as `==` for every value (a NaN is neither).
#[inline(always)]
fn is_zero(t: Interval) -> bool {
    (t.lo.to_bits() | t.hi.to_bits()) << 1 == 0
}
#[inline(always)]
fn is_one(t: Interval) -> bool {
    (t.lo.to_bits() ^ 1f64.to_bits()) | (t.hi.to_bits() ^ 1f64.to_bits()) == 0
}

impl Tangent for Interval {
    #[inline(always)]
    fn tadd(self, o: Interval) -> Interval {
        if is_zero(o) {
            self
        } else if is_zero(self) {
            o
        } else {
            self.add(o)
        }
    }
    #[inline(always)]
    fn tsub(self, o: Interval) -> Interval {
        if is_zero(o) {
            self
        } else if is_zero(self) {
            o.neg()
        } else {
            self.sub(o)
        }
    }
    #[inline(always)]
    fn tmul(self, factor: Interval) -> Interval {
        // exact for the tangents 0 and 1 (a seeded variable); the interval product already has
        // 0 * inf = 0
        if is_zero(self) {
            ZERO
        } else if is_one(self) {
            factor
        } else {
            self.mul(factor)
        }
    }
    #[inline(always)]
    fn tdiv(self, divisor: Interval) -> Interval {
        if is_zero(self) {
            self
        } else {
            self.div(divisor)
        }
    }
    #[inline(always)]
    fn abs_slope(self) -> Interval {
        if self.lo > 0.0 {
            Interval::point(1.0)
        } else if self.hi < 0.0 {
            Interval::point(-1.0)
        } else {
            Interval { lo: -1.0, hi: 1.0 }
        }
    }
    #[inline(always)]
    fn pick(a: Dual<Interval>, b: Dual<Interval>, max: bool) -> Interval {
        // which operand is the min (max) is decided only where the ranges are disjoint
        let (a_wins, b_wins) = if max { (a.v.lo > b.v.hi, b.v.lo > a.v.hi) } else { (a.v.hi < b.v.lo, b.v.hi < a.v.lo) };
        if a_wins {
            a.d
        } else if b_wins {
            b.d
        } else {
            a.d.hull(b.d)
        }
    }
    #[inline(always)]
    fn guard(r: Dual<Interval>) -> Dual<Interval> {
        if r.v.is_finite() || r.d == Interval::point(0.0) {
            r
        } else {
            Dual { v: r.v, d: Interval::ENTIRE }
        }
    }
    #[inline(always)]
    fn sin_cos(self) -> (Interval, Interval) {
        Interval::sin_cos(self)
    }
    fn pow_less_one(self, k: f64) -> Interval {
        let e = k - 1.0;
        // Sterbenz / integers: k - 1 is usually exact; otherwise x^(k-1) lies between x^e- and
        // x^e+ for the neighbours e- < k - 1 < e+ (x^e is monotone in e for x >= 0)
        if e + 1.0 == k && k - e == 1.0 {
            self.powf(e)
        } else {
            self.powf(e.next_down()).hull(self.powf(e.next_up()))
        }
    }
}
