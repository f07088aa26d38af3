//! `reachbox._core.Tape`: evaluation, the embedding, tubes (single and batched) and simulation.

use numpy::ndarray::{Array2, Array3};
use numpy::{IntoPyArray, PyArrayMethods, PyUntypedArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use reachbox_core::bounds::Bounds;
use reachbox_core::embed::{DisturbanceMode, Embedding, Plan};
use reachbox_core::integrate::speeds::TubeSteps;
use reachbox_core::integrate::{self, BatchItem, Inputs, Method, Problem, ReachSpec, Record, TubeOut};
use reachbox_core::interval::Interval;
use reachbox_core::tape::Tape;

use rayon::prelude::*;
use std::sync::{Arc, Mutex};
use crate::convert::*;
use crate::errors::*;
use crate::bounds::PyBounds;
use crate::derivatives;
use crate::means::PyPosteriorMeans;
use crate::prepared::PyPrepared;
use crate::pool;
use crate::watch;

/// Slack hints for validated tubes: pass one object as `hints=` to a loop's calls of
/// `System.reach(..., method="validated")` (any embedding) that compute similar tubes one after
/// another; each step's proof then starts from the slack and step halving the same step needed in
/// the last call, which saves checks (the proofs are the same; the boxes differ by some of the
/// slack). `len(h)`: the steps holding a hint, `h.checks`: the step checks of the last call,
/// `h.clear()`: start cold. Copies and pickles start empty. (The core's
/// `integrate::validated::SlackHints`.)
#[pyclass(name = "SlackHints", module = "reachbox._core", frozen)]
#[derive(Default)]
pub struct PySlackHints {
    pub(crate) hints: Mutex<integrate::validated::SlackHints>,
}

#[pymethods]
impl PySlackHints {
    #[new]
    fn new() -> PySlackHints {
        PySlackHints::default()
    }

    /// The number of (micro-)steps holding a hint.
    fn __len__(&self) -> usize {
        self.hints.lock().map(|h| h.len()).unwrap_or(0)
    }

    /// The step checks the last tube that used these hints made.
    #[getter]
    fn checks(&self) -> usize {
        self.hints.lock().map(|h| h.checks).unwrap_or(0)
    }

    /// Forget every hint (the next tube starts cold).
    fn clear(&self) {
        if let Ok(mut h) = self.hints.lock() {
            h.clear();
        }
    }

    fn __repr__(&self) -> String {
        format!("SlackHints({} steps)", self.__len__())
    }

    /// Copies and pickles start empty: the hints are a cache of the work, not a result.
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<(Bound<'py, pyo3::types::PyType>, ())> {
        Ok((slf.get_type(), ()))
    }
}

/// A compiled model tape.
#[pyclass(name = "Tape", module = "reachbox._core", frozen)]
pub(crate) struct PyTape {
    tape: Arc<Tape>,
    /// Embedding plans of recent calls (most recent first): a plan depends only on the bounds'
    /// structure, the parameter values and the mode, so a control loop that calls reach with
    /// updated tables of the same shape skips the per-call analysis (~90 us for 100 states).
    plans: Mutex<Vec<Arc<Plan>>>,
}

/// The wire form of a record (`reachbox.system._record` makes it): 0 keeps the last box only,
/// k >= 1 every k-th box and the last (1: all).
pub(crate) fn record_of(code: usize) -> Record {
    match code {
        0 => Record::Final,
        1 => Record::All,
        k => Record::Every(k),
    }
}

/// The sample indices a record keeps of `steps` steps (the times a tube or trajectory holds).
#[pyfunction]
pub(crate) fn recorded_steps(steps: usize, record: usize) -> Vec<usize> {
    record_of(record).samples(steps)
}

/// Plans kept per tape.
pub(crate) const PLAN_CACHE: usize = 8;

/// A tube's arrays as numpy, `(rows, n)` sample ends and `(rows - 1, substeps, n)` inner ends,
/// with as many rows as were integrated (tubes stopped at eq. 6.13's exit are shorter).
#[allow(clippy::type_complexity)]
fn tube_arrays(py: Python<'_>, t: integrate::TubeData, n: usize, substeps: usize) -> (Arr2<'_>, Arr2<'_>, Arr3<'_>, Arr3<'_>) {
    let rows = t.lower.len() / n.max(1);
    let a2 = |v: Vec<f64>| Array2::from_shape_vec((rows, n), v).unwrap().into_pyarray(py);
    let a3 = |v: Vec<f64>| Array3::from_shape_vec((rows.saturating_sub(1), substeps, n), v).unwrap().into_pyarray(py);
    (a2(t.lower), a2(t.upper), a3(t.inner_lower), a3(t.inner_upper))
}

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

    /// Point Jacobians: z (N, n + m + p) rows of (x, u, w), t (N,) -> (N, n, n + m + p).
    fn jacobian<'py>(&self, py: Python<'py>, z: PyReadonlyArray2<f64>, t: PyReadonlyArray1<f64>, params: PyReadonlyArray1<f64>) -> PyResult<Arr3<'py>> {
        let (v, r, c) = flat2(&z, "z")?;
        let rows = derivatives::rows(&self.tape, v.clone(), v, (r, c), t.as_array().to_vec(), "jacobian")?;
        let params = slice(&params, "params")?.to_vec();
        check_params(&self.tape, &params)?;
        derivatives::point(py, &self.tape, rows, params)
    }

    /// Interval Jacobians over boxes zlo, zhi (N, n + m + p): (lower, upper), each (N, n, n + m + p).
    fn jacobian_bounds<'py>(
        &self,
        py: Python<'py>,
        zlo: PyReadonlyArray2<f64>,
        zhi: PyReadonlyArray2<f64>,
        t: PyReadonlyArray1<f64>,
        params: PyReadonlyArray1<f64>,
    ) -> PyResult<(Arr3<'py>, Arr3<'py>)> {
        let (lo, r, c) = flat2(&zlo, "zlo")?;
        let (hi, _, _) = flat2(&zhi, "zhi")?;
        let rows = derivatives::rows(&self.tape, lo, hi, (r, c), t.as_array().to_vec(), "jacobian_bounds")?;
        let params = slice(&params, "params")?.to_vec();
        check_params(&self.tape, &params)?;
        derivatives::bounds(py, &self.tape, rows, params)
    }

    /// Mixed Jacobians (eqs. 7.17, 7.20-7.22) over boxes zlo, zhi (N, n + m + p) around `center`
    /// (N, n + m + p) with the variables taken in `order`: (M lower, M upper, f(center) lower,
    /// f(center) upper).
    #[allow(clippy::too_many_arguments, clippy::type_complexity)]
    fn mixed_jacobian<'py>(
        &self,
        py: Python<'py>,
        zlo: PyReadonlyArray2<f64>,
        zhi: PyReadonlyArray2<f64>,
        center: PyReadonlyArray2<f64>,
        order: Vec<usize>,
        t: PyReadonlyArray1<f64>,
        params: PyReadonlyArray1<f64>,
    ) -> PyResult<(Arr3<'py>, Arr3<'py>, Arr2<'py>, Arr2<'py>)> {
        let (lo, r, c) = flat2(&zlo, "zlo")?;
        let (hi, _, _) = flat2(&zhi, "zhi")?;
        let (cv, _, _) = flat2(&center, "center")?;
        let rows = derivatives::rows(&self.tape, lo, hi, (r, c), t.as_array().to_vec(), "mixed_jacobian")?;
        let params = slice(&params, "params")?.to_vec();
        check_params(&self.tape, &params)?;
        derivatives::mixed(py, &self.tape, rows, cv, order, params)
    }

    /// Interval evaluation of the outputs on boxes: (N, n) x bounds, (N, m) u, (N, p) w, times
    /// (N,) (or the intervals [t, t_hi]).
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (xlo, xhi, ulo, uhi, wlo, whi, t, params, t_hi=None))]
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
        t_hi: Option<PyReadonlyArray1<f64>>,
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
        let th = match &t_hi {
            Some(a) => a.as_array().to_vec(),
            None => ts.clone(),
        };
        if th.len() != ts.len() {
            return Err(PyValueError::new_err("eval_interval: t and t_hi must have the same length"));
        }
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
            let tr = Interval::new(ts[r], th[r]).map_err(verr)?;
            tape.eval(&x, &u, &w, tr, &params, &mut v);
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
    /// released; problems run in parallel. `record` (see `record_of`) picks the rows kept;
    /// `progress(done, total)` is called with the problem-steps done (see `watch`).
    #[pyo3(signature = (x0_lo, x0_hi, u_lo, u_hi, bounds, params, dt, steps, substeps, method, disturbance, t0, inflate, out=None, single=false, record=1, progress=None, hints=None))]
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
        record: usize,
        progress: Option<Bound<'py, PyAny>>,
        hints: Option<Bound<'py, PySlackHints>>,
    ) -> PyResult<(ArrD<'py>, ArrD<'py>, ArrD<'py>, ArrD<'py>, Option<(ArrD<'py>, ArrD<'py>)>)> {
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
        let spec = ReachSpec { dt, steps, substeps, method, t0, inflate, record: record_of(record) };
        let bounds: Vec<Arc<Bounds>> = bounds.iter().map(|bd| bd.bounds.clone()).collect();
        // the tubes are written straight into the result arrays (no per-tube copies): recycled
        // ones (`pool`), or the caller's `out`
        let (samples, inner_rows) = (spec.record.rows(steps), spec.record.inner_rows(steps));
        let k = inner_rows * substeps;
        let rows = [samples, samples, k, k];
        if single && out.is_some() {
            return Err(PyValueError::new_err("single and out exclude each other (out is a batch's arrays)"));
        }
        if single && b != 1 {
            return Err(PyValueError::new_err(format!("single needs one problem, got {b}")));
        }
        if hints.is_some() && (!single || method != Method::Validated) {
            return Err(PyValueError::new_err("hints apply to single tubes of method 'validated'"));
        }
        let hints = hints.as_ref().map(|h| h.get());
        let arrays: [ArrD<'py>; 4] = match out {
            None => {
                // the shapes the Python layer hands out (no reshapes, views or copies there)
                let batch: &[usize] = if single { &[] } else { &[b] };
                let ends = [batch, &[samples, n]].concat();
                let inner = [batch, &[inner_rows, substeps, n]].concat();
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
        // validated tubes: the step enclosures (B, inner rows, n), always in fresh arrays
        let step_arrays = if method == Method::Validated {
            let shape = if single { vec![inner_rows, n] } else { vec![b, inner_rows, n] };
            Some((pool::array(py, &shape)?, pool::array(py, &shape)?))
        } else {
            None
        };
        let mut step_borrows = Vec::with_capacity(2);
        if let Some((a, c)) = &step_arrays {
            for arr in [a, c] {
                step_borrows.push(arr.try_readwrite().map_err(|e| PyValueError::new_err(format!("step enclosure: {e}")))?);
            }
        }
        let mut step_slices = step_borrows.iter_mut().map(|w| w.as_slice_mut().expect("fresh arrays are contiguous"));
        let (slo_all, shi_all): (&mut [f64], &mut [f64]) =
            (step_slices.next().unwrap_or(&mut []), step_slices.next().unwrap_or(&mut []));
        let ns = watch::tube_ns(&tape, b, &spec);
        let result = watch::run(py, ns, progress.as_ref(), b * steps, move |w| -> Result<(), String> {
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
            let (rows, inner) = spec.sizes(n);
            let st = spec.step_size(n);
            let outs: Vec<TubeOut> = per_problem(lo_all, b, rows)
                .into_iter()
                .zip(per_problem(hi_all, b, rows))
                .zip(per_problem(ilo_all, b, inner).into_iter().zip(per_problem(ihi_all, b, inner)))
                .zip(per_problem(slo_all, b, st).into_iter().zip(per_problem(shi_all, b, st)))
                .map(|(((lower, upper), (inner_lower, inner_upper)), (step_lower, step_upper))| TubeOut {
                    lower,
                    upper,
                    inner_lower,
                    inner_upper,
                    step_lower,
                    step_upper,
                })
                .collect();
            let res = if let Some(h) = hints {
                let mut guard = h.hints.lock().map_err(|_| "the slack hints were poisoned by a panic".to_string())?;
                let out = outs.into_iter().next().expect("one output");
                vec![integrate::validated::reach_hinted(&embs[0], &items[0].problem, &spec, out, w, &mut guard)]
            } else if b == 1 {
                integrate::reach_lanes(&embs[0], &[items[0].problem], &spec, outs, w)
            } else {
                integrate::reach_batch_into(&embs, &items, &spec, outs, w)
            };
            for (i, r) in res.into_iter().enumerate() {
                r.map_err(|e| if b == 1 { e.to_string() } else { format!("problem {i}: {e}") })?;
            }
            Ok(())
        })?;
        result.map_err(PyValueError::new_err)?;
        drop(borrows);
        drop(step_borrows);
        let [lower, upper, inner_lower, inner_upper] = arrays;
        Ok((lower, upper, inner_lower, inner_upper, step_arrays))
    }

    /// A tube with its sensitivities (`deriv::sensitivity`): box x0 (n,), point inputs (1 or
    /// steps, m). Returns (lower, upper, inner lower, inner upper, d) with d (steps + 1, 2n, D),
    /// D = 2n + n_params + steps * m (initial lower / upper ends, parameters, input values by
    /// step; without the initial ends unless `initial`, without the parameters unless
    /// `with_params`).
    #[pyo3(signature = (x0_lo, x0_hi, u, bounds, params, dt, steps, substeps, method, disturbance, t0, inflate, hold=1, initial=true, with_params=true))]
    #[allow(clippy::too_many_arguments, clippy::type_complexity)]
    fn reach_sensitivity<'py>(
        &self,
        py: Python<'py>,
        x0_lo: PyReadonlyArray1<f64>,
        x0_hi: PyReadonlyArray1<f64>,
        u: PyReadonlyArray2<f64>,
        bounds: PyRef<'py, PyBounds>,
        params: PyReadonlyArray1<f64>,
        dt: f64,
        steps: usize,
        substeps: usize,
        method: &Bound<'_, PyAny>,
        disturbance: &Bound<'_, PyAny>,
        t0: f64,
        inflate: bool,
        hold: usize,
        initial: bool,
        with_params: bool,
    ) -> PyResult<(Arr2<'py>, Arr2<'py>, Arr3<'py>, Arr3<'py>, Arr3<'py>)> {
        use reachbox_core::deriv::sensitivity::{reach_sensitivity, SensitivityProblem, Wrt};
        let tape = self.tape.clone();
        let (n, m) = (tape.n(), tape.m());
        let method = parse::<Method>(method)?;
        let mode = parse::<DisturbanceMode>(disturbance)?;
        let (xl, xh) = initial_box(&x0_lo, &x0_hi, n)?;
        let (uv, _, rows) = input_schedule(&u, None, m, steps)?;
        let params = slice(&params, "params")?.to_vec();
        check_params(&tape, &params)?;
        let spec = ReachSpec { dt, steps, substeps, method, t0, inflate, record: Record::All };
        let bounds = bounds.bounds.clone();
        // (forward mode: one lane per direction)
        let ns = watch::estimate_ns(&tape, 2 * n + params.len() + steps / hold.max(1) * m, steps, substeps + 1, watch::LANE_NS);
        let res = watch::run(py, ns, None, steps, |w| {
            bounds.check_coords(n, m).map_err(|e| e.to_string())?;
            let p = SensitivityProblem { tape: &tape, bounds: &bounds, params: &params, mode, x0_lo: &xl, x0_hi: &xh, u: &uv, rows, hold, wrt: Wrt { initial, params: with_params } };
            reach_sensitivity(&p, &spec, w).map_err(|e| e.to_string())
        })?;
        let s = res.map_err(verr)?;
        let a2 = |v: Vec<f64>| Array2::from_shape_vec((steps + 1, n), v).unwrap().into_pyarray(py);
        let a3 = |v: Vec<f64>| Array3::from_shape_vec((steps, substeps, n), v).unwrap().into_pyarray(py);
        let d = Array3::from_shape_vec((steps + 1, 2 * n, s.dirs), s.d).unwrap().into_pyarray(py);
        Ok((a2(s.tube.lower), a2(s.tube.upper), a3(s.tube.inner_lower), a3(s.tube.inner_upper), d))
    }

    /// A prepared tube call (see `prepared.rs`): bounds, parameters, spec and mode fixed.
    #[pyo3(signature = (bounds, params, dt, steps, substeps, method, disturbance, t0, inflate, record=1))]
    #[allow(clippy::too_many_arguments)]
    fn prepare(
        &self,
        bounds: PyRef<'_, PyBounds>,
        params: PyReadonlyArray1<f64>,
        dt: f64,
        steps: usize,
        substeps: usize,
        method: &Bound<'_, PyAny>,
        disturbance: &Bound<'_, PyAny>,
        t0: f64,
        inflate: bool,
        record: usize,
    ) -> PyResult<PyPrepared> {
        let method = parse::<Method>(method)?;
        let mode = parse::<DisturbanceMode>(disturbance)?;
        let params = slice(&params, "params")?.to_vec();
        check_params(&self.tape, &params)?;
        let spec = ReachSpec { dt, steps, substeps, method, t0, inflate, record: record_of(record) };
        reachbox_core::integrate::check_spec(&spec).map_err(verr)?;
        PyPrepared::new(self.tape.clone(), bounds.bounds.clone(), params, mode, spec)
    }

    /// A tube of the Jacobian-based embedding (eqs. 7.27 / 7.29): box x0 (n,), inputs (1 or
    /// steps, m) lower / upper, `feedback` K (m, n) or None, `order` of the mixed Jacobian or None,
    /// `reference` (1, n) (integrated alongside from there) or (steps + 1, n) (given), `natural`:
    /// intersect with the natural embedding's field. Returns (lower, upper, inner lower, inner
    /// upper, reference, step enclosures: (lower, upper) for method 'validated', else None); with
    /// `stop` as many rows as were integrated (see the core's `reach_mixed`). `bounds` a list with
    /// `piece` steps each: the tube in pieces, each with its bounds (the core's
    /// `reach_mixed_pieces`; a given reference, no `natural`).
    #[pyo3(signature = (x0_lo, x0_hi, u_lo, u_hi, bounds, params, dt, steps, substeps, method, disturbance, t0, inflate, feedback, order, reference, natural, stop=None, piece=None, hints=None))]
    #[allow(clippy::too_many_arguments, clippy::type_complexity)]
    fn reach_mixed<'py>(
        &self,
        py: Python<'py>,
        x0_lo: PyReadonlyArray1<f64>,
        x0_hi: PyReadonlyArray1<f64>,
        u_lo: PyReadonlyArray2<f64>,
        u_hi: PyReadonlyArray2<f64>,
        bounds: &Bound<'py, PyAny>,
        params: PyReadonlyArray1<f64>,
        dt: f64,
        steps: usize,
        substeps: usize,
        method: &Bound<'_, PyAny>,
        disturbance: &Bound<'_, PyAny>,
        t0: f64,
        inflate: bool,
        feedback: Option<PyReadonlyArray2<f64>>,
        order: Option<Vec<usize>>,
        reference: PyReadonlyArray2<f64>,
        natural: bool,
        stop: Option<f64>,
        piece: Option<usize>,
        hints: Option<Bound<'py, PySlackHints>>,
    ) -> PyResult<(Arr2<'py>, Arr2<'py>, Arr3<'py>, Arr3<'py>, Arr2<'py>, Option<(Arr2<'py>, Arr2<'py>)>)> {
        use reachbox_core::embed::mixed::MixedEmbedding;
        use reachbox_core::integrate::mixed::{reach_mixed, reach_mixed_pieces, Reference};
        let (pieces, every) = crate::bounds::bounds_pieces(bounds, piece)?;
        let tape = self.tape.clone();
        let (n, m) = (tape.n(), tape.m());
        let method = parse::<Method>(method)?;
        let mode = parse::<DisturbanceMode>(disturbance)?;
        let (xl, xh) = initial_box(&x0_lo, &x0_hi, n)?;
        let (ul, uh, rows) = input_schedule(&u_lo, Some(&u_hi), m, steps)?;
        let k = match &feedback {
            Some(k) => {
                let (v, r, c) = flat2(k, "feedback")?;
                if (r, c) != (m, n) {
                    return Err(PyValueError::new_err(format!("feedback must have shape (m, n) = ({m}, {n}), got ({r}, {c})")));
                }
                Some(v)
            }
            None => None,
        };
        let (rv, rr, rc) = flat2(&reference, "reference")?;
        if rc != n || (rr != 1 && rr != steps + 1) {
            return Err(PyValueError::new_err(format!("reference must have shape ({n},) or (steps + 1, {n}) = ({}, {n})", steps + 1)));
        }
        let params = slice(&params, "params")?.to_vec();
        check_params(&tape, &params)?;
        let spec = ReachSpec { dt, steps, substeps, method, t0, inflate, record: Record::All };
        if every != usize::MAX && (natural || rr == 1) {
            return Err(PyValueError::new_err("a tube in pieces takes the reference trajectory (steps + 1, n) and no natural field"));
        }
        // (a mixed-Jacobian step costs about n + m + p natural ones)
        let ns = watch::estimate_ns(&tape, n + m + tape.p(), steps, substeps + 1, watch::SINGLE_NS);
        let hints = hints.as_ref().map(|h| h.get());
        let res = watch::run(py, ns, None, steps, |w| -> Result<_, String> {
            // (one tube at a time per hints object: a second thread waits here)
            let mut guard = match hints {
                Some(h) => Some(h.hints.lock().map_err(|_| "the slack hints were poisoned by a panic".to_string())?),
                None => None,
            };
            let hints = guard.as_deref_mut();
            if every != usize::MAX {
                let embs = pieces
                    .iter()
                    .map(|b| MixedEmbedding::new(&tape, b, &params, mode, k.as_deref(), order.as_deref()))
                    .collect::<Result<Vec<_>, _>>()?;
                let inputs = Inputs { lo: &ul, hi: &uh, rows, m };
                return reach_mixed_pieces(&embs, every, &xl, &xh, &rv, &inputs, &spec, stop, w, hints).map_err(|e| e.to_string());
            }
            let bounds = &pieces[0];
            let emb = MixedEmbedding::new(&tape, bounds, &params, mode, k.as_deref(), order.as_deref())?;
            let nat = if natural { Some(self.embedding_for(&tape, bounds, &params, mode)?) } else { None };
            let reference = if rr == 1 { Reference::From(&rv) } else { Reference::Given(&rv) };
            let inputs = Inputs { lo: &ul, hi: &uh, rows, m };
            let hints = hints.map(integrate::validated::HintSlots::whole);
            reach_mixed(&emb, nat.as_ref(), &xl, &xh, reference, &inputs, &spec, stop, w, hints).map_err(|e| e.to_string())
        })?;
        let mut t = res.map_err(verr)?;
        let rows = t.reference.len() / n.max(1);
        let reference = Array2::from_shape_vec((rows, n), t.reference).unwrap().into_pyarray(py);
        let step = if method == Method::Validated {
            let a2 = |v: Vec<f64>| Array2::from_shape_vec((rows - 1, n), v).unwrap().into_pyarray(py);
            Some((a2(std::mem::take(&mut t.tube.step_lower)), a2(std::mem::take(&mut t.tube.step_upper))))
        } else {
            None
        };
        let (lo, hi, il, ih) = tube_arrays(py, t.tube, n, substeps);
        Ok((lo, hi, il, ih, reference, step))
    }

    /// A controlled-invariant tube (eqs. 6.7-6.10): box x0 (n,), the inputs applied on lower /
    /// upper faces `up` / `down` (m,), `reference` (steps + 1, n), `band` (n,) kept around it,
    /// `stop`: end at the first sample `stop` or more from the reference. Returns (lower, upper,
    /// inner lower, inner upper) with as many rows as were integrated.
    #[pyo3(signature = (x0_lo, x0_hi, up, down, bounds, params, dt, steps, substeps, method, disturbance, t0, inflate, reference, band, stop=None))]
    #[allow(clippy::too_many_arguments, clippy::type_complexity)]
    fn reach_controlled<'py>(
        &self,
        py: Python<'py>,
        x0_lo: PyReadonlyArray1<f64>,
        x0_hi: PyReadonlyArray1<f64>,
        up: PyReadonlyArray1<f64>,
        down: PyReadonlyArray1<f64>,
        bounds: PyRef<'py, PyBounds>,
        params: PyReadonlyArray1<f64>,
        dt: f64,
        steps: usize,
        substeps: usize,
        method: &Bound<'_, PyAny>,
        disturbance: &Bound<'_, PyAny>,
        t0: f64,
        inflate: bool,
        reference: PyReadonlyArray2<f64>,
        band: PyReadonlyArray1<f64>,
        stop: Option<f64>,
    ) -> PyResult<(Arr2<'py>, Arr2<'py>, Arr3<'py>, Arr3<'py>)> {
        use reachbox_core::integrate::controlled::{reach_controlled, Authority};
        let tape = self.tape.clone();
        let n = tape.n();
        let method = parse::<Method>(method)?;
        let mode = parse::<DisturbanceMode>(disturbance)?;
        let (xl, xh) = initial_box(&x0_lo, &x0_hi, n)?;
        let (up, down) = (slice(&up, "up")?.to_vec(), slice(&down, "down")?.to_vec());
        let (rv, _, _) = flat2(&reference, "reference")?;
        let band = slice(&band, "band")?.to_vec();
        let params = slice(&params, "params")?.to_vec();
        check_params(&tape, &params)?;
        let spec = ReachSpec { dt, steps, substeps, method, t0, inflate, record: Record::All };
        let bounds = bounds.bounds.clone();
        let ns = watch::estimate_ns(&tape, 2, steps, substeps + 1, watch::SINGLE_NS);
        let res = watch::run(py, ns, None, steps, |w| -> Result<_, String> {
            let emb = self.embedding_for(&tape, &bounds, &params, mode)?;
            reach_controlled(&emb, &xl, &xh, &rv, &band, Authority { up: &up, down: &down }, &spec, stop, w).map_err(|e| e.to_string())
        })?;
        let t = res.map_err(verr)?;
        Ok(tube_arrays(py, t, n, substeps))
    }

    /// Per state the hold margins' speed bound over a tube (reachbox-core
    /// `integrate::speeds::TubeSteps::hold_speeds`): boxes lower / upper and the reference (steps + 1, n),
    /// the sample times (steps + 1,), the input bounds (m,), the step dt.
    #[allow(clippy::too_many_arguments)]
    fn hold_speeds(
        &self,
        py: Python<'_>,
        lower: PyReadonlyArray2<f64>,
        upper: PyReadonlyArray2<f64>,
        reference: PyReadonlyArray2<f64>,
        times: PyReadonlyArray1<f64>,
        u_lo: PyReadonlyArray1<f64>,
        u_hi: PyReadonlyArray1<f64>,
        bounds: PyRef<'_, PyBounds>,
        params: PyReadonlyArray1<f64>,
        dt: f64,
    ) -> PyResult<Vec<f64>> {
        let (lo, _, _) = flat2(&lower, "lower")?;
        let (hi, _, _) = flat2(&upper, "upper")?;
        let (rv, _, _) = flat2(&reference, "reference")?;
        let (ts, ul, uh) = (slice(&times, "times")?.to_vec(), slice(&u_lo, "u_lo")?.to_vec(), slice(&u_hi, "u_hi")?.to_vec());
        let params = slice(&params, "params")?.to_vec();
        let (tape, bounds) = (self.tape.clone(), bounds.bounds.clone());
        let steps = TubeSteps { tape: &tape, bounds: &[&*bounds], every: 1, params: &params, lower: &lo, upper: &hi, reference: &rv, times: &ts, dt };
        py.detach(|| steps.hold_speeds(&ul, &uh))
            .map_err(PyValueError::new_err)
    }

    /// Per step the held feedback law's bound of |x' - x_r'| over a tube (reachbox-core
    /// `integrate::speeds::TubeSteps::feedback_rates`): boxes and reference (steps + 1, n), times (steps + 1,),
    /// the reference inputs and their widening delta (steps, m), the gain K (m, n): (steps, n).
    /// `bounds` a list with `piece` steps each: each piece's steps with its bounds.
    #[pyo3(signature = (lower, upper, reference, times, u_ref, delta, gain, bounds, params, dt, piece=None))]
    #[allow(clippy::too_many_arguments)]
    fn feedback_rates<'py>(
        &self,
        py: Python<'py>,
        lower: PyReadonlyArray2<f64>,
        upper: PyReadonlyArray2<f64>,
        reference: PyReadonlyArray2<f64>,
        times: PyReadonlyArray1<f64>,
        u_ref: PyReadonlyArray2<f64>,
        delta: PyReadonlyArray2<f64>,
        gain: PyReadonlyArray2<f64>,
        bounds: &Bound<'py, PyAny>,
        params: PyReadonlyArray1<f64>,
        dt: f64,
        piece: Option<usize>,
    ) -> PyResult<Arr2<'py>> {
        let (pieces, every) = crate::bounds::bounds_pieces(bounds, piece)?;
        let (lo, _, _) = flat2(&lower, "lower")?;
        let (hi, _, _) = flat2(&upper, "upper")?;
        let (rv, _, _) = flat2(&reference, "reference")?;
        let (ur, _, _) = flat2(&u_ref, "u_ref")?;
        let (de, _, _) = flat2(&delta, "delta")?;
        let (k, _, _) = flat2(&gain, "gain")?;
        let ts = slice(&times, "times")?.to_vec();
        let params = slice(&params, "params")?.to_vec();
        let tape = self.tape.clone();
        let n = tape.n();
        let out = py
            .detach(|| {
                let bounds: Vec<&Bounds> = pieces.iter().map(|b| &**b).collect();
                TubeSteps { tape: &tape, bounds: &bounds, every, params: &params, lower: &lo, upper: &hi, reference: &rv, times: &ts, dt }
                    .feedback_rates(&ur, &de, &k)
            })
            .map_err(PyValueError::new_err)?;
        Ok(Array2::from_shape_vec((out.len() / n.max(1), n), out).unwrap().into_pyarray(py))
    }

    /// The point trajectory from x0 (n,) of a tape without inputs whose disturbances are the
    /// posterior means ``means`` at every RK4 stage: (steps + 1, n).
    #[pyo3(signature = (x0, means, params, dt, steps, substeps, t0))]
    #[allow(clippy::too_many_arguments)]
    fn simulate_means<'py>(
        &self,
        py: Python<'py>,
        x0: PyReadonlyArray1<f64>,
        means: &PyPosteriorMeans,
        params: PyReadonlyArray1<f64>,
        dt: f64,
        steps: usize,
        substeps: usize,
        t0: f64,
    ) -> PyResult<Arr2<'py>> {
        let tape = self.tape.clone();
        let n = tape.n();
        let x0 = slice(&x0, "x0")?.to_vec();
        if x0.len() != n || x0.iter().any(|v| !v.is_finite()) {
            return Err(PyValueError::new_err(format!("x0 must be {n} finite values")));
        }
        let params = slice(&params, "params")?.to_vec();
        check_params(&tape, &params)?;
        let mut m = means.means.clone();
        let mut out = vec![0.0; (steps + 1) * n];
        let ns = watch::estimate_ns(&tape, 1, steps, substeps * 4, watch::POINT_NS);
        let res = watch::run(py, ns, None, steps, |w| {
            integrate::simulate_means_into(&tape, &params, &mut m, &x0, dt, steps, substeps, t0, Record::All, &mut out, w)
        })?;
        res.map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok(Array2::from_shape_vec((steps + 1, n), out).unwrap().into_pyarray(py))
    }

    /// Point trajectories: x0 (B, n), u (1 or B, rows, m), w (1 or B, rows, p) -> (B, rows kept,
    /// n) (`record` as for `reach`; `progress(done, total)` with the trajectory-steps done).
    #[pyo3(signature = (x0, u, w, params, dt, steps, substeps, t0, record=1, progress=None))]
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
        record: usize,
        progress: Option<Bound<'py, PyAny>>,
    ) -> PyResult<ArrD<'py>> {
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
        let record = record_of(record);
        let rows = record.rows(steps);
        // written in place, trajectory by trajectory, into one (recycled) array
        let array = pool::array(py, &[b, rows, n])?;
        let mut borrow = array.try_readwrite().map_err(|e| PyValueError::new_err(e.to_string()))?;
        let all = borrow.as_slice_mut().expect("a fresh contiguous array");
        let ns = watch::estimate_ns(&tape, b, steps, substeps, watch::POINT_NS);
        let res = watch::run(py, ns, progress.as_ref(), b * steps, move |watch| -> Result<(), String> {
            let (up, wp) = (ush[1] * m, wsh[1] * p);
            let chunk = (rows * n).max(1);
            let failed: Vec<String> = all
                .par_chunks_mut(chunk)
                .enumerate()
                .filter_map(|(i, out)| {
                    let ui = if ush[0] == 1 { 0 } else { i };
                    let wi = if wsh[0] == 1 { 0 } else { i };
                    integrate::simulate_into(
                        &tape, &params, &xs[i * n..i * n + n],
                        &us[ui * up..ui * up + up], ush[1],
                        &wsv[wi * wp..wi * wp + wp], wsh[1],
                        dt, steps, substeps, t0, record, out, watch,
                    )
                    .err()
                    .map(|e| format!("trajectory {i}: {e}"))
                })
                .collect();
            failed.into_iter().next().map_or(Ok(()), Err)
        })?;
        res.map_err(PyValueError::new_err)?;
        drop(borrow);
        Ok(array)
    }
}
