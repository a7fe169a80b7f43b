"""Per-link rate limits of incoming MAVLink messages: a flood from one link is dropped and counted, so
the autopilot's 1 Hz HEARTBEAT, its telemetry and the lockstep replies to the plant never wait for it.

Every (link, message class) pair has a token bucket (:class:`TokenBucket`): it holds up to ``burst``
tokens, refills at ``rate_per_s`` tokens per wall second, and each message takes one; a message that
finds the bucket empty is dropped. The classes (:func:`message_class`) are what a flood is made of and
what costs work to answer: HEARTBEAT, requests of messages and intervals, PARAM_SET (each is stored),
parameter reads, other commands, setpoints, mission items, the rest.

The limits (:data:`DEFAULT_LIMITS`) are far above what a ground station sends: QGC downloads every
parameter and re-requests the missing ones by the hundred, MAVSDK resends a command every 0.5 s and
asks for a dozen message intervals at connect, an offboard API streams setpoints at up to 50 Hz (wall).
Pure logic on wall seconds given by the caller; no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

from uam_sitl.contracts.mav import mavlink as M

REQUEST_COMMANDS = frozenset({
    M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_GET_MESSAGE_INTERVAL,
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, M.MAV_CMD_REQUEST_PROTOCOL_VERSION,
    M.MAV_CMD_REQUEST_CAMERA_INFORMATION, M.MAV_CMD_REQUEST_FLIGHT_INFORMATION,
})
SETPOINT_TYPES = frozenset({"SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT",
                            "SET_ATTITUDE_TARGET", "MANUAL_CONTROL", "SET_ACTUATOR_CONTROL_TARGET"})
PARAM_READ_TYPES = frozenset({"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_EXT_REQUEST_LIST",
                              "PARAM_EXT_REQUEST_READ"})


@dataclass(frozen=True)
class Limit:
    """A token bucket's size: ``rate_per_s`` tokens per wall second, at most ``burst`` held."""

    rate_per_s: float
    burst: float

    def __post_init__(self) -> None:
        if not (self.rate_per_s > 0 and self.burst >= 1):
            raise ValueError(f"a rate limit needs rate_per_s > 0 and burst >= 1, got {self}")


# message class -> limit per link
DEFAULT_LIMITS = {
    "heartbeat": Limit(20.0, 40.0),
    "request": Limit(50.0, 200.0),  # REQUEST_MESSAGE, SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM, ...
    # a parameter file loaded at once (MAVProxy's `param load`) is a few hundred; each one is checked,
    # answered on both links and handed to the writer thread (the disk is never on this loop)
    "param_set": Limit(200.0, 400.0),
    "param_read": Limit(1000.0, 2000.0),
    "command": Limit(100.0, 200.0),
    "setpoint": Limit(500.0, 1000.0),
    "mission": Limit(1000.0, 2000.0),
    "other": Limit(1000.0, 2000.0),
}


def message_class(msg) -> str:
    """The rate-limit class of MAVLink message ``msg`` (a key of DEFAULT_LIMITS)."""
    t = msg.get_type()
    if t == "HEARTBEAT":
        return "heartbeat"
    if t in ("COMMAND_LONG", "COMMAND_INT"):
        return "request" if int(msg.command) in REQUEST_COMMANDS else "command"
    if t == "REQUEST_DATA_STREAM":
        return "request"
    if t in ("PARAM_SET", "PARAM_EXT_SET"):
        return "param_set"
    if t in PARAM_READ_TYPES:
        return "param_read"
    if t in SETPOINT_TYPES:
        return "setpoint"
    if t.startswith("MISSION_"):
        return "mission"
    return "other"


class TokenBucket:
    """``limit.burst`` tokens at first, ``limit.rate_per_s`` more per wall second up to the burst."""

    def __init__(self, limit: Limit, wall_s: float) -> None:
        self.limit = limit
        self.tokens = float(limit.burst)
        self.wall_s = float(wall_s)

    def take(self, wall_s: float) -> bool:
        """One token at wall time ``wall_s`` (s, monotonic): True if there was one."""
        elapsed = max(0.0, float(wall_s) - self.wall_s)  # a clock that steps back refills nothing
        self.wall_s = max(self.wall_s, float(wall_s))
        self.tokens = min(self.limit.burst, self.tokens + elapsed * self.limit.rate_per_s)
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


class Admission:
    """Which incoming messages are served: one token bucket per (link name, message class).

    ``counters``: ``dropped_<class>`` per class summed over links, ``rate_limited`` in all;
    ``last_drop`` is (link, class) of the latest drop, for the caller's log.
    """

    def __init__(self, limits: dict | None = None) -> None:
        self.limits = dict(DEFAULT_LIMITS if limits is None else limits)
        if "other" not in self.limits:
            raise ValueError("rate limits need an 'other' class")
        self._buckets: dict[tuple[str, str], TokenBucket] = {}
        self.counters = {"rate_limited": 0, **{f"dropped_{c}": 0 for c in self.limits}}

    def admit(self, link: str, msg, wall_s: float) -> bool:
        """Whether ``msg`` from link ``link`` at wall time ``wall_s`` is served (else counted)."""
        cls = message_class(msg)
        if cls not in self.limits:
            cls = "other"
        bucket = self._buckets.get((link, cls))
        if bucket is None:
            bucket = self._buckets[(link, cls)] = TokenBucket(self.limits[cls], wall_s)
        if bucket.take(wall_s):
            return True
        self.counters["rate_limited"] += 1
        self.counters[f"dropped_{cls}"] += 1
        return False
