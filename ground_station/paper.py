"""The paper's flight (Section 4) flown through MAVLink: mission building (pure) and the flight itself.

The scenario (``uam_sitl.scenario.sequence.paper_targets``, NED) becomes a mission in MAV_FRAME_LOCAL_NED:

    WP(0, 0, -1, yaw 30 deg) -> NAV_DELAY 10 s -> WP(0, 1, -1) -> NAV_DELAY 10 s -> WP(1, 1, -1)
    -> NAV_DELAY 10 s -> DO_SET_ACTUATOR(q1 target, NaN) -> NAV_DELAY 10 s
    -> DO_SET_ACTUATOR(NaN, q2 target) -> NAV_DELAY 10 s

Waypoints carry a large acceptance radius so that each is "reached" on the tick it starts: the
delays alone set the timing, which therefore runs on the vehicle's sim time at any speed. Joint
targets are normalised to -1..1 over the joint ranges ``ARM_Qn_MIN``/``ARM_Qn_MAX`` read from the
vehicle's parameters (INTERFACES.md, "Arm commands").

The flight selects the controller (parameter ``UAM_CTRL``), uploads the mission, sets AUTO.MISSION
while disarmed and arms: the mission starts on the arming tick. The sequence start ``t0`` is the sim
time of that tick: first estimated from the telemetry that follows the arm COMMAND_ACK, then placed
exactly from the recorded raw targets (``Recorder.find_sequence_start``). It records until
MISSION_CURRENT reports COMPLETE and 50 s of sim time have passed, then lands and waits for the disarm.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

from uam_sitl.control import registry
from uam_sitl.control.reference import denormalise_joint, normalise_joint
from uam_sitl.contracts.mav import PX4_MODES, mavlink, mode_name, px4_custom_mode
import dataclasses

from uam_sitl.scenario.sequence import DURATION_US, Target, paper_targets

from .recorder import Recorder

log = logging.getLogger("gcs.paper")

LOCAL_XY_SCALE = 1e4  # MISSION_ITEM_INT, local frames: x/y in metres * 1e4 (MAVLink spec)

# Streams recorded at the step rate (SET_MESSAGE_INTERVAL), by message id.
RECORDED_MESSAGES = (
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink.MAVLINK_MSG_ID_ATTITUDE,
    mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT,
)
MISSION_CURRENT_INTERVAL_US = 100_000  # 10 Hz sim time: the end of the mission is seen promptly
END_MARGIN_US = 200_000  # record this much past the estimated end so the exact window is complete


@dataclass(frozen=True)
class JointLimits:
    """Joint ranges (rad) that DO_SET_ACTUATOR's -1..1 map onto (parameters ARM_Q1_MIN ... ARM_Q2_MAX)."""

    q1_min: float
    q1_max: float
    q2_min: float
    q2_max: float


@dataclass(frozen=True)
class MissionItemSpec:
    """One mission item before encoding; ``x``/``y`` in metres (local NED), ``z`` metres down."""

    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    frame: int = mavlink.MAV_FRAME_LOCAL_NED


def normalise(q: float, q_min: float, q_max: float) -> float:
    """Joint angle ``q`` (rad) -> -1..1 over [q_min, q_max] (float32, as DO_SET_ACTUATOR carries it;
    the autopilot's ``normalise_joint``); outside the range is an error."""
    if not (math.isfinite(q_min) and math.isfinite(q_max) and q_max > q_min):
        raise ValueError(f"joint range [{q_min}, {q_max}] is not a valid interval")
    if not q_min <= q <= q_max:
        raise ValueError(f"joint target {q} rad outside the joint range [{q_min}, {q_max}]")
    return normalise_joint(q, q_min, q_max)


