"""The MAVLink mission protocol (INT messages) over the vehicle's mission store.

Upload (GCS -> vehicle): MISSION_COUNT -> MISSION_REQUEST_INT(0..n-1), each answered by a
MISSION_ITEM_INT (a float MISSION_ITEM is accepted too and converted) -> MISSION_ACK with ACCEPTED or
the store's MAV_MISSION_RESULT. The vehicle drives the transfer and re-requests an item after
``ITEM_TIMEOUT_WALL_S`` of silence, ``MAX_RETRIES`` times, then gives up with MISSION_ACK
OPERATION_CANCELLED (timeouts on *wall* time: the client lives on wall time). A count of 0 clears.

* an item with the previous sequence number (a duplicate) is ignored and the expected one
  re-requested; any other out-of-sequence item gets MISSION_ACK INVALID_SEQUENCE and the expected one
  is requested again (the transfer stays open);
* a second MISSION_COUNT while an upload runs: from the same partner it restarts the upload (the
  partner evidently started over, e.g. after losing our request); from another one it is refused with
  MISSION_ACK DENIED and the running upload goes on;
* mission types: MISSION, FENCE and RALLY are served alike, each by its store (``stores``: the
  mission store, ``autopilot.geofence.GeofenceStore``, ``RallyStore``); any other type gets MISSION_ACK
  MAV_MISSION_UNSUPPORTED at once, for an upload, a download and a clear, as do the partial-list
  messages (MISSION_REQUEST_PARTIAL_LIST, MISSION_WRITE_PARTIAL_LIST). MISSION_CLEAR_ALL with
  MAV_MISSION_TYPE_ALL clears all three. A refused upload is answered with the store's result and a
  STATUSTEXT naming the first bad item; ``on_stored(mission_type)`` is called after a FENCE or RALLY
  upload or clear was accepted (the autopilot writes its file then).

Download (vehicle -> GCS): MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT *and* the old
MISSION_REQUEST (answered with MISSION_ITEM_INT, as PX4 does) -> MISSION_ITEM_INT; a request beyond
the list gets MISSION_ACK INVALID_SEQUENCE. MISSION_CLEAR_ALL -> MISSION_ACK. MISSION_SET_CURRENT ->
MISSION_CURRENT (STATUSTEXT when refused), as does MAV_CMD_DO_SET_MISSION_CURRENT (224, through the
command handler: :meth:`MissionProtocol.set_current_command`). MISSION_CURRENT / MISSION_ITEM_REACHED events come from the
vehicle and are broadcast by the autopilot.

Coordinates travel as MISSION_ITEM_INT carries them (``autopilot.mission`` docstring): global frames
x/y in degE7, MAV_FRAME_LOCAL_NED x/y in metres * 1e4, z in metres.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

from uam_sitl.contracts.mav import mavlink

from .mission import MissionItem

log = logging.getLogger("autopilot.mission_protocol")

ITEM_TIMEOUT_WALL_S = 0.25
MAX_RETRIES = 5
MAX_ITEMS = 1000
MISSION = mavlink.MAV_MISSION_TYPE_MISSION
FENCE = mavlink.MAV_MISSION_TYPE_FENCE
RALLY = mavlink.MAV_MISSION_TYPE_RALLY
ALL_TYPES = mavlink.MAV_MISSION_TYPE_ALL
TYPE_NAMES = {MISSION: "Mission", FENCE: "Geofence", RALLY: "Rally"}

_LOCAL_FRAMES = (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_ENU, mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
                 mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED, mavlink.MAV_FRAME_MISSION,
                 mavlink.MAV_FRAME_LOCAL_FRD, mavlink.MAV_FRAME_LOCAL_FLU, mavlink.MAV_FRAME_BODY_FRD)


def item_from_msg(msg) -> MissionItem:
    """MISSION_ITEM_INT as is; a float MISSION_ITEM converted to the INT representation
    (global: degrees -> degE7; local: metres -> metres * 1e4). ValueError for non-finite numbers."""
    if msg.get_type() == "MISSION_ITEM":
        for v in (msg.x, msg.y):
            if not math.isfinite(v):
                raise ValueError("non-finite x/y")
        scale = 1e4 if msg.frame in _LOCAL_FRAMES else 1e7
        x, y = int(round(msg.x * scale)), int(round(msg.y * scale))
    else:
        x, y = int(msg.x), int(msg.y)
    return MissionItem(seq=int(msg.seq), frame=int(msg.frame), command=int(msg.command), current=int(msg.current),
                       autocontinue=int(msg.autocontinue), param1=float(msg.param1), param2=float(msg.param2),
                       param3=float(msg.param3), param4=float(msg.param4), x=x, y=y, z=float(msg.z),
                       mission_type=int(getattr(msg, "mission_type", MISSION)))


def item_message(item: MissionItem, target_system: int, target_component: int):
    """A stored item as MISSION_ITEM_INT for ``target``."""
    return mavlink.MAVLink_mission_item_int_message(
        target_system, target_component, item.seq, item.frame, item.command, item.current, item.autocontinue,
        item.param1, item.param2, item.param3, item.param4, int(item.x), int(item.y), float(item.z),
        item.mission_type)


@dataclass
class _Upload:
    reply: object  # the Received message that started it (link, addr, sender ids)
    partner: tuple  # (sysid, compid)
    count: int
    expected: int = 0
    items: list = field(default_factory=list)
    last_request_wall: float = 0.0
    retries: int = 0
    mission_type: int = MISSION


class MissionProtocol:
    """Serves the vehicle's mission store (``vehicle.mission``). ``send(reply, msg)`` answers a
    requester, ``broadcast(msg)`` and ``statustext(severity, text)`` reach every link,
    ``mission_current()`` returns the MISSION_CURRENT message to broadcast after a change, ``time_us()``
    the current sim time (stamps the store's events); ``fence_store``/``rally_store``: the stores of
    mission_type FENCE and RALLY (None: that type is refused as unsupported)."""

    def __init__(self, mission_store, send, broadcast, statustext, mission_current, time_us=lambda: 0, *,
                 fence_store=None, rally_store=None, on_stored=None) -> None:
        self.store = mission_store
        self.stores = {MISSION: mission_store}
        if fence_store is not None:
            self.stores[FENCE] = fence_store
        if rally_store is not None:
            self.stores[RALLY] = rally_store
        self._on_stored = on_stored or (lambda _mtype: None)
        self._time_us = time_us
        self._send = send
        self._broadcast = broadcast
        self._statustext = statustext
        self._mission_current = mission_current
        self._upload: _Upload | None = None
        self.counters = {"uploads": 0, "uploads_accepted": 0, "uploads_rejected": 0, "uploads_timed_out": 0,
                         "item_rerequests": 0, "out_of_sequence": 0, "downloads": 0, "items_sent": 0,
                         "clears": 0, "set_current": 0, "bad_requests": 0, "unsupported_type": 0}

    @property
    def upload_in_progress(self) -> bool:
        return self._upload is not None

    # --- helpers -----------------------------------------------------------------------------------
    @staticmethod
    def _sender(reply) -> tuple:
        return reply.msg.get_srcSystem(), reply.msg.get_srcComponent()

    def _ack(self, reply, result: int, mission_type: int = MISSION) -> None:
        sysid, compid = self._sender(reply)
        self._send(reply, mavlink.MAVLink_mission_ack_message(sysid, compid, result, mission_type))

    def _request(self, up: _Upload, wall_s: float) -> None:
        sysid, compid = up.partner
        self._send(up.reply, mavlink.MAVLink_mission_request_int_message(sysid, compid, up.expected,
                                                                         up.mission_type))
        up.last_request_wall = wall_s

    # --- messages --------------------------------------------------------------------------------------
    def handle(self, reply, wall_s: float) -> bool:
        """Handle a MISSION_* message in ``reply.msg``; False when it is not one of ours."""
        msg = reply.msg
        t = msg.get_type()
        handler = {
            "MISSION_COUNT": self._on_count,
            "MISSION_ITEM_INT": self._on_item,
            "MISSION_ITEM": self._on_item,
            "MISSION_REQUEST_LIST": self._on_request_list,
            "MISSION_REQUEST_INT": self._on_request,
            "MISSION_REQUEST": self._on_request,
            "MISSION_CLEAR_ALL": self._on_clear,
            "MISSION_SET_CURRENT": self._on_set_current,
            "MISSION_ACK": self._on_ack,
            "MISSION_REQUEST_PARTIAL_LIST": self._on_partial,
            "MISSION_WRITE_PARTIAL_LIST": self._on_partial,
        }.get(t)
        if handler is None:
            return False
        handler(reply, wall_s)
        return True

    def _on_count(self, reply, wall_s: float) -> None:
        msg = reply.msg
        mtype = int(getattr(msg, "mission_type", MISSION))
        store = self.stores.get(mtype)
        if store is None:
            self._unsupported(reply, mtype)
            return
        partner = self._sender(reply)
        if self._upload is not None and self._upload.partner != partner:
            self.counters["uploads_rejected"] += 1
            self._ack(reply, mavlink.MAV_MISSION_DENIED, mtype)
            self._statustext(mavlink.MAV_SEVERITY_WARNING, "Mission upload refused: another one in progress")
            return
        self.counters["uploads"] += 1
        count = int(msg.count)
        if count > MAX_ITEMS:
            self._upload = None
            self.counters["uploads_rejected"] += 1
            self._ack(reply, mavlink.MAV_MISSION_NO_SPACE, mtype)
            self._statustext(mavlink.MAV_SEVERITY_WARNING,
                             f"{TYPE_NAMES[mtype]} refused: {count} items > {MAX_ITEMS}")
            return
        if count == 0:
            self._upload = None
            store.clear(self._time_us())
            self.counters["uploads_accepted"] += 1
            self._ack(reply, mavlink.MAV_MISSION_ACCEPTED, mtype)
            self._stored(mtype)
            return
        self._upload = _Upload(reply=reply, partner=partner, count=count, mission_type=mtype)
        self._request(self._upload, wall_s)

    def _on_item(self, reply, wall_s: float) -> None:
        up = self._upload
        msg = reply.msg
        if up is None or self._sender(reply) != up.partner:
            # no upload of this sender running: PX4 answers with an error ack
            self.counters["out_of_sequence"] += 1
            self._ack(reply, mavlink.MAV_MISSION_ERROR, int(getattr(msg, "mission_type", MISSION)))
            return
        up.reply = reply  # answer where the partner speaks from now
        seq = int(msg.seq)
        if seq != up.expected:
            self.counters["out_of_sequence"] += 1
            if seq != up.expected - 1:  # not a harmless duplicate of the previous item
                self._ack(reply, mavlink.MAV_MISSION_INVALID_SEQUENCE, up.mission_type)
                log.info("mission upload: item %d while expecting %d", seq, up.expected)
            self._request(up, wall_s)
            return
        try:
            item = item_from_msg(msg)
        except ValueError as exc:
            self._upload = None
            self.counters["uploads_rejected"] += 1
            self._ack(reply, mavlink.MAV_MISSION_INVALID, up.mission_type)
            self._statustext(mavlink.MAV_SEVERITY_WARNING,
                             f"{TYPE_NAMES[up.mission_type]} item {seq} invalid: {exc}"[:50])
            return
        up.items.append(item)
        up.expected += 1
        up.retries = 0
        if up.expected < up.count:
            self._request(up, wall_s)
            return
        self._upload = None
        store = self.stores[up.mission_type]
        kind = TYPE_NAMES[up.mission_type]
        result = store.replace(up.items, self._time_us())
        self._ack(reply, int(result), up.mission_type)
        if result == mavlink.MAV_MISSION_ACCEPTED:
            self.counters["uploads_accepted"] += 1
            log.info("%s of %d item(s) accepted", kind.lower(), len(up.items))
            self._stored(up.mission_type)
        else:
            self.counters["uploads_rejected"] += 1
            name = mavlink.enums["MAV_MISSION_RESULT"].get(int(result))
            name = name.name.removeprefix("MAV_MISSION_") if name else str(result)
            self._statustext(mavlink.MAV_SEVERITY_WARNING,
                             f"{kind} rejected: item {store.rejected_index}: {name}"[:50])
            if up.mission_type == MISSION:
                self._broadcast_current()

    def _on_request_list(self, reply, wall_s: float) -> None:
        msg = reply.msg
        mtype = int(getattr(msg, "mission_type", MISSION))
        sysid, compid = self._sender(reply)
        store = self.stores.get(mtype)
        if store is None:
            self._unsupported(reply, mtype)
            return
        count = len(store.items)
        self.counters["downloads"] += 1
        self._send(reply, mavlink.MAVLink_mission_count_message(sysid, compid, count, mtype))

    def _on_request(self, reply, wall_s: float) -> None:
        msg = reply.msg
        mtype = int(getattr(msg, "mission_type", MISSION))
        store = self.stores.get(mtype)
        if store is None:
            self._unsupported(reply, mtype)
            return
        items = store.items
        seq = int(msg.seq)
        if not 0 <= seq < len(items):
            self.counters["bad_requests"] += 1
            self._ack(reply, mavlink.MAV_MISSION_INVALID_SEQUENCE, mtype)
            return
        sysid, compid = self._sender(reply)
        self._send(reply, item_message(items[seq], sysid, compid))
        self.counters["items_sent"] += 1

    def _on_clear(self, reply, wall_s: float) -> None:
        mtype = int(getattr(reply.msg, "mission_type", MISSION))
        types = tuple(self.stores) if mtype == ALL_TYPES else (mtype,)
        if any(t not in self.stores for t in types):
            self._unsupported(reply, mtype)
            return
        for t in types:
            self.stores[t].clear(self._time_us())
            self._stored(t)
        self.counters["clears"] += 1
        self._ack(reply, mavlink.MAV_MISSION_ACCEPTED, mtype)

    def _on_set_current(self, reply, wall_s: float) -> None:
        self.counters["set_current"] += 1
        seq = int(reply.msg.seq)
        if not self.store.set_current(seq, self._time_us()):
            self.counters["bad_requests"] += 1
            self._statustext(mavlink.MAV_SEVERITY_WARNING, f"Mission set current {seq} refused")
        self._broadcast_current()

    def set_current_command(self, params: tuple) -> int:
        """MAV_CMD_DO_SET_MISSION_CURRENT (224): param1 = seq (-1: keep); MAV_RESULT; MISSION_CURRENT after."""
        self.counters["set_current"] += 1
        p1 = float(params[0])
        if not math.isfinite(p1) or p1 != int(p1) or p1 < -1:
            self.counters["bad_requests"] += 1
            return mavlink.MAV_RESULT_DENIED
        seq = int(p1)
        if seq >= 0 and not self.store.set_current(seq, self._time_us()):
            self.counters["bad_requests"] += 1
            self._statustext(mavlink.MAV_SEVERITY_WARNING, f"Mission set current {seq} refused")
            self._broadcast_current()
            return mavlink.MAV_RESULT_DENIED
        self._broadcast_current()
        return mavlink.MAV_RESULT_ACCEPTED

    def _on_partial(self, reply, wall_s: float) -> None:
        """Partial lists are not served (nor by PX4): refused at once rather than left unanswered."""
        self._unsupported(reply, int(getattr(reply.msg, "mission_type", MISSION)))

    def _on_ack(self, reply, wall_s: float) -> None:
        pass  # the end of a download; nothing to do

    def _unsupported(self, reply, mtype: int) -> None:
        """A mission type nobody serves: MISSION_ACK UNSUPPORTED at once (never silence)."""
        self.counters["unsupported_type"] += 1
        self._ack(reply, mavlink.MAV_MISSION_UNSUPPORTED, mtype)

    def _stored(self, mtype: int) -> None:
        """A store's contents changed: MISSION_CURRENT for the mission, the file for fence and rally."""
        if mtype == MISSION:
            self._broadcast_current()
        else:
            self._on_stored(mtype)

    def _broadcast_current(self) -> None:
        msg = self._mission_current()
        if msg is not None:
            self._broadcast(msg)

    # --- timeouts ----------------------------------------------------------------------------------------
    def poll(self, wall_s: float) -> None:
        """Re-request the expected item after a silence; give up after ``MAX_RETRIES``."""
        up = self._upload
        if up is None or wall_s - up.last_request_wall < ITEM_TIMEOUT_WALL_S:
            return
        if up.retries >= MAX_RETRIES:
            self._upload = None
            self.counters["uploads_timed_out"] += 1
            self._ack(up.reply, mavlink.MAV_MISSION_OPERATION_CANCELLED, up.mission_type)
            self._statustext(mavlink.MAV_SEVERITY_WARNING,
                             f"{TYPE_NAMES[up.mission_type]} upload timed out at item {up.expected}")
            return
        up.retries += 1
        self.counters["item_rerequests"] += 1
        self._request(up, wall_s)
