//! Tube MPC's separation margins (`reachbox.mpc.Avoid`): arrays in, `reachbox_core::margins` out.

use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use reachbox_core::margins::{separations as core_separations, Cost, Ends, Part, Program};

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

/// The margins of several built-in constraints in one call (`reachbox.mpc`: what `TubeMPC` hands
/// its solver at every point), concatenated in order. Built from a list of parts:
/// `("avoid", olo (k, d), ohi (k, d), dims)` and `("inside", every, lo_dims, lo, hi_dims, hi)`
/// (the final box only, or with `every` every sample box and step hull, inside on the sides
/// listed); optionally a cost over the box centres at every `stride`-th sample: `("goal", dims,
/// center, eps2)` (`GoalDistance`) or `("center", dim, weight)` (`CenterSum`).
/// `evaluate(lo, hi, dlo=None, dhi=None, tau=None) -> (g, jac or None, cost, its gradient or None)`.
#[pyclass(name = "MarginProgram", module = "reachbox._core", frozen)]
pub(crate) struct PyMarginProgram {
    program: Program,
    n: usize,
}

fn vec_of(a: &PyReadonlyArray1<f64>, name: &str) -> PyResult<Vec<f64>> {
    Ok(contiguous(a, name)?.to_vec())
}

#[pymethods]
impl PyMarginProgram {
    #[new]
    #[pyo3(signature = (parts, n, cost=None, stride=1))]
    fn new(parts: Vec<Bound<'_, PyAny>>, n: usize, cost: Option<Bound<'_, PyAny>>, stride: usize) -> PyResult<Self> {
        let bad_dims = |d: &[usize]| d.iter().any(|&i| i >= n);
        let mut out = Vec::with_capacity(parts.len());
        for (q, p) in parts.iter().enumerate() {
            let kind: String = p.get_item(0)?.extract()?;
            match kind.as_str() {
                "avoid" => {
                    let (_, olo, ohi, dims): (String, PyReadonlyArray2<f64>, PyReadonlyArray2<f64>, Vec<usize>) = p.extract()?;
                    let (k, d) = olo.as_array().dim();
                    if ohi.as_array().dim() != (k, d) || d != dims.len() || bad_dims(&dims) {
                        return Err(PyValueError::new_err(format!("MarginProgram: part {q}: obstacles (k, d) with d = {} dims below n = {n}", dims.len())));
                    }
                    out.push(Part::Avoid { olo: contiguous(&olo, "olo")?.to_vec(), ohi: contiguous(&ohi, "ohi")?.to_vec(), dims });
                }
                "inside" => {
                    let (_, every, lo_dims, lo, hi_dims, hi): (String, bool, Vec<usize>, PyReadonlyArray1<f64>, Vec<usize>, PyReadonlyArray1<f64>) = p.extract()?;
                    let (lo, hi) = (vec_of(&lo, "lo")?, vec_of(&hi, "hi")?);
                    if lo.len() != lo_dims.len() || hi.len() != hi_dims.len() || bad_dims(&lo_dims) || bad_dims(&hi_dims) {
                        return Err(PyValueError::new_err(format!("MarginProgram: part {q}: one end per dim, dims below n = {n}")));
                    }
                    out.push(Part::Inside { every, lo_dims, lo, hi_dims, hi });
                }
                other => return Err(PyValueError::new_err(format!("MarginProgram: part {q}: unknown kind {other:?} (avoid, inside)"))),
            }
        }
        let cost = match cost {
            None => None,
            Some(c) => {
                let kind: String = c.get_item(0)?.extract()?;
                match kind.as_str() {
                    "goal" => {
                        let (_, dims, center, eps2): (String, Vec<usize>, Vec<f64>, f64) = c.extract()?;
                        if dims.len() != center.len() || bad_dims(&dims) || !eps2.is_finite() {
                            return Err(PyValueError::new_err(format!("MarginProgram: cost: one centre entry per dim, dims below n = {n}")));
                        }
                        Some(Cost::Goal { dims, center, eps2 })
                    }
                    "center" => {
                        let (_, dim, weight): (String, usize, f64) = c.extract()?;
                        if dim >= n {
                            return Err(PyValueError::new_err(format!("MarginProgram: cost: dim {dim} out of range for n = {n}")));
                        }
                        Some(Cost::Center { dim, weight })
                    }
                    other => return Err(PyValueError::new_err(format!("MarginProgram: cost: unknown kind {other:?} (goal, center)"))),
                }
            }
        };
        if stride < 1 {
            return Err(PyValueError::new_err("MarginProgram: stride must be >= 1"));
        }
        Ok(PyMarginProgram { program: Program { parts: out, cost, stride }, n })
    }

