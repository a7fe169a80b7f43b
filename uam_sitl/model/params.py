"""Physical parameters of the UAM (quadrotor + 2-link arm), Table 1 of the paper, as presets.

Units: kg, m, kg m^2, m/s^2. Inertias: ``Ix, Iy, Iz`` are the principal moments of the UAV body about
its body FLU axes through the body origin; ``I_link1``, ``I_link2`` are the links' moments about their
joint axis (body y) through the link centre of mass. The 3-D (``full``) model needs the whole link
tensor: each link is treated as a rod along its own axis, with ``I_link*`` about both transverse axes
and the small ``I_link*_axial`` about the rod axis (the ``paper`` model does not use it).

Presets:
- ``PAPER``: Table 1 as printed. Its Iz = 0.0459 > Ix + Iy = 0.0048 breaks the triangle inequality
  of principal moments (no rigid body has it).
- ``PHYSICAL``: Ix = Iy = 0.024, i.e. Table 1's Ix, Iy read as misprinted by a factor 10
  (0.0459 <= 0.048); everything else as printed.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

# Order of the parameter vector the generated kernels take (uam_sitl/model/_generated.py).
# One place: the derivation reads it to name its symbols, UAMParams.model_vector() follows it.
MODEL_PARAM_NAMES = (
    "m_uav", "m_link1", "m_link2", "c", "b", "l1",
    "I_link1", "I_link2", "Ix", "Iy", "Iz", "g",
    "I_link1_axial", "I_link2_axial",
)


@dataclass(frozen=True)
class UAMParams:
    """Masses (kg), lengths (m), inertias (kg m^2) and gravity (m/s^2) of the UAM.

    m_uav: UAV body mass; m_link1, m_link2: link masses.
    d: rotor arm length, body centre to each rotor axis (used by rotors.py, not by the dynamics).
    c: joint 1 to link 1 centre of mass; b: joint 2 to link 2 centre of mass; l1: link 1 length.
    I_link1, I_link2: link inertia about the joint axis through its centre of mass.
    I_link1_axial, I_link2_axial: link inertia about its own long axis (full model only; a thin
        rod's is tiny: m r^2 / 2 for a 10 mm radius is ~1e-5).
    Ix, Iy, Iz: UAV body principal inertias (body FLU). g: gravity.
    """

    m_uav: float = 1.5
    m_link1: float = 0.18
    m_link2: float = 0.05
    d: float = 0.275
    c: float = 0.073
    b: float = 0.032
    l1: float = 0.13
    I_link1: float = 0.0031
    I_link2: float = 0.0027
    Ix: float = 0.0024
    Iy: float = 0.0024
    Iz: float = 0.0459
    g: float = 9.81
    I_link1_axial: float = 1.0e-5
    I_link2_axial: float = 1.0e-5

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ValueError(f"UAMParams.{f.name} must be a finite positive number, got {v!r}")

    @property
    def total_mass(self) -> float:
        """m_uav + m_link1 + m_link2 (kg)."""
        return self.m_uav + self.m_link1 + self.m_link2

    def model_vector(self) -> np.ndarray:
        """The parameters as the float64 vector the generated kernels take (MODEL_PARAM_NAMES order)."""
        return np.array([float(getattr(self, n)) for n in MODEL_PARAM_NAMES], dtype=np.float64)


PAPER = UAMParams()
PHYSICAL = dataclasses.replace(PAPER, Ix=0.024, Iy=0.024)

PRESETS = {"paper": PAPER, "physical": PHYSICAL}


def preset(name: str) -> UAMParams:
    """The named preset ("paper" | "physical"); unknown names raise ValueError listing the known ones."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown params preset {name!r}; known: {', '.join(PRESETS)}") from None
