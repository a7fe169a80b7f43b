"""``uam-gcs paper --spawn`` end to end: real processes on loopback (router, plant, autopilot, arm
controller started by the ground station through ``uam_sitl.launcher.Stack``), case 1 with ISMC.

Checks: every output exists; indices.json has the paper's schema; the .tlog reads back with pymavlink
and holds the mission upload and the flight; the flown indices agree with the in-process reference
(``uam-sitl reproduce --plant quad``: ``uam_sitl.inprocess.run(quad_spec(...))`` through the same
``uam_sitl.indices``) within 10 % per index; two ``--speed max`` runs give identical indices.json.

Each ``uam-gcs`` run is a subprocess bounded by a timeout; on timeout or failure it gets SIGTERM
(which makes it stop its stack) and then SIGKILL; the stack's children also die with their parent.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from uam_sitl.indices import INDEX_NAMES
from uam_sitl.scenario import paper_tables

pytestmark = [pytest.mark.integration, pytest.mark.timeout(900)]

RUN_TIMEOUT_S = 400.0  # one spawned flight, start-up included, on a loaded 2-core machine
REL_TOL = 0.10
# Below these the 10 % rule compares noise: an absolute floor per index (units of paper_tables.json)
ABS_FLOOR = {"max_position_tracking_error": 2e-3, "max_joint_tracking_error": 2e-3, "settling_time_2pct": 0.05,
             "overshoot": 0.2, "steady_state_position_error": 1e-3, "steady_state_joint_error": 1e-3}


def run_gcs(out: Path, *extra: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "ground_station.main", "paper", "--spawn", "--case", "1", "--controller", "ismc",
           "--out", str(out), "--no-progress", "--log-level", "INFO", *extra]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"))
    try:
        stdout, stderr = proc.communicate(timeout=RUN_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGTERM)  # the GCS stops its stack on SIGTERM
        try:
            stdout, stderr = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            stdout, stderr = proc.communicate()
        pytest.fail(f"uam-gcs did not finish within {RUN_TIMEOUT_S} s\n{stderr[-3000:]}")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return subprocess.CompletedProcess(cmd, proc.returncode, stdout, stderr)


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    runs = []
    for i in range(2):
        out = tmp_path_factory.mktemp(f"gcs_run{i}")
        res = run_gcs(out)
        assert res.returncode == 0, f"run {i} failed:\n{res.stdout[-2000:]}\n{res.stderr[-4000:]}"
        runs.append((out, res))
    return runs


def test_outputs_exist_and_indices_have_the_paper_schema(two_runs):
    out, res = two_runs[0]
    for name in ("case1_ismc.tlog", "case1_ismc.csv", "indices.json", "run.json", "fig_case1_trajectory3d.png",
                 "fig_case1_pose.png", "fig_case1_joints.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    doc = json.loads((out / "indices.json").read_text())
    paper = paper_tables()
    assert list(doc) == ["table2_case1_no_disturbance"]
    assert list(doc["table2_case1_no_disturbance"]) == ["ismc"]
    assert set(doc["table2_case1_no_disturbance"]["ismc"]) == set(paper["table2_case1_no_disturbance"]["ismc"])
    assert all(math.isfinite(v) for v in doc["table2_case1_no_disturbance"]["ismc"].values())
    assert "table2_case1_no_disturbance" in res.stdout and "ISMC" in res.stdout  # the terminal table
    info = json.loads((out / "run.json").read_text())["flights"]["case1_ismc"]
    assert info["gaps"] == 0 and "t0_from_ack" not in info["counters"]
    assert all(code is not None for code in info["exit_codes"].values())  # the stack was stopped


def test_tlog_reads_back(two_runs):
    from uam_sitl.mav import mavutil

    out, _ = two_runs[0]
    log = mavutil.mavlink_connection(str(out / "case1_ismc.tlog"))
    counts: dict = {}
    while (m := log.recv_match()) is not None:
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    log.close()
    assert counts.get("MISSION_ITEM_INT") == 10 and counts.get("MISSION_ACK", 0) >= 1
    assert counts.get("LOCAL_POSITION_NED", 0) >= 5001  # every 10 ms step of the 50 s sequence
    assert counts.get("COMMAND_ACK", 0) >= 3 and counts.get("HEARTBEAT", 0) >= 1


def test_flown_indices_agree_with_the_in_process_reproduction(two_runs):
    from uam_sitl.indices import compute_indices
    from uam_sitl.inprocess import quad_spec, run

    out, _ = two_runs[0]
    flown = json.loads((out / "indices.json").read_text())["table2_case1_no_disturbance"]["ismc"]
    ref = compute_indices(run(quad_spec("ismc", 1)).series())
    bad = {k: (flown[k], ref[k]) for k in INDEX_NAMES
           if abs(flown[k] - ref[k]) > max(REL_TOL * abs(ref[k]), ABS_FLOOR[k])}
    assert not bad, f"flown vs in-process beyond 10 %: {bad}"


def test_two_max_speed_runs_give_identical_indices(two_runs):
    (a, _), (b, _) = two_runs
    assert (a / "indices.json").read_bytes() == (b / "indices.json").read_bytes()
    assert (a / "case1_ismc.csv").read_bytes() == (b / "case1_ismc.csv").read_bytes()


def test_bad_option_is_a_clear_error(tmp_path):
    res = subprocess.run([sys.executable, "-m", "ground_station.main", "paper", "--speed", "max", "--out",
                          str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "--speed needs --spawn" in res.stderr
