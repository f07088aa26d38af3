//! Fixed-step Euler / RK4 on the 2n-dimensional embedding (box tubes) and on the tape itself
//! (point trajectories of the true system), single and batched: a batch runs its problems
//! [`LANES`] at a time in lock-step per rayon task ([`reach_lanes`]), a single tube is one lane.
//!
//! The tube is the numerical solution of the embedding ODE; like every fixed-step method it
//! carries the integrator's truncation error (O(dt^4) for RK4), which the tests bound by Monte
//! Carlo against a finer simulation of the true system.

use crate::embed::{Embedding, LaneWorkspace, Workspace};
use crate::interval::Interval;
use crate::tape::Tape;
use rayon::prelude::*;
use std::fmt;

/// Integration scheme.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    Euler,
    Rk4,
    /// Boxes proven to contain every true trajectory (see [`validated`]); tubes of the natural
    /// embedding only ([`reach`], [`reach_batch`]).
    Validated,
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
    /// Which boxes the tube keeps (the integration is the same whichever).
    pub record: Record,
}

/// Which sample boxes a tube keeps: every one, every k-th (from the first, plus the last), or the
/// last only. The inner boxes of a step are kept when the sample that ends it is, so a tube's
/// rows are a subsequence of the full tube's, bit for bit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Record {
    All,
    Every(usize),
    Final,
}

impl Record {
    /// Is sample `k` of a tube of `steps` steps kept?
    #[inline]
    pub fn keeps(self, k: usize, steps: usize) -> bool {
        match self {
            Record::All => true,
            Record::Every(e) => k % e == 0 || k == steps,
            Record::Final => k == steps,
        }
    }
    /// The row of sample `k`, if kept.
    #[inline]
    pub fn row(self, k: usize, steps: usize) -> Option<usize> {
        match self {
            Record::All => Some(k),
            Record::Every(e) if k % e == 0 => Some(k / e),
            Record::Every(e) if k == steps => Some(steps / e + 1),
            Record::Final if k == steps => Some(0),
            _ => None,
        }
    }
    /// The inner row of step `k` (between samples k and k + 1), if kept.
    #[inline]
    pub fn inner_row(self, k: usize, steps: usize) -> Option<usize> {
        let first = self.keeps(0, steps) as usize;
        self.row(k + 1, steps).map(|r| r - first)
    }
    /// Sample rows kept of a tube of `steps` steps.
    pub fn rows(self, steps: usize) -> usize {
        match self {
            Record::All => steps + 1,
            Record::Every(e) => steps / e + 1 + (steps % e != 0) as usize,
            Record::Final => 1,
        }
    }
    /// Steps whose inner boxes are kept.
    pub fn inner_rows(self, steps: usize) -> usize {
        self.rows(steps) - self.keeps(0, steps) as usize
    }
    /// The sample indices kept, in order.
    pub fn samples(self, steps: usize) -> Vec<usize> {
        (0..=steps).filter(|&k| self.keeps(k, steps)).collect()
    }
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
    /// The call was stopped through its [`Watch`] before it finished.
    Interrupted,
    /// A validated step could not be proven even after [`validated::HALVINGS`] halvings.
    NotValidated { step: usize },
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
            ReachError::Interrupted => write!(f, "interrupted"),
            ReachError::NotValidated { step } => write!(
                f,
                "the validated tube could not prove step {step} (its enclosure test failed with the \
                 step halved {} times): reduce dt, or the system is not Lipschitz there \
                 (a division by an interval reaching 0, a square root at 0, a pole of tan)",
                validated::HALVINGS
            ),
            ReachError::Args(s) => write!(f, "{s}"),
        }
    }
}

impl std::error::Error for ReachError {}

impl ReachError {
    /// The error with its step counted from `by` steps earlier (a piece of a longer tube).
    pub fn after(self, by: usize) -> ReachError {
        match self {
            ReachError::Inverted { step, state, lo, hi } => ReachError::Inverted { step: step + by, state, lo, hi },
            ReachError::Unbounded { step, state } => ReachError::Unbounded { step: step + by, state },
            ReachError::DisturbanceUnbounded { step, disturbance } => ReachError::DisturbanceUnbounded { step: step + by, disturbance },
            ReachError::NotValidated { step } => ReachError::NotValidated { step: step + by },
            e => e,
        }
    }
}

