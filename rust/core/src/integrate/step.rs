//! One integrator step of a vector field (Euler, classic RK4) and its truncation-error estimate.

use super::*;

pub(super) struct Rk4Scratch {
    pub(super) k1: Vec<f64>,
    pub(super) k2: Vec<f64>,
    pub(super) k3: Vec<f64>,
    pub(super) k4: Vec<f64>,
    pub(super) tmp: Vec<f64>,
}

impl Rk4Scratch {
    pub(super) fn new(len: usize) -> Rk4Scratch {
        Rk4Scratch { k1: vec![0.0; len], k2: vec![0.0; len], k3: vec![0.0; len], k4: vec![0.0; len], tmp: vec![0.0; len] }
    }
}

/// A right-hand side `ds = f(s, t, u)` for the steppers.
pub(super) trait VectorField<U: ?Sized> {
    fn eval(&mut self, s: &[f64], t: f64, u: &U, ds: &mut [f64]);
}

impl<U: ?Sized, F: FnMut(&[f64], f64, &U, &mut [f64])> VectorField<U> for F {
    #[inline(always)]
    fn eval(&mut self, s: &[f64], t: f64, u: &U, ds: &mut [f64]) {
        self(s, t, u, ds)
    }
}

/// One Euler step from `s` into `out`.
#[inline(always)]
pub(super) fn euler_step<F: VectorField<U>, U: ?Sized>(f: &mut F, s: &[f64], out: &mut [f64], t: f64, h: f64, u: &U, sc: &mut Rk4Scratch) {
    f.eval(s, t, u, &mut sc.k1);
    for ((o, x), d) in out.iter_mut().zip(s).zip(&sc.k1) {
        *o = x + h * d;
    }
}

/// One classic RK4 step from `s` into `out`.
#[inline(always)]
pub(super) fn rk4_step<F: VectorField<U>, U: ?Sized>(f: &mut F, s: &[f64], out: &mut [f64], t: f64, h: f64, u: &U, sc: &mut Rk4Scratch) {
    f.eval(s, t, u, &mut sc.k1);
    rk4_after_k1(f, s, out, t, h, u, sc);
}

/// [`rk4_step`] with the first stage `sc.k1` already there.
#[inline(always)]
pub(super) fn rk4_after_k1<F: VectorField<U>, U: ?Sized>(f: &mut F, s: &[f64], out: &mut [f64], t: f64, h: f64, u: &U, sc: &mut Rk4Scratch) {
    // `s + c k` elementwise (zipped: no bounds checks, vectorized); `c` is the product the
    // expression `s + 0.5 * h * k` forms first, so the bits are the same
    fn stage(tmp: &mut [f64], s: &[f64], c: f64, k: &[f64]) {
        for ((o, &x), &d) in tmp.iter_mut().zip(s).zip(k) {
            *o = x + c * d;
        }
    }
    stage(&mut sc.tmp, s, 0.5 * h, &sc.k1);
    f.eval(&sc.tmp, t + 0.5 * h, u, &mut sc.k2);
    stage(&mut sc.tmp, s, 0.5 * h, &sc.k2);
    f.eval(&sc.tmp, t + 0.5 * h, u, &mut sc.k3);
    stage(&mut sc.tmp, s, h, &sc.k3);
    f.eval(&sc.tmp, t + h, u, &mut sc.k4);
    let c = h / 6.0;
    let ks = sc.k1.iter().zip(&sc.k2).zip(sc.k3.iter().zip(&sc.k4));
    for ((o, &x), ((&k1, &k2), (&k3, &k4))) in out.iter_mut().zip(s).zip(ks) {
        *o = x + c * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
    }
}

/// The step's truncation-error estimate in component `i` (the `inflate` widening): for RK4 the
/// difference to an embedded third-order solution, from the stages in `sc` and the field at the
/// new state in `sc.tmp`; for Euler the change of the slope over the step.
#[inline(always)]
pub(super) fn truncation_estimate(method: Method, h: f64, sc: &Rk4Scratch, i: usize) -> f64 {
    match method {
        Method::Euler => (h * (sc.k1[i] - sc.tmp[i])).abs(),
        Method::Rk4 | Method::Validated => {
            (h / 6.0 * (sc.k4[i] - sc.tmp[i])).abs() + (h / 12.0 * (sc.k1[i] - sc.k2[i] - sc.k3[i] + sc.tmp[i])).abs()
        }
    }
}
