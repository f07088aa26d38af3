//! Fixed-step Euler / RK4 on the 2n-dimensional embedding (box tubes) and on the tape itself
//! (point trajectories of the true system), single and batched (rayon).
//!
//! The tube is the numerical solution of the embedding ODE; like every fixed-step method it
//! carries the integrator's truncation error (O(dt^4) for RK4), which the tests bound by Monte
//! Carlo against a finer simulation of the true system.

use crate::embed::Embedding;
use crate::interval::Interval;
use crate::tape::Tape;
use rayon::prelude::*;
use std::fmt;

/// Integration scheme.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    Euler,
    Rk4,
}

/// Zero-order-hold input intervals: `rows` rows of `m` values (1 row = constant input).
#[derive(Clone, Copy, Debug)]
pub struct Inputs<'a> {
    pub lo: &'a [f64],
    pub hi: &'a [f64],
    pub rows: usize,
    pub m: usize,
}

impl<'a> Inputs<'a> {
    pub fn constant(lo: &'a [f64], hi: &'a [f64]) -> Inputs<'a> {
        Inputs { lo, hi, rows: 1, m: lo.len() }
    }
    #[inline]
    fn row(&self, k: usize, out: &mut [Interval]) {
        let r = if self.rows == 1 { 0 } else { k };
        for j in 0..self.m {
            out[j] = Interval { lo: self.lo[r * self.m + j], hi: self.hi[r * self.m + j] };
        }
    }
}

/// Step size, number of steps and sub-step samples of a tube.
#[derive(Clone, Copy, Debug)]
pub struct ReachSpec {
    pub dt: f64,
    pub steps: usize,
    /// Extra boxes recorded inside every step: the step is integrated as `substeps + 1` equal
    /// micro-steps and the boxes between them are kept (safety checks between samples, ch. 3).
    pub substeps: usize,
    pub method: Method,
    pub t0: f64,
    /// Widen every step outward by an estimate of its truncation error (see [`reach`]).
    pub inflate: bool,
}

#[derive(Clone, Debug, PartialEq)]
pub enum ReachError {
    /// The lower end passed the upper end: the step is too large for the embedding's contraction.
    Inverted { step: usize, state: usize, lo: f64, hi: f64 },
    /// A bound became infinite or NaN (disturbance bounds outside their table, a division by an
    /// interval containing 0, a domain error, or a diverging system).
    Unbounded { step: usize, state: usize },
    /// The bounds of disturbance `disturbance` were infinite on the box entering `step`.
    DisturbanceUnbounded { step: usize, disturbance: usize },
    Args(String),
}

impl fmt::Display for ReachError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ReachError::Inverted { step, state, lo, hi } => write!(
                f,
                "the tube's lower end passed its upper end in state {state} at step {step} \
                 (lower {lo}, upper {hi}): dt is too large for this system, reduce dt or use substeps"
            ),
            ReachError::Unbounded { step, state } => write!(
                f,
                "the tube became unbounded in state {state} at step {step}: a disturbance bound is \
                 infinite (query outside its grid?), a division by an interval containing 0, a \
                 function outside its domain, or the system diverges"
            ),
            ReachError::DisturbanceUnbounded { step, disturbance } => write!(
                f,
                "the tube became unbounded at step {step}: the bounds of disturbance {disturbance} \
                 are infinite on the box entering that step (the box left the grid of its table; \
                 widen the grid or give finite 'outside' bounds)"
            ),
            ReachError::Args(s) => write!(f, "{s}"),
        }
    }
}

impl std::error::Error for ReachError {}

/// A computed tube: row-major `(steps + 1, n)` sample boxes and `(steps, substeps, n)` inner boxes.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TubeData {
    pub lower: Vec<f64>,
    pub upper: Vec<f64>,
    pub inner_lower: Vec<f64>,
    pub inner_upper: Vec<f64>,
}

fn check_spec(spec: &ReachSpec) -> Result<(), ReachError> {
    if !(spec.dt.is_finite() && spec.dt > 0.0) {
        return Err(ReachError::Args(format!("dt must be a positive finite number, got {}", spec.dt)));
    }
    if !spec.t0.is_finite() {
        return Err(ReachError::Args(format!("t0 must be finite, got {}", spec.t0)));
    }
    Ok(())
}

