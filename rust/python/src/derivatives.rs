//! Jacobians for `reachbox._core.Tape`: rows of variables `z = (x, u, w)` in, `(N, n, n + m + p)`
//! arrays out. The methods in `tape.rs` call these; the Python layer splits the columns.

use numpy::ndarray::{Array2, Array3};
use numpy::IntoPyArray;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use rayon::prelude::*;
use reachbox_core::deriv::jacobian::{self, Scratch};
use reachbox_core::interval::Interval;
use reachbox_core::tape::Tape;

use crate::convert::*;
use crate::errors::verr;

/// Rows below this are done on the calling thread (a control loop asks for one).
const PARALLEL_ROWS: usize = 64;

/// `out` filled row by row by `row(r, scratch, chunk)` (chunks of `width`), in parallel for big N.
fn per_row<T: Send, S>(rows: usize, width: usize, out: &mut [T], init: impl Fn() -> S + Sync + Send, row: impl Fn(usize, &mut S, &mut [T]) + Sync + Send) {
    if rows < PARALLEL_ROWS {
        let mut s = init();
        out.chunks_mut(width.max(1)).enumerate().for_each(|(r, o)| row(r, &mut s, o));
    } else {
        out.par_chunks_mut(width.max(1)).enumerate().for_each_init(init, |s, (r, o)| row(r, s, o));
    }
}

pub(crate) struct Rows {
    pub lo: Vec<f64>,
    pub hi: Vec<f64>,
    pub t: Vec<f64>,
    pub rows: usize,
}

/// Check `(N, n + m + p)` variable rows (lower and upper ends; equal for points) and `(N,)` times.
pub(crate) fn rows(tape: &Tape, lo: Vec<f64>, hi: Vec<f64>, shape: (usize, usize), t: Vec<f64>, what: &str) -> PyResult<Rows> {
    let vars = tape.n() + tape.m() + tape.p();
    let (rows, cols) = shape;
    if cols != vars || hi.len() != lo.len() || t.len() != rows {
        return Err(PyValueError::new_err(format!("{what}: expected variables ({rows}, {vars}) and t ({rows},)")));
    }
    for r in 0..rows {
        check_box(&lo[r * vars..(r + 1) * vars], &hi[r * vars..(r + 1) * vars], what)?;
    }
    if t.iter().any(|v| !v.is_finite()) {
        return Err(PyValueError::new_err(format!("{what}: t must be finite")));
    }
    Ok(Rows { lo, hi, t, rows })
}

fn interval_row(r: &Rows, k: usize, vars: usize) -> Vec<Interval> {
    (k * vars..(k + 1) * vars).map(|j| Interval { lo: r.lo[j], hi: r.hi[j] }).collect()
}

fn split<'py>(py: Python<'py>, out: Vec<Interval>, rows: usize, n: usize, vars: usize) -> (Arr3<'py>, Arr3<'py>) {
    let lo = out.iter().map(|i| i.lo).collect();
    let hi = out.iter().map(|i| i.hi).collect();
    (
        Array3::from_shape_vec((rows, n, vars), lo).unwrap().into_pyarray(py),
        Array3::from_shape_vec((rows, n, vars), hi).unwrap().into_pyarray(py),
    )
}

