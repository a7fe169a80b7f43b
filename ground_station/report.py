"""What a run of ``uam-gcs paper`` writes: the indices (JSON, terminal table) and the time series (CSV).

The indices come from ``uam_sitl.scenario.indices.compute_indices``, the same function ``uam-sitl reproduce``
uses. Its input per channel (``uam_sitl.scenario.sequence.CHANNELS``: x, y, z, yaw, q1, q2) is
``(t_us, actual, shaped reference, raw target)``:

- actual: LOCAL_POSITION_NED x/y/z (NED m), ATTITUDE yaw (NED rad), NAMED_VALUE_FLOAT q1/q2 (rad);
- raw target: the scenario's target in force at each sample's sequence time;
- shaped reference: the reference the controller tracked (``ground_station.recorder``: the joints'
  as the autopilot reports them, the vehicle's through the autopilot's own shaper).

``indices.json`` has the layout of the paper's tables in ``paper_tables.json``:
``{"table2_case1_no_disturbance" | "table3_case2_disturbance" | "case3_persistent": {"ismc"|"smc"|"pid":
{index: value}}}`` (keys: ``uam_sitl.scenario.cases.CASE_KEYS``; case 3 is not in the paper),
each controller's dict holding the paper's six (``INDEX_NAMES``) and after them the indices the paper
does not have (``EXTRA_INDEX_NAMES``; definitions in ``uam_sitl.scenario.indices``), only the cases and
controllers that were flown, nothing run-dependent (two runs compare equal). The ground station records
no command series (motor commands, joint torques), so the effort and chattering indices
(``OPTIONAL_INDEX_NAMES``) are absent here; ``uam-sitl reproduce`` has them.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from uam_sitl.control import registry
from uam_sitl.scenario.cases import CASE_KEYS
from uam_sitl.scenario.indices import ALL_INDEX_NAMES, INDEX_NAMES, compute_indices
from uam_sitl.scenario.sequence import CHANNELS, paper_tables

from .recorder import COLUMNS


def indices_input(series: dict) -> dict:
    """{channel: (t_us, actual, shaped, raw)} for ``compute_indices`` from a recorded series."""
    t = series["t_us"]
    return {name: (t, series[name], series[f"{name}_ref"], series[f"{name}_tgt"]) for name, _a, _k in CHANNELS}


def flight_indices(series: dict) -> dict:
    """The indices of one flight (``uam_sitl.scenario.indices.compute_indices``: the paper's six, then
    ours; no command series)."""
    return compute_indices(indices_input(series))


def indices_document(results: dict) -> dict:
    """indices.json content from ``{(case, controller): indices}`` in the paper's table layout: per
    controller the six (all required), then every other known index given, in ``ALL_INDEX_NAMES`` order."""
    doc: dict = {}
    order = {c: i for i, c in enumerate(registry.controller_names())}
    for (case, controller), values in sorted(results.items(), key=lambda kv: (kv[0][0], order.get(kv[0][1], 99))):
        if case not in CASE_KEYS:
            raise ValueError(f"unknown case {case!r}")
        missing = [k for k in INDEX_NAMES if k not in values]
        if missing:
            raise ValueError(f"case {case} {controller}: missing indices {', '.join(missing)}")
        doc.setdefault(CASE_KEYS[case], {})[controller] = {k: float(values[k]) for k in ALL_INDEX_NAMES
                                                           if k in values}
    return doc


def write_indices_json(path, results: dict) -> dict:
    doc = indices_document(results)
    Path(path).write_text(json.dumps(doc, indent=2) + "\n")  # paper order: ismc, smc, pid
    return doc


def write_series_csv(path, series: dict) -> None:
    """One row per recorded sample, columns ``recorder.COLUMNS`` (units in its docstring)."""
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        n = len(series["t_us"])
        for i in range(n):
            w.writerow([int(series["t_us"][i]) if c == "t_us" else repr(float(series[c][i])) for c in COLUMNS])


def read_series_csv(path) -> dict:
    """Inverse of :func:`write_series_csv`."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {c: np.array([int(r[c]) if c == "t_us" else float(r[c]) for r in rows],
                        dtype=np.int64 if c == "t_us" else float) for c in COLUMNS}


def format_table(results: dict, paper: dict | None = None) -> str:
    """The terminal table of ``uam-sitl reproduce`` (its printer, ``uam_sitl.scenario.tables.format_table``):
    per case our indices beside the paper's, the ratios to ISMC, then plain statements of where SMC and
    PID beat, lose to or match ISMC (``uam_sitl.scenario.tables.verdicts``)."""
    from uam_sitl.scenario.tables import format_table as case_table, verdicts

    paper = paper or paper_tables()
    doc = indices_document(results)
    blocks = []
    for case, key in CASE_KEYS.items():
        if key in doc:
            lines = [case_table(case, doc[key], paper.get(key))]
            lines += [f"  {v}" for v in verdicts(doc[key])]
            blocks.append("\n".join(lines))
    return "\n\n".join(blocks) + "\n"
