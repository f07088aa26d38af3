//! Tight decomposition functions in the thesis's oriented form (eqs. 2.76, 2.77 and d^{b1 b2}).
//!
//! An oriented decomposition `d(x, xhat)` of a scalar function `f` returns the minimum of `f` over
//! `[x, xhat]` when `x <= xhat` and the maximum over `[xhat, x]` when `xhat <= x`. With sound
//! interval extensions that are tight up to rounding, this is one end of the interval image, so
//! there are no special-case rules to get wrong (the case table of eq. 2.76 is a special case,
//! checked against these functions in the test suite).

use crate::interval::Interval;

/// `d_sin(x, xhat)`: min of sin over `[x, xhat]` if `x <= xhat`, else max over `[xhat, x]`.
#[inline]
pub fn d_sin(x: f64, xhat: f64) -> f64 {
    oriented(x, xhat, Interval::sin)
}

/// `d_cos(x, xhat)`: min of cos over `[x, xhat]` if `x <= xhat`, else max over `[xhat, x]`.
#[inline]
pub fn d_cos(x: f64, xhat: f64) -> f64 {
    oriented(x, xhat, Interval::cos)
}

/// `d^{b1 b2}(b, bhat)` of the product `b1 * b2`: min over the box `[b, bhat]` if `b <= bhat`
/// componentwise, max over `[bhat, b]` if `bhat <= b`. Returns `None` when `b` and `bhat` are not
/// ordered (the thesis leaves that case undefined).
#[inline]
pub fn d_mul(b: [f64; 2], bhat: [f64; 2]) -> Option<f64> {
    if b[0] <= bhat[0] && b[1] <= bhat[1] {
        Some(Interval { lo: b[0], hi: bhat[0] }.mul(Interval { lo: b[1], hi: bhat[1] }).lo)
    } else if bhat[0] <= b[0] && bhat[1] <= b[1] {
        Some(Interval { lo: bhat[0], hi: b[0] }.mul(Interval { lo: bhat[1], hi: b[1] }).hi)
    } else {
        None
    }
}

#[inline]
fn oriented(x: f64, xhat: f64, f: fn(Interval) -> Interval) -> f64 {
    if x <= xhat {
        f(Interval { lo: x, hi: xhat }).lo
    } else {
        f(Interval { lo: xhat, hi: x }).hi
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn orientation() {
        assert_eq!(d_sin(0.0, PI), d_sin(0.0, PI).min(0.0));
        assert_eq!(d_sin(0.0, 2.0), d_sin(0.0, 2.0).min(0.0));
        assert_eq!(d_sin(2.0, 0.0), 1.0);
        assert_eq!(d_cos(-1.0, 1.0), (1.0f64).cos().min(d_cos(-1.0, 1.0)));
        assert_eq!(d_cos(1.0, -1.0), 1.0);
        let m = d_mul([-1.0, -2.0], [3.0, 4.0]).unwrap();
        assert!(m <= -6.0 && m >= -6.0 - 1e-14);
        assert!(d_mul([3.0, 4.0], [-1.0, -2.0]).unwrap() >= 12.0);
        assert_eq!(d_mul([0.0, 1.0], [1.0, 0.0]), None);
    }
}