pub(crate) fn point<'py>(py: Python<'py>, tape: &Tape, z: Rows, params: Vec<f64>) -> PyResult<Arr3<'py>> {
    let (n, vars, rows) = (tape.n(), z.lo.len() / z.rows.max(1), z.rows);
    // per row: f(z) (n) then the Jacobian (n x vars); f is checked too: a model undefined at the
    // point (log of a negative) has a NaN value even where the derivative rule is finite
    let width = n + n * vars;
    let mut out = vec![0.0; rows * width];
    py.detach(|| {
        per_row(rows, width, &mut out, || Scratch::new(tape), |r, s, o| {
            let (f, jac) = o.split_at_mut(n);
            jacobian::point(tape, &z.lo[r * vars..(r + 1) * vars], z.t[r], &params, s, jac, Some(f))
        })
    });
    if let Some(k) = out.iter().position(|v| v.is_nan()) {
        let (r, e) = (k / width.max(1), k % width.max(1));
        let what = if e < n { format!("f[{e}] is NaN") } else { format!("entry {:?} is NaN", ((e - n) / vars, (e - n) % vars)) };
        return Err(PyValueError::new_err(format!("the Jacobian at point {r}: {what}: the model is not defined there")));
    }
    let jac: Vec<f64> = out.chunks(width.max(1)).flat_map(|c| c[n..].to_vec()).collect();
    Ok(Array3::from_shape_vec((rows, n, vars), jac).unwrap().into_pyarray(py))
}

pub(crate) fn bounds<'py>(py: Python<'py>, tape: &Tape, z: Rows, params: Vec<f64>) -> PyResult<(Arr3<'py>, Arr3<'py>)> {
    let (n, vars, rows) = (tape.n(), z.lo.len() / z.rows.max(1), z.rows);
    let mut out = vec![Interval::point(0.0); rows * n * vars];
    py.detach(|| {
        per_row(rows, n * vars, &mut out, || Scratch::new(tape), |r, s, o| {
            jacobian::bounds(tape, &interval_row(&z, r, vars), z.t[r], &params, s, o)
        })
    });
    Ok(split(py, out, rows, n, vars))
}

#[allow(clippy::type_complexity)]
pub(crate) fn mixed<'py>(
    py: Python<'py>,
    tape: &Tape,
    z: Rows,
    center: Vec<f64>,
    order: Vec<usize>,
    params: Vec<f64>,
) -> PyResult<(Arr3<'py>, Arr3<'py>, Arr2<'py>, Arr2<'py>)> {
    let (n, vars, rows) = (tape.n(), z.lo.len() / z.rows.max(1), z.rows);
    if center.len() != rows * vars {
        return Err(PyValueError::new_err(format!("center: expected ({rows}, {vars}) values")));
    }
    if !jacobian::is_permutation(&order, vars) {
        return Err(PyValueError::new_err(format!(
            "order must be a permutation of 0..{vars} (the n + m + p = {} + {} + {} variables), got {order:?}",
            tape.n(),
            tape.m(),
            tape.p()
        )));
    }
    // (N, n) centre values then (N, n, vars) columns, one chunk per row
    let width = n + n * vars;
    let mut out = vec![Interval::point(0.0); rows * width];
    let status = py.detach(|| {
        let err = std::sync::Mutex::new(None);
        per_row(rows, width, &mut out, || Scratch::new(tape), |r, s, o| {
            let (fc, m) = o.split_at_mut(n);
            let c = &center[r * vars..(r + 1) * vars];
            if let Err(e) = jacobian::mixed(tape, &interval_row(&z, r, vars), c, Some(&order), z.t[r], &params, s, m, Some(fc)) {
                let mut slot = err.lock().unwrap();
                if slot.is_none() {
                    *slot = Some(if rows > 1 { format!("box {r}: {e}") } else { e.to_string() });
                }
            }
        });
        err.into_inner().unwrap()
    });
    if let Some(e) = status {
        return Err(verr(e));
    }
    let fc: Vec<Interval> = out.chunks(width.max(1)).flat_map(|c| c[..n].to_vec()).collect();
    let m: Vec<Interval> = out.chunks(width.max(1)).flat_map(|c| c[n..].to_vec()).collect();
    let (mlo, mhi) = split(py, m, rows, n, vars);
    Ok((
        mlo,
        mhi,
        Array2::from_shape_vec((rows, n), fc.iter().map(|i| i.lo).collect()).unwrap().into_pyarray(py),
        Array2::from_shape_vec((rows, n), fc.iter().map(|i| i.hi).collect()).unwrap().into_pyarray(py),
    ))
}
