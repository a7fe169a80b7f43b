"""SimServer's lockstep loop in a thread, with a stand-in plant and a scripted pymavlink autopilot on
loopback TCP (no Zenoh). The subprocess tests with the real plant are tests/integration/test_sim_*.py."""

import contextlib
import math
import socket
import threading
import time

import numpy as np
import pytest

from uam_sitl.contracts import instance
from uam_sitl.plant import sensors
from uam_sitl.contracts.mav import mavlink, new_mavlink
from uam_sitl.sim.sim_link import (
    BadActuatorError,
    SensorSetup,
    actuator_command_from_message,
    encode_step,
    odometry_from_message,
)
from uam_sitl.contracts.speed import parse_speed
from uam_sitl.sim.main import SimConfig, SimServer
from uam_sitl.plant.state import PlantState

pytestmark = pytest.mark.timeout(30)

STEP_US = 10_000


def rest_state(t_us=0, q=None, dq=None):
    return PlantState(time_us=t_us, q=np.zeros(8) if q is None else np.asarray(q, float),
                      dq=np.zeros(8) if dq is None else np.asarray(dq, float), ddq=np.zeros(8),
                      rotor_speed=np.zeros(4), rotor_thrust=np.zeros(4), joint_torque=np.zeros(2),
                      disturbance=np.zeros(8), on_ground=True)


class StandInPlant:
    """Advances time by STEP_US per step and records the commands it was given."""

    def __init__(self):
        self.state = rest_state()
        self.commands = []

    def step(self, motors, torques):
        self.commands.append((self.state.time_us, tuple(motors), tuple(torques)))
        self.state = rest_state(self.state.time_us + STEP_US)
        return self.state

    def reset(self):
        self.state = rest_state()
        return self.state


class FailingPlant(StandInPlant):
    """Its physics fails once, at the step from ``fail_at_us``."""

    def __init__(self, fail_at_us):
        super().__init__()
        self.fail_at_us = fail_at_us

    def step(self, motors, torques):
        if self.state.time_us == self.fail_at_us:
            self.fail_at_us = None
            raise FloatingPointError("plant state became non-finite (test)")
        return super().step(motors, torques)


