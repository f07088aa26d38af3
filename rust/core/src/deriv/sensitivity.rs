//! Tube sensitivities: derivatives of a (natural-embedding) tube's box ends with respect to the
//! zero-order-hold input values, the initial box ends and the model's parameters, by forward mode
//! through the embedding and the integrator.
//!
//! The embedding's components are ends of interval evaluations, piecewise smooth in the box ends,
//! inputs and parameters. An end of an op's interval is attained at a *witness*: a corner of the
//! operands' intervals (found by the op's point rule: the corner whose value is the end, up to the
//! rounding's few ulps) or an interior critical point (sin reaching 1, a square reaching 0), where
//! the slope is 0. The end's derivative is the point derivative rule (`Dual<f64>`, the op table's
//! column) at the witness times the tangents of the operand ends it uses: the derivative of the
//! active branch. Where two corners tie (a kink) the first is taken: one of the one-sided
//! derivatives. Disturbance bounds are piecewise constant in the box (tables) or constant: slope 0.
//!
//! The tube's values are computed here by the definition (`embed::reference`) with the
//! integrator's own expressions, so they are bit for bit the engine's tube (tested).

use crate::bounds::Bounds;
use crate::embed::DisturbanceMode;
use crate::integrate::{Method, ReachError, ReachSpec, TubeData};
use crate::interval::Interval;
use crate::ops::{apply, Op};
use crate::tape::Tape;

use super::Dual;

/// A tube and its derivatives: `d[(k * 2n + r) * dirs + e]` is the derivative of end `r` (lower
/// ends `0..n`, upper ends `n..2n`) of sample box `k` along direction `e`: input value `(step s,
/// input l)` is direction `s * m + l`, the initial lower end j `steps * m + j`, the initial upper
/// end j `steps * m + n + j`, parameter q `steps * m + 2n + q`.
#[derive(Clone, Debug)]
pub struct TubeSensitivity {
    pub tube: TubeData,
    pub d: Vec<f64>,
    pub dirs: usize,
}

/// The problem of [`reach_sensitivity`].
pub struct SensitivityProblem<'a> {
    pub tape: &'a Tape,
    pub bounds: &'a Bounds,
    pub params: &'a [f64],
    pub mode: DisturbanceMode,
    pub x0_lo: &'a [f64],
    pub x0_hi: &'a [f64],
    /// Point inputs, `rows x m` with `rows` 1 (held over every step) or `steps`.
    pub u: &'a [f64],
    pub rows: usize,
}

/// Work arrays of one endpoint-tangent sweep of the tape.
struct Sweep {
    v: Vec<Interval>,
    /// Tangents of the ops' lower and upper ends, `len x dirs`.
    tlo: Vec<f64>,
    thi: Vec<f64>,
}

/// `out = a * ta + b * tb` over the directions (`tb` optional).
#[inline]
fn combine(out: &mut [f64], a: f64, ta: &[f64], b: f64, tb: Option<&[f64]>) {
    match tb {
        Some(tb) if b != 0.0 => {
            for ((o, &x), &y) in out.iter_mut().zip(ta).zip(tb) {
                *o = a * x + b * y;
            }
        }
        _ if a == 0.0 => out.fill(0.0),
        _ => {
            for (o, &x) in out.iter_mut().zip(ta) {
                *o = a * x;
            }
        }
    }
}

/// The corner of the operands' intervals where `end` of `op`'s interval is attained, as
/// `(a end is upper, b end is upper)`, or `None` for an interior critical point.
fn witness(op: Op, a: Interval, b: Interval, binary: bool, end: f64) -> Option<(bool, bool)> {
    let mut best: Option<((bool, bool), f64, f64)> = None;
    let bs: &[bool] = if binary { &[false, true] } else { &[false] };
    for &ua in &[false, true] {
        for &ub in bs {
            let (x, y) = (if ua { a.hi } else { a.lo }, if ub { b.hi } else { b.lo });
            let val: f64 = apply(op, x, y);
            let dist = (val - end).abs();
            if best.is_none_or(|(_, d, _)| dist < d) {
                best = Some(((ua, ub), dist, val));
            }
        }
    }
    let (corner, dist, val) = best?;
    // the interval end is the corner's value widened by a few ulps (rounding, ELEM_ULPS): a corner
    // farther away than that is not the witness, an interior critical point is
    let tol = 64.0 * f64::EPSILON * end.abs().max(val.abs()) + 1e-300;
    (dist <= tol).then_some(corner)
}

