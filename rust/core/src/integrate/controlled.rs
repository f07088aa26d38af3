//! Controlled-invariant tubes around a reference (thesis ch. 6.3.2, eqs. 6.7-6.10).
//!
//! The controller's full authority plays against the disturbance bounds: on the lower face of a
//! state the inputs take the values that push it up (`up`), on the upper face those that push it
//! down (`down`), and the disturbance stays worst case (eqs. 6.9-6.10). Each input must act on one
//! state only and monotonically (the caller checks that over the tube), so the assurance law
//! eq. 6.19, which drives each input from its own state's place in the tube, realises those values
//! on every face at once.
//!
//! The clamp of eqs. 6.7-6.8 (a face never crosses the reference) is applied after every
//! (micro-)step as a hull with `[x_r - band, x_r + band]`, `x_r` linear between its samples. A face
//! that moves slower than the embedding allows only loosens the tube, and the hull only enlarges a
//! box, so the result stays controlled invariant; `band` (>= 0) keeps a band around the reference
//! in which a sampled (zero-order-hold) assurance law can act without chattering out of the tube.

use super::step::*;
use super::*;

/// What the two faces see: the inputs applied on lower faces and on upper faces (each `m`).
#[derive(Clone, Copy, Debug)]
pub struct Authority<'a> {
    pub up: &'a [f64],
    pub down: &'a [f64],
}

struct ControlledField<'e, 'a> {
    emb: &'e Embedding<'a>,
    ws_up: Workspace,
    ws_down: Workspace,
    up: Vec<Interval>,
    down: Vec<Interval>,
    scratch_lo: Vec<f64>,
    scratch_hi: Vec<f64>,
    /// The current segment of the reference: its start, slope, start time; and the band.
    r0: Vec<f64>,
    slope: Vec<f64>,
    tk: f64,
    band: Vec<f64>,
    /// The stage's box, hulled with the band.
    boxed: Vec<f64>,
}

impl VectorField<()> for ControlledField<'_, '_> {
    fn eval(&mut self, s: &[f64], t: f64, _: &(), ds: &mut [f64]) {
        let n = self.emb.tape().n();
        // the stages see the clamped box too (otherwise a face held on the band would dip inside
        // it within a step, and the states it drives would be under-estimated)
        for i in 0..n {
            let r = self.r0[i] + (t - self.tk) * self.slope[i];
            self.boxed[i] = s[i].min(r - self.band[i]);
            self.boxed[n + i] = s[n + i].max(r + self.band[i]);
        }
        let (lo, hi) = self.boxed.split_at(n);
        let (dlo, dhi) = ds.split_at_mut(n);
        // lower faces under the inputs pushing up, upper faces under those pushing down (a state
        // no input acts on gets the same value from both)
        self.emb.eval(lo, hi, &self.up, t, &mut self.ws_up, dlo, &mut self.scratch_hi);
        self.emb.eval(lo, hi, &self.down, t, &mut self.ws_down, &mut self.scratch_lo, dhi);
        // eqs. 6.7-6.8: a face on the band moves no faster towards the reference than it does
        for i in 0..n {
            let r = self.r0[i] + (t - self.tk) * self.slope[i];
            if s[i] >= r - self.band[i] {
                dlo[i] = dlo[i].min(self.slope[i]);
            }
            if s[n + i] <= r + self.band[i] {
                dhi[i] = dhi[i].max(self.slope[i]);
            }
        }
    }
}

