//! `reachbox._core`: thin PyO3 bindings of reachbox-core. They convert numpy arrays, validate,
//! call the core with the GIL released, and turn every core error into a `ValueError`. Shape and
//! dtype normalisation happens in the Python layer (`reachbox.system`); this layer re-checks sizes
//! so that nothing can index out of bounds.

use numpy::ndarray::{Array2, Array3, ArrayD, IxDyn};
use numpy::{IntoPyArray, PyArray2, PyArray3, PyArrayMethods, PyUntypedArrayMethods, PyArrayDyn, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3, PyReadonlyArrayDyn};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyString, PyTuple};
use reachbox_core::bounds::{Bounds, Component, Coord, GridTable};
use reachbox_core::embed::{Claim, DisturbanceMode, Embedding, Plan};
use reachbox_core::names::Named;
use reachbox_core::integrate::{self, BatchItem, Inputs, Method, Problem, ReachSpec, TubeOut};
use reachbox_core::interval::Interval;
use reachbox_core::tape::{Tape, OPCODES};

mod pool;
use reachbox_core::decomp;
use rayon::prelude::*;
use std::sync::{Arc, Mutex};

fn verr(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

fn slice<'a>(a: &'a PyReadonlyArray1<f64>, name: &str) -> PyResult<&'a [f64]> {
    a.as_slice().map_err(|_| PyValueError::new_err(format!("{name} must be a contiguous float64 array")))
}

fn flat2(a: &PyReadonlyArray2<f64>, name: &str) -> PyResult<(Vec<f64>, usize, usize)> {
    let v = a.as_array();
    let (r, c) = v.dim();
    let data: Vec<f64> = v.iter().copied().collect();
    if data.iter().any(|x| x.is_nan()) {
        return Err(PyValueError::new_err(format!("{name} contains NaN")));
    }
    Ok((data, r, c))
}

fn flat3(a: &PyReadonlyArray3<f64>) -> (Vec<f64>, [usize; 3]) {
    let v = a.as_array();
    let (x, y, z) = v.dim();
    (v.iter().copied().collect(), [x, y, z])
}

/// An option given by name (`method`, `disturbance`), parsed with the engine's messages.
fn parse<T: Named>(obj: &Bound<'_, PyAny>) -> PyResult<T> {
    let s = obj.cast::<PyString>().map_err(|_| {
        PyTypeError::new_err(format!("{} must be a string, one of {}", T::WHAT, T::names()))
    })?;
    T::from_name(&s.to_cow()?).map_err(PyValueError::new_err)
}

/// A compiled model tape.
#[pyclass(name = "Tape", module = "reachbox._core", frozen)]
struct PyTape {
    tape: Arc<Tape>,
    /// Embedding plans of recent calls (most recent first): a plan depends only on the bounds'
    /// structure, the parameter values and the mode, so a control loop that calls reach with
    /// updated tables of the same shape skips the per-call analysis (~90 us for 100 states).
    plans: Mutex<Vec<Arc<Plan>>>,
}

/// Plans kept per tape.
const PLAN_CACHE: usize = 8;

impl PyTape {
    fn from_tape(tape: Tape) -> PyTape {
        PyTape { tape: Arc::new(tape), plans: Mutex::new(Vec::new()) }
    }

    /// The embedding of this tape with `bounds`, reusing a recent plan that fits.
    fn embedding_for<'a>(
        &self,
        tape: &'a Tape,
        bounds: &'a Bounds,
        params: &'a [f64],
        mode: DisturbanceMode,
    ) -> Result<Embedding<'a>, String> {
        let recent: Vec<Arc<Plan>> = self.plans.lock().map(|p| p.clone()).unwrap_or_default();
        for plan in recent {
            if let Some(e) = Embedding::with_plan(tape, bounds, params, mode, plan).map_err(|e| e.to_string())? {
                return Ok(e);
            }
        }
        let e = Embedding::new(tape, bounds, params, mode).map_err(|e| e.to_string())?;
        if let Ok(mut plans) = self.plans.lock() {
            plans.insert(0, e.plan());
            plans.truncate(PLAN_CACHE);
        }
        Ok(e)
    }
}

