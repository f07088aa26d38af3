//! Numpy arrays in and out, and the size / finiteness checks that keep the core in bounds.

use numpy::{PyArray2, PyArray3, PyArrayDyn, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3, PyReadonlyArrayDyn};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use reachbox_core::interval::Interval;
use reachbox_core::tape::Tape;

pub(crate) fn slice<'a>(a: &'a PyReadonlyArray1<f64>, name: &str) -> PyResult<&'a [f64]> {
    a.as_slice().map_err(|_| PyValueError::new_err(format!("{name} must be a contiguous float64 array")))
}

pub(crate) fn flat2(a: &PyReadonlyArray2<f64>, name: &str) -> PyResult<(Vec<f64>, usize, usize)> {
    let v = a.as_array();
    let (r, c) = v.dim();
    let data: Vec<f64> = v.iter().copied().collect();
    if data.iter().any(|x| x.is_nan()) {
        return Err(PyValueError::new_err(format!("{name} contains NaN")));
    }
    Ok((data, r, c))
}

pub(crate) fn flat3(a: &PyReadonlyArray3<f64>) -> (Vec<f64>, [usize; 3]) {
    let v = a.as_array();
    let (x, y, z) = v.dim();
    (v.iter().copied().collect(), [x, y, z])
}

pub(crate) type Arr2<'py> = Bound<'py, PyArray2<f64>>;
pub(crate) type Arr3<'py> = Bound<'py, PyArray3<f64>>;
pub(crate) type ArrD<'py> = Bound<'py, PyArrayDyn<f64>>;

pub(crate) fn check_params(tape: &Tape, params: &[f64]) -> PyResult<()> {
    if params.len() != tape.n_params() {
        return Err(PyValueError::new_err(format!("expected {} parameter values, got {}", tape.n_params(), params.len())));
    }
    if params.iter().any(|v| !v.is_finite()) {
        return Err(PyValueError::new_err("parameter values must be finite"));
    }
    Ok(())
}

pub(crate) fn check_box(lo: &[f64], hi: &[f64], what: &str) -> PyResult<()> {
    for (j, (&a, &b)) in lo.iter().zip(hi).enumerate() {
        if !(a.is_finite() && b.is_finite()) {
            return Err(PyValueError::new_err(format!("{what}: entry {j} is not finite ({a}, {b})")));
        }
        if a > b {
            return Err(PyValueError::new_err(format!("{what}: lower {a} > upper {b} at entry {j}")));
        }
    }
    Ok(())
}

/// The input schedules (R, rows, m), lower and upper: finite and ordered. The Python layer leaves
/// this check of a point schedule to here (one pass, no numpy calls), so the messages are its own.
pub(crate) fn check_inputs(lo: &[f64], hi: &[f64], shape: [usize; 3]) -> PyResult<()> {
    let at = |j: usize| {
        let (r, k, i) = (j / (shape[1] * shape[2]).max(1), j / shape[2].max(1) % shape[1].max(1), j % shape[2].max(1));
        let problem = if shape[0] > 1 { format!("problem {r}, ") } else { String::new() };
        // (a schedule of one row holds for every step)
        let step = if shape[1] > 1 { format!("step {k}, ") } else { String::new() };
        format!("{problem}{step}input {i}")
    };
    for (j, (&a, &b)) in lo.iter().zip(hi).enumerate() {
        if a.is_nan() || b.is_nan() {
            return Err(PyValueError::new_err(format!("u contains NaN (at {})", at(j))));
        }
        if !(a.is_finite() && b.is_finite()) {
            return Err(PyValueError::new_err(format!("u must be finite (at {}: {a}, {b})", at(j))));
        }
        if a > b {
            return Err(PyValueError::new_err(format!("u: lower end above upper end (at {}: {a} > {b})", at(j))));
        }
    }
    Ok(())
}

pub(crate) fn input_row(lo: &[f64], hi: &[f64], m: usize) -> PyResult<Vec<Interval>> {
    if lo.len() != m || hi.len() != m {
        return Err(PyValueError::new_err(format!("input interval must have {m} entries")));
    }
    // (the Python layer leaves a float64 point's finiteness to this check, as for tubes)
    check_inputs(lo, hi, [1, 1, m])?;
    lo.iter().zip(hi).map(|(&a, &b)| Interval::new(a, b).map_err(|e| PyValueError::new_err(format!("input interval: {e}")))).collect()
}

pub(crate) fn same_shape(a: &PyReadonlyArrayDyn<f64>, b: &PyReadonlyArrayDyn<f64>, what: &str) -> PyResult<Vec<usize>> {
    if a.as_array().shape() != b.as_array().shape() {
        return Err(PyValueError::new_err(format!("{what}: arguments must have the same shape (broadcast them first)")));
    }
    Ok(a.as_array().shape().to_vec())
}

pub(crate) fn no_nan(v: &[f64], what: &str) -> PyResult<()> {
    if v.iter().any(|x| x.is_nan()) {
        return Err(PyValueError::new_err(format!("{what}: argument contains NaN")));
    }
    Ok(())
}

/// A single tube's initial box (n,): finite, ordered.
pub(crate) fn initial_box(lo: &PyReadonlyArray1<f64>, hi: &PyReadonlyArray1<f64>, n: usize) -> PyResult<(Vec<f64>, Vec<f64>)> {
    let (xl, xh) = (slice(lo, "initial lower")?.to_vec(), slice(hi, "initial upper")?.to_vec());
    if xl.len() != n || xh.len() != n {
        return Err(PyValueError::new_err(format!("the initial box must have {n} entries")));
    }
    check_box(&xl, &xh, "initial box")?;
    Ok((xl, xh))
}

/// A single tube's zero-order-hold inputs (1 or steps, m), lower and upper (`hi` None: points):
/// (lower, upper, rows), checked.
pub(crate) fn input_schedule(lo: &PyReadonlyArray2<f64>, hi: Option<&PyReadonlyArray2<f64>>, m: usize, steps: usize) -> PyResult<(Vec<f64>, Vec<f64>, usize)> {
    let (ul, rows, cm) = flat2(lo, "u")?;
    let uh = match hi {
        Some(hi) => {
            let (uh, rows2, _) = flat2(hi, "u upper")?;
            if rows2 != rows || uh.len() != ul.len() {
                return Err(PyValueError::new_err("u lower and upper differ in shape"));
            }
            uh
        }
        None => ul.clone(),
    };
    if cm != m || (rows != 1 && rows != steps) {
        return Err(PyValueError::new_err(format!("u must have shape (1 or steps, {m}), got ({rows}, {cm})")));
    }
    check_inputs(&ul, &uh, [1, rows, m])?;
    Ok((ul, uh, rows))
}
