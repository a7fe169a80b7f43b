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


def test_excursions_after_settling_are_disturbance_not_overshoot():
    raw = np.where(TS >= 2.0, -2.0, 0.0)  # downward step of 2
    y = first_order(2.0, 0.0, -2.0, 0.1)  # in the band from 2 + 0.1 ln 50 = 2.39 s, settled by 3.39 s
    y[(TS > 4.0) & (TS < 4.5)] = -2.1  # 5 % past the target, in the step's direction, after settling
    y[(TS > 6.0) & (TS < 6.5)] = -1.7  # on the near side: unsettles
    m = indices.step_metrics({"z": (T_US, y, raw, raw)})[0]
    assert m["overshoot_pct"] == 0.0  # the first-order response itself never passes the target
    assert m["disturbance_excursion"] == pytest.approx(0.3)
    assert m["settling_s"] == pytest.approx(6.5 - 2.0, abs=0.011)  # the paper's: enters and stays
    assert m["own_settling_s"] == pytest.approx(0.1 * np.log(50), abs=0.011)
    out = indices.compute_indices({"z": (T_US, y, raw, raw)})
    assert out["overshoot"] == 0.0 and out["disturbance_excursion_position"] == pytest.approx(0.3)
    # the same excursion 0.5 s after entering the band is still the step's own response
    y2 = first_order(2.0, 0.0, -2.0, 0.1)
    y2[(TS > 2.8) & (TS < 2.9)] = -2.1
    assert indices.step_metrics({"z": (T_US, y2, raw, raw)})[0]["overshoot_pct"] == pytest.approx(5.0)


def test_known_second_order_overshoot():
    zeta, wn = 0.5, 5.0  # overshoot exp(-pi zeta / sqrt(1 - zeta^2)) = 16.30 %
    wd = wn * np.sqrt(1 - zeta ** 2)
    tau = np.clip(TS - 3.0, 0.0, None)
    y = 1 - np.exp(-zeta * wn * tau) * (np.cos(wd * tau) + zeta / np.sqrt(1 - zeta ** 2) * np.sin(wd * tau))
    raw = np.where(TS >= 3.0, 1.0, 0.0)
    y[TS < 3.0] = 0.0
    m = indices.step_metrics({"q1": (T_US, y, raw, raw)})[0]
    assert m["overshoot_pct"] == pytest.approx(100 * np.exp(-np.pi * zeta / np.sqrt(1 - zeta ** 2)), abs=0.02)
    assert m["ref_settling_s"] == 0.0  # raw step: the reference is in the band at once
    assert m["settling_excess_s"] == pytest.approx(m["own_settling_s"]) and m["settled"]


def min_jerk(t0_s, y0, y1, T):
    s = np.clip((TS - t0_s) / T, 0.0, 1.0)
    return y0 + (y1 - y0) * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)


def test_clean_min_jerk_step_with_a_known_lag_gives_the_excess_over_the_reference():
    lag = 0.15
    raw = np.where(TS >= 4.0, 1.0, 0.0)
    shaped = min_jerk(4.0, 0.0, 1.0, 2.0)
    y = np.interp(TS - lag, TS, shaped)  # the reference, 150 ms late
    m = indices.step_metrics({"x": (T_US, y, shaped, raw)})[0]
    # min-jerk enters 2 % of the step at s = 0.8651 of T (10 s^3 - 15 s^4 + 6 s^5 = 0.98)
    assert m["ref_settling_s"] == pytest.approx(2.0 * 0.8651, abs=0.011)
    assert m["settling_s"] == pytest.approx(2.0 * 0.8651 + lag, abs=0.011)
    assert m["settling_excess_s"] == pytest.approx(lag, abs=0.011)
    assert m["overshoot_pct"] == 0.0
    out = indices.compute_indices({"x": (T_US, y, shaped, raw)})
    assert out["settling_excess_s"] == pytest.approx(lag, abs=0.011)
    assert out["settling_time_2pct"] == pytest.approx(1.73 + lag, abs=0.011)
    # the phase RMS of a delayed min-jerk: sqrt(mean((s(t) - s(t - lag))^2)) over the phase
    ph = indices.phase_indices({"x": (T_US, y, shaped, raw)})
    sel = TS >= 4.0
    assert ph[1]["x"]["rms_error"] == pytest.approx(np.sqrt(np.mean((y - shaped)[sel] ** 2)))
    assert 0.0 < ph[1]["x"]["rms_error"] < lag * 1.875 / 2.0  # below lag x the peak speed 1.875 / T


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
    assert list(out) == list(indices.INDEX_NAMES + indices.EXTRA_INDEX_NAMES)  # no commands, no onset


