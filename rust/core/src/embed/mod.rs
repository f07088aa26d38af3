//! The face-based embedding vector field (Theorems 1 and 5).
//!
//! For the box `[lo, hi]` the embedding's lower component i is the lower end of the interval
//! extension of `f_i` on the lower face (`x_i` pinned to `lo_i`, the other states over the box),
//! the upper component the upper end on the upper face. Built from inclusion-monotone interval
//! primitives this is a valid decomposition (Assumption 2), tight when the primitives are.
//!
//! Disturbance bounds enter as intervals: `DisturbanceMode::Box` bounds them once over the whole
//! box (eq. 2.7, Theorem 1); `DisturbanceMode::Face` bounds them over each face (eq. 2.38,
//! Theorem 5), which is never looser because the bounds are inclusion-monotone.
//!
//! Cost: one sweep of the tape on the box, restricted to the ops whose box value is read, then per
//! state i a face program of only the ops on a path from `x_i` (or from a disturbance whose bounds
//! read `x_i`, in face mode) to `f_i`, run for the lower and the upper face in one pass. States
//! whose programs share a pattern (the cells of a chain or network) run as a [`FaceGroup`]:
//! instruction by instruction across the states; when the pattern is endpoint-separable
//! (+, -, neg, min, max, products with constants) each face computes only the one end it needs.
//! Every path gives the same bits as the definition (tested).
//!
//! [`Embedding::eval_lanes`] evaluates the same field for many problems in lock-step (the batch
//! engine), bit for bit [`Embedding::eval`] per problem. What the constructor works out (face
//! programs, groups, the pruned sweep) is a [`Plan`], shareable by embeddings of bounds of the
//! same structure ([`Embedding::with_plan`]).

use crate::bounds::Bounds;
use crate::interval::Interval;
use crate::tape::{OpList, Sweep, Tape};
pub use faces::{FaceGroup, FacePair, FaceProgram};

pub mod faces;
pub mod mixed;
pub mod reference;
use std::fmt;
use std::sync::Arc;

/// Face programs sharing a pattern run as a group from this many members on (below it the
/// per-state loop is as fast).
const MIN_GROUP: usize = 4;

/// Where disturbance bounds are evaluated (names: [`crate::names::Named`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DisturbanceMode {
    /// Over the whole box (Theorem 1, eq. 2.7).
    Box,
    /// Over each face (Theorem 5, eq. 2.38).
    Face,
}

/// What a [`DisturbanceMode`] certifies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Claim {
    /// A tube over-approximates the reachable set.
    Reach,
    /// The embedding points into the box on every face: forward invariance.
    Invariance,
}

impl DisturbanceMode {
    /// The theorem of the thesis (ch. 2) that the mode stands for, for each claim.
    pub fn theorem(self, claim: Claim) -> &'static str {
        match (self, claim) {
            (DisturbanceMode::Box, Claim::Reach) => "Theorem 1",
            (DisturbanceMode::Face, Claim::Reach) => "Theorem 5",
            (DisturbanceMode::Box, Claim::Invariance) => "Theorem 3",
            (DisturbanceMode::Face, Claim::Invariance) => "Theorem 6",
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub enum EmbedError {
    BoundsCount { expected: usize, got: usize },
    Params { expected: usize, got: usize },
    Bounds(String),
}

impl fmt::Display for EmbedError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            EmbedError::BoundsCount { expected, got } => {
                write!(f, "the model has p = {expected} disturbances but the bounds give {got}")
            }
            EmbedError::Params { expected, got } => {
                write!(f, "the model has {expected} parameters but {got} values were given")
            }
            EmbedError::Bounds(s) => write!(f, "{s}"),
        }
    }
}

impl std::error::Error for EmbedError {}

/// The embedding of one tape with one bound provider and parameter vector.
pub struct Embedding<'a> {
    tape: &'a Tape,
    bounds: &'a Bounds,
    params: &'a [f64],
    mode: DisturbanceMode,
    plan: Arc<Plan>,
}

/// What an embedding works out before its first evaluation (which ops each face changes, the
/// groups, the pruned box sweep): a function of the tape, the structure of the bounds, the
/// parameter values and the mode, so embeddings of the same four can share it
/// ([`Embedding::with_plan`]; the Python bindings keep the plans of recent calls).
#[derive(Debug)]
pub struct Plan {
    mode: DisturbanceMode,
    params: Vec<f64>,
    tape_len: usize,
    bounds: Vec<Option<Vec<crate::bounds::Coord>>>,
    /// Per state i: the program re-evaluating the ops its faces change (empty: none).
    face_progs: Vec<FaceProgram>,
    /// Per state i: disturbance components whose bounds change on the faces of i.
    face_w: Vec<Vec<u32>>,
    /// States whose faces need re-evaluation one by one (the others read the box sweep or belong
    /// to a group).
    face_states: Vec<u32>,
    /// States whose face programs share a pattern, run together (chains, networks).
    face_groups: Vec<FaceGroup>,
    /// Disturbance components given by tables (constant ones are set once per workspace).
    table_w: Vec<u32>,
    /// Whether a bound provider reads the box as intervals (tables, or bounds over faces): else
    /// [`Embedding::eval`] leaves the workspace's box unwritten.
    reads_box: bool,
    /// The box sweep: the ops whose value over the whole box is read (by an output without faces
    /// or by a face program), with everything they are computed from.
    sweep: Sweep,
    /// The box sweep's ops in the lanes, without [`Plan::lane_fixed`].
    lane_ops: OpList,
    /// Ops of the box sweep whose rows never change (constants, parameters, constant bounds):
    /// written once per lane workspace.
    lane_fixed: OpList,
}

