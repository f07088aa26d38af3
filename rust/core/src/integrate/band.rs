//! Values over one integration step, for the validated tubes ([`super::validated`]).
//!
//! An [`Fn1`] is a real function phi of the step's scaled time `sigma in [-1, 1]` known by three
//! intervals: one holding `phi(0)` (the step's midpoint), one holding `phi(sigma)` for every sigma
//! (its range) and one holding `phi'(sigma)` wherever it exists (phi is Lipschitz). Smooth ops act
//! by the chain rule: the value through the op's interval rule, range and derivative through its
//! derivative rule (`deriv::rules`) on the range; after every op the range is cut down to the
//! mean-value form `phi(0) + phi' [-1, 1]`, which keeps it second-order tight. A minimum of two
//! such functions takes the derivative of the one that is smaller over the whole step (decided on
//! the range of their difference), else the hull of both (the minimum's derivative is one of
//! them almost everywhere).
//!
//! A [`Band`] is an interval whose two ends are such functions: what a tape value is over a step
//! when the state box moves. Its op rules are the interval rules written on the ends (sign cases
//! of products decided over the whole step; where a case changes within the step, the min / max
//! of the candidates), so for every sigma `[lo(sigma), hi(sigma)]` contains the op's range over
//! the operand intervals at sigma. Where an end's exact rule would leave the smooth world (a
//! critical point of sin entering the interval, 0 entering a square), the end takes a constant
//! that bounds the op everywhere (-1, 0): sound, and off by the square of the distance to the
//! kink. A band whose ends are one function (a pinned face coordinate, constants, and what is
//! computed from them alone) is a point: its ops are the ops on that function.

use crate::deriv::{rules, Dual};
use crate::interval::Interval;
use crate::ops::TapeValue;

const ZERO: Interval = Interval::point(0.0);

/// A Lipschitz function of `sigma in [-1, 1]`: `v` holds its value at 0, `r` its range, `d` its
/// derivative (module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fn1 {
    pub v: Interval,
    pub r: Interval,
    pub d: Interval,
}

impl Fn1 {
    /// No information (an op outside its smooth domain over the step).
    pub const ENTIRE: Fn1 = Fn1 { v: Interval::ENTIRE, r: Interval::ENTIRE, d: Interval::ENTIRE };

    /// The constant function `x` (an interval of constants: any constant in `x`).
    pub fn constant(x: Interval) -> Fn1 {
        Fn1 { v: x, r: x, d: ZERO }
    }

    /// Range cut to the mean-value form; anything NaN (or crossed) becomes [`Fn1::ENTIRE`].
    #[inline(always)]
    pub fn tight(self) -> Fn1 {
        let ok = |i: Interval| i.lo <= i.hi;
        if !(ok(self.v) && ok(self.r) && ok(self.d)) {
            return Fn1::ENTIRE;
        }
        let m = self.d.lo.abs().max(self.d.hi.abs());
        let mv = self.v.add(Interval { lo: -m, hi: m });
        let (lo, hi) = (self.r.lo.max(mv.lo), self.r.hi.min(mv.hi));
        // both are enclosures of the same range, so they meet (up to NaN from inf - inf)
        if lo <= hi { Fn1 { r: Interval { lo, hi }, ..self } } else { self }
    }

    /// A lower bound of the function over the whole step (from its range cut to the mean-value
    /// form; NaN where nothing is known).
    #[inline]
    pub fn min_value(&self) -> f64 {
        let t = self.tight();
        if t == Fn1::ENTIRE { f64::NAN } else { t.r.lo }
    }

    #[inline(always)]
    fn dual(self) -> Dual<Interval> {
        Dual { v: self.r, d: self.d }
    }
    #[inline(always)]
    fn of(v: Interval, on_range: Dual<Interval>) -> Fn1 {
        Fn1 { v, r: on_range.v, d: on_range.d }.tight()
    }

