"""One BLAS thread inside the library's loops (controller steps, recomputations, GP updates).

The library's dense linear algebra is small: GP factors of tens of observations against a few
hundred grid nodes, SLSQP's QP over a few dozen constraints. There OpenBLAS's threads take no time
off a call, but after one they spin on the other cores, and threaded kernels round differently
with the thread count. Measured on the 2-vCPU development machine (BENCHMARKS.md, "One BLAS
thread"): a ch. 7 landing used 1.7x the CPU of its wall time and took 17 % longer than with one
thread, a multirotor MPC landing 1.8x, and the multirotor study's trajectories differed between
one and two threads, so results depended on the machine's core count.

:func:`one_blas_thread` (a decorator) runs a call with every loaded BLAS library at one thread and
puts the previous counts back when the outermost such call returns. OpenBLAS's count is
process-wide: while a decorated call runs, BLAS calls from other Python threads run single-threaded
too. Without ``threadpoolctl`` (a dependency) it does nothing.
"""

from __future__ import annotations

import functools
import sys
import threading
from typing import Any, Callable, TypeVar

__all__ = ["one_blas_thread"]

F = TypeVar("F", bound=Callable[..., Any])

_lock = threading.Lock()
_depth = 0
_saved: list[tuple[Callable[[int], Any], int]] = []
_libs: list[tuple[Callable[[], int], Callable[[int], Any]]] | None = None
_seen = -1


def _controllers() -> list[tuple[Callable[[], int], Callable[[int], Any]]]:
    """Per BLAS library loaded now, its thread count's getter and setter (rescanned when the
    process has loaded more modules, e.g. a BLAS imported after the first call)."""
    global _libs, _seen
    if _libs is None or len(sys.modules) != _seen:
        _seen = len(sys.modules)
        try:
            from threadpoolctl import ThreadpoolController

            _libs = [_access(c) for c in ThreadpoolController().lib_controllers if c.user_api == "blas"]
        except Exception:  # (threadpoolctl missing or unable to read a library: leave BLAS alone)
            _libs = []
    return _libs


def _access(c: Any) -> tuple[Callable[[], int], Callable[[int], Any]]:
    # OpenBLAS's own two functions, resolved once (~0.3 us a call; threadpoolctl's methods look
    # the symbol up on every call, ~3 us), else threadpoolctl's methods
    try:
        if c.internal_api == "openblas":
            return c._get_symbol("openblas_get_num_threads"), c._get_symbol("openblas_set_num_threads")
    except Exception:
        pass
    return c.get_num_threads, c.set_num_threads


def _enter() -> None:
    global _depth
    with _lock:
        _depth += 1
        if _depth == 1:
            _saved.clear()
            for get, set_ in _controllers():
                n = get()
                if n is not None and n > 1:
                    set_(1)
                    _saved.append((set_, n))


def _exit() -> None:
    global _depth
    with _lock:
        _depth -= 1
        if _depth == 0:
            for set_, n in _saved:
                set_(n)
            _saved.clear()


def one_blas_thread(fn: F) -> F:
    """``fn`` run with one BLAS thread (module docs); nested calls cost a lock and a counter."""

    @functools.wraps(fn)
    def run(*args: Any, **kwargs: Any) -> Any:
        _enter()
        try:
            return fn(*args, **kwargs)
        finally:
            _exit()

    return run  # type: ignore[return-value]
