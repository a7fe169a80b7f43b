"""Unit tests of the autopilot's MAVLink face without sockets: plant-stream decoding, parameter
encoding, STATUSTEXT chunks, stream schedules, the mission protocol's state machine and the command
handler's ACK rules (``autopilot.plant_link``, ``param_protocol``, ``telemetry``, ``mission_protocol``,
``command_handler``)."""

from __future__ import annotations

import math
import struct
from types import SimpleNamespace

import numpy as np
import pytest

from autopilot import telemetry as tm
from autopilot.command_handler import CommandHandler
from autopilot.mission import MissionItem
from autopilot.mission_protocol import ITEM_TIMEOUT_WALL_S, MAX_RETRIES, MissionProtocol, item_from_msg
from autopilot.param_protocol import ParamProtocol
from uam_sitl.contracts.mav import decode_param_value as decode_value, encode_param_value as encode_value
from autopilot.params import ParamStore
from autopilot.plant_link import PlantLink
from autopilot.requests import TakeoffRequest
from uam_sitl.contracts.mav import mavlink as M
from uam_sitl.contracts.mav import new_mavlink
from uam_sitl.sim.sim_link import odometry_from_message


# --- plant stream -------------------------------------------------------------------------------------
def _odometry_frame(mav, t, q, v, child=M.MAV_FRAME_BODY_FRD):
    return M.MAVLink_odometry_message(t, M.MAV_FRAME_LOCAL_NED, child, 1.25, -0.5, -2.0, list(q), *v, 0.1, -0.2, 0.3,
                                      [math.nan] + [0.0] * 20, [math.nan] + [0.0] * 20, 0, 0, 100).pack(mav)


@pytest.mark.parametrize("child", [M.MAV_FRAME_BODY_FRD, M.MAV_FRAME_LOCAL_NED])
def test_odometry_fast_path_matches_sim_link_decoder(child):
    rng = np.random.default_rng(7)
    mav = new_mavlink(1, 51)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    frame = _odometry_frame(mav, 123_000, q, (0.4, -0.7, 0.2), child)
    link = PlantLink("127.0.0.1", 1, 1)
    assert link.feed(frame) == []  # no HIL_SENSOR: no step, but the ODOMETRY is taken
    fast = link.odometry
    ref = odometry_from_message(new_mavlink(1, 1).parse_buffer(frame)[0])
    assert fast.time_us == ref.time_us == 123_000
    for a, b in ((fast.position_ned, ref.position_ned), (fast.q_ned_frd, ref.q_ned_frd),
                 (fast.velocity_ned, ref.velocity_ned), (fast.rates_frd, ref.rates_frd)):
        np.testing.assert_allclose(a, b, atol=2e-7)


def test_plant_stream_survives_garbage_bad_crc_and_split_reads():
    mav = new_mavlink(1, 51)
    odo = _odometry_frame(mav, 10_000, (1, 0, 0, 0), (0, 0, 0))
    sensor = M.MAVLink_hil_sensor_message(10_000, 0, 0, -9.8, 0, 0, 0, 0.2, 0, 0.4, 1000, 0, 488, 20, 0x1FFF, 0).pack(mav)
    bad = bytearray(M.MAVLink_hil_sensor_message(5_000, *([0.0] * 13), 0, 0).pack(mav))
    bad[-1] ^= 0x55
    stream = b"\x00\xfd\x07junk" + bytes(bad) + odo + sensor
    link = PlantLink("127.0.0.1", 1, 1)
    steps = []
    for i in range(0, len(stream), 7):  # arrives in 7-byte pieces
        steps += link.feed(stream[i:i + 7])
    assert [s.time_us for s in steps] == [10_000], "exactly the one good HIL_SENSOR"
    assert steps[0].odometry is not None and steps[0].odometry.time_us == 10_000
    assert steps[0].hil_sensor.get().zacc == pytest.approx(-9.8)
    assert link.counters["rx_bad"] >= 2 and link.counters["sensor_steps"] == 1


def test_nonfinite_odometry_is_dropped_and_counted():
    mav = new_mavlink(1, 51)
    frame = M.MAVLink_odometry_message(1, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_NED, math.nan, 0, 0, [1, 0, 0, 0],
                                       0, 0, 0, 0, 0, 0, [0.0] * 21, [0.0] * 21, 0, 0, 0).pack(mav)
    link = PlantLink("127.0.0.1", 1, 1)
    link.feed(frame)
    assert link.odometry is None and link.counters["bad_odometry"] == 1


def test_actuator_message_lockstep_flag_and_clamping():
    link = PlantLink("127.0.0.1", 1, 1)
    m = link.actuator_message(42, (0.5, 1.5, -1.0, math.nan), armed=True)
    assert m.time_usec == 42 and m.flags & 1
    assert m.controls[:4] == [0.5, 1.0, 0.0, 0.0] and m.mode & M.MAV_MODE_FLAG_SAFETY_ARMED


