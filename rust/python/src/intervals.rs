//! Elementwise interval functions and the tight decompositions `d_sin`, `d_cos`, `d_mul`.

use numpy::ndarray::{ArrayD, IxDyn};
use numpy::{IntoPyArray, PyArrayDyn, PyReadonlyArray1, PyReadonlyArrayDyn};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use crate::convert::*;
use reachbox_core::decomp;
use reachbox_core::interval::Interval;

pub(crate) fn oriented<'py>(
    py: Python<'py>,
    x: PyReadonlyArrayDyn<f64>,
    xhat: PyReadonlyArrayDyn<f64>,
    f: fn(f64, f64) -> f64,
    what: &str,
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let shape = same_shape(&x, &xhat, what)?;
    let a: Vec<f64> = x.as_array().iter().copied().collect();
    let b: Vec<f64> = xhat.as_array().iter().copied().collect();
    no_nan(&a, what)?;
    no_nan(&b, what)?;
    let out: Vec<f64> = a.iter().zip(&b).map(|(&p, &q)| f(p, q)).collect();
    Ok(ArrayD::from_shape_vec(IxDyn(&shape), out).unwrap().into_pyarray(py))
}

#[pyfunction]
pub(crate) fn d_sin<'py>(py: Python<'py>, x: PyReadonlyArrayDyn<f64>, xhat: PyReadonlyArrayDyn<f64>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    oriented(py, x, xhat, decomp::d_sin, "d_sin")
}

#[pyfunction]
pub(crate) fn d_cos<'py>(py: Python<'py>, x: PyReadonlyArrayDyn<f64>, xhat: PyReadonlyArrayDyn<f64>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    oriented(py, x, xhat, decomp::d_cos, "d_cos")
}

/// d^{b1 b2}: arrays b1, b2, bhat1, bhat2 of one shape.
#[pyfunction]
pub(crate) fn d_mul<'py>(
    py: Python<'py>,
    b1: PyReadonlyArrayDyn<f64>,
    b2: PyReadonlyArrayDyn<f64>,
    bh1: PyReadonlyArrayDyn<f64>,
    bh2: PyReadonlyArrayDyn<f64>,
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let shape = same_shape(&b1, &b2, "d_mul")?;
    same_shape(&b1, &bh1, "d_mul")?;
    same_shape(&b1, &bh2, "d_mul")?;
    let cols: Vec<Vec<f64>> = [&b1, &b2, &bh1, &bh2].iter().map(|a| a.as_array().iter().copied().collect()).collect();
    for c in &cols {
        no_nan(c, "d_mul")?;
    }
    let mut out = Vec::with_capacity(cols[0].len());
    for i in 0..cols[0].len() {
        match decomp::d_mul([cols[0][i], cols[1][i]], [cols[2][i], cols[3][i]]) {
            Some(v) => out.push(v),
            None => {
                return Err(PyValueError::new_err(format!(
                    "d_mul: b = ({}, {}) and bhat = ({}, {}) at flat index {i} are not ordered (need b <= bhat or bhat <= b componentwise)",
                    cols[0][i], cols[1][i], cols[2][i], cols[3][i]
                )))
            }
        }
    }
    Ok(ArrayD::from_shape_vec(IxDyn(&shape), out).unwrap().into_pyarray(py))
}

/// Apply one interval function elementwise: `name` is any non-leaf op of the op table (`OP_INFO`;
/// `powi` / `powf` take their exponent as `k`, binary ops their second interval in lo2 / hi2), or
/// `recip`. Used by the property tests and available for users' own bounds.
#[pyfunction]
#[pyo3(signature = (name, lo, hi, lo2=None, hi2=None, k=0.0))]
pub(crate) fn interval_op<'py>(
    py: Python<'py>,
    name: &str,
    lo: PyReadonlyArray1<f64>,
    hi: PyReadonlyArray1<f64>,
    lo2: Option<PyReadonlyArray1<f64>>,
    hi2: Option<PyReadonlyArray1<f64>>,
    k: f64,
) -> PyResult<(Bound<'py, numpy::PyArray1<f64>>, Bound<'py, numpy::PyArray1<f64>>)> {
    let a = lo.as_array().to_vec();
    let b = hi.as_array().to_vec();
    if a.len() != b.len() {
        return Err(PyValueError::new_err("interval_op: lo and hi differ in length"));
    }
    let second = match (lo2, hi2) {
        (Some(l), Some(h)) => Some((l.as_array().to_vec(), h.as_array().to_vec())),
        (None, None) => None,
        _ => return Err(PyValueError::new_err("interval_op: give both lo2 and hi2")),
    };
    // any non-leaf op of the table (its interval rule), plus the reciprocal
    let op = match name {
        "recip" => None,
        _ => match reachbox_core::ops::info_by_name(name) {
            // the op's constant (powi's integer exponent, powf's) is checked by its decoder
            Some(i) if i.arity > 0 => Some(reachbox_core::Op::from_code(i.code, 0, 1, k).ok_or_else(|| {
                PyValueError::new_err(format!("interval_op: {name} cannot take k = {k} (powi needs an integer k)"))
            })?),
            _ => return Err(PyValueError::new_err(format!("interval_op: unknown function {name:?}"))),
        },
    };
    let binary = op.is_some_and(|o| o.args().1 == 2);
    let mut ol = Vec::with_capacity(a.len());
    let mut oh = Vec::with_capacity(a.len());
    for i in 0..a.len() {
        let x = Interval::new(a[i], b[i]).map_err(|e| PyValueError::new_err(format!("interval_op: element {i}: {e}")))?;
        let y = if binary {
            let (l2, h2) = second.as_ref().ok_or_else(|| PyValueError::new_err(format!("interval_op: {name} needs lo2 and hi2")))?;
            if l2.len() != a.len() || h2.len() != a.len() {
                return Err(PyValueError::new_err("interval_op: second interval array differs in length"));
            }
            Interval::new(l2[i], h2[i]).map_err(|e| PyValueError::new_err(format!("interval_op: element {i} of the second interval: {e}")))?
        } else {
            x
        };
        let r = match op {
            Some(op) => reachbox_core::ops::apply(op, x, y),
            None => x.recip(),
        };
        ol.push(r.lo);
        oh.push(r.hi);
    }
    Ok((numpy::PyArray1::from_vec(py, ol), numpy::PyArray1::from_vec(py, oh)))
}
