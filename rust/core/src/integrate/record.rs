//! Output recording: boxes collected state-major for a block of steps, then written problem by
//! problem into the tubes (with non-temporal stores for big batches).

use super::*;

/// Boxes of a block of steps, state-major as the lock-step state holds them, waiting to be
/// written to the tubes.
pub(super) struct Recorder {
    rows: Vec<f64>,
    at: Vec<usize>,
    width: usize,
    block: usize,
    inner: bool,
    /// Write with non-temporal stores, through `chunk` (one problem's boxes of the block).
    stream: bool,
    chunk: Vec<f64>,
}

impl Recorder {
    /// Bytes held per block: in the core's cache, and below malloc's mmap threshold (128 KiB), so
    /// that the buffer of every chunk comes from reused heap memory instead of fresh zeroed pages.
    const BYTES: usize = 64 * 1024;

    /// For `rows` boxes of `width` ends in all (a short tube gets a buffer of its size).
    pub(super) fn new(width: usize, rows: usize, inner: bool, stream: bool) -> Recorder {
        let block = (Self::BYTES / (8 * width.max(1))).max(1).min(rows.max(1));
        let chunk = if stream { Vec::with_capacity(width / 2 * block) } else { Vec::new() };
        Recorder { rows: Vec::with_capacity(width * block), at: Vec::with_capacity(block), width, block, inner, stream, chunk }
    }
    pub(super) fn push(&mut self, s: &[f64], at: usize) {
        self.rows.extend_from_slice(s);
        self.at.push(at);
    }
    pub(super) fn full(&self) -> bool {
        self.at.len() == self.block
    }
    /// Write every held box of the problems still running to row `at` of its tube.
    pub(super) fn flush(&mut self, outs: &mut [TubeOut], res: &[Result<(), ReachError>], n: usize, l: usize) {
        let nl = n * l;
        if self.stream && !self.at.is_empty() {
            // the held rows are consecutive rows of every tube: gather each problem's into one
            // run and stream it out
            let (first, count) = (self.at[0], self.at.len());
            // (rows are pushed in increasing order, so first and last tell)
            assert_eq!(self.at[count - 1], first + count - 1, "rows of a block are consecutive");
            for (q, o) in outs.iter_mut().enumerate() {
                if res[q].is_err() {
                    continue;
                }
                let (lo, hi) = if self.inner { (&mut o.inner_lower, &mut o.inner_upper) } else { (&mut o.lower, &mut o.upper) };
                for (dst, end) in [(lo, 0), (hi, nl)] {
                    self.chunk.clear();
                    for row in self.rows.chunks_exact(self.width) {
                        self.chunk.extend((0..n).map(|j| row[end + j * l + q]));
                    }
                    stream_copy(&self.chunk, &mut dst[first * n..(first + count) * n]);
                }
            }
            stream_fence();
            self.rows.clear();
            self.at.clear();
            return;
        }
        for (q, o) in outs.iter_mut().enumerate() {
            if res[q].is_err() {
                continue;
            }
            let (lo, hi) = if self.inner { (&mut o.inner_lower, &mut o.inner_upper) } else { (&mut o.lower, &mut o.upper) };
            for (row, &at) in self.rows.chunks_exact(self.width).zip(&self.at) {
                let (lo, hi) = (&mut lo[at * n..at * n + n], &mut hi[at * n..at * n + n]);
                for j in 0..n {
                    lo[j] = row[j * l + q];
                    hi[j] = row[nl + j * l + q];
                }
            }
        }
        self.rows.clear();
        self.at.clear();
    }
}

/// `dst.copy_from_slice(src)`, by non-temporal stores where the target allows (ordered for other
/// threads by [`stream_fence`]).
pub(super) fn stream_copy(src: &[f64], dst: &mut [f64]) {
    assert_eq!(src.len(), dst.len(), "stream_copy of slices of different lengths");
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_mm_loadu_pd, _mm_stream_pd};
        let (len, p) = (dst.len(), dst.as_mut_ptr());
        // f64 slices are 8-byte aligned: one plain store brings the rest to 16 bytes
        let mut i = ((p as usize) % 16 != 0 && len > 0) as usize;
        if i == 1 {
            dst[0] = src[0];
        }
        while i + 2 <= len {
            // SAFETY: i + 1 < len for both slices, and p + i is 16-byte aligned (SSE2 is part of
            // x86-64).
            unsafe { _mm_stream_pd(p.add(i), _mm_loadu_pd(src.as_ptr().add(i))) };
            i += 2;
        }
        if i < len {
            dst[i] = src[i];
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    dst.copy_from_slice(src);
}

/// Order the non-temporal stores of [`stream_copy`] before later stores (the thread's signal that
/// its tubes are done).
pub(super) fn stream_fence() {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: SSE2 is part of x86-64.
    unsafe {
        std::arch::x86_64::_mm_sfence()
    };
}
