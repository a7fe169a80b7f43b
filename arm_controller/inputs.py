"""Which inputs answer the arm state of t_k: the t_{k-1} rule of the arm controller.

Ordering (ARCHITECTURE.md, "Time step and ordering"): the torque answering the arm state of t_k uses
the vehicle state and the setpoints stamped before t_k, i.e. those of t_{k-1}. They are normally
already here; while the autopilot is alive and keeps pace (its newest state is the one of t_{k-2})
and they are missing, the answer waits for them under a wall-clock bound, then goes on with the
newest and counts a late input. After a timeout it does not wait again until the autopilot
publishes again (a stalled autopilot costs one timeout, not one per step).

Which inputs those are is the lockstep contract's rule (``uam_sitl.contracts.lockstep``:
``setpoints_due``, ``joint_control_vehicle_state``); when to wait for them is this module's.
:class:`InputPolicy` is the state machine around both: it keeps the inputs (time-ordered
``StampedBuffer``s), the joint targets and the times of the last two arm states answered, and says
whether an answer has to wait (:meth:`InputPolicy.vs_needed`) and what it is made of
(:meth:`InputPolicy.select`). It never waits, sleeps or reads a clock, and knows nothing of Zenoh:
the caller (``arm_controller.worker``) holds :attr:`InputPolicy.cond` around every call and does the
waiting; the in-process loop (``uam_sitl.paper.inprocess.ArmSide``) calls it with every input
already there.

Stamps are checked, not trusted (``lockstep.beyond_next_step``): a vehicle state or setpoint stamped
beyond the step after the newest arm state answered cannot come from an honest autopilot (it has not
seen that step), so it is refused on arrival and counted (``future_inputs``); while the step is not
known yet (the first two arm states), what is beyond is dropped as soon as it is. A refused sample is
never kept: it cannot push true ones out of the bounded history, stand in for t_{k-1}'s, or end a wait.
"""

from __future__ import annotations

import logging
import math
import threading
from typing import NamedTuple

from uam_sitl.contracts import lockstep
from uam_sitl.contracts.codec import ArmSetpoint, ArmState, VehicleState
from uam_sitl.contracts.logutil import LimitedLog
from uam_sitl.contracts.stamped import StampedBuffer

from .config import ArmConfig
from .targets import JointTargets, apply_setpoint

log = logging.getLogger("arm_controller.node")
limited = LimitedLog(log, first=5, every=1000)  # bad input must not flood the log


class Selected(NamedTuple):
    """What answers one arm state: its vehicle state (None: hold the joints) and joint setpoint (a
    NamedTuple: one is built every step, at a third of a frozen dataclass's cost)."""

    vehicle_state: VehicleState | None
    setpoint: ArmSetpoint


