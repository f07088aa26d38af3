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
use crate::integrate::{Method, ReachError, ReachSpec, TubeData, Watch};
use crate::interval::Interval;
use crate::ops::{apply, Op};
use crate::tape::Tape;

use super::Dual;

/// A tube and its derivatives: `d[(k * 2n + r) * dirs + e]` is the derivative of end `r` (lower
/// ends `0..n`, upper ends `n..2n`) of sample box `k` along direction `e`. Directions (those of
/// [`Wrt`] asked for, in this order): the initial lower end j is `j`, the initial upper end j
/// `n + j`, model parameter q `x0 + q` (`x0` = 2n, or 0 without the initial ends), the bounds'
/// slope parameters ([`Bounds::param_names`]) next, then the input values by block of `hold` steps
/// (move blocking; `hold = 1`: by step): `(block b, input l)` is `u0 + b * m + l`
/// ([`TubeSensitivity::input`]), the derivative along an input held over the block's steps. Inputs
/// come last because a box depends only on the inputs before it: step k's sweeps carry only the
/// first `u0 + (k / hold + 1) m` directions.
#[derive(Clone, Debug)]
pub struct TubeSensitivity {
    pub tube: TubeData,
    pub d: Vec<f64>,
    pub dirs: usize,
    /// The first input direction (the numbers of initial-end and parameter directions).
    pub u0: usize,
    /// The directions carried.
    pub wrt: Wrt,
}

/// Which derivatives a tube carries besides those with respect to the inputs: fewer directions,
/// less work (an MPC over the inputs needs neither: about a fifth less on the icy-road problem).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Wrt {
    /// With respect to the initial box's ends (2n directions).
    pub initial: bool,
    /// With respect to the model's parameters and the bounds' slope parameters.
    pub params: bool,
}

impl Wrt {
    pub const ALL: Wrt = Wrt { initial: true, params: true };
    pub const INPUTS: Wrt = Wrt { initial: false, params: false };
}

impl TubeSensitivity {
    /// The direction of input `l` in block `b` (`m` inputs).
    pub fn input(&self, b: usize, l: usize, m: usize) -> usize {
        self.u0 + b * m + l
    }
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
    /// Steps per input direction (move blocking, >= 1, dividing `steps`): the derivatives are
    /// with respect to an input held over each block.
    pub hold: usize,
    pub wrt: Wrt,
}

/// Which ops each sweep evaluates (as the engine's face programs, `embed::faces`): the box sweep
/// runs every op an output is computed from; the faces of state i re-run only the ops on a path
/// from x_i (or from a disturbance whose bounds change on the face) to output i, the rest is the
/// box sweep's. An output that depends on neither is the box's on both faces.
struct Plan {
    full: Vec<u32>,
    face: Vec<Vec<u32>>,
    /// `in_face[i][op]`: op is re-evaluated on the faces of state i.
    in_face: Vec<Vec<bool>>,
    /// Per state: the disturbances re-bounded on its faces (face mode).
    ws: Vec<Vec<u32>>,
    /// `held[op]`: op reads neither the state nor the time nor a table's bounds, so within a
    /// step (its RK4 stages, substeps) its value and tangents stay what the step's first
    /// evaluation made them: the step's inputs, parameters, constant bounds (`tan(delta)` and
    /// the slip angle of the bicycle).
    held: Vec<bool>,
}

impl Plan {
    fn new(tape: &Tape, bounds: &Bounds, mode: DisturbanceMode) -> Plan {
        let n = tape.n();
        let mut used = vec![false; tape.len()];
        for i in 0..n {
            for &o in tape.ancestors(i) {
                used[o as usize] = true;
            }
        }
        let full = (0..tape.len() as u32).filter(|&o| used[o as usize]).collect();
        let (face, ws) = crate::embed::face_lists(tape, bounds, mode);
        let in_face = face
            .iter()
            .map(|ops| {
                let mut mark = vec![false; tape.len()];
                ops.iter().for_each(|&o| mark[o as usize] = true);
                mark
            })
            .collect();
        let mut held = vec![false; tape.len()];
        for (i, &op) in tape.ops().iter().enumerate() {
            held[i] = match op {
                Op::X(_) | Op::T => false,
                Op::W(q) => matches!(bounds.components()[q as usize], crate::bounds::Component::Constant(_)),
                Op::U(_) | Op::Param(_) | Op::Const(_) => true,
                _ => {
                    let ([a, b], k) = op.args();
                    held[a as usize] && (k < 2 || held[b as usize])
                }
            };
        }
        Plan { full, face, in_face, ws, held }
    }
}

