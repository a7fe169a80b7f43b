"""The peer: a 50 s quadrotor flight in RotorPy, measured in the same run as ours.

RotorPy (PyPI ``rotorpy``, installed only for the benchmark: ``pip install -e '.[bench]'``) is a Python
multirotor simulator: a Crazyflie ``Multirotor`` with its ``SE3Control`` geometric controller flying to
and holding a point 1 m away (a step response, then hover) at 100 Hz, the same step as ours. The figure
is simulated seconds per wall second, comparable with ``system.realtime_ratio_1`` (our whole stack) and
``reproduce.realtime_ratio`` (our controller + plant in-process).

If RotorPy is not installed, :func:`run` raises :class:`PeerUnavailable` with the command that installs
it; the runner marks the row as not run (never a made-up number).
"""

from __future__ import annotations

import importlib.util
import time

FLIGHT_S = 50.0
SIM_RATE_HZ = 100
INSTALL_HINT = "pip install -e '.[bench]'   (or: pip install 'rotorpy>=2.0')"


class PeerUnavailable(RuntimeError):
    """RotorPy is not installed; the message says how to install it."""


def available() -> bool:
    return importlib.util.find_spec("rotorpy") is not None


def flight(flight_s: float = FLIGHT_S) -> dict:
    """One RotorPy flight of ``flight_s`` simulated seconds; returns wall time and the end state."""
    if not available():
        raise PeerUnavailable(f"RotorPy is not installed: {INSTALL_HINT}")
    import numpy as np
    from rotorpy.controllers.quadrotor_control import SE3Control
    from rotorpy.environments import Environment
    from rotorpy.trajectories.hover_traj import HoverTraj
    from rotorpy.vehicles.crazyflie_params import quad_params
    from rotorpy.vehicles.multirotor import Multirotor

    env = Environment(vehicle=Multirotor(quad_params), controller=SE3Control(quad_params),
                      trajectory=HoverTraj(x0=np.array([1.0, 1.0, 1.0])), sim_rate=SIM_RATE_HZ)
    t0, c0 = time.perf_counter(), time.process_time()
    result = env.run(t_final=flight_s)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    sim_s = float(min(flight_s, result["time"][-1]))
    end = result["state"]["x"][-1]
    return {"wall_s": wall, "cpu_s": cpu, "sim_s": sim_s, "exit": str(result["exit"].value),
            "end_error_m": float(np.linalg.norm(end - np.array([1.0, 1.0, 1.0])))}


def run(quick: bool = False) -> dict:
    """One 50 s RotorPy flight: simulated seconds per wall second (the runner repeats it)."""
    f = flight(FLIGHT_S)
    return {
        "sim_per_wall": {"value": f["sim_s"] / f["wall_s"], "unit": "sim s / wall s",
                         "target": ""},
        "sim_per_cpu": {"value": f["sim_s"] / f["cpu_s"], "unit": "sim s / CPU s"},
        "flight_wall_s": {"value": f["wall_s"], "unit": "s"},
        "end_error_m": {"value": f["end_error_m"], "unit": "m"},
        "what": f"RotorPy {_version()} Crazyflie + SE3Control, {FLIGHT_S:.0f} s at {SIM_RATE_HZ} Hz",
    }


def _version() -> str:
    try:
        from importlib.metadata import version
        return version("rotorpy")
    except Exception:  # noqa: BLE001 - only a label
        return "?"


if __name__ == "__main__":
    try:
        print(run())
    except PeerUnavailable as exc:
        print(exc)
