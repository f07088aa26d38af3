//! Validated tubes (`method = "validated"`): boxes that contain every true trajectory by
//! construction, at the sample times and over each whole step, in floating point.
//!
//! **The argument.** Let `[L(t), U(t)]` be absolutely continuous with, for every i and almost
//! every t in a step, `L_i'(t) <= d_i(L(t), U(t))` and `U_i'(t) >= dhat_i(L(t), U(t))`, where
//! `d_i` is a lower bound of `f_i` over the lower face of `[L, U]` (`x_i = L_i`, the disturbance
//! over its bounds there) and `dhat_i` an upper bound over the upper face. A true trajectory that
//! starts inside stays inside: at a first exit through, say, the lower face i, `x_i' = f_i >= d_i
//! >= L_i'`, so it cannot cross (Mueller's comparison theorem; with non-strict inequalities by the
//! usual `L - eps e^{Kt}` argument, f Lipschitz in x). No exact embedding trajectory is needed,
//! only curves that satisfy these inequalities, and those are checked here.
//!
//! **One step** of length h from the proven box `s_k`:
//! 1. A candidate: the RK4 step `s_c` of the face embedding, its field `k1` at `s_k` and `k5` at
//!    `s_c`.
//! 2. The curves: per box end the cubic Hermite curve `p` from `s_k` to `s_c` with slopes `k1`,
//!    `k5` (control points `s_k, s_k + h k1 / 3, s_c - h k5 / 3, s_c`: its range lies in their
//!    hull, its derivative's in the hull of their differences times 3 / h), pushed outward by a
//!    slack: `L = p - gamma_L t`, `U = p + gamma_U t`. The curves start at `s_k` exactly.
//! 3. The check: the face embedding evaluated over the whole step on [`Band`]s (intervals whose
//!    ends are functions of time known by value, range and derivative, `super::band`) gives per
//!    face `d_i` as a function of time; the defect `d_i - L_i'` is bounded below over the step by
//!    its mean-value form around the midpoint. Disturbance bounds are taken over the hull of the
//!    step's boxes (the face's hull in face mode): constant over the step and never smaller than
//!    at any instant (inclusion-monotone). Time enters as the interval of the real step's times.
//! 4. If every defect bound is >= 0 the step is proven; the new box is `[L(h), U(h)]` rounded
//!    outward and the step's enclosure is the curves' range. If not, the slack grows by the
//!    missing amount (times 1.25; the slack moves the defect one-for-one up to a second-order
//!    term) and the check is repeated, up to [`TRIES`] times; then the step is halved (up to
//!    [`HALVINGS`] times, both halves proven the same way); past that the tube fails with
//!    [`ReachError::NotValidated`] naming the step. A step proven only with a slack above
//!    [`SLACK_SHARE`] of a box component is halved too (stiff dynamics at a large step), down to
//!    the same limit, where it is kept; a check that fails where the slack already swamps the box
//!    halves at once (more slack would be refused). The next step starts halved as often as the
//!    last piece needed, one halving less when its slack was far below the refusal share
//!    ([`COARSEN`]). Nothing unproven is returned.
//!
//! With [`SlackHints`] a tube's steps start from the slack and depth the same steps ended with in
//! the tube before (a control loop's similar tubes), instead of the first from nothing and each
//! later one from its predecessor; the checks are the same.
//!
//! The step is generic over its check ([`StepCheck`]): the natural embedding's ([`NaturalCheck`])
//! and the Jacobian-based embedding's (`super::mixed::MixedCheck`, the closed loop `u = u_r + K (x
//! - x_r(t))` with the reference linear on each step) differ only in step 3.
//!
//! Every quantity derived from the floats of the candidate (the curves' values, ranges and
//! slopes) is enclosed with its rounding error; micro-steps (`substeps`) have float lengths that
//! add up to `dt` exactly (see [`micro_steps`]).
//!
//! **Order.** The Hermite curve's defect is O(h^3) and its enclosure over the step O(h^2) wide
//! (the mean-value form cancels the leading term), so the slack is O(h^2) per unit time (about
//! `h^2 |x''| / 2`); at a kink (a product changing sign case, a sin extremum entering a face)
//! that one step loses O(h^2).

use super::band::{Band, Fn1};
use super::step::{rk4_after_k1, rk4_step, Rk4Scratch};
use super::*;
use crate::embed::DisturbanceMode;
use crate::tape::{Op, OpList};

