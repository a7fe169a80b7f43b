"""PNG plots of a ``uam-gcs paper`` run, after the paper's Figures 5-11 (matplotlib, Agg backend).

Per case: the 3-D trajectory (Figures 5 / 9), position and attitude against time (Figures 6 / 10),
joint angles against time (Figures 7 / 11); for cases 2 and 3 the disturbance (Figure 8 for case 2)
from ``uam_sitl.plant.disturbance``. Case 3 (persistent, ``uam_sitl.scenario.cases``) is not in the
paper: the same figures, titled with the case. Every controller flown is overlaid; the raw setpoints are dashed. The time
axis is sim seconds since the sequence started. Heights are drawn up (-z of NED) like the paper.

Not in the paper, to tell the controllers apart by eye: per case |actual - shaped reference| of every
channel against time on a log axis (``plot_tracking_error``), and the per-run indices of every
controller as grouped bars, values and ratios to ISMC on log axes (``plot_indices``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402
import numpy as np  # noqa: E402

from uam_sitl.scenario import cases  # noqa: E402

COLORS = {"ismc": "tab:blue", "smc": "tab:green", "pid": "tab:red", "pid-matched": "tab:purple"}
STYLE = {"ismc": {"lw": 1.6, "zorder": 4}, "smc": {"lw": 1.2, "ls": "-.", "zorder": 3}, "pid": {"lw": 1.2, "zorder": 2},
         "pid-matched": {"lw": 1.0, "ls": ":", "zorder": 5}}
FIGURE_NUMBERS = {1: {"traj": 5, "pose": 6, "joints": 7}, 2: {"traj": 9, "pose": 10, "joints": 11}}
# the tracking-error curves overlap where the laws agree: line style and markers (placed at different
# samples for each controller) keep every curve visible
ERROR_STYLE = {"ismc": {"ls": "-", "marker": "o", "lw": 1.4, "zorder": 4},
               "smc": {"ls": "-.", "marker": "s", "lw": 1.2, "zorder": 3},
               "pid": {"ls": "--", "marker": "^", "lw": 1.2, "zorder": 2},
               "pid-matched": {"ls": ":", "marker": "D", "lw": 1.0, "zorder": 5}}
ERROR_FLOOR = 1e-6  # m / rad: |error| below this is drawn at it (log axis)
ERROR_ENVELOPE_S = 0.2  # the curves are the running max of |error| over this window: levels, not zero crossings
# Fixed margins of each figure, so drawing it needs one layout pass (the savefig), not tight_layout's
# second (about 40 % of a figure's CPU): (left, right, bottom, top) in inches around the axes (room for
# the tick labels, axis labels and titles of these figures at their font sizes) and the gaps between
# panels as fractions of a panel (matplotlib's wspace / hspace).
LAYOUT = {
    "traj": ((0.15, 0.15, 0.17, 0.36), 0.2, 0.2),
    "pose": ((0.85, 0.15, 0.6, 0.7), 0.26, 0.16),
    "joints": ((0.8, 0.15, 0.6, 0.7), 0.15, 0.2),
    "tracking_error": ((0.9, 0.15, 0.6, 0.48), 0.16, 0.1),
    "indices": ((1.1, 0.15, 2.1, 0.48), 0.2, 0.07),
    "disturbance": ((0.9, 0.15, 0.6, 0.7), 0.2, 0.12),
}
# zlib level of the PNG files: the same pixels as the default 6 in about a quarter of the encoding
# CPU (~0.03 s a figure), for files ~15 % larger
PNG_COMPRESS_LEVEL = 1
ERROR_PANELS = (("x", "x north (m)"), ("y", "y east (m)"), ("z", "z down (m)"),
                ("yaw", "yaw (rad)"), ("q1", "joint q1 (rad)"), ("q2", "joint q2 (rad)"))


def _case_title(case: int, figure: str) -> str:
    """"Case K" and where the figure is in the paper (``FIGURE_NUMBERS``), or the case's title."""
    if case in FIGURE_NUMBERS:
        return f"Case {case}: {{}} (paper Fig. {FIGURE_NUMBERS[case][figure]})"
    return f"Case {case} ({cases.case(case).title}): {{}}"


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
    ax.set_title(_case_title(case, "traj").format("3-D trajectory"))
    ax.legend()
    _fixed_layout(fig, "traj")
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
    fig.suptitle(_case_title(case, "pose").format("position and attitude"))
    _fixed_layout(fig, "pose")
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
    fig.suptitle(_case_title(case, "joints").format("joint angles"))
    _fixed_layout(fig, "joints")
    return _save(fig, path)


