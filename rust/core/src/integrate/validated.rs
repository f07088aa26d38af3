//! Validated tubes (`method = "validated"`): boxes that contain every true trajectory by
//! construction, at the sample times and over each whole step, in floating point.
//!
//! **The argument.** Let `[L(t), U(t)]` be absolutely continuous with, for every i and almost
//! every t in a step, `L_i'(t) <= d_i(L(t), U(t))` and `U_i'(t) >= dhat_i(L(t), U(t))`, where
//! `d_i` is a lower bound of `f_i` over the lower face of `[L, U]` (`x_i = L_i`, the disturbance
//! over its bounds there) and `dhat_i` an upper bound over the upper face. If a true trajectory
//! starts inside, it stays inside: at a first exit through, say, the lower face i, `x_i' =
//! f_i >= d_i >= L_i'`, so it cannot cross (Mueller's comparison theorem; with non-strict
//! inequalities through the usual `L - eps e^{Kt}` argument, f Lipschitz). No exact embedding
//! trajectory is needed, only curves that satisfy these inequalities, and the check is done here.
//!
//! **One step** of length h from the sound box `s_k`:
//! 1. A candidate: the RK4 step `s_c` of the face embedding, its field `k1` at `s_k` and `k5` at
//!    `s_c`.
//! 2. The curves: per box end the cubic Hermite curve `p` from `s_k` to `s_c` with slopes `k1`,
//!    `k5` (control points `s_k, s_k + h k1 / 3, s_c - h k5 / 3, s_c`: its range lies in their
//!    hull, its derivative's in the hull of the differences), pushed outward by a slack
//!    `gamma t`: `L = p - gamma_L t`, `U = p + gamma_U t`. The curves start at `s_k` exactly.
//! 3. The check: the face embedding evaluated over the whole step on [`Band`]s (intervals whose
//!    ends are functions of time known by value, range and derivative) gives, per face, `d_i`
//!    as a function of time; the defect `d_i - L_i'` is bounded below over the step by its
//!    mean-value form around the midpoint (`super::band`). Disturbance bounds are taken over
//!    the hull of the step's boxes (the face's in face mode): constant over the step, and never
//!    smaller than at any instant (inclusion-monotone).
//! 4. If every defect bound is >= 0 the step is proven; the new box is `[L(h), U(h)]` rounded
//!    outward and the step's enclosure is the curves' range. If not, the slack grows by the
//!    missing amount (times 1.25; the slack changes the defect one-for-one up to a term of
//!    second order) and the check is repeated, up to [`TRIES`] times; then the step is halved
//!    (up to [`HALVINGS`] times, the two halves each proven the same way), and past that the
//!    tube fails with [`ReachError::NotValidated`] naming the step. Nothing unproven is returned.
//!
//! **Order.** The defect of the Hermite curve is O(h^3) and the width of its derivative's
//! enclosure O(h) (the mean-value form cancels the leading term), so the slack is O(h^2) per
//! unit time and the tube is wider than the RK4 tube by O(h^2) overall; at a kink (a product
//! changing sign case, a sin extremum entering a face) that step alone loses O(h^2).

use super::band::{Band, Fn1};
use super::step::{rk4_step, Rk4Scratch};
use super::*;
use crate::embed::DisturbanceMode;
use crate::tape::OpList;

/// Checks of one step with growing slack before the step is halved.
pub const TRIES: usize = 6;
/// Halvings of a step before the tube fails.
pub const HALVINGS: u32 = 4;

/// Per state: the ops its faces change (None: none) and the disturbances bounded on its faces.
struct Faces {
    ops: Vec<Option<OpList>>,
    w: Vec<Vec<u32>>,
}

