"""The plant samples of a campaign: what is drawn, from one seeded generator, and how a sample
becomes the plant's configuration.

A sample is drawn as one fixed-size block of variates of ``numpy.random.Generator(PCG64(seed))``, in
sample order, whatever the scenario: sample i is the same for every N > i, so a campaign can be
extended with more samples and keep the ones it has.

Drawn per sample (``PlantSample``):
- a factor in [1 - u, 1 + u] (uniform) for each of ``SCALED_PARAMS`` (Table 1's masses, lengths and
  inertias), for the rotors' thrust coefficient and for the motor time constant (u: ``--uncertainty``);
- a bias: a world force (model frame, world NWU) of uniform size in [0, ``BIAS_FORCE_MAX_N``] in a
  uniformly random direction, a body torque (body FLU) likewise up to ``BIAS_TORQUE_MAX_NM``, and a
  torque on each joint uniform in +-``BIAS_JOINT_MAX_NM``: the sizes of the paper disturbance's
  bounds (``uam_sitl.plant.disturbance``), now persistent;
- the 'step' onset (s after lift-off): the middle part [3, 7] s of a uniformly chosen phase 2-5 of the
  paper's sequence; the 'slow' phase (rad), uniform in [0, 2 pi);
- a sensor-noise seed (used with ``--noise``).
The scenario (``SCENARIOS``) decides which of these the plant gets: the disturbance kind, and whether
the bias applies. The controllers never see any of it: they keep the nominal model.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

SCALED_PARAMS = ("m_uav", "m_link1", "m_link2", "d", "c", "b", "l1", "I_link1", "I_link2", "Ix", "Iy", "Iz")
BIAS_FORCE_MAX_N = 0.5      # N, the paper disturbance's horizontal force bound
BIAS_TORQUE_MAX_NM = 3e-3   # N m, its body torque bound
BIAS_JOINT_MAX_NM = 3e-3    # N m, its joint torque bound
PHASE_S = 10.0              # the paper sequence's phase length (s)
SLOW_PERIOD_S = 20.0        # the 'slow' disturbance's period (s)

# scenario -> (the plant's disturbance kind, whether the drawn bias applies)
SCENARIOS = {
    "nominal": ("none", False),   # parameter mismatch only
    "paper": ("paper", False),    # mismatch and the paper's case 2 disturbance
    "bias": ("bias", True),       # mismatch and a constant bias from lift-off (default)
    "step": ("step", True),       # mismatch and a bias switching on in the middle of a phase
    "slow": ("slow", True),       # mismatch and a slowly varying bias (period SLOW_PERIOD_S)
}
DEFAULT_SCENARIO = "bias"


@dataclass(frozen=True)
class PlantSample:
    """One drawn plant (module docstring). Frames: force world NWU (N), torque body FLU (N m),
    joint torques on q1, q2 (N m); onset_s: seconds after lift-off; phase_rad: rad."""

    index: int
    scenario: str
    param_scale: tuple           # ((UAMParams field, factor), ...) over SCALED_PARAMS
    thrust_coefficient_scale: float
    motor_time_constant_scale: float
    force_world_n: tuple
    torque_body_nm: tuple
    joint_nm: tuple
    onset_s: float
    phase_rad: float
    noise_seed: int

    @property
    def disturbance(self) -> str:
        return SCENARIOS[self.scenario][0]

    def columns(self) -> dict:
        """The drawn values as flat columns of the results table (names: ``COLUMNS``)."""
        out = {"sample": self.index, "scenario": self.scenario}
        out.update({f"scale_{name}": f for name, f in self.param_scale})
        out["scale_kf"] = self.thrust_coefficient_scale
        out["scale_tau_motor"] = self.motor_time_constant_scale
        for prefix, vec in (("bias_f", self.force_world_n), ("bias_t", self.torque_body_nm)):
            out.update({f"{prefix}{axis}": v for axis, v in zip("xyz", vec)})
        out["bias_q1"], out["bias_q2"] = self.joint_nm
        out["onset_s"] = self.onset_s
        out["phase_rad"] = self.phase_rad
        out["noise_seed"] = self.noise_seed
        return out


COLUMNS = (("sample", "int"), ("scenario", "str"),
           *((f"scale_{n}", "float") for n in SCALED_PARAMS), ("scale_kf", "float"), ("scale_tau_motor", "float"),
           *((f"bias_{k}{a}", "float") for k in "ft" for a in "xyz"), ("bias_q1", "float"), ("bias_q2", "float"),
           ("onset_s", "float"), ("phase_rad", "float"), ("noise_seed", "int"))


def check_scenario(name: str) -> str:
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r} ({', '.join(SCENARIOS)})")
    return name


def _unit_vector(rng: np.random.Generator) -> np.ndarray:
    v = rng.standard_normal(3)
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else np.array([1.0, 0.0, 0.0])


def _draw_one(rng: np.random.Generator, index: int, scenario: str, uncertainty: float) -> PlantSample:
    """One block of variates (the same count for every scenario and uncertainty)."""
    factors = 1.0 + uncertainty * rng.uniform(-1.0, 1.0, len(SCALED_PARAMS) + 2)
    force = _unit_vector(rng) * rng.uniform(0.0, BIAS_FORCE_MAX_N)
    torque = _unit_vector(rng) * rng.uniform(0.0, BIAS_TORQUE_MAX_NM)
    joint = rng.uniform(-BIAS_JOINT_MAX_NM, BIAS_JOINT_MAX_NM, 2)
    phase_k = int(rng.integers(1, 5))  # phases 2-5 (0-based 1-4): after lift-off and the first move
    onset = phase_k * PHASE_S + rng.uniform(3.0, 7.0)
    phase = rng.uniform(0.0, 2.0 * math.pi)
    noise_seed = int(rng.integers(0, 2**31 - 1))
    biased = SCENARIOS[scenario][1]

    def vec(v) -> tuple:
        return tuple(float(x) for x in v) if biased else (0.0,) * len(v)

    return PlantSample(index, scenario, tuple(zip(SCALED_PARAMS, (float(f) for f in factors[:-2]))),
                       float(factors[-2]), float(factors[-1]), vec(force), vec(torque), vec(joint),
                       float(onset) if scenario == "step" else 0.0, float(phase) if scenario == "slow" else 0.0,
                       noise_seed)


def draw_samples(n: int, seed: int, uncertainty: float, scenario: str = DEFAULT_SCENARIO) -> list[PlantSample]:
    """N samples from ``default_rng(seed)`` (module docstring). ValueError for n < 1, a negative
    or non-finite uncertainty (a factor of 1 +- u must stay positive: u < 1) or an unknown scenario."""
    check_scenario(scenario)
    if n < 1:
        raise ValueError(f"samples must be >= 1, got {n}")
    if not (math.isfinite(uncertainty) and 0.0 <= uncertainty < 1.0):
        raise ValueError(f"uncertainty must be in [0, 1), got {uncertainty!r}")
    rng = np.random.default_rng(seed)
    return [_draw_one(rng, i, scenario, uncertainty) for i in range(n)]


def is_nominal(sample: PlantSample) -> bool:
    """True when the sample's plant is the nominal one (every factor 1, no bias)."""
    return (all(f == 1.0 for _n, f in sample.param_scale) and sample.thrust_coefficient_scale == 1.0
            and sample.motor_time_constant_scale == 1.0 and not SCENARIOS[sample.scenario][1])


