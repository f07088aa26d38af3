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
    let problem = Problem { x0_lo, x0_hi, inputs: *inputs };
    let mut tube = TubeData::zeros(emb.tape().n(), spec);
    let out = tube.as_out();
    reach_lanes(emb, &[problem], spec, vec![out]).pop().expect("one result per problem")?;
    Ok(tube)
}

/// Where one problem's tube is written, row-major: `(steps + 1) * n` sample ends and
/// `steps * substeps * n` inner ends (see [`TubeData`]).
pub struct TubeOut<'a> {
    pub lower: &'a mut [f64],
    pub upper: &'a mut [f64],
    pub inner_lower: &'a mut [f64],
    pub inner_upper: &'a mut [f64],
}

impl TubeData {
    /// A tube of zeros of the size `spec` gives for `n` states.
    pub fn zeros(n: usize, spec: &ReachSpec) -> TubeData {
        let (rows, inner) = ((spec.steps + 1) * n, spec.steps * spec.substeps * n);
        TubeData { lower: vec![0.0; rows], upper: vec![0.0; rows], inner_lower: vec![0.0; inner], inner_upper: vec![0.0; inner] }
    }
    pub fn as_out(&mut self) -> TubeOut<'_> {
        TubeOut { lower: &mut self.lower, upper: &mut self.upper, inner_lower: &mut self.inner_lower, inner_upper: &mut self.inner_upper }
    }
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
    let res = reach_batch_into(embeddings, items, spec, outs);
    res.into_iter().zip(tubes).map(|(r, t)| r.map(|_| t)).collect()
}

