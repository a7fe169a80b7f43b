"""MAVLink 2 signing and per-link rate limits, played as an attacker on loopback (docs/SECURITY.md,
"MAVLink 2 signing" and "Floods and rate limits").

Real processes (``uam-sim`` + ``uam-autopilot --mavlink-key``), pymavlink clients with and without the
key, MAVProxy with its signing module, a flooding process. Every wait is bounded; the stacks and
MAVProxy are stopped also when a test fails.
"""

from __future__ import annotations

import math
import re
import socket
import struct
import subprocess
import sys
import time

import pytest

from uam_sitl.contracts.signing import SigningKey, write_key_file

from .autopilot_support import HEALTH_BITS, PREARM_BIT, AutopilotStack, Client, M
from .mavproxy_session import MavproxySession

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]

NO_ANSWER_S = 3.0  # what an ignored command is given to be answered (an ACK comes in milliseconds)
WRONG = SigningKey.from_passphrase("not-the-key-" * 4)


def _armed(hb) -> bool:
    return bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)


def _signed(client: Client, key: SigningKey, link_id: int = 5) -> Client:
    client.conn.setup_signing(key.secret, sign_outgoing=True, link_id=link_id)
    return client


def _intruder(port: int, key: SigningKey | None = None) -> Client:
    """A client that sends to the autopilot's UDP port ``port`` (not a listener on a ground-station port)."""
    c = Client(f"udpout:127.0.0.1:{port}", 1)
    return _signed(c, key) if key is not None else c


def _ready(c: Client) -> None:
    assert c.wait_heartbeat(60) is not None, "no HEARTBEAT"
    assert c.wait_sensors_healthy(HEALTH_BITS | PREARM_BIT, 60) is not None, "never healthy/armable"


def _counters(log: str) -> dict:
    """The autopilot's counters logged at exit (``stopped (...); counters: k=v ...``)."""
    m = re.search(r"counters: (.*)$", log, re.M)
    assert m, log[-2000:]
    return {k: int(v) for k, v in (kv.split("=") for kv in m.group(1).split())}


@pytest.fixture
def key(tmp_path) -> tuple:
    path = tmp_path / "mavlink.key"
    return path, write_key_file(path)