/// A computed tube: row-major `(rows, n)` sample boxes and `(inner rows, substeps, n)` inner boxes
/// (`(steps + 1, n)` and `(steps, substeps, n)` when every box is kept, see [`Record`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TubeData {
    pub lower: Vec<f64>,
    pub upper: Vec<f64>,
    pub inner_lower: Vec<f64>,
    pub inner_upper: Vec<f64>,
    /// `method = Validated` only: the hull of the boxes over each whole step, `(inner rows, n)`
    /// (one row per step whose inner boxes the record keeps); empty otherwise.
    pub step_lower: Vec<f64>,
    pub step_upper: Vec<f64>,
}

impl ReachSpec {
    /// Sample and inner ends of one tube end of `n` states as `record` keeps them.
    pub fn sizes(&self, n: usize) -> (usize, usize) {
        (self.record.rows(self.steps) * n, self.record.inner_rows(self.steps) * self.substeps * n)
    }
    /// Step-enclosure ends of one tube end (validated tubes; 0 otherwise).
    pub fn step_size(&self, n: usize) -> usize {
        if self.method == Method::Validated { self.record.inner_rows(self.steps) * n } else { 0 }
    }
}

/// `dt` positive and finite, `t0` finite.
pub fn check_spec(spec: &ReachSpec) -> Result<(), ReachError> {
    if !(spec.dt.is_finite() && spec.dt > 0.0) {
        return Err(ReachError::Args(format!("dt must be a positive finite number, got {}", spec.dt)));
    }
    if !spec.t0.is_finite() {
        return Err(ReachError::Args(format!("t0 must be finite, got {}", spec.t0)));
    }
    if spec.record == Record::Every(0) {
        return Err(ReachError::Args("record: every k-th box needs k >= 1".into()));
    }
    Ok(())
}

/// The integrators that keep every box (the Jacobian-based, controlled and sensitivity tubes)
/// refuse other records.
pub(crate) fn check_records_all(spec: &ReachSpec, what: &str) -> Result<(), ReachError> {
    not_validated(spec, what)?;
    check_record_all(spec, what)
}

/// `record` is all (for the integrators that keep every box).
pub(crate) fn check_record_all(spec: &ReachSpec, what: &str) -> Result<(), ReachError> {
    if spec.record != Record::All {
        return Err(ReachError::Args(format!("{what} keeps every box: record must be all")));
    }
    Ok(())
}

/// The integrators other than the natural embedding's tubes have no validated mode (they refuse it
/// up front; their RK4 arms also match `Validated`, the candidate step of a validated tube).
pub(crate) fn not_validated(spec: &ReachSpec, what: &str) -> Result<(), ReachError> {
    if spec.method == Method::Validated {
        return Err(ReachError::Args(format!("method 'validated' is not available for {what}: use 'rk4' or 'euler'")));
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
    let problem = Problem { x0_lo, x0_hi, inputs: *inputs };
    let mut tube = TubeData::zeros(emb.tape().n(), spec);
    let out = tube.as_out();
    reach_lanes(emb, &[problem], spec, vec![out], Watch::idle()).pop().expect("one result per problem")?;
    Ok(tube)
}

/// Where one problem's tube is written, row-major: `(steps + 1) * n` sample ends and
/// `steps * substeps * n` inner ends (see [`TubeData`]).
pub struct TubeOut<'a> {
    pub lower: &'a mut [f64],
    pub upper: &'a mut [f64],
    pub inner_lower: &'a mut [f64],
    pub inner_upper: &'a mut [f64],
    /// [`ReachSpec::step_size`] step-enclosure ends (empty unless validated).
    pub step_lower: &'a mut [f64],
    pub step_upper: &'a mut [f64],
}

