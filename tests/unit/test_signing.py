"""MAVLink 2 signing (uam_sitl.contracts.signing), a signed autopilot link (autopilot.gcs_link), the
per-link rate limits (autopilot.admission) and which heartbeats keep the GCS link alive."""

from __future__ import annotations

import os
import stat
import time

import pytest

from autopilot.admission import DEFAULT_LIMITS, Admission, Limit, TokenBucket, message_class
from autopilot.commander.links import LinkFailsafes, LinkState
from autopilot.gcs_link import UdpLink
from autopilot.params import ParamStore
from uam_sitl.contracts.mav import mavlink as M
from uam_sitl.contracts.signing import (EPOCH_2015_UNIX_S, KeyFileError, SigningKey, is_disable_request,
                                        new_signing_mavlink, read_key_file, secret_from_passphrase,
                                        signing_timestamp, write_key_file)
from uam_sitl.orchestration import cli

KEY = SigningKey.from_passphrase("0123456789abcdef" * 4)
OTHER = SigningKey.from_passphrase("fedcba9876543210" * 4)


def _hb():
    return M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)


def _arm():
    return M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)


# --- key files -----------------------------------------------------------------------------------------------
def test_keygen_writes_a_passphrase_of_32_random_bytes_mode_0600_and_keeps_an_existing_file(tmp_path, capsys):
    path = tmp_path / "mav.key"
    assert cli.main(["keygen", str(path)]) == 0
    text = path.read_text()
    assert len(text.strip()) == 64 and bytes.fromhex(text.strip())  # 32 bytes as hex
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert read_key_file(path).secret == secret_from_passphrase(text.strip())
    assert cli.main(["keygen", str(path)]) == 2  # never overwritten by accident
    assert "exists" in capsys.readouterr().err
    assert path.read_text() == text
    os.chmod(path, 0o644)
    assert cli.main(["keygen", str(path), "--force"]) == 0
    assert path.read_text() != text and stat.S_IMODE(os.stat(path).st_mode) == 0o600


def test_the_secret_is_sha256_of_the_passphrase_as_mavproxy_derives_it():
    from MAVProxy.modules.mavproxy_signing import SigningModule

    passphrase = "0123456789abcdef" * 4
    assert secret_from_passphrase(passphrase) == SigningModule.passphrase_to_key(None, passphrase)
    assert len(KEY.secret) == 32 and "0123" not in repr(KEY)


@pytest.mark.parametrize("content, why", [(b"", "at least"), (b"short\n", "at least"),
                                          (b"two words here ok!!\n", "one word"), (b"\xff" * 40, "ASCII"),
                                          (b"a" * 5000, "bytes")])
def test_an_unusable_key_file_is_refused_with_the_reason(tmp_path, content, why):
    path = tmp_path / "bad.key"
    path.write_bytes(content)
    with pytest.raises(KeyFileError, match=why):
        read_key_file(path)
    with pytest.raises(KeyFileError, match="bad.key"):  # the message names the file
        read_key_file(path)


def test_a_missing_key_file_is_named():
    with pytest.raises(KeyFileError, match="missing.key: No such file"):
        read_key_file("/nonexistent/missing.key")


def test_the_signing_timestamp_counts_10_us_since_2015():
    assert signing_timestamp(EPOCH_2015_UNIX_S) == 0
    assert signing_timestamp(EPOCH_2015_UNIX_S + 1.5) == 150_000
    assert abs(signing_timestamp() - (time.time() - EPOCH_2015_UNIX_S) * 1e5) < 1e5


# --- the check of signed frames ------------------------------------------------------------------------------
def _pair():
    return new_signing_mavlink(255, 190, KEY, link_id=7), new_signing_mavlink(1, 1, KEY)


def _accepted(rx, frame) -> list:
    return [m for m in rx.parse_buffer(frame) or [] if m.get_type() != "BAD_DATA"]


def test_signed_frames_pass_once_replays_unsigned_and_wrong_keys_do_not():
    tx, rx = _pair()
    first = _hb().pack(tx)
    assert [m.get_signed() for m in _accepted(rx, first)] == [True]
    assert _accepted(rx, first) == []  # the same frame again: a replay
    assert _accepted(rx, _hb().pack(new_signing_mavlink(255, 190, None))) == []
    assert _accepted(rx, _hb().pack(new_signing_mavlink(255, 190, OTHER, link_id=7))) == []
    assert len(_accepted(rx, _hb().pack(tx))) == 1
    c = rx.signing_counters
    assert (c["good"], c["replay"], c["unsigned"], c["bad_signature"]) == (2, 1, 1, 1)


