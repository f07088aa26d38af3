//! `reachbox._core.Prepared`: a tube call with everything but the initial box and the inputs
//! fixed and validated once (tape, bounds, parameters, mode, method, steps): a control loop's
//! per-call work is the checks of what changed and the tube itself.

use numpy::{PyArray1, PyArray2, PyArray3, PyArrayMethods, PyUntypedArrayMethods};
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

/// A contiguous float64 vector's values, copied (no borrow bookkeeping: they are read here once,
/// with the GIL held).
fn values(a: &Bound<'_, PyArray1<f64>>, name: &str) -> PyResult<Vec<f64>> {
    // SAFETY: the GIL is held and the data is copied before it is released, so no Python code
    // can change the array while it is read.
    unsafe { a.as_slice() }.map(|s| s.to_vec()).map_err(|_| PyValueError::new_err(format!("{name} must be a contiguous float64 array")))
}

#[pymethods]
impl PyPrepared {
    /// The tube from the box `lo`, `hi` (n,) with inputs `ulo`, `uhi` (1 or steps, m): (lower,
    /// upper) (steps + 1, n) and inner boxes (steps, substeps, n).
    #[allow(clippy::type_complexity)]
    fn __call__<'py>(
        &self,
        py: Python<'py>,
        lo: &Bound<'py, PyArray1<f64>>,
        hi: &Bound<'py, PyArray1<f64>>,
        ulo: &Bound<'py, PyArray2<f64>>,
        uhi: &Bound<'py, PyArray2<f64>>,
    ) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>, Bound<'py, PyArray3<f64>>, Bound<'py, PyArray3<f64>>)> {
        let (n, m) = (self.tape.n(), self.tape.m());
        let (xl, xh) = (values(lo, "lower")?, values(hi, "upper")?);
        if xl.len() != n || xh.len() != n {
            return Err(PyValueError::new_err(format!("lower and upper must have {n} entries, got {} and {}", xl.len(), xh.len())));
        }
        check_box(&xl, &xh, "box")?;
        let (u_rows, cols) = (ulo.shape()[0], ulo.shape()[1]);
        let steps = self.spec.steps;
        if cols != m || uhi.shape() != ulo.shape() || (u_rows != 1 && u_rows != steps) {
            return Err(PyValueError::new_err(format!("u must have shape (1 or {steps}, {m}), got {:?}", ulo.shape())));
        }
        // SAFETY: as `values`
        let ul = unsafe { ulo.as_slice() }.map_err(|_| PyValueError::new_err("u must be contiguous"))?.to_vec();
        let uh = unsafe { uhi.as_slice() }.map_err(|_| PyValueError::new_err("u must be contiguous"))?.to_vec();
        check_inputs(&ul, &uh, [1, u_rows, m])?;
        let sub = self.spec.substeps;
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
        let ns = crate::watch::tube_ns(&self.tape, 1, &self.spec);
        let res = crate::watch::run(py, ns, None, steps, |w| {
            let emb = Embedding::with_plan(&self.tape, &self.bounds, &self.params, self.mode, self.plan.clone())
                .map_err(|e| e.to_string())?
                .expect("the plan was made for these");
            let problem = Problem { x0_lo: &xl, x0_hi: &xh, inputs: Inputs { lo: &ul, hi: &uh, rows: u_rows, m } };
            let out = TubeOut { lower: l, upper: u, inner_lower: il, inner_upper: iu, step_lower: &mut [], step_upper: &mut [] };
            integrate::reach_lanes(&emb, &[problem], &self.spec, vec![out], w).pop().expect("one result").map_err(|e| e.to_string())
        })?;
        res.map_err(PyValueError::new_err)?;
        Ok((lower, upper, inner_lower, inner_upper))
    }

    #[getter]
    fn steps(&self) -> usize {
        self.spec.steps
    }
}
