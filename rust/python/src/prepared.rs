//! `reachbox._core.Prepared`: a tube call with everything but the initial box and the inputs
//! fixed and validated once (tape, bounds, parameters, mode, method, steps): a control loop's
//! per-call work is the checks of what changed and the tube itself.

use numpy::{PyArray1, PyArray2, PyArray3, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use reachbox_core::bounds::Bounds;
use reachbox_core::embed::{DisturbanceMode, Embedding, Plan};
use reachbox_core::integrate::{self, Inputs, Problem, ReachSpec, TubeOut};
use reachbox_core::tape::Tape;
use std::sync::Arc;

use crate::convert::*;

#[pyclass(name = "Prepared", module = "reachbox._core", frozen)]
pub(crate) struct PyPrepared {
    tape: Arc<Tape>,
    bounds: Arc<Bounds>,
    params: Vec<f64>,
    mode: DisturbanceMode,
    spec: ReachSpec,
    plan: Arc<Plan>,
}

impl PyPrepared {
    /// Validated by the caller (`Tape.prepare`): the embedding was built once from these.
    pub(crate) fn new(tape: Arc<Tape>, bounds: Arc<Bounds>, params: Vec<f64>, mode: DisturbanceMode, spec: ReachSpec) -> PyResult<PyPrepared> {
        if spec.method == integrate::Method::Validated {
            return Err(pyo3::exceptions::PyValueError::new_err(
                "method='validated' is not available for prepared calls: use System.reach(..., method='validated')",
            ));
        }
        let plan = Embedding::new(&tape, &bounds, &params, mode).map_err(crate::errors::verr)?.plan();
        Ok(PyPrepared { tape, bounds, params, mode, spec, plan })
    }
}

/// A float64 array's values in row-major order, copied (no borrow bookkeeping for the C-contiguous
/// case: they are read here once, with the GIL held; strided and Fortran-order arrays through a
/// view, in order).
fn values<D: numpy::ndarray::Dimension>(a: &Bound<'_, numpy::PyArray<f64, D>>, name: &str) -> PyResult<Vec<f64>> {
    if a.is_c_contiguous() {
        // SAFETY: the GIL is held and the data is copied before it is released, so no Python
        // code can change the array while it is read.
        if let Ok(s) = unsafe { a.as_slice() } {
            return Ok(s.to_vec());
        }
    }
    let r = a.try_readonly().map_err(|e| PyValueError::new_err(format!("{name}: {e}")))?;
    Ok(r.as_array().iter().copied().collect())
}

/// A writeable, C-contiguous float64 array of `shape` given as `out`: its values (written here).
fn out_slice<'a>(a: &'a mut numpy::PyReadwriteArray2<'_, f64>, shape: [usize; 2], name: &str) -> PyResult<&'a mut [f64]> {
    if a.shape() != shape {
        return Err(PyValueError::new_err(format!("{name} must have shape ({}, {}), got {:?}", shape[0], shape[1], a.shape())));
    }
    // (`as_slice_mut` also takes Fortran order, in which rows would be written as columns)
    let err = || PyValueError::new_err(format!("{name} must be a C-contiguous float64 array"));
    if !a.is_c_contiguous() {
        return Err(err());
    }
    a.as_slice_mut().map_err(|_| err())
}

impl PyPrepared {
    /// The checked box and inputs of a call: `lo`, `hi` (n,), `ulo`, `uhi` (m,) or (1 or steps,
    /// m). Returns the box, the inputs and their rows.
    #[allow(clippy::type_complexity)]
    fn arguments(
        &self,
        lo: &Bound<'_, PyArray1<f64>>,
        hi: &Bound<'_, PyArray1<f64>>,
        ulo: &Bound<'_, PyArrayDyn<f64>>,
        uhi: &Bound<'_, PyArrayDyn<f64>>,
    ) -> PyResult<(Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>, usize)> {
        let (n, m) = (self.tape.n(), self.tape.m());
        let (xl, xh) = (values(lo, "lower")?, values(hi, "upper")?);
        for (v, name) in [(&xl, "lower"), (&xh, "upper")] {
            if v.len() != n {
                return Err(PyValueError::new_err(format!("{name} must have shape ({n},), got ({},)", v.len())));
            }
        }
        check_box(&xl, &xh, "box")?;
        let steps = self.spec.steps;
        let (u_rows, cols) = match *ulo.shape() {
            [c] => (1, c),
            [r, c] => (r, c),
            _ => (0, usize::MAX),
        };
        if cols != m || uhi.shape() != ulo.shape() || (u_rows != 1 && u_rows != steps) {
            let shape: Vec<String> = ulo.shape().iter().map(|d| d.to_string()).collect();
            let shape = if shape.len() == 1 { format!("({},)", shape[0]) } else { format!("({})", shape.join(", ")) };
            return Err(PyValueError::new_err(format!("u has shape {shape}; expected ({m},) or ({steps}, {m})")));
        }
        let (ul, uh) = (values(ulo, "u")?, values(uhi, "u")?);
        check_inputs(&ul, &uh, [1, u_rows, m])?;
        Ok((xl, xh, ul, uh, u_rows))
    }

    /// The tube of checked arguments into `out`.
    fn tube_into(&self, py: Python<'_>, (xl, xh, ul, uh, u_rows): (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>, usize), out: TubeOut) -> PyResult<()> {
        let m = self.tape.m();
        let ns = crate::watch::tube_ns(&self.tape, 1, &self.spec);
        let res = crate::watch::run(py, ns, None, self.spec.steps, |w| {
            let emb = Embedding::with_plan(&self.tape, &self.bounds, &self.params, self.mode, self.plan.clone())
                .map_err(|e| e.to_string())?
                .expect("the plan was made for these");
            let problem = Problem { x0_lo: &xl, x0_hi: &xh, inputs: Inputs { lo: &ul, hi: &uh, rows: u_rows, m } };
            integrate::reach_lanes(&emb, &[problem], &self.spec, vec![out], w).pop().expect("one result").map_err(|e| e.to_string())
        })?;
        res.map_err(PyValueError::new_err)
    }
}

#[pymethods]
impl PyPrepared {
    /// The tube from the box `lo`, `hi` (n,) with inputs `ulo`, `uhi` ((m,) or (1 or steps, m)):
    /// (lower, upper) (rows, n) and inner boxes (steps, substeps, n).
    #[allow(clippy::type_complexity)]
    fn __call__<'py>(
        &self,
        py: Python<'py>,
        lo: &Bound<'py, PyArray1<f64>>,
        hi: &Bound<'py, PyArray1<f64>>,
        ulo: &Bound<'py, PyArrayDyn<f64>>,
        uhi: &Bound<'py, PyArrayDyn<f64>>,
    ) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>, Bound<'py, PyArray3<f64>>, Bound<'py, PyArray3<f64>>)> {
        let args = self.arguments(lo, hi, ulo, uhi)?;
        let (n, steps, sub) = (self.tape.n(), self.spec.steps, self.spec.substeps);
        let (rows, inner) = (self.spec.record.rows(steps), self.spec.record.inner_rows(steps));
        let lower = PyArray2::<f64>::zeros(py, [rows, n], false);
        let upper = PyArray2::<f64>::zeros(py, [rows, n], false);
        let inner_lower = PyArray3::<f64>::zeros(py, [inner, sub, n], false);
        let inner_upper = PyArray3::<f64>::zeros(py, [inner, sub, n], false);
        // SAFETY: the four arrays were just made here and no other reference to them exists
        // until they are returned: writing them without borrow bookkeeping is exclusive.
        let (l, u, il, iu) = unsafe {
            (lower.as_slice_mut(), upper.as_slice_mut(), inner_lower.as_slice_mut(), inner_upper.as_slice_mut())
        };
        let (l, u, il, iu) = (l.expect("contiguous"), u.expect("contiguous"), il.expect("contiguous"), iu.expect("contiguous"));
        let out = TubeOut { lower: l, upper: u, inner_lower: il, inner_upper: iu, step_lower: &mut [], step_upper: &mut [] };
        self.tube_into(py, args, out)?;
        Ok((lower, upper, inner_lower, inner_upper))
    }

    /// The tube's boxes at its recorded times only (no inner boxes), written into `out_lower`,
    /// `out_upper` (rows, n) when given (float64, C-contiguous, writeable), else into new arrays.
    #[pyo3(signature = (lo, hi, ulo, uhi, out_lower=None, out_upper=None))]
    #[allow(clippy::too_many_arguments)]
    fn boxes<'py>(
        &self,
        py: Python<'py>,
        lo: &Bound<'py, PyArray1<f64>>,
        hi: &Bound<'py, PyArray1<f64>>,
        ulo: &Bound<'py, PyArrayDyn<f64>>,
        uhi: &Bound<'py, PyArrayDyn<f64>>,
        out_lower: Option<Bound<'py, PyArray2<f64>>>,
        out_upper: Option<Bound<'py, PyArray2<f64>>>,
    ) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>)> {
        let args = self.arguments(lo, hi, ulo, uhi)?;
        let (n, steps, sub) = (self.tape.n(), self.spec.steps, self.spec.substeps);
        let shape = [self.spec.record.rows(steps), n];
        let lower = out_lower.unwrap_or_else(|| PyArray2::<f64>::zeros(py, shape, false));
        let upper = out_upper.unwrap_or_else(|| PyArray2::<f64>::zeros(py, shape, false));
        if lower.is(&upper) {
            return Err(PyValueError::new_err("out: the lower and upper arrays must be two arrays"));
        }
        let name = |e: numpy::BorrowError, what: &str| PyValueError::new_err(format!("{what} must be a writeable array not in use ({e})"));
        let (mut lw, mut uw) = (lower.try_readwrite().map_err(|e| name(e, "out[0]"))?, upper.try_readwrite().map_err(|e| name(e, "out[1]"))?);
        let (l, u) = (out_slice(&mut lw, shape, "out[0]")?, out_slice(&mut uw, shape, "out[1]")?);
        // the inner boxes of substeps are computed (they are part of the steps) but not kept
        let half = self.spec.record.inner_rows(steps) * sub * n;
        let mut inner = vec![0.0; 2 * half];
        let (il, iu) = inner.split_at_mut(half);
        let out = TubeOut { lower: l, upper: u, inner_lower: il, inner_upper: iu, step_lower: &mut [], step_upper: &mut [] };
        self.tube_into(py, args, out)?;
        drop((lw, uw));
        Ok((lower, upper))
    }

    #[getter]
    fn steps(&self) -> usize {
        self.spec.steps
    }
}