/// One problem's validated integration: the embedding, its scratch and the slack guesses.
pub(super) struct Validator<'e, 'a> {
    emb: &'e Embedding<'a>,
    faces: Faces,
    ws: crate::embed::Workspace,
    sc: Rk4Scratch,
    cand: Vec<f64>,
    k5: Vec<f64>,
    /// The slack per box end (lower ends, then upper ends), carried over as the next step's guess.
    gamma: Vec<f64>,
    pos: Vec<Fn1>,
    der: Vec<Fn1>,
    defect: Vec<f64>,
    x: Vec<Band>,
    xh: Vec<Interval>,
    u: Vec<Band>,
    w: Vec<Band>,
    w_box: Vec<Band>,
    v: Vec<Band>,
    v_box: Vec<Band>,
}

/// What a proven step gives: the box at its end and the hull of its boxes.
struct Proven<'s> {
    next: &'s mut [f64],
    hull: &'s mut [f64],
}

impl<'e, 'a> Validator<'e, 'a> {
    pub(super) fn new(emb: &'e Embedding<'a>) -> Validator<'e, 'a> {
        let tape = emb.tape();
        let (n, p) = (tape.n(), tape.p());
        let (ops, w) = crate::embed::face_lists(tape, emb.bounds(), emb.mode());
        let ops = ops
            .into_iter()
            .map(|o| if o.is_empty() { None } else { tape.op_list(o) })
            .collect();
        let e = Band::constant(Interval::point(0.0));
        let f = Fn1::constant(Interval::point(0.0));
        Validator {
            emb,
            faces: Faces { ops, w },
            ws: emb.workspace(),
            sc: Rk4Scratch::new(2 * n),
            cand: vec![0.0; 2 * n],
            k5: vec![0.0; 2 * n],
            gamma: vec![0.0; 2 * n],
            pos: vec![f; 2 * n],
            der: vec![f; 2 * n],
            defect: vec![0.0; 2 * n],
            x: vec![e; n],
            xh: vec![Interval::point(0.0); n],
            u: vec![e; tape.m()],
            w: vec![e; p],
            w_box: vec![e; p],
            v: vec![e; tape.len()],
            v_box: vec![e; tape.len()],
        }
    }

    /// Prove one step of length `h` from the box `s` (lower ends, then upper ends) at time `t`:
    /// the box at its end into `next`, the hull of its boxes into `hull` (same layout). Halves the
    /// step where the check fails (see the module docs); `Err` when even the smallest piece
    /// fails.
    pub(super) fn step(
        &mut self,
        s: &[f64],
        t: f64,
        h: f64,
        u: &[Interval],
        next: &mut [f64],
        hull: &mut [f64],
    ) -> Result<(), ()> {
        self.step_at(s, t, h, u, Proven { next, hull }, 0)
    }

    fn step_at(
        &mut self,
        s: &[f64],
        t: f64,
        h: f64,
        u: &[Interval],
        out: Proven,
        depth: u32,
    ) -> Result<(), ()> {
        let Proven { next, hull } = out;
        if self.try_step(s, t, h, u, next, hull) {
            return Ok(());
        }
        if depth >= HALVINGS {
            return Err(());
        }
        // two halves, each proven; the slack needed shrinks with the step (O(h^2))
        self.gamma.iter_mut().for_each(|g| *g *= 0.25);
        let n2 = s.len();
        let mut mid = vec![0.0; n2];
        let mut hull2 = vec![0.0; n2];
        self.step_at(
            s,
            t,
            0.5 * h,
            u,
            Proven {
                next: &mut mid,
                hull: &mut *hull,
            },
            depth + 1,
        )?;
        self.step_at(
            &mid,
            t + 0.5 * h,
            0.5 * h,
            u,
            Proven {
                next,
                hull: &mut hull2,
            },
            depth + 1,
        )?;
        let n = n2 / 2;
        for j in 0..n {
            hull[j] = hull[j].min(hull2[j]);
            hull[n + j] = hull[n + j].max(hull2[n + j]);
        }
        Ok(())
    }

