"""``--sitl K``: some of a campaign's flights flown again through the real processes, compared.

For the first K samples, with every controller (first sweep value), ``uam-gcs paper --spawn`` flies
the paper's sequence on a fresh stack (the launcher's plant, autopilot and arm controller as
processes; as many at once as ``os.cpu_count() // 2`` allows) and its ``indices.json`` is compared
with the same flight in process over the full sequence: every common index must agree within
``REL_TOL`` of the in-process value or the absolute floor of its unit (1 mm, 1 mrad; the index's
resolution otherwise). Written to ``DIR/sitl.json`` and returned.

The ground station passes the stack a case (1: no disturbance, 2: the paper's), not the plant options
of a sample, so only flights on the nominal plant, without a sweep and with the default control
configuration are flown; the others are listed with the reason.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from uam_sitl.paper.campaign import runner, sampling, storage
from uam_sitl.scenario import indices, sequence as scenario_seq
from uam_sitl.scenario.tables import CASE_KEYS

REL_TOL = 0.10
ABS_FLOOR = {"m": 1e-3, "rad": 1e-3}
RUN_TIMEOUT_S = 600.0


def agreement(flown: dict, ref: dict) -> dict:
    """{index: (flown, in-process)} of the common indices that differ by more than the tolerance."""
    bad = {}
    for name in sorted(set(flown) & set(ref), key=list(indices.ALL_INDEX_NAMES).index):
        a, b = float(flown[name]), float(ref[name])
        floor = ABS_FLOOR.get(indices.UNITS.get(name, ""), indices.RESOLUTION.get(name, 0.0))
        if not (math.isfinite(a) and math.isfinite(b)) or abs(a - b) > max(REL_TOL * abs(b), floor):
            bad[name] = (a, b)
    return bad


def largest_deviation(flown: dict, ref: dict) -> float:
    """The largest |flown - in-process| / |in-process| over the common indices above their floor."""
    devs = [abs(float(flown[n]) - float(ref[n])) / abs(float(ref[n])) for n in set(flown) & set(ref)
            if abs(float(ref[n])) > ABS_FLOOR.get(indices.UNITS.get(n, ""), indices.RESOLUTION.get(n, 0.0))]
    return max(devs, default=0.0)


def why_not_flown(job: runner.Job, control_default) -> str:
    if not sampling.is_nominal(job.sample):
        return "the stack cannot be given this sample's plant options (uam-gcs paper --spawn takes a case)"
    if job.sweep_param:
        return "a swept parameter (uam-gcs paper flies the default configuration)"
    if job.control_base != control_default:
        return "a [control] other than the default (uam-gcs paper flies the default configuration)"
    return ""


def _fly_stack(job: runner.Job, folder: Path) -> dict:
    case = 2 if job.sample.disturbance == "paper" else 1
    cmd = [sys.executable, "-m", "uam_sitl.orchestration.gcs", "paper", "--spawn", "--case", str(case),
           "--controller", job.controller, "--out", str(folder), "--no-progress"]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=RUN_TIMEOUT_S,
                              env=dict(os.environ, PYTHONUNBUFFERED="1"))
    except subprocess.TimeoutExpired:
        return {"error": f"uam-gcs did not finish within {RUN_TIMEOUT_S:.0f} s"}
    if proc.returncode != 0:
        return {"error": f"uam-gcs exit {proc.returncode}: {proc.stderr.strip().splitlines()[-1:]}"}
    return json.loads((folder / "indices.json").read_text())[CASE_KEYS[case]][job.controller]


def compare(cfg, k: int) -> dict:
    """Fly the first ``k`` samples per controller through the processes and compare (module
    docstring); the report is also written to ``cfg.out/sitl.json``."""
    from uam_sitl.control.config import ControlConfig

    samples = sampling.draw_samples(k, cfg.seed, cfg.uncertainty, cfg.scenario)
    jobs = [j for j in runner.make_jobs(samples, cfg.controllers, cfg.sweep, cfg.plant_base, cfg.control_base,
                                        scenario_seq.DURATION_US) if j.sweep_index == 0]
    report, flyable = {}, []
    for job in jobs:
        reason = why_not_flown(job, ControlConfig())
        if reason:
            report[job.key] = {"flown": False, "reason": reason}
        else:
            flyable.append(job)

    def one(job):
        flown = _fly_stack(job, cfg.out / "sitl" / job.key)
        if "error" in flown:
            return job.key, {"flown": False, "reason": flown["error"]}
        row = runner.fly(job)  # the same flight in process, full sequence
        ref = {n: row[n] for n in indices.ALL_INDEX_NAMES if math.isfinite(row[n])}
        bad = agreement(flown, ref)
        return job.key, {"flown": True, "agree": not bad, "disagree": {n: list(v) for n, v in bad.items()},
                         "compared": len(set(flown) & set(ref)), "largest_rel_deviation": largest_deviation(flown, ref)}

    with ThreadPoolExecutor(max_workers=max(1, (os.cpu_count() or 2) // 2)) as pool:
        for key, result in pool.map(one, flyable):
            report[key] = result
    flown = [r for r in report.values() if r["flown"]]
    doc = {"flights": report, "flown": len(flown), "agree": sum(1 for r in flown if r["agree"]),
           "rel_tol": REL_TOL, "abs_floor": ABS_FLOOR}
    storage.atomic_write(cfg.out / "sitl.json", lambda p: p.write_text(json.dumps(doc, indent=2) + "\n"))
    print(f"  --sitl: {doc['flown']} flown through the processes, {doc['agree']} agree with the in-process "
          f"flight; {len(report) - len(flown)} not flown" + "".join(
              f"\n    {key}: {r['reason']}" for key, r in report.items() if not r["flown"]))
    for key, r in report.items():
        if r.get("flown") and not r["agree"]:
            print(f"    {key} disagrees: {r['disagree']}")
    return doc
