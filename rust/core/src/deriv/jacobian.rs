//! Jacobians of a tape's outputs with respect to its variables `x, u, w` (concatenated, `N = n +
//! m + p` of them): at a point, over a box, and the mixed Jacobian of thesis eqs. 7.17, 7.20-7.22.
//!
//! All three are one sweep: evaluate the tape at a start point, then for each
//! variable in a chosen order move it to its final value and carry one tangent through the ops
//! that depend on it ([`Tape::dependents`]). Ops that do not depend on the variable keep their
//! value and have derivative 0, so a column costs only the ops downstream of its variable.
//!
//! * point Jacobian: start = the point, no move;
//! * interval Jacobian (`jacobian_bounds`): start = the box, no move; column j encloses
//!   `df/dv_j` over the whole box;
//! * mixed Jacobian: start = the centre, each variable moved from its centre to its interval in
//!   `order`: column `order[k]` encloses the partial over the box whose variables
//!   `order[0..=k]` are intervals and the others sit at the centre (eq. 7.17). Then for every
//!   point `z` of the box `f(z) - f(c) in M (z - c)` (eqs. 7.18, 7.26), for every ordering.
//!
//! Each column evaluates what its `Plan` lists: values only where something reads them, a
//! `sin` / `cos` pair from one reduction (same bits as the full sweep, tested).

use super::{Dual, Tangent};
use crate::interval::Interval;
use crate::ops::{eval_with, Op};
use crate::tape::Tape;
use std::fmt;

/// Why a Jacobian request is invalid.
#[derive(Clone, Debug, PartialEq)]
pub enum JacobianError {
    /// `order` is not a permutation of `0..N`.
    NotAPermutation { len: usize, vars: usize },
    /// The centre's entry `var` lies outside the box.
    CenterOutside { var: usize, value: f64, lo: f64, hi: f64 },
    /// A value or box end is NaN.
    NotANumber { var: usize },
}

impl fmt::Display for JacobianError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            JacobianError::NotAPermutation { len, vars } => {
                write!(f, "order must be a permutation of 0..{vars} (the n + m + p variables), got {len} entries that are not")
            }
            JacobianError::CenterOutside { var, value, lo, hi } => {
                write!(f, "center entry {var} = {value} lies outside the box [{lo}, {hi}]")
            }
            JacobianError::NotANumber { var } => write!(f, "variable {var} is NaN"),
        }
    }
}

impl std::error::Error for JacobianError {}

/// Work arrays of the Jacobian sweeps, reusable across calls on one tape.
#[derive(Clone, Debug)]
pub struct Scratch<T> {
    v: Vec<T>,
    d: Vec<T>,
    vars: Vec<T>,
    /// The column lists of the last sweep's order and kind, kept for the next call.
    plan: Option<Plan>,
}

impl<T: Tangent> Scratch<T> {
    pub fn new(tape: &Tape) -> Scratch<T> {
        let zero = T::constant(0.0);
        Scratch { v: vec![zero; tape.len()], d: vec![zero; tape.len()], vars: vec![zero; tape.n() + tape.m() + tape.p()], plan: None }
    }
}

/// One entry of a [`Plan`]: what a column (or the start) writes for one op. The one-term forms
/// are the `add`, `sub`, `mul` rules with one operand's tangent exactly 0 at this column, and the
/// two-term sums those rules with both live, bit for bit, without the rule's dispatch.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Step {
    /// The op's value and tangent by its rule (at the start: its value).
    Full(u32),
    /// Only its tangent, by its rule.
    Tangent(u32),
    /// `d_i = d_a`, `d_i = -d_a`, `d_i = d_a * v_b`.
    Copy(u32, u32),
    Negate(u32, u32),
    Scale(u32, u32, u32),
    /// `d_i = d_a + d_b`, `d_i = d_a - d_b`.
    Sum(u32, u32, u32),
    Difference(u32, u32, u32),
    /// `sin` and `cos` of operand `a` (ops `sin`, `cos`, both listed) from one argument
    /// reduction: values and tangents (at the start: values).
    SinCos { sin: u32, cos: u32, a: u32 },
    /// The moved variable's leaf at its column: `v_i` its value, `d_i = 1`.
    Seed(u32),
    /// Start only, values: `v_i = var_k` (a leaf `x`, `u`, `w`), `v_a + v_b`, `v_a - v_b`,
    /// `v_a * v_b`.
    Var(u32, u32),
    Add(u32, u32, u32),
    Sub(u32, u32, u32),
    Mul(u32, u32, u32),
}

/// The start's step of op `i`: the common ops without the rule's dispatch.
fn start_step(tape: &Tape, i: u32) -> Step {
    let (n, m) = (tape.n() as u32, tape.m() as u32);
    match tape.ops()[i as usize] {
        Op::X(k) => Step::Var(i, k),
        Op::U(k) => Step::Var(i, n + k),
        Op::W(k) => Step::Var(i, n + m + k),
        Op::Add(a, b) => Step::Add(i, a, b),
        Op::Sub(a, b) => Step::Sub(i, a, b),
        Op::Mul(a, b) => Step::Mul(i, a, b),
        _ => Step::Full(i),
    }
}