/// [`reach_batch`] writing each tube into `outs[i]` (sized for its embedding's n and `spec`).
pub fn reach_batch_into(
    embeddings: &[Embedding],
    items: &[BatchItem],
    spec: &ReachSpec,
    outs: Vec<TubeOut>,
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
            let res = lanes(&embeddings[e], &problems, spec, o, stream);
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

/// The embedding's field on the state `[lo (n x lanes), hi (n x lanes)]`, one problem or many.
enum Field<'e, 'a> {
    One(&'e Embedding<'a>, Workspace),
    Lanes(&'e Embedding<'a>, LaneWorkspace),
}

impl Field<'_, '_> {
    #[inline(always)]
    fn eval(&mut self, st: &[f64], t: f64, u: &[Interval], ds: &mut [f64]) {
        let half = st.len() / 2;
        let (lo, hi) = st.split_at(half);
        let (dlo, dhi) = ds.split_at_mut(half);
        match self {
            Field::One(emb, ws) => emb.eval(lo, hi, u, t, ws, dlo, dhi),
            Field::Lanes(emb, ws) => emb.eval_lanes(lo, hi, u, t, ws, dlo, dhi),
        }
    }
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
/// held at its last box; the others go on.
pub fn reach_lanes(emb: &Embedding, problems: &[Problem], spec: &ReachSpec, outs: Vec<TubeOut>) -> Vec<Result<(), ReachError>> {
    lanes(emb, problems, spec, outs, false)
}

/// Batches whose tubes take at least this many bytes are written with non-temporal stores: they
/// would not stay in the caches anyway, and streaming skips reading every line before it is
/// overwritten (4096 quadrotor tubes, 40 MB: 8-10 % of the call, one thread).
const STREAM_BYTES: usize = 16 << 20;

/// [`reach_lanes`], writing the tubes with non-temporal stores if `stream`.
fn lanes(emb: &Embedding, problems: &[Problem], spec: &ReachSpec, outs: Vec<TubeOut>, stream: bool) -> Vec<Result<(), ReachError>> {
    assert_eq!(outs.len(), problems.len(), "one output per problem");
    let tape = emb.tape();
    let n = tape.n();
    let mut results: Vec<Option<Result<(), ReachError>>> = problems
        .iter()
        .zip(&outs)
        .map(|(p, o)| {
            let sized = o.lower.len() == (spec.steps + 1) * n
                && o.upper.len() == o.lower.len()
                && o.inner_lower.len() == spec.steps * spec.substeps * n
                && o.inner_upper.len() == o.inner_lower.len();
            assert!(sized, "tube output not sized for n = {n} and the spec");
            check_spec(spec).and_then(|_| check_problem(tape, p, spec)).err().map(Err)
        })
        .collect();
    let mut lane_problems = Vec::new();
    let mut lane_outs = Vec::new();
    let mut live = Vec::new();
    for (i, o) in outs.into_iter().enumerate() {
        if results[i].is_none() {
            live.push(i);
            lane_problems.push(&problems[i]);
            lane_outs.push(o);
        }
    }
    if !live.is_empty() {
        for (i, r) in live.into_iter().zip(lockstep(emb, &lane_problems, spec, &mut lane_outs, stream)) {
            results[i] = Some(r);
        }
    }
    results.into_iter().map(|r| r.expect("every problem has a result")).collect()
}

fn lockstep(emb: &Embedding, problems: &[&Problem], spec: &ReachSpec, outs: &mut [TubeOut], stream: bool) -> Vec<Result<(), ReachError>> {
    // the widest build for batches (the RK4 stages over 2 n lanes elements vectorize); a single
    // problem's scalar code gains from AVX2's shorter encodings but nothing from AVX-512 (measured),
    // so it keeps to AVX2, which never lowers the clock
    #[cfg(target_arch = "x86_64")]
    match crate::simd::level() {
        // SAFETY: the CPU has the instruction set (checked by `level`).
        crate::simd::Level::Avx512 if problems.len() > 1 => return unsafe { lockstep_avx512(emb, problems, spec, outs, stream) },
        crate::simd::Level::Avx512 | crate::simd::Level::Avx2 => return unsafe { lockstep_avx2(emb, problems, spec, outs, stream) },
        crate::simd::Level::Baseline => {}
    }
    lockstep_inline(emb, problems, spec, outs, stream)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn lockstep_avx2(emb: &Embedding, problems: &[&Problem], spec: &ReachSpec, outs: &mut [TubeOut], stream: bool) -> Vec<Result<(), ReachError>> {
    lockstep_inline(emb, problems, spec, outs, stream)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,avx512f,avx512dq,avx512vl")]
unsafe fn lockstep_avx512(emb: &Embedding, problems: &[&Problem], spec: &ReachSpec, outs: &mut [TubeOut], stream: bool) -> Vec<Result<(), ReachError>> {
    lockstep_inline(emb, problems, spec, outs, stream)
}

#[inline(always)]
fn lockstep_inline(emb: &Embedding, problems: &[&Problem], spec: &ReachSpec, outs: &mut [TubeOut], stream: bool) -> Vec<Result<(), ReachError>> {
    let tape = emb.tape();
    let (n, m, l) = (tape.n(), tape.m(), problems.len());
    let nl = n * l;
    let micro = spec.substeps + 1;
    let h = spec.dt / micro as f64;
    let mut field = if l == 1 { Field::One(emb, emb.workspace()) } else { Field::Lanes(emb, emb.lane_workspace(l)) };
    let mut u = vec![Interval::point(0.0); m * l];
    let mut row = vec![Interval::point(0.0); m];
    let mut s = vec![0.0; 2 * nl];
    for (q, p) in problems.iter().enumerate() {
        for j in 0..n {
            s[j * l + q] = p.x0_lo[j];
            s[nl + j * l + q] = p.x0_hi[j];
        }
    }
    let mut res: Vec<Result<(), ReachError>> = vec![Ok(()); l];
    // boxes are collected state-major for a block of steps, then written problem by problem:
    // one output stream at a time instead of 2 x lanes interleaved ones
    let mut samples = Recorder::new(2 * nl, spec.steps + 1, false, stream);
    let mut inner = Recorder::new(2 * nl, spec.steps * spec.substeps, true, stream);
    let record = |rec: &mut Recorder, outs: &mut [TubeOut], res: &[Result<(), ReachError>], s: &[f64], at: usize| {
        rec.push(s, at);
        if rec.full() {
            rec.flush(outs, res, n, l);
        }
    };
    record(&mut samples, outs, &res, &s, 0);
    let mut alive = l;
    let mut scratch = Rk4Scratch::new(2 * nl);
    let mut prev = s.clone();
    let mut finite = vec![true; l];
    for k in 0..spec.steps {
        for (q, p) in problems.iter().enumerate() {
            // (constant inputs are gathered once)
            if k == 0 || p.inputs.rows > 1 {
                p.inputs.row(k, &mut row);
                for j in 0..m {
                    u[j * l + q] = row[j];
                }
            }
        }
        let tk = spec.t0 + k as f64 * spec.dt;
        for jm in 0..micro {
            let t = tk + jm as f64 * h;
            // the step writes the new state beside the old one, which stays as `prev`
            std::mem::swap(&mut prev, &mut s);
            match spec.method {
                Method::Euler => euler_step(&mut field, &prev, &mut s, t, h, &u, &mut scratch),
                Method::Rk4 => rk4_step(&mut field, &prev, &mut s, t, h, &u, &mut scratch),
            }
            // the common case, every end finite, checked in one pass
            let all_finite = s.iter().fold(true, |ok, v| ok & v.is_finite());
            if all_finite {
                finite.fill(true);
            } else {
                for (q, fin) in finite.iter_mut().enumerate() {
                    *fin = (0..2 * n).all(|j| s[j * l + q].is_finite());
                }
            }
            if spec.inflate && finite.iter().any(|&x| x) {
                field.eval(&s, t + h, &u, &mut scratch.tmp);
                let sc = &scratch;
                let err = |i: usize| match spec.method {
                    Method::Euler => (h * (sc.k1[i] - sc.tmp[i])).abs(),
                    Method::Rk4 => {
                        (h / 6.0 * (sc.k4[i] - sc.tmp[i])).abs()
                            + (h / 12.0 * (sc.k1[i] - sc.k2[i] - sc.k3[i] + sc.tmp[i])).abs()
                    }
                };
                if all_finite {
                    for i in 0..nl {
                        let (el, eh) = (err(i), err(nl + i));
                        s[i] -= el;
                        s[nl + i] += eh;
                    }
                } else {
                    for (q, _) in finite.iter().enumerate().filter(|(_, &x)| x) {
                        for j in 0..n {
                            let i = j * l + q;
                            let (el, eh) = (err(i), err(nl + i));
                            s[i] -= el;
                            s[nl + i] += eh;
                        }
                    }
                }
            }
            let ordered = s[..nl].iter().zip(&s[nl..]).fold(true, |ok, (a, b)| ok & (a <= b));
            // (the widening can overflow an end: then finiteness is checked again)
            let still_finite = all_finite && (!spec.inflate || s.iter().fold(true, |ok, v| ok & v.is_finite()));
            if !(alive == l && ordered && still_finite) {
                for q in 0..l {
                    if res[q].is_err() {
                        continue;
                    }
                    if let Some(e) = check_box(emb, &s, &prev, &u, k, q, l) {
                        res[q] = Err(e);
                        alive -= 1;
                    }
                }
                for q in (0..l).filter(|&q| res[q].is_err()) {
                    // hold a failed problem at a finite box so that it cannot disturb the others
                    for j in 0..2 * n {
                        s[j * l + q] = prev[j * l + q];
                    }
                }
            }
            if jm + 1 < micro {
                record(&mut inner, outs, &res, &s, k * spec.substeps + jm);
            }
        }
        record(&mut samples, outs, &res, &s, k + 1);
        if alive == 0 {
            break;
        }
    }
    samples.flush(outs, &res, n, l);
    inner.flush(outs, &res, n, l);
    res
}

/// Boxes of a block of steps, state-major as the lock-step state holds them, waiting to be
/// written to the tubes.
struct Recorder {
    rows: Vec<f64>,
    at: Vec<usize>,
    width: usize,
    block: usize,
    inner: bool,
    /// Write with non-temporal stores, through `chunk` (one problem's boxes of the block).
    stream: bool,
    chunk: Vec<f64>,
}

impl Recorder {
    /// Bytes held per block: in the core's cache, and below malloc's mmap threshold (128 KiB), so
    /// that the buffer of every chunk comes from reused heap memory instead of fresh zeroed pages.
    const BYTES: usize = 64 * 1024;

    /// For `rows` boxes of `width` ends in all (a short tube gets a buffer of its size).
    fn new(width: usize, rows: usize, inner: bool, stream: bool) -> Recorder {
        let block = (Self::BYTES / (8 * width.max(1))).max(1).min(rows.max(1));
        let chunk = if stream { Vec::with_capacity(width / 2 * block) } else { Vec::new() };
        Recorder { rows: Vec::with_capacity(width * block), at: Vec::with_capacity(block), width, block, inner, stream, chunk }
    }
    fn push(&mut self, s: &[f64], at: usize) {
        self.rows.extend_from_slice(s);
        self.at.push(at);
    }
    fn full(&self) -> bool {
        self.at.len() == self.block
    }
    /// Write every held box of the problems still running to row `at` of its tube.
    fn flush(&mut self, outs: &mut [TubeOut], res: &[Result<(), ReachError>], n: usize, l: usize) {
        let nl = n * l;
        if self.stream && !self.at.is_empty() {
            // the held rows are consecutive rows of every tube: gather each problem's into one
            // run and stream it out
            let (first, count) = (self.at[0], self.at.len());
            // (rows are pushed in increasing order, so first and last tell)
            assert_eq!(self.at[count - 1], first + count - 1, "rows of a block are consecutive");
            for (q, o) in outs.iter_mut().enumerate() {
                if res[q].is_err() {
                    continue;
                }
                let (lo, hi) = if self.inner { (&mut o.inner_lower, &mut o.inner_upper) } else { (&mut o.lower, &mut o.upper) };
                for (dst, end) in [(lo, 0), (hi, nl)] {
                    self.chunk.clear();
                    for row in self.rows.chunks_exact(self.width) {
                        self.chunk.extend((0..n).map(|j| row[end + j * l + q]));
                    }
                    stream_copy(&self.chunk, &mut dst[first * n..(first + count) * n]);
                }
            }
            stream_fence();
            self.rows.clear();
            self.at.clear();
            return;
        }
        for (q, o) in outs.iter_mut().enumerate() {
            if res[q].is_err() {
                continue;
            }
            let (lo, hi) = if self.inner { (&mut o.inner_lower, &mut o.inner_upper) } else { (&mut o.lower, &mut o.upper) };
            for (row, &at) in self.rows.chunks_exact(self.width).zip(&self.at) {
                let (lo, hi) = (&mut lo[at * n..at * n + n], &mut hi[at * n..at * n + n]);
                for j in 0..n {
                    lo[j] = row[j * l + q];
                    hi[j] = row[nl + j * l + q];
                }
            }
        }
        self.rows.clear();
        self.at.clear();
    }
}

/// `dst.copy_from_slice(src)`, by non-temporal stores where the target allows (ordered for other
/// threads by [`stream_fence`]).
fn stream_copy(src: &[f64], dst: &mut [f64]) {
    assert_eq!(src.len(), dst.len(), "stream_copy of slices of different lengths");
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_mm_loadu_pd, _mm_stream_pd};
        let (len, p) = (dst.len(), dst.as_mut_ptr());
        // f64 slices are 8-byte aligned: one plain store brings the rest to 16 bytes
        let mut i = ((p as usize) % 16 != 0 && len > 0) as usize;
        if i == 1 {
            dst[0] = src[0];
        }
        while i + 2 <= len {
            // SAFETY: i + 1 < len for both slices, and p + i is 16-byte aligned (SSE2 is part of
            // x86-64).
            unsafe { _mm_stream_pd(p.add(i), _mm_loadu_pd(src.as_ptr().add(i))) };
            i += 2;
        }
        if i < len {
            dst[i] = src[i];
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    dst.copy_from_slice(src);
}

/// Order the non-temporal stores of [`stream_copy`] before later stores (the thread's signal that
/// its tubes are done).
fn stream_fence() {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: SSE2 is part of x86-64.
    unsafe {
        std::arch::x86_64::_mm_sfence()
    };
}

/// Why the box of problem `q` after step `k` is no tube box (unbounded or inverted), if it is not.
fn check_box(emb: &Embedding, s: &[f64], prev: &[f64], u: &[Interval], k: usize, q: usize, l: usize) -> Option<ReachError> {
    let tape = emb.tape();
    let (n, m) = (tape.n(), tape.m());
    let nl = n * l;
    for i in 0..n {
        let (lo, hi) = (s[i * l + q], s[nl + i * l + q]);
        if !(lo.is_finite() && hi.is_finite()) {
            let plo: Vec<f64> = (0..n).map(|j| prev[j * l + q]).collect();
            let phi: Vec<f64> = (0..n).map(|j| prev[nl + j * l + q]).collect();
            let uq: Vec<Interval> = (0..m).map(|j| u[j * l + q]).collect();
            let mut wb = vec![Interval::point(0.0); tape.p()];
            emb.box_bounds(&plo, &phi, &uq, &mut wb);
            if let Some(d) = wb.iter().position(|b| !b.is_finite()) {
                return Some(ReachError::DisturbanceUnbounded { step: k + 1, disturbance: d });
            }
            return Some(ReachError::Unbounded { step: k + 1, state: i });
        }
        if lo > hi {
            return Some(ReachError::Inverted { step: k + 1, state: i, lo, hi });
        }
    }
    None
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

/// A right-hand side `ds = f(s, t, u)` for the steppers.
trait VectorField<U: ?Sized> {
    fn eval(&mut self, s: &[f64], t: f64, u: &U, ds: &mut [f64]);
}

impl<U: ?Sized, F: FnMut(&[f64], f64, &U, &mut [f64])> VectorField<U> for F {
    #[inline(always)]
    fn eval(&mut self, s: &[f64], t: f64, u: &U, ds: &mut [f64]) {
        self(s, t, u, ds)
    }
}

impl VectorField<[Interval]> for Field<'_, '_> {
    #[inline(always)]
    fn eval(&mut self, s: &[f64], t: f64, u: &[Interval], ds: &mut [f64]) {
        Field::eval(self, s, t, u, ds)
    }
}

/// One Euler step from `s` into `out`.
#[inline(always)]
fn euler_step<F: VectorField<U>, U: ?Sized>(f: &mut F, s: &[f64], out: &mut [f64], t: f64, h: f64, u: &U, sc: &mut Rk4Scratch) {
    f.eval(s, t, u, &mut sc.k1);
    for ((o, x), d) in out.iter_mut().zip(s).zip(&sc.k1) {
        *o = x + h * d;
    }
}

/// One classic RK4 step from `s` into `out`.
#[inline(always)]
fn rk4_step<F: VectorField<U>, U: ?Sized>(f: &mut F, s: &[f64], out: &mut [f64], t: f64, h: f64, u: &U, sc: &mut Rk4Scratch) {
    // `s + c k` elementwise (zipped: no bounds checks, vectorized); `c` is the product the
    // expression `s + 0.5 * h * k` forms first, so the bits are the same
    fn stage(tmp: &mut [f64], s: &[f64], c: f64, k: &[f64]) {
        for ((o, &x), &d) in tmp.iter_mut().zip(s).zip(k) {
            *o = x + c * d;
        }
    }
    f.eval(s, t, u, &mut sc.k1);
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
    let mut next = s.clone();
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
            std::mem::swap(&mut s, &mut next);
            rk4_step(&mut field, &next, &mut s, t0 + k as f64 * dt + j as f64 * h, h, &(), &mut sc);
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
        let problem = Problem { x0_lo: &[1.0], x0_hi: &[2.0], inputs: Inputs::constant(&[], &[]) };
        let tb = reach_batch(&[emb], &[BatchItem { embedding: 0, problem }], &spec);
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
        let bounds = Bounds::new(vec![Component::Table(table)]);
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
                let spec = ReachSpec { dt: 0.02, steps, substeps, method, t0: 0.5, inflate };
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
                    let res = lanes(&emb, c, &spec, t.iter_mut().map(|t| t.as_out()).collect(), true);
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
        let spec = ReachSpec { dt: 0.02, steps: 5, substeps: 0, method: Method::Rk4, t0: 0.0, inflate: true };
        let good = Problem { x0_lo: &[0.0, 0.0], x0_hi: &[0.1, 0.1], inputs: Inputs::constant(&[0.0], &[0.0]) };
        let short = Problem { x0_lo: &[0.0], x0_hi: &[0.1], ..good };
        let items: Vec<BatchItem> = [good, short, good].iter().map(|&problem| BatchItem { embedding: 0, problem }).collect();
        let r = reach_batch(std::slice::from_ref(&emb), &items, &spec);
        assert!(r[0].is_ok() && r[2].is_ok() && matches!(r[1], Err(ReachError::Args(_))));
        let stray = [BatchItem { embedding: 3, problem: good }];
        assert!(matches!(reach_batch(std::slice::from_ref(&emb), &stray, &spec)[0], Err(ReachError::Args(_))));
    }
}