class Autopilot:
    """A scripted autopilot: a raw TCP socket and a pymavlink parser."""

    def __init__(self, port):
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=5)
        self.mav = new_mavlink(1, 1)
        self.pending = []

    def next_sensor(self, timeout=5.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            while self.pending:
                m = self.pending.pop(0)
                if m.get_type() == "HIL_SENSOR":
                    return m
            self.sock.settimeout(max(0.01, end - time.monotonic()))
            data = self.sock.recv(65536)
            if not data:
                raise ConnectionError("plant closed the connection")
            self.pending.extend(self.mav.parse_buffer(data) or [])
        raise TimeoutError("no HIL_SENSOR")

    def synced_sensor(self, quiet=0.05):
        """Reply to the first HIL_SENSOR, then read the free-run backlog until the plant goes quiet: in
        lockstep it then waits for the answer to the last HIL_SENSOR, which is returned."""
        self.reply(self.next_sensor().time_usec)
        last = self.next_sensor()
        while True:
            try:
                last = self.next_sensor(timeout=quiet)
            except (TimeoutError, socket.timeout):
                return last

    def reply(self, t_us, motors=(0.5, 0.5, 0.5, 0.5), flags=1):
        controls = list(motors) + [0.0] * (16 - len(motors))
        self.sock.sendall(self.mav.hil_actuator_controls_encode(t_us, controls, 0, flags).pack(self.mav))

    def close(self):
        self.sock.close()


@contextlib.contextmanager
def running_server(**config):
    """(SimServer on a free port serving a StandInPlant from its own thread, the plant), stopped on
    exit; ``config``: SimConfig fields beyond the short lockstep bound (0.2 s) used here."""
    plant = StandInPlant()
    srv = SimServer(SimConfig(**{"speed": "max", "lockstep_timeout_s": 0.2, "free_run_speed": 5.0, **config}),
                    instance.endpoints(0, sim_port=0), plant)
    srv.open()
    stop = threading.Event()
    th = threading.Thread(target=srv.run, args=(stop,), daemon=True)
    th.start()
    try:
        yield srv, plant
    finally:
        stop.set()
        th.join(5)
        srv.close()
        assert not th.is_alive()


@pytest.fixture
def server():
    with running_server() as pair:
        yield pair


def test_lockstep_one_step_per_reply(server):
    srv, plant = server
    ap = Autopilot(srv.link.port)
    try:
        t = ap.synced_sensor().time_usec
        n0 = len(plant.commands)
        # from here on: exactly one step per reply, each HIL_SENSOR one step after the last
        for _ in range(50):
            ap.reply(t, motors=(0.75, 0.75, 0.75, 0.75))
            t_next = ap.next_sensor().time_usec
            assert t_next == t + STEP_US
            t = t_next
        assert srv.lockstep
        assert srv.counters["late_replies"] == 0
        assert len(plant.commands) - n0 == 50
        assert [c[0] for c in plant.commands[n0:]] == list(range(t - 50 * STEP_US, t, STEP_US))
        assert all(c[1] == (0.75, 0.75, 0.75, 0.75) for c in plant.commands[n0:])
    finally:
        ap.close()


def test_late_reply_held_and_counted(server):
    srv, plant = server
    ap = Autopilot(srv.link.port)
    try:
        t = ap.synced_sensor().time_usec
        ap.reply(t, motors=(0.625, 0.625, 0.625, 0.625))
        t = ap.next_sensor().time_usec
        # stop replying: the plant goes on after the bound, holding the last command
        t2 = ap.next_sensor(timeout=3).time_usec
        assert t2 == t + STEP_US
        assert srv.counters["late_replies"] >= 1
        assert plant.commands[-1][1] == (0.625, 0.625, 0.625, 0.625)
    finally:
        ap.close()


def test_nan_and_garbage_survive(server):
    srv, plant = server
    ap = Autopilot(srv.link.port)
    try:
        t = ap.synced_sensor().time_usec
        ap.reply(t, motors=(0.25, 0.25, 0.25, 0.25))
        t = ap.next_sensor().time_usec
        bad_crc = bytearray(ap.mav.heartbeat_encode(2, 12, 0, 0, 0).pack(ap.mav))
        bad_crc[-1] ^= 0xFF
        ap.sock.sendall(b"garbage, no magic byte" * 20 + bytes(bad_crc))  # complete junk: eats no frame
        ap.reply(t, motors=(math.nan, 0.5, 0.5, 0.5))  # rejected, answers the step: hold 0.25
        t2 = ap.next_sensor().time_usec
        assert t2 == t + STEP_US
        ap.reply(t2, motors=(1.5, -0.2, 0.5, math.inf))  # inf: rejected too
        t3 = ap.next_sensor().time_usec
        ap.reply(t3, motors=(1.5, -0.2, 0.5, 0.5))  # clamped
        ap.next_sensor()
        c = srv.counters
        assert c["bad_actuator"] == 2
        assert c["clamped_actuator"] == 1
        assert c["bad_frames"] >= 1
        assert all(np.isfinite(m).all() and min(m) >= 0 and max(m) <= 1 for _, m, _ in plant.commands)
        assert (1.0, 0.0, 0.5, 0.5) in [m for _, m, _ in plant.commands]
    finally:
        ap.close()


def test_disconnect_free_runs_and_reconnects(server):
    srv, plant = server
    ap = Autopilot(srv.link.port)
    ap.synced_sensor()
    assert srv.lockstep
    ap.close()
    end = time.monotonic() + 5
    while srv.link.connected and time.monotonic() < end:
        time.sleep(0.01)
    t_disc = srv.time_us
    time.sleep(0.2)
    assert not srv.lockstep
    assert srv.time_us > t_disc  # free-running
    ap2 = Autopilot(srv.link.port)
    try:
        t = ap2.synced_sensor().time_usec
        ap2.reply(t)
        assert ap2.next_sensor().time_usec == t + STEP_US
        assert srv.counters["connections"] == 2 and srv.counters["disconnects"] == 1
    finally:
        ap2.close()


def test_encode_step_order_and_odometry_round_trip():
    mav = new_mavlink(1, 51)
    st = rest_state(123_000, q=[1, 2, 3, 0.1, -0.2, 0.3, 0.4, 0.5], dq=[0.5, -0.4, 0.3, 0.02, 0.01, -0.03, 0, 0])
    data = encode_step(mav, st, SensorSetup(), with_gps=True)
    msgs = new_mavlink(1, 1).parse_buffer(data)
    assert [m.get_type() for m in msgs] == ["ODOMETRY", "HIL_STATE_QUATERNION", "HIL_GPS", "HIL_SENSOR"]
    assert all(m.time_usec == 123_000 for m in msgs)
    assert [m.get_seq() for m in msgs] == [0, 1, 2, 3]  # the sequence number advances per frame
    odo = odometry_from_message(msgs[0])
    ref = sensors.odometry_from_state(st)
    assert msgs[0].child_frame_id == mavlink.MAV_FRAME_BODY_FRD
    np.testing.assert_allclose(odo.position_ned, ref.position_ned, atol=1e-6)
    np.testing.assert_allclose(odo.q_ned_frd, ref.q_ned_frd, atol=1e-7)
    np.testing.assert_allclose(odo.velocity_ned, ref.velocity_ned, atol=1e-6)
    np.testing.assert_allclose(odo.rates_frd, ref.rates_frd, atol=1e-7)
    assert msgs[3].id == 0 and msgs[3].fields_updated & 0b111 == 0b111
    no_gps = new_mavlink(1, 1).parse_buffer(encode_step(mav, st, SensorSetup(), with_gps=False))
    assert [m.get_type() for m in no_gps] == ["ODOMETRY", "HIL_STATE_QUATERNION", "HIL_SENSOR"]


def test_actuator_validation():
    mav = new_mavlink(1, 1)
    m = mav.hil_actuator_controls_encode(5, [0.2, 1.2, -1.0, 0.5] + [0.0] * 12, 0, 1)
    cmd = actuator_command_from_message(m)
    assert cmd.motors == (0.2, 1.0, 0.0, 0.5) and cmd.clamped and cmd.lockstep and cmd.time_us == 5
    with pytest.raises(BadActuatorError):
        actuator_command_from_message(mav.hil_actuator_controls_encode(5, [math.nan] + [0.0] * 15, 0, 1))


def test_speed_and_config_validation():
    assert parse_speed("max") == math.inf and parse_speed("2.5") == 2.5
    for bad in ("0", "-1", "fast", "nan"):
        with pytest.raises(ValueError, match="speed"):
            parse_speed(bad)
    with pytest.raises(ValueError, match="lockstep_timeout_s"):
        SimConfig(lockstep_timeout_s=0)


def test_second_connection_is_rejected(server):
    srv, _ = server
    ap = Autopilot(srv.link.port)
    try:
        ap.next_sensor()
        other = socket.create_connection(("127.0.0.1", srv.link.port), timeout=5)
        other.settimeout(5)
        try:
            assert other.recv(100) == b""  # closed by the plant
        finally:
            other.close()
        assert srv.counters["rejected_connections"] == 1
        ap.next_sensor()  # the first one still served
    finally:
        ap.close()


def test_stop_interrupts_a_long_lockstep_wait():
    srv = SimServer(SimConfig(speed="max", lockstep_timeout_s=60.0, free_run_speed=5.0),
                    instance.endpoints(0, sim_port=0), StandInPlant())
    srv.open()
    stop = threading.Event()
    th = threading.Thread(target=srv.run, args=(stop,), daemon=True)
    th.start()
    ap = Autopilot(srv.link.port)
    try:
        ap.synced_sensor()
        assert srv.lockstep  # now waiting (up to 60 s) for a reply that will not come
        stop.set()
        th.join(5)  # bounded: the wait looks at the stop flag every WAIT_SLICE_S
        assert not th.is_alive()
        assert srv.counters["late_replies"] == 0  # it stopped, it did not time out
    finally:
        stop.set()
        ap.close()
        th.join(5)
        srv.close()


def test_replies_without_lockstep_flag_are_used_in_free_run(server):
    srv, plant = server
    ap = Autopilot(srv.link.port)
    try:
        for _ in range(5):
            m = ap.next_sensor()
            ap.reply(m.time_usec, motors=(0.125, 0.25, 0.375, 0.5), flags=0)
        end = time.monotonic() + 5
        while (0.125, 0.25, 0.375, 0.5) not in [c[1] for c in plant.commands] and time.monotonic() < end:
            time.sleep(0.01)
        assert (0.125, 0.25, 0.375, 0.5) in [c[1] for c in plant.commands]
        assert not srv.lockstep and srv.counters["lockstep_starts"] == 0
    finally:
        ap.close()


def test_sim_config_file_splits_process_and_physics_keys(tmp_path):
    from uam_sitl.contracts.config import ConfigError
    from uam_sitl.sim.main import build_parser, configure, load_sim_config

    path = tmp_path / "uam.toml"
    path.write_text("[sim]\nspeed = 'max'\nlockstep_timeout_s = 1.5\nstep_us = 5000\nmodel = 'paper'\n"
                    "[sim.home]\nlat_deg = 10.0\nlon_deg = 20.0\nalt_m = 5.0\n[autopilot]\nwhatever = 1\n")
    sim, plant = load_sim_config(path)
    assert (sim.speed, sim.lockstep_timeout_s, sim.home.lat_deg, sim.home.alt_m) == ("max", 1.5, 10.0, 5.0)
    assert (plant.step_us, plant.model) == (5000, "paper")
    # options override the file
    sim, plant = configure(build_parser().parse_args(["--config", str(path), "--speed", "3", "--model", "full",
                                                      "--lockstep-timeout", "0.25", "--noise-seed", "4"]))
    assert (sim.speed, sim.lockstep_timeout_s, sim.noise_seed, plant.model, plant.step_us) == \
        ("3", 0.25, 4, "full", 5000)
    path.write_text("[sim]\nstep_us = 'ten'\n")
    with pytest.raises(ConfigError, match=r"uam.toml:\[sim\]\.step_us"):
        load_sim_config(path)
    path.write_text("[sim.home]\nlat_deg = 123.0\n")
    with pytest.raises(ConfigError, match="latitude"):
        load_sim_config(path)


def test_pacer_real_time_factor_and_re_anchoring():
    from uam_sitl.sim.main import Pacer

    p = Pacer()
    assert p.delay(2.0, 0, now=100.0) == 0.0  # anchors
    assert p.delay(2.0, 10_000, now=100.0) == pytest.approx(0.005)  # 10 ms sim at 2x: 5 ms wall
    assert p.delay(2.0, 20_000, now=100.002) == pytest.approx(0.008)
    assert p.delay(2.0, 30_000, now=101.0) == 0.0  # 0.985 s behind: re-anchored, no catch-up race
    assert p.delay(2.0, 40_000, now=101.0) == pytest.approx(0.005)
    assert p.delay(math.inf, 50_000, now=101.0) == 0.0  # factor changed: re-anchored
    assert p.delay(math.inf, 60_000, now=101.0) == 0.0  # max: never sleeps


def test_plant_failure_resets_vehicle_and_drops_autopilot():
    plant = FailingPlant(fail_at_us=None)
    srv = SimServer(SimConfig(speed="max", lockstep_timeout_s=2.0, free_run_speed=5.0),
                    instance.endpoints(0, sim_port=0), plant)
    srv.open()
    stop = threading.Event()
    th = threading.Thread(target=srv.run, args=(stop,), daemon=True)
    th.start()
    ap = Autopilot(srv.link.port)
    try:
        t = ap.synced_sensor().time_usec
        plant.fail_at_us = t + STEP_US
        ap.reply(t)
        m = ap.next_sensor()
        ap.reply(m.time_usec)
        with pytest.raises(ConnectionError):  # the plant dropped us after resetting the vehicle
            for _ in range(100):
                ap.next_sensor()
        assert srv.counters["plant_failures"] == 1
        assert not srv.lockstep
        assert th.is_alive()  # and it goes on, free-running from t = 0
    finally:
        stop.set()
        ap.close()
        th.join(5)
        srv.close()


def test_noise_seed_gives_reproducible_noisy_sensors_and_exact_odometry():
    def run(seed):
        srv = SimServer(SimConfig(noise_seed=seed), instance.endpoints(0, sim_port=0), StandInPlant())
        mav = new_mavlink(1, 51)
        return [new_mavlink(1, 1).parse_buffer(encode_step(mav, rest_state(k * STEP_US), srv.setup, with_gps=True))
                for k in range(5)]

    a, b, c = run(11), run(11), run(12)
    exact = SimServer(SimConfig(), instance.endpoints(0, sim_port=0), StandInPlant())
    assert exact.setup.rng is None and exact.setup.noise is None  # off by default
    def sens(msgs):  # the HIL_SENSOR readings (the last message of each step)
        return [(m.xacc, m.yacc, m.zacc, m.xgyro, m.xmag, m.abs_pressure) for m in msgs[3:]]

    assert [sens(s) for s in a] == [sens(s) for s in b]
    assert [sens(s) for s in a] != [sens(s) for s in c]
    assert any(abs(s[3].zacc + sensors.G0) > 1e-6 for s in a)  # noisy
    assert all((s[0].x, s[0].y, s[0].z, s[0].vx) == (0.0, 0.0, 0.0, 0.0) for s in a)  # ODOMETRY exact
