"""``uam-sitl campaign``: a Monte Carlo campaign of paired in-process flights on Dask.

    uam-sitl campaign [--scenario NAME | --config FILE] [--samples N] [--seed S]
                      [--controllers ismc,smc,pid,pid-matched] [--uncertainty 0.2]
                      [--sweep ISMC_K2=0.3,1,3] [--scheduler tcp://HOST:PORT] [--workers W]
                      [--sitl K] [--noise] [--duration S] [--out DIR] [--no-progress]

Draws N plant samples (``sampling``), flies each with every controller and sweep value (paired: the
same plant for each), and writes to ``--out`` (default ``runs/campaign-<UTC time>/``)
``results.parquet``, ``summary.json`` and ``plots/`` (docs/CONTROL.md, "Campaigns"). Without
``--scheduler`` the flights run on a ``distributed.LocalCluster`` of ``--workers`` processes (default
one per core); with it, on the workers of that scheduler (they must import this package: the same
install or PYTHONPATH). ``--config FILE``: a TOML file whose ``[sim]`` is the nominal plant the samples
vary, ``[control]`` the controllers' configuration, and ``[campaign]`` may set ``scenario``,
``samples``, ``seed``, ``uncertainty``, ``controllers`` (a list), ``sweep`` ("NAME=v1,v2") and
``duration_s`` (flags given override it). A rerun with the same ``--out`` resumes. Bad input: one
line naming the flag, exit 2, nothing written.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import sys
import time
import uuid
from datetime import datetime, timezone
from pathlib import Path

import pyarrow as pa

from uam_sitl.control import registry
from uam_sitl.paper.campaign import runner, sampling, stats, storage
from uam_sitl.scenario import sequence as scenario_seq

DEFAULTS = {"scenario": sampling.DEFAULT_SCENARIO, "samples": 20, "seed": 0, "uncertainty": 0.2,
            "controllers": ("ismc", "smc", "pid", "pid-matched"), "sweep": None,
            "duration_s": scenario_seq.DURATION_US * 1e-6}
CONNECT_TIMEOUT_S = 10.0


class UsageError(ValueError):
    """Bad input; the message starts with the flag it concerns."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    which = p.add_mutually_exclusive_group()
    which.add_argument("--scenario", default=None,
                       help=f"what the plants get beside the mismatch: {', '.join(sampling.SCENARIOS)} "
                            f"(default {sampling.DEFAULT_SCENARIO})")
    which.add_argument("--config", default=None, help="TOML file: [sim] nominal plant, [control], [campaign]")
    p.add_argument("--samples", type=int, default=None, help="plant samples N (default 20)")
    p.add_argument("--seed", type=int, default=None, help="seed of the sample generator (default 0)")
    p.add_argument("--controllers", default=None,
                   help="comma-separated controllers of the registry (default ismc,smc,pid,pid-matched)")
    p.add_argument("--uncertainty", type=float, default=None,
                   help="each parameter factor within 1 +- U (default 0.2)")
    p.add_argument("--sweep", default=None, metavar="NAME=v1,v2,...",
                   help="fly every sample at each value of a control parameter (uam-sitl controllers)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT", help="an existing Dask scheduler")
    p.add_argument("--workers", type=int, default=None, help="local worker processes (default: one per core)")
    p.add_argument("--sitl", type=int, default=0, metavar="K",
                   help="also fly K samples per controller through the real processes and compare")
    p.add_argument("--noise", action="store_true",
                   help="seeded sensor noise (each sample's seed) on the odometry the autopilot receives")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="length of the flown sequence (s; default the paper's 50 s)")
    p.add_argument("--out", default=None, help="output folder (default runs/campaign-<time>/); a rerun resumes")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


@dataclasses.dataclass(frozen=True)
class Settings:
    scenario: str
    samples: int
    seed: int
    uncertainty: float
    controllers: tuple
    sweep: runner.Sweep
    duration_us: int
    noise: bool
    plant_base: object
    control_base: object
    out: Path

    def manifest(self) -> dict:
        doc = {"scenario": self.scenario, "samples": self.samples, "seed": self.seed,
               "uncertainty": self.uncertainty, "controllers": list(self.controllers),
               "sweep": {"param": self.sweep.param, "values": list(self.sweep.values)},
               "duration_us": self.duration_us, "noise": self.noise, "plant": dataclasses.asdict(self.plant_base),
               "control": dataclasses.asdict(self.control_base)}
        return json.loads(json.dumps(doc))  # as it reads back from campaign.json