def test_a_forged_frame_stamped_far_ahead_does_not_block_the_genuine_stream():
    """pymavlink's own check stores the timestamp before the signature is checked: one forged frame
    stamped 2^48 - 1 made every later genuine frame of its stream a replay."""
    tx, rx = _pair()
    assert len(_accepted(rx, _hb().pack(tx))) == 1
    forger = new_signing_mavlink(255, 190, OTHER, link_id=7)
    forger.signing.timestamp = (1 << 48) - 2
    assert _accepted(rx, _hb().pack(forger)) == []
    assert len(_accepted(rx, _hb().pack(tx))) == 1
    assert rx.signing.stream_timestamps.keys() == {(7, 255, 190)}  # forged streams are never remembered


def test_a_new_stream_more_than_a_minute_old_is_refused_and_streams_are_per_link_id():
    tx, rx = _pair()
    old = new_signing_mavlink(255, 190, KEY, link_id=8)
    old.signing.timestamp = signing_timestamp() - 120 * 100_000  # captured two minutes ago
    frame = _hb().pack(old)
    assert _accepted(rx, frame) == [] and rx.signing_counters["stale_stream"] == 1
    other_link = new_signing_mavlink(255, 190, KEY, link_id=9)
    assert len(_accepted(rx, _hb().pack(tx))) == 1 and len(_accepted(rx, _hb().pack(other_link))) == 1


def test_only_radio_status_is_accepted_unsigned():
    _, rx = _pair()
    plain = new_signing_mavlink(3, 68, None)
    radio = M.MAVLink_radio_status_message(200, 190, 90, 50, 40, 0, 0)
    assert [m.get_type() for m in _accepted(rx, radio.pack(plain))] == ["RADIO_STATUS"]
    assert _accepted(rx, _arm().pack(plain)) == []
    assert rx.signing_counters["unsigned_allowed"] == 1 and rx.signing_counters["unsigned"] == 1


def test_all_zero_key_and_timestamp_is_the_disable_request():
    assert is_disable_request([0] * 32, 0)
    assert not is_disable_request([0] * 32, 5) and not is_disable_request([1] + [0] * 31, 0)


# --- a signed autopilot link ---------------------------------------------------------------------------------
def test_a_signed_link_counts_each_refusal_and_marks_authenticated_messages():
    link = UdpLink("gcs", ("127.0.0.1", 0), ("127.0.0.1", 9), 1, signing_key=KEY)
    assert link.signed
    tx = new_signing_mavlink(255, 190, KEY, link_id=2)
    good = _arm().pack(tx)
    assert [m.get_signed() for m in link.parse_datagram(good + _hb().pack(tx))] == [True, True]
    assert link.parse_datagram(good) == []
    assert link.parse_datagram(_arm().pack(new_signing_mavlink(255, 190, None))) == []
    assert link.parse_datagram(_arm().pack(new_signing_mavlink(255, 190, OTHER))) == []
    c = link.counters
    assert (c["rx_replay"], c["rx_unsigned"], c["rx_bad_signature"], c["rx_bad_frame"]) == (1, 1, 1, 0)
    # what the link sends is signed with its key and link id 0 (gcs)
    msgs = new_signing_mavlink(255, 190, KEY).parse_buffer(link.pack(_hb()))
    assert msgs[0].get_signed() and msgs[0]._link_id == 0


def test_a_link_without_a_key_accepts_what_it_always_did():
    link = UdpLink("api", ("127.0.0.1", 0), ("127.0.0.1", 9), 1)
    assert not link.signed
    frames = _arm().pack(new_signing_mavlink(255, 190, None)) + _arm().pack(new_signing_mavlink(255, 190, OTHER))
    assert [m.get_type() for m in link.parse_datagram(frames)] == ["COMMAND_LONG", "COMMAND_LONG"]
    assert not new_signing_mavlink(1, 1, None).parse_buffer(link.pack(_hb()))[0].get_signed()


def test_set_signing_secret_replaces_the_key_of_the_link():
    link = UdpLink("gcs", ("127.0.0.1", 0), ("127.0.0.1", 9), 1, signing_key=KEY)
    link.set_signing_secret(OTHER.secret)
    assert link.parse_datagram(_arm().pack(new_signing_mavlink(255, 190, KEY))) == []
    assert len(link.parse_datagram(_arm().pack(new_signing_mavlink(255, 190, OTHER)))) == 1


# --- rate limits ---------------------------------------------------------------------------------------------
def test_a_token_bucket_gives_its_burst_then_its_rate():
    b = TokenBucket(Limit(rate_per_s=10.0, burst=5.0), wall_s=100.0)
    assert [b.take(100.0) for _ in range(6)] == [True] * 5 + [False]
    assert b.take(100.125) and not b.take(100.125)  # 0.125 s at 10/s: one more
    assert sum(b.take(200.0) for _ in range(10)) == 5  # refilled up to the burst, not beyond
    assert not b.take(150.0)  # a clock that steps back refills nothing


