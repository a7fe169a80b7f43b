"""The links the vehicle depends on — plant, arm controller, ground station — and what losing them does.

:class:`LinkState` is what the commander reads (prearm checks, status); :class:`LinkFailsafes` takes
the link news from the MAVLink face and acts on a loss (PX4's failsafes): GCS heartbeat loss ->
NAV_DLL_ACT, arm controller loss -> hold with the arm frozen, plant link loss -> sensors unhealthy and
a forced disarm. The GCS link is judged in wall seconds (heartbeats are wall-clock), the rest in sim us.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..events import SEV_INFO, SEV_WARNING
from .rules import HOLD_MODES, dll_failsafe_mode

ARM_SETTLE_US = 500_000  # sim time the arm controller must have been alive before arming


@dataclass
class LinkState:
    """Which links are up. ``arm_alive_since_us``: sim time the arm controller (last) came alive;
    alive from the start counts as settled. ``gcs_last_wall``: wall time (s) of the last GCS heartbeat;
    ``gcs_sysid``: the system id of the ground station, the first one whose heartbeat counted."""

    plant_connected: bool = False
    arm_alive: bool = False
    arm_alive_since_us: int = -ARM_SETTLE_US
    gcs_seen: bool = False
    gcs_last_wall: float | None = None
    gcs_lost: bool = False
    gcs_sysid: int | None = None

    def arm_settled(self, time_us: int) -> bool:
        """The arm controller is alive and has been for ARM_SETTLE_US of sim time at ``time_us``. The
        plant starts waiting for its torques when it sees the same liveliness token, at about the same
        wall time; arming before the plant is in torque lockstep made the first steps of a flight depend
        on scheduling (two identical flights parted 40 ms after arming)."""
        return self.arm_alive and time_us - self.arm_alive_since_us >= ARM_SETTLE_US


class LinkFailsafes:
    """Link news in, failsafes out, through ``commander`` (modes, disarm, the failsafe report),
    ``navigator`` (frozen joints), ``control`` (controller reset on a new plant link) and ``intake``
    (the estimate is void without the plant; the time of the last step)."""

    def __init__(self, params, links: LinkState, commander, navigator, control, intake, events) -> None:
        self.params = params
        self.links = links
        self._cmd = commander
        self._nav = navigator
        self._control = control
        self._intake = intake
        self._events = events

    def gcs_heartbeat(self, wall_s: float, sysid: int | None = None) -> bool:
        """A ground station HEARTBEAT from system ``sysid`` arrived at wall time ``wall_s`` (s, monotonic).

        The first system heard is the ground station; heartbeats of any other system do not keep the
        GCS link alive (a second client must not mask its loss). ``sysid`` None: the caller has
        decided it is the ground station's. Returns whether it counted."""
        links = self.links
        if sysid is not None:
            if links.gcs_sysid is None:
                links.gcs_sysid = int(sysid)
            elif int(sysid) != links.gcs_sysid:
                return False
        links.gcs_seen = True
        links.gcs_last_wall = float(wall_s)
        if links.gcs_lost:
            links.gcs_lost = False
            self._events.text(SEV_INFO, "GCS link regained")
        return True

    def check_links(self, wall_s: float) -> None:
        """Judge the GCS link at wall time ``wall_s``: lost for COM_DL_LOSS_T -> NAV_DLL_ACT (once)."""
        links = self.links
        if not links.gcs_seen or links.gcs_lost or links.gcs_last_wall is None:
            return
        if wall_s - links.gcs_last_wall <= float(self.params.get("COM_DL_LOSS_T")):
            return
        links.gcs_lost = True
        new = dll_failsafe_mode(int(self.params.get("NAV_DLL_ACT")))
        cmd = self._cmd
        if not cmd.armed or cmd.landed or new is None:
            self._events.text(SEV_WARNING, "GCS link lost")
            return
        cmd.failsafe(f"GCS link lost: failsafe {new}")
        if new != cmd.mode:
            cmd.switch(new, self._intake.time_us, "GCS link loss")

    def set_arm_controller_alive(self, alive: bool, time_us: int) -> None:
        """Liveliness of the arm controller changed (``uam/S/alive/arm``) at sim time ``time_us``."""
        alive = bool(alive)
        links = self.links
        if alive == links.arm_alive:
            return
        links.arm_alive = alive
        t_us = int(time_us)
        if alive:
            links.arm_alive_since_us = t_us
            self._nav.joints.thaw()
            self._events.text(SEV_INFO, "arm controller alive")
            return
        cmd = self._cmd
        if not cmd.armed:
            self._events.text(SEV_WARNING, "arm controller lost")
            return
        cmd.failsafe("arm controller lost: hold, arm frozen")
        self._nav.joints.freeze(t_us)
        if cmd.mode not in HOLD_MODES and not cmd.landed:
            cmd.switch("AUTO.LOITER", t_us, "arm controller lost")

    def set_plant_connected(self, connected: bool) -> None:
        """The plant (simulator) link went up or down."""
        connected = bool(connected)
        links = self.links
        if connected == links.plant_connected:
            return
        links.plant_connected = connected
        if connected:
            self._events.text(SEV_INFO, "plant link up")
            self._control.reset()
            return
        self._intake.invalidate()
        self._cmd.failsafe("plant link lost: sensors unhealthy")
        if self._cmd.armed:
            self._cmd.disarm(self._intake.time_us, True, "plant link lost")