def build_mission(targets: list[Target], limits: JointLimits, *, acceptance_radius_m: float,
                  duration_us: int = DURATION_US) -> list[MissionItemSpec]:
    """The scenario as mission items: for each step a waypoint if the pose target changed (always for
    the first), a DO_SET_ACTUATOR if a joint target changed (NaN for the unchanged joint), then a
    NAV_DELAY up to the next step (the last one up to ``duration_us``). Pure function."""
    if not targets or targets[0].time_us != 0:
        raise ValueError("the scenario must start with a target at t = 0")
    items: list[MissionItemSpec] = []
    previous = None
    for i, t in enumerate(targets):
        pose = (t.x, t.y, t.z, t.yaw)
        if previous is None or pose != (previous.x, previous.y, previous.z, previous.yaw):
            items.append(MissionItemSpec(mavlink.MAV_CMD_NAV_WAYPOINT, 0.0, acceptance_radius_m, 0.0,
                                         math.degrees(t.yaw), t.x, t.y, t.z))
        q1_changed = previous is not None and t.q1 != previous.q1
        q2_changed = previous is not None and t.q2 != previous.q2
        if previous is None and (t.q1 != 0.0 or t.q2 != 0.0):
            q1_changed = q2_changed = True
        if q1_changed or q2_changed:
            p1 = normalise(t.q1, limits.q1_min, limits.q1_max) if q1_changed else math.nan
            p2 = normalise(t.q2, limits.q2_min, limits.q2_max) if q2_changed else math.nan
            items.append(MissionItemSpec(mavlink.MAV_CMD_DO_SET_ACTUATOR, p1, p2, math.nan, math.nan,
                                         math.nan, math.nan, 0.0, frame=mavlink.MAV_FRAME_MISSION))
        end_us = targets[i + 1].time_us if i + 1 < len(targets) else duration_us
        if end_us <= t.time_us:
            raise ValueError(f"scenario times must increase (step {i} at {t.time_us} us, next {end_us} us)")
        items.append(MissionItemSpec(mavlink.MAV_CMD_NAV_DELAY, (end_us - t.time_us) / 1e6, -1.0, -1.0, -1.0,
                                     frame=mavlink.MAV_FRAME_MISSION))
        previous = t
    return items


def flown_targets(limits: JointLimits, targets: list[Target] | None = None) -> list[Target]:
    """The scenario's targets as the vehicle receives them: joint targets after DO_SET_ACTUATOR's
    float32 normalisation over the joint ranges (what ``uam-sitl reproduce`` uses too)."""
    out = []
    for t in targets or paper_targets():
        q1 = denormalise_joint(normalise(t.q1, limits.q1_min, limits.q1_max), limits.q1_min, limits.q1_max)
        q2 = denormalise_joint(normalise(t.q2, limits.q2_min, limits.q2_max), limits.q2_min, limits.q2_max)
        out.append(dataclasses.replace(t, q1=q1, q2=q2))
    return out


def _int_xy(v: float) -> int:
    return 0 if not math.isfinite(v) else int(round(v * LOCAL_XY_SCALE))


def mission_messages(items: list[MissionItemSpec], sysid: int, compid: int = 1) -> list:
    """MISSION_ITEM_INT messages (seq 0..n-1) of ``items`` for vehicle ``sysid``."""
    return [mavlink.MAVLink_mission_item_int_message(
        sysid, compid, seq, it.frame, it.command, 1 if seq == 0 else 0, 1,
        it.param1, it.param2, it.param3, it.param4, _int_xy(it.x), _int_xy(it.y),
        it.z if math.isfinite(it.z) else 0.0, mavlink.MAV_MISSION_TYPE_MISSION) for seq, it in enumerate(items)]


def sequence_start(arm_ack_time_us: int | None) -> int:
    """t0: the sim time of the arming tick.

    ``arm_ack_time_us`` is the stamp of the first telemetry message that followed the arm
    COMMAND_ACK on the link (UDP keeps order on one socket; the autopilot handles a command between
    two steps and stamps the next step's telemetry with the tick the mission started on)."""
    if arm_ack_time_us is None:
        raise RuntimeError("no timestamped telemetry after the arm COMMAND_ACK: cannot place the sequence start")
    return int(arm_ack_time_us)


@dataclass
class Flight:
    """One recorded flight: case, controller, the sequence start (sim us) and the recorder."""

    case: int
    controller: str
    t0_us: int
    recorder: Recorder
    shaping_s: float
    limits: JointLimits
    counters: dict = field(default_factory=dict)
    wall_s: dict = field(default_factory=dict)  # wall seconds: setup (to arming), flight (arm -> complete), land

    def series(self) -> dict:
        """The recorded sequence (``Recorder.series``) against the targets as flown."""
        return self.recorder.series(self.t0_us, self.shaping_s, targets=flown_targets(self.limits))


def read_joint_limits(link) -> JointLimits:
    return JointLimits(*(float(link.read_param(n)) for n in ("ARM_Q1_MIN", "ARM_Q1_MAX", "ARM_Q2_MIN", "ARM_Q2_MAX")))


