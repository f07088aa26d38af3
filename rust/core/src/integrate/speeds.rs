//! How fast the states can move over a tube's steps, for laws sampled every `T_s` and held
//! (`reachbox.rta`): the interval extension of `f` over the hull of each step's two boxes, the
//! step's inputs, the disturbance bounds over that hull and the step's time interval, against
//! the reference's slope over the step. Ch. 6's hold margins take the largest spread per state
//! ([`TubeSteps::hold_speeds`]); ch. 7's held feedback law bounds `|x' - x_r'|` per step
//! ([`TubeSteps::feedback_rates`]).

use super::*;
use crate::bounds::Bounds;

/// A tube's steps as [`hold_speeds`](TubeSteps::hold_speeds) and
/// [`feedback_rates`](TubeSteps::feedback_rates) read them: the boxes `lower` / `upper` and the
/// `reference` (`times.len()` rows of n each, row-major), the sample `times`, the step `dt`, and
/// the model with its disturbance bounds and parameters: `bounds[i]` over steps `i every ..
/// (i + 1) every` (the last one past the list: one bounds for a whole tube, or a tube in pieces,
/// see [`super::mixed::reach_mixed_pieces`]).
pub struct TubeSteps<'a> {
    pub tape: &'a Tape,
    pub bounds: &'a [&'a Bounds],
    pub every: usize,
    pub params: &'a [f64],
    pub lower: &'a [f64],
    pub upper: &'a [f64],
    pub reference: &'a [f64],
    pub times: &'a [f64],
    pub dt: f64,
}

