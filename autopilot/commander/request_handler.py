"""The commander's answers to the typed requests of ``autopilot.requests`` (one CommandResult each).

The MAVLink edge (``autopilot.command_handler``) decoded the command; what is checked here depends on
the vehicle's state (armed, mode, mission, estimate), in the order the answers' texts name it.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from uam_sitl.contracts import geo
from uam_sitl.contracts.mav import mavlink

from ..events import SEV_CRITICAL
from ..mission import MISSION_STATE_ACTIVE, MISSION_STATE_COMPLETE
from ..navigator.orbit import YAW_BEHAVIOURS
from ..navigator.reposition import MAX_CRUISE_MPS, cruise_speed
from ..requests import (ArmRequest, CommandResult, JointRequest, LandRequest, LandStartRequest, MissionStartRequest,
                        ModeRequest, OrbitRequest, RefusedRequest, RepositionRequest, RtlRequest, SetHomeRequest,
                        SpeedRequest, TakeoffRequest, UnsupportedRequest)

log = logging.getLogger(__name__)

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
CANCELLED = 6  # MAV_RESULT_CANCELLED (MAVLink spec; missing from pymavlink's common dialect)
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED


class RequestHandler:
    """Answers requests through ``commander`` (modes, arming) and ``navigator`` (takeoff altitude,
    joints, mission start, reposition, orbit, home); ``config.home`` is the geodetic origin of the
    local NED frame (AMSL altitudes and latitudes/longitudes are converted about it); ``fence``: the
    geofence a reposition must stay in (None: no fence)."""

    def __init__(self, config, params, commander, navigator, mission, fence=None) -> None:
        self.config = config
        self.params = params
        self._cmd = commander
        self._nav = navigator
        self._mission = mission
        self._fence = fence
        self.counters = {"commands": 0, "commands_unsupported": 0}
        self._handlers = {
            ArmRequest: self._arm, TakeoffRequest: self._takeoff, LandRequest: self._land, RtlRequest: self._rtl,
            ModeRequest: self._mode, MissionStartRequest: self._mission_start, LandStartRequest: self._land_start,
            JointRequest: self._joints, RepositionRequest: self._reposition, OrbitRequest: self._orbit,
            SpeedRequest: self._speed, SetHomeRequest: self._set_home, RefusedRequest: self._refused,
            UnsupportedRequest: self._unsupported,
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

    # --- positions: reposition, orbit, home -------------------------------------------------------------
    def _ned_of(self, lat_deg: float, lon_deg: float, alt_m: float, keep_ned) -> np.ndarray:
        """NED (m) of a command's position (altitude AMSL); NaN parts take ``keep_ned``'s (PX4's "keep")."""
        out = np.array(keep_ned, dtype=float)
        origin = self.config.home
        if math.isfinite(lat_deg) and math.isfinite(lon_deg):
            n, e, _d = geo.ned_from_geodetic(origin, lat_deg, lon_deg, origin.alt_m)
            out[0], out[1] = n, e
        if math.isfinite(alt_m):
            out[2] = origin.alt_m - alt_m
        return out

    def _position_problem(self, ned) -> str | None:
        home = self._nav.home_ned
        if math.hypot(ned[0] - home[0], ned[1] - home[1]) > self.config.max_distance_m:
            return f"{math.hypot(ned[0] - home[0], ned[1] - home[1]):.0f} m from home"
        up = home[2] - ned[2]
        if up > self.config.max_altitude_m:
            return f"altitude {up:.1f} m above home"
        if ned[2] > self._nav.ctx.ground_down:
            return "below the ground"
        return None

    def _reposition(self, req: RepositionRequest, t_us: int) -> CommandResult:
        """PX4: the commander switches to AUTO.LOITER (ACCEPTED), the navigator flies there when armed;
        a point outside the geofence is not flown (critical text, still ACCEPTED)."""
        cmd, nav = self._cmd, self._nav
        keep, keep_yaw = nav.ctx.path.target_ned()
        if not cmd.targets_active:
            keep = nav.ctx.pos_ned
        target = self._ned_of(req.lat_deg, req.lon_deg, req.alt_m, keep)
        why = self._position_problem(target)
        if why is not None:
            return cmd.refuse(DENIED, f"reposition denied: {why}")
        if not math.isnan(req.yaw_deg) and abs(req.yaw_deg) > 360.0:
            return cmd.refuse(DENIED, f"reposition denied: yaw {req.yaw_deg:g} deg")
        result = cmd.request_mode("AUTO.LOITER", t_us, "reposition")
        if result.result != ACCEPTED or not cmd.targets_active:
            return result
        if self._fence is not None and not self._fence.inside(target):
            cmd.failsafe("Reposition is outside geofence")
            return result
        yaw = math.radians(req.yaw_deg) if math.isfinite(req.yaw_deg) else math.nan
        nav.start_reposition(t_us, target, yaw, cruise_speed(nav.ctx, req.speed_mps))
        return result

    def _orbit(self, req: OrbitRequest, t_us: int) -> CommandResult:
        """PX4 (multicopter): the orbit mode; refused while on the ground or disarmed."""
        cmd, nav = self._cmd, self._nav
        if not cmd.armed or cmd.landed:
            return cmd.refuse(TEMPORARILY_REJECTED, "Orbit command rejected: not flying")
        if math.isfinite(req.yaw_behaviour) and req.yaw_behaviour not in YAW_BEHAVIOURS:
            return cmd.refuse(DENIED, f"orbit denied: yaw behaviour {req.yaw_behaviour:g}")
        nan3 = (math.nan, math.nan, math.nan)
        centre = self._ned_of(req.lat_deg, req.lon_deg, req.alt_m, nan3)
        orbiting = cmd.mode == "POSCTL.ORBIT"
        check = np.where(np.isfinite(centre), centre, nav.ctx.pos_ned)
        why = self._position_problem(check)
        if why is not None:
            return cmd.refuse(DENIED, f"orbit denied: {why}")
        if not orbiting:
            why = cmd.mode_check("POSCTL.ORBIT", t_us)
            if why is not None:
                return cmd.refuse(TEMPORARILY_REJECTED, why)
        nav.orbit.configure(tuple(centre), req.radius_m, req.velocity_mps, req.yaw_behaviour, orbiting)
        if not orbiting:
            cmd.switch("POSCTL.ORBIT", t_us, "orbit")
        return CommandResult(ACCEPTED)

    def _speed(self, req: SpeedRequest, _t_us: int) -> CommandResult:
        """PX4's navigator: a speed > 0 becomes the cruise speed, anything else restores the default;
        always ACCEPTED."""
        v = req.speed_mps
        self._nav.ctx.cruise_speed_mps = min(float(v), MAX_CRUISE_MPS) if math.isfinite(v) and v > 0 else math.nan
        return CommandResult(ACCEPTED)

    def _set_home(self, req: SetHomeRequest, _t_us: int) -> CommandResult:
        ctx = self._nav.ctx
        if req.use_current:
            if not ctx.intake.ok:
                return self._cmd.refuse(TEMPORARILY_REJECTED, "set home rejected: no position")
            ctx.home_ned = np.array(ctx.on_ground_here())
            return CommandResult(ACCEPTED)
        origin = self.config.home
        home = np.array(geo.ned_from_geodetic(origin, req.lat_deg, req.lon_deg, req.alt_m), dtype=float)
        if math.hypot(home[0], home[1]) > self.config.max_distance_m:
            return self._cmd.refuse(DENIED, "set home denied: too far away")
        ctx.home_ned = home
        return CommandResult(ACCEPTED)
