"""MAVLink FTP (FILE_TRANSFER_PROTOCOL) for read-only files made on demand; every request answered at once.

The vehicle has no file system. Its one file is the parameter list, ``@PARAM/param.pck``
(``autopilot.param_file``), which MAVProxy fetches before it falls back to PARAM_REQUEST_LIST. What
:class:`FtpServer` serves is whatever its ``open_read_only(path)`` returns: the bytes of the file,
packed when a session opens it (every read of that session sees the same bytes), or None for no
such file. Ground stations that ask for anything else (QGroundControl asks for component metadata)
get a NAK at once and use the plain protocols without waiting out their FTP timeout.

Payload (the 251 bytes of FILE_TRANSFER_PROTOCOL.payload, little-endian, MAVLink FTP spec):
seq u16, session u8, opcode u8, size u8, req_opcode u8, burst_complete u8, padding u8, offset u32,
data[239]. An answer's seq is the request's + 1 (mod 2^16; each further packet of a burst + 1
more), its session the request's, its req_opcode the request's opcode.

What is answered how:

* OpenFileRO: ACK with the file size (u32) as data, the session (the client's session byte, kept
  per client system/component) now reads that file; FileNotFound for a path with no file; Fail for
  a path whose query cannot be answered; NoSessionsAvailable when ``max_sessions`` are open (a
  session idle for ``idle_s`` of wall time is closed to make room first).
* ReadFile: ``size`` bytes (0 or more than 239: 239) from ``offset``; BurstReadFile: packets of
  ``size`` bytes (ArduPilot's extension; 0 or more than 239: 239) from ``offset``, at most
  ``MAX_BURST_PACKETS``, the last one with burst_complete = 1 (a short last packet ends the file);
  both EndOfFile for an offset at or beyond the end, InvalidSession on a session that is not open.
* TerminateSession closes the session, ResetSessions all of this client's: both ACKed, also when
  there is nothing to close (closing is idempotent).
* CreateFile, OpenFileWO, RemoveFile, TruncateFile, Rename naming a served file: FileProtected
  (read-only); every other request naming a path: FileNotFound; WriteFile: InvalidSession (no file
  is ever open for writing); any other opcode: UnknownCommand; ``size`` above 239: InvalidDataSize.
* A payload too short for the header, and ACK/NAK packets (answers are not answered): no answer.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Callable

from uam_sitl.contracts.mav import mavlink

HEADER = struct.Struct("<HBBBBBBI")
PAYLOAD_LEN = 251
MAX_DATA = PAYLOAD_LEN - HEADER.size  # 239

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
ERR_FAIL = 1
ERR_INVALID_DATA_SIZE = 3
ERR_INVALID_SESSION = 4
ERR_NO_SESSIONS_AVAILABLE = 5
ERR_END_OF_FILE = 6
ERR_UNKNOWN_COMMAND = 7
ERR_FILE_PROTECTED = 9
ERR_FILE_NOT_FOUND = 10

PATH_REQUESTS = (OP_LIST_DIRECTORY, OP_OPEN_FILE_RO, OP_CREATE_FILE, OP_REMOVE_FILE, OP_CREATE_DIRECTORY,
                 OP_REMOVE_DIRECTORY, OP_OPEN_FILE_WO, OP_TRUNCATE_FILE, OP_RENAME, OP_CALC_FILE_CRC32)
WRITE_REQUESTS = (OP_CREATE_FILE, OP_OPEN_FILE_WO, OP_REMOVE_FILE, OP_TRUNCATE_FILE, OP_RENAME)

MAX_SESSIONS = 4  # open read sessions, over all clients
SESSION_IDLE_S = 10.0  # wall s without a request after which a session may be closed for a new one
MAX_BURST_PACKETS = 32  # packets per BurstReadFile (7.6 kB at 239 bytes); the client asks for more


@dataclass
class _Session:
    data: bytes
    last_wall_s: float


@dataclass
class FtpServer:
    """The FTP server of one vehicle. ``open_read_only(path) -> bytes | None`` makes a file's bytes
    (raises ValueError for a path it cannot answer). State: the open sessions, keyed by (client
    system id, client component id, session byte). Counters in :attr:`counters`."""

    open_read_only: Callable[[str], bytes | None]
    max_sessions: int = MAX_SESSIONS
    idle_s: float = SESSION_IDLE_S
    sessions: dict = field(default_factory=dict)
    counters: dict = field(default_factory=lambda: {
        "requests": 0, "acks": 0, "naks": 0, "files_opened": 0, "bytes_read": 0, "bad_requests": 0})

    # --- one request ----------------------------------------------------------------------------------
    def handle(self, request: bytes, client: tuple[int, int], wall_s: float) -> list[bytes]:
        """The answer payloads (``PAYLOAD_LEN`` bytes each, in order) to one request payload from
        ``client`` = (system id, component id) at ``wall_s`` (monotonic s); empty for no answer."""
        if len(request) < HEADER.size:
            self.counters["bad_requests"] += 1
            return []
        request = bytes(request).ljust(PAYLOAD_LEN, b"\0")
        seq, session, opcode, size, _req, _burst, _pad, offset = HEADER.unpack_from(request)
        if opcode in (OP_ACK, OP_NAK):
            return []
        self.counters["requests"] += 1
        key = (client[0], client[1], session)
        if size > MAX_DATA:
            self.counters["bad_requests"] += 1
            return [self._nak(seq, session, opcode, ERR_INVALID_DATA_SIZE)]
        data = request[HEADER.size:HEADER.size + size]
        if opcode == OP_OPEN_FILE_RO:
            return [self._open(seq, key, _path(data), wall_s)]
        if opcode in (OP_READ_FILE, OP_BURST_READ_FILE):
            open_session = self.sessions.get(key)
            if open_session is None:
                return [self._nak(seq, session, opcode, ERR_INVALID_SESSION)]
            open_session.last_wall_s = wall_s
            block = size if 0 < size <= MAX_DATA else MAX_DATA
            if offset >= len(open_session.data):
                return [self._nak(seq, session, opcode, ERR_END_OF_FILE, offset)]
            if opcode == OP_READ_FILE:
                return [self._data(seq + 1, session, opcode, offset, open_session.data[offset:offset + block], 0)]
            return self._burst(seq, session, offset, open_session.data, block)
        if opcode == OP_TERMINATE_SESSION:
            self.sessions.pop(key, None)
            return [self._ack(seq, session, opcode)]
        if opcode == OP_RESET_SESSIONS:
            for k in [k for k in self.sessions if k[:2] == key[:2]]:
                del self.sessions[k]
            return [self._ack(seq, session, opcode)]
        if opcode in PATH_REQUESTS:
            served = opcode in WRITE_REQUESTS and self._exists(_path(data))
            return [self._nak(seq, session, opcode, ERR_FILE_PROTECTED if served else ERR_FILE_NOT_FOUND)]
        if opcode == OP_WRITE_FILE:
            return [self._nak(seq, session, opcode, ERR_INVALID_SESSION)]
        return [self._nak(seq, session, opcode, ERR_UNKNOWN_COMMAND)]

    def _open(self, seq: int, key: tuple, path: str, wall_s: float) -> bytes:
        session = key[2]
        try:
            content = self.open_read_only(path)
        except ValueError:
            return self._nak(seq, session, OP_OPEN_FILE_RO, ERR_FAIL)
        if content is None:
            return self._nak(seq, session, OP_OPEN_FILE_RO, ERR_FILE_NOT_FOUND)
        if key not in self.sessions and len(self.sessions) >= self.max_sessions:
            idle = [k for k, s in self.sessions.items() if wall_s - s.last_wall_s >= self.idle_s]
            if not idle:
                return self._nak(seq, session, OP_OPEN_FILE_RO, ERR_NO_SESSIONS_AVAILABLE)
            del self.sessions[min(idle, key=lambda k: self.sessions[k].last_wall_s)]
        # the same session opened again (a retry whose ACK was lost) reads the file packed now
        self.sessions[key] = _Session(content, wall_s)
        self.counters["files_opened"] += 1
        return self._data(seq + 1, session, OP_OPEN_FILE_RO, 0, struct.pack("<I", len(content)), 0)

    def _exists(self, path: str) -> bool:
        try:
            return self.open_read_only(path) is not None
        except ValueError:
            return True  # the file exists, the query is what is wrong

    def _burst(self, seq: int, session: int, offset: int, content: bytes, block: int) -> list[bytes]:
        out = []
        while offset < len(content) and len(out) < MAX_BURST_PACKETS:
            chunk = content[offset:offset + block]
            last = offset + len(chunk) >= len(content) or len(out) == MAX_BURST_PACKETS - 1
            out.append(self._data(seq + 1 + len(out), session, OP_BURST_READ_FILE, offset, chunk, int(last)))
            offset += len(chunk)
        return out

    # --- answers --------------------------------------------------------------------------------------
    def _data(self, seq: int, session: int, req_opcode: int, offset: int, data: bytes, burst_complete: int) -> bytes:
        self.counters["acks"] += 1
        if req_opcode in (OP_READ_FILE, OP_BURST_READ_FILE):
            self.counters["bytes_read"] += len(data)
        return _payload(seq, session, OP_ACK, req_opcode, offset, data, burst_complete)

    def _ack(self, seq: int, session: int, req_opcode: int) -> bytes:
        return self._data(seq + 1, session, req_opcode, 0, b"", 0)

    def _nak(self, seq: int, session: int, req_opcode: int, error: int, offset: int = 0) -> bytes:
        self.counters["naks"] += 1
        return _payload(seq + 1, session, OP_NAK, req_opcode, offset, bytes([error]), 0)

    # --- messages -------------------------------------------------------------------------------------
    def answer(self, msg, sysid: int, wall_s: float) -> list:
        """The FILE_TRANSFER_PROTOCOL answers to ``msg`` (addressed to the sender), none when ``msg``
        is not for ``sysid`` (target_system 0 or ours) or needs no answer."""
        if int(msg.target_system) not in (0, sysid):
            return []
        client = (msg.get_srcSystem(), msg.get_srcComponent())
        return [mavlink.MAVLink_file_transfer_protocol_message(0, client[0], client[1], list(p))
                for p in self.handle(bytes(msg.payload), client, wall_s)]


def _payload(seq: int, session: int, opcode: int, req_opcode: int, offset: int, data: bytes,
             burst_complete: int) -> bytes:
    header = HEADER.pack(seq & 0xFFFF, session, opcode, len(data), req_opcode, burst_complete, 0, offset)
    return (header + data).ljust(PAYLOAD_LEN, b"\0")


def _path(data: bytes) -> str:
    """The path a request names: its data up to the first NUL, ASCII ('' when it is not ASCII)."""
    try:
        return data.split(b"\0", 1)[0].decode("ascii")
    except UnicodeDecodeError:
        return ""
