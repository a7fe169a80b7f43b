"""ground_station.view: the arm's geometry, the live shaped reference, the motor commands' round trip
through SERVO_OUTPUT_RAW, and the Rerun logging (a recording written to a temp file and read back with
Rerun's own reader); the watcher against a fake autopilot on loopback. The logging tests need the
``view`` extra (rerun-sdk) and are skipped without it."""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest

from autopilot import telemetry as tm
from ground_station import view
from uam_sitl.contracts import frames
from uam_sitl.contracts.mav import PWM_MAX_US, PWM_MIN_US, mavlink as M, new_mavlink
from uam_sitl.control.shaping import min_jerk
from uam_sitl.model.params import preset
from uam_sitl.model.rotors import RotorConfig, rotor_positions

G = view.Geometry.from_preset()


# --- geometry ------------------------------------------------------------------------------------------
def test_geometry_is_the_models():
    p = preset("physical")
    assert (G.l1, G.b, G.d) == (p.l1, p.b, p.d)


def test_arm_hangs_straight_down_at_zero_and_swings_forward_with_q1():
    pts = view.arm_points_body(0.0, 0.0, G.l1, G.b)
    np.testing.assert_allclose(pts, [[0, 0, 0], [0, 0, G.l1], [0, 0, G.l1 + G.b]], atol=1e-15)  # FRD: +z down
    fwd = view.arm_points_body(math.pi / 2, 0.0, G.l1, G.b)
    np.testing.assert_allclose(fwd[2], [G.l1 + G.b, 0, 0], atol=1e-15)
    bent = view.arm_points_body(0.0, math.pi / 2, G.l1, G.b)
    np.testing.assert_allclose(bent[2], [G.b, 0, G.l1], atol=1e-15)


@pytest.mark.parametrize("q1,q2", [(0.3, -0.7), (-1.1, 0.4), (2.0, 1.0)])
def test_arm_points_are_the_models_link_positions_in_frd(q1, q2):
    """docs/MODEL.md: in body FLU r2 = [l1 sin q1 + b sin(q1+q2), 0, -l1 cos q1 - b cos(q1+q2)]; FRD = T FLU."""
    l1, b = G.l1, G.b
    r2_flu = [l1 * math.sin(q1) + b * math.sin(q1 + q2), 0.0, -l1 * math.cos(q1) - b * math.cos(q1 + q2)]
    joint2_flu = [l1 * math.sin(q1), 0.0, -l1 * math.cos(q1)]
    pts = view.arm_points_body(q1, q2, l1, b)
    np.testing.assert_allclose(pts[1], frames.vec_ned_from_model(joint2_flu), atol=1e-15)
    np.testing.assert_allclose(pts[2], frames.vec_ned_from_model(r2_flu), atol=1e-15)
    assert np.linalg.norm(pts[1] - pts[0]) == pytest.approx(l1)
    assert np.linalg.norm(pts[2] - pts[1]) == pytest.approx(b)


def test_arm_points_in_world_ned_follow_position_and_attitude():
    p = np.array([1.0, 2.0, -3.0])
    level = view.arm_points_ned(p, (0.0, 0.0, 0.0), 0.2, 0.1, G.l1, G.b)
    np.testing.assert_allclose(level, p + view.arm_points_body(0.2, 0.1, G.l1, G.b), atol=1e-15)
    # yawed 90 deg (NED: nose east): an arm swung forward points east (+y)
    east = view.arm_points_ned(p, (0.0, 0.0, math.pi / 2), math.pi / 2, 0.0, G.l1, G.b)
    np.testing.assert_allclose(east[2], p + [0.0, G.l1 + G.b, 0.0], atol=1e-12)
    # nose up 90 deg (pitch > 0 in FRD): the body's +z (the arm at rest) points north
    nose_up = view.arm_points_ned(p, (0.0, math.pi / 2, 0.0), 0.0, 0.0, G.l1, G.b)
    np.testing.assert_allclose(nose_up[2], p + [G.l1 + G.b, 0.0, 0.0], atol=1e-12)


def test_rotor_points_mirror_the_models_rotor_positions():
    flu = rotor_positions(RotorConfig())
    frd = view.rotor_points_body(RotorConfig().d)
    assert np.linalg.norm(frd, axis=1) == pytest.approx([RotorConfig().d] * 4)
    assert frd[0, 0] > 0 and frd[0, 1] > 0  # rotor 1 front right: +x forward, +y right in FRD
    np.testing.assert_allclose(frd[:, 0], flu[:, 0])
    np.testing.assert_allclose(frd[:, 1], -flu[:, 1])
    assert np.all(frd[:, 2] == 0.0)