impl TubeData {
    /// A tube of zeros of the size `spec` gives for `n` states.
    pub fn zeros(n: usize, spec: &ReachSpec) -> TubeData {
        let (rows, inner) = spec.sizes(n);
        let st = spec.step_size(n);
        TubeData {
            lower: vec![0.0; rows],
            upper: vec![0.0; rows],
            inner_lower: vec![0.0; inner],
            inner_upper: vec![0.0; inner],
            step_lower: vec![0.0; st],
            step_upper: vec![0.0; st],
        }
    }
    pub fn as_out(&mut self) -> TubeOut<'_> {
        TubeOut {
            lower: &mut self.lower,
            upper: &mut self.upper,
            inner_lower: &mut self.inner_lower,
            inner_upper: &mut self.inner_upper,
            step_lower: &mut self.step_lower,
            step_upper: &mut self.step_upper,
        }
    }

    /// Keep the first `steps` steps (`steps + 1` samples) of a tube of `n` states.
    pub fn truncate(&mut self, steps: usize, n: usize, substeps: usize) {
        self.lower.truncate((steps + 1) * n);
        self.upper.truncate((steps + 1) * n);
        self.inner_lower.truncate(steps * substeps * n);
        self.inner_upper.truncate(steps * substeps * n);
        if !self.step_lower.is_empty() {
            self.step_lower.truncate(steps * n);
            self.step_upper.truncate(steps * n);
        }
    }

    /// Record the box `s = [lo (n), hi (n), ...]` after micro-step `jm` of step `k` when it is an
    /// inner box (not the step's last micro-step).
    pub(crate) fn record_inner(&mut self, s: &[f64], n: usize, k: usize, jm: usize, spec: &ReachSpec) {
        if jm < spec.substeps {
            let at = (k * spec.substeps + jm) * n;
            self.inner_lower[at..at + n].copy_from_slice(&s[..n]);
            self.inner_upper[at..at + n].copy_from_slice(&s[n..2 * n]);
        }
    }
}

/// The errors of a box `s = [lo (n), hi (n), ...]` entering `step`: an end not finite, or the ends
/// crossed.
pub(crate) fn check_box(s: &[f64], n: usize, step: usize) -> Result<(), ReachError> {
    for i in 0..n {
        let (lo, hi) = (s[i], s[n + i]);
        if !(lo.is_finite() && hi.is_finite()) {
            return Err(ReachError::Unbounded { step, state: i });
        }
        if lo > hi {
            return Err(ReachError::Inverted { step, state: i, lo, hi });
        }
    }
    Ok(())
}

/// Is an end of the box `s = [lo (n), hi (n), ...]` `eps` or more from the reference `xr` (eq.
/// 6.13's exit)?
pub(crate) fn leaves(s: &[f64], xr: &[f64], eps: f64) -> bool {
    let n = xr.len();
    (0..n).any(|i| xr[i] - s[i] >= eps || s[n + i] - xr[i] >= eps)
}

/// One tube problem: initial box and inputs.
#[derive(Clone, Copy, Debug)]
pub struct Problem<'a> {
    pub x0_lo: &'a [f64],
    pub x0_hi: &'a [f64],
    pub inputs: Inputs<'a>,
}

/// One problem of a batch: which embedding, initial box and inputs.
#[derive(Clone, Copy, Debug)]
pub struct BatchItem<'a> {
    pub embedding: usize,
    pub problem: Problem<'a>,
}

/// Problems of one embedding integrated in lock-step per thread: [`Embedding::eval_lanes`]
/// dispatches each op once for this many problems.
pub const LANES: usize = 32;

/// Tubes for many problems in parallel (rayon); results in input order. Problems of the same
/// embedding run [`LANES`] at a time in lock-step; each tube is bit for bit [`reach`]'s.
pub fn reach_batch(
    embeddings: &[Embedding],
    items: &[BatchItem],
    spec: &ReachSpec,
) -> Vec<Result<TubeData, ReachError>> {
    let mut tubes: Vec<TubeData> = items
        .iter()
        .map(|it| TubeData::zeros(embeddings.get(it.embedding).map_or(0, |e| e.tape().n()), spec))
        .collect();
    let outs = tubes.iter_mut().map(|t| t.as_out()).collect();
    let res = reach_batch_into(embeddings, items, spec, outs, Watch::idle());
    res.into_iter().zip(tubes).map(|(r, t)| r.map(|_| t)).collect()
}