    /// The margins of the tube `lo`, `hi` (rows, n): exact with `tau=None`, else the obstacles'
    /// smooth lower bounds; with `dlo`, `dhi` (rows, n, nz) and `tau` also their Jacobian.
    #[pyo3(signature = (lo, hi, dlo=None, dhi=None, tau=None))]
    #[allow(clippy::type_complexity)]
    fn evaluate<'py>(
        &self,
        py: Python<'py>,
        lo: PyReadonlyArray2<f64>,
        hi: PyReadonlyArray2<f64>,
        dlo: Option<PyReadonlyArray3<f64>>,
        dhi: Option<PyReadonlyArray3<f64>>,
        tau: Option<f64>,
    ) -> PyResult<(Bound<'py, PyArray1<f64>>, Option<Bound<'py, PyArray2<f64>>>, f64, Option<Bound<'py, PyArray1<f64>>>)> {
        let (rows, n) = lo.as_array().dim();
        if n != self.n || rows == 0 || hi.as_array().dim() != (rows, n) {
            return Err(PyValueError::new_err(format!("MarginProgram.evaluate: lo and hi must have one shape (rows >= 1, {})", self.n)));
        }
        if let Some(t) = tau {
            if !(t.is_finite() && t > 0.0) {
                return Err(PyValueError::new_err(format!("MarginProgram.evaluate: tau must be a positive number, got {t}")));
            }
        }
        // (the derivatives may be views, as the sensitivity call's halves of one array: copied
        // into standard layout where they are not contiguous)
        let (va, vb) = (dlo.as_ref().map(|a| a.as_array()), dhi.as_ref().map(|a| a.as_array()));
        let (dl, dh) = (va.as_ref().map(|a| a.as_standard_layout()), vb.as_ref().map(|a| a.as_standard_layout()));
        let (derivs, nz) = match (&dl, &dh) {
            (Some(a), Some(b)) => {
                let (r, c, z) = a.dim();
                if (r, c) != (rows, n) || b.dim() != (r, c, z) {
                    return Err(PyValueError::new_err("MarginProgram.evaluate: dlo and dhi must have one shape (rows, n, nz)"));
                }
                if tau.is_none() {
                    return Err(PyValueError::new_err("MarginProgram.evaluate: derivatives are of the smooth margins: give tau"));
                }
                (Some((a.as_slice().expect("standard layout"), b.as_slice().expect("standard layout"))), z)
            }
            (None, None) => (None, 0),
            _ => return Err(PyValueError::new_err("MarginProgram.evaluate: give both dlo and dhi, or neither")),
        };
        let len = self.program.len(rows);
        let mut g = vec![0.0; len];
        let mut jac = vec![0.0; if derivs.is_some() { len * nz } else { 0 }];
        let t = Ends { lo: contiguous(&lo, "lo")?, hi: contiguous(&hi, "hi")?, d: derivs, rows, n, nz };
        self.program.eval(&t, tau, &mut g, &mut jac);
        let mut dj = vec![0.0; nz];
        let cost = self.program.cost(&t, &mut dj);
        let jac = derivs.is_some().then(|| numpy::ndarray::Array2::from_shape_vec((len, nz), jac).unwrap().into_pyarray(py));
        let dj = (derivs.is_some() && self.program.cost.is_some()).then(|| dj.into_pyarray(py));
        Ok((g.into_pyarray(py), jac, cost, dj))
    }

    /// The number of margins of a tube of `rows` samples.
    fn count(&self, rows: usize) -> usize {
        self.program.len(rows)
    }
}
