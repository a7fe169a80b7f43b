"""The terminal tables of the indices: ours beside the paper's (Tables 2 and 3), the indices the paper
does not have, each controller's ratio to ISMC, and plain statements of which controller beats which.

The verdict rule (``judge``): on one index (smaller is better for all of them), B beats A where
|A - B| exceeds both ``REL_MARGIN`` (10 %) of the larger of |A|, |B| and the index's resolution
(``indices.RESOLUTION``: 0.1 mm, 0.1 mrad, one 10 ms sample, 0.01 %, ...; a difference of exactly
one resolution step does not exceed it); otherwise they match.

Shared by ``uam-sitl reproduce`` and ``uam-gcs paper``; imports neither the simulator nor the
laws (the ground station prints these without loading them), only the controller registry for the
column order (``UAM_CTRL`` order: ISMC, SMC, PID, then the plug-ins). A plug-in has no paper column
value ("-").
"""

from __future__ import annotations

from uam_sitl.control import registry
from uam_sitl.scenario import indices
from uam_sitl.scenario.cases import CASE_KEYS, case as case_definition
UNITS = indices.UNITS
REL_MARGIN = 0.10
BASELINE = "ismc"  # the ratios and verdicts are against this controller


def judge(name: str, a: float, b: float) -> str:
    """"better" / "worse" / "matches": B against A on index ``name`` (the rule in the module docstring)."""
    diff = abs(b - a)
    # a difference of exactly one resolution step (e.g. one sample) is at the limit, not beyond it
    if diff > REL_MARGIN * max(abs(a), abs(b)) and diff > indices.RESOLUTION[name] * (1.0 + 1e-9):
        return "better" if b < a else "worse"
    return "matches"


def compare(ours: dict, other: dict) -> tuple[list, list]:
    """(indices where ``other`` matches ``ours``, indices where ``other`` is better) under ``judge``,
    over every index both dicts have, in ``indices.ALL_INDEX_NAMES`` order."""
    matches, beats = [], []
    for name in indices.ALL_INDEX_NAMES:
        if name in ours and name in other:
            verdict = judge(name, ours[name], other[name])
            if verdict == "better":
                beats.append(name)
            elif verdict == "matches":
                matches.append(name)
    return matches, beats


def ratio_cell(name: str, base: float, value: float) -> str:
    """``value / base`` with two decimals, ``=`` appended where ``judge`` says they match."""
    mark = "=" if judge(name, base, value) == "matches" else " "
    if base == 0.0:
        return ("-" if value == 0.0 else "inf") + mark
    return f"{value / base:.2f}{mark}"


def _num(v: float) -> str:
    """11 characters: four decimals, or three significant digits for values below 0.01."""
    return f"{v:11.4f}" if v == 0.0 or abs(v) >= 0.01 else f"{v:11.2e}"


def _in_order(ours: dict) -> list[str]:
    """The controllers of ``ours`` in the registry's order (unknown names last, sorted)."""
    order = registry.controller_names()
    return [c for c in order if c in ours] + sorted(c for c in ours if c not in order)


def format_table(case: int, ours: dict, paper: dict | None) -> str:
    """One case: rows = indices; columns = ours / paper per controller (the paper's six), then every
    other index we have (no paper value), then each controller's ratio to ISMC. A case the paper does
    not have (``cases.Case.paper_table`` None, or ``paper`` None) has no paper columns."""
    definition = case_definition(case)
    with_paper = definition.paper_table is not None and paper is not None
    ctrls = _in_order(ours)
    others = [c for c in ctrls if c != BASELINE] if BASELINE in ours else []
    head = f"{'index':30s} {'unit':>5s}" + "".join(
        f" {c.upper() + ' ours':>11s}" + (f" {c.upper() + ' paper':>11s}" if with_paper else "") for c in ctrls)
    head += "".join(f" {c.upper() + '/' + BASELINE.upper():>10s}" for c in others)
    source = f"paper Table {definition.paper_table}" if definition.paper_table is not None else "not in the paper"
    lines = [f"Case {case} ({definition.title}) -- {source}", head, "-" * len(head)]
    names = [n for n in indices.ALL_INDEX_NAMES if all(n in ours[c] for c in ctrls)]
    for name in names:
        row = f"{name:30s} {UNITS[name]:>5s}"
        for c in ctrls:
            row += _num(ours[c][name])
            if with_paper:
                ref = paper.get(c, {}).get(name)
                row += f" {ref:11.3f}" if ref is not None else f" {'-':>11s}"
        row += "".join(f" {ratio_cell(name, ours[BASELINE][name], ours[c][name]):>10s}" for c in others)
        lines.append(row)
        if name == indices.INDEX_NAMES[-1] and len(names) > len(indices.INDEX_NAMES):
            lines.append("  (not in the paper:)")
    if others:
        lines.append(f"  ratio = controller / {BASELINE.upper()} (< 1: smaller, i.e. better); '=': "
                     f"within 10 % or the index's resolution, a match")
    return "\n".join(lines)


def _verdicts_against(ours: dict, other: str) -> list[str]:
    base, o = BASELINE.upper(), other.upper()
    matches, beats = compare(ours[BASELINE], ours[other])
    common = [n for n in indices.ALL_INDEX_NAMES if n in ours[BASELINE] and n in ours[other]]
    loses = [n for n in common if n not in matches and n not in beats]
    out = []
    if loses and not (matches or beats):
        out.append(f"{base} beats {o} on every index")
    if beats:
        out.append(f"{o} beats {base} on: " + ", ".join(beats))
    if loses and (matches or beats):
        out.append(f"{base} beats {o} on: " + ", ".join(loses))
    if matches:
        out.append(f"{o} matches {base} on: " + ", ".join(matches))
    return out


def verdicts(ours: dict) -> list[str]:
    """Plain statements, for SMC and for PID against ISMC, of where each beats, loses to or matches
    it (``judge``)."""
    out = []
    if BASELINE in ours:
        for other in _in_order(ours):
            if other != BASELINE:
                out += _verdicts_against(ours, other)
    return out