/// Checks of one step with growing slack before the step is halved.
pub const TRIES: usize = 6;
/// Halvings of a step before the tube fails.
pub const HALVINGS: u32 = 4;
/// The share of a box component (its width plus its move over the step) the slack of a step may
/// take before the step is halved instead. (0.05 before: on the ASIF's stiff backup loop it halved
/// nearly every 0.05 s step, and the pieces' wrapping cost more width than the larger slack; 8
/// landings: 0.66x the time per filter step, 307 instead of 712 modified inputs.)
pub const SLACK_SHARE: f64 = 0.2;
/// A step starts one halving coarser than the last when that one's slack took less than this
/// share of what is refused (see [`Validator::step`]).
pub const COARSEN: f64 = 0.1;
/// Micro-steps per step at most (see [`micro_steps`]).
pub const MAX_MICRO: usize = 256;

/// The lengths of `micro` micro-steps of a step `dt`: `micro - 1` of length h and a last one of
/// `dt - (micro - 1) h`, all floats that add up to `dt` exactly (h is `dt / micro` with its last 8
/// mantissa bits cleared, so `(micro - 1) h` is exact for `micro <= 256`, and the difference is
/// exact by Sterbenz's lemma).
pub fn micro_steps(dt: f64, micro: usize) -> (f64, f64) {
    if micro <= 1 {
        return (dt, dt);
    }
    let h = f64::from_bits((dt / micro as f64).to_bits() & !0xFF);
    (h, dt - (micro - 1) as f64 * h)
}


/// Where each step of a validated tube started its proof last time: per (micro-)step the slack
/// guesses and the halving depth the step's proof ended with. Passed to the next tube of a loop
/// that computes similar tubes one after another (a safety filter's candidates and certificates:
/// the same dynamics from nearby boxes), each step starts from what the same step needed the last
/// time instead of from where the step before it ended (a cold start at the tube's first step,
/// the slack's own change along the tube at the others): on the ASIF's backup tubes a third to a
/// half fewer checks. Only the work changes, not what is proven: every step is checked as without
/// (the slack found differs, so the boxes differ by some of it: a few % of their widths at large
/// steps of a stiff loop, either way). A slot of another size (another problem) is ignored and
/// overwritten.
#[derive(Clone, Debug, Default)]
pub struct SlackHints {
    slots: Vec<Option<(Vec<f64>, u32)>>,
    /// The step checks the last tube that used these hints made (what they save, measured).
    pub checks: usize,
}

impl SlackHints {
    pub fn new() -> SlackHints {
        SlackHints::default()
    }

    /// The number of (micro-)steps with a hint.
    pub fn len(&self) -> usize {
        self.slots.iter().filter(|s| s.is_some()).count()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn clear(&mut self) {
        self.slots.clear();
        self.checks = 0;
    }
}

/// A tube's view of its [`SlackHints`]: its step `k` is the hints' step `offset + k` (the pieces of
/// one tube share one set).
pub struct HintSlots<'h> {
    pub hints: &'h mut SlackHints,
    pub offset: usize,
}

impl<'h> HintSlots<'h> {
    /// A whole tube's view (offset 0), its check count started afresh.
    pub fn whole(hints: &'h mut SlackHints) -> HintSlots<'h> {
        hints.checks = 0;
        HintSlots { hints, offset: 0 }
    }
}

/// What a validated step proves things about: an embedding of `n` states, its field at a box (in
/// floats, for the candidate) and the defects of given curves over a step.
pub(super) trait StepCheck {
    fn n(&self) -> usize;
    /// The embedding's field at the box `s = [lo, hi]` at time `t` into `ds` (2n).
    fn field(&mut self, s: &[f64], t: f64, u: &[Interval], ds: &mut [f64]);
    /// Lower bounds over the step (real times `t + [0, h]`) of `d_i - L_i'` and `U_i' - dhat_i`
    /// into `defect` (lower ends, then upper; NaN where nothing is known) for the box whose ends
    /// are the curves `pos` with time derivatives `der` (module docs, step 3).
    fn defects(&mut self, pos: &[Fn1], der: &[Fn1], t: Interval, h: f64, u: &[Interval], defect: &mut [f64]);
    /// A new candidate's field evaluations begin (see `MixedCheck`).
    fn begin_candidate(&mut self) {}
}

/// Per state: the ops its faces change (None: none) and the disturbances bounded on its faces.
struct Faces {
    ops: Vec<Option<OpList>>,
    w: Vec<Vec<u32>>,
}

/// The natural embedding's check: the face embedding evaluated on bands.
pub(super) struct NaturalCheck<'e, 'a> {
    emb: &'e Embedding<'a>,
    faces: Faces,
    ws: crate::embed::Workspace,
    x: Vec<Band>,
    xh: Vec<Interval>,
    u: Vec<Band>,
    w: Vec<Band>,
    w_box: Vec<Band>,
    v: Vec<Band>,
    v_box: Vec<Band>,
}

impl<'e, 'a> NaturalCheck<'e, 'a> {
    pub(super) fn new(emb: &'e Embedding<'a>) -> NaturalCheck<'e, 'a> {
        let tape = emb.tape();
        let (n, p) = (tape.n(), tape.p());
        let (ops, w) = crate::embed::face_lists(tape, emb.bounds(), emb.mode());
        let ops = ops.into_iter().map(|o| if o.is_empty() { None } else { tape.op_list(o) }).collect();
        let e = Band::constant(Interval::point(0.0));
        NaturalCheck {
            emb,
            faces: Faces { ops, w },
            ws: emb.workspace(),
            x: vec![e; n],
            xh: vec![Interval::point(0.0); n],
            u: vec![e; tape.m()],
            w: vec![e; p],
            w_box: vec![e; p],
            v: vec![e; tape.len()],
            v_box: vec![e; tape.len()],
        }
    }
}

/// One problem's validated integration: the check, its scratch and the slack guesses.
pub(super) struct Validator<C> {
    pub(super) check: C,
    sc: Rk4Scratch,
    cand: Vec<f64>,
    k5: Vec<f64>,
    /// Whether `k5` is the field near the next step's start (the last step was proven whole),
    /// under the inputs `k5_u`.
    k5_starts: bool,
    k5_u: Vec<Interval>,
    /// The slack per box end (lower ends, then upper ends), carried over as the next step's guess.
    gamma: Vec<f64>,
    /// The slack the last proven check needed, per box end.
    guess: Vec<f64>,
    /// The halving depth the next step starts at (what the last one needed, see [`Self::step`]),
    /// the depth the last piece was proven at and the largest share of its refusal threshold its
    /// slack took (see [`Validator::swamps`]).
    level: u32,
    last_depth: u32,
    last_share: f64,
    pos: Vec<Fn1>,
    der: Vec<Fn1>,
    defect: Vec<f64>,
    /// Checks made since this was last read (see [`SlackHints::checks`]).
    checks: usize,
}

/// Where a proven step goes: the box at its end and the hull of its boxes (lower ends, then upper).
struct Proven<'s> {
    next: &'s mut [f64],
    hull: &'s mut [f64],
}

