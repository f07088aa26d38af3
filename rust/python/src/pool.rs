//! Recycled memory for big result arrays.
//!
//! A batch of tubes is tens of MB. Fresh memory for it comes from the kernel as untouched pages,
//! each faulted in and zeroed on its first write: for 4096 quadrotor tubes (40 MB) that was 40 %
//! of a call. A control loop drops each result before the next call, so the buffers of dropped
//! results are kept (up to [`MAX_HELD`] bytes) and handed to the next call of the same size: the
//! arrays are ordinary numpy arrays whose memory returns here when the last reference goes.

use numpy::ndarray::{ArrayViewD, IxDyn};
use numpy::PyArrayDyn;
use pyo3::prelude::*;
use std::sync::Mutex;

/// Smaller buffers are left to malloc, which reuses them anyway.
const MIN_BYTES: usize = 1 << 20;
/// Most memory held for reuse; the oldest buffers go first.
const MAX_HELD: usize = 256 << 20;

static POOL: Mutex<Vec<Vec<f64>>> = Mutex::new(Vec::new());

/// Owner of a result array's memory (the array's `base`); gives it back to the pool when freed.
#[pyclass(frozen, module = "reachbox._core")]
struct PooledBuffer {
    data: Mutex<Vec<f64>>,
}

impl Drop for PooledBuffer {
    fn drop(&mut self) {
        let data = std::mem::take(self.data.get_mut().unwrap_or_else(|e| e.into_inner()));
        give_back(data);
    }
}

fn take(len: usize) -> Vec<f64> {
    let mut pool = POOL.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(i) = pool.iter().position(|v| v.len() == len) {
        return pool.remove(i);
    }
    drop(pool);
    // (calloc: big blocks come as zero pages, written once by the engine)
    vec![0.0; len]
}

fn give_back(data: Vec<f64>) {
    let bytes = data.len() * 8;
    if !(MIN_BYTES..=MAX_HELD).contains(&bytes) {
        return;
    }
    let mut pool = POOL.lock().unwrap_or_else(|e| e.into_inner());
    let mut held: usize = pool.iter().map(|v| v.len() * 8).sum();
    while held + bytes > MAX_HELD {
        held -= pool.remove(0).len() * 8;
    }
    pool.push(data);
}

/// A C-contiguous float64 array of `shape` on recycled memory (contents unspecified: the caller
/// overwrites every element).
pub fn array<'py>(py: Python<'py>, shape: &[usize]) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let len = shape.iter().product::<usize>();
    if len * 8 < MIN_BYTES {
        return Ok(PyArrayDyn::zeros(py, IxDyn(shape), false));
    }
    let mut data = take(len);
    // (a pointer with write provenance: numpy and the engine write through the array)
    let ptr = data.as_mut_ptr();
    let owner = Bound::new(py, PooledBuffer { data: Mutex::new(data) })?;
    // SAFETY: `ptr` points to `len` initialised f64 owned by `owner`'s vector, which is never
    // resized, read or moved out while `owner` lives (only its drop takes it), and the array keeps
    // `owner` alive as its base.
    let view = unsafe { ArrayViewD::from_shape_ptr(IxDyn(shape), ptr) };
    Ok(unsafe { PyArrayDyn::borrow_from_array(&view, owner.into_any()) })
}
