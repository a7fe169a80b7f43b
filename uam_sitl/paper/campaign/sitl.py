"""``--sitl K``: some of a campaign's flights flown again through the real processes, compared.

For the first K samples, with every controller (first sweep value), a fresh stack of the launcher
(``uam_sitl.orchestration.launcher.Stack``: plant, autopilot and arm controller as processes, on a
free port block, lockstep at full speed) with the sample's plant options flies the paper's sequence
for the ground station's flight (``ground_station.paper.fly_paper``, MAVLink), as many stacks at
once as ``os.cpu_count() // 2`` allows. Its indices are compared with the same flight in process over
the full sequence: every common index must agree within ``REL_TOL`` of the in-process value or the
absolute floor of its unit (1 mm, 1 mrad; the index's resolution otherwise). Both fly without sensor
noise: the two noise generators draw differently, and the comparison is of the loops, not of the
noise. Written to ``DIR/sitl.json`` and returned.

A flight the stack cannot be given is listed with the reason: a sample whose plant needs the
uncertainty options where the launcher has none, a sweep or a ``[control]`` other than the default
(the stack flies its default configuration).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from uam_sitl.paper.campaign import runner, sampling, storage
from uam_sitl.scenario import indices, sequence as scenario_seq

REL_TOL = 0.10
ABS_FLOOR = {"m": 1e-3, "rad": 1e-3}
READY_TIMEOUT_S = 120.0  # wall s for a stack to come up on a loaded machine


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


def _stack_supports_plant_args() -> bool:
    from uam_sitl.orchestration.launcher import StackOptions

    return "plant_args" in {f.name for f in dataclasses.fields(StackOptions)}


def why_not_flown(job: runner.Job, control_default) -> str:
    if not sampling.is_nominal(job.sample) and not _stack_supports_plant_args():
        return "the launcher's stacks take no plant uncertainty options (uam_sitl.plant.uncertainty)"
    if job.sweep_param:
        return "a swept parameter (the stack flies the default control configuration)"
    if job.control_base != control_default:
        return "a [control] other than the default (the stack flies the default control configuration)"
    return ""


def stack_options(job: runner.Job, run_dir: Path):
    """The launcher's options of a job's stack: its controller and its sample's plant."""
    from uam_sitl.orchestration.launcher import StackOptions
    from uam_sitl.orchestration.ports import free_port_offset

    offset, zenoh_port = free_port_offset(1)
    kw = {}
    if not sampling.is_nominal(job.sample):
        from uam_sitl.plant.uncertainty import plant_flags

        plant = sampling.plant_config_for(job.sample, job.plant_base)
        kw["plant_args"] = tuple(plant_flags({"disturbance": plant.disturbance, "bias": plant.bias,
                                              "uncertainty": plant.uncertainty}))
    return StackOptions(instances=1, controller=job.controller, disturbance=job.sample.disturbance
                        if job.sample.disturbance in ("none", "paper") else "none", speed="max",
                        run_dir=str(run_dir), port_offset=offset, zenoh_port=zenoh_port, log_level="WARNING", **kw)


def fly_stack(job: runner.Job, run_dir: Path) -> dict:
    """The indices of ``job`` flown through a fresh stack (module docstring), or {"error": why}."""
    from ground_station.config import GcsConfig
    from ground_station.link import VehicleLink
    from ground_station.paper import fly_paper
    from ground_station.report import flight_indices
    from uam_sitl.orchestration.gcs import LaunchedStack
    from uam_sitl.orchestration.launcher import Stack

    cfg = GcsConfig()
    case = 2 if job.sample.disturbance == "paper" else 1
    try:
        with Stack(stack_options(job, run_dir)) as stack:
            stack.wait_ready(READY_TIMEOUT_S)
            ep = stack.endpoints(0)
            with VehicleLink(ep.host, ep.gcs_port, ep.sysid, cfg) as link:
                flight = fly_paper(link, case, job.controller, cfg, watchdog=LaunchedStack(stack).check_alive)
        return flight_indices(flight.series())
    except Exception as exc:  # noqa: BLE001 - a stack that fails is a reported flight, not a crash
        return {"error": f"{type(exc).__name__}: {' '.join(str(exc).split())[:300]}"}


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
        flown = fly_stack(job, cfg.out / "sitl" / job.key)
        if "error" in flown:
            return job.key, {"flown": False, "reason": flown["error"]}
        row = runner.fly(job, noise=False)  # the same flight in process, full sequence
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
