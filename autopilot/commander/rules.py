"""The commander's pure decisions: mode encoding, prearm checks, failsafe actions, the land detector.

The :class:`~autopilot.commander.commander.Commander` owns the state and calls these; nothing here
does I/O. Modes use PX4's encoding (``uam_sitl.contracts.mav.PX4_MODES``;
``custom_mode = main << 16 | sub << 24``).
"""

from __future__ import annotations

from uam_sitl.contracts.mav import PX4_COMMAND_MODES, PX4_MODES, mavlink, px4_custom_mode, px4_mode_parts

# MAV_LANDED_STATE
LANDED_UNDEFINED = mavlink.MAV_LANDED_STATE_UNDEFINED
LANDED_ON_GROUND = mavlink.MAV_LANDED_STATE_ON_GROUND
LANDED_IN_AIR = mavlink.MAV_LANDED_STATE_IN_AIR
LANDED_TAKEOFF = mavlink.MAV_LANDED_STATE_TAKEOFF
LANDED_LANDING = mavlink.MAV_LANDED_STATE_LANDING

# NAV_DLL_ACT, PX4's numbering (PX4 parameter NAV_DLL_ACT: 0 disabled, 1 hold, 2 return, 3 land)
DLL_NONE = 0
DLL_HOLD = 1
DLL_RTL = 2
DLL_LAND = 3

HOLD_MODES = ("POSCTL", "AUTO.LOITER")  # modes that hold the position where they start
MODE_CUSTOM = {name: px4_custom_mode(*parts) for name, parts in (PX4_MODES | PX4_COMMAND_MODES).items()}


def mode_from_custom(custom_mode: int) -> str | None:
    """The mode name of a PX4 ``custom_mode`` or None when this autopilot does not fly it."""
    parts = px4_mode_parts(custom_mode)
    for name, mp in PX4_MODES.items():
        if mp == parts:
            return name
    return None


def mode_from_parts(main_mode: int, sub_mode: int) -> str | None:
    """Mode name of (PX4 main mode, sub mode); AUTO with sub mode 0 means AUTO.LOITER, as in PX4."""
    main_mode, sub_mode = int(main_mode), int(sub_mode)
    if main_mode == PX4_MODES["AUTO.LOITER"][0] and sub_mode == 0:
        return "AUTO.LOITER"
    if main_mode != PX4_MODES["AUTO.LOITER"][0]:
        sub_mode = 0  # PX4 ignores the sub mode outside AUTO
    return mode_from_custom(px4_custom_mode(main_mode, sub_mode))


# --- pure decisions ---------------------------------------------------------------------------------

DLL_MODES = {DLL_HOLD: "AUTO.LOITER", DLL_RTL: "AUTO.RTL", DLL_LAND: "AUTO.LAND"}  # NAV_DLL_ACT -> mode


def dll_failsafe_mode(action: int) -> str | None:
    """The mode NAV_DLL_ACT asks for on GCS link loss (None for 0 = no action or an unknown value)."""
    return DLL_MODES.get(int(action))


def offboard_stream_ok(times_us, now_us: int, max_gap_us: int) -> bool:
    """Whether setpoints received at ``times_us`` (sim us, oldest first) count as a live stream at
    ``now_us``: the newest is no older than ``max_gap_us`` (1 / the minimum rate).

    One fresh setpoint is enough, as in PX4's offboard check (``data_is_recent``): MAVSDK's
    ``set_position_ned(); start()`` sends one setpoint and then the mode command, and its 20 Hz
    stream may start only after the command has arrived."""
    return len(times_us) >= 1 and 0 <= now_us - times_us[-1] <= max_gap_us


def prearm_failures(*, plant_connected: bool, estimate_ok: bool, estimate_age_us: int | None,
                    state_timeout_us: int, landed: bool, arm_required: bool, arm_alive: bool,
                    roll: float, pitch: float, max_tilt_rad: float = 0.35) -> list[str]:
    """The prearm checks that fail, as operator texts (empty list: the vehicle may arm). Angles in rad."""
    out = []
    if not plant_connected:
        out.append("plant link down")
    if not estimate_ok or estimate_age_us is None:
        out.append("no valid state estimate")
    elif estimate_age_us > state_timeout_us:
        out.append("state estimate stale")
    if not landed:
        out.append("not landed")
    if arm_required and not arm_alive:
        out.append("arm controller not alive")
    if estimate_ok and (abs(roll) > max_tilt_rad or abs(pitch) > max_tilt_rad):
        out.append("vehicle tilted")
    return out


class LandDetector:
    """Landed / in-air from height above ground (m, up) and vertical speed (m/s), on sim time.

    In the air as soon as the height exceeds ``tolerance_m``; landed again once it stays within it
    with |vertical speed| <= ``speed_mps`` for ``hold_us``. Starts landed (the vehicle boots on the
    ground). ``landed_since_us``: sim time of the last touchdown (None at boot or in the air).
    """

    def __init__(self, tolerance_m: float, speed_mps: float, hold_us: int) -> None:
        self.tolerance_m = tolerance_m
        self.speed_mps = speed_mps
        self.hold_us = int(hold_us)
        self.landed = True
        self.landed_since_us: int | None = None
        self._candidate_us: int | None = None

    def update(self, t_us: int, height_m: float, vz_mps: float) -> str | None:
        """Feed one sample; returns "takeoff" or "touchdown" when the state changes, else None."""
        if height_m > self.tolerance_m:
            self._candidate_us = None
            if self.landed:
                self.landed = False
                self.landed_since_us = None
                return "takeoff"
            return None
        if self.landed:
            return None
        if abs(vz_mps) > self.speed_mps:
            self._candidate_us = None
            return None
        if self._candidate_us is None:
            self._candidate_us = t_us
        if t_us - self._candidate_us >= self.hold_us:
            self.landed = True
            self.landed_since_us = t_us
            return "touchdown"
        return None
