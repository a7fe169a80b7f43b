"""Issue 13 part 4, in-process: the plant's crash state, states beyond any flight through the sensors,
the codec and the autopilot (fuzzed: nothing raises), the failure detector, and the loops that count
an unexpected exception and go on."""

from __future__ import annotations

import math
import struct
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from autopilot.commander.failure_detector import FailureDetector, FailureLimits
from autopilot.config import AutopilotConfig
from autopilot.events import SEV_CRITICAL, StatusText
from autopilot.main import Autopilot
from autopilot.params import ParamStore
from autopilot.plant_link import PlantLink
from uam_sitl.contracts import codec
from uam_sitl.contracts.instance import endpoints
from uam_sitl.contracts.mav import COMP_SIM, mavlink as M, new_mavlink
from uam_sitl.model.params import PHYSICAL
from uam_sitl.model.rotors import RotorConfig, command_from_thrust
from uam_sitl.plant import sensors
from uam_sitl.plant.plant import Plant, PlantConfig
from uam_sitl.plant.state import PlantState
from uam_sitl.sim.main import SimConfig, SimServer
from uam_sitl.sim.sim_link import SensorSetup, encode_step

sys.path.insert(0, str(Path(__file__).parent))
from autopilot_sim import Sim  # noqa: E402

U_HOVER = float(command_from_thrust(RotorConfig(), PHYSICAL.total_mass * PHYSICAL.g / 4))
NAN = math.nan
EXTREMES = (0.0, 1e300, -1e300, math.inf, -math.inf, math.nan, 1e10, -1e10, 1e5, 3.0)


def _finite(a) -> bool:
    return bool(np.all(np.isfinite(np.asarray(a, dtype=float))))


def _base_at_rest(s: PlantState) -> bool:
    """On the ground, level, the base still, every value finite (the joints may move)."""
    return s.on_ground and s.q[2] == 0.0 and s.q[3] == 0.0 and s.q[4] == 0.0 and not np.any(s.dq[:6]) \
        and _finite(s.q) and _finite(s.dq) and _finite(s.ddq) and _finite(s.rotor_speed)


def _at_rest(s: PlantState) -> bool:
    """As :func:`_base_at_rest`, the joints and the rotors still too."""
    return _base_at_rest(s) and not np.any(s.dq) and not np.any(s.rotor_speed)


# --- the plant's crash state ---------------------------------------------------------------------------

def test_a_fall_from_2_5_m_is_a_crash_the_vehicle_rests_until_the_motors_are_off():
    plant = Plant(PlantConfig(initial_q=(1.0, -2.0, 2.5, 0.1, 0.05, 0.4, 0.3, -0.2)))
    s = plant.state
    while not s.crashed:
        assert s.time_us < 2_000_000, "no crash after 2 s of free fall"
        s = plant.step((0.0,) * 4, (0.0, 0.0))
    assert plant.counters["crashes"] == 1 and plant.counters["touchdowns"] == 1
    assert _at_rest(s) and s.q[5] == pytest.approx(0.4, abs=0.05) and s.q[0] == pytest.approx(1.0, abs=0.2)
    assert not np.any(s.joint_torque) and s.q[6] != 0.0  # the arm's motors stopped, the joints where they were
    s = plant.step((0.0,) * 4, (0.0, 0.0))  # motors off: the crash is over, an ordinary vehicle on the ground
    assert not s.crashed and _at_rest(s) and plant.counters["crashes"] == 1


def test_while_crashed_the_commands_are_ignored_and_time_goes_on():
    plant = Plant(PlantConfig(initial_q=(0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0),
                              initial_dq=(0.0, 0.0, -8.0, 0.0, 0.0, 0.0, 0.0, 0.0)))
    for _ in range(20):
        s = plant.step((U_HOVER,) * 4, (0.5, -0.5))
    assert s.crashed and plant.counters["crashes"] == 1
    t0 = s.time_us
    for _ in range(100):
        s = plant.step((1.0,) * 4, (1.0, 1.0))
        assert s.crashed and _at_rest(s) and not np.any(s.joint_torque)
    assert s.time_us == t0 + 100 * 10_000 and plant.counters["steps_crashed"] >= 100
    plant.step((0.0,) * 4, (0.0, 0.0))
    for _ in range(100):
        s = plant.step((1.2 * U_HOVER,) * 4, (0.0, 0.0))
    assert not s.crashed and not s.on_ground and s.q[2] > 0.1  # it flies again