@pytest.mark.parametrize("msg, cls", [
    (_hb(), "heartbeat"),
    (M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 33, 0, 0, 0, 0, 0, 0), "request"),
    (M.MAVLink_command_long_message(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 33, -1, 0, 0, 0, 0, 0), "request"),
    (M.MAVLink_request_data_stream_message(1, 1, 0, 10, 1), "request"),
    (M.MAVLink_param_set_message(1, 1, b"MPC_XY_P", 1.0, 9), "param_set"),
    (M.MAVLink_param_request_read_message(1, 1, b"MPC_XY_P", -1), "param_read"),
    (_arm(), "command"),
    (M.MAVLink_mission_count_message(1, 1, 3, 0), "mission"),
    (M.MAVLink_timesync_message(0, 1), "other"),
])
def test_message_classes(msg, cls):
    assert message_class(msg) == cls and cls in DEFAULT_LIMITS


def test_a_flood_on_one_link_is_dropped_and_counted_and_leaves_the_other_link_alone():
    adm = Admission()
    burst = int(DEFAULT_LIMITS["param_set"].burst)
    ps = M.MAVLink_param_set_message(1, 1, b"MPC_XY_P", 1.0, 9)
    served = sum(adm.admit("gcs", ps, 10.0) for _ in range(1000))
    assert served == burst
    assert adm.counters["dropped_param_set"] == 1000 - burst == adm.counters["rate_limited"]
    assert adm.admit("api", ps, 10.0) and adm.admit("gcs", _hb(), 10.0)  # other link, other class
    assert adm.admit("gcs", ps, 10.0 + 1.5 / DEFAULT_LIMITS["param_set"].rate_per_s)  # refilled


def test_the_limits_let_a_ground_station_start_up():
    """QGC asks for every parameter and re-requests hundreds; MAVSDK sets a dozen message intervals
    and resends commands; an offboard API streams setpoints at 50 Hz: none of it is dropped."""
    adm = Admission()
    t = 0.0
    n = len(ParamStore().names())
    assert all(adm.admit("gcs", M.MAVLink_param_request_read_message(1, 1, b"X", i), t) for i in range(n))
    assert all(adm.admit("api", M.MAVLink_command_long_message(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, i, 1e5,
                                                                   0, 0, 0, 0, 0), t) for i in range(40))
    sp = M.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 2552, 0, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0)
    for k in range(30 * 50):  # 30 s of setpoints at 50 Hz, a heartbeat and a command every second
        t = k / 50.0
        assert adm.admit("api", sp, t)
        if k % 50 == 0:
            assert adm.admit("api", _hb(), t) and adm.admit("api", _arm(), t)
    assert adm.counters["rate_limited"] == 0


# --- which heartbeats keep the GCS link alive ----------------------------------------------------------------
class _Events:
    def __init__(self) -> None:
        self.texts = []

    def text(self, severity, text) -> None:
        self.texts.append(text)


def test_a_second_system_does_not_keep_the_gcs_link_alive():
    links = LinkState()
    fs = LinkFailsafes(ParamStore(), links, commander=None, navigator=None, control=None, intake=None,
                       events=_Events())
    assert fs.gcs_heartbeat(1.0, 255) and links.gcs_sysid == 255
    assert not fs.gcs_heartbeat(5.0, 42)  # another client's heartbeats do not count
    assert links.gcs_last_wall == 1.0
    assert fs.gcs_heartbeat(6.0, 255) and links.gcs_last_wall == 6.0


# --- the ground station and the launcher ---------------------------------------------------------------------
def test_the_ground_station_signs_and_accepts_only_the_vehicles_signed_frames(tmp_path):
    import socket

    from ground_station.config import GcsConfig
    from ground_station.link import VehicleLink

    cfg = GcsConfig(heartbeat_timeout_s=2.0, command_ack_timeout_s=0.2, retries=1)
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    vehicle.settimeout(2.0)
    with vehicle, VehicleLink("127.0.0.1", 0, 1, cfg, signing_key=KEY) as link:
        gcs = ("127.0.0.1", link._sock.getsockname()[1])
        hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 3, 3)
        vehicle.sendto(hb.pack(new_signing_mavlink(1, 1, None)), gcs)  # unsigned: not the vehicle's word
        vehicle.sendto(hb.pack(new_signing_mavlink(1, 1, OTHER)), gcs)
        vehicle.sendto(hb.pack(new_signing_mavlink(1, 1, KEY)), gcs)
        assert link.wait_heartbeat().get_signed()
        assert link.counters["bad_data"] == 2
        link.send(_arm())
        sent = new_signing_mavlink(1, 1, KEY).parse_buffer(vehicle.recv(1024))
        assert [m.get_type() for m in sent] == ["COMMAND_LONG"] and sent[0].get_signed()