/// The ops each column of a sweep evaluates (the dependents of its variable that feed an output,
/// ascending), each as the [`Step`] it must write. An op's value is needed only if a nonlinear
/// rule reads it (an operand of `mul`, `sin`, ...: linear `add`, `sub`, `neg` read tangents only)
/// or an op whose value is needed is computed from it. Otherwise only its tangent is written (the
/// value left behind is stale, and nothing reads it): the outputs' values, the products feeding
/// only sums, every op of a sweep that moves no variable (the values never change).
///
/// Tangents are not reset after every column: a column's rule reads the tangent of an operand
/// outside the column (which must be 0 there) only through a full rule, so only those operands
/// (`clear`) are reset after the columns that write them.
#[derive(Clone, Debug)]
struct Plan {
    order: Option<Vec<usize>>,
    moves: bool,
    /// The start: every op that feeds an output (values).
    first: Vec<Step>,
    /// The columns that write something, in the sweep's order (the others are 0).
    cols: Vec<Column>,
    steps: Vec<Step>,
    clear: Vec<u32>,
    outs: Vec<(u32, u32)>,
}

/// One column of a [`Plan`]: its variable, its steps `steps[steps.0..steps.1]`, the tangents it
/// resets after it `clear[clear.0..clear.1]` and its outputs `(row, op)` `outs[outs.0..outs.1]`.
#[derive(Clone, Copy, Debug)]
struct Column {
    var: u32,
    steps: (u32, u32),
    clear: (u32, u32),
    outs: (u32, u32),
}

/// The steps of the ascending op list `list`: a `sin` / `cos` pair (both listed) as one
/// [`Step::SinCos`], ops whose value is not `needed` as tangent-only steps (one-term forms where
/// one operand is not listed, i.e. has tangent 0).
fn steps(tape: &Tape, list: &[u32], needed: impl Fn(usize) -> bool) -> Vec<Step> {
    let listed = |j: u32| list.binary_search(&j).is_ok();
    list.iter()
        .filter_map(|&i| match tape.trig_twin(i as usize).map(|j| j as u32).filter(|&j| listed(j)) {
            Some(j) if j > i => {
                let (Op::Sin(a) | Op::Cos(a)) = tape.ops()[i as usize] else { unreachable!("twins are sin / cos") };
                let (sin, cos) = if matches!(tape.ops()[i as usize], Op::Sin(_)) { (i, j) } else { (j, i) };
                Some(Step::SinCos { sin, cos, a })
            }
            Some(_) => None,
            None if needed(i as usize) => Some(Step::Full(i)),
            None => Some(match tape.ops()[i as usize] {
                Op::Add(a, b) | Op::Sub(a, b) | Op::Mul(a, b) if listed(a) != listed(b) => {
                    let (live, other) = if listed(a) { (a, b) } else { (b, a) };
                    match tape.ops()[i as usize] {
                        Op::Mul(..) => Step::Scale(i, live, other),
                        Op::Sub(..) if live == b => Step::Negate(i, b),
                        _ => Step::Copy(i, live),
                    }
                }
                Op::Add(a, b) => Step::Sum(i, a, b),
                Op::Sub(a, b) => Step::Difference(i, a, b),
                Op::Neg(a) => Step::Negate(i, a),
                _ => Step::Tangent(i),
            }),
        })
        .collect()
}

impl Plan {
    fn new(tape: &Tape, order: Option<&[usize]>, moves: bool) -> Plan {
        let len = tape.len();
        let ops = tape.ops();
        let feeds = feeds_outputs(tape);
        // An op's value is needed at a column iff a consumer there reads it: a nonlinear rule, or
        // a consumer whose own value is needed. A consumer (that feeds an output) is in every
        // column its operand is in, so this does not depend on the column; consumers come later
        // in the tape, so a descending pass decides them first.
        let reads_values = |c: usize| !matches!(ops[c], Op::Add(..) | Op::Sub(..) | Op::Neg(_));
        let mut consumers = vec![Vec::new(); len];
        for (c, op) in ops.iter().enumerate().filter(|&(c, _)| feeds[c]) {
            let (args, k) = op.args();
            args[..k].iter().for_each(|&a| consumers[a as usize].push(c));
        }
        let mut need = vec![false; len];
        for i in (0..len).rev() {
            let read = consumers[i].iter().any(|&c| reads_values(c) || need[c]);
            need[i] = ops[i].is_leaf() || (moves && read);
        }
        let cols: Vec<Vec<u32>> = (0..tape.n() + tape.m() + tape.p())
            .map(|k| tape.dependents(order.map_or(k, |o| o[k])).iter().copied().filter(|&i| feeds[i as usize]).collect())
            .collect();
        let fed: Vec<u32> = (0..len as u32).filter(|&i| feeds[i as usize]).collect();
        let first = steps(tape, &fed, |_| true).into_iter().map(|st| if let Step::Full(i) = st { start_step(tape, i) } else { st }).collect();
        // the only leaves in a column are the moved variable's own
        let seeds = |st: Step| match st {
            Step::Full(i) if ops[i as usize].is_leaf() => Step::Seed(i),
            st => st,
        };
        Plan::with_steps(tape, order, moves, first, &cols, |col| steps(tape, col, |i| need[i]).into_iter().map(seeds).collect())
    }

