//! Long engine calls from Python: run with the GIL released, stopped by a pending signal
//! (Ctrl-C), with progress reports.
//!
//! Python runs signal handlers only on the main thread and only between bytecodes, so a call that
//! keeps the main thread inside Rust for seconds ignores Ctrl-C until it returns. A watched call
//! runs the engine on the rayon pool while the calling thread waits; every [`POLL`] it takes the
//! GIL, runs the pending handlers (`PyErr_CheckSignals`) and, if one raises, sets the engine's
//! stop flag ([`Watch`]), waits for the engine to notice (at its next step) and raises that
//! exception. Progress callbacks are called from the same loop, never from the engine.
//!
//! Short calls (estimated under [`WATCHED_NS`] of work) skip all this: handing work to the pool
//! costs tens of microseconds, and a signal arriving during them is handled when they return.
//! The shortest (under [`DETACHED_NS`], a control loop's tube) keep the GIL: releasing and taking
//! it back would cost a fifth of the call, and no other thread waits long for them.

use pyo3::prelude::*;
use reachbox_core::integrate::{ReachSpec, Watch};
use reachbox_core::tape::Tape;
use std::sync::mpsc::{sync_channel, RecvTimeoutError};
use std::time::{Duration, Instant};

/// How often a watched call looks at Python's signals.
pub(crate) const POLL: Duration = Duration::from_millis(5);
/// How often it reports progress.
pub(crate) const REPORT: Duration = Duration::from_millis(100);
/// Calls estimated to take less (nanoseconds of one thread) run unwatched.
pub(crate) const WATCHED_NS: f64 = 20e6;
/// Calls estimated to take less run with the GIL held.
pub(crate) const DETACHED_NS: f64 = 50e3;

/// A rough time in nanoseconds of `problems` tubes of `steps` steps of `micro` micro-steps on
/// `tape`, `lanes` when they run in lock-step lanes (it only decides whether a call is watched).
/// One thread's time, measured on the planar quadrotor (17 ops, 6 states): a single tube ~7 ns,
/// a lane of a batch ~1.7 ns, a point trajectory (`simulate`) ~2 ns per op, state and micro-step.
pub(crate) fn estimate_ns(tape: &Tape, problems: usize, steps: usize, micro: usize, per_op_state: f64) -> f64 {
    problems as f64 * steps as f64 * micro as f64 * per_op_state * (tape.len() * tape.n()).max(1) as f64
}

/// Nanoseconds per op, state and micro-step: a single tube, a lane of a batch, a point trajectory.
pub(crate) const SINGLE_NS: f64 = 7.0;
pub(crate) const LANE_NS: f64 = 1.7;
pub(crate) const POINT_NS: f64 = 2.0;

/// [`estimate_ns`] for tubes of `spec`.
pub(crate) fn tube_ns(tape: &Tape, problems: usize, spec: &ReachSpec) -> f64 {
    let per = if problems == 1 { SINGLE_NS } else { LANE_NS };
    estimate_ns(tape, problems, spec.steps, spec.substeps + 1, per)
}

/// Is this the interpreter's main thread (the only one that runs signal handlers)?
fn main_thread(py: Python<'_>) -> PyResult<bool> {
    let threading = py.import("threading")?;
    Ok(threading.call_method0("current_thread")?.is(&threading.call_method0("main_thread")?))
}

/// `work` with the GIL released; watched (interruptible, see the module docs) when it is
/// estimated to take `ns` or more on the main thread, or when `progress(done, total)` is given
/// (called about every [`REPORT`] and once at the end with the problem-steps done).
pub(crate) fn run<T, F>(py: Python<'_>, ns: f64, progress: Option<&Bound<'_, PyAny>>, total: usize, work: F) -> PyResult<T>
where
    T: Send,
    F: FnOnce(&Watch) -> T + Send,
{
    if progress.is_none() && ns < DETACHED_NS {
        return Ok(work(Watch::idle()));
    }
    if progress.is_none() && (ns < WATCHED_NS || !main_thread(py)?) {
        return Ok(py.detach(|| work(Watch::idle())));
    }
    let watch = Watch::new(progress.is_some());
    let report = progress.map(|p| p.clone().unbind());
    let mut failure: Option<PyErr> = None;
    let out = py.detach(|| {
        let (tx, rx) = sync_channel::<T>(1);
        let w = &watch;
        rayon::in_place_scope(|s| {
            s.spawn(move |_| {
                // (the receiver waits for this until the end of the scope)
                let _ = tx.send(work(w));
            });
            let mut reported = Instant::now();
            loop {
                match rx.recv_timeout(POLL) {
                    Ok(v) => return Some(v),
                    // the work panicked: the scope raises it
                    Err(RecvTimeoutError::Disconnected) => return None,
                    Err(RecvTimeoutError::Timeout) => {}
                }
                if failure.is_some() {
                    continue;
                }
                Python::attach(|py| {
                    let mut r = py.check_signals();
                    if let (Ok(()), Some(cb)) = (&r, &report) {
                        if reported.elapsed() >= REPORT {
                            reported = Instant::now();
                            r = cb.call1(py, (watch.done(), total)).map(|_| ());
                        }
                    }
                    if let Err(e) = r {
                        failure = Some(e);
                        watch.stop();
                    }
                });
            }
        })
    });
    if let Some(e) = failure {
        return Err(e);
    }
    let out = out.expect("a finished call sends its result");
    if let Some(cb) = &report {
        cb.call1(py, (watch.done(), total))?;
    }
    Ok(out)
}