impl<C: StepCheck> Validator<C> {
    /// Start the next step from the hint in `slot`, if it is one of this problem's.
    fn load_hint(&mut self, hints: &SlackHints, slot: usize) {
        if let Some(Some((gamma, level))) = hints.slots.get(slot) {
            if gamma.len() == self.gamma.len() {
                self.gamma.copy_from_slice(gamma);
                self.level = *level;
            }
        }
    }

    /// Keep where the step just proven ended (its slack and depth, as the next step would start).
    fn store_hint(&self, hints: &mut SlackHints, slot: usize) {
        if hints.slots.len() <= slot {
            hints.slots.resize(slot + 1, None);
        }
        match &mut hints.slots[slot] {
            Some((g, l)) if g.len() == self.gamma.len() => {
                g.copy_from_slice(&self.gamma);
                *l = self.level;
            }
            other => *other = Some((self.gamma.clone(), self.level)),
        }
    }

    pub(super) fn new(check: C) -> Validator<C> {
        let n = check.n();
        let f = Fn1::constant(Interval::point(0.0));
        Validator {
            check,
            sc: Rk4Scratch::new(2 * n),
            cand: vec![0.0; 2 * n],
            k5: vec![0.0; 2 * n],
            k5_starts: false,
            k5_u: Vec::new(),
            gamma: vec![0.0; 2 * n],
            guess: vec![0.0; 2 * n],
            level: 0,
            last_depth: 0,
            last_share: f64::INFINITY,
            pos: vec![f; 2 * n],
            der: vec![f; 2 * n],
            defect: vec![0.0; 2 * n],
            checks: 0,
        }
    }

    /// Prove one step of length `h` from the box `s` (lower ends, then upper ends) starting at the
    /// real times `t` (an enclosure of the start; `t.lo` is the float the candidate uses): the box
    /// at its end into `next`, the hull of its boxes into `hull`. Halves the step where the check
    /// fails (module docs); `Err` when even the smallest piece fails.
    ///
    /// The step starts halved as often as the last one ended up (the slack guesses are for that
    /// length): a step the dynamics make too long for one proof is not tried whole again at
    /// every step only to fail. It starts one halving coarser when the last piece's slack was far
    /// below what is refused ([`COARSEN`]; the slack grows about 4-8 times when a step doubles).
    pub(super) fn step(&mut self, s: &[f64], t: Interval, h: f64, u: &[Interval], next: &mut [f64], hull: &mut [f64]) -> Result<(), ()> {
        let level = self.level;
        self.step_at(s, t, h, u, Proven { next, hull }, 0, level)?;
        self.level = self.last_depth;
        if self.level > 0 && self.last_share < COARSEN {
            self.level -= 1;
            self.gamma.iter_mut().for_each(|g| *g *= 4.0);
        }
        Ok(())
    }