    /// One attempt at a step of length `h` (with up to [`TRIES`] slacks).
    fn try_step(
        &mut self,
        s: &[f64],
        t: f64,
        h: f64,
        u: &[Interval],
        next: &mut [f64],
        hull: &mut [f64],
    ) -> bool {
        let n = self.emb.tape().n();
        {
            let (emb, ws) = (self.emb, &mut self.ws);
            let mut field = |x: &[f64], t: f64, u: &[Interval], ds: &mut [f64]| {
                let (dl, dh) = ds.split_at_mut(n);
                emb.eval(&x[..n], &x[n..], u, t, ws, dl, dh);
            };
            rk4_step(&mut field, s, &mut self.cand, t, h, u, &mut self.sc);
            field(&self.cand, t + h, u, &mut self.k5);
        }
        if !self
            .cand
            .iter()
            .chain(&self.k5)
            .chain(&self.sc.k1)
            .all(|v| v.is_finite())
        {
            return false;
        }
        for (b, &ui) in self.u.iter_mut().zip(u) {
            *b = Band::constant(ui);
        }
        for _ in 0..TRIES {
            self.curves(s, h);
            self.defects(t, h, u);
            if self.defect.iter().all(|&g| g >= 0.0) {
                for c in 0..2 * n {
                    let end = Interval::point(self.cand[c]).add(self.slack(c, Interval::point(h)));
                    next[c] = if c < n { end.lo } else { end.hi };
                    hull[c] = if c < n {
                        self.pos[c].r.lo
                    } else {
                        self.pos[c].r.hi
                    };
                }
                // the next step's guess: the slack this one needed, with the same margin
                for (g, &d) in self.gamma.iter_mut().zip(&self.defect) {
                    *g = (*g - d).max(0.0) * 1.25;
                }
                return true;
            }
            for (g, &d) in self.gamma.iter_mut().zip(&self.defect) {
                if d < 0.0 {
                    *g = (*g - d) * 1.25;
                }
            }
            if !self.gamma.iter().all(|g| g.is_finite()) {
                self.gamma.fill(0.0);
                return false;
            }
        }
        false
    }

    /// `sign * gamma_c * span` for box end c: down for lower ends, up for upper ones.
    #[inline]
    fn slack(&self, c: usize, span: Interval) -> Interval {
        let g = Interval::point(self.gamma[c]).mul(span);
        if c < self.gamma.len() / 2 {
            g.neg()
        } else {
            g
        }
    }

    /// The curves of the box ends over the step and their derivatives, as functions of
    /// `sigma = 2 t / h - 1` (module docs, step 2).
    fn curves(&mut self, s: &[f64], h: f64) {
        let p = Interval::point;
        let half = 0.5 * h;
        let over = Interval { lo: 0.0, hi: h };
        for c in 0..s.len() {
            let (p0, p3) = (s[c], self.cand[c]);
            let (p1, p2) = (p0 + h / 3.0 * self.sc.k1[c], p3 - h / 3.0 * self.k5[c]);
            let (i0, i1, i2, i3) = (p(p0), p(p1), p(p2), p(p3));
            let (e01, e12, e23) = (i1.sub(i0), i2.sub(i1), i3.sub(i2));
            // Bernstein form of the cubic on [0, h]: value at h/2, range, and d/dsigma = h/2 d/dt
            let mid = i0.add(p(3.0).mul(i1.add(i2))).add(i3).mul(p(0.125));
            let range = Interval {
                lo: p0.min(p1).min(p2.min(p3)),
                hi: p0.max(p1).max(p2.max(p3)),
            };
            let dsig = p(1.5).mul(e01.hull(e12).hull(e23));
            // the derivative d/dt: Bernstein coefficients q = 3 e / h of a quadratic
            let k = p(3.0).div(p(h));
            let (q0, q1, q2) = (e01.mul(k), e12.mul(k), e23.mul(k));
            let dmid = q0.add(p(2.0).mul(q1)).add(q2).mul(p(0.25));
            let drange = q0.hull(q1).hull(q2);
            let dd = q1.sub(q0).hull(q2.sub(q1));
            let g_half = self.slack(c, p(half));
            let g_rate = self.slack(c, p(1.0));
            self.pos[c] = Fn1 {
                v: mid.add(g_half),
                r: range.add(self.slack(c, over)),
                d: dsig.add(g_half),
            }
            .tight();
            self.der[c] = Fn1 {
                v: dmid.add(g_rate),
                r: drange.add(g_rate),
                d: dd,
            }
            .tight();
        }
    }