/// Scratch memory for one thread of [`Embedding::eval_lanes`]: the arrays of [`Workspace`],
/// state-major over the lanes, and one problem's box and inputs for the bound providers.
pub struct LaneWorkspace {
    lanes: usize,
    x_lo: Vec<f64>,
    x_hi: Vec<f64>,
    w: Vec<Interval>,
    v_lo: Vec<f64>,
    v_hi: Vec<f64>,
    faces: Vec<FacePair>,
    w_lo: Vec<Interval>,
    w_hi: Vec<Interval>,
    xl: Vec<Interval>,
    ul: Vec<Interval>,
}

impl LaneWorkspace {
    pub fn lanes(&self) -> usize {
        self.lanes
    }
}

/// Scratch memory for one thread.
pub struct Workspace {
    /// The plan this workspace was made for (its constants are written into `v`), by address.
    plan: usize,
    /// The inputs of the last evaluation, if there was one (then `v` holds what they give).
    u_seen: Vec<Interval>,
    u_valid: bool,
    x: Vec<Interval>,
    w: Vec<Interval>,
    v: Vec<Interval>,
    faces: Vec<FacePair>,
    ends: Vec<(f64, f64)>,
    w_lo: Vec<Interval>,
    w_hi: Vec<Interval>,
}

/// Per state i: the ops its faces change (on a path from `x_i`, or from a disturbance whose
/// bounds read `x_i` in face mode, to `f_i`; ascending, ending with the output, or empty when
/// none), and those disturbance components.
pub(crate) fn face_lists(tape: &Tape, bounds: &Bounds, mode: DisturbanceMode) -> (Vec<Vec<u32>>, Vec<Vec<u32>>) {
    let n = tape.n();
    let mut face_ops = Vec::with_capacity(n);
    let mut face_w = Vec::with_capacity(n);
    for i in 0..n {
        let ws: Vec<u32> = match mode {
            DisturbanceMode::Box => vec![],
            DisturbanceMode::Face => (0..tape.p()).filter(|&k| bounds.depends_on_state(k, i)).map(|k| k as u32).collect(),
        };
        let ops: Vec<u32> = tape
            .ancestors(i)
            .iter()
            .copied()
            .filter(|&op| tape.depends_on_x(op as usize, i) || ws.iter().any(|&k| tape.depends_on_w(op as usize, k as usize)))
            .collect();
        face_ops.push(ops);
        face_w.push(ws);
    }
    (face_ops, face_w)
}

impl Plan {
    fn build(tape: &Tape, bounds: &Bounds, params: &[f64], mode: DisturbanceMode) -> Plan {
        let n = tape.n();
        let (face_ops, face_w) = face_lists(tape, bounds, mode);
        let face_progs: Vec<FaceProgram> = face_ops.iter().map(|ops| FaceProgram::new(tape, ops)).collect();
        // states whose faces change no bounds may share a pattern with others
        let (groupable, mut face_states): (Vec<u32>, Vec<u32>) = (0..n as u32)
            .filter(|&i| !face_ops[i as usize].is_empty())
            .partition(|&i| face_w[i as usize].is_empty());
        let const_value = |i: u32| match tape.ops()[i as usize] {
            crate::tape::Op::Const(c) => Some(c),
            crate::tape::Op::Param(j) => params.get(j as usize).copied(),
            _ => None,
        };
        let (face_groups, rest) = FaceGroup::group(&face_progs, &groupable, MIN_GROUP, const_value);
        face_states.extend(rest);
        face_states.sort_unstable();
        let mut needed = vec![false; tape.len()];
        for i in 0..n {
            if face_ops[i].is_empty() {
                needed[tape.outputs()[i] as usize] = true;
            }
            for op in face_progs[i].box_operands() {
                needed[op as usize] = true;
            }
        }
        for i in (0..tape.len()).rev() {
            if needed[i] {
                let (args, k) = tape.ops()[i].args();
                for &a in &args[..k] {
                    needed[a as usize] = true;
                }
            }
        }
        let list: Vec<u32> = (0..tape.len() as u32).filter(|&i| needed[i as usize]).collect();
        let table_w: Vec<u32> = (0..tape.p() as u32)
            .filter(|&k| matches!(bounds.components()[k as usize], crate::bounds::Component::Table(_)))
            .collect();
        // in the lanes, rows that never change (constants, parameters, constant bounds) are
        // written once per workspace and left out of every sweep
        let fixed = |i: u32| match tape.ops()[i as usize] {
            crate::tape::Op::Const(_) | crate::tape::Op::Param(_) => true,
            crate::tape::Op::W(k) => !table_w.contains(&k),
            _ => false,
        };
        let (lane_fixed, lane_ops): (Vec<u32>, Vec<u32>) = list.iter().partition(|&&i| fixed(i));
        let lane_ops = tape.op_list(lane_ops).expect("a subset of an ascending op list");
        let lane_fixed = tape.op_list(lane_fixed).expect("a subset of an ascending op list");
        let sweep = tape.sweep(Some(&tape.op_list(list).expect("ascending op indices of the tape")));
        let structure = bounds.structure();
        let reads_box = !table_w.is_empty() || face_states.iter().any(|&i| !face_w[i as usize].is_empty());
        Plan {
            reads_box,
            mode,
            params: params.to_vec(),
            tape_len: tape.len(),
            bounds: structure,
            face_progs,
            face_w,
            face_states,
            face_groups,
            table_w,
            sweep,
            lane_ops,
            lane_fixed,
        }
    }
}

