//! `reachbox._core.PosteriorMeans`: GP posterior means on points (reachbox-core `means`), the
//! disturbance of `Tape.simulate_means` (reference roll-outs with the GP means).

use numpy::{PyReadonlyArray1, PyReadonlyArray2};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use reachbox_core::means::{MeanCoord, MeanPart, PosteriorMeans};

use crate::convert::*;

/// A GP input coordinate from Python: a state index, or ``[(state, weight), ...]``.
#[derive(FromPyObject)]
enum CoordArg {
    State(usize),
    Linear(Vec<(usize, f64)>),
}

/// One GP's part: ``(w, coords, length_scales, signal_variance, centers (N, d), alpha (N,),
/// rate or None, times (N,) or None)``.
type PartArg<'py> = (usize, Vec<CoordArg>, Vec<f64>, f64, PyReadonlyArray2<'py, f64>, PyReadonlyArray1<'py, f64>,
                     Option<f64>, Option<PyReadonlyArray1<'py, f64>>);

#[pyclass(name = "PosteriorMeans", module = "reachbox._core", frozen)]
pub(crate) struct PyPosteriorMeans {
    pub(crate) means: PosteriorMeans,
}

#[pymethods]
impl PyPosteriorMeans {
    /// ``p`` disturbances: ``constants`` ``[(k, value)]`` and GP ``parts`` (see ``PartArg``);
    /// every disturbance exactly once.
    #[new]
    fn new(p: usize, constants: Vec<(usize, f64)>, parts: Vec<PartArg<'_>>) -> PyResult<Self> {
        let mut out = Vec::with_capacity(parts.len());
        for (w, coords, length_scales, signal_variance, centers, alpha, rate, times) in parts {
            let (centers, rows, d) = flat2(&centers, "centers")?;
            let alpha = slice(&alpha, "alpha")?.to_vec();
            if rows != alpha.len() || d != coords.len() {
                return Err(PyValueError::new_err(format!(
                    "disturbance {w}: centers must be (observations, coordinates) = ({}, {}), got ({rows}, {d})",
                    alpha.len(),
                    coords.len()
                )));
            }
            let decay = match (rate, times) {
                (None, None) => None,
                (Some(r), Some(t)) => Some((r, slice(&t, "times")?.to_vec())),
                _ => return Err(PyValueError::new_err(format!("disturbance {w}: a decay rate needs its times"))),
            };
            let coords = coords
                .into_iter()
                .map(|c| match c {
                    CoordArg::State(j) => MeanCoord::State(j),
                    CoordArg::Linear(t) => MeanCoord::Linear(t),
                })
                .collect();
            out.push(MeanPart { w, coords, length_scales, signal_variance, centers, alpha, decay });
        }
        let means = PosteriorMeans::new(p, constants, out).map_err(PyValueError::new_err)?;
        Ok(PyPosteriorMeans { means })
    }

    /// The ``p`` means at the state ``x`` and time ``t``.
    fn __call__(&self, x: PyReadonlyArray1<f64>, t: f64) -> PyResult<Vec<f64>> {
        let x = slice(&x, "x")?;
        if self.means.max_state().is_some_and(|j| j >= x.len()) {
            return Err(PyValueError::new_err("x has fewer states than the means' coordinates read"));
        }
        let mut out = vec![0.0; self.means.p()];
        self.means.clone().eval(x, t, &mut out);
        Ok(out)
    }
}
