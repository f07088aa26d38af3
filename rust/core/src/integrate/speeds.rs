//! How fast the states can move over a tube's steps, for laws sampled every `T_s` and held
//! (`reachbox.rta`): the interval extension of `f` over the hull of each step's two boxes, the
//! step's inputs, the disturbance bounds over that hull and the step's time interval, against
//! the reference's slope over the step. Ch. 6's hold margins take the largest spread per state
//! ([`hold_speeds`]); ch. 7's held feedback law bounds `|x' - x_r'|` per step ([`feedback_rates`]).

use super::*;
use crate::bounds::Bounds;

/// `each(k, f over step k, slope of the reference over step k)` for the steps of the boxes
/// `lower` / `upper` (`times.len()` rows of n), the inputs of step k set by
/// `inputs(k, hull lower ends, hull upper ends, u)`.
#[allow(clippy::too_many_arguments)]
fn over_steps(
    tape: &Tape,
    bounds: &Bounds,
    params: &[f64],
    lower: &[f64],
    upper: &[f64],
    reference: &[f64],
    times: &[f64],
    dt: f64,
    mut inputs: impl FnMut(usize, &[f64], &[f64], &mut [Interval]) -> Result<(), String>,
    mut each: impl FnMut(usize, &[Interval], &[f64]) -> Result<(), String>,
) -> Result<(), String> {
    let (n, m, p) = (tape.n(), tape.m(), tape.p());
    let rows = times.len();
    if rows < 2 || lower.len() != rows * n || upper.len() != rows * n || reference.len() != rows * n {
        return Err(format!("at least one step of (steps + 1, n = {n}) boxes, reference and times"));
    }
    if bounds.p() != p || params.len() != tape.n_params() {
        return Err(format!("p = {p} disturbance bounds and the tape's {} parameters", tape.n_params()));
    }
    bounds.check_coords(n, m).map_err(|e| e.to_string())?;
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
            slope[i] = (reference[b + i] - reference[a + i]) / dt;
        }
        inputs(k, &h_lo, &h_hi, &mut u)?;
        for (j, wj) in w.iter_mut().enumerate() {
            let q = bounds.eval(j, &x, &u);
            *wj = Interval::new(q.lo, q.hi).map_err(|e| e.to_string())?;
        }
        tape.eval(&x, &u, &w, Interval::new(times[k], times[k + 1]).map_err(|e| e.to_string())?, params, &mut v);
        for (fi, &o) in f.iter_mut().zip(tape.outputs()) {
            *fi = v[o as usize];
        }
        each(k, &f, &slope)?;
    }
    Ok(())
}

/// Ch. 6's hold margins (`reachbox.rta.hold_margin`): per state the largest over the steps of
/// `max(f_hi, slope) - min(f_lo, slope)`, every input in `[u_lo, u_hi]`: how fast a state and its
/// faces can move apart. An error if there is no step or a value is not finite.
#[allow(clippy::too_many_arguments)]
pub fn hold_speeds(
    tape: &Tape,
    bounds: &Bounds,
    params: &[f64],
    lower: &[f64],
    upper: &[f64],
    reference: &[f64],
    times: &[f64],
    u_lo: &[f64],
    u_hi: &[f64],
    dt: f64,
) -> Result<Vec<f64>, String> {
    let m = tape.m();
    if u_lo.len() != m || u_hi.len() != m {
        return Err(format!("hold speeds: {m} input bounds"));
    }
    let ub: Vec<Interval> = u_lo.iter().zip(u_hi).map(|(&a, &b)| Interval::new(a, b)).collect::<Result<_, _>>().map_err(|e| e.to_string())?;
    let mut speed = vec![f64::NEG_INFINITY; tape.n()];
    over_steps(tape, bounds, params, lower, upper, reference, times, dt,
        |_, _, _, u| {
            u.copy_from_slice(&ub);
            Ok(())
        },
        |_, f, slope| {
            for (i, (fi, &s)) in f.iter().zip(slope).enumerate() {
                let v = fi.hi.max(s) - fi.lo.min(s);
                if !(v.is_finite() && fi.lo.is_finite() && fi.hi.is_finite() && s.is_finite()) {
                    return Err("the hold margin needs finite bounds of f over the tube".into());
                }
                speed[i] = speed[i].max(v);
            }
            Ok(())
        },
    )
    .map_err(|e| format!("hold speeds: {e}"))?;
    Ok(speed)
}

/// Ch. 7's held feedback law (`reachbox.rta.feedback_tube`): per step a bound of `|x' - x_r'|`,
/// `max(f_hi - slope, slope - f_lo)` with the closed-loop inputs `u_r - delta + K (x - x_r)` to
/// `u_r + delta + K (x - x_r)` over the step (`x - x_r` from the hull of the boxes against the
/// hull of the reference's two samples; `K` m x n row-major, `u_r` and `delta` (steps, m)):
/// (steps, n) row-major. An error if a bound is not finite.
#[allow(clippy::too_many_arguments)]
pub fn feedback_rates(
    tape: &Tape,
    bounds: &Bounds,
    params: &[f64],
    lower: &[f64],
    upper: &[f64],
    reference: &[f64],
    times: &[f64],
    u_ref: &[f64],
    delta: &[f64],
    gain: &[f64],
    dt: f64,
) -> Result<Vec<f64>, String> {
    let (n, m) = (tape.n(), tape.m());
    let steps = times.len().saturating_sub(1);
    if u_ref.len() != steps * m || delta.len() != steps * m || gain.len() != m * n {
        return Err(format!("feedback rates: u_r and delta (steps, m = {m}) and K (m, n = {n})"));
    }
    let (mut d_lo, mut d_hi) = (vec![0.0; n], vec![0.0; n]);
    let mut out = vec![0.0; steps * n];
    over_steps(tape, bounds, params, lower, upper, reference, times, dt,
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
                let v = (fi.hi - s).max(s - fi.lo);
                if !(v.is_finite() && fi.lo.is_finite() && fi.hi.is_finite() && s.is_finite()) {
                    return Err("the hold's error bound is not finite on this tube".into());
                }
                out[k * n + i] = v;
            }
            Ok(())
        },
    )
    .map_err(|e| format!("feedback rates: {e}"))?;
    Ok(out)
}
