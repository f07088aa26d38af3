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

/// Steps between two looks at the stop flag and two adds to the counter: 64 steps of the
/// cheapest tube (a 4-state model, ~0.5 us a step) are 30 us, far below a signal's patience.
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

/// The steps of a loop in blocks of [`COUNT_BLOCK`]: the stop flag is read and the counter
/// advanced between blocks only. (Not a closure API: an atomic access inside the step loop, or
/// the step body as a closure, costs the loop its registers or its vector instruction set: 4-7 %
/// on small tubes, measured.)
pub struct Blocks<'w> {
    watch: &'w Watch,
    next: usize,
    counted: usize,
    steps: usize,
    per_step: usize,
}

/// The watch was stopped.
#[derive(Debug)]
pub struct Stopped;

impl<'w> Blocks<'w> {
    pub fn new(watch: &'w Watch, steps: usize, per_step: usize) -> Blocks<'w> {
        Blocks { watch, next: 0, counted: 0, steps, per_step }
    }
    /// The next block of steps (the one before counted as done), `None` after the last.
    #[inline(always)]
    pub fn next_block(&mut self) -> Result<Option<std::ops::Range<usize>>, Stopped> {
        self.watch.add((self.next - self.counted) * self.per_step);
        self.counted = self.next;
        if self.next >= self.steps {
            return Ok(None);
        }
        if self.watch.stopped() {
            return Err(Stopped);
        }
        let block = self.next..(self.next + COUNT_BLOCK).min(self.steps);
        self.next = block.end;
        Ok(Some(block))
    }
    /// The loop ends early: the steps it did not take count as done (progress reaches its total).
    pub fn finish(&mut self) {
        self.watch.add((self.steps - self.counted) * self.per_step);
        self.counted = self.steps;
    }
}
