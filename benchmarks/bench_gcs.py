"""Ground-station benchmark (issue 5, "Speed"): the paper's flight through every process.

Figures (targets in ``benchmarks.common.TARGETS``):

- ``flight_wall_s``: wall time of one 50 s flight at ``--speed max`` through all processes, from the
  arm command to MISSION_CURRENT COMPLETE (``run.json`` -> ``flight_wall_s``; target <= 2.5 s, i.e.
  >= 20x real time) and ``flight_realtime_ratio`` = 50 s / that;
- ``paper_one_wall_s``: the whole ``uam-gcs paper --spawn --case 1 --controller ismc`` command,
  start-up and shutdown included (target <= 5 s), and its parts: ``paper_one_startup_s`` (to the
  stack ready), ``paper_one_setup_s`` (to the arming), the flight (``flight_wall_s``),
  ``paper_one_land_s`` (to the disarm), ``paper_one_figures_after_table_s`` (figures still being
  drawn once the table is printed) and ``paper_one_rest_s`` (the wall time outside the four timed
  phases: imports before the stack, series, outputs, exit);
- ``paper_six_wall_s``: ``uam-gcs paper --spawn`` (its defaults: every case and every law; target <= 40 s),
  not run with ``quick``;
- ``gcs_cpu_s``: CPU seconds the ground station itself used for the one-flight command
  (``paper_one_cpu_s.gcs_workers``: those of its figure-drawing worker processes);
- ``peak_rss_mb.<process>``: peak resident memory (VmHWM) of each spawned process, read just before
  its stack stops, and of the ground station itself (target <= 200 MB each).

    python -m benchmarks.bench_gcs [--quick]
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SEQUENCE_S = 50.0
TIMEOUT_S = 900.0


def _paper(out: Path, *args: str) -> tuple[float, dict]:
    """Run ``uam-gcs paper --spawn ARGS --out OUT``; (wall seconds, run.json)."""
    cmd = [sys.executable, "-m", "uam_sitl.orchestration.gcs", "paper", "--spawn", "--no-progress", "--out", str(out), *args]
    t = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT_S,
                         env=dict(os.environ, PYTHONUNBUFFERED="1"))
    wall = time.perf_counter() - t
    if res.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd[2:])} failed ({res.returncode}):\n{res.stderr[-3000:]}")
    return wall, json.loads((out / "run.json").read_text())


def _rss(info: dict) -> dict:
    out: dict = {}
    for flight in info["flights"].values():
        for name, mb in (flight.get("peak_rss_mb") or {}).items():
            kind = name.rsplit("-", 1)[0]
            if mb is not None:
                out[kind] = max(out.get(kind, 0.0), mb)
    if info.get("gcs_peak_rss_mb") is not None:
        out["gcs"] = info["gcs_peak_rss_mb"]
    return out


def run(quick: bool = False) -> dict:
    with tempfile.TemporaryDirectory(prefix="bench_gcs_") as tmp:
        one_wall, one = _paper(Path(tmp) / "one", "--case", "1", "--controller", "ismc")
        flight = one["flights"]["case1_ismc"]
        rss = _rss(one)
        cpu = {name.rsplit("-", 1)[0]: s for name, s in (flight.get("cpu_s") or {}).items()}
        cpu["gcs"] = one.get("gcs_cpu_s")
        if one.get("gcs_workers_cpu_s") is not None:  # the figures drawn by its worker processes
            cpu["gcs_workers"] = one["gcs_workers_cpu_s"]
        total_cpu = sum(v for v in cpu.values() if v is not None)
        result = {
            "flight_wall_s": flight["flight_wall_s"],
            "flight_realtime_ratio": SEQUENCE_S / flight["flight_wall_s"],
            "paper_one_wall_s": one_wall,
            "paper_one_startup_s": flight.get("startup_wall_s"),
            "paper_one_setup_s": flight.get("setup_wall_s"),
            "paper_one_land_s": flight.get("land_wall_s"),
            "paper_one_figures_after_table_s": one.get("figures_wait_s"),
            "paper_one_rest_s": one_wall - sum(flight.get(k) or 0.0 for k in (
                "startup_wall_s", "setup_wall_s", "flight_wall_s", "land_wall_s")),
            "gcs_cpu_s": one.get("gcs_cpu_s"),
            # CPU of every process of the one-flight command (start-up, flight, landing, outputs) and
            # the cores it kept busy on average: what the wall-time figures above are made of
            "paper_one_cpu_s": cpu,
            "paper_one_cpu_total_s": total_cpu,
            "paper_one_cores_busy": total_cpu / one_wall,
        }
        if quick:
            result["paper_six"] = "not run (--quick)"
        else:
            six_wall, six = _paper(Path(tmp) / "six")
            result["paper_six_wall_s"] = six_wall
            for k, v in _rss(six).items():
                rss[k] = max(rss.get(k, 0.0), v)
        result["peak_rss_mb"] = rss
        result["peak_rss_mb_max"] = max(rss.values()) if rss else None
        parts = ("paper_one_startup_s", "paper_one_setup_s", "paper_one_land_s", "paper_one_figures_after_table_s",
                 "paper_one_rest_s")
        result["targets"] = {**{k: "" for k in parts}, "gcs_cpu_s": "", "peak_rss_mb_max": "<= 200",
                             "paper_one_cpu_total_s": "", "paper_one_cores_busy": "",
                             **{f"paper_one_cpu_s.{k}": "" for k in cpu},
                             **{f"peak_rss_mb.{k}": "<= 200" for k in rss}}
        result["units"] = {**{k: "s" for k in parts}, "gcs_cpu_s": "s", "peak_rss_mb_max": "MB",
                           "paper_one_cpu_total_s": "s", "paper_one_cores_busy": "cores",
                           **{f"paper_one_cpu_s.{k}": "s" for k in cpu},
                           **{f"peak_rss_mb.{k}": "MB" for k in rss}}
        return result


if __name__ == "__main__":
    res = run(quick="--quick" in sys.argv[1:])
    print(json.dumps(res, indent=2, default=str))
