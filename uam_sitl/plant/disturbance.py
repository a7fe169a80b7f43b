"""The external disturbance of the paper's case 2, defined once (the paper's Figure 8 is not in its text).

Kinds: ``none`` (zero), ``paper``, and the persistent ``bias``, ``step`` and ``slow`` (a
``uam_sitl.plant.uncertainty.Bias`` of fixed channel values times ``uncertainty.bias_factor``: 1 from
lift-off for ``bias``, 0 then 1 from ``onset_s`` after lift-off for ``step``, the smooth
(1 - cos(2 pi t / period_s + phase_rad)) / 2 in 0..1 for ``slow``). ``paper`` is a bounded, smooth, deterministic function of the
time since lift-off t (s), so a flight does not depend on how long the stack idled on the ground:

    d_c(t) = r(t) * sum_k A_k sin(2 pi f_k t + phi_k)  +  sum_j gust_j(t)

per channel c, with the ramp r(t) = (1 - cos(pi t / T_RAMP)) / 2 for t < T_RAMP = 2 s, then 1 (no
step at lift-off), and raised-cosine gust pulses gust(t) = G (1 - cos(2 pi (t - t0) / T)) / 2 for
t0 <= t < t0 + T. The terms are the tables ``SINES`` and ``GUSTS`` below. Channels and frames:

    force_world  [Fx, Fy, Fz]   N,   world NWU z-up     (|.| <= 0.5, 0.45, 0.14 N)
    torque_body  [tx, ty, tz]   N m, body FLU            (<= 3 mN m)
    joint        [tau1, tau2]   N m, on the joints       (<= 2.9, 2.4 mN m)

The joint terms are sized so that the paper's ISMC (its Table 3: 0.01 rad steady-state joint error)
holds the joints to the same order here: the links' inertias are a few g m^2, so 8 mN m (the first
definition) shook them by +-0.02 rad, twice what the paper reports under its own disturbance.

``bounds(kind)`` returns the exact per-channel bound (sum of |amplitudes|). The generalised force
added to the plant is ``[F_world, W(phi, theta)^T tau_body, tau_joint]`` (the same mapping as the
rotors' wrench). ``python -m uam_sitl.plant.disturbance --plot FILE.png`` plots it; the ground station
reuses ``plot_disturbance`` for Figure 8.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from uam_sitl.contracts import frames
from uam_sitl.contracts.linalg import matvec
from uam_sitl.plant.uncertainty import BIAS_KINDS, DISTURBANCE_KINDS, Bias, bias_factor

KINDS = DISTURBANCE_KINDS
T_RAMP_S = 2.0

# channel index: 0-2 world force, 3-5 body torque, 6-7 joint torque
CHANNELS = ("Fx", "Fy", "Fz", "tau_x", "tau_y", "tau_z", "tau_q1", "tau_q2")
CHANNEL_UNITS = ("N", "N", "N", "N m", "N m", "N m", "N m", "N m")

# (channel, amplitude, frequency Hz, phase rad)
SINES = (
    (0, 0.15, 0.10, 0.0), (0, 0.05, 0.73, 0.4),
    (1, 0.15, 0.13, 1.1), (1, 0.05, 0.57, 2.0),
    (2, 0.10, 0.07, 0.3), (2, 0.04, 0.90, 1.7),
    (3, 2.0e-3, 0.20, 0.0), (3, 1.0e-3, 1.10, 0.5),
    (4, 2.0e-3, 0.17, 0.8), (4, 1.0e-3, 0.90, 2.2),
    (5, 1.5e-3, 0.11, 1.3), (5, 0.5e-3, 0.70, 0.1),
    (6, 1.0e-3, 0.25, 0.2), (6, 0.4e-3, 1.30, 0.0),
    (7, 0.8e-3, 0.30, 1.0), (7, 0.4e-3, 1.70, 0.6),
)
# (channel, start s since lift-off, duration s, peak amplitude)
GUSTS = (
    (1, 15.0, 2.0, -0.25),
    (0, 25.0, 2.0, 0.30),
    (6, 35.0, 1.0, 1.5e-3),
    (7, 45.0, 1.0, -1.2e-3),
)


@dataclass(frozen=True)
class DisturbanceParts:
    """The disturbance at one instant: world force (N, NWU), body torque (N m, FLU), joints (N m)."""

    force_world: np.ndarray
    torque_body: np.ndarray
    joint: np.ndarray


def check_kind(kind: str) -> str:
    """``kind`` if known, else ValueError naming the known kinds."""
    if kind not in KINDS:
        raise ValueError(f"unknown disturbance {kind!r}; known: {', '.join(KINDS)}")
    return kind


def _channels(kind: str, t_s: float, bias: Bias | None = None) -> list[float]:
    """The 8 channel values at time since lift-off ``t_s`` (0 before lift-off, t_s < 0); ``bias``:
    the size of the bias kinds (default: zero)."""
    out = [0.0] * 8
    if check_kind(kind) == "none" or not t_s > 0.0:
        return out
    if kind in BIAS_KINDS:
        b = bias if bias is not None else Bias()
        f = bias_factor(kind, b, t_s)
        return [f * v for v in b.channels()]
    r = 0.5 * (1.0 - math.cos(math.pi * t_s / T_RAMP_S)) if t_s < T_RAMP_S else 1.0
    two_pi = 2.0 * math.pi
    for ch, a, f, ph in SINES:
        out[ch] += r * a * math.sin(two_pi * f * t_s + ph)
    for ch, t0, dur, g in GUSTS:
        if t0 <= t_s < t0 + dur:
            out[ch] += g * 0.5 * (1.0 - math.cos(two_pi * (t_s - t0) / dur))
    return out


def disturbance_parts(kind: str, t_s: float, bias: Bias | None = None) -> DisturbanceParts:
    """The disturbance of ``kind`` at ``t_s`` seconds since lift-off (zero before it)."""
    c = _channels(kind, float(t_s), bias)
    return DisturbanceParts(np.array(c[0:3]), np.array(c[3:6]), np.array(c[6:8]))


def generalised_disturbance(kind: str, t_s: float, q, bias: Bias | None = None) -> np.ndarray:
    """The disturbance as a generalised force (8,) at configuration q: [F_world, W^T tau_body, tau_joint]."""
    c = _channels(kind, float(t_s), bias)
    out = np.zeros(8)
    if kind == "none":
        return out
    W = frames.euler_rates_to_body_rates_matrix(float(q[3]), float(q[4]))
    out[0:3] = c[0:3]
    out[3:6] = matvec(np.ascontiguousarray(W.T), np.array(c[3:6], dtype=float))
    out[6:8] = c[6:8]
    return out


PAPER_SINES = np.array(SINES, dtype=float)  # the kernels' copies: rows (channel, amplitude, Hz, phase rad)
PAPER_GUSTS = np.array(GUSTS, dtype=float)  # rows (channel, start s, duration s, peak)


@njit(cache=True)
def to_generalised(c, phi, theta):
    """The 8 channels ``c`` (N, N m) as the generalised force [F_world, W(phi, theta)^T tau_body,
    tau_joint] (``frames.euler_rates_to_body_rates_matrix``, ``matvec``), in one compiled call with
    :func:`generalised_disturbance`'s arithmetic."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    wt = np.empty((3, 3))  # W^T, W = [[1, 0, -st], [0, cf, sf ct], [0, -sf, cf ct]]
    wt[0, 0], wt[0, 1], wt[0, 2] = 1.0, 0.0, 0.0
    wt[1, 0], wt[1, 1], wt[1, 2] = 0.0, cf, -sf
    wt[2, 0], wt[2, 1], wt[2, 2] = -st, sf * ct, cf * ct
    out = np.zeros(8)
    out[0:3] = c[0:3]
    out[3:6] = matvec(wt, c[3:6].copy())
    out[6:8] = c[6:8]
    return out


