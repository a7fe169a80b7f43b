"""The flights of a campaign and their distribution over a Dask cluster.

A *job* is one flight: (sample, controller, sweep value), keyed by :func:`job_key`. :func:`fly` is
the pure function a worker runs: it builds the sample's plant (``sampling.plant_config_for``) and
``RunSpec``, flies it in the in-process loop (``uam_sitl.paper.inprocess``) and returns one row of
the results table (``storage.COLUMNS``): the drawn parameters, every index
(``uam_sitl.scenario.indices.ALL_INDEX_NAMES``) and a status, ``ok`` | ``diverged`` | ``failed``, with
its reason. It never raises: a flight that fails is a row.

:func:`run_jobs` submits the jobs not yet stored to a ``distributed.Client`` and stores each row as
it finishes (``storage.ResultStore.write``), so a campaign killed at any point loses only the
flights in the air.
"""

from __future__ import annotations

import dataclasses
import math
import traceback
from dataclasses import dataclass
from typing import Callable, Iterable

from uam_sitl.control import registry
from uam_sitl.control.config import ControlConfig
from uam_sitl.paper.campaign import sampling
from uam_sitl.scenario import indices

NO_SWEEP = ("", float("nan"))  # (parameter, value) of a campaign without --sweep


@dataclass(frozen=True)
class Sweep:
    """``--sweep NAME=v1,v2,...``: a MAVLink control parameter of the registry and its values."""

    param: str = ""
    values: tuple = ()

    def points(self) -> tuple:
        """(index, parameter, value) of every point; one point without a sweep."""
        if not self.param:
            return ((0, *NO_SWEEP),)
        return tuple((i, self.param, float(v)) for i, v in enumerate(self.values))


def parse_sweep(text: str | None, base: ControlConfig) -> Sweep:
    """``NAME=v1,v2,...`` -> Sweep; ValueError naming what is wrong (an unknown parameter, a value
    out of its range, not a number, UAM_CTRL: --controllers chooses the controllers)."""
    if not text:
        return Sweep()
    name, sep, values = text.partition("=")
    name = name.strip()
    if not sep or not values.strip():
        raise ValueError(f"expected NAME=v1,v2,..., got {text!r}")
    if name == "UAM_CTRL":
        raise ValueError("UAM_CTRL is chosen by --controllers, not swept")
    try:
        registry.default_registry().param_spec(name)
    except KeyError:
        raise ValueError(f"unknown control parameter {name!r} (uam-sitl controllers lists them)") from None
    try:
        vals = tuple(float(v) for v in values.split(","))
    except ValueError:
        raise ValueError(f"{name}: values must be numbers, got {values!r}") from None
    if len(set(vals)) != len(vals):
        raise ValueError(f"{name}: a value is given twice")
    for v in vals:
        registry.config_with_params(base, {name: v})  # ValueError: out of range, not finite
    return Sweep(name, vals)


@dataclass(frozen=True)
class Job:
    """One flight of a campaign. plant_base / control_base: the campaign's ``[sim]`` / ``[control]``;
    duration_us: the sequence's length (the paper's 50 s unless shortened); noise: sensor noise on
    the odometry the autopilot receives, seeded by the sample's noise seed (``--noise``)."""

    sample: sampling.PlantSample
    controller: str
    controller_index: int
    sweep_index: int
    sweep_param: str
    sweep_value: float
    plant_base: object
    control_base: ControlConfig
    duration_us: int
    noise: bool = False

    @property
    def key(self) -> str:
        return job_key(self.sample.index, self.controller, self.sweep_index)


def job_key(sample: int, controller: str, sweep_index: int) -> str:
    """The results' key of a flight (also its part file's name)."""
    return f"s{sample:06d}_{controller}_w{sweep_index}"


def make_jobs(samples: Iterable[sampling.PlantSample], controllers: Iterable[str], sweep: Sweep, plant_base,
              control_base: ControlConfig, duration_us: int, noise: bool = False) -> list[Job]:
    """Every (sample, controller, sweep point), in that order."""
    controllers = tuple(controllers)
    return [Job(s, c, registry.index_of(c), i, p, v, plant_base, control_base, duration_us, noise)
            for s in samples for c in controllers for i, p, v in sweep.points()]