impl TubeSteps<'_> {
    /// `each(k, f over step k, slope of the reference over step k)` (both finite, else an error),
    /// the inputs of step k set by `inputs(k, hull lower ends, hull upper ends, u)`.
    fn over(
        &self,
        mut inputs: impl FnMut(usize, &[f64], &[f64], &mut [Interval]) -> Result<(), String>,
        mut each: impl FnMut(usize, &[Interval], &[f64]),
    ) -> Result<(), String> {
        let (tape, bounds) = (self.tape, self.bounds);
        let (n, m, p) = (tape.n(), tape.m(), tape.p());
        let (lower, upper, reference, times) = (self.lower, self.upper, self.reference, self.times);
        let rows = times.len();
        if rows < 2 || lower.len() != rows * n || upper.len() != rows * n || reference.len() != rows * n {
            return Err(format!("at least one step of (steps + 1, n = {n}) boxes, reference and times"));
        }
        if bounds.is_empty() || self.every == 0 || bounds.iter().any(|b| b.p() != p) || self.params.len() != tape.n_params() {
            return Err(format!("one or more sets of p = {p} disturbance bounds, a piece length >= 1 and the tape's {} parameters", tape.n_params()));
        }
        for b in bounds {
            b.check_coords(n, m).map_err(|e| e.to_string())?;
        }
        let z = Interval::point(0.0);
        let (mut x, mut u, mut w) = (vec![z; n], vec![z; m], vec![z; p]);
        let (mut h_lo, mut h_hi, mut slope) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        let mut v = vec![z; tape.len()];
        let mut f = vec![z; n];
        for k in 0..rows - 1 {
            let (a, b) = (k * n, (k + 1) * n);
            for i in 0..n {
                h_lo[i] = lower[a + i].min(lower[b + i]);
                h_hi[i] = upper[a + i].max(upper[b + i]);
                x[i] = Interval::new(h_lo[i], h_hi[i]).map_err(|e| e.to_string())?;
                slope[i] = (reference[b + i] - reference[a + i]) / self.dt;
            }
            inputs(k, &h_lo, &h_hi, &mut u)?;
            let piece = bounds[(k / self.every).min(bounds.len() - 1)];
            for (j, wj) in w.iter_mut().enumerate() {
                let q = piece.eval(j, &x, &u);
                *wj = Interval::new(q.lo, q.hi).map_err(|e| e.to_string())?;
            }
            tape.eval(&x, &u, &w, Interval::new(times[k], times[k + 1]).map_err(|e| e.to_string())?, self.params, &mut v);
            for (fi, &o) in f.iter_mut().zip(tape.outputs()) {
                *fi = v[o as usize];
            }
            if f.iter().any(|fi| !(fi.lo.is_finite() && fi.hi.is_finite())) || slope.iter().any(|s| !s.is_finite()) {
                return Err(format!("f or the reference's slope is not finite over step {k}"));
            }
            each(k, &f, &slope);
        }
        Ok(())
    }

    /// Ch. 6's hold margins (`reachbox.rta.hold_margin`): per state the largest over the steps of
    /// `max(f_hi, slope) - min(f_lo, slope)`, every input in `[u_lo, u_hi]`: how fast a state and
    /// its faces can move apart. An error if there is no step or a value is not finite.
    pub fn hold_speeds(&self, u_lo: &[f64], u_hi: &[f64]) -> Result<Vec<f64>, String> {
        let m = self.tape.m();
        if u_lo.len() != m || u_hi.len() != m {
            return Err(format!("hold speeds: {m} input bounds"));
        }
        let ub: Vec<Interval> =
            u_lo.iter().zip(u_hi).map(|(&a, &b)| Interval::new(a, b)).collect::<Result<_, _>>().map_err(|e| e.to_string())?;
        let mut speed = vec![f64::NEG_INFINITY; self.tape.n()];
        self.over(
            |_, _, _, u| {
                u.copy_from_slice(&ub);
                Ok(())
            },
            |_, f, slope| {
                for ((sp, fi), &s) in speed.iter_mut().zip(f).zip(slope) {
                    *sp = sp.max(fi.hi.max(s) - fi.lo.min(s));
                }
            },
        )
        .map_err(|e| format!("hold speeds: {e}"))?;
        if speed.iter().any(|v| !v.is_finite()) {
            return Err("hold speeds: the hold margin needs finite bounds of f over the tube".into());
        }
        Ok(speed)
    }

    /// Ch. 7's held feedback law (`reachbox.rta.feedback_tube`): per step a bound of
    /// `|x' - x_r'|`, `max(f_hi - slope, slope - f_lo)` with the closed-loop inputs
    /// `u_r - delta + K (x - x_r)` to `u_r + delta + K (x - x_r)` over the step (`x - x_r` from the
    /// hull of the boxes against the hull of the reference's two samples; `K` m x n row-major,
    /// `u_r` and `delta` (steps, m)): (steps, n) row-major. An error if a bound is not finite.
    pub fn feedback_rates(&self, u_ref: &[f64], delta: &[f64], gain: &[f64]) -> Result<Vec<f64>, String> {
        let (n, m) = (self.tape.n(), self.tape.m());
        let reference = self.reference;
        let steps = self.times.len().saturating_sub(1);
        if u_ref.len() != steps * m || delta.len() != steps * m || gain.len() != m * n {
            return Err(format!("feedback rates: u_r and delta (steps, m = {m}) and K (m, n = {n})"));
        }
        let (mut d_lo, mut d_hi) = (vec![0.0; n], vec![0.0; n]);
        let mut out = vec![0.0; steps * n];
        self.over(
            |k, h_lo, h_hi, u| {
                let (a, b) = (k * n, (k + 1) * n);
                for i in 0..n {
                    d_lo[i] = h_lo[i] - reference[a + i].max(reference[b + i]);
                    d_hi[i] = h_hi[i] - reference[a + i].min(reference[b + i]);
                }
                for (j, uj) in u.iter_mut().enumerate() {
                    let row = &gain[j * n..(j + 1) * n];
                    // K (x - x_r) over the box: the positive gains at the low ends for the low end
                    let (mut lo_p, mut lo_m, mut hi_p, mut hi_m) = (0.0, 0.0, 0.0, 0.0);
                    for i in 0..n {
                        let (kp, km) = (row[i].max(0.0), row[i].min(0.0));
                        lo_p += d_lo[i] * kp;
                        lo_m += d_hi[i] * km;
                        hi_p += d_hi[i] * kp;
                        hi_m += d_lo[i] * km;
                    }
                    let (r, e) = (u_ref[k * m + j], delta[k * m + j]);
                    *uj = Interval::new(r - e + lo_p + lo_m, r + e + hi_p + hi_m).map_err(|e| e.to_string())?;
                }
                Ok(())
            },
            |k, f, slope| {
                for (i, (fi, &s)) in f.iter().zip(slope).enumerate() {
                    out[k * n + i] = (fi.hi - s).max(s - fi.lo);
                }
            },
        )
        .map_err(|e| format!("feedback rates: {e}"))?;
        if out.iter().any(|v| !v.is_finite()) {
            return Err("feedback rates: the hold's error bound is not finite on this tube".into());
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tape::Op::*;

    /// x' = u + w, |w| <= 0.5, u in [-1, 2], a reference moving at slope 1: f over every step is
    /// [-1.5, 2.5], so the hold speed is max(2.5, 1) - min(-1.5, 1) = 4; with the gain K = -1 and no widening
    /// the rate bound is that of u_r + K (x - x_r) over the step's hull.
    #[test]
    fn speeds_and_rates_of_a_scalar_tube() {
        let tape = Tape::new(vec![U(0), W(0), Add(0, 1)], vec![2], 1, 1, 1, 0).unwrap();
        let bounds = Bounds::constant(&[Interval { lo: -0.5, hi: 0.5 }]);
        let (times, reference) = ([0.0, 0.1, 0.2], [0.0, 0.1, 0.2]);
        let (lower, upper) = ([0.0, 0.05, 0.1], [0.0, 0.15, 0.3]);
        let steps = TubeSteps { tape: &tape, bounds: &[&bounds], every: 1, params: &[], lower: &lower, upper: &upper, reference: &reference, times: &times, dt: 0.1 };
        let v = steps.hold_speeds(&[-1.0], &[2.0]).unwrap();
        assert!((v[0] - 4.0).abs() < 1e-12, "{v:?}");
        // step 0: x in [0, 0.15], x_r in [0, 0.1]: x - x_r in [-0.1, 0.15], K (x - x_r) in [-0.15, 0.1]
        let r = steps.feedback_rates(&[1.0, 1.0], &[0.0, 0.0], &[-1.0]).unwrap();
        let (f_lo, f_hi) = (1.0 - 0.15 - 0.5, 1.0 + 0.1 + 0.5);
        assert!((r[0] - (f_hi - 1.0f64).max(1.0 - f_lo)).abs() < 1e-12, "{r:?}");
        // bounds per piece of one step: the second step sees |w| <= 2, its rate 1.5 more
        let wide = Bounds::constant(&[Interval { lo: -2.0, hi: 2.0 }]);
        let both = [&bounds, &wide];
        let pieces = TubeSteps { bounds: &both, every: 1, ..steps }.feedback_rates(&[1.0, 1.0], &[0.0, 0.0], &[-1.0]).unwrap();
        assert!(pieces[0] == r[0] && (pieces[1] - r[1] - 1.5).abs() < 1e-12, "{pieces:?} {r:?}");
        assert!(TubeSteps { bounds: &[], ..steps }.hold_speeds(&[-1.0], &[2.0]).is_err());
        // no step, a non-finite tube, mismatched inputs: errors, not panics
        let one = TubeSteps { lower: &lower[..1], upper: &upper[..1], reference: &reference[..1], times: &times[..1], ..steps };
        assert!(one.hold_speeds(&[-1.0], &[2.0]).is_err());
        // (f does not read x here: an unbounded reference makes the slope infinite)
        let inf = [0.0, f64::INFINITY, 0.3];
        assert!(TubeSteps { reference: &inf, ..steps }.hold_speeds(&[-1.0], &[2.0]).is_err());
        assert!(TubeSteps { reference: &inf, ..steps }.feedback_rates(&[1.0, 1.0], &[0.0, 0.0], &[-1.0]).is_err());
        assert!(steps.feedback_rates(&[1.0], &[0.0, 0.0], &[-1.0]).is_err());
    }
}
