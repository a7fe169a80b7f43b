"""The MAVLink parameter protocol over an ``autopilot.params.ParamStore``.

* PARAM_REQUEST_LIST: every parameter as PARAM_VALUE, paced (``PACE_PER_POLL`` per loop turn, at most
  one turn per ``PACE_WALL_S``) so a burst does not overflow a client's socket buffer;
* PARAM_REQUEST_READ: by name (``param_index = -1``) or by index; unknown -> STATUSTEXT, no value;
* PARAM_SET: a ``param_type`` other than the parameter's is refused (PARAM_VALUE of the value in
  force, counted as ``param_type_mismatch``, logged a few times), as PX4 answers it; otherwise the
  store decides; the answer is always one PARAM_VALUE with the value in force (the new one, or the
  old one when refused, plus a STATUSTEXT with the reason); an accepted change is also announced on
  the other links. An unknown name gets a STATUSTEXT only (there is no value to report), as PX4 does.

Integers use PX4's byte-wise encoding (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE): an INT32's four
little-endian bytes travel in the float ``param_value`` field (:func:`encode_value`/:func:`decode_value`).
A REAL32 read as an INT32's bytes (or the reverse) would be another number altogether (1e-45 is
the INT32 1), hence the type check before decoding.

:func:`load_notices`: what the parameter file gave at start (moved aside, entries skipped, values
carried over from an earlier run), as STATUSTEXTs for each ground station that connects.
"""

from __future__ import annotations

import logging
import math
from collections import deque

from uam_sitl.contracts.logutil import LimitedLog
from uam_sitl.contracts.mav import decode_param_value, encode_param_value, mavlink

log = logging.getLogger("autopilot.param_protocol")
_type_log = LimitedLog(log, first=5, every=1000)

PACE_PER_POLL = 8  # PARAM_VALUEs sent per loop turn while a list is being sent
PACE_WALL_S = 0.002  # at least this long (wall) between two turns -> <= 4000 values/s


def _param_id(raw) -> str:
    if isinstance(raw, (bytes, bytearray)):
        raw = raw.split(b"\x00", 1)[0].decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0]


class ParamProtocol:
    """Serves one ParamStore to the links. ``send(reply, msg)`` answers a requester; ``statustext(sev,
    text)`` reaches every link; ``announce(reply, msg)`` tells the *other* links about an accepted
    change (as PX4 does, so a second ground station's parameter cache stays right). Counters in
    :attr:`counters`."""

    def __init__(self, store, send, statustext, announce=None) -> None:
        self.store = store
        self._send = send
        self._announce = announce
        self._statustext = statustext
        self._queue: deque = deque()  # (reply, index) still to send for PARAM_REQUEST_LIST
        self._last_pace_wall = -math.inf
        self.counters = {"param_lists": 0, "param_reads": 0, "param_sets": 0, "param_refused": 0,
                         "param_unknown": 0, "param_type_mismatch": 0, "param_values_sent": 0}

    def value_message(self, name: str):
        store = self.store
        ptype = store.param_type(name)
        return mavlink.MAVLink_param_value_message(
            name.encode("ascii"), encode_param_value(store.get(name), ptype), ptype, store.count, store.index(name))

    def _send_value(self, reply, name: str) -> None:
        self._send(reply, self.value_message(name))
        self.counters["param_values_sent"] += 1

    # --- messages --------------------------------------------------------------------------------------
    def handle(self, msg, reply) -> bool:
        """Handle a PARAM_* message; False when ``msg`` is not one of ours."""
        t = msg.get_type()
        if t == "PARAM_REQUEST_LIST":
            self.counters["param_lists"] += 1
            # a repeated request restarts this requester's list instead of doubling it
            self._queue = deque(item for item in self._queue if item[0].addr != reply.addr)
            self._queue.extend((reply, i) for i in range(self.store.count))
            return True
        if t == "PARAM_REQUEST_READ":
            self.counters["param_reads"] += 1
            name = self._resolve(msg.param_id, msg.param_index)
            if name is None:
                self.counters["param_unknown"] += 1
                self._statustext(mavlink.MAV_SEVERITY_WARNING,
                                 f"Param read: unknown {_param_id(msg.param_id) or msg.param_index}")
                return True
            self._send_value(reply, name)
            return True
        if t == "PARAM_SET":
            self._handle_set(msg, reply)
            return True
        return False

    def _resolve(self, raw_id, index: int) -> str | None:
        if index is not None and index >= 0:
            try:
                return self.store.name_at(int(index))
            except IndexError:
                return None
        name = _param_id(raw_id)
        return name if name in self.store else None

    def _handle_set(self, msg, reply) -> None:
        self.counters["param_sets"] += 1
        name = _param_id(msg.param_id)
        if name not in self.store:
            self.counters["param_unknown"] += 1
            log.warning("PARAM_SET of unknown parameter %r", name)
            self._statustext(mavlink.MAV_SEVERITY_WARNING, f"Param set: unknown {name}"[:50])
            return
        ptype = self.store.param_type(name)
        if msg.param_type != ptype:
            n = self.counters["param_type_mismatch"] = self.counters["param_type_mismatch"] + 1
            _type_log.so_far(n, "PARAM_SET %s refused: param_type %d, the parameter's is %d", name,
                             msg.param_type, ptype)
            self._send_value(reply, name)  # the value in force, unchanged
            return
        value = decode_param_value(msg.param_value, ptype)
        accepted, _now, reason = self.store.set(name, value)
        if not accepted:
            self.counters["param_refused"] += 1
            self._statustext(mavlink.MAV_SEVERITY_WARNING, f"Param refused: {reason}")  # chunked when long
        self._send_value(reply, name)  # the value in force: new, or the old one when refused
        if accepted and self._announce is not None:
            self._announce(reply, self.value_message(name))

    # --- pacing ------------------------------------------------------------------------------------------
    @property
    def busy(self) -> bool:
        """True while a list is being sent (the loop should come back soon)."""
        return bool(self._queue)

    def poll(self, wall_s: float) -> None:
        """Send the next few PARAM_VALUEs of pending lists."""
        if not self._queue or wall_s - self._last_pace_wall < PACE_WALL_S:
            return
        self._last_pace_wall = wall_s
        for _ in range(PACE_PER_POLL):
            if not self._queue:
                break
            reply, index = self._queue.popleft()
            self._send_value(reply, self.store.name_at(index))


def load_notices(store) -> list[tuple[int, str]]:
    """(MAV_SEVERITY, text) of what ``store.load()`` found: a file moved aside (error), entries
    skipped (warning), values carried over from an earlier run (notice, names and values)."""
    out = []
    if store.load_error is not None:
        out.append((mavlink.MAV_SEVERITY_ERROR, f"Params: {store.load_error}"))
    if store.load_skipped:
        out.append((mavlink.MAV_SEVERITY_WARNING,
                    f"Params: {len(store.load_skipped)} stored value(s) skipped: {store.load_skipped[0]}"))
    if store.carried_over:
        listed = " ".join(f"{n}={v:g}" for n, v in store.carried_over.items())
        out.append((mavlink.MAV_SEVERITY_NOTICE, f"Params carried over from {store.path}: {listed}"))
    return out
