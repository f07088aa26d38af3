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
use std::fmt;

/// One SSA instruction. Operand fields are indices of earlier ops.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Op {
    Const(f64),
    Param(u32),
    X(u32),
    U(u32),
    W(u32),
    T,
    Add(u32, u32),
    Sub(u32, u32),
    Mul(u32, u32),
    Div(u32, u32),
    Min(u32, u32),
    Max(u32, u32),
    Neg(u32),
    Sqr(u32),
    PowI(u32, i32),
    PowF(u32, f64),
    Sqrt(u32),
    Exp(u32),
    Log(u32),
    Sin(u32),
    Cos(u32),
    Tan(u32),
    Atan(u32),
    Tanh(u32),
    Abs(u32),
}

/// Op names and their numeric codes, the wire format between the Python tracer and the tape.
/// `(name, code, arity)`; arity 0 ops read `a` as an index (`x`, `u`, `w`, `param`) or `c` as a
/// value (`const`); `powi` / `powf` read the exponent from `c`.
pub const OPCODES: &[(&str, u8, u8)] = &[
    ("const", 0, 0),
    ("param", 1, 0),
    ("x", 2, 0),
    ("u", 3, 0),
    ("w", 4, 0),
    ("t", 5, 0),
    ("add", 10, 2),
    ("sub", 11, 2),
    ("mul", 12, 2),
    ("div", 13, 2),
    ("minimum", 14, 2),
    ("maximum", 15, 2),
    ("neg", 20, 1),
    ("sqr", 21, 1),
    ("powi", 22, 1),
    ("powf", 23, 1),
    ("sqrt", 24, 1),
    ("exp", 25, 1),
    ("log", 26, 1),
    ("sin", 27, 1),
    ("cos", 28, 1),
    ("tan", 29, 1),
    ("atan", 30, 1),
    ("tanh", 31, 1),
    ("abs", 32, 1),
];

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

impl Op {
    /// Decode one op from the wire format (see [`OPCODES`]).
    pub fn from_code(code: u8, a: u32, b: u32, c: f64) -> Option<Op> {
        Some(match code {
            0 => Op::Const(c),
            1 => Op::Param(a),
            2 => Op::X(a),
            3 => Op::U(a),
            4 => Op::W(a),
            5 => Op::T,
            10 => Op::Add(a, b),
            11 => Op::Sub(a, b),
            12 => Op::Mul(a, b),
            13 => Op::Div(a, b),
            14 => Op::Min(a, b),
            15 => Op::Max(a, b),
            20 => Op::Neg(a),
            21 => Op::Sqr(a),
            22 => Op::PowI(a, if c == c.trunc() && c.abs() <= i32::MAX as f64 { c as i32 } else { return None }),
            23 => Op::PowF(a, c),
            24 => Op::Sqrt(a),
            25 => Op::Exp(a),
            26 => Op::Log(a),
            27 => Op::Sin(a),
            28 => Op::Cos(a),
            29 => Op::Tan(a),
            30 => Op::Atan(a),
            31 => Op::Tanh(a),
            32 => Op::Abs(a),
            _ => return None,
        })
    }

    /// Operands that are earlier ops.
    #[inline]
    pub fn args(&self) -> ([u32; 2], usize) {
        use Op::*;
        match *self {
            Const(_) | Param(_) | X(_) | U(_) | W(_) | T => ([0, 0], 0),
            Add(a, b) | Sub(a, b) | Mul(a, b) | Div(a, b) | Min(a, b) | Max(a, b) => ([a, b], 2),
            Neg(a) | Sqr(a) | PowI(a, _) | PowF(a, _) | Sqrt(a) | Exp(a) | Log(a) | Sin(a)
            | Cos(a) | Tan(a) | Atan(a) | Tanh(a) | Abs(a) => ([a, 0], 1),
        }
    }
}

/// A number type the tape evaluates on: `f64` for points (the true system), [`Interval`] for
/// boxes (the embedding); a dual-number type for forward-mode derivatives fits here too.
pub trait TapeValue: Copy {
    fn constant(c: f64) -> Self;
    fn add(self, o: Self) -> Self;
    fn sub(self, o: Self) -> Self;
    fn mul(self, o: Self) -> Self;
    fn div(self, o: Self) -> Self;
    fn min(self, o: Self) -> Self;
    fn max(self, o: Self) -> Self;
    fn neg(self) -> Self;
    fn sqr(self) -> Self;
    fn powi(self, e: i32) -> Self;
    fn powf(self, e: f64) -> Self;
    fn sqrt(self) -> Self;
    fn exp(self) -> Self;
    fn log(self) -> Self;
    fn sin(self) -> Self;
    fn cos(self) -> Self;
    fn tan(self) -> Self;
    fn atan(self) -> Self;
    fn tanh(self) -> Self;
    fn abs(self) -> Self;
}