    // (sums keep their operands' tightness: no cut; NaN reaches the defect, which fails on it)
    #[inline]
    pub fn add(self, o: Fn1) -> Fn1 {
        let d = rules::d_add(self.dual(), o.dual());
        Fn1 { v: self.v.add(o.v), r: d.v, d: d.d }
    }
    #[inline]
    pub fn sub(self, o: Fn1) -> Fn1 {
        let d = rules::d_sub(self.dual(), o.dual());
        Fn1 { v: self.v.sub(o.v), r: d.v, d: d.d }
    }
    #[inline]
    pub fn mul(self, o: Fn1) -> Fn1 {
        Fn1::of(self.v.mul(o.v), rules::d_mul(self.dual(), o.dual()))
    }
    #[inline]
    pub fn neg(self) -> Fn1 {
        Fn1 { v: self.v.neg(), r: self.r.neg(), d: self.d.neg() }
    }
    /// `1 / self`, for a function that keeps away from 0 over the step (else ENTIRE).
    fn recip(self) -> Fn1 {
        if !(self.r.lo > 0.0 || self.r.hi < 0.0) {
            return Fn1::ENTIRE;
        }
        let one = Dual { v: Interval::point(1.0), d: ZERO };
        Fn1::of(self.v.recip(), rules::d_div(one, self.dual()))
    }
    /// `|self|` as a function (its derivative's sign flips where it crosses 0).
    fn abs(self) -> Fn1 {
        if self.r.lo >= 0.0 {
            self
        } else if self.r.hi <= 0.0 {
            self.neg()
        } else {
            Fn1 { v: self.v.abs(), r: self.r.abs(), d: self.d.hull(self.d.neg()) }.tight()
        }
    }
    pub fn min(self, o: Fn1) -> Fn1 {
        // the ranges alone decide most cases; the difference's mean-value form the close ones
        if self.r.hi <= o.r.lo {
            return self;
        }
        if o.r.hi <= self.r.lo {
            return o;
        }
        let diff = self.sub(o).tight().r;
        if diff.hi <= 0.0 {
            self
        } else if diff.lo >= 0.0 {
            o
        } else {
            Fn1 { v: self.v.min(o.v), r: self.r.min(o.r), d: self.d.hull(o.d) }.tight()
        }
    }
    pub fn max(self, o: Fn1) -> Fn1 {
        self.neg().min(o.neg()).neg()
    }
    /// `c * self` for the constant `c`: value, range and derivative scaled (tightness kept).
    #[inline(always)]
    fn scale(self, c: f64) -> Fn1 {
        let c = Interval::point(c);
        Fn1 { v: c.mul(self.v), r: c.mul(self.r), d: c.mul(self.d) }
    }
}

macro_rules! smooth_unary {
    ($($name:ident => $rule:ident),* $(,)?) => {
        impl Fn1 {
            $( #[inline] fn $name(self) -> Fn1 { Fn1::of(self.v.$name(), rules::$rule(self.dual())) } )*
        }
    };
}
smooth_unary!(sqr => d_sqr, sqrt => d_sqrt, exp => d_exp, log => d_log, tan => d_tan, atan => d_atan,
    tanh => d_tanh, sinh => d_sinh, cosh => d_cosh);

impl Fn1 {
    /// sin and cos together: one argument reduction per end of the value and of the range.
    fn sin_cos(self) -> (Fn1, Fn1) {
        let ((sv, cv), (sr, cr)) = (self.v.sin_cos(), self.r.sin_cos());
        let d = Dual { v: self.r, d: self.d };
        (Fn1 { v: sv, r: sr, d: d.d.mul(cr) }.tight(), Fn1 { v: cv, r: cr, d: d.d.mul(sr).neg() }.tight())
    }
    fn powi(self, k: i32) -> Fn1 {
        Fn1::of(self.v.powi(k), rules::d_powi(self.dual(), k))
    }
    fn powf(self, p: f64) -> Fn1 {
        Fn1::of(self.v.powf(p), rules::d_powf(self.dual(), p))
    }
}

/// An interval whose ends are [`Fn1`]s (module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Band {
    pub lo: Fn1,
    pub hi: Fn1,
}

/// The sign of an interval over the whole step.
#[derive(Clone, Copy, PartialEq)]
enum Sign {
    /// lower end >= 0
    Pos,
    /// upper end <= 0
    Neg,
    /// lower end <= 0 <= upper end
    Straddles,
    /// one of these holds at each time, not the same one throughout
    Changes,
}

