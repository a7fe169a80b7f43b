"""uam-sitl: the simulated unmanned aerial manipulator (plant), its PX4 simulator link, the Zenoh arm
bus, the one-command launcher and the in-process reproduction of the paper.

Layout (see docs/ARCHITECTURE.md): physics (``uam_sitl.model``, ``uam_sitl.plant``), transport
(``uam_sitl.sim_link``, ``uam_sitl.arm_bus``, ``uam_sitl.codec``, ``uam_sitl.mav``), orchestration
(``uam_sitl.sim_main``, ``uam_sitl.launcher``, ``uam_sitl.cli``).
"""

__version__ = "0.1.0"
