"""MAVLink FTP without files (``autopilot.ftp``): every request answered at once, in the FTP payload format."""

from __future__ import annotations

import struct

from autopilot import ftp
from uam_sitl.contracts.mav import mavlink

HEADER = "<HBBBBBBI"  # seq, session, opcode, size, req_opcode, burst_complete, padding, offset


def request(seq: int, opcode: int, data: bytes = b"", session: int = 0) -> bytes:
    return (struct.pack(HEADER, seq, session, opcode, len(data), 0, 0, 0, 0) + data).ljust(251, b"\0")


def header(payload: bytes) -> tuple:
    return struct.unpack_from(HEADER, payload)


def test_open_of_mavproxys_parameter_file_is_naked_file_not_found():
    name = b"@PARAM/param.pck?withdefaults=1"
    out = ftp.answer_payload(request(41, ftp.OP_OPEN_FILE_RO, name, session=132))
    assert len(out) == 251
    seq, session, opcode, size, req_opcode, _burst, _pad, offset = header(out)
    assert (seq, session, opcode, size, req_opcode, offset) == (42, 132, ftp.OP_NAK, 1, ftp.OP_OPEN_FILE_RO, 0)
    assert out[12] == ftp.ERR_FILE_NOT_FOUND


def test_session_requests_acks_and_unknown_opcodes():
    acked = header(ftp.answer_payload(request(7, ftp.OP_TERMINATE_SESSION)))
    assert acked[2:5] == (ftp.OP_ACK, 0, ftp.OP_TERMINATE_SESSION)
    assert header(ftp.answer_payload(request(7, ftp.OP_RESET_SESSIONS)))[2] == ftp.OP_ACK
    out = ftp.answer_payload(request(7, ftp.OP_BURST_READ_FILE))
    assert header(out)[2] == ftp.OP_NAK and out[12] == ftp.ERR_INVALID_SESSION
    out = ftp.answer_payload(request(0xFFFF, 99))
    assert header(out)[0] == 0 and header(out)[2] == ftp.OP_NAK and out[12] == ftp.ERR_UNKNOWN_COMMAND
    assert ftp.answer_payload(request(7, ftp.OP_NAK)) is None  # answers are not answered
    assert ftp.answer_payload(b"\x01\x02") is None


def test_answer_is_addressed_to_the_sender_and_only_for_us():
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=230)
    msg = mav.file_transfer_protocol_encode(0, 1, 1, list(request(3, ftp.OP_LIST_DIRECTORY, b"/")))
    msg.pack(mav)  # sets the sender ids as a received message has them
    reply = ftp.answer(msg, sysid=1)
    assert (reply.target_system, reply.target_component) == (255, 230)
    assert header(bytes(reply.payload))[2] == ftp.OP_NAK
    msg_other = mav.file_transfer_protocol_encode(0, 2, 1, list(request(3, ftp.OP_LIST_DIRECTORY, b"/")))
    msg_other.pack(mav)
    assert ftp.answer(msg_other, sysid=1) is None