def _up(*argv: str):
    import argparse

    from uam_sitl.orchestration import launcher

    parser = argparse.ArgumentParser()
    launcher.add_arguments(parser)
    return launcher.options_from_args(parser.parse_args(list(argv)))[0]


def test_the_launcher_gives_the_key_to_every_autopilot_and_says_which_links_are_signed(tmp_path):
    from uam_sitl.contracts.config import ConfigError
    from uam_sitl.orchestration.launcher import Stack

    path = tmp_path / "k"
    write_key_file(path)
    stack = Stack(_up("--mavlink-key", str(path), "--instances", "2", "--run-dir", str(tmp_path)))
    for i in (0, 1):
        argv = stack.command("autopilot", i)
        assert argv[argv.index("--mavlink-key") + 1] == str(path) and "--api-link-unsigned" not in argv
    assert "--mavlink-key" not in stack.command("sim", 0) + stack.command("arm", 0)
    assert "GCS link signed, API link signed" in stack.endpoint_table()
    open_api = Stack(_up("--mavlink-key", str(path), "--api-link-unsigned", "--run-dir", str(tmp_path)))
    assert "--api-link-unsigned" in open_api.command("autopilot", 0)
    assert "API link UNSIGNED (--api-link-unsigned)" in open_api.endpoint_table()
    assert "MAVLink signing: off" in Stack(_up("--run-dir", str(tmp_path))).endpoint_table()
    with pytest.raises(ConfigError, match="needs --mavlink-key"):
        _up("--api-link-unsigned")
    (tmp_path / "short").write_text("abc\n")
    with pytest.raises(ConfigError, match="short: the passphrase has 3 characters"):
        _up("--mavlink-key", str(tmp_path / "short"))


def test_the_autopilot_reads_its_keys_from_the_option_or_the_config(tmp_path):
    from autopilot.config import AutopilotConfig
    from autopilot.main import signing_keys

    path = tmp_path / "k"
    key = write_key_file(path)
    assert signing_keys(AutopilotConfig()) == (None, None)
    assert signing_keys(AutopilotConfig(), str(path)) == (key, key)
    assert signing_keys(AutopilotConfig(signing_key_file=str(path)), None, True) == (key, None)
    assert signing_keys(AutopilotConfig(signing_key_file=str(path), api_link_unsigned=True)) == (key, None)
    with pytest.raises(KeyFileError):
        signing_keys(AutopilotConfig(signing_key_file=str(tmp_path / "none")))


def _autopilot(gcs_key=None, api_key=None):
    from autopilot.config import AutopilotConfig
    from autopilot.main import Autopilot
    from uam_sitl.contracts.instance import endpoints

    return Autopilot(endpoints(0), AutopilotConfig(), ParamStore(), zenoh=False, gcs_key=gcs_key, api_key=api_key)


def test_setup_signing_is_obeyed_only_signed_on_a_signed_link():
    from autopilot.gcs_link import Received

    ap = _autopilot(gcs_key=KEY)  # the API link unsigned
    new = SigningKey.from_passphrase("the-new-key-" * 3)
    setup = M.MAVLink_setup_signing_message(1, 1, list(new.secret), signing_timestamp())
    ap.dispatch(Received(setup, ap.links.api, ("127.0.0.1", 1), False), 1.0)
    assert not ap.links.api.signed and ap.counters["setup_signing_refused"] == 1
    ap.dispatch(Received(setup, ap.links.gcs, ("127.0.0.1", 1), True), 1.0)
    assert ap.counters["setup_signing"] == 1
    assert ap.links.gcs.parse_datagram(_arm().pack(new_signing_mavlink(255, 190, KEY))) == []
    assert len(ap.links.gcs.parse_datagram(_arm().pack(new_signing_mavlink(255, 190, new)))) == 1
    off = M.MAVLink_setup_signing_message(1, 1, [0] * 32, 0)
    ap.dispatch(Received(off, ap.links.gcs, ("127.0.0.1", 1), True), 1.0)
    assert ap.links.gcs.signed and ap.counters["setup_signing_refused"] == 2


def test_on_a_signed_stack_only_signed_heartbeats_keep_the_gcs_link_alive():
    from autopilot.gcs_link import Received

    ap = _autopilot(gcs_key=KEY)
    links = ap.vehicle.links
    ap.dispatch(Received(_hb(), ap.links.api, ("127.0.0.1", 1), False), 1.0)  # the open API link
    assert not links.gcs_seen and ap.counters["gcs_heartbeat_ignored"] == 1
    ap.dispatch(Received(_hb(), ap.links.gcs, ("127.0.0.1", 1), True), 2.0)
    assert links.gcs_seen and links.gcs_last_wall == 2.0
