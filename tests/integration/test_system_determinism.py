"""Determinism across runs and speeds (issue 6, item 2).

The recorded time series is what crosses the autopilot <-> plant link at every step from the arming
tick on: the four motor commands (float32 as sent) and the full-precision ODOMETRY of the same step,
with time relative to the arming tick. Two lockstep runs must give the same bits; ``--speed 1`` must
give the same flight as ``--speed max`` (5 s of it, at real time).
"""

from __future__ import annotations

import pytest

from .conftest import STEP_US, flight_series, fly_recorded, late_counters

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]

FULL_STEPS = 50_000_000 // STEP_US
SHORT_STEPS = 5_000_000 // STEP_US  # 5 s at --speed 1


def _first_difference(a: list, b: list, *runs) -> str:
    late = "; ".join(f"{r.speed} run late counters {late_counters(r.counters.get('sim-1', {}))}" for r in runs)
    for i, (x, y) in enumerate(zip(a, b)):
        if x != y:
            return f"step {i} (t = {x[0] / 1e6:.2f} s after arming): {x} != {y} ({late})"
    return f"lengths {len(a)} != {len(b)} ({late})"


def test_two_lockstep_runs_are_bit_identical(paper_flight_max, tmp_path):
    again = fly_recorded(tmp_path, speed="max", steps=FULL_STEPS + 5, timeout_s=120)
    a = flight_series(paper_flight_max.conn, FULL_STEPS)
    b = flight_series(again.conn, FULL_STEPS)
    assert len(a) == len(b) == FULL_STEPS
    assert all(o is not None for _, _, o in a), "a step without its ODOMETRY"
    # the flight moved: the series is not a constant that would compare equal trivially
    assert len({o[:3] for _, _, o in a}) > 1000
    assert a == b, _first_difference(a, b, paper_flight_max, again)


def test_speed_one_flies_the_same_flight_as_speed_max(paper_flight_max, tmp_path):
    real_time = fly_recorded(tmp_path, speed="1", steps=SHORT_STEPS + 5, timeout_s=60)
    a = flight_series(paper_flight_max.conn, SHORT_STEPS)
    b = flight_series(real_time.conn, SHORT_STEPS)
    assert len(b) == SHORT_STEPS
    assert a == b, _first_difference(a, b, paper_flight_max, real_time)
