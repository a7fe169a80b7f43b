"""The plant's step frames (uam_sitl.sim.sim_link.encode_step) are byte for byte the frames pymavlink's
encoders pack from the same sensor values, sequence numbers and packet counts included."""

import numpy as np
import pytest

from uam_sitl.contracts.mav import COMP_SIM, mavlink, new_mavlink
from uam_sitl.plant import sensors
from uam_sitl.plant.state import PlantState
from uam_sitl.sim import sim_link
from uam_sitl.sim.sim_link import HIL_SENSOR_FIELDS, SensorSetup, encode_step


def _pymavlink_step(mav, state, setup, with_gps):
    """One step's frames through pymavlink's encoders and ``MAVLink.send``'s counting: the reference."""
    f, (p, q, v, w) = sim_link.step_values(state, setup, with_gps=with_gps)
    t = state.time_us
    q = list(q)
    cov = [float("nan")] + [0.0] * 20
    msgs = [mav.odometry_encode(t, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, p[0], p[1], p[2], q,
                                v[0], v[1], v[2], w[0], w[1], w[2], cov, cov, 0, 6, 100),
            mav.hil_state_quaternion_encode(t, q, w[0], w[1], w[2], f.lat_e7, f.lon_e7, f.alt_mm, *f.vel_ned_cms,
                                            0, 0, *f.accel_frd_mg)]
    fix = f.gps
    if fix is not None:
        msgs.append(mav.hil_gps_encode(t, fix.fix_type, fix.lat_e7, fix.lon_e7, fix.alt_mm, fix.eph, fix.epv,
                                       fix.vel_cms, fix.vn_cms, fix.ve_cms, fix.vd_cms, fix.cog_cdeg, fix.satellites,
                                       0, 0))
    acc, gyro, mag, baro = f.accel_frd, f.gyro_frd, f.mag_frd, f.baro
    msgs.append(mav.hil_sensor_encode(t, *acc, *gyro, *mag, baro.pressure_hpa, 0.0, baro.altitude_m,
                                      baro.temperature_c, HIL_SENSOR_FIELDS, 0))
    out = b""
    for m in msgs:
        buf = m.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(buf)
        out += buf
    return out


def _state(rng, t_us, scale):
    """A random state; ``scale`` large: far out of the sensors' range (bounded before encoding)."""
    v = lambda n: rng.uniform(-scale, scale, n)  # noqa: E731
    q = v(8)
    if rng.random() < 0.2:
        q[rng.integers(8)] = rng.choice([np.nan, np.inf, -1e300])
    return PlantState(t_us, q, v(8), v(8), v(4), v(4), v(2), v(8), bool(rng.random() < 0.5))


def _setups(seed):
    return (SensorSetup(), SensorSetup(noise=sensors.SensorNoise(), rng=np.random.default_rng(seed)),
            SensorSetup(noise=sensors.SensorNoise(), rng=np.random.default_rng(seed),
                        odometry_rng=np.random.default_rng([seed, 1])))


@pytest.mark.parametrize("kind", range(3))  # exact, noisy sensors, noisy sensors and odometry
def test_encode_step_packs_the_bytes_of_pymavlinks_encoders(kind):
    rng = np.random.default_rng(kind)
    ours, ref = new_mavlink(3, COMP_SIM), new_mavlink(3, COMP_SIM)
    setup_ours, setup_ref = _setups(11)[kind], _setups(11)[kind]  # same seeds: the same draws on both sides
    for k in range(300):  # over 256 frames: the sequence number wraps
        state = _state(rng, (k + 1) * 10_000, 5.0 if k % 3 else 1e7)
        with_gps = k % 4 == 0
        got = encode_step(ours, state, setup_ours, with_gps=with_gps)
        assert got == _pymavlink_step(ref, state, setup_ref, with_gps), f"step {k}"
        assert (ours.seq, ours.total_packets_sent, ours.total_bytes_sent) == \
            (ref.seq, ref.total_packets_sent, ref.total_bytes_sent)


