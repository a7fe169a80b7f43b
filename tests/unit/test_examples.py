"""examples/*.toml: loaded with the processes' own loaders, and complete.

``examples/uam-sitl.toml`` sets every key of every section to its default, so loading it must give
each section's default configuration; and it names every field of every section's dataclass (nested
tables included), so a field added without an example fails here. A field whose default is None
(TOML has no null) is shown commented out: ``# key = ...`` or ``# [section.key]``.
"""

from __future__ import annotations

import dataclasses
import re
import sys
import typing
from pathlib import Path

import pytest

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from arm_controller.config import ArmConfig
from autopilot.config import AutopilotConfig, load_autopilot_config
from ground_station.config import GcsConfig
from uam_sitl.contracts.config import load_config
from uam_sitl.control.config import ControlConfig
from uam_sitl.orchestration.launcher import LauncherConfig
from uam_sitl.plant.plant import PlantConfig
from uam_sitl.sim.main import SimConfig, load_sim_config

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
FULL = EXAMPLES / "uam-sitl.toml"
# section -> the dataclasses whose fields it holds ([sim] is shared by the plant process and the plant)
SECTIONS = {
    "sim": (SimConfig, PlantConfig),
    "autopilot": (AutopilotConfig,),
    "control": (ControlConfig,),
    "arm": (ArmConfig,),
    "gcs": (GcsConfig,),
    "launcher": (LauncherConfig,),
}


def _load_all(path):
    """Every section of ``path`` through the loader its process uses."""
    sim, plant = load_sim_config(path)
    return {
        "sim": (sim, plant),
        "autopilot": (load_autopilot_config(path),),
        "control": (load_config(path, ControlConfig, "control"),),
        "arm": (load_config(path, ArmConfig, "arm"),),
        "gcs": (load_config(path, GcsConfig, "gcs"),),
        "launcher": (load_config(path, LauncherConfig, "launcher"),),
    }


def _is_dataclass_type(annotation) -> bool:
    return isinstance(annotation, type) and dataclasses.is_dataclass(annotation)


def _missing(cls, table: dict, text: str, where: str, skip=frozenset()) -> list[str]:
    """Fields of ``cls`` (recursively) absent from ``table``; a None default may be commented out.
    ``skip``: names another class of the same section owns."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        if not f.init or f.name in skip:
            continue
        path = f"{where}.{f.name}"
        if f.name in table:
            if _is_dataclass_type(hints[f.name]):
                out += _missing(hints[f.name], table[f.name], text, path)
            continue
        default = f.default if f.default is not dataclasses.MISSING else None
        commented = re.search(rf"^#\s*({re.escape(f.name)}\s*=|\[{re.escape(path)}\])", text, re.M)
        if not (default is None and commented):
            out.append(path)
    return out


def test_full_example_loads_with_every_loader_and_gives_the_defaults():
    loaded = _load_all(FULL)
    for section, classes in SECTIONS.items():
        for cls, obj in zip(classes, loaded[section]):
            assert obj == cls(), f"[{section}] of {FULL.name} is not {cls.__name__}'s defaults"


def test_full_example_names_every_field_of_every_section():
    text = FULL.read_text()
    data = tomllib.loads(text)
    assert set(data) == set(SECTIONS), f"{FULL.name}: sections {sorted(data)}, expected {sorted(SECTIONS)}"
    missing = []
    for section, classes in SECTIONS.items():
        owned: set = set()  # a key of two classes of one section goes to the first (load_sim_config)
        for cls in classes:
            missing += _missing(cls, data[section], text, section, frozenset(owned))
            owned |= {f.name for f in dataclasses.fields(cls)}
    assert not missing, f"{FULL.name} lacks (add each with its default and a comment): {', '.join(missing)}"


def test_every_key_of_the_full_example_has_a_comment():
    uncommented = [line for line in FULL.read_text().splitlines()
                   if re.match(r"^[A-Za-z_]\w*\s*=", line) and "#" not in line]
    assert not uncommented, f"keys without a comment: {uncommented}"


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.toml")), ids=lambda p: p.name)
def test_every_example_file_loads(path):
    _load_all(path)


def test_the_example_checks_can_fail(tmp_path):
    """A file missing a field, or with a non-default value, is caught by the checks above."""
    text = FULL.read_text()
    data = tomllib.loads(text.replace("history = 64", "history = 65"))
    assert load_config(_write(tmp_path, text.replace("history = 64", "history = 65")), ArmConfig, "arm") != ArmConfig()
    without = text.replace("recording_niceness = 10", "")
    assert _missing(GcsConfig, tomllib.loads(without)["gcs"], without, "gcs") == ["gcs.recording_niceness"]
    assert data["arm"]["history"] == 65


def _write(tmp_path, text: str) -> Path:
    p = tmp_path / "example.toml"
    p.write_text(text)
    return p