    /// The step at halving `depth`, split without a try while `depth < level`.
    #[allow(clippy::too_many_arguments)]
    fn step_at(&mut self, s: &[f64], t: Interval, h: f64, u: &[Interval], out: Proven, depth: u32, level: u32) -> Result<(), ()> {
        let Proven { next, hull } = out;
        if depth >= level {
            if self.try_step(s, t, h, u, next, hull, depth < HALVINGS) {
                self.last_depth = depth;
                return Ok(());
            }
            if depth >= HALVINGS {
                return Err(());
            }
            // the slack needed shrinks with the step
            self.gamma.iter_mut().for_each(|g| *g *= 0.25);
        }
        // two halves (h / 2 is exact), each proven
        let (n2, half) = (s.len(), 0.5 * h);
        let mut mid = vec![0.0; n2];
        let mut hull2 = vec![0.0; n2];
        self.step_at(s, t, half, u, Proven { next: &mut mid, hull: &mut *hull }, depth + 1, level)?;
        self.step_at(&mid, t.add(Interval::point(half)), half, u, Proven { next, hull: &mut hull2 }, depth + 1, level)?;
        let n = n2 / 2;
        for j in 0..n {
            hull[j] = hull[j].min(hull2[j]);
            hull[n + j] = hull[n + j].max(hull2[n + j]);
        }
        Ok(())
    }

    /// One step of length `h`, checked with up to [`TRIES`] slacks.
    /// With `may_halve`, a proof whose slack is a large share of the box ([`SLACK_SHARE`] of a
    /// component's width plus its move) is refused: halving the step gives a far tighter one (a
    /// stiff component at a large step passes only with a slack that swamps the box).
    fn try_step(&mut self, s: &[f64], t: Interval, h: f64, u: &[Interval], next: &mut [f64], hull: &mut [f64], may_halve: bool) -> bool {
        let n = self.check.n();
        self.check.begin_candidate();
        {
            let check = &mut self.check;
            let mut field = |x: &[f64], t: f64, u: &[Interval], ds: &mut [f64]| check.field(x, t, u, ds);
            // the field at the step's start: the previous candidate's end field where the step
            // continues it under the same inputs (the start box is that end moved by the slack,
            // O(gamma h) away: only the candidate's accuracy depends on it, not the check)
            let same_u = self.k5_u.len() == u.len() && self.k5_u.iter().zip(u).all(|(a, b)| a.lo.to_bits() == b.lo.to_bits() && a.hi.to_bits() == b.hi.to_bits());
            if self.k5_starts && same_u {
                self.sc.k1.copy_from_slice(&self.k5);
                rk4_after_k1(&mut field, s, &mut self.cand, t.lo, h, u, &mut self.sc);
            } else {
                rk4_step(&mut field, s, &mut self.cand, t.lo, h, u, &mut self.sc);
            }
            field(&self.cand, t.lo + h, u, &mut self.k5);
        }
        self.k5_starts = false;
        self.k5_u.clear();
        self.k5_u.extend_from_slice(u);
        if !self.cand.iter().chain(&self.k5).chain(&self.sc.k1).all(|v| v.is_finite()) {
            return false;
        }
        // once the step is proven: `self.guess` the next step's slack guess (the slack it needed,
        // with the same margin, and a floor of rounding size: a defect of exactly 0 is rounding
        // noise away from failing the next check), `swamped` whether the slack swamps the box
        let mut proven: Option<bool> = None;
        for _ in 0..TRIES {
            self.curves(s, h);
            self.checks += 1;
            self.check.defects(&self.pos, &self.der, t, h, u, &mut self.defect);
            // NaN (no information) fails the check
            for d in self.defect.iter_mut() {
                if d.is_nan() {
                    *d = f64::NEG_INFINITY;
                }
            }
            if self.defect.iter().all(|&g| g >= 0.0) {
                for c in 0..2 * n {
                    // the curve's end, s_c -/+ gamma h, rounded outward
                    next[c] = if c < n { self.pos[c].r.lo.max(self.end(c, h).lo) } else { self.pos[c].r.hi.min(self.end(c, h).hi) };
                    hull[c] = if c < n { self.pos[c].r.lo } else { self.pos[c].r.hi };
                }
                let swamped = (0..2 * n).any(|c| self.swamps(c, s, h));
                let mut loose = false;
                for c in 0..2 * n {
                    let needed = (self.gamma[c] - self.defect[c]).max(0.0);
                    loose |= needed < 0.3 * self.gamma[c] && self.gamma[c] > self.floor(c);
                    self.guess[c] = needed;
                }
                let first = proven.is_none();
                proven = Some(swamped);
                // a slack grown in one jump may be far more than needed (the first check of a step
                // whose field changed, e.g. at an input switch): one more check with what it
                // needed, keeping this proof if that fails
                if first && loose {
                    for c in 0..2 * n {
                        self.gamma[c] = self.gamma[c].min(self.guess[c] * 1.1);
                    }
                    continue;
                }
            }
            if proven.is_some() {
                break;
            }
            // a box end the check failed at needs more than its slack: if that already swamps
            // the box, any proof here would be refused, so the step is halved at once
            let refused = may_halve && (0..2 * n).any(|c| self.defect[c] < 0.0 && self.swamps(c, s, h));
            for (g, &d) in self.gamma.iter_mut().zip(&self.defect) {
                if d < 0.0 {
                    *g = (*g - d) * 1.25;
                }
            }
            if !self.gamma.iter().all(|g| g.is_finite()) {
                self.gamma.fill(0.0);
                return false;
            }
            if refused {
                return false;
            }
        }
        match proven {
            // a proof whose slack swamps the box is refused while the step may still be halved
            Some(swamped) if !(swamped && may_halve) => {
                self.last_share = (0..2 * n).map(|c| self.share(c, s, h)).fold(0.0, f64::max);
                for c in 0..2 * n {
                    self.gamma[c] = self.guess[c] * 1.25 + 1e-12 * self.sc.k1[c].abs();
                }
                self.k5_starts = true;
                true
            }
            _ => false,
        }
    }

