"""The library's loops run with one BLAS thread (reachbox._blas): the count inside, restored after,
and results that no longer depend on the thread count the process starts with."""

import os
import subprocess
import sys

import numpy as np
import pytest
from threadpoolctl import threadpool_info, threadpool_limits

import scipy.linalg  # noqa: F401  (loads scipy's BLAS, which the MPC's SLSQP kernel uses)
from reachbox._blas import one_blas_thread
from reachbox.gp import GaussianProcess


def blas_threads() -> list[int]:
    return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]


def test_one_thread_inside_and_the_count_restored_after():
    with threadpool_limits(2, user_api="blas"):
        before = blas_threads()
        seen = []

        @one_blas_thread
        def inner():
            seen.append(blas_threads())

        @one_blas_thread
        def outer(fail: bool):
            inner()
            seen.append(blas_threads())  # (the inner call's exit does not restore yet)
            if fail:
                raise RuntimeError("boom")

        outer(False)
        assert seen == [[1] * len(before)] * 2
        assert blas_threads() == before
        with pytest.raises(RuntimeError, match="boom"):
            outer(True)
        assert blas_threads() == before


def test_gp_calls_run_single_threaded():
    seen = []
    gp = GaussianProcess([0.5], 1.0, 1e-3)
    orig = scipy.linalg.cholesky
    import reachbox.gp as G

    def spy(*a, **k):
        seen.append(blas_threads())
        return orig(*a, **k)

    G.cholesky, saved = spy, G.cholesky
    try:
        with threadpool_limits(2, user_api="blas"):
            gp.fit(np.linspace(-1, 1, 5)[:, None], np.sin(np.linspace(-1, 1, 5)))
    finally:
        G.cholesky = saved
    assert seen and all(set(s) == {1} for s in seen)


RUN = """
import hashlib, numpy as np
from reachbox.studies.multirotor_mpc import run_multirotor
r = run_multirotor(0, max_steps=4)
print(hashlib.sha256(np.asarray(r["trajectory"], dtype=float).tobytes()).hexdigest(), r["modes"])
"""


def test_mpc_results_do_not_depend_on_the_blas_thread_count():
    # (with OpenBLAS's threads the SLSQP kernel rounded differently: seed 0's first four steps
    # took another trajectory with 2 threads than with 1 before the library pinned one)
    out = []
    for threads in ("1", "2"):
        env = dict(os.environ, OPENBLAS_NUM_THREADS=threads)
        res = subprocess.run([sys.executable, "-c", RUN], env=env, capture_output=True, text=True, timeout=600)
        assert res.returncode == 0, res.stderr
        out.append(res.stdout.strip())
    assert out[0] == out[1]
