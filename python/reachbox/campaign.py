"""Seeded campaigns: one trial function mapped over seeds through any
:class:`concurrent.futures.Executor`, every result on disk as it arrives.

    from reachbox import campaign
    res = campaign.run(trial, range(1000), out="runs/table41")          # local process pool
    res = campaign.run(trial, range(1000), executor=client.get_executor(), out=...)  # dask

``trial(seed)`` returns a JSON-serialisable result (a dict of numbers is what the summary table
and plots read; numpy scalars and arrays are converted). It must draw all its randomness from
the seed (``np.random.default_rng(seed)``): then a rerun, on any worker of any executor, gives the
same result, and a campaign can be resumed.

On disk (``out``): ``trials/<seed>.json`` per finished trial, written by the calling process
(workers need no shared file system) atomically (a temporary file renamed into place), so a
campaign killed at any moment leaves only whole records. ``run`` with the same ``out`` skips the
seeds already recorded and runs the rest: nothing lost, nothing run twice. A trial that raises
is recorded with its exception (type, message, traceback from the worker) and counts as done; an
executor failure (a worker process that died) is reported but not recorded, so a rerun retries
it. At the end ``summary.csv`` (one row per seed: status, seconds, the scalar fields of the
result) and ``summary.png`` (a histogram per numeric field) are written.
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import json
import math
import numbers
import os
import socket
import sys
import tempfile
import time
import traceback
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import numpy as np

__all__ = ["run", "CampaignResult", "EXECUTORS", "load"]

#: executor names ``run`` understands (or pass any concurrent.futures.Executor, or a dask Client)
EXECUTORS = ("process", "thread", "serial", "dask")


# ------------------------------------------------------------------ one trial, on a worker


def _jsonable(v: Any) -> Any:
    """``v`` with numpy values, tuples and non-string keys made JSON types."""
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)  # JSON has no inf / nan; kept readable
    return v


def _attempt(trial: Callable[[int], Any], seed: int) -> dict:
    """Run one trial (on a worker) and return its record; its exception is part of the record."""
    start = time.perf_counter()
    rec: dict[str, Any] = {"seed": seed, "host": socket.gethostname(), "pid": os.getpid()}
    try:
        value = _jsonable(trial(seed))
        json.dumps(value)  # not serialisable: the trial's error, reported with its seed
        rec.update(status="ok", result=value)
    except Exception as e:  # noqa: BLE001 - every trial error is data
        rec.update(status="error", error={"type": type(e).__name__, "message": str(e),
                                          "traceback": traceback.format_exc()})
    rec["seconds"] = time.perf_counter() - start
    return rec


# ------------------------------------------------------------------ the campaign


@dataclass
class CampaignResult:
    """The records of a campaign by seed (``status`` "ok" with ``result``, or "error" with
    ``error``), which of them this call ran and which it found on disk, and executor failures."""

    records: dict[int, dict] = field(default_factory=dict)
    ran: list[int] = field(default_factory=list)
    resumed: list[int] = field(default_factory=list)
    #: seeds whose executor failed (not recorded; a rerun retries them): seed -> message
    lost: dict[int, str] = field(default_factory=dict)
    out: Path | None = None
    seconds: float = 0.0

    @property
    def ok(self) -> dict[int, Any]:
        """Results of the trials that succeeded, by seed."""
        return {s: r["result"] for s, r in sorted(self.records.items()) if r["status"] == "ok"}

    @property
    def errors(self) -> dict[int, dict]:
        """Errors of the trials that raised, by seed: type, message, traceback."""
        return {s: r["error"] for s, r in sorted(self.records.items()) if r["status"] == "error"}

    def values(self, name: str) -> np.ndarray:
        """Field ``name`` of every successful dict result, in seed order."""
        return np.array([r[name] for r in self.ok.values() if isinstance(r, dict) and name in r])

    def table(self) -> list[dict[str, Any]]:
        """One row per seed: seed, status, seconds, error type, and the scalar fields of the result."""
        rows = []
        for seed, rec in sorted(self.records.items()):
            row: dict[str, Any] = {"seed": seed, "status": rec["status"], "seconds": rec["seconds"]}
            if rec["status"] == "error":
                row["error"] = f"{rec['error']['type']}: {rec['error']['message']}"
            res = rec.get("result")
            if isinstance(res, dict):
                for k, v in res.items():
                    if isinstance(v, (numbers.Number, str)) or v is None:
                        row[k] = v
            elif isinstance(res, (numbers.Number, str)):
                row["result"] = res
            rows.append(row)
        return rows


def _seeds(seeds: Iterable[int]) -> list[int]:
    out = []
    for s in seeds:
        if isinstance(s, bool) or not isinstance(s, (numbers.Integral, np.integer)):
            raise ValueError(f"seeds must be integers, got {s!r}")
        out.append(int(s))
    dup = [s for s, c in Counter(out).items() if c > 1]
    if dup:
        raise ValueError(f"seeds must be distinct; repeated: {sorted(dup)[:10]}")
    return out


def _write_json(path: Path, value: Any) -> None:
    """Write atomically: a reader (or a resumed campaign) sees the old file or the whole new one."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".json")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(value, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def load(out: str | os.PathLike) -> CampaignResult:
    """The records of a campaign directory (whole records only; stray temporary files ignored)."""
    res = CampaignResult(out=Path(out))
    d = Path(out) / "trials"
    if d.is_dir():
        for p in d.glob("*.json"):
            if p.name.startswith(".tmp-"):
                continue
            rec = json.loads(p.read_text())
            res.records[int(rec["seed"])] = rec
    res.resumed = sorted(res.records)
    return res