/// Box tube of the embedding from `[x0_lo, x0_hi]` (Theorem 1 / Theorem 5 by the embedding's mode).
///
/// With `spec.inflate` every (micro-)step is widened outward, per embedding component, by an
/// estimate of its truncation error built from its stages and `k5 = e(t + h, s_new)`:
///
/// * RK4: `h/6 |k4 - k5|` (RK4 against its embedded third-order pair with weights
///   (1/6, 1/3, 1/3, 0, 1/6)) plus `h/12 |k1 - k2 - k3 + k5|`, a second difference of the field
///   over the step. The second term is O(h^3) where the embedding is smooth but O(h^2) across a
///   kink (a min / max / abs switching branch, a product changing sign case, a critical point of
///   sin entering a face), exactly where fixed-step RK4 loses its order and the first term sees
///   nothing. Measured cost on the test models: tubes about 1e-6 wider at dt = 0.01.
/// * Euler: `h |k1 - k2|`, twice the Euler-against-Heun estimate: Euler's global error also
///   carries the O(h^3) local terms that estimate leaves out (once is not enough on the quadrotor).
///
/// This is an estimate, not a validated enclosure; the Monte Carlo tests check it.
pub fn reach(
    emb: &Embedding,
    x0_lo: &[f64],
    x0_hi: &[f64],
    inputs: &Inputs,
    spec: &ReachSpec,
) -> Result<TubeData, ReachError> {
    check_spec(spec)?;
    let tape = emb.tape();
    let n = tape.n();
    if x0_lo.len() != n || x0_hi.len() != n {
        return Err(ReachError::Args(format!("initial box must have {n} entries")));
    }
    if inputs.m != tape.m() || (inputs.rows != 1 && inputs.rows < spec.steps) {
        return Err(ReachError::Args(format!(
            "inputs must have m = {} columns and 1 or {} rows",
            tape.m(),
            spec.steps
        )));
    }
    let micro = spec.substeps + 1;
    let h = spec.dt / micro as f64;
    let mut ws = emb.workspace();
    let mut u = vec![Interval::point(0.0); tape.m()];
    let mut s = vec![0.0; 2 * n];
    s[..n].copy_from_slice(x0_lo);
    s[n..].copy_from_slice(x0_hi);
    let mut out = TubeData {
        lower: Vec::with_capacity((spec.steps + 1) * n),
        upper: Vec::with_capacity((spec.steps + 1) * n),
        inner_lower: Vec::with_capacity(spec.steps * spec.substeps * n),
        inner_upper: Vec::with_capacity(spec.steps * spec.substeps * n),
    };
    out.lower.extend_from_slice(&s[..n]);
    out.upper.extend_from_slice(&s[n..]);
    let mut scratch = Rk4Scratch::new(2 * n);
    let mut prev = s.clone();
    let mut field = |st: &[f64], t: f64, u: &[Interval], ds: &mut [f64]| {
        let (lo, hi) = st.split_at(n);
        let (dlo, dhi) = ds.split_at_mut(n);
        emb.eval(lo, hi, u, t, &mut ws, dlo, dhi);
    };
    for k in 0..spec.steps {
        inputs.row(k, &mut u);
        let tk = spec.t0 + k as f64 * spec.dt;
        for j in 0..micro {
            let t = tk + j as f64 * h;
            prev.copy_from_slice(&s);
            match spec.method {
                Method::Euler => euler_step(&mut field, &mut s, t, h, &u, &mut scratch),
                Method::Rk4 => rk4_step(&mut field, &mut s, t, h, &u, &mut scratch),
            }
            if spec.inflate && s.iter().all(|v| v.is_finite()) {
                field(&s, t + h, &u, &mut scratch.tmp);
                let sc = &scratch;
                let err = |i: usize| match spec.method {
                    Method::Euler => (h * (sc.k1[i] - sc.tmp[i])).abs(),
                    Method::Rk4 => {
                        (h / 6.0 * (sc.k4[i] - sc.tmp[i])).abs()
                            + (h / 12.0 * (sc.k1[i] - sc.k2[i] - sc.k3[i] + sc.tmp[i])).abs()
                    }
                };
                for i in 0..n {
                    let (el, eh) = (err(i), err(n + i));
                    s[i] -= el;
                    s[n + i] += eh;
                }
            }
            for i in 0..n {
                let (lo, hi) = (s[i], s[n + i]);
                if !(lo.is_finite() && hi.is_finite()) {
                    let mut wb = vec![Interval::point(0.0); tape.p()];
                    emb.box_bounds(&prev[..n], &prev[n..], &u, &mut wb);
                    if let Some(d) = wb.iter().position(|b| !b.is_finite()) {
                        return Err(ReachError::DisturbanceUnbounded { step: k + 1, disturbance: d });
                    }
                    return Err(ReachError::Unbounded { step: k + 1, state: i });
                }
                if lo > hi {
                    return Err(ReachError::Inverted { step: k + 1, state: i, lo, hi });
                }
            }
            if j + 1 < micro {
                out.inner_lower.extend_from_slice(&s[..n]);
                out.inner_upper.extend_from_slice(&s[n..]);
            }
        }
        out.lower.extend_from_slice(&s[..n]);
        out.upper.extend_from_slice(&s[n..]);
    }
    Ok(out)
}

