"""The ground station's MAVLink client against a scripted fake vehicle on loopback UDP (a thread):
heartbeat filtering, bad bytes counted, PX4 byte-wise integer parameters, refused sets, command
retries and refusals, the INT mission upload, bounded waits, and a .tlog that pymavlink reads back."""

import math
import socket
import threading

import pytest

from ground_station.config import GcsConfig
from ground_station.link import LinkError, LinkTimeout, VehicleLink
from uam_sitl.contracts.mav import decode_param_value, encode_param_value
from ground_station.paper import JointLimits, build_mission, mission_messages
from uam_sitl.contracts.mav import mavlink, mavutil, new_mavlink
from uam_sitl.scenario.sequence import paper_targets

pytestmark = pytest.mark.timeout(30)
M = mavlink
FAST = GcsConfig(heartbeat_timeout_s=2.0, health_timeout_s=1.0, command_ack_timeout_s=0.2, retries=3,
                 mode_timeout_s=1.0)


class FakeVehicle:
    """System 1 component 1: answers parameters, commands and the mission protocol as scripted."""

    def __init__(self, gcs_port: int, sysid: int = 1):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.gcs = ("127.0.0.1", gcs_port)
        self.mav = new_mavlink(sysid, 1)
        self.params = {"UAM_CTRL": (0, M.MAV_PARAM_TYPE_INT32), "ARM_Q1_MIN": (-1.5, M.MAV_PARAM_TYPE_REAL32)}
        self.readonly = {"MAV_SYS_ID"}
        self.drop_commands: dict[int, int] = {}  # command -> number of tries to ignore
        self.results: dict[int, int] = {}  # command -> MAV_RESULT (default ACCEPTED)
        self.commands: list = []
        self.mission_items: dict[int, object] = {}
        self.mission_result = M.MAV_MISSION_ACCEPTED
        self.mission_count = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(5)
        self.sock.close()

    def send(self, msg, mav=None):
        self.sock.sendto(msg.pack(mav or self.mav), self.gcs)

    def heartbeat(self, base_mode=M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode=0, mav=None):
        self.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base_mode, custom_mode,
                                              M.MAV_STATE_STANDBY, 3), mav)

    def _param_value(self, name):
        value, ptype = self.params[name]
        return M.MAVLink_param_value_message(name.encode(), encode_param_value(value, ptype), ptype,
                                             len(self.params), 65535)

    def _run(self):
        parser = new_mavlink(255, 190)
        while not self._stop.is_set():
            try:
                data, _ = self.sock.recvfrom(65535)
            except (socket.timeout, OSError):
                continue
            for msg in parser.parse_buffer(data) or []:
                self._handle(msg)

    def _handle(self, msg):
        kind = msg.get_type()
        if kind == "PARAM_SET":
            if msg.param_id in self.params and msg.param_id not in self.readonly:
                self.params[msg.param_id] = (decode_param_value(msg.param_value, msg.param_type), msg.param_type)
            self.send(self._param_value(msg.param_id if msg.param_id in self.params else "UAM_CTRL"))
        elif kind == "PARAM_REQUEST_READ":
            if msg.param_id in self.params:
                self.send(self._param_value(msg.param_id))
        elif kind == "COMMAND_LONG":
            self.commands.append((msg.command, msg.confirmation, msg.param1))
            if self.drop_commands.get(msg.command, 0) > 0:
                self.drop_commands[msg.command] -= 1
                return
            self.send(M.MAVLink_command_ack_message(msg.command, self.results.get(msg.command, M.MAV_RESULT_ACCEPTED)))
        elif kind == "MISSION_COUNT":
            self.mission_count = msg.count
            self.send(M.MAVLink_mission_request_int_message(255, 190, 0, M.MAV_MISSION_TYPE_MISSION))
        elif kind == "MISSION_ITEM_INT":
            self.mission_items[msg.seq] = msg
            if self.mission_result != M.MAV_MISSION_ACCEPTED or msg.seq + 1 == self.mission_count:
                self.send(M.MAVLink_mission_ack_message(255, 190, self.mission_result, M.MAV_MISSION_TYPE_MISSION))
            else:
                self.send(M.MAVLink_mission_request_int_message(255, 190, msg.seq + 1, M.MAV_MISSION_TYPE_MISSION))


