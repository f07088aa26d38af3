//! `reachbox._core`: thin PyO3 bindings of reachbox-core. They convert numpy arrays, validate,
//! call the core with the GIL released, and turn every core error into a `ValueError`. Shape and
//! dtype normalisation happens in the Python layer (`reachbox.system`); this layer re-checks sizes
//! so that nothing can index out of bounds.

//!
//! One module per area: `tape` (the model: evaluation, embedding, tubes, simulation), `derivatives`
//! (its Jacobians), `prepared` (tube calls with the fixed arguments validated once), `bounds`,
//! `intervals` (elementwise interval functions and decompositions), `margins` (tube MPC's
//! separation margins), `means` (GP posterior means for reference roll-outs), `convert` (arrays in and out,
//! size checks), `errors` (core errors to Python exceptions), `pool` (recycled result memory).

mod bounds;
mod convert;
mod derivatives;
mod errors;
mod intervals;
mod margins;
mod means;
mod pool;
mod prepared;
mod tape;
mod watch;

use bounds::{PyBounds, PyCoord, PyTable};
use intervals::{d_cos, d_mul, d_sin, interval_op};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use reachbox_core::embed::{Claim, DisturbanceMode};
use reachbox_core::integrate::Method;
use reachbox_core::names::Named;
use reachbox_core::tape::OPCODES;
use tape::PyTape;

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyTape>()?;
    m.add_class::<tape::PySlackHints>()?;
    m.add_class::<PyBounds>()?;
    m.add_class::<PyCoord>()?;
    m.add_class::<PyTable>()?;
    m.add_class::<prepared::PyPrepared>()?;
    m.add_function(wrap_pyfunction!(d_sin, m)?)?;
    m.add_function(wrap_pyfunction!(d_cos, m)?)?;
    m.add_function(wrap_pyfunction!(d_mul, m)?)?;
    m.add_function(wrap_pyfunction!(interval_op, m)?)?;
    m.add_function(wrap_pyfunction!(tape::recorded_steps, m)?)?;
    m.add_function(wrap_pyfunction!(margins::separations, m)?)?;
    m.add_class::<margins::PyMarginProgram>()?;
    m.add_class::<means::PyPosteriorMeans>()?;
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