def test_a_touchdown_on_its_back_is_a_crash():
    plant = Plant(PlantConfig(initial_q=(0.0, 0.0, 0.3, 2.8, 0.0, 0.0, 0.0, 0.0)))
    for _ in range(50):
        s = plant.step((0.0,) * 4, (0.0, 0.0))
    assert plant.counters["crashes"] == 1 and _at_rest(s)


def test_a_landing_is_not_a_crash():
    plant = Plant(PlantConfig(initial_q=(0.0, 0.0, 0.5, 0.2, -0.2, 0.0, 0.0, 0.0),
                              initial_dq=(0.3, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0)))
    for _ in range(100):
        s = plant.step((0.0,) * 4, (0.0, 0.0))
    assert plant.counters["touchdowns"] == 1 and plant.counters["crashes"] == 0 and not s.crashed


def test_a_non_finite_integration_is_a_crash_never_a_nan():
    """Gimbal lock (theta -> 90 deg) makes the integrator non-finite: a crash, the rest state."""
    plant = Plant(PlantConfig(initial_q=(3.0, 1.0, 5.0, 0.0, 1.5, 0.0, 0.0, 0.0),
                              initial_dq=(0.0, 0.0, 0.0, 0.5, 2.0, 0.3, 0.0, 0.0)))
    states = [plant.step((0.0,) * 4, (0.0, 0.0)) for _ in range(50)]
    assert plant.counters["state_nonfinite"] == 1 and plant.counters["crashes"] == 1
    for s in states:
        assert _finite(s.q) and _finite(s.dq) and _finite(s.ddq) and _finite(s.rotor_speed)
    assert _base_at_rest(states[-1]) and states[-1].time_us == 500_000


def test_a_tumble_into_gimbal_lock_is_a_crash_before_the_euler_rates_blow_up():
    """Pitching through 90 deg: the Euler roll/yaw rates grow as 1 / cos(theta) and the integrator
    gives huge finite values past it (1e46 m in a flight once); the plant stops at 89 deg, a crash."""
    for pitch_rate in (-2.0, -6.0):
        plant = Plant(PlantConfig(initial_q=(0.0, 0.0, 2.3, -0.02, -1.31, 0.0, 0.0, 0.0),
                                  initial_dq=(-2.0, 0.0, -1.0, -0.1, pitch_rate, 0.0, 0.0, 0.0)))
        states = [plant.step((0.3, 0.0, 0.3, 0.0), (0.0, 0.0)) for _ in range(30)]
        assert plant.counters["state_nonfinite"] == 1 and plant.counters["crashes"] == 1
        for s in states:
            assert np.abs(s.q).max() < 10.0 and np.abs(s.dq).max() < 200.0  # no gimbal-lock rates
            assert abs(s.q[4]) <= math.radians(89.0)
        assert states[-1].crashed and _base_at_rest(states[-1])


def test_a_nan_that_got_through_to_the_integrator_is_a_crash(monkeypatch):
    """Should a NaN ever reach the integrator past the command checks (here through the generalised
    disturbance, which enters the compiled step unchecked), the plant does not propagate it."""
    plant = Plant(PlantConfig(initial_q=(0.5, 0.0, 2.0, 0.0, 0.0, 0.0, 0.2, 0.0)))
    for _ in range(5):
        plant.step((U_HOVER,) * 4, (0.0, 0.0))
    monkeypatch.setattr(plant, "_dist", np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, NAN, 0.0]))
    s = plant.step((U_HOVER,) * 4, (0.0, 0.0))
    assert s.crashed and plant.counters["state_nonfinite"] == 1 and _at_rest(s)
    assert s.q[0] == pytest.approx(0.5, abs=1e-3) and s.q[6] == pytest.approx(0.2, abs=1e-2)  # where the step began


def test_crash_limits_are_checked():
    for kwargs in ({"crash_impact_speed_mps": 0.0}, {"crash_impact_speed_mps": NAN}, {"crash_tilt_rad": 0.0},
                   {"crash_tilt_rad": 4.0}):
        with pytest.raises(ValueError, match="crash_"):
            PlantConfig(**kwargs)


# --- any state through the sensors and the codec ----------------------------------------------------------

