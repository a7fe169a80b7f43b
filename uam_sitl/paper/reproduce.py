"""``uam-sitl reproduce``: the paper's Section 4 in-process (no sockets), beside its Tables 2 and 3.

    uam-sitl reproduce [--plant ideal|quad] [--model paper|full] [--params paper|physical]
                       [--case 1|2|3|both|all] [--controller ismc|smc|pid|PLUGIN|all] [--shaping S]
                       [--config FILE] [--out DIR] [PLANT OPTIONS] [--noise-seed N]

``--case``: 1 no disturbance, 2 the paper's disturbance, 3 persistent (a payload and a constant bias,
``uam_sitl.scenario.cases``; quad only, no paper table), ``both`` = 1 and 2, ``all`` (default) = 1, 2, 3
(1 and 2 for ``--plant ideal``). PLANT OPTIONS (quad only; ``uam_sitl.plant.uncertainty``, the same
as ``uam-sim``'s): ``--disturbance``, ``--bias-force``, ``--bias-torque``, ``--bias-joint``,
``--bias-onset``, ``--bias-period``, ``--bias-phase``, ``--payload``, ``--param-scale``, ``--kf-scale``,
``--motor-tau-scale`` change the plant of every case run (over the case's own options), never the
controllers; ``--noise-seed N``: seeded noise on the odometry the autopilot receives.

``--plant ideal`` is the paper's numerical experiment: fully actuated (the law's generalised forces
applied directly), ``paper`` model and PAPER preset (Table 1 as printed) for plant and controller, raw
steps, 1 kHz control standing for the paper's variable-step ode45. ``--plant quad`` (default) is the
underactuated quad-X with the same plant code as the SITL (``full`` model, PHYSICAL preset, 10 ms step,
the default reference shaping); the controllers' internal model follows ``--model``/``--params``,
or with ``--config`` is its ``[control]`` section's ``model``/``params`` (default full/physical).

Writes to ``--out`` (default ``runs/reproduce-<plant>-<UTC time>/``):
- ``indices.json``: the indices in the schema of ``paper_tables.json`` (``table2_case1_no_disturbance``
  / ``table3_case2_disturbance`` / ``case3_persistent`` -> controller -> index name -> value), only the
  cases run;
- ``details.json``: per run the step responses, the per-phase indices (``indices.phase_indices``, with
  the commanded thrust and joint torques), the arm's excursion while the vehicle moves, divergence,
  wall time and the configuration;
- ``series_case<K>_<controller>.npz`` (all recorded arrays) and ``.csv`` (the six channels).
Prints our numbers beside the paper's, the indices the paper does not have, each controller's ratio
to ISMC and where SMC and PID beat, lose to or match ISMC (``uam_sitl.scenario.tables``). Exit status
1 if a run diverged.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from uam_sitl.scenario import cases as case_defs, indices, sequence as scenario
from uam_sitl.paper import inprocess
from uam_sitl.contracts.config import ConfigError, load_config
from uam_sitl.model.rotors import thrust_from_command
from uam_sitl.plant.plant import PlantConfig
from uam_sitl.plant.uncertainty import add_plant_arguments, plant_options_from_args

# the printed tables and their verdicts live in .tables (the ground station prints them too, without
# importing the simulator); re-exported here
from uam_sitl.control import registry
from uam_sitl.scenario.tables import CASE_KEYS, UNITS, compare, format_table, verdicts


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--plant", choices=("ideal", "quad"), default="quad",
                   help="ideal: the paper's fully actuated experiment; quad: the underactuated vehicle (default)")
    p.add_argument("--model", choices=("paper", "full"), default=None,
                   help="plant (and controller) model (default: paper for ideal, full for quad)")
    p.add_argument("--params", choices=("paper", "physical"), default=None,
                   help="parameter preset (default: paper for ideal, physical for quad)")
    p.add_argument("--case", choices=CASE_CHOICES, default="all",
                   help="1: no disturbance, 2: disturbance, 3: persistent (quad), both: 1 and 2, all: 1, 2, 3 (default)")
    p.add_argument("--controller", choices=registry.controller_names() + ("all",), default="all",
                   help="a law of the registry (plug-ins: uam-sitl controllers) or all of them (default)")
    p.add_argument("--shaping", type=float, default=None, metavar="S",
                   help="minimum-jerk time of the setpoint path (s), 0 = raw steps (quad only)")
    p.add_argument("--config", default=None,
                   help="TOML file; its [control] section configures the controllers (ideal: only the gains)")
    p.add_argument("--out", default=None, help="output directory (default runs/reproduce-<plant>-<time>/)")
    add_plant_arguments(p)
    p.add_argument("--noise-seed", type=int, default=None, metavar="N",
                   help="seeded noise on the odometry the autopilot receives (quad only; default exact)")


CASE_CHOICES = ("1", "2", "3", "both", "all")


def cases_of(choice: str, plant: str) -> tuple:
    """The cases ``--case`` names (``all``: 1, 2 and, on the quad, 3)."""
    if choice == "both" or (choice == "all" and plant == "ideal"):
        return (1, 2)
    if choice == "all":
        return tuple(case_defs.CASES)
    return (int(choice),)


PLANT_OPTION_DESTS = ("disturbance", "bias_force", "bias_torque", "bias_joint", "bias_onset", "bias_period",
                      "bias_phase", "payload", "param_scale", "kf_scale", "motor_tau_scale")


def build_spec(plant: str, controller: str, case: int, model: str | None = None, params: str | None = None,
               shaping_s: float | None = None, control=None, plant_args=None,
               noise_seed: int | None = None) -> inprocess.RunSpec:
    """The RunSpec of one run (module docstring for the defaults). ``plant_args``: parsed plant
    options (``uncertainty.add_plant_arguments``) over the case's, quad only; ``noise_seed``: the
    odometry noise, quad only."""
    if plant == "ideal":
        spec = inprocess.ideal_spec(controller, case, model or "paper")
        ctrl = spec.control
        if control is not None:  # its gains; model, preset and raw steps stay the experiment's
            ctrl = dataclasses.replace(control, controller=controller, model=ctrl.model, params=ctrl.params,
                                       shaping_s=0.0)
        if params is not None:
            spec = dataclasses.replace(spec, params=params)
            ctrl = dataclasses.replace(ctrl, params=params)
        return dataclasses.replace(spec, control=ctrl)
    spec = inprocess.quad_spec(controller, case, model or "full", params or "physical", control=control)
    if shaping_s is not None:
        spec = dataclasses.replace(spec, control=dataclasses.replace(spec.control, shaping_s=shaping_s))
    if plant_args is not None:
        options = plant_options_from_args(plant_args, case_defs.plant_options(case))
        spec = dataclasses.replace(spec, plant_config=dataclasses.replace(spec.quad_plant_config(), **options))
    if noise_seed is not None:
        spec = dataclasses.replace(spec, noise_seed=noise_seed)
    return spec


def write_series(out: Path, case: int, controller: str, res: inprocess.RunResult) -> None:
    stem = out / f"series_case{case}_{controller}"
    np.savez_compressed(stem.with_suffix(".npz"), t_us=res.t_us, actual=res.actual, shaped=res.shaped,
                        raw=res.raw, q=res.q, motor=res.motor, torque=res.torque, att_target=res.att_target,
                        channels=np.array(inprocess.CHANNEL_NAMES))
    cols = ["t_s"] + [f"{c}_{k}" for c in inprocess.CHANNEL_NAMES for k in ("actual", "shaped", "raw")]
    data = np.column_stack([res.t_us * 1e-6] + [arr[:, i] for i in range(6)
                                                 for arr in (res.actual, res.shaped, res.raw)])
    np.savetxt(stem.with_suffix(".csv"), data, delimiter=",", header=",".join(cols), comments="", fmt="%.7g")


def command_series(spec: inprocess.RunSpec, res: inprocess.RunResult) -> dict:
    """The command inputs of ``indices.compute_indices``: total commanded thrust (N; the rotors'
    steady-state thrust of the motor commands, quad only: the ideal plant has no rotors) and the
    joint torques (N m)."""
    commands = {"tau1": res.torque[:, 0], "tau2": res.torque[:, 1]}
    if spec.plant == "quad":  # the thrust the plant's own rotors give (kf with its mismatch)
        rotors = spec.quad_plant_config().plant_rotors
        commands["thrust"] = thrust_from_command(rotors, res.motor).sum(axis=1)
    return commands


def reproduce(plant: str, cases, controllers, model=None, params=None, shaping_s=None, control=None,
              out: Path | None = None, echo=print, plant_args=None, noise_seed=None) -> dict:
    """Run every (case, controller); returns {"indices": schema dict, "details": ..., "diverged": bool}."""
    table: dict = {}
    details: dict = {}
    diverged = False
    for case in cases:
        key = CASE_KEYS[case]
        table[key] = {}
        for ctrl in controllers:
            spec = build_spec(plant, ctrl, case, model, params, shaping_s, control, plant_args, noise_seed)
            t0 = time.perf_counter()
            res = inprocess.run(spec)
            wall = time.perf_counter() - t0
            series = res.series()
            commands = command_series(spec, res)
            ix = indices.compute_indices(series, commands=commands, disturbance_onset_us=res.disturbance_onset_us)
            table[key][ctrl] = ix
            diverged |= res.diverged
            details[f"{key}/{ctrl}"] = {
                "diverged": res.diverged,
                "sim_s": float(res.t_us[-1] * 1e-6 + spec.step_us * 1e-6) if len(res.t_us) else 0.0,
                "wall_s": wall,
                "arm_excursion_while_vehicle_moves_rad": indices.excursion_during(series, ["q1", "q2"],
                                                                                   ["x", "y", "z"]),
                "steps": indices.step_metrics(series),
                "phase_bounds_us": indices.phase_bounds(series),
                "phases": indices.phase_indices(series, commands, disturbance_onset_us=res.disturbance_onset_us),
                "disturbance_onset_us": res.disturbance_onset_us,
                "plant_counters": res.counters,
                "spec": {"plant": spec.plant, "model": spec.model, "params": spec.params,
                         "step_us": spec.step_us, "control": dataclasses.asdict(spec.control),
                         "noise_seed": spec.noise_seed,
                         "plant_config": (dataclasses.asdict(spec.quad_plant_config()) if spec.plant == "quad"
                                          else None)},
            }
            echo(f"  case {case} {ctrl:4s}: {wall:5.1f} s wall{'  DIVERGED' if res.diverged else ''}")
            if out is not None:
                write_series(out, case, ctrl, res)
    return {"indices": table, "details": details, "diverged": diverged}


def run(args) -> int:
    cases = cases_of(args.case, args.plant)
    controllers = registry.controller_names() if args.controller == "all" else (args.controller,)
    given = [d for d in PLANT_OPTION_DESTS if getattr(args, d, None) is not None]
    if args.plant == "ideal" and (3 in cases or given or args.noise_seed is not None):
        print("uam-sitl reproduce: --plant ideal takes --case 1, 2 or both, no plant options and no --noise-seed "
              "(they are the quad's)", file=sys.stderr)
        return 2
    plant_args = args if given else None
    if plant_args is not None:
        try:
            plant_options_from_args(args, case_defs.plant_options(cases[0]))
        except ValueError as exc:
            print(f"uam-sitl reproduce: {exc}", file=sys.stderr)
            return 2
    control = None
    if args.config is not None:
        from uam_sitl.control.config import ControlConfig

        try:
            control = load_config(args.config, ControlConfig, "control")
        except ConfigError as exc:
            print(f"uam-sitl reproduce: {exc}")
            return 2
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    out = Path(args.out) if args.out else Path("runs") / f"reproduce-{args.plant}-{stamp}"
    out.mkdir(parents=True, exist_ok=True)
    print(f"uam-sitl reproduce --plant {args.plant}: writing to {out}/")
    try:
        result = reproduce(args.plant, cases, controllers, args.model, args.params, args.shaping, control, out,
                           plant_args=plant_args, noise_seed=args.noise_seed)
    except ValueError as exc:  # e.g. a negative --shaping: name it, no traceback
        print(f"uam-sitl reproduce: {exc}")
        return 2
    (out / "indices.json").write_text(json.dumps(result["indices"], indent=2) + "\n")
    (out / "details.json").write_text(json.dumps(result["details"], indent=2, default=float) + "\n")
    paper = scenario.paper_tables()
    for case in cases:
        key = CASE_KEYS[case]
        print()
        print(format_table(case, result["indices"][key], paper.get(key)))
        for line in verdicts(result["indices"][key]):
            print("  " + line)
        exc = {c: result["details"][f"{key}/{c}"]["arm_excursion_while_vehicle_moves_rad"] for c in controllers}
        print("  arm excursion while the vehicle moves (rad): "
              + ", ".join(f"{c.upper()} {v:.4f}" for c, v in exc.items()))
    print("\nIndex definitions: uam_sitl/scenario/indices.py; why ours differ from the paper's: docs/CONTROL.md")
    if result["diverged"]:
        print("uam-sitl reproduce: a run DIVERGED (see details.json)")
        return 1
    return 0
