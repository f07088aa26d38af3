//! A compiled model: the expression DAG of `f(x, u, w, t)` as an SSA op list.
//!
//! Op `i` reads only ops `< i`, so one forward sweep evaluates the tape. The same tape is evaluated
//! on points (true-system simulation) and on intervals (the embedding); a dual-number sweep for
//! forward-mode derivatives fits the same loop (each op has a local derivative rule).
//!
//! For the face-based embedding the tape also knows, for every op, which state coordinates and
//! disturbance inputs it depends on, and for every output the ops it is computed from: a face
//! differs from the box in one coordinate, so only ops on a path from that coordinate to the
//! output need re-evaluation (see `embed`).

use crate::interval::Interval;
pub use crate::ops::{apply, Op, TapeValue, OPCODES};
use std::fmt;
use std::sync::OnceLock;

/// Why a tape could not be built.
#[derive(Clone, Debug, PartialEq)]
pub enum TapeError {
    UnknownOpcode { op: usize, code: u8 },
    ForwardReference { op: usize, arg: u32 },
    InputOutOfRange { op: usize, kind: &'static str, index: u32, len: usize },
    BadConstant { op: usize, value: f64 },
    BadExponent { op: usize, value: f64 },
    OutputCount { expected: usize, got: usize },
    OutputOutOfRange { output: usize, index: u32 },
    LengthMismatch,
    Empty,
}

impl fmt::Display for TapeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TapeError::UnknownOpcode { op, code } => write!(f, "op {op}: unknown opcode {code}"),
            TapeError::ForwardReference { op, arg } => {
                write!(f, "op {op} reads op {arg}, which is not an earlier op")
            }
            TapeError::InputOutOfRange { op, kind, index, len } => {
                write!(f, "op {op} reads {kind}[{index}] but {kind} has {len} entries")
            }
            TapeError::BadConstant { op, value } => {
                write!(f, "op {op}: constant {value} is not finite")
            }
            TapeError::BadExponent { op, value } => {
                write!(f, "op {op}: exponent {value} is not a finite number (or not an integer for powi)")
            }
            TapeError::OutputCount { expected, got } => {
                write!(f, "the model has {got} outputs but n = {expected} states")
            }
            TapeError::OutputOutOfRange { output, index } => {
                write!(f, "output {output} refers to op {index}, beyond the end of the tape")
            }
            TapeError::LengthMismatch => write!(f, "tape arrays (codes, a, b, c) differ in length"),
            TapeError::Empty => write!(f, "the tape has no ops"),
        }
    }
}

impl std::error::Error for TapeError {}

/// Ascending op indices validated against a tape (see [`Tape::op_list`]).
#[derive(Clone, Debug)]
pub struct OpList {
    ops: Vec<u32>,
    tape_len: usize,
}

impl OpList {
    pub fn len(&self) -> usize {
        self.ops.len()
    }
    pub fn is_empty(&self) -> bool {
        self.ops.is_empty()
    }
    /// The op indices, ascending.
    pub fn ops(&self) -> &[u32] {
        &self.ops
    }
}

/// A box sweep made ready for repeated evaluation ([`Tape::sweep`], [`Tape::eval_sweep`]): leaves
/// are copied in without dispatch, constants and parameters are written once
/// ([`Tape::init_sweep`]), and a `sin(a)` / `cos(a)` pair is computed from one argument reduction.
/// For a small model most of a tape is leaves, so this halves the dispatches of a sweep.
#[derive(Clone, Debug)]
pub struct Sweep {
    /// `Const` / `Param` ops.
    fixed: Vec<u32>,
    /// `(op, j)` of the leaves `X(j)`, `U(j)`, `W(j)`, and the ops `T`.
    x: Vec<(u32, u32)>,
    u: Vec<(u32, u32)>,
    w: Vec<(u32, u32)>,
    t: Vec<u32>,
    /// The other ops, ascending, each with its trig twin when the pair is computed here together
    /// (`u32::MAX` otherwise; the later op of a pair is left out): those computed from inputs,
    /// constants and parameters only (the same in every stage of an integrator step) in
    /// `input_ops`, the rest in `ops`.
    input_ops: Vec<(u32, u32)>,
    ops: Vec<(u32, u32)>,
    tape_len: usize,
}

