"""Speed of the plant alone (no sockets): ``full`` model, the paper scenario's inputs replayed.

A simple scripted pilot (``ScriptedPilot``: position PD -> thrust and attitude, attitude PD, joint
PD, quad-X allocation; it stands in for the autopilot) flies the paper's 50 s sequence once (take-off
to 1 m with yaw pi/6, y step, x step, joint 1 to pi/6, joint 2 to pi/4) and its motor commands and
joint torques are recorded per step. The benchmark then replays that recorded command sequence into a
fresh ``Plant`` (default config: full model, physical preset, 10 ms steps, the test's accuracy) and
times it. numba compile / cache load time is measured separately and excluded (warm-up first).

    python -m benchmarks.bench_plant [--cold]
"""

from __future__ import annotations

import math
import time

import numpy as np

from uam_sitl.model.rotors import command_from_thrust, wrench_matrix
from uam_sitl.plant.plant import Plant, PlantConfig


def _smoothstep(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


class ScriptedPilot:
    """A minimal stabilising pilot for plant tests and benchmarks (not the project's controller).

    ``targets``: list of (t_s, [x, y, z, psi, q1, q2]) in the model frame (NWU z-up, rad), each
    blended in from the previous one over ``blend_s`` seconds (quintic smoothstep).
    ``commands(state) -> (motor_commands (4,), joint_torques (2,))``.
    """

    def __init__(self, config: PlantConfig, targets, blend_s: float = 2.0):
        self.targets = [(float(t), np.asarray(v, dtype=float)) for t, v in targets]
        self.blend_s = blend_s
        p = config.uam_params
        self.mass = p.total_mass
        self.g = p.g
        self.J = np.array([p.Ix, p.Iy + 0.01, p.Iz])  # rough body + arm inertia
        self.rotors = config.rotors
        self.A_inv = np.linalg.inv(wrench_matrix(config.rotors))

    def reference(self, t_s: float) -> np.ndarray:
        ref = self.targets[0][1].copy()
        for t0, v in self.targets[1:]:
            if t_s > t0:
                ref = ref + (v - ref) * _smoothstep((t_s - t0) / self.blend_s)
        return ref

    def commands(self, state) -> tuple[np.ndarray, np.ndarray]:
        ref = self.reference(state.time_us * 1e-6)
        q, dq = state.q, state.dq
        a = 2.0 * (ref[0:3] - q[0:3]) - 2.5 * dq[0:3]
        a = np.clip(a, -3.0, 3.0)
        a[2] += self.g
        psi = q[5]
        ax = math.cos(psi) * a[0] + math.sin(psi) * a[1]
        ay = -math.sin(psi) * a[0] + math.cos(psi) * a[1]
        theta_d = math.atan2(ax, a[2])
        phi_d = math.atan2(-ay, math.hypot(ax, a[2]))
        att_d = np.array([phi_d, theta_d, ref[3]])
        ct, cf = math.cos(q[4]), math.cos(q[3])
        T = self.mass * a[2] / max(ct * cf, 0.5)
        tau = self.J * (40.0 * (att_d - q[3:6]) - 11.0 * dq[3:6])
        thrusts = self.A_inv @ np.array([T, tau[0], tau[1], tau[2]])
        motors = command_from_thrust(self.rotors, thrusts)
        joints = 0.5 * (ref[4:6] - q[6:8]) - 0.05 * dq[6:8]
        return motors, joints


def paper_pilot_targets() -> list:
    """The paper's sequence in the model frame (NWU): up 1 m, yaw pi/6; y, x steps; the joints."""
    y_nwu = -1.0  # the scenario's 1 m east (NED) is -1 m in NWU
    psi = -math.pi / 6  # NED yaw +pi/6
    return [
        (0.0, [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        (0.0, [0.0, 0.0, 1.0, psi, 0.0, 0.0]),
        (10.0, [0.0, y_nwu, 1.0, psi, 0.0, 0.0]),
        (20.0, [1.0, y_nwu, 1.0, psi, 0.0, 0.0]),
        (30.0, [1.0, y_nwu, 1.0, psi, math.pi / 6, 0.0]),
        (40.0, [1.0, y_nwu, 1.0, psi, math.pi / 6, math.pi / 4]),
    ]


def record_flight(config: PlantConfig, targets, duration_s: float):
    """Fly ``ScriptedPilot(targets)`` for ``duration_s``; returns (motors (n, 4), joints (n, 2),
    states list of length n + 1 (the initial state first))."""
    plant = Plant(config)
    pilot = ScriptedPilot(config, targets)
    n = int(round(duration_s * 1e6)) // config.step_us
    motors = np.empty((n, 4))
    joints = np.empty((n, 2))
    states = [plant.state]
    for k in range(n):
        m, j = pilot.commands(plant.state)
        motors[k], joints[k] = m, j
        states.append(plant.step(m, j))
    return motors, joints, states


def replay(config: PlantConfig, motors, joints) -> Plant:
    """A fresh plant stepped through the recorded commands."""
    plant = Plant(config)
    for m, j in zip(motors, joints):
        plant.step(m, j)
    return plant


def cold_compile_s() -> float:
    """Wall time of a fresh interpreter importing the plant and taking one step with an empty numba
    cache (a temporary NUMBA_CACHE_DIR): the first run after a clone or a regeneration."""
    import os
    import subprocess
    import sys
    import tempfile

    code = "from uam_sitl.plant.plant import Plant; Plant().step((0.5,) * 4, (0.0, 0.0))"
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, NUMBA_CACHE_DIR=tmp)
        t = time.perf_counter()
        subprocess.run([sys.executable, "-c", code], env=env, check=True, timeout=600)
        return time.perf_counter() - t


def run(duration_s: float = 50.0, repeats: int = 3, quick: bool = False) -> dict:
    """Figures of the plant benchmark (``quick``: one timed replay instead of ``repeats``)."""
    if quick:
        repeats = 1
    t0 = time.perf_counter()
    warm = Plant(PlantConfig())
    warm.step((0.5,) * 4, (0.0, 0.0))
    warmup_s = time.perf_counter() - t0
    config = PlantConfig()
    motors, joints, states = record_flight(config, paper_pilot_targets(), duration_s)
    walls = []
    for _ in range(repeats):
        t = time.perf_counter()
        plant = replay(config, motors, joints)
        walls.append(time.perf_counter() - t)
    wall = min(walls)
    n = len(motors)
    final = plant.state
    return {
        "realtime_ratio": {"value": duration_s / wall, "unit": "x", "target": ">= 100"},
        "wall_s_per_50s": {"value": wall * 50.0 / duration_s, "unit": "s", "target": "<= 0.5"},
        "step_us": {"value": wall / n * 1e6, "unit": "us"},
        "warmup_s": {"value": warmup_s, "unit": "s"},  # import + first step, numba cache warm
        "note": (f"full model, physical preset, step {config.step_us} us x {config.substeps} RK4 "
                 f"substeps, {n} steps replayed; final x, y, z = "
                 f"{final.q[0]:.3f}, {final.q[1]:.3f}, {final.q[2]:.3f} m"),
    }


def main() -> None:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cold", action="store_true", help="also measure the cold numba compile (~30 s)")
    args = ap.parse_args()
    res = run()
    if args.cold:
        res["cold_compile_s"] = {"value": cold_compile_s(), "unit": "s"}
    for k, v in res.items():
        if isinstance(v, dict):
            print(f"{k:16s} {v['value']:12.4g} {v.get('unit', ''):3s} {v.get('target', '')}")
        else:
            print(f"{k:16s} {v}")


if __name__ == "__main__":
    main()