/// Disturbance bounds for all components.
#[pyclass(name = "Bounds", module = "reachbox._core", frozen)]
struct PyBounds {
    bounds: Arc<Bounds>,
}

/// A float64 numpy array (read without a Python-level loop) or any sequence of floats.
fn float_vec(obj: &Bound<'_, PyAny>) -> PyResult<Vec<f64>> {
    if let Ok(a) = obj.extract::<PyReadonlyArray1<f64>>() {
        return Ok(a.as_array().to_vec());
    }
    obj.extract()
}

/// `("x" | "u", index)` or `("lin", [(state index, coefficient), ...])`.
fn parse_coord(item: &Bound<'_, PyAny>) -> PyResult<Coord> {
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

type Arr2<'py> = Bound<'py, PyArray2<f64>>;
type Arr3<'py> = Bound<'py, PyArray3<f64>>;
type ArrD<'py> = Bound<'py, PyArrayDyn<f64>>;

fn check_params(tape: &Tape, params: &[f64]) -> PyResult<()> {
    if params.len() != tape.n_params() {
        return Err(PyValueError::new_err(format!("expected {} parameter values, got {}", tape.n_params(), params.len())));
    }
    if params.iter().any(|v| !v.is_finite()) {
        return Err(PyValueError::new_err("parameter values must be finite"));
    }
    Ok(())
}

fn check_box(lo: &[f64], hi: &[f64], what: &str) -> PyResult<()> {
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
fn check_inputs(lo: &[f64], hi: &[f64], shape: [usize; 3]) -> PyResult<()> {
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

#[pymethods]
impl PyTape {
    /// Build a tape from the wire format: parallel arrays `codes` (see `OPCODES`), operands `a`,
    /// `b`, constants / exponents `c`, and `outputs` (op index of each f_i).
    #[new]
    #[pyo3(signature = (codes, a, b, c, outputs, n, m, p, n_params))]
    #[allow(clippy::too_many_arguments)]
    fn new(codes: Vec<u8>, a: Vec<u32>, b: Vec<u32>, c: Vec<f64>, outputs: Vec<u32>, n: usize, m: usize, p: usize, n_params: usize) -> PyResult<Self> {
        let tape = Tape::from_codes(&codes, &a, &b, &c, outputs, n, m, p, n_params).map_err(verr)?;
        Ok(PyTape::from_tape(tape))
    }

    #[getter]
    fn n(&self) -> usize {
        self.tape.n()
    }
    #[getter]
    fn m(&self) -> usize {
        self.tape.m()
    }
    #[getter]
    fn p(&self) -> usize {
        self.tape.p()
    }
    #[getter]
    fn n_params(&self) -> usize {
        self.tape.n_params()
    }
    fn __len__(&self) -> usize {
        self.tape.len()
    }

    /// Point evaluation: x (N, n), u (N, m), w (N, p), t (N,) -> (N, n).
    fn eval_point<'py>(
        &self,
        py: Python<'py>,
        x: PyReadonlyArray2<f64>,
        u: PyReadonlyArray2<f64>,
        w: PyReadonlyArray2<f64>,
        t: PyReadonlyArray1<f64>,
        params: PyReadonlyArray1<f64>,
    ) -> PyResult<Arr2<'py>> {
        let tape = self.tape.clone();
        let (n, m, p) = (tape.n(), tape.m(), tape.p());
        let xv = x.as_array();
        let uv = u.as_array();
        let wv = w.as_array();
        let tv = t.as_array();
        let rows = xv.nrows();
        if xv.ncols() != n || uv.dim() != (rows, m) || wv.dim() != (rows, p) || tv.len() != rows {
            return Err(PyValueError::new_err(format!(
                "eval_point: expected x ({rows}, {n}), u ({rows}, {m}), w ({rows}, {p}), t ({rows},)"
            )));
        }
        let params = slice(&params, "params")?.to_vec();
        check_params(&tape, &params)?;
        let xs: Vec<f64> = xv.iter().copied().collect();
        let us: Vec<f64> = uv.iter().copied().collect();
        let wsv: Vec<f64> = wv.iter().copied().collect();
        let ts: Vec<f64> = tv.iter().copied().collect();
        let out = py.detach(move || {
            let mut out = vec![0.0; rows * n];
            out.par_chunks_mut(n.max(1)).enumerate().for_each_init(
                || vec![0.0; tape.len()],
                |v, (r, o)| {
                    tape.eval_point_outputs(&xs[r * n..r * n + n], &us[r * m..r * m + m], &wsv[r * p..r * p + p], ts[r], &params, v, o)
                },
            );
            out
        });
        Ok(Array2::from_shape_vec((rows, n), out).unwrap().into_pyarray(py))
    }

    /// Interval evaluation of the outputs on boxes: (N, n) x bounds, (N, m) u, (N, p) w.
    #[allow(clippy::too_many_arguments)]
    fn eval_interval<'py>(
        &self,
        py: Python<'py>,
        xlo: PyReadonlyArray2<f64>,
        xhi: PyReadonlyArray2<f64>,
        ulo: PyReadonlyArray2<f64>,
        uhi: PyReadonlyArray2<f64>,
        wlo: PyReadonlyArray2<f64>,
        whi: PyReadonlyArray2<f64>,
        t: PyReadonlyArray1<f64>,
        params: PyReadonlyArray1<f64>,
    ) -> PyResult<(Arr2<'py>, Arr2<'py>)> {
        let tape = &self.tape;
        let (n, m, p) = (tape.n(), tape.m(), tape.p());
        let (xl, rows, c) = flat2(&xlo, "xlo")?;
        let (xh, _, _) = flat2(&xhi, "xhi")?;
        let (ul, _, cm) = flat2(&ulo, "ulo")?;
        let (uh, _, _) = flat2(&uhi, "uhi")?;
        let (wl, _, cp) = flat2(&wlo, "wlo")?;
        let (wh, _, _) = flat2(&whi, "whi")?;
        let ts = t.as_array().to_vec();
        if c != n || cm != m || cp != p || xh.len() != xl.len() || ul.len() != rows * m || uh.len() != ul.len()
            || wl.len() != rows * p || wh.len() != wl.len() || ts.len() != rows
        {
            return Err(PyValueError::new_err("eval_interval: array shapes do not match (N, n), (N, m), (N, p), (N,)"));
        }
        check_box(&xl, &xh, "x")?;
        let params = slice(&params, "params")?.to_vec();
        check_params(tape, &params)?;
        let mk = |lo: &[f64], hi: &[f64], r: usize, k: usize| -> PyResult<Vec<Interval>> {
            (0..k).map(|j| Interval::new(lo[r * k + j], hi[r * k + j]).map_err(verr)).collect()
        };
        let mut v = vec![Interval::point(0.0); tape.len()];
        let (mut ol, mut oh) = (vec![0.0; rows * n], vec![0.0; rows * n]);
        for r in 0..rows {
            let (x, u, w) = (mk(&xl, &xh, r, n)?, mk(&ul, &uh, r, m)?, mk(&wl, &wh, r, p)?);
            tape.eval(&x, &u, &w, Interval::point(ts[r]), &params, &mut v);
            for (i, &o) in tape.outputs().iter().enumerate() {
                ol[r * n + i] = v[o as usize].lo;
                oh[r * n + i] = v[o as usize].hi;
            }
        }
        Ok((
            Array2::from_shape_vec((rows, n), ol).unwrap().into_pyarray(py),
            Array2::from_shape_vec((rows, n), oh).unwrap().into_pyarray(py),
        ))
    }

    /// The embedding vector field at boxes (N, n) with inputs (m,) intervals.
    #[allow(clippy::too_many_arguments)]
    fn embedding<'py>(
        &self,
        py: Python<'py>,
        lo: PyReadonlyArray2<f64>,
        hi: PyReadonlyArray2<f64>,
        ulo: PyReadonlyArray1<f64>,
        uhi: PyReadonlyArray1<f64>,
        bounds: &PyBounds,
        params: PyReadonlyArray1<f64>,
        disturbance: &Bound<'_, PyAny>,
        t: f64,
    ) -> PyResult<(Arr2<'py>, Arr2<'py>)> {
        let tape = &self.tape;
        let n = tape.n();
        let (l, rows, c) = flat2(&lo, "lower")?;
        let (h, _, _) = flat2(&hi, "upper")?;
        if c != n || h.len() != l.len() {
            return Err(PyValueError::new_err(format!("embedding: boxes must have shape (N, {n})")));
        }
        check_box(&l, &h, "box")?;
        let u = input_row(slice(&ulo, "ulo")?, slice(&uhi, "uhi")?, tape.m())?;
        let params = slice(&params, "params")?.to_vec();
        check_params(tape, &params)?;
        let emb = self.embedding_for(tape, &bounds.bounds, &params, parse::<DisturbanceMode>(&disturbance)?).map_err(PyValueError::new_err)?;
        let mut ws = emb.workspace();
        let (mut dl, mut dh) = (vec![0.0; rows * n], vec![0.0; rows * n]);
        for r in 0..rows {
            let s = r * n..r * n + n;
            emb.eval(&l[s.clone()], &h[s.clone()], &u, t, &mut ws, &mut dl[s.clone()], &mut dh[s]);
        }
        Ok((
            Array2::from_shape_vec((rows, n), dl).unwrap().into_pyarray(py),
            Array2::from_shape_vec((rows, n), dh).unwrap().into_pyarray(py),
        ))
    }

    /// Box tubes for B problems: x0 (B, n); inputs (B, rows, m) lower / upper; one Bounds per
    /// problem or one shared. Returns (lower, upper) of shape (B, steps + 1, n) and inner boxes
    /// (B, steps, substeps, n); with `single` (B = 1) without the leading axis. With `out`, the
    /// tubes are written into its four arrays (B, rows, n), which are returned. The GIL is
    /// released; problems run in parallel.
    #[pyo3(signature = (x0_lo, x0_hi, u_lo, u_hi, bounds, params, dt, steps, substeps, method, disturbance, t0, inflate, out=None, single=false))]
    #[allow(clippy::too_many_arguments)]
    fn reach<'py>(
        &self,
        py: Python<'py>,
        x0_lo: PyReadonlyArray2<f64>,
        x0_hi: PyReadonlyArray2<f64>,
        u_lo: PyReadonlyArray3<f64>,
        u_hi: PyReadonlyArray3<f64>,
        bounds: Vec<PyRef<'py, PyBounds>>,
        params: PyReadonlyArray1<f64>,
        dt: f64,
        steps: usize,
        substeps: usize,
        method: &Bound<'_, PyAny>,
        disturbance: &Bound<'_, PyAny>,
        t0: f64,
        inflate: bool,
        out: Option<(Arr3<'py>, Arr3<'py>, Arr3<'py>, Arr3<'py>)>,
        single: bool,
    ) -> PyResult<(ArrD<'py>, ArrD<'py>, ArrD<'py>, ArrD<'py>)> {
        let tape = self.tape.clone();
        let n = tape.n();
        let method = parse::<Method>(&method)?;
        let mode = parse::<DisturbanceMode>(&disturbance)?;
        let (xl, b, c) = flat2(&x0_lo, "initial lower")?;
        let (xh, b2, c2) = flat2(&x0_hi, "initial upper")?;
        if c != n || c2 != n || b2 != b {
            return Err(PyValueError::new_err(format!("initial boxes must have shape (B, {n})")));
        }
        check_box(&xl, &xh, "initial box")?;
        let (ul, ush) = flat3(&u_lo);
        let (uh, ush2) = flat3(&u_hi);
        if ush != ush2 || (ush[0] != 1 && ush[0] != b) || ush[2] != tape.m() || (ush[1] != 1 && ush[1] < steps) {
            return Err(PyValueError::new_err(format!(
                "inputs must have shape (1 or B, 1 or steps, {}), got {:?}",
                tape.m(),
                ush
            )));
        }
        check_inputs(&ul, &uh, ush)?;
        if bounds.len() != 1 && bounds.len() != b {
            return Err(PyValueError::new_err(format!("give one Bounds or one per problem ({b}), got {}", bounds.len())));
        }
        let params = slice(&params, "params")?.to_vec();
        check_params(&tape, &params)?;
        let spec = ReachSpec { dt, steps, substeps, method, t0, inflate };
        let bounds: Vec<Arc<Bounds>> = bounds.iter().map(|bd| bd.bounds.clone()).collect();
        // the tubes are written straight into the result arrays (no per-tube copies): recycled
        // ones (`pool`), or the caller's `out`
        let k = steps * substeps;
        let rows = [steps + 1, steps + 1, k, k];
        if single && out.is_some() {
            return Err(PyValueError::new_err("single and out exclude each other (out is a batch's arrays)"));
        }
        if single && b != 1 {
            return Err(PyValueError::new_err(format!("single needs one problem, got {b}")));
        }
        let arrays: [ArrD<'py>; 4] = match out {
            None => {
                // the shapes the Python layer hands out (no reshapes, views or copies there)
                let batch: &[usize] = if single { &[] } else { &[b] };
                let ends = [batch, &[steps + 1, n]].concat();
                let inner = [batch, &[steps, substeps, n]].concat();
                [pool::array(py, &ends)?, pool::array(py, &ends)?, pool::array(py, &inner)?, pool::array(py, &inner)?]
            }
            Some((a, b_, c, d)) => {
                let given = [a, b_, c, d];
                for (arr, (&r, name)) in given.iter().zip(rows.iter().zip(["lower", "upper", "inner lower", "inner upper"])) {
                    if arr.shape() != [b, r, n] || !arr.is_c_contiguous() {
                        return Err(PyValueError::new_err(format!(
                            "out: the {name} array must be a writeable C-contiguous float64 array of shape ({b}, {r}, {n}), got shape {:?}",
                            arr.shape()
                        )));
                    }
                }
                given.map(|a| a.to_dyn().clone())
            }
        };
        // one exclusive borrow per array for the whole call: rust-numpy refuses a read-only array
        // and arrays that overlap (the same array twice, views of one buffer)
        let mut borrows = Vec::with_capacity(4);
        for arr in &arrays {
            borrows.push(arr.try_readwrite().map_err(|e| PyValueError::new_err(format!("out: {e}")))?);
        }
        let mut slices = borrows.iter_mut().map(|w| w.as_slice_mut().expect("checked contiguous"));
        let (lo_all, hi_all, ilo_all, ihi_all) =
            (slices.next().unwrap(), slices.next().unwrap(), slices.next().unwrap(), slices.next().unwrap());
        let result = py.detach(move || -> Result<(), String> {
            let embs = bounds
                .iter()
                .map(|bd| self.embedding_for(&tape, bd, &params, mode))
                .collect::<Result<Vec<_>, _>>()?;
            let per = ush[1] * ush[2];
            let items: Vec<BatchItem> = (0..b)
                .map(|i| {
                    let ui = if ush[0] == 1 { 0 } else { i };
                    BatchItem {
                        embedding: if embs.len() == 1 { 0 } else { i },
                        problem: Problem {
                            x0_lo: &xl[i * n..i * n + n],
                            x0_hi: &xh[i * n..i * n + n],
                            inputs: Inputs { lo: &ul[ui * per..ui * per + per], hi: &uh[ui * per..ui * per + per], rows: ush[1], m: ush[2] },
                        },
                    }
                })
                .collect();
            fn per_problem(all: &mut [f64], b: usize, len: usize) -> Vec<&mut [f64]> {
                if len == 0 {
                    (0..b).map(|_| <&mut [f64]>::default()).collect()
                } else {
                    all.chunks_mut(len).collect()
                }
            }
            let (rows, inner) = ((steps + 1) * n, k * n);
            let outs: Vec<TubeOut> = per_problem(lo_all, b, rows)
                .into_iter()
                .zip(per_problem(hi_all, b, rows))
                .zip(per_problem(ilo_all, b, inner).into_iter().zip(per_problem(ihi_all, b, inner)))
                .map(|((lower, upper), (inner_lower, inner_upper))| TubeOut { lower, upper, inner_lower, inner_upper })
                .collect();
            let res = if b == 1 {
                integrate::reach_lanes(&embs[0], &[items[0].problem], &spec, outs)
            } else {
                integrate::reach_batch_into(&embs, &items, &spec, outs)
            };
            for (i, r) in res.into_iter().enumerate() {
                r.map_err(|e| if b == 1 { e.to_string() } else { format!("problem {i}: {e}") })?;
            }
            Ok(())
        });
        result.map_err(PyValueError::new_err)?;
        drop(borrows);
        let [lower, upper, inner_lower, inner_upper] = arrays;
        Ok((lower, upper, inner_lower, inner_upper))
    }

    /// Point trajectories: x0 (B, n), u (1 or B, rows, m), w (1 or B, rows, p) -> (B, steps+1, n).
    #[pyo3(signature = (x0, u, w, params, dt, steps, substeps, t0))]
    #[allow(clippy::too_many_arguments)]
    fn simulate<'py>(
        &self,
        py: Python<'py>,
        x0: PyReadonlyArray2<f64>,
        u: PyReadonlyArray3<f64>,
        w: PyReadonlyArray3<f64>,
        params: PyReadonlyArray1<f64>,
        dt: f64,
        steps: usize,
        substeps: usize,
        t0: f64,
    ) -> PyResult<Arr3<'py>> {
        let tape = self.tape.clone();
        let (n, m, p) = (tape.n(), tape.m(), tape.p());
        let (xs, b, c) = flat2(&x0, "x0")?;
        if c != n {
            return Err(PyValueError::new_err(format!("x0 must have shape (B, {n})")));
        }
        if xs.iter().any(|v| !v.is_finite()) {
            return Err(PyValueError::new_err("x0 must be finite"));
        }
        let (us, ush) = flat3(&u);
        let (wsv, wsh) = flat3(&w);
        if (ush[0] != 1 && ush[0] != b) || ush[2] != m || (ush[1] != 1 && ush[1] < steps) {
            return Err(PyValueError::new_err(format!("u must have shape (1 or B, 1 or steps, {m}), got {ush:?}")));
        }
        if (wsh[0] != 1 && wsh[0] != b) || wsh[2] != p || (wsh[1] != 1 && wsh[1] < steps) {
            return Err(PyValueError::new_err(format!("w must have shape (1 or B, 1 or steps, {p}), got {wsh:?}")));
        }
        if us.iter().chain(&wsv).any(|v| !v.is_finite()) {
            return Err(PyValueError::new_err("u and w must be finite"));
        }
        let params = slice(&params, "params")?.to_vec();
        check_params(&tape, &params)?;
        let res = py.detach(move || -> Result<Vec<f64>, String> {
            let (up, wp) = (ush[1] * m, wsh[1] * p);
            let rows: Vec<Result<Vec<f64>, String>> = (0..b)
                .into_par_iter()
                .map(|i| {
                    let ui = if ush[0] == 1 { 0 } else { i };
                    let wi = if wsh[0] == 1 { 0 } else { i };
                    integrate::simulate(
                        &tape, &params, &xs[i * n..i * n + n],
                        &us[ui * up..ui * up + up], ush[1],
                        &wsv[wi * wp..wi * wp + wp], wsh[1],
                        dt, steps, substeps, t0,
                    )
                    .map_err(|e| format!("trajectory {i}: {e}"))
                })
                .collect();
            let mut all = Vec::with_capacity(b * (steps + 1) * n);
            for r in rows {
                all.extend(r?);
            }
            Ok(all)
        });
        let all = res.map_err(PyValueError::new_err)?;
        Ok(Array3::from_shape_vec((b, steps + 1, n), all).unwrap().into_pyarray(py))
    }
}