/// [`reach_batch`] writing each tube into `outs[i]` (sized for its embedding's n and `spec`),
/// stopped and counted through `watch` (after a stop every unfinished problem is
/// [`ReachError::Interrupted`] and its output holds the rows written so far).
pub fn reach_batch_into(
    embeddings: &[Embedding],
    items: &[BatchItem],
    spec: &ReachSpec,
    outs: Vec<TubeOut>,
    watch: &Watch,
) -> Vec<Result<(), ReachError>> {
    assert_eq!(outs.len(), items.len(), "one output per problem");
    let mut outs: Vec<Option<TubeOut>> = outs.into_iter().map(Some).collect();
    let mut chunks = Vec::new();
    for e in 0..embeddings.len() {
        let mine: Vec<usize> = (0..items.len()).filter(|&i| items[i].embedding == e).collect();
        for c in mine.chunks(LANES) {
            let o: Vec<TubeOut> = c.iter().map(|&i| outs[i].take().expect("each output once")).collect();
            chunks.push((e, c.to_vec(), o));
        }
    }
    let bytes: usize = chunks.iter().flat_map(|c| &c.2).map(|o| 8 * (o.lower.len() + o.upper.len() + o.inner_lower.len() + o.inner_upper.len())).sum();
    let stream = bytes >= STREAM_BYTES;
    let done: Vec<(Vec<usize>, Vec<Result<(), ReachError>>)> = chunks
        .into_par_iter()
        .map(|(e, ix, o)| {
            let problems: Vec<Problem> = ix.iter().map(|&i| items[i].problem).collect();
            let res = lanes(&embeddings[e], &problems, spec, o, stream, watch);
            (ix, res)
        })
        .collect();
    let mut res: Vec<Result<(), ReachError>> = items
        .iter()
        .map(|it| Err(ReachError::Args(format!("no embedding {}", it.embedding))))
        .collect();
    for (ix, r) in done {
        for (i, r) in ix.into_iter().zip(r) {
            res[i] = r;
        }
    }
    res
}

fn check_problem(tape: &crate::tape::Tape, p: &Problem, spec: &ReachSpec) -> Result<(), ReachError> {
    let n = tape.n();
    if p.x0_lo.len() != n || p.x0_hi.len() != n {
        return Err(ReachError::Args(format!("initial box must have {n} entries")));
    }
    let i = &p.inputs;
    if i.m != tape.m() || (i.rows != 1 && i.rows < spec.steps) || i.lo.len() < i.rows * i.m || i.hi.len() < i.rows * i.m {
        return Err(ReachError::Args(format!(
            "inputs must have m = {} columns and 1 or {} rows",
            tape.m(),
            spec.steps
        )));
    }
    Ok(())
}

/// Tubes of several problems of one embedding, integrated in lock-step (the state is stored
/// state-major over the problems, so RK4 and the widening below are the single-problem
/// expressions per element), written to `outs`. A problem that fails stops being recorded and is
/// held at its last box; the others go on. `watch` stops and counts them (see [`Watch`]).
pub fn reach_lanes(emb: &Embedding, problems: &[Problem], spec: &ReachSpec, outs: Vec<TubeOut>, watch: &Watch) -> Vec<Result<(), ReachError>> {
    lanes(emb, problems, spec, outs, false, watch)
}

mod band;
mod lockstep;
pub mod validated;
pub mod controlled;
pub mod speeds;
pub mod mixed;
mod record;
mod simulate;
mod step;
mod watch;

use lockstep::*;
pub use simulate::{simulate, simulate_into, simulate_means_into, SimError};
pub use watch::{Blocks, Stopped, Watch};

