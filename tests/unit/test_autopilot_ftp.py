"""MAVLink FTP (``autopilot.ftp``): the parameter file read as MAVProxy reads it, every request answered
at once in the FTP payload format, sessions, offsets and malformed requests NAKed with the right code."""

from __future__ import annotations

import struct

from MAVProxy.modules.lib import param_ftp

from autopilot import ftp, param_file
from autopilot.params import ParamStore
from uam_sitl.contracts.mav import mavlink

HEADER = "<HBBBBBBI"  # seq, session, opcode, size, req_opcode, burst_complete, padding, offset
MAVPROXY = (255, 230)
PARAMS = b"@PARAM/param.pck?withdefaults=1"


def request(seq: int, opcode: int, data: bytes = b"", session: int = 0, size: int | None = None,
            offset: int = 0) -> bytes:
    size = len(data) if size is None else size
    return (struct.pack(HEADER, seq, session, opcode, size, 0, 0, 0, offset) + data).ljust(251, b"\0")


def header(payload: bytes) -> tuple:
    return struct.unpack_from(HEADER, payload)


def data(payload: bytes) -> bytes:
    return payload[12:12 + header(payload)[3]]


def no_files() -> ftp.FtpServer:
    return ftp.FtpServer(lambda path: None)


def param_server(store: ParamStore | None = None, **kw) -> ftp.FtpServer:
    store = ParamStore() if store is None else store
    return ftp.FtpServer(lambda path: param_file.read_only_file(store, path), **kw)


def one(server, payload, client=MAVPROXY, wall_s=0.0) -> bytes:
    out = server.handle(payload, client, wall_s)
    assert len(out) == 1 and all(len(p) == 251 for p in out)
    return out[0]


def test_mavproxys_download_opens_bursts_and_decodes_to_the_store():
    store = ParamStore()
    server = param_server(store)
    opened = one(server, request(41, ftp.OP_OPEN_FILE_RO, PARAMS, session=132))
    seq, session, opcode, size, req_opcode, _burst, _pad, offset = header(opened)
    assert (seq, session, opcode, size, req_opcode, offset) == (42, 132, ftp.OP_ACK, 4, ftp.OP_OPEN_FILE_RO, 0)
    file_size = struct.unpack("<I", data(opened))[0]
    expected = param_file.read_only_file(store, PARAMS.decode())
    assert file_size == len(expected) > 239  # more than one packet
    burst = server.handle(request(42, ftp.OP_BURST_READ_FILE, size=239, session=132), MAVPROXY, 0.01)
    heads = [header(p) for p in burst]
    assert [h[0] for h in heads] == list(range(43, 43 + len(burst)))
    assert all(h[1:3] == (132, ftp.OP_ACK) and h[4] == ftp.OP_BURST_READ_FILE for h in heads)
    assert [h[5] for h in heads] == [0] * (len(burst) - 1) + [1]  # burst_complete on the last
    assert [h[7] for h in heads] == [239 * k for k in range(len(burst))]
    content = b"".join(data(p) for p in burst)
    assert content == expected and header(burst[-1])[3] < 239  # a short last packet: end of file
    decoded = param_ftp.ftp_param_decode(content)
    assert {n.decode(): v for n, v, _t in decoded.params} == store.values()
    # a lost packet is read again by offset (MAVProxy's gap read), then the session ends
    again = one(server, request(43, ftp.OP_READ_FILE, size=239, session=132, offset=239))
    assert header(again)[2] == ftp.OP_ACK and header(again)[7] == 239 and data(again) == expected[239:478]
    done = one(server, request(44, ftp.OP_TERMINATE_SESSION, session=132))
    assert header(done)[2:5] == (ftp.OP_ACK, 0, ftp.OP_TERMINATE_SESSION)
    assert server.sessions == {}
    assert server.counters["files_opened"] == 1 and server.counters["bytes_read"] == len(expected) + len(expected[239:])


