"""Which stamped input answers which step: the t_{k-1} rules of the lockstep contract.

Step k at sim time t_k (integer microseconds; docs/ARCHITECTURE.md, "Time step and ordering"): the
plant publishes its state of t_k, the autopilot answers with motor commands, the arm controller with
joint torques, and the plant steps to t_{k+1} with both held. Neither controller waits for the other
within a step: each uses what the other produced for the step before,

* the flight controller of t_k uses the arm state of t_{k-1} (:func:`flight_control_arm_state`);
* the joint controller answering the arm state of t_k uses the vehicle state of t_{k-1}
  (:func:`joint_control_vehicle_state`) and first applies the arm setpoints stamped before t_k
  (:func:`setpoints_due`).

In lockstep "of t_{k-1}" is "the newest stamped before t_k" (:func:`newest_before`): that is how
the rules are written, so they hold on any step grid. They are pure functions of time-ordered
sequences of stamped samples, oldest first (anything with an integer ``time_us``: the payloads of
``uam_sitl.contracts.codec``; a list, a deque or a ``uam_sitl.contracts.stamped.StampedBuffer``).
They never wait: when to wait for a sample that is late is each consumer's own business (the
autopilot's ``ArmLink.arm_state_for``, the arm controller's ``InputPolicy``), and the in-process
loop (``uam_sitl.paper.inprocess``) has every input of t_{k-1} before it needs it.

A stamp is checked, not trusted (docs/SECURITY.md, "Stamps are checked, not trusted"): no honest
producer can be more than one step ahead of the consumer's current step (:func:`beyond_next_step`),
so a sample stamped later is refused on arrival, counted, and never kept to be waited for or to push
an honest one out; the plant applies only the torque stamped with the step it waits for. Whether
the arm controller answers in lockstep is read off the plant's arm state (:func:`arm_answers`), not
off a liveliness token that anyone on the bus can declare.
"""

from __future__ import annotations

from itertools import takewhile


def newest_before(samples, t_us: int):
    """The newest of time-ordered ``samples`` (reversible) stamped strictly before ``t_us``, or None."""
    for s in reversed(samples):
        if s.time_us < t_us:
            return s
    return None


def flight_control_arm_state(arm_states, t_k: int):
    """The arm state the flight controller of step t_k uses: the one of t_{k-1}, the newest stamped
    before t_k, so the autopilot never waits for this step's joints. None when there is none (the
    first step of a run: the SITL plant free-runs at rest before lockstep, so there the autopilot has
    one; in-process the caller takes t_k's, the same rest state)."""
    return newest_before(arm_states, t_k)


def joint_control_vehicle_state(vehicle_states, t_k: int, max_age_us: int):
    """The vehicle state the joint controller answering the arm state of t_k uses: the newest stamped
    before t_k (t_{k-1}'s in lockstep); None when there is none or it is more than ``max_age_us``
    older than t_k (the joints are then held without the coupling feed-forward)."""
    vs = newest_before(vehicle_states, t_k)
    if vs is not None and t_k - vs.time_us > max_age_us:
        return None
    return vs


def setpoints_due(setpoints, t_k: int) -> list:
    """The arm setpoints the joint controller applies, oldest first, before answering the arm state
    of t_k: the leading ones of time-ordered ``setpoints`` stamped before t_k."""
    return list(takewhile(lambda sp: sp.time_us < t_k, setpoints))


# The arm controller answers in lockstep while the torque the plant applied is at most this much older
# than the arm state that reports it (sim time, us): one step in lockstep; 20 steps of 10 ms leave room
# for the free run before lockstep, where the plant takes the newest torque without waiting.
ARM_ANSWER_MAX_AGE_US = 200_000


def beyond_next_step(stamp_us: int, current_us: int | None, step_us: int | None) -> bool:
    """True when a sample stamped ``stamp_us`` is from beyond the step after the consumer's current
    one, ``current_us`` (its newest step, sim time us) with steps of ``step_us``: no honest producer
    is there yet, so the sample is refused. False while the consumer does not know its step yet
    (``current_us`` or ``step_us`` None; the caller drops what is beyond once it does)."""
    if current_us is None or step_us is None:
        return False
    return stamp_us > current_us + step_us


def arm_answers(arm_state, max_age_us: int = ARM_ANSWER_MAX_AGE_US) -> bool:
    """True when the plant's ``arm_state`` (``codec.ArmState``) says the arm controller answers: the
    torque it applied over the step that ended at ``arm_state.time_us`` is at most ``max_age_us``
    older than that (``torque_time_us`` 0: none yet, counted as old as the plant's clock)."""
    return arm_state.time_us - arm_state.torque_time_us <= max_age_us
