"""Reference shaping of the setpoint path: minimum-jerk transitions, or raw steps.

A ``Shaper`` holds n independent channels (any units: m, rad). ``set_target(t_us, target)`` starts, for
every channel whose target changes, a quintic (minimum-jerk) transition of ``duration_s`` seconds from
the channel's current shaped position, velocity and acceleration to the new target at rest; with
``duration_s == 0`` the reference jumps (raw step, zero rate and acceleration). NaN in ``target``
leaves that channel as it is. ``sample(t_us)`` gives (position, velocity, acceleration) at sim time
``t_us`` (integer microseconds). Angles are not wrapped: callers give targets near the current value.
"""

from __future__ import annotations

import math

import numpy as np


def quintic_coefficients(p0: float, v0: float, a0: float, pf: float, T: float) -> tuple:
    """Coefficients c0..c5 of p(tau) = sum c_i tau^i, tau in [0, T] (s), with p, p', p'' = (p0, v0, a0)
    at 0 and (pf, 0, 0) at T: the minimum-jerk transition (pure function)."""
    T2, T3 = T * T, T * T * T
    d = pf - p0 - v0 * T - 0.5 * a0 * T2
    dv = -v0 - a0 * T
    da = -a0
    c3 = (10.0 * d - 4.0 * dv * T + 0.5 * da * T2) / T3
    c4 = (-15.0 * d + 7.0 * dv * T - da * T2) / (T3 * T)
    c5 = (6.0 * d - 3.0 * dv * T + 0.5 * da * T2) / (T3 * T2)
    return (p0, v0, 0.5 * a0, c3, c4, c5)


def min_jerk(p0: float, pf: float, T: float, tau: float) -> tuple[float, float, float]:
    """Position, velocity, acceleration of the rest-to-rest minimum-jerk move p0 -> pf in T s at tau s."""
    if T <= 0.0 or tau >= T:
        return pf, 0.0, 0.0
    if tau <= 0.0:
        return p0, 0.0, 0.0
    x = tau / T
    d = pf - p0
    return (p0 + d * (10 * x**3 - 15 * x**4 + 6 * x**5),
            d * (30 * x**2 - 60 * x**3 + 30 * x**4) / T,
            d * (60 * x - 180 * x**2 + 120 * x**3) / (T * T))


