//! Tubes of the Jacobian-based embedding ([`MixedEmbedding`]): the box and its reference
//! trajectory integrated together (state `[lo, hi, x_r]`), optionally intersected with the natural
//! embedding's field (each is an inclusion of `f`, so their intersection is one, never looser).

use super::band::{Band, Fn1};
use super::step::*;
use super::validated::{check_substeps, prove_step, HintSlots, NaturalCheck, SlackHints, StepCheck, Validator};
use super::*;
use crate::deriv::jacobian::{self, Scratch};
use crate::embed::mixed::{MixedEmbedding, MixedWorkspace};
use crate::ops::TapeValue;

/// A mixed-Jacobian tube and its reference: `(steps + 1) x n` reference states.
pub struct MixedTube {
    pub tube: TubeData,
    pub reference: Vec<f64>,
}

/// The reference trajectory `x_r` of a mixed-Jacobian tube. The tube uses `x_r` linear between
/// its samples (the stages of a step see the segment's slope, every sample is taken exactly):
/// that is the `x_r(t)` a controller `u = u_r + K (x - x_r(t))` on the true system must use.
#[derive(Clone, Copy, Debug)]
pub enum Reference<'a> {
    /// The nominal trajectory from this state, `x_r' = f(x_r, u_r, w_r)`, sampled by the tube's
    /// own method and steps (see [`MixedEmbedding::reference_velocity`]).
    From(&'a [f64]),
    /// Given at the samples, `(steps + 1) x n`.
    Given(&'a [f64]),
}

/// The natural embedding intersected into the field, with its work arrays: `X - x_r`, the inputs
/// over the box, its two ends.
struct Natural<'e, 'a> {
    emb: &'e Embedding<'a>,
    ws: Workspace,
    dx: Vec<Interval>,
    u: Vec<Interval>,
    lo: Vec<f64>,
    hi: Vec<f64>,
}

struct MixedField<'e, 'a> {
    emb: &'e MixedEmbedding<'a>,
    ws: MixedWorkspace,
    /// The current segment's slope of the reference.
    slope: Vec<f64>,
    /// The reference is the nominal trajectory integrated with the box: its velocity is the
    /// field's own `f(c)` (its enclosure's midpoint), not a precomputed slope.
    own: bool,
    natural: Option<Natural<'e, 'a>>,
}

impl<'e, 'a> MixedField<'e, 'a> {
    fn new(emb: &'e MixedEmbedding<'a>, natural: Option<&'e Embedding<'a>>) -> MixedField<'e, 'a> {
        let (n, m) = (emb.tape().n(), emb.tape().m());
        let z = Interval::point(0.0);
        MixedField {
            emb,
            ws: emb.workspace(),
            slope: vec![0.0; n],
            own: false,
            natural: natural.map(|e| Natural { emb: e, ws: e.workspace(), dx: vec![z; n], u: vec![z; m], lo: vec![0.0; n], hi: vec![0.0; n] }),
        }
    }
}

impl VectorField<[Interval]> for MixedField<'_, '_> {
    fn eval(&mut self, s: &[f64], t: f64, u: &[Interval], ds: &mut [f64]) {
        let n = self.emb.tape().n();
        let (lo, rest) = s.split_at(n);
        let (hi, xr) = rest.split_at(n);
        let (dlo, drest) = ds.split_at_mut(n);
        let (dhi, dxr) = drest.split_at_mut(n);
        self.emb.eval(lo, hi, xr, u, t, &mut self.ws, dlo, dhi);
        if self.own {
            for (d, fc) in dxr.iter_mut().zip(self.ws.f_center()) {
                *d = fc.mid();
            }
        } else {
            dxr.copy_from_slice(&self.slope);
        }
        if let Some(nat) = &mut self.natural {
            // the natural embedding with the inputs the feedback gives over the box
            for j in 0..n {
                nat.dx[j] = Interval::hull_of(lo[j], hi[j]).hull(Interval::point(xr[j])).sub(Interval::point(xr[j]));
            }
            self.emb.inputs(u, &nat.dx, &mut nat.u);
            nat.emb.eval(lo, hi, &nat.u, t, &mut nat.ws, &mut nat.lo, &mut nat.hi);
            for i in 0..n {
                dlo[i] = dlo[i].max(nat.lo[i]);
                dhi[i] = dhi[i].min(nat.hi[i]);
            }
        }
    }
}

/// The nominal trajectory from `x0` at the tube's samples: the point system `x' = f(x, u_r, w_r)`
/// with the tube's method and micro-steps.
fn nominal(emb: &MixedEmbedding, x0: &[f64], inputs: &Inputs, spec: &ReachSpec) -> Result<Vec<f64>, ReachError> {
    let tape = emb.tape();
    let (n, m) = (tape.n(), tape.m());
    let micro = spec.substeps + 1;
    let h = spec.dt / micro as f64;
    let mut out = Vec::with_capacity((spec.steps + 1) * n);
    out.extend_from_slice(x0);
    let (mut x, mut next) = (x0.to_vec(), vec![0.0; n]);
    let mut u = vec![Interval::point(0.0); m];
    let mut ws = emb.reference_workspace();
    let mut sc = Rk4Scratch::new(n);
    let mut field = |s: &[f64], t: f64, u: &[Interval], ds: &mut [f64]| emb.reference_velocity(s, u, t, &mut ws, ds);
    for k in 0..spec.steps {
        inputs.row(k, &mut u);
        for jm in 0..micro {
            let t = spec.t0 + k as f64 * spec.dt + jm as f64 * h;
            match spec.method {
                Method::Euler => euler_step(&mut field, &x, &mut next, t, h, &u[..], &mut sc),
                Method::Rk4 | Method::Validated => rk4_step(&mut field, &x, &mut next, t, h, &u[..], &mut sc),
            }
            std::mem::swap(&mut x, &mut next);
        }
        if let Some(i) = x.iter().position(|v| !v.is_finite()) {
            return Err(ReachError::Args(format!("the reference trajectory became unbounded in state {i} at step {}", k + 1)));
        }
        out.extend_from_slice(&x);
    }
    Ok(out)
}

/// The validated check of the Jacobian-based embedding over one step (`method = Validated`, see
/// [`super::validated`]): the field on each face, `f(c) + (Mx + Mu K)(F - x_r) + Mu (u - u_r) +
/// Mw (W_F - w_r)` as [`MixedEmbedding::eval`] writes it, with the reference the exact line
/// `x_r(t)` between the step's samples (the controller's). Over the step, `[Mx Mu Mw]` is one
/// mixed Jacobian over the hull of the step's boxes, inputs and bounds, around every centre the
/// step reaches (`jacobian::mixed_box`: the reference's range), so eq. 7.26 holds at every time of
/// the step with the centre `c(t) = (x_r(t), u_r, w_r)`; `f(c(t))`, `F(t) - x_r(t)` are bands.
/// With `natural`, the natural embedding's check under the inputs `u + K (X - x_r)` over the step
/// is taken where it is the larger (both bound the same field from the same side). The candidate's
/// RK4 stages after its first reuse that stage's mixed Jacobian (only floats are needed there).
/// The tape at the reference, `f(c(t))`, is evaluated once per step (it does not see the slack).
struct MixedCheck<'e, 'a> {
    emb: &'e MixedEmbedding<'a>,
    /// The candidate's field (and its state `[lo, hi, x_r]`).
    field: MixedField<'e, 'a>,
    s3: Vec<f64>,
    ds3: Vec<f64>,
    natural: Option<NaturalCheck<'e, 'a>>,
    nat_defect: Vec<f64>,
    /// The step's reference line `x_r(t) = a + b (t - t_k)`: `a`, `b` (float and enclosure), `t_k`.
    a: Vec<f64>,
    b: Vec<f64>,
    bi: Vec<Interval>,
    tk: Interval,
    xr: Vec<Fn1>,
    /// The step's box, its hull with the reference (then the inputs and bounds), the centre.
    x: Vec<Interval>,
    z: Vec<Interval>,
    c: Vec<Interval>,
    dx: Vec<Interval>,
    /// `X - x_r` over the step (not hulled with 0: on a face the state is in the box), a face
    /// and its inputs.
    dface: Vec<Interval>,
    face: Vec<Interval>,
    uface: Vec<Interval>,
    jac: Scratch<Interval>,
    m: Vec<Interval>,
    a_m: Vec<Interval>,
    dxb: Vec<Band>,
    xb: Vec<Band>,
    ub: Vec<Band>,
    wb: Vec<Band>,
    v: Vec<Band>,
    /// What `v` (the tape at the centre `c(t)` over the step) was evaluated for: the piece's
    /// start and length (the line and the inputs are the step's: [`Self::line`] clears it). The
    /// checks of one piece differ only in the slack, which `c(t)` does not see.
    v_for: Option<(u64, u64, u64)>,
    fresh_jacobian: bool,
}

impl<'e, 'a> MixedCheck<'e, 'a> {
    fn new(emb: &'e MixedEmbedding<'a>, natural: Option<&'e Embedding<'a>>) -> MixedCheck<'e, 'a> {
        let tape = emb.tape();
        let (n, m, p) = (tape.n(), tape.m(), tape.p());
        let vars = n + m + p;
        let z = Interval::point(0.0);
        let e = Band::constant(z);
        MixedCheck {
            emb,
            field: MixedField::new(emb, natural),
            s3: vec![0.0; 3 * n],
            ds3: vec![0.0; 3 * n],
            natural: natural.map(NaturalCheck::new),
            nat_defect: vec![0.0; 2 * n],
            a: vec![0.0; n],
            b: vec![0.0; n],
            bi: vec![z; n],
            tk: z,
            xr: vec![Fn1::constant(z); n],
            x: vec![z; n],
            z: vec![z; vars],
            c: vec![z; vars],
            dx: vec![z; n],
            dface: vec![z; n],
            face: vec![z; n],
            uface: vec![z; m],
            jac: Scratch::new(tape),
            m: vec![z; n * vars],
            a_m: vec![z; n * n],
            dxb: vec![e; n],
            xb: vec![e; n],
            ub: vec![e; m],
            wb: vec![e; p],
            v: vec![e; tape.len()],
            v_for: None,
            fresh_jacobian: true,
        }
    }

    /// The reference of the step from `from` (at `t_k`) to `to` over `dt`.
    fn line(&mut self, from: &[f64], to: &[f64], tk: Interval, dt: f64) {
        let pt = Interval::point;
        for j in 0..from.len() {
            self.a[j] = from[j];
            self.b[j] = (to[j] - from[j]) / dt;
            self.bi[j] = pt(to[j]).sub(pt(from[j])).div(pt(dt));
        }
        self.tk = tk;
        self.v_for = None;
    }
}

impl StepCheck for MixedCheck<'_, '_> {
    fn n(&self) -> usize {
        self.emb.tape().n()
    }

    fn begin_candidate(&mut self) {
        self.fresh_jacobian = true;
    }

    fn field(&mut self, s: &[f64], t: f64, u: &[Interval], ds: &mut [f64]) {
        let n = self.n();
        // the candidate's stages after its first share that stage's mixed Jacobian
        self.field.ws.frozen = !self.fresh_jacobian;
        self.fresh_jacobian = false;
        self.s3[..2 * n].copy_from_slice(s);
        for j in 0..n {
            self.s3[2 * n + j] = self.a[j] + (t - self.tk.lo) * self.b[j];
        }
        self.field.eval(&self.s3, t, u, &mut self.ds3);
        ds.copy_from_slice(&self.ds3[..2 * n]);
    }

    fn defects(&mut self, pos: &[Fn1], der: &[Fn1], t: Interval, h: f64, u: &[Interval], defect: &mut [f64]) {
        let emb = self.emb;
        let (tape, bounds, params) = (emb.tape(), emb.bounds(), emb.params());
        let (n, m, p) = (tape.n(), tape.m(), tape.p());
        let vars = n + m + p;
        let pt = Interval::point;
        // the reference over the step: a + b (t - t_k), the offsets enclosed
        let half = pt(0.5 * h);
        let (o0, o1, om) = (t.sub(self.tk), t.add(pt(h)).sub(self.tk), t.add(half).sub(self.tk));
        for j in 0..n {
            let (a, b) = (pt(self.a[j]), self.bi[j]);
            self.xr[j] = Fn1 { v: a.add(b.mul(om)), r: a.add(b.mul(o0)).hull(a.add(b.mul(o1))), d: b.mul(half) };
        }
        // the step's box, X - x_r over it (hulled with 0: the box hulled with the reference), the
        // closed-loop inputs over it, the centre (x_r's range, u_r, w_r)
        for j in 0..n {
            let (lo, hi, xr) = (pos[j], pos[n + j], self.xr[j]);
            self.x[j] = Interval { lo: lo.r.lo, hi: hi.r.hi.max(lo.r.lo) };
            self.z[j] = self.x[j].hull(xr.r);
            self.c[j] = xr.r;
            self.dxb[j] = Band { lo: lo.sub(xr), hi: hi.sub(xr) };
            let (dl, dh) = (self.dxb[j].lo.tight().r.lo, self.dxb[j].hi.tight().r.hi);
            self.dx[j] = Interval { lo: dl.min(0.0), hi: dh.max(0.0) };
            self.dface[j] = Interval { lo: dl, hi: dh.max(dl) };
        }
        let (zx, zu) = self.z.split_at_mut(n);
        emb.inputs(u, &self.dx, &mut zu[..m]);
        for l in 0..m {
            let ur = u[l].mid().clamp(u[l].lo, u[l].hi);
            self.c[n + l] = pt(ur);
            self.ub[l] = Band::constant(pt(ur));
        }
        let (cx, cu) = self.c.split_at_mut(n);
        for k in 0..p {
            let at_ref = bounds.eval(k, cx, &cu[..m]);
            zu[m + k] = bounds.eval(k, zx, &zu[..m]).hull(at_ref);
            cu[m + k] = pt(at_ref.mid().clamp(at_ref.lo, at_ref.hi));
            self.wb[k] = Band::constant(cu[m + k]);
        }
        let times = Interval { lo: t.lo, hi: t.add(pt(h)).hi };
        let ok = jacobian::mixed_box(tape, &self.z, &self.c, emb.order(), times, params, &mut self.jac, &mut self.m, None).is_ok();
        if !ok {
            defect.fill(f64::NAN);
            return;
        }
        // f(c(t)) over the step (once per step: the same for every slack tried)
        let key = (t.lo.to_bits(), t.hi.to_bits(), h.to_bits());
        if self.v_for != Some(key) {
            for j in 0..n {
                self.xb[j] = Band::point(self.xr[j]);
            }
            let time = Band::point(Fn1 { v: t.add(half), r: times, d: half });
            tape.eval(&self.xb, &self.ub, &self.wb, time, params, &mut self.v);
            self.v_for = Some(key);
        }
        for i in 0..n {
            let row = &self.m[i * vars..(i + 1) * vars];
            // A = Mx + Mu K, and the face-independent constant Mu (u - u_r) + Mw (W - w_r)
            self.a_m[i * n..(i + 1) * n].copy_from_slice(&row[..n]);
            for &(l, j, k) in emb.gain() {
                self.a_m[i * n + j] = self.a_m[i * n + j].add(row[n + l].mul(pt(k)));
            }
            let mut rest = pt(0.0);
            for l in (0..m).filter(|&l| u[l].lo != u[l].hi) {
                rest = rest.add(row[n + l].mul(u[l].sub(self.c[n + l])));
            }
            let fw = emb.face_disturbances(i);
            for k in (0..p).filter(|k| !fw.contains(k)) {
                rest = rest.add(row[n + m + k].mul(self.z[n + m + k].sub(self.c[n + m + k])));
            }
            let mut shared = self.v[tape.outputs()[i] as usize].add(Band::constant(rest));
            for j in (0..n).filter(|&j| j != i) {
                shared = shared.add(self.dxb[j].scale(self.a_m[i * n + j]));
            }
            for upper in [false, true] {
                let c = if upper { n + i } else { i };
                let d = pos[c].sub(self.xr[i]);
                let mut f = shared.add(Band::point(d).scale(self.a_m[i * n + i]));
                if !fw.is_empty() {
                    // the face's own disturbance bounds over the step (with feedback, at the
                    // face's inputs)
                    self.face.copy_from_slice(&self.x);
                    self.face[i] = pos[c].tight().r;
                    let di = self.dface[i];
                    self.dface[i] = d.tight().r;
                    emb.inputs(u, &self.dface, &mut self.uface);
                    self.dface[i] = di;
                    for &k in fw {
                        let dw = bounds.eval(k, &self.face, &self.uface).sub(self.c[n + m + k]);
                        f = f.add(Band::constant(row[n + m + k].mul(dw)));
                    }
                }
                defect[c] = if upper { der[c].sub(f.hi).min_value() } else { f.lo.sub(der[c]).min_value() };
            }
        }
        if let Some(nat) = &mut self.natural {
            // the natural field under the inputs over the step (f64::max keeps a known bound
            // over NaN)
            nat.defects(pos, der, t, h, &self.z[n..n + m], &mut self.nat_defect);
            for (d, &e) in defect.iter_mut().zip(&self.nat_defect) {
                *d = d.max(e);
            }
        }
    }
}

/// The tube of `emb` from `[x0_lo, x0_hi]` around `reference` (any trajectory: it need not stay
/// in the box, though the tube is tightest when it runs through the middle), with `natural`, if
/// given, intersected into the field. Steps, sub-steps, the `inflate` widening and the errors are
/// those of [`reach`]. With `stop = Some(eps)` the integration ends at the first sample at which
/// an end of the box is `eps` or more from the reference (kept as the last row; the tube and its
/// reference are then shorter than `steps`). `hints`: the validated method's [`SlackHints`] (read
/// and updated; ignored by the other methods), as `HintSlots::whole(&mut h)` for a whole tube.
#[allow(clippy::too_many_arguments)]
pub fn reach_mixed(
    emb: &MixedEmbedding,
    natural: Option<&Embedding>,
    x0_lo: &[f64],
    x0_hi: &[f64],
    reference: Reference,
    inputs: &Inputs,
    spec: &ReachSpec,
    stop: Option<f64>,
    watch: &Watch,
    hints: Option<HintSlots>,
) -> Result<MixedTube, ReachError> {
    let tape = emb.tape();
    let (n, m) = (tape.n(), tape.m());
    check_spec(spec)?;
    check_record_all(spec, "the Jacobian-based embedding")?;
    check_problem(tape, &Problem { x0_lo, x0_hi, inputs: *inputs }, spec)?;
    // Euler without substeps evaluates the field once per step, at the reference's sample, where
    // the sweep's start is the nominal velocity f(x_r, u_r, w_r) (enclosed): the reference is
    // integrated with the box from it instead of beforehand (the same trajectory up to rounding,
    // linear between samples as every reference).
    let integrated = matches!(reference, Reference::From(_)) && spec.method == Method::Euler && spec.substeps == 0;
    let own;
    let tr = match reference {
        Reference::From(x0) => {
            if x0.len() != n || x0.iter().any(|v| !v.is_finite()) {
                return Err(ReachError::Args(format!("reference must be {n} finite values")));
            }
            own = if integrated { x0.to_vec() } else { nominal(emb, x0, inputs, spec)? };
            &own[..]
        }
        Reference::Given(tr) => {
            if tr.len() != (spec.steps + 1) * n || tr.iter().any(|v| !v.is_finite()) {
                return Err(ReachError::Args(format!("reference must have (steps + 1, n) = ({}, {n}) finite values", spec.steps + 1)));
            }
            tr
        }
    };
    if let Some(nat) = natural {
        if !std::ptr::eq(nat.tape(), tape) {
            return Err(ReachError::Args("the natural embedding must be of the same tape".into()));
        }
    }
    if spec.method == Method::Validated {
        return reach_mixed_validated(emb, natural, x0_lo, x0_hi, tr, inputs, spec, stop, watch, hints);
    }
    let mut field = MixedField::new(emb, natural);
    field.own = integrated;
    let micro = spec.substeps + 1;
    let h = spec.dt / micro as f64;
    let mut out = MixedTube { tube: TubeData::zeros(n, spec), reference: vec![0.0; (spec.steps + 1) * n] };
    let mut s: Vec<f64> = x0_lo.iter().chain(x0_hi).chain(&tr[..n]).copied().collect();
    let mut prev = s.clone();
    let mut sc = Rk4Scratch::new(3 * n);
    let mut u = vec![Interval::point(0.0); m];
    let record = |out: &mut MixedTube, s: &[f64], k: usize| {
        // one loop of three stores: n is small, a library copy call per row costs more
        let (lo, hi, xr) = (&mut out.tube.lower[k * n..(k + 1) * n], &mut out.tube.upper[k * n..(k + 1) * n], &mut out.reference[k * n..(k + 1) * n]);
        for (i, ((l, h), r)) in lo.iter_mut().zip(hi.iter_mut()).zip(xr.iter_mut()).enumerate() {
            (*l, *h, *r) = (s[i], s[n + i], s[2 * n + i]);
        }
    };
    record(&mut out, &s, 0);
    for k in 0..spec.steps {
        if watch.stopped() {
            return Err(ReachError::Interrupted);
        }
        inputs.row(k, &mut u);
        if !integrated {
            for j in 0..n {
                field.slope[j] = (tr[(k + 1) * n + j] - tr[k * n + j]) / spec.dt;
            }
        }
        let tk = spec.t0 + k as f64 * spec.dt;
        for jm in 0..micro {
            let t = tk + jm as f64 * h;
            std::mem::swap(&mut prev, &mut s);
            match spec.method {
                Method::Euler => euler_step(&mut field, &prev, &mut s, t, h, &u, &mut sc),
                Method::Rk4 | Method::Validated => rk4_step(&mut field, &prev, &mut s, t, h, &u, &mut sc),
            }
            if spec.inflate && s.iter().all(|v| v.is_finite()) {
                field.eval(&s, t + h, &u, &mut sc.tmp);
                for i in 0..n {
                    let (el, eh) = (truncation_estimate(spec.method, h, &sc, i), truncation_estimate(spec.method, h, &sc, n + i));
                    s[i] -= el;
                    s[n + i] += eh;
                }
            }
            if let Some(i) = (0..n).find(|&i| !s[2 * n + i].is_finite()) {
                return Err(ReachError::Unbounded { step: k + 1, state: i });
            }
            check_box(&s, n, k + 1)?;
            out.tube.record_inner(&s, n, k, jm, spec);
        }
        if !integrated {
            s[2 * n..].copy_from_slice(&tr[(k + 1) * n..(k + 2) * n]);
        }
        record(&mut out, &s, k + 1);
        if stop.is_some_and(|eps| leaves(&s, &s[2 * n..], eps)) {
            out.tube.truncate(k + 1, n, spec.substeps);
            out.reference.truncate((k + 2) * n);
            break;
        }
    }
    Ok(out)
}

/// [`reach_mixed`] in pieces of `every` steps, piece `i` with the embedding `embs[i]` (the same
/// tape and gain, the disturbance bounds of that piece: ch. 7's residual tables, each taken at
/// its piece's end), each from the last box of the one before: the tube (and, validated, its step
/// enclosures) of the whole `spec.steps`, stopped as [`reach_mixed`] stops. Piece `i` starts at
/// `t0 + (i every) dt`, as a separate call from there would; errors name the step of the whole
/// tube. `hints` as for [`reach_mixed`], indexed by the whole tube's steps.
#[allow(clippy::too_many_arguments)]
pub fn reach_mixed_pieces(
    embs: &[MixedEmbedding],
    every: usize,
    x0_lo: &[f64],
    x0_hi: &[f64],
    reference: &[f64],
    inputs: &Inputs,
    spec: &ReachSpec,
    stop: Option<f64>,
    watch: &Watch,
    mut hints: Option<&mut SlackHints>,
) -> Result<MixedTube, ReachError> {
    let n = x0_lo.len();
    if let Some(h) = hints.as_deref_mut() {
        h.checks = 0;
    }
    if every == 0 || embs.len() != spec.steps.div_ceil(every).max(1) {
        return Err(ReachError::Args(format!(
            "{} pieces of {every} steps do not make the {} steps (give one bounds per piece, the last may be shorter)",
            embs.len(),
            spec.steps
        )));
    }
    if embs.iter().any(|e| !std::ptr::eq(e.tape(), embs[0].tape())) {
        return Err(ReachError::Args("every piece's embedding must be of the same tape".into()));
    }
    if reference.len() != (spec.steps + 1) * n || (inputs.rows != 1 && inputs.rows != spec.steps) {
        return Err(ReachError::Args(format!("reference must have (steps + 1, n) = ({}, {n}) values and u 1 or steps rows", spec.steps + 1)));
    }
    let m = inputs.m;
    let mut out: Option<MixedTube> = None;
    let mut from = 0;
    // the box a piece starts from: the last one's end
    let mut end = [x0_lo, x0_hi].concat();
    for emb in embs {
        let steps = every.min(spec.steps - from);
        let part_spec = ReachSpec { steps, t0: spec.t0 + from as f64 * spec.dt, ..*spec };
        let rows = if inputs.rows == 1 { 0..m } else { from * m..(from + steps) * m };
        let part_inputs = Inputs { lo: &inputs.lo[rows.clone()], hi: &inputs.hi[rows], rows: if inputs.rows == 1 { 1 } else { steps }, m };
        let tr = &reference[from * n..(from + steps + 1) * n];
        let slots = hints.as_deref_mut().map(|hints| HintSlots { hints, offset: from });
        let part = reach_mixed(emb, None, &end[..n], &end[n..], Reference::Given(tr), &part_inputs, &part_spec, stop, watch, slots)
            .map_err(|e| e.after(from))?;
        let done = part.tube.lower.len() / n - 1;
        end[..n].copy_from_slice(&part.tube.lower[done * n..]);
        end[n..].copy_from_slice(&part.tube.upper[done * n..]);
        match &mut out {
            None => out = Some(part),
            Some(t) => {
                // (the piece's first box is the last one's end)
                let (a, b) = (&mut t.tube, part.tube);
                a.lower.extend_from_slice(&b.lower[n..]);
                a.upper.extend_from_slice(&b.upper[n..]);
                a.inner_lower.extend_from_slice(&b.inner_lower);
                a.inner_upper.extend_from_slice(&b.inner_upper);
                a.step_lower.extend_from_slice(&b.step_lower);
                a.step_upper.extend_from_slice(&b.step_upper);
                t.reference.extend_from_slice(&part.reference[n..]);
            }
        }
        from += done;
        // stopped inside the piece, or at its last sample (a piece stops only before its end)
        if done < steps || stop.is_some_and(|eps| leaves(&end, &reference[from * n..(from + 1) * n], eps)) {
            break;
        }
    }
    Ok(out.expect("at least one piece"))
}

/// [`reach_mixed`] with `method = Validated`: every box, and the hull of the boxes over each
/// step (`tube.step_lower` / `step_upper`), proven by [`MixedCheck`] for the closed loop `u = u_r
/// + K (x - x_r(t))` with `x_r(t)` linear between the reference's samples.
#[allow(clippy::too_many_arguments)]
fn reach_mixed_validated(
    emb: &MixedEmbedding,
    natural: Option<&Embedding>,
    x0_lo: &[f64],
    x0_hi: &[f64],
    tr: &[f64],
    inputs: &Inputs,
    spec: &ReachSpec,
    stop: Option<f64>,
    watch: &Watch,
    mut hints: Option<HintSlots>,
) -> Result<MixedTube, ReachError> {
    let tape = emb.tape();
    let (n, m) = (tape.n(), tape.m());
    check_substeps(spec)?;
    let mut out = MixedTube { tube: TubeData::zeros(n, spec), reference: tr.to_vec() };
    let mut s = [x0_lo, x0_hi].concat();
    let (mut next, mut piece, mut hull) = (vec![0.0; 2 * n], vec![0.0; 2 * n], vec![0.0; 2 * n]);
    let mut u = vec![Interval::point(0.0); m];
    let mut val = Validator::new(MixedCheck::new(emb, natural));
    let pt = Interval::point;
    out.tube.lower[..n].copy_from_slice(x0_lo);
    out.tube.upper[..n].copy_from_slice(x0_hi);
    for k in 0..spec.steps {
        if watch.stopped() {
            return Err(ReachError::Interrupted);
        }
        inputs.row(k, &mut u);
        let tk = pt(spec.t0).add(pt(k as f64).mul(pt(spec.dt)));
        val.check.line(&tr[k * n..(k + 1) * n], &tr[(k + 1) * n..(k + 2) * n], tk, spec.dt);
        let tube = &mut out.tube;
        prove_step(&mut val, spec, k, &u, &mut s, &mut next, &mut piece, &mut hull, hints.as_mut(), |jm, b| tube.record_inner(b, n, k, jm, spec))?;
        let row = (k + 1) * n..(k + 2) * n;
        out.tube.lower[row.clone()].copy_from_slice(&s[..n]);
        out.tube.upper[row].copy_from_slice(&s[n..]);
        out.tube.step_lower[k * n..(k + 1) * n].copy_from_slice(&hull[..n]);
        out.tube.step_upper[k * n..(k + 1) * n].copy_from_slice(&hull[n..]);
        if stop.is_some_and(|eps| leaves(&s, &tr[(k + 1) * n..(k + 2) * n], eps)) {
            out.tube.truncate(k + 1, n, spec.substeps);
            out.reference.truncate((k + 2) * n);
            break;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bounds::{Bounds, Component, Coord, GridTable};
    use crate::embed::DisturbanceMode;
    use crate::tape::Op::*;

    /// Thesis ch. 7.5.1: x' = x + u + w, w = g(x) = -x known to within 1, u_r = -x_r, K = -1, the
    /// box [4.75, 5.25] over 2 s. Eq. 7.30 (bounds [-x - 1, -x + 1] over the box) grows like e^t;
    /// eq. 7.41 (the model with w = g(x) + d, d in [-1, 1]) settles at width 2. Widths in closed
    /// form: 2.5 e^t - 2 and 2 - 1.5 e^-t.
    #[test]
    fn first_order_disturbance_interaction_keeps_the_tube_tight() {
        let steps = 200;
        let spec = ReachSpec { dt: 0.01, steps, substeps: 0, method: Method::Rk4, t0: 0.0, inflate: false, record: Record::All };
        let xr: Vec<f64> = (0..=steps).map(|k| 5.0 * (-0.01 * k as f64).exp()).collect();
        let ur: Vec<f64> = xr[..steps].iter().map(|v| -v).collect();
        let inputs = Inputs { lo: &ur, hi: &ur, rows: steps, m: 1 };
        let k = [-1.0];
        // eq. 7.30
        let tape730 = Tape::new(vec![X(0), U(0), W(0), Add(0, 1), Add(3, 2)], vec![4], 1, 1, 1, 0).unwrap();
        let tape = &tape730;
        let ax: Vec<f64> = (0..=4000).map(|i| -20.0 + 0.01 * i as f64).collect();
        let lo: Vec<f64> = ax.iter().map(|x| -x - 1.0).collect();
        let hi: Vec<f64> = ax.iter().map(|x| -x + 1.0).collect();
        let table = GridTable::new(vec![Coord::X(0)], vec![ax], &lo, &hi, Interval::ENTIRE).unwrap();
        let bounds730 = Bounds::new(vec![Component::Table(table.into())]);
        let bounds = &bounds730;
        let mut widths = vec![];
        for mode in [DisturbanceMode::Box, DisturbanceMode::Face] {
            let emb = MixedEmbedding::new(tape, bounds, &[], mode, Some(&k), None).unwrap();
            let t = reach_mixed(&emb, None, &[4.75], &[5.25], Reference::Given(&xr), &inputs, &spec, None, Watch::idle(), None).unwrap();
            widths.push(t.tube.upper[steps] - t.tube.lower[steps]);
        }
        // eq. 7.41: w = -x + d
        let tape = Tape::new(vec![X(0), U(0), W(0), Add(0, 1), Neg(0), Add(4, 2), Add(3, 5)], vec![6], 1, 1, 1, 0).unwrap();
        let bounds = Bounds::constant(&[Interval { lo: -1.0, hi: 1.0 }]);
        let emb = MixedEmbedding::new(&tape, &bounds, &[], DisturbanceMode::Face, Some(&k), None).unwrap();
        let t = reach_mixed(&emb, None, &[4.75], &[5.25], Reference::Given(&xr), &inputs, &spec, None, Watch::idle(), None).unwrap();
        let tight = t.tube.upper[steps] - t.tube.lower[steps];
        let exact_730 = 2.5 * 2f64.exp() - 2.0;
        let exact_741 = 2.0 - 1.5 * (-2f64).exp();
        // the thesis's eq. 7.30 bounds w over the whole box (box mode): width' = width + 2
        // (the table's cell-wise minimum on its 0.01 grid adds a little)
        assert!(widths[0] >= exact_730 && widths[0] < 1.01 * exact_730, "eq. 7.30 width {} vs {exact_730}", widths[0]);
        assert!((tight - exact_741).abs() < 1e-3, "eq. 7.41 width {tight} vs {exact_741}");
        assert!(widths[0] / tight > 5.0);
        // bounds over each face (Theorem 5) already see that w falls as x rises on the upper face
        assert!(widths[1] < 1.01 * tight, "face-mode eq. 7.30 width {}", widths[1]);
        // the reference is the given one, exactly, and lies in every box
        assert_eq!(t.reference, xr);
        assert!((0..=steps).all(|j| t.tube.lower[j] <= xr[j] && xr[j] <= t.tube.upper[j]));
        // integrated alongside from 5 it follows x_r' = u_r (held over each step): the left
        // Riemann sum of -5 e^-t, 0.0217 below 5 e^-2 at t = 2
        let own = reach_mixed(&emb, None, &[4.75], &[5.25], Reference::From(&[5.0]), &inputs, &spec, None, Watch::idle(), None).unwrap();
        let riemann: f64 = 5.0 + ur.iter().map(|v| 0.01 * v).sum::<f64>();
        assert!((own.reference[steps] - riemann).abs() < 1e-9, "{} vs {riemann}", own.reference[steps]);
        // stopped where the eq. 7.30 tube first reaches 1 from the reference (its width 2.5 e^t - 2)
        let emb = MixedEmbedding::new(&tape730, &bounds730, &[], DisturbanceMode::Box, Some(&k), None).unwrap();
        let cut = reach_mixed(&emb, None, &[4.75], &[5.25], Reference::Given(&xr), &inputs, &spec, Some(1.0), Watch::idle(), None).unwrap();
        let rows = cut.tube.lower.len();
        assert!(rows < steps + 1 && cut.reference.len() == rows);
        assert!(xr[rows - 1] - cut.tube.lower[rows - 1] >= 1.0 || cut.tube.upper[rows - 1] - xr[rows - 1] >= 1.0);
        assert!(cut.tube.upper[rows - 2] - xr[rows - 2] < 1.0 && xr[rows - 2] - cut.tube.lower[rows - 2] < 1.0);
        let stopped = Watch::new(false);
        stopped.stop();
        let r = reach_mixed(&emb, None, &[4.75], &[5.25], Reference::Given(&xr), &inputs, &spec, None, &stopped, None);
        assert!(matches!(r, Err(ReachError::Interrupted)));
        let every = ReachSpec { record: Record::Every(3), ..spec };
        let r = reach_mixed(&emb, None, &[4.75], &[5.25], Reference::Given(&xr), &inputs, &every, None, Watch::idle(), None);
        assert!(matches!(r, Err(ReachError::Args(_))), "keeps every box");
    }

    /// A stiff closed loop at large steps (a pendulum under `u = u_r + K (x - x_r)`, K = (-40,
    /// -12), 0.05 s steps: the ASIF's backup tubes' setting), ten tubes from nearby boxes one after
    /// another: with slack hints fewer checks after the first, every box close to the cold tube's
    /// (both proven; the slack found differs) and holding the reference.
    #[test]
    fn slack_hints_save_checks_on_a_stiff_loop() {
        let ops = vec![X(0), X(1), U(0), W(0), Sin(0), Const(-4.0), Mul(5, 4), Add(6, 2), Add(7, 3)];
        let tape = Tape::new(ops, vec![1, 8], 2, 1, 1, 0).unwrap();
        let bounds = Bounds::constant(&[Interval { lo: -0.05, hi: 0.05 }]);
        let k = [-40.0, -12.0];
        let emb = MixedEmbedding::new(&tape, &bounds, &[], DisturbanceMode::Face, Some(&k), None).unwrap();
        let spec = ReachSpec { dt: 0.05, steps: 10, substeps: 0, method: Method::Validated, t0: 0.0, inflate: false, record: Record::All };
        let u = [0.0];
        let inputs = Inputs { lo: &u, hi: &u, rows: 1, m: 1 };
        let mut hints = SlackHints::new();
        let (mut cold_checks, mut warm_checks, mut ratio, mut worst) = (0, 0, vec![], 0.0f64);
        for i in 0..10 {
            let c = [0.6 + 0.01 * i as f64, -0.2];
            let (lo, hi) = ([c[0] - 0.02, c[1] - 0.02], [c[0] + 0.02, c[1] + 0.02]);
            let mut fresh = SlackHints::new();
            let cold = reach_mixed(&emb, None, &lo, &hi, Reference::From(&c), &inputs, &spec, None, Watch::idle(), Some(HintSlots::whole(&mut fresh))).unwrap();
            let warm = reach_mixed(&emb, None, &lo, &hi, Reference::From(&c), &inputs, &spec, None, Watch::idle(), Some(HintSlots::whole(&mut hints))).unwrap();
            if i > 0 {
                cold_checks += fresh.checks;
                warm_checks += hints.checks;
            }
            assert_eq!(cold.reference, warm.reference);
            let last = cold.tube.lower.len() - 2;
            ratio.push((warm.tube.upper[last] - warm.tube.lower[last]) / (cold.tube.upper[last] - cold.tube.lower[last]));
            for j in 0..cold.tube.lower.len() {
                let w = cold.tube.upper[j] - cold.tube.lower[j];
                worst = worst.max((warm.tube.lower[j] - cold.tube.lower[j]).abs().max((warm.tube.upper[j] - cold.tube.upper[j]).abs()) / w);
                let r = cold.reference[j];
                assert!(warm.tube.lower[j] <= r && r <= warm.tube.upper[j]);
            }
        }
        // (here: 127 cold, 100 with hints; every box within 1.9 % of its width, final widths
        // 0.995-1.0x: the slack found differs, not what is proven)
        assert!(100 * warm_checks <= 85 * cold_checks, "checks: cold {cold_checks}, with hints {warm_checks}");
        assert!(worst < 0.03 && ratio.iter().all(|r| (r - 1.0).abs() < 0.03), "{worst} {ratio:?}");
    }

    /// The validated option on the same example: eq. 7.41's tube holds the exact one (in closed
    /// form per step) at every sample and is within 1e-4 of it, its step enclosures hold
    /// the exact tube inside every step, and eq. 7.30's (both modes, and with the natural field)
    /// stays within 3 % of the RK4 tube's width.
    #[test]
    fn validated_tubes_contain_the_exact_ones() {
        let steps = 200;
        let spec = |method| ReachSpec { dt: 0.01, steps, substeps: 1, method, t0: 0.0, inflate: method == Method::Rk4, record: Record::All };
        let xr: Vec<f64> = (0..=steps).map(|k| 5.0 * (-0.01 * k as f64).exp()).collect();
        let ur: Vec<f64> = xr[..steps].iter().map(|v| -v).collect();
        let inputs = Inputs { lo: &ur, hi: &ur, rows: steps, m: 1 };
        let k = [-1.0];
        let tape = Tape::new(vec![X(0), U(0), W(0), Add(0, 1), Neg(0), Add(4, 2), Add(3, 5)], vec![6], 1, 1, 1, 0).unwrap();
        let bounds = Bounds::constant(&[Interval { lo: -1.0, hi: 1.0 }]);
        let emb = MixedEmbedding::new(&tape, &bounds, &[], DisturbanceMode::Face, Some(&k), None).unwrap();
        let t = reach_mixed(&emb, None, &[4.75], &[5.25], Reference::Given(&xr), &inputs, &spec(Method::Validated), None, Watch::idle(), None).unwrap();
        assert_eq!(t.tube.step_lower.len(), steps);
        // the exact tube: with e = x - x_r(t) (x_r the chord on each step, slope s_k),
        // e' = (u_r - s_k) - e + d, so each end moves as e_k(tau) = c +- 1 + (e_k - c -+ 1) e^-tau
        let exact = |j: usize, tau: f64| {
            let (mut el, mut eh) = (-0.25f64, 0.25f64);
            for q in 0..=j.min(steps - 1) {
                let slope = (xr[q + 1] - xr[q]) / 0.01;
                let c = ur[q] - slope;
                let span = if q < j { 0.01 } else { tau };
                let e = (-span).exp();
                el = c - 1.0 + (el - c + 1.0) * e;
                eh = c + 1.0 + (eh - c - 1.0) * e;
                if q == j {
                    break;
                }
            }
            let x = xr[j.min(steps - 1)] + tau * (xr[(j + 1).min(steps)] - xr[j.min(steps - 1)]) / 0.01;
            let x = if j == steps { xr[steps] } else { x };
            (x + el, x + eh)
        };
        for j in 0..=steps {
            let (lo, hi) = exact(j, 0.0);
            assert!(t.tube.lower[j] <= lo + 1e-12 && t.tube.upper[j] >= hi - 1e-12, "sample {j}");
            assert!(lo - t.tube.lower[j] < 1e-4 && t.tube.upper[j] - hi < 1e-4, "sample {j}: {} {}", lo - t.tube.lower[j], t.tube.upper[j] - hi);
        }
        for j in 0..steps {
            for q in 0..=10 {
                let (lo, hi) = exact(j, 0.001 * q as f64);
                assert!(t.tube.step_lower[j] <= lo + 1e-12 && t.tube.step_upper[j] >= hi - 1e-12, "step {j}");
            }
        }
        // slack hints carried from tube to tube: fewer checks, the same proofs (the exact tube
        // inside), widths within rounding of the slack found
        let mut hints = SlackHints::new();
        let mut checks = vec![];
        for _ in 0..3 {
            let h = reach_mixed(&emb, None, &[4.75], &[5.25], Reference::Given(&xr), &inputs, &spec(Method::Validated), None, Watch::idle(), Some(HintSlots::whole(&mut hints))).unwrap();
            checks.push(hints.checks);
            for j in 0..=steps {
                let (lo, hi) = exact(j, 0.0);
                assert!(h.tube.lower[j] <= lo + 1e-12 && h.tube.upper[j] >= hi - 1e-12, "hinted sample {j}");
                assert!((h.tube.lower[j] - t.tube.lower[j]).abs() < 1e-6 && (h.tube.upper[j] - t.tube.upper[j]).abs() < 1e-6);
            }
            for j in 0..steps {
                for q in 0..=10 {
                    let (lo, hi) = exact(j, 0.001 * q as f64);
                    assert!(h.tube.step_lower[j] <= lo + 1e-12 && h.tube.step_upper[j] >= hi - 1e-12, "hinted step {j}");
                }
            }
        }
        assert_eq!(hints.len(), 2 * steps);
        assert!(checks[0] >= 2 * steps && checks[1] <= checks[0] && checks[2] <= checks[1], "{checks:?}");
        // eq. 7.30 with a table, box and face modes, and intersected with the natural field
        let tape730 = Tape::new(vec![X(0), U(0), W(0), Add(0, 1), Add(3, 2)], vec![4], 1, 1, 1, 0).unwrap();
        let ax: Vec<f64> = (0..=4000).map(|i| -20.0 + 0.01 * i as f64).collect();
        let lo: Vec<f64> = ax.iter().map(|x| -x - 1.0).collect();
        let hi: Vec<f64> = ax.iter().map(|x| -x + 1.0).collect();
        let table = GridTable::new(vec![Coord::X(0)], vec![ax], &lo, &hi, Interval::ENTIRE).unwrap();
        let b730 = Bounds::new(vec![Component::Table(table.into())]);
        for mode in [DisturbanceMode::Box, DisturbanceMode::Face] {
            let emb = MixedEmbedding::new(&tape730, &b730, &[], mode, Some(&k), None).unwrap();
            let nat = Embedding::new(&tape730, &b730, &[], mode).unwrap();
            for natural in [None, Some(&nat)] {
                let tube = |method| reach_mixed(&emb, natural, &[4.75], &[5.25], Reference::Given(&xr), &inputs, &spec(method), None, Watch::idle(), None).unwrap();
                let (rk, va) = (tube(Method::Rk4), tube(Method::Validated));
                let width = |t: &MixedTube| t.tube.upper[steps] - t.tube.lower[steps];
                let ratio = width(&va) / width(&rk);
                // (the bounds over the hull of each step's boxes cost a little where they grow with
                // the box: 2.4 % in box mode here, where the width grows like e^t)
                assert!((0.999..1.03).contains(&ratio), "{mode:?} natural {}: validated / RK4 width {ratio}", natural.is_some());
                eprintln!("eq. 7.30 {mode:?} natural {}: validated / RK4 width {ratio:.5}", natural.is_some());
                assert!((0..steps).all(|j| va.tube.step_lower[j] <= va.tube.lower[j].min(va.tube.lower[j + 1])));
            }
        }
    }

    /// Pieces with their own bounds are the tube of successive calls, each from the last box of
    /// the one before, in one call (bit for bit); the same bounds everywhere give the one-call
    /// tube (RK4: bit for bit); a stop inside a piece ends the whole tube; errors count steps from
    /// the tube's start.
    #[test]
    fn pieces_are_successive_tubes_with_their_own_bounds() {
        let steps = 25;
        let xr: Vec<f64> = (0..=steps).map(|k| 5.0 * (-0.01 * k as f64).exp()).collect();
        let ur: Vec<f64> = xr[..steps].iter().map(|v| -v).collect();
        let k = [-1.0];
        let tape = Tape::new(vec![X(0), U(0), W(0), Add(0, 1), Neg(0), Add(4, 2), Add(3, 5)], vec![6], 1, 1, 1, 0).unwrap();
        let widths = [0.5, 1.0, 2.0];
        let bounds: Vec<Bounds> = widths.iter().map(|&b| Bounds::constant(&[Interval { lo: -b, hi: b }])).collect();
        for method in [Method::Rk4, Method::Validated] {
            let spec = |steps, t0| ReachSpec { dt: 0.01, steps, substeps: 1, method, t0, inflate: method == Method::Rk4, record: Record::All };
            let embs: Vec<MixedEmbedding> = bounds.iter().map(|b| MixedEmbedding::new(&tape, b, &[], DisturbanceMode::Face, Some(&k), None).unwrap()).collect();
            let inputs = Inputs { lo: &ur, hi: &ur, rows: steps, m: 1 };
            let all = reach_mixed_pieces(&embs, 10, &[4.75], &[5.25], &xr, &inputs, &spec(steps, 0.0), None, Watch::idle(), None).unwrap();
            let (mut lo, mut hi) = (vec![4.75], vec![5.25]);
            let (mut rows_lo, mut rows_hi, mut step_lo) = (vec![4.75], vec![5.25], vec![]);
            for (i, emb) in embs.iter().enumerate() {
                let (a, b) = (10 * i, (10 * i + 10).min(steps));
                let part_inputs = Inputs { lo: &ur[a..b], hi: &ur[a..b], rows: b - a, m: 1 };
                let t = reach_mixed(emb, None, &lo, &hi, Reference::Given(&xr[a..=b]), &part_inputs, &spec(b - a, a as f64 * 0.01), None, Watch::idle(), None).unwrap();
                rows_lo.extend_from_slice(&t.tube.lower[1..]);
                rows_hi.extend_from_slice(&t.tube.upper[1..]);
                step_lo.extend_from_slice(&t.tube.step_lower);
                (lo, hi) = (vec![t.tube.lower[b - a]], vec![t.tube.upper[b - a]]);
            }
            assert_eq!((&all.tube.lower, &all.tube.upper, &all.tube.step_lower), (&rows_lo, &rows_hi, &step_lo), "{method:?}");
            assert_eq!(all.reference, xr);
            // wider bounds in later pieces: the tube widens faster there
            let w = |j: usize| all.tube.upper[j] - all.tube.lower[j];
            assert!(w(25) - w(20) > w(10) - w(5), "{method:?}");
            // one bounds for every piece: the one-call tube
            let same: Vec<MixedEmbedding> = (0..3).map(|_| MixedEmbedding::new(&tape, &bounds[0], &[], DisturbanceMode::Face, Some(&k), None).unwrap()).collect();
            let one = reach_mixed(&same[0], None, &[4.75], &[5.25], Reference::Given(&xr), &inputs, &spec(steps, 0.0), None, Watch::idle(), None).unwrap();
            let pieces = reach_mixed_pieces(&same, 10, &[4.75], &[5.25], &xr, &inputs, &spec(steps, 0.0), None, Watch::idle(), None).unwrap();
            if method == Method::Rk4 {
                assert_eq!((&pieces.tube.lower, &pieces.tube.upper), (&one.tube.lower, &one.tube.upper));
            } else {
                // (a validated piece starts its step-size and slack guesses afresh: other proofs,
                // as tight)
                let close = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-8);
                assert!(close(&pieces.tube.lower, &one.tube.lower) && close(&pieces.tube.upper, &one.tube.upper));
            }
            // stopped in the second piece at the first sample 0.3 from the reference
            let cut = reach_mixed_pieces(&embs, 10, &[4.75], &[5.25], &xr, &inputs, &spec(steps, 0.0), Some(0.3), Watch::idle(), None).unwrap();
            let rows = cut.tube.lower.len();
            let dev = |j: usize| (xr[j] - cut.tube.lower[j]).max(cut.tube.upper[j] - xr[j]);
            assert!(rows > 11 && rows < steps + 1 && dev(rows - 1) >= 0.3 && (0..rows - 1).all(|j| dev(j) < 0.3), "{method:?} {rows}");
            assert_eq!((cut.reference.len(), &cut.tube.lower[..], cut.tube.step_lower.len()),
                       (rows, &all.tube.lower[..rows], if method == Method::Validated { rows - 1 } else { 0 }));
            // reaching eps exactly at a piece's last sample ends the tube there too
            let dev_all = |j: usize| (xr[j] - all.tube.lower[j]).max(all.tube.upper[j] - xr[j]);
            assert!((0..10).all(|j| dev_all(j) < dev_all(10)));
            let at = reach_mixed_pieces(&embs, 10, &[4.75], &[5.25], &xr, &inputs, &spec(steps, 0.0), Some(dev_all(10)), Watch::idle(), None).unwrap();
            assert_eq!(at.tube.lower.len(), 11, "{method:?}");
        }
        // the wrong number of pieces; an error in the third piece names the tube's step
        let embs: Vec<MixedEmbedding> = bounds.iter().map(|b| MixedEmbedding::new(&tape, b, &[], DisturbanceMode::Face, Some(&k), None).unwrap()).collect();
        let spec = ReachSpec { dt: 0.01, steps, substeps: 0, method: Method::Rk4, t0: 0.0, inflate: false, record: Record::All };
        let inputs = Inputs { lo: &ur, hi: &ur, rows: steps, m: 1 };
        assert!(matches!(reach_mixed_pieces(&embs[..2], 10, &[4.75], &[5.25], &xr, &inputs, &spec, None, Watch::idle(), None), Err(ReachError::Args(_))));
        let unbounded = Bounds::constant(&[Interval::ENTIRE]);
        let embs = [&bounds[0], &bounds[1], &unbounded].map(|b| MixedEmbedding::new(&tape, b, &[], DisturbanceMode::Face, Some(&k), None).unwrap());
        match reach_mixed_pieces(&embs, 10, &[4.75], &[5.25], &xr, &inputs, &spec, None, Watch::idle(), None) {
            Err(e) => assert!(e.to_string().contains("at step 21"), "{e}"),
            Ok(_) => panic!("an unbounded disturbance in the third piece"),
        }
    }
}