    /// Whether box end `c`'s slack swamps its component of the box `s` over a step `h` (more than
    /// [`SLACK_SHARE`] of its width plus its move; slacks at the rounding floor never do).
    fn swamps(&self, c: usize, s: &[f64], h: f64) -> bool {
        self.share(c, s, h) > 1.0
    }

    /// Box end `c`'s slack over a step `h` as a share of what [`Validator::swamps`] refuses (0
    /// at the rounding floor).
    fn share(&self, c: usize, s: &[f64], h: f64) -> f64 {
        let n = s.len() / 2;
        let j = c % n;
        if self.gamma[c] <= self.floor(c) {
            return 0.0;
        }
        self.gamma[c] * h / (SLACK_SHARE * ((s[n + j] - s[j]) + (self.cand[c] - s[c]).abs()))
    }

    /// The rounding-size slack of box end `c`, below which a slack counts as none.
    fn floor(&self, c: usize) -> f64 {
        1e-9 * self.sc.k1[c].abs()
    }

    /// The curve of box end `c` at the step's end, `s_c -/+ gamma h`, enclosed.
    fn end(&self, c: usize, h: f64) -> Interval {
        let g = self.gamma[c] * h;
        let x = if c < self.gamma.len() / 2 { self.cand[c] - g } else { self.cand[c] + g };
        let e = 2.0 * f64::EPSILON * (self.cand[c].abs() + g) + f64::MIN_POSITIVE;
        Interval { lo: x - e, hi: x + e }
    }

    /// The curves of the box ends over the step and their derivatives d/dt, as functions of
    /// `sigma = 2 t / h - 1` (module docs, step 2), from the floats of the candidate: each
    /// enclosed with a bound of its rounding error, `E` times the magnitudes involved (a few
    /// operations of relative error 2^-53 each, the final rounding included, with a wide margin;
    /// `MIN_POSITIVE` covers underflow). The Bernstein ranges are already tight: no mean-value cut.
    fn curves(&mut self, s: &[f64], h: f64) {
        const E: f64 = 64.0 * f64::EPSILON;
        let tiny = f64::MIN_POSITIVE;
        let n = s.len() / 2;
        let (half, third) = (0.5 * h, h / 3.0);
        let k = 3.0 / h;
        let iv = |lo: f64, hi: f64, e: f64| Interval { lo: lo - e, hi: hi + e };
        for c in 0..s.len() {
            let (p0, p3) = (s[c], self.cand[c]);
            // the control points define the curve (any floats would do)
            let (p1, p2) = (p0 + third * self.sc.k1[c], p3 - third * self.k5[c]);
            // the slack, outward: lower ends down, upper ends up
            let sg = if c < n { -self.gamma[c] } else { self.gamma[c] };
            let (gh, gfull) = (sg * half, sg * h);
            let mag = p0.abs() + p1.abs() + p2.abs() + p3.abs() + gfull.abs();
            let (ep, eq) = (E * mag + tiny, E * k * mag + tiny);
            let (d01, d12, d23) = (p1 - p0, p2 - p1, p3 - p2);
            let (q0, q1, q2) = (d01 * k, d12 * k, d23 * k);
            // Bernstein form on [0, h]: the cubic's value at h/2, range and d/dsigma = h/2 d/dt;
            // the quadratic derivative's value at h/2, range and d/dsigma
            let mid = 0.125 * (p0 + 3.0 * (p1 + p2) + p3) + gh;
            let (rlo, rhi) = (p0.min(p1).min(p2.min(p3)) + gfull.min(0.0), p0.max(p1).max(p2.max(p3)) + gfull.max(0.0));
            let (slo, shi) = (1.5 * d01.min(d12).min(d23) + gh, 1.5 * d01.max(d12).max(d23) + gh);
            let dmid = 0.25 * (q0 + 2.0 * q1 + q2) + sg;
            let (dlo, dhi) = (q0.min(q1).min(q2) + sg, q0.max(q1).max(q2) + sg);
            let (ddlo, ddhi) = ((q1 - q0).min(q2 - q1), (q1 - q0).max(q2 - q1));
            self.pos[c] = Fn1 { v: iv(mid, mid, ep), r: iv(rlo, rhi, ep), d: iv(slo, shi, ep) };
            self.der[c] = Fn1 { v: iv(dmid, dmid, eq), r: iv(dlo, dhi, eq), d: iv(ddlo, ddhi, eq) };
        }
    }

}

