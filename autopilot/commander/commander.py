"""The commander: the flight mode state machine, arming and the per-step mode logic (PX4's Commander).

The commander decides, the navigator (``autopilot.navigator``) flies: entering a mode starts the
navigator's behaviour for it (once armed and past the arming tick), every step ticks it. Modes are
``PX4_MODES`` names. Times are sim time in integer microseconds.
"""

from __future__ import annotations

from uam_sitl.contracts.mav import mavlink

from ..events import SEV_CRITICAL, SEV_INFO, SEV_WARNING, ArmedChanged, ModeChanged
from ..geofence import GF_NONE, GF_WARNING, geofence_mode
from ..mission import MISSION_STATE_NOT_STARTED, MISSION_STATE_PAUSED
from ..requests import CommandResult
from .failure_detector import FailureDetector, FailureLimits
from .rules import prearm_failures

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED

# modes that need a valid position estimate to be entered while armed
POSITION_MODES = ("AUTO.LAND", "AUTO.RTL", "AUTO.TAKEOFF", "AUTO.MISSION", "POSCTL", "AUTO.LOITER", "OFFBOARD",
                  "POSCTL.ORBIT")
GF_ACTION_NAMES = {0: "none", 1: "warning", 2: "hold", 3: "return", 4: "terminate (landing)", 5: "land"}