impl Band {
    pub const ENTIRE: Band = Band { lo: Fn1::ENTIRE, hi: Fn1::ENTIRE };

    /// The constant interval `x` (an input, a disturbance bound).
    pub fn constant(x: Interval) -> Band {
        Band { lo: Fn1::constant(Interval::point(x.lo)), hi: Fn1::constant(Interval::point(x.hi)) }
    }
    /// The interval `[f, f]` (a pinned face coordinate).
    pub fn point(f: Fn1) -> Band {
        Band { lo: f, hi: f }
    }
    /// Both ends one function (module docs).
    #[inline(always)]
    fn is_point(&self) -> bool {
        self.lo == self.hi
    }

    fn sign(&self) -> Sign {
        if self.lo.r.lo >= 0.0 {
            Sign::Pos
        } else if self.hi.r.hi <= 0.0 {
            Sign::Neg
        } else if self.lo.r.hi <= 0.0 && self.hi.r.lo >= 0.0 {
            Sign::Straddles
        } else {
            Sign::Changes
        }
    }

    #[inline(always)]
    fn increasing(self, f: impl Fn(Fn1) -> Fn1) -> Band {
        if self.is_point() {
            return Band::point(f(self.lo));
        }
        Band { lo: f(self.lo), hi: f(self.hi) }
    }

    /// An even function increasing in |x| with its minimum `at_zero` at 0 (sqr, abs, cosh, even
    /// powers).
    fn even(self, f: impl Fn(Fn1) -> Fn1, at_zero: f64) -> Band {
        if self.is_point() {
            return Band::point(f(self.lo));
        }
        match self.sign() {
            Sign::Pos => Band { lo: f(self.lo), hi: f(self.hi) },
            Sign::Neg => Band { lo: f(self.hi), hi: f(self.lo) },
            _ => Band { lo: Fn1::constant(Interval::point(at_zero)), hi: f(self.lo).max(f(self.hi)) },
        }
    }

    /// sin and cos of the band: the ends' values where no minimum (maximum) can enter the
    /// argument over the step, else the constant -1 (1).
    pub fn sin_cos(self) -> (Band, Band) {
        let (sa, ca) = self.lo.sin_cos();
        if self.is_point() {
            return (Band::point(sa), Band::point(ca));
        }
        let (sb, cb) = self.hi.sin_cos();
        let whole = self.reach();
        let band = |fa: Fn1, fb: Fn1, cos: bool| {
            let (has_min, has_max) = crate::interval::trig_extrema(whole, cos);
            let lo = if has_min { Fn1::constant(Interval::point(-1.0)) } else { fa.min(fb) };
            let hi = if has_max { Fn1::constant(Interval::point(1.0)) } else { fa.max(fb) };
            Band { lo, hi }
        };
        (band(sa, sb, false), band(ca, cb, true))
    }

    /// `a * self` for a constant interval `a` (a Jacobian entry times a moving offset): the
    /// product's rule with the constant's ends as factors, two scalings per end instead of the
    /// general rule's products of functions.
    pub fn scale(self, a: Interval) -> Band {
        let (lo, hi) = (self.lo, self.hi);
        if a.hi <= 0.0 && a.lo < 0.0 {
            // (-a) (-self), with -a >= 0
            return self.neg().scale(a.neg());
        }
        if a.lo >= 0.0 {
            // a * lo is smallest at a.lo where lo >= 0 and at a.hi where lo <= 0; hi the other way
            let end = |f: Fn1, small: bool| {
                if f.r.lo >= 0.0 {
                    f.scale(if small { a.lo } else { a.hi })
                } else if f.r.hi <= 0.0 {
                    f.scale(if small { a.hi } else { a.lo })
                } else if small {
                    f.scale(a.lo).min(f.scale(a.hi))
                } else {
                    f.scale(a.lo).max(f.scale(a.hi))
                }
            };
            return Band { lo: end(lo, true), hi: end(hi, false) };
        }
        // a.lo < 0 < a.hi: min(a.lo hi, a.hi lo) and max(a.lo lo, a.hi hi) for any lo <= hi
        Band { lo: hi.scale(a.lo).min(lo.scale(a.hi)), hi: lo.scale(a.lo).max(hi.scale(a.hi)) }
    }