def _extreme(rng, n):
    a = rng.normal(size=n) * 10.0 ** rng.uniform(-1, 12, size=n)
    mask = rng.random(n) < 0.2
    a[mask] = rng.choice(EXTREMES, size=int(mask.sum()))
    return a


def _extreme_state(rng, t_us):
    return PlantState(t_us, _extreme(rng, 8), _extreme(rng, 8), _extreme(rng, 8), _extreme(rng, 4),
                      _extreme(rng, 4), _extreme(rng, 2), _extreme(rng, 8), bool(rng.random() < 0.5), 0)


def test_a_state_within_the_limits_passes_unchanged():
    plant = Plant()
    for _ in range(30):
        s = plant.step((1.1 * U_HOVER,) * 4, (0.1, -0.1))
    assert sensors.bounded_state(s) == (s, 0)


def test_any_state_encodes_into_finite_frames_that_decode():
    """2000 random states, a fifth of their values NaN, inf or 1e300: bounded (counted), encoded,
    and both pymavlink and the autopilot's plant link decode every frame, finite."""
    rng = np.random.default_rng(13)
    mav = new_mavlink(1, COMP_SIM)
    parser = new_mavlink(255, 0)
    link = PlantLink("127.0.0.1", 1, 1)
    setups = (SensorSetup(), SensorSetup(noise=sensors.SensorNoise(), rng=np.random.default_rng(1),
                                         odometry_rng=np.random.default_rng(2)))
    clamped = 0
    for k in range(2000):
        state = _extreme_state(rng, (k + 1) * 10_000)
        bounded, n = sensors.bounded_state(state)
        clamped += n
        assert _finite(bounded.q) and _finite(bounded.dq) and _finite(bounded.ddq)
        frame = sensors.hil_frame_from_state(state)
        for v in (*frame.pos_ned, *frame.q_ned_frd, *frame.accel_frd, *frame.gyro_frd, *frame.mag_frd,
                  frame.baro.pressure_hpa, frame.baro.altitude_m):
            assert math.isfinite(v)
        arm = sensors.arm_state_from_state(state)
        assert codec.ArmState.decode(arm.encode()) == arm
        data = encode_step(mav, state, setups[k % 2], with_gps=k % 3 == 0)
        msgs = parser.parse_buffer(data)
        assert [m.get_type() for m in msgs][-1] == "HIL_SENSOR"
        steps = link.feed(data)
        assert len(steps) == 1 and steps[0].time_us == state.time_us
        odo = steps[0].odometry
        assert odo is not None and odo.time_us == state.time_us
        assert _finite(odo.position_ned) and _finite(odo.velocity_ned) and _finite(odo.rates_frd)
    assert clamped > 2000 and link.counters["rx_bad"] == 0 and link.counters["bad_odometry"] == 0


_CODEC = (codec.ArmState, codec.ArmTorque, codec.ArmSetpoint, codec.VehicleState, codec.ArmControl,
          codec.ArmControlAck)


def test_the_zenoh_codec_decodes_any_payload_or_raises_codec_error():
    """Random bytes, right lengths with the right header and random (NaN, inf, huge) doubles, and
    truncations of valid payloads: a message or CodecError, nothing else."""
    rng = np.random.default_rng(7)
    samples = [codec.ArmState(1, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6), codec.ArmTorque(2, 0.1, -0.1),
               codec.ArmSetpoint(3, NAN, 0.2), codec.VehicleState(4, (0.0,) * 6, (0.0,) * 6)]
    valid = [m.encode() for m in samples]
    decoded = refused = 0
    for k in range(6000):
        cls = _CODEC[k % len(_CODEC)]
        kind = k % 3
        if kind == 0:
            payload = rng.bytes(int(rng.integers(0, 700)))
        elif kind == 1:
            base = valid[k % len(valid)]
            payload = bytearray(base[:4]) + rng.bytes(len(base) - 4)
            if rng.random() < 0.5:  # doubles of NaN, inf, 1e300 in the fields
                n_d = (len(payload) - 12) // 8
                for i in range(n_d):
                    struct.pack_into("<d", payload, 12 + 8 * i, float(rng.choice(EXTREMES)))
            payload = bytes(payload)
        else:
            base = valid[k % len(valid)]
            payload = base[:int(rng.integers(0, len(base)))]
        try:
            cls.decode(payload)
            decoded += 1
        except codec.CodecError:
            refused += 1
    assert decoded > 0 and refused > 0 and decoded + refused == 6000


