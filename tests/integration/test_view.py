"""The Rerun view end to end (extra ``view``): ``uam-gcs paper --spawn --case 1 --controller ismc --record
X.rrd`` and ``uam-sitl up --record X.rrd``, each recording read back with Rerun's own reader.

Checks: the flight's entities exist; position, attitude, joint angles and the shaped references on the
recording's ``sim_time`` timeline equal the flight's CSV at the same sim times (the CSV's ``t_us`` is
counted from the sequence start ``t0_us`` of run.json) within float32 precision; the arm's links
follow the joint angles; the motor commands (SERVO_OUTPUT_RAW) are there at the stream's rate. The
``uam-sitl up`` watcher records a running stack's telemetry and the stack stops cleanly. Recording
does not change the flight: without ``--record`` the CSV is bit-identical.
Every command is a subprocess bounded by a timeout (SIGTERM, then SIGKILL)."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rerun")

from ground_station import view  # noqa: E402
from uam_sitl.orchestration.ports import free_port_offset  # noqa: E402

pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]

RUN_TIMEOUT_S = 400.0  # one spawned flight, start-up included, on a loaded 2-core machine
FLOAT32 = 1e-6  # the telemetry's float32, relative to values of order 1 (m, rad)
G = view.Geometry.from_preset()


def _bounded(cmd: list, timeout_s: float) -> subprocess.CompletedProcess:
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"))
    try:
        stdout, stderr = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGTERM)
        try:
            stdout, stderr = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            stdout, stderr = proc.communicate()
        pytest.fail(f"{cmd[2:5]} did not finish within {timeout_s} s\n{stderr[-3000:]}")
    return subprocess.CompletedProcess(cmd, proc.returncode, stdout, stderr)


@pytest.fixture(scope="module")
def recorded_flight(tmp_path_factory):
    out = tmp_path_factory.mktemp("view_flight")
    rrd = out / "X.rrd"
    res = _bounded([sys.executable, "-m", "uam_sitl.orchestration.gcs", "paper", "--spawn", "--case", "1",
                    "--controller", "ismc", "--record", str(rrd), "--out", str(out), "--no-progress"], RUN_TIMEOUT_S)
    assert res.returncode == 0, f"uam-gcs failed:\n{res.stdout[-2000:]}\n{res.stderr[-4000:]}"
    with open(out / "case1_ismc.csv") as fh:
        rows = list(csv.DictReader(fh))
    t0_us = json.loads((out / "run.json").read_text())["flights"]["case1_ismc"]["t0_us"]
    return view.read_recording(rrd), rows, t0_us, out


def test_recording_does_not_change_the_flight(recorded_flight, tmp_path):
    """The same flight without --record gives a bit-identical CSV (flights at --speed max are)."""
    _, _, _, out = recorded_flight
    res = _bounded([sys.executable, "-m", "uam_sitl.orchestration.gcs", "paper", "--spawn", "--case", "1",
                    "--controller", "ismc", "--out", str(tmp_path), "--no-progress"], RUN_TIMEOUT_S)
    assert res.returncode == 0, res.stderr[-3000:]
    assert (tmp_path / "case1_ismc.csv").read_bytes() == (out / "case1_ismc.csv").read_bytes()
    walls = [json.loads((d / "run.json").read_text())["flights"]["case1_ismc"]["flight_wall_s"] for d in (out, tmp_path)]
    print(f"flight wall time with --record {walls[0]:.2f} s, without {walls[1]:.2f} s")


def _scalars(data, path) -> dict[int, float]:
    t, v = data[path]["Scalars:scalars"]
    return {int(a): b[0] for a, b in zip(t, v)}


def test_the_recording_holds_the_flights_entities(recorded_flight):
    data, _, _, _ = recorded_flight
    n = "case1_ismc"
    for entity in (f"/world/{n}", f"/world/{n}/arm", f"/world/{n}_target", f"/world/{n}_reference",
                   *(f"/{n}/position/{a}" for a in "xyz"), *(f"/{n}/attitude/{a}" for a in ("roll", "pitch", "yaw")),
                   *(f"/{n}/joints/{j}" for j in ("q1", "q2", "q1_ref", "q2_ref")),
                   *(f"/{n}/reference/{a}" for a in ("x", "y", "z", "yaw")),
                   *(f"/{n}/error/{a}" for a in ("x", "y", "z", "yaw", "q1", "q2")),
                   *(f"/{n}/motors/m{i}" for i in range(1, 5)), f"/{n}/status"):
        assert entity in data, entity


@pytest.mark.parametrize("entity,column", [
    ("position/x", "x"), ("position/y", "y"), ("position/z", "z"), ("attitude/roll", "roll"),
    ("attitude/pitch", "pitch"), ("attitude/yaw", "yaw"), ("joints/q1", "q1"), ("joints/q2", "q2"),
    ("joints/q1_ref", "q1_ref"), ("joints/q2_ref", "q2_ref"), ("reference/x", "x_ref"), ("reference/y", "y_ref"),
    ("reference/z", "z_ref"), ("reference/yaw", "yaw_ref")])
def test_values_at_the_csvs_sim_times_equal_the_csv(recorded_flight, entity, column):
    data, rows, t0_us, _ = recorded_flight
    logged = _scalars(data, f"/case1_ismc/{entity}")
    times = [t0_us + int(r["t_us"]) for r in rows]
    assert all(t in logged for t in times), f"{entity}: sim times of the CSV missing in the recording"
    got = np.array([logged[t] for t in times])
    want = np.array([float(r[column]) for r in rows])
    # the yaw reference's raw target is float32 on the wire and exact in the CSV's scenario table
    np.testing.assert_allclose(got, want, rtol=0, atol=FLOAT32 * max(1.0, float(np.max(np.abs(want)))))


def test_the_arm_follows_the_joint_angles(recorded_flight):
    data, rows, t0_us, _ = recorded_flight
    t, strips = data["/world/case1_ismc/arm"]["LineStrips3D:strips"]
    by_time = dict(zip(t.tolist(), strips))
    checked = 0
    for r in rows[::500]:
        pts = by_time.get(t0_us + int(r["t_us"]))
        if pts is None:
            continue
        np.testing.assert_allclose(pts[0], view.arm_points_body(float(r["q1"]), float(r["q2"]), G.l1, G.b),
                                   atol=FLOAT32)
        checked += 1
    assert checked >= 5


def test_motor_commands_come_at_the_streams_rate(recorded_flight):
    data, rows, t0_us, _ = recorded_flight
    m1 = _scalars(data, "/case1_ismc/motors/m1")
    in_flight = [v for t, v in m1.items() if t0_us <= t <= t0_us + int(rows[-1]["t_us"])]
    span_s = int(rows[-1]["t_us"]) / 1e6
    assert abs(len(in_flight) - span_s * 5.0) <= 2  # SERVO_OUTPUT_RAW at 5 Hz of sim time
    assert 0.3 < np.mean(in_flight) < 0.9  # hovering, not idle


def test_uam_sitl_up_records_a_running_stack(tmp_path):
    offset, zenoh_port = free_port_offset(1)
    rrd = tmp_path / "up.rrd"
    cmd = [sys.executable, "-m", "uam_sitl.orchestration.cli", "up", "--speed", "max", "--port-offset", str(offset),
           "--zenoh-port", str(zenoh_port), "--run-dir", str(tmp_path / "run"), "--record", str(rrd)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 120.0
        for line in proc.stdout:
            if line.startswith("READY") or time.monotonic() > deadline:
                break
        assert line.startswith("READY"), "uam-sitl up did not become ready"
        start = time.monotonic()
        while not rrd.is_file() or rrd.stat().st_size < 10_000:
            assert time.monotonic() - start < 60.0, "no recording written"
            time.sleep(0.5)
        time.sleep(2.0)
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0
    data = view.read_recording(rrd)
    x = _scalars(data, "/uam_1/position/x")
    assert len(x) > 20 and "/world/uam_1/arm" in data and "/uam_1/motors/m1" in data
    assert "/uam_1/reference/x" in data  # UAM_SHAPE_T was read
