"""The main job's cases, defined once: what the plant has in each (the controllers are the same in all).

1 ``no disturbance`` (the paper's Table 2), 2 ``disturbance`` (the paper's Table 3, the ``paper``
disturbance of ``uam_sitl.plant.disturbance``), 3 ``persistent`` (not in the paper): a 100 g payload
at the end effector and a constant bias on every channel, from lift-off. The sizes of case 3 come
from the plant, not from flights (docs/CONTROL.md, "Case 3"):

- payload 0.1 kg at the tip of link 2 (6 % of the vehicle's 1.73 kg; hover command 0.708 -> 0.728;
  its gravity torque on joint 2 with the link horizontal, 0.1 * 9.81 * 0.064 = 63 mN m, is 6 % of
  the joint motors' 1 N m);
- world force (0.25, 0.15, 0) N (0.29 N: the drag 0.5 rho Cd A v^2 of a 3 m/s breeze on the
  vehicle's ~0.05 m^2 frontal area, Cd ~ 1);
- body torque (1.5, -2.5, 1.0) mN m: that drag acting 1 cm below the body origin (r x F with
  r = (0, 0, -0.01) m), and a yaw torque of 1.5 % of one rotor's drag torque at hover (a rotor's
  km off by that much);
- joint torques (2.0, 1.5) mN m: joint friction / a cable's pull, the order of the ``paper``
  disturbance's joint bounds (2.9, 2.4 mN m).

``plant_options(case)``: the PlantConfig fields of a case (``disturbance``, ``bias``, ``uncertainty``),
used by ``uam-sitl reproduce`` (in-process), ``uam-sitl up --case`` and ``uam-gcs paper --spawn``
(through ``uam_sitl.plant.uncertainty.plant_flags``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from uam_sitl.plant.uncertainty import Bias, Uncertainty


@dataclass(frozen=True)
class Case:
    """One case: number, indices.json key, short title, the paper's table (None: not in the paper),
    and the plant's disturbance kind, bias and uncertainty."""

    number: int
    key: str
    title: str
    paper_table: int | None
    disturbance: str
    bias: Bias = field(default_factory=Bias)
    uncertainty: Uncertainty = field(default_factory=Uncertainty)


PERSISTENT_BIAS = Bias(force_world_n=(0.25, 0.15, 0.0), torque_body_nm=(1.5e-3, -2.5e-3, 1.0e-3),
                       joint_nm=(2.0e-3, 1.5e-3))
PERSISTENT_PAYLOAD_KG = 0.1

CASES = {
    1: Case(1, "table2_case1_no_disturbance", "no disturbance", 2, "none"),
    2: Case(2, "table3_case2_disturbance", "disturbance", 3, "paper"),
    3: Case(3, "case3_persistent", "persistent: 100 g payload + constant bias", None, "bias",
            PERSISTENT_BIAS, Uncertainty(payload_kg=PERSISTENT_PAYLOAD_KG)),
}
CASE_KEYS = {n: c.key for n, c in CASES.items()}


def case(number: int) -> Case:
    """The case ``number`` (1, 2, 3); ValueError naming the known ones."""
    try:
        return CASES[number]
    except KeyError:
        raise ValueError(f"unknown case {number!r}; known: {', '.join(map(str, CASES))}") from None


def plant_options(number: int) -> dict:
    """The PlantConfig fields of case ``number``: {"disturbance", "bias", "uncertainty"}."""
    c = case(number)
    return {"disturbance": c.disturbance, "bias": c.bias, "uncertainty": c.uncertainty}