class _Serial(cf.Executor):
    """Runs each submitted call at once in this process (for debugging and tiny campaigns)."""

    def submit(self, fn: Callable, /, *args: Any, **kwargs: Any) -> cf.Future:
        f: cf.Future = cf.Future()
        try:
            f.set_result(fn(*args, **kwargs))
        except BaseException as e:  # noqa: BLE001 - the future carries it
            f.set_exception(e)
        return f


def _executor(executor: Any, workers: int | None) -> tuple[cf.Executor, Callable[[], None]]:
    """The executor to use and how to release it afterwards (a given one is left running)."""
    if executor is None:
        executor = "process"
    if isinstance(executor, cf.Executor):
        return executor, lambda: None
    if hasattr(executor, "get_executor") and callable(executor.get_executor):  # a dask Client
        return executor.get_executor(), lambda: None
    if not isinstance(executor, str):
        raise TypeError(f"executor must be a concurrent.futures.Executor, a dask Client or one of "
                        f"{', '.join(map(repr, EXECUTORS))}, got {type(executor).__name__}")
    if executor == "process":
        import multiprocessing as mp
        # (spawned workers: no fork of a process holding engine threads)
        ex = cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"))
        return ex, lambda: ex.shutdown(wait=True, cancel_futures=True)
    if executor == "thread":
        ex = cf.ThreadPoolExecutor(max_workers=workers)
        return ex, lambda: ex.shutdown(wait=True, cancel_futures=True)
    if executor == "serial":
        return _Serial(), lambda: None
    if executor == "dask":
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise ValueError("executor='dask' needs dask.distributed (pip install distributed)") from None
        cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)

        def close() -> None:
            client.close()
            cluster.close()

        return client.get_executor(), close
    raise ValueError(f"unknown executor {executor!r}: expected one of {', '.join(map(repr, EXECUTORS))}, "
                     f"a concurrent.futures.Executor or a dask Client")