impl Sweep {
    fn new(tape: &Tape, dirs: usize) -> Sweep {
        Sweep { v: vec![Interval::point(0.0); tape.len()], tlo: vec![0.0; tape.len() * dirs], thi: vec![0.0; tape.len() * dirs] }
    }

    /// Evaluate output `output` of `tape` on the box `x` (ends' tangents `xlo`, `xhi`, `n x dirs`) with point inputs
    /// `u` (their directions start at `u_dir`), disturbance intervals `w`, at `t`.
    #[allow(clippy::too_many_arguments)]
    fn eval(&mut self, tape: &Tape, output: usize, x: &[Interval], xlo: &[f64], xhi: &[f64], u: &[f64], u_dir: usize, w: &[Interval], t: f64, params: &[f64], param_dir: usize, dirs: usize) {
        // only the ops output `output` is computed from (ascending: operands come first)
        for &i in tape.ancestors(output) {
            let i = i as usize;
            let op = tape.ops()[i];
            let (done, rest) = self.tlo.split_at_mut(i * dirs);
            let tlo = &mut rest[..dirs];
            let (done_hi, rest_hi) = self.thi.split_at_mut(i * dirs);
            let thi = &mut rest_hi[..dirs];
            let unit = |t: &mut [f64], e: usize| {
                t.fill(0.0);
                t[e] = 1.0;
            };
            match op {
                Op::X(j) => {
                    let j = j as usize;
                    self.v[i] = x[j];
                    tlo.copy_from_slice(&xlo[j * dirs..(j + 1) * dirs]);
                    thi.copy_from_slice(&xhi[j * dirs..(j + 1) * dirs]);
                }
                Op::U(j) => {
                    self.v[i] = Interval::point(u[j as usize]);
                    unit(tlo, u_dir + j as usize);
                    unit(thi, u_dir + j as usize);
                }
                Op::Param(q) => {
                    self.v[i] = Interval::point(params[q as usize]);
                    unit(tlo, param_dir + q as usize);
                    unit(thi, param_dir + q as usize);
                }
                Op::W(j) => {
                    self.v[i] = w[j as usize];
                    tlo.fill(0.0);
                    thi.fill(0.0);
                }
                Op::Const(c) => {
                    self.v[i] = Interval::point(c);
                    tlo.fill(0.0);
                    thi.fill(0.0);
                }
                Op::T => {
                    self.v[i] = Interval::point(t);
                    tlo.fill(0.0);
                    thi.fill(0.0);
                }
                _ => {
                    let ([ia, ib], k) = op.args();
                    let (ia, ib) = (ia as usize, ib as usize);
                    let binary = k == 2;
                    let (a, b) = (self.v[ia], if binary { self.v[ib] } else { Interval::point(0.0) });
                    let r = apply(op, a, b);
                    self.v[i] = r;
                    for (end, out) in [(r.lo, &mut *tlo), (r.hi, &mut *thi)] {
                        match witness(op, a, b, binary, end) {
                            None => out.fill(0.0),
                            Some((ua, ub)) => {
                                let (xa, xb) = (if ua { a.hi } else { a.lo }, if ub { b.hi } else { b.lo });
                                let da = apply(op, Dual { v: xa, d: 1.0 }, Dual { v: xb, d: 0.0 }).d;
                                let ta = if ua { &done_hi[ia * dirs..(ia + 1) * dirs] } else { &done[ia * dirs..(ia + 1) * dirs] };
                                if binary {
                                    let db = apply(op, Dual { v: xa, d: 0.0 }, Dual { v: xb, d: 1.0 }).d;
                                    let tb = if ub { &done_hi[ib * dirs..(ib + 1) * dirs] } else { &done[ib * dirs..(ib + 1) * dirs] };
                                    combine(out, da, ta, db, Some(tb));
                                } else {
                                    combine(out, da, ta, 0.0, None);
                                }
                            }
                        }
                    }
                }
            }
        }
    }
}

/// The embedding (by its definition, `embed::reference`) with the ends' tangents.
struct Field<'a> {
    p: &'a SensitivityProblem<'a>,
    sweep: Sweep,
    dirs: usize,
    x: Vec<Interval>,
    xlo: Vec<f64>,
    xhi: Vec<f64>,
    w_box: Vec<Interval>,
    w: Vec<Interval>,
}

