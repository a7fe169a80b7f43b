"""The plant's step loop and its seam to the transport, the backend.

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

Which stamped input each side of step k answers with (those of t_{k-1}) is the contract's, not the
loop's: ``uam_sitl.contracts.lockstep``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from uam_sitl.plant.state import PlantState

END_STOPPED = "stopped"
END_STEPS = "steps"
END_DIVERGED = "diverged"
FAST_FORWARD_MAX_STEPS = 1000  # steps one fast-forward call may make in a run without a step count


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
        diverged: Callable[[PlantState], bool] | None = None, fast_forward=None) -> LoopEnd:
    """Step ``plant`` (``.state``, ``.step(*commands)``, ``.reset()``) with ``backend`` until ``stop``
    (anything with ``is_set()``; None: never) is set, ``steps`` steps are done (None: no limit) or the
    run diverged (module docstring).

    ``fast_forward(state, max_steps) -> (n, state, diverged)``, when given, is asked before each
    step to make up to ``max_steps`` steps itself, as exchange and step would (the in-process loop's
    compiled steps, ``uam_sitl.paper.compiled_loop``; ``stepped`` is not called for them): n steps
    made, the plant's state after them, and whether the last one ended in the ``diverged`` state.
    With n = 0 the loop makes the step. ``stop`` is looked at between its calls."""
    exchange, step, stepped = backend.exchange, plant.step, backend.stepped  # bound once: the hot loop
    state = plant.state
    k = 0
    while True:
        if stop is not None and stop.is_set():
            return LoopEnd(END_STOPPED, k, state)
        if steps is not None and k >= steps:
            return LoopEnd(END_STEPS, k, state)
        if fast_forward is not None:
            n, state, ended = fast_forward(state, FAST_FORWARD_MAX_STEPS if steps is None else steps - k)
            if n:
                k += n
                if ended:
                    return LoopEnd(END_DIVERGED, k, state)
                continue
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

