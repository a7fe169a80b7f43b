"""Imported once by the fork server's template process (``uam_sitl.orchestration.forkserver``): the programs a
stack runs, and their compiled kernels loaded, so that a forked child starts without either. (The
Zenoh router is not among them: it starts as a fresh interpreter beside the template's loading,
``launcher.Stack._spawn``.)

Opens nothing (no Zenoh session, socket or file): the template is forked for every process.
"""

from __future__ import annotations

import arm_controller.main  # noqa: F401 - imported for the children
import autopilot.main  # noqa: F401
import uam_sitl.sim.main  # noqa: F401
from arm_controller.main import build_joint_law, warm_up
from uam_sitl.control.config import ControlConfig
from autopilot.vehicle import warm_up_controllers
from uam_sitl.control.estimator import estimate_from_odometry
from uam_sitl.plant.plant import Plant, PlantConfig
from uam_sitl.plant.sensors import odometry_from_state


def _load_kernels() -> None:
    plant = Plant(PlantConfig())
    for _ in range(2):
        state = plant.step([0.1, 0.1, 0.1, 0.1], [0.0, 0.0])
    estimate_from_odometry(odometry_from_state(state))  # the plant's ODOMETRY, the autopilot's estimate
    warm_up_controllers(ControlConfig())
    for controller in ("ismc", "smc", "pid"):
        warm_up(build_joint_law(controller))


_load_kernels()