class InputPolicy:
    """The arm controller's inputs and the t_{k-1} rule (module docstring).

    ``counters``: the node's counters (``arm_controller.node.COUNTERS``), counted here for the events
    of this rule. ``cond``: the lock of the inputs, shared with the caller's own state.
    """

    def __init__(self, config: ArmConfig, counters: dict, cond: threading.Condition | None = None) -> None:
        self.config = config
        self.counters = counters
        self.cond = cond if cond is not None else threading.Condition()
        self.vehicle_states: StampedBuffer[VehicleState] = StampedBuffer(config.history, self.cond)
        self.setpoints: StampedBuffer[ArmSetpoint] = StampedBuffer(config.history, self.cond)
        self.targets = JointTargets()
        self.prev_time: int | None = None   # t_{k-1}: time of the previous arm state answered
        self.prev2_time: int | None = None  # t_{k-2}
        self.autopilot_alive = False
        self.vs_stalled = False             # a wait timed out; don't wait until new input arrives

    # --- inputs -----------------------------------------------------------------------------------------
    def push_vehicle_state(self, vs: VehicleState) -> None:
        self.counters["vehicle_states"] += 1
        if self._refused(vs, "vehicle state"):
            return
        if self.vehicle_states.insert(vs):
            self.counters["reordered_inputs"] += 1
        self.vs_stalled = False

    def push_setpoint(self, sp: ArmSetpoint) -> None:
        self.counters["setpoints"] += 1
        if self._refused(sp, "setpoint"):
            return
        if self.setpoints.insert(sp):
            self.counters["reordered_inputs"] += 1

    @property
    def step_us(self) -> int | None:
        """The plant's step (sim time, us) as the last two arm states answered show it; None before."""
        if self.prev_time is None or self.prev2_time is None:
            return None
        return self.prev_time - self.prev2_time

    def _refused(self, sample, what: str) -> bool:
        """True (counted ``future_inputs``, logged) when ``sample`` is stamped beyond the step after the
        newest arm state answered."""
        if not lockstep.beyond_next_step(sample.time_us, self.prev_time, self.step_us):
            return False
        self.counters["future_inputs"] += 1
        n = self.counters["future_inputs"]
        limited(n, "%s stamped t=%d us refused: beyond the step after the arm state t=%d us; %d so far",
                what, sample.time_us, self.prev_time, n)
        return True

    def _drop_beyond_next_step(self) -> None:
        """Drop the inputs kept from before the step was known that are beyond the next one now."""
        step = self.step_us
        if step is None:
            return
        limit = self.prev_time + step
        dropped = self.vehicle_states.drop_after(limit) + self.setpoints.drop_after(limit)
        if dropped:
            self.counters["future_inputs"] += dropped

    def set_autopilot_alive(self, alive: bool) -> bool:
        """Record the autopilot's liveliness; True when it changed. Gone: its last state goes stale,
        and the joints are held until it is back."""
        changed = alive != self.autopilot_alive
        self.autopilot_alive = alive
        if not alive:
            self.vehicle_states.clear()
        return changed

    # --- the rule ---------------------------------------------------------------------------------------
    def vs_needed(self) -> bool:
        """The vehicle state of t_{k-1} is missing and worth waiting for.

        In lockstep the one of t_{k-2} is here for sure (the answer to t_{k-1} used it), so only the one
        of t_{k-1} can be in flight: wait while the newest is older than t_{k-1}. A newest state older
        than t_{k-2} means the plant is not waiting for the autopilot (free run before lockstep), and one
        newer than t_{k-1} (the autopilot's first, at start-up) means t_{k-1}'s will not come: nothing to
        wait for. (Samples are kept in time order, so one that arrives after a newer one still takes its
        place.) Setpoints are not waited for: the autopilot publishes one only when it changes, and
        before that step's vehicle state on the same session (autopilot.arm_link), so the setpoint of
        t_{k-1}, if any, is here once its vehicle state is."""
        newest = self.vehicle_states.newest
        if self.vs_stalled or newest is None or self.prev2_time is None:
            return False
        return self.prev2_time <= newest.time_us < self.prev_time

    def ready_now(self, st: ArmState) -> bool:
        """True if answering ``st`` needs no wait (so a Zenoh thread may do it)."""
        prev = self.prev_time
        if prev is None or st.time_us <= prev or not self.autopilot_alive:
            return True
        return not self.vs_needed()

    def begin(self, st: ArmState) -> bool:
        """Count ``st`` in (a sim time that went back resets the history); True when its answer may
        have to wait for the vehicle state of t_{k-1} (then wait while :meth:`vs_needed`)."""
        self.counters["arm_states"] += 1
        if self.prev_time is not None:
            if st.time_us < self.prev_time:
                self._reset_history(st.time_us)
            elif st.time_us == self.prev_time:
                self.counters["duplicate_arm_state"] += 1
        return self.prev_time is not None and st.time_us > self.prev_time

    def input_timed_out(self) -> None:
        """The vehicle state of t_{k-1} did not come within the bound: counted, and not waited for
        again until the autopilot publishes again."""
        self.vs_stalled = True
        self.counters["late_vehicle_state"] += 1
        n = self.counters["late_vehicle_state"]
        limited(n, "vehicle state of t=%d us not here within %.3f s: using the newest (%d late)",
                self.prev_time, self.config.input_timeout_s, n)

    def _reset_history(self, t_us: int) -> None:
        self.counters["time_reset"] += 1
        log.warning("sim time went back to %d us (previous %s): plant restarted, history cleared",
                    t_us, self.prev_time)
        self.vehicle_states.clear()
        self.setpoints.clear()
        self.prev_time = self.prev2_time = None

    def select(self, st: ArmState) -> Selected:
        """Apply the setpoints stamped before ``st`` (``lockstep.setpoints_due``), pick its vehicle
        state (``lockstep.joint_control_vehicle_state``), and move t_{k-1} on."""
        t = st.time_us
        if self.setpoints:  # most steps bring none: the autopilot publishes a setpoint when it changes
            due = lockstep.setpoints_due(self.setpoints, t)
            self.setpoints.drop_oldest(len(due))
            for sp in due:
                self.targets, clamped = apply_setpoint(self.targets, sp, self.config)
                nan = [j for j, v in (("q1", sp.q1), ("q2", sp.q2)) if math.isnan(v)]
                if nan:
                    self.counters["nan_targets"] += len(nan)
                if clamped:
                    self.counters["clamped_targets"] += len(clamped)
                    n = self.counters["clamped_targets"]
                    limited(n, "arm setpoint t=%d us: %s outside the joint range, clamped to q1=%.4f q2=%.4f rad "
                            "(requested q1=%.4f q2=%.4f); %d so far", sp.time_us, ",".join(clamped),
                            self.targets.q1, self.targets.q2, sp.q1, sp.q2, n)
        vs = lockstep.joint_control_vehicle_state(self.vehicle_states, t, self.config.max_vehicle_state_age_us)
        if vs is not None and self.prev_time is not None and vs.time_us < self.prev_time:
            self.counters["older_vehicle_state"] += 1
            n = self.counters["older_vehicle_state"]
            newest = self.vehicle_states.newest
            limited(n, "arm state t=%d us answered with the vehicle state of t=%d us, older than t_{k-1}=%d us "
                    "(newest %s, t_{k-2}=%s, autopilot alive %s); %d so far", t, vs.time_us, self.prev_time,
                    newest.time_us if newest is not None else None, self.prev2_time, self.autopilot_alive, n)
        if vs is None:
            self.counters["no_vehicle_state"] += 1
        if self.prev_time is None or t > self.prev_time:
            self.prev2_time, self.prev_time = self.prev_time, t
            self._drop_beyond_next_step()
        return Selected(vs, self.targets.as_setpoint(t))