impl StepCheck for NaturalCheck<'_, '_> {
    fn n(&self) -> usize {
        self.emb.tape().n()
    }
    fn field(&mut self, s: &[f64], t: f64, u: &[Interval], ds: &mut [f64]) {
        let n = self.n();
        let (dl, dh) = ds.split_at_mut(n);
        self.emb.eval(&s[..n], &s[n..], u, t, &mut self.ws, dl, dh);
    }

    fn defects(&mut self, pos: &[Fn1], der: &[Fn1], t: Interval, h: f64, u: &[Interval], defect: &mut [f64]) {
        let emb = self.emb;
        let (tape, bounds, params) = (emb.tape(), emb.bounds(), emb.params());
        let n = tape.n();
        for j in 0..n {
            let (lo, hi) = (pos[j], pos[n + j]);
            self.x[j] = Band { lo, hi };
            self.xh[j] = Interval { lo: lo.r.lo, hi: hi.r.hi.max(lo.r.lo) };
        }
        for (b, &ui) in self.u.iter_mut().zip(u) {
            *b = Band::constant(ui);
        }
        for k in 0..tape.p() {
            self.w_box[k] = Band::constant(bounds.eval(k, &self.xh, u));
        }
        self.w.copy_from_slice(&self.w_box);
        // the real times of the step, as a function of sigma
        let half = Interval::point(0.5 * h);
        let time = Band::point(Fn1 { v: t.add(half), r: Interval { lo: t.lo, hi: t.add(Interval::point(h)).hi }, d: half });
        // the box sweep (a sin / cos pair from one evaluation)
        for i in 0..tape.len() {
            let op = tape.ops()[i];
            let value = match (op, tape.trig_twin(i)) {
                (Op::Sin(_) | Op::Cos(_), Some(j)) if j < i => continue,
                (Op::Sin(a) | Op::Cos(a), Some(j)) => {
                    let (sin, cos) = self.v[a as usize].sin_cos();
                    let (this, twin) = if matches!(op, Op::Sin(_)) { (sin, cos) } else { (cos, sin) };
                    self.v[j] = twin;
                    this
                }
                _ => {
                    let v = &self.v;
                    crate::ops::eval_with(op, |k| v[k as usize], |leaf| match leaf {
                        Op::Const(c) => Band::constant(Interval::point(c)),
                        Op::Param(j) => Band::constant(Interval::point(params[j as usize])),
                        Op::X(j) => self.x[j as usize],
                        Op::U(j) => self.u[j as usize],
                        Op::W(j) => self.w[j as usize],
                        _ => time,
                    })
                }
            };
            self.v[i] = value;
        }
        self.v_box.copy_from_slice(&self.v);
        let faces = &self.faces;
        for i in 0..n {
            let out = tape.outputs()[i] as usize;
            for lower in [true, false] {
                let face = if lower { pos[i] } else { pos[n + i] };
                let value = match &faces.ops[i] {
                    None => self.v_box[out],
                    Some(list) => {
                        self.x[i] = Band::point(face);
                        if emb.mode() == DisturbanceMode::Face && !faces.w[i].is_empty() {
                            let whole = self.xh[i];
                            self.xh[i] = face.r;
                            for &k in &faces.w[i] {
                                self.w[k as usize] = Band::constant(bounds.eval(k as usize, &self.xh, u));
                            }
                            self.xh[i] = whole;
                        }
                        tape.eval_subset(list, &self.x, &self.u, &self.w, time, params, &mut self.v);
                        let value = self.v[out];
                        for &op in list.ops() {
                            self.v[op as usize] = self.v_box[op as usize];
                        }
                        for &k in &faces.w[i] {
                            self.w[k as usize] = self.w_box[k as usize];
                        }
                        self.x[i] = Band { lo: pos[i], hi: pos[n + i] };
                        value
                    }
                };
                if lower {
                    defect[i] = value.lo.sub(der[i]).min_value();
                } else {
                    defect[n + i] = der[n + i].sub(value.hi).min_value();
                }
            }
        }
    }
}