impl Field<'_> {
    /// `(k, K)` of the state `s` (2n) with tangents `ts` (2n x dirs), inputs of step `step`.
    fn eval(&mut self, s: &[f64], ts: &[f64], u: &[f64], step: usize, t: f64, k: &mut [f64], tk: &mut [f64]) {
        let tape = self.p.tape;
        let (n, m, dirs) = (tape.n(), tape.m(), self.dirs);
        let (lo, hi) = s.split_at(n);
        for j in 0..n {
            self.x[j] = Interval::hull_of(lo[j], hi[j]);
            // the hull's ends are lo, hi in order, swapped inside a stage where lo > hi
            let (a, b) = if lo[j] <= hi[j] { (j, n + j) } else { (n + j, j) };
            self.xlo[j * dirs..(j + 1) * dirs].copy_from_slice(&ts[a * dirs..(a + 1) * dirs]);
            self.xhi[j * dirs..(j + 1) * dirs].copy_from_slice(&ts[b * dirs..(b + 1) * dirs]);
        }
        let ui: Vec<Interval> = u.iter().map(|&v| Interval::point(v)).collect();
        for q in 0..tape.p() {
            self.w_box[q] = self.p.bounds.eval(q, &self.x, &ui);
        }
        let param_dir = self.p_dir();
        for i in 0..n {
            for (row, lower) in [(i, true), (n + i, false)] {
                let pin = s[row];
                let saved = (self.x[i], self.xlo[i * dirs..(i + 1) * dirs].to_vec(), self.xhi[i * dirs..(i + 1) * dirs].to_vec());
                self.x[i] = Interval::point(pin);
                self.xlo[i * dirs..(i + 1) * dirs].copy_from_slice(&ts[row * dirs..(row + 1) * dirs]);
                self.xhi[i * dirs..(i + 1) * dirs].copy_from_slice(&ts[row * dirs..(row + 1) * dirs]);
                match self.p.mode {
                    DisturbanceMode::Box => self.w.copy_from_slice(&self.w_box),
                    DisturbanceMode::Face => {
                        for q in 0..tape.p() {
                            self.w[q] = self.p.bounds.eval(q, &self.x, &ui);
                        }
                    }
                }
                self.sweep.eval(tape, i, &self.x, &self.xlo, &self.xhi, u, step * m, &self.w, t, self.p.params, param_dir, dirs);
                let o = tape.outputs()[i] as usize;
                let f = self.sweep.v[o];
                k[row] = if lower { f.lo } else { f.hi };
                let src = if lower { &self.sweep.tlo } else { &self.sweep.thi };
                tk[row * dirs..(row + 1) * dirs].copy_from_slice(&src[o * dirs..(o + 1) * dirs]);
                self.x[i] = saved.0;
                self.xlo[i * dirs..(i + 1) * dirs].copy_from_slice(&saved.1);
                self.xhi[i * dirs..(i + 1) * dirs].copy_from_slice(&saved.2);
            }
        }
    }

    fn p_dir(&self) -> usize {
        let t = self.p.tape;
        self.dirs - t.n_params()
    }
}

