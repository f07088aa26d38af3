"""Long calls: which boxes a call keeps (``record=``), the size limit on results, and progress.

Interrupts need nothing from the caller: an engine call estimated to run for more than about
20 ms on the main thread (``reach``, ``reach_batch``, ``simulate``, sensitivities, the
Jacobian-based and controlled tubes) runs on the engine's threads while the calling thread looks
at Python's signal handlers every 5 ms; Ctrl-C (or any handler that raises) stops the engine at
its next step and the call raises that exception, with no engine thread left running. Shorter
calls handle a signal when they return. After an interrupt, the arrays of a ``reach_batch(...,
out=)`` hold the rows written so far and stale rows elsewhere: the exception says so in a note.
"""

from __future__ import annotations

import numbers
import os
import sys
from typing import Any, Callable, Literal, Union

import numpy as np

from . import _core

__all__ = ["Record", "ResultTooLarge", "record_code", "recorded_steps", "result_limit", "set_result_limit",
           "check_result_size", "Progress"]

#: ``"all"`` (every box), ``"final"`` (the last one), or k >= 1: every k-th box from the first,
#: plus the last.
Record = Union[Literal["all", "final"], int]

#: A progress argument: True (a tqdm bar, or lines on stderr without tqdm), or a callable
#: ``progress(done, total)`` called with the problem-steps done about every 0.1 s and at the end.
Progress = Union[bool, Callable[[int, int], Any], None]


def record_code(record: Any) -> int:
    """The engine's code of a record: 0 for ``"final"``, k for every k-th box (1 for ``"all"``)."""
    if isinstance(record, str) and record == "all":
        return 1
    if isinstance(record, str) and record == "final":
        return 0
    if isinstance(record, (numbers.Integral, np.integer)) and not isinstance(record, (bool, np.bool_)):
        if record >= 1:
            return int(record)
        raise ValueError(f"record must be 'all', 'final' or an integer >= 1, got {record}")
    raise ValueError(f"record must be 'all', 'final' or an integer >= 1, got {record!r} "
                     f"({type(record).__name__})")


def recorded_steps(steps: int, record: Record = "all") -> np.ndarray:
    """The integration steps (0..steps) whose boxes a call with ``record`` keeps, in order: the
    rows of its tube (their times are ``t0 + dt * recorded_steps(...)``)."""
    if isinstance(steps, bool) or not isinstance(steps, (numbers.Integral, np.integer)) or steps < 0:
        raise ValueError(f"steps must be an integer >= 0, got {steps!r}")
    a = np.asarray(_core.recorded_steps(int(steps), record_code(record)), dtype=np.int64)
    a.setflags(write=False)
    return a


# ------------------------------------------------------------------ result size


class ResultTooLarge(MemoryError):
    """A call's result arrays would take more memory than :func:`result_limit` allows."""


_LIMIT: int | None = None
#: Results smaller than this are never checked (reading the available memory costs a system call).
RESULT_UNCHECKED = 64 << 20


def _available_bytes() -> int | None:
    """Memory available to new allocations (Linux: MemAvailable; elsewhere free pages), if known."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):
        return None


def result_limit() -> int | None:
    """The largest result (bytes of a call's output arrays) a call may allocate: the value given
    to :func:`set_result_limit`, else half of the memory available now (None: unknown, no
    limit)."""
    if _LIMIT is not None:
        return _LIMIT
    avail = _available_bytes()
    return None if avail is None else avail // 2


def set_result_limit(nbytes: int | None) -> None:
    """Set the result size limit in bytes (None: back to half of the available memory)."""
    global _LIMIT
    if nbytes is not None and (isinstance(nbytes, bool) or not isinstance(nbytes, (numbers.Integral, np.integer))
                               or nbytes < 1):
        raise ValueError(f"nbytes must be a positive integer or None, got {nbytes!r}")
    _LIMIT = None if nbytes is None else int(nbytes)


def _size(nbytes: float) -> str:
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if nbytes >= scale:
            return f"{nbytes / scale:.1f} {unit}"
    return f"{int(nbytes)} B"


def check_result_size(nbytes: int, what: str) -> None:
    """Raise :class:`ResultTooLarge` before a call allocates ``nbytes`` of results above the limit."""
    if nbytes < RESULT_UNCHECKED:
        return
    limit = result_limit()
    if limit is not None and nbytes > limit:
        raise ResultTooLarge(
            f"{what}: the result would take {_size(nbytes)}, above the limit of {_size(limit)} "
            f"(half the available memory, or reachbox.set_result_limit): keep fewer boxes with "
            f"record='final' or record=k (every k-th step), or split the call")


# ------------------------------------------------------------------ progress


class _Lines:
    """A progress display without tqdm: a line on stderr at most every 2 s and at the end."""

    def __init__(self, desc: str) -> None:
        self.desc, self.shown = desc, -1.0

    def __call__(self, done: int, total: int) -> None:
        import time
        now = time.monotonic()
        if done >= total or now - self.shown >= 2.0:
            self.shown = now
            pct = 100.0 * done / total if total else 100.0
            print(f"{self.desc}: {done}/{total} steps ({pct:.0f}%)", file=sys.stderr, flush=True)


def progress_reporter(progress: Progress, desc: str) -> tuple[Callable[[int, int], Any] | None, Callable[[], Any] | None]:
    """The engine's ``progress(done, total)`` for a call's ``progress`` argument and what to call
    when the call ends (None, None for no progress)."""
    if progress is None or progress is False:
        return None, None
    if callable(progress):
        return progress, None
    if progress is not True:
        raise TypeError(f"progress must be True, False, None or a callable progress(done, total), "
                        f"got {type(progress).__name__}")
    try:
        from tqdm.auto import tqdm
    except ImportError:
        return _Lines(desc), None
    bar = tqdm(desc=desc, unit="step", unit_scale=True)

    def update(done: int, total: int) -> None:
        if bar.total != total:
            bar.total = total
        bar.update(done - bar.n)

    return update, bar.close


def note_partial_out(error: BaseException, what: str) -> None:
    """Say on an exception from a call with ``out=`` that the arrays hold partial results."""
    if hasattr(error, "add_note"):
        error.add_note(f"{what}: the arrays of out= hold the rows written before the call stopped "
                       f"and earlier contents elsewhere; do not use them as a result")
