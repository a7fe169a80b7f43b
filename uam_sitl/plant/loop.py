"""The plant's step loop, and the rules that say which stamped inputs each side of a step answers with.

One loop steps every plant: the SITL process (``uam_sitl.sim.main.SimServer``: its backend sends the
state over TCP and Zenoh and waits for the replies) and the in-process reference
(``uam_sitl.paper.inprocess``: its backend calls the estimator and the controllers directly). The
backend is the seam between the physics and the transport:

    for step k at sim time t_k (docs/ARCHITECTURE.md, "Time step and ordering"):
        commands = backend.exchange(state at t_k)   # publish / control; None: stop
        state = plant.step(*commands)               # to t_{k+1}, commands held (zero-order hold)
        backend.stepped(state)                      # pacing, logs

``commands`` are the arguments of the plant's ``step``: (motor commands 0..1 (4), joint torques N m
(2)) for ``uam_sitl.plant.plant.Plant``, (generalised force (8),) for ``FullyActuatedPlant``. The loop
ends when the stop flag is set, the backend returns None, the requested number of steps is done, or
the run diverged: the plant raised FloatingPointError and the backend did not take it (a backend that
does, e.g. the SITL, gets the plant reset to its initial state and goes on), or the ``diverged``
predicate holds for the new state.

The input rules (the second half of this module) are pure functions of time-ordered histories of
stamped messages (anything with an integer ``time_us``); the in-process backend applies them, and
they are the rules the autopilot and the arm controller apply to what arrives over the bus.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

from uam_sitl.plant.state import PlantState

END_STOPPED = "stopped"
END_STEPS = "steps"
END_DIVERGED = "diverged"


class Backend:
    """What the loop needs of a transport (or of the in-process controllers): override ``exchange``;
    ``stepped`` and ``plant_failed`` have do-nothing / give-up defaults."""

    def exchange(self, state: PlantState) -> tuple | None:
        """Hand over the plant's state at t_k = ``state.time_us``; return the arguments of
        ``plant.step`` to hold over [t_k, t_{k+1}), or None to stop before stepping."""
        raise NotImplementedError

    def stepped(self, state: PlantState) -> None:
        """The plant has stepped to ``state`` (t_{k+1})."""

    def plant_failed(self, exc: FloatingPointError) -> bool:
        """The plant raised ``exc`` (a non-finite state). True: the loop resets the plant to its
        initial state and goes on; False (default): the run ends as diverged."""
        return False


@dataclass(frozen=True)
class LoopEnd:
    """Why and where a loop ended: ``reason`` END_STOPPED | END_STEPS | END_DIVERGED, ``steps``
    taken, the last ``state`` (for a diverged run: the one that diverged, or the last finite one when
    the plant raised)."""

    reason: str
    steps: int
    state: PlantState

    @property
    def diverged(self) -> bool:
        return self.reason == END_DIVERGED


def run(plant, backend: Backend, *, stop=None, steps: int | None = None,
        diverged: Callable[[PlantState], bool] | None = None) -> LoopEnd:
    """Step ``plant`` (``.state``, ``.step(*commands)``, ``.reset()``) with ``backend`` until ``stop``
    (anything with ``is_set()``; None: never) is set, ``steps`` steps are done (None: no limit) or the
    run diverged (module docstring)."""
    exchange, step, stepped = backend.exchange, plant.step, backend.stepped  # bound once: the hot loop
    state = plant.state
    k = 0
    while True:
        if stop is not None and stop.is_set():
            return LoopEnd(END_STOPPED, k, state)
        if steps is not None and k >= steps:
            return LoopEnd(END_STEPS, k, state)
        commands = exchange(state)
        if commands is None:
            return LoopEnd(END_STOPPED, k, state)
        try:
            state = step(*commands)
        except FloatingPointError as exc:
            if not backend.plant_failed(exc):
                return LoopEnd(END_DIVERGED, k, state)
            state = plant.reset()
        k += 1
        stepped(state)
        if diverged is not None and diverged(state):
            return LoopEnd(END_DIVERGED, k, state)


# ----------------------------------------------------------------------------- the input rules of step k

def newest_before(history: Sequence, t_us: int):
    """The newest item of time-ordered ``history`` stamped strictly before ``t_us``, or None."""
    for item in reversed(history):
        if item.time_us < t_us:
            return item
    return None


def flight_control_arm_state(arm_states: Sequence, t_k: int):
    """The arm state the flight controller of step t_k uses: the one of t_{k-1} (in lockstep the
    newest stamped before t_k), so the autopilot never waits for this step's joints. None when there
    is none before t_k (the first step of a run: the SITL plant free-runs at rest before lockstep, so
    there the autopilot has one; in-process the caller falls back to t_k's, the same rest state)."""
    return newest_before(arm_states, t_k)


def joint_control_vehicle_state(vehicle_states: Sequence, t_k: int, max_age_us: int):
    """The vehicle state the joint controller answering the arm state of t_k uses: the newest stamped
    before t_k (t_{k-1}'s in lockstep), None when there is none or it is older than ``max_age_us``
    (the joints are then held without the coupling feed-forward)."""
    for vs in reversed(vehicle_states):  # newest_before, written out: this runs every step
        if vs.time_us < t_k:
            return vs if t_k - vs.time_us <= max_age_us else None
    return None


def setpoints_due(setpoints: Sequence, t_k: int) -> list:
    """The arm setpoints the joint controller applies, in order, before answering the arm state of
    t_k: those stamped before t_k (time-ordered ``setpoints``)."""
    return [sp for sp in setpoints if sp.time_us < t_k]