@pytest.fixture
def pair(tmp_path):
    link = VehicleLink("127.0.0.1", 0, 1, FAST, tlog_path=tmp_path / "t.tlog")
    link.open()
    port = link._sock.getsockname()[1]
    with FakeVehicle(port) as fake:
        yield link, fake
    link.close()


def connected(pair):
    link, fake = pair
    other_comp = new_mavlink(1, 51)
    other_sys = new_mavlink(7, 1)
    fake.heartbeat(mav=other_sys)        # another vehicle: ignored, counted
    fake.sock.sendto(b"\xfd\x09garbage-bytes", fake.gcs)  # garbled: dropped, counted
    fake.heartbeat(mav=other_comp)       # the plant component, not the autopilot
    fake.heartbeat()
    hb = link.wait_heartbeat()
    assert hb.get_srcComponent() == 1 and hb.get_srcSystem() == 1
    return link, fake


def test_heartbeat_from_component_1_others_counted(pair):
    link, _fake = connected(pair)
    assert link.counters["other_system"] >= 1
    assert link.counters["bad_data"] >= 1


def test_integer_parameter_is_encoded_bytewise_and_checked(pair):
    link, fake = connected(pair)
    assert link.set_param("UAM_CTRL", 2, M.MAV_PARAM_TYPE_INT32) == 2
    assert fake.params["UAM_CTRL"] == (2, M.MAV_PARAM_TYPE_INT32)
    assert encode_param_value(2, M.MAV_PARAM_TYPE_INT32) != 2.0  # the int32 bits, not the float 2.0
    assert link.read_param("ARM_Q1_MIN") == pytest.approx(-1.5)


def test_refused_parameter_set_is_an_error(pair):
    link, fake = connected(pair)
    fake.params["MAV_SYS_ID"] = (1, M.MAV_PARAM_TYPE_INT32)
    fake.readonly.add("MAV_SYS_ID")
    with pytest.raises(LinkError, match="refused"):
        link.set_param("MAV_SYS_ID", 5, M.MAV_PARAM_TYPE_INT32)


def test_unknown_parameter_times_out_with_its_name(pair):
    link, _fake = connected(pair)
    with pytest.raises(LinkTimeout, match="PARAM_VALUE NOPE"):
        link.read_param("NOPE")


def test_command_is_retried_until_acknowledged(pair):
    link, fake = connected(pair)
    fake.drop_commands[M.MAV_CMD_COMPONENT_ARM_DISARM] = 2
    link.arm(True)
    tries = [c for c in fake.commands if c[0] == M.MAV_CMD_COMPONENT_ARM_DISARM]
    assert [c[1] for c in tries] == [0, 1, 2]  # confirmation counts the retries
    assert link.counters["retries"] == 2


def test_command_refused_or_never_acknowledged(pair):
    link, fake = connected(pair)
    fake.results[M.MAV_CMD_NAV_LAND] = M.MAV_RESULT_DENIED
    with pytest.raises(LinkError, match="NAV_LAND refused: MAV_RESULT_DENIED"):
        link.command(M.MAV_CMD_NAV_LAND, name="NAV_LAND")
    fake.drop_commands[M.MAV_CMD_NAV_LAND] = 99
    with pytest.raises(LinkTimeout, match="no COMMAND_ACK of NAV_LAND after 3 tries"):
        link.command(M.MAV_CMD_NAV_LAND, name="NAV_LAND")


def test_mission_upload_with_the_int_protocol(pair):
    link, fake = connected(pair)
    limits = JointLimits(-math.pi / 2, math.pi / 2, -math.pi / 2, math.pi / 2)
    msgs = mission_messages(build_mission(paper_targets(), limits, acceptance_radius_m=100.0), 1)
    link.upload_mission(msgs)
    assert sorted(fake.mission_items) == list(range(len(msgs)))
    assert [fake.mission_items[i].command for i in range(len(msgs))] == [m.command for m in msgs]
    assert fake.mission_items[2].y == 10_000 and fake.mission_items[2].frame == M.MAV_FRAME_LOCAL_NED