class _Socket:
    """Takes every byte sent (a plant that reads)."""

    def __init__(self) -> None:
        self.data = b""

    def send(self, data) -> int:
        self.data += bytes(data)
        return len(data)


def test_actuator_frames_are_the_bytes_pymavlink_packs():
    """send_actuators packs HIL_ACTUATOR_CONTROLS without the message object: the same frame as
    pymavlink's pack of actuator_message, sequence numbers included (zeros: the truncated payload)."""
    rng = np.random.default_rng(11)
    link = PlantLink("127.0.0.1", 1, 1)
    link._sock = _Socket()
    reference = new_mavlink(1, 1)
    cases = [((0.0,) * 4, False), ((0.0,) * 4, True), ((0.5, 1.5, -1.0, math.nan), True)]
    cases += [(tuple(rng.uniform(-0.2, 1.2, 4)), bool(rng.integers(2))) for _ in range(300)]
    want = b""
    for k, (motors, armed) in enumerate(cases):
        t_us = 10_000 * k + int(rng.integers(0, 2**40))
        assert link.send_actuators(t_us, motors, armed)
        reference.seq = k % 256
        want += link.actuator_message(t_us, motors if armed else (0.0,) * 4, armed).pack(reference)
    assert link._sock.data == want


# --- parameters -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("value", [0, 1, 2, 254, -1, 123456])
def test_int32_bytewise_roundtrip(value):
    raw = encode_value(value, M.MAV_PARAM_TYPE_INT32)
    assert struct.pack("<f", raw) == struct.pack("<i", value)
    assert decode_value(raw, M.MAV_PARAM_TYPE_INT32) == value


def _param_proto():
    sent, texts = [], []
    proto = ParamProtocol(ParamStore(), lambda reply, msg: sent.append(msg), lambda sev, t: texts.append(t))
    return proto, sent, texts


def _reply(msg):
    return SimpleNamespace(msg=msg, addr=("127.0.0.1", 1), link=SimpleNamespace(name="api"))


def test_param_list_is_paced_and_complete():
    proto, sent, _ = _param_proto()
    proto.handle(M.MAVLink_param_request_list_message(1, 1), _reply(None))
    wall = 0.0
    while proto.busy:
        proto.poll(wall)
        wall += 0.01
    assert sorted(m.param_index for m in sent) == list(range(proto.store.count))


def test_param_set_refused_answers_old_value_and_text():
    proto, sent, texts = _param_proto()
    old = proto.store.get("ISMC_K1")
    proto.handle(M.MAVLink_param_set_message(1, 1, b"ISMC_K1", -5.0, M.MAV_PARAM_TYPE_REAL32), _reply(None))
    assert len(sent) == 1 and sent[0].param_value == pytest.approx(old)
    assert texts and "ISMC_K1" in texts[0]


# --- telemetry --------------------------------------------------------------------------------------------
def test_statustext_chunks():
    one = tm.statustext_messages(M.MAV_SEVERITY_INFO, "short", 7)
    assert len(one) == 1 and one[0].id == 0
    long = tm.statustext_messages(M.MAV_SEVERITY_INFO, "x" * 100, 7)
    assert [m.chunk_seq for m in long] == [0, 1, 2] and {m.id for m in long} == {7}
    assert long[-1].text in (b"", "")


def test_stream_schedule_on_sim_time():
    s = tm.LinkStreams()
    s.set_interval(M.MAVLINK_MSG_ID_ATTITUDE, 30_000)
    sent = [t for t in range(0, 300_000, 10_000) if M.MAVLINK_MSG_ID_ATTITUDE in s.due(t)]
    assert sent == list(range(0, 300_000, 30_000))
    s.set_interval(M.MAVLINK_MSG_ID_ATTITUDE, None)
    assert all(M.MAVLINK_MSG_ID_ATTITUDE not in s.due(t) for t in range(300_000, 400_000, 10_000))


def test_timesync_reply_only_for_requests():
    assert tm.timesync_reply(SimpleNamespace(tc1=0, ts1=5), 2_000).tc1 == 2_000_000
    assert tm.timesync_reply(SimpleNamespace(tc1=9, ts1=5), 2_000) is None


# --- missions ---------------------------------------------------------------------------------------------
class _Store:
    def __init__(self):
        self.items: list = []

    def replace(self, items, t_us=0):
        self.items = list(items)
        return M.MAV_MISSION_ACCEPTED

    def clear(self, t_us=0):
        self.items = []

    def set_current(self, seq, t_us=0):
        return 0 <= seq < len(self.items)


def _mission_proto():
    sent = []
    proto = MissionProtocol(_Store(), lambda reply, msg: sent.append(msg), lambda msg: sent.append(msg),
                            lambda sev, t: None, lambda: None)
    return proto, sent


def _from(msg, sysid=255):
    mav = new_mavlink(sysid, 190)
    return _reply(mav.parse_buffer(msg.pack(mav))[0])