/// For every op, a bitset (`words` u64 each) of the sources it depends on; `source` names the
/// source a leaf is, if any.
fn dependency_bits(ops: &[Op], sources: usize, source: impl Fn(&Op) -> Option<usize>) -> (Vec<u64>, usize) {
    let words = sources.div_ceil(64).max(1);
    let mut deps = vec![0u64; ops.len() * words];
    for (i, op) in ops.iter().enumerate() {
        if let Some(s) = source(op) {
            deps[i * words + s / 64] |= 1u64 << (s % 64);
        }
        let (args, k) = op.args();
        for &a in &args[..k] {
            for wd in 0..words {
                deps[i * words + wd] |= deps[a as usize * words + wd];
            }
        }
    }
    (deps, words)
}

/// A validated tape with its dependency structure.
#[derive(Clone, Debug)]
pub struct Tape {
    ops: Vec<Op>,
    outputs: Vec<u32>,
    n: usize,
    m: usize,
    p: usize,
    n_params: usize,
    /// Bitset per op over the sources `x_0..x_{n-1}, w_0..w_{p-1}`, `words` u64 per op.
    deps: Vec<u64>,
    words: usize,
    /// For each output, the ops it is computed from (itself included), ascending.
    ancestors: Vec<Vec<u32>>,
    /// For each op of a `Sin(a)` / `Cos(a)` pair on the same operand, the other one (the lane
    /// sweep computes both from one argument reduction); `u32::MAX` elsewhere.
    trig_twin: Vec<u32>,
    /// For each variable `x_0..x_{n-1}, u_0..u_{m-1}, w_0..w_{p-1}`, the ops that depend on it and
    /// feed an output, ascending (built on first use by the derivative sweeps, see `deriv`).
    dependents: OnceLock<Vec<Vec<u32>>>,
}

impl Tape {
    /// Validate and analyse a tape. `outputs[i]` is the op holding `f_i`.
    pub fn new(
        ops: Vec<Op>,
        outputs: Vec<u32>,
        n: usize,
        m: usize,
        p: usize,
        n_params: usize,
    ) -> Result<Tape, TapeError> {
        if ops.is_empty() {
            return Err(TapeError::Empty);
        }
        if outputs.len() != n {
            return Err(TapeError::OutputCount { expected: n, got: outputs.len() });
        }
        for (i, op) in ops.iter().enumerate() {
            let (args, k) = op.args();
            for &a in &args[..k] {
                if a as usize >= i {
                    return Err(TapeError::ForwardReference { op: i, arg: a });
                }
            }
            let check = |kind: &'static str, index: u32, len: usize| {
                if index as usize >= len {
                    Err(TapeError::InputOutOfRange { op: i, kind, index, len })
                } else {
                    Ok(())
                }
            };
            match *op {
                Op::Const(c) if !c.is_finite() => return Err(TapeError::BadConstant { op: i, value: c }),
                Op::PowF(_, e) if !e.is_finite() => return Err(TapeError::BadExponent { op: i, value: e }),
                Op::Param(j) => check("param", j, n_params)?,
                Op::X(j) => check("x", j, n)?,
                Op::U(j) => check("u", j, m)?,
                Op::W(j) => check("w", j, p)?,
                _ => {}
            }
        }
        for (o, &idx) in outputs.iter().enumerate() {
            if idx as usize >= ops.len() {
                return Err(TapeError::OutputOutOfRange { output: o, index: idx });
            }
        }

        let (deps, words) = dependency_bits(&ops, n + p, |op| match *op {
            Op::X(j) => Some(j as usize),
            Op::W(k) => Some(n + k as usize),
            _ => None,
        });

        let mut ancestors = Vec::with_capacity(n);
        let mut mark = vec![false; ops.len()];
        for &out in &outputs {
            mark.iter_mut().for_each(|b| *b = false);
            mark[out as usize] = true;
            for i in (0..=out as usize).rev() {
                if mark[i] {
                    let (args, k) = ops[i].args();
                    for &a in &args[..k] {
                        mark[a as usize] = true;
                    }
                }
            }
            ancestors.push((0..=out).filter(|&i| mark[i as usize]).collect());
        }

