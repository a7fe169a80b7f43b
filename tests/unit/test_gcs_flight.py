"""The whole paper flight of the ground station (``ground_station.paper.fly_paper``) against a scripted
fake vehicle on loopback UDP: it streams the 50 s sequence on its own sim clock from the arming tick
(as the autopilot does), so the ground station's sequencing, sequence start, recording, completion,
landing and failure handling are checked without the real stack."""

import math
import threading
import time

import numpy as np
import pytest

from ground_station.config import GcsConfig
from ground_station.link import VehicleLink
from ground_station.paper import fly_paper
from ground_station.report import flight_indices
from uam_sitl.contracts.mav import PX4_MODES, mavlink, px4_custom_mode
from uam_sitl.scenario.sequence import DURATION_US, target_at

from .test_gcs_link import FakeVehicle

pytestmark = pytest.mark.timeout(60)
M = mavlink
STEP_MS = 10
ARM_MS = 1230  # the fake vehicle's sim time when the arm command arrives
CFG = GcsConfig(heartbeat_timeout_s=5.0, health_timeout_s=5.0, command_ack_timeout_s=1.0, retries=2,
                stall_timeout_s=5.0, flight_timeout_s=30.0, land_timeout_s=5.0)
AUTO_MISSION = px4_custom_mode(*PX4_MODES["AUTO.MISSION"])
HEALTHY = 0x1000002F  # gyro, accel, mag, GPS, prearm


class FakeFlight(FakeVehicle):
    """A vehicle that flies the sequence with a first-order response (5 steps) from the arming tick."""

    def __init__(self, gcs_port, *, disarm_at_step=None, pause_at_step=None):
        super().__init__(gcs_port)
        self.params.update({"UAM_SHAPE_T": (1.0, M.MAV_PARAM_TYPE_REAL32),
                            **{n: (v, M.MAV_PARAM_TYPE_REAL32) for n, v in
                               (("ARM_Q1_MIN", -math.pi / 2), ("ARM_Q1_MAX", math.pi / 2),
                                ("ARM_Q2_MIN", -math.pi / 2), ("ARM_Q2_MAX", math.pi / 2))}})
        self.disarm_at_step = disarm_at_step
        self.pause_at_step = pause_at_step
        self.mode = 0
        self.armed = False

    def hb(self):
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        self.heartbeat(base_mode=base, custom_mode=self.mode)

    def _handle(self, msg):
        if msg.get_type() == "COMMAND_LONG" and msg.command == M.MAV_CMD_DO_SET_MODE:
            self.mode = px4_custom_mode(int(msg.param2), int(msg.param3))
        super()._handle(msg)
        if msg.get_type() == "COMMAND_LONG" and msg.command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = True
            threading.Thread(target=self._fly, daemon=True).start()
        if msg.get_type() == "COMMAND_LONG" and msg.command == M.MAV_CMD_NAV_LAND:
            self.armed = False
            self.mode = px4_custom_mode(*PX4_MODES["AUTO.LAND"])
            self.hb()

    def _fly(self):
        state = np.zeros(6)  # x, y, z, yaw, q1, q2 (NED, rad)
        steps = DURATION_US // 10_000 + 30
        for k in range(steps):
            t_ms = ARM_MS + k * STEP_MS
            tgt = target_at(k * 10_000)
            raw = np.array([tgt.x, tgt.y, tgt.z, tgt.yaw, tgt.q1, tgt.q2])
            done = k * 10_000 >= DURATION_US
            frames = [
                M.MAVLink_local_position_ned_message(t_ms, *state[:3], 0, 0, 0),
                M.MAVLink_attitude_message(t_ms, 0.0, 0.0, state[3], 0, 0, 0),
                M.MAVLink_position_target_local_ned_message(t_ms, 1, 2496, *raw[:3], 0, 0, 0, 0, 0, 0, raw[3], 0),
                M.MAVLink_named_value_float_message(t_ms, b"q1", state[4]),
                M.MAVLink_named_value_float_message(t_ms, b"q2", state[5]),
                M.MAVLink_named_value_float_message(t_ms, b"q1_sp", raw[4]),
                M.MAVLink_named_value_float_message(t_ms, b"q2_sp", raw[5]),
            ]
            if k % 10 == 0:
                state_code = M.MISSION_STATE_COMPLETE if done else M.MISSION_STATE_ACTIVE
                if self.pause_at_step is not None and k >= self.pause_at_step:
                    state_code = M.MISSION_STATE_PAUSED
                frames.append(M.MAVLink_mission_current_message(9, 10, state_code, 1))
            if k % 100 == 0:
                if self.disarm_at_step is not None and k >= self.disarm_at_step:
                    self.armed = False
                self.hb()
            self.sock.sendto(b"".join(f.pack(self.mav) for f in frames), self.gcs)
            if k % 20 == 0:  # paced a little (~0.25 s for the flight): an unpaced burst overflows the
                time.sleep(0.001)  # GCS socket's receive buffer and drops datagrams (heartbeats among them)
            state += 0.2 * (raw - state)
            if self._stop.is_set():
                return


