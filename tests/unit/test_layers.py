"""The layers point down only: read every import of the product's packages and check the rule of
docs/ARCHITECTURE.md ("Layers").

- base: ``uam_sitl.contracts``                       imports nothing of the project
- library: ``uam_sitl.model``, ``.plant``, ``.control``, ``.scenario``   import base and library
- processes: ``uam_sitl.sim``, ``autopilot``, ``arm_controller``, ``ground_station``
  import base and library, never another process
- top: ``uam_sitl.orchestration``, ``.paper``, ``.testing``   import anything
Imports inside functions count as much as those at the top of a module.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PRODUCT = ("uam_sitl", "autopilot", "arm_controller", "ground_station")
SUBPACKAGE_LAYER = {"contracts": "base", "model": "library", "plant": "library", "control": "library",
                    "scenario": "library", "sim": "process", "orchestration": "top", "paper": "top",
                    "testing": "top"}
PROCESS_PACKAGES = {"autopilot", "arm_controller", "ground_station"}
ALLOWED = {"base": {"base"}, "library": {"base", "library"}, "process": {"base", "library"},
           "top": {"base", "library", "process", "top"}}


def unit_of(module: str) -> tuple[str, str] | None:
    """(layer, unit) of a dotted module name of the product, None for anything else. The unit is the
    top-level process package or the ``uam_sitl`` sub-package."""
    parts = module.split(".")
    if parts[0] in PROCESS_PACKAGES:
        return "process", parts[0]
    if parts[0] != "uam_sitl":
        return None
    if len(parts) == 1:
        return "base", "uam_sitl"  # the package's own __init__ (version only)
    layer = SUBPACKAGE_LAYER.get(parts[1])
    if layer is None:
        raise AssertionError(f"uam_sitl.{parts[1]} has no layer: add it to docs/ARCHITECTURE.md and this test")
    return layer, f"uam_sitl.{parts[1]}"


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imported_modules(path: Path, module: str) -> list[tuple[int, str]]:
    """(line, absolute module) of every import in ``path``, relative ones resolved."""
    tree = ast.parse(path.read_text(), str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            out.append((node.lineno, name))
            # ``from pkg import submodule`` imports the submodule too
            out += [(node.lineno, f"{name}.{a.name}") for a in node.names if a.name != "*"]
    return out


def product_files():
    for top in PRODUCT:
        yield from sorted((ROOT / top).rglob("*.py"))


def violations() -> list[str]:
    bad = []
    for path in product_files():
        module = module_name(path)
        own_layer, own_unit = unit_of(module)
        for line, name in imported_modules(path, module):
            target = unit_of(name)
            if target is None:
                continue
            layer, unit = target
            if unit == own_unit:
                continue
            if layer not in ALLOWED[own_layer] or (own_layer == "process" and layer == "process"):
                bad.append(f"{path.relative_to(ROOT)}:{line}: {own_unit} ({own_layer}) imports {name} ({layer})")
    return bad


def test_every_import_points_down():
    assert violations() == []


def test_the_checker_sees_a_violation(tmp_path, monkeypatch):
    """The rule is not vacuous: a library module importing a process, and a process importing
    another process, are both reported (checked on a copy of the tree's shape)."""
    for rel, text in {"uam_sitl/__init__.py": "", "uam_sitl/control/__init__.py": "",
                      "uam_sitl/control/law.py": "from autopilot.vehicle import Vehicle\n",
                      "uam_sitl/contracts/__init__.py": "", "uam_sitl/contracts/codec.py": "import numpy\n",
                      "autopilot/__init__.py": "", "autopilot/vehicle.py": "from uam_sitl.contracts import codec\n",
                      "arm_controller/__init__.py": "", "arm_controller/node.py": "from autopilot import vehicle\n",
                      "ground_station/__init__.py": "from uam_sitl.orchestration import launcher\n"}.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    monkeypatch.setattr(__import__(__name__, fromlist=["ROOT"]), "ROOT", tmp_path)
    found = violations()
    assert any("uam_sitl/control/law.py" in v and "autopilot.vehicle" in v for v in found)
    assert any("arm_controller/node.py" in v and "autopilot" in v for v in found)
    assert any("ground_station/__init__.py" in v and "orchestration" in v for v in found)
    assert not any("autopilot/vehicle.py" in v for v in found)


@pytest.mark.parametrize("module", ["uam_sitl.orchestration.launcher", "uam_sitl.paper.inprocess"])
def test_top_layer_modules_are_classified(module):
    assert unit_of(module)[0] == "top"
