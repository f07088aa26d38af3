"""Campaigns (reachbox.campaign): the same results on the default pool, serially and on a real
dask.distributed LocalCluster; errors recorded with their seeds; a killed campaign resumes with
no lost or duplicated trial; bad input."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import campaign_trials as trials
from reachbox import campaign

HERE = Path(__file__).parent


def test_the_same_results_on_a_process_pool_serially_and_on_a_dask_cluster(tmp_path):
    distributed = pytest.importorskip("distributed")
    seeds = range(12)
    pool = campaign.run(trials.tube_escape, seeds, out=tmp_path / "pool", workers=2, progress=False)
    serial = campaign.run(trials.tube_escape, seeds, executor="serial", progress=False)
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    try:
        with distributed.Client(cluster) as client:
            assert len(client.scheduler_info()["workers"]) == 2
            on_dask = campaign.run(trials.tube_escape, seeds, executor=client.get_executor(), progress=False)
            via_client = campaign.run(trials.tube_escape, seeds, executor=client, progress=False)
            worker_pids = set(client.run(os.getpid).values())
    finally:
        cluster.close()
    assert pool.ok == serial.ok == on_dask.ok == via_client.ok
    assert sorted(pool.ok) == list(seeds)
    # the trials ran in the cluster's worker processes, not here
    assert {r["pid"] for r in on_dask.records.values()} <= worker_pids and os.getpid() not in worker_pids
    # a real soundness campaign: no trajectory escaped its tube
    assert max(pool.values("escape")) == 0.0
    # on disk: one record per seed, a summary table and its figure
    files = sorted((tmp_path / "pool" / "trials").glob("*.json"))
    assert [int(p.stem) for p in sorted(files, key=lambda p: int(p.stem))] == list(seeds)
    rows = list(csv.DictReader(open(tmp_path / "pool" / "summary.csv")))
    assert [int(r["seed"]) for r in rows] == list(seeds) and {"escape", "final_width", "status"} <= set(rows[0])
    assert (tmp_path / "pool" / "summary.png").stat().st_size > 0


def test_a_failing_trial_is_recorded_with_its_seed_and_the_others_go_on(tmp_path):
    res = campaign.run(trials.flaky, range(10), executor="process", workers=2, out=tmp_path, progress=False)
    assert sorted(res.errors) == [0, 4, 8]
    err = res.errors[4]
    assert err["type"] == "RuntimeError" and "trial 4 refuses" in err["message"] and "flaky" in err["traceback"]
    assert res.ok == {s: {"square": s * s, "half": s / 2} for s in range(10) if s % 4}
    rec = json.loads((tmp_path / "trials" / "8.json").read_text())
    assert rec["status"] == "error" and rec["seed"] == 8
    rows = {int(r["seed"]): r for r in csv.DictReader(open(tmp_path / "summary.csv"))}
    assert rows[4]["status"] == "error" and "RuntimeError: trial 4 refuses" in rows[4]["error"]
    # a rerun finds them all done (errors of the trial itself are results too)
    again = campaign.run(trials.flaky, range(10), executor="serial", out=tmp_path, progress=False)
    assert again.ran == [] and sorted(again.resumed) == list(range(10))


def test_a_killed_campaign_resumes_with_no_lost_or_duplicated_trial(tmp_path):
    out = tmp_path / "slow"
    code = (f"import sys; sys.path.insert(0, {str(HERE)!r}); import campaign_trials as t; "
            f"from reachbox import campaign; campaign.run(t.slow, range(40), workers=2, out={str(out)!r}, "
            f"progress=False)")
    proc = subprocess.Popen([sys.executable, "-c", code], start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            done = list((out / "trials").glob("[0-9]*.json")) if (out / "trials").is_dir() else []
            if len(done) >= 6:
                break
            time.sleep(0.05)
        else:
            pytest.fail("the campaign never started")
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the campaign and its worker processes
        proc.wait()
    before = campaign.load(out)
    assert 6 <= len(before.records) < 40, "killed midway"
    res = campaign.run(trials.slow, range(40), executor="thread", workers=4, out=out, progress=False)
    assert sorted(res.resumed) == sorted(before.records)
    assert set(res.ran).isdisjoint(res.resumed) and sorted(res.ran + res.resumed) == list(range(40))
    assert not res.lost
    fresh = campaign.run(trials.slow, range(40), executor="thread", workers=8, progress=False)
    assert res.ok == fresh.ok, "resumed results differ from an uninterrupted campaign"
    assert len(list((out / "trials").glob("*.json"))) == 40 and not list((out / "trials").glob(".tmp-*"))


def test_bad_input_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="unknown executor 'cluster'"):
        campaign.run(trials.flaky, range(3), executor="cluster")
    with pytest.raises(TypeError, match="executor must be"):
        campaign.run(trials.flaky, range(3), executor=3)
    with pytest.raises(ValueError, match="seeds must be distinct; repeated: \\[2\\]"):
        campaign.run(trials.flaky, [1, 2, 2])
    with pytest.raises(ValueError, match="seeds must be integers"):
        campaign.run(trials.flaky, [1, 2.5])
    with pytest.raises(ValueError, match="workers"):
        campaign.run(trials.flaky, range(3), workers=0)
    with pytest.raises(TypeError, match="trial must be callable"):
        campaign.run("trial", range(3))
    # a result JSON cannot hold is the trial's error, named with its seed
    res = campaign.run(lambda s: {"f": object()}, [7], executor="serial", progress=False)
    assert res.errors[7]["type"] == "TypeError"