def test_bad_input_raises_clear_errors():
    raw = np.zeros_like(TS)
    with pytest.raises(ValueError, match="strictly increasing"):
        indices.compute_indices({"x": (T_US[::-1], raw, raw, raw)})
    with pytest.raises(ValueError, match="one length"):
        indices.compute_indices({"x": (T_US, raw[:-1], raw, raw)})
    with pytest.raises(ValueError, match="no kind"):
        indices.compute_indices({"foo": (T_US, raw, raw, raw)})


def test_a_step_window_ends_at_the_next_event_of_any_channel():
    raw_q1 = np.where(TS >= 5.0, 0.5, 0.0)
    q1 = first_order(5.0, 0.0, 0.5, 0.1)
    q1[(TS >= 12.0) & (TS < 12.5)] += 0.05  # kicked when x moves at 12 s: not q1's step any more
    raw_x = np.where(TS >= 12.0, 1.0, 0.0)
    x = first_order(12.0, 0.0, 1.0, 0.1)
    series = {"q1": (T_US, q1, raw_q1, raw_q1), "x": (T_US, x, raw_x, raw_x)}
    m = {s["channel"]: s for s in indices.step_metrics(series)}
    assert m["q1"]["settling_s"] == pytest.approx(0.1 * np.log(50), abs=0.011)
    assert m["q1"]["overshoot_pct"] == 0.0
    assert indices.phase_bounds(series) == [(0, 5_000_000), (5_000_000, 12_000_000), (12_000_000, 20_000_001)]
    ph = indices.phase_indices(series)
    assert ph[2]["q1"]["disturbance_excursion"] == pytest.approx(0.05, abs=1e-9)  # no own step there
    assert "overshoot_pct" not in ph[2]["q1"] and ph[2]["x"]["overshoot_pct"] == 0.0
    assert indices.compute_indices(series)["disturbance_excursion_joint"] == pytest.approx(0.05, abs=1e-9)


def test_constant_bias_and_final_error_per_phase():
    raw_x = np.where(TS >= 10.0, 1.0, 0.0)
    x = raw_x + 0.003  # 3 mm long in both phases
    x[0] = 0.0  # on its target at sample 0, so no step there
    raw_q = np.zeros_like(TS)
    q = raw_q - 0.002
    q[0] = 0.0
    series = {"x": (T_US, x, raw_x, raw_x), "q2": (T_US, q, raw_q, raw_q)}
    ph = indices.phase_indices(series)
    assert set(ph) == {0, 1}
    assert ph[1]["x"]["bias"] == pytest.approx(0.003) and ph[1]["x"]["final_error"] == pytest.approx(0.003)
    assert ph[1]["q2"]["bias"] == pytest.approx(-0.002) and ph[1]["q2"]["final_error"] == pytest.approx(-0.002)
    assert ph[1]["q2"]["steady_error"] == pytest.approx(0.002)
    out = indices.compute_indices(series)
    assert out["max_abs_bias_position"] == pytest.approx(0.003)
    assert out["max_abs_bias_joint"] == pytest.approx(0.002)
    assert out["final_position_error"] == pytest.approx(0.003) and out["final_joint_error"] == pytest.approx(0.002)
    assert out["rms_joint_tracking_error"] == pytest.approx(0.002, rel=1e-3)


