//! Errors converted in one place: every core error becomes a `ValueError` with the core's
//! message; a named option of the wrong type a `TypeError` naming it.

use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyString;
use reachbox_core::names::Named;

pub(crate) fn verr(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// An option given by name (`method`, `disturbance`), parsed with the engine's messages.
pub(crate) fn parse<T: Named>(obj: &Bound<'_, PyAny>) -> PyResult<T> {
    let s = obj.cast::<PyString>().map_err(|_| {
        PyTypeError::new_err(format!("{} must be a string, one of {}", T::WHAT, T::names()))
    })?;
    T::from_name(&s.to_cow()?).map_err(PyValueError::new_err)
}
