"""The autopilot's UDP MAVLink links to ground stations and offboard APIs (INTERFACES.md, "Ports").

Two links per instance, each one UDP socket:

* ``gcs``: bound to local ``18570 + i``, sends to the ground station at ``14550``;
* ``api``: bound to local ``14580 + i``, sends to the offboard API client (MAVSDK) at ``14540 + i``.

A packet is answered on the socket it came in on. Every address that sends us a valid MAVLink message
becomes a *peer* of that link: answers go to the sender, broadcasts (telemetry, STATUSTEXT) go to the
link's configured remote and to its live peers, so a client that sends first is served as well as one
that only listens.

Signing (``uam_sitl.contracts.signing``, INTERFACES.md "MAVLink signing and rate limits"): a link given a key signs
every frame it sends and accepts only frames signed with that key, newer than the last one of their
(link id, system, component) stream; unsigned frames (but RADIO_STATUS), wrong signatures and replays
are counted (``rx_unsigned``, ``rx_bad_signature``, ``rx_replay``), logged a few times, and dropped.
:attr:`Received.authenticated` says a message came signed with the link's key.

Robust parsing: every datagram is parsed on its own with a fresh parser state (a garbled datagram
cannot spoil the next one). Bad CRCs, malformed frames, unknown message ids and random bytes are
counted in :attr:`UdpLink.counters` and otherwise ignored. No I/O in the constructor: :meth:`open`.
"""

from __future__ import annotations

import errno
import logging
import socket
from dataclasses import dataclass

from uam_sitl.contracts.instance import Endpoints
from uam_sitl.contracts.logutil import LimitedLog
from uam_sitl.contracts.mav import COMP_AUTOPILOT, mavlink
from uam_sitl.contracts.signing import SIGNATURE_REFUSED, SigningKey, new_signing_mavlink
from uam_sitl.contracts.mavframe import Packed, encode, frame

log = logging.getLogger("autopilot.gcs_link")
_refusals = LimitedLog(log, first=5, every=1000)

MAX_DATAGRAM = 65535
MAX_PEERS = 8  # remembered senders per link (oldest forgotten first)
PEER_TIMEOUT_WALL_S = 10.0  # a peer silent this long (wall time) no longer gets broadcasts
MAX_DATAGRAMS_PER_READ = 256  # bound the work of one read so the plant step is never starved
# ... and its bytes: one datagram may pack thousands of frames, each parsed (and its signature checked)
MAX_BYTES_PER_READ = 16384
# telemetry of one step goes out as few datagrams of whole messages, as PX4's mavlink module fills
# its network buffer; below a 1500-byte Ethernet MTU so a datagram is never fragmented off loopback
MAX_TX_DATAGRAM = 1400
# the signing verdict of a refused frame -> the link's counter (a stale new stream is a replay too)
REFUSAL_COUNTERS = {"unsigned": "rx_unsigned", "bad_signature": "rx_bad_signature", "replay": "rx_replay",
                    "stale_stream": "rx_replay"}
LINK_IDS = {"gcs": 0, "api": 1}  # the link id our signed frames carry on each link


@dataclass(frozen=True)
class Received:
    """One valid MAVLink message and where it came from (``link`` name, sender ``addr``);
    ``authenticated``: it came signed with the link's key (always False on an unsigned link)."""

    msg: object
    link: "UdpLink"
    addr: tuple
    authenticated: bool = False


