"""The control laws (paper Section 3 and its baselines), as commanded accelerations.

Every law here returns the *commanded acceleration* ``v`` of its channels; the caller turns it into
generalised forces with its model, tau = D(q) v + C(q, dq) + G(q) (computed torque), so every law is
inertia-scaled. Channels are independent (diagonal gains, the paper's "k I"); e = ref - actual.

- ISMC (docs/CONTROL.md, "The laws"):
    s = k1 e + k2 int(e) + de,   ds/dt = -W s - Q sat(s / lam)
    v = dd_ref + k1 de + k2 e + W s + Q sat(s / lam)
  With exact cancellation the error obeys the reaching law above, so V = 1/2 s^T s decreases at
  rate <= -W |s|^2 - Q |s| outside the boundary layer |s| > lam; on the surface e'' + k1 e' + k2 e = 0.
- SMC: the same without the integral term: s = k1 e + de, v = dd_ref + k1 de + W s + Q sat(s / lam).
- PID: v = dd_ref + kp e + ki int(e) + kd de. The paper gives only Kp, Ki, Kd; it is applied
  inertia-scaled (through D) like the others, because a PID acting on generalised forces directly,
  with these gains on a pitch inertia of 0.0024 kg m^2, is a stiff system that an explicit integrator
  at 1 kHz cannot even simulate, let alone fly.
- PID-matched: the PID law with the ISMC's equivalent linear gains (``matched_pid_gains``): inside
  the boundary layer |s| < lam the ISMC's v is exactly this PID, so the two differ only in the
  switching term's saturation outside it.

Integral state is explicit (``.integral``), updated by forward Euler with the sample time ``dt``
(seconds) on each call. Anti-windup, for every integral: (1) conditional integration: a channel whose
output was clipped by the caller's limit does not integrate an error that pushes further into the
limit; (2) a hard clamp |int(e)| <= ``integral_limit``.

The arithmetic of one tick is one compiled kernel (``law_kernel``) shared by the three laws; the
classes hold the state and the gains, and are laws of the ``uam_sitl.control.protocol.ControlLaw``
protocol (``set_params`` takes their gains).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from uam_sitl.control.config import IsmcGains, PidGains

ISMC, SMC, PID = 0, 1, 2


def sat(x):
    """Unit saturation, per component: clip(x, -1, 1)."""
    return np.minimum(np.maximum(x, -1.0), 1.0)


@njit(cache=True)
def law_kernel(kind, g, e, de, dd_ref, integral, last_v, last_clipped, freeze, limit, dt, ilim, s_out):
    """One tick of law ``kind`` (ISMC 0, SMC 1, PID 2) over n channels; returns v (n,).

    g: gains (ISMC/SMC: k1, k2, W, Q, lam; PID: kp, ki, kd, -, -). Updates in place: integral (the
    anti-windup rules of the module docstring), last_v / last_clipped (this tick's output and
    whether ``limit`` clipped it), s_out (the sliding variable; 0 for PID).
    """
    n = e.shape[0]
    v_out = np.empty(n)
    for i in range(n):
        if kind != SMC:
            blocked = (last_clipped[i] or freeze[i]) and (np.sign(e[i]) == np.sign(last_v[i]))
            if not blocked:
                integral[i] += e[i] * dt
            integral[i] = min(max(integral[i], -ilim), ilim)
        if kind == ISMC:
            s = g[0] * e[i] + g[1] * integral[i] + de[i]
            v = dd_ref[i] + g[0] * de[i] + g[1] * e[i] + g[2] * s + g[3] * min(max(s / g[4], -1.0), 1.0)
        elif kind == SMC:
            s = g[0] * e[i] + de[i]
            v = dd_ref[i] + g[0] * de[i] + g[2] * s + g[3] * min(max(s / g[4], -1.0), 1.0)
        else:
            s = 0.0
            v = dd_ref[i] + g[0] * e[i] + g[1] * integral[i] + g[2] * de[i]
        s_out[i] = s
        clipped = False
        if v > limit[i]:
            v = limit[i]
            clipped = True
        elif v < -limit[i]:
            v = -limit[i]
            clipped = True
        last_clipped[i] = clipped
        last_v[i] = v
        v_out[i] = v
    return v_out


def _f64(x) -> np.ndarray:
    return x if isinstance(x, np.ndarray) and x.dtype == np.float64 else np.asarray(x, dtype=np.float64)


class _Law:
    """State of a law over ``n`` channels; subclasses set KIND and the gains vector."""

    KIND = ISMC
    uses_integral = True

    def __init__(self, n: int, integral_limit: float):
        self.n = int(n)
        self.integral_limit = float(integral_limit)
        self._inf = np.full(self.n, np.inf)
        self._no_freeze = np.zeros(self.n, dtype=np.bool_)
        self.reset()

    def reset(self) -> None:
        """Zero the integral and the memory of the last output."""
        self.integral = np.zeros(self.n)
        self.last_s = np.zeros(self.n)  # sliding variable of the last call (0 for PID)
        self.last_clipped = np.zeros(self.n, dtype=np.bool_)
        self._last_v = np.zeros(self.n)

    def set_params(self, params) -> None:
        """``ControlLaw.set_params``: the law's gains (``IsmcGains`` / ``PidGains``)."""
        self.set_gains(params)

    def accel(self, e, de, dd_ref, dt: float, limit=None, freeze=None) -> np.ndarray:
        """Commanded acceleration of each channel.

        e, de, dd_ref: error, error rate and reference acceleration (units of the channel; arrays of n).
        dt: sample time (s) for the integral. limit: optional bound on |v| (scalar or n-array); a clipped
        channel does not integrate an error of the sign that drove it into the limit. freeze: optional
        boolean n-array from the caller (a saturation further down the chain): those channels do not
        integrate an error of the sign of their own output.
        """
        if limit is None:
            lim = self._inf
        elif isinstance(limit, np.ndarray) and limit.shape == (self.n,) and limit.dtype == np.float64:
            lim = limit
        else:
            lim = np.ascontiguousarray(np.broadcast_to(np.asarray(limit, dtype=float), (self.n,)))
        frz = self._no_freeze if freeze is None else np.asarray(freeze, dtype=np.bool_)
        return law_kernel(self.KIND, self._g, _f64(e), _f64(de), _f64(dd_ref), self.integral, self._last_v,
                          np.asarray(self.last_clipped, dtype=np.bool_), frz, lim,
                          float(dt), self.integral_limit, self.last_s)


