"""The `paper` disturbance: bounded, smooth from lift-off, time-varying, one definition; `none` is zero."""

from __future__ import annotations

import numpy as np
import pytest

from uam_sitl.plant import disturbance as dist
from uam_sitl.plant.plant import DISTURBANCE_CODES, step_disturbance
from uam_sitl.contracts.frames import euler_rates_to_body_rates_matrix


def test_none_is_zero_and_unknown_kind_fails():
    assert not np.any(dist.generalised_disturbance("none", 12.3, np.zeros(8)))
    assert not np.any(dist.bounds("none"))
    with pytest.raises(ValueError, match="known: none, paper"):
        dist.disturbance_parts("gusty", 1.0)


def test_paper_is_bounded_time_varying_and_of_the_documented_size():
    t, d = dist.sample("paper", 60.0, 0.005)
    b = dist.bounds("paper")
    assert np.all(np.abs(d) <= b + 1e-15)
    assert np.all(b[0:3] <= 0.5) and np.all(b[0:3] >= 0.1)  # tenths of a newton
    assert np.all(b[3:8] <= 0.01) and np.all(b[3:8] >= 1e-3)  # millinewton-metres
    assert np.all(d.std(axis=0) > 0.2 * b)  # really varies on every channel
    assert np.abs(d).max(axis=0) @ (1 / b) > 0.5 * 8  # comes near its bounds


def test_paper_starts_smoothly_at_lift_off():
    assert not np.any(dist.generalised_disturbance("paper", 0.0, np.zeros(8)))
    assert not np.any(dist.generalised_disturbance("paper", -5.0, np.zeros(8)))
    early = dist.generalised_disturbance("paper", 0.01, np.zeros(8))
    assert np.all(np.abs(early) < 1e-3 * np.maximum(dist.bounds("paper"), 1e-9) + 1e-6)


def test_generalised_force_maps_body_torque_with_w_transpose():
    q = np.array([0, 0, 1, 0.3, -0.2, 0.7, 0.1, 0.2])
    parts = dist.disturbance_parts("paper", 7.5)
    g = dist.generalised_disturbance("paper", 7.5, q)
    np.testing.assert_array_equal(g[0:3], parts.force_world)
    np.testing.assert_allclose(g[3:6], euler_rates_to_body_rates_matrix(0.3, -0.2).T @ parts.torque_body)
    np.testing.assert_array_equal(g[6:8], parts.joint)
    np.testing.assert_array_equal(g, dist.generalised_disturbance("paper", 7.5, q))


def test_gust_pulses_are_in_the_signal():
    ch, t0, dur, peak = dist.GUSTS[0]
    mid = t0 + dur / 2
    with_gust = dist.disturbance_parts("paper", mid)
    sines = sum(a * np.sin(2 * np.pi * f * mid + ph) for c, a, f, ph in dist.SINES if c == ch)
    assert with_gust.force_world[ch] == pytest.approx(sines + peak)


def test_plot_and_command_line(tmp_path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig = plt.figure()
    axes = dist.plot_disturbance(fig, "paper", 20.0)
    assert len(axes) == 3 and all(ax.lines for ax in axes)
    _, ax = plt.subplots()
    assert len(dist.plot_disturbance(ax, part="joint")[0].lines) == 2
    with pytest.raises(ValueError, match="part"):
        dist.plot_disturbance(ax)
    plt.close("all")
    out = tmp_path / "fig8.png"
    assert dist.main(["--plot", str(out), "--duration", "5"]) == 0
    assert out.stat().st_size > 1000


def test_the_compiled_paper_disturbance_is_the_python_one_bit_for_bit():
    """``plant.step_disturbance`` of the paper's kind (the plant's step in case 2) gives
    ``generalised_disturbance``'s numbers
    bit for bit: before lift-off, through the ramp, inside and at the edges of every gust, at any
    attitude."""
    rng = np.random.default_rng(7)
    edges = [t for _ch, t0, dur, _g in dist.GUSTS for t in (t0, t0 + dur, t0 + dur / 2)]
    times = [-1.0, 0.0, 1e-9, dist.T_RAMP_S, *edges, *np.arange(0.0, 50.0, 0.0137), *rng.uniform(0.0, 60.0, 2000)]
    for t_s in times:
        q = rng.normal(0.0, 0.7, 8)
        ours = step_disturbance(DISTURBANCE_CODES["paper"], float(t_s), float(q[3]), float(q[4]), np.zeros(8),
                                0.0, 1.0, 0.0, dist.PAPER_SINES, dist.PAPER_GUSTS)
        theirs = dist.generalised_disturbance("paper", float(t_s), q)
        assert ours.tobytes() == theirs.tobytes(), t_s