def test_encode_step_of_a_bounded_state_is_the_same():
    rng = np.random.default_rng(5)
    for k in range(50):
        state = _state(rng, (k + 1) * 10_000, 1e7)
        bounded, _ = sensors.bounded_state(state)
        assert encode_step(new_mavlink(1, COMP_SIM), bounded, SensorSetup(), with_gps=True, bounded=True) == \
            encode_step(new_mavlink(1, COMP_SIM), state, SensorSetup(), with_gps=True)


def test_the_frame_plans_follow_pymavlinks_wire_order():
    with pytest.raises(RuntimeError, match="wire order"):
        sim_link._frame(mavlink.MAVLink_hil_sensor_message, ("time_usec", "xacc"))


# --- the autopilot's replies: decoded directly, or by pymavlink's parser, the same commands ----------

def _reply_stream(rng, n):
    """Bytes of ``n`` random pieces: actuator replies (some non-finite or out of range), heartbeats,
    a signed-looking frame, garbage."""
    mav = new_mavlink(1, 1)
    out = b""
    for k in range(n):
        r = rng.random()
        if r < 0.6:
            controls = list(rng.uniform(-0.5, 1.5, 4)) + [0.0] * 12
            if rng.random() < 0.1:
                controls[1] = float("nan")
            if rng.random() < 0.3:
                controls[4] = 0.25  # a longer payload (fewer trailing zeros cut)
            out += mav.hil_actuator_controls_encode(k * 10_000, controls, int(rng.integers(0, 3)), 1).pack(mav)
        elif r < 0.75:
            out += mav.heartbeat_encode(6, 12, 0, 0, 4).pack(mav)
        elif r < 0.85:
            frame = bytearray(mav.hil_actuator_controls_encode(k, [0.5] * 16, 0, 1).pack(mav))
            frame[-1] ^= 0xFF  # bad CRC
            out += bytes(frame)
        else:
            out += bytes(rng.integers(0, 256, int(rng.integers(1, 30)), dtype=np.uint8))
    return out


def _decoded(data, cuts):
    link = sim_link.SimLink("127.0.0.1", 0, 1)
    link._parser = new_mavlink(1, COMP_SIM)
    got = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        got += link._decode(data[a:b])
    return got, link.counters


@pytest.mark.parametrize("seed", range(6))
def test_replies_decode_as_through_pymavlinks_parser(seed, monkeypatch):
    rng = np.random.default_rng(seed)
    data = _reply_stream(rng, 200)
    cuts = [0] + sorted(int(c) for c in rng.integers(0, len(data), 40)) + [len(data)]
    if seed % 2:
        cuts = [0, len(data)]  # one recv of everything
    fast, fast_counters = _decoded(data, cuts)
    monkeypatch.setattr(sim_link, "leading_actuator_frames", lambda data: ([], 0))  # pymavlink only
    slow, slow_counters = _decoded(data, cuts)
    assert len(fast) > 50
    assert [repr(c) for c in fast] == [repr(c) for c in slow]  # repr: NaN-free, the same values and kinds
    assert fast_counters == slow_counters


def test_a_reply_frame_is_taken_whole_or_not_at_all():
    mav = new_mavlink(1, 1)
    frame = mav.hil_actuator_controls_encode(7, [0.5, 0.25, 0.0, 1.0] + [0.0] * 12, 0, 1).pack(mav)
    assert sim_link.leading_actuator_frames(frame * 2) == ([(7, (0.5, 0.25, 0.0, 1.0), 1)] * 2, 2 * len(frame))
    assert sim_link.leading_actuator_frames(frame[:-1]) == ([], 0)
    assert sim_link.leading_actuator_frames(frame + frame[:5]) == ([(7, (0.5, 0.25, 0.0, 1.0), 1)], len(frame))