/// The tube of `problem` under `spec` and its derivatives ([`TubeSensitivity`]).
pub fn reach_sensitivity(problem: &SensitivityProblem, spec: &ReachSpec) -> Result<TubeSensitivity, ReachError> {
    let tape = problem.tape;
    let (n, m) = (tape.n(), tape.m());
    let steps = spec.steps;
    if problem.x0_lo.len() != n || problem.x0_hi.len() != n {
        return Err(ReachError::Args(format!("initial box must have {n} entries")));
    }
    if (problem.rows != 1 && problem.rows != steps) || problem.u.len() != problem.rows * m {
        return Err(ReachError::Args(format!("inputs must be points, (1 or {steps}) x {m}")));
    }
    if problem.params.len() != tape.n_params() || problem.bounds.p() != tape.p() {
        return Err(ReachError::Args("parameters or bounds do not fit the model".into()));
    }
    let dirs = steps * m + 2 * n + tape.n_params();
    let len = 2 * n;
    let mut field = Field {
        p: problem,
        sweep: Sweep::new(tape, dirs),
        dirs,
        x: vec![Interval::point(0.0); n],
        xlo: vec![0.0; n * dirs],
        xhi: vec![0.0; n * dirs],
        w_box: vec![Interval::point(0.0); tape.p()],
        w: vec![Interval::point(0.0); tape.p()],
    };
    let mut s: Vec<f64> = problem.x0_lo.iter().chain(problem.x0_hi).copied().collect();
    let mut ts = vec![0.0; len * dirs];
    for r in 0..len {
        ts[r * dirs + steps * m + r] = 1.0;
    }
    let mut tube = TubeData::zeros(n, spec);
    let mut d = vec![0.0; (steps + 1) * len * dirs];
    let record = |tube: &mut TubeData, d: &mut [f64], s: &[f64], ts: &[f64], k: usize| {
        tube.lower[k * n..(k + 1) * n].copy_from_slice(&s[..n]);
        tube.upper[k * n..(k + 1) * n].copy_from_slice(&s[n..]);
        d[k * len * dirs..(k + 1) * len * dirs].copy_from_slice(ts);
    };
    record(&mut tube, &mut d, &s, &ts, 0);
    let micro = spec.substeps + 1;
    let h = spec.dt / micro as f64;
    let mut ks: Vec<Vec<f64>> = vec![vec![0.0; len]; 5];
    let mut tks: Vec<Vec<f64>> = vec![vec![0.0; len * dirs]; 5];
    let (mut st, mut tst) = (vec![0.0; len], vec![0.0; len * dirs]);
    for k in 0..steps {
        let r = if problem.rows == 1 { 0 } else { k };
        let u = &problem.u[r * m..(r + 1) * m];
        let tk = spec.t0 + k as f64 * spec.dt;
        for jm in 0..micro {
            let t = tk + jm as f64 * h;
            let stages: &[(f64, f64)] = match spec.method {
                Method::Euler => &[(0.0, 0.0)],
                // (stage offset of the state, time offset): the classic RK4 tableau, as `rk4_step`
                Method::Rk4 => &[(0.0, 0.0), (0.5 * h, 0.5 * h), (0.5 * h, 0.5 * h), (h, h)],
            };
            for (q, &(c, dt_off)) in stages.iter().enumerate() {
                if q == 0 {
                    st.copy_from_slice(&s);
                    tst.copy_from_slice(&ts);
                } else {
                    for e in 0..len {
                        st[e] = s[e] + c * ks[q - 1][e];
                    }
                    for e in 0..len * dirs {
                        tst[e] = ts[e] + c * tks[q - 1][e];
                    }
                }
                let (kq, tkq) = (&mut ks[q], &mut tks[q]);
                field.eval(&st, &tst, u, k, t + dt_off, kq, tkq);
            }
            match spec.method {
                Method::Euler => {
                    for e in 0..len {
                        s[e] += h * ks[0][e];
                    }
                    for e in 0..len * dirs {
                        ts[e] += h * tks[0][e];
                    }
                }
                Method::Rk4 => {
                    let c = h / 6.0;
                    for e in 0..len {
                        s[e] += c * (ks[0][e] + 2.0 * ks[1][e] + 2.0 * ks[2][e] + ks[3][e]);
                    }
                    for e in 0..len * dirs {
                        ts[e] += c * (tks[0][e] + 2.0 * tks[1][e] + 2.0 * tks[2][e] + tks[3][e]);
                    }
                }
            }
            if spec.inflate && s.iter().all(|v| v.is_finite()) {
                let (k5, tk5) = (&mut ks[4], &mut tks[4]);
                let (k5, tk5) = (&mut **k5, &mut **tk5);
                field.eval(&s, &ts, u, k, t + h, k5, tk5);
                for e in 0..len {
                    // the widening of `truncation_estimate`, |a| + |b|, and its active branch
                    let (a, ta, b, tb): (f64, Vec<f64>, f64, Vec<f64>) = match spec.method {
                        Method::Euler => {
                            let a = h * (ks[0][e] - ks[4][e]);
                            (a, (0..dirs).map(|x| h * (tks[0][e * dirs + x] - tks[4][e * dirs + x])).collect(), 0.0, vec![0.0; dirs])
                        }
                        Method::Rk4 => {
                            let a = h / 6.0 * (ks[3][e] - ks[4][e]);
                            let b = h / 12.0 * (ks[0][e] - ks[1][e] - ks[2][e] + ks[4][e]);
                            let ta = (0..dirs).map(|x| h / 6.0 * (tks[3][e * dirs + x] - tks[4][e * dirs + x])).collect();
                            let tb = (0..dirs)
                                .map(|x| h / 12.0 * (tks[0][e * dirs + x] - tks[1][e * dirs + x] - tks[2][e * dirs + x] + tks[4][e * dirs + x]))
                                .collect();
                            (a, ta, b, tb)
                        }
                    };
                    let err = a.abs() + b.abs();
                    let sign = if e < n { -1.0 } else { 1.0 };
                    if e < n {
                        s[e] -= err;
                    } else {
                        s[e] += err;
                    }
                    // |.|' = sign, +1 at 0 (the right derivative, as `abs`)
                    let (sa, sb) = (if a >= 0.0 { 1.0 } else { -1.0 }, if b >= 0.0 { 1.0 } else { -1.0 });
                    for x in 0..dirs {
                        ts[e * dirs + x] += sign * (sa * ta[x] + sb * tb[x]);
                    }
                }
            }
            for i in 0..n {
                let (lo, hi) = (s[i], s[n + i]);
                if !(lo.is_finite() && hi.is_finite()) {
                    return Err(ReachError::Unbounded { step: k + 1, state: i });
                }
                if lo > hi {
                    return Err(ReachError::Inverted { step: k + 1, state: i, lo, hi });
                }
            }
            if jm + 1 < micro {
                let at = (k * spec.substeps + jm) * n;
                tube.inner_lower[at..at + n].copy_from_slice(&s[..n]);
                tube.inner_upper[at..at + n].copy_from_slice(&s[n..]);
            }
        }
        record(&mut tube, &mut d, &s, &ts, k + 1);
    }
    Ok(TubeSensitivity { tube, d, dirs })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::embed::Embedding;
    use crate::integrate::{reach, Inputs};
    use crate::tape::Op::*;

    fn bicycle() -> Tape {
        let (lr, lf) = (3.3, 2.2);
        let ops = vec![
            X(0), X(1), X(2), X(3), U(0), U(1), W(0),
            Tan(5), Const(lr / (lf + lr)), Mul(8, 7), Atan(9),
            Add(2, 10), Cos(11), Mul(3, 12),
            Sin(11), Mul(3, 14),
            Const(1.0 / lr), Mul(3, 16), Sin(10), Mul(17, 18),
            Add(4, 6),
        ];
        Tape::new(ops, vec![13, 15, 19, 20], 4, 2, 1, 0).unwrap()
    }

    /// The icy-road setting: 28 steps, 4 moves of 7 steps.
    fn moves() -> Vec<f64> {
        let mv = [[-1.0, 0.05], [0.5, -0.1], [-2.0, 0.08], [1.0, 0.0]];
        (0..28).flat_map(|k| mv[k / 7]).collect()
    }

    #[test]
    fn values_are_the_engines_and_derivatives_the_finite_differences() {
        let tape = bicycle();
        let bounds = Bounds::constant(&[Interval { lo: -0.5, hi: 0.8 }]);
        let (lo, hi) = ([0.0, -0.3, -0.05, 10.0], [0.4, 0.3, 0.05, 10.5]);
        let u = moves();
        for (mode, method, inflate, substeps) in [
            (DisturbanceMode::Face, Method::Rk4, false, 0),
            (DisturbanceMode::Face, Method::Rk4, true, 0),
            (DisturbanceMode::Box, Method::Rk4, false, 1),
            (DisturbanceMode::Face, Method::Euler, false, 0),
        ] {
            let spec = ReachSpec { dt: 0.1, steps: 28, substeps, method, t0: 0.0, inflate };
            let run = |lo: &[f64], hi: &[f64], u: &[f64]| {
                let p = SensitivityProblem { tape: &tape, bounds: &bounds, params: &[], mode, x0_lo: lo, x0_hi: hi, u, rows: 28 };
                reach_sensitivity(&p, &spec).unwrap()
            };
            let sens = run(&lo, &hi, &u);
            let emb = Embedding::new(&tape, &bounds, &[], mode).unwrap();
            let engine = reach(&emb, &lo, &hi, &Inputs { lo: &u, hi: &u, rows: 28, m: 2 }, &spec).unwrap();
            assert_eq!(sens.tube, engine, "{mode:?} {method:?}: the values are the engine's tube");
            // every input value and initial end against finite differences of the engine's tube:
            // central where the two one-sided ones agree (smooth), else (a kink of the embedding
            // between them) one of the one-sided ones
            let tube = |lo: &[f64], hi: &[f64], u: &[f64]| reach(&emb, lo, hi, &Inputs { lo: u, hi: u, rows: 28, m: 2 }, &spec).unwrap();
            let dirs = sens.dirs;
            let (mut worst, mut kinks, mut kink_worst): (f64, usize, f64) = (0.0, 0, 0.0);
            let shifted = |e: usize, h: f64| {
                let (mut uu, mut l, mut hh) = (u.clone(), lo.to_vec(), hi.to_vec());
                if e < 56 {
                    uu[e] += h;
                } else if e < 60 {
                    l[e - 56] += h;
                } else {
                    hh[e - 60] += h;
                }
                tube(&l, &hh, &uu)
            };
            for e in 0..dirs {
                let (h, h2) = (1e-6, 1e-7);
                let (a, b, a2, b2) = (shifted(e, h), shifted(e, -h), shifted(e, h2), shifted(e, -h2));
                for k in 0..=28 {
                    for r in 0..8 {
                        let end = |t: &TubeData| if r < 4 { t.lower[k * 4 + r] } else { t.upper[k * 4 + r - 4] };
                        let vc = end(&engine);
                        let (right, left, central) = ((end(&a) - vc) / h, (vc - end(&b)) / h, (end(&a) - end(&b)) / (2.0 * h));
                        let (right2, left2) = ((end(&a2) - vc) / h2, (vc - end(&b2)) / h2);
                        let got = sens.d[(k * 8 + r) * dirs + e];
                        let rel = |x: f64| (got - x).abs() / x.abs().max(1.0);
                        // a kink: the one-sided differences stay apart as the step shrinks (where
                        // the map is smooth they close in like the step)
                        let gap = (right - left).abs();
                        let kink = gap > 1e-7 * central.abs().max(1.0) && (right2 - left2).abs() > 0.5 * gap;
                        if !kink {
                            worst = worst.max(rel(central));
                            assert!(rel(central) < 1e-5, "{mode:?} {method:?}: d end {r} of box {k} / direction {e}: {got} vs {central}");
                        } else {
                            // (with the inflate widening the stages of one step can sit on
                            // different sides of a kink, and the one-sided differences mix them)
                            kinks += 1;
                            let off = rel(right2).min(rel(left2));
                            kink_worst = kink_worst.max(off);
                            assert!(off < if inflate { 1e-3 } else { 1e-5 }, "{mode:?} {method:?}: at a kink, {got} is neither {right2} nor {left2}");
                        }
                    }
                }
            }
            eprintln!("{mode:?} {method:?} inflate {inflate}: worst relative error {worst:.1e}; {kinks} entries at kinks, within {kink_worst:.1e} of a one-sided difference");
            assert!(worst < 1e-5);
        }
    }

    #[test]
    fn at_a_kink_one_of_the_one_sided_derivatives() {
        // x' = |x| from the box [-1, 1]: the upper end's slope is 1 = the derivative of either
        // corner; the lower end, -1's |.| = 1 at the corner... and x' = |x| + u with u at 0: from
        // [0, 0] the lower end sits on the kink of |x|: its derivative along the initial lower end
        // is one of the one-sided ones (+1 or -1 times the flow)
        let tape = Tape::new(vec![X(0), Abs(0), U(0), Add(1, 2)], vec![3], 1, 1, 0, 0).unwrap();
        let bounds = Bounds::constant(&[]);
        let spec = ReachSpec { dt: 0.01, steps: 1, substeps: 0, method: Method::Euler, t0: 0.0, inflate: false };
        let p = SensitivityProblem { tape: &tape, bounds: &bounds, params: &[], mode: DisturbanceMode::Face, x0_lo: &[0.0], x0_hi: &[0.0], u: &[0.0], rows: 1 };
        let s = reach_sensitivity(&p, &spec).unwrap();
        // lower end after one step: lo + h |lo|: d/dlo = 1 + h * (+-1)
        let d = s.d[2 * s.dirs + 1];
        let (right, left) = (1.0 + 0.01, 1.0 - 0.01);
        assert!(d == right || d == left, "{d}");
        // the one-sided finite differences are those two
        let f = |x: f64| x + 0.01 * x.abs();
        assert!(((f(1e-7) - f(0.0)) / 1e-7 - right).abs() < 1e-9 && ((f(0.0) - f(-1e-7)) / 1e-7 - left).abs() < 1e-9);
    }
}