class UdpLink:
    """One UDP MAVLink link: a bound socket, a default remote and the peers that spoke to it.

    ``local`` and ``remote`` are ``(host, port)``; ``sysid``/``compid`` are ours (component 1);
    ``signing_key``: sign and check every frame with it (None: an unsigned link).
    """

    def __init__(self, name: str, local: tuple, remote: tuple, sysid: int, compid: int = COMP_AUTOPILOT,
                 *, max_peers: int = MAX_PEERS, peer_timeout_wall_s: float = PEER_TIMEOUT_WALL_S,
                 signing_key: SigningKey | None = None) -> None:
        self.name = name
        self.local = (str(local[0]), int(local[1]))
        self.remote = (str(remote[0]), int(remote[1]))
        self.sysid = sysid
        self.compid = compid
        self.max_peers = max_peers
        self.peer_timeout_wall_s = peer_timeout_wall_s
        self._sock: socket.socket | None = None
        link_id = LINK_IDS.get(name, 0)
        # encoder: our ids, this link's sequence numbers and signing clock
        self._tx = new_signing_mavlink(sysid, compid, signing_key, link_id)
        # parser (reset before every datagram) and signature check with its streams' timestamps
        self._rx = new_signing_mavlink(sysid, compid, signing_key, link_id)
        self._peers: dict[tuple, float] = {}  # addr -> last wall time heard
        self.counters = {
            "rx_datagrams": 0, "rx_messages": 0, "rx_bad_crc": 0, "rx_bad_frame": 0, "rx_unknown_msg": 0,
            "rx_errors": 0, "rx_unsigned": 0, "rx_bad_signature": 0, "rx_replay": 0, "tx_messages": 0,
            "tx_datagrams": 0, "tx_errors": 0,
        }

    # --- lifecycle ------------------------------------------------------------------------------
    def open(self) -> "UdpLink":
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            # no SO_REUSEADDR: a second vehicle on the same port must fail here, not share the traffic
            sock.bind(self.local)
        except OSError as exc:
            sock.close()
            raise OSError(exc.errno, f"{self.name} link: cannot bind UDP {self.local[0]}:{self.local[1]}: "
                                     f"{exc.strerror}") from exc
        sock.setblocking(False)
        # resolve a host name once (docker: --host sim), not on every datagram sent
        try:
            self.remote = (socket.gethostbyname(self.remote[0]), self.remote[1])
        except OSError as exc:
            log.warning("%s link: cannot resolve %s now (%s); sending will retry by name", self.name,
                        self.remote[0], exc)
        self._sock = sock
        log.info("%s link: local udp %s:%d, remote %s:%d", self.name, *self.local, *self.remote)
        return self

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def fileno(self) -> int:
        if self._sock is None:
            raise ValueError(f"{self.name} link is not open")
        return self._sock.fileno()

    @property
    def is_open(self) -> bool:
        return self._sock is not None

    @property
    def signed(self) -> bool:
        """Whether this link signs what it sends and accepts only signed frames."""
        return self._rx.signed

    def set_signing_secret(self, secret: bytes, initial_timestamp: int = 0) -> None:
        """Sign and check with ``secret`` (32 bytes) from now on (SETUP_SIGNING on a signed link)."""
        for mav in (self._tx, self._rx):
            mav.set_secret(bytes(secret), timestamp=int(initial_timestamp))

    # --- receive ----------------------------------------------------------------------------------
    def _reset_parser(self) -> None:
        rx = self._rx
        rx.buf = bytearray()
        rx.buf_index = 0
        rx.expected_length = mavlink.HEADER_LEN_V1 + 2
        rx.have_prefix_error = False

    def parse_datagram(self, data: bytes) -> list:
        """The valid MAVLink messages in one datagram; everything else is counted and dropped."""
        self._reset_parser()
        out = []
        try:
            msgs = self._rx.parse_buffer(data) or []
        except Exception as exc:  # noqa: BLE001 - a datagram must never take the process down
            self.counters["rx_errors"] += 1
            log.debug("%s link: unparsable datagram (%s)", self.name, exc)
            return out
        for m in msgs:
            if isinstance(m, mavlink.MAVLink_bad_data):
                reason = str(getattr(m, "reason", ""))
                if reason == SIGNATURE_REFUSED and self._rx.last_refusal in REFUSAL_COUNTERS:
                    self._count_refusal(self._rx.last_refusal, bytes(m.data))
                    continue
                self.counters["rx_bad_crc" if "CRC" in reason else "rx_bad_frame"] += 1
                log.debug("%s link: dropped bad frame: %s", self.name, reason)
            elif isinstance(m, mavlink.MAVLink_unknown):
                self.counters["rx_unknown_msg"] += 1
            else:
                out.append(m)
        return out

    def _count_refusal(self, verdict: str, frame: bytes) -> None:
        """A frame the signed link refused: counted, and logged a few times (never its content)."""
        counter = REFUSAL_COUNTERS[verdict]
        self.counters[counter] += 1
        sysid, compid, msgid = (frame[5], frame[6], int.from_bytes(frame[7:10], "little")) if len(frame) >= 10 \
            else (-1, -1, -1)
        _refusals.so_far(self.counters[counter], "%s link: dropped a frame of %d/%d (message %d): %s", self.name,
                         sysid, compid, msgid, verdict.replace("_", " "))

    def receive(self, wall_s: float) -> list[Received]:
        """Read the pending datagrams (at most ``MAX_DATAGRAMS_PER_READ`` and about ``MAX_BYTES_PER_READ``;
        the rest waits in the socket for the next loop turn) and return their messages."""
        out: list[Received] = []
        if self._sock is None:
            return out
        signed = self._rx.signed
        self._rx.follow_clock()  # a stream first heard now may be at most a minute behind the wall clock
        budget = MAX_BYTES_PER_READ
        for _ in range(MAX_DATAGRAMS_PER_READ):
            if budget <= 0:
                break
            try:
                data, addr = self._sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # e.g. ECONNREFUSED from an ICMP port-unreachable of an earlier send
                if exc.errno not in (errno.ECONNREFUSED, errno.EAGAIN):
                    self.counters["rx_errors"] += 1
                    log.debug("%s link: recvfrom: %s", self.name, exc)
                continue
            self.counters["rx_datagrams"] += 1
            budget -= len(data)
            msgs = self.parse_datagram(data)
            if not msgs:
                continue
            self.counters["rx_messages"] += len(msgs)
            self._note_peer(addr, wall_s)
            out.extend(Received(m, self, addr, signed and m.get_signed()) for m in msgs)
        return out

    def _note_peer(self, addr: tuple, wall_s: float) -> None:
        if addr not in self._peers and len(self._peers) >= self.max_peers:
            oldest = min(self._peers, key=self._peers.get)
            del self._peers[oldest]
        self._peers[addr] = wall_s

    def destinations(self, wall_s: float | None = None) -> list[tuple]:
        """Where a broadcast goes: the remote and the peers heard within the peer timeout."""
        dests = [self.remote]
        for addr, seen in list(self._peers.items()):
            if wall_s is not None and wall_s - seen > self.peer_timeout_wall_s:
                del self._peers[addr]
                continue
            if addr != self.remote:
                dests.append(addr)
        return dests

    # --- send ---------------------------------------------------------------------------------------
    def pack(self, msg) -> bytes:
        """Encode ``msg`` (a message, or a :class:`~uam_sitl.contracts.mavframe.Packed` one: its payload
        packed once for every link) as MAVLink 2 from our system/component with this link's sequence
        number."""
        tx = self._tx
        if type(msg) is Packed:
            if tx.signing.sign_outgoing:  # pymavlink's pack: it signs
                tx.follow_clock()
                buf = msg.msg.pack(tx)
            else:
                buf = frame(msg.plan, msg.body, tx.seq, tx.srcSystem, tx.srcComponent)
        else:
            tx.follow_clock()
            buf = encode(msg, tx)  # pymavlink's pack when the link signs
        tx.seq = (tx.seq + 1) % 256
        return buf

    def send(self, msg, addr: tuple | None = None, *, wall_s: float | None = None) -> None:
        """Send ``msg`` to ``addr``, or broadcast it (remote + live peers) when ``addr`` is None."""
        self.send_many((msg,), addr, wall_s=wall_s)

    def send_many(self, msgs, addr: tuple | None = None, *, wall_s: float | None = None) -> None:
        """Send ``msgs`` in order, packed back to back into datagrams of at most ``MAX_TX_DATAGRAM``
        bytes (a MAVLink receiver parses every frame of a datagram), to ``addr`` or broadcast."""
        if self._sock is None or not msgs:
            return
        datagrams, current, count = [], b"", 0
        for msg in msgs:
            buf = self.pack(msg)
            if current and len(current) + len(buf) > MAX_TX_DATAGRAM:
                datagrams.append((current, count))
                current, count = b"", 0
            current += buf
            count += 1
        datagrams.append((current, count))
        for dest in ([addr] if addr is not None else self.destinations(wall_s)):
            for data, n in datagrams:
                try:
                    self._sock.sendto(data, dest)
                    self.counters["tx_messages"] += n
                    self.counters["tx_datagrams"] += 1
                except OSError as exc:  # nobody listening, buffer full: telemetry is best effort
                    self.counters["tx_errors"] += 1
                    log.debug("%s link: sendto %s: %s", self.name, dest, exc)


class GcsLinks:
    """The ``gcs`` and ``api`` links of one instance (see the module docstring), each signed with its
    key (``gcs_key``, ``api_key``; None: unsigned)."""

    def __init__(self, ep: Endpoints, *, bind_host: str | None = None, gcs_key: SigningKey | None = None,
                 api_key: SigningKey | None = None) -> None:
        local_host = bind_host or ep.udp_bind_host
        self.gcs = UdpLink("gcs", (local_host, ep.gcs_local_port), ep.gcs_target, ep.sysid, signing_key=gcs_key)
        self.api = UdpLink("api", (local_host, ep.api_local_port), ep.api_target, ep.sysid, signing_key=api_key)
        self.links = (self.gcs, self.api)

    def open(self) -> "GcsLinks":
        try:
            for link in self.links:
                link.open()
        except OSError:
            self.close()
            raise
        return self

    def close(self) -> None:
        for link in self.links:
            link.close()

    def broadcast(self, msg, wall_s: float | None = None) -> None:
        for link in self.links:
            link.send(msg, wall_s=wall_s)

    @property
    def counters(self) -> dict:
        return {f"{link.name}.{k}": v for link in self.links for k, v in link.counters.items()}