/// One problem of a batch: which embedding, initial box and inputs.
#[derive(Clone, Copy, Debug)]
pub struct BatchItem<'a> {
    pub embedding: usize,
    pub x0_lo: &'a [f64],
    pub x0_hi: &'a [f64],
    pub inputs: Inputs<'a>,
}

/// Tubes for many problems in parallel (rayon); results in input order.
pub fn reach_batch(
    embeddings: &[Embedding],
    items: &[BatchItem],
    spec: &ReachSpec,
) -> Vec<Result<TubeData, ReachError>> {
    items
        .par_iter()
        .map(|it| match embeddings.get(it.embedding) {
            Some(e) => reach(e, it.x0_lo, it.x0_hi, &it.inputs, spec),
            None => Err(ReachError::Args(format!("no embedding {}", it.embedding))),
        })
        .collect()
}

struct Rk4Scratch {
    k1: Vec<f64>,
    k2: Vec<f64>,
    k3: Vec<f64>,
    k4: Vec<f64>,
    tmp: Vec<f64>,
}

impl Rk4Scratch {
    fn new(len: usize) -> Rk4Scratch {
        Rk4Scratch { k1: vec![0.0; len], k2: vec![0.0; len], k3: vec![0.0; len], k4: vec![0.0; len], tmp: vec![0.0; len] }
    }
}

#[inline]
fn euler_step<F, U: ?Sized>(f: &mut F, s: &mut [f64], t: f64, h: f64, u: &U, sc: &mut Rk4Scratch)
where
    F: FnMut(&[f64], f64, &U, &mut [f64]),
{
    f(s, t, u, &mut sc.k1);
    for (x, d) in s.iter_mut().zip(&sc.k1) {
        *x += h * d;
    }
}

#[inline]
fn rk4_step<F, U: ?Sized>(f: &mut F, s: &mut [f64], t: f64, h: f64, u: &U, sc: &mut Rk4Scratch)
where
    F: FnMut(&[f64], f64, &U, &mut [f64]),
{
    let len = s.len();
    f(s, t, u, &mut sc.k1);
    for i in 0..len {
        sc.tmp[i] = s[i] + 0.5 * h * sc.k1[i];
    }
    f(&sc.tmp, t + 0.5 * h, u, &mut sc.k2);
    for i in 0..len {
        sc.tmp[i] = s[i] + 0.5 * h * sc.k2[i];
    }
    f(&sc.tmp, t + 0.5 * h, u, &mut sc.k3);
    for i in 0..len {
        sc.tmp[i] = s[i] + h * sc.k3[i];
    }
    f(&sc.tmp, t + h, u, &mut sc.k4);
    for i in 0..len {
        s[i] += h / 6.0 * (sc.k1[i] + 2.0 * sc.k2[i] + 2.0 * sc.k3[i] + sc.k4[i]);
    }
}

#[derive(Clone, Debug, PartialEq)]
pub enum SimError {
    NotFinite { step: usize, state: usize },
    Args(String),
}

impl fmt::Display for SimError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SimError::NotFinite { step, state } => write!(
                f,
                "the trajectory became NaN or infinite in state {state} at step {step} \
                 (a function outside its domain, a division by 0, or a diverging system)"
            ),
            SimError::Args(s) => write!(f, "{s}"),
        }
    }
}

impl std::error::Error for SimError {}

