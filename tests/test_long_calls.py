"""Long calls (issue 18): Ctrl-C stops the engine promptly, ``record=`` keeps fewer boxes (the
same bits), results above the size limit are refused before allocation, progress is reported."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import reachbox as rb

WIND = rb.ConstantBounds([-0.2, -0.1], [0.2, 0.1])
HOVER = np.array([9.81, 0.0])
GUST = [0.1, -0.05]


def _boxes(b: int, n: int = 6) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(b)
    lo = rng.uniform(-0.5, 0.5, (b, n))
    return lo, lo + rng.uniform(0.0, 0.05, (b, n))


def _interrupted(call, seconds: float):
    """Run ``call`` with SIGINT sent ``seconds`` in; return (latency of KeyboardInterrupt after
    the signal, the exception)."""
    sent = {}

    def send() -> None:
        sent["t"] = time.perf_counter()
        os.kill(os.getpid(), signal.SIGINT)

    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    timer = threading.Timer(seconds, send)
    try:
        timer.start()
        with pytest.raises(KeyboardInterrupt) as info:
            call()
        caught = time.perf_counter()
    finally:
        timer.cancel()
        signal.signal(signal.SIGINT, old)
    return caught - sent["t"], info.value


def _steps_for(seconds: float, call, steps: int) -> int:
    """Steps that make ``call(steps)`` take at least ``seconds`` (measured on ``steps``, doubled
    for the machine's noise)."""
    t = time.perf_counter()
    call(steps)
    per_step = (time.perf_counter() - t) / steps
    return int(math.ceil(2 * seconds / per_step))


def _cpu_idle_after() -> float:
    """CPU time the process burns over 0.3 s of sleep (an engine thread left running would)."""
    c = time.process_time()
    time.sleep(0.3)
    return time.process_time() - c


def test_sigint_interrupts_reach_batch_promptly_and_leaves_no_work_behind(quadrotor):
    lo, hi = _boxes(512)
    run = lambda steps, **kw: quadrotor.reach_batch(lo, hi, HOVER, WIND, dt=1e-3, steps=steps, record="final", **kw)
    steps = _steps_for(10.0, run, 2000)
    before = quadrotor.reach_batch(lo[:40], hi[:40], HOVER, WIND, dt=0.01, steps=300)
    latency, _ = _interrupted(lambda: run(steps), 0.5)
    assert latency < 0.5, f"KeyboardInterrupt {latency:.3f} s after SIGINT"
    assert _cpu_idle_after() < 0.1, "an engine thread is still running after the interrupt"
    after = quadrotor.reach_batch(lo[:40], hi[:40], HOVER, WIND, dt=0.01, steps=300)
    for a, b in [(before.lower, after.lower), (before.upper, after.upper)]:
        assert np.array_equal(a, b), "the call after an interrupt differs from one before it"
    # into out=: the exception says that out holds partial results
    out = run(1)
    latency, err = _interrupted(lambda: run(steps, out=out), 0.5)
    assert latency < 0.5
    assert any("out=" in note for note in getattr(err, "__notes__", [])), "no note on the partial out="


def test_sigint_interrupts_simulate_promptly_and_leaves_no_work_behind(quadrotor):
    x0 = _boxes(64)[0]
    run = lambda steps: quadrotor.simulate(x0, HOVER, GUST, dt=1e-3, steps=steps, substeps=4, record="final")
    steps = _steps_for(10.0, run, 20_000)
    before = quadrotor.simulate(x0[:8], HOVER, GUST, dt=0.01, steps=500)
    latency, _ = _interrupted(lambda: run(steps), 0.5)
    assert latency < 0.5, f"KeyboardInterrupt {latency:.3f} s after SIGINT"
    assert _cpu_idle_after() < 0.1
    assert np.array_equal(before, quadrotor.simulate(x0[:8], HOVER, GUST, dt=0.01, steps=500))


def test_sigint_interrupts_a_single_long_tube(bike):
    run = lambda steps: bike.reach(rb.Box([0, 0, 0, 5], [0.1, 0.1, 0.01, 5.1]), [0.0, 0.0], ([-0.1], [0.1]), dt=1e-4, steps=steps,
                                   record="final")
    steps = _steps_for(5.0, run, 100_000)
    latency, _ = _interrupted(lambda: run(steps), 0.3)
    assert latency < 0.5


@pytest.mark.parametrize("record", ["final", 1, 3, 7, 25, 1000])
def test_records_keep_the_rows_of_the_full_tube_bit_for_bit(quadrotor, record):
    lo, hi = _boxes(70)
    steps, sub = 50, 2
    full = quadrotor.reach_batch(lo, hi, HOVER, WIND, dt=0.02, steps=steps, substeps=sub)
    kept = rb.recorded_steps(steps, record)
    assert kept[-1] == steps and (record == "final" or kept[0] == 0)
    inner = kept[kept >= 1] - 1
    part = quadrotor.reach_batch(lo, hi, HOVER, WIND, dt=0.02, steps=steps, substeps=sub, record=record)
    assert np.array_equal(part.lower, full.lower[:, kept]) and np.array_equal(part.upper, full.upper[:, kept])
    assert np.array_equal(part.inner_lower, full.inner_lower[:, inner])
    assert np.array_equal(part.inner_upper, full.inner_upper[:, inner])
    assert np.array_equal(part.times, full.times[kept]) and np.array_equal(part.inner_times, full.inner_times[inner])
    assert part[3].steps == steps and np.array_equal(part[3].sample_steps, kept)
    # dense(): the boxes held, in time order
    t, dlo, _ = part[3].dense()
    assert (np.diff(t) > 0).all() and dlo.shape[0] == kept.size + inner.size * sub
    # out= of the same record, a single reach, a prepared call, simulate
    again = quadrotor.reach_batch(lo, hi, HOVER, WIND, dt=0.02, steps=steps, substeps=sub, record=record, out=part)
    assert again.lower is part.lower and np.array_equal(again.lower, full.lower[:, kept])
    one = quadrotor.reach(rb.Box(lo[5], hi[5]), HOVER, WIND, dt=0.02, steps=steps, substeps=sub, record=record)
    assert np.array_equal(one.lower, full.lower[5, kept]) and np.array_equal(one.inner_upper, full.inner_upper[5, inner])
    prep = quadrotor.prepare(dt=0.02, steps=steps, w=WIND, substeps=sub, record=record)
    p = prep(lo[5], hi[5], HOVER)
    assert np.array_equal(p.upper, full.upper[5, kept]) and np.array_equal(p.times, one.times)
    traj = quadrotor.simulate(lo[:9], HOVER, GUST, dt=0.02, steps=steps)
    assert np.array_equal(quadrotor.simulate(lo[:9], HOVER, GUST, dt=0.02, steps=steps, record=record),
                          traj[:, kept])
    # the final boxes still contain the true system's final states (Monte Carlo against a
    # finer simulation of trajectories from the boxes)
    rng = np.random.default_rng(1)
    x0 = rng.uniform(lo[5], hi[5], (200, 6))
    wind = rng.uniform(WIND.lower, WIND.upper, (200, 1, 2))
    end = quadrotor.simulate(x0, HOVER, wind, dt=0.02, steps=steps, substeps=20, record="final")[:, 0]
    assert rb.Box(one.lower[-1], one.upper[-1]).contains(end).all()


def test_record_final_batch_keeps_memory_bounded():
    # a fresh interpreter: its peak RSS before and after a 4096-box x 10000-step batch
    code = """
import resource, numpy as np, reachbox as rb
from reachbox.models import planar_quadrotor
q = planar_quadrotor()
rng = np.random.default_rng(0)
lo = rng.uniform(-0.5, 0.5, (4096, 6)); hi = lo + 0.01
w = rb.ConstantBounds([-0.2, -0.1], [0.2, 0.1]); u = np.array([9.81, 0.0])
q.reach_batch(lo[:64], hi[:64], u, w, dt=1e-3, steps=10, record="final")  # warm (pool threads, caches)
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
final = q.reach_batch(lo, hi, u, w, dt=1e-3, steps=10000, record="final")
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
full = q.reach_batch(lo[:32], hi[:32], u, w, dt=1e-3, steps=10000)
assert final.lower.shape == (4096, 1, 6)
assert np.array_equal(final.lower[:32, 0], full.lower[:, -1]) and np.array_equal(final.upper[:32, 0], full.upper[:, -1])
print((after - before) * 1024)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    grown = int(out.stdout.split()[-1])
    # the full tubes would be 4096 x 10001 x 6 x 2 x 8 B = 3.9 GB
    assert grown < 50e6, f"peak RSS grew by {grown / 1e6:.1f} MB"


def test_results_above_the_limit_are_refused_before_allocation(quadrotor):
    lo, hi = _boxes(4096)
    try:
        rb.set_result_limit(100 << 20)
        assert rb.result_limit() == 100 << 20
        with pytest.raises(rb.ResultTooLarge, match=r"3\.9 GB.*record='final'"):
            quadrotor.reach_batch(lo, hi, HOVER, WIND, dt=1e-3, steps=10000)
        with pytest.raises(MemoryError, match="simulate.*record="):
            quadrotor.simulate(lo, HOVER, GUST, dt=1e-3, steps=10000)
        with pytest.raises(rb.ResultTooLarge, match="reach:"):
            quadrotor.reach(rb.Box(lo[0], hi[0]), HOVER, WIND, dt=1e-6, steps=2_000_000)
        # the same calls keeping fewer boxes fit
        assert quadrotor.reach_batch(lo[:8], hi[:8], HOVER, WIND, dt=1e-3, steps=10000, record=100).lower.shape == (8, 101, 6)
    finally:
        rb.set_result_limit(None)
    limit = rb.result_limit()
    assert limit is None or limit > 0
    for bad in (0, -5, 1.5, True, "1GB"):
        with pytest.raises(ValueError, match="nbytes"):
            rb.set_result_limit(bad)


@pytest.mark.parametrize("bad", [0, -1, 1.5, "some", "ALL", True, None, [1], np.array([2])])
def test_bad_record_is_a_clear_value_error(quadrotor, bad):
    lo, hi = _boxes(2)
    with pytest.raises(ValueError, match="record must be 'all', 'final' or an integer >= 1"):
        quadrotor.reach_batch(lo, hi, HOVER, WIND, dt=0.01, steps=5, record=bad)
    with pytest.raises(ValueError, match="record"):
        quadrotor.simulate(lo[0], HOVER, GUST, dt=0.01, steps=5, record=bad)
    with pytest.raises(ValueError, match="record"):
        quadrotor.prepare(dt=0.01, steps=5, w=WIND, record=bad)
    with pytest.raises(ValueError, match="record"):
        rb.recorded_steps(5, bad)


def test_record_and_progress_belong_to_natural_tubes(quadrotor):
    box = rb.Box(*(a[0] for a in _boxes(1)))
    with pytest.raises(ValueError, match="record and progress"):
        quadrotor.reach(box, HOVER, WIND, dt=0.01, steps=5, sensitivity=True, record="final")
    with pytest.raises(ValueError, match="record and progress"):
        quadrotor.reach(box, HOVER, WIND, dt=0.01, steps=5, embedding="mixed-jacobian", progress=True)
    with pytest.raises(TypeError, match="progress must be"):
        quadrotor.reach(box, HOVER, WIND, dt=0.01, steps=5, progress="yes")
    # an out= of another record does not fit
    lo, hi = _boxes(4)
    out = quadrotor.reach_batch(lo, hi, HOVER, WIND, dt=0.01, steps=20)
    with pytest.raises(ValueError, match=r"out\.lower must be a float64 array of shape \(4, 1, 6\)"):
        quadrotor.reach_batch(lo, hi, HOVER, WIND, dt=0.01, steps=20, record="final", out=out)


def test_progress_counts_every_step_and_ends_at_the_total(quadrotor, capsys):
    lo, hi = _boxes(1024)
    seen: list[tuple[int, int]] = []
    b = quadrotor.reach_batch(lo, hi, HOVER, WIND, dt=1e-3, steps=3000, record="final",
                              progress=lambda done, total: seen.append((done, total)))
    assert seen[-1] == (1024 * 3000, 1024 * 3000)
    assert all(t == 1024 * 3000 for _, t in seen) and all(a <= b_ for (a, _), (b_, _) in zip(seen, seen[1:]))
    plain = quadrotor.reach_batch(lo, hi, HOVER, WIND, dt=1e-3, steps=3000, record="final")
    assert np.array_equal(b.lower, plain.lower), "progress changed the tubes"
    # problems that fail count their remaining steps as done
    seen.clear()
    bad_lo = lo[:40].copy()
    bad_lo[::3, 3] = 50.0  # vz: these leave the wind's grid over z and fail
    z = np.linspace(-2.0, 2.0, 5)
    grid = rb.GridBounds([rb.GridTable("x2", z, -0.1 + 0 * z, 0.1 + 0 * z), (-0.1, 0.1)])
    with pytest.raises(ValueError, match="grid"):
        quadrotor.reach_batch(bad_lo, bad_lo + 0.1, HOVER, grid, dt=0.01, steps=400,
                              progress=lambda d, t: seen.append((d, t)))
    assert seen[-1] == (40 * 400, 40 * 400)
    # simulate counts trajectory-steps
    seen.clear()
    quadrotor.simulate(lo[:16], HOVER, GUST, dt=0.01, steps=700, progress=lambda d, t: seen.append((d, t)))
    assert seen[-1] == (16 * 700, 16 * 700)
    # a callback that raises stops the call with its exception
    calls = []

    def fail(done: int, total: int) -> None:
        calls.append(done)
        raise RuntimeError("stop here")

    t = time.perf_counter()
    with pytest.raises(RuntimeError, match="stop here"):
        quadrotor.reach_batch(lo, hi, HOVER, WIND, dt=1e-3, steps=200_000, record="final", progress=fail)
    assert time.perf_counter() - t < 5.0 and len(calls) == 1
    # progress=True: a bar (tqdm) or lines on stderr
    quadrotor.reach_batch(lo[:64], hi[:64], HOVER, WIND, dt=1e-3, steps=500, progress=True)
    assert "reach_batch" in capsys.readouterr().err


def test_a_worker_thread_call_runs_and_reports_progress(quadrotor):
    lo, hi = _boxes(256)
    got: dict = {}

    def work() -> None:
        seen: list = []
        got["b"] = quadrotor.reach_batch(lo, hi, HOVER, WIND, dt=1e-3, steps=2000, record=500,
                                         progress=lambda d, t: seen.append(d))
        got["seen"] = seen

    th = threading.Thread(target=work)
    th.start()
    th.join(120)
    assert got["seen"][-1] == 256 * 2000
    ref = quadrotor.reach_batch(lo, hi, HOVER, WIND, dt=1e-3, steps=2000, record=500)
    assert np.array_equal(got["b"].upper, ref.upper)