fn input_row(lo: &[f64], hi: &[f64], m: usize) -> PyResult<Vec<Interval>> {
    if lo.len() != m || hi.len() != m {
        return Err(PyValueError::new_err(format!("input interval must have {m} entries")));
    }
    // (the Python layer leaves a float64 point's finiteness to this check, as for tubes)
    check_inputs(lo, hi, [1, 1, m])?;
    lo.iter().zip(hi).map(|(&a, &b)| Interval::new(a, b).map_err(|e| PyValueError::new_err(format!("input interval: {e}")))).collect()
}

fn same_shape(a: &PyReadonlyArrayDyn<f64>, b: &PyReadonlyArrayDyn<f64>, what: &str) -> PyResult<Vec<usize>> {
    if a.as_array().shape() != b.as_array().shape() {
        return Err(PyValueError::new_err(format!("{what}: arguments must have the same shape (broadcast them first)")));
    }
    Ok(a.as_array().shape().to_vec())
}

fn no_nan(v: &[f64], what: &str) -> PyResult<()> {
    if v.iter().any(|x| x.is_nan()) {
        return Err(PyValueError::new_err(format!("{what}: argument contains NaN")));
    }
    Ok(())
}

fn oriented<'py>(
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
fn d_sin<'py>(py: Python<'py>, x: PyReadonlyArrayDyn<f64>, xhat: PyReadonlyArrayDyn<f64>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    oriented(py, x, xhat, decomp::d_sin, "d_sin")
}