def test_motor_commands_round_trip_through_the_autopilots_servo_output_raw():
    class Snap:
        motors = (0.0, 0.25, 0.7071, 1.0)
        time_us = 12_345_678

    (msg,) = tm.messages(tm.servo_output_raw(Snap()))
    assert msg.time_usec == Snap.time_us and msg.port == 0
    assert (msg.servo1_raw, msg.servo4_raw) == (PWM_MIN_US, PWM_MAX_US)
    np.testing.assert_allclose(view.motor_commands(msg), Snap.motors, atol=0.5e-3)  # 1 us of PWM


def test_live_shaper_is_the_rest_to_rest_minimum_jerk_move():
    s = view.LiveShaper()
    assert s.sample(0, 2.0) is None
    s.set_target(1_000_000, 1.0, 2.0, initial=0.25)  # the first target starts from the measured value
    for t_us in (1_000_000, 1_500_000, 2_000_000, 3_000_000, 9_000_000):
        assert s.sample(t_us, 2.0) == min_jerk(0.25, 1.0, 2.0, (t_us - 1_000_000) * 1e-6)[0]
    s.set_target(5_000_000, 1.0, 2.0, initial=9.0)  # the same target: nothing changes
    assert s.sample(5_500_000, 2.0) == 1.0
    s.set_target(10_000_000, -1.0, 2.0, initial=9.0)
    assert s.sample(11_000_000, 2.0) == min_jerk(1.0, -1.0, 2.0, 1.0)[0]


# --- logging to a recording ------------------------------------------------------------------------------
def _telemetry(n_steps: int, step_ms: int = 50) -> list:
    """A vehicle's stream as the autopilot sends it (one step's messages in its order), shaping time first."""
    out = [M.MAVLink_param_value_message(b"UAM_SHAPE_T", 2.0, M.MAV_PARAM_TYPE_REAL32, 40, 3)]
    for k in range(n_steps):
        ms = k * step_ms
        q = frames.quaternion_from_euler(0.01, 0.02, 0.001 * k)
        out += [M.MAVLink_attitude_message(ms, 0.01, 0.02, 0.001 * k, 0, 0, 0),
                M.MAVLink_attitude_quaternion_message(ms, *map(float, q), 0, 0, 0, [0.0] * 4),
                M.MAVLink_local_position_ned_message(ms, 0.01 * k, -0.02 * k, -1.0, 0, 0, 0),
                M.MAVLink_position_target_local_ned_message(ms, M.MAV_FRAME_LOCAL_NED, 0, 1.0 if k >= 10 else 0.0,
                                                            0.0, -1.0, 0, 0, 0, 0, 0, 0, 0.5, 0),
                M.MAVLink_named_value_float_message(ms, b"q1", 0.001 * k),
                M.MAVLink_named_value_float_message(ms, b"q2", -0.002 * k),
                M.MAVLink_named_value_float_message(ms, b"q1_sp", 0.3),
                M.MAVLink_named_value_float_message(ms, b"q2_sp", -0.1),
                M.MAVLink_servo_output_raw_message(ms * 1000, 0, 1500, 1510, 1520, 1530, 0, 0, 0, 0)]
    out.append(M.MAVLink_statustext_message(M.MAV_SEVERITY_INFO, b"mission complete", 0, 0))
    return out


def _scalars(data, path) -> dict[int, float]:
    t, v = data[path]["Scalars:scalars"]
    return {int(a): b[0] for a, b in zip(t, v)}


def test_flight_logger_writes_entities_that_read_back_equal(tmp_path):
    pytest.importorskip("rerun")
    path = tmp_path / "flight.rrd"
    rec = view.open_recording(False, path)
    logger = view.FlightLogger(rec, "uam_1")
    for msg in _telemetry(40):
        logger(msg)
    logger.flush()
    view.close_recording(rec)

    data = view.read_recording(path)
    for entity in ("/world/uam_1", "/world/uam_1/arm", "/world/uam_1_target", "/world/uam_1_reference",
                   "/uam_1/position/x", "/uam_1/attitude/yaw", "/uam_1/joints/q1", "/uam_1/joints/q2_ref",
                   "/uam_1/reference/x", "/uam_1/error/q1", "/uam_1/motors/m4", "/uam_1/status"):
        assert entity in data, entity
    x = _scalars(data, "/uam_1/position/x")
    assert sorted(x) == [k * 50_000 for k in range(40)]  # sim time in us, from time_boot_ms
    assert x[500_000] == pytest.approx(0.1, abs=1e-7)  # float32 on the wire
    t, tr = data["/world/uam_1"]["Transform3D:translation"]
    np.testing.assert_allclose(tr[20][0], [0.2, -0.4, -1.0], atol=1e-6)
    t, quat = data["/world/uam_1"]["Transform3D:quaternion"]
    q = frames.quaternion_from_euler(0.01, 0.02, 0.02)  # [w, x, y, z] -> Rerun's [x, y, z, w]
    np.testing.assert_allclose(quat[20][0], [q[1], q[2], q[3], q[0]], atol=1e-6)
    t, strips = data["/world/uam_1/arm"]["LineStrips3D:strips"]
    np.testing.assert_allclose(strips[20][0], view.arm_points_body(0.02, -0.04, G.l1, G.b), atol=1e-6)
    assert _scalars(data, "/uam_1/error/q1")[1_000_000] == pytest.approx(0.02 - 0.3, abs=1e-6)
    # the x target steps to 1 at 0.5 s; the shaped reference follows the minimum-jerk move from there
    ref = _scalars(data, "/uam_1/reference/x")
    assert ref[1_500_000] == pytest.approx(min_jerk(0.0, 1.0, 2.0, 1.0)[0], abs=1e-6)
    err = _scalars(data, "/uam_1/error/x")
    assert err[1_500_000] == pytest.approx(x[1_500_000] - ref[1_500_000], abs=1e-9)
    assert _scalars(data, "/uam_1/motors/m4")[0] == pytest.approx(0.53)
    assert data["/uam_1/status"]["TextLog:text"][1] == [["mission complete"]]