def start(tmp_path, **kw):
    link = VehicleLink("127.0.0.1", 0, 1, CFG, tlog_path=tmp_path / "f.tlog").open()
    fake = FakeFlight(link._sock.getsockname()[1], **kw).__enter__()
    fake.hb()
    for t_ms in (ARM_MS - 20, ARM_MS - 10):  # at rest before arming
        fake.send(M.MAVLink_local_position_ned_message(t_ms, 0, 0, 0, 0, 0, 0))
    fake.send(M.MAVLink_sys_status_message(HEALTHY, HEALTHY, HEALTHY, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0))
    return link, fake


def test_paper_flight_against_a_fake_vehicle(tmp_path):
    link, fake = start(tmp_path)
    seen = []
    try:
        flight = fly_paper(link, 1, "pid", CFG, progress=seen.append)
    finally:
        fake.__exit__()
        link.close()
    assert fake.params["UAM_CTRL"][0] == 2  # PID selected by parameter
    assert len(fake.mission_items) == 10
    cmds = [c[0] for c in fake.commands]
    assert cmds.index(M.MAV_CMD_DO_SET_MODE) < cmds.index(M.MAV_CMD_COMPONENT_ARM_DISARM) < \
        cmds.index(M.MAV_CMD_NAV_LAND)
    assert {c[1] for c in fake.commands if c[0] == M.MAV_CMD_SET_MESSAGE_INTERVAL} == {0}  # no retries needed
    assert flight.t0_us == ARM_MS * 1000  # placed exactly from the target switch at 10 s
    assert flight.shaping_s == 1.0
    s = flight.series()
    assert len(s["t_us"]) == 5001 and s["t_us"][-1] == DURATION_US
    assert flight.recorder.counters["gaps"] == 0
    assert s["y_tgt"][999] == 0.0 and s["y_tgt"][1000] == 1.0
    assert s["q1_tgt"][3000] == pytest.approx(math.pi / 6, abs=1e-6)
    ind = flight_indices(s)
    assert 0.0 < ind["settling_time_2pct"] < 1.5 and ind["overshoot"] < 1e-3
    assert ind["steady_state_position_error"] < 1e-6
    assert seen[-1] == pytest.approx(50.0) and seen == sorted(seen)
    assert set(flight.wall_s) == {"setup", "flight", "land"}


def test_disarm_in_flight_is_an_error_naming_the_sequence_time(tmp_path):
    link, fake = start(tmp_path, disarm_at_step=2000)
    try:
        with pytest.raises(RuntimeError, match=r"vehicle disarmed during the mission at sequence t ~ (19\.99|20\.00) s"):
            fly_paper(link, 1, "ismc", CFG)
    finally:
        fake.__exit__()
        link.close()


def test_paused_mission_is_an_error(tmp_path):
    link, fake = start(tmp_path, pause_at_step=1500)
    try:
        with pytest.raises(RuntimeError, match="mission paused by the vehicle"):
            fly_paper(link, 2, "smc", CFG)
    finally:
        fake.__exit__()
        link.close()


def test_unknown_controller_is_refused_before_any_io():
    with pytest.raises(ValueError, match="controller must be one of"):
        fly_paper(None, 1, "lqr", CFG)
