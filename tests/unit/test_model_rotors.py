"""Quad-X rotor geometry, signs and constants (PX4 order 1 FR, 2 RL, 3 FL, 4 RR; body FLU)."""

from __future__ import annotations

import numpy as np
import pytest

from uam_sitl.model.params import PHYSICAL
from uam_sitl.model.rotors import (RotorConfig, command_from_thrust, rotor_positions, thrust_from_command,
                                   wrench_matrix)

CFG = RotorConfig()


def test_positions_follow_px4_quad_x_order():
    pos = rotor_positions(CFG)
    assert np.allclose(np.hypot(pos[:, 0], pos[:, 1]), 0.275)
    front, left = pos[:, 0] > 0, pos[:, 1] > 0
    assert list(front) == [True, False, True, False]
    assert list(left) == [False, True, True, False]


def test_wrench_signs():
    A = wrench_matrix(CFG)
    hover = np.full(4, 4.0)
    assert np.allclose(A @ hover, [16.0, 0, 0, 0])
    # more thrust on the front rotors (1, 3): nose up = negative FLU pitch moment
    assert (A @ np.array([5.0, 4.0, 5.0, 4.0]))[2] < 0
    # more thrust on the right rotors (1, 4): right side up = negative FLU roll moment
    assert (A @ np.array([5.0, 4.0, 4.0, 5.0]))[1] < 0
    # CCW rotors 1, 2 faster: their drag turns the body clockwise from above = negative FLU yaw
    tz = (A @ np.array([5.0, 5.0, 4.0, 4.0]))[3]
    assert tz == pytest.approx(-CFG.km / CFG.kf * (5 + 5 - 4 - 4))
    assert np.linalg.matrix_rank(A) == 4


def test_thrust_to_weight_about_two_and_hover_command():
    weight = PHYSICAL.total_mass * PHYSICAL.g
    assert 1.9 < 4 * CFG.thrust_max / weight < 2.1
    u_hover = command_from_thrust(CFG, np.full(4, weight / 4))
    assert np.all((u_hover > 0.6) & (u_hover < 0.8))


def test_command_thrust_round_trip_and_limits():
    u = np.array([0.0, 0.25, 0.7, 1.0])
    np.testing.assert_allclose(command_from_thrust(CFG, thrust_from_command(CFG, u)), u, rtol=1e-12)
    assert thrust_from_command(CFG, [1.0])[0] == pytest.approx(CFG.kf * CFG.omega_max ** 2)
    np.testing.assert_allclose(thrust_from_command(CFG, [-0.5, 1.5]), [0.0, CFG.thrust_max])
    np.testing.assert_allclose(command_from_thrust(CFG, [-1.0, 100.0]), [0.0, 1.0])
    assert CFG.wrench_matrix().shape == (4, 4)


def test_bad_rotor_config_fails():
    with pytest.raises(ValueError, match="kf"):
        RotorConfig(kf=-1.0)
    with pytest.raises(ValueError, match="spin"):
        RotorConfig(spin=(1, 1, 1))