def test_a_signed_stack_ignores_unsigned_and_wrongly_signed_commands_and_flies_for_the_key(tmp_path, key):
    path, k = key
    st = AutopilotStack(tmp_path, speed="2", extra_args=("--mavlink-key", str(path)))
    with st, _signed(st.client("api"), k) as owner:
        _ready(owner)
        for port, intruder_key in ((st.ep.api_local_port, None), (st.ep.gcs_local_port, None),
                                   (st.ep.api_local_port, WRONG), (st.ep.gcs_local_port, WRONG)):
            with _intruder(port, intruder_key) as bad:
                bad.heartbeat()
                assert bad.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=NO_ANSWER_S) is None
                assert bad.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, timeout=0.5) is None
                assert bad.read_param("MIS_TAKEOFF_ALT", timeout=0.5) is None
                assert not [m for m in bad.seen if m.get_type() in ("COMMAND_ACK", "PARAM_VALUE", "AUTOPILOT_VERSION")]
        hb = owner.wait_heartbeat(5)
        assert hb is not None and not _armed(hb), "armed by a client without the key"

        # the holder of the key flies: arm, take off, land
        ack = owner.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        assert owner.wait_heartbeat(5, _armed) is not None
        ack = owner.command(M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7))
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        assert owner.wait("GLOBAL_POSITION_INT", 90, lambda g: g.relative_alt > 2000) is not None, "no climb"
        ack = owner.command(M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        assert owner.wait("EXTENDED_SYS_STATE", 120, lambda e: e.landed_state == M.MAV_LANDED_STATE_ON_GROUND)
        # what the vehicle sent the owner was signed
        assert all(m.get_signed() for m in owner.seen if m.get_srcSystem() == 1)
    c = _counters(st.log_text("autopilot"))
    assert c.get("api.rx_unsigned", 0) >= 3 and c.get("gcs.rx_unsigned", 0) >= 3, c
    assert c.get("api.rx_bad_signature", 0) >= 3 and c.get("gcs.rx_bad_signature", 0) >= 3, c
    assert "dropped a frame of 255/190" in st.log_text("autopilot")


def test_replays_setup_signing_on_an_open_link_and_a_second_clients_heartbeats_do_not_count(tmp_path, key):
    """GCS link signed, API link left open (--api-link-unsigned, as for MAVSDK)."""
    path, k = key
    st = AutopilotStack(tmp_path, speed="2", extra_args=("--mavlink-key", str(path), "--api-link-unsigned"))
    with st, _signed(st.client("gcs"), k) as gcs, st.client("api") as api:
        _ready(gcs)
        assert api.wait_heartbeat(30) is not None
        assert "gcs link signed, api link UNSIGNED" in st.log_text("autopilot")

        # the open API link answers anyone; the signed GCS link does not
        ack = api.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        with _intruder(st.ep.gcs_local_port) as bad:
            assert bad.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                               timeout=NO_ANSWER_S) is None

        # SETUP_SIGNING on the unsigned link is ignored: the API link stays open, with no key
        api.mav.setup_signing_send(1, 1, list(WRONG.secret), 1)
        time.sleep(0.5)
        ack = api.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, "the unsigned link took a key"

        # a captured signed ARM frame, replayed after a disarm, is not obeyed
        captured = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0,
                                                  0).pack(gcs.mav)
        gcs.conn.write(captured)
        ack = gcs.wait("COMMAND_ACK", 5, lambda a: a.command == M.MAV_CMD_COMPONENT_ARM_DISARM)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        assert gcs.wait_heartbeat(5, _armed) is not None
        ack = gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        assert gcs.wait_heartbeat(5, lambda h: not _armed(h)) is not None
        mark = gcs.mark()
        gcs.conn.write(captured)
        assert gcs.wait("COMMAND_ACK", NO_ANSWER_S, lambda a: a.command == M.MAV_CMD_COMPONENT_ARM_DISARM) is None
        assert not any(_armed(h) for h in gcs.collect(1.5, "HEARTBEAT", lambda h: h.get_srcSystem() == 1))
        assert not gcs.since(mark, "COMMAND_ACK")

        # GCS-link loss: the signed GCS goes silent while the API client keeps sending GCS heartbeats
        v = gcs.set_param("COM_DL_LOSS_T", 1.0, M.MAV_PARAM_TYPE_REAL32)
        assert v is not None and v.param_value == pytest.approx(1.0)
        api.drain()
        api_beats = 0
        for phase_s, gcs_too in ((1.5, True), (2.5, False)):  # both at 5 Hz, then the API client alone
            end = time.monotonic() + phase_s
            while time.monotonic() < end:
                api.heartbeat()  # type GCS, from the open link
                api_beats += 1
                if gcs_too:
                    gcs.heartbeat()
                time.sleep(0.2)
        # a loss reported under the new limit before the GCS phase was regained in it: the last word
        # must be "lost", said while only the API client's heartbeats came
        texts = [s.text for s in api.collect(3.0, "STATUSTEXT") if "GCS link" in s.text]
        assert texts and texts[-1] == "GCS link lost", f"a second client's heartbeats masked the loss: {texts}"
    c = _counters(st.log_text("autopilot"))
    assert c.get("gcs.rx_replay", 0) >= 1 and c.get("autopilot.setup_signing_refused", 0) == 1, c
    assert c.get("autopilot.gcs_heartbeat_ignored", 0) >= api_beats, c
    assert "SETUP_SIGNING from 255/190 on the api link ignored" in st.log_text("autopilot")


