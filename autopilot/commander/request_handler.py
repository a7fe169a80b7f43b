"""The commander's answers to the typed requests of ``autopilot.requests`` (one CommandResult each).

The MAVLink edge (``autopilot.command_handler``) decoded the command; what is checked here depends on
the vehicle's state (armed, mode, mission, estimate), in the order the answers' texts name it.
"""

from __future__ import annotations

import logging
import math

from uam_sitl.contracts.mav import mavlink

from ..events import SEV_CRITICAL
from ..mission import MISSION_STATE_ACTIVE, MISSION_STATE_COMPLETE
from ..requests import (ArmRequest, CommandResult, JointRequest, LandRequest, LandStartRequest, MissionStartRequest,
                        ModeRequest, RefusedRequest, RtlRequest, TakeoffRequest, UnsupportedRequest)

log = logging.getLogger(__name__)

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
CANCELLED = 6  # MAV_RESULT_CANCELLED (MAVLink spec; missing from pymavlink's common dialect)
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED


class RequestHandler:
    """Answers requests through ``commander`` (modes, arming) and ``navigator`` (takeoff altitude,
    joints, mission start); ``config.home.alt_m`` turns AMSL takeoff altitudes into heights above home."""

    def __init__(self, config, params, commander, navigator, mission) -> None:
        self.config = config
        self.params = params
        self._cmd = commander
        self._nav = navigator
        self._mission = mission
        self.counters = {"commands": 0, "commands_unsupported": 0}
        self._handlers = {
            ArmRequest: self._arm, TakeoffRequest: self._takeoff, LandRequest: self._land, RtlRequest: self._rtl,
            ModeRequest: self._mode, MissionStartRequest: self._mission_start, LandStartRequest: self._land_start,
            JointRequest: self._joints,
            RefusedRequest: self._refused, UnsupportedRequest: self._unsupported,
        }

    def handle(self, request, t_us: int) -> CommandResult:
        """Exactly one answer (MAV_RESULT, optional text) to ``request`` at sim time ``t_us``."""
        self.counters["commands"] += 1
        return self._handlers[type(request)](request, int(t_us))

    def _refused(self, req: RefusedRequest, _t_us: int) -> CommandResult:
        return self._cmd.refuse(req.result, req.text)

    def _unsupported(self, req: UnsupportedRequest, _t_us: int) -> CommandResult:
        self.counters["commands_unsupported"] += 1
        log.info("unsupported %s", req.name)
        return CommandResult(UNSUPPORTED, f"{req.name} unsupported")

    def _arm(self, req: ArmRequest, t_us: int) -> CommandResult:
        if req.arm:
            return self._cmd.arm(t_us, req.force, "command")
        return self._cmd.disarm(t_us, req.force, "command")

    def _takeoff(self, req: TakeoffRequest, t_us: int) -> CommandResult:
        cmd = self._cmd
        if not cmd.armed:
            return cmd.refuse(DENIED, "takeoff denied: not armed")
        if math.isnan(req.alt_m):
            alt = float(self.params.get("MIS_TAKEOFF_ALT"))
        elif not math.isfinite(req.alt_m):
            return cmd.refuse(DENIED, "takeoff denied: altitude not finite")
        elif not req.amsl:
            alt = req.alt_m
        else:
            alt = req.alt_m - self.config.home.alt_m
        if alt <= 0.0:
            # As PX4 (which raises any altitude below home + MIS_TAKEOFF_ALT; here only those at or
            # below home, which cannot be flown): MAVProxy's ``takeoff 2.5`` is 2.5 m AMSL.
            alt = float(self.params.get("MIS_TAKEOFF_ALT"))
            cmd.say(SEV_CRITICAL, f"Using minimum takeoff altitude: {alt:.2f} m")
        if not 0.0 < alt <= self.config.max_altitude_m:
            return cmd.refuse(DENIED, f"takeoff denied: altitude {alt:.1f} m above home")
        yaw_deg = req.yaw_deg
        if not (math.isnan(yaw_deg) or abs(yaw_deg) <= 360.0):
            return cmd.refuse(DENIED, f"takeoff denied: yaw {yaw_deg:g} deg")
        takeoff = self._nav.takeoff
        if cmd.mode == "AUTO.TAKEOFF" and abs(alt - takeoff.alt_m) < 1e-6:
            return CommandResult(ACCEPTED)  # a retried duplicate
        why = cmd.mode_check("AUTO.TAKEOFF", t_us)
        if why is not None:
            return cmd.refuse(DENIED, why)
        cmd.switch("AUTO.TAKEOFF", t_us, "takeoff")
        yaw = math.radians(yaw_deg) if math.isfinite(yaw_deg) else math.nan
        if cmd.arming_tick_due:
            takeoff.queue(alt, yaw)
        else:
            takeoff.start(t_us, alt, yaw)
        return CommandResult(ACCEPTED)

    def _land(self, _req: LandRequest, t_us: int) -> CommandResult:
        if not self._cmd.armed:
            return self._cmd.refuse(DENIED, "land denied: not armed")
        return self._cmd.request_mode("AUTO.LAND", t_us, "land")

    def _rtl(self, _req: RtlRequest, t_us: int) -> CommandResult:
        if not self._cmd.armed:
            return self._cmd.refuse(DENIED, "RTL denied: not armed")
        return self._cmd.request_mode("AUTO.RTL", t_us, "RTL")

    def _mode(self, req: ModeRequest, t_us: int) -> CommandResult:
        return self._cmd.request_mode(req.mode, t_us, req.reason)

    def _mission_start(self, req: MissionStartRequest, t_us: int) -> CommandResult:
        mission = self._mission
        if not mission.items:
            return self._cmd.refuse(DENIED, "mission start denied: no mission")
        first = req.first_item
        if math.isfinite(first) and first != 0:
            if not (first == int(first) and 0 <= first < mission.count):
                return self._cmd.refuse(DENIED, f"mission start denied: item {first:g}")
            mission.set_current(int(first), t_us)
        elif mission.state == MISSION_STATE_COMPLETE:
            mission.set_current(0, t_us)
        if self._cmd.mode == "AUTO.MISSION":
            if self._cmd.targets_active and mission.state != MISSION_STATE_ACTIVE:
                self._nav.mission.restart(t_us)
            return CommandResult(ACCEPTED)
        return self._cmd.request_mode("AUTO.MISSION", t_us, "mission start")

    def _land_start(self, _req: LandStartRequest, t_us: int) -> CommandResult:
        """As PX4: the mission from its DO_LAND_START item, else CANCELLED (no planned landing)."""
        starts = [i for i, item in enumerate(self._mission.items) if item.command == mavlink.MAV_CMD_DO_LAND_START]
        if not starts:
            return self._cmd.refuse(CANCELLED, "planned mission landing not available")
        return self._mission_start(MissionStartRequest(float(starts[0])), t_us)

    def _joints(self, req: JointRequest, t_us: int) -> CommandResult:
        if math.isnan(req.p1) and math.isnan(req.p2):
            return CommandResult(ACCEPTED)
        if not self._nav.joints.set_normalised(t_us, req.p1, req.p2, "command"):
            return self._cmd.refuse(DENIED, "actuator denied: arm controller lost")
        return CommandResult(ACCEPTED)
