//! Tubes of the Jacobian-based embedding ([`MixedEmbedding`]): the box and its reference
//! trajectory integrated together (state `[lo, hi, x_r]`), optionally intersected with the natural
//! embedding's field (each is an inclusion of `f`, so their intersection is one, never looser).

use super::step::*;
use super::*;
use crate::embed::mixed::{MixedEmbedding, MixedWorkspace};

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
    natural: Option<Natural<'e, 'a>>,
}

impl VectorField<[Interval]> for MixedField<'_, '_> {
    fn eval(&mut self, s: &[f64], t: f64, u: &[Interval], ds: &mut [f64]) {
        let n = self.emb.tape().n();
        let (lo, rest) = s.split_at(n);
        let (hi, xr) = rest.split_at(n);
        let (dlo, drest) = ds.split_at_mut(n);
        let (dhi, dxr) = drest.split_at_mut(n);
        self.emb.eval(lo, hi, xr, u, t, &mut self.ws, dlo, dhi);
        dxr.copy_from_slice(&self.slope);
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

/// The tube of `emb` from `[x0_lo, x0_hi]` around `reference` (any trajectory: it need not stay
/// in the box, though the tube is tightest when it runs through the middle), with `natural`, if
/// given, intersected into the field. Steps, sub-steps, the `inflate` widening and the errors are
/// those of [`reach`]. With `stop = Some(eps)` the integration ends at the first sample at which
/// an end of the box is `eps` or more from the reference (kept as the last row; the tube and its
/// reference are then shorter than `steps`).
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
) -> Result<MixedTube, ReachError> {
    let tape = emb.tape();
    let (n, m) = (tape.n(), tape.m());
    check_spec(spec)?;
    check_records_all(spec, "the Jacobian-based embedding")?;
    check_problem(tape, &Problem { x0_lo, x0_hi, inputs: *inputs }, spec)?;
    let own;
    let tr = match reference {
        Reference::From(x0) => {
            if x0.len() != n || x0.iter().any(|v| !v.is_finite()) {
                return Err(ReachError::Args(format!("reference must be {n} finite values")));
            }
            own = nominal(emb, x0, inputs, spec)?;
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
    let mut field = MixedField {
        emb,
        ws: emb.workspace(),
        slope: vec![0.0; n],
        natural: natural.map(|e| {
            let z = Interval::point(0.0);
            Natural { emb: e, ws: e.workspace(), dx: vec![z; n], u: vec![z; m], lo: vec![0.0; n], hi: vec![0.0; n] }
        }),
    };
    let micro = spec.substeps + 1;
    let h = spec.dt / micro as f64;
    let mut out = MixedTube { tube: TubeData::zeros(n, spec), reference: vec![0.0; (spec.steps + 1) * n] };
    let mut s: Vec<f64> = x0_lo.iter().chain(x0_hi).chain(&tr[..n]).copied().collect();
    let mut prev = s.clone();
    let mut sc = Rk4Scratch::new(3 * n);
    let mut u = vec![Interval::point(0.0); m];
    let record = |out: &mut MixedTube, s: &[f64], k: usize| {
        out.tube.lower[k * n..(k + 1) * n].copy_from_slice(&s[..n]);
        out.tube.upper[k * n..(k + 1) * n].copy_from_slice(&s[n..2 * n]);
        out.reference[k * n..(k + 1) * n].copy_from_slice(&s[2 * n..]);
    };
    record(&mut out, &s, 0);
    for k in 0..spec.steps {
        if watch.stopped() {
            return Err(ReachError::Interrupted);
        }
        inputs.row(k, &mut u);
        for j in 0..n {
            field.slope[j] = (tr[(k + 1) * n + j] - tr[k * n + j]) / spec.dt;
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
        s[2 * n..].copy_from_slice(&tr[(k + 1) * n..(k + 2) * n]);
        record(&mut out, &s, k + 1);
        if stop.is_some_and(|eps| leaves(&s, &s[2 * n..], eps)) {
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
            let t = reach_mixed(&emb, None, &[4.75], &[5.25], Reference::Given(&xr), &inputs, &spec, None, Watch::idle()).unwrap();
            widths.push(t.tube.upper[steps] - t.tube.lower[steps]);
        }
        // eq. 7.41: w = -x + d
        let tape = Tape::new(vec![X(0), U(0), W(0), Add(0, 1), Neg(0), Add(4, 2), Add(3, 5)], vec![6], 1, 1, 1, 0).unwrap();
        let bounds = Bounds::constant(&[Interval { lo: -1.0, hi: 1.0 }]);
        let emb = MixedEmbedding::new(&tape, &bounds, &[], DisturbanceMode::Face, Some(&k), None).unwrap();
        let t = reach_mixed(&emb, None, &[4.75], &[5.25], Reference::Given(&xr), &inputs, &spec, None, Watch::idle()).unwrap();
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
        let own = reach_mixed(&emb, None, &[4.75], &[5.25], Reference::From(&[5.0]), &inputs, &spec, None, Watch::idle()).unwrap();
        let riemann: f64 = 5.0 + ur.iter().map(|v| 0.01 * v).sum::<f64>();
        assert!((own.reference[steps] - riemann).abs() < 1e-9, "{} vs {riemann}", own.reference[steps]);
        // stopped where the eq. 7.30 tube first reaches 1 from the reference (its width 2.5 e^t - 2)
        let emb = MixedEmbedding::new(&tape730, &bounds730, &[], DisturbanceMode::Box, Some(&k), None).unwrap();
        let cut = reach_mixed(&emb, None, &[4.75], &[5.25], Reference::Given(&xr), &inputs, &spec, Some(1.0), Watch::idle()).unwrap();
        let rows = cut.tube.lower.len();
        assert!(rows < steps + 1 && cut.reference.len() == rows);
        assert!(xr[rows - 1] - cut.tube.lower[rows - 1] >= 1.0 || cut.tube.upper[rows - 1] - xr[rows - 1] >= 1.0);
        assert!(cut.tube.upper[rows - 2] - xr[rows - 2] < 1.0 && xr[rows - 2] - cut.tube.lower[rows - 2] < 1.0);
        let stopped = Watch::new(false);
        stopped.stop();
        let r = reach_mixed(&emb, None, &[4.75], &[5.25], Reference::Given(&xr), &inputs, &spec, None, &stopped);
        assert!(matches!(r, Err(ReachError::Interrupted)));
        let every = ReachSpec { record: Record::Every(3), ..spec };
        let r = reach_mixed(&emb, None, &[4.75], &[5.25], Reference::Given(&xr), &inputs, &every, None, Watch::idle());
        assert!(matches!(r, Err(ReachError::Args(_))), "keeps every box");
    }
}
