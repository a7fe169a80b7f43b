"""PNG plots of a ``uam-gcs paper`` run, after the paper's Figures 5-11 (matplotlib, Agg backend).

Per case: the 3-D trajectory (Figures 5 / 9), position and attitude against time (Figures 6 / 10),
joint angles against time (Figures 7 / 11); for case 2 the disturbance (Figure 8) from
``uam_sitl.plant.disturbance``. Every controller flown is overlaid; the raw setpoints are dashed. The time
axis is sim seconds since the sequence started. Heights are drawn up (-z of NED) like the paper.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

COLORS = {"ismc": "tab:blue", "smc": "tab:green", "pid": "tab:red"}
STYLE = {"ismc": {"lw": 1.6, "zorder": 4}, "smc": {"lw": 1.2, "ls": "-.", "zorder": 3}, "pid": {"lw": 1.2, "zorder": 2}}
FIGURE_NUMBERS = {1: {"traj": 5, "pose": 6, "joints": 7}, 2: {"traj": 9, "pose": 10, "joints": 11}}


def _label(controller: str) -> str:
    return controller.upper()


def _setpoint(ax, t, values, label="setpoint") -> None:
    ax.plot(t, values, "k--", lw=1.0, label=label, zorder=5)


def plot_trajectory(path, case: int, flights: dict) -> Path:
    """3-D trajectory (north, east, up) of each controller in ``flights`` ({controller: series})."""
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    first = None
    for ctrl, s in flights.items():
        ax.plot(s["x"], s["y"], -s["z"], color=COLORS.get(ctrl), label=_label(ctrl), **STYLE.get(ctrl, {}))
        first = first if first is not None else s
    if first is not None:
        ax.plot(first["x_tgt"], first["y_tgt"], -first["z_tgt"], "k--", lw=1.0, label="setpoint")
    ax.set_xlabel("north x (m)")
    ax.set_ylabel("east y (m)")
    ax.set_zlabel("up -z (m)")
    ax.set_title(f"Case {case}: 3-D trajectory (paper Fig. {FIGURE_NUMBERS[case]['traj']})")
    ax.legend()
    return _save(fig, path)


def plot_pose(path, case: int, flights: dict) -> Path:
    """x, y, up and yaw, roll, pitch against sim time, each controller overlaid."""
    panels = [("x", "x_tgt", "x north (m)", 1.0), ("y", "y_tgt", "y east (m)", 1.0),
              ("z", "z_tgt", "up -z (m)", -1.0), ("yaw", "yaw_tgt", "yaw psi (rad)", 1.0),
              ("roll", None, "roll phi (rad)", 1.0), ("pitch", None, "pitch theta (rad)", 1.0)]
    fig, axes = plt.subplots(2, 3, figsize=(14, 7), sharex=True)
    for ax, (col, tgt, ylabel, sign), letter in zip(axes.flat, panels, "abcdef"):
        first = None
        for ctrl, s in flights.items():
            ax.plot(s["t_s"], sign * s[col], color=COLORS.get(ctrl), label=_label(ctrl), **STYLE.get(ctrl, {}))
            first = first if first is not None else s
        if first is not None:
            _setpoint(ax, first["t_s"], sign * first[tgt] if tgt else np.zeros_like(first["t_s"]))
        ax.set_ylabel(ylabel)
        ax.set_title(f"({letter})")
        ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("sim time since sequence start (s)")
    axes.flat[0].legend()
    fig.suptitle(f"Case {case}: position and attitude (paper Fig. {FIGURE_NUMBERS[case]['pose']})")
    return _save(fig, path)


def plot_joints(path, case: int, flights: dict) -> Path:
    """Joint angles q1, q2 against sim time, each controller overlaid."""
    fig, axes = plt.subplots(1, 2, figsize=(12, 4), sharex=True)
    for ax, col, letter in zip(axes, ("q1", "q2"), "ab"):
        first = None
        for ctrl, s in flights.items():
            ax.plot(s["t_s"], s[col], color=COLORS.get(ctrl), label=_label(ctrl), **STYLE.get(ctrl, {}))
            first = first if first is not None else s
        if first is not None:
            _setpoint(ax, first["t_s"], first[f"{col}_tgt"])
        ax.set_ylabel(f"{col} (rad)")
        ax.set_xlabel("sim time since sequence start (s)")
        ax.set_title(f"({letter}) joint {col[1]}")
        ax.grid(True, alpha=0.3)
    axes[0].legend()
    fig.suptitle(f"Case {case}: joint angles (paper Fig. {FIGURE_NUMBERS[case]['joints']})")
    return _save(fig, path)


def plot_disturbance(path, duration_s: float = 50.0) -> Path:
    """Figure 8: the plant's ``paper`` disturbance, drawn by ``uam_sitl.plant.disturbance.plot_disturbance``
    (its one definition; time since lift-off)."""
    from uam_sitl.plant.disturbance import plot_disturbance as draw

    fig = plt.figure(figsize=(9, 7))
    draw(fig, "paper", t_end_s=duration_s)
    fig.suptitle("Case 2: external disturbance (paper Fig. 8)")
    return _save(fig, path)


def _save(fig, path) -> Path:
    path = Path(path)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_case(out_dir, case: int, flights: dict) -> list[Path]:
    """All figures of one case into ``out_dir``; returns the files written."""
    out_dir = Path(out_dir)
    files = [plot_trajectory(out_dir / f"fig_case{case}_trajectory3d.png", case, flights),
             plot_pose(out_dir / f"fig_case{case}_pose.png", case, flights),
             plot_joints(out_dir / f"fig_case{case}_joints.png", case, flights)]
    if case == 2:
        files.append(plot_disturbance(out_dir / "fig_case2_disturbance.png"))
    return files
