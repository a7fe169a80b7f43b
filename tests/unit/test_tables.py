"""uam_sitl.scenario.tables: the relative verdict rule (10 % and the index's resolution, both sides),
the ratio column and the verdict lines."""

import pytest

from uam_sitl.scenario import indices, tables
from uam_sitl.scenario.sequence import paper_tables


@pytest.mark.parametrize("name, a, b, expected", [
    # 10 %: a difference of 9 % of the larger value matches, 11 % decides (either side)
    ("max_position_tracking_error", 0.0100, 0.0091, "matches"),
    ("max_position_tracking_error", 0.0100, 0.0089, "better"),
    ("max_position_tracking_error", 0.0089, 0.0100, "worse"),
    ("max_position_tracking_error", 0.0091, 0.0100, "matches"),
    # resolution: 50 % apart but below 0.1 mm / 0.1 mrad matches; above it decides
    ("steady_state_position_error", 1.0e-4, 0.5e-4, "matches"),
    ("steady_state_joint_error", 4.0e-4, 2.0e-4, "better"),
    ("steady_state_joint_error", 2.0e-4, 4.0e-4, "worse"),
    # times: one 10 ms sample apart matches even at 50 %, two samples decide
    ("settling_excess_s", 0.02, 0.01, "matches"),
    ("settling_excess_s", 0.03, 0.01, "better"),
    ("settling_time_2pct", 1.75, 1.73, "matches"),  # 0.02 s is beyond one sample but within 10 %
    ("overshoot", 0.010, 0.001, "matches"),  # 0.01 % resolution
    ("overshoot", 0.030, 0.001, "better"),
    ("rms_thrust", 17.05, 17.03, "matches"),
    ("joint_torque_variation_per_s", 0.056, 0.015, "better"),
])
def test_judge_is_relative_and_respects_the_resolution(name, a, b, expected):
    assert tables.judge(name, a, b) == expected


def test_compare_lists_matches_and_wins_over_every_common_index():
    a = {n: 1.0 for n in indices.INDEX_NAMES} | {"settling_excess_s": 0.5, "rms_thrust": 17.0}
    b = dict(a, overshoot=0.5, settling_excess_s=0.6)  # 17 % worse: ISMC beats it there
    matches, beats = tables.compare(a, b)
    assert beats == ["overshoot"]
    assert "settling_excess_s" not in matches and "rms_thrust" in matches
    assert set(matches) | set(beats) | {"settling_excess_s"} == set(a)


def test_ratio_cells_mark_matches():
    assert tables.ratio_cell("overshoot", 2.0, 3.0) == "1.50 "
    assert tables.ratio_cell("overshoot", 2.0, 2.1) == "1.05="
    assert tables.ratio_cell("steady_state_joint_error", 0.0, 0.0) == "-="
    assert tables.ratio_cell("steady_state_joint_error", 0.0, 0.01) == "inf "


def test_table_prints_ratios_and_the_verdicts_say_who_beats_whom():
    six = {n: 0.05 for n in indices.INDEX_NAMES}
    ismc = dict(six, settling_excess_s=0.03)
    smc = dict(six, max_position_tracking_error=0.083, settling_excess_s=0.03)  # 66 % worse
    pid = dict(six, overshoot=0.001, settling_excess_s=0.5)
    paper = paper_tables()["table2_case1_no_disturbance"]
    text = tables.format_table(1, {"ismc": ismc, "smc": smc, "pid": pid}, paper)
    head = text.splitlines()[1]
    assert head.split()[-2:] == ["SMC/ISMC", "PID/ISMC"]
    row = next(line for line in text.splitlines() if line.startswith("max_position_tracking_error"))
    assert row.split()[-2:] == ["1.66", "1.00="]
    row = next(line for line in text.splitlines() if line.startswith("settling_excess_s"))
    assert row.split()[-2:] == ["1.00=", "16.67"] and " - " in row  # no paper value
    lines = tables.verdicts({"ismc": ismc, "smc": smc, "pid": pid})
    assert "ISMC beats SMC on: max_position_tracking_error" in lines
    assert "PID beats ISMC on: overshoot" in lines and "ISMC beats PID on: settling_excess_s" in lines
    assert not any(line.startswith("SMC matches ISMC on: max_position") for line in lines)
    worse = {n: v * 2 for n, v in ismc.items()}
    assert tables.verdicts({"ismc": ismc, "pid": worse}) == ["ISMC beats PID on every index"]
