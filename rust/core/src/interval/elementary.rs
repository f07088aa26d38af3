//! The elementary functions on intervals: libm (or our sin / cos kernel, `sincos`) at the ends,
//! widened by [`ELEM_ULPS`], plus the extrema an argument may contain.

use super::sincos::*;
use super::*;

impl Interval {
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

    /// Hyperbolic sine (increasing): the ends' values, widened; overflow gives `[MAX, inf]`.
    #[inline]
    pub fn sinh(self) -> Interval {
        let (fa, fb) = at_ends(self.lo, self.hi, f64::sinh);
        Interval { lo: dn_k(fa, ELEM_ULPS), hi: up_k(fb, ELEM_ULPS) }
    }

    /// Hyperbolic cosine: decreasing below 0, increasing above, minimum 1 at 0.
    #[inline]
    pub fn cosh(self) -> Interval {
        let (fa, fb) = at_ends(self.lo, self.hi, f64::cosh);
        let lo = if self.lo >= 0.0 {
            dn_k(fa, ELEM_ULPS)
        } else if self.hi <= 0.0 {
            dn_k(fb, ELEM_ULPS)
        } else {
            1.0
        };
        Interval { lo: lo.max(1.0), hi: up_k(fa.max(fb), ELEM_ULPS) }
    }

}
