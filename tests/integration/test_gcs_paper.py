"""``uam-gcs paper --spawn`` end to end: real processes on loopback (router, plant, autopilot, arm
controller started by the ground station through ``uam_sitl.orchestration.launcher.Stack``), case 1 with ISMC.

Checks: every output exists; indices.json has the paper's schema; the .tlog reads back with pymavlink
and holds the mission upload and the flight; the flown indices agree with the in-process reference
(``uam-sitl reproduce --plant quad``: ``uam_sitl.paper.inprocess.run(quad_spec(...))`` through the same
``uam_sitl.scenario.indices``) within 10 % per index; the flown ISMC meets the bounds of the control issue
(issue 3, item 4); two ``--speed max`` runs give identical indices.json; a ``--speed 1`` run flies
the same flight as ``--speed max`` within 1e-6 m (marked slow: 50 s of real time).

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

from uam_sitl.scenario.indices import EXTRA_INDEX_NAMES, INDEX_NAMES
from uam_sitl.scenario.sequence import paper_tables

pytestmark = [pytest.mark.integration, pytest.mark.timeout(900)]

RUN_TIMEOUT_S = 400.0  # one spawned flight, start-up included, on a loaded 2-core machine
REL_TOL = 0.10
# Below these the 10 % rule compares noise: an absolute floor per index (units of paper_tables.json)
ABS_FLOOR = {"max_position_tracking_error": 2e-3, "max_joint_tracking_error": 2e-3, "settling_time_2pct": 0.05,
             "overshoot": 0.2, "steady_state_position_error": 1e-3, "steady_state_joint_error": 1e-3}


def run_gcs(out: Path, *extra: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "uam_sitl.orchestration.gcs", "paper", "--spawn", "--case", "1", "--controller", "ismc",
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
                 "fig_case1_pose.png", "fig_case1_joints.png", "fig_case1_tracking_error.png",
                 "fig_case1_indices.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    doc = json.loads((out / "indices.json").read_text())
    paper = paper_tables()
    assert list(doc) == ["table2_case1_no_disturbance"]
    assert list(doc["table2_case1_no_disturbance"]) == ["ismc"]
    ours = doc["table2_case1_no_disturbance"]["ismc"]
    assert list(ours)[:6] == list(INDEX_NAMES) == list(paper["table2_case1_no_disturbance"]["ismc"])
    assert list(ours)[6:] == list(EXTRA_INDEX_NAMES)  # no command series recorded: no effort indices
    assert all(math.isfinite(v) for v in doc["table2_case1_no_disturbance"]["ismc"].values())
    assert "paper Table 2" in res.stdout and "ISMC ours" in res.stdout  # the terminal table
    info = json.loads((out / "run.json").read_text())["flights"]["case1_ismc"]
    assert info["gaps"] == 0 and "t0_from_ack" not in info["counters"]
    assert all(code is not None for code in info["exit_codes"].values())  # the stack was stopped


def test_tlog_reads_back(two_runs):
    from uam_sitl.contracts.mav import mavutil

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
    from uam_sitl.scenario.indices import compute_indices
    from uam_sitl.paper.inprocess import run
    from uam_sitl.paper.reproduce import build_spec

    out, _ = two_runs[0]
    flown = json.loads((out / "indices.json").read_text())["table2_case1_no_disturbance"]["ismc"]
    ref = compute_indices(run(build_spec("quad", "ismc", 1)).series())  # uam-sitl reproduce --plant quad
    bad = {k: (flown[k], ref[k]) for k in INDEX_NAMES
           if abs(flown[k] - ref[k]) > max(REL_TOL * abs(ref[k]), ABS_FLOOR[k])}
    assert not bad, f"flown vs in-process beyond 10 %: {bad}"


def test_flown_ismc_meets_the_control_bounds(two_runs):
    """Issue 3, item 4, for the quad with the default shaping: settling <= 2 s, overshoot <= 5 %,
    steady-state error <= 0.01 m / 0.01 rad, arm excursion while the vehicle moves <= 0.05 rad."""
    from ground_station.report import indices_input, read_series_csv
    from uam_sitl.scenario.indices import excursion_during

    out, _ = two_runs[0]
    ismc = json.loads((out / "indices.json").read_text())["table2_case1_no_disturbance"]["ismc"]
    assert ismc["settling_time_2pct"] <= 2.0
    assert ismc["overshoot"] <= 5.0
    assert ismc["steady_state_position_error"] <= 0.01
    assert ismc["steady_state_joint_error"] <= 0.01
    series = indices_input(read_series_csv(out / "case1_ismc.csv"))
    assert excursion_during(series, ("q1", "q2"), ("x", "y", "z")) <= 0.05


def _first_difference(a: Path, b: Path) -> str:
    """Where two recorded series first differ (for the failure message)."""
    from ground_station.report import read_series_csv

    sa, sb = read_series_csv(a), read_series_csv(b)
    worst = []
    for c in ("x", "y", "z", "yaw", "q1", "q2"):
        diff = abs(sa[c] - sb[c])
        idx = [i for i, d in enumerate(diff) if d > 0]
        if idx:
            worst.append(f"{c} from t = {sa['t_s'][idx[0]]:.2f} s (max {diff.max():.3g})")
    return "; ".join(worst) or "series identical"


def test_two_max_speed_runs_give_identical_indices(two_runs):
    (a, _), (b, _) = two_runs
    where = _first_difference(a / "case1_ismc.csv", b / "case1_ismc.csv")
    t0 = [json.loads((d / "run.json").read_text())["flights"]["case1_ismc"]["t0_us"] for d in (a, b)]
    assert (a / "indices.json").read_bytes() == (b / "indices.json").read_bytes(), \
        f"flights differ: {where}; armed at sim t0 = {t0} us"
    assert (a / "case1_ismc.csv").read_bytes() == (b / "case1_ismc.csv").read_bytes(), where


def test_bad_options_are_clear_errors(tmp_path):
    base = [sys.executable, "-m", "uam_sitl.orchestration.gcs", "paper", "--out", str(tmp_path)]
    res = subprocess.run(base + ["--speed", "max"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "--speed needs --spawn" in res.stderr
    res = subprocess.run(base, capture_output=True, text=True, timeout=60)  # all six flights, no --spawn
    assert res.returncode == 2 and "without --spawn, fly one --case and one --controller" in res.stderr
    res = subprocess.run(base + ["--spawn", "--speed", "fast"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "--speed" in res.stderr
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[gcs]\nheartbeat_timeout = 3\n")
    res = subprocess.run(base + ["--config", str(cfg), "--case", "1", "--controller", "ismc"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "bad.toml" in res.stderr and "heartbeat_timeout" in res.stderr


@pytest.mark.slow
def test_speed_1_flies_the_same_flight_as_max(two_runs, tmp_path):
    from ground_station.report import read_series_csv

    res = run_gcs(tmp_path, "--speed", "1")
    assert res.returncode == 0, res.stderr[-4000:]
    fast = read_series_csv(two_runs[0][0] / "case1_ismc.csv")
    real = read_series_csv(tmp_path / "case1_ismc.csv")
    assert (fast["t_us"] == real["t_us"]).all()
    for c in ("x", "y", "z", "q1", "q2"):
        worst = float(abs(fast[c] - real[c]).max())
        assert worst <= 1e-6, f"{c}: speed 1 vs max differ by {worst:.3g}"


def test_no_vehicle_fails_with_a_clear_error_after_the_bounded_wait(tmp_path):
    from uam_sitl.testing import free_port

    cfg = tmp_path / "gcs.toml"
    cfg.write_text("[gcs]\nheartbeat_timeout_s = 0.5\n")
    res = subprocess.run([sys.executable, "-m", "uam_sitl.orchestration.gcs", "paper", "--case", "1", "--controller",
                          "ismc", "--out", str(tmp_path / "out"), "--config", str(cfg), "--listen", "127.0.0.1",
                          "--gcs-port", str(free_port("udp"))], capture_output=True, text=True, timeout=60)
    assert res.returncode == 1
    assert "no HEARTBEAT (component 1) from system 1 within 0.5 s" in res.stderr
    assert not (tmp_path / "out" / "indices.json").exists()  # nothing made up
    assert json.loads((tmp_path / "out" / "run.json").read_text())["flights"]["case1_ismc"]["error"]


def _descendants(pid: int) -> list[int]:
    """Every descendant process id of ``pid`` (from /proc/<pid>/task/*/children)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        for task in Path(f"/proc/{p}/task").glob("*"):
            try:
                kids = [int(c) for c in (task / "children").read_text().split()]
            except OSError:
                continue
            out.extend(kids)
            todo.extend(kids)
    return out


def _cmdline(pid: int) -> str:
    """Command line and name (``comm``) of ``pid``: a process forked from the stacks' template keeps
    the template's command line and carries its program in its name (``uam-autopilot-1``)."""
    try:
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        return cmd + " " + Path(f"/proc/{pid}/comm").read_text().strip()
    except OSError:
        return ""


def test_autopilot_killed_in_flight_is_reported_and_everything_stops(tmp_path):
    """A process of the spawned stack that dies mid-flight ends the flight at once with its name and
    exit code; the ground station stops the rest of the stack and exits 1, leaving no process."""
    import time

    cmd = [sys.executable, "-m", "uam_sitl.orchestration.gcs", "paper", "--spawn", "--case", "1", "--controller", "ismc",
           "--out", str(tmp_path), "--no-progress", "--log-level", "INFO"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    children: dict[int, str] = {}
    try:
        tlog = tmp_path / "case1_ismc.tlog"
        deadline = time.monotonic() + RUN_TIMEOUT_S
        # wait until the flight runs: the tlog grows past the set-up messages (bounded)
        while not (tlog.exists() and tlog.stat().st_size > 200_000):
            assert proc.poll() is None, proc.communicate()[1][-3000:]
            assert time.monotonic() < deadline, "flight did not start"
            time.sleep(0.05)
        children = {p: _cmdline(p) for p in _descendants(proc.pid)}
        autopilot = [p for p, c in children.items() if "autopilot.main" in c or "uam-autopilot" in c]
        assert len(autopilot) == 1
        os.kill(autopilot[0], signal.SIGKILL)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 1
    assert "a stack process died during the flight: autopilot-1" in stderr and "exit code -9" in stderr
    # same pid, same command line: still there (the stacks' template ends once its starter has: allow
    # it and its last children a moment to go)
    deadline = time.monotonic() + 10
    while (left := [p for p, c in children.items() if _cmdline(p) == c]) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not left, f"processes left behind: {[children[p][-80:] for p in left]}"
