"""The terminal tables of the paper's indices: ours beside the paper's (Tables 2 and 3) and plain
statements of where SMC matches or beats ISMC and where ISMC does not beat PID.

Shared by ``uam-sitl reproduce`` and ``uam-gcs paper``; imports neither the simulator nor the
laws (the ground station prints these without loading them), only the controller registry for the
column order (``UAM_CTRL`` order: ISMC, SMC, PID, then the plug-ins). A plug-in has no paper column
value ("-").
"""

from __future__ import annotations

from uam_sitl.control import registry
from uam_sitl.scenario import indices, sequence as scenario

CASE_KEYS = {1: "table2_case1_no_disturbance", 2: "table3_case2_disturbance"}
UNITS = scenario.paper_tables()["indices_units"]
# differences below these count as "matches" (the paper prints two decimals at best)
_ABS_TOL = {"m": 1e-3, "rad": 1e-3, "s": 0.02, "%": 0.05}


def compare(ours: dict, other: dict) -> tuple[list, list]:
    """(indices where ``other`` matches ``ours`` within rounding, indices where it is strictly better)
    for two {index: value} dicts; smaller is better for every index."""
    matches, beats = [], []
    for name in indices.INDEX_NAMES:
        a, b = ours[name], other[name]
        tol = max(_ABS_TOL[UNITS[name]], 0.02 * abs(a))
        if b < a - tol:
            beats.append(name)
        elif abs(b - a) <= tol:
            matches.append(name)
    return matches, beats


def format_table(case: int, ours: dict, paper: dict) -> str:
    """One case: rows = indices, columns = ours / paper per controller."""
    order = registry.controller_names()
    ctrls = [c for c in order if c in ours] + sorted(c for c in ours if c not in order)
    head = f"{'index':30s} {'unit':>4s}" + "".join(f" {c.upper() + ' ours':>11s} {c.upper() + ' paper':>11s}"
                                                    for c in ctrls)
    lines = [f"Case {case} ({'no disturbance' if case == 1 else 'disturbance'}) -- paper Table {case + 1}",
             head, "-" * len(head)]
    for name in indices.INDEX_NAMES:
        row = f"{name:30s} {UNITS[name]:>4s}"
        for c in ctrls:
            theirs = f"{paper[c][name]:11.3f}" if c in paper else f"{'-':>11s}"
            row += f" {ours[c][name]:11.4f} {theirs}"
        lines.append(row)
    return "\n".join(lines)


def verdicts(ours: dict) -> list[str]:
    """Plain statements of where SMC matches/beats ISMC and where ISMC does not beat PID."""
    out = []
    if "ismc" in ours and "smc" in ours:
        m, b = compare(ours["ismc"], ours["smc"])
        if b:
            out.append("SMC beats ISMC on: " + ", ".join(b))
        if m:
            out.append("SMC matches ISMC on: " + ", ".join(m))
        if not (m or b):
            out.append("ISMC beats SMC on every index")
    if "ismc" in ours and "pid" in ours:
        m, b = compare(ours["ismc"], ours["pid"])
        if not (m or b):
            out.append("ISMC beats PID on every index")
        if b:
            out.append("PID beats ISMC on: " + ", ".join(b))
        if m:
            out.append("PID matches ISMC on: " + ", ".join(m))
    return out
