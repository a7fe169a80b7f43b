"""What every benchmark shares: figures, targets, medians, process memory, the one table.

A benchmark module exposes ``run(...) -> dict``. The runner (``python -m benchmarks``) reads the dict
leniently, since each module is written by its own owner:

- ``{"name": 1.23}``: a figure ``name`` (unit and target from :data:`TARGETS` when known);
- ``{"name": {"value": 1.23, "unit": "s", "target": "<= 6"}}``: a figure with its own unit / target;
- ``{"name_target": "<= 6"}`` or ``{"targets": {"name": "<= 6"}}``: the target of figure ``name``;
- ``{"name_unit": "s"}`` or ``{"units": {"name": "s"}}``: its unit;
- nested dicts of figures are flattened with dots (``{"rss_mb": {"sim": 80}}`` -> ``rss_mb.sim``);
- anything else (strings, lists, ``None``) is kept as a note beside the figures.

A target is a string ``"<op> <number>"`` with op one of ``<= < >= >``; a figure meets it or not.
The runner calls ``run()`` several times and reports the median of each figure (:func:`median`).
"""

from __future__ import annotations

import math
import os
import re
import socket
import statistics
import time
from dataclasses import dataclass, field

# Targets from the issues (figure key -> (target, unit)). Keys are matched against the figure name
# exactly; modules may also carry their own targets (see the module docstring).
TARGETS: dict[str, tuple[str, str]] = {
    # issue 1: the plant alone, full model, 50 sim s in <= 0.5 s wall
    "plant.realtime_ratio": (">= 100", "x"),
    # issue 2: the plant process in lockstep with a scripted autopilot
    "sim.realtime_ratio": (">= 20", "x"),
    # issue 3: six quad runs of reproduce (300 sim s) <= 6 s, >= 50x
    "reproduce.wall_s": ("<= 6", "s"),
    "reproduce.realtime_ratio": (">= 50", "x"),
    # issue 4: command round trip median <= 1 ms, p99 <= 5 ms; control step <= 200 us
    "autopilot.command_rtt_median_ms": ("<= 1", "ms"),
    "autopilot.command_rtt_p99_ms": ("<= 5", "ms"),
    "autopilot.control_step_median_us": ("<= 200", "us"),
    # issue 5: one 50 s flight through all processes <= 2.5 s (>= 20x); one paper command <= 5 s;
    # six flights <= 40 s; every process <= 200 MB peak RSS
    "gcs.flight_wall_s": ("<= 2.5", "s"),
    "gcs.flight_realtime_ratio": (">= 20", "x"),
    "gcs.paper_one_wall_s": ("<= 5", "s"),
    "gcs.paper_six_wall_s": ("<= 40", "s"),
    # issue 7 (this runner's own figures): memory and the whole stack's speed
    "system.peak_rss_mb_max": ("<= 200", "MB"),
    "system.realtime_ratio_1": (">= 20", "x"),
}

# Issue 15: every speed figure as a ratio to the peer (RotorPy's 50 s flight, ``bench_peer``) measured
# in the same run, the only comparison that holds on a shared machine. Row name -> (our figure, the
# peer's figure it is divided by, target of the ratio, what it is). A rate over the peer's rate:
# higher is better; a wall time over the peer's wall time: lower is better.
PEER_RATIOS: dict[str, tuple[str, str, str, str]] = {
    "vs_peer.flight_through_processes": ("gcs.flight_realtime_ratio", "peer.sim_per_wall", ">= 6",
                                         "one 50 s flight through plant, autopilot, arm, router, ground station"),
    "vs_peer.stack_one_vehicle": ("system.realtime_ratio_1", "peer.sim_per_wall", ">= 6",
                                  "the stack with one vehicle (uam-sitl up), sim s per wall s"),
    "vs_peer.one_flight_command_wall": ("gcs.paper_one_wall_s", "peer.flight_wall_s", "<= 0.3",
                                        "uam-gcs paper --spawn --case 1: wall time over RotorPy's 50 s flight's"),
    "vs_peer.in_process": ("reproduce.realtime_ratio", "peer.sim_per_wall", ">= 50",
                           "uam-sitl reproduce's loop (controllers + plant in one process)"),
    "vs_peer.in_process_cpu": ("reproduce.cpu_realtime_ratio", "peer.sim_per_cpu", ">= 50",
                               "the same per CPU second of each (less sensitive to other load)"),
    "vs_peer.campaign_per_core": ("campaign.sim_per_wall_per_core", "peer.sim_per_wall", ">= 50",
                                  "a campaign's in-process flights on a LocalCluster, per core"),
    "vs_peer.plant_alone": ("plant.realtime_ratio", "peer.sim_per_wall", "",
                            "the plant alone, commands replayed"),
    "vs_peer.plant_process": ("sim.realtime_ratio", "peer.sim_per_wall", "",
                              "the plant process in lockstep with a scripted autopilot"),
}

PEAK_RSS_TARGET_MB = 200.0
_TARGET_RE = re.compile(r"^\s*(<=|>=|<|>)\s*([-+0-9.eE]+)\s*$")


@dataclass
class Figure:
    """One row of the table: the median of ``runs`` beside its target."""

    name: str
    runs: list = field(default_factory=list)
    unit: str = ""
    target: str = ""
    note: str = ""

    @property
    def value(self) -> float | None:
        return median(self.runs)

    @property
    def ok(self) -> bool | None:
        """True/False when there is a value and a target, else None."""
        return meets(self.value, self.target)

    def as_dict(self) -> dict:
        return {"name": self.name, "value": self.value, "unit": self.unit, "target": self.target,
                "ok": self.ok, "runs": list(self.runs), "n": len(self.runs), "note": self.note}