    /// The plan of columns `cols` with each column's steps from `make`: the resets and outputs.
    fn with_steps(tape: &Tape, order: Option<&[usize]>, moves: bool, first: Vec<Step>, cols: &[Vec<u32>], make: impl Fn(&[u32]) -> Vec<Step>) -> Plan {
        let col_steps: Vec<Vec<Step>> = cols.iter().map(|c| make(c)).collect();
        // the operands whose tangent a full rule reads in a column that does not list them
        let mut read_outside = vec![false; tape.len()];
        for (col, st) in cols.iter().zip(&col_steps) {
            for s in st {
                if let Step::Full(i) | Step::Tangent(i) = *s {
                    let (args, k) = tape.ops()[i as usize].args();
                    args[..k].iter().filter(|a| col.binary_search(a).is_err()).for_each(|&a| read_outside[a as usize] = true);
                }
            }
        }
        let (mut columns, mut all, mut clear, mut outs) = (vec![], vec![], vec![], vec![]);
        let end = |v: usize| v as u32;
        for (k, (col, st)) in cols.iter().zip(col_steps).enumerate() {
            // a column without steps has no outputs and no resets either (both are its ops)
            if st.is_empty() {
                continue;
            }
            let (s0, c0, o0) = (end(all.len()), end(clear.len()), end(outs.len()));
            all.extend(st);
            clear.extend(col.iter().filter(|&&i| read_outside[i as usize]));
            outs.extend(tape.outputs().iter().enumerate().filter(|(_, o)| col.binary_search(o).is_ok()).map(|(r, &o)| (r as u32, o)));
            let var = order.map_or(k, |o| o[k]) as u32;
            columns.push(Column { var, steps: (s0, end(all.len())), clear: (c0, end(clear.len())), outs: (o0, end(outs.len())) });
        }
        Plan { order: order.map(|o| o.to_vec()), moves, first, cols: columns, steps: all, clear, outs }
    }

    fn is_for(&self, order: Option<&[usize]>, moves: bool) -> bool {
        self.moves == moves && self.order.as_deref() == order
    }
}

/// Which ops an output is computed from (the outputs included).
fn feeds_outputs(tape: &Tape) -> Vec<bool> {
    let mut feeds = vec![false; tape.len()];
    for i in 0..tape.n() {
        tape.ancestors(i).iter().chain(&[tape.outputs()[i]]).for_each(|&a| feeds[a as usize] = true);
    }
    feeds
}

/// Is `order` a permutation of `0..vars`?
pub fn is_permutation(order: &[usize], vars: usize) -> bool {
    let mut seen = vec![false; vars];
    order.len() == vars && order.iter().all(|&j| j < vars && !std::mem::replace(&mut seen[j], true))
}