class IsmcLaw(_Law):
    """Integral sliding mode law (see module docstring); gains settable without reset."""

    KIND = ISMC

    def __init__(self, gains: IsmcGains, n: int, integral_limit: float = np.inf):
        super().__init__(n, integral_limit)
        self.set_gains(gains)

    def set_gains(self, gains: IsmcGains) -> None:
        self.gains = gains
        self._g = np.array([gains.k1, gains.k2, gains.W, gains.Q, gains.lam])

    def surface(self, e, de):
        """s = k1 e + k2 int(e) + de with the current integral."""
        g = self.gains
        return g.k1 * e + g.k2 * self.integral + de


class SmcLaw(IsmcLaw):
    """Sliding mode law without the integral term (s = k1 e + de); same gains as ISMC."""

    KIND = SMC
    uses_integral = False

    def surface(self, e, de):
        return self.gains.k1 * e + de


class PidLaw(_Law):
    """PID on the commanded acceleration: v = dd_ref + kp e + ki int(e) + kd de."""

    KIND = PID

    def __init__(self, gains: PidGains, n: int, integral_limit: float = np.inf):
        super().__init__(n, integral_limit)
        self.set_gains(gains)

    def set_gains(self, gains: PidGains) -> None:
        self.gains = gains
        self._g = np.array([gains.kp, gains.ki, gains.kd, 0.0, 1.0])


def matched_pid_gains(g: IsmcGains) -> PidGains:
    """The PID gains equal to the ISMC law ``g`` inside its boundary layer (docs/CONTROL.md, "The laws").

    For |s| < lam, W s + Q sat(s/lam) = c s with c = W + Q / lam (1/s), and with
    s = k1 e + k2 int(e) + de the ISMC's v = dd_ref + (k2 + c k1) e + c k2 int(e) + (k1 + c) de:
    kp = k2 + c k1 (1/s^2), ki = c k2 (1/s^3), kd = k1 + c (1/s).
    """
    c = g.W + g.Q / g.lam
    return PidGains(kp=g.k2 + c * g.k1, ki=c * g.k2, kd=g.k1 + c)


def make_law(kind: str, ismc: IsmcGains, pid: PidGains, n: int, integral_limit: float = math.inf) -> _Law:
    """The law ``kind`` ("ismc" | "smc" | "pid" | "pid-matched") over ``n`` channels."""
    if kind == "ismc":
        return IsmcLaw(ismc, n, integral_limit)
    if kind == "smc":
        return SmcLaw(ismc, n, integral_limit)
    if kind == "pid":
        return PidLaw(pid, n, integral_limit)
    if kind == "pid-matched":
        return PidLaw(matched_pid_gains(ismc), n, integral_limit)
    raise ValueError(f"unknown controller {kind!r} (ismc, smc, pid, pid-matched)")


def law_gains(kind: str, ismc: IsmcGains, pid: PidGains):
    """The gains object law ``kind`` uses."""
    if kind == "pid-matched":
        return matched_pid_gains(ismc)
    return pid if kind == "pid" else ismc