/// Point trajectory of the tape: `steps` steps of `dt`, each integrated with `substeps` RK4
/// micro-steps with `u` and `w` held (zero-order hold; `rows == 1` means constant). Returns the
/// `(steps + 1, n)` samples, row-major.
#[allow(clippy::too_many_arguments)]
pub fn simulate(
    tape: &Tape,
    params: &[f64],
    x0: &[f64],
    u: &[f64],
    u_rows: usize,
    w: &[f64],
    w_rows: usize,
    dt: f64,
    steps: usize,
    substeps: usize,
    t0: f64,
) -> Result<Vec<f64>, SimError> {
    let (n, m, p) = (tape.n(), tape.m(), tape.p());
    if params.len() != tape.n_params() {
        return Err(SimError::Args(format!("expected {} parameter values, got {}", tape.n_params(), params.len())));
    }
    if x0.len() != n || u.len() != u_rows * m || w.len() != w_rows * p {
        return Err(SimError::Args("simulate: array sizes do not match n, m, p".into()));
    }
    if !(dt.is_finite() && dt > 0.0) || substeps == 0 {
        return Err(SimError::Args(format!("dt must be positive and substeps >= 1, got dt = {dt}, substeps = {substeps}")));
    }
    let h = dt / substeps as f64;
    let mut v = vec![0.0; tape.len()];
    let mut s = x0.to_vec();
    let mut out = Vec::with_capacity((steps + 1) * n);
    out.extend_from_slice(&s);
    let mut sc = Rk4Scratch::new(n);
    for k in 0..steps {
        let ur = if u_rows <= 1 { 0 } else { k.min(u_rows - 1) };
        let wr = if w_rows <= 1 { 0 } else { k.min(w_rows - 1) };
        let uk = &u[ur * m..ur * m + m];
        let wk = &w[wr * p..wr * p + p];
        let mut field = |st: &[f64], t: f64, _: &(), ds: &mut [f64]| {
            tape.eval_point_outputs(st, uk, wk, t, params, &mut v, ds);
        };
        for j in 0..substeps {
            rk4_step(&mut field, &mut s, t0 + k as f64 * dt + j as f64 * h, h, &(), &mut sc);
        }
        if let Some(i) = s.iter().position(|x| !x.is_finite()) {
            return Err(SimError::NotFinite { step: k + 1, state: i });
        }
        out.extend_from_slice(&s);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bounds::Bounds;
    use crate::embed::DisturbanceMode;
    use crate::tape::Op::*;

    #[test]
    fn linear_decay_tube_matches_exact_solution() {
        // x' = -x + w, w in [-0.5, 0.5]: exact tube lo(t) = -0.5 + (lo0 + 0.5) e^{-t}
        let tape = Tape::new(vec![X(0), W(0), Neg(0), Add(2, 1)], vec![3], 1, 0, 1, 0).unwrap();
        let b = Bounds::constant(&[Interval { lo: -0.5, hi: 0.5 }]);
        let emb = Embedding::new(&tape, &b, &[], DisturbanceMode::Box).unwrap();
        let spec = ReachSpec { dt: 0.01, steps: 100, substeps: 0, method: Method::Rk4, t0: 0.0, inflate: false };
        let tube = reach(&emb, &[1.0], &[2.0], &Inputs::constant(&[], &[]), &spec).unwrap();
        let e = (-1.0f64).exp();
        assert!((tube.lower[100] - (-0.5 + 1.5 * e)).abs() < 1e-9);
        assert!((tube.upper[100] - (0.5 + 1.5 * e)).abs() < 1e-9);
        let spec2 = ReachSpec { substeps: 3, ..spec };
        let t2 = reach(&emb, &[1.0], &[2.0], &Inputs::constant(&[], &[]), &spec2).unwrap();
        assert_eq!(t2.inner_lower.len(), 300);
        assert!((t2.lower[100] - tube.lower[100]).abs() < 1e-9);
        let inflated = reach(&emb, &[1.0], &[2.0], &Inputs::constant(&[], &[]), &ReachSpec { inflate: true, ..spec }).unwrap();
        assert!(inflated.lower[100] <= tube.lower[100] && inflated.upper[100] >= tube.upper[100]);
        assert!(inflated.upper[100] - tube.upper[100] < 1e-5);
        let tb = reach_batch(&[emb], &[BatchItem { embedding: 0, x0_lo: &[1.0], x0_hi: &[2.0], inputs: Inputs::constant(&[], &[]) }], &spec);
        assert_eq!(tb[0].as_ref().unwrap(), &tube);
    }

    #[test]
    fn inversion_and_blowup_are_reported() {
        let tape = Tape::new(vec![X(0), Const(-300.0), Mul(1, 0)], vec![2], 1, 0, 0, 0).unwrap();
        let b = Bounds::constant(&[]);
        let emb = Embedding::new(&tape, &b, &[], DisturbanceMode::Box).unwrap();
        let spec = ReachSpec { dt: 0.1, steps: 10, substeps: 0, method: Method::Euler, t0: 0.0, inflate: false };
        let r = reach(&emb, &[-1.0], &[1.0], &Inputs::constant(&[], &[]), &spec);
        assert!(matches!(r, Err(ReachError::Inverted { .. })));
        let tape = Tape::new(vec![X(0), Sqrt(0)], vec![1], 1, 0, 0, 0).unwrap();
        let emb = Embedding::new(&tape, &b, &[], DisturbanceMode::Box).unwrap();
        let r = reach(&emb, &[-3.0], &[-2.0], &Inputs::constant(&[], &[]), &spec);
        assert!(matches!(r, Err(ReachError::Unbounded { .. })));
    }

    #[test]
    fn simulate_harmonic_oscillator() {
        let tape = Tape::new(vec![X(0), X(1), Neg(0)], vec![1, 2], 2, 0, 0, 0).unwrap();
        let tr = simulate(&tape, &[], &[1.0, 0.0], &[], 1, &[], 1, 0.01, 100, 4, 0.0).unwrap();
        assert!((tr[200] - 1.0f64.cos()).abs() < 1e-12);
        assert!((tr[201] + 1.0f64.sin()).abs() < 1e-12);
    }
}