impl<'a> Embedding<'a> {
    pub fn new(
        tape: &'a Tape,
        bounds: &'a Bounds,
        params: &'a [f64],
        mode: DisturbanceMode,
    ) -> Result<Embedding<'a>, EmbedError> {
        Self::check(tape, bounds, params)?;
        let plan = Arc::new(Plan::build(tape, bounds, params, mode));
        Ok(Embedding { tape, bounds, params, mode, plan })
    }

    /// [`Embedding::new`] with the plan of an earlier embedding, if it was made for this mode,
    /// these parameter values and bounds of this structure (constant and table components in the
    /// same places, tables over the same coordinates) on a tape of this size; `None` otherwise.
    /// A plan belongs to one tape: the caller keeps plans per tape.
    pub fn with_plan(
        tape: &'a Tape,
        bounds: &'a Bounds,
        params: &'a [f64],
        mode: DisturbanceMode,
        plan: Arc<Plan>,
    ) -> Result<Option<Embedding<'a>>, EmbedError> {
        Self::check(tape, bounds, params)?;
        let same = plan.mode == mode
            && plan.tape_len == tape.len()
            && plan.face_progs.len() == tape.n()
            && plan.params.len() == params.len()
            && plan.params.iter().zip(params).all(|(a, b)| a.to_bits() == b.to_bits())
            && bounds.has_structure(&plan.bounds);
        Ok(same.then_some(Embedding { tape, bounds, params, mode, plan }))
    }

    /// The plan, to build later embeddings of the same tape, bounds, parameters and mode with.
    pub fn plan(&self) -> Arc<Plan> {
        self.plan.clone()
    }

    fn check(tape: &Tape, bounds: &Bounds, params: &[f64]) -> Result<(), EmbedError> {
        if bounds.p() != tape.p() {
            return Err(EmbedError::BoundsCount { expected: tape.p(), got: bounds.p() });
        }
        if params.len() != tape.n_params() {
            return Err(EmbedError::Params { expected: tape.n_params(), got: params.len() });
        }
        bounds.check_coords(tape.n(), tape.m()).map_err(|e| EmbedError::Bounds(e.to_string()))?;
        Ok(())
    }

    pub fn tape(&self) -> &Tape {
        self.tape
    }
    pub fn bounds(&self) -> &Bounds {
        self.bounds
    }
    pub fn params(&self) -> &[f64] {
        self.params
    }
    pub fn mode(&self) -> DisturbanceMode {
        self.mode
    }

    pub fn workspace(&self) -> Workspace {
        let z = Interval::point(0.0);
        let mut ws = Workspace {
            plan: Arc::as_ptr(&self.plan) as usize,
            u_seen: Vec::new(),
            u_valid: false,
            x: vec![z; self.tape.n()],
            // constant bounds do not depend on the box: set them once here
            w: self
                .bounds
                .components()
                .iter()
                .map(|c| match c {
                    crate::bounds::Component::Constant(b) => *b,
                    crate::bounds::Component::Table(_) => z,
                })
                .collect(),
            v: vec![z; self.tape.len()],
            faces: Vec::new(),
            ends: Vec::new(),
            w_lo: vec![z; self.tape.p()],
            w_hi: vec![z; self.tape.p()],
        };
        self.tape.init_sweep(&self.plan.sweep, self.params, &mut ws.v);
        ws
    }

    /// The embedding vector field at the box `[lo, hi]` with input intervals `u` at time `t`.
    /// A coordinate with `lo > hi` (possible inside an integrator stage) is read as its hull.
    /// Inlined into its caller, so the integrator's build for this CPU (see [`crate::simd`])
    /// compiles it too.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub fn eval(
        &self,
        lo: &[f64],
        hi: &[f64],
        u: &[Interval],
        t: f64,
        ws: &mut Workspace,
        dlo: &mut [f64],
        dhi: &mut [f64],
    ) {
        let tape = self.tape;
        let n = tape.n();
        assert!(lo.len() == n && hi.len() == n && dlo.len() == n && dhi.len() == n, "embedding evaluated on arrays not of length n");
        // the box as intervals only for the bound providers that read it; the sweep takes the
        // ends directly
        if self.plan.reads_box {
            for ((x, &a), &b) in ws.x.iter_mut().zip(lo).zip(hi) {
                *x = Interval::hull_of(a, b);
            }
        }
        for &k in &self.plan.table_w {
            ws.w[k as usize] = self.bounds.eval(k as usize, &ws.x, u);
        }
        assert_eq!(ws.plan, Arc::as_ptr(&self.plan) as usize, "workspace of another embedding's plan");
        // the stages of an integrator step share their inputs: what is computed from inputs only
        // is left from the previous call then
        let same = ws.u_valid
            && ws.u_seen.len() == u.len()
            && ws.u_seen.iter().zip(u).all(|(a, b)| a.lo.to_bits() == b.lo.to_bits() && a.hi.to_bits() == b.hi.to_bits());
        if !same {
            ws.u_seen.clear();
            ws.u_seen.extend_from_slice(u);
            ws.u_valid = true;
        }
        tape.eval_sweep(&self.plan.sweep, lo, hi, &ws.x, u, &ws.w, Interval::point(t), self.params, &mut ws.v, same);
        // (states with faces are overwritten below)
        assert!(ws.v.len() >= tape.len(), "workspace shorter than the tape");
        for (k, &o) in tape.outputs().iter().enumerate() {
            // SAFETY: outputs are ops of the tape (checked by `Tape::new`), v is as long, and
            // there are n outputs (the lengths asserted above)
            unsafe {
                let o = *ws.v.get_unchecked(o as usize);
                *dlo.get_unchecked_mut(k) = o.lo;
                *dhi.get_unchecked_mut(k) = o.hi;
            }
        }
        for &i in &self.plan.face_states {
            let i = i as usize;
            let face_w = &self.plan.face_w[i];
            if !face_w.is_empty() {
                // bounds over the two faces of x_i, for the components that read x_i
                ws.w_lo.copy_from_slice(&ws.w);
                ws.w_hi.copy_from_slice(&ws.w);
                let whole = ws.x[i];
                for (pin, dst) in [(lo[i], &mut ws.w_lo), (hi[i], &mut ws.w_hi)] {
                    ws.x[i] = Interval::point(pin);
                    for &k in face_w {
                        dst[k as usize] = self.bounds.eval(k as usize, &ws.x, u);
                    }
                }
                ws.x[i] = whole;
            }
            let (wl, wh): (&[Interval], &[Interval]) =
                if face_w.is_empty() { (&ws.w, &ws.w) } else { (&ws.w_lo, &ws.w_hi) };
            let (fl, fh) = self.plan.face_progs[i].eval_pair(
                &ws.v,
                (Interval::point(lo[i]), Interval::point(hi[i])),
                (wl, wh),
                &mut ws.faces,
            );
            dlo[i] = fl.lo;
            dhi[i] = fh.hi;
        }
        for g in &self.plan.face_groups {
            g.eval(&ws.v, lo, hi, &mut ws.faces, &mut ws.ends, dlo, dhi);
        }
    }

    /// Scratch memory for [`Embedding::eval_lanes`] on `lanes` problems.
    pub fn lane_workspace(&self, lanes: usize) -> LaneWorkspace {
        let one = self.workspace();
        let z = Interval::point(0.0);
        let (n, p) = (self.tape.n(), self.tape.p());
        let mut ws = LaneWorkspace {
            lanes,
            x_lo: vec![0.0; n * lanes],
            x_hi: vec![0.0; n * lanes],
            // constant bounds are the same in every lane: set them once here
            w: one.w.iter().flat_map(|&b| std::iter::repeat_n(b, lanes)).collect(),
            v_lo: vec![0.0; self.tape.len() * lanes],
            v_hi: vec![0.0; self.tape.len() * lanes],
            faces: Vec::new(),
            w_lo: vec![z; p * lanes],
            w_hi: vec![z; p * lanes],
            xl: vec![z; n],
            ul: vec![z; self.tape.m()],
        };
        let us = vec![z; self.tape.m() * lanes];
        let x = (&ws.x_lo[..], &ws.x_hi[..]);
        self.tape.eval_lanes(Some(&self.plan.lane_fixed), lanes, x, &us, &ws.w, 0.0, self.params, (&mut ws.v_lo, &mut ws.v_hi));
        ws
    }

    crate::simd::multiversion! {
        /// [`Embedding::eval`] for `ws.lanes` problems in lock-step (the batch engine): boxes, inputs
        /// and the field are state-major (`lo[j * lanes + l]` is `lo_j` of problem `l`; `u[j * lanes
        /// + l]`). Each lane gets exactly the bits [`Embedding::eval`] gives that problem alone.
        pub fn eval_lanes(
            &self,
            lo: &[f64],
            hi: &[f64],
            u: &[Interval],
            t: f64,
            ws: &mut LaneWorkspace,
            dlo: &mut [f64],
            dhi: &mut [f64],
        ) => eval_lanes_inline, eval_lanes_avx2, eval_lanes_avx512
    }

    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn eval_lanes_inline(
        &self,
        lo: &[f64],
        hi: &[f64],
        u: &[Interval],
        t: f64,
        ws: &mut LaneWorkspace,
        dlo: &mut [f64],
        dhi: &mut [f64],
    ) {
        let tape = self.tape;
        let (n, m, l) = (tape.n(), tape.m(), ws.lanes);
        // the box as interval rows only for the bound providers that read it; the sweep's leaves
        // take the hull of the ends directly
        if self.plan.reads_box {
            crate::interval::rows::hull(lo, hi, crate::interval::rows::RowMut { lo: &mut ws.x_lo, hi: &mut ws.x_hi });
        }
        // one problem's box and inputs, for the bound providers (which query one box)
        let gather = |ws: &mut LaneWorkspace, s: usize| {
            for j in 0..n {
                ws.xl[j] = Interval { lo: ws.x_lo[j * l + s], hi: ws.x_hi[j * l + s] };
            }
            for j in 0..m {
                ws.ul[j] = u[j * l + s];
            }
        };
        if !self.plan.table_w.is_empty() {
            for s in 0..l {
                gather(ws, s);
                for &k in &self.plan.table_w {
                    ws.w[k as usize * l + s] = self.bounds.eval(k as usize, &ws.xl, &ws.ul);
                }
            }
        }
        tape.eval_lanes_inline(Some(&self.plan.lane_ops), l, (lo, hi), u, &ws.w, t, self.params, (&mut ws.v_lo, &mut ws.v_hi));
        for (i, &o) in tape.outputs().iter().enumerate() {
            // states with faces are overwritten below
            let r = o as usize * l..o as usize * l + l;
            dlo[i * l..i * l + l].copy_from_slice(&ws.v_lo[r.clone()]);
            dhi[i * l..i * l + l].copy_from_slice(&ws.v_hi[r]);
        }
        // groups are a single-problem device; in lanes every face program runs lane by lane
        let grouped = self.plan.face_groups.iter().flat_map(|g| g.states().iter());
        for &i in self.plan.face_states.iter().chain(grouped) {
            let i = i as usize;
            let face_w = &self.plan.face_w[i];
            let r = i * l..i * l + l;
            if !face_w.is_empty() {
                ws.w_lo.copy_from_slice(&ws.w);
                ws.w_hi.copy_from_slice(&ws.w);
                for s in 0..l {
                    gather(ws, s);
                    for lower in [true, false] {
                        ws.xl[i] = Interval::point(if lower { lo[i * l + s] } else { hi[i * l + s] });
                        for &k in face_w {
                            let b = self.bounds.eval(k as usize, &ws.xl, &ws.ul);
                            let dst = if lower { &mut ws.w_lo } else { &mut ws.w_hi };
                            dst[k as usize * l + s] = b;
                        }
                    }
                }
            }
            let (wl, wh): (&[Interval], &[Interval]) =
                if face_w.is_empty() { (&ws.w, &ws.w) } else { (&ws.w_lo, &ws.w_hi) };
            self.plan.face_progs[i].eval_pair_lanes(
                l,
                (&ws.v_lo, &ws.v_hi),
                (&lo[r.clone()], &hi[r.clone()]),
                (wl, wh),
                &mut ws.faces,
                &mut dlo[r.clone()],
                &mut dhi[r],
            );
        }
    }

    /// The disturbance bounds over the whole box (for reporting and Theorem 3 checks).
    pub fn box_bounds(&self, lo: &[f64], hi: &[f64], u: &[Interval], out: &mut [Interval]) {
        let x: Vec<Interval> = lo.iter().zip(hi).map(|(&a, &b)| Interval::hull_of(a, b)).collect();
        for (k, o) in out.iter_mut().enumerate() {
            *o = self.bounds.eval(k, &x, u);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bounds::{Component, Coord, GridTable};
    use crate::tape::Op;
    use crate::tape::Op::*;

    /// Planar quadrotor eq. 3.19, x = [y, vy, z, vz, th, om], u = [u1, u2], w = [w1, w2].
    pub fn quad_tape() -> Tape {
        let ops = vec![
            X(0), X(1), X(2), X(3), X(4), X(5), // 0..5
            U(0), U(1), W(0), W(1),             // 6..9
            Sin(4), Mul(6, 10), Neg(11), Add(12, 8), // 10..13 vy'
            Cos(4), Mul(6, 14), Const(9.81), Sub(15, 16), Add(17, 9), // 14..18 vz'
        ];
        Tape::new(ops, vec![1, 13, 3, 18, 5, 7], 6, 2, 2, 0).unwrap()
    }

    #[test]
    fn quadrotor_embedding_is_the_face_extension() {
        let tape = quad_tape();
        let b = Bounds::constant(&[Interval { lo: -0.1, hi: 0.1 }, Interval { lo: -0.2, hi: 0.3 }]);
        let emb = Embedding::new(&tape, &b, &[], DisturbanceMode::Face).unwrap();
        let mut ws = emb.workspace();
        let lo = [0.0, -1.0, 0.0, -1.0, -0.1, -0.2];
        let hi = [1.0, 1.0, 1.0, 1.0, 0.1, 0.2];
        let u = [Interval::point(9.81), Interval::point(0.0)];
        let (mut dlo, mut dhi) = ([0.0; 6], [0.0; 6]);
        emb.eval(&lo, &hi, &u, 0.0, &mut ws, &mut dlo, &mut dhi);
        assert_eq!(dlo[0], -1.0);
        assert_eq!(dhi[0], 1.0);
        // vy' = -u1 sin(th) + w1 over th in [-0.1, 0.1]
        let s = 9.81 * 0.1f64.sin();
        assert!(dlo[1] <= -s - 0.1 && dlo[1] > -s - 0.1 - 1e-12);
        assert!(dhi[1] >= s + 0.1 && dhi[1] < s + 0.1 + 1e-12);
        // vz' = u1 cos(th) - 9.81 + w2
        let c = 9.81 * 0.1f64.cos() - 9.81;
        assert!(dlo[3] <= c - 0.2 && dlo[3] > c - 0.2 - 1e-12);
        assert!(dhi[3] >= 0.3 && dhi[3] < 0.3 + 1e-12);
    }

    #[test]
    fn ops_of_inputs_only_follow_the_inputs() {
        // bicycle-like x' = x1 * atan(2 tan(u0)) + 3 * 0.5, y' = -x0: the atan / tan / constant
        // products are kept between calls with the same inputs, recomputed when they change, and
        // computed on the first call also when there are no inputs at all
        let tape = Tape::new(
            vec![X(0), X(1), U(0), Tan(2), Const(2.0), Mul(4, 3), Atan(5), Mul(1, 6), Const(3.0), Const(0.5), Mul(8, 9), Add(7, 10), Neg(0)],
            vec![11, 12], 2, 1, 0, 0,
        )
        .unwrap();
        let b = Bounds::constant(&[]);
        let emb = Embedding::new(&tape, &b, &[], DisturbanceMode::Face).unwrap();
        let mut kept = emb.workspace();
        let boxes = [([0.0, 1.0], [0.5, 2.0]), ([-1.0, 0.5], [0.0, 0.7])];
        for u in [[0.3], [0.3], [-0.2], [-0.2], [0.3]] {
            let ui = [Interval { lo: u[0], hi: u[0] + 0.01 }];
            for (lo, hi) in boxes {
                let (mut a, mut b_) = ([0.0; 2], [0.0; 2]);
                let (mut c, mut d) = ([0.0; 2], [0.0; 2]);
                emb.eval(&lo, &hi, &ui, 0.0, &mut kept, &mut a, &mut b_);
                emb.eval(&lo, &hi, &ui, 0.0, &mut emb.workspace(), &mut c, &mut d);
                assert_eq!((a, b_), (c, d), "u {u:?}, box {lo:?} {hi:?}");
                let p = Interval::point;
                let want = Interval { lo: lo[1], hi: hi[1] }.mul(p(2.0).mul(ui[0].tan()).atan()).add(p(3.0).mul(p(0.5)));
                assert_eq!((a[0], b_[0]), (want.lo, want.hi));
            }
        }
        // m = 0: the constant product on the first call
        let t0 = Tape::new(vec![X(0), Const(3.0), Const(0.5), Mul(1, 2), Add(0, 3)], vec![4], 1, 0, 0, 0).unwrap();
        let e0 = Embedding::new(&t0, &b, &[], DisturbanceMode::Face).unwrap();
        let (mut a, mut b_) = ([0.0], [0.0]);
        e0.eval(&[1.0], &[2.0], &[], 0.0, &mut e0.workspace(), &mut a, &mut b_);
        assert!(a[0] <= 2.5 && a[0] > 2.5 - 1e-12 && b_[0] >= 3.5 && b_[0] < 3.5 + 1e-12, "{a:?} {b_:?}");
    }

    #[test]
    fn quadrotor_embedding_is_the_reference_in_both_modes() {
        // wind tabulated over z (x2): on the faces of z the face mode reads other bounds
        let tape = quad_tape();
        let ax: Vec<f64> = (0..=40).map(|i| -2.0 + 0.1 * i as f64).collect();
        let g = |v: f64, s: f64| 0.5 * (2.0 * v).sin() + s;
        let tab = |s: f64| {
            let lo: Vec<f64> = ax.iter().map(|&v| g(v, s) - 0.1).collect();
            let hi: Vec<f64> = ax.iter().map(|&v| g(v, s) + 0.1).collect();
            Component::Table(GridTable::new(vec![Coord::X(2)], vec![ax.clone()], &lo, &hi, Interval::ENTIRE).unwrap().into())
        };
        let b = Bounds::new(vec![tab(0.0), tab(0.3)]);
        let u = [Interval { lo: 9.5, hi: 9.9 }, Interval { lo: -0.1, hi: 0.2 }];
        let mut rng = crate::testing::Rng::new(7);
        for mode in [DisturbanceMode::Box, DisturbanceMode::Face] {
            let emb = Embedding::new(&tape, &b, &[], mode).unwrap();
            let mut ws = emb.workspace();
            for _ in 0..200 {
                let lo: Vec<f64> = (0..6).map(|_| rng.uniform(-1.5, 1.0)).collect();
                let hi: Vec<f64> = lo.iter().map(|&a| a + rng.uniform(0.0, 0.5)).collect();
                let (mut dl, mut dh) = ([0.0; 6], [0.0; 6]);
                emb.eval(&lo, &hi, &u, 0.0, &mut ws, &mut dl, &mut dh);
                let (rl, rh) = reference::embedding(&tape, &b, &[], mode, &lo, &hi, &u, 0.0);
                assert_eq!((dl.to_vec(), dh.to_vec()), (rl, rh), "{mode:?} {lo:?} {hi:?}");
            }
        }
    }

    #[test]
    fn face_mode_bounds_use_the_face() {
        // x0' = -w0 with w0 in [x0 - 1, x0 + 1] tabulated on a grid of spacing 0.5.
        let tape = Tape::new(vec![X(0), W(0), Neg(1)], vec![2], 1, 0, 1, 0).unwrap();
        let ax: Vec<f64> = (0..=20).map(|i| -5.0 + 0.5 * i as f64).collect();
        let lower: Vec<f64> = ax.iter().map(|v| v - 1.0).collect();
        let upper: Vec<f64> = ax.iter().map(|v| v + 1.0).collect();
        let t = GridTable::new(vec![Coord::X(0)], vec![ax], &lower, &upper, Interval::ENTIRE).unwrap();
        let b = Bounds::new(vec![Component::Table(t.into())]);
        let (mut dlo, mut dhi) = ([0.0], [0.0]);
        let emb = Embedding::new(&tape, &b, &[], DisturbanceMode::Box).unwrap();
        emb.eval(&[-0.75], &[0.75], &[], 0.0, &mut emb.workspace(), &mut dlo, &mut dhi);
        assert_eq!((dlo[0], dhi[0]), (-2.0, 2.0)); // w over the cells meeting [-0.75, 0.75]
        emb.eval(&[-1.0], &[1.0], &[], 0.0, &mut emb.workspace(), &mut dlo, &mut dhi);
        assert_eq!((dlo[0], dhi[0]), (-2.5, 2.5)); // a query on a node meets both cells
        let emb = Embedding::new(&tape, &b, &[], DisturbanceMode::Face).unwrap();
        emb.eval(&[-0.75], &[0.75], &[], 0.0, &mut emb.workspace(), &mut dlo, &mut dhi);
        assert_eq!((dlo[0], dhi[0]), (-0.5, 0.5)); // lower face: w <= 0.5 on cell [-1, -0.5]
    }

    /// The definition ([`reference::embedding`]) in box mode, without inputs.
    fn naive_faces(tape: &Tape, bounds: &Bounds, lo: &[f64], hi: &[f64]) -> (Vec<f64>, Vec<f64>) {
        reference::embedding(tape, bounds, &[], DisturbanceMode::Box, lo, hi, &[], 0.0)
    }

    /// A chain of n cells where cell i's rate reads cells i-1, i, i+1 through a random mix of the
    /// ops a pattern may hold (with constants of both signs and a nonlinear op in some variants),
    /// so that face programs fall into groups.
    fn random_chain(n: usize, variant: u64) -> Tape {
        let mut s = variant.wrapping_mul(0x9E3779B97F4A7C15) | 1;
        let mut rnd = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        };
        let mut ops: Vec<Op> = (0..n as u32).map(X).collect();
        let push = |ops: &mut Vec<Op>, op: Op| -> u32 {
            ops.push(op);
            (ops.len() - 1) as u32
        };
        let ka = push(&mut ops, Const(0.5));
        let kb = push(&mut ops, Const(-1.25));
        let kc = push(&mut ops, Const(3.0));
        let w0 = push(&mut ops, W(0));
        let choice: Vec<u64> = (0..6).map(|_| rnd() % 8).collect();
        let mut outs = Vec::new();
        for i in 0..n {
            let l = if i == 0 { w0 } else { (i - 1) as u32 };
            let r = if i + 1 == n { kc } else { (i + 1) as u32 };
            let me = i as u32;
            let mut acc = me;
            for (j, &c) in choice.iter().enumerate() {
                let other = [l, r, ka, kb, kc, me][j % 6];
                acc = match c {
                    0 => push(&mut ops, Add(acc, other)),
                    1 => push(&mut ops, Sub(other, acc)),
                    2 => push(&mut ops, Mul(ka, acc)),
                    3 => push(&mut ops, Mul(acc, kb)),
                    4 => push(&mut ops, Min(acc, other)),
                    5 => push(&mut ops, Max(other, acc)),
                    6 => push(&mut ops, Neg(acc)),
                    _ => push(&mut ops, if variant % 3 == 0 { Atan(acc) } else { Sub(acc, l) }),
                };
            }
            outs.push(acc);
        }
        Tape::new(ops, outs, n, 0, 1, 0).unwrap()
    }

    #[test]
    fn grouped_face_programs_equal_the_definition_bitwise() {
        let bounds = Bounds::constant(&[Interval { lo: -0.5, hi: 0.75 }]);
        let mut rng = crate::testing::Rng::new(99);
        let mut unif = move |a: f64, b: f64| rng.uniform(a, b);
        let (mut grouped, mut one_sided) = (0, 0);
        for variant in 0..60 {
            let n = 12;
            let tape = random_chain(n, variant);
            let emb = Embedding::new(&tape, &bounds, &[], DisturbanceMode::Face).unwrap();
            grouped += emb.plan.face_groups.len();
            one_sided += emb.plan.face_groups.iter().filter(|g| g.is_one_sided()).count();
            let mut ws = emb.workspace();
            for _ in 0..20 {
                let lo: Vec<f64> = (0..n).map(|_| unif(-2.0, 2.0)).collect();
                let hi: Vec<f64> = lo.iter().map(|&a| a + unif(0.0, 1.5)).collect();
                let (mut dl, mut dh) = (vec![0.0; n], vec![0.0; n]);
                emb.eval(&lo, &hi, &[], 0.0, &mut ws, &mut dl, &mut dh);
                let (nl, nh) = naive_faces(&tape, &bounds, &lo, &hi);
                for i in 0..n {
                    assert_eq!(dl[i].to_bits(), nl[i].to_bits(), "variant {variant} state {i} lower");
                    assert_eq!(dh[i].to_bits(), nh[i].to_bits(), "variant {variant} state {i} upper");
                }
            }
        }
        assert!(grouped >= 60, "the chains should form groups, got {grouped}");
        // both kinds run: single ends (monotone patterns) and full pairs (atan, mixed ends)
        assert!(one_sided >= 20 && grouped - one_sided >= 5, "{one_sided} of {grouped} groups one-sided");
    }

    #[test]
    fn lanes_equal_single_problems_bitwise() {
        // x0' = -w0 (bounds tabulated over x0, re-queried per face), x1' = sin(x0) * x1 - u0:
        // face programs with face bounds, plus the quadrotor (box sweep only) and grouped chains
        let ax: Vec<f64> = (0..=40).map(|i| -5.0 + 0.25 * i as f64).collect();
        let lower: Vec<f64> = ax.iter().map(|v| 0.5 * v - 0.3).collect();
        let upper: Vec<f64> = ax.iter().map(|v| 0.5 * v + 0.2 * v.sin().abs()).collect();
        let table = GridTable::new(vec![Coord::X(0)], vec![ax], &lower, &upper, Interval::ENTIRE).unwrap();
        let tabled = Bounds::new(vec![Component::Table(table.into())]);
        let small = Tape::new(
            vec![X(0), X(1), U(0), W(0), Neg(3), Sin(0), Mul(5, 1), Sub(6, 2)],
            vec![4, 7], 2, 1, 1, 0,
        )
        .unwrap();
        let constant = Bounds::constant(&[Interval { lo: -0.1, hi: 0.2 }, Interval { lo: -0.3, hi: 0.1 }]);
        let chain_bounds = Bounds::constant(&[Interval { lo: -0.5, hi: 0.75 }]);
        let quad = quad_tape();
        let chains: Vec<Tape> = (0..12).map(|v| random_chain(9, v)).collect();
        let mut cases: Vec<(&Tape, &Bounds)> = vec![(&small, &tabled), (&quad, &constant)];
        cases.extend(chains.iter().map(|t| (t, &chain_bounds)));
        let mut rng = crate::testing::Rng::new(7);
        let mut unif = move |a: f64, b: f64| rng.uniform(a, b);
        for (c, &(tape, bounds)) in cases.iter().enumerate() {
            for mode in [DisturbanceMode::Box, DisturbanceMode::Face] {
                let emb = Embedding::new(tape, bounds, &[], mode).unwrap();
                let (n, m, lanes) = (tape.n(), tape.m(), 5);
                let mut one = emb.workspace();
                let mut many = emb.lane_workspace(lanes);
                for _ in 0..10 {
                    // state-major lanes; some coordinates reversed, as inside an RK4 stage
                    let lo: Vec<f64> = (0..n * lanes).map(|_| unif(-2.0, 2.0)).collect();
                    let hi: Vec<f64> = lo.iter().map(|&a| a + unif(-0.1, 1.0)).collect();
                    let u: Vec<Interval> =
                        (0..m * lanes).map(|_| Interval::hull_of(unif(-1.0, 11.0), unif(-1.0, 11.0))).collect();
                    let (mut dl, mut dh) = (vec![0.0; n * lanes], vec![0.0; n * lanes]);
                    emb.eval_lanes_inline(&lo, &hi, &u, 0.25, &mut many, &mut dl, &mut dh);
                    // every instruction-set build this CPU runs gives the baseline build's bits
                    #[cfg(target_arch = "x86_64")]
                    for level in [crate::simd::Level::Avx2, crate::simd::Level::Avx512] {
                        let (mut vl, mut vh) = (vec![0.0; n * lanes], vec![0.0; n * lanes]);
                        let have = crate::simd::level();
                        // SAFETY: each build runs only where `level` reports its instruction set
                        match level {
                            crate::simd::Level::Avx2 if have != crate::simd::Level::Baseline => unsafe {
                                emb.eval_lanes_avx2(&lo, &hi, &u, 0.25, &mut many, &mut vl, &mut vh)
                            },
                            crate::simd::Level::Avx512 if have == crate::simd::Level::Avx512 => unsafe {
                                emb.eval_lanes_avx512(&lo, &hi, &u, 0.25, &mut many, &mut vl, &mut vh)
                            },
                            _ => continue,
                        }
                        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                        assert!(bits(&vl) == bits(&dl) && bits(&vh) == bits(&dh), "case {c} {mode:?} {level:?}");
                    }
                    for q in 0..lanes {
                        let pick = |a: &[f64]| (0..n).map(|j| a[j * lanes + q]).collect::<Vec<f64>>();
                        let uq: Vec<Interval> = (0..m).map(|j| u[j * lanes + q]).collect();
                        let (mut sl, mut sh) = (vec![0.0; n], vec![0.0; n]);
                        emb.eval(&pick(&lo), &pick(&hi), &uq, 0.25, &mut one, &mut sl, &mut sh);
                        for j in 0..n {
                            assert_eq!(sl[j].to_bits(), dl[j * lanes + q].to_bits(), "case {c} {mode:?} lane {q} state {j}");
                            assert_eq!(sh[j].to_bits(), dh[j * lanes + q].to_bits(), "case {c} {mode:?} lane {q} state {j}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn plans_are_reused_only_where_they_fit() {
        // a tabled bound over x0 (face re-queries) and a parameter: the plan fits another table of
        // the same coordinates and the same parameter value, nothing else
        let tape = Tape::new(vec![X(0), X(1), W(0), Param(0), Mul(3, 0), Add(4, 2), Sub(1, 0)], vec![5, 6], 2, 0, 1, 1).unwrap();
        let table = |shift: f64, coord: Coord| {
            let ax: Vec<f64> = (0..=8).map(|i| -2.0 + 0.5 * i as f64).collect();
            let lo: Vec<f64> = ax.iter().map(|v| v - 1.0 + shift).collect();
            let hi: Vec<f64> = ax.iter().map(|v| v + 1.0 + shift).collect();
            Bounds::new(vec![Component::Table(GridTable::new(vec![coord], vec![ax], &lo, &hi, Interval::ENTIRE).unwrap().into())])
        };
        let (b1, b2, other) = (table(0.0, Coord::X(0)), table(0.25, Coord::X(0)), table(0.0, Coord::X(1)));
        let constant = Bounds::constant(&[Interval { lo: -1.0, hi: 1.0 }]);
        let first = Embedding::new(&tape, &b1, &[-0.5], DisturbanceMode::Face).unwrap();
        let plan = first.plan();
        let reused = Embedding::with_plan(&tape, &b2, &[-0.5], DisturbanceMode::Face, plan.clone()).unwrap().unwrap();
        let fresh = Embedding::new(&tape, &b2, &[-0.5], DisturbanceMode::Face).unwrap();
        let (lo, hi) = ([-0.7, 0.1], [0.4, 0.9]);
        let (mut a, mut b, mut c, mut d) = ([0.0; 2], [0.0; 2], [0.0; 2], [0.0; 2]);
        reused.eval(&lo, &hi, &[], 0.0, &mut reused.workspace(), &mut a, &mut b);
        fresh.eval(&lo, &hi, &[], 0.0, &mut fresh.workspace(), &mut c, &mut d);
        assert_eq!((a, b), (c, d));
        for (bounds, params, mode) in [
            (&b2, -0.25, DisturbanceMode::Face),
            (&b2, -0.5, DisturbanceMode::Box),
            (&other, -0.5, DisturbanceMode::Face),
            (&constant, -0.5, DisturbanceMode::Face),
        ] {
            let p = [params];
            assert!(Embedding::with_plan(&tape, bounds, &p, mode, plan.clone()).unwrap().is_none());
        }
        // the checks of `new` still apply
        assert!(Embedding::with_plan(&tape, &b1, &[], DisturbanceMode::Face, plan).is_err());
    }
}