class PlantOptionsUnavailable(RuntimeError):
    """This build's plant has no uncertainty options (``uam_sitl.plant.uncertainty``)."""


def plant_options_available() -> bool:
    """Whether the plant takes ``Uncertainty`` / ``Bias`` and the in-process loop a ``plant_config``."""
    try:
        import uam_sitl.plant.uncertainty  # noqa: F401
        from uam_sitl.paper.inprocess import RunSpec
    except ImportError:
        return False
    return "plant_config" in {f.name for f in dataclasses.fields(RunSpec)}


def plant_config_for(sample: PlantSample, base):
    """The ``PlantConfig`` of ``sample``: ``base`` (the campaign's ``[sim]``) with the sample's
    mismatch, disturbance kind and bias. A nominal sample needs no uncertainty options; any other
    raises ``PlantOptionsUnavailable`` where the plant has none."""
    if is_nominal(sample):
        return dataclasses.replace(base, disturbance=sample.disturbance)
    try:
        from uam_sitl.plant.uncertainty import Bias, Uncertainty
    except ImportError:
        raise PlantOptionsUnavailable("the plant has no uncertainty options (uam_sitl.plant.uncertainty)") from None
    uncertainty = Uncertainty(param_scale=sample.param_scale,
                              thrust_coefficient_scale=sample.thrust_coefficient_scale,
                              motor_time_constant_scale=sample.motor_time_constant_scale,
                              payload_kg=base.uncertainty.payload_kg if hasattr(base, "uncertainty") else 0.0)
    bias = Bias(force_world_n=sample.force_world_n, torque_body_nm=sample.torque_body_nm, joint_nm=sample.joint_nm,
                onset_s=sample.onset_s, period_s=SLOW_PERIOD_S, phase_rad=sample.phase_rad)
    return dataclasses.replace(base, uncertainty=uncertainty, disturbance=sample.disturbance, bias=bias)
