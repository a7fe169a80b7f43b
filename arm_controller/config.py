"""Configuration of the arm controller process (TOML section ``[arm]``), paper values as defaults.

The joint ranges are the same defaults as the autopilot's parameters ``ARM_Q1_MIN``/``MAX`` and
``ARM_Q2_MIN``/``MAX`` (INTERFACES.md, "Arm commands"): the autopilot maps DO_SET_ACTUATOR's -1..1 onto
them, and this process clamps any target that still falls outside them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from uam_sitl.control import registry

# Joint ranges (rad), relative to the body as the model defines q1, q2 (docs/MODEL.md). One place:
# the autopilot's ARM_Q*_MIN/MAX defaults should use these too.
Q1_MIN_DEFAULT = -math.pi / 2
Q1_MAX_DEFAULT = math.pi / 2
Q2_MIN_DEFAULT = -math.pi / 2
Q2_MAX_DEFAULT = math.pi / 2


@dataclass(frozen=True)
class ArmConfig:
    """``[arm]``: joint range, controller choice and how long to wait for late inputs.

    q1_min .. q2_max: joint target range (rad); targets outside are clamped, logged and counted.
    controller: joint law, a name of ``uam_sitl.control.registry`` (``ismc`` | ``smc`` | ``pid`` or a
        plug-in's; gains come from the ``[control]`` section).
    input_timeout_s: wall-clock bound (s) on waiting for the vehicle state / setpoint of the previous
        step while the autopilot is alive (ARCHITECTURE.md, "Time step and ordering"). Below the
        plant's ``lockstep_timeout_s`` (0.5 s), so a late input still gives a torque in time; long
        enough that a process descheduled on a loaded machine (50 ms seen) is not counted late.
    history: how many vehicle states / setpoints to keep while they wait for their arm state.
    max_vehicle_state_age_us: sim-time age (us) beyond which a vehicle state is too old to use; the
        joints are then held without the coupling feed-forward.
    """

    q1_min: float = Q1_MIN_DEFAULT
    q1_max: float = Q1_MAX_DEFAULT
    q2_min: float = Q2_MIN_DEFAULT
    q2_max: float = Q2_MAX_DEFAULT
    controller: str = "ismc"
    input_timeout_s: float = 0.3
    history: int = 64
    max_vehicle_state_age_us: int = 100_000

    def __post_init__(self) -> None:
        if not registry.is_controller(self.controller):
            raise ValueError(f"controller must be one of {', '.join(registry.controller_names())}, "
                             f"got {self.controller!r}")
        for lo, hi, name in ((self.q1_min, self.q1_max, "q1"), (self.q2_min, self.q2_max, "q2")):
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"{name}_min must be < {name}_max (finite), got {lo}, {hi}")
        if not (self.input_timeout_s > 0 and math.isfinite(self.input_timeout_s)):
            raise ValueError(f"input_timeout_s must be > 0, got {self.input_timeout_s}")
        if self.history < 2:
            raise ValueError(f"history must be >= 2, got {self.history}")
        if self.max_vehicle_state_age_us <= 0:
            raise ValueError(f"max_vehicle_state_age_us must be > 0, got {self.max_vehicle_state_age_us}")