@njit(cache=True)
def paper_kernel(t_s, phi, theta, sines, gusts):
    c = np.zeros(8)
    if t_s > 0.0:  # the same operations in the same order as _channels
        r = 0.5 * (1.0 - math.cos(math.pi * t_s / T_RAMP_S)) if t_s < T_RAMP_S else 1.0
        two_pi = 2.0 * math.pi
        for i in range(sines.shape[0]):
            c[int(sines[i, 0])] += r * sines[i, 1] * math.sin(two_pi * sines[i, 2] * t_s + sines[i, 3])
        for i in range(gusts.shape[0]):
            t0, dur, g = gusts[i, 1], gusts[i, 2], gusts[i, 3]
            if t0 <= t_s < t0 + dur:
                c[int(gusts[i, 0])] += g * 0.5 * (1.0 - math.cos(two_pi * (t_s - t0) / dur))
    return to_generalised(c, phi, theta)


def disturbance(kind: str, t_since_liftoff_s: float, q=None, bias: Bias | None = None) -> np.ndarray:
    """ARCHITECTURE.md's name: the generalised 8-vector (q defaults to level attitude)."""
    return generalised_disturbance(kind, t_since_liftoff_s, np.zeros(8) if q is None else q, bias)


def bounds(kind: str, bias: Bias | None = None) -> np.ndarray:
    """Per-channel bound of |d_c(t)| over all t (8,), same units as CHANNELS."""
    out = np.zeros(8)
    if check_kind(kind) == "none":
        return out
    if kind in BIAS_KINDS:
        return np.abs(np.array((bias if bias is not None else Bias()).channels()))
    for ch, a, _f, _ph in SINES:
        out[ch] += abs(a)
    for ch, _t0, _dur, g in GUSTS:
        out[ch] += abs(g)
    return out