def test_refused_mission_is_an_error(pair):
    link, fake = connected(pair)
    fake.mission_result = M.MAV_MISSION_NO_SPACE
    limits = JointLimits(-2, 2, -2, 2)
    with pytest.raises(LinkError, match="MAV_MISSION_NO_SPACE"):
        link.upload_mission(mission_messages(build_mission(paper_targets(), limits, acceptance_radius_m=100.0), 1))


def test_waits_are_bounded_and_say_what_was_missing(pair):
    link, fake = connected(pair)
    fake.send(M.MAVLink_sys_status_message(0x2F, 0x2F, 0x0F, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0))
    with pytest.raises(LinkTimeout, match="GPS unhealthy, prearm check"):
        link.wait_healthy()
    with pytest.raises(LinkTimeout, match="HEARTBEAT showing armed"):
        link.wait_heartbeat_state(armed=True, timeout_s=0.3, what="armed")


def test_sending_before_a_heartbeat_is_an_error(tmp_path):
    with VehicleLink("127.0.0.1", 0, 1, FAST) as link:
        with pytest.raises(LinkError, match="no vehicle heard yet"):
            link.arm(True)


def test_tlog_reads_back_with_pymavlink(pair, tmp_path):
    link, fake = connected(pair)
    link.set_param("UAM_CTRL", 1, M.MAV_PARAM_TYPE_INT32)
    link.close()
    log = mavutil.mavlink_connection(str(tmp_path / "t.tlog"))
    kinds = []
    while (m := log.recv_match()) is not None:
        kinds.append((m.get_type(), m.get_srcSystem()))
    log.close()
    assert ("HEARTBEAT", 1) in kinds and ("PARAM_SET", 255) in kinds and ("PARAM_VALUE", 1) in kinds


def test_decoding_only_keeps_the_counters_and_tlog_and_hands_on_only_what_is_taken(pair, tmp_path):
    link, fake = connected(pair)
    seen, every = [], []

    class Taker:
        message_ids = frozenset((M.MAVLINK_MSG_ID_ATTITUDE,))

        def __call__(self, msg):
            seen.append(msg.get_type())

    link.listeners.append(Taker())
    att = M.MAVLink_attitude_message(1000, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
    pos = M.MAVLink_local_position_ned_message(1000, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0)
    with link.decoding_only(()):
        rx = link.counters["rx"]
        fake.sock.sendto(att.pack(fake.mav) + pos.pack(fake.mav), fake.gcs)
        fake.statustext = M.MAVLink_statustext_message(M.MAV_SEVERITY_INFO, b"hello", 0, 0)
        fake.send(fake.statustext)
        got = link.wait_for(lambda m: m.get_type() == "STATUSTEXT", 2.0, "STATUSTEXT")
        # LOCAL_POSITION_NED was taken by no one: not decoded; the link's own STATUSTEXT is
        assert got.text == "hello" and seen == ["ATTITUDE", "STATUSTEXT"]
        assert link.counters["rx"] == rx + 3
    link.listeners.append(lambda m: every.append(m.get_type()))  # no message_ids: takes everything
    with link.decoding_only(()):
        fake.send(pos)
        link.wait_for(lambda m: m.get_type() == "LOCAL_POSITION_NED", 2.0, "LOCAL_POSITION_NED")
    assert every == ["LOCAL_POSITION_NED"]
    link.close()
    log = mavutil.mavlink_connection(str(tmp_path / "t.tlog"))
    kinds = []
    while (m := log.recv_match()) is not None:
        kinds.append(m.get_type())
    log.close()
    assert kinds.count("LOCAL_POSITION_NED") == 2 and "ATTITUDE" in kinds  # skipped frames are in the tlog