    /// The lower bounds over the step of `d_i - L_i'` and `U_i' - dhat_i` into `self.defect`
    /// (module docs, step 3).
    fn defects(&mut self, t: f64, h: f64, u: &[Interval]) {
        let emb = self.emb;
        let (tape, bounds, params) = (emb.tape(), emb.bounds(), emb.params());
        let n = tape.n();
        for j in 0..n {
            let (lo, hi) = (self.pos[j], self.pos[n + j]);
            self.x[j] = Band { lo, hi };
            self.xh[j] = Interval {
                lo: lo.r.lo,
                hi: hi.r.hi.max(lo.r.lo),
            };
        }
        for k in 0..tape.p() {
            self.w_box[k] = Band::constant(bounds.eval(k, &self.xh, u));
        }
        self.w.copy_from_slice(&self.w_box);
        let p = Interval::point;
        let time = Fn1 {
            v: p(t).add(p(0.5 * h)),
            r: Interval {
                lo: t,
                hi: p(t).add(p(h)).hi,
            },
            d: p(0.5 * h),
        };
        let time = Band::point(time);
        tape.eval(&self.x, &self.u, &self.w, time, params, &mut self.v);
        self.v_box.copy_from_slice(&self.v);
        let faces = &self.faces;
        for i in 0..n {
            let out = tape.outputs()[i] as usize;
            for lower in [true, false] {
                let face = if lower { self.pos[i] } else { self.pos[n + i] };
                let value = match &faces.ops[i] {
                    None => self.v_box[out],
                    Some(list) => {
                        self.x[i] = Band::point(face);
                        if emb.mode() == DisturbanceMode::Face && !faces.w[i].is_empty() {
                            let whole = self.xh[i];
                            self.xh[i] = face.r;
                            for &k in &faces.w[i] {
                                self.w[k as usize] =
                                    Band::constant(bounds.eval(k as usize, &self.xh, u));
                            }
                            self.xh[i] = whole;
                        }
                        tape.eval_subset(
                            list,
                            &self.x,
                            &self.u,
                            &self.w,
                            time,
                            params,
                            &mut self.v,
                        );
                        let value = self.v[out];
                        for &op in list.ops() {
                            self.v[op as usize] = self.v_box[op as usize];
                        }
                        for &k in &faces.w[i] {
                            self.w[k as usize] = self.w_box[k as usize];
                        }
                        self.x[i] = Band {
                            lo: self.pos[i],
                            hi: self.pos[n + i],
                        };
                        value
                    }
                };
                if lower {
                    self.defect[i] = value.lo.sub(self.der[i]).min_value();
                } else {
                    self.defect[n + i] = self.der[n + i].sub(value.hi).min_value();
                }
            }
        }
        // NaN (no information) fails the check
        for d in self.defect.iter_mut() {
            if d.is_nan() {
                *d = f64::NEG_INFINITY;
            }
        }
    }
}