def sample(kind: str, t_end_s: float = 60.0, dt_s: float = 0.01,
           bias: Bias | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(t (n,), channels (n, 8)) sampled from 0 to t_end_s."""
    t = np.arange(0.0, t_end_s + 0.5 * dt_s, dt_s)
    return t, np.array([_channels(kind, float(ti), bias) for ti in t])


def plot_disturbance(ax_or_fig, kind: str = "paper", t_end_s: float = 60.0, part: str | None = None,
                     bias: Bias | None = None):
    """Plot the disturbance over time since lift-off (the paper's Figure 8).

    ``ax_or_fig``: a matplotlib Figure (three stacked panels are added: world force in N, body torque
    and joint torque in mN m), a sequence of three Axes (used in that order), or one Axes with
    ``part`` = "force" | "torque" | "joint". Returns the list of Axes drawn on.
    """
    t, d = sample(kind, t_end_s, bias=bias)
    groups = {
        "force": ((0, 1, 2), 1.0, "world force [N]"),
        "torque": ((3, 4, 5), 1e3, "body torque [mN m]"),
        "joint": ((6, 7), 1e3, "joint torque [mN m]"),
    }
    if hasattr(ax_or_fig, "add_subplot"):
        axes = list(ax_or_fig.subplots(3, 1, sharex=True))
        names = ["force", "torque", "joint"]
    elif isinstance(ax_or_fig, (list, tuple, np.ndarray)):
        axes = list(ax_or_fig)
        if len(axes) != 3:
            raise ValueError("plot_disturbance: expected a Figure, 3 Axes, or one Axes with part=")
        names = ["force", "torque", "joint"]
    else:
        if part not in groups:
            raise ValueError(f"plot_disturbance: with one Axes give part= one of {', '.join(groups)}")
        axes, names = [ax_or_fig], [part]
    for ax, name in zip(axes, names):
        chans, scale, label = groups[name]
        for ch in chans:
            ax.plot(t, d[:, ch] * scale, label=CHANNELS[ch])
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize="small")
    axes[-1].set_xlabel("time since lift-off [s]")
    axes[0].set_title(f"disturbance '{kind}'")
    return axes


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Plot the plant's disturbance (the paper's Figure 8).")
    ap.add_argument("--plot", metavar="FILE.png", required=True, help="output image file")
    ap.add_argument("--kind", choices=KINDS, default="paper")
    ap.add_argument("--duration", type=float, default=60.0, help="seconds since lift-off (default 60)")
    args = ap.parse_args(argv)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig = plt.figure(figsize=(9, 7))
    plot_disturbance(fig, args.kind, args.duration)
    fig.tight_layout()
    fig.savefig(args.plot, dpi=120)
    plt.close(fig)
    print(f"wrote {args.plot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