def test_a_signed_mavproxy_flies_and_an_unsigned_one_gets_nothing(tmp_path, key):
    path, k = key
    st = AutopilotStack(tmp_path, extra_args=("--mavlink-key", str(path)))
    with st, MavproxySession(["--master", f"udpin:127.0.0.1:{st.ep.gcs_port}", "--state-basedir",
                              str(tmp_path / "mavproxy")], tmp_path / "mavproxy") as mp:
        mp.wait_for("Detected vehicle 1:1", 60)  # it hears the (signed) heartbeats ...
        mark = mp.send("long DO_SET_MODE 1 4 3")
        time.sleep(NO_ANSWER_S)  # ... but without the key nothing it sends is obeyed
        assert "ACCEPTED" not in mp.output() and "Received" not in mp.output(), mp.output()

        mark = mp.send(f"signing key {k.passphrase}")
        mp.wait_for("Setup signing key", 10, mark)
        mark = mp.send("signing setup " + k.passphrase)  # SETUP_SIGNING, now signed: obeyed (same key)
        mp.wait_for("AP: signing key of the gcs link changed", 10, mark)
        mp.wait_for("AP: plant link up", 30)
        mark = mp.send("long DO_SET_MODE 1 4 3")
        mp.wait_for("DO_SET_MODE: ACCEPTED", 10, mark)
        mark = mp.send("arm throttle")
        mp.wait_for("COMPONENT_ARM_DISARM: ACCEPTED", 10, mark)
        mark = mp.send("takeoff 2.5")
        mp.wait_for("NAV_TAKEOFF: ACCEPTED", 10, mark)
        mp.wait_for("AP: takeoff done", 60, mark)
        mark = mp.send("long NAV_LAND")
        mp.wait_for("NAV_LAND: ACCEPTED", 10, mark)
        mp.wait_for("AP: landed", 60, mark)
        mark = mp.send("disarm")
        mp.wait_for("DISARMED", 10, mark)
    c = _counters(st.log_text("autopilot"))
    assert c.get("gcs.rx_unsigned", 0) >= 1 and c.get("autopilot.setup_signing", 0) == 1, c


# The flood's PARAM_SETs change the value every time: each one admitted is checked, answered on both
# links and handed to the parameter writer thread (docs/SECURITY.md, "Parameters"), never the disk.
FLOODER = r"""
import socket, sys, time
from uam_sitl.contracts.mav import mavlink as M, new_mavlink
port, seconds = int(sys.argv[1]), float(sys.argv[2])
mav = new_mavlink(200, 1)
frames = []
for i in range(20):
    frames.append(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, 8, 0, 0, 0, 3).pack(mav))
    frames.append(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 0, 0, 0, 0, 0, 0, 0).pack(mav))
    frames.append(M.MAVLink_param_set_message(1, 1, b"COM_DL_LOSS_T", 10.0 + 0.25 * i,
                                              M.MAV_PARAM_TYPE_REAL32).pack(mav))
one = b"".join(frames)
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sent = 0
end = time.monotonic() + seconds
while time.monotonic() < end:
    for f in frames:
        s.sendto(f, ("127.0.0.1", port))
    s.sendto(one, ("127.0.0.1", port))
    sent += 2 * len(frames)
print(sent)
"""


SO_TIMESTAMPNS = 35  # Linux (asm-generic/socket.h); Python's socket module does not name it


def _listen_with_kernel_times(sock, seconds: float, on_start=None) -> list:
    """(kernel receive time s, message) of every message on UDP socket ``sock`` for ``seconds``: the
    kernel stamps each datagram as it arrives, so a busy test process does not shift the times."""
    from uam_sitl.contracts.mav import new_mavlink

    sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    sock.settimeout(0.1)
    out = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            data, ancdata, _, _ = sock.recvmsg(65535, 1024)
        except socket.timeout:
            continue
        stamp = next((struct.unpack("qq", d[:16]) for level, kind, d in ancdata
                      if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS), None)
        for m in new_mavlink(255, 190).parse_buffer(data) or []:
            out.append((stamp[0] + stamp[1] * 1e-9 if stamp else None, m))
        if on_start is not None:
            on_start()
            on_start = None
    return out