def test_missing_extra_gives_the_one_line_hint(monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_rerun(name, *args, **kwargs):
        if name == "rerun" or name.startswith("rerun."):
            raise ImportError("No module named 'rerun'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_rerun)
    with pytest.raises(view.ViewUnavailable, match=r"--view needs the view extra: pip install -e '\.\[view\]'"):
        view.require_rerun()


def test_gcs_paper_exits_2_without_the_extra(monkeypatch, capsys):
    from ground_station import main as gcs_main

    def unavailable(*_a, **_k):
        raise view.ViewUnavailable(view.VIEW_EXTRA_HINT)

    monkeypatch.setattr(view, "open_recording", unavailable)
    args = gcs_main.build_parser().parse_args(["paper", "--case", "1", "--controller", "ismc", "--record", "x.rrd"])
    assert gcs_main.run_paper(args) == 2
    assert capsys.readouterr().err.strip() == f"uam-gcs: {view.VIEW_EXTRA_HINT}"


# --- the watcher (uam-sitl up --view) against a fake autopilot ---------------------------------------------------
def test_watcher_joins_the_gcs_link_as_a_listening_peer_and_logs_its_telemetry(tmp_path):
    pytest.importorskip("rerun")
    autopilot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    autopilot.bind(("127.0.0.1", 0))
    autopilot.settimeout(5.0)
    path = tmp_path / "up.rrd"
    rec = view.open_recording(False, path)
    watcher = view.TelemetryWatcher(rec, {1: autopilot.getsockname()}).start()
    try:
        parser = new_mavlink(1, 1)
        seen = {}
        deadline = time.monotonic() + 5.0
        while not {"HEARTBEAT", "PARAM_REQUEST_READ"} <= set(seen) and time.monotonic() < deadline:
            data, addr = autopilot.recvfrom(65535)
            for msg in parser.parse_buffer(data) or []:
                seen[msg.get_type()] = msg
        hb = seen["HEARTBEAT"]
        assert hb.type not in (M.MAV_TYPE_GCS, M.MAV_TYPE_ONBOARD_CONTROLLER)  # not a GCS: no failsafe masking
        assert seen["PARAM_REQUEST_READ"].param_id == "UAM_SHAPE_T"
        tx = new_mavlink(1, 1)
        for msg in _telemetry(10):  # the autopilot answers its peer
            autopilot.sendto(msg.pack(tx), addr)
        other = new_mavlink(7, 1)  # another system's message is not this vehicle's
        autopilot.sendto(M.MAVLink_local_position_ned_message(0, 9, 9, 9, 0, 0, 0).pack(other), addr)
        deadline = time.monotonic() + 5.0
        while watcher.counters["messages"] < len(_telemetry(10)) and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        watcher.stop()
        view.close_recording(rec)
        autopilot.close()
    assert watcher.counters["other"] == 1
    data = view.read_recording(path)
    assert sorted(_scalars(data, "/uam_1/position/x")) == [k * 50_000 for k in range(10)]
    assert "/uam_1/reference/x" in data  # UAM_SHAPE_T came in


def test_view_without_a_display_is_refused_with_the_way_out(monkeypatch):
    pytest.importorskip("rerun")
    monkeypatch.setattr(view.sys, "platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(view.ViewUnavailable, match=r"--view needs a display .* --record FILE\.rrd"):
        view.open_recording(True, None)


def test_uam_sitl_up_view_exits_2_before_starting_anything(tmp_path):
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    res = subprocess.run([sys.executable, "-m", "uam_sitl.orchestration.cli", "up", "--view", "--run-dir",
                          str(tmp_path / "run")], env=env, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines()[-1].startswith("uam-sitl up: --view needs")
    assert not (tmp_path / "run").exists()  # no stack was started