/// The validated tube of one problem into `out` (see the module docs), stopped and counted
/// through `watch`. Its step enclosures go to `out.step_lower` / `out.step_upper`, one row per
/// step whose inner boxes the record keeps.
pub(super) fn reach_validated(
    emb: &Embedding,
    p: &Problem,
    spec: &ReachSpec,
    out: &mut TubeOut,
    watch: &Watch,
) -> Result<(), ReachError> {
    let tape = emb.tape();
    let (n, m) = (tape.n(), tape.m());
    let (steps, rec) = (spec.steps, spec.record);
    let micro = spec.substeps + 1;
    let h = spec.dt / micro as f64;
    let mut s = [p.x0_lo, p.x0_hi].concat();
    let mut next = vec![0.0; 2 * n];
    let mut piece = vec![0.0; 2 * n];
    let mut hull = vec![0.0; 2 * n];
    let mut row = vec![Interval::point(0.0); m];
    let write = |o: &mut [f64], r: usize, v: &[f64]| o[r * n..r * n + n].copy_from_slice(v);
    if let Some(r) = rec.row(0, steps) {
        write(out.lower, r, &s[..n]);
        write(out.upper, r, &s[n..]);
    }
    let mut val = Validator::new(emb);
    let mut blocks = Blocks::new(watch, steps, 1);
    loop {
        let block = match blocks.next_block() {
            Ok(Some(block)) => block,
            Ok(None) => return Ok(()),
            Err(Stopped) => return Err(ReachError::Interrupted),
        };
        for k in block {
            p.inputs.row(k, &mut row);
            let tk = spec.t0 + k as f64 * spec.dt;
            hull[..n].copy_from_slice(&s[..n]);
            hull[n..].copy_from_slice(&s[n..]);
            let inner_row = rec.inner_row(k, steps);
            for jm in 0..micro {
                let t = tk + jm as f64 * h;
                let res = val.step(&s, t, h, &row, &mut next, &mut piece);
                if res.is_err() {
                    blocks.finish();
                    return Err(ReachError::NotValidated { step: k + 1 });
                }
                if let Err(e) = check_box(&next, n, k + 1) {
                    blocks.finish();
                    return Err(e);
                }
                for j in 0..n {
                    hull[j] = hull[j].min(piece[j]);
                    hull[n + j] = hull[n + j].max(piece[n + j]);
                }
                std::mem::swap(&mut s, &mut next);
                if let (true, Some(r)) = (jm + 1 < micro, inner_row) {
                    let at = r * spec.substeps + jm;
                    write(out.inner_lower, at, &s[..n]);
                    write(out.inner_upper, at, &s[n..]);
                }
            }
            if let Some(r) = rec.row(k + 1, steps) {
                write(out.lower, r, &s[..n]);
                write(out.upper, r, &s[n..]);
            }
            if let Some(r) = inner_row {
                write(out.step_lower, r, &hull[..n]);
                write(out.step_upper, r, &hull[n..]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bounds::Bounds;
    use crate::tape::{Op::*, Tape};

    fn spec(dt: f64, steps: usize, substeps: usize, method: Method) -> ReachSpec {
        ReachSpec {
            dt,
            steps,
            substeps,
            method,
            t0: 0.0,
            inflate: method != Method::Validated,
            record: Record::All,
        }
    }

    #[test]
    fn linear_decay_contains_the_exact_tube_tightly() {
        // x' = -x + w, w in [-0.5, 0.5]: exact lo(t) = -0.5 + (lo0 + 0.5) e^{-t}
        let tape = Tape::new(vec![X(0), W(0), Neg(0), Add(2, 1)], vec![3], 1, 0, 1, 0).unwrap();
        let b = Bounds::constant(&[Interval { lo: -0.5, hi: 0.5 }]);
        let emb = Embedding::new(&tape, &b, &[], DisturbanceMode::Box).unwrap();
        let tube = reach(
            &emb,
            &[1.0],
            &[2.0],
            &Inputs::constant(&[], &[]),
            &spec(0.01, 100, 1, Method::Validated),
        )
        .unwrap();
        for k in 0..=100 {
            let e = (-(k as f64) * 0.01).exp();
            let (lo, hi) = (-0.5 + 1.5 * e, 0.5 + 1.5 * e);
            assert!(tube.lower[k] <= lo && tube.upper[k] >= hi, "step {k}");
            // the slack is O(h^2) per unit time: about h^2 / 4 |x''| (1e-5 here at t = 1)
            assert!(
                lo - tube.lower[k] < 1e-5 && tube.upper[k] - hi < 1e-5,
                "step {k}: {} {}",
                lo - tube.lower[k],
                tube.upper[k] - hi
            );
        }
        // the step enclosures hold the samples on both sides and the exact tube inside the step
        for k in 0..100 {
            let (sl, su) = (tube.step_lower[k], tube.step_upper[k]);
            assert!(
                sl <= tube.lower[k].min(tube.lower[k + 1])
                    && su >= tube.upper[k].max(tube.upper[k + 1])
            );
            for j in 1..10 {
                let e = (-(k as f64 + 0.1 * j as f64) * 0.01).exp();
                assert!(sl <= -0.5 + 1.5 * e && su >= 0.5 + 1.5 * e);
            }
        }
        assert_eq!(tube.step_lower.len(), 100);
        assert_eq!(tube.inner_lower.len(), 100);
    }

    #[test]
    fn pendulum_tube_is_as_tight_as_rk4_and_batches_agree() {
        // x0' = x1, x1' = -4 sin(x0) - 0.5 x1 + u: kinks where sin's extremum enters the box
        let tape = Tape::new(
            vec![
                X(0),
                X(1),
                U(0),
                Sin(0),
                Const(-4.0),
                Mul(4, 3),
                Const(-0.5),
                Mul(6, 1),
                Add(5, 7),
                Add(8, 2),
            ],
            vec![1, 9],
            2,
            1,
            0,
            0,
        )
        .unwrap();
        let b = Bounds::constant(&[]);
        for mode in [DisturbanceMode::Box, DisturbanceMode::Face] {
            let emb = Embedding::new(&tape, &b, &[], mode).unwrap();
            let u = Inputs::constant(&[-0.1], &[0.1]);
            let (lo, hi) = ([1.2, -0.2], [1.5, 0.2]);
            let rk = reach(&emb, &lo, &hi, &u, &spec(0.01, 300, 0, Method::Rk4)).unwrap();
            let va = reach(&emb, &lo, &hi, &u, &spec(0.01, 300, 0, Method::Validated)).unwrap();
            for j in 0..2 {
                let (wr, wv) = (
                    rk.upper[600 + j] - rk.lower[600 + j],
                    va.upper[600 + j] - va.lower[600 + j],
                );
                assert!(
                    wv >= wr * (1.0 - 1e-6) && wv < 1.01 * wr,
                    "{mode:?} state {j}: validated {wv} vs RK4 {wr}"
                );
            }
            let problem = Problem {
                x0_lo: &lo,
                x0_hi: &hi,
                inputs: u,
            };
            let items = vec![
                BatchItem {
                    embedding: 0,
                    problem
                };
                3
            ];
            let batch = reach_batch(
                std::slice::from_ref(&emb),
                &items,
                &spec(0.01, 300, 0, Method::Validated),
            );
            assert!(batch.iter().all(|t| t.as_ref().unwrap() == &va));
        }
    }

    #[test]
    fn a_step_that_cannot_be_proven_is_an_error_naming_it() {
        // x' = -sqrt(x) from [0, 1]: the lower face sits at 0, where sqrt's slope is infinite (not
        // Lipschitz): no step size proves it, while RK4 happily returns a box
        let tape = Tape::new(vec![X(0), Sqrt(0), Neg(1)], vec![2], 1, 0, 0, 0).unwrap();
        let b = Bounds::constant(&[]);
        let emb = Embedding::new(&tape, &b, &[], DisturbanceMode::Face).unwrap();
        assert!(reach(
            &emb,
            &[0.0],
            &[1.0],
            &Inputs::constant(&[], &[]),
            &spec(0.01, 10, 0, Method::Rk4)
        )
        .is_ok());
        let r = reach(
            &emb,
            &[0.0],
            &[1.0],
            &Inputs::constant(&[], &[]),
            &spec(0.01, 10, 0, Method::Validated),
        );
        assert_eq!(r, Err(ReachError::NotValidated { step: 1 }));
        assert!(ReachError::NotValidated { step: 3 }
            .to_string()
            .contains("step 3"));
        // away from 0 it is smooth
        assert!(reach(
            &emb,
            &[0.5],
            &[1.0],
            &Inputs::constant(&[], &[]),
            &spec(0.01, 10, 0, Method::Validated)
        )
        .is_ok());
    }
}