def settings_from_args(args) -> Settings:
    """Every check of the input (UsageError naming the flag); reads --config, writes nothing."""
    from uam_sitl.contracts.config import ConfigError, load_config, read_toml
    from uam_sitl.control.config import ControlConfig
    from uam_sitl.plant.plant import PlantConfig

    file_opts: dict = {}
    plant_base, control_base = PlantConfig(), ControlConfig()
    if args.config is not None:
        try:
            file_opts = dict(read_toml(args.config).get("campaign", {}))
            plant_base = load_config(args.config, PlantConfig, "sim")
            control_base = load_config(args.config, ControlConfig, "control")
        except ConfigError as exc:
            raise UsageError(f"--config: {exc}") from None
        unknown = set(file_opts) - set(DEFAULTS)
        if unknown:
            raise UsageError(f"--config: [campaign] has unknown key(s) {', '.join(sorted(unknown))}")

    def opt(name: str, flag_value):
        return flag_value if flag_value is not None else file_opts.get(name, DEFAULTS[name])

    scenario = opt("scenario", args.scenario)
    if scenario not in sampling.SCENARIOS:
        raise UsageError(f"--scenario: unknown scenario {scenario!r} ({', '.join(sampling.SCENARIOS)})")
    samples = opt("samples", args.samples)
    if not isinstance(samples, int) or samples < 1:
        raise UsageError(f"--samples: must be an integer >= 1, got {samples!r}")
    seed = opt("seed", args.seed)
    if not isinstance(seed, int) or seed < 0:
        raise UsageError(f"--seed: must be an integer >= 0, got {seed!r}")
    uncertainty = float(opt("uncertainty", args.uncertainty))
    if not (math.isfinite(uncertainty) and 0.0 <= uncertainty < 1.0):
        raise UsageError(f"--uncertainty: must be in [0, 1), got {uncertainty!r}")
    ctrls = opt("controllers", args.controllers)
    ctrls = tuple(c.strip() for c in (ctrls.split(",") if isinstance(ctrls, str) else ctrls) if c.strip())
    unknown = [c for c in ctrls if not registry.is_controller(c)]
    if not ctrls or unknown or len(set(ctrls)) != len(ctrls):
        what = f"unknown controller {unknown[0]!r}" if unknown else "need distinct controller names"
        raise UsageError(f"--controllers: {what} ({', '.join(registry.controller_names())})")
    ctrls = tuple(sorted(ctrls, key=registry.index_of))
    try:
        sweep = runner.parse_sweep(opt("sweep", args.sweep), control_base)
    except (ValueError, KeyError) as exc:
        raise UsageError(f"--sweep: {exc}") from None
    duration_s = float(opt("duration_s", args.duration))
    step_s = plant_base.step_us * 1e-6
    if not (math.isfinite(duration_s) and step_s <= duration_s <= scenario_seq.DURATION_US * 1e-6):
        raise UsageError(f"--duration: must be within [{step_s:g}, {scenario_seq.DURATION_US * 1e-6:g}] s, "
                         f"got {duration_s!r}")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers: must be >= 1, got {args.workers}")
    if args.workers is not None and args.scheduler is not None:
        raise UsageError("--workers: the workers of --scheduler are its own; give one or the other")
    if not 0 <= args.sitl <= samples:
        raise UsageError(f"--sitl: must be within [0, --samples = {samples}], got {args.sitl}")
    drawn = sampling.draw_samples(1, seed, uncertainty, scenario)[0]
    if not sampling.is_nominal(drawn) and not sampling.plant_options_available():
        flag = "--uncertainty" if uncertainty > 0 else "--scenario"
        raise UsageError(f"{flag}: this plant has no uncertainty options (uam_sitl.plant.uncertainty); "
                         "only --uncertainty 0 with --scenario nominal or paper can be flown")
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    out = Path(args.out) if args.out else Path("runs") / f"campaign-{stamp}"
    return Settings(scenario, samples, seed, uncertainty, ctrls, sweep, int(round(duration_s * 1e6)),
                    bool(args.noise), plant_base, control_base, out)


def connect(scheduler: str | None, workers: int | None):
    """(Client, LocalCluster or None); UsageError if ``scheduler`` cannot be reached."""
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            return Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S}s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise UsageError(f"--scheduler: cannot reach {scheduler} ({type(exc).__name__}: "
                             f"{' '.join(str(exc).split())[:200]})") from None
    cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                           dashboard_address=None, silence_logs=logging.ERROR)
    return Client(cluster), cluster