/// The directions `lo..hi` where a tangent may be nonzero: an op reached only from inputs or
/// parameters has a short span (one input's tangent is a unit vector), every other entry is 0.
type Span = (usize, usize);
const EMPTY: Span = (0, 0);

/// A tangent: a row of directions, meaningful on its span (0 elsewhere).
#[derive(Clone, Copy)]
struct Tv<'a> {
    row: &'a [f64],
    span: Span,
}

impl<'a> Tv<'a> {
    /// Row `j` of the tangent array `t` (stride `dirs`) on `span`.
    #[inline(always)]
    fn of(t: &'a [f64], span: Span, j: usize, dirs: usize) -> Tv<'a> {
        Tv { row: &t[j * dirs..(j + 1) * dirs], span }
    }
    #[inline(always)]
    fn live(&self) -> bool {
        self.span.0 < self.span.1
    }
}

/// `out = a * x + b * y` (`y` optional) on the hull of the live terms' spans; returns that span
/// (a term with factor 0 or an empty span is absent: `0 * inf` stays 0).
#[inline(always)]
fn combine(out: &mut [f64], a: f64, x: Tv, b: f64, y: Option<Tv>) -> Span {
    let has_x = a != 0.0 && x.live();
    let y = y.filter(|y| b != 0.0 && y.live());
    let scale = |out: &mut [f64], c: f64, t: Tv| {
        let (l, h) = t.span;
        for (o, &v) in out[l..h].iter_mut().zip(&t.row[l..h]) {
            *o = c * v;
        }
        t.span
    };
    match (has_x, y) {
        (false, None) => EMPTY,
        (true, None) => scale(out, a, x),
        (false, Some(y)) => scale(out, b, y),
        (true, Some(y)) if x.span == y.span => {
            let (l, h) = x.span;
            for ((o, &p), &q) in out[l..h].iter_mut().zip(&x.row[l..h]).zip(&y.row[l..h]) {
                *o = a * p + b * q;
            }
            x.span
        }
        (true, Some(y)) => {
            let s = (x.span.0.min(y.span.0), x.span.1.max(y.span.1));
            out[s.0..s.1].fill(0.0);
            for (c, t) in [(a, x), (b, y)] {
                let (l, h) = t.span;
                for (o, &v) in out[l..h].iter_mut().zip(&t.row[l..h]) {
                    *o += c * v;
                }
            }
            s
        }
    }
}

/// Write the tangent `t` into the dense row `out` (`..da`).
#[inline(always)]
fn emit(out: &mut [f64], t: Tv, da: usize) {
    let (l, h) = t.span;
    out[..l.min(da)].fill(0.0);
    out[h.max(l)..da].fill(0.0);
    out[l..h].copy_from_slice(&t.row[l..h]);
}

/// The corner of the operands' intervals where `end` of the op's interval is attained, as `(a
/// end is upper, b end is upper)`, from the corners' point values `cv[ua][ub]`, or `None` for an
/// interior critical point. Ties go to the first corner (lower before upper).
fn witness(cv: &[[f64; 2]; 2], binary: bool, end: f64) -> Option<(bool, bool)> {
    let mut best: Option<((bool, bool), f64, f64)> = None;
    for ua in [false, true] {
        for ub in [false, true] {
            if ub && !binary {
                continue;
            }
            let val = cv[ua as usize][ub as usize];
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

/// A binary op's point values at the corners of its operands' intervals, `[a end][b end]`. Not
/// inlined (nor [`slopes`], [`unary_witnesses`]): inside a caller's loop LLVM speculates the libm
/// calls of every match arm (exp, log, pow, ... for one tan).
#[inline(never)]
fn corners(op: Op, a: Interval, b: Interval) -> [[f64; 2]; 2] {
    [[apply(op, a.lo, b.lo), apply(op, a.lo, b.hi)], [apply(op, a.hi, b.lo), apply(op, a.hi, b.hi)]]
}

/// A binary op's partial derivatives at the point `(x, y)` (the op table's derivative rules).
#[inline(never)]
fn slopes(op: Op, x: f64, y: f64) -> (f64, f64) {
    let da = apply(op, Dual { v: x, d: 1.0 }, Dual { v: y, d: 0.0 }).d;
    let db = apply(op, Dual { v: x, d: 0.0 }, Dual { v: y, d: 1.0 }).d;
    (da, db)
}

/// A unary op's witnesses of the ends of `r = op(a)`: per end, the operand end (upper?) and the
/// slope there, or `None` for an interior critical point.
#[inline(never)]
fn unary_witnesses(op: Op, a: Interval, r: Interval) -> [Option<(bool, f64)>; 2] {
    let z = Dual { v: 0.0, d: 0.0 };
    let (dl, dh) = (apply(op, Dual { v: a.lo, d: 1.0 }, z), apply(op, Dual { v: a.hi, d: 1.0 }, z));
    let cv = [[dl.v, 0.0], [dh.v, 0.0]];
    [r.lo, r.hi].map(|end| witness(&cv, false, end).map(|(ua, _)| (ua, if ua { dh.d } else { dl.d })))
}

/// The tangents of an op's lower and upper ends (written into `out`, their spans returned) from
/// its operands' values and end tangents (`ta = [lower, upper]`), `r` the op's interval: the
/// derivative of the active branch.
#[inline(always)]
fn end_tangents(op: Op, a: Interval, b: Interval, r: Interval, ta: [Tv; 2], tb: [Tv; 2], out: [&mut [f64]; 2]) -> [Span; 2] {
    let [out_lo, out_hi] = out;
    // the ops whose ends have fixed witnesses (monotone in each operand)
    match op {
        Op::Add(..) => return [combine(out_lo, 1.0, ta[0], 1.0, Some(tb[0])), combine(out_hi, 1.0, ta[1], 1.0, Some(tb[1]))],
        Op::Sub(..) => return [combine(out_lo, 1.0, ta[0], -1.0, Some(tb[1])), combine(out_hi, 1.0, ta[1], -1.0, Some(tb[0]))],
        Op::Neg(..) => return [combine(out_lo, -1.0, ta[1], 0.0, None), combine(out_hi, -1.0, ta[0], 0.0, None)],
        _ => {}
    }
    let binary = op.args().1 == 2;
    if !(ta[0].live() || ta[1].live() || (binary && (tb[0].live() || tb[1].live()))) {
        return [EMPTY; 2]; // nothing moves the operands
    }
    let mut spans = [EMPTY; 2];
    if !binary {
        // the corners' values and slopes in one pass of the derivative rule
        let w = unary_witnesses(op, a, r);
        for (k, out) in [out_lo, out_hi].into_iter().enumerate() {
            if let Some((ua, da)) = w[k] {
                spans[k] = combine(out, da, ta[ua as usize], 0.0, None);
            }
        }
        return spans;
    }
    // products and quotients inline (no libm in their rules)
    let cv = match op {
        Op::Mul(..) => [[a.lo * b.lo, a.lo * b.hi], [a.hi * b.lo, a.hi * b.hi]],
        _ => corners(op, a, b),
    };
    for (k, (end, out)) in [(r.lo, out_lo), (r.hi, out_hi)].into_iter().enumerate() {
        if let Some((ua, ub)) = witness(&cv, true, end) {
            let (x, y) = (if ua { a.hi } else { a.lo }, if ub { b.hi } else { b.lo });
            let (da, db) = match op {
                Op::Mul(..) => (y, x),
                _ => slopes(op, x, y),
            };
            spans[k] = combine(out, da, ta[ua as usize], db, Some(tb[ub as usize]));
        }
    }
    spans
}

/// The tangents of a disturbance's bounds (component `q` over the box `x`, `u`): its table's
/// slopes with respect to the bound parameters (directions from `dir`) at the witness nodes.
#[inline(always)]
fn w_slopes(bounds: &Bounds, q: usize, x: &[Interval], u: &[Interval], dir: Option<usize>, out: [&mut [f64]; 2]) -> [Span; 2] {
    let Some(dir) = dir else { return [EMPTY; 2] };
    let nb = bounds.param_names().len();
    let [lo, hi] = out;
    if nb == 0 || !bounds.slopes(q, x, u, [&mut lo[dir..dir + nb], &mut hi[dir..dir + nb]]) {
        return [EMPTY; 2];
    }
    [(dir, dir + nb); 2]
}

/// Values and end tangents of a sweep: `v[op]`, `t[end][op * dirs ..]` on the span `s[end][op]`.
struct Values {
    v: Vec<Interval>,
    t: [Vec<f64>; 2],
    s: [Vec<Span>; 2],
}

impl Values {
    fn new(len: usize, dirs: usize) -> Values {
        Values { v: vec![Interval::point(0.0); len], t: [vec![0.0; len * dirs], vec![0.0; len * dirs]], s: [vec![EMPTY; len], vec![EMPTY; len]] }
    }
}

/// The tangent rows of op `i`'s two ends (to write) and those of the ops before it (to read).
#[inline(always)]
fn slot(t: &mut [Vec<f64>; 2], i: usize, dirs: usize) -> ([&[f64]; 2], [&mut [f64]; 2]) {
    let [tl, th] = t;
    let (done_lo, rest_lo) = tl.split_at_mut(i * dirs);
    let (done_hi, rest_hi) = th.split_at_mut(i * dirs);
    ([done_lo, done_hi], [&mut rest_lo[..dirs], &mut rest_hi[..dirs]])
}

/// The embedding (by its definition, `embed::reference`) with the ends' tangents.
struct Field<'a> {
    p: &'a SensitivityProblem<'a>,
    plan: Plan,
    dirs: usize,
    /// The first input direction.
    u0: usize,
    /// The box sweep and a face sweep (empty when no face re-evaluates anything).
    bx: Values,
    fc: Values,
    x: Vec<Interval>,
    ui: Vec<Interval>,
    w_box: Vec<Interval>,
    w_face: Vec<Interval>,
    /// The step whose held ops (`Plan::held`) the box sweep holds.
    held_step: Option<usize>,
}

impl Field<'_> {
    /// `(k, K)` of the state `s` (2n) with tangents `ts` (2n x dirs, the first `da` directions
    /// live), inputs of step `step`.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn eval(&mut self, s: &[f64], ts: &[f64], u: &[f64], step: usize, t: f64, da: usize, k: &mut [f64], tk: &mut [f64]) {
        let tape = self.p.tape;
        let (n, m, dirs) = (tape.n(), tape.m(), self.dirs);
        let (lo, hi) = s.split_at(n);
        let row = |r: usize| &ts[r * dirs..r * dirs + da];
        for j in 0..n {
            self.x[j] = Interval::hull_of(lo[j], hi[j]);
        }
        for (ui, &v) in self.ui.iter_mut().zip(u) {
            *ui = Interval::point(v);
        }
        for q in 0..tape.p() {
            self.w_box[q] = self.p.bounds.eval(q, &self.x, &self.ui);
        }
        let params = self.p.params;
        let u_dir = self.u0 + (step / self.p.hold) * m;
        // (the parameters' directions, when carried)
        let p_dir = self.p.wrt.params.then_some(if self.p.wrt.initial { 2 * n } else { 0 });
        let bp_dir = p_dir.map(|d| d + tape.n_params());
        // the box sweep (the held ops once per step)
        let again = self.held_step == Some(step);
        self.held_step = Some(step);
        for &o in &self.plan.full {
            let i = o as usize;
            if again && self.plan.held[i] {
                continue;
            }
            let op = tape.ops()[i];
            let bx = &mut self.bx;
            let ([done_lo, done_hi], [out_lo, out_hi]) = slot(&mut bx.t, i, dirs);
            let v = &mut bx.v;
            let unit = |o: &mut [f64], e: usize| {
                o[e] = 1.0;
                (e, e + 1)
            };
            let spans = match op {
                Op::X(j) => {
                    let j = j as usize;
                    v[i] = self.x[j];
                    // the hull's ends are lo, hi in order, swapped inside a stage where lo > hi
                    let (a, b) = if lo[j] <= hi[j] { (j, n + j) } else { (n + j, j) };
                    out_lo[..da].copy_from_slice(row(a));
                    out_hi[..da].copy_from_slice(row(b));
                    [(0, da); 2]
                }
                Op::U(j) => {
                    v[i] = Interval::point(u[j as usize]);
                    [unit(out_lo, u_dir + j as usize), unit(out_hi, u_dir + j as usize)]
                }
                Op::Param(q) => {
                    v[i] = Interval::point(params[q as usize]);
                    match p_dir {
                        Some(d) => [unit(out_lo, d + q as usize), unit(out_hi, d + q as usize)],
                        None => [EMPTY; 2],
                    }
                }
                Op::W(q) => {
                    v[i] = self.w_box[q as usize];
                    let (x, ui) = (&self.x, &self.ui);
                    w_slopes(self.p.bounds, q as usize, x, ui, bp_dir, [out_lo, out_hi])
                }
                Op::Const(c) => {
                    v[i] = Interval::point(c);
                    [EMPTY; 2]
                }
                Op::T => {
                    v[i] = Interval::point(t);
                    [EMPTY; 2]
                }
                _ => {
                    let ([ia, ib], k) = op.args();
                    // (a unary op's second operand is unused: its first stands in)
                    let (ia, ib) = (ia as usize, if k == 2 { ib as usize } else { ia as usize });
                    let (a, b) = (v[ia], v[ib]);
                    let r = apply(op, a, b);
                    v[i] = r;
                    let sp = &bx.s;
                    let (ta, tb) = (
                        [Tv::of(done_lo, sp[0][ia], ia, dirs), Tv::of(done_hi, sp[1][ia], ia, dirs)],
                        [Tv::of(done_lo, sp[0][ib], ib, dirs), Tv::of(done_hi, sp[1][ib], ib, dirs)],
                    );
                    end_tangents(op, a, b, r, ta, tb, [out_lo, out_hi])
                }
            };
            bx.s[0][i] = spans[0];
            bx.s[1][i] = spans[1];
        }
        // the faces
        let outputs = tape.outputs();
        for i in 0..n {
            let o = outputs[i] as usize;
            if self.plan.face[i].is_empty() {
                k[i] = self.bx.v[o].lo;
                k[n + i] = self.bx.v[o].hi;
                for (e, r) in [(0, i), (1, n + i)] {
                    let t = Tv { row: &self.bx.t[e][o * dirs..(o + 1) * dirs], span: self.bx.s[e][o] };
                    emit(&mut tk[r * dirs..(r + 1) * dirs], t, da);
                }
                continue;
            }
            let saved = self.x[i];
            for (r, lower) in [(i, true), (n + i, false)] {
                let pin = Interval::point(s[r]);
                self.x[i] = pin;
                for &q in &self.plan.ws[i] {
                    self.w_face[q as usize] = self.p.bounds.eval(q as usize, &self.x, &self.ui);
                }
                let mark = &self.plan.in_face[i];
                for &op_i in &self.plan.face[i] {
                    let j = op_i as usize;
                    let op = tape.ops()[j];
                    let fc = &mut self.fc;
                    let ([done_lo, done_hi], [out_lo, out_hi]) = slot(&mut fc.t, j, dirs);
                    let spans = match op {
                        Op::X(_) => {
                            fc.v[j] = pin;
                            out_lo[..da].copy_from_slice(row(r));
                            out_hi[..da].copy_from_slice(row(r));
                            [(0, da); 2]
                        }
                        Op::W(q) => {
                            fc.v[j] = self.w_face[q as usize];
                            w_slopes(self.p.bounds, q as usize, &self.x, &self.ui, bp_dir, [out_lo, out_hi])
                        }
                        _ => {
                            let ([ia, ib], k) = op.args();
                            let (ia, ib) = (ia as usize, if k == 2 { ib as usize } else { ia as usize });
                            // an operand off the face list is the box sweep's
                            let (bx, fv, fs) = (&self.bx, &fc.v, &fc.s);
                            let fetch = |src: usize| -> (Interval, [Tv; 2]) {
                                let (v, t0, t1, s) = if mark[src] {
                                    (fv[src], done_lo, done_hi, fs)
                                } else {
                                    (bx.v[src], &bx.t[0][..], &bx.t[1][..], &bx.s)
                                };
                                let rows = src * dirs..(src + 1) * dirs;
                                (v, [Tv { row: &t0[rows.clone()], span: s[0][src] }, Tv { row: &t1[rows], span: s[1][src] }])
                            };
                            let ((a, ta), (b, tb)) = (fetch(ia), fetch(ib));
                            let r = apply(op, a, b);
                            fc.v[j] = r;
                            end_tangents(op, a, b, r, ta, tb, [out_lo, out_hi])
                        }
                    };
                    fc.s[0][j] = spans[0];
                    fc.s[1][j] = spans[1];
                }
                let f = self.fc.v[o];
                k[r] = if lower { f.lo } else { f.hi };
                let e = if lower { 0 } else { 1 };
                let t = Tv { row: &self.fc.t[e][o * dirs..(o + 1) * dirs], span: self.fc.s[e][o] };
                emit(&mut tk[r * dirs..(r + 1) * dirs], t, da);
            }
            self.x[i] = saved;
        }
    }
}

/// `out[r, ..da] = a[r, ..da] + c * b[r, ..da]` over `rows` rows of stride `dirs`.
#[inline(always)]
fn axpy_rows(out: &mut [f64], a: &[f64], c: f64, b: &[f64], dirs: usize, da: usize) {
    for ((o, a), b) in out.chunks_exact_mut(dirs).zip(a.chunks_exact(dirs)).zip(b.chunks_exact(dirs)) {
        for ((o, &a), &b) in o[..da].iter_mut().zip(&a[..da]).zip(&b[..da]) {
            *o = a + c * b;
        }
    }
}

/// The tube of `problem` under `spec` and its derivatives ([`TubeSensitivity`]). The tangent
/// loops run in a copy compiled for the widest vector instruction set of the CPU (same bits in
/// every copy: no FMA contraction).
pub fn reach_sensitivity(problem: &SensitivityProblem, spec: &ReachSpec, watch: &Watch) -> Result<TubeSensitivity, ReachError> {
    #[cfg(target_arch = "x86_64")]
    match crate::simd::level() {
        // SAFETY: the CPU has the instruction set (checked by `level`).
        crate::simd::Level::Avx512 => return unsafe { sensitivity_avx512(problem, spec, watch) },
        crate::simd::Level::Avx2 => return unsafe { sensitivity_avx2(problem, spec, watch) },
        crate::simd::Level::Baseline => {}
    }
    sensitivity_inline(problem, spec, watch)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn sensitivity_avx2(problem: &SensitivityProblem, spec: &ReachSpec, watch: &Watch) -> Result<TubeSensitivity, ReachError> {
    sensitivity_inline(problem, spec, watch)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,avx512f,avx512dq,avx512vl")]
unsafe fn sensitivity_avx512(problem: &SensitivityProblem, spec: &ReachSpec, watch: &Watch) -> Result<TubeSensitivity, ReachError> {
    sensitivity_inline(problem, spec, watch)
}

#[inline(always)]
fn sensitivity_inline(problem: &SensitivityProblem, spec: &ReachSpec, watch: &Watch) -> Result<TubeSensitivity, ReachError> {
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
    crate::integrate::check_spec(spec)?;
    crate::integrate::check_records_all(spec, "a tube with sensitivities")?;
    let wrt = problem.wrt;
    let u0 = if wrt.initial { 2 * n } else { 0 } + if wrt.params { tape.n_params() + problem.bounds.param_names().len() } else { 0 };
    let hold = problem.hold;
    if hold == 0 || steps % hold != 0 {
        return Err(ReachError::Args(format!("hold must be >= 1 and divide steps = {steps}, got {hold}")));
    }
    let dirs = u0 + steps / hold * m;
    let len = 2 * n;
    let plan = Plan::new(tape, problem.bounds, problem.mode);
    let mut field = Field {
        p: problem,
        dirs,
        u0,
        bx: Values::new(tape.len(), dirs),
        fc: Values::new(if plan.face.iter().all(|f| f.is_empty()) { 0 } else { tape.len() }, dirs),
        plan,
        x: vec![Interval::point(0.0); n],
        ui: vec![Interval::point(0.0); m],
        w_box: vec![Interval::point(0.0); tape.p()],
        w_face: vec![Interval::point(0.0); tape.p()],
        held_step: None,
    };
    let mut s: Vec<f64> = problem.x0_lo.iter().chain(problem.x0_hi).copied().collect();
    let mut ts = vec![0.0; len * dirs];
    if wrt.initial {
        for r in 0..len {
            ts[r * dirs + r] = 1.0;
        }
    }
    let mut tube = TubeData::zeros(n, spec);
    // (filled box by box: no zeroing of the largest array)
    let mut d = Vec::with_capacity((steps + 1) * len * dirs);
    let record = |tube: &mut TubeData, d: &mut Vec<f64>, s: &[f64], ts: &[f64], k: usize| {
        tube.lower[k * n..(k + 1) * n].copy_from_slice(&s[..n]);
        tube.upper[k * n..(k + 1) * n].copy_from_slice(&s[n..]);
        d.extend_from_slice(ts);
    };
    record(&mut tube, &mut d, &s, &ts, 0);
    let micro = spec.substeps + 1;
    let h = spec.dt / micro as f64;
    let mut ks: Vec<Vec<f64>> = vec![vec![0.0; len]; 5];
    let mut tks: Vec<Vec<f64>> = vec![vec![0.0; len * dirs]; 5];
    let (mut st, mut tst) = (vec![0.0; len], vec![0.0; len * dirs]);
    for k in 0..steps {
        if watch.stopped() {
            return Err(ReachError::Interrupted);
        }
        let r = if problem.rows == 1 { 0 } else { k };
        let u = &problem.u[r * m..(r + 1) * m];
        let tk = spec.t0 + k as f64 * spec.dt;
        // the live directions: nothing depends on later inputs yet
        let da = u0 + (k / hold + 1) * m;
        for jm in 0..micro {
            let t = tk + jm as f64 * h;
            let stages: &[(f64, f64)] = match spec.method {
                Method::Euler => &[(0.0, 0.0)],
                // (stage offset of the state, time offset): the classic RK4 tableau, as `rk4_step`
                Method::Rk4 | Method::Validated => &[(0.0, 0.0), (0.5 * h, 0.5 * h), (0.5 * h, 0.5 * h), (h, h)],
            };
            for (q, &(c, dt_off)) in stages.iter().enumerate() {
                if q == 0 {
                    let (kq, tkq) = (&mut ks[0], &mut tks[0]);
                    field.eval(&s, &ts, u, k, t, da, kq, tkq);
                    continue;
                }
                for e in 0..len {
                    st[e] = s[e] + c * ks[q - 1][e];
                }
                axpy_rows(&mut tst, &ts, c, &tks[q - 1], dirs, da);
                let (kq, tkq) = (&mut ks[q], &mut tks[q]);
                field.eval(&st, &tst, u, k, t + dt_off, da, kq, tkq);
            }
            match spec.method {
                Method::Euler => {
                    for e in 0..len {
                        s[e] += h * ks[0][e];
                    }
                    for (o, t) in ts.chunks_exact_mut(dirs).zip(tks[0].chunks_exact(dirs)) {
                        for (o, &t) in o[..da].iter_mut().zip(&t[..da]) {
                            *o += h * t;
                        }
                    }
                }
                Method::Rk4 | Method::Validated => {
                    let c = h / 6.0;
                    for e in 0..len {
                        s[e] += c * (ks[0][e] + 2.0 * ks[1][e] + 2.0 * ks[2][e] + ks[3][e]);
                    }
                    for e in 0..len {
                        let r = e * dirs..e * dirs + da;
                        let (k0, k1, k2, k3) = (&tks[0][r.clone()], &tks[1][r.clone()], &tks[2][r.clone()], &tks[3][r.clone()]);
                        for ((((o, &a), &b), &c2), &d) in ts[r].iter_mut().zip(k0).zip(k1).zip(k2).zip(k3) {
                            *o += c * (a + 2.0 * b + 2.0 * c2 + d);
                        }
                    }
                }
            }
            if spec.inflate && s.iter().all(|v| v.is_finite()) {
                let (k5, tk5) = (&mut ks[4], &mut tks[4]);
                let (k5, tk5) = (&mut **k5, &mut **tk5);
                field.eval(&s, &ts, u, k, t + h, da, k5, tk5);
                for e in 0..len {
                    // the widening of `truncation_estimate`, |a| + |b|, and its active branch
                    let row = |q: usize| &tks[q][e * dirs..e * dirs + da];
                    let (a, b) = match spec.method {
                        Method::Euler => (h * (ks[0][e] - ks[4][e]), 0.0),
                        Method::Rk4 | Method::Validated => (h / 6.0 * (ks[3][e] - ks[4][e]), h / 12.0 * (ks[0][e] - ks[1][e] - ks[2][e] + ks[4][e])),
                    };
                    let err = a.abs() + b.abs();
                    let sign = if e < n { -1.0 } else { 1.0 };
                    if e < n {
                        s[e] -= err;
                    } else {
                        s[e] += err;
                    }
                    // |.|' = sign, +1 at 0 (the right derivative, as `abs`)
                    let (sa, sb) = (sign * if a >= 0.0 { 1.0 } else { -1.0 }, sign * if b >= 0.0 { 1.0 } else { -1.0 });
                    let out = &mut ts[e * dirs..e * dirs + da];
                    match spec.method {
                        Method::Euler => {
                            for (x, o) in out.iter_mut().enumerate() {
                                *o += sa * h * (row(0)[x] - row(4)[x]);
                            }
                        }
                        Method::Rk4 | Method::Validated => {
                            let (r0, r1, r2, r3, r4) = (row(0), row(1), row(2), row(3), row(4));
                            for (x, o) in out.iter_mut().enumerate() {
                                *o += sa * (h / 6.0 * (r3[x] - r4[x])) + sb * (h / 12.0 * (r0[x] - r1[x] - r2[x] + r4[x]));
                            }
                        }
                    }
                }
            }
            crate::integrate::check_box(&s, n, k + 1)?;
            tube.record_inner(&s, n, k, jm, spec);
        }
        record(&mut tube, &mut d, &s, &ts, k + 1);
    }
    Ok(TubeSensitivity { tube, d, dirs, u0, wrt })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::embed::Embedding;
    use crate::integrate::{reach, Inputs, Record};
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
            let spec = ReachSpec { dt: 0.1, steps: 28, substeps, method, t0: 0.0, inflate, record: Record::All };
            let run = |lo: &[f64], hi: &[f64], u: &[f64]| {
                let p = SensitivityProblem { tape: &tape, bounds: &bounds, params: &[], mode, x0_lo: lo, x0_hi: hi, u, rows: 28, hold: 1, wrt: Wrt::ALL };
                reach_sensitivity(&p, &spec, Watch::idle()).unwrap()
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
                if e < 4 {
                    l[e] += h;
                } else if e < 8 {
                    hh[e - 4] += h;
                } else {
                    uu[e - 8] += h;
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
    fn held_inputs_are_the_sums_over_their_blocks() {
        let tape = bicycle();
        let bounds = Bounds::constant(&[Interval { lo: -0.5, hi: 0.8 }]);
        let (lo, hi) = ([0.0, -0.3, -0.05, 10.0], [0.4, 0.3, 0.05, 10.5]);
        let u = moves();
        let spec = ReachSpec { dt: 0.1, steps: 28, substeps: 0, method: Method::Rk4, t0: 0.0, inflate: true, record: Record::All };
        let run = |hold| {
            let p = SensitivityProblem { tape: &tape, bounds: &bounds, params: &[], mode: DisturbanceMode::Face, x0_lo: &lo, x0_hi: &hi, u: &u, rows: 28, hold, wrt: Wrt::ALL };
            reach_sensitivity(&p, &spec, Watch::idle()).unwrap()
        };
        let (each, held) = (run(1), run(7));
        assert_eq!(held.dirs, 8 + 4 * 2);
        assert_eq!(held.tube, each.tube);
        for k in 0..=28 {
            for r in 0..8 {
                let row = |s: &TubeSensitivity, e: usize| s.d[(k * 8 + r) * s.dirs + e];
                for e in 0..8 {
                    assert_eq!(row(&held, e), row(&each, e));
                }
                for b in 0..4 {
                    for l in 0..2 {
                        let sum: f64 = (0..7).map(|s| row(&each, each.input(7 * b + s, l, 2))).sum();
                        let got = row(&held, held.input(b, l, 2));
                        assert!((got - sum).abs() <= 1e-9 * sum.abs().max(1.0), "box {k} end {r} move {b} input {l}: {got} vs {sum}");
                    }
                }
            }
        }
        let p = SensitivityProblem { tape: &tape, bounds: &bounds, params: &[], mode: DisturbanceMode::Face, x0_lo: &lo, x0_hi: &hi, u: &u, rows: 28, hold: 5, wrt: Wrt::ALL };
        assert!(reach_sensitivity(&p, &spec, Watch::idle()).is_err());
        let p = SensitivityProblem { hold: 4, ..p };
        let stopped = Watch::new(false);
        stopped.stop();
        assert!(matches!(reach_sensitivity(&p, &spec, &stopped), Err(ReachError::Interrupted)));
        let final_only = ReachSpec { record: Record::Final, ..spec };
        assert!(matches!(reach_sensitivity(&p, &final_only, Watch::idle()), Err(ReachError::Args(_))));
    }

    /// Fewer directions: the same tube and the same derivatives along the directions kept.
    #[test]
    fn inputs_only_are_the_input_columns_of_all() {
        let tape = bicycle();
        let bounds = Bounds::constant(&[Interval { lo: -0.5, hi: 0.8 }]);
        let (lo, hi) = ([0.0, -0.3, -0.05, 10.0], [0.4, 0.3, 0.05, 10.5]);
        let u = moves();
        let spec = ReachSpec { dt: 0.1, steps: 28, substeps: 0, method: Method::Rk4, t0: 0.0, inflate: true, record: Record::All };
        for hold in [1, 7] {
            let run = |wrt| {
                let p = SensitivityProblem { tape: &tape, bounds: &bounds, params: &[], mode: DisturbanceMode::Face, x0_lo: &lo, x0_hi: &hi, u: &u, rows: 28, hold, wrt };
                reach_sensitivity(&p, &spec, Watch::idle()).unwrap()
            };
            let (all, only) = (run(Wrt::ALL), run(Wrt::INPUTS));
            assert_eq!(only.tube, all.tube);
            assert_eq!((only.u0, all.u0, only.dirs + 8), (0, 8, all.dirs));
            for r in 0..29 * 8 {
                for e in 0..only.dirs {
                    assert_eq!(only.d[r * only.dirs + e], all.d[r * all.dirs + 8 + e], "hold {hold} row {r} input direction {e}");
                }
            }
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
        let spec = ReachSpec { dt: 0.01, steps: 1, substeps: 0, method: Method::Euler, t0: 0.0, inflate: false, record: Record::All };
        let p = SensitivityProblem { tape: &tape, bounds: &bounds, params: &[], mode: DisturbanceMode::Face, x0_lo: &[0.0], x0_hi: &[0.0], u: &[0.0], rows: 1, hold: 1, wrt: Wrt::ALL };
        let s = reach_sensitivity(&p, &spec, Watch::idle()).unwrap();
        // lower end after one step: lo + h |lo|: d/dlo = 1 + h * (+-1)
        let d = s.d[2 * s.dirs];
        let (right, left) = (1.0 + 0.01, 1.0 - 0.01);
        assert!(d == right || d == left, "{d}");
        // the one-sided finite differences are those two
        let f = |x: f64| x + 0.01 * x.abs();
        assert!(((f(1e-7) - f(0.0)) / 1e-7 - right).abs() < 1e-9 && ((f(0.0) - f(-1e-7)) / 1e-7 - left).abs() < 1e-9);
    }
}