def test_chattering_square_wave_has_known_total_variation_and_rms():
    a, f = 0.5, 5.0  # +-0.5 N at 5 Hz around 17 N: 4 A f = 10 N/s; rms sqrt(17^2 + 0.5^2)
    i = np.arange(TS.size)
    thrust = 17.0 + a * np.where((i // 10) % 2 == 0, 1.0, -1.0)  # 10 samples = 0.1 s per half period
    tau = np.full(TS.size, 0.02)
    raw = np.zeros_like(TS)
    series = {"z": (T_US, raw, raw, raw)}
    ph = indices.phase_indices(series, commands={"thrust": thrust, "tau1": tau, "tau2": None})
    assert set(ph[0]) == {"z", "thrust", "tau1"}
    # 200 transitions of 2 A over the 20 s between the first and last sample
    assert ph[0]["thrust"]["variation_per_s"] == pytest.approx(4 * a * f, rel=1e-9)
    # 2001 samples: one high sample more than low ones
    assert ph[0]["thrust"]["rms"] == pytest.approx(np.sqrt(17.0 ** 2 + a ** 2), rel=1e-4)
    assert ph[0]["tau1"] == {"rms": pytest.approx(0.02), "variation_per_s": 0.0}
    out = indices.compute_indices(series, commands={"thrust": thrust, "tau1": tau})
    assert out["thrust_variation_per_s"] == pytest.approx(10.0) and out["joint_torque_variation_per_s"] == 0.0
    assert out["rms_joint_torque"] == pytest.approx(0.02) and "recovery_time_s" not in out
    with pytest.raises(ValueError, match="unknown command"):
        indices.phase_indices(series, commands={"motor": thrust})
    with pytest.raises(ValueError, match="shape"):
        indices.phase_indices(series, commands={"thrust": thrust[:-1]})


def test_recovery_after_a_disturbance_onset():
    raw = np.zeros_like(TS)
    x = np.where(TS >= 12.0, 0.05 * np.exp(-(TS - 12.0) / 0.5), 0.0)  # 5 cm kick decaying with 0.5 s
    q1 = np.where(TS >= 12.0, 0.03, 0.0)  # pushed off and never back
    y = np.where(TS >= 12.0, 0.004, 0.0)  # within the band throughout
    series = {"x": (T_US, x, raw, raw), "q1": (T_US, q1, raw, raw), "y": (T_US, y, raw, raw)}
    assert "recovery_time_s" not in indices.compute_indices(series)  # no onset given
    ph = indices.phase_indices(series, disturbance_onset_us=12_000_000)
    # back within 0.01 m for good at 0.5 ln 5 = 0.805 s after the onset
    assert ph[0]["x"]["recovery_s"] == pytest.approx(0.5 * np.log(5.0), abs=0.011) and ph[0]["x"]["recovered"]
    assert ph[0]["q1"]["recovery_s"] == pytest.approx(8.0) and not ph[0]["q1"]["recovered"]
    assert ph[0]["y"]["recovery_s"] == 0.0 and ph[0]["y"]["recovered"]
    assert indices.compute_indices(series, disturbance_onset_us=12_000_000)["recovery_time_s"] == pytest.approx(8.0)
    tight = indices.phase_indices(series, disturbance_onset_us=12_000_000,
                                  recovery_band={"position": 0.001, "joint": 0.1, "angle": 0.1})
    assert tight[0]["x"]["recovery_s"] == pytest.approx(0.5 * np.log(50.0), abs=0.011)
    assert tight[0]["q1"]["recovery_s"] == 0.0


def test_every_index_has_a_unit_and_a_resolution_and_the_paper_units_agree():
    from uam_sitl.scenario.sequence import paper_tables

    assert set(indices.UNITS) == set(indices.ALL_INDEX_NAMES) == set(indices.RESOLUTION)
    assert {n: indices.UNITS[n] for n in indices.INDEX_NAMES} == paper_tables()["indices_units"]
    assert indices.RESOLUTION["steady_state_position_error"] == 1e-4
    assert indices.RESOLUTION["settling_time_2pct"] == 0.01 and indices.RESOLUTION["overshoot"] == 0.01
