//! Point trajectories of the true system: fine fixed-step RK4 of the tape on points, batched.

use super::step::*;
use super::*;
use crate::means::PosteriorMeans;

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
    let (m, p) = (tape.m(), tape.p());
    if x0.len() != tape.n() || u.len() != u_rows * m || w.len() != w_rows * p {
        return Err(SimError::Args("simulate: array sizes do not match n, m, p".into()));
    }
    let row = |k: usize, rows: usize| if rows <= 1 { 0 } else { k.min(rows - 1) };
    run(tape, params, x0, dt, steps, substeps, t0, record, out, watch, |k, _, _, uk, wk| {
        let (ur, wr) = (row(k, u_rows), row(k, w_rows));
        uk.copy_from_slice(&u[ur * m..ur * m + m]);
        wk.copy_from_slice(&w[wr * p..wr * p + p]);
    })
}

/// [`simulate_into`] of a tape without inputs (m = 0) whose disturbances are the posterior means
/// `means` at every RK4 stage's state and time (a reference rolled out with the GP means).
#[allow(clippy::too_many_arguments)]
pub fn simulate_means_into(
    tape: &Tape,
    params: &[f64],
    means: &mut PosteriorMeans,
    x0: &[f64],
    dt: f64,
    steps: usize,
    substeps: usize,
    t0: f64,
    record: Record,
    out: &mut [f64],
    watch: &Watch,
) -> Result<(), SimError> {
    if tape.m() != 0 || means.p() != tape.p() || x0.len() != tape.n() || means.max_state().is_some_and(|j| j >= tape.n()) {
        return Err(SimError::Args(format!(
            "simulate with means: the tape must have no inputs and p = {} disturbances, the means' coordinates states \
             of the n = {} (and x0 n values)",
            means.p(),
            tape.n()
        )));
    }
    run(tape, params, x0, dt, steps, substeps, t0, record, out, watch, |_, st, t, _, wk| means.eval(st, t, wk))
}

/// The RK4 loop of the point simulations; `inputs(k, stage_state, t, u, w)` sets the inputs and
/// disturbances of each stage of step `k`.
#[allow(clippy::too_many_arguments)]
fn run(
    tape: &Tape,
    params: &[f64],
    x0: &[f64],
    dt: f64,
    steps: usize,
    substeps: usize,
    t0: f64,
    record: Record,
    out: &mut [f64],
    watch: &Watch,
    mut inputs: impl FnMut(usize, &[f64], f64, &mut [f64], &mut [f64]),
) -> Result<(), SimError> {
    let (n, m, p) = (tape.n(), tape.m(), tape.p());
    if params.len() != tape.n_params() {
        return Err(SimError::Args(format!("expected {} parameter values, got {}", tape.n_params(), params.len())));
    }
    if !(dt.is_finite() && dt > 0.0) || substeps == 0 {
        return Err(SimError::Args(format!("dt must be positive and substeps >= 1, got dt = {dt}, substeps = {substeps}")));
    }
    if record == Record::Every(0) || out.len() != record.rows(steps) * n {
        return Err(SimError::Args("simulate: out is not sized for the record".into()));
    }
    let h = dt / substeps as f64;
    let mut v = vec![0.0; tape.len()];
    let (mut uk, mut wk) = (vec![0.0; m], vec![0.0; p]);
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
            let mut field = |st: &[f64], t: f64, _: &(), ds: &mut [f64]| {
                inputs(k, st, t, &mut uk, &mut wk);
                tape.eval_point_outputs(st, &uk, &wk, t, params, &mut v, ds);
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