/// At most [`MAX_MICRO`] micro-steps per step.
pub(super) fn check_substeps(spec: &ReachSpec) -> Result<(), ReachError> {
    if spec.substeps + 1 > MAX_MICRO {
        return Err(ReachError::Args(format!("method 'validated' takes substeps <= {}, got {}", MAX_MICRO - 1, spec.substeps)));
    }
    Ok(())
}

/// Step `k` of a validated tube: its micro-steps proven from the box `s` (on return the box at
/// the step's end), the hull of its boxes into `hull`; `inner(jm, box)` sees the box after each
/// micro-step but the last. `next` and `piece` are work arrays (2n). With `hints`, each
/// micro-step starts from its hint and leaves its own (see [`SlackHints`]).
#[allow(clippy::too_many_arguments)]
pub(super) fn prove_step<C: StepCheck>(
    val: &mut Validator<C>,
    spec: &ReachSpec,
    k: usize,
    u: &[Interval],
    s: &mut Vec<f64>,
    next: &mut Vec<f64>,
    piece: &mut [f64],
    hull: &mut [f64],
    mut hints: Option<&mut HintSlots>,
    mut inner: impl FnMut(usize, &[f64]),
) -> Result<(), ReachError> {
    let n = s.len() / 2;
    let micro = spec.substeps + 1;
    let (h, h_last) = micro_steps(spec.dt, micro);
    let pt = Interval::point;
    hull.copy_from_slice(s);
    for jm in 0..micro {
        // the real start time t0 + k dt + jm h, enclosed
        let t = pt(spec.t0).add(pt(k as f64).mul(pt(spec.dt))).add(pt(jm as f64).mul(pt(h)));
        let hj = if jm + 1 == micro { h_last } else { h };
        let slot = (k * micro + jm) + hints.as_ref().map_or(0, |h| h.offset * micro);
        if let Some(h) = hints.as_deref() {
            val.load_hint(&*h.hints, slot);
        }
        val.step(s, t, hj, u, next, piece).map_err(|_| ReachError::NotValidated { step: k + 1 })?;
        if let Some(h) = hints.as_deref_mut() {
            val.store_hint(h.hints, slot);
            h.hints.checks += std::mem::take(&mut val.checks);
        }
        check_box(next, n, k + 1)?;
        for j in 0..n {
            hull[j] = hull[j].min(piece[j]);
            hull[n + j] = hull[n + j].max(piece[n + j]);
        }
        std::mem::swap(s, next);
        if jm + 1 < micro {
            inner(jm, s);
        }
    }
    Ok(())
}

