"""Benchmark: ``uam-sitl campaign`` throughput, in-process flights on a Dask LocalCluster.

A campaign of ``SAMPLES`` plant samples x ``CONTROLLERS`` (the full 50 s sequence each; ``quick``: 2
samples, 10 s) is flown on a ``LocalCluster`` of one worker process per core, after the cluster's
start-up and one warm-up flight per worker and controller, as long as the timed ones (numba caches,
and the cached kernels first called late in a flight: each law has its own), that are reported apart. The same flights are
also flown serially in this process, which gives the cost of one flight without Dask. Figures:
``campaign.flights_per_s`` and ``campaign.flights_per_s_per_core`` (the campaign's throughput),
``campaign.sim_per_wall`` (simulated seconds per wall second over the whole cluster) and
``campaign.sim_per_wall_per_core`` (the same per core, over the peer's in the runner's
``vs_peer.campaign_per_core``), ``campaign.serial_flight_s`` and ``campaign.dask_efficiency``
(per-core throughput on the cluster over the serial one: 1 = no overhead). The plants are nominal
under the paper's disturbance unless the plant has its uncertainty options (then mismatched under a
bias, the default campaign). ``python -m benchmarks.bench_campaign`` prints them.
"""

from __future__ import annotations

import logging
import os
import tempfile
import time
from pathlib import Path

from uam_sitl.control.config import ControlConfig
from uam_sitl.paper.campaign import runner, sampling, storage
from uam_sitl.plant.plant import PlantConfig

SAMPLES = 4
CONTROLLERS = ("ismc", "pid-matched")


def _jobs(samples: int, duration_us: int) -> list:
    scenario, u = ("bias", 0.2) if sampling.plant_options_available() else ("paper", 0.0)
    drawn = sampling.draw_samples(samples, 0, u, scenario)
    return runner.make_jobs(drawn, CONTROLLERS, runner.Sweep(), PlantConfig(), ControlConfig(), duration_us)


def _fly_all(jobs: list) -> None:
    for job in jobs:
        runner.fly(job)


def run(quick: bool = False) -> dict:
    from distributed import Client, LocalCluster

    samples, duration_us = (2, 10_000_000) if quick else (SAMPLES, 50_000_000)
    jobs = _jobs(samples, duration_us)
    cores = os.cpu_count() or 1
    t0 = time.perf_counter()
    cluster = LocalCluster(n_workers=cores, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=logging.ERROR)
    client = Client(cluster)
    try:
        warm = _jobs(1, duration_us)  # one flight of each controller
        client.run(_fly_all, warm)  # every worker loads every law's kernels once
        startup = time.perf_counter() - t0
        with tempfile.TemporaryDirectory() as tmp:
            store = storage.ResultStore(Path(tmp))
            store.open({"bench": True})
            t1 = time.perf_counter()
            runner.run_jobs(client, jobs, store)
            wall = time.perf_counter() - t1
            rows = store.merged().to_pylist()
    finally:
        client.close()
        cluster.close()
    ok = sum(1 for r in rows if r["status"] == "ok")
    sim_s = sum(r["sim_s"] for r in rows)
    _fly_all(warm)  # this process's kernels loaded too, as the workers' were
    t2 = time.perf_counter()
    for job in jobs[:2]:
        runner.fly(job)
    serial = (time.perf_counter() - t2) / 2
    per_core = len(jobs) / wall / cores
    return {
        "campaign.flights_per_s": {"value": len(jobs) / wall, "unit": "flights/s"},
        "campaign.flights_per_s_per_core": {"value": per_core, "unit": "flights/s"},
        "campaign.sim_per_wall": {"value": sim_s / wall, "unit": "sim s / wall s"},
        "campaign.sim_per_wall_per_core": {"value": sim_s / wall / cores, "unit": "sim s / wall s"},
        "campaign.serial_flight_s": {"value": serial, "unit": "s"},
        "campaign.dask_efficiency": {"value": per_core * serial, "unit": "x", "target": ">= 0.5"},
        "campaign.cluster_startup_s": {"value": startup, "unit": "s"},
        "what": f"{len(jobs)} flights of {duration_us * 1e-6:.0f} s ({ok} ok) on {cores} worker processes",
    }


if __name__ == "__main__":
    print(run())
