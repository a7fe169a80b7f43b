"""A super-twisting sliding mode controller (STSMC) as a uam-sitl plug-in.

Per channel, with e = ref - actual (the controllers give the error of each channel in the model
frame) and the sliding variable s = k1 e + de:

    v = dd_ref + k1 de + W s + alpha sqrt(|s|) sgn(s) + beta w,     dw/dt = sgn(s)

v is the commanded acceleration; the host turns it into forces with its model (tau = D v + C + G),
so with an exact model the sliding variable obeys

    ds/dt = -W s - alpha sqrt(|s|) sgn(s) - beta w - d       (d: what the model misses)

the super-twisting algorithm with a linear term: the integral term beta w, driven by the sign of s
alone, takes up a slowly varying d, and the control has no switching term. On s = 0 the error
decays as e' = -k1 e.

Sampled at 100 Hz, behind the motor lag and the one-step-late inputs of the arm controller,
sgn(s) itself makes the loop chatter: sqrt(|s|) sgn(s) has an infinite slope at s = 0. So sgn(s)
is taken with a boundary layer, sgn(s) ~ clip(s / lambda, -1, 1): inside |s| < lambda both terms
vanish smoothly (alpha sqrt(|s|) s / lambda has slope 0 at s = 0), outside it is the algorithm above.

Anti-windup, like the built-in laws: a channel whose output was clipped (by the caller's ``limit``,
or further down the chain: ``freeze``, ``last_clipped``) does not integrate a sign that pushes
further into the limit, and |w| <= integral_limit (the host's bound, here read as seconds of
integration at full sign).

Parameters (MAVLink, REAL32): the position loop and the joints use STW_K1, STW_W, STW_ALPHA,
STW_BETA, STW_LAMBDA; the attitude loop, which must be several times faster, has its own STW_ATT_*.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from uam_sitl.control.protocol import ControllerPlugin, Param

PARAMS = (
    Param("STW_K1", 5.0, 0.0, 100.0, "1/s", "STSMC surface gain k1 on e (position, joints)"),
    Param("STW_W", 20.0, 0.0, 200.0, "1/s", "STSMC linear reaching gain W (position, joints)"),
    Param("STW_ALPHA", 1.0, 0.0, 100.0, "e^.5/s^1.5", "STSMC sqrt(|s|) gain alpha (position, joints)"),
    Param("STW_BETA", 0.5, 0.0, 100.0, "e/s^3", "STSMC integral sign(s) gain beta (position, joints)"),
    Param("STW_LAMBDA", 0.4, 0.001, 10.0, "e/s", "STSMC boundary layer of sign(s) (position, joints)"),
    Param("STW_ATT_K1", 8.0, 0.0, 200.0, "1/s", "STSMC attitude surface gain k1"),
    Param("STW_ATT_W", 25.0, 0.0, 400.0, "1/s", "STSMC attitude linear reaching gain W"),
    Param("STW_ATT_ALPHA", 2.0, 0.0, 200.0, "rad^.5/s^1.5", "STSMC attitude sqrt(|s|) gain alpha"),
    Param("STW_ATT_BETA", 1.0, 0.0, 200.0, "rad/s^3", "STSMC attitude integral sign(s) gain beta"),
    Param("STW_ATT_LAMBDA", 0.4, 0.001, 10.0, "rad/s", "STSMC attitude boundary layer of sign(s)"),
)


class SuperTwistingLaw:
    """The law over ``n`` channels; ``prefix`` picks its parameters ("STW_" or "STW_ATT_")."""

    def __init__(self, n: int, params: Mapping[str, float], integral_limit: float, prefix: str = "STW_"):
        self.n = int(n)
        self.prefix = prefix
        self.integral_limit = float(integral_limit)
        self.set_params(params)
        self.reset()

    def set_params(self, params: Mapping[str, float]) -> None:
        p = self.prefix
        self.k1, self.W = float(params[p + "K1"]), float(params[p + "W"])
        self.alpha, self.beta = float(params[p + "ALPHA"]), float(params[p + "BETA"])
        self.lam = float(params[p + "LAMBDA"])

    def reset(self) -> None:
        self.integral = np.zeros(self.n)  # w = int sign(s) dt (s)
        self.last_clipped = np.zeros(self.n, dtype=bool)
        self._last_v = np.zeros(self.n)

    def accel(self, e, de, dd_ref, dt: float, limit=None, freeze=None) -> np.ndarray:
        e, de, dd_ref = (np.asarray(x, dtype=float) for x in (e, de, dd_ref))
        s = self.k1 * e + de
        sign = np.clip(s / self.lam, -1.0, 1.0)  # sign(s) with a boundary layer
        held = np.asarray(self.last_clipped, dtype=bool)
        if freeze is not None:
            held = held | np.asarray(freeze, dtype=bool)
        blocked = held & (sign == np.sign(self._last_v))
        self.integral = np.where(blocked, self.integral, self.integral + sign * dt)
        self.integral = np.clip(self.integral, -self.integral_limit, self.integral_limit)
        v = (dd_ref + self.k1 * de + self.W * s + self.alpha * np.sqrt(np.abs(s)) * sign
             + self.beta * self.integral)
        if limit is not None:
            lim = np.broadcast_to(np.asarray(limit, dtype=float), v.shape)
            self.last_clipped = np.abs(v) > lim
            v = np.clip(v, -lim, lim)
        else:
            self.last_clipped = np.zeros(self.n, dtype=bool)
        self._last_v = v
        return v


def flight_law(axes: str, n: int, params: Mapping[str, float], integral_limit: float) -> SuperTwistingLaw:
    """Position and the fully actuated experiment: STW_*; attitude: STW_ATT_*."""
    return SuperTwistingLaw(n, params, integral_limit, "STW_ATT_" if axes == "attitude" else "STW_")


def joint_law(n: int, params: Mapping[str, float], integral_limit: float) -> SuperTwistingLaw:
    return SuperTwistingLaw(n, params, integral_limit, "STW_")


CONTROLLER = ControllerPlugin(
    name="stsmc",
    params=PARAMS,
    flight_law=flight_law,
    joint_law=joint_law,
    description="super-twisting sliding mode with a linear term (example plug-in)",
)
