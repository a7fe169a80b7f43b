"""``uam-sitl controllers``: every controller of the registry (``uam_sitl.control.registry``).

Per controller its ``UAM_CTRL`` index, name, where it comes from, and its parameters with default,
range and unit; then the parameters common to every law, then the plug-ins that were skipped, with
the reason. ``--json``: the same as one JSON document.
"""

from __future__ import annotations

import json


def add_arguments(p) -> None:
    p.add_argument("--json", action="store_true", help="print JSON instead of the table")


def _param(spec) -> dict:
    return {"name": spec.name, "default": spec.default, "min": spec.min, "max": spec.max, "unit": spec.unit,
            "type": spec.type.__name__, "description": spec.description}


def describe(reg) -> dict:
    """The registry as a JSON-able dict: controllers, common parameters, skipped plug-ins."""
    own = {s.name for e in reg.entries for s in e.params}
    return {
        "controllers": [{"index": e.index, "name": e.name, "description": e.description, "source": e.source,
                         "params": [_param(s) for s in e.params]} for e in reg.entries],
        "common_params": [_param(s) for s in reg.parameters() if s.name not in own],
        "skipped": list(reg.problems),
    }


def _param_line(p: dict) -> str:
    rng = f"[{p['min']:g}, {p['max']:g}]"
    return f"      {p['name']:16s} {p['default']:>9g}  {rng:>16s} {p['unit']:11s} {p['description']}"


def format_registry(doc: dict) -> str:
    lines = ["UAM_CTRL  controller       source"]
    for c in doc["controllers"]:
        lines.append(f"{c['index']:>8d}  {c['name']:16s} {c['source']}")
        if c["description"]:
            lines.append(f"          {c['description']}")
        for p in c["params"]:
            lines.append(_param_line(p))
    lines.append("common to every controller:")
    lines += [_param_line(p) for p in doc["common_params"]]
    if doc["skipped"]:
        lines.append("skipped plug-ins:")
        lines += [f"  {s}" for s in doc["skipped"]]
    return "\n".join(lines)


def run(args) -> int:
    from uam_sitl.control import registry

    doc = describe(registry.default_registry())
    print(json.dumps(doc, indent=2) if args.json else format_registry(doc))
    return 0