/// The validated tube of one problem into `out` (module docs), stopped and counted through
/// `watch`. Its step enclosures go to `out.step_lower` / `out.step_upper`, one row per step whose
/// inner boxes the record keeps.
pub(super) fn reach_validated(emb: &Embedding, p: &Problem, spec: &ReachSpec, out: &mut TubeOut, watch: &Watch, hints: Option<&mut SlackHints>) -> Result<(), ReachError> {
    let tape = emb.tape();
    let (n, m) = (tape.n(), tape.m());
    let (steps, rec) = (spec.steps, spec.record);
    check_substeps(spec)?;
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
    let mut val = Validator::new(NaturalCheck::new(emb));
    let mut blocks = Blocks::new(watch, steps, 1);
    let mut hints = hints.map(HintSlots::whole);
    loop {
        let block = match blocks.next_block() {
            Ok(Some(block)) => block,
            Ok(None) => return Ok(()),
            Err(Stopped) => return Err(ReachError::Interrupted),
        };
        for k in block {
            p.inputs.row(k, &mut row);
            let inner_row = rec.inner_row(k, steps);
            let (il, iu) = (&mut *out.inner_lower, &mut *out.inner_upper);
            let proven = prove_step(&mut val, spec, k, &row, &mut s, &mut next, &mut piece, &mut hull, hints.as_mut(), |jm, b| {
                if let Some(r) = inner_row {
                    let at = r * spec.substeps + jm;
                    write(il, at, &b[..n]);
                    write(iu, at, &b[n..]);
                }
            });
            if let Err(e) = proven {
                blocks.finish();
                return Err(e);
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

/// One validated tube of the natural embedding written to `out` (sized for `spec`) with slack
/// `hints` carried from the tubes before (see [`SlackHints`]); [`reach_lanes`] without them.
pub fn reach_hinted(emb: &Embedding, p: &Problem, spec: &ReachSpec, mut out: TubeOut, watch: &Watch, hints: &mut SlackHints) -> Result<(), ReachError> {
    let n = emb.tape().n();
    let (rows, inner) = spec.sizes(n);
    let st = spec.step_size(n);
    assert!(out.lower.len() == rows && out.inner_lower.len() == inner && out.step_lower.len() == st, "tube output not sized for n = {n} and the spec");
    if spec.method != Method::Validated {
        return Err(ReachError::Args("slack hints belong to method 'validated'".into()));
    }
    check_spec(spec).and_then(|_| check_problem(emb.tape(), p, spec))?;
    reach_validated(emb, p, spec, &mut out, watch, Some(hints))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bounds::Bounds;
    use crate::tape::{Op::*, Tape};

    fn spec(dt: f64, steps: usize, substeps: usize, method: Method) -> ReachSpec {
        ReachSpec { dt, steps, substeps, method, t0: 0.0, inflate: method != Method::Validated, record: Record::All }
    }

    #[test]
    fn linear_decay_contains_the_exact_tube_tightly() {
        // x' = -x + w, w in [-0.5, 0.5]: exact lo(t) = -0.5 + (lo0 + 0.5) e^{-t}
        let tape = Tape::new(vec![X(0), W(0), Neg(0), Add(2, 1)], vec![3], 1, 0, 1, 0).unwrap();
        let b = Bounds::constant(&[Interval { lo: -0.5, hi: 0.5 }]);
        let emb = Embedding::new(&tape, &b, &[], DisturbanceMode::Box).unwrap();
        let tube = reach(&emb, &[1.0], &[2.0], &Inputs::constant(&[], &[]), &spec(0.01, 100, 1, Method::Validated)).unwrap();
        for k in 0..=100 {
            let e = (-(k as f64) * 0.01).exp();
            let (lo, hi) = (-0.5 + 1.5 * e, 0.5 + 1.5 * e);
            assert!(tube.lower[k] <= lo && tube.upper[k] >= hi, "step {k}");
            // the slack is O(h^2) per unit time: about h^2 |x''| / 2 (below 1e-5 here up to t = 1)
            assert!(lo - tube.lower[k] < 1e-5 && tube.upper[k] - hi < 1e-5, "step {k}: {} {}", lo - tube.lower[k], tube.upper[k] - hi);
        }
        // the step enclosures hold the samples on both sides and the exact tube inside the step
        for k in 0..100 {
            let (sl, su) = (tube.step_lower[k], tube.step_upper[k]);
            assert!(sl <= tube.lower[k].min(tube.lower[k + 1]) && su >= tube.upper[k].max(tube.upper[k + 1]));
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
        let ops = vec![X(0), X(1), U(0), Sin(0), Const(-4.0), Mul(4, 3), Const(-0.5), Mul(6, 1), Add(5, 7), Add(8, 2)];
        let tape = Tape::new(ops, vec![1, 9], 2, 1, 0, 0).unwrap();
        let b = Bounds::constant(&[]);
        for mode in [DisturbanceMode::Box, DisturbanceMode::Face] {
            let emb = Embedding::new(&tape, &b, &[], mode).unwrap();
            let u = Inputs::constant(&[-0.1], &[0.1]);
            let (lo, hi) = ([1.2, -0.2], [1.5, 0.2]);
            let rk = reach(&emb, &lo, &hi, &u, &spec(0.01, 300, 0, Method::Rk4)).unwrap();
            let va = reach(&emb, &lo, &hi, &u, &spec(0.01, 300, 0, Method::Validated)).unwrap();
            for j in 0..2 {
                let (wr, wv) = (rk.upper[600 + j] - rk.lower[600 + j], va.upper[600 + j] - va.lower[600 + j]);
                assert!(wv >= wr * (1.0 - 1e-6) && wv < 1.01 * wr, "{mode:?} state {j}: validated {wv} vs RK4 {wr}");
            }
            let problem = Problem { x0_lo: &lo, x0_hi: &hi, inputs: u };
            let items = vec![BatchItem { embedding: 0, problem }; 3];
            let batch = reach_batch(std::slice::from_ref(&emb), &items, &spec(0.01, 300, 0, Method::Validated));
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
        let tube = |lo: f64, method| reach(&emb, &[lo], &[1.0], &Inputs::constant(&[], &[]), &spec(0.01, 10, 0, method));
        assert!(tube(0.0, Method::Rk4).is_ok());
        assert_eq!(tube(0.0, Method::Validated), Err(ReachError::NotValidated { step: 1 }));
        assert!(ReachError::NotValidated { step: 3 }.to_string().contains("step 3"));
        // away from 0 it is smooth
        assert!(tube(0.5, Method::Validated).is_ok());
    }
}