F32_EXTREMES = (0.0, 3.0e38, -3.0e38, math.inf, -math.inf, math.nan, 1e10, -1e10, 1.0, -1.0)


def _raw_step(mav, rng, t_us) -> bytes:
    """ODOMETRY, HIL_STATE_QUATERNION and HIL_SENSOR as a hostile plant could send them: any float32,
    any integer in the fields' ranges."""
    def f(n):
        return [float(rng.choice(F32_EXTREMES)) if rng.random() < 0.5 else float(rng.normal() * 1e3)
                for _ in range(n)]
    cov = [NAN] + [0.0] * 20
    i32 = lambda: int(rng.integers(-2**31, 2**31))  # noqa: E731
    i16 = lambda: int(rng.integers(-2**15, 2**15))  # noqa: E731
    out = mav.odometry_encode(t_us, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, *f(3), f(4), *f(6), cov, cov,
                              0, 6, 100).pack(mav)
    out += mav.hil_state_quaternion_encode(t_us, f(4), *f(3), i32(), i32(), i32(), i16(), i16(), i16(), 0, 0,
                                           i16(), i16(), i16()).pack(mav)
    out += mav.hil_sensor_encode(t_us, *f(13), 0x1FFF, 0).pack(mav)
    return out


@pytest.mark.parametrize("state_source", ["odometry", "hil_state"])
def test_the_autopilot_flies_on_through_frames_of_any_state(state_source):
    """An armed, flying autopilot fed 500 steps of extreme HIL frames through its MAVLink face
    (PlantLink.feed -> Autopilot.on_step), half of them from extreme plant states, half with any
    float32 in the fields (NaN, inf, 3e38): nothing raises, the motor commands stay in 0..1."""
    sim = Sim()
    sim.run(0.5)
    sim.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    sim.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN)
    sim.run(4.0)
    assert sim.vehicle.armed and sim.ned()[2] < -1.0
    ap = Autopilot(endpoints(0), AutopilotConfig(arm_alive_at_start=True), sim.params, zenoh=False,
                   vehicle=sim.vehicle, state_source=state_source)
    sent = []
    ap.plant.send_actuators = lambda t, motors, armed: sent.append((t, tuple(motors))) or True
    mav = new_mavlink(1, COMP_SIM)
    rng = np.random.default_rng(3)
    t0 = sim.t_us
    for k in range(500):
        t_us = t0 + (k + 1) * 10_000
        data = encode_step(mav, _extreme_state(rng, t_us), SensorSetup(), with_gps=k % 10 == 0) if k % 2 \
            else _raw_step(mav, rng, t_us)
        for step in ap.plant.feed(data):
            ap.on_step(step, time.monotonic())
    assert len(sent) == 500 and ap.counters["step_errors"] == 0
    assert all(0.0 <= m <= 1.0 for _, motors in sent for m in motors)
    assert ap.plant.counters["rx_bad"] == 0
    if state_source == "odometry":
        assert ap.plant.counters["bad_odometry"] > 0  # the hostile ones dropped
    est = ap.vehicle.intake.estimate
    assert _finite(est.pose) and _finite(est.rates)


# --- the failure detector --------------------------------------------------------------------------------

LIMITS = FailureLimits()
STILL = (0.0, 0.0, 0.0)


def test_failure_detector_attitude_beyond_the_limit_for_the_trigger_time():
    fd = FailureDetector()
    roll = math.radians(70.0)
    assert fd.update(0, 0.0, 0.0, STILL, LIMITS) is None
    for t in range(10_000, 300_000, 10_000):  # 0.29 s beyond: not yet
        assert fd.update(t, roll, 0.0, STILL, LIMITS) is None
    assert fd.update(300_000, 0.1, 0.0, STILL, LIMITS) is None  # back within: the timer starts over
    for t in range(310_000, 610_000, 10_000):
        assert fd.update(t, -roll, 0.0, STILL, LIMITS) is None
    why = fd.update(610_000, -roll, 0.0, STILL, LIMITS)
    assert why is not None and why.startswith("crash detected: roll 70 deg") and "FD_FAIL_R 60" in why
    fd.reset()
    pitch = math.radians(100.0)
    trips = [fd.update(t, 0.0, pitch, STILL, LIMITS) for t in range(0, 400_000, 10_000)]
    assert trips[29] is None and trips[30] is not None and "pitch 100 deg" in trips[30]


