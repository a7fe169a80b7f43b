"""The campaign's plots (PNG, matplotlib's Agg backend), in ``DIR/plots/``:

- ``indices.png``: the distribution of each index per controller (box plots over the ok flights);
- ``paired_ratios.png``: per index, the distribution of the paired ratio ISMC / X for each other
  controller X (log scale; below 1: ISMC lower);
- ``bias_error.png``: one sample flown again with every controller, the tracking error of the
  position (|actual - shaped|, m) and of the joints (rad) against time, with the ISMC's integral
  state (its position loop's and joint loop's int(e), the term that removes a bias) underneath.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from uam_sitl.paper.campaign import stats


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _grid(n: int):
    cols = min(4, n)
    return math.ceil(n / cols), cols


def plot_indices(rows: list[dict], controllers, names, path: Path) -> None:
    plt = _plt()
    r, c = _grid(len(names))
    fig, axes = plt.subplots(r, c, figsize=(3.6 * c, 2.6 * r), squeeze=False)
    for ax, name in zip(axes.flat, names):
        data = [[x[name] for x in rows if x["controller"] == ctl and math.isfinite(x[name])] for ctl in controllers]
        ax.boxplot([d if d else [np.nan] for d in data], showfliers=True)
        ax.set_xticks(range(1, len(controllers) + 1), controllers, fontsize=7)
        ax.set_title(name, fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_ratios(rows: list[dict], controllers, names, path: Path) -> None:
    plt = _plt()
    base = {(x["sample"], x["sweep_index"]): x for x in rows if x["controller"] == stats.BASELINE}
    others = [c for c in controllers if c != stats.BASELINE]
    r, c = _grid(len(names))
    fig, axes = plt.subplots(r, c, figsize=(3.6 * c, 2.6 * r), squeeze=False)
    for ax, name in zip(axes.flat, names):
        data = []
        for other in others:
            ratios = []
            for x in rows:
                b = base.get((x["sample"], x["sweep_index"]))
                if x["controller"] == other and b is not None and x[name] > 0 and math.isfinite(b[name]) \
                        and b[name] > 0:
                    ratios.append(b[name] / x[name])
            data.append(ratios or [np.nan])
        ax.boxplot(data)
        ax.axhline(1.0, color="k", lw=0.6)
        ax.set_yscale("log")
        ax.set_xticks(range(1, len(others) + 1), [f"ISMC/{o}" for o in others], fontsize=6)
        ax.set_title(name, fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


class _IntegralProbe:
    """The scenario autopilot, recording after each step the integral state of the flight
    controller's position law and of the joint controller's law (whatever their kind)."""

    def __init__(self, inner, control, jc):
        self.inner, self.control, self.jc = inner, control, jc
        self.pos: list[np.ndarray] = []
        self.joint: list[np.ndarray] = []

    def step(self, t_us, estimate, arm_state):
        out = self.inner.step(t_us, estimate, arm_state)
        self.pos.append(np.array(self.control.controller.pos_law.integral, dtype=float))
        self.joint.append(np.array(self.jc.law.integral, dtype=float))
        return out


def fly_traced(spec):
    """Fly ``spec`` (a quad RunSpec) in process like ``inprocess.run_quad`` and return (RunResult,
    position-loop integral (n, 3) m s, joint-loop integral (n, 2) rad s)."""
    from uam_sitl.contracts import frames
    from uam_sitl.paper import inprocess
    from uam_sitl.plant import loop as plant_loop

    plant = inprocess.make_plant(spec)
    control, jc = inprocess.make_controllers(spec)  # the autopilot's ControlStep, the arm's joint law
    probe = _IntegralProbe(inprocess.ScenarioAutopilot(spec, control, plant.state), control, jc)
    arm = inprocess.ArmSide(jc, spec.arm, (plant.state.q[6], plant.state.q[7]))
    backend = inprocess.QuadBackend(spec, plant.state, autopilot=probe, arm=arm)
    end = plant_loop.run(plant, backend, steps=spec.duration_us // spec.step_us, diverged=inprocess._diverged)
    rec = backend.rec
    k = rec.n
    rec.actual[:k] = inprocess._ned_rows(rec.q[:k])
    rec.shaped[:k, 0:3] = frames.vec_ned_from_model(rec.shaped[:k, 0:3])
    rec.shaped[:k, 3] = frames.yaw_ned_from_model(rec.shaped[:k, 3])
    res = rec.result(spec, end.diverged, getattr(plant, "counters", {}))
    return res, np.array(probe.pos[:k]).reshape(-1, 3), np.array(probe.joint[:k]).reshape(-1, 2)


def plot_bias_error(traces: dict, path: Path, title: str) -> None:
    """``traces``: {controller: (RunResult, pos integral, joint integral)}."""
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for ctl, (res, ipos, ijoint) in traces.items():
        t = res.t_us * 1e-6
        epos = np.linalg.norm(res.actual[:, 0:3] - res.shaped[:, 0:3], axis=1)
        ejoint = np.max(np.abs(res.actual[:, 4:6] - res.shaped[:, 4:6]), axis=1)
        axes[0].plot(t, epos * 1e3, lw=0.9, label=ctl)
        axes[1].plot(t, ejoint * 1e3, lw=0.9, label=ctl)
        if ctl == stats.BASELINE:
            for i, axis in enumerate("xyz"):
                axes[2].plot(t, ipos[:, i], lw=0.9, label=f"position {axis} (m s)")
            for i in range(2):
                axes[2].plot(t, ijoint[:, i], lw=0.9, ls="--", label=f"joint q{i + 1} (rad s)")
    axes[0].set_ylabel("|position error| (mm)")
    axes[1].set_ylabel("max joint error (mrad)")
    axes[2].set_ylabel("ISMC int(e)")
    axes[2].set_xlabel("sequence time (s)")
    axes[0].set_title(title, fontsize=9)
    for ax in axes:
        ax.legend(fontsize=7, ncol=3)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_plots(out: Path, rows: list[dict], controllers, names, traces: dict | None, title: str = "") -> list[Path]:
    """Every plot of the module docstring (the traced one when ``traces`` is given)."""
    folder = Path(out) / "plots"
    folder.mkdir(parents=True, exist_ok=True)
    ok = [r for r in rows if r["status"] == "ok"]
    paths = [folder / "indices.png", folder / "paired_ratios.png"]
    plot_indices(ok, controllers, names, paths[0])
    plot_ratios(ok, controllers, names, paths[1])
    if traces:
        paths.append(folder / "bias_error.png")
        plot_bias_error(traces, paths[-1], title)
    return paths