    /// The interval over every argument the step reaches.
    fn reach(&self) -> Interval {
        Interval { lo: self.lo.r.lo, hi: self.hi.r.hi.max(self.lo.r.lo) }
    }

    fn recip(self) -> Band {
        if self.is_point() {
            return Band::point(self.lo.recip());
        }
        match self.sign() {
            // 1/x decreases on each side of 0; the range test in Fn1::recip refuses 0
            Sign::Pos | Sign::Neg => Band { lo: self.hi.recip(), hi: self.lo.recip() },
            _ => Band::ENTIRE,
        }
    }
}

impl TapeValue for Band {
    fn constant(c: f64) -> Band {
        Band::constant(Interval::point(c))
    }
    fn add(self, o: Band) -> Band {
        if self.is_point() && o.is_point() {
            return Band::point(self.lo.add(o.lo));
        }
        Band { lo: self.lo.add(o.lo), hi: self.hi.add(o.hi) }
    }
    fn sub(self, o: Band) -> Band {
        if self.is_point() && o.is_point() {
            return Band::point(self.lo.sub(o.lo));
        }
        Band { lo: self.lo.sub(o.hi), hi: self.hi.sub(o.lo) }
    }
    fn mul(self, o: Band) -> Band {
        use Sign::*;
        if self.is_point() && o.is_point() {
            return Band::point(self.lo.mul(o.lo));
        }
        let (a0, a1, b0, b1) = (self.lo, self.hi, o.lo, o.hi);
        let (lo, hi) = match (self.sign(), o.sign()) {
            (Pos, Pos) => (a0.mul(b0), a1.mul(b1)),
            (Pos, Neg) => (a1.mul(b0), a0.mul(b1)),
            (Pos, Straddles) => (a1.mul(b0), a1.mul(b1)),
            (Neg, Pos) => (a0.mul(b1), a1.mul(b0)),
            (Neg, Neg) => (a1.mul(b1), a0.mul(b0)),
            (Neg, Straddles) => (a0.mul(b1), a0.mul(b0)),
            (Straddles, Pos) => (a0.mul(b1), a1.mul(b1)),
            (Straddles, Neg) => (a1.mul(b0), a0.mul(b0)),
            (Straddles, Straddles) => (a0.mul(b1).min(a1.mul(b0)), a0.mul(b0).max(a1.mul(b1))),
            _ => {
                let p = [a0.mul(b0), a0.mul(b1), a1.mul(b0), a1.mul(b1)];
                (p[0].min(p[1]).min(p[2].min(p[3])), p[0].max(p[1]).max(p[2].max(p[3])))
            }
        };
        Band { lo, hi }
    }
    fn div(self, o: Band) -> Band {
        self.mul(o.recip())
    }
    fn min(self, o: Band) -> Band {
        Band { lo: self.lo.min(o.lo), hi: self.hi.min(o.hi) }
    }
    fn max(self, o: Band) -> Band {
        Band { lo: self.lo.max(o.lo), hi: self.hi.max(o.hi) }
    }
    fn neg(self) -> Band {
        if self.is_point() {
            return Band::point(self.lo.neg());
        }
        Band { lo: self.hi.neg(), hi: self.lo.neg() }
    }
    fn sqr(self) -> Band {
        self.even(Fn1::sqr, 0.0)
    }
    fn sqrt(self) -> Band {
        // sqrt >= 0 (the tape ignores the part of an argument below 0); its slope at 0 is infinite
        let lo = if self.lo.r.lo > 0.0 { self.lo.sqrt() } else { Fn1::constant(ZERO) };
        let hi = if self.hi.r.lo > 0.0 { self.hi.sqrt() } else { Fn1::ENTIRE };
        Band { lo, hi }
    }
    fn exp(self) -> Band {
        self.increasing(Fn1::exp)
    }
    fn log(self) -> Band {
        if self.lo.r.lo > 0.0 { self.increasing(Fn1::log) } else { Band::ENTIRE }
    }
    fn sin(self) -> Band {
        self.sin_cos().0
    }
    fn cos(self) -> Band {
        self.sin_cos().1
    }
    fn tan(self) -> Band {
        // increasing between poles; a pole anywhere the step reaches gives ENTIRE
        if self.reach().tan().is_finite() { self.increasing(Fn1::tan) } else { Band::ENTIRE }
    }
    fn atan(self) -> Band {
        self.increasing(Fn1::atan)
    }
    fn tanh(self) -> Band {
        self.increasing(Fn1::tanh)
    }
    fn abs(self) -> Band {
        self.even(Fn1::abs, 0.0)
    }
    fn sinh(self) -> Band {
        self.increasing(Fn1::sinh)
    }
    fn cosh(self) -> Band {
        self.even(Fn1::cosh, 1.0)
    }
    fn powi(self, k: i32) -> Band {
        match k {
            0 => Band::constant(Interval::point(1.0)),
            1 => self,
            k if k < 0 => self.powi(-k).recip(),
            k if k % 2 == 0 => self.even(|f| f.powi(k), 0.0),
            k => self.increasing(|f| f.powi(k)),
        }
    }
    fn powf(self, p: f64) -> Band {
        if p == p.trunc() && p.abs() < i32::MAX as f64 {
            return self.powi(p as i32);
        }
        // defined for x >= 0 (the part below 0 ignored); smooth only away from 0
        if self.lo.r.lo > 0.0 {
            if p > 0.0 { self.increasing(|f| f.powf(p)) } else { Band { lo: self.hi.powf(p), hi: self.lo.powf(p) } }
        } else if p > 0.0 && self.hi.r.lo > 0.0 {
            Band { lo: Fn1::constant(ZERO), hi: self.hi.powf(p) }
        } else {
            Band::ENTIRE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::{apply, Op};

    /// An end function `c0 + c1 s + c2 s^2` of sigma with its exact value, range and derivative
    /// enclosures.
    fn quad(c: [f64; 3]) -> (Fn1, impl Fn(f64) -> f64) {
        let f = move |s: f64| c[0] + c[1] * s + c[2] * s * s;
        let (a, b) = (f(-1.0), f(1.0));
        let vertex = if c[2] != 0.0 {
            -c[1] / (2.0 * c[2])
        } else {
            2.0
        };
        let mut r = Interval::hull_of(a, b);
        if vertex.abs() <= 1.0 {
            r = r.hull(Interval::point(f(vertex)));
        }
        let widen = |i: Interval| Interval {
            lo: i.lo - 1e-12,
            hi: i.hi + 1e-12,
        };
        let d = Interval::hull_of(c[1] - 2.0 * c[2], c[1] + 2.0 * c[2]);
        (
            Fn1 {
                v: widen(Interval::point(c[0])),
                r: widen(r),
                d: widen(d),
            },
            f,
        )
    }

    /// Uniform numbers in [0, 1) from a xorshift generator (reproducible, no dependency).
    fn uniform(mut seed: u64) -> impl FnMut() -> f64 {
        move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// What `f` is known to be at `sigma = s`: its mean-value form from the midpoint, cut by its range.
    fn known_at(f: &Fn1, s: f64) -> (f64, f64) {
        let m = f.v.add(f.d.mul(Interval::point(s)));
        (m.lo.max(f.r.lo), m.hi.min(f.r.hi))
    }

    #[test]
    fn band_rules_bound_every_op_over_the_step() {
        // random moving intervals [a(s), b(s)] (a <= b for every s), every op: the op's interval
        // rule at each sampled s lies inside the band's ends at s, as far as the band knows them
        // (mean-value form from its value at 0, and its range)
        let mut rnd = uniform(12345);
        let mut checked = 0;
        for trial in 0..400 {
            let mk = |rnd: &mut dyn FnMut() -> f64| {
                let scale = if trial % 3 == 0 { 0.01 } else { 0.5 };
                let c0 = 4.0 * rnd() - 2.0;
                let (c1, c2) = (scale * (rnd() - 0.5), scale * 0.3 * (rnd() - 0.5));
                let width = if trial % 5 == 0 { 0.0 } else { 0.6 * rnd() };
                // the upper end: the lower one plus a width that stays >= 0
                let (lo, flo) = quad([c0, c1, c2]);
                let (hi, fhi) = quad([
                    c0 + width + 0.3 * scale,
                    c1 + 0.1 * scale * (rnd() - 0.5),
                    c2,
                ]);
                (Band { lo, hi }, flo, fhi)
            };
            let (x, xl, xh) = mk(&mut rnd);
            let (y, yl, yh) = mk(&mut rnd);
            for op in Op::every_kind(0, 1) {
                let band = apply(op, x, y);
                for i in 0..=20 {
                    let s = -1.0 + 0.1 * i as f64;
                    let xi = Interval::hull_of(xl(s), xh(s));
                    let yi = Interval::hull_of(yl(s), yh(s));
                    if xh(s) < xl(s) || yh(s) < yl(s) {
                        continue;
                    }
                    let exact = apply(op, xi, yi);
                    if !(exact.lo.is_finite() && exact.hi.is_finite()) {
                        continue;
                    }
                    let (lo, hi) = (known_at(&band.lo, s), known_at(&band.hi, s));
                    assert!(
                        lo.0 <= exact.lo + 1e-9,
                        "{op:?} trial {trial} s {s}: lower end {lo:?} above {exact:?}"
                    );
                    assert!(
                        hi.1 >= exact.hi - 1e-9,
                        "{op:?} trial {trial} s {s}: upper end {hi:?} below {exact:?}"
                    );
                    checked += 1;
                }
            }
        }
        assert!(checked > 100_000, "{checked}");
    }

    #[test]
    fn scaling_by_a_constant_interval_bounds_the_product_as_tightly_as_the_general_rule() {
        // a * [lo(s), hi(s)] for constants of every sign (zero and signed zeros too: a [0, 0]
        // Jacobian entry once recursed forever) against the product's interval rule at each s,
        // and never looser than the general band product with the constant as a band
        let mut rnd = uniform(777);
        let consts = [(0.0, 0.0), (-0.0, 0.0), (-0.0, -0.0), (0.0, 2.0), (-2.0, 0.0), (-1.0, 3.0), (2.0, 2.0), (-3.0, -1.0), (0.5, 4.0), (-4.0, 0.25)];
        let mut checked = 0;
        for trial in 0..300 {
            let c0 = 2.0 * rnd() - 1.0;
            let (c1, c2) = (0.6 * (rnd() - 0.5), 0.2 * (rnd() - 0.5));
            let width = if trial % 4 == 0 { 0.0 } else { 0.5 * rnd() };
            let (lo, flo) = quad([c0, c1, c2]);
            let (hi, fhi) = quad([c0 + width + 0.05, c1 + 0.05 * (rnd() - 0.5), c2]);
            let bands = [Band { lo, hi }, Band::point(lo)];
            for (k, x) in bands.iter().enumerate() {
                for &(a0, a1) in &consts {
                    let a = Interval { lo: a0, hi: a1 };
                    let (scaled, general) = (x.scale(a), Band::constant(a).mul(*x));
                    for i in 0..=20 {
                        let s = -1.0 + 0.1 * i as f64;
                        let xi = if k == 0 { Interval::hull_of(flo(s), fhi(s)) } else { Interval::point(flo(s)) };
                        if k == 0 && fhi(s) < flo(s) {
                            continue;
                        }
                        let exact = a.mul(xi);
                        let (l, h) = (known_at(&scaled.lo, s).0, known_at(&scaled.hi, s).1);
                        assert!(l <= exact.lo + 1e-12 && h >= exact.hi - 1e-12, "a {a:?} trial {trial} s {s}: [{l}, {h}] misses {exact:?}");
                        let (gl, gh) = (known_at(&general.lo, s).0, known_at(&general.hi, s).1);
                        assert!(l >= gl - 1e-9 && h <= gh + 1e-9, "a {a:?} trial {trial} s {s}: [{l}, {h}] looser than [{gl}, {gh}]");
                        checked += 1;
                    }
                }
            }
        }
        assert!(checked > 100_000, "{checked}");
    }
}