def test_failure_detector_impact_and_what_is_not_one():
    fd = FailureDetector()
    assert fd.update(0, 0.0, 0.0, (0.0, 0.0, 7.0), LIMITS) is None
    why = fd.update(10_000, 0.0, 0.0, STILL, LIMITS)  # 7 m/s down to rest within 10 ms
    assert why is not None and why.startswith("crash detected: impact, 7.0 m/s")
    fd.reset()
    assert fd.update(0, 0.0, 0.0, (0.0, 0.0, 0.7), LIMITS) is None
    assert fd.update(10_000, 0.0, 0.0, STILL, LIMITS) is None  # a landing
    assert fd.update(20_000, 0.0, 0.0, (0.0, 0.0, 5.0), LIMITS) is None
    assert fd.update(30_000, 0.0, 0.0, STILL, LIMITS) is None  # a hard touchdown the plant survives too
    assert fd.update(20_000, 0.0, 0.0, (5.0, 0.0, 0.0), FailureLimits(impact_speed_mps=10.0)) is None
    assert fd.update(200_000, 0.0, 0.0, STILL, LIMITS) is None  # samples 180 ms apart: not compared


def test_failure_detector_checks_off_at_zero_and_limits_from_the_parameters():
    off = FailureLimits(roll_rad=0.0, pitch_rad=0.0, impact_speed_mps=0.0)
    fd = FailureDetector()
    for t in range(0, 2_000_000, 10_000):
        assert fd.update(t, 3.0, 1.5, (0.0, 0.0, 50.0 * (t // 10_000 % 2)), off) is None
    params = ParamStore()
    assert FailureLimits.from_params(params) == FailureLimits()
    assert params.set("FD_FAIL_R", 90.0)[0] and params.set("FD_FAIL_P_TTRI", 1.0)[0]
    lim = FailureLimits.from_params(params)
    assert lim.roll_rad == pytest.approx(math.pi / 2) and lim.pitch_time_us == 1_000_000


def test_the_commander_s_failure_limits_follow_every_parameter_change():
    """The limits are built once and again after any change: a set, and a set_many (no listeners)."""
    sim = Sim()
    cmd = sim.vehicle.commander
    first = cmd.failure_limits
    assert first == FailureLimits.from_params(sim.params) and cmd.failure_limits is first
    assert sim.params.set("FD_FAIL_R", 30.0)[0]
    assert cmd.failure_limits.roll_rad == pytest.approx(math.radians(30.0))
    sim.params.set_many({"UAM_FD_IMP_SPD": 9.0})
    assert cmd.failure_limits == FailureLimits.from_params(sim.params) and cmd.failure_limits.impact_speed_mps == 9.0


# --- the flight logic: a flip is detected, a forced disarm is not a detection -----------------------------

def _hovering_sim() -> Sim:
    sim = Sim()
    sim.run(0.5)
    assert sim.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0).result == M.MAV_RESULT_ACCEPTED
    sim.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN)
    sim.run(8.0)
    assert sim.vehicle.armed and abs(sim.ned()[2] + 2.5) < 0.1
    return sim


def _critical(sim) -> list[str]:
    return [e.text for e in sim.events if isinstance(e, StatusText) and e.severity == SEV_CRITICAL]


def test_a_flip_is_detected_the_vehicle_disarms_and_the_plant_goes_on():
    """Attitude gains near their lower bound and a reposition flip the vehicle: "crash detected", critical,
    a disarm in the air; the plant comes to rest on the ground and keeps stepping. The trigger times
    are short: the plant's Euler angles end a pitch flip at 90 deg (a crash), ~0.1 s after 60 deg."""
    sim = _hovering_sim()
    for name in ("ATT_ISMC_K1", "ATT_ISMC_K2", "ATT_ISMC_W"):
        assert sim.params.set(name, 0.001)[0]
    for name in ("FD_FAIL_R_TTRI", "FD_FAIL_P_TTRI"):
        assert sim.params.set(name, 0.05)[0]
    sim.command(M.MAV_CMD_DO_REPOSITION, -1, 1, 0, NAN, 47.3977 + 0.0002, 8.5456, 490.0)
    assert sim.run(5.0, until=lambda s: not s.vehicle.armed), "the flipped vehicle did not disarm"
    texts = _critical(sim)
    assert len(texts) == 1 and texts[0].startswith("crash detected")
    assert sim.vehicle.commander.counters["crashes_detected"] == 1
    assert any(e.text == "disarmed (crash detected)" for e in sim.events if isinstance(e, StatusText))
    t = sim.t_us
    sim.run(5.0)
    s = sim.state
    assert s.time_us == t + 5_000_000 and _base_at_rest(s) and not s.crashed
    assert sim.plant.counters["crashes"] <= 1 and not sim.vehicle.armed


def test_a_forced_disarm_at_2_5_m_crashes_the_plant_and_is_no_detection():
    sim = _hovering_sim()
    assert sim.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0).result == M.MAV_RESULT_ACCEPTED
    sim.run(3.0)
    assert sim.plant.counters["crashes"] == 1 and _at_rest(sim.state) and not sim.state.crashed
    assert _critical(sim) == [] and sim.vehicle.commander.counters["crashes_detected"] == 0
    assert not sim.vehicle.armed


