"""Mission (AUTO.MISSION): fly the mission store's items (``autopilot.mission``) on sim time.

The store's executor decides which item is current and when it is done; this behaviour turns its
actions into targets: waypoints and takeoff items into position targets, land items into the land
behaviour, actuator items into joint targets, CONDITION_YAW into a yaw target; a return-to-launch item
raises :attr:`MissionMode.rtl_requested`, which the commander answers by switching to AUTO.RTL (as
PX4's navigator asks its commander).
"""

from __future__ import annotations

import math

from ..mission import MISSION_STATE_ACTIVE, Goto, Land, ReturnToLaunch, SetJoints, Takeoff, TurnTo


class MissionMode:
    """``store``: the :class:`~autopilot.mission.MissionStore`; ``land``, ``joints``: the navigator's
    land behaviour and joint targets."""

    def __init__(self, ctx, store, land, joints) -> None:
        self._ctx = ctx
        self._store = store
        self._land = land
        self._joints = joints
        self.rtl_requested = False

    def enter(self, t_us: int) -> None:
        """Resume the current item (start the mission unless it is running)."""
        if self._store.state != MISSION_STATE_ACTIVE:
            self._store.start(t_us)
        self.run(t_us)

    def restart(self, t_us: int) -> None:
        """Start the mission at its current item."""
        self._store.start(t_us)
        self.run(t_us)

    def pause(self, t_us: int) -> None:
        self._store.pause(t_us)

    def run(self, t_us: int) -> None:
        """One tick of the executor and the targets of what it started."""
        ctx, store = self._ctx, self._store
        store.default_acceptance_m = ctx.param("NAV_ACC_RAD")
        for act in store.tick(t_us, ctx.pos_ned, ctx.landed, ctx.yaw_ned):
            if isinstance(act, (Goto, Takeoff)):
                self._land.reset()  # a landing item before this one is over
            if isinstance(act, Goto):
                ctx.path.set_position(t_us, act.pos_ned, act.yaw_ned)
            elif isinstance(act, Takeoff):
                n, e, d = act.pos_ned
                if not math.isfinite(n):
                    n, e = ctx.pos_ned[0], ctx.pos_ned[1]
                ctx.path.set_position(t_us, (n, e, d), math.nan)
            elif isinstance(act, Land):
                self._land.start(t_us, act.pos_ned)
            elif isinstance(act, SetJoints):
                self._joints.set_normalised(t_us, act.p1, act.p2, "mission")
            elif isinstance(act, TurnTo):
                ctx.path.set_position(t_us, None, act.yaw_ned)
            elif isinstance(act, ReturnToLaunch):
                self.rtl_requested = True
        if self._land.active:
            self._land.tick(t_us)
        ctx.events.collect_mission()
