//! `reachbox._core.Bounds`: disturbance bounds (constant or gridded components) built once.

use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray2, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use reachbox_core::bounds::{Bounds, Component, Coord, GridTable, TableSlope};
use reachbox_core::interval::Interval;
use std::sync::Arc;
use crate::convert::*;
use crate::errors::*;

/// One coordinate a table is indexed by: a state `x_i`, an input `u_i`, or a linear output `c . x`.
#[pyclass(name = "Coord", module = "reachbox._core", frozen)]
pub(crate) struct PyCoord {
    pub(crate) coord: Coord,
}

#[pymethods]
impl PyCoord {
    /// A state or input coordinate by name, `"x2"` or `"u0"`.
    #[staticmethod]
    fn parse(name: &str) -> PyResult<Self> {
        Ok(PyCoord { coord: Coord::parse(name).map_err(verr)? })
    }

    /// The linear output `sum c_j x_j` of `(j, c_j)` terms (at least one, finite).
    #[staticmethod]
    fn linear(terms: Vec<(u32, f64)>) -> PyResult<Self> {
        Ok(PyCoord { coord: Coord::linear(terms).map_err(verr)? })
    }

    fn __repr__(&self) -> String {
        match &self.coord {
            Coord::X(i) => format!("x{i}"),
            Coord::U(i) => format!("u{i}"),
            Coord::Lin(t) => format!("lin{t:?}"),
        }
    }
}

/// One disturbance's bounds tabulated on a grid, validated and built once (range-min / max
/// tables); bound sets share it.
#[pyclass(name = "Table", module = "reachbox._core", frozen)]
pub(crate) struct PyTable {
    table: Arc<GridTable>,
}

#[pymethods]
impl PyTable {
    /// `coords` one [`PyCoord`] per grid axis, `axes` the nodes (1-D, strictly increasing),
    /// `lower` / `upper` the values at the nodes (shape: the axes' lengths), `outside` the bounds
    /// for any part of a query outside the grid, `slopes` `(name, d lower / d name, d upper / d
    /// name)` at the nodes (shape of the values). Errors say `GridTable:` (the Python class).
    #[new]
    #[pyo3(signature = (coords, axes, lower, upper, outside, slopes=vec![]))]
    fn new(
        coords: Vec<PyRef<'_, PyCoord>>,
        axes: Vec<PyReadonlyArray1<'_, f64>>,
        lower: PyReadonlyArrayDyn<'_, f64>,
        upper: PyReadonlyArrayDyn<'_, f64>,
        outside: (f64, f64),
        slopes: Vec<(String, PyReadonlyArrayDyn<'_, f64>, PyReadonlyArrayDyn<'_, f64>)>,
    ) -> PyResult<Self> {
        let err = |e: String| PyValueError::new_err(format!("GridTable: {e}"));
        let axes: Vec<Vec<f64>> = axes.iter().map(|a| a.as_array().to_vec()).collect();
        let shape: Vec<usize> = axes.iter().map(Vec::len).collect();
        let mut arrays = vec![("lower".to_string(), &lower), ("upper".to_string(), &upper)];
        for (name, a, b) in &slopes {
            arrays.push((format!("slopes[{name:?}] lower"), a));
            arrays.push((format!("slopes[{name:?}] upper"), b));
        }
        for (name, t) in arrays {
            if axes.len() == coords.len() && t.shape() != shape.as_slice() {
                return Err(err(format!("{name} has shape {:?}, the grid has {:?}", t.shape(), shape)));
            }
        }
        let outside = Interval::new(outside.0, outside.1).map_err(|e| err(format!("outside: {e}")))?;
        let flat = |t: &PyReadonlyArrayDyn<'_, f64>| t.as_array().iter().copied().collect::<Vec<f64>>();
        let coords = coords.iter().map(|c| c.coord.clone()).collect();
        let slopes = slopes.iter().map(|(name, a, b)| TableSlope { name: name.clone(), lower: flat(a), upper: flat(b) }).collect();
        let t = GridTable::new(coords, axes, &flat(&lower), &flat(&upper), outside)
            .and_then(|t| t.with_slopes(slopes))
            .map_err(|e| err(e.to_string()))?;
        Ok(PyTable { table: Arc::new(t) })
    }
}

/// Disturbance bounds for all components.
#[pyclass(name = "Bounds", module = "reachbox._core", frozen)]
pub(crate) struct PyBounds {
    pub(crate) bounds: Arc<Bounds>,
}

#[pymethods]
impl PyBounds {
    /// `components`: one entry per disturbance, a [`PyTable`] or a `(lo, hi)` pair of floats.
    #[new]
    fn new(components: Vec<Bound<'_, PyAny>>) -> PyResult<Self> {
        let mut comps = Vec::with_capacity(components.len());
        for (k, c) in components.iter().enumerate() {
            if let Ok(t) = c.cast::<PyTable>() {
                comps.push(Component::Table(t.get().table.clone()));
                continue;
            }
            let (lo, hi): (f64, f64) = c.extract().map_err(|_| {
                PyTypeError::new_err(format!("bounds component {k}: expected a GridTable or a (lo, hi) pair of numbers"))
            })?;
            if lo > hi {
                return Err(PyValueError::new_err(format!("lower[{k}] = {lo:?} > upper[{k}] = {hi:?}")));
            }
            let iv = Interval::new(lo, hi).map_err(|e| PyValueError::new_err(format!("bounds component {k}: {e}")))?;
            comps.push(Component::Constant(iv));
        }
        Ok(PyBounds { bounds: Arc::new(Bounds::new(comps)) })
    }

    #[getter]
    fn p(&self) -> usize {
        self.bounds.p()
    }

    /// The tables' slope parameters by first appearance (directions of tube sensitivities).
    #[getter]
    fn param_names(&self) -> Vec<String> {
        self.bounds.param_names().to_vec()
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

/// ``bounds``: one Bounds (``piece`` None), or a list of them with ``piece`` steps each (a tube in
/// pieces, the last piece may be shorter): the bounds and the piece length (one bounds: no
/// pieces, `usize::MAX`).
pub(crate) fn bounds_pieces(bounds: &Bound<'_, PyAny>, piece: Option<usize>) -> PyResult<(Vec<Arc<Bounds>>, usize)> {
    if let Ok(b) = bounds.extract::<PyRef<'_, PyBounds>>() {
        if piece.is_some() {
            return Err(PyValueError::new_err("piece is the steps per bounds of a list of bounds; one bounds needs none"));
        }
        return Ok((vec![b.bounds.clone()], usize::MAX));
    }
    let list: Vec<PyRef<'_, PyBounds>> =
        bounds.extract().map_err(|_| PyTypeError::new_err("bounds must be a Bounds or a list of Bounds (one per piece)"))?;
    match piece {
        Some(every) if every >= 1 && !list.is_empty() => Ok((list.iter().map(|b| b.bounds.clone()).collect(), every)),
        _ => Err(PyValueError::new_err("a list of bounds needs at least one entry and piece >= 1 (the steps of each)")),
    }
}
