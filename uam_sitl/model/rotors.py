"""Quad-X rotors: geometry in PX4 order, thrust and drag-torque coefficients, motor lag, allocation maths.

PX4 quad-X order (seen from above, body FLU: x forward, y left):
    1 front-right (CCW)   2 rear-left (CCW)   3 front-left (CW)   4 rear-right (CW)
each at distance ``d`` from the body z axis on the +-45 deg diagonals, in the body x-y plane through
the body origin. Rotor i at speed omega_i (rad/s) gives thrust T_i = kf omega_i^2 (N, along body +z)
and a reaction torque on the body about body z of -s_i km omega_i^2, with s_i = +1 for a CCW rotor
(its drag torque turns the body clockwise seen from above, i.e. negative FLU yaw), -1 for CW.

A HIL_ACTUATOR_CONTROLS value u in 0..1 is a rotor speed command omega_cmd = u * omega_max; the
rotor follows it with a first-order lag, omega' = (omega_cmd - omega) / tau_motor.

Defaults (docs/MODEL.md): omega_max = 1100 rad/s (10 500 rpm, a 10-inch propeller class), kf = 7.0e-6
N s^2 (max thrust 8.47 N per rotor, 33.9 N in all: 2.0 x the 1.73 kg UAM's weight, hover at
u = 0.708), km = 1.1e-7 N m s^2 (km / kf = 0.0157 m), tau_motor = 0.02 s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

N_ROTORS = 4


@dataclass(frozen=True)
class RotorConfig:
    """Rotor constants. d: m; kf: N/(rad/s)^2; km: N m/(rad/s)^2; omega_max: rad/s; tau_motor: s.

    spin: +1 CCW / -1 CW seen from above, PX4 order (1 FR, 2 RL, 3 FL, 4 RR).
    """

    d: float = 0.275
    kf: float = 7.0e-6
    km: float = 1.1e-7
    omega_max: float = 1100.0
    tau_motor: float = 0.02
    spin: tuple[int, int, int, int] = (1, 1, -1, -1)

    def __post_init__(self):
        for name in ("d", "kf", "km", "omega_max", "tau_motor"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"RotorConfig.{name} must be a finite positive number, got {v!r}")
        if len(self.spin) != N_ROTORS or any(s not in (-1, 1) for s in self.spin):
            raise ValueError(f"RotorConfig.spin must be 4 values of +1/-1, got {self.spin!r}")

    @property
    def thrust_max(self) -> float:
        """Thrust of one rotor at omega_max (N)."""
        return self.kf * self.omega_max ** 2


def rotor_positions(cfg: RotorConfig) -> np.ndarray:
    """(4, 2) rotor [x, y] positions in body FLU (m), PX4 order."""
    a = cfg.d / math.sqrt(2.0)
    return np.array([[a, -a], [-a, a], [a, a], [-a, -a]])


def wrench_matrix(cfg: RotorConfig) -> np.ndarray:
    """A (4x4) with body FLU [T, tau_x, tau_y, tau_z] = A @ rotor_thrusts (N, N m).

    T = sum T_i; tau_x = sum y_i T_i; tau_y = -sum x_i T_i; tau_z = -sum s_i (km/kf) T_i.
    """
    pos = rotor_positions(cfg)
    spin = np.asarray(cfg.spin, dtype=float)
    return np.vstack([np.ones(N_ROTORS), pos[:, 1], -pos[:, 0], -spin * (cfg.km / cfg.kf)])


def thrust_from_command(cfg: RotorConfig, u) -> np.ndarray:
    """Steady-state rotor thrusts (N) of commands u in 0..1 (clipped): kf (u omega_max)^2."""
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    return cfg.kf * (u * cfg.omega_max) ** 2


def rotor_thrust(cfg: RotorConfig, command01) -> np.ndarray:
    """Alias of ``thrust_from_command`` (the name used in docs/ARCHITECTURE.md)."""
    return thrust_from_command(cfg, command01)


def command_from_thrust(cfg: RotorConfig, thrust) -> np.ndarray:
    """Commands in 0..1 giving the steady-state thrusts ``thrust`` (N; clipped to 0..thrust_max)."""
    t = np.clip(np.asarray(thrust, dtype=float), 0.0, cfg.thrust_max)
    return np.sqrt(t / cfg.kf) / cfg.omega_max


def rotor_config_vector(cfg: RotorConfig) -> np.ndarray:
    """[kf, tau_motor, omega_max, A (16, row-major wrench_matrix)] for compiled code (the plant kernel)."""
    return np.concatenate(([cfg.kf, cfg.tau_motor, cfg.omega_max], wrench_matrix(cfg).ravel())).astype(np.float64)


# Method spellings of the functions above (docs/ARCHITECTURE.md writes them as methods).
RotorConfig.wrench_matrix = wrench_matrix
RotorConfig.rotor_thrust = rotor_thrust
RotorConfig.thrust_from_command = thrust_from_command
RotorConfig.command_from_thrust = command_from_thrust