def median(values) -> float | None:
    """Median of the finite numbers in ``values`` (None when there is none)."""
    vals = [float(v) for v in values if isinstance(v, (int, float)) and not isinstance(v, bool)
            and math.isfinite(v)]
    return statistics.median(vals) if vals else None


def percentile(values, p: float) -> float | None:
    """The ``p``-th percentile (0..100, nearest-rank) of ``values``."""
    vals = sorted(float(v) for v in values)
    if not vals:
        return None
    k = max(0, min(len(vals) - 1, math.ceil(p / 100.0 * len(vals)) - 1))
    return vals[k]


def meets(value: float | None, target: str) -> bool | None:
    """Whether ``value`` meets ``target`` (``"<= 6"``); None without a value or a parsable target."""
    if value is None or not target:
        return None
    m = _TARGET_RE.match(str(target))
    if not m:
        return None
    op, bound = m.group(1), float(m.group(2))
    return {"<=": value <= bound, "<": value < bound, ">=": value >= bound, ">": value > bound}[op]


def flatten(result: dict, prefix: str = "") -> tuple[dict, dict, dict, dict]:
    """Split a module's ``run()`` dict into (figures, targets, units, notes), keys dotted."""
    figures: dict[str, float] = {}
    targets: dict[str, str] = {}
    units: dict[str, str] = {}
    notes: dict[str, str] = {}
    for key, val in (result or {}).items():
        name = f"{prefix}{key}"
        if key in ("targets", "units") and isinstance(val, dict):
            (targets if key == "targets" else units).update({f"{prefix}{k}": str(v) for k, v in val.items()})
        elif isinstance(val, bool):
            notes[name] = str(val)
        elif isinstance(val, (int, float)):
            if key.endswith("_target"):
                targets[name[: -len("_target")]] = str(val)
            else:
                figures[name] = float(val)
        elif isinstance(val, dict) and "value" in val:
            v = val.get("value")
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                figures[name] = float(v)
            else:
                notes[name] = str(v)
            if val.get("target"):
                targets[name] = str(val["target"])
            if val.get("unit"):
                units[name] = str(val["unit"])
        elif isinstance(val, dict):
            f, t, u, n = flatten(val, f"{name}.")
            figures.update(f), targets.update(t), units.update(u), notes.update(n)
        elif isinstance(val, str) and key.endswith("_target"):
            targets[name[: -len("_target")]] = val
        elif isinstance(val, str) and key.endswith("_unit"):
            units[name[: -len("_unit")]] = val
        else:
            notes[name] = str(val)
    return figures, targets, units, notes


def collect(group: str, results: list[dict]) -> tuple[list[Figure], dict]:
    """Figures (median over ``results``, one dict per repetition) and the notes of the last one."""
    table: dict[str, Figure] = {}
    notes: dict[str, str] = {}
    for res in results:
        figs, targets, units, n = flatten(res)
        notes.update(n)
        for key, v in figs.items():
            full = key if key.startswith(f"{group}.") else f"{group}.{key}"  # some modules prefix already
            fig = table.setdefault(full, Figure(full))
            fig.runs.append(v)
            known_target, known_unit = TARGETS.get(full, ("", ""))
            fig.target = targets.get(key, fig.target or known_target)
            fig.unit = units.get(key, fig.unit or known_unit)
    return list(table.values()), notes


def peer_ratios(rows: list[dict]) -> list[Figure]:
    """The :data:`PEER_RATIOS` rows of this run's figures (medians): one per figure that ran beside
    a peer that ran; none without the peer."""
    by = {r["name"]: r["value"] for r in rows if r.get("value") is not None}
    out = []
    for name, (ours, peer, target, what) in PEER_RATIOS.items():
        if ours in by and by.get(peer):
            out.append(Figure(name, [by[ours] / by[peer]], "x peer", target, what))
    return out


def format_value(v: float | None) -> str:
    if v is None:
        return "-"
    a = abs(v)
    if a == 0 or 1e-3 <= a < 1e5:
        return f"{v:.4g}" if a < 100 else f"{v:.1f}"
    return f"{v:.3e}"


def format_table(rows: list[dict]) -> str:
    """The one table: figure, median, unit, target, verdict, number of runs, note."""
    head = ("figure", "median", "unit", "target", "ok", "n", "note")
    lines = [[r["name"], format_value(r["value"]), r.get("unit", ""), r.get("target", "") or "-",
              {True: "yes", False: "NO", None: "-"}[r.get("ok")], str(r.get("n", "")), r.get("note", "")]
             for r in rows]
    widths = [max(len(h), *(len(l[i]) for l in lines)) if lines else len(h) for i, h in enumerate(head)]
    widths[-1] = len(head[-1])  # the note column is not padded
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    out = [fmt.format(*head), fmt.format(*("-" * w for w in widths))]
    out += [fmt.format(*l).rstrip() for l in lines]
    return "\n".join(out)


# --- helpers the system benchmarks use -----------------------------------------------------------------

def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port that is free on loopback now (TCP by default)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def peak_rss_mb(pid: int) -> float | None:
    """Peak resident set size (VmHWM) of a running process in MB (None when it is gone)."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def wall_clock() -> float:
    """Monotonic wall time in seconds (for benchmarks only; the stack itself runs on sim time)."""
    return time.perf_counter()