/// The controlled-invariant tube of `emb` from `[x0_lo, x0_hi]` around `reference` (`(steps + 1)
/// x n` samples, linear between them), with the inputs of `authority` and the clamp / `band`
/// described in the module docs. Steps, sub-steps, the `inflate` widening and the errors are those
/// of [`reach`]. With `stop = Some(eps)` the integration ends at the first sample at which an end
/// of the box is `eps` or more from the reference (eq. 6.13's `t_r`, kept as the last row): the
/// tube is then shorter than `steps` (its rows tell).
pub fn reach_controlled(
    emb: &Embedding,
    x0_lo: &[f64],
    x0_hi: &[f64],
    reference: &[f64],
    band: &[f64],
    authority: Authority,
    spec: &ReachSpec,
    stop: Option<f64>,
    watch: &Watch,
) -> Result<TubeData, ReachError> {
    let tape = emb.tape();
    let (n, m) = (tape.n(), tape.m());
    check_spec(spec)?;
    check_records_all(spec, "the controlled-invariant tube")?;
    check_problem(tape, &Problem { x0_lo, x0_hi, inputs: Inputs::constant(authority.up, authority.down) }, spec)?;
    if authority.up.len() != m || authority.down.len() != m || authority.up.iter().chain(authority.down).any(|v| !v.is_finite()) {
        return Err(ReachError::Args(format!("the inputs pushing up and down must be {m} finite values each")));
    }
    if reference.len() != (spec.steps + 1) * n || reference.iter().any(|v| !v.is_finite()) {
        return Err(ReachError::Args(format!("reference must have (steps + 1, n) = ({}, {n}) finite values", spec.steps + 1)));
    }
    if band.len() != n || band.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
        return Err(ReachError::Args(format!("band must be {n} finite values >= 0")));
    }
    let point = |v: &[f64]| v.iter().map(|&x| Interval::point(x)).collect::<Vec<_>>();
    let mut field = ControlledField {
        emb,
        ws_up: emb.workspace(),
        ws_down: emb.workspace(),
        up: point(authority.up),
        down: point(authority.down),
        scratch_lo: vec![0.0; n],
        scratch_hi: vec![0.0; n],
        r0: vec![0.0; n],
        slope: vec![0.0; n],
        tk: spec.t0,
        band: band.to_vec(),
        boxed: vec![0.0; 2 * n],
    };
    let micro = spec.substeps + 1;
    let h = spec.dt / micro as f64;
    let mut tube = TubeData::zeros(n, spec);
    let clamp = |s: &mut [f64], xr: &dyn Fn(usize) -> f64| {
        for i in 0..n {
            let r = xr(i);
            s[i] = s[i].min(r - band[i]);
            s[n + i] = s[n + i].max(r + band[i]);
        }
    };
    let mut s: Vec<f64> = x0_lo.iter().chain(x0_hi).copied().collect();
    clamp(&mut s, &|i| reference[i]);
    tube.lower[..n].copy_from_slice(&s[..n]);
    tube.upper[..n].copy_from_slice(&s[n..]);
    let mut prev = s.clone();
    let mut sc = Rk4Scratch::new(2 * n);
    for k in 0..spec.steps {
        if watch.stopped() {
            return Err(ReachError::Interrupted);
        }
        let tk = spec.t0 + k as f64 * spec.dt;
        let (r0, r1) = (&reference[k * n..(k + 1) * n], &reference[(k + 1) * n..(k + 2) * n]);
        field.r0.copy_from_slice(r0);
        for i in 0..n {
            field.slope[i] = (r1[i] - r0[i]) / spec.dt;
        }
        field.tk = tk;
        for jm in 0..micro {
            let t = tk + jm as f64 * h;
            std::mem::swap(&mut prev, &mut s);
            match spec.method {
                Method::Euler => euler_step(&mut field, &prev, &mut s, t, h, &(), &mut sc),
                Method::Rk4 | Method::Validated => rk4_step(&mut field, &prev, &mut s, t, h, &(), &mut sc),
            }
            if spec.inflate && s.iter().all(|v| v.is_finite()) {
                field.eval(&s, t + h, &(), &mut sc.tmp);
                for i in 0..n {
                    s[i] -= truncation_estimate(spec.method, h, &sc, i);
                    s[n + i] += truncation_estimate(spec.method, h, &sc, n + i);
                }
            }
            let a = (jm + 1) as f64 / micro as f64;
            clamp(&mut s, &|i| if jm + 1 == micro { r1[i] } else { r0[i] + a * (r1[i] - r0[i]) });
            check_box(&s, n, k + 1)?;
            tube.record_inner(&s, n, k, jm, spec);
        }
        tube.lower[(k + 1) * n..(k + 2) * n].copy_from_slice(&s[..n]);
        tube.upper[(k + 1) * n..(k + 2) * n].copy_from_slice(&s[n..]);
        if stop.is_some_and(|eps| leaves(&s, r1, eps)) {
            tube.truncate(k + 1, n, spec.substeps);
            break;
        }
    }
    Ok(tube)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bounds::Bounds;
    use crate::embed::DisturbanceMode;
    use crate::tape::Op::*;

    /// x0' = x1, x1' = u + w, |w| <= 1, u in [-3, 3], reference at rest at 0: the velocity's faces
    /// would move at +-(3 - 1) towards the reference, so they stay on the band; the position's
    /// faces move with the velocity's band only. Exact: x0 in +-(band0 + band1 t).
    #[test]
    fn double_integrator_stays_on_its_band() {
        let tape = Tape::new(vec![X(1), U(0), W(0), Add(1, 2)], vec![0, 3], 2, 1, 1, 0).unwrap();
        let b = Bounds::constant(&[Interval { lo: -1.0, hi: 1.0 }]);
        let emb = Embedding::new(&tape, &b, &[], DisturbanceMode::Face).unwrap();
        let steps = 100;
        let spec = ReachSpec { dt: 0.01, steps, substeps: 1, method: Method::Rk4, t0: 0.0, inflate: false, record: Record::All };
        let reference = vec![0.0; (steps + 1) * 2];
        let band = [0.0, 0.05];
        let t = reach_controlled(&emb, &[0.0, 0.0], &[0.0, 0.0], &reference, &band, Authority { up: &[3.0], down: &[-3.0] }, &spec, None, Watch::idle()).unwrap();
        for k in 0..=steps {
            let tk = 0.01 * k as f64;
            assert_eq!((t.lower[2 * k + 1], t.upper[2 * k + 1]), (-0.05, 0.05), "velocity at step {k}");
            assert!((t.upper[2 * k] - 0.05 * tk).abs() < 1e-12 && (t.lower[2 * k] + 0.05 * tk).abs() < 1e-12);
        }
        // too little authority (|u| <= 0.5 < |w|): the velocity's faces run away from the band
        let weak = reach_controlled(&emb, &[0.0, 0.0], &[0.0, 0.0], &reference, &band, Authority { up: &[0.5], down: &[-0.5] }, &spec, None, Watch::idle()).unwrap();
        assert!((weak.upper[2 * steps + 1] - (0.05 + 0.5 * 1.0)).abs() < 1e-9, "{}", weak.upper[2 * steps + 1]);
        // stopped at eq. 6.13's t_r: the position's faces reach 0.1 at t = 2 (step 200 of a longer run)
        let long = ReachSpec { steps: 400, ..spec };
        let reference = vec![0.0; 401 * 2];
        let t = reach_controlled(&emb, &[0.0, 0.0], &[0.0, 0.0], &reference, &band, Authority { up: &[3.0], down: &[-3.0] }, &long, Some(0.1), Watch::idle()).unwrap();
        let rows = t.lower.len() / 2;
        assert!((199..=201).contains(&(rows - 1)), "stopped after {} steps", rows - 1);
        assert!(t.upper[2 * (rows - 1)] >= 0.1 && t.upper[2 * (rows - 2)] < 0.1);
        assert_eq!(t.inner_lower.len(), (rows - 1) * 2);
        // bad arguments
        let bad = reach_controlled(&emb, &[0.0, 0.0], &[0.0, 0.0], &reference[..4], &band, Authority { up: &[3.0], down: &[-3.0] }, &spec, None, Watch::idle());
        assert!(matches!(bad, Err(ReachError::Args(_))));
        let bad = reach_controlled(&emb, &[0.0, 0.0], &[0.0, 0.0], &reference, &[0.0, -1.0], Authority { up: &[3.0], down: &[-3.0] }, &spec, None, Watch::idle());
        assert!(matches!(bad, Err(ReachError::Args(_))));
        let final_only = ReachSpec { record: Record::Final, ..long };
        let bad = reach_controlled(&emb, &[0.0, 0.0], &[0.0, 0.0], &reference, &band, Authority { up: &[3.0], down: &[-3.0] }, &final_only, None, Watch::idle());
        assert!(matches!(&bad, Err(ReachError::Args(e)) if e.contains("record")), "keeps every box: {bad:?}");
        // a stopped watch interrupts
        let stopped = Watch::new(false);
        stopped.stop();
        let r = reach_controlled(&emb, &[0.0, 0.0], &[0.0, 0.0], &reference, &band, Authority { up: &[3.0], down: &[-3.0] }, &long, None, &stopped);
        assert_eq!(r, Err(ReachError::Interrupted));
    }
}
