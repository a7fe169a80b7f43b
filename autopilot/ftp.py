"""MAVLink FTP (FILE_TRANSFER_PROTOCOL) without a file system: every request is answered at once.

This vehicle has no files. Ground stations that try FTP first (MAVProxy fetches
``@PARAM/param.pck`` before PARAM_REQUEST_LIST, QGroundControl asks for component metadata) would
otherwise wait out their FTP timeout; an immediate answer lets them fall back to the plain
protocols at once. Session resets and terminations are acknowledged (there is nothing to close),
every other request gets a NAK: FileNotFound for requests that name a path, InvalidSession for
requests on a session (none is ever opened), UnknownCommand for the rest.

Payload (the 251 bytes of FILE_TRANSFER_PROTOCOL.payload, little-endian, MAVLink FTP spec):
seq u16, session u8, opcode u8, size u8, req_opcode u8, burst_complete u8, padding u8, offset u32,
data[239]. The answer's seq is the request's + 1 (mod 2^16), its req_opcode the request's opcode.
"""

from __future__ import annotations

import struct

from uam_sitl.contracts.mav import mavlink

HEADER = struct.Struct("<HBBBBBBI")
PAYLOAD_LEN = 251

# opcodes
OP_TERMINATE_SESSION = 1
OP_RESET_SESSIONS = 2
OP_LIST_DIRECTORY = 3
OP_OPEN_FILE_RO = 4
OP_READ_FILE = 5
OP_CREATE_FILE = 6
OP_WRITE_FILE = 7
OP_REMOVE_FILE = 8
OP_CREATE_DIRECTORY = 9
OP_REMOVE_DIRECTORY = 10
OP_OPEN_FILE_WO = 11
OP_TRUNCATE_FILE = 12
OP_RENAME = 13
OP_CALC_FILE_CRC32 = 14
OP_BURST_READ_FILE = 15
OP_ACK = 128
OP_NAK = 129

# NAK error codes (first data byte)
ERR_INVALID_SESSION = 4
ERR_UNKNOWN_COMMAND = 7
ERR_FILE_NOT_FOUND = 10

ACKED = (OP_TERMINATE_SESSION, OP_RESET_SESSIONS)
PATH_REQUESTS = (OP_LIST_DIRECTORY, OP_OPEN_FILE_RO, OP_CREATE_FILE, OP_REMOVE_FILE, OP_CREATE_DIRECTORY,
                 OP_REMOVE_DIRECTORY, OP_OPEN_FILE_WO, OP_TRUNCATE_FILE, OP_RENAME, OP_CALC_FILE_CRC32)
SESSION_REQUESTS = (OP_READ_FILE, OP_WRITE_FILE, OP_BURST_READ_FILE)


def answer_payload(request: bytes) -> bytes | None:
    """The FTP answer (``PAYLOAD_LEN`` bytes) to one request payload; None for a payload too short
    to hold a header or for an ACK/NAK (answers are not answered)."""
    if len(request) < HEADER.size:
        return None
    seq, session, opcode, _size, _req, _burst, _pad, _offset = HEADER.unpack_from(request)
    if opcode in (OP_ACK, OP_NAK):
        return None
    if opcode in ACKED:
        result, data = OP_ACK, b""
    elif opcode in PATH_REQUESTS:
        result, data = OP_NAK, bytes([ERR_FILE_NOT_FOUND])
    elif opcode in SESSION_REQUESTS:
        result, data = OP_NAK, bytes([ERR_INVALID_SESSION])
    else:
        result, data = OP_NAK, bytes([ERR_UNKNOWN_COMMAND])
    header = HEADER.pack((seq + 1) & 0xFFFF, session, result, len(data), opcode, 0, 0, 0)
    return (header + data).ljust(PAYLOAD_LEN, b"\0")


def answer(msg, sysid: int):
    """The FILE_TRANSFER_PROTOCOL answer to ``msg`` (addressed to the sender), or None when ``msg``
    is not for ``sysid`` (target_system 0 or ours) or needs no answer."""
    if int(msg.target_system) not in (0, sysid):
        return None
    payload = answer_payload(bytes(msg.payload))
    if payload is None:
        return None
    return mavlink.MAVLink_file_transfer_protocol_message(
        0, msg.get_srcSystem(), msg.get_srcComponent(), list(payload))