#[cfg(test)]
mod tests {
    use super::record::{stream_copy, stream_fence};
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
        let spec = ReachSpec { dt: 0.01, steps: 100, substeps: 0, method: Method::Rk4, t0: 0.0, inflate: false, record: Record::All };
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
        let problem = Problem { x0_lo: &[1.0], x0_hi: &[2.0], inputs: Inputs::constant(&[], &[]) };
        let tb = reach_batch(&[emb], &[BatchItem { embedding: 0, problem }], &spec);
        assert_eq!(tb[0].as_ref().unwrap(), &tube);
    }

    #[test]
    fn inversion_and_blowup_are_reported() {
        let tape = Tape::new(vec![X(0), Const(-300.0), Mul(1, 0)], vec![2], 1, 0, 0, 0).unwrap();
        let b = Bounds::constant(&[]);
        let emb = Embedding::new(&tape, &b, &[], DisturbanceMode::Box).unwrap();
        let spec = ReachSpec { dt: 0.1, steps: 10, substeps: 0, method: Method::Euler, t0: 0.0, inflate: false, record: Record::All };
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

    /// x0' = x1, x1' = -x0 + w with w the GP mean at x0 (one observation): the stages see the
    /// mean at their own states (against a hand-written RK4); a constant mean is the held w.
    #[test]
    fn simulate_with_means_evaluates_them_at_every_stage() {
        use crate::means::{MeanCoord, MeanPart, PosteriorMeans};
        let tape = Tape::new(vec![X(0), X(1), W(0), Neg(0), Add(3, 2)], vec![1, 4], 2, 0, 1, 0).unwrap();
        let part = MeanPart { w: 0, coords: vec![MeanCoord::State(0)], length_scales: vec![0.8], signal_variance: 1.5,
                              centers: vec![0.5], alpha: vec![0.4], decay: None };
        let mut means = PosteriorMeans::new(1, vec![], vec![part]).unwrap();
        let (dt, steps) = (0.05, 40);
        let mut out = vec![0.0; (steps + 1) * 2];
        simulate_means_into(&tape, &[], &mut means, &[1.0, 0.0], dt, steps, 1, 0.0, Record::All, &mut out, Watch::idle()).unwrap();
        let w = |x: f64| 0.4 * (1.5 * (((x - 0.5) / 0.8) * ((x - 0.5) / 0.8) * -0.5).exp());
        let f = |s: [f64; 2]| [s[1], -s[0] + w(s[0])];
        let mut s = [1.0, 0.0];
        for k in 0..steps {
            let k1 = f(s);
            let k2 = f([s[0] + 0.5 * dt * k1[0], s[1] + 0.5 * dt * k1[1]]);
            let k3 = f([s[0] + 0.5 * dt * k2[0], s[1] + 0.5 * dt * k2[1]]);
            let k4 = f([s[0] + dt * k3[0], s[1] + dt * k3[1]]);
            for i in 0..2 {
                s[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
            assert!((out[2 * (k + 1)] - s[0]).abs() < 1e-13 && (out[2 * (k + 1) + 1] - s[1]).abs() < 1e-13, "step {k}");
        }
        let mut constant = PosteriorMeans::new(1, vec![(0, 0.3)], vec![]).unwrap();
        simulate_means_into(&tape, &[], &mut constant, &[1.0, 0.0], dt, steps, 2, 0.0, Record::All, &mut out, Watch::idle()).unwrap();
        assert_eq!(out, simulate(&tape, &[], &[1.0, 0.0], &[], 1, &[0.3], 1, dt, steps, 2, 0.0).unwrap());
        // a tape with inputs, or means of another p: an argument error, not a panic
        let with_u = Tape::new(vec![X(0), U(0)], vec![1], 1, 1, 1, 0).unwrap();
        let mut one = vec![0.0; steps + 1];
        assert!(simulate_means_into(&with_u, &[], &mut constant, &[1.0], dt, steps, 1, 0.0, Record::All, &mut one, Watch::idle()).is_err());
    }

    #[test]
    fn records_keep_rows_of_the_full_tube_bit_for_bit() {
        // the pendulum with an interval input, single and batched (streamed and not), with
        // substeps, for every kind of record; simulate's rows the same way
        let tape = Tape::new(vec![X(0), X(1), U(0), Sin(0), Const(-4.0), Mul(4, 3), Add(5, 2)], vec![1, 6], 2, 1, 0, 0).unwrap();
        let b = Bounds::constant(&[]);
        let emb = Embedding::new(&tape, &b, &[], DisturbanceMode::Face).unwrap();
        let (u_lo, u_hi) = ([-0.1], [0.1]);
        let problem = |i: usize| Problem { x0_lo: &X0[i], x0_hi: &X1[i], inputs: Inputs::constant(&u_lo, &u_hi) };
        const X0: [[f64; 2]; 40] = { let mut a = [[0.0; 2]; 40]; let mut i = 0; while i < 40 { a[i] = [0.02 * i as f64, -0.1]; i += 1; } a };
        const X1: [[f64; 2]; 40] = { let mut a = [[0.0; 2]; 40]; let mut i = 0; while i < 40 { a[i] = [0.02 * i as f64 + 0.05, 0.1]; i += 1; } a };
        for (steps, substeps) in [(37, 2), (40, 0), (1, 1), (0, 0)] {
            let all = ReachSpec { dt: 0.01, steps, substeps, method: Method::Rk4, t0: 0.0, inflate: true, record: Record::All };
            let full: Vec<TubeData> = (0..40).map(|i| { let p = problem(i); reach(&emb, p.x0_lo, p.x0_hi, &p.inputs, &all).unwrap() }).collect();
            let traj = simulate(&tape, &[], &X0[3], &[0.05], 1, &[], 0, 0.01, steps, 3, 0.0).unwrap();
            for record in [Record::Final, Record::Every(1), Record::Every(4), Record::Every(5), Record::Every(100)] {
                let spec = ReachSpec { record, ..all };
                let kept = record.samples(steps);
                assert_eq!(kept.len(), record.rows(steps));
                assert_eq!(*kept.last().unwrap(), steps, "the last sample is always kept");
                let check = |t: &TubeData, f: &TubeData| {
                    for (r, &k) in kept.iter().enumerate() {
                        assert_eq!(t.lower[r * 2..r * 2 + 2], f.lower[k * 2..k * 2 + 2], "{record:?} row {r}");
                        assert_eq!(t.upper[r * 2..r * 2 + 2], f.upper[k * 2..k * 2 + 2]);
                    }
                    let inner: Vec<usize> = (0..steps).filter(|&k| record.inner_row(k, steps).is_some()).collect();
                    assert_eq!(inner.len(), record.inner_rows(steps));
                    let w = substeps * 2;
                    for (r, &k) in inner.iter().enumerate() {
                        assert_eq!(record.inner_row(k, steps), Some(r));
                        assert!(record.keeps(k + 1, steps), "a step's inner boxes go with the sample ending it");
                        assert_eq!(t.inner_lower[r * w..(r + 1) * w], f.inner_lower[k * w..(k + 1) * w]);
                        assert_eq!(t.inner_upper[r * w..(r + 1) * w], f.inner_upper[k * w..(k + 1) * w]);
                    }
                    assert_eq!((t.lower.len(), t.inner_lower.len()), spec.sizes(2));
                };
                let items: Vec<BatchItem> = (0..40).map(|i| BatchItem { embedding: 0, problem: problem(i) }).collect();
                let batch = reach_batch(std::slice::from_ref(&emb), &items, &spec);
                let mut streamed: Vec<TubeData> = (0..40).map(|_| TubeData::zeros(2, &spec)).collect();
                let problems: Vec<Problem> = (0..40).map(problem).collect();
                for (c, t) in problems.chunks(LANES).zip(streamed.chunks_mut(LANES)) {
                    lanes(&emb, c, &spec, t.iter_mut().map(|t| t.as_out()).collect(), true, Watch::idle()).into_iter().for_each(|r| r.unwrap());
                }
                for i in 0..40 {
                    check(batch[i].as_ref().unwrap(), &full[i]);
                    check(&streamed[i], &full[i]);
                }
                let p = problem(7);
                check(&reach(&emb, p.x0_lo, p.x0_hi, &p.inputs, &spec).unwrap(), &full[7]);
                let mut rows = vec![0.0; record.rows(steps) * 2];
                simulate_into(&tape, &[], &X0[3], &[0.05], 1, &[], 0, 0.01, steps, 3, 0.0, record, &mut rows, Watch::idle()).unwrap();
                for (r, &k) in kept.iter().enumerate() {
                    assert_eq!(rows[r * 2..r * 2 + 2], traj[k * 2..k * 2 + 2]);
                }
            }
        }
        let bad = ReachSpec { dt: 0.01, steps: 3, substeps: 0, method: Method::Rk4, t0: 0.0, inflate: true, record: Record::Every(0) };
        assert!(matches!(check_spec(&bad), Err(ReachError::Args(_))));
    }

    #[test]
    fn a_stopped_watch_interrupts_and_a_counting_one_reaches_its_total() {
        let tape = Tape::new(vec![X(0), X(1), Neg(0)], vec![1, 2], 2, 0, 0, 0).unwrap();
        let b = Bounds::constant(&[]);
        let emb = Embedding::new(&tape, &b, &[], DisturbanceMode::Face).unwrap();
        let spec = ReachSpec { dt: 0.01, steps: 1000, substeps: 1, method: Method::Rk4, t0: 0.0, inflate: true, record: Record::All };
        let p = Problem { x0_lo: &[0.0, 0.0], x0_hi: &[0.1, 0.1], inputs: Inputs::constant(&[], &[]) };
        let items: Vec<BatchItem> = (0..70).map(|_| BatchItem { embedding: 0, problem: p }).collect();
        let mut tubes: Vec<TubeData> = items.iter().map(|_| TubeData::zeros(2, &spec)).collect();
        let counting = Watch::new(true);
        let res = reach_batch_into(std::slice::from_ref(&emb), &items, &spec, tubes.iter_mut().map(|t| t.as_out()).collect(), &counting);
        assert!(res.iter().all(|r| r.is_ok()));
        assert_eq!(counting.done(), 70 * 1000, "every problem-step counted once");
        assert_eq!(tubes[69], reach(&emb, p.x0_lo, p.x0_hi, &p.inputs, &spec).unwrap(), "watched tubes are the same bits");
        let stopped = Watch::new(false);
        stopped.stop();
        let res = reach_batch_into(std::slice::from_ref(&emb), &items, &spec, tubes.iter_mut().map(|t| t.as_out()).collect(), &stopped);
        assert!(res.iter().all(|r| *r == Err(ReachError::Interrupted)));
        let mut out = vec![0.0; 1001 * 2];
        let r = simulate_into(&tape, &[], &[1.0, 0.0], &[], 1, &[], 1, 0.01, 1000, 2, 0.0, Record::All, &mut out, &stopped);
        assert_eq!(r, Err(SimError::Interrupted));
        let counting = Watch::new(true);
        simulate_into(&tape, &[], &[1.0, 0.0], &[], 1, &[], 1, 0.01, 1000, 2, 0.0, Record::All, &mut out, &counting).unwrap();
        assert_eq!(counting.done(), 1000);
        // a failing problem's remaining steps count as done
        let blow = Tape::new(vec![X(0), Mul(0, 0)], vec![1], 1, 0, 0, 0).unwrap();
        let counting = Watch::new(true);
        let mut one = vec![0.0; 1001];
        assert!(simulate_into(&blow, &[], &[1.0], &[], 1, &[], 1, 0.01, 1000, 2, 0.0, Record::All, &mut one, &counting).is_err());
        assert_eq!(counting.done(), 1000);
    }

    #[test]
    fn stream_copy_copies_at_every_alignment() {
        let src: Vec<f64> = (0..40).map(|i| i as f64 + 0.5).collect();
        for off in 0..4 {
            for len in 0..12 {
                let mut dst = vec![-1.0; 40];
                stream_copy(&src[..len], &mut dst[off..off + len]);
                stream_fence();
                assert!(dst[..off].iter().chain(&dst[off + len..]).all(|&v| v == -1.0), "wrote outside ({off}, {len})");
                assert_eq!(&dst[off..off + len], &src[..len], "offset {off}, length {len}");
            }
        }
    }

    #[test]
    fn batch_tubes_equal_single_tubes_including_failures() {
        use crate::bounds::{Component, Coord, GridTable};
        // x0' = x1 + w0, x1' = -4 sin(x0) - c x1 + u0 with w0 tabulated over x0 on [-3, 3]
        // (unbounded outside): problems that leave the grid fail, the others must not notice
        let tape = Tape::new(
            vec![X(0), X(1), U(0), W(0), Add(1, 3), Sin(0), Const(-4.0), Mul(6, 5), Param(0), Mul(8, 1), Sub(7, 9), Add(10, 2)],
            vec![4, 11], 2, 1, 1, 1,
        )
        .unwrap();
        let ax: Vec<f64> = (0..=60).map(|i| -3.0 + 0.1 * i as f64).collect();
        let lower: Vec<f64> = ax.iter().map(|v| -0.1 - 0.05 * v.abs()).collect();
        let upper: Vec<f64> = ax.iter().map(|v| 0.1 + 0.02 * v).collect();
        let table = GridTable::new(vec![Coord::X(0)], vec![ax], &lower, &upper, Interval::ENTIRE).unwrap();
        let bounds = Bounds::new(vec![Component::Table(table.into())]);
        let params = [0.5];
        let steps = 60;
        let u_lo: Vec<f64> = (0..steps).map(|k| 0.1 * (k as f64 * 0.3).sin()).collect();
        let u_hi: Vec<f64> = u_lo.iter().map(|v| v + 0.05).collect();
        let x0: Vec<([f64; 2], [f64; 2])> = (0..71)
            .map(|i| {
                let a = -2.4 + 0.07 * i as f64;
                // every 10th problem starts near the grid edge with a large velocity and leaves it
                if i % 10 == 3 { ([2.5, 3.0], [2.6, 3.5]) } else { ([a, -0.2], [a + 0.1, 0.1 + 0.01 * i as f64]) }
            })
            .collect();
        for mode in [DisturbanceMode::Box, DisturbanceMode::Face] {
            let emb = Embedding::new(&tape, &bounds, &params, mode).unwrap();
            for (method, substeps, inflate) in [(Method::Rk4, 0, true), (Method::Rk4, 2, false), (Method::Euler, 1, true)] {
                let spec = ReachSpec { dt: 0.02, steps, substeps, method, t0: 0.5, inflate, record: Record::All };
                let items: Vec<BatchItem> = x0
                    .iter()
                    .enumerate()
                    .map(|(i, (lo, hi))| {
                        // alternate per-step inputs and a constant input
                        let inputs = if i % 2 == 0 {
                            Inputs { lo: &u_lo, hi: &u_hi, rows: steps, m: 1 }
                        } else {
                            Inputs::constant(&u_lo[..1], &u_hi[..1])
                        };
                        BatchItem { embedding: 0, problem: Problem { x0_lo: lo, x0_hi: hi, inputs } }
                    })
                    .collect();
                let batch = reach_batch(std::slice::from_ref(&emb), &items, &spec);
                // the non-temporal writes of big batches give the same tubes
                let problems: Vec<Problem> = items.iter().map(|it| it.problem).collect();
                let mut streamed: Vec<TubeData> = items.iter().map(|_| TubeData::zeros(2, &spec)).collect();
                for (ci, (c, t)) in problems.chunks(LANES).zip(streamed.chunks_mut(LANES)).enumerate() {
                    let res = lanes(&emb, c, &spec, t.iter_mut().map(|t| t.as_out()).collect(), true, Watch::idle());
                    for (r, (tube, b)) in res.iter().zip(t.iter().zip(&batch[ci * LANES..])) {
                        assert_eq!(r.is_ok(), b.is_ok());
                        if let Ok(b) = b {
                            assert_eq!(tube, b, "streamed tube differs ({mode:?} {method:?})");
                        }
                    }
                }
                let mut failed = 0;
                for (i, it) in items.iter().enumerate() {
                    let p = &it.problem;
                    let single = reach(&emb, p.x0_lo, p.x0_hi, &p.inputs, &spec);
                    failed += single.is_err() as usize;
                    assert_eq!(batch[i], single, "problem {i} {mode:?} {method:?}");
                    if let Ok(t) = &single {
                        assert_eq!(t.lower.len(), (steps + 1) * 2);
                        assert!(t.lower.iter().zip(&t.upper).all(|(a, b)| a <= b));
                    }
                }
                assert_eq!(failed, 7, "the problems started at the grid edge fail, the others do not");
                let unbounded = |r: &Result<TubeData, ReachError>| {
                    matches!(r, Err(ReachError::Unbounded { .. } | ReachError::DisturbanceUnbounded { .. }))
                };
                assert_eq!(batch.iter().filter(|r| unbounded(r)).count(), 7);
            }
        }
        // bad problems get their own errors without stopping the others
        let emb = Embedding::new(&tape, &bounds, &params, DisturbanceMode::Face).unwrap();
        let spec = ReachSpec { dt: 0.02, steps: 5, substeps: 0, method: Method::Rk4, t0: 0.0, inflate: true, record: Record::All };
        let good = Problem { x0_lo: &[0.0, 0.0], x0_hi: &[0.1, 0.1], inputs: Inputs::constant(&[0.0], &[0.0]) };
        let short = Problem { x0_lo: &[0.0], x0_hi: &[0.1], ..good };
        let items: Vec<BatchItem> = [good, short, good].iter().map(|&problem| BatchItem { embedding: 0, problem }).collect();
        let r = reach_batch(std::slice::from_ref(&emb), &items, &spec);
        assert!(r[0].is_ok() && r[2].is_ok() && matches!(r[1], Err(ReachError::Args(_))));
        let stray = [BatchItem { embedding: 3, problem: good }];
        assert!(matches!(reach_batch(std::slice::from_ref(&emb), &stray, &spec)[0], Err(ReachError::Args(_))));
    }
}

