//! The derivative rule of every op, named in its row of the op table (`ops.rs`).
//!
//! `a`, `b` are the operands (value and derivative along the direction), `r` the op's value; each
//! rule returns the derivative of the result. Written once over [`Tangent`], so the `f64` version
//! gives exact point derivatives and the [`Interval`](crate::interval::Interval) version, built
//! from outward-rounded interval ops, encloses the derivative over a box.

use super::{Dual, Tangent};

#[inline(always)]
fn k<T: Tangent>(c: f64) -> T {
    T::constant(c)
}

#[inline(always)]
pub fn d_add<T: Tangent>(a: Dual<T>, b: Dual<T>, _r: T) -> T {
    a.d.add(b.d)
}
#[inline(always)]
pub fn d_sub<T: Tangent>(a: Dual<T>, b: Dual<T>, _r: T) -> T {
    a.d.sub(b.d)
}
#[inline(always)]
pub fn d_mul<T: Tangent>(a: Dual<T>, b: Dual<T>, _r: T) -> T {
    a.d.tmul(b.v).add(b.d.tmul(a.v))
}
/// `(da - r db) / b` with `r = a / b`.
#[inline(always)]
pub fn d_div<T: Tangent>(a: Dual<T>, b: Dual<T>, r: T) -> T {
    a.d.sub(b.d.tmul(r)).tdiv(b.v)
}
#[inline(always)]
pub fn d_min<T: Tangent>(a: Dual<T>, b: Dual<T>, _r: T) -> T {
    T::pick(a, b, false)
}
#[inline(always)]
pub fn d_max<T: Tangent>(a: Dual<T>, b: Dual<T>, _r: T) -> T {
    T::pick(a, b, true)
}

#[inline(always)]
pub fn d_neg<T: Tangent>(a: Dual<T>, _r: T) -> T {
    a.d.neg()
}
#[inline(always)]
pub fn d_sqr<T: Tangent>(a: Dual<T>, _r: T) -> T {
    a.d.tmul(k::<T>(2.0).mul(a.v))
}
#[inline(always)]
pub fn d_sqrt<T: Tangent>(a: Dual<T>, r: T) -> T {
    a.d.tdiv(k::<T>(2.0).mul(r))
}
#[inline(always)]
pub fn d_exp<T: Tangent>(a: Dual<T>, r: T) -> T {
    a.d.tmul(r)
}
#[inline(always)]
pub fn d_log<T: Tangent>(a: Dual<T>, _r: T) -> T {
    a.d.tdiv(a.v)
}
#[inline(always)]
pub fn d_sin<T: Tangent>(a: Dual<T>, _r: T) -> T {
    a.d.tmul(a.v.cos())
}
#[inline(always)]
pub fn d_cos<T: Tangent>(a: Dual<T>, _r: T) -> T {
    a.d.tmul(a.v.sin().neg())
}
/// `1 + tan^2`.
#[inline(always)]
pub fn d_tan<T: Tangent>(a: Dual<T>, r: T) -> T {
    a.d.tmul(k::<T>(1.0).add(r.sqr()))
}
#[inline(always)]
pub fn d_atan<T: Tangent>(a: Dual<T>, _r: T) -> T {
    a.d.tdiv(k::<T>(1.0).add(a.v.sqr()))
}
/// `1 - tanh^2`.
#[inline(always)]
pub fn d_tanh<T: Tangent>(a: Dual<T>, r: T) -> T {
    a.d.tmul(k::<T>(1.0).sub(r.sqr()))
}
#[inline(always)]
pub fn d_abs<T: Tangent>(a: Dual<T>, _r: T) -> T {
    a.d.tmul(a.v.abs_slope())
}
#[inline(always)]
pub fn d_sinh<T: Tangent>(a: Dual<T>, _r: T) -> T {
    a.d.tmul(a.v.cosh())
}
#[inline(always)]
pub fn d_cosh<T: Tangent>(a: Dual<T>, _r: T) -> T {
    a.d.tmul(a.v.sinh())
}

/// `n x^(n-1)`.
#[inline(always)]
pub fn d_powi<T: Tangent>(a: Dual<T>, r: T, n: i32) -> T {
    match n.checked_sub(1) {
        _ if n == 0 => k(0.0),
        Some(e) => a.d.tmul(k::<T>(n as f64).mul(a.v.powi(e))),
        None => a.d.tmul(k::<T>(n as f64).mul(r.div(a.v))),
    }
}
/// `p x^(p-1)`.
#[inline(always)]
pub fn d_powf<T: Tangent>(a: Dual<T>, _r: T, p: f64) -> T {
    a.d.tmul(k::<T>(p).mul(a.v.pow_less_one(p)))
}