        let mut trig_twin = vec![u32::MAX; ops.len()];
        for i in 0..ops.len() {
            if let Op::Sin(a) = ops[i] {
                let cos = (0..ops.len()).find(|&j| matches!(ops[j], Op::Cos(b) if b == a) && trig_twin[j] == u32::MAX);
                if let Some(j) = cos {
                    trig_twin[i] = j as u32;
                    trig_twin[j] = i as u32;
                }
            }
        }
        Ok(Tape { ops, outputs, n, m, p, n_params, deps, words, ancestors, trig_twin, dependents: OnceLock::new() })
    }

    /// Build from the wire format (parallel arrays, see [`OPCODES`]).
    pub fn from_codes(
        codes: &[u8],
        a: &[u32],
        b: &[u32],
        c: &[f64],
        outputs: Vec<u32>,
        n: usize,
        m: usize,
        p: usize,
        n_params: usize,
    ) -> Result<Tape, TapeError> {
        let len = codes.len();
        if a.len() != len || b.len() != len || c.len() != len {
            return Err(TapeError::LengthMismatch);
        }
        let mut ops = Vec::with_capacity(len);
        for i in 0..len {
            match Op::from_code(codes[i], a[i], b[i], c[i]) {
                Some(op) => ops.push(op),
                // a known code whose constant its op cannot carry (powi's integer exponent, ...)
                None if OPCODES.iter().any(|o| o.1 == codes[i]) => {
                    return Err(TapeError::BadExponent { op: i, value: c[i] })
                }
                None => return Err(TapeError::UnknownOpcode { op: i, code: codes[i] }),
            }
        }
        Tape::new(ops, outputs, n, m, p, n_params)
    }

    pub fn ops(&self) -> &[Op] {
        &self.ops
    }
    pub fn outputs(&self) -> &[u32] {
        &self.outputs
    }
    pub fn n(&self) -> usize {
        self.n
    }
    pub fn m(&self) -> usize {
        self.m
    }
    pub fn p(&self) -> usize {
        self.p
    }
    pub fn n_params(&self) -> usize {
        self.n_params
    }
    pub fn len(&self) -> usize {
        self.ops.len()
    }
    pub fn is_empty(&self) -> bool {
        self.ops.is_empty()
    }
    /// The `Cos(a)` of a `Sin(a)` op (or the `Sin(a)` of a `Cos(a)`) on the same operand, if the
    /// tape has both.
    pub fn trig_twin(&self, op: usize) -> Option<usize> {
        self.trig_twin.get(op).filter(|&&j| j != u32::MAX).map(|&j| j as usize)
    }
    /// Ops that output `i` is computed from, ascending.
    pub fn ancestors(&self, i: usize) -> &[u32] {
        &self.ancestors[i]
    }
    /// Does op `op` depend on state coordinate `j`?
    #[inline]
    pub fn depends_on_x(&self, op: usize, j: usize) -> bool {
        self.bit(op, j)
    }
    /// Does op `op` depend on disturbance input `k`?
    #[inline]
    pub fn depends_on_w(&self, op: usize, k: usize) -> bool {
        self.bit(op, self.n + k)
    }
    #[inline]
    /// The ops that depend on variable `j` (`x_0..x_{n-1}, u_0..u_{m-1}, w_0..w_{p-1}`) and feed
    /// an output, ascending: a derivative along `j` is zero everywhere else.
    pub fn dependents(&self, j: usize) -> &[u32] {
        &self.dependents.get_or_init(|| self.build_dependents())[j]
    }

    fn build_dependents(&self) -> Vec<Vec<u32>> {
        let (n, m) = (self.n, self.m);
        let vars = n + m + self.p;
        let (deps, words) = dependency_bits(&self.ops, vars, |op| match *op {
            Op::X(j) => Some(j as usize),
            Op::U(j) => Some(n + j as usize),
            Op::W(j) => Some(n + m + j as usize),
            _ => None,
        });
        let mut feeds = vec![false; self.ops.len()];
        for anc in &self.ancestors {
            anc.iter().for_each(|&i| feeds[i as usize] = true);
        }
        (0..vars)
            .map(|s| {
                (0..self.ops.len() as u32)
                    .filter(|&i| feeds[i as usize] && deps[i as usize * words + s / 64] >> (s % 64) & 1 == 1)
                    .collect()
            })
            .collect()
    }

    fn bit(&self, op: usize, s: usize) -> bool {
        self.deps[op * self.words + s / 64] >> (s % 64) & 1 == 1
    }

    /// Value of op `i` from the values of earlier ops in `v`.
    ///
    /// # Safety
    /// `i < self.len()`, `v.len() >= i`, and `x`, `u`, `w`, `params` at least `n`, `m`, `p`,
    /// `n_params` long: then every index below is in bounds, because `Tape::new` checked that
    /// operands precede their op and leaf indices are below those lengths.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn op_value<V: TapeValue>(&self, i: usize, v: &[V], x: &[V], u: &[V], w: &[V], t: V, params: &[f64]) -> V {
        use Op::*;
        let g = |k: u32| *v.get_unchecked(k as usize);
        crate::ops::eval_with(*self.ops.get_unchecked(i), g, |leaf| match leaf {
            Const(c) => V::constant(c),
            Param(j) => V::constant(*params.get_unchecked(j as usize)),
            X(j) => *x.get_unchecked(j as usize),
            U(j) => *u.get_unchecked(j as usize),
            W(j) => *w.get_unchecked(j as usize),
            T => t,
            _ => std::hint::unreachable_unchecked(),
        })
    }

    #[inline(always)]
    fn check_lengths<V>(&self, x: &[V], u: &[V], w: &[V], params: &[f64], v: &[V]) {
        assert!(
            x.len() >= self.n && u.len() >= self.m && w.len() >= self.p && params.len() >= self.n_params
                && v.len() >= self.ops.len(),
            "tape evaluated with arrays shorter than n, m, p, n_params or the tape"
        );
    }

    /// One sweep over the whole tape into `v` (length `self.len()`); outputs are `v[outputs[i]]`.
    #[inline(always)]
    pub fn eval<V: TapeValue>(&self, x: &[V], u: &[V], w: &[V], t: V, params: &[f64], v: &mut [V]) {
        self.check_lengths(x, u, w, params, v);
        for i in 0..self.ops.len() {
            // SAFETY: lengths checked above; i < len.
            let val = unsafe { self.op_value(i, v, x, u, w, t, params) };
            unsafe { *v.get_unchecked_mut(i) = val };
        }
    }

    /// A validated ascending list of this tape's ops, for [`Tape::eval_subset`].
    pub fn op_list(&self, ops: Vec<u32>) -> Option<OpList> {
        let ok = ops.windows(2).all(|p| p[0] < p[1]) && ops.last().is_none_or(|&o| (o as usize) < self.ops.len());
        ok.then_some(OpList { ops, tape_len: self.ops.len() })
    }

    /// Sweep only the listed ops, leaving the rest of `v` as it is: the embedding sweeps just the
    /// ops whose box value something reads.
    #[inline(always)]
    pub fn eval_subset<V: TapeValue>(&self, list: &OpList, x: &[V], u: &[V], w: &[V], t: V, params: &[f64], v: &mut [V]) {
        self.check_lengths(x, u, w, params, v);
        assert_eq!(list.tape_len, self.ops.len(), "op list of another tape");
        for &i in &list.ops {
            // SAFETY: lengths checked above; i < len by construction of the list.
            let val = unsafe { self.op_value(i as usize, v, x, u, w, t, params) };
            unsafe { *v.get_unchecked_mut(i as usize) = val };
        }
    }

    /// The sweep of the listed ops (every op with `None`) as a [`Sweep`].
    pub fn sweep(&self, list: Option<&OpList>) -> Sweep {
        let all: Vec<u32>;
        let ops: &[u32] = match list {
            Some(l) => {
                assert_eq!(l.tape_len, self.ops.len(), "op list of another tape");
                &l.ops
            }
            None => {
                all = (0..self.ops.len() as u32).collect();
                &all
            }
        };
        let listed = |i: u32| ops.binary_search(&i).is_ok();
        // ops whose value depends on the inputs, constants and parameters only
        let mut input_only = vec![false; self.ops.len()];
        for (i, op) in self.ops.iter().enumerate() {
            input_only[i] = match op {
                Op::U(_) | Op::Const(_) | Op::Param(_) => true,
                Op::X(_) | Op::W(_) | Op::T => false,
                _ => {
                    let (args, k) = op.args();
                    args[..k].iter().all(|&a| input_only[a as usize])
                }
            };
        }
        let mut sw = Sweep {
            fixed: vec![], x: vec![], u: vec![], w: vec![], t: vec![], input_ops: vec![], ops: vec![], tape_len: self.ops.len(),
        };
        for &i in ops {
            let dst = if input_only[i as usize] { &mut sw.input_ops } else { &mut sw.ops };
            match self.ops[i as usize] {
                Op::Const(_) | Op::Param(_) => sw.fixed.push(i),
                Op::X(j) => sw.x.push((i, j)),
                Op::U(j) => sw.u.push((i, j)),
                Op::W(j) => sw.w.push((i, j)),
                Op::T => sw.t.push(i),
                Op::Sin(_) | Op::Cos(_) => {
                    let twin = self.trig_twin[i as usize];
                    if twin == u32::MAX || !listed(twin) {
                        dst.push((i, u32::MAX));
                    } else if twin > i {
                        dst.push((i, twin));
                    } // else: written with its twin
                }
                _ => dst.push((i, u32::MAX)),
            }
        }
        sw
    }

    /// Write the constants and parameters of `sweep` into `v` (once per workspace).
    pub fn init_sweep(&self, sweep: &Sweep, params: &[f64], v: &mut [Interval]) {
        assert_eq!(sweep.tape_len, self.ops.len(), "sweep of another tape");
        for &i in &sweep.fixed {
            v[i as usize] = match self.ops[i as usize] {
                Op::Const(c) => Interval::point(c),
                Op::Param(j) => Interval::point(params[j as usize]),
                _ => unreachable!("only constants and parameters are fixed"),
            };
        }
    }

    /// [`Tape::eval_subset`] of the sweep's ops on intervals, bit for bit, on the box `[lo, hi]`
    /// given by its ends (either order, as [`Interval::hull_of`]; the leaves `X(j)` take the hull
    /// directly), with `v` holding the constants and parameters [`Tape::init_sweep`] wrote. With
    /// `same_inputs`, `u` is the `u` of the previous call on this `v`, and the ops computed from
    /// inputs only are left as they are. `x` (any contents, length at least n) is only there for
    /// the ops' leaf arm, which a sweep never takes.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub fn eval_sweep(
        &self,
        sweep: &Sweep,
        lo: &[f64],
        hi: &[f64],
        x: &[Interval],
        u: &[Interval],
        w: &[Interval],
        t: Interval,
        params: &[f64],
        v: &mut [Interval],
        same_inputs: bool,
    ) {
        self.check_lengths(x, u, w, params, v);
        assert!(lo.len() >= self.n && hi.len() >= self.n, "box ends shorter than n");
        assert_eq!(sweep.tape_len, self.ops.len(), "sweep of another tape");
        // SAFETY (all unchecked indexing below): the sweep's ops and leaf indices were taken from
        // this tape (checked by `Tape::new` against n, m, p and the tape length), and the lengths
        // were checked above.
        unsafe {
            if !same_inputs {
                for &(i, j) in &sweep.u {
                    *v.get_unchecked_mut(i as usize) = *u.get_unchecked(j as usize);
                }
                self.sweep_ops(&sweep.input_ops, x, u, w, t, params, v);
            }
            for &(i, j) in &sweep.x {
                let (a, b) = (*lo.get_unchecked(j as usize), *hi.get_unchecked(j as usize));
                *v.get_unchecked_mut(i as usize) = Interval::hull_of(a, b);
            }
            for &(i, j) in &sweep.w {
                *v.get_unchecked_mut(i as usize) = *w.get_unchecked(j as usize);
            }
            for &i in &sweep.t {
                *v.get_unchecked_mut(i as usize) = t;
            }
            self.sweep_ops(&sweep.ops, x, u, w, t, params, v);
        }
    }

    /// # Safety
    /// As [`Tape::op_value`] for every op of `ops` (taken from this tape by [`Tape::sweep`]).
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn sweep_ops(&self, ops: &[(u32, u32)], x: &[Interval], u: &[Interval], w: &[Interval], t: Interval, params: &[f64], v: &mut [Interval]) {
        for &(i, twin) in ops {
            if twin == u32::MAX {
                let val = self.op_value(i as usize, v, x, u, w, t, params);
                *v.get_unchecked_mut(i as usize) = val;
            } else {
                let (a, is_sin) = match *self.ops.get_unchecked(i as usize) {
                    Op::Sin(a) => (a, true),
                    Op::Cos(a) => (a, false),
                    _ => unreachable!("trig twins are sin / cos ops"),
                };
                let (sn, cs) = v.get_unchecked(a as usize).sin_cos();
                let (si, ci) = if is_sin { (i, twin) } else { (twin, i) };
                *v.get_unchecked_mut(si as usize) = sn;
                *v.get_unchecked_mut(ci as usize) = cs;
            }
        }
    }

    crate::simd::multiversion! {
        /// [`Tape::eval`] (or [`Tape::eval_subset`] with `list`) on intervals for `lanes` problems in
        /// lock-step. Arrays are op-major, ends apart: `x_lo[j * lanes + l]` is the lower end of `x_j`
        /// in problem `l`; `u` and `w` are intervals `[j * lanes + l]`; `v_lo`, `v_hi` hold
        /// `self.len() * lanes` ends; a leaf `X(j)` takes the hull of `x_lo`, `x_hi` lane by lane
        /// (the ends of an RK4 stage state, either order). Every op is dispatched once for all lanes, its loop over the lanes
        /// vectorizes ([`crate::interval`]'s row ops), and each lane gets exactly the single sweep's
        /// bits.
        pub fn eval_lanes(
            &self,
            list: Option<&OpList>,
            lanes: usize,
            x: (&[f64], &[f64]),
            u: &[Interval],
            w: &[Interval],
            t: f64,
            params: &[f64],
            v: (&mut [f64], &mut [f64]),
        ) => eval_lanes_inline, eval_lanes_avx2, eval_lanes_avx512
    }

    /// [`Tape::eval_lanes`] inlined into its caller (which picks the instruction set).
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn eval_lanes_inline(
        &self,
        list: Option<&OpList>,
        lanes: usize,
        x: (&[f64], &[f64]),
        u: &[Interval],
        w: &[Interval],
        t: f64,
        params: &[f64],
        v: (&mut [f64], &mut [f64]),
    ) {
        use crate::interval::rows::{self, Row, RowMut};
        let l = lanes;
        let len = self.ops.len();
        let (v_lo, v_hi) = v;
        assert!(
            x.0.len() >= self.n * l && x.1.len() >= self.n * l && u.len() >= self.m * l && w.len() >= self.p * l
                && params.len() >= self.n_params && v_lo.len() >= len * l && v_hi.len() >= len * l,
            "lane sweep with arrays shorter than (n, m, p, tape) x lanes or n_params"
        );
        if let Some(list) = list {
            assert_eq!(list.tape_len, len, "op list of another tape");
        }
        let count = list.map_or(len, |list| list.ops.len());
        for q in 0..count {
            let i = list.map_or(q, |list| list.ops[q] as usize);
            let (done_lo, rest_lo) = v_lo.split_at_mut(i * l);
            let (done_hi, rest_hi) = v_hi.split_at_mut(i * l);
            let (cur_lo, after_lo) = rest_lo.split_at_mut(l);
            let (cur_hi, after_hi) = rest_hi.split_at_mut(l);
            let out = RowMut { lo: cur_lo, hi: cur_hi };
            // operands precede their op (checked by `Tape::new`), so they lie in `done`
            let row = |k: u32| {
                let r = k as usize * l..k as usize * l + l;
                Row { lo: &done_lo[r.clone()], hi: &done_hi[r] }
            };
            let fill = |out: RowMut, c: Interval| {
                out.lo.fill(c.lo);
                out.hi.fill(c.hi);
            };
            let copy = |out: RowMut, src: &[Interval], j: u32| {
                for (s, b) in src[j as usize * l..j as usize * l + l].iter().enumerate() {
                    out.lo[s] = b.lo;
                    out.hi[s] = b.hi;
                }
            };
            use Op::*;
            match self.ops[i] {
                Const(c) => fill(out, Interval::point(c)),
                Param(j) => fill(out, Interval::point(params[j as usize])),
                X(j) => {
                    let r = j as usize * l..j as usize * l + l;
                    rows::hull(&x.0[r.clone()], &x.1[r], out);
                }
                U(j) => copy(out, u, j),
                W(j) => copy(out, w, j),
                T => fill(out, Interval::point(t)),
                Add(a, b) => rows::add(row(a), row(b), out),
                Sub(a, b) => rows::sub(row(a), row(b), out),
                Mul(a, b) => rows::mul(row(a), row(b), out),
                Min(a, b) => rows::min(row(a), row(b), out),
                Max(a, b) => rows::max(row(a), row(b), out),
                Neg(a) => rows::neg(row(a), out),
                Sin(a) | Cos(a) => {
                    let twin = self.trig_twin[i];
                    let swept = twin != u32::MAX && list.is_none_or(|list| list.ops.binary_search(&twin).is_ok());
                    let is_sin = matches!(self.ops[i], Sin(_));
                    match (swept, (twin as usize) > i) {
                        // the earlier of a pair writes both rows from the same reductions
                        (true, true) => {
                            let r = (twin as usize - i - 1) * l..(twin as usize - i) * l;
                            let other = RowMut { lo: &mut after_lo[r.clone()], hi: &mut after_hi[r] };
                            let (sin, cos) = if is_sin { (out, other) } else { (other, out) };
                            rows::sin_cos(row(a), Some(sin), Some(cos))
                        }
                        (true, false) => {} // written with its twin
                        _ if is_sin => rows::sin_cos(row(a), Some(out), None),
                        _ => rows::sin_cos(row(a), None, Some(out)),
                    }
                }
                // every other op: its interval rule lane by lane
                op => match op.args() {
                    ([a, b], 2) => rows::map2(row(a), row(b), out, |x, y| apply(op, x, y)),
                    ([a, _], _) => rows::map1(row(a), out, |x| apply(op, x, x)),
                },
            }
        }
    }

    /// Outputs of a point evaluation, written to `out` (length n). `v` is scratch of `self.len()`.
    pub fn eval_point_outputs(
        &self,
        x: &[f64],
        u: &[f64],
        w: &[f64],
        t: f64,
        params: &[f64],
        v: &mut [f64],
        out: &mut [f64],
    ) {
        self.eval(x, u, w, t, params, v);
        for (o, &idx) in out.iter_mut().zip(&self.outputs) {
            *o = v[idx as usize];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// f(x, u, w) = [x1, -sin(x0) + u0 * w0]
    fn pendulum() -> Tape {
        use Op::*;
        let ops = vec![X(0), X(1), U(0), W(0), Sin(0), Neg(4), Mul(2, 3), Add(5, 6)];
        Tape::new(ops, vec![1, 7], 2, 1, 1, 0).unwrap()
    }

    #[test]
    fn validates() {
        use Op::*;
        assert!(matches!(
            Tape::new(vec![Add(0, 1)], vec![0], 1, 0, 0, 0),
            Err(TapeError::ForwardReference { .. })
        ));
        assert!(matches!(
            Tape::new(vec![X(3)], vec![0], 1, 0, 0, 0),
            Err(TapeError::InputOutOfRange { .. })
        ));
        assert!(matches!(
            Tape::new(vec![X(0)], vec![0, 0], 1, 0, 0, 0),
            Err(TapeError::OutputCount { .. })
        ));
        assert!(Op::from_code(99, 0, 0, 0.0).is_none());
    }

    #[test]
    fn dependencies_and_ancestors() {
        let t = pendulum();
        assert_eq!(t.ancestors(0), &[1]);
        assert_eq!(t.ancestors(1), &[0, 2, 3, 4, 5, 6, 7]);
        assert!(t.depends_on_x(7, 0) && !t.depends_on_x(7, 1) && t.depends_on_w(7, 0));
    }

    #[test]
    fn apply_agrees_with_the_sweep() {
        // every op of the table, on an operand crossing 0 and on a positive one
        let mut ops = vec![Op::X(0), Op::X(1)];
        ops.extend(Op::every_kind(0, 1));
        ops.extend(Op::every_kind(1, 0));
        let k = ops.len();
        let t = Tape::new(ops.clone(), vec![k as u32 - 1, 2], 2, 0, 0, 0).unwrap();
        let x = [Interval { lo: -0.3, hi: 0.2 }, Interval { lo: 0.5, hi: 1.5 }];
        let mut v = vec![Interval::point(0.0); k];
        t.eval(&x, &[], &[], Interval::point(0.0), &[], &mut v);
        for (i, &op) in ops.iter().enumerate().skip(2) {
            let ([a, b], n) = op.args();
            let want = apply(op, v[a as usize], v[if n == 2 { b } else { a } as usize]);
            assert_eq!(v[i], want, "op {i} {op:?}");
        }
    }

    #[test]
    fn prepared_sweep_is_the_plain_sweep() {
        use Op::*;
        // leaves of every kind, a parameter, sin / cos pairs (one with the cos first, one whose
        // twin is not listed, one of an input), ops of inputs and constants only, and ops reading
        // them
        let ops = vec![
            X(0), X(1), U(0), W(0), T, Const(2.5), Param(0), Cos(0), Sin(0), Mul(7, 8), Sin(1), Add(9, 10),
            Mul(2, 3), Sub(11, 12), Mul(5, 6), Add(13, 14), Add(15, 4), Cos(1), Sin(9), Cos(9), Add(18, 19),
            Sin(2), Cos(2), Mul(21, 22), Mul(23, 14), Add(24, 16),
        ];
        let k = ops.len();
        let t = Tape::new(ops, vec![25, 20], 2, 1, 1, 1).unwrap();
        assert_eq!(t.sweep(None).input_ops.len(), 4, "Mul(5, 6), the Sin(2) / Cos(2) pair, Mul(21, 22), Mul(23, 14)");
        let all: Vec<u32> = (0..k as u32).collect();
        let some: Vec<u32> = all.iter().copied().filter(|&i| i != 17 && i != 20 && i != 19).collect();
        let params = [0.75];
        for list in [None, Some(t.op_list(some).unwrap())] {
            let sweep = t.sweep(list.as_ref());
            let z = Interval::point(0.0);
            let mut v = vec![z; k];
            t.init_sweep(&sweep, &params, &mut v);
            for (x0, x1) in [((-0.3, 0.2), (0.5, 1.5)), ((1.0, 1.0), (-4.0, 3.0)), ((1e5, 1e5 + 2.0), (-1e-9, 0.0))] {
                let x = [Interval { lo: x0.0, hi: x0.1 }, Interval { lo: x1.0, hi: x1.1 }];
                // the sweep takes the ends, the first pair reversed (as inside an RK4 stage)
                let (lo, hi) = ([x0.1, x1.0], [x0.0, x1.1]);
                let (u, w, tt) = ([Interval { lo: 1.0, hi: 2.0 }], [Interval { lo: -0.5, hi: 0.5 }], Interval::point(0.25));
                let mut want = vec![z; k];
                match &list {
                    Some(l) => t.eval_subset(l, &x, &u, &w, tt, &params, &mut want),
                    None => t.eval(&x, &u, &w, tt, &params, &mut want),
                }
                // the inputs are those of the previous box from the second box on
                t.eval_sweep(&sweep, &lo, &hi, &x, &u, &w, tt, &params, &mut v, x0.0 != -0.3);
                let bits = |v: &[Interval]| v.iter().map(|i| (i.lo.to_bits(), i.hi.to_bits())).collect::<Vec<_>>();
                assert_eq!(bits(&v), bits(&want), "list {list:?}, x {x:?}");
                // and new inputs are taken up
                let u2 = [Interval { lo: -3.0, hi: 0.5 }];
                t.eval_sweep(&sweep, &lo, &hi, &x, &u2, &w, tt, &params, &mut v, false);
                match &list {
                    Some(l) => t.eval_subset(l, &x, &u2, &w, tt, &params, &mut want),
                    None => t.eval(&x, &u2, &w, tt, &params, &mut want),
                }
                assert_eq!(bits(&v), bits(&want), "new inputs, list {list:?}, x {x:?}");
                t.eval_sweep(&sweep, &lo, &hi, &x, &u, &w, tt, &params, &mut v, false);
            }
        }
    }

    #[test]
    fn point_and_interval_agree() {
        let t = pendulum();
        let mut v = vec![0.0; t.len()];
        let mut out = [0.0; 2];
        t.eval_point_outputs(&[0.3, 0.7], &[2.0], &[0.5], 0.0, &[], &mut v, &mut out);
        assert_eq!(out, [0.7, -(0.3f64.sin()) + 1.0]);
        let p = |x: f64| Interval::point(x);
        let mut vi = vec![p(0.0); t.len()];
        t.eval(&[p(0.3), p(0.7)], &[p(2.0)], &[p(0.5)], p(0.0), &[], &mut vi);
        let r = vi[7];
        assert!(r.lo <= out[1] && out[1] <= r.hi && r.width() < 1e-14);
    }
}
