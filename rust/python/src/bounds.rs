//! `reachbox._core.Bounds`: disturbance bounds (constant or gridded components) built once.

use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray2, PyReadonlyArray2};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyTuple;
use reachbox_core::bounds::{Bounds, Component, Coord, GridTable};
use reachbox_core::interval::Interval;

use std::sync::Arc;
use crate::convert::*;
use crate::errors::*;

/// Disturbance bounds for all components.
#[pyclass(name = "Bounds", module = "reachbox._core", frozen)]
pub(crate) struct PyBounds {
    pub(crate) bounds: Arc<Bounds>,
}

/// `("x" | "u", index)` or `("lin", [(state index, coefficient), ...])`.
pub(crate) fn parse_coord(item: &Bound<'_, PyAny>) -> PyResult<Coord> {
    let kind: String = item.get_item(0)?.extract()?;
    match kind.as_str() {
        "x" => Ok(Coord::X(item.get_item(1)?.extract()?)),
        "u" => Ok(Coord::U(item.get_item(1)?.extract()?)),
        "lin" => {
            let terms: Vec<(u32, f64)> = item.get_item(1)?.extract()?;
            if terms.is_empty() || terms.iter().any(|t| !t.1.is_finite()) {
                return Err(PyValueError::new_err("a linear coordinate needs at least one term and finite coefficients"));
            }
            Ok(Coord::Lin(terms))
        }
        _ => Err(PyValueError::new_err(format!("coordinate kind must be 'x', 'u' or 'lin', got {kind:?}"))),
    }
}

#[pymethods]
impl PyBounds {
    /// `components`: a list with one entry per disturbance, either `("const", lo, hi)` or
    /// `("table", coords, axes, lower, upper, outside_lo, outside_hi)` with `coords` a list of
    /// `("x" | "u", index)` or `("lin", [(state index, coefficient), ...])`, `axes` a list of 1-D float arrays and `lower` / `upper` flat
    /// row-major float arrays over the grid.
    #[new]
    fn new(components: Vec<Bound<'_, PyTuple>>) -> PyResult<Self> {
        let mut comps = Vec::with_capacity(components.len());
        for (k, c) in components.iter().enumerate() {
            let kind: String = c.get_item(0)?.extract()?;
            match kind.as_str() {
                "const" => {
                    let lo: f64 = c.get_item(1)?.extract()?;
                    let hi: f64 = c.get_item(2)?.extract()?;
                    let iv = Interval::new(lo, hi).map_err(|e| PyValueError::new_err(format!("disturbance {k}: {e}")))?;
                    comps.push(Component::Constant(iv));
                }
                "table" => {
                    let coords = c
                        .get_item(1)?
                        .try_iter()?
                        .map(|i| parse_coord(&i?))
                        .collect::<PyResult<Vec<_>>>()?;
                    let axes: Vec<Vec<f64>> = c
                        .get_item(2)?
                        .try_iter()?
                        .map(|a| float_vec(&a?))
                        .collect::<PyResult<_>>()?;
                    let lower = float_vec(&c.get_item(3)?)?;
                    let upper = float_vec(&c.get_item(4)?)?;
                    let olo: f64 = c.get_item(5)?.extract()?;
                    let ohi: f64 = c.get_item(6)?.extract()?;
                    let outside = Interval::new(olo, ohi)
                        .map_err(|e| PyValueError::new_err(format!("disturbance {k}: outside bounds: {e}")))?;
                    let t = GridTable::new(coords, axes, &lower, &upper, outside)
                        .map_err(|e| PyValueError::new_err(format!("disturbance {k}: {e}")))?;
                    comps.push(Component::Table(t));
                }
                _ => return Err(PyValueError::new_err(format!("disturbance {k}: unknown component kind {kind:?}"))),
            }
        }
        Ok(PyBounds { bounds: Arc::new(Bounds::new(comps)) })
    }

    #[getter]
    fn p(&self) -> usize {
        self.bounds.p()
    }

    /// Bounds over boxes: `lo`, `hi` of shape (N, n) states and `ulo`, `uhi` (N, m) inputs;
    /// returns (N, p) lower and upper arrays.
    fn query<'py>(
        &self,
        py: Python<'py>,
        lo: PyReadonlyArray2<f64>,
        hi: PyReadonlyArray2<f64>,
        ulo: PyReadonlyArray2<f64>,
        uhi: PyReadonlyArray2<f64>,
    ) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>)> {
        let (lo, r, n) = flat2(&lo, "lo")?;
        let (hi, r2, n2) = flat2(&hi, "hi")?;
        let (ulo, r3, m) = flat2(&ulo, "ulo")?;
        let (uhi, r4, m2) = flat2(&uhi, "uhi")?;
        if r != r2 || r != r3 || r != r4 || n != n2 || m != m2 {
            return Err(PyValueError::new_err("query: lo/hi and ulo/uhi shapes differ"));
        }
        self.bounds.check_coords(n, m).map_err(verr)?;
        let p = self.bounds.p();
        let (mut ol, mut oh) = (vec![0.0; r * p], vec![0.0; r * p]);
        for i in 0..r {
            let x: Vec<Interval> = (0..n).map(|j| Interval::hull_of(lo[i * n + j], hi[i * n + j])).collect();
            let u: Vec<Interval> = (0..m).map(|j| Interval::hull_of(ulo[i * m + j], uhi[i * m + j])).collect();
            for k in 0..p {
                let b = self.bounds.eval(k, &x, &u);
                ol[i * p + k] = b.lo;
                oh[i * p + k] = b.hi;
            }
        }
        Ok((
            Array2::from_shape_vec((r, p), ol).unwrap().into_pyarray(py),
            Array2::from_shape_vec((r, p), oh).unwrap().into_pyarray(py),
        ))
    }
}