class Commander:
    """Mode, arming, landed state and the failsafe report.

    Reads: ``intake`` (``autopilot.control_step.StateIntake``: estimate, NED position/velocity, time of
    the last step), ``links`` (:class:`~autopilot.commander.links.LinkState`), ``land``
    (:class:`~autopilot.commander.rules.LandDetector`, updated here each step), the mission store (has
    items, its state), ``config`` and ``params``. Drives ``navigator`` (enter / tick a mode's
    behaviour, home). Posts StatusText, ModeChanged and ArmedChanged to ``events``. ``fence``: the
    geofence (``autopilot.geofence.GeofenceStore``; None: none) judged each step (:meth:`check_fence`).
    Its ``failure`` (:class:`~autopilot.commander.failure_detector.FailureDetector`) is judged each
    step while armed (:meth:`check_failure`).
    """

    def __init__(self, config, params, intake, links, land, navigator, mission, events, fence=None) -> None:
        self.config = config
        self.params = params
        self.land = land
        self._intake = intake
        self._links = links
        self._nav = navigator
        self._mission = mission
        self._events = events
        self._fence = fence
        self.fence_breached = False
        self._mode = "AUTO.LOITER"
        self._armed = False
        self._arm_tick_pending = False  # armed, the targets are set on the next step (the arming tick)
        self._airborne_since_arming = False
        self.armed_since_us: int | None = None  # sim time of the arming tick
        self.failure = FailureDetector()
        self._failure_limits: tuple[int, FailureLimits] | None = None  # (params.revision, limits in force)
        self.counters = {"commands_refused": 0, "mode_changes": 0, "failsafes": 0, "crashes_detected": 0}

    # --- state ----------------------------------------------------------------------------------------
    @property
    def mode(self) -> str:
        return self._mode

    @property
    def armed(self) -> bool:
        return self._armed

    @property
    def arming_tick_due(self) -> bool:
        """Armed since the last step: this step is the arming tick."""
        return self._armed and self._arm_tick_pending

    @property
    def targets_active(self) -> bool:
        """Armed and past the arming tick: behaviours set their targets now (before, on the tick)."""
        return self._armed and not self._arm_tick_pending

    @property
    def landed(self) -> bool:
        return self.land.landed

    def _param(self, name: str) -> float:
        return float(self.params.get(name))

    def refuse(self, result: int, text: str) -> CommandResult:
        """Answer ``result`` (MAV_RESULT) with an operator text (a warning; INFO for UNSUPPORTED)."""
        self.counters["commands_refused"] += 1
        self._events.text(SEV_WARNING if result != UNSUPPORTED else SEV_INFO, text)
        return CommandResult(result, text[:50])

    def say(self, severity: int, text: str) -> None:
        """An operator text (STATUSTEXT) that is neither a refusal nor a failsafe."""
        self._events.text(severity, text)

    def failsafe(self, text: str) -> None:
        """Report a failsafe (counted, a critical operator text); the caller then acts."""
        self.counters["failsafes"] += 1
        self._events.text(SEV_CRITICAL, text)

    # --- modes ----------------------------------------------------------------------------------------
    def switch(self, new: str, t_us: int, reason: str, *, keep_target: bool = False) -> None:
        """Enter mode ``new`` (already checked) and start its behaviour (``keep_target``: leave the targets)."""
        old = self._mode
        if old == "AUTO.MISSION" and new != "AUTO.MISSION":
            self._nav.mission.pause(t_us)
            self._events.collect_mission()
        self._mode = new
        self._nav.reset_phases()
        if new != old:
            self.counters["mode_changes"] += 1
            self._events.post(ModeChanged(t_us, old, new, reason))
            self._events.text(SEV_INFO, f"mode {new} ({reason})" if reason else f"mode {new}")
        if self.targets_active and not keep_target:
            self._nav.enter(new, t_us)

    def mode_check(self, new: str, t_us: int) -> str | None:
        """Why mode ``new`` cannot be entered now (None: it can)."""
        if new == "OFFBOARD" and not self._nav.offboard.stream_ok(t_us):
            return "offboard: no setpoint stream"
        if new == "AUTO.MISSION" and not self._mission.items:
            return "mission: no mission uploaded"
        if new in POSITION_MODES and self._armed and not self._intake.ok:
            return f"{new}: no valid position"
        return None

    def request_mode(self, name: str | None, t_us: int, reason: str = "command") -> CommandResult:
        """Switch to mode ``name`` (a ``PX4_MODES`` key) if allowed; the same mode is ACCEPTED as is
        (AUTO.MISSION again resumes a paused or not started mission)."""
        if name is None:
            return self.refuse(DENIED, "mode change denied: unsupported mode")
        if name == self._mode:
            if name == "AUTO.MISSION" and self.targets_active and \
                    self._mission.state in (MISSION_STATE_PAUSED, MISSION_STATE_NOT_STARTED):
                self._nav.mission.restart(t_us)
            return CommandResult(ACCEPTED)
        why = self.mode_check(name, t_us)
        if why is not None:
            return self.refuse(DENIED, why)
        self.switch(name, t_us, reason)
        return CommandResult(ACCEPTED)

    # --- arming ---------------------------------------------------------------------------------------
    def prearm_failures(self) -> list[str]:
        """The prearm checks that fail now (empty: the vehicle may arm)."""
        intake = self._intake
        est = intake.estimate
        ok = est is not None and intake.ok
        fails = prearm_failures(
            plant_connected=self._links.plant_connected, estimate_ok=ok,
            estimate_age_us=(intake.time_us - est.time_us) if est is not None else None,
            state_timeout_us=self.config.state_timeout_us, landed=self.landed,
            arm_required=self.config.require_arm_controller, arm_alive=self._links.arm_settled(intake.time_us),
            roll=float(est.pose[3]) if ok else 0.0, pitch=float(est.pose[4]) if ok else 0.0)
        fence = self._fence
        if ok and fence is not None and fence.present and int(self._param("GF_ACTION")) != GF_NONE and \
                not fence.inside(intake.pos_ned):
            fails.append("outside the geofence")  # PX4 refuses to arm outside an enforced fence
        return fails

    def arm(self, t_us: int, force: bool, reason: str) -> CommandResult:
        if self._armed:
            return CommandResult(ACCEPTED)
        if not force:
            fails = self.prearm_failures()
            if self._mode == "OFFBOARD" and not self._nav.offboard.stream_ok(t_us):
                fails.append("no offboard setpoint stream")
            if fails:
                return self.refuse(DENIED, "arming denied: " + ", ".join(fails))
        self._armed = True
        self._arm_tick_pending = True
        self._airborne_since_arming = False
        self._events.post(ArmedChanged(t_us, True, reason))
        self._events.text(SEV_INFO, "armed" + (" (forced)" if force else ""))
        return CommandResult(ACCEPTED)

    def disarm(self, t_us: int, force: bool, reason: str) -> CommandResult:
        if not self._armed:
            return CommandResult(ACCEPTED)
        if not force and not self.landed:
            return self.refuse(DENIED, "disarm denied: vehicle in air")
        self._armed = False
        self._arm_tick_pending = False
        self.armed_since_us = None
        if self._mode == "AUTO.MISSION":
            self._nav.mission.pause(t_us)
        self._events.post(ArmedChanged(t_us, False, reason))
        self._events.text(SEV_INFO, f"disarmed ({reason})")
        return CommandResult(ACCEPTED)

    # --- once per step --------------------------------------------------------------------------------
    def update_landed(self, t_us: int) -> None:
        """Feed the land detector the last step's height above ground and vertical speed."""
        pos, vel, _yaw = self._intake.ned_floats
        change = self.land.update(t_us, -pos[2] - self.config.ground_z_m, -vel[2])
        if change == "takeoff" and self._armed:
            self._airborne_since_arming = True
        elif change == "touchdown":
            self._events.text(SEV_INFO, "landed")

    def arming_tick(self, t_us: int) -> None:
        """The first step after arming: home where it armed on the ground (as PX4), the references at
        the vehicle, and the mode's behaviour starts."""
        self._arm_tick_pending = False
        self.armed_since_us = t_us
        if self.landed:
            self._nav.set_home_here()
        self._nav.rest_at_vehicle()
        self._nav.enter(self._mode, t_us)

    def tick(self, t_us: int) -> None:
        """A step while armed (past the arming tick): offboard loss, takeoff done, the mode's behaviour,
        auto-disarm after landing or when it does not take off."""
        if self._mode == "OFFBOARD" and self._nav.offboard.lost(t_us):
            self.failsafe("offboard setpoints lost: holding position")
            self.switch("AUTO.LOITER", t_us, "offboard loss")
        if self._mode == "AUTO.TAKEOFF" and self._nav.takeoff.reached():
            self._events.text(SEV_INFO, f"takeoff done at {self._nav.alt_m:.1f} m")
            self.switch("AUTO.LOITER", t_us, "takeoff done", keep_target=True)
        else:
            self._nav.tick(self._mode, t_us)
        if self._nav.mission.rtl_requested:
            self._nav.mission.rtl_requested = False
            if self._mode == "AUTO.MISSION":
                self.switch("AUTO.RTL", t_us, "mission return")
        self._auto_disarm(t_us)

    def check_failure(self, t_us: int) -> None:
        """The failure detector on the last step's estimate, while armed: a crash is reported
        ("crash detected", critical) and the vehicle disarmed at once, in the air too."""
        intake = self._intake
        if not (self._armed and intake.ok):
            self.failure.reset()
            return
        pose = intake.pose_floats
        # NED roll = phi, NED pitch = -theta (frames.euler_ned_from_model); the limits are symmetric
        why = self.failure.update(t_us, pose[3], pose[4], intake.ned_floats[1], self.failure_limits)
        if why is None:
            return
        self.counters["crashes_detected"] += 1
        self.failure.reset()
        self.failsafe(why)
        self.disarm(t_us, True, "crash detected")

    @property
    def failure_limits(self) -> FailureLimits:
        """The failure detector's limits in force (built again only after a parameter changed)."""
        cached, revision = self._failure_limits, self.params.revision
        if cached is None or cached[0] != revision:
            cached = self._failure_limits = (revision, FailureLimits.from_params(self.params))
        return cached[1]

    def check_fence(self, t_us: int) -> None:
        """Judge the geofence at the last step's position (every step, so SYS_STATUS shows it). A new
        breach while armed and in the air triggers GF_ACTION once (PX4's numbering: 0 none, 1 warning,
        2 hold, 3 return, 4 terminate, flown as a landing, 5 land) with a critical text; the action is
        armed again once the vehicle is back inside."""
        fence = self._fence
        if fence is None or not fence.present or not self._intake.ok:
            self.fence_breached = False
            return
        breached = not fence.inside(self._intake.pos_ned)
        new_breach = breached and not self.fence_breached
        self.fence_breached = breached
        if not new_breach or not self.targets_active or self.landed:
            return
        action = int(self._param("GF_ACTION"))
        if action == GF_NONE:
            return
        self.failsafe(f"Geofence breached: {GF_ACTION_NAMES.get(action, action)}")
        mode = geofence_mode(action)
        if action != GF_WARNING and mode is not None and mode != self._mode:
            self.switch(mode, t_us, "geofence breach")

    def _auto_disarm(self, t_us: int) -> None:
        """As PX4: COM_DISARM_LAND s after touchdown (< 0 never), or, when it has not taken off since
        arming, COM_DISARM_PRFLT s after the arming tick (<= 0 never)."""
        if not (self._armed and self.landed):
            return
        if self._airborne_since_arming:
            delay = self._param("COM_DISARM_LAND")
            since = self.land.landed_since_us
            if delay >= 0 and since is not None and t_us - since >= round(delay * 1e6):
                self.disarm(t_us, True, "auto-disarm after landing")
            return
        preflight = self._param("COM_DISARM_PRFLT")
        since = self.armed_since_us
        if preflight > 0 and since is not None and t_us - since >= round(preflight * 1e6):
            self.disarm(t_us, True, "auto preflight disarming: no takeoff")