def plot_disturbance(path, duration_s: float = 50.0, case: int = 2) -> Path:
    """The plant's disturbance of ``case`` (2: the ``paper`` one, Figure 8; 3: the constant bias), drawn
    by ``uam_sitl.plant.disturbance.plot_disturbance`` (its one definition; time since lift-off)."""
    from uam_sitl.plant.disturbance import plot_disturbance as draw

    definition = cases.case(case)
    fig = plt.figure(figsize=(9, 7))
    draw(fig, definition.disturbance, t_end_s=duration_s, bias=definition.bias)
    fig.suptitle("Case 2: external disturbance (paper Fig. 8)" if case == 2
                 else f"Case {case} ({definition.title}): external disturbance")
    _fixed_layout(fig, "disturbance")
    return _save(fig, path)


def plot_tracking_error(path, case: int, flights: dict) -> Path:
    """|actual - shaped reference| of x, y, z, yaw, q1, q2 against sim time (its running max over
    ``ERROR_ENVELOPE_S``, so the log axis shows levels rather than every zero crossing), each controller
    with its own line style and markers; phase boundaries (the scenario's steps) dotted."""
    fig, axes = plt.subplots(3, 2, figsize=(13, 9), sharex=True)
    for ax, (col, title) in zip(axes.T.flat, ERROR_PANELS):
        for k, (ctrl, s) in enumerate(flights.items()):
            err = np.maximum(_running_max(s["t_us"], np.abs(s[col] - s[f"{col}_ref"]), ERROR_ENVELOPE_S),
                             ERROR_FLOOR)
            every = max(1, len(err) // 25)
            ax.semilogy(s["t_s"], err, color=COLORS.get(ctrl), label=_label(ctrl), ms=4,
                        markevery=(k * every // max(1, len(flights)), every), **ERROR_STYLE.get(ctrl, {}))
        for t in range(10, 50, 10):
            ax.axvline(t, color="0.6", ls=":", lw=0.8)
        ax.set_ylabel(f"|error| {title}")
        ax.grid(True, which="major", alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("sim time since sequence start (s)")
    axes[0, 0].legend()
    fig.suptitle(f"Case {case}: tracking error against the shaped reference, per controller "
                 f"(running max over {ERROR_ENVELOPE_S:g} s, log scale)")
    _fixed_layout(fig, "tracking_error")
    return _save(fig, path)


def _running_max(t_us: np.ndarray, values: np.ndarray, window_s: float) -> np.ndarray:
    """max of ``values`` over the trailing ``window_s`` at each sample (uniform sampling assumed from
    the median step)."""
    if len(values) < 2:
        return np.asarray(values, dtype=float)
    n = max(1, int(round(window_s * 1e6 / float(np.median(np.diff(t_us))))))
    padded = np.concatenate((np.full(n - 1, values[0]), values))
    return np.lib.stride_tricks.sliding_window_view(padded, n).max(axis=1)


def plot_indices(path, case: int, results: dict) -> Path:
    """Grouped bars of the per-run indices (``results``: {controller: {index: value}}): values on a log
    axis (hatched: below the index's resolution, drawn at it) and each controller's ratio to ISMC
    (log axis; faded: a match under ``uam_sitl.scenario.tables.judge``; the grey band is +-10 %)."""
    from uam_sitl.scenario.indices import ALL_INDEX_NAMES, RESOLUTION, UNITS
    from uam_sitl.scenario.tables import judge

    ctrls = list(results)
    names = [n for n in ALL_INDEX_NAMES if all(n in results[c] for c in ctrls)]
    x = np.arange(len(names))
    width = 0.8 / max(1, len(ctrls))
    value_handles, ratio_handles = [], []  # the legends' own swatches: a series' first bar may be faded
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(max(10, 0.7 * len(names) + 3), 9), sharex=True)
    for k, ctrl in enumerate(ctrls):
        vals = np.array([results[ctrl][n] for n in names], dtype=float)
        res = np.array([RESOLUTION[n] for n in names])
        low = np.abs(vals) < res
        pos = x + (k - (len(ctrls) - 1) / 2) * width
        bars = top.bar(pos, np.where(low, res, np.abs(vals)), width, color=COLORS.get(ctrl))
        value_handles.append(Patch(color=COLORS.get(ctrl), label=_label(ctrl)))
        for bar, hatched in zip(bars, low):
            if hatched:
                bar.set_hatch("//")
                bar.set_alpha(0.45)
        if "ismc" in results and ctrl != "ismc":
            base = np.array([results["ismc"][n] for n in names], dtype=float)
            ok = (np.abs(base) >= res) | (np.abs(vals) >= res)
            ratio = np.where(ok, np.maximum(np.abs(vals), res) / np.maximum(np.abs(base), res), np.nan)
            bars = bottom.bar(pos, ratio, width, color=COLORS.get(ctrl))
            ratio_handles.append(Patch(color=COLORS.get(ctrl), label=f"{_label(ctrl)} / ISMC"))
            for bar, name, a, b in zip(bars, names, base, vals):
                if judge(name, float(a), float(b)) == "matches":
                    bar.set_alpha(0.35)
    top.set_yscale("log")
    top.set_ylabel("value (unit in the label)")
    top.legend(handles=value_handles, title="hatched: below resolution")
    top.grid(True, axis="y", which="major", alpha=0.3)
    bottom.set_yscale("log")
    bottom.axhspan(0.9, 1.0 / 0.9, color="0.85", zorder=0)
    bottom.axhline(1.0, color="k", lw=0.8)
    bottom.set_ylabel("ratio to ISMC (< 1: better)")
    if len(ctrls) > 1 and "ismc" in results:
        bottom.legend(handles=ratio_handles, title="faded: a match (10 % / resolution)")
    bottom.grid(True, axis="y", which="major", alpha=0.3)
    bottom.set_xticks(x)
    bottom.set_xticklabels([f"{n} ({UNITS[n]})" for n in names], rotation=60, ha="right", fontsize=8)
    fig.suptitle(f"Case {case}: indices per controller (definitions: uam_sitl/scenario/indices.py)")
    _fixed_layout(fig, "indices")
    return _save(fig, path)


def _fixed_layout(fig, figure: str) -> None:
    """Place the axes of ``fig`` by ``LAYOUT[figure]`` (margins in inches, whatever the figure's size)."""
    (left, right, bottom, top), wspace, hspace = LAYOUT[figure]
    width, height = fig.get_size_inches()
    fig.subplots_adjust(left=left / width, right=1.0 - right / width, bottom=bottom / height,
                        top=1.0 - top / height, wspace=wspace, hspace=hspace)


def _save(fig, path) -> Path:
    path = Path(path)
    fig.savefig(path, dpi=110, pil_kwargs={"compress_level": PNG_COMPRESS_LEVEL})
    plt.close(fig)
    return path


def figure_jobs(out_dir, case: int, flights: dict, results: dict | None = None) -> list[tuple]:
    """The figures of one case as (function, args, kwargs), each drawing one file into ``out_dir``.
    ``results``: {controller: indices} for ``plot_indices`` (default: ``report.flight_indices`` of
    each flight)."""
    from .report import flight_indices

    out_dir = Path(out_dir)
    results = results if results is not None else {c: flight_indices(s) for c, s in flights.items()}
    jobs = [(plot_trajectory, (out_dir / f"fig_case{case}_trajectory3d.png", case, flights)),
            (plot_pose, (out_dir / f"fig_case{case}_pose.png", case, flights)),
            (plot_joints, (out_dir / f"fig_case{case}_joints.png", case, flights)),
            (plot_tracking_error, (out_dir / f"fig_case{case}_tracking_error.png", case, flights)),
            (plot_indices, (out_dir / f"fig_case{case}_indices.png", case, results))]
    if cases.case(case).disturbance != "none":
        jobs.append((plot_disturbance, (out_dir / f"fig_case{case}_disturbance.png",), {"case": case}))
    return [job if len(job) == 3 else (*job, {}) for job in jobs]


def _run(job, niceness: int = 0):
    """One job; in a worker process first raised to ``niceness`` (``priority.lower_thread_priority``:
    the worker's only thread, so the whole worker; a niceness is never lowered again)."""
    if niceness:
        from .priority import lower_thread_priority

        lower_thread_priority(niceness)
    fn, args, kwargs = job
    return fn(*args, **kwargs)


def plot_case(out_dir, case: int, flights: dict, results: dict | None = None) -> list[Path]:
    """All figures of one case into ``out_dir``, drawn here one after the other; returns the files
    written. ``results`` as for :func:`figure_jobs`."""
    return [_run(job) for job in figure_jobs(out_dir, case, flights, results)]


# The figures by their drawing cost, highest first (CPU s of one flight's figure, load ~7: tracking
# error 0.74, pose 0.41, indices 0.35, joints 0.19, trajectory 0.13; the disturbance is between).
_COST_RANK = {name: rank for rank, name in enumerate(
    ("plot_tracking_error", "plot_pose", "plot_indices", "plot_disturbance", "plot_joints", "plot_trajectory"))}


class FigurePool:
    """Draws the figures of :func:`figure_jobs` (and writes other outputs: :meth:`submit`) in
    ``workers`` forked processes, each figure a job.

    A figure costs 0.1-0.5 s of CPU (most of it Agg rendering, all under the GIL), and the figures
    of a case are independent, so on a machine with several cores they are drawn side by side, and
    the ground station goes on (the next flight, the indices) meanwhile. The workers are forks of
    this process: matplotlib and the series are there already, nothing is imported again. They are
    forked by ``start_in(fn)`` (the ground station's ``priority.Spawner``: a thread at the original
    priority, not the lowered one of the flying thread), and a job submitted with ``niceness`` first
    raises its worker's, so that figures drawn while a later flight runs yield to its lockstep chain,
    while those of the last flight use the cores at once. ``workers <= 1`` draws in this process when a
    job is submitted. :meth:`wait` (also on leaving the ``with``) returns the results in submission
    order and raises the first job's error, if any."""

    def __init__(self, workers: int, start_in: Callable | None = None) -> None:
        self.workers = max(1, int(workers))
        self._start_in = start_in
        self._pool = None
        self._pending: list = []

    def __enter__(self) -> "FigurePool":
        return self

    def __exit__(self, *exc) -> None:
        try:
            if exc[0] is None:
                self.wait()
        finally:
            if self._pool is not None:
                self._pool.shutdown(wait=True, cancel_futures=True)
                self._pool = None

    def submit_case(self, out_dir, case: int, flights: dict, results: dict | None = None, *,
                    niceness: int = 0) -> None:
        """The figures of one case (:func:`figure_jobs`), the costliest handed out first so that the
        workers finish together; :meth:`wait` still returns them in :func:`figure_jobs`' order."""
        jobs = figure_jobs(out_dir, case, flights, results)
        first = len(self._pending)
        slots: list = [None] * len(jobs)
        for i in sorted(range(len(jobs)), key=lambda k: _COST_RANK.get(jobs[k][0].__name__, len(_COST_RANK))):
            self.submit(*jobs[i], niceness=niceness)
            slots[i] = self._pending.pop()
        self._pending[first:] = slots

    def submit(self, fn, args: tuple, kwargs: dict | None = None, *, niceness: int = 0) -> None:
        """``fn(*args, **kwargs)`` in a worker (any module-level function writing a file, e.g.
        ``report.write_series_csv``) at ``niceness`` or above; its return value is one of
        :meth:`wait`'s results."""
        job = (fn, args, kwargs or {})
        if self.workers <= 1:
            self._pending.append(_run(job))
            return
        if self._pool is None:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            self._pool = ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("fork"))
        # the first submit forks every worker (fork context), from the thread that submits
        start_in = self._start_in or (lambda fn_: fn_())
        self._pending.append(start_in(lambda: self._pool.submit(_run, job, niceness)))

    def wait(self) -> list:
        """The results of every job submitted so far (waiting for those still running)."""
        from concurrent.futures import Future

        done = [p.result() if isinstance(p, Future) else p for p in self._pending]
        self._pending = list(done)
        return done
