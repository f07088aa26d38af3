//! The lock-step engine: up to [`LANES`] problems of one embedding stepped together, their field
//! evaluated for all lanes at once (a single problem is one lane), failures held per lane.

use super::record::*;
use super::step::*;
use super::*;

/// The embedding's field on the state `[lo (n x lanes), hi (n x lanes)]`, one problem or many.
pub(super) enum Field<'e, 'a> {
    One(&'e Embedding<'a>, Workspace),
    Lanes(&'e Embedding<'a>, LaneWorkspace),
}

impl Field<'_, '_> {
    #[inline(always)]
    pub(super) fn eval(&mut self, st: &[f64], t: f64, u: &[Interval], ds: &mut [f64]) {
        let half = st.len() / 2;
        let (lo, hi) = st.split_at(half);
        let (dlo, dhi) = ds.split_at_mut(half);
        match self {
            Field::One(emb, ws) => emb.eval(lo, hi, u, t, ws, dlo, dhi),
            Field::Lanes(emb, ws) => emb.eval_lanes(lo, hi, u, t, ws, dlo, dhi),
        }
    }
}

impl VectorField<[Interval]> for Field<'_, '_> {
    #[inline(always)]
    fn eval(&mut self, s: &[f64], t: f64, u: &[Interval], ds: &mut [f64]) {
        Field::eval(self, s, t, u, ds)
    }
}



/// Batches whose tubes take at least this many bytes are written with non-temporal stores: they
/// would not stay in the caches anyway, and streaming skips reading every line before it is
/// overwritten (4096 quadrotor tubes, 40 MB: 8-10 % of the call, one thread).
pub(super) const STREAM_BYTES: usize = 16 << 20;

/// [`reach_lanes`], writing the tubes with non-temporal stores if `stream`.
pub(super) fn lanes(emb: &Embedding, problems: &[Problem], spec: &ReachSpec, mut outs: Vec<TubeOut>, stream: bool, watch: &Watch) -> Vec<Result<(), ReachError>> {
    assert_eq!(outs.len(), problems.len(), "one output per problem");
    let tape = emb.tape();
    let n = tape.n();
    let checked = |p: &Problem, o: &TubeOut| {
        let (rows, inner) = spec.sizes(n);
        let st = spec.step_size(n);
        let sized = o.lower.len() == rows && o.upper.len() == rows && o.inner_lower.len() == inner && o.inner_upper.len() == inner
            && o.step_lower.len() == st && o.step_upper.len() == st;
        assert!(sized, "tube output not sized for n = {n} and the spec");
        check_spec(spec).and_then(|_| check_problem(tape, p, spec))
    };
    if let [p] = problems {
        if spec.method != Method::Validated {
            // a control loop's single tube: none of the bookkeeping of lanes below (its
            // allocations were a fifth of a short call)
            if let Err(e) = checked(p, &outs[0]) {
                watch.add(spec.steps);
                return vec![Err(e)];
            }
            return lockstep(emb, &[p], spec, &mut outs, stream, watch);
        }
    }
    let mut results: Vec<Option<Result<(), ReachError>>> =
        problems.iter().zip(&outs).map(|(p, o)| checked(p, o).err().map(Err)).collect();
    // (problems refused before stepping count as done for progress)
    watch.add(spec.steps * results.iter().filter(|r| r.is_some()).count());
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
    if !live.is_empty() && spec.method == Method::Validated {
        // one problem at a time (the batch's chunks run in parallel)
        for ((i, p), o) in live.into_iter().zip(lane_problems).zip(lane_outs.iter_mut()) {
            results[i] = Some(super::validated::reach_validated(emb, p, spec, o, watch, None));
        }
    } else if !live.is_empty() {
        for (i, r) in live.into_iter().zip(lockstep(emb, &lane_problems, spec, &mut lane_outs, stream, watch)) {
            results[i] = Some(r);
        }
    }
    results.into_iter().map(|r| r.expect("every problem has a result")).collect()
}