#[pyfunction]
fn d_cos<'py>(py: Python<'py>, x: PyReadonlyArrayDyn<f64>, xhat: PyReadonlyArrayDyn<f64>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    oriented(py, x, xhat, decomp::d_cos, "d_cos")
}

/// d^{b1 b2}: arrays b1, b2, bhat1, bhat2 of one shape.
#[pyfunction]
fn d_mul<'py>(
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

/// Apply one interval function elementwise: `name` from sqr, sqrt, exp, log, sin, cos, tan, atan,
/// tanh, abs, neg, recip, powi (arg k), powf (arg k), add, sub, mul, div, min, max (second
/// interval in lo2 / hi2). Used by the property tests and available for users' own bounds.
#[pyfunction]
#[pyo3(signature = (name, lo, hi, lo2=None, hi2=None, k=0.0))]
fn interval_op<'py>(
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
            Some(i) if i.arity > 0 => {
                let c = if name == "powi" && (k != k.trunc() || k.abs() > i32::MAX as f64) {
                    return Err(PyValueError::new_err(format!("interval_op: powi needs an integer k, got {k}")));
                } else {
                    k
                };
                Some(reachbox_core::Op::from_code(i.code, 0, 1, c).ok_or_else(|| PyValueError::new_err(format!("interval_op: bad constant k = {k} for {name}")))?)
            }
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

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyTape>()?;
    m.add_class::<PyBounds>()?;
    m.add_function(wrap_pyfunction!(d_sin, m)?)?;
    m.add_function(wrap_pyfunction!(d_cos, m)?)?;
    m.add_function(wrap_pyfunction!(d_mul, m)?)?;
    m.add_function(wrap_pyfunction!(interval_op, m)?)?;
    let codes = PyDict::new(m.py());
    for (name, code, arity) in OPCODES {
        codes.set_item(*name, (*code, *arity))?;
    }
    m.add("OPCODES", codes)?;
    // the op table for the tracer: (name, code, arity, numpy ufuncs, commutative, doc)
    let info: Vec<_> = reachbox_core::ops::OP_INFO
        .iter()
        .map(|o| (o.name, o.code, o.arity, o.ufuncs.to_vec(), o.commutative, o.doc))
        .collect();
    m.add("OP_INFO", info)?;
    // the option names, the default first: METHODS ("rk4", ...), and per disturbance mode the
    // theorems it stands for
    m.add("METHODS", Method::ALL.iter().map(|(n, _)| *n).collect::<Vec<_>>())?;
    let modes = PyDict::new(m.py());
    for &(name, mode) in DisturbanceMode::ALL {
        let claims = PyDict::new(m.py());
        claims.set_item("reach", mode.theorem(Claim::Reach))?;
        claims.set_item("invariance", mode.theorem(Claim::Invariance))?;
        modes.set_item(name, claims)?;
    }
    m.add("DISTURBANCE_MODES", modes)?;
    m.add("ELEM_ULPS", reachbox_core::interval::ELEM_ULPS)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
