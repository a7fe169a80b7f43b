"""Benchmark: ``uam-sitl reproduce --plant quad``: controller + plant in-process, the six runs.

The six quad runs (ISMC, SMC, PID x cases 1 and 2; 6 x 50 = 300 sim s) of the reproduction, timed
after a warm-up that is reported apart: numba compilation and caches, then each timed run flown once in
full, because a kernel's cached code loads on its first call and some are first called late in a
flight (the first 50 s flight in a process cost up to ~20 % more per step than the next ones here; a
campaign's workers pay that once). ``reproduce.first_flight_step_cpu_us`` is that first flight's cost. Figures: ``reproduce.wall_s``
(target <= 6 s), ``reproduce.realtime_ratio`` (sim s per wall s, target >= 50), the per-step cost
and the CPU time (on a shared machine the wall time also counts other processes). The split of a
step: ``reproduce.plant_step_cpu_us`` is the plant's step through ``Plant.step`` alone (the run's
commands replayed, its Python wrapper included) and ``reproduce.controller_step_cpu_us`` the rest
of a step; the loop makes its ordinary steps in one compiled call without that wrapper
(``uam_sitl.paper.compiled_loop``), so the rest is smaller than the controllers' own cost. ``python -m benchmarks.bench_reproduce`` prints them.
"""

from __future__ import annotations

import dataclasses
import time

from uam_sitl.paper import inprocess

RUNS = [(ctrl, case) for case in (1, 2) for ctrl in ("ismc", "smc", "pid")]
QUICK_RUNS = [("ismc", 1), ("ismc", 2)]  # one run of each case (the disturbance costs ~25 % more per step)


def _plant_share(spec) -> float:
    """Seconds of one spec's plant steps alone (same commands replayed), to split the cost."""
    res = inprocess.run_quad(dataclasses.replace(spec, duration_us=5_000_000))
    plant = inprocess.make_plant(spec)
    t0 = time.process_time()
    for m, tau in zip(res.motor, res.torque):
        plant.step(m, tau)
    return (time.process_time() - t0) / len(res.motor)


def run(quick: bool = False) -> dict:
    """Figures (see the module docstring); ``quick`` times ISMC in cases 1 and 2 and scales to six."""
    t0 = time.perf_counter()
    inprocess.run_quad(dataclasses.replace(inprocess.quad_spec("ismc", 1), duration_us=200_000))
    runs = QUICK_RUNS if quick else RUNS
    first_cpu = first_steps = 0
    for ctrl, case in runs:  # each run's kernels loaded, its first-call costs paid
        c0 = time.process_time()
        res = inprocess.run_quad(inprocess.quad_spec(ctrl, case))
        first_cpu += time.process_time() - c0
        first_steps += len(res.t_us)
    warmup = time.perf_counter() - t0
    wall = cpu = 0.0
    sim_s = 0.0
    steps = 0
    diverged = 0
    for ctrl, case in runs:
        spec = inprocess.quad_spec(ctrl, case)
        w0, c0 = time.perf_counter(), time.process_time()
        res = inprocess.run_quad(spec)
        wall += time.perf_counter() - w0
        cpu += time.process_time() - c0
        sim_s += len(res.t_us) * spec.step_us * 1e-6
        steps += len(res.t_us)
        diverged += int(res.diverged)
    scale = len(RUNS) / len(runs)
    plant_us = _plant_share(inprocess.quad_spec("ismc", 1)) * 1e6
    step_us = cpu / steps * 1e6
    return {
        "reproduce.wall_s": wall * scale,
        "reproduce.cpu_s": {"value": cpu * scale, "unit": "s", "target": "<= 6"},
        "reproduce.realtime_ratio": sim_s / wall,
        "reproduce.cpu_realtime_ratio": {"value": sim_s / cpu, "unit": "x", "target": ">= 50"},
        "reproduce.step_cpu_us": {"value": step_us, "unit": "us", "target": "<= 200"},
        "reproduce.plant_step_cpu_us": {"value": plant_us, "unit": "us"},
        "reproduce.controller_step_cpu_us": {"value": step_us - plant_us, "unit": "us"},
        "reproduce.warmup_s": {"value": warmup, "unit": "s"},
        "reproduce.first_flight_step_cpu_us": {"value": first_cpu / first_steps * 1e6, "unit": "us"},
        "reproduce.diverged_runs": {"value": diverged, "unit": "", "target": "<= 0"},
        "reproduce.note": ("quick: ISMC in cases 1 and 2 timed, scaled to six" if quick else "six runs timed"),
    }


def main() -> int:
    res = run()
    for k, v in res.items():
        if isinstance(v, dict):
            print(f"{k:36s} {v['value']:10.3f} {v.get('unit', ''):3s} {v.get('target', '')}")
        elif isinstance(v, float):
            print(f"{k:36s} {v:10.3f}")
        else:
            print(f"{k:36s} {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
