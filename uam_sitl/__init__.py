"""uam-sitl: the simulated unmanned aerial manipulator (plant), its PX4 simulator link, the Zenoh arm
bus, the one-command launcher and the in-process reproduction of the paper.

Layout (see docs/ARCHITECTURE.md): physics (``uam_sitl.model``, ``uam_sitl.plant.plant``), transport
(``uam_sitl.sim.sim_link``, ``uam_sitl.sim.arm_bus``, ``uam_sitl.contracts.codec``, ``uam_sitl.contracts.mav``), orchestration
(``uam_sitl.sim.main``, ``uam_sitl.orchestration.launcher``, ``uam_sitl.orchestration.cli``).
"""

__version__ = "0.1.0"
