//! Point trajectories of the true system: fine fixed-step RK4 of the tape on points, batched.

use super::step::*;
use super::*;

#[derive(Clone, Debug, PartialEq)]
pub enum SimError {
    NotFinite { step: usize, state: usize },
    /// Stopped through its [`Watch`].
    Interrupted,
    Args(String),
}

impl fmt::Display for SimError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SimError::NotFinite { step, state } => write!(
                f,
                "the trajectory became NaN or infinite in state {state} at step {step} \
                 (a function outside its domain, a division by 0, or a diverging system)"
            ),
            SimError::Interrupted => write!(f, "interrupted"),
            SimError::Args(s) => write!(f, "{s}"),
        }
    }
}

impl std::error::Error for SimError {}

/// Point trajectory of the tape: `steps` steps of `dt`, each integrated with `substeps` RK4
/// micro-steps with `u` and `w` held (zero-order hold; `rows == 1` means constant). Returns the
/// `(steps + 1, n)` samples, row-major.
#[allow(clippy::too_many_arguments)]
pub fn simulate(
    tape: &Tape,
    params: &[f64],
    x0: &[f64],
    u: &[f64],
    u_rows: usize,
    w: &[f64],
    w_rows: usize,
    dt: f64,
    steps: usize,
    substeps: usize,
    t0: f64,
) -> Result<Vec<f64>, SimError> {
    let mut out = vec![0.0; (steps + 1) * tape.n()];
    simulate_into(tape, params, x0, u, u_rows, w, w_rows, dt, steps, substeps, t0, Record::All, &mut out, Watch::idle())?;
    Ok(out)
}

/// [`simulate`] keeping the samples `record` names, written to `out` (`record.rows(steps) * n`
/// values), stopped and counted through `watch` (stopped: [`SimError::Interrupted`], `out` holds
/// the rows written so far).
#[allow(clippy::too_many_arguments)]
pub fn simulate_into(
    tape: &Tape,
    params: &[f64],
    x0: &[f64],
    u: &[f64],
    u_rows: usize,
    w: &[f64],
    w_rows: usize,
    dt: f64,
    steps: usize,
    substeps: usize,
    t0: f64,
    record: Record,
    out: &mut [f64],
    watch: &Watch,
) -> Result<(), SimError> {
    let (n, m, p) = (tape.n(), tape.m(), tape.p());
    if params.len() != tape.n_params() {
        return Err(SimError::Args(format!("expected {} parameter values, got {}", tape.n_params(), params.len())));
    }
    if x0.len() != n || u.len() != u_rows * m || w.len() != w_rows * p {
        return Err(SimError::Args("simulate: array sizes do not match n, m, p".into()));
    }
    if !(dt.is_finite() && dt > 0.0) || substeps == 0 {
        return Err(SimError::Args(format!("dt must be positive and substeps >= 1, got dt = {dt}, substeps = {substeps}")));
    }
    if record == Record::Every(0) || out.len() != record.rows(steps) * n {
        return Err(SimError::Args("simulate: out is not sized for the record".into()));
    }
    let h = dt / substeps as f64;
    let mut v = vec![0.0; tape.len()];
    let mut s = x0.to_vec();
    let mut next = s.clone();
    let mut keep = |k: usize, s: &[f64]| {
        if let Some(r) = record.row(k, steps) {
            out[r * n..r * n + n].copy_from_slice(s);
        }
    };
    keep(0, &s);
    let mut sc = Rk4Scratch::new(n);
    let mut blocks = Blocks::new(watch, steps, 1);
    while let Some(block) = blocks.next_block().map_err(|_| SimError::Interrupted)? {
        for k in block {
            let ur = if u_rows <= 1 { 0 } else { k.min(u_rows - 1) };
            let wr = if w_rows <= 1 { 0 } else { k.min(w_rows - 1) };
            let uk = &u[ur * m..ur * m + m];
            let wk = &w[wr * p..wr * p + p];
            let mut field = |st: &[f64], t: f64, _: &(), ds: &mut [f64]| {
                tape.eval_point_outputs(st, uk, wk, t, params, &mut v, ds);
            };
            for j in 0..substeps {
                std::mem::swap(&mut s, &mut next);
                rk4_step(&mut field, &next, &mut s, t0 + k as f64 * dt + j as f64 * h, h, &(), &mut sc);
            }
            if let Some(i) = s.iter().position(|x| !x.is_finite()) {
                blocks.finish();
                return Err(SimError::NotFinite { step: k + 1, state: i });
            }
            keep(k + 1, &s);
        }
    }
    Ok(())
}
