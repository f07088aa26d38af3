//! Face programs (Theorem 5's per-face re-evaluation) and their groups.
//!
//! A face of the box differs from the box in one coordinate, so only the ops on a path from that
//! coordinate (or from a disturbance whose bounds change on the face) to the output need
//! re-evaluation. A [`FaceProgram`] is that op list with operands resolved to earlier
//! instructions or to the box sweep; both faces run in one pass ([`FacePair`]). Programs of the
//! same pattern (the cells of a chain or a network) run as a [`FaceGroup`], instruction by
//! instruction across members, and on single ends when the pattern is endpoint-separable. Every
//! path is bit for bit [`super::reference`] (tested in `embed`).

use crate::interval::Interval;
pub use crate::ops::FacePair;
use crate::ops::{apply, TapeValue};
use crate::tape::{Op, Tape};

/// Where a face-program operand comes from.
const LOCAL: u32 = 1 << 31;

/// The ops of one face list (those on a path from the pinned coordinate, or from a disturbance
/// whose bounds change on the face, to the output), with operands resolved either to an earlier
/// instruction of the program (`LOCAL | slot`) or to the box sweep (an op index). Both faces of
/// the coordinate are evaluated in one pass: one dispatch per op, no save / restore of the sweep.
#[derive(Clone, Debug)]
pub struct FaceProgram {
    instrs: Vec<(Op, u32, u32)>,
    tape_len: usize,
}

impl FaceProgram {
    /// The face program of the ascending op list `ops`, which must end with the output it serves.
    pub fn new(tape: &Tape, ops: &[u32]) -> FaceProgram {
        let mut slot = vec![u32::MAX; tape.len()];
        let mut instrs = Vec::with_capacity(ops.len());
        for (k, &o) in ops.iter().enumerate() {
            let op = tape.ops()[o as usize];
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
        FaceProgram { instrs, tape_len: tape.len() }
    }

    /// Run a face program on the lower and upper face together: leaves `X` take `pin`, leaves
    /// `W(k)` take `w_face[k]` (per face), other operands the box sweep `v`. Returns the value of
    /// the last instruction on each face. The scratch vector is resized as needed.
    pub fn eval_pair(
        &self,
        v: &[Interval],
        pin: (Interval, Interval),
        w_face: (&[Interval], &[Interval]),
        scratch: &mut Vec<FacePair>,
    ) -> (Interval, Interval) {
        let len = self.instrs.len();
        let z = Interval::point(0.0);
        scratch.resize(len, FacePair(z, z));
        assert!(v.len() >= self.tape_len, "box sweep shorter than the tape");
        let fetch = |src: u32, f: &[FacePair]| -> FacePair {
            if src & LOCAL != 0 {
                f[(src & !LOCAL) as usize]
            } else {
                let b = v[src as usize];
                FacePair(b, b)
            }
        };
        for k in 0..len {
            let (op, a, b) = self.instrs[k];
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

    /// [`FaceProgram::eval_pair`] for `lanes` problems in lock-step: `v`, `w_face` op-major as in
    /// [`Tape::eval_lanes`], `pin` the lower and upper ends of the pinned coordinate per lane.
    /// Writes the lower end on the lower face and the upper end on the upper face per lane.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub fn eval_pair_lanes(
        &self,
        lanes: usize,
        v: (&[f64], &[f64]),
        pin: (&[f64], &[f64]),
        w_face: (&[Interval], &[Interval]),
        scratch: &mut Vec<FacePair>,
        out_lo: &mut [f64],
        out_hi: &mut [f64],
    ) {
        let l = lanes;
        let len = self.instrs.len();
        let z = Interval::point(0.0);
        scratch.resize(len * l, FacePair(z, z));
        assert!(v.0.len() >= self.tape_len * l && v.1.len() >= self.tape_len * l, "box sweep shorter than the tape x lanes");
        assert!(pin.0.len() >= l && pin.1.len() >= l && out_lo.len() >= l && out_hi.len() >= l);
        enum Src<'a> {
            Local(&'a [FacePair]),
            Box(&'a [f64], &'a [f64]),
        }
        for k in 0..len {
            let (op, a, b) = self.instrs[k];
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
                        _ if op.args().1 > 0 => (3, op.code() as u64),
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