def test_a_flood_from_one_client_does_not_delay_the_heartbeats_to_another(tmp_path):
    from uam_sitl.contracts.mav import new_mavlink

    st = AutopilotStack(tmp_path)
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", st.ep.api_port))  # where the autopilot sends the API link's streams
    flood_s = 8.0
    flooder = None
    with st, listener:
        deadline = time.monotonic() + 60
        while not any(m.get_type() == "HEARTBEAT" for _, m in _listen_with_kernel_times(listener, 1.0)):
            assert time.monotonic() < deadline, "no HEARTBEAT on the API link"

        def start_flood():
            nonlocal flooder
            flooder = subprocess.Popen([sys.executable, "-c", FLOODER, str(st.ep.gcs_local_port), str(flood_s)],
                                       stdout=subprocess.PIPE, text=True)
        try:
            got = _listen_with_kernel_times(listener, flood_s, start_flood)
            # the listener's own request on its link is answered during the flood
            request = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                                     M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
            listener.sendto(request.pack(new_mavlink(255, 190)), ("127.0.0.1", st.ep.api_local_port))
            answers = _listen_with_kernel_times(listener, 3.0)
            sent = int(flooder.communicate(timeout=30)[0])
        finally:
            if flooder is not None and flooder.poll() is None:
                flooder.kill()
                flooder.wait(5)
    times = [t for t, m in got if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 and m.get_srcComponent() == 1]
    gaps = [b - a for a, b in zip(times, times[1:])]
    print(f"flood: {sent} frames sent, {len(times)} heartbeats, largest gap {max(gaps, default=0):.2f} s")
    assert len(times) >= flood_s - 2 and max(gaps) <= 1.2, gaps
    assert any(m.get_type() == "COMMAND_ACK" and m.result == M.MAV_RESULT_ACCEPTED for _, m in answers)
    c = _counters(st.log_text("autopilot"))
    assert c.get("admission.dropped_heartbeat", 0) > 0 and c.get("admission.dropped_request", 0) > 0, c
    assert c.get("admission.dropped_param_set", 0) > 0, c


def test_uam_gcs_paper_flies_a_signed_stack_it_spawned(tmp_path, key):
    """The ground station signs with the key and gives it to the stack it starts: the flight is the
    same as the in-process reproduction's, and every frame of the vehicle in the tlog is signed."""
    import json
    import os
    import signal

    from pymavlink import mavutil

    from uam_sitl.paper.inprocess import run
    from uam_sitl.paper.reproduce import build_spec
    from uam_sitl.scenario.indices import INDEX_NAMES, compute_indices

    from .test_gcs_paper import ABS_FLOOR, REL_TOL, RUN_TIMEOUT_S

    path, _ = key
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "uam_sitl.orchestration.gcs", "paper", "--spawn", "--case", "1", "--controller",
           "ismc", "--out", str(out), "--no-progress", "--mavlink-key", str(path)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"))
    try:
        stdout, stderr = proc.communicate(timeout=RUN_TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)  # the GCS stops its stack on SIGTERM
            try:
                proc.communicate(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate()
    assert proc.returncode == 0, f"{stdout[-2000:]}\n{stderr[-4000:]}"
    log = (out / "stack-case1-ismc" / "autopilot-1.log").read_text()
    assert "gcs link signed, api link signed" in log
    flown = json.loads((out / "indices.json").read_text())["table2_case1_no_disturbance"]["ismc"]
    ref = compute_indices(run(build_spec("quad", "ismc", 1)).series())
    bad = {k: (flown[k], ref[k]) for k in INDEX_NAMES
           if abs(flown[k] - ref[k]) > max(REL_TOL * abs(ref[k]), ABS_FLOOR[k])}
    assert not bad, f"signed flight vs in-process beyond 10 %: {bad}"
    tlog = mavutil.mavlink_connection(str(out / "case1_ismc.tlog"), dialect="common")
    frames = 0
    while (m := tlog.recv_match()) is not None:
        if m.get_type() != "BAD_DATA" and m.get_srcSystem() == 1:
            frames += 1
            assert m.get_msgbuf()[2] & M.MAVLINK_IFLAG_SIGNED, m.get_type()
    assert frames > 1000
