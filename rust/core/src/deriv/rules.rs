//! The derivative rule of every op, named in its row of the op table (`ops.rs`).
//!
//! `a`, `b` are the operands (value and derivative along the direction); each rule returns the
//! op's value (by the op's own rule, the [`TapeValue`](crate::ops::TapeValue) method) and its
//! derivative, so a rule may share work between them (`sin` / `cos`: one argument reduction). Written once over [`Tangent`], so the `f64` version
//! gives exact point derivatives and the [`Interval`](crate::interval::Interval) version, built
//! from outward-rounded interval ops, encloses the derivative over a box.
//!
//! The rules of ops with poles (`div`, `tan`, `log`, `powi`, `powf`) pass their result through
//! [`Tangent::guard`]; the others are continuous wherever their operands are finite, so their
//! derivative enclosures need no guard (and a rule whose value nothing reads costs only its
//! tangent, see `jacobian::Plan`).

use super::{Dual, Tangent};

#[inline(always)]
fn k<T: Tangent>(c: f64) -> T {
    T::constant(c)
}

#[inline(always)]
pub fn d_add<T: Tangent>(a: Dual<T>, b: Dual<T>) -> Dual<T> {
    let r = a.v.add(b.v);
    Dual { v: r, d: a.d.tadd(b.d) }
}
#[inline(always)]
pub fn d_sub<T: Tangent>(a: Dual<T>, b: Dual<T>) -> Dual<T> {
    let r = a.v.sub(b.v);
    Dual { v: r, d: a.d.tsub(b.d) }
}
#[inline(always)]
pub fn d_mul<T: Tangent>(a: Dual<T>, b: Dual<T>) -> Dual<T> {
    let r = a.v.mul(b.v);
    Dual { v: r, d: a.d.tmul(b.v).tadd(b.d.tmul(a.v)) }
}
/// `(da - r db) / b` with `r = a / b`.
#[inline(always)]
pub fn d_div<T: Tangent>(a: Dual<T>, b: Dual<T>) -> Dual<T> {
    let r = a.v.div(b.v);
    T::guard(Dual { v: r, d: a.d.tsub(b.d.tmul(r)).tdiv(b.v) })
}
#[inline(always)]
pub fn d_min<T: Tangent>(a: Dual<T>, b: Dual<T>) -> Dual<T> {
    let r = a.v.min(b.v);
    Dual { v: r, d: T::pick(a, b, false) }
}
#[inline(always)]
pub fn d_max<T: Tangent>(a: Dual<T>, b: Dual<T>) -> Dual<T> {
    let r = a.v.max(b.v);
    Dual { v: r, d: T::pick(a, b, true) }
}

#[inline(always)]
pub fn d_neg<T: Tangent>(a: Dual<T>) -> Dual<T> {
    let r = a.v.neg();
    Dual { v: r, d: a.d.neg() }
}
#[inline(always)]
pub fn d_sqr<T: Tangent>(a: Dual<T>) -> Dual<T> {
    let r = a.v.sqr();
    Dual { v: r, d: a.d.tmul(k::<T>(2.0).mul(a.v)) }
}
#[inline(always)]
pub fn d_sqrt<T: Tangent>(a: Dual<T>) -> Dual<T> {
    let r = a.v.sqrt();
    Dual { v: r, d: a.d.tdiv(k::<T>(2.0).mul(r)) }
}
#[inline(always)]
pub fn d_exp<T: Tangent>(a: Dual<T>) -> Dual<T> {
    let r = a.v.exp();
    Dual { v: r, d: a.d.tmul(r) }
}
#[inline(always)]
pub fn d_log<T: Tangent>(a: Dual<T>) -> Dual<T> {
    let r = a.v.log();
    T::guard(Dual { v: r, d: a.d.tdiv(a.v) })
}
#[inline(always)]
/// Value and slope from one argument reduction.
pub fn d_sin<T: Tangent>(a: Dual<T>) -> Dual<T> {
    let (s, c) = a.v.sin_cos();
    Dual { v: s, d: a.d.tmul(c) }
}
#[inline(always)]
/// Value and slope from one argument reduction.
pub fn d_cos<T: Tangent>(a: Dual<T>) -> Dual<T> {
    let (s, c) = a.v.sin_cos();
    Dual { v: c, d: a.d.tmul(s.neg()) }
}
/// `1 + tan^2`.
#[inline(always)]
pub fn d_tan<T: Tangent>(a: Dual<T>) -> Dual<T> {
    let r = a.v.tan();
    T::guard(Dual { v: r, d: a.d.tmul(k::<T>(1.0).add(r.sqr())) })
}
#[inline(always)]
pub fn d_atan<T: Tangent>(a: Dual<T>) -> Dual<T> {
    let r = a.v.atan();
    Dual { v: r, d: a.d.tdiv(k::<T>(1.0).add(a.v.sqr())) }
}
/// `1 - tanh^2`.
#[inline(always)]
pub fn d_tanh<T: Tangent>(a: Dual<T>) -> Dual<T> {
    let r = a.v.tanh();
    Dual { v: r, d: a.d.tmul(k::<T>(1.0).sub(r.sqr())) }
}
#[inline(always)]
pub fn d_abs<T: Tangent>(a: Dual<T>) -> Dual<T> {
    let r = a.v.abs();
    Dual { v: r, d: a.d.tmul(a.v.abs_slope()) }
}
#[inline(always)]
pub fn d_sinh<T: Tangent>(a: Dual<T>) -> Dual<T> {
    let r = a.v.sinh();
    Dual { v: r, d: a.d.tmul(a.v.cosh()) }
}
#[inline(always)]
pub fn d_cosh<T: Tangent>(a: Dual<T>) -> Dual<T> {
    let r = a.v.cosh();
    Dual { v: r, d: a.d.tmul(a.v.sinh()) }
}

/// `n x^(n-1)`.
#[inline(always)]
pub fn d_powi<T: Tangent>(a: Dual<T>, n: i32) -> Dual<T> {
    let r = a.v.powi(n);
    let d = match n.checked_sub(1) {
        _ if n == 0 => k(0.0),
        Some(e) => a.d.tmul(k::<T>(n as f64).mul(a.v.powi(e))),
        None => a.d.tmul(k::<T>(n as f64).mul(r.div(a.v))),
    };
    T::guard(Dual { v: r, d })
}
/// `p x^(p-1)`.
#[inline(always)]
pub fn d_powf<T: Tangent>(a: Dual<T>, p: f64) -> Dual<T> {
    T::guard(Dual { v: a.v.powf(p), d: a.d.tmul(k::<T>(p).mul(a.v.pow_less_one(p))) })
}