def fly_paper(link, case: int, controller: str, config, *, progress=None, watchdog=None) -> Flight:
    """Fly the paper's sequence with ``controller`` on the vehicle behind ``link`` (an open
    :class:`~ground_station.link.VehicleLink`). ``progress(sim_s)`` is called as sim time advances;
    ``watchdog()`` is called in the flight loop and may raise (e.g. a spawned process died).
    Every wait is bounded (``config``: :class:`~ground_station.config.GcsConfig`)."""
    if not registry.is_controller(controller):
        raise ValueError(f"controller must be one of {', '.join(registry.controller_names())}, got {controller!r}")
    recorder = Recorder()
    hb_clock = _HeartbeatClock(recorder)
    link.listeners.extend((recorder, hb_clock))
    try:
        t_setup = time.monotonic()
        shaping_s, limits = _prepare(link, controller, config)
        t_arm = time.monotonic()
        t0 = _arm_and_start(link, recorder, config)
        log.info("case %d %s: armed, sequence starts at sim t ~ %.3f s", case, controller, t0 / 1e6)
        with link.decoding_only(RECORDED_MESSAGES):
            _record_sequence(link, recorder, hb_clock, t0, config, progress, watchdog)
        t_done = time.monotonic()
        counters = {}
        exact = recorder.find_sequence_start(t0, config.telemetry_interval_us)
        if exact is None:
            counters["t0_from_ack"] = 1
            log.warning("case %d %s: raw-target switch not seen cleanly; sequence start taken from the arm ACK "
                        "(t0 = %d us, may be off by a step)", case, controller, t0)
        else:
            t0 = exact
        log.info("case %d %s: mission complete, landing", case, controller)
        link.command(mavlink.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0, math.nan, math.nan, math.nan, math.nan,
                     name="NAV_LAND")
        link.wait_heartbeat_state(armed=False, timeout_s=config.land_timeout_s, what="disarmed after landing")
    finally:
        link.listeners.remove(recorder)
        link.listeners.remove(hb_clock)
    wall = {"setup": t_arm - t_setup, "flight": t_done - t_arm, "land": time.monotonic() - t_done}
    return Flight(case, controller, t0, recorder, shaping_s, limits,
                  counters={"link": dict(link.counters), "recorder": dict(recorder.counters), **counters},
                  wall_s=wall)


def _prepare(link, controller: str, config) -> tuple[float, JointLimits]:
    """Vehicle present and healthy, controller selected, mission uploaded, streams requested,
    AUTO.MISSION set (still disarmed). Returns (UAM_SHAPE_T in s, the joint ranges)."""
    link.wait_heartbeat()
    link.wait_healthy()
    if link.armed():
        raise RuntimeError("vehicle is already armed: the paper's flight starts from the ground, disarmed")
    link.set_param("UAM_CTRL", registry.index_of(controller), mavlink.MAV_PARAM_TYPE_INT32)
    shaping_s = float(link.read_param("UAM_SHAPE_T"))
    limits = read_joint_limits(link)
    items = build_mission(paper_targets(), limits, acceptance_radius_m=config.acceptance_radius_m)
    link.upload_mission(mission_messages(items, link.sysid))
    for msg_id in RECORDED_MESSAGES:
        link.set_message_interval(msg_id, config.telemetry_interval_us)
    link.set_message_interval(mavlink.MAVLINK_MSG_ID_MISSION_CURRENT, MISSION_CURRENT_INTERVAL_US)
    # The ACK confirms the mode; the HEARTBEATs after it (1 Hz wall) are checked in flight.
    link.set_mode("AUTO.MISSION", *PX4_MODES["AUTO.MISSION"], confirm=False)
    return shaping_s, limits


def _arm_and_start(link, recorder: Recorder, config) -> int:
    """Start recording, arm (the mission starts on the arming tick) and return the estimated t0 (us).
    Arms only once the vehicle's sim time has passed ``config.arm_not_before_s``."""
    not_before_us = round(config.arm_not_before_s * 1e6)
    if (recorder.latest_time_us or 0) < not_before_us:
        link.wait_for(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms * 1000 >= not_before_us,
                      config.heartbeat_timeout_s, f"telemetry at sim t >= {config.arm_not_before_s:g} s")
    recorder.recording = True
    recorder.mission_current = None  # only the mission state reported from now on counts
    link.arm(True)
    link.last_heartbeat = None  # HEARTBEATs from now on were sent after the arming (one socket: in order)
    return sequence_start(_next_stamp(link, config))


