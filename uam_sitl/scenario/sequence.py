"""The paper's scenario (Section 4; INTERFACES.md, last section), defined once for every user.

Times are from the start of the sequence, sim time, integer microseconds. Targets are given in NED
(what the ground station uploads and the autopilot flies): x 1 m north, y 1 m east, 1 m up (NED z = -1),
yaw +pi/6, joint 1 to pi/6 and joint 2 to pi/4. This is the mirror image (y -> -y) of the paper's
z-up frame, under which the vehicle and arm are symmetric (see ``uam_sitl.contracts.frames``), so every index is
the paper's.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from importlib import resources

SEGMENT_US = 10_000_000
DURATION_US = 50_000_000


@dataclass(frozen=True)
class Target:
    """Raw (unshaped) targets in force from ``time_us`` on. NED metres, radians."""

    time_us: int
    x: float
    y: float
    z: float
    yaw: float
    q1: float
    q2: float


def paper_tables() -> dict:
    """Tables 1-3 and the scenario of the paper, as shipped in ``uam_sitl/scenario/data/paper_tables.json``."""
    return json.loads(resources.files("uam_sitl.scenario").joinpath("data/paper_tables.json").read_text())


def paper_targets() -> list[Target]:
    """The five steps of the scenario as cumulative raw targets (NED)."""
    yaw = math.pi / 6
    return [
        Target(0, 0.0, 0.0, -1.0, yaw, 0.0, 0.0),
        Target(10_000_000, 0.0, 1.0, -1.0, yaw, 0.0, 0.0),
        Target(20_000_000, 1.0, 1.0, -1.0, yaw, 0.0, 0.0),
        Target(30_000_000, 1.0, 1.0, -1.0, yaw, math.pi / 6, 0.0),
        Target(40_000_000, 1.0, 1.0, -1.0, yaw, math.pi / 6, math.pi / 4),
    ]


def target_at(time_us: int, targets: list[Target] | None = None) -> Target:
    """The raw target in force at sequence time ``time_us`` (before 0: the first one)."""
    targets = targets or paper_targets()
    current = targets[0]
    for t in targets:
        if t.time_us <= time_us:
            current = t
    return current


# Channels as the indices see them: name, Target attribute, kind ("position" in m, "joint"/"angle" in rad)
CHANNELS = (
    ("x", "x", "position"),
    ("y", "y", "position"),
    ("z", "z", "position"),
    ("yaw", "yaw", "angle"),
    ("q1", "q1", "joint"),
    ("q2", "q2", "joint"),
)