macro_rules! forward {
    ($ty:ty, $($name:ident => $path:path),* ; $($bin:ident => $bpath:path),*) => {
        impl TapeValue for $ty {
            #[inline(always)]
            fn constant(c: f64) -> Self { <$ty>::from(c) }
            #[inline(always)]
            fn powi(self, e: i32) -> Self { <$ty>::powi(self, e) }
            #[inline(always)]
            fn powf(self, e: f64) -> Self { <$ty>::powf(self, e) }
            $( #[inline(always)] fn $name(self) -> Self { $path(self) } )*
            $( #[inline(always)] fn $bin(self, o: Self) -> Self { $bpath(self, o) } )*
        }
    };
}

forward!(f64,
    neg => std::ops::Neg::neg, sqr => f64_sqr, sqrt => f64::sqrt, exp => f64::exp, log => f64::ln,
    sin => f64::sin, cos => f64::cos, tan => f64::tan, atan => f64::atan, tanh => f64::tanh, abs => f64::abs;
    add => std::ops::Add::add, sub => std::ops::Sub::sub, mul => std::ops::Mul::mul, div => std::ops::Div::div,
    min => f64::min, max => f64::max);

forward!(Interval,
    neg => Interval::neg, sqr => Interval::sqr, sqrt => Interval::sqrt, exp => Interval::exp, log => Interval::log,
    sin => Interval::sin, cos => Interval::cos, tan => Interval::tan, atan => Interval::atan, tanh => Interval::tanh,
    abs => Interval::abs;
    add => Interval::add, sub => Interval::sub, mul => Interval::mul, div => Interval::div,
    min => Interval::min, max => Interval::max);

#[inline(always)]
fn f64_sqr(x: f64) -> f64 {
    x * x
}

/// The values of one op on the lower and the upper face of a coordinate: evaluating a face
/// program on pairs dispatches once per op for both faces.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FacePair(pub Interval, pub Interval);

macro_rules! pairwise {
    ($($name:ident),* ; $($bin:ident),*) => {
        impl TapeValue for FacePair {
            #[inline(always)]
            fn constant(c: f64) -> Self { FacePair(Interval::point(c), Interval::point(c)) }
            #[inline(always)]
            fn powi(self, e: i32) -> Self { FacePair(self.0.powi(e), self.1.powi(e)) }
            #[inline(always)]
            fn powf(self, e: f64) -> Self { FacePair(self.0.powf(e), self.1.powf(e)) }
            $( #[inline(always)] fn $name(self) -> Self { FacePair(self.0.$name(), self.1.$name()) } )*
            $( #[inline(always)] fn $bin(self, o: Self) -> Self { FacePair(self.0.$bin(o.0), self.1.$bin(o.1)) } )*
        }
    };
}

pairwise!(neg, sqr, sqrt, exp, log, sin, cos, tan, atan, tanh, abs; add, sub, mul, div, min, max);

/// The value of a non-leaf op from its operand values (`b` is ignored by unary ops): the one place
/// that says what each op computes.
#[inline(always)]
pub fn apply<V: TapeValue>(op: Op, a: V, b: V) -> V {
    use Op::*;
    match op {
        Add(..) => a.add(b),
        Sub(..) => a.sub(b),
        Mul(..) => a.mul(b),
        Div(..) => a.div(b),
        Min(..) => a.min(b),
        Max(..) => a.max(b),
        Neg(_) => a.neg(),
        Sqr(_) => a.sqr(),
        PowI(_, e) => a.powi(e),
        PowF(_, e) => a.powf(e),
        Sqrt(_) => a.sqrt(),
        Exp(_) => a.exp(),
        Log(_) => a.log(),
        Sin(_) => a.sin(),
        Cos(_) => a.cos(),
        Tan(_) => a.tan(),
        Atan(_) => a.atan(),
        Tanh(_) => a.tanh(),
        Abs(_) => a.abs(),
        Const(_) | Param(_) | X(_) | U(_) | W(_) | T => unreachable!("leaves have no operands"),
    }
}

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

/// Where a face-program operand comes from.
const LOCAL: u32 = 1 << 31;

/// The ops of one face list (those on a path from the pinned coordinate, or from a disturbance
/// whose bounds change on the face, to the output), with operands resolved either to an earlier
/// instruction of the program (`LOCAL | slot`) or to the box sweep (an op index). Both faces of
/// the coordinate are evaluated in one pass: one dispatch per op, no save / restore of the sweep.
#[derive(Clone, Debug)]
pub struct FaceProgram {
    instrs: Vec<(Op, u32, u32)>,
}

impl FaceProgram {
    /// Ops of the box sweep this program reads.
    pub fn box_operands(&self) -> impl Iterator<Item = u32> + '_ {
        self.instrs.iter().flat_map(|&(op, a, b)| {
            let leaf = op.args().1 == 0;
            let keep = |x: u32| (x & LOCAL == 0 && !matches!(op, Op::X(_) | Op::W(_))).then_some(x);
            let (ka, kb) = if leaf { (keep(a), None) } else { (keep(a), keep(b)) };
            ka.into_iter().chain(kb)
        })
    }
    pub fn len(&self) -> usize {
        self.instrs.len()
    }
    pub fn is_empty(&self) -> bool {
        self.instrs.is_empty()
    }
}

/// A number per non-leaf op kind (operands ignored), for grouping programs by pattern.
fn op_kind(op: &Op) -> u8 {
    use Op::*;
    match op {
        Add(..) => 0,
        Sub(..) => 1,
        Mul(..) => 2,
        Div(..) => 3,
        Min(..) => 4,
        Max(..) => 5,
        Neg(_) => 6,
        Sqr(_) => 7,
        PowI(..) => 8,
        PowF(..) => 9,
        Sqrt(_) => 10,
        Exp(_) => 11,
        Log(_) => 12,
        Sin(_) => 13,
        Cos(_) => 14,
        Tan(_) => 15,
        Atan(_) => 16,
        Tanh(_) => 17,
        Abs(_) => 18,
        Const(_) | Param(_) | X(_) | U(_) | W(_) | T => 255,
    }
}

/// An operand of a [`FaceGroup`] instruction: the same earlier instruction for every member, or
/// a box-sweep op per member.
#[derive(Clone, Debug)]
enum GroupSrc {
    Local(u32),
    Box(Vec<u32>),
}

/// The face programs of several states that share one instruction pattern (same ops, same local
/// wiring; box operands and the pinned state differ per member), e.g. the cells of a chain or a
/// network. They run instruction by instruction across the members: one dispatch per
/// instruction for the whole group, and a tight loop of one op over the members.
#[derive(Clone, Debug)]
pub struct FaceGroup {
    states: Vec<u32>,
    ops: Vec<Op>,
    srcs: Vec<(GroupSrc, GroupSrc)>,
    /// When every op is endpoint-separable (+, -, neg, min, max, product with a constant) and
    /// each value is needed at one end per face, the group runs on those single ends: 2 numbers
    /// per op and member instead of 4.
    one_sided: Option<OneSided>,
}

/// A row of a one-sided group's values: per member, the needed end on the lower face and on the
/// upper face.
#[derive(Clone, Copy, Debug)]
enum Row {
    /// Rows of the scratch: the gathered box operands first, then the instructions.
    Scratch(u32),
    /// Rows of constants (a constant or parameter operand), filled when the group is built.
    Const(u32),
}

#[derive(Clone, Debug)]
struct OneSided {
    /// Per instruction: the end wanted on the lower / upper face (`true` = upper) and the rows of
    /// operands a and b.
    instrs: Vec<(bool, bool, Row, Row)>,
    /// Per gathered box operand: the members' box-sweep ops and the ends read on each face.
    gathers: Vec<(Vec<u32>, bool, bool)>,
    consts: Vec<(f64, f64)>,
}

/// Which end of each operand an op needs for one end of its result (`true` = upper), for the
/// endpoint-separable ops; `k_nonneg` is the sign class of a constant factor.
fn operand_ends(op: Op, hi: bool, const_side: u8, k_nonneg: bool) -> Option<(bool, bool)> {
    Some(match op {
        Op::Add(..) | Op::Min(..) | Op::Max(..) => (hi, hi),
        Op::Sub(..) => (hi, !hi),
        Op::Neg(_) => (!hi, !hi),
        Op::Mul(..) => {
            let o = if k_nonneg { hi } else { !hi };
            if const_side == 0 { (hi, o) } else { (o, hi) }
        }
        _ => return None,
    })
}

/// The end each instruction's value is needed at on the lower / upper face, if the program is
/// endpoint-separable with one end per value (backwards from the output: lower end on the lower
/// face, upper end on the upper face); products need a constant factor of one sign class across
/// the members. Also returns which side of each product is the constant.
fn one_sided_ends(
    ops: &[Op],
    srcs: &[(GroupSrc, GroupSrc)],
    const_value: &impl Fn(u32) -> Option<f64>,
) -> (Option<Vec<(bool, bool)>>, Vec<u8>, Vec<bool>) {
    let len = ops.len();
    let mut const_side = vec![0u8; len];
    let mut k_nonneg = vec![true; len];
    for k in 0..len {
        if let Op::Mul(..) = ops[k] {
            let class = |src: &GroupSrc| -> Option<bool> {
                let GroupSrc::Box(ix) = src else { return None };
                let signs: Option<Vec<bool>> = ix.iter().map(|&i| const_value(i).map(|c| c >= 0.0)).collect();
                let signs = signs?;
                signs.iter().all(|&c| c == signs[0]).then_some(signs[0])
            };
            match (class(&srcs[k].0), class(&srcs[k].1)) {
                (Some(c), _) => (const_side[k], k_nonneg[k]) = (0, c),
                (None, Some(c)) => (const_side[k], k_nonneg[k]) = (1, c),
                _ => return (None, const_side, k_nonneg),
            }
        }
    }
    // need[k][face]: None = not yet known
    let mut need: Vec<[Option<bool>; 2]> = vec![[None, None]; len];
    need[len - 1] = [Some(false), Some(true)];
    for k in (0..len).rev() {
        if let Op::X(_) = ops[k] {
            continue; // a pin is a point: either end is the pin
        }
        for face in 0..2 {
            let Some(e) = need[k][face] else { return (None, const_side, k_nonneg) };
            let Some((ea, eb)) = operand_ends(ops[k], e, const_side[k], k_nonneg[k]) else {
                return (None, const_side, k_nonneg);
            };
            let unary = ops[k].args().1 == 1;
            for (src, want) in [(&srcs[k].0, ea), (&srcs[k].1, eb)].into_iter().take(if unary { 1 } else { 2 }) {
                if let GroupSrc::Local(slot) = src {
                    let slot = *slot as usize;
                    if matches!(ops[slot], Op::X(_)) {
                        continue;
                    }
                    match need[slot][face] {
                        None => need[slot][face] = Some(want),
                        Some(w) if w == want => {}
                        Some(_) => return (None, const_side, k_nonneg), // both ends needed
                    }
                }
            }
        }
    }
    let ends = need.iter().map(|n| (n[0].unwrap_or(false), n[1].unwrap_or(true))).collect();
    (Some(ends), const_side, k_nonneg)
}

impl OneSided {
    fn build(
        ops: &[Op],
        srcs: &[(GroupSrc, GroupSrc)],
        const_value: &impl Fn(u32) -> Option<f64>,
        m: usize,
    ) -> Option<OneSided> {
        let (ends, const_side, k_nonneg) = one_sided_ends(ops, srcs, const_value);
        let ends = ends?;
        let mut gathers = Vec::new();
        let mut consts = Vec::new();
        let mut instrs = Vec::with_capacity(ops.len());
        for (k, &op) in ops.iter().enumerate() {
            let (el, eu) = ends[k];
            if let Op::X(_) = op {
                instrs.push((el, eu, Row::Scratch(0), Row::Scratch(0)));
                continue;
            }
            let kn = k_nonneg[k];
            let (al, bl) = operand_ends(op, el, const_side[k], kn)?;
            let (au, bu) = operand_ends(op, eu, const_side[k], kn)?;
            let mut row = |src: &GroupSrc, wl: bool, wu: bool| -> Row {
                match src {
                    GroupSrc::Local(slot) => Row::Scratch(0x8000_0000 | *slot),
                    GroupSrc::Box(ix) => {
                        let cv: Option<Vec<f64>> = ix.iter().map(|&i| const_value(i)).collect();
                        match cv {
                            Some(c) => {
                                consts.extend(c.iter().map(|&c| (c, c)));
                                Row::Const((consts.len() / m - 1) as u32)
                            }
                            None => {
                                gathers.push((ix.clone(), wl, wu));
                                Row::Scratch((gathers.len() - 1) as u32)
                            }
                        }
                    }
                }
            };
            let mut ra = row(&srcs[k].0, al, au);
            let mut rb = if op.args().1 == 2 { row(&srcs[k].1, bl, bu) } else { ra };
            if let Op::Mul(..) = op {
                if const_side[k] == 1 {
                    std::mem::swap(&mut ra, &mut rb); // the constant first
                }
            }
            instrs.push((el, eu, ra, rb));
        }
        // local rows come after the gathered ones
        let ng = gathers.len() as u32;
        for ins in &mut instrs {
            for r in [&mut ins.2, &mut ins.3] {
                if let Row::Scratch(j) = r {
                    if *j & 0x8000_0000 != 0 {
                        *j = ng + (*j & 0x7fff_ffff);
                    }
                }
            }
        }
        Some(OneSided { instrs, gathers, consts })
    }
}

impl FaceGroup {
    /// Group the programs of `states` (only pins `X` and non-leaf ops; no disturbance leaves)
    /// by pattern. Returns the groups of at least `min_size` members and the states left over.
    pub fn group(
        progs: &[FaceProgram],
        states: &[u32],
        min_size: usize,
        const_value: impl Fn(u32) -> Option<f64>,
    ) -> (Vec<FaceGroup>, Vec<u32>) {
        use std::collections::HashMap;
        type Key = Vec<(u8, u64, u32, u32)>;
        let key = |p: &FaceProgram| -> Option<Key> {
            p.instrs
                .iter()
                .map(|&(op, a, b)| {
                    let (tag, payload) = match op {
                        Op::X(_) => (0u8, 0u64),
                        Op::PowI(_, e) => (1, e as u32 as u64),
                        Op::PowF(_, e) => (2, e.to_bits()),
                        _ if op.args().1 > 0 => (3 + op_kind(&op), 0),
                        _ => return None, // other leaves (W in face mode, ...) stay per state
                    };
                    let loc = |x: u32| if x & LOCAL != 0 { x } else { u32::MAX };
                    let n = op.args().1;
                    Some((tag, payload, if n > 0 { loc(a) } else { 0 }, if n > 1 { loc(b) } else { 0 }))
                })
                .collect()
        };
        let mut order: Vec<Key> = Vec::new();
        let mut members: HashMap<Key, Vec<u32>> = HashMap::new();
        let mut rest = Vec::new();
        for &i in states {
            match key(&progs[i as usize]) {
                Some(k) => {
                    if !members.contains_key(&k) {
                        order.push(k.clone());
                    }
                    members.entry(k).or_default().push(i);
                }
                None => rest.push(i),
            }
        }
        let mut groups = Vec::new();
        for k in order {
            let ms = members.remove(&k).unwrap();
            if ms.len() < min_size {
                rest.extend(ms);
                continue;
            }
            let first = &progs[ms[0] as usize].instrs;
            let srcs: Vec<(GroupSrc, GroupSrc)> = (0..first.len())
                .map(|j| {
                    let src = |pick: fn(&(Op, u32, u32)) -> u32| {
                        let x = pick(&first[j]);
                        if x & LOCAL != 0 {
                            GroupSrc::Local(x & !LOCAL)
                        } else {
                            GroupSrc::Box(ms.iter().map(|&i| pick(&progs[i as usize].instrs[j])).collect())
                        }
                    };
                    (src(|t| t.1), src(|t| t.2))
                })
                .collect();
            let ops: Vec<Op> = first.iter().map(|t| t.0).collect();
            let one_sided = OneSided::build(&ops, &srcs, &const_value, ms.len());
            groups.push(FaceGroup { states: ms, ops, srcs, one_sided });
        }
        rest.sort_unstable();
        (groups, rest)
    }

    pub fn states(&self) -> &[u32] {
        &self.states
    }

    /// Does the group run on single ends (see `ends`)?
    pub fn is_one_sided(&self) -> bool {
        self.one_sided.is_some()
    }

    /// Run the group on the lower and upper faces of its members' states; writes the lower end
    /// of each member's output on its lower face to `dlo[state]`, the upper end on its upper face
    /// to `dhi[state]`. Bitwise equal to running each member's [`FaceProgram`].
    #[allow(clippy::too_many_arguments)]
    pub fn eval(
        &self,
        v: &[Interval],
        lo: &[f64],
        hi: &[f64],
        scratch: &mut Vec<FacePair>,
        ends_scratch: &mut Vec<(f64, f64)>,
        dlo: &mut [f64],
        dhi: &mut [f64],
    ) {
        if let Some(os) = &self.one_sided {
            return self.eval_ends(os, v, lo, hi, ends_scratch, dlo, dhi);
        }
        let m = self.states.len();
        let len = self.ops.len();
        let z = Interval::point(0.0);
        scratch.resize(len * m, FacePair(z, z));
        for k in 0..len {
            let (done, rest) = scratch.split_at_mut(k * m);
            let out = &mut rest[..m];
            let op = self.ops[k];
            if let Op::X(_) = op {
                for (o, &i) in out.iter_mut().zip(&self.states) {
                    *o = FacePair(Interval::point(lo[i as usize]), Interval::point(hi[i as usize]));
                }
                continue;
            }
            let (sa, sb) = &self.srcs[k];
            let fetch = |src: &GroupSrc, s: usize| -> FacePair {
                match src {
                    GroupSrc::Local(slot) => done[*slot as usize * m + s],
                    GroupSrc::Box(ix) => {
                        let b = v[ix[s] as usize];
                        FacePair(b, b)
                    }
                }
            };
            // one monomorphic loop per op kind
            macro_rules! each {
                ($f:expr) => {
                    for s in 0..m {
                        out[s] = $f(fetch(sa, s), fetch(sb, s));
                    }
                };
            }
            match op {
                Op::Add(..) => each!(|a: FacePair, b| a.add(b)),
                Op::Sub(..) => each!(|a: FacePair, b| a.sub(b)),
                Op::Mul(..) => each!(|a: FacePair, b| a.mul(b)),
                Op::Min(..) => each!(|a: FacePair, b| a.min(b)),
                Op::Max(..) => each!(|a: FacePair, b| a.max(b)),
                _ => each!(|a, b| apply(op, a, b)),
            }
        }
        let last = &scratch[(len - 1) * m..len * m];
        for (p, &i) in last.iter().zip(&self.states) {
            dlo[i as usize] = p.0.lo;
            dhi[i as usize] = p.1.hi;
        }
    }

    /// The one-sided run: per instruction and member the needed end on the lower face and on the
    /// upper face, one tight loop over the members per instruction.
    #[allow(clippy::too_many_arguments)]
    fn eval_ends(
        &self,
        os: &OneSided,
        v: &[Interval],
        lo: &[f64],
        hi: &[f64],
        vals: &mut Vec<(f64, f64)>,
        dlo: &mut [f64],
        dhi: &mut [f64],
    ) {
        use crate::interval::ends as e;
        let m = self.states.len();
        let len = self.ops.len();
        let ng = os.gathers.len();
        vals.resize((ng + len) * m, (0.0, 0.0));
        for (g, (ix, el, eu)) in os.gathers.iter().enumerate() {
            let end = |b: Interval, h: bool| if h { b.hi } else { b.lo };
            for (o, &i) in vals[g * m..(g + 1) * m].iter_mut().zip(ix) {
                let b = v[i as usize];
                *o = (end(b, *el), end(b, *eu));
            }
        }
        for k in 0..len {
            let (done, rest) = vals.split_at_mut((ng + k) * m);
            let out = &mut rest[..m];
            let op = self.ops[k];
            if let Op::X(_) = op {
                for (o, &i) in out.iter_mut().zip(&self.states) {
                    *o = (lo[i as usize], hi[i as usize]);
                }
                continue;
            }
            let (el, eu, ra, rb) = os.instrs[k];
            let row = |r: Row| -> &[(f64, f64)] {
                match r {
                    Row::Scratch(j) => &done[j as usize * m..(j as usize + 1) * m],
                    Row::Const(j) => &os.consts[j as usize * m..(j as usize + 1) * m],
                }
            };
            let (xa, xb) = (row(ra), row(rb));
            // one monomorphic loop per op kind; `h`: the upper end is wanted
            macro_rules! each {
                ($f:expr) => {{
                    let f = $f;
                    for ((o, a), b) in out.iter_mut().zip(xa).zip(xb) {
                        *o = (f(a.0, b.0, el), f(a.1, b.1, eu));
                    }
                }};
            }
            match op {
                Op::Add(..) => each!(|a, b, h: bool| if h { e::add_hi(a, b) } else { e::add_lo(a, b) }),
                Op::Sub(..) => each!(|a, b, h: bool| if h { e::sub_hi(a, b) } else { e::sub_lo(a, b) }),
                Op::Neg(_) => each!(|a: f64, _b, _h| -a),
                Op::Min(..) => each!(|a, b, _h| e::min(a, b)),
                Op::Max(..) => each!(|a, b, _h| e::max(a, b)),
                // the constant factor is in the row the builder put first
                Op::Mul(..) => each!(|k, o, h: bool| if h { e::mul_k_hi(k, o) } else { e::mul_k_lo(k, o) }),
                _ => unreachable!("checked when grouped"),
            }
        }
        let vals = &vals[ng * m..];
        let last = &vals[(len - 1) * m..len * m];
        for (p, &i) in last.iter().zip(&self.states) {
            dlo[i as usize] = p.0;
            dhi[i as usize] = p.1;
        }
    }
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

        let words = (n + p).div_ceil(64).max(1);
        let mut deps = vec![0u64; ops.len() * words];
        for (i, op) in ops.iter().enumerate() {
            let src = match *op {
                Op::X(j) => Some(j as usize),
                Op::W(k) => Some(n + k as usize),
                _ => None,
            };
            if let Some(s) = src {
                deps[i * words + s / 64] |= 1u64 << (s % 64);
            }
            let (args, k) = op.args();
            for &a in &args[..k] {
                for wd in 0..words {
                    deps[i * words + wd] |= deps[a as usize * words + wd];
                }
            }
        }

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
        Ok(Tape { ops, outputs, n, m, p, n_params, deps, words, ancestors, trig_twin })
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
                None if codes[i] == 22 => return Err(TapeError::BadExponent { op: i, value: c[i] }),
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
        // One match with the operand fetch inlined: the hot loop of every tube. The arms mirror
        // `apply` (a leaf check followed by `apply` costs a second dispatch, ~10% on the
        // quadrotor); `apply_agrees_with_the_sweep` keeps the two in step.
        let g = |k: u32| *v.get_unchecked(k as usize);
        match *self.ops.get_unchecked(i) {
            Const(c) => V::constant(c),
            Param(j) => V::constant(*params.get_unchecked(j as usize)),
            X(j) => *x.get_unchecked(j as usize),
            U(j) => *u.get_unchecked(j as usize),
            W(j) => *w.get_unchecked(j as usize),
            T => t,
            Add(a, b) => g(a).add(g(b)),
            Sub(a, b) => g(a).sub(g(b)),
            Mul(a, b) => g(a).mul(g(b)),
            Div(a, b) => g(a).div(g(b)),
            Min(a, b) => g(a).min(g(b)),
            Max(a, b) => g(a).max(g(b)),
            Neg(a) => g(a).neg(),
            Sqr(a) => g(a).sqr(),
            PowI(a, e) => g(a).powi(e),
            PowF(a, e) => g(a).powf(e),
            Sqrt(a) => g(a).sqrt(),
            Exp(a) => g(a).exp(),
            Log(a) => g(a).log(),
            Sin(a) => g(a).sin(),
            Cos(a) => g(a).cos(),
            Tan(a) => g(a).tan(),
            Atan(a) => g(a).atan(),
            Tanh(a) => g(a).tanh(),
            Abs(a) => g(a).abs(),
        }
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

    /// The face program of the ascending op list `ops`, which must end with the output it serves.
    pub fn face_program(&self, ops: &[u32]) -> FaceProgram {
        let mut slot = vec![u32::MAX; self.ops.len()];
        let mut instrs = Vec::with_capacity(ops.len());
        for (k, &o) in ops.iter().enumerate() {
            let op = self.ops[o as usize];
            let ([a, b], n) = op.args();
            let res = |x: u32| if slot[x as usize] != u32::MAX { LOCAL | slot[x as usize] } else { x };
            let (ra, rb) = match n {
                0 => (o, o),
                1 => (res(a), res(a)),
                _ => (res(a), res(b)),
            };
            instrs.push((op, ra, rb));
            slot[o as usize] = k as u32;
        }
        FaceProgram { instrs }
    }

    /// Run a face program on the lower and upper face together: leaves `X` take `pin`, leaves
    /// `W(k)` take `w_face[k]` (per face), other operands the box sweep `v`. Returns the value of
    /// the last instruction on each face. The scratch vector is resized as needed.
    pub fn eval_face_pair(
        &self,
        prog: &FaceProgram,
        v: &[Interval],
        pin: (Interval, Interval),
        w_face: (&[Interval], &[Interval]),
        scratch: &mut Vec<FacePair>,
    ) -> (Interval, Interval) {
        let len = prog.instrs.len();
        let z = Interval::point(0.0);
        scratch.resize(len, FacePair(z, z));
        assert!(v.len() >= self.ops.len(), "box sweep shorter than the tape");
        let fetch = |src: u32, f: &[FacePair]| -> FacePair {
            if src & LOCAL != 0 {
                f[(src & !LOCAL) as usize]
            } else {
                let b = v[src as usize];
                FacePair(b, b)
            }
        };
        for k in 0..len {
            let (op, a, b) = prog.instrs[k];
            scratch[k] = match op {
                Op::X(_) => FacePair(pin.0, pin.1),
                Op::W(j) => FacePair(w_face.0[j as usize], w_face.1[j as usize]),
                Op::Const(_) | Op::Param(_) | Op::U(_) | Op::T => FacePair(v[a as usize], v[a as usize]),
                _ => apply(op, fetch(a, scratch), fetch(b, scratch)),
            };
        }
        let last = scratch[len - 1];
        (last.0, last.1)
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
                Div(a, b) => rows::map2(row(a), row(b), out, Interval::div),
                op => rows::map1(row(op.args().0[0]), out, |a| apply(op, a, a)),
            }
        }
    }

    /// [`Tape::eval_face_pair`] for `lanes` problems in lock-step: `v`, `w_face` op-major as in
    /// [`Tape::eval_lanes`], `pin` the lower and upper ends of the pinned coordinate per lane.
    /// Writes the lower end on the lower face and the upper end on the upper face per lane.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub fn eval_face_pair_lanes(
        &self,
        prog: &FaceProgram,
        lanes: usize,
        v: (&[f64], &[f64]),
        pin: (&[f64], &[f64]),
        w_face: (&[Interval], &[Interval]),
        scratch: &mut Vec<FacePair>,
        out_lo: &mut [f64],
        out_hi: &mut [f64],
    ) {
        let l = lanes;
        let len = prog.instrs.len();
        let z = Interval::point(0.0);
        scratch.resize(len * l, FacePair(z, z));
        assert!(v.0.len() >= self.ops.len() * l && v.1.len() >= self.ops.len() * l, "box sweep shorter than the tape x lanes");
        assert!(pin.0.len() >= l && pin.1.len() >= l && out_lo.len() >= l && out_hi.len() >= l);
        enum Src<'a> {
            Local(&'a [FacePair]),
            Box(&'a [f64], &'a [f64]),
        }
        for k in 0..len {
            let (op, a, b) = prog.instrs[k];
            let (done, rest) = scratch.split_at_mut(k * l);
            let out = &mut rest[..l];
            let box_row = |s: u32| (&v.0[s as usize * l..s as usize * l + l], &v.1[s as usize * l..s as usize * l + l]);
            let src = |s: u32| -> Src {
                if s & LOCAL != 0 {
                    let q = (s & !LOCAL) as usize;
                    Src::Local(&done[q * l..q * l + l])
                } else {
                    let (lo, hi) = box_row(s);
                    Src::Box(lo, hi)
                }
            };
            match op {
                Op::X(_) => {
                    for (o, (&p, &q)) in out.iter_mut().zip(pin.0.iter().zip(pin.1)) {
                        *o = FacePair(Interval::point(p), Interval::point(q));
                    }
                }
                Op::W(j) => {
                    let r = j as usize * l..j as usize * l + l;
                    for (o, (&p, &q)) in out.iter_mut().zip(w_face.0[r.clone()].iter().zip(&w_face.1[r])) {
                        *o = FacePair(p, q);
                    }
                }
                Op::Const(_) | Op::Param(_) | Op::U(_) | Op::T => {
                    let (lo, hi) = box_row(a);
                    for (o, (&p, &q)) in out.iter_mut().zip(lo.iter().zip(hi)) {
                        let b = Interval { lo: p, hi: q };
                        *o = FacePair(b, b);
                    }
                }
                _ => {
                    // one loop per operand-source combination and common op kind
                    macro_rules! each {
                        ($ga:expr, $gb:expr, $f:expr) => {
                            for s in 0..l {
                                out[s] = $f($ga(s), $gb(s));
                            }
                        };
                    }
                    macro_rules! kinds {
                        ($ga:expr, $gb:expr) => {
                            match op {
                                Op::Add(..) => each!($ga, $gb, |a: FacePair, b| a.add(b)),
                                Op::Sub(..) => each!($ga, $gb, |a: FacePair, b| a.sub(b)),
                                Op::Mul(..) => each!($ga, $gb, |a: FacePair, b| a.mul(b)),
                                Op::Min(..) => each!($ga, $gb, |a: FacePair, b| a.min(b)),
                                Op::Max(..) => each!($ga, $gb, |a: FacePair, b| a.max(b)),
                                _ => each!($ga, $gb, |a, b| apply(op, a, b)),
                            }
                        };
                    }
                    let both = |lo: &[f64], hi: &[f64], s: usize| {
                        let b = Interval { lo: lo[s], hi: hi[s] };
                        FacePair(b, b)
                    };
                    match (src(a), src(b)) {
                        (Src::Local(x), Src::Local(y)) => kinds!(|s: usize| x[s], |s: usize| y[s]),
                        (Src::Local(x), Src::Box(yl, yh)) => kinds!(|s: usize| x[s], |s: usize| both(yl, yh, s)),
                        (Src::Box(xl, xh), Src::Local(y)) => kinds!(|s: usize| both(xl, xh, s), |s: usize| y[s]),
                        (Src::Box(xl, xh), Src::Box(yl, yh)) => {
                            kinds!(|s: usize| both(xl, xh, s), |s: usize| both(yl, yh, s))
                        }
                    }
                }
            }
        }
        let last = &scratch[(len - 1) * l..len * l];
        for (s, p) in last.iter().enumerate() {
            out_lo[s] = p.0.lo;
            out_hi[s] = p.1.hi;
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
        use Op::*;
        let ops = vec![
            X(0), X(1), Add(0, 1), Sub(0, 1), Mul(0, 1), Div(0, 1), Min(0, 1), Max(0, 1), Neg(0), Sqr(0),
            PowI(0, 3), PowF(1, 0.7), Sqrt(1), Exp(0), Log(1), Sin(0), Cos(0), Tan(0), Atan(0), Tanh(0), Abs(0),
        ];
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