def _record_sequence(link, recorder: Recorder, hb_clock, t0: int, config, progress, watchdog) -> None:
    """Read telemetry until MISSION_CURRENT says COMPLETE and the 50 s (plus a margin) of sim time
    have been received; raise on a stall, a vehicle that gave up the mission, or the wall bound."""
    end_us = t0 + DURATION_US + END_MARGIN_US
    deadline = time.monotonic() + config.flight_timeout_s
    while not (recorder.mission_complete() and (recorder.latest_time_us or 0) >= end_us):
        if time.monotonic() > deadline:
            raise TimeoutError(f"mission not complete within {config.flight_timeout_s:g} s wall "
                               f"(sim t = {((recorder.latest_time_us or t0) - t0) / 1e6:.2f} s of the sequence)")
        before = link.last_rx_wall
        link.next_messages(0.2)
        if link.last_rx_wall == before and before is not None and time.monotonic() - before > config.stall_timeout_s:
            raise TimeoutError(f"no telemetry for {config.stall_timeout_s:g} s: vehicle stalled or gone")
        _check_flying(link, recorder, t0, hb_clock)
        if watchdog is not None:
            watchdog()
        if progress is not None and recorder.latest_time_us is not None:
            progress(min(DURATION_US, max(0, recorder.latest_time_us - t0)) / 1e6)
    recorder.recording = False
    if progress is not None:
        progress(DURATION_US / 1e6)


START_GRACE_US = 1_000_000  # sim time after arming by which MISSION_CURRENT must show the mission running


class _HeartbeatClock:
    """Listener: the sim time (us) of the telemetry received just before the HEARTBEAT that first
    showed the current arming state and mode (a HEARTBEAT carries no time itself), so an error can
    say when the vehicle changed state."""

    message_ids = frozenset((mavlink.MAVLINK_MSG_ID_HEARTBEAT,))

    def __init__(self, recorder: Recorder) -> None:
        self.recorder = recorder
        self.sim_us: int | None = None
        self._state = None

    def __call__(self, msg) -> None:
        if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1:
            state = (bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED), msg.custom_mode)
            if state != self._state:
                self._state = state
                self.sim_us = self.recorder.latest_time_us


def _check_flying(link, recorder: Recorder, t0_us: int, hb_clock: _HeartbeatClock) -> None:
    """Raise if the vehicle is not flying the mission: a HEARTBEAT after arming shows it disarmed or
    in another mode, the mission paused, or it has not started 1 s (sim) after arming."""
    sim_us = (recorder.latest_time_us or t0_us) - t0_us
    hb = link.last_heartbeat
    state = recorder.mission_current[1] if recorder.mission_current else None
    if hb is not None and not link.armed():
        raise RuntimeError(f"vehicle disarmed during the mission {_heartbeat_where(link, hb_clock, t0_us)}")
    if state == mavlink.MISSION_STATE_PAUSED:
        raise RuntimeError(f"mission paused by the vehicle {_where(link, sim_us)}")
    if state != mavlink.MISSION_STATE_COMPLETE and hb is not None \
            and hb.custom_mode != px4_custom_mode(*PX4_MODES["AUTO.MISSION"]):
        raise RuntimeError(f"vehicle left AUTO.MISSION (now {mode_name(hb.custom_mode)}) "
                           f"{_heartbeat_where(link, hb_clock, t0_us)}")
    if sim_us > START_GRACE_US and state not in (mavlink.MISSION_STATE_ACTIVE, mavlink.MISSION_STATE_COMPLETE):
        raise RuntimeError(f"mission not running 1 s after arming (mission_state {state}) {_where(link, sim_us)}")


def _where(link, sim_us: int) -> str:
    """Where in the sequence an error happened, with the vehicle's latest operator messages."""
    return f"at sequence t = {sim_us / 1e6:.2f} s (vehicle messages: {'; '.join(link.statustexts) or 'none'})"


def _heartbeat_where(link, hb_clock: _HeartbeatClock, t0_us: int) -> str:
    """As :func:`_where`, at the telemetry time before the HEARTBEAT that showed the state."""
    return (f"at sequence t ~ {((hb_clock.sim_us or t0_us) - t0_us) / 1e6:.2f} s "
            f"(vehicle messages: {'; '.join(link.statustexts) or 'none'})")


def _next_stamp(link, config) -> int | None:
    """Sim time stamp (us) of the first LOCAL_POSITION_NED/ATTITUDE received after now."""
    found = link.wait_for(lambda m: m.get_type() in ("LOCAL_POSITION_NED", "ATTITUDE"),
                          config.stall_timeout_s, "telemetry after arming")
    return int(found.time_boot_ms) * 1000