def test_burst_block_size_is_the_requests_and_long_files_come_in_several_bursts():
    big = bytes(range(256)) * 40  # 10240 bytes
    server = ftp.FtpServer(lambda path: big if path == "f" else None)
    one(server, request(0, ftp.OP_OPEN_FILE_RO, b"f", session=7))
    got = b""
    offset, seq, bursts = 0, 1, 0
    while True:
        burst = server.handle(request(seq, ftp.OP_BURST_READ_FILE, size=110, session=7, offset=offset), MAVPROXY, 0)
        if header(burst[0])[2] == ftp.OP_NAK:
            assert burst[0][12] == ftp.ERR_END_OF_FILE and len(burst) == 1
            break
        bursts += 1
        assert len(burst) <= ftp.MAX_BURST_PACKETS and all(header(p)[3] <= 110 for p in burst)
        assert header(burst[-1])[5] == 1
        got += b"".join(data(p) for p in burst)
        offset, seq = header(burst[-1])[7] + header(burst[-1])[3], seq + 1
        if header(burst[-1])[3] < 110:
            break
    assert got == big and bursts == -(-len(big) // (110 * ftp.MAX_BURST_PACKETS))
    # size 0 (or above 239 in a well-formed request, impossible: that is InvalidDataSize) means 239
    assert header(one(server, request(9, ftp.OP_READ_FILE, size=0, session=7)))[3] == 239


def test_reads_at_or_past_the_end_are_end_of_file_and_on_closed_sessions_invalid_session():
    server = param_server()
    opened = one(server, request(1, ftp.OP_OPEN_FILE_RO, PARAMS, session=3))
    end = struct.unpack("<I", data(opened))[0]
    for opcode in (ftp.OP_READ_FILE, ftp.OP_BURST_READ_FILE):
        for offset in (end, end + 1, 0xFFFFFFFF):
            out = one(server, request(2, opcode, session=3, offset=offset))
            assert header(out)[2] == ftp.OP_NAK and out[12] == ftp.ERR_END_OF_FILE and header(out)[7] == offset
        out = one(server, request(2, opcode, session=4))
        assert header(out)[2] == ftp.OP_NAK and out[12] == ftp.ERR_INVALID_SESSION
        out = one(server, request(2, opcode, session=3), client=(255, 190))  # another client's session 3
        assert out[12] == ftp.ERR_INVALID_SESSION
    one(server, request(3, ftp.OP_RESET_SESSIONS))
    assert header(one(server, request(4, ftp.OP_READ_FILE, session=3)))[2] == ftp.OP_NAK


def test_session_limit_and_idle_sessions():
    server = param_server(max_sessions=2, idle_s=10.0)
    for s in (1, 2):
        assert header(one(server, request(0, ftp.OP_OPEN_FILE_RO, PARAMS, session=s), wall_s=0.0))[2] == ftp.OP_ACK
    full = one(server, request(0, ftp.OP_OPEN_FILE_RO, PARAMS, session=3), wall_s=5.0)
    assert header(full)[2] == ftp.OP_NAK and full[12] == ftp.ERR_NO_SESSIONS_AVAILABLE
    one(server, request(1, ftp.OP_READ_FILE, session=2), wall_s=9.0)  # session 2 in use, 1 idle
    assert header(one(server, request(0, ftp.OP_OPEN_FILE_RO, PARAMS, session=3), wall_s=12.0))[2] == ftp.OP_ACK
    assert set(k[2] for k in server.sessions) == {2, 3}  # the idle one made room
    # the same session opened again (its ACK lost) is no new session
    assert header(one(server, request(0, ftp.OP_OPEN_FILE_RO, PARAMS, session=3), wall_s=12.5))[2] == ftp.OP_ACK
    assert len(server.sessions) == 2


def test_other_paths_and_requests_are_naked_at_once():
    server = param_server()
    for opcode in (ftp.OP_OPEN_FILE_RO, ftp.OP_LIST_DIRECTORY, ftp.OP_CALC_FILE_CRC32, ftp.OP_CREATE_FILE):
        out = one(server, request(41, opcode, b"/fs/microsd/x.json", session=9))
        assert header(out)[:3] == (42, 9, ftp.OP_NAK) and header(out)[4] == opcode
        assert out[12] == ftp.ERR_FILE_NOT_FOUND
    for opcode in (ftp.OP_CREATE_FILE, ftp.OP_OPEN_FILE_WO, ftp.OP_REMOVE_FILE, ftp.OP_TRUNCATE_FILE):
        assert one(server, request(1, opcode, b"@PARAM/param.pck"))[12] == ftp.ERR_FILE_PROTECTED
    assert one(server, request(1, ftp.OP_OPEN_FILE_RO, b"@PARAM/param.pck?start=x"))[12] == ftp.ERR_FAIL
    assert one(server, request(1, ftp.OP_OPEN_FILE_RO, b"@PARAM/param.pck\xff"))[12] == ftp.ERR_FILE_NOT_FOUND
    assert one(server, request(1, ftp.OP_WRITE_FILE, b"abc"))[12] == ftp.ERR_INVALID_SESSION
    assert server.sessions == {}


def test_session_requests_acks_and_unknown_opcodes():
    server = no_files()
    acked = header(one(server, request(7, ftp.OP_TERMINATE_SESSION)))
    assert acked[2:5] == (ftp.OP_ACK, 0, ftp.OP_TERMINATE_SESSION)
    assert header(one(server, request(7, ftp.OP_RESET_SESSIONS)))[2] == ftp.OP_ACK
    out = one(server, request(7, ftp.OP_BURST_READ_FILE))
    assert header(out)[2] == ftp.OP_NAK and out[12] == ftp.ERR_INVALID_SESSION
    out = one(server, request(0xFFFF, 99))
    assert header(out)[0] == 0 and header(out)[2] == ftp.OP_NAK and out[12] == ftp.ERR_UNKNOWN_COMMAND
    assert server.handle(request(7, ftp.OP_NAK), MAVPROXY, 0) == []  # answers are not answered
    assert server.handle(b"\x01\x02", MAVPROXY, 0) == []


def test_malformed_requests_get_a_nak_never_an_exception():
    server = param_server()
    out = one(server, request(5, ftp.OP_OPEN_FILE_RO, b"x", size=240))
    assert header(out)[2] == ftp.OP_NAK and out[12] == ftp.ERR_INVALID_DATA_SIZE
    assert one(server, request(5, ftp.OP_OPEN_FILE_RO, b""))[12] == ftp.ERR_FILE_NOT_FOUND  # no path
    # a truncated payload (MAVLink 2 drops trailing zeros) is read as zero-padded
    short = request(5, ftp.OP_OPEN_FILE_RO, PARAMS, session=1)[:12 + len(PARAMS)]
    assert header(one(server, short))[2] == ftp.OP_ACK
    for n in range(12, 40):  # every prefix and garbage size/offset combination answers with one packet
        for opcode in range(0, 20):
            garbage = struct.pack(HEADER, 1, 1, opcode, 239, 0, 0, 0, 0xFFFFFFF0)[:n] + b"\xff" * (n - 12)
            assert len(server.handle(garbage, MAVPROXY, 0)) <= ftp.MAX_BURST_PACKETS
    assert server.counters["bad_requests"] == 1


def test_answer_is_addressed_to_the_sender_and_only_for_us():
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=230)
    server = no_files()
    msg = mav.file_transfer_protocol_encode(0, 1, 1, list(request(3, ftp.OP_LIST_DIRECTORY, b"/")))
    msg.pack(mav)  # sets the sender ids as a received message has them
    (reply,) = server.answer(msg, sysid=1, wall_s=0.0)
    assert (reply.target_system, reply.target_component) == (255, 230)
    assert header(bytes(reply.payload))[2] == ftp.OP_NAK
    msg_other = mav.file_transfer_protocol_encode(0, 2, 1, list(request(3, ftp.OP_LIST_DIRECTORY, b"/")))
    msg_other.pack(mav)
    assert server.answer(msg_other, sysid=1, wall_s=0.0) == []
