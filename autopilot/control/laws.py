"""The control laws (paper Section 3 and its baselines), as commanded accelerations.

Every law here returns the *commanded acceleration* ``v`` of its channels; the caller turns it into
generalised forces with its model, tau = D(q) v + C(q, dq) + G(q) (computed torque), so every law is
inertia-scaled. Channels are independent (diagonal gains, the paper's "k I"); e = ref - actual.

- ISMC (MODEL_NOTES.md "The control law"):
    s = k1 e + k2 int(e) + de,   ds/dt = -W s - Q sat(s / lam)
    v = dd_ref + k1 de + k2 e + W s + Q sat(s / lam)
  With exact cancellation the error obeys the reaching law above, so V = 1/2 s^T s decreases at
  rate <= -W |s|^2 - Q |s| outside the boundary layer |s| > lam; on the surface e'' + k1 e' + k2 e = 0.
- SMC: the same without the integral term: s = k1 e + de, v = dd_ref + k1 de + W s + Q sat(s / lam).
- PID: v = dd_ref + kp e + ki int(e) + kd de. The paper gives only Kp, Ki, Kd; it is applied
  inertia-scaled (through D) like the others, because a PID acting on generalised forces directly,
  with these gains on a pitch inertia of 0.0024 kg m^2, is a stiff system that an explicit integrator
  at 1 kHz cannot even simulate, let alone fly.

Integral state is explicit (``.integral``), updated by forward Euler with the sample time ``dt``
(seconds) on each call. Anti-windup, for every integral: (1) conditional integration: a channel whose
output was clipped by the caller's limit does not integrate an error that pushes further into the
limit; (2) a hard clamp |int(e)| <= ``integral_limit``.
"""

from __future__ import annotations

import numpy as np

from .config import IsmcGains, PidGains


def sat(x):
    """Unit saturation, per component: clip(x, -1, 1)."""
    return np.clip(x, -1.0, 1.0)


class _Law:
    """Shared integral bookkeeping of the laws over ``n`` channels."""

    uses_integral = True

    def __init__(self, n: int, integral_limit: float):
        self.n = int(n)
        self.integral_limit = float(integral_limit)
        self.integral = np.zeros(self.n)
        self.last_s = np.zeros(self.n)  # sliding variable of the last call (0 for PID)
        self.last_clipped = np.zeros(self.n, dtype=bool)
        self._last_v = np.zeros(self.n)

    def reset(self) -> None:
        """Zero the integral and the memory of the last output."""
        self.integral = np.zeros(self.n)
        self.last_s = np.zeros(self.n)
        self.last_clipped = np.zeros(self.n, dtype=bool)
        self._last_v = np.zeros(self.n)

    def _integrate(self, e, dt, freeze=None) -> None:
        """int(e) += e dt, except frozen channels; then clamp to +-integral_limit."""
        if not self.uses_integral:
            return
        inc = e * dt
        if freeze is not None and freeze.any():
            inc = np.where(freeze, 0.0, inc)
        self.integral = np.clip(self.integral + inc, -self.integral_limit, self.integral_limit)

    def _raw(self, e, de, dd_ref):  # pragma: no cover - abstract
        raise NotImplementedError

    def accel(self, e, de, dd_ref, dt: float, limit=None, freeze=None) -> np.ndarray:
        """Commanded acceleration of each channel.

        e, de, dd_ref: error, error rate and reference acceleration (units of the channel; arrays of n).
        dt: sample time (s) for the integral. limit: optional bound on |v| (scalar or n-array); a clipped
        channel does not integrate an error of the sign that drove it into the limit. freeze: optional
        boolean n-array from the caller (a saturation further down the chain): those channels do not
        integrate an error of the sign of their own output.
        """
        e = np.asarray(e, dtype=float)
        de = np.asarray(de, dtype=float)
        # I_k = I_{k-1} + e_k dt, except where the last output sat in a limit and e pushes further in
        held = self.last_clipped if freeze is None else (self.last_clipped | np.asarray(freeze, dtype=bool))
        block = held & (np.sign(e) == np.sign(self._last_v))
        self._integrate(e, dt, block)
        v = self._raw(e, de, np.asarray(dd_ref, dtype=float))
        if limit is not None:
            vc = np.clip(v, -limit, limit)
            self.last_clipped = vc != v
            v = vc
        else:
            self.last_clipped = np.zeros(self.n, dtype=bool)
        self._last_v = v
        return v


class IsmcLaw(_Law):
    """Integral sliding mode law (see module docstring); gains settable without reset."""

    def __init__(self, gains: IsmcGains, n: int, integral_limit: float = np.inf):
        super().__init__(n, integral_limit)
        self.gains = gains

    def set_gains(self, gains: IsmcGains) -> None:
        self.gains = gains

    def surface(self, e, de):
        g = self.gains
        return g.k1 * e + g.k2 * self.integral + de

    def _raw(self, e, de, dd_ref):
        g = self.gains
        s = g.k1 * e + g.k2 * self.integral + de
        self.last_s = s
        return dd_ref + g.k1 * de + g.k2 * e + g.W * s + g.Q * sat(s / g.lam)


class SmcLaw(_Law):
    """Sliding mode law without the integral term (s = k1 e + de); same gains as ISMC."""

    uses_integral = False

    def __init__(self, gains: IsmcGains, n: int, integral_limit: float = np.inf):
        super().__init__(n, integral_limit)
        self.gains = gains

    def set_gains(self, gains: IsmcGains) -> None:
        self.gains = gains

    def surface(self, e, de):
        return self.gains.k1 * e + de

    def _raw(self, e, de, dd_ref):
        g = self.gains
        s = g.k1 * e + de
        self.last_s = s
        return dd_ref + g.k1 * de + g.W * s + g.Q * sat(s / g.lam)


class PidLaw(_Law):
    """PID on the commanded acceleration: v = dd_ref + kp e + ki int(e) + kd de."""

    def __init__(self, gains: PidGains, n: int, integral_limit: float = np.inf):
        super().__init__(n, integral_limit)
        self.gains = gains

    def set_gains(self, gains: PidGains) -> None:
        self.gains = gains

    def _raw(self, e, de, dd_ref):
        g = self.gains
        return dd_ref + g.kp * e + g.ki * self.integral + g.kd * de


def make_law(kind: str, ismc: IsmcGains, pid: PidGains, n: int, integral_limit: float = np.inf) -> _Law:
    """The law ``kind`` ("ismc" | "smc" | "pid") over ``n`` channels."""
    if kind == "ismc":
        return IsmcLaw(ismc, n, integral_limit)
    if kind == "smc":
        return SmcLaw(ismc, n, integral_limit)
    if kind == "pid":
        return PidLaw(pid, n, integral_limit)
    raise ValueError(f"unknown controller {kind!r} (ismc, smc, pid)")


def law_gains(kind: str, ismc: IsmcGains, pid: PidGains):
    """The gains object law ``kind`` uses."""
    return pid if kind == "pid" else ismc