/// The Jacobian sweep. `s.vars` holds the `N` variables `x, u, w` where the tape is first
/// evaluated (filled by the caller); `finish`, if given, the values each variable takes when its
/// turn in `order` (default natural) comes, otherwise variables stay at their start. Column `j` of
/// the `n x N` row-major `out` is the derivative of the outputs along variable `j` at the values
/// current at its turn; `f_start`, if given, receives the outputs at the start. The caller
/// validates `order` (a permutation).
#[allow(clippy::too_many_arguments)]
fn sweep<T: Tangent>(
    tape: &Tape,
    finish: Option<&[T]>,
    order: Option<&[usize]>,
    t: T,
    params: &[f64],
    s: &mut Scratch<T>,
    out: &mut [T],
    f_start: Option<&mut [T]>,
) {
    // the interval rules gain ~10 % from AVX2's encodings (same bits: no FMA contraction in any
    // build, see `crate::simd`; an AVX-512 copy measured no better)
    #[cfg(target_arch = "x86_64")]
    if crate::simd::level() != crate::simd::Level::Baseline {
        // SAFETY: the CPU has AVX2 (checked by `level`).
        return unsafe { sweep_avx2(tape, finish, order, t, params, s, out, f_start) };
    }
    sweep_inline(tape, finish, order, t, params, s, out, f_start)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
unsafe fn sweep_avx2<T: Tangent>(
    tape: &Tape,
    finish: Option<&[T]>,
    order: Option<&[usize]>,
    t: T,
    params: &[f64],
    s: &mut Scratch<T>,
    out: &mut [T],
    f_start: Option<&mut [T]>,
) {
    sweep_inline(tape, finish, order, t, params, s, out, f_start)
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn sweep_inline<T: Tangent>(
    tape: &Tape,
    finish: Option<&[T]>,
    order: Option<&[usize]>,
    t: T,
    params: &[f64],
    s: &mut Scratch<T>,
    out: &mut [T],
    f_start: Option<&mut [T]>,
) {
    let (n, m, p) = (tape.n(), tape.m(), tape.p());
    let vars = n + m + p;
    assert!(order.is_none_or(|o| o.len() == vars && o.iter().all(|&j| j < vars)) && out.len() == n * vars, "jacobian: argument lengths");
    assert!(finish.is_none_or(|f| f.len() == vars) && s.v.len() == tape.len() && s.vars.len() == vars, "jacobian: scratch");
    if !s.plan.as_ref().is_some_and(|pl| pl.is_for(order, finish.is_some())) {
        s.plan = Some(Plan::new(tape, order, finish.is_some()));
        // a plan resets only the tangents it reads outside their columns
        s.d.fill(T::constant(0.0));
    }
    let plan = s.plan.as_ref().expect("plan built above");
    let ops = tape.ops();
    // SAFETY (the unchecked accesses here and below): operands precede their op, outputs and
    // twins are ops of the tape, leaves name variables and parameters that exist (checked by
    // `Tape::new`; `params` by the callers), the plan lists ops and outputs of this tape; `s.v`,
    // `s.d` have the tape's length, `s.vars` vars and `out` n x vars entries (asserted above).
    let (v, d) = (&mut s.v, &mut s.d);
    macro_rules! get {
        ($a:ident[$i:expr]) => {
            *unsafe { $a.get_unchecked($i as usize) }
        };
    }
    macro_rules! set {
        ($a:ident[$i:expr] = $x:expr) => {{
            let x = $x;
            *unsafe { $a.get_unchecked_mut($i as usize) } = x;
        }};
    }
    // the start: every op that feeds an output, a sin / cos pair from one argument reduction
    for st in &plan.first {
        match *st {
            Step::SinCos { sin, cos, a } => {
                let (sn, cs) = get!(v[a]).sin_cos();
                set!(v[sin] = sn);
                set!(v[cos] = cs);
            }
            Step::Full(i) => {
                let vars_now = &s.vars;
                let op = unsafe { *ops.get_unchecked(i as usize) };
                let r = eval_with(op, |a| get!(v[a]), |leaf| unsafe {
                    match leaf {
                        Op::Const(c) => T::constant(c),
                        Op::Param(k) => T::constant(*params.get_unchecked(k as usize)),
                        Op::X(k) => *vars_now.get_unchecked(k as usize),
                        Op::U(k) => *vars_now.get_unchecked(n + k as usize),
                        Op::W(k) => *vars_now.get_unchecked(n + m + k as usize),
                        _ => t,
                    }
                });
                set!(v[i] = r);
            }
            Step::Var(i, k) => set!(v[i] = unsafe { *s.vars.get_unchecked(k as usize) }),
            Step::Add(i, a, b) => set!(v[i] = get!(v[a]).add(get!(v[b]))),
            Step::Sub(i, a, b) => set!(v[i] = get!(v[a]).sub(get!(v[b]))),
            Step::Mul(i, a, b) => set!(v[i] = get!(v[a]).mul(get!(v[b]))),
            _ => unreachable!("the start evaluates values"),
        }
    }
    if let Some(fs) = f_start {
        for (o, &i) in fs.iter_mut().zip(tape.outputs()) {
            *o = get!(v[i]);
        }
    }
    let zero = T::constant(0.0);
    out.fill(zero);
    /// # Safety
    /// `a <= b <= list.len()`
    #[inline(always)]
    unsafe fn range<E>(list: &[E], (a, b): (u32, u32)) -> &[E] {
        unsafe { list.get_unchecked(a as usize..b as usize) }
    }
    for col in &plan.cols {
        let j = col.var as usize;
        // only the column's own seed reads its variable's value (a skipped column's is unread)
        if let Some(f) = finish {
            unsafe { *s.vars.get_unchecked_mut(j) = *f.get_unchecked(j) };
        }
        let seed = Dual { v: unsafe { *s.vars.get_unchecked(j) }, d: T::constant(1.0) };
        // SAFETY: a column's ranges lie in the plan's lists (built together); j < vars (the
        // order's entries were checked above)
        for st in unsafe { range(&plan.steps, col.steps) } {
            match *st {
                Step::Copy(i, a) => set!(d[i] = get!(d[a])),
                Step::Negate(i, a) => set!(d[i] = get!(d[a]).neg()),
                Step::Scale(i, a, b) => set!(d[i] = get!(d[a]).tmul(get!(v[b]))),
                Step::Sum(i, a, b) => set!(d[i] = get!(d[a]).tadd(get!(d[b]))),
                Step::Difference(i, a, b) => set!(d[i] = get!(d[a]).tsub(get!(d[b]))),
                // the only leaves that depend on variable j are its own
                Step::Tangent(i) => {
                    let op = unsafe { *ops.get_unchecked(i as usize) };
                    set!(d[i] = eval_with(op, |a| Dual { v: get!(v[a]), d: get!(d[a]) }, |_leaf| seed).d);
                }
                Step::Full(i) => {
                    let op = unsafe { *ops.get_unchecked(i as usize) };
                    let r = eval_with(op, |a| Dual { v: get!(v[a]), d: get!(d[a]) }, |_leaf| seed);
                    set!(v[i] = r.v);
                    set!(d[i] = r.d);
                }
                Step::Seed(i) => {
                    set!(v[i] = seed.v);
                    set!(d[i] = seed.d);
                }
                Step::Var(..) | Step::Add(..) | Step::Sub(..) | Step::Mul(..) => unreachable!("values are the start's"),
                Step::SinCos { sin, cos, a } => {
                    let x = Dual { v: get!(v[a]), d: get!(d[a]) };
                    let (sn, cs) = x.v.sin_cos();
                    set!(v[sin] = sn);
                    set!(d[sin] = x.d.tmul(cs));
                    set!(v[cos] = cs);
                    set!(d[cos] = x.d.tmul(sn.neg()));
                }
            }
        }
        for &(row, o) in unsafe { range(&plan.outs, col.outs) } {
            let dv = get!(d[o]);
            unsafe { *out.get_unchecked_mut(row as usize * vars + j) = dv };
        }
        for &i in unsafe { range(&plan.clear, col.clear) } {
            set!(d[i] = zero);
        }
    }
}

/// The Jacobian at a point `z = (x, u, w)`: `out` is `n x N` row-major; `f`, if given, receives
/// `f(z)`.
pub fn point(tape: &Tape, z: &[f64], t: f64, params: &[f64], s: &mut Scratch<f64>, out: &mut [f64], f: Option<&mut [f64]>) {
    s.vars.copy_from_slice(z);
    sweep(tape, None, None, t, params, s, out, f);
}

/// Enclosures of every partial derivative over the box `z` (eq. 7.17 with every variable an
/// interval): `out` is `n x N` row-major.
pub fn bounds(tape: &Tape, z: &[Interval], t: f64, params: &[f64], s: &mut Scratch<Interval>, out: &mut [Interval]) {
    s.vars.copy_from_slice(z);
    sweep(tape, None, None, Interval::point(t), params, s, out, None);
}

/// The mixed Jacobian over the box `z` around `center` with the variables taken in `order`
/// (eqs. 7.17, 7.20-7.22; `None`: natural): `out` is `n x N` row-major; `f_center`, if given,
/// receives an enclosure of `f(center)`.
#[allow(clippy::too_many_arguments)]
pub fn mixed(
    tape: &Tape,
    z: &[Interval],
    center: &[f64],
    order: Option<&[usize]>,
    t: f64,
    params: &[f64],
    s: &mut Scratch<Interval>,
    out: &mut [Interval],
    f_center: Option<&mut [Interval]>,
) -> Result<(), JacobianError> {
    assert!(center.len() == z.len(), "mixed jacobian: argument lengths");
    mixed_around(tape, z, center.iter().map(|&c| Interval::point(c)), order, Interval::point(t), params, s, out, f_center)
}

/// [`mixed`] around every centre of the box `center` (inside `z`) at every time of `t`: column
/// `order[k]` encloses the partial over the box whose variables `order[0..=k]` range over `z` and
/// the others over `center`, so `f(z) - f(c) in M (z - c)` holds for every `c` of `center` (the
/// mean-value argument of eq. 7.18 for each `c`). The validated mixed-Jacobian tubes use it with
/// the reference's range over a step as the centre.
#[allow(clippy::too_many_arguments)]
pub fn mixed_box(
    tape: &Tape,
    z: &[Interval],
    center: &[Interval],
    order: Option<&[usize]>,
    t: Interval,
    params: &[f64],
    s: &mut Scratch<Interval>,
    out: &mut [Interval],
    f_center: Option<&mut [Interval]>,
) -> Result<(), JacobianError> {
    assert!(center.len() == z.len(), "mixed jacobian: argument lengths");
    mixed_around(tape, z, center.iter().copied(), order, t, params, s, out, f_center)
}

#[allow(clippy::too_many_arguments)]
fn mixed_around(
    tape: &Tape,
    z: &[Interval],
    center: impl Iterator<Item = Interval>,
    order: Option<&[usize]>,
    t: Interval,
    params: &[f64],
    s: &mut Scratch<Interval>,
    out: &mut [Interval],
    f_center: Option<&mut [Interval]>,
) -> Result<(), JacobianError> {
    let vars = s.vars.len();
    assert!(z.len() == vars, "mixed jacobian: argument lengths");
    if let Some(order) = order {
        if !is_permutation(order, vars) {
            return Err(JacobianError::NotAPermutation { len: order.len(), vars });
        }
    }
    for ((j, (cj, zj)), var) in center.zip(z).enumerate().zip(s.vars.iter_mut()) {
        // one test for both errors (a NaN fails it), the diagnosis only when it fails
        if !(zj.lo <= cj.lo && cj.hi <= zj.hi) {
            if cj.lo.is_nan() || cj.hi.is_nan() || zj.lo.is_nan() || zj.hi.is_nan() {
                return Err(JacobianError::NotANumber { var: j });
            }
            let value = if cj.lo < zj.lo { cj.lo } else { cj.hi };
            return Err(JacobianError::CenterOutside { var: j, value, lo: zj.lo, hi: zj.hi });
        }
        *var = cj;
    }
    sweep(tape, Some(z), order, t, params, s, out, f_center);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::Op;
    use crate::testing::Rng;

    /// `f = (op(x0, x1), op(x1, x0) * u0 + w0)`: every op on two states, an input and a disturbance.
    fn op_tape(op: Op) -> Tape {
        let ops = vec![
            Op::X(0),
            Op::X(1),
            op.with_args(0, 1),
            op.with_args(1, 0),
            Op::U(0),
            Op::Mul(3, 4),
            Op::W(0),
            Op::Add(5, 6),
        ];
        Tape::new(ops, vec![2, 7], 2, 1, 1, 0).unwrap()
    }

    fn f(tape: &Tape, z: &[f64]) -> Vec<f64> {
        let mut v = vec![0.0; tape.len()];
        tape.eval(&z[..2], &z[2..3], &z[3..4], 0.0, &[], &mut v);
        tape.outputs().iter().map(|&o| v[o as usize]).collect()
    }

    fn fi(tape: &Tape, z: &[f64]) -> Vec<Interval> {
        let z: Vec<Interval> = z.iter().map(|&c| Interval::point(c)).collect();
        let mut v = vec![Interval::point(0.0); tape.len()];
        tape.eval(&z[..2], &z[2..3], &z[3..4], Interval::point(0.0), &[], &mut v);
        tape.outputs().iter().map(|&o| v[o as usize]).collect()
    }

    /// A point of the ops' common smooth domain (logs, roots, real powers of positives; tan away
    /// from its poles), away from the kinks of abs, min, max.
    fn smooth_point(r: &mut Rng) -> Vec<f64> {
        let a = r.uniform(0.3, 1.2);
        vec![a, a + r.uniform(0.1, 0.5), r.uniform(-1.0, 1.0), r.uniform(-1.0, 1.0)]
    }

    #[test]
    fn point_jacobian_is_the_finite_difference() {
        let mut r = Rng::new(3);
        for op in Op::every_kind(0, 1) {
            let tape = op_tape(op);
            let mut s = Scratch::new(&tape);
            let mut jac = vec![0.0; 8];
            for _ in 0..20 {
                let z = smooth_point(&mut r);
                point(&tape, &z, 0.0, &[], &mut s, &mut jac, None);
                for j in 0..4 {
                    let h = 1e-6 * z[j].abs().max(1.0);
                    let (mut zp, mut zm) = (z.clone(), z.clone());
                    zp[j] += h;
                    zm[j] -= h;
                    let (fp, fm) = (f(&tape, &zp), f(&tape, &zm));
                    for i in 0..2 {
                        let fd = (fp[i] - fm[i]) / (2.0 * h);
                        let tol = 1e-6 * fd.abs().max(1.0);
                        assert!((jac[i * 4 + j] - fd).abs() <= tol, "{op:?} d{i}/d{j} at {z:?}: {} vs {fd}", jac[i * 4 + j]);
                    }
                }
            }
        }
    }

    /// `a` encloses `b` and is at most a few ulps wider (the outward rounding of exact products).
    fn near(a: Interval, b: Interval) -> bool {
        a.contains_interval(&b) && b.lo - a.lo <= 1e-15 && a.hi - b.hi <= 1e-15
    }

    #[test]
    fn kinks_give_one_sided_points_and_hulls_over_boxes() {
        let abs = op_tape(Op::Abs(0));
        let mut s = Scratch::new(&abs);
        let mut jac = vec![0.0; 8];
        point(&abs, &[0.0, 0.0, 1.0, 0.0], 0.0, &[], &mut s, &mut jac, None);
        assert_eq!(jac[0], 1.0, "abs at 0: the right derivative");
        let mut si = Scratch::new(&abs);
        let mut ib = vec![Interval::point(0.0); 8];
        let z = [Interval { lo: -1.0, hi: 2.0 }, Interval::point(0.0), Interval::point(1.0), Interval::point(0.0)];
        bounds(&abs, &z, 0.0, &[], &mut si, &mut ib);
        assert!(near(ib[0], Interval { lo: -1.0, hi: 1.0 }), "{:?}", ib[0]);
        for (op, first) in [(Op::Min(0, 1), 1.0), (Op::Max(0, 1), 1.0)] {
            let tape = op_tape(op);
            let mut s = Scratch::new(&tape);
            point(&tape, &[0.5, 0.5, 1.0, 0.0], 0.0, &[], &mut s, &mut jac, None);
            assert_eq!((jac[0], jac[1]), (first, 0.0), "{op:?} at a tie: the first operand's derivative");
            let mut si = Scratch::new(&tape);
            let z = [Interval { lo: 0.0, hi: 1.0 }, Interval { lo: 0.5, hi: 2.0 }, Interval::point(1.0), Interval::point(0.0)];
            bounds(&tape, &z, 0.0, &[], &mut si, &mut ib);
            let hull = Interval { lo: 0.0, hi: 1.0 };
            assert!(near(ib[0], hull) && near(ib[1], hull), "{op:?}: {:?}", &ib[..2]);
        }
    }

    /// Random boxes from tiny to wide (kinks inside some), random centres and orders: every
    /// sampled point's partials lie in the interval Jacobian, and `f(z) - f(c)` in `M (z - c)`
    /// for the mixed Jacobian of every order tried.
    /// Every op evaluated in full, one at a time: the sweep a plan must equal bit for bit.
    fn full_plan(tape: &Tape, order: Option<&[usize]>, moves: bool) -> Plan {
        let vars = tape.n() + tape.m() + tape.p();
        let cols: Vec<Vec<u32>> = (0..vars).map(|k| tape.dependents(order.map_or(k, |o| o[k])).to_vec()).collect();
        let first = (0..tape.len() as u32).map(Step::Full).collect();
        Plan::with_steps(tape, order, moves, first, &cols, |col| col.iter().map(|&i| Step::Full(i)).collect())
    }

    #[test]
    fn plans_give_the_full_sweeps_bits() {
        // random tapes over 3 states, an input and a disturbance: sin / cos twins, products
        // feeding sums feeding products, outputs read by later ops, leaves read by several ops
        let mut r = Rng::new(5);
        let (mut skipped, mut paired) = (0, 0);
        for case in 0..300 {
            let mut ops = vec![Op::X(0), Op::X(1), Op::X(2), Op::U(0), Op::W(0), Op::Const(0.7)];
            for _ in 0..16 {
                let pick = |r: &mut Rng, len: usize| (len - 1 - (r.next() * len.min(6) as f64) as usize) as u32;
                let (a, b) = (pick(&mut r, ops.len()), pick(&mut r, ops.len()));
                let op = match (r.next() * 9.0) as u32 {
                    0 | 1 => Op::Add(a, b),
                    2 => Op::Sub(a, b),
                    3 | 4 => Op::Mul(a, b),
                    5 => Op::Neg(a),
                    6 => Op::Max(a, b),
                    7 => Op::Tanh(a),
                    _ => Op::Sin(a),
                };
                ops.push(op);
                if let Op::Sin(a) = op {
                    ops.push(Op::Cos(a));
                }
            }
            let len = ops.len() as u32;
            let outputs: Vec<u32> = (0..3).map(|k| len - 1 - 2 * k - (r.next() * 2.0) as u32).collect();
            let tape = Tape::new(ops, outputs, 3, 1, 1, 0).unwrap();
            let mut order: Vec<usize> = (0..5).collect();
            for k in (1..5).rev() {
                order.swap(k, (r.next() * (k + 1) as f64) as usize);
            }
            let order = (case % 2 == 0).then_some(&order[..]);
            let c: Vec<f64> = (0..5).map(|_| r.uniform(-1.0, 1.0)).collect();
            let z: Vec<Interval> = c.iter().map(|&ci| Interval { lo: ci - 0.3 * r.next(), hi: ci + 0.3 * r.next() }).collect();
            let (mut planned, mut full) = (Scratch::new(&tape), Scratch::new(&tape));
            let (mut m1, mut m2) = (vec![Interval::point(0.0); 15], vec![Interval::point(0.0); 15]);
            let (mut f1, mut f2) = (vec![Interval::point(0.0); 3], vec![Interval::point(0.0); 3]);
            mixed(&tape, &z, &c, order, 0.0, &[], &mut planned, &mut m1, Some(&mut f1)).unwrap();
            let plan = planned.plan.as_ref().unwrap();
            skipped += plan.steps.iter().filter(|s| !matches!(s, Step::Full(_) | Step::SinCos { .. })).count();
            paired += plan.steps.iter().filter(|s| matches!(s, Step::SinCos { .. })).count();
            full.plan = Some(full_plan(&tape, order, true));
            mixed(&tape, &z, &c, order, 0.0, &[], &mut full, &mut m2, Some(&mut f2)).unwrap();
            assert_eq!((&m1, &f1), (&m2, &f2), "case {case}: mixed Jacobian");
            bounds(&tape, &z, 0.0, &[], &mut planned, &mut m1);
            full.plan = Some(full_plan(&tape, None, false));
            bounds(&tape, &z, 0.0, &[], &mut full, &mut m2);
            assert_eq!(m1, m2, "case {case}: interval Jacobian");
            let (mut p1, mut p2) = (vec![0.0; 15], vec![0.0; 15]);
            let (mut sp, mut sf) = (Scratch::<f64>::new(&tape), Scratch::<f64>::new(&tape));
            point(&tape, &c, 0.0, &[], &mut sp, &mut p1, None);
            sf.plan = Some(full_plan(&tape, None, false));
            point(&tape, &c, 0.0, &[], &mut sf, &mut p2, None);
            assert_eq!(p1, p2, "case {case}: point Jacobian");
        }
        assert!(skipped > 300 && paired > 100, "the cases exercise the plan: {skipped} tangent-only, {paired} pairs");
    }

    #[test]
    fn interval_and_mixed_jacobians_enclose() {
        let mut r = Rng::new(11);
        for op in Op::every_kind(0, 1) {
            let tape = op_tape(op);
            let mut s = Scratch::new(&tape);
            let mut sp = Scratch::new(&tape);
            let (mut ib, mut mb, mut jac) = (vec![Interval::point(0.0); 8], vec![Interval::point(0.0); 8], vec![0.0; 8]);
            for case in 0..40 {
                let width = [1e-9, 1e-3, 0.1, 1.0][case % 4];
                let c0 = smooth_point(&mut r);
                let z: Vec<Interval> = c0.iter().map(|&c| Interval { lo: c - width * r.next(), hi: c + width * r.next() }).collect();
                let center: Vec<f64> = z.iter().map(|zi| r.uniform(zi.lo, zi.hi)).collect();
                let mut order = vec![0, 1, 2, 3];
                for k in (1..4).rev() {
                    order.swap(k, (r.next() * (k + 1) as f64) as usize);
                }
                bounds(&tape, &z, 0.0, &[], &mut s, &mut ib);
                let mut fc = vec![Interval::point(0.0); 2];
                mixed(&tape, &z, &center, Some(&order), 0.0, &[], &mut s, &mut mb, Some(&mut fc)).unwrap();
                let f_c = f(&tape, &center);
                for _ in 0..50 {
                    let pt: Vec<f64> = z.iter().map(|zi| r.uniform(zi.lo, zi.hi)).collect();
                    let fz = f(&tape, &pt);
                    if fz.iter().any(|v| !v.is_finite()) {
                        continue; // outside the op's domain
                    }
                    point(&tape, &pt, 0.0, &[], &mut sp, &mut jac, None);
                    for k in 0..8 {
                        if jac[k].is_finite() {
                            assert!(ib[k].contains(jac[k]), "{op:?} case {case}: partial {k} = {} not in {:?}", jac[k], ib[k]);
                        }
                    }
                    // f(z) and f(c) enclosed by interval evaluation: the true difference is in
                    // both [f(z)] - [f(c)] and M (z - c), so they must meet
                    let (iz, ic) = (fi(&tape, &pt), fi(&tape, &center));
                    for i in 0..2 {
                        let mut rhs = Interval::point(0.0);
                        for j in 0..4 {
                            rhs = rhs.add(mb[i * 4 + j].mul(Interval::point(pt[j]).sub(Interval::point(center[j]))));
                        }
                        let diff = iz[i].sub(ic[i]);
                        assert!(
                            diff.lo <= rhs.hi && rhs.lo <= diff.hi,
                            "{op:?} case {case} order {order:?} output {i}: f(z) - f(c) in {diff:?}, not in {rhs:?}"
                        );
                        assert!(!f_c[i].is_finite() || fc[i].contains(f_c[i]), "{op:?}: f(c) = {} not in {:?}", f_c[i], fc[i]);
                    }
                }
            }
        }
    }

    #[test]
    fn mixed_rejects_bad_orders_and_centres() {
        let tape = op_tape(Op::Mul(0, 1));
        let mut s = Scratch::new(&tape);
        let mut out = vec![Interval::point(0.0); 8];
        let z = vec![Interval { lo: 0.0, hi: 1.0 }; 4];
        let c = [0.5; 4];
        for bad in [vec![0, 1, 2, 2], vec![0, 1, 2], vec![0, 1, 2, 4]] {
            assert!(matches!(mixed(&tape, &z, &c, Some(&bad), 0.0, &[], &mut s, &mut out, None), Err(JacobianError::NotAPermutation { .. })));
        }
        let e = mixed(&tape, &z, &[0.5, 1.5, 0.5, 0.5], None, 0.0, &[], &mut s, &mut out, None);
        assert!(matches!(e, Err(JacobianError::CenterOutside { var: 1, .. })));
    }
}