class Shaper:
    """Minimum-jerk (or raw-step) reference of ``n`` channels, starting at rest at ``initial``."""

    def __init__(self, n: int, duration_s: float, initial=None):
        if not (math.isfinite(duration_s) and duration_s >= 0.0):
            raise ValueError(f"shaping duration must be >= 0 s, got {duration_s!r}")
        self.n = int(n)
        self.duration_s = float(duration_s)
        init = np.zeros(self.n) if initial is None else np.asarray(initial, dtype=float).copy()
        self.target = init.copy()
        self._start_us = np.zeros(self.n, dtype=np.int64)
        self._T = np.zeros(self.n)  # duration of the running transition per channel (0: at target)
        self._coef = np.zeros((self.n, 6))
        self._coef[:, 0] = init
        self._idle_from_us = -(1 << 62)  # from this sim time on no transition is running
        self.changes = 0  # counts the changes of targets and the resets: what a cache of samples keys on

    @property
    def idle_from_us(self) -> int:
        """Sim time (us) from which no transition runs: ``sample`` gives the targets at rest."""
        return self._idle_from_us

    def reset(self, position) -> None:
        """Rest at ``position`` (all channels), no transition running."""
        changes = self.changes
        self.__init__(self.n, self.duration_s, position)
        self.changes = changes + 1

    def set_duration(self, duration_s: float) -> None:
        """Change the transition time of the next transitions (running ones finish as started)."""
        if not (math.isfinite(duration_s) and duration_s >= 0.0):
            raise ValueError(f"shaping duration must be >= 0 s, got {duration_s!r}")
        self.duration_s = float(duration_s)

    def set_target(self, t_us: int, target) -> None:
        """New targets from sim time ``t_us`` on; NaN entries keep that channel's target."""
        target = np.asarray(target, dtype=float)
        if target.shape != (self.n,):
            raise ValueError(f"target must have {self.n} entries, got shape {target.shape}")
        changed = np.isfinite(target) & (target != self.target)
        if not changed.any():
            return
        pos, vel, acc = self.sample(t_us)
        self.changes += 1
        for i in np.flatnonzero(changed):
            self._start_channel(i, t_us, pos[i], vel[i], acc[i], target[i])
        self._idle_from_us = int(np.max(self._start_us + np.ceil(self._T * 1e6).astype(np.int64)))

    def move_from(self, t_us: int, position, velocity, target) -> None:
        """Every channel from ``position`` moving at ``velocity`` (zero acceleration) at sim time
        ``t_us`` to ``target`` at rest, one minimum-jerk transition of ``duration_s`` (at ``target`` at
        once with ``duration_s == 0``): what takes over a reference that was moving, without a step in
        its velocity. All entries finite."""
        p, v, tgt = (np.asarray(x, dtype=float) for x in (position, velocity, target))
        for name, x in (("position", p), ("velocity", v), ("target", tgt)):
            if x.shape != (self.n,) or not np.all(np.isfinite(x)):
                raise ValueError(f"{name} must be {self.n} finite values, got {x!r}")
        self.changes += 1
        for i in range(self.n):
            self._start_channel(i, t_us, p[i], v[i], 0.0, tgt[i])
        self._idle_from_us = int(np.max(self._start_us + np.ceil(self._T * 1e6).astype(np.int64)))

    def _start_channel(self, i: int, t_us: int, pos: float, vel: float, acc: float, target: float) -> None:
        """Channel ``i``'s transition from (pos, vel, acc) at ``t_us`` to ``target`` at rest (a step
        with ``duration_s == 0``)."""
        self.target[i] = target
        self._start_us[i] = t_us
        if self.duration_s == 0.0:
            self._T[i] = 0.0
            self._coef[i] = (target, 0.0, 0.0, 0.0, 0.0, 0.0)
        else:
            self._T[i] = self.duration_s
            self._coef[i] = quintic_coefficients(pos, vel, acc, target, self.duration_s)

    def kernel_state(self) -> tuple:
        """(coefficients (n, 6), starts (n,) us, durations (n,) s, targets (n,), idle-from time us):
        what ``sample`` reads, for a compiled caller that samples as it does (read only)."""
        return self._coef, self._start_us, self._T, self.target, self._idle_from_us

    def sample(self, t_us: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position, velocity, acceleration) of every channel at sim time ``t_us``."""
        if t_us >= self._idle_from_us:  # every transition over: the targets at rest (fast path)
            return self.target.copy(), np.zeros(self.n), np.zeros(self.n)
        pva = _compiled_sample_kernel()(self._coef, self._start_us, self._T, self.target, int(t_us))
        return pva[0], pva[1], pva[2]


_COMPILED_SAMPLE = None


def _compiled_sample_kernel():
    """``_sample_kernel`` compiled with numba (cache=True), built on first use: numba is imported only
    then, so processes that import this module without sampling (the ground station) stay ~65 MB lighter."""
    global _COMPILED_SAMPLE
    if _COMPILED_SAMPLE is None:
        from numba import njit

        _COMPILED_SAMPLE = njit(cache=True)(_sample_kernel)
    return _COMPILED_SAMPLE


def _sample_kernel(coef, start_us, T, target, t_us):
    """[pos, vel, acc] (3, n) of the quintics ``coef`` started at ``start_us`` lasting ``T`` s, at
    ``t_us`` (one array: each array a compiled call hands back costs ~0.5 us)."""
    n = target.shape[0]
    pva = np.empty((3, n))
    pos = pva[0]
    vel = pva[1]
    acc = pva[2]
    for i in range(n):
        tau = (t_us - start_us[i]) * 1e-6
        if tau >= T[i]:
            pos[i] = target[i]
            vel[i] = 0.0
            acc[i] = 0.0
            continue
        if tau < 0.0:
            tau = 0.0
        c = coef[i]
        pos[i] = c[0] + tau * (c[1] + tau * (c[2] + tau * (c[3] + tau * (c[4] + tau * c[5]))))
        vel[i] = c[1] + tau * (2 * c[2] + tau * (3 * c[3] + tau * (4 * c[4] + tau * 5 * c[5])))
        acc[i] = 2 * c[2] + tau * (6 * c[3] + tau * (12 * c[4] + tau * 20 * c[5]))
    return pva
