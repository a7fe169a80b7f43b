"""``uam-sitl campaign`` on real Dask clusters: a LocalCluster, a ``dask scheduler`` + ``dask worker``
started as separate processes on loopback, determinism, resume after SIGKILL.

The flights are short (``--duration``): a few seconds of the sequence each, a few samples x 2
controllers. Without the plant's uncertainty options (``uam_sitl.plant.uncertainty``) the campaigns
fly the nominal plant under the paper's disturbance; with them, mismatched plants under a bias.
"""

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from uam_sitl.paper.campaign import sampling, storage

pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]

ROOT = Path(__file__).resolve().parents[2]
PLANTS = (["--scenario", "bias", "--uncertainty", "0.2"] if sampling.plant_options_available()
          else ["--scenario", "paper", "--uncertainty", "0"])


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p),
                PYTHONUNBUFFERED="1")


def _campaign(out: Path, *extra: str, timeout: float = 400) -> subprocess.CompletedProcess:
    """``uam-sitl campaign`` (seed 11, ismc and pid-matched unless ``extra`` says otherwise, 4 s flights)."""
    ctrls = [] if "--controllers" in extra else ["--controllers", "ismc,pid-matched"]
    cmd = [sys.executable, "-m", "uam_sitl.orchestration.cli", "campaign", *PLANTS, "--seed", "11", *ctrls,
           "--duration", "4", "--out", str(out), "--no-progress", *extra]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=_env(), cwd=ROOT)


def _table(out: Path):
    return pq.read_table(out / storage.RESULTS)


def _same(a, b) -> bool:
    return a.schema.equals(b.schema) and json.dumps(a.to_pylist()) == json.dumps(b.to_pylist())


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "c"
    proc = _campaign(out, "--samples", "3", "--workers", "2")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out, proc


def test_a_campaign_on_a_local_cluster_writes_its_table_summary_and_plots(local_run):
    out, proc = local_run
    table = _table(out)
    rows = table.to_pylist()
    assert table.num_rows == 6 and len({r["key"] for r in rows}) == 6
    assert [(r["sample"], r["controller"]) for r in rows] == [(s, c) for s in range(3) for c in ("ismc", "pid-matched")]
    assert all(r["status"] == "ok" for r in rows), [r["reason"] for r in rows]
    drawn = sampling.draw_samples(3, 11, float(PLANTS[3]), PLANTS[1])
    assert [r["noise_seed"] for r in rows[::2]] == [s.noise_seed for s in drawn]  # the drawn parameters
    assert all(r["max_position_tracking_error"] > 0 for r in rows)
    doc = json.loads((out / "summary.json").read_text())
    assert (doc["samples"], doc["seed"], doc["controllers"]) == (3, 11, ["ismc", "pid-matched"])
    st = doc["paired"]["ismc_vs_pid-matched"]["max_joint_tracking_error"]
    assert set(st) == {"wins", "n", "median_ratio", "ci95", "p_value"} and st["n"] == 3
    assert set(doc["indices"]["ismc"]["overshoot"]) == {"median", "p10", "p90"}
    for name in ("indices.png", "paired_ratios.png", "bias_error.png"):
        assert (out / "plots" / name).stat().st_size > 10_000
    assert "ISMC/pid-matched" in proc.stdout


def test_same_seed_same_table_and_a_rerun_flies_nothing(local_run, tmp_path):
    out, _ = local_run
    again = tmp_path / "again"
    proc = _campaign(again, "--samples", "3", "--workers", "1")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert _same(_table(out), _table(again))
    before = (out / storage.RESULTS).read_bytes()
    proc = _campaign(out, "--samples", "3", "--workers", "1")
    assert proc.returncode == 0 and "6 already in" in proc.stdout and "0 flights in" in proc.stdout
    assert _same(pq.read_table(out / storage.RESULTS), _table(again)) and len(before) > 0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_a_campaign_on_a_separate_scheduler_and_worker(local_run, tmp_path):
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    logs = [open(tmp_path / name, "w") for name in ("scheduler.log", "worker.log")]
    scheduler = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                                  "--port", str(port), "--no-dashboard"], stdout=logs[0], stderr=subprocess.STDOUT,
                                 env=_env())
    worker = None
    try:
        worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nworkers", "1",
                                   "--nthreads", "1", "--no-dashboard", "--host", "127.0.0.1"],
                                  stdout=logs[1], stderr=subprocess.STDOUT, env=_env())
        out = tmp_path / "remote"
        proc = _campaign(out, "--samples", "3", "--scheduler", address)
        assert proc.returncode == 0, proc.stderr[-3000:] + (tmp_path / "worker.log").read_text()[-2000:]
        assert _same(_table(out), _table(local_run[0]))  # the same flights, wherever they ran
    finally:
        for p in (worker, scheduler):
            if p is not None:
                _stop(p)
        for f in logs:
            f.close()


def test_a_campaign_killed_with_sigkill_completes_on_rerun_with_every_row_once(tmp_path):
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "uam_sitl.orchestration.cli", "campaign", *PLANTS, "--seed", "5",
           "--controllers", "ismc,pid-matched", "--duration", "3", "--samples", "6", "--workers", "1",
           "--out", str(out), "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=_env(), cwd=ROOT,
                            start_new_session=True)  # its own process group: the cluster's workers too
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and len(list((out / storage.PARTS).glob("*.parquet"))) < 3:
            assert proc.poll() is None, "the campaign ended before it could be killed"
            time.sleep(0.1)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    stored = {p.stem for p in (out / storage.PARTS).glob("*.parquet")}
    assert 3 <= len(stored) < 12 and not (out / storage.RESULTS).exists()
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=400, env=_env(), cwd=ROOT)
    assert done.returncode == 0, done.stderr[-3000:]
    assert f"{len(stored)} already in" in done.stdout
    keys = _table(out).column("key").to_pylist()
    assert len(keys) == 12 and len(set(keys)) == 12 and stored <= set(keys)


def test_sitl_flies_a_sample_through_the_processes_and_agrees_with_the_in_process_flight(tmp_path):
    out = tmp_path / "sitl"
    proc = _campaign(out, "--samples", "1", "--controllers", "ismc", "--workers", "1", "--sitl", "1", timeout=500)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    doc = json.loads((out / "sitl.json").read_text())
    one = doc["flights"]["s000000_ismc_w0"]
    assert doc["flown"] == 1 and one["flown"] and one["agree"], one
    assert one["compared"] >= 15 and one["largest_rel_deviation"] < 0.10
    assert "1 flown through the processes, 1 agree" in proc.stdout
