//! Tube MPC's separation margins (`reachbox.mpc.Avoid`): arrays in, `reachbox_core::margins` out.

use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray2, PyReadonlyArray3};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use reachbox_core::margins::{separations as core_separations, Ends};

fn contiguous<'a, D: numpy::ndarray::Dimension>(a: &'a numpy::PyReadonlyArray<'_, f64, D>, name: &str) -> PyResult<&'a [f64]> {
    a.as_slice().map_err(|_| PyValueError::new_err(format!("{name} must be a contiguous float64 array")))
}

/// `(g, jac)`: the margins of every box of the tube `lo`, `hi` (rows, n) (samples, then hulls of
/// consecutive samples) against every obstacle `olo`, `ohi` (k, d) over the state coordinates
/// `dims`, box-major; exact with `tau=None`, else log-sum-exp smooth, with `dlo`, `dhi` (rows, n,
/// nz) also their derivatives `jac` (boxes k, nz).
#[pyfunction]
#[pyo3(signature = (olo, ohi, dims, lo, hi, dlo=None, dhi=None, tau=None))]
#[allow(clippy::too_many_arguments, clippy::type_complexity)]
pub(crate) fn separations<'py>(
    py: Python<'py>,
    olo: PyReadonlyArray2<f64>,
    ohi: PyReadonlyArray2<f64>,
    dims: Vec<usize>,
    lo: PyReadonlyArray2<f64>,
    hi: PyReadonlyArray2<f64>,
    dlo: Option<PyReadonlyArray3<f64>>,
    dhi: Option<PyReadonlyArray3<f64>>,
    tau: Option<f64>,
) -> PyResult<(Bound<'py, PyArray1<f64>>, Option<Bound<'py, PyArray2<f64>>>)> {
    let (k, d) = olo.as_array().dim();
    let (rows, n) = lo.as_array().dim();
    if ohi.as_array().dim() != (k, d) || d != dims.len() || dims.iter().any(|&i| i >= n) {
        return Err(PyValueError::new_err(format!("separations: obstacles must be (k, d) with d = {} coordinates below n = {n}", dims.len())));
    }
    if hi.as_array().dim() != (rows, n) {
        return Err(PyValueError::new_err("separations: lo and hi must have one shape (rows, n)"));
    }
    if let Some(t) = tau {
        if !(t.is_finite() && t > 0.0) {
            return Err(PyValueError::new_err(format!("separations: tau must be a positive number, got {t}")));
        }
    }
    let (olo_s, ohi_s, lo_s, hi_s) = (contiguous(&olo, "olo")?, contiguous(&ohi, "ohi")?, contiguous(&lo, "lo")?, contiguous(&hi, "hi")?);
    let (derivs, nz) = match (&dlo, &dhi) {
        (Some(a), Some(b)) => {
            let (r, c, z) = a.as_array().dim();
            if (r, c) != (rows, n) || b.as_array().dim() != (r, c, z) {
                return Err(PyValueError::new_err("separations: dlo and dhi must have one shape (rows, n, nz)"));
            }
            (Some((contiguous(a, "dlo")?, contiguous(b, "dhi")?)), z)
        }
        (None, None) => (None, 0),
        _ => return Err(PyValueError::new_err("separations: give both dlo and dhi, or neither")),
    };
    let boxes = if rows == 0 { 0 } else { 2 * rows - 1 };
    let with_jac = derivs.is_some() && tau.is_some();
    let mut g = vec![0.0; boxes * k];
    let mut jac = vec![0.0; if with_jac { boxes * k * nz } else { 0 }];
    let t = Ends { lo: lo_s, hi: hi_s, d: derivs, rows, n, nz };
    core_separations(olo_s, ohi_s, &dims, &t, tau, &mut g, &mut jac);
    let jac = with_jac.then(|| numpy::ndarray::Array2::from_shape_vec((boxes * k, nz), jac).unwrap().into_pyarray(py));
    Ok((g.into_pyarray(py), jac))
}