pub(super) fn lockstep(emb: &Embedding, problems: &[&Problem], spec: &ReachSpec, outs: &mut [TubeOut], stream: bool, watch: &Watch) -> Vec<Result<(), ReachError>> {
    // the widest build for batches (the RK4 stages over 2 n lanes elements vectorize); a single
    // problem's scalar code gains from AVX2's shorter encodings but nothing from AVX-512 (measured),
    // so it keeps to AVX2, which never lowers the clock
    #[cfg(target_arch = "x86_64")]
    match crate::simd::level() {
        // SAFETY: the CPU has the instruction set (checked by `level`).
        crate::simd::Level::Avx512 if problems.len() > 1 => return unsafe { lockstep_avx512(emb, problems, spec, outs, stream, watch) },
        crate::simd::Level::Avx512 | crate::simd::Level::Avx2 => return unsafe { lockstep_avx2(emb, problems, spec, outs, stream, watch) },
        crate::simd::Level::Baseline => {}
    }
    lockstep_inline(emb, problems, spec, outs, stream, watch)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub(super) unsafe fn lockstep_avx2(emb: &Embedding, problems: &[&Problem], spec: &ReachSpec, outs: &mut [TubeOut], stream: bool, watch: &Watch) -> Vec<Result<(), ReachError>> {
    lockstep_inline(emb, problems, spec, outs, stream, watch)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,avx512f,avx512dq,avx512vl")]
pub(super) unsafe fn lockstep_avx512(emb: &Embedding, problems: &[&Problem], spec: &ReachSpec, outs: &mut [TubeOut], stream: bool, watch: &Watch) -> Vec<Result<(), ReachError>> {
    lockstep_inline(emb, problems, spec, outs, stream, watch)
}

#[inline(always)]
pub(super) fn lockstep_inline(emb: &Embedding, problems: &[&Problem], spec: &ReachSpec, outs: &mut [TubeOut], stream: bool, watch: &Watch) -> Vec<Result<(), ReachError>> {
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
    let (steps, rec) = (spec.steps, spec.record);
    let mut samples = Recorder::new(2 * nl, rec.rows(steps), false, stream);
    let mut inner = Recorder::new(2 * nl, rec.inner_rows(steps) * spec.substeps, true, stream);
    let record = |rec: &mut Recorder, outs: &mut [TubeOut], res: &[Result<(), ReachError>], s: &[f64], at: usize| {
        rec.push(s, at);
        if rec.full() {
            rec.flush(outs, res, n, l);
        }
    };
    if rec.keeps(0, steps) {
        record(&mut samples, outs, &res, &s, 0);
    }
    let mut alive = l;
    let mut scratch = Rk4Scratch::new(2 * nl);
    let mut prev = s.clone();
    let mut finite = vec![true; l];
    let mut blocks = Blocks::new(watch, steps, l);
    'steps: loop {
        let block = match blocks.next_block() {
            Ok(Some(block)) => block,
            Ok(None) => break,
            Err(Stopped) => {
                res.iter_mut().for_each(|r| *r = Err(ReachError::Interrupted));
                return res;
            }
        };
        for k in block {
            let inner_row = if spec.substeps > 0 { rec.inner_row(k, steps) } else { None };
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
                    // (validated tubes do not come here: `lanes` sends them to `validated`)
                    Method::Rk4 | Method::Validated => rk4_step(&mut field, &prev, &mut s, t, h, &u, &mut scratch),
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
                    let err = |i: usize| truncation_estimate(spec.method, h, sc, i);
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
                if let (true, Some(r)) = (jm + 1 < micro, inner_row) {
                    record(&mut inner, outs, &res, &s, r * spec.substeps + jm);
                }
            }
            if let Some(r) = rec.row(k + 1, steps) {
                record(&mut samples, outs, &res, &s, r);
            }
            if alive == 0 {
                blocks.finish();
                break 'steps;
            }
        }
    }
    samples.flush(outs, &res, n, l);
    inner.flush(outs, &res, n, l);
    res
}

/// Why the box of problem `q` after step `k` is no tube box (unbounded or inverted), if it is not.
pub(super) fn check_box(emb: &Embedding, s: &[f64], prev: &[f64], u: &[Interval], k: usize, q: usize, l: usize) -> Option<ReachError> {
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
