"""Control allocation: total thrust + body moments -> four motor commands 0..1 (PX4 quad-X order).

The rotor geometry and the thrust curve are the plant's (``uam_sitl.model.rotors``), used with the
autopilot's own rotor configuration: ``wrench = A @ f`` maps the rotor thrusts f (N, order 1 FR,
2 RL, 3 FL, 4 RR) to [T (N, along body z), tau_x, tau_y, tau_z (N m, body FLU)].

Priorities when the rotors cannot give everything (each rotor thrust in [0, f_max]):
1. roll/pitch moments: scaled down together (direction kept) only if they alone do not fit;
2. total thrust: moved to the nearest value that leaves room for the roll/pitch part (and for some
   fraction of the yaw moment, when yaw can help: it never costs thrust; found exactly, on the
   vertices of the feasible set of thrust and yaw fraction);
3. yaw moment: scaled down to what is left.
Rotor bounds may differ per rotor (the lag-compensated cascade passes what each rotor can reach in
one step). Rotors that a yaw moment has spun apart may leave no thrust that fits every rotor without
a yaw moment (the slow pair cannot speed up, nor the fast one slow down, enough in one step); the
same priorities then hold with the yaw moment free in steps 1 and 2 (it is what the rotors force),
and the yaw moment nearest the demand last.
``allocate`` reports what it had to give up (``Allocation.saturated``) so the controllers can stop
integrating (anti-windup).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from uam_sitl.contracts.linalg import inverse, matvec


@dataclass(frozen=True)
class Allocation:
    """Result of one allocation.

    commands: (4,) motor commands 0..1, PX4 order. thrusts: (4,) rotor thrusts (N) they stand for.
    wrench: (4,) [T, tau_x, tau_y, tau_z] actually produced (N, N m). saturated: (4,) bool per wrench
    component: True where it was reduced (roll/pitch both flagged together).
    """

    commands: np.ndarray
    thrusts: np.ndarray
    wrench: np.ndarray
    saturated: np.ndarray


@njit(cache=True)
def _thrust_range(b_t, r, g, lo, hi, y):
    """(t_lo, t_hi): the total thrusts for which every rotor fits its bounds with the roll/pitch thrusts
    ``r`` and the yaw thrusts ``y * g`` (an empty range when t_lo > t_hi)."""
    t_lo = -math.inf
    t_hi = math.inf
    for i in range(4):
        t_lo = max(t_lo, (lo[i] - r[i] - g[i] * y) / b_t[i])
        t_hi = min(t_hi, (hi[i] - r[i] - g[i] * y) / b_t[i])
    return t_lo, t_hi


@njit(cache=True)
def _thrust_extent(b_t, r, g, lo, hi, y_lo, y_hi):
    """(T_min, T_max, feasible): the total thrusts reachable with some yaw ``y`` in [y_lo, y_hi] (bounds
    may be infinite). The feasible (y, T) set is a convex polygon; its extreme T lie on its vertices,
    which are among the y bounds and the crossings of any two of the eight rotor-bound lines."""
    t_min = math.inf
    t_max = -math.inf
    found = False
    ys = np.empty(2 + 28)
    n = 0
    if math.isfinite(y_lo):
        ys[n] = y_lo
        n += 1
    if math.isfinite(y_hi):
        ys[n] = y_hi
        n += 1
    # line k (0..7): T = (c_k - g_i y) / b_i, c_k = lo_i - r_i (k < 4) or hi_i - r_i
    for a in range(8):
        ia = a % 4
        ca = (lo[ia] if a < 4 else hi[ia]) - r[ia]
        for b in range(a + 1, 8):
            ib = b % 4
            cb = (lo[ib] if b < 4 else hi[ib]) - r[ib]
            slope = g[ib] / b_t[ib] - g[ia] / b_t[ia]
            if abs(slope) < 1e-15:
                continue
            y = (cb / b_t[ib] - ca / b_t[ia]) / slope
            if y_lo <= y <= y_hi:
                ys[n] = y
                n += 1
    for m in range(n):
        t_lo, t_hi = _thrust_range(b_t, r, g, lo, hi, ys[m])
        if t_lo <= t_hi + 1e-9 * max(1.0, abs(t_hi)):
            found = True
            t_min = min(t_min, t_lo)
            t_max = max(t_max, max(t_lo, t_hi))
    return t_min, t_max, found


@njit(cache=True)
def _yaw_at(b_t, r, g, lo, hi, T, y_lo, y_hi, y_want):
    """The yaw ``y`` in [y_lo, y_hi] nearest ``y_want`` with which every rotor fits at total thrust T."""
    for i in range(4):
        base = r[i] + b_t[i] * T
        if g[i] > 0.0:
            y_lo = max(y_lo, (lo[i] - base) / g[i])
            y_hi = min(y_hi, (hi[i] - base) / g[i])
        elif g[i] < 0.0:
            y_lo = max(y_lo, (hi[i] - base) / g[i])
            y_hi = min(y_hi, (lo[i] - base) / g[i])
    if y_lo > y_hi:  # empty by rounding only: T came from the feasible set
        return 0.5 * (y_lo + y_hi)
    return min(max(y_want, y_lo), y_hi)


@njit(cache=True)
def _allocate_kernel(B, T, tx, ty, tz, lo, hi):
    f = np.empty(4)
    sat = np.zeros(4, dtype=np.bool_)
    fits = True
    for i in range(4):
        f[i] = B[i, 0] * T + B[i, 1] * tx + B[i, 2] * ty + B[i, 3] * tz
        if f[i] < lo[i] or f[i] > hi[i]:
            fits = False
    if fits:  # everything fits: the exact inverse
        return f, sat
    b_t = B[:, 0]
    f_rp = B[:, 1] * tx + B[:, 2] * ty
    # the rotors' bounds leave no common thrust at all without a yaw moment (per-step bounds of rotors
    # a yaw moment has spun apart): roll/pitch, then thrust, then yaw, each with any yaw moment
    for i in range(4):
        for j in range(4):
            if hi[j] / b_t[j] < lo[i] / b_t[i]:
                return _allocate_forced_yaw(B, T, tx, ty, tz, lo, hi)
    # roll/pitch: the largest fraction k of them for which some thrust fits every rotor:
    # for every pair (i, j): (lo_i - k f_i) / b_i <= (hi_j - k f_j) / b_j
    k = 1.0
    for i in range(4):
        for j in range(4):
            room = hi[j] / b_t[j] - lo[i] / b_t[i]
            need = f_rp[j] / b_t[j] - f_rp[i] / b_t[i]
            if need > 1e-15:
                if k * need > room:
                    k = max(0.0, room / need)
    if k < 1.0:
        f_rp = f_rp * k
        sat[1] = True
        sat[2] = True
    # thrust (before yaw): the nearest value to T for which some fraction ky in [0, 1] of the yaw
    # moment fits as well (ky = 0 fits): yaw may help, it never costs thrust
    f_y = B[:, 3] * tz
    t_min, t_max, _found = _thrust_extent(b_t, f_rp, f_y, lo, hi, 0.0, 1.0)
    Tc = min(max(T, t_min), t_max)
    if abs(Tc - T) > 1e-9 * max(1.0, abs(T)):
        sat[0] = True
    # yaw: the largest fraction ky in [0, 1] of it that fits with that thrust
    ky = _yaw_at(b_t, f_rp, f_y, lo, hi, Tc, 0.0, 1.0, 1.0)
    if ky < 1.0 - 1e-12:
        sat[3] = True
    for i in range(4):
        f[i] = min(max(f_rp[i] + b_t[i] * Tc + ky * f_y[i], lo[i]), hi[i])
    return f, sat


@njit(cache=True)
def _allocate_forced_yaw(B, T, tx, ty, tz, lo, hi):
    """``_allocate_kernel`` when no thrust fits every rotor without a yaw moment: the largest fraction
    of roll/pitch for which some thrust and some yaw moment fit (bisection), the thrust nearest T,
    the yaw moment nearest tz (N m), each with the freedom of the next."""
    b_t = B[:, 0]
    g = B[:, 3].copy()  # thrusts of a unit yaw moment
    f_rp1 = B[:, 1] * tx + B[:, 2] * ty
    sat = np.zeros(4, dtype=np.bool_)
    inf = math.inf
    _a, _b, ok = _thrust_extent(b_t, f_rp1, g, lo, hi, -inf, inf)
    k = 1.0
    if not ok:
        k_ok, k_bad = 0.0, 1.0
        for _ in range(40):
            mid = 0.5 * (k_ok + k_bad)
            _a, _b, ok_mid = _thrust_extent(b_t, f_rp1 * mid, g, lo, hi, -inf, inf)
            if ok_mid:
                k_ok = mid
            else:
                k_bad = mid
        k = k_ok
        sat[1] = True
        sat[2] = True
    f_rp = f_rp1 * k
    t_min, t_max, found = _thrust_extent(b_t, f_rp, g, lo, hi, -inf, inf)
    Tc = min(max(T, t_min), t_max) if found else T
    if abs(Tc - T) > 1e-9 * max(1.0, abs(T)):
        sat[0] = True
    y = _yaw_at(b_t, f_rp, g, lo, hi, Tc, -inf, inf, tz)
    if abs(y - tz) > 1e-12 * max(1.0, abs(tz)):
        sat[3] = True
    f = np.empty(4)
    for i in range(4):
        f[i] = min(max(f_rp[i] + b_t[i] * Tc + y * g[i], lo[i]), hi[i])
    return f, sat


def allocate_thrusts(B: np.ndarray, wrench, f_max, f_min=0.0) -> tuple[np.ndarray, np.ndarray]:
    """Rotor thrusts (4,) within [f_min, f_max] (N; scalars or per-rotor arrays) for ``wrench`` =
    [T, tau_x, tau_y, tau_z] with the priorities of the module docstring, and the saturation flags
    (4,) of [T, tau_x, tau_y, tau_z]. ``B`` = inverse of the wrench matrix (pure function; one
    compiled kernel)."""
    T, tx, ty, tz = (float(w) for w in wrench)
    lo = np.ascontiguousarray(np.broadcast_to(np.asarray(f_min, dtype=float), (4,)))
    hi = np.ascontiguousarray(np.broadcast_to(np.asarray(f_max, dtype=float), (4,)))
    return _allocate_kernel(np.ascontiguousarray(B, dtype=float), T, tx, ty, tz, lo, hi)


class Allocator:
    """Wrench -> motor commands for one rotor set.

    A: (4, 4) wrench matrix (wrench = A @ rotor thrusts); f_max: largest rotor thrust (N);
    command_from_thrust: rotor thrust (N, array) -> motor command 0..1 (the inverse thrust curve).
    """

    def __init__(self, A, f_max: float, command_from_thrust):
        self.A = np.asarray(A, dtype=float)
        if self.A.shape != (4, 4):
            raise ValueError(f"wrench matrix must be 4x4, got {self.A.shape}")
        self.B = np.ascontiguousarray(inverse(self.A))
        self.f_max = float(f_max)
        self._zeros = np.zeros(4)
        self._fmax = np.full(4, self.f_max)
        self._command = command_from_thrust

    @classmethod
    def from_rotors(cls, rotors) -> "Allocator":
        """The allocator of a ``uam_sitl.model.rotors.RotorConfig``."""
        from uam_sitl.model import rotors as r

        return cls(r.wrench_matrix(rotors), rotors.thrust_max, lambda f: r.command_from_thrust(rotors, f))

    def allocate(self, thrust: float, moments, f_min=None, f_max=None, command=None) -> Allocation:
        """Motor commands for total thrust ``thrust`` (N, body z) and body moments (3,) (N m, FLU).

        f_min, f_max: optional per-rotor thrust bounds (N) inside [0, f_max] (e.g. what the rotors can
        reach within one step); command: optional rotor thrusts -> commands map replacing the
        steady-state inverse thrust curve (e.g. one that compensates the motor lag).
        """
        lo = self._zeros if f_min is None else np.ascontiguousarray(f_min, dtype=float)
        hi = self._fmax if f_max is None else np.ascontiguousarray(f_max, dtype=float)
        f, sat = _allocate_kernel(self.B, float(thrust), float(moments[0]), float(moments[1]),
                                  float(moments[2]), lo, hi)
        cmd = np.minimum(np.maximum((command or self._command)(f), 0.0), 1.0)
        return Allocation(cmd, f, matvec(self.A, f), sat)