def _item(seq):
    return M.MAVLink_mission_item_int_message(1, 1, seq, M.MAV_FRAME_LOCAL_NED, M.MAV_CMD_NAV_WAYPOINT, 0, 1,
                                              0, 0, 0, 0, seq * 10_000, 0, -1.0, 0)


def test_mission_upload_requests_each_item_then_acks():
    proto, sent = _mission_proto()
    proto.handle(_from(M.MAVLink_mission_count_message(1, 1, 2, 0)), 0.0)
    proto.handle(_from(_item(0)), 0.01)
    proto.handle(_from(_item(1)), 0.02)
    kinds = [(m.get_type(), getattr(m, "seq", getattr(m, "type", None))) for m in sent]
    assert kinds == [("MISSION_REQUEST_INT", 0), ("MISSION_REQUEST_INT", 1), ("MISSION_ACK", M.MAV_MISSION_ACCEPTED)]
    assert [i.seq for i in proto.store.items] == [0, 1]


def test_mission_second_upload_from_other_partner_denied_and_timeout():
    proto, sent = _mission_proto()
    proto.handle(_from(M.MAVLink_mission_count_message(1, 1, 2, 0)), 0.0)
    proto.handle(_from(M.MAVLink_mission_count_message(1, 1, 3, 0), sysid=200), 0.01)
    assert sent[-1].get_type() == "MISSION_ACK" and sent[-1].type == M.MAV_MISSION_DENIED
    wall = 0.0
    for _ in range(MAX_RETRIES + 1):
        wall += ITEM_TIMEOUT_WALL_S + 0.01
        proto.poll(wall)
    reqs = [m for m in sent if m.get_type() == "MISSION_REQUEST_INT"]
    assert len(reqs) == 1 + MAX_RETRIES
    assert sent[-1].get_type() == "MISSION_ACK" and sent[-1].type == M.MAV_MISSION_OPERATION_CANCELLED
    assert not proto.upload_in_progress


def test_float_mission_item_converted_to_int_representation():
    it = item_from_msg(M.MAVLink_mission_item_message(1, 1, 0, M.MAV_FRAME_LOCAL_NED, 16, 0, 1, 0, 0, 0, 0,
                                                      1.5, -2.0, -1.0, 0))
    assert (it.x, it.y) == (15_000, -20_000)
    g = item_from_msg(M.MAVLink_mission_item_message(1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, 16, 0, 1, 0, 0, 0, 0,
                                                     47.3977420, 8.5455940, 2.0, 0))
    assert (g.x, g.y) == (473977420, 85455940)
    assert isinstance(it, MissionItem)


# --- commands -----------------------------------------------------------------------------------------------
class _Vehicle:
    """Records the MAV_CMD of each request it is handed (22: a decoded takeoff) and denies takeoffs."""

    def __init__(self):
        self.calls = []

    def request(self, request, time_us):
        takeoff = isinstance(request, TakeoffRequest)
        self.calls.append(22 if takeoff else request)
        return SimpleNamespace(result=M.MAV_RESULT_DENIED if takeoff else M.MAV_RESULT_UNSUPPORTED, text=None)


def _handler():
    sent = []
    v = _Vehicle()
    h = CommandHandler(v, tm.Telemetry(1), lambda: None, lambda: 0, lambda reply, msg: sent.append(msg),
                       lambda sev, t: None, 1)
    return h, v, sent


def test_one_ack_per_command_and_retries_not_rerun():
    h, v, sent = _handler()
    for conf in range(3):
        h.handle(_from(M.MAVLink_command_long_message(1, 1, 22, conf, *([math.nan] * 7))), 1.0 + conf * 0.5)
    assert [m.result for m in sent] == [M.MAV_RESULT_DENIED] * 3
    assert v.calls == [22], "a retry (confirmation > 0) is answered from memory, not run again"
    h.handle(_from(M.MAVLink_command_long_message(1, 1, 22, 0, *([math.nan] * 7))), 2.0)
    assert v.calls == [22, 22], "a new command (confirmation 0) runs"
    h.handle(_from(M.MAVLink_command_long_message(9, 1, 22, 0, 0, 0, 0, 0, 0, 0, 0)), 3.0)
    assert len(sent) == 4, "a command for another system gets no ACK"
    assert all(m.target_system == 255 and m.target_component == 190 for m in sent)


def test_repeated_sensor_time_is_answered_but_marked():
    mav = new_mavlink(1, 51)
    link = PlantLink("127.0.0.1", 1, 1)
    data = b"".join(M.MAVLink_hil_sensor_message(t, *([0.0] * 13), 0, 0).pack(mav)
                    for t in (10_000, 20_000, 20_000, 15_000, 30_000))
    steps = link.feed(data)
    assert [(s.time_us, s.advances) for s in steps] == [(10_000, True), (20_000, True), (20_000, False),
                                                         (15_000, False), (30_000, True)]
    assert link.counters["sensor_time_not_increasing"] == 2
