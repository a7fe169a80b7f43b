"""``python -m benchmarks``: every benchmark of the project, one table, one JSON file.

    python -m benchmarks [--quick] [--only plant,system,...] [--repeats N] [--instances 1,2,4]
                         [--out runs/benchmarks.json]

Runs, in this order (each module's ``run() -> dict``, called several times; each figure is the median):

=========  ==============================  ===================================================
group      module                          what
=========  ==============================  ===================================================
plant      benchmarks.bench_plant          the plant alone (full model, paper inputs replayed)
sim        benchmarks.bench_sim            the plant process (uam-sim) in lockstep, scripted autopilot
reproduce  benchmarks.bench_reproduce      controller + plant in-process, the six quad runs
autopilot  benchmarks.bench_autopilot      COMMAND_LONG -> COMMAND_ACK round trip, control step
gcs        benchmarks.bench_gcs            one 50 s flight through all processes, paper command,
                                           peak memory of each process
system     benchmarks.bench_system         wall time per sim second for --instances 1, 2, 4;
                                           Zenoh state -> torque round trip; peak memory
campaign   benchmarks.bench_campaign       uam-sitl campaign throughput: in-process flights on a
                                           LocalCluster (flights per second per core)
peer       benchmarks.bench_peer           RotorPy 50 s quadrotor flight (sim s per wall s)
=========  ==============================  ===================================================

After them, the ``vs_peer.*`` rows (``benchmarks.common.PEER_RATIOS``): each speed figure over the
peer's, measured in the same run, beside the issue's target (>= 6x for a flight through the
processes, <= 0.3x RotorPy's 50 s wall for the one-flight command, >= 50x in-process and per core
in a campaign).

A benchmark that is missing or fails is a row marked "not run" with the reason; nothing is made up.
Exit status 0 when every benchmark ran (targets missed are reported, not an error), 1 otherwise.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import json
import platform
import sys
import time
import traceback
from datetime import datetime, timezone
from pathlib import Path

from benchmarks.common import Figure, collect, format_table, peer_ratios

# (group, module, what, repetitions normal, repetitions --quick)
BENCHES = [
    ("plant", "benchmarks.bench_plant", "plant alone, full model, 50 sim s replayed", 5, 3),
    ("sim", "benchmarks.bench_sim", "the plant process in lockstep with a scripted autopilot", 3, 1),
    ("reproduce", "benchmarks.bench_reproduce", "controller + plant in-process, six quad runs", 3, 1),
    ("autopilot", "benchmarks.bench_autopilot", "command round trip, one control step", 3, 1),
    ("mavproxy", "benchmarks.bench_mavproxy", "MAVProxy param list after connect (MAVLink FTP), transfer alone", 3, 1),
    ("gcs", "benchmarks.bench_gcs", "one flight through all processes, paper command, memory", 3, 1),
    ("system", "benchmarks.bench_system", "--instances 1/2/4, Zenoh round trip, memory", 3, 1),
    ("campaign", "benchmarks.bench_campaign", "campaign throughput on a LocalCluster, in-process flights", 3, 1),
    ("peer", "benchmarks.bench_peer", "RotorPy 50 s quadrotor flight (peer)", 3, 1),
]
DEFAULT_OUT = "runs/benchmarks.json"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m benchmarks",
                                description="run every benchmark of the project: one table, one JSON file")
    p.add_argument("--quick", action="store_true", help="fewer repetitions (and quick variants)")
    p.add_argument("--repeats", type=int, default=None, help="repetitions of every benchmark")
    p.add_argument("--only", default=None,
                   help="comma-separated groups to run: " + ",".join(b[0] for b in BENCHES))
    p.add_argument("--instances", default="1,2,4",
                   help="vehicle counts of the system scaling benchmark (default 1,2,4)")
    p.add_argument("--out", default=DEFAULT_OUT, help=f"JSON output (default {DEFAULT_OUT})")
    return p


def _instances(text: str) -> tuple[int, ...]:
    try:
        counts = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"--instances: comma-separated integers, got {text!r}") from None
    if not counts or any(not 1 <= n <= 254 for n in counts):
        raise argparse.ArgumentTypeError(f"--instances: counts must be 1..254, got {text!r}")
    return counts


def _call_run(fn, quick: bool, **options) -> dict:
    """``fn()``, passing ``quick=`` and the ``options`` its signature accepts."""
    try:
        params = inspect.signature(fn).parameters
    except (TypeError, ValueError):
        params = {}
    kwargs = {k: v for k, v in dict(options, quick=quick).items() if k in params}
    res = fn(**kwargs)
    if not isinstance(res, dict):
        raise TypeError(f"run() returned {type(res).__name__}, expected dict")
    return res


def run_group(group: str, module: str, repeats: int, quick: bool, log=print, **options) -> tuple[list[Figure], dict, str]:
    """Run one benchmark module ``repeats`` times: (figures, notes, error or "")."""
    try:
        mod = importlib.import_module(module)
    except ImportError as exc:
        return [], {}, f"not run: {module} not importable ({exc})"
    results, error = [], ""
    for i in range(repeats):
        t0 = time.perf_counter()
        try:
            results.append(_call_run(mod.run, quick, **options))
        except Exception as exc:  # noqa: BLE001 - a failing benchmark is a row, not the end of the run
            name = type(exc).__name__
            error = f"not run: {exc}" if name == "PeerUnavailable" else f"failed: {name}: {exc}"
            log(f"  [{group}] repetition {i + 1} {error}")
            if name != "PeerUnavailable":
                traceback.print_exc(file=sys.stderr)
            break
        log(f"  [{group}] repetition {i + 1}/{repeats} done in {time.perf_counter() - t0:.1f} s")
    figures, notes = collect(group, results)
    return figures, notes, error


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        instances = _instances(args.instances)
    except argparse.ArgumentTypeError as exc:
        parser.error(str(exc))
    only = set(args.only.split(",")) if args.only else None
    unknown = (only or set()) - {b[0] for b in BENCHES}
    if unknown:
        print(f"--only: unknown group(s) {', '.join(sorted(unknown))}", file=sys.stderr)
        return 2
    rows: list[dict] = []
    notes_all: dict[str, dict] = {}
    all_ran = True
    started = time.perf_counter()
    for group, module, what, reps, reps_quick in BENCHES:
        if only and group not in only:
            continue
        repeats = args.repeats or (reps_quick if args.quick else reps)
        print(f"[{group}] {what} ({module}, {repeats}x)", flush=True)
        options = {"instances": instances} if group == "system" else {}
        figures, notes, error = run_group(group, module, repeats, args.quick, **options)
        notes_all[group] = notes
        for fig in figures:
            d = fig.as_dict()
            if error and not d["note"]:
                d["note"] = f"partial: {error}"
            rows.append(d)
        if error:
            all_ran = False
            if not figures:
                rows.append(Figure(f"{group}", note=error).as_dict())
            if group == "peer":
                print(f"  [peer] {error}", flush=True)
    rows += [fig.as_dict() for fig in peer_ratios(rows)]
    print()
    print(format_table(rows))
    comparison = _comparison(rows)
    if comparison:
        print()
        for line in comparison:
            print(line)
    report = {
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "host": {"python": platform.python_version(), "machine": platform.machine(),
                 "system": platform.system(), "cpus": _cpus()},
        "quick": args.quick,
        "wall_s": time.perf_counter() - started,
        "figures": rows,
        "notes": notes_all,
        "comparison": comparison,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2, default=str) + "\n")
    print(f"\nwritten {out}")
    return 0 if all_ran else 1


def _comparison(rows: list[dict]) -> list[str]:
    """The peer's sim seconds per wall second beside ours (same run, same machine)."""
    by = {r["name"]: r["value"] for r in rows if r.get("value") is not None}
    peer = by.get("peer.sim_per_wall")
    ours = [(k, v) for k, v in by.items()
            if k in ("system.realtime_ratio_1", "gcs.flight_realtime_ratio", "reproduce.realtime_ratio",
                     "sim.realtime_ratio", "plant.realtime_ratio", "campaign.sim_per_wall_per_core")]
    if peer is None:
        return []
    lines = [f"peer RotorPy 50 s quadrotor flight: {peer:.3g} sim s / wall s"]
    for k, v in ours:
        lines.append(f"ours {k}: {v:.3g} sim s / wall s ({v / peer:.3g}x the peer)")
    return lines


def _cpus() -> int:
    import os
    return os.cpu_count() or 0


if __name__ == "__main__":
    sys.exit(main())
