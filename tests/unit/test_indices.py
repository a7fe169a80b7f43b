"""uam_sitl.scenario.indices on synthetic signals whose indices are known in closed form."""

import numpy as np
import pytest

from uam_sitl.scenario import indices

T_US = np.arange(0, 20_000_001, 10_000, dtype=np.int64)  # 0..20 s at 100 Hz
TS = T_US * 1e-6


def first_order(t0_s, y0, y1, tau):
    """y0 -> y1 first-order response starting at t0 (no overshoot; settles at tau ln 50)."""
    y = np.full_like(TS, y0)
    m = TS >= t0_s
    y[m] = y1 + (y0 - y1) * np.exp(-(TS[m] - t0_s) / tau)
    return y


def test_first_order_step_settling_and_no_overshoot():
    raw = np.where(TS >= 5.0, 1.0, 0.0)
    y = first_order(5.0, 0.0, 1.0, 0.2)
    m = indices.step_metrics({"x": (T_US, y, raw, raw)})
    assert len(m) == 1 and m[0]["settled"]
    # |y - 1| <= 0.02 from t - 5 = 0.2 ln 50 = 0.7824 s on, sampled at 10 ms
    assert m[0]["settling_s"] == pytest.approx(0.2 * np.log(50), abs=0.011)
    assert m[0]["overshoot_pct"] == 0.0


def test_overshoot_of_a_known_peak_in_step_direction_only():
    raw = np.where(TS >= 2.0, -2.0, 0.0)  # downward step of 2
    y = first_order(2.0, 0.0, -2.0, 0.1)
    y[(TS > 4.0) & (TS < 4.5)] = -2.1  # 5 % past the target, in the step's direction
    y[(TS > 6.0) & (TS < 6.5)] = -1.7  # on the near side: not overshoot, but unsettles
    m = indices.step_metrics({"z": (T_US, y, raw, raw)})[0]
    assert m["overshoot_pct"] == pytest.approx(5.0)
    assert m["settling_s"] == pytest.approx(6.5 - 2.0, abs=0.011)


def test_step_at_sample_zero_from_actual_and_unsettled_window():
    raw = np.full_like(TS, 1.0)
    y = np.where(TS < 19.0, 0.5, 1.0)  # off target until 19 s
    y[0] = 0.0
    m = indices.step_metrics({"q1": (T_US, y, raw, raw)})[0]
    assert m["size"] == 1.0 and m["settling_s"] == pytest.approx(19.0)
    y2 = np.full_like(TS, 0.5)
    y2[0] = 0.0
    m2 = indices.step_metrics({"q1": (T_US, y2, raw, raw)})[0]
    assert not m2["settled"] and m2["settling_s"] == pytest.approx(20.0)


def test_tracking_error_excludes_own_transient_and_uses_shaped_reference():
    raw = np.where(TS >= 5.0, 1.0, 0.0)
    shaped = np.clip((TS - 5.0), 0.0, 1.0)  # a 1 s ramp
    y = shaped.copy()
    y[(TS >= 5.0) & (TS < 5.9)] += 0.5  # inside the transient: ignored
    y[(TS >= 8.0) & (TS < 8.1)] += 0.03  # after it: counted, against the shaped reference
    y2 = np.zeros_like(TS)
    y2[(TS >= 5.2) & (TS < 5.3)] = 0.04  # joint kicked by the x move: counted (not its own step)
    series = {"x": (T_US, y, shaped, raw), "q1": (T_US, y2, y2 * 0, y2 * 0)}
    out = indices.compute_indices(series)
    assert out["max_position_tracking_error"] == pytest.approx(0.03)
    assert out["max_joint_tracking_error"] == pytest.approx(0.04)
    assert indices.excursion_during(series, ["q1"], ["x"]) == pytest.approx(0.04)


def test_steady_state_error_is_mean_over_last_window_of_each_segment():
    raw_x = np.where(TS >= 10.0, 1.0, 0.0)
    x = raw_x + np.where(TS < 10.0, 0.01, 0.004)  # 1 cm off in segment 1, 4 mm in segment 2
    x[(TS >= 3.0) & (TS < 4.0)] += 0.5  # outside the last 2 s of segment 1: no effect
    q = np.zeros_like(TS) + 0.002
    out = indices.compute_indices({"x": (T_US, x, raw_x, raw_x), "q2": (T_US, q, q * 0, q * 0)})
    assert out["steady_state_position_error"] == pytest.approx(0.01)
    assert out["steady_state_joint_error"] == pytest.approx(0.002)
    assert set(out) == set(indices.INDEX_NAMES)


def test_bad_input_raises_clear_errors():
    raw = np.zeros_like(TS)
    with pytest.raises(ValueError, match="strictly increasing"):
        indices.compute_indices({"x": (T_US[::-1], raw, raw, raw)})
    with pytest.raises(ValueError, match="one length"):
        indices.compute_indices({"x": (T_US, raw[:-1], raw, raw)})
    with pytest.raises(ValueError, match="no kind"):
        indices.compute_indices({"foo": (T_US, raw, raw, raw)})