def control_config_for(job: Job) -> ControlConfig:
    cfg = dataclasses.replace(job.control_base, controller=job.controller)
    if job.sweep_param:
        cfg = registry.config_with_params(cfg, {job.sweep_param: job.sweep_value})
    return cfg


def run_spec_for(job: Job, noise: bool | None = None):
    """The ``RunSpec`` of a job: the quad with the sample's plant, and with sensor noise
    (``noise``, default the job's) the sample's noise seed."""
    noise = job.noise if noise is None else noise
    from uam_sitl.paper.inprocess import RunSpec

    plant = sampling.plant_config_for(job.sample, job.plant_base)
    kw = {}
    names = {f.name for f in dataclasses.fields(RunSpec)}
    if "plant_config" in names:
        kw["plant_config"] = plant
    if noise and "noise_seed" in names:
        kw["noise_seed"] = job.sample.noise_seed
    case = 2 if plant.disturbance == "paper" else 1
    return RunSpec(plant="quad", model=plant.model, params=plant.params, control=control_config_for(job),
                   case=case, step_us=plant.step_us, duration_us=job.duration_us, **kw)


def base_row(job: Job) -> dict:
    row = {"key": job.key, "controller": job.controller, "controller_index": job.controller_index,
           "sweep_index": job.sweep_index, "sweep_param": job.sweep_param, "sweep_value": job.sweep_value}
    row.update(job.sample.columns())
    row.update({name: math.nan for name in indices.ALL_INDEX_NAMES})
    row.update({"status": "failed", "reason": "", "sim_s": 0.0})
    return row


def fly(job: Job, noise: bool | None = None) -> dict:
    """Fly ``job`` in process and return its row (module docstring); never raises. ``noise``: False
    flies it with exact sensors whatever the job says (the comparison with the processes, ``sitl``)."""
    from uam_sitl.paper import inprocess
    from uam_sitl.paper.reproduce import command_series

    row = base_row(job)
    try:
        spec = run_spec_for(job, noise)
        res = inprocess.run(spec)
        row["sim_s"] = float(len(res.t_us) * spec.step_us * 1e-6)
        if res.diverged:
            row.update(status="diverged", reason=f"diverged at t = {row['sim_s']:.2f} s")
            return row
        ix = indices.compute_indices(res.series(), commands=command_series(spec, res),
                                     disturbance_onset_us=getattr(res, "disturbance_onset_us", None))
        bad = [k for k, v in ix.items() if not math.isfinite(v)]
        row.update({k: float(v) for k, v in ix.items()})
        row.update(status="ok" if not bad else "failed", reason="" if not bad else f"non-finite {', '.join(bad)}")
    except Exception as exc:  # noqa: BLE001 - a failed flight is a row, not a crash of the campaign
        last = traceback.extract_tb(exc.__traceback__)[-1] if exc.__traceback__ else None
        where = f" ({last.filename.rsplit('/', 1)[-1]}:{last.lineno})" if last else ""
        row.update(status="failed", reason=f"{type(exc).__name__}: {' '.join(str(exc).split())}{where}"[:500])
    return row


def run_jobs(client, jobs: list[Job], store, on_done: Callable[[Job], None] = lambda job: None,
             prefix: str = "flight") -> int:
    """Submit ``jobs`` to ``client`` and store each row as it finishes; returns how many ran.

    ``prefix`` makes the Dask keys of this campaign's tasks unique on a shared scheduler."""
    from distributed import as_completed

    if not jobs:
        return 0
    by_key = {}
    futures = []
    for job in jobs:
        fut = client.submit(fly, job, key=f"{prefix}-{job.key}", pure=False)
        by_key[fut.key] = job
        futures.append(fut)
    for fut in as_completed(futures):
        job = by_key[fut.key]
        try:
            row = fut.result()
        except Exception as exc:  # noqa: BLE001 - a worker lost mid-flight: the row says so
            row = base_row(job)
            row["reason"] = f"{type(exc).__name__}: {' '.join(str(exc).split())}"[:500]
        store.write(row)
        on_done(job)
        fut.release()
    return len(jobs)