def _progress(total: int, done: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, initial=done, unit="sample", desc="campaign", disable=not enabled, file=sys.stderr)


def run_campaign(cfg: Settings, client, echo=print, progress: bool = True) -> dict:
    """Fly what is not stored yet, merge, and write summary.json and the plots; returns the summary."""
    store = storage.ResultStore(cfg.out)
    store.open(cfg.manifest())
    samples = sampling.draw_samples(cfg.samples, cfg.seed, cfg.uncertainty, cfg.scenario)
    jobs = runner.make_jobs(samples, cfg.controllers, cfg.sweep, cfg.plant_base, cfg.control_base, cfg.duration_us,
                            cfg.noise)
    done = store.done_keys()
    todo = [j for j in jobs if j.key not in done]
    left = {}
    for j in todo:
        left[j.sample.index] = left.get(j.sample.index, 0) + 1
    echo(f"uam-sitl campaign: {len(jobs)} flights ({cfg.samples} samples x {len(cfg.controllers)} controllers"
         f" x {len(cfg.sweep.points())} sweep values), {len(jobs) - len(todo)} already in {cfg.out}/")
    bar = _progress(cfg.samples, cfg.samples - len(left), progress)

    def on_done(job):
        left[job.sample.index] -= 1
        if left[job.sample.index] == 0:
            bar.update(1)

    t0 = time.perf_counter()
    try:
        runner.run_jobs(client, todo, store, on_done, prefix=f"campaign-{uuid.uuid4().hex[:8]}")
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    table = store.write_results()
    keys = {j.key for j in jobs}
    table_mine = table.filter(pa.array([k in keys for k in table.column("key").to_pylist()], type=pa.bool_()))
    doc = stats.summary(table_mine, cfg.samples, cfg.seed, cfg.controllers, cfg.sweep)
    doc["scenario"], doc["uncertainty"] = cfg.scenario, cfg.uncertainty
    summary_path = cfg.out / "summary.json"
    storage.atomic_write(summary_path, lambda p: p.write_text(json.dumps(doc, indent=2) + "\n"))
    rows = table_mine.to_pylist()
    names = list(doc["indices"][cfg.controllers[0]])
    traces = _traces(cfg, jobs) if cfg.scenario != "nominal" else None
    from uam_sitl.paper.campaign import plots

    plots.write_plots(cfg.out, rows, cfg.controllers, names, traces,
                      title=f"sample 0 of the campaign ({cfg.scenario}, seed {cfg.seed})")
    not_ok = [r for r in rows if r["status"] != "ok"]
    echo(f"  {len(todo)} flights in {wall:.1f} s wall; {len(not_ok)} not ok"
         + "".join(f"\n    {r['key']}: {r['status']} {r['reason']}" for r in not_ok[:10]))
    echo(stats.format_summary(doc))
    return doc


def _traces(cfg: Settings, jobs) -> dict:
    """Sample 0 at the first sweep value flown again with every controller, with the integral state."""
    from uam_sitl.paper.campaign import plots

    out = {}
    for job in jobs:
        if job.sample.index == 0 and job.sweep_index == 0:
            try:
                out[job.controller] = plots.fly_traced(runner.run_spec_for(job))
            except Exception as exc:  # noqa: BLE001 - the plot is left out, the campaign stands
                print(f"  trace of {job.key} failed: {type(exc).__name__}: {exc}")
    return out


def run(args) -> int:
    try:
        cfg = settings_from_args(args)
        storage.ResultStore(cfg.out).check(cfg.manifest())
    except (UsageError, storage.CorruptResults, storage.CampaignMismatch) as exc:
        flag = "" if isinstance(exc, UsageError) else "--out: "
        print(f"uam-sitl campaign: {flag}{exc}", file=sys.stderr)
        return 2
    try:
        client, cluster = connect(args.scheduler, args.workers)
    except UsageError as exc:
        print(f"uam-sitl campaign: {exc}", file=sys.stderr)
        return 2
    try:
        run_campaign(cfg, client, progress=not args.no_progress)
        if args.sitl:
            from uam_sitl.paper.campaign import sitl

            report = sitl.compare(cfg, args.sitl)
            if report["agree"] < report["flown"]:
                print("uam-sitl campaign: --sitl: a flight through the processes disagrees (sitl.json)")
                return 1
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return 0