def test_a_flight_is_no_crash():
    sim = _hovering_sim()
    sim.command(M.MAV_CMD_NAV_LAND, 0, 0, 0, NAN, NAN, NAN, NAN)
    assert sim.run(30.0, until=lambda s: not s.vehicle.armed)
    assert sim.plant.counters["crashes"] == 0 and sim.vehicle.commander.counters["crashes_detected"] == 0
    assert _critical(sim) == []


# --- the loops count an unexpected exception and go on ------------------------------------------------------

class _Link:
    """A SimLink stand-in: connected; ``send`` records, or raises when ``fail``."""

    def __init__(self, fail=False):
        self.mav = new_mavlink(1, COMP_SIM)
        self.connected = True
        self.counters = {}
        self.fail = fail
        self.sent = []

    def send(self, data):
        if self.fail:
            raise RuntimeError("send failed (test)")
        self.sent.append(data)


def test_the_plant_process_bounds_what_it_publishes_and_survives_a_failing_publish():
    rng = np.random.default_rng(5)
    ok = SimServer(SimConfig(), endpoints(0, sim_port=0), Plant(), link=_Link())
    ok._publish(_extreme_state(rng, 10_000))
    assert ok.counters["sensor_values_clamped"] > 0 and ok.counters["publish_errors"] == 0
    assert new_mavlink(255, 0).parse_buffer(ok.link.sent[0])[-1].get_type() == "HIL_SENSOR"
    bad = SimServer(SimConfig(), endpoints(0, sim_port=0), Plant(), link=_Link(fail=True))
    for _ in range(3):
        bad._publish(Plant().state)
    assert bad.counters["publish_errors"] == 3


def test_the_autopilot_loop_counts_a_failing_input_and_goes_on(monkeypatch):
    ap = Autopilot(endpoints(0), AutopilotConfig(), ParamStore(), zenoh=False)

    def boom(*_args):
        raise RuntimeError("handler failed (test)")

    ap._guarded(boom, object(), 0.0)
    ap._guarded(boom, object(), 0.0)
    assert ap.counters["input_errors"] == 2
    assert "autopilot.input_errors" in ap.report_bad_input()


def test_the_arm_worker_counts_a_failing_answer_and_goes_on():
    from arm_controller.config import ArmConfig
    from arm_controller.inputs import InputPolicy
    from arm_controller.law import LawInForce
    from arm_controller.node import COUNTERS
    from arm_controller.worker import Answerer

    class Law:
        def update(self, t_us, arm, vs, sp):
            return 0.0, 0.0

    published = []

    def publish(torque, acks):
        published.append(torque.time_us)
        if len(published) == 1:
            raise RuntimeError("publish failed (test)")

    counters = {name: 0 for name in COUNTERS}
    policy = InputPolicy(ArmConfig(), counters)
    node = Answerer(policy, LawInForce(Law(), None), publish, counters)
    node.start()
    try:
        node.call_soon(lambda: 1 / 0)
        for k in range(3):  # deferred past their deadline: the worker answers them
            with node.cond:
                node._defer(codec.ArmState(k * 10_000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), time.monotonic())
        deadline = time.monotonic() + 5.0
        while len(published) < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        node.stop()
    assert published == [0, 10_000, 20_000] and counters["worker_errors"] == 2
