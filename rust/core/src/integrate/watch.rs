//! How a long call is stopped and followed from outside: a flag the integrators read once per
//! step (a relaxed load of a line no one writes until the stop, so it stays in the core's cache)
//! and a counter of finished problem-steps they add to in blocks. The caller (the Python binding's
//! poller) sets the flag; the integrators return [`ReachError::Interrupted`] at their next step.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// A call's stop flag and progress counter.
#[derive(Debug)]
pub struct Watch {
    stop: AtomicBool,
    done: AtomicUsize,
    /// Count finished steps (only when someone reads them: the adds are shared writes).
    counting: bool,
}

/// The watch of calls no one watches: never stopped, not counted.
static IDLE: Watch = Watch::new(false);

/// Steps a problem accumulates before adding them to the shared counter.
pub const COUNT_BLOCK: usize = 64;

impl Watch {
    pub const fn new(counting: bool) -> Watch {
        Watch { stop: AtomicBool::new(false), done: AtomicUsize::new(0), counting }
    }
    pub fn idle() -> &'static Watch {
        &IDLE
    }
    /// Ask the call to stop at its next step.
    pub fn stop(&self) {
        self.stop.store(true, Ordering::Relaxed);
    }
    #[inline(always)]
    pub fn stopped(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }
    /// Problem-steps finished so far.
    pub fn done(&self) -> usize {
        self.done.load(Ordering::Relaxed)
    }
    #[inline]
    pub fn counting(&self) -> bool {
        self.counting
    }
    #[inline]
    pub fn add(&self, steps: usize) {
        if self.counting && steps > 0 {
            self.done.fetch_add(steps, Ordering::Relaxed);
        }
    }
}

/// A problem's steps, added to a [`Watch`] every [`COUNT_BLOCK`] steps and when it ends.
pub struct Tally<'w> {
    watch: &'w Watch,
    pending: usize,
    /// Problems stepped together (lanes).
    per_step: usize,
}

impl<'w> Tally<'w> {
    pub fn new(watch: &'w Watch, per_step: usize) -> Tally<'w> {
        Tally { watch, pending: 0, per_step }
    }
    /// One step of every problem done.
    #[inline(always)]
    pub fn step(&mut self) {
        if self.watch.counting() {
            self.pending += 1;
            if self.pending == COUNT_BLOCK {
                self.watch.add(self.pending * self.per_step);
                self.pending = 0;
            }
        }
    }
    /// The steps a problem did not take (it failed or stopped early) count as done: progress
    /// reaches its total.
    pub fn skip(&mut self, steps: usize) {
        self.watch.add(steps * self.per_step);
    }
}

impl Drop for Tally<'_> {
    fn drop(&mut self) {
        self.watch.add(self.pending * self.per_step);
    }
}
