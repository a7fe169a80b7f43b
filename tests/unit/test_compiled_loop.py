"""The in-process loop's compiled steps (uam_sitl.paper.compiled_loop): the same flight as the
Python backend's steps, bit for bit, with every part's state and counters the same after it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from uam_sitl.paper import inprocess
from uam_sitl.paper.campaign import runner, sampling
from uam_sitl.paper.compiled_loop import CompiledSteps
from uam_sitl.plant import loop
from uam_sitl.plant.plant import Bias, PlantConfig
from uam_sitl.control.config import ControlConfig

pytestmark = pytest.mark.timeout(300)

RECORDS = ("t", "actual", "shaped", "raw", "q", "motor", "torque", "att_target")


def _fly(spec: inprocess.RunSpec, steps: int, compiled: bool):
    """(plant, backend, fast) after ``steps`` steps of ``spec``'s loop, with or without compiled steps."""
    plant = inprocess.make_plant(spec)
    backend = inprocess.QuadBackend(spec, plant.state)
    fast = CompiledSteps.for_backend(plant, backend) if compiled else None
    loop.run(plant, backend, steps=steps, diverged=inprocess._diverged,
             fast_forward=None if fast is None else fast.advance)
    return plant, backend, fast


def _same(a, b, path="") -> None:
    """Deep equality of two parts' state, arrays bit for bit (NaN equal to NaN)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        assert isinstance(a, np.ndarray) and isinstance(b, np.ndarray), path
        assert a.dtype == b.dtype and a.shape == b.shape, path
        assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), path
    elif isinstance(a, tuple) and isinstance(b, tuple):
        assert type(a) is type(b) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{path}[{i}]")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{path}[{i}]")
    elif isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), path
        for k in a:
            _same(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, float) and isinstance(b, float) and a != a:
        assert b != b, path
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


def _parts(plant, backend) -> dict:
    """Everything a step reads or writes: the plant's, the autopilot's, the controllers', the arm
    side's and the backend's state."""
    ap, arm = backend.autopilot, backend.arm
    fc, law = ap.controller, arm.law
    return {
        "plant": {k: getattr(plant, k) for k in ("_x", "_on_ground", "_motor", "_tau", "_dist", "_time_us",
                                                  "_airborne_since_us", "_crashed", "counters")},
        "plant_state": tuple(plant.state),
        "autopilot": {"counters": ap.counters, "joints": ap.joints, "next": ap._next, "raw": ap.raw,
                      "estimate": None if ap.estimate is None else (ap.estimate.time_us, ap.estimate.pose,
                                                                    ap.estimate.rates)},
        "flight": {"state": fc.kernel_state(), "last_t": fc.last_tick_us, "alpha": np.asarray(fc._alpha)},
        "control_counters": dict(ap.control.counters),
        "joint": {"state": law.kernel_state(), "last_t": law.last_tick_us},
        "arm": {"counters": dict(arm.counters), "targets": arm.targets, "setpoints": arm._setpoints,
                "vehicle_states": arm._vehicle_states, "prev": arm._prev_us, "limit": arm._limit_us},
        "backend": {"arm_states": backend._arm_states, "published": backend._published,
                    "noise_generator": (backend._estimate.rng.bit_generator.state
                                        if isinstance(backend._estimate, inprocess.NoisyEstimates) else None)},
        "records": {name: getattr(backend.rec, name)[:backend.rec.n] for name in RECORDS} | {"n": backend.rec.n},
    }


@pytest.mark.parametrize("controller,case,noise_seed", [("ismc", 1, None), ("smc", 2, None), ("pid", 3, None),
                                                         ("pid-matched", 2, None), ("pid", 2, 7), ("ismc", 3, 5)])
def test_compiled_steps_fly_the_backends_flight_bit_for_bit(controller, case, noise_seed):
    """The whole 50 s flight, with exact or noisy sensors: the same records, counters and onset, and
    most steps compiled (a noisy ISMC's thrust chatters on the ground before lift-off: those
    lift-offs and touchdowns are the backend's steps)."""
    spec = dataclasses.replace(inprocess.quad_spec(controller, case), noise_seed=noise_seed)
    python = inprocess.run_quad(spec, compiled_steps=False)
    compiled = inprocess.run_quad(spec)
    for name in ("t_us", "actual", "shaped", "raw", "q", "motor", "torque", "att_target"):
        np.testing.assert_array_equal(getattr(compiled, name), getattr(python, name), err_msg=name)
    assert (compiled.counters, compiled.diverged, compiled.disturbance_onset_us) == \
        (python.counters, python.diverged, python.disturbance_onset_us)
    _plant, _backend, fast = _fly(spec, spec.duration_us // spec.step_us, compiled=True)
    assert fast.steps_made > (0.99 if controller != "ismc" or noise_seed is None else 0.8) * 5000


@pytest.mark.parametrize("steps,noise_seed", [(1, None), (2, None), (3, None), (150, None), (151, None),
                                              (1234, None), (2999, None), (3001, None), (3050, None), (4100, None),
                                              (2, 3), (151, 3), (1234, 3), (3050, 3)])
def test_every_part_is_left_as_the_backend_leaves_it(steps, noise_seed):
    """Stopped after any number of steps (before, at and after lift-off, inside a target's
    transition, in the joints' transitions, at rest): the plant, the autopilot, both controllers,
    the arm side, the backend and the noise's generator hold exactly what the Python steps leave,
    so the next step is the same wherever it is made."""
    spec = dataclasses.replace(inprocess.quad_spec("ismc", 2), noise_seed=noise_seed)
    a = _parts(*_fly(spec, steps, compiled=False)[:2])
    b = _parts(*_fly(spec, steps, compiled=True)[:2])
    _same(b, a)


@pytest.mark.parametrize("kind", ["bias", "step", "slow"])
def test_the_campaigns_plants_fly_the_same(kind):
    """A campaign's mismatched plant under each bias kind, and a plant with a lower joint torque
    limit than the controller's (the plant clamps: those steps are the backend's)."""
    drawn = sampling.draw_samples(1, 3, 0.2, "bias")
    bias = Bias(force_world_n=(0.4, -0.3, -0.5), torque_body_nm=(0.02, -0.01, 0.01), joint_nm=(0.05, -0.05),
                onset_s=7.0, period_s=13.0, phase_rad=0.4)
    base = PlantConfig(disturbance=kind, bias=bias, joint_torque_limit=0.9)
    for plant_config in (dataclasses.replace(sampling.plant_config_for(drawn[0], PlantConfig()), disturbance=kind),
                         base):
        job = runner.make_jobs(drawn, ("ismc",), runner.Sweep(), plant_config, ControlConfig(), 20_000_000)[0]
        spec = dataclasses.replace(runner.run_spec_for(job), plant_config=plant_config)
        steps = spec.duration_us // spec.step_us
        a = _parts(*_fly(spec, steps, compiled=False)[:2])
        plant, backend, fast = _fly(spec, steps, compiled=True)
        _same(_parts(plant, backend), a)
        assert fast.steps_made > 0


def test_a_flight_that_diverges_ends_at_the_same_step():
    """A disturbance no law holds: the run ends diverged at the same step with the same records."""
    bias = Bias(force_world_n=(60.0, 0.0, 0.0))
    plant_config = PlantConfig(disturbance="bias", bias=bias)
    spec = dataclasses.replace(inprocess.quad_spec("pid", 1), plant_config=plant_config, duration_us=20_000_000)
    python = inprocess.run_quad(spec, compiled_steps=False)
    compiled = inprocess.run_quad(spec)
    assert python.diverged and compiled.diverged and len(compiled.t_us) == len(python.t_us) < 2000
    np.testing.assert_array_equal(compiled.q, python.q)
    assert compiled.counters == python.counters


def test_parts_it_does_not_know_take_the_backends_steps():
    """The scenario autopilot, an estimate source of the caller's, the ideal experiment's plant: no
    compiled steps, the loop is the backend's."""
    spec = inprocess.quad_spec("ismc", 1)
    plant = inprocess.make_plant(spec)
    assert CompiledSteps.for_backend(plant, inprocess.QuadBackend(spec, plant.state)) is not None
    noisy = dataclasses.replace(spec, noise_seed=3)
    backend = inprocess.QuadBackend(noisy, plant.state)
    assert CompiledSteps.for_backend(plant, backend) is not None
    backend._estimate = lambda state: inprocess.NoisyEstimates(3)(state)
    assert CompiledSteps.for_backend(plant, backend) is None
    control, _law = inprocess.make_controllers(spec)
    ap = inprocess.ScenarioAutopilot(spec, control, plant.state)
    assert CompiledSteps.for_backend(plant, inprocess.QuadBackend(spec, plant.state, autopilot=ap)) is None
    ideal = inprocess.make_plant(inprocess.ideal_spec())
    assert CompiledSteps.for_backend(ideal, inprocess.QuadBackend(spec, plant.state)) is None