class _Bar:
    """Progress over the trials: tqdm with its ETA when installed, else a line every 5 s."""

    def __init__(self, total: int, done: int, desc: str, show: bool) -> None:
        self.total, self.n, self.desc, self.bar, self.shown = total, done, desc, None, 0.0
        self.start = time.monotonic()
        if not show:
            self.show = False
            return
        self.show = True
        try:
            from tqdm.auto import tqdm
            self.bar = tqdm(total=total, initial=done, desc=desc, unit="trial")
        except ImportError:
            pass

    def update(self, failed: int) -> None:
        self.n += 1
        if not self.show:
            return
        if self.bar is not None:
            self.bar.set_postfix(failed=failed, refresh=False)
            self.bar.update(1)
            return
        now = time.monotonic()
        if now - self.shown >= 5.0 or self.n == self.total:
            self.shown = now
            print(f"{self.desc}: {self.n}/{self.total} trials, {failed} failed, {now - self.start:.0f} s",
                  file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def run(trial: Callable[[int], Any], seeds: Iterable[int], executor: Any = None, out: str | os.PathLike | None = None,
        *, workers: int | None = None, progress: bool = True, name: str | None = None,
        max_pending: int | None = None) -> CampaignResult:
    """Run ``trial(seed)`` for every seed through ``executor`` and return the records.

    ``executor``: None or ``"process"`` (a local process pool of ``workers`` processes, default
    one per core), ``"thread"``, ``"serial"``, ``"dask"`` (a ``dask.distributed`` LocalCluster of
    ``workers`` processes, started and stopped here), any :class:`concurrent.futures.Executor`
    (left running), or a dask ``Client`` (its ``get_executor()``). ``trial`` must be picklable
    for process pools (a module-level function). ``out``: the campaign directory (see the module
    docs): finished seeds found there are not run again. ``max_pending`` bounds the trials
    submitted ahead of the finished ones (default: 4 per worker, at least 8), so a campaign of
    10^6 seeds does not hold 10^6 futures. KeyboardInterrupt cancels what is pending; what has
    finished stays on disk.
    """
    if not callable(trial):
        raise TypeError(f"trial must be callable, got {type(trial).__name__}")
    todo = _seeds(seeds)
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ValueError(f"workers must be a positive integer or None, got {workers!r}")
    start = time.perf_counter()
    if out is not None:
        res = load(out)
        wanted = set(todo)
        res.resumed = [s for s in todo if s in res.records]
        res.records = {s: r for s, r in res.records.items() if s in wanted}
        (Path(out) / "trials").mkdir(parents=True, exist_ok=True)
    else:
        res = CampaignResult()
    pending_seeds = [s for s in todo if s not in res.records]
    label = name or getattr(trial, "__name__", "campaign")
    failed = sum(r["status"] == "error" for r in res.records.values())
    bar = _Bar(len(todo), len(todo) - len(pending_seeds), label, progress)
    ex, release = _executor(executor, workers)
    ahead = max_pending or max(8, 4 * (workers or os.cpu_count() or 1))
    futures: dict[cf.Future, int] = {}
    it = iter(pending_seeds)
    try:
        def top_up() -> None:
            while len(futures) < ahead:
                seed = next(it, None)
                if seed is None:
                    return
                futures[ex.submit(_attempt, trial, seed)] = seed

        top_up()
        while futures:
            done, _ = cf.wait(futures, return_when=cf.FIRST_COMPLETED)
            for f in done:
                seed = futures.pop(f)
                try:
                    rec = f.result()
                except Exception as e:  # noqa: BLE001 - the executor failed, not the trial
                    res.lost[seed] = f"{type(e).__name__}: {e}"
                    bar.update(failed)
                    continue
                if out is not None:
                    _write_json(Path(out) / "trials" / f"{seed}.json", rec)
                res.records[seed] = rec
                res.ran.append(seed)
                failed += rec["status"] == "error"
                bar.update(failed)
            top_up()
    except BaseException:
        for f in futures:
            f.cancel()
        raise
    finally:
        bar.close()
        release()
    res.out = None if out is None else Path(out)
    res.seconds = time.perf_counter() - start
    if out is not None:
        _summary(res, Path(out), label)
    return res


def _summary(res: CampaignResult, out: Path, label: str) -> None:
    """summary.csv and summary.png of a campaign directory."""
    rows = res.table()
    if not rows:
        return
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    tmp = out / ".summary.csv.tmp"
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, out / "summary.csv")
    numeric = [c for c in cols if c not in ("seed",) and all(
        isinstance(r.get(c), numbers.Real) and not isinstance(r.get(c), bool) for r in rows if c in r)
        and any(c in r for r in rows)]
    if not numeric:
        return
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    k = len(numeric)
    cols_n = min(k, 3)
    fig, axes = plt.subplots(math.ceil(k / cols_n), cols_n, figsize=(4 * cols_n, 3 * math.ceil(k / cols_n)),
                             squeeze=False)
    for ax, c in zip(axes.flat, numeric):
        v = np.array([r[c] for r in rows if c in r], dtype=float)
        ax.hist(v, bins=min(30, max(5, int(np.sqrt(v.size)))))
        ax.set_title(f"{c} (median {np.median(v):.3g})", fontsize=9)
    for ax in list(axes.flat)[k:]:
        ax.axis("off")
    ok, bad = len(res.ok), len(res.errors)
    fig.suptitle(f"{label}: {ok} ok, {bad} failed", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "summary.png", dpi=100)
    plt.close(fig)
