"""The navigator (PX4's Navigator): the flight behaviour of each mode, one module each.

The commander says which mode is on; :meth:`Navigator.enter` starts its behaviour (targets on the
setpoint path), :meth:`Navigator.tick` runs it once per step. What the behaviours read and write is
their :class:`~autopilot.navigator.context.NavContext`.
"""

from __future__ import annotations

import numpy as np

from ..commander.rules import HOLD_MODES
from .context import NavContext
from .hold import hold_here
from .joints import ArmJoints
from .land import DESCEND, DOWN, LandMode
from .mission import MissionMode
from .offboard import OffboardMode
from .orbit import OrbitMode
from .reposition import Brake, RepositionMode
from .rtl import RtlMode
from .takeoff import TakeoffMode


class Navigator:
    """The behaviours (``takeoff``, ``land``, ``rtl``, ``mission``, ``offboard``, ``reposition`` (in
    AUTO.LOITER), ``orbit``; hold is a function) and the joint targets (``joints``), over one context
    (``config``, ``params``, ``path``, ``intake``, ``land`` detector, ``events``; ``mission``: the
    mission store; ``rally``: the rally points RTL may return to; ``arm_alive()``: whether an arm
    controller is alive, for the joint targets)."""

    def __init__(self, config, params, path, intake, land, mission, events, rally=None,
                 arm_alive=lambda: True) -> None:
        self.ctx = ctx = NavContext(config, params, path, intake, land, events)
        self.takeoff = TakeoffMode(ctx)
        self.land = LandMode(ctx)
        self.rtl = RtlMode(ctx, self.land, rally)
        self.joints = ArmJoints(ctx, arm_alive)
        self.mission = MissionMode(ctx, mission, self.land, self.joints)
        self.offboard = OffboardMode(ctx)
        self.reposition = RepositionMode(ctx)
        self.orbit = OrbitMode(ctx)
        self.brake = Brake(ctx)
        self._brake_first = False  # the last mode left an orbit or a cruise moving: brake, then enter

    @property
    def home_ned(self) -> np.ndarray:
        return self.ctx.home_ned

    @property
    def alt_m(self) -> float:
        """Height above home (m, up)."""
        return self.ctx.alt

    def set_home_here(self) -> None:
        """Home on the ground below the vehicle."""
        self.ctx.home_ned = np.array(self.ctx.on_ground_here())

    def rest_at_vehicle(self) -> None:
        """Rest every reference at the vehicle (on the ground when landed), keeping the joint targets."""
        ctx = self.ctx
        ctx.path.reset(ctx.pos_ned if not ctx.landed else ctx.on_ground_here(), ctx.yaw_ned)

    def enter(self, mode: str, t_us: int) -> None:
        """Start ``mode``'s behaviour (armed); after a moving orbit or reposition cruise, once braked."""
        if self._brake_first:
            self._brake_first = False
            self.brake.start(t_us)
            self.brake.tick(t_us)
            return
        self._enter(mode, t_us)

    def _enter(self, mode: str, t_us: int) -> None:
        if mode in HOLD_MODES:
            hold_here(self.ctx, t_us)
        elif mode == "AUTO.TAKEOFF":
            self.takeoff.enter(t_us)
        elif mode == "AUTO.LAND":
            self.land.start(t_us)
        elif mode == "AUTO.RTL":
            self.rtl.start(t_us)
        elif mode == "AUTO.MISSION":
            self.mission.enter(t_us)
        elif mode == "OFFBOARD":
            self.offboard.enter(t_us)
        elif mode == "POSCTL.ORBIT":
            self.orbit.enter(t_us)

    def start_reposition(self, t_us: int, target_ned, yaw_ned: float, speed_mps: float) -> None:
        """Fly to ``target_ned`` (NED m; yaw ``yaw_ned`` rad, NaN: keep) at ``speed_mps`` in AUTO.LOITER: at
        once, or once a moving reference is braked (the cruise must not overwrite the brake's velocity)."""
        self.reposition.start(t_us, target_ned, yaw_ned, speed_mps)
        if not self.brake.active:
            self.reposition.tick(t_us)

    def tick(self, mode: str, t_us: int) -> None:
        """One step of ``mode``'s behaviour (hold, takeoff and offboard need none)."""
        if self.brake.active:
            if self.brake.tick(t_us):
                self._enter(mode, t_us)
            return
        if mode == "AUTO.LOITER" and self.reposition.active:
            self.reposition.tick(t_us)
        elif mode == "POSCTL.ORBIT":
            self.orbit.tick(t_us)
        elif mode == "AUTO.MISSION":
            self.mission.run(t_us)
        elif mode == "AUTO.LAND":
            self.land.tick(t_us)
        elif mode == "AUTO.RTL":
            self.rtl.tick(t_us)

    def reset_phases(self) -> None:
        """A new mode: no landing, return, reposition or orbit under way (a moving orbit or cruise
        is braked before the new mode's behaviour starts)."""
        self._brake_first = self.ctx.path.velocity_mode and (self.orbit.active or self.reposition.active or
                                                             self.brake.active)
        self.brake.active = False
        self.land.reset()
        self.rtl.reset()
        self.reposition.reset()
        self.orbit.active = False

    def landing(self, mode: str) -> bool:
        """Whether ``mode``'s behaviour is bringing the vehicle down (MAV_LANDED_STATE_LANDING)."""
        phase = self.land.phase
        return mode == "AUTO.LAND" or (mode == "AUTO.RTL" and phase in (DESCEND, DOWN)) or phase == DESCEND

    def target_height_m(self) -> float:
        """Height of the position target above the ground (m, up)."""
        tgt, _ = self.ctx.path.target_ned()
        return float(-(tgt[2] - self.ctx.ground_down))
