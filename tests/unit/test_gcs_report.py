"""Report outputs: indices.json in exactly the paper_tables.json layout, computed by uam_sitl.scenario.indices;
CSV round trip; the terminal table; the plots are written as PNG files."""

import json
import math

import numpy as np
import pytest

from ground_station import plots, report
from ground_station.recorder import COLUMNS, shaped_reference
from uam_sitl.scenario import indices
from uam_sitl.scenario.sequence import paper_tables, target_at

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def synthetic_series(lag_s: float = 0.3, offset: float = 0.0, step_us: int = 10_000) -> dict:
    """A flight that follows each raw target with a first-order lag (sim time since t0)."""
    t = np.arange(0, 50_000_001, step_us, dtype=np.int64)
    s = {c: np.zeros(len(t)) for c in COLUMNS}
    s["t_us"], s["t_s"] = t, t / 1e6
    state = {"x": 0.0, "y": 0.0, "z": 0.0, "yaw": 0.0, "q1": 0.0, "q2": 0.0}
    a = step_us * 1e-6 / lag_s
    for i, ti in enumerate(t):
        tgt = target_at(int(ti))
        for ch in state:
            raw = getattr(tgt, ch)
            s[f"{ch}_tgt"][i] = raw
            s[ch][i] = state[ch] + (offset if ch in ("x", "q1") else 0.0)
            state[ch] += a * (raw - state[ch])
    for ch in state:
        s[f"{ch}_ref"] = shaped_reference(t, s[f"{ch}_tgt"], 0.0, 1.0)
    return s


def test_flight_indices_are_uam_sitl_indices_of_the_recorded_columns():
    s = synthetic_series()
    ours = report.flight_indices(s)
    inp = report.indices_input(s)
    assert set(inp) == {"x", "y", "z", "yaw", "q1", "q2"}
    t, actual, shaped, raw = inp["y"]
    assert actual is s["y"] and shaped is s["y_ref"] and raw is s["y_tgt"] and t is s["t_us"]
    assert ours == indices.compute_indices(inp)
    # a steady offset on x and q1 shows up in the steady-state errors
    off = report.flight_indices(synthetic_series(offset=0.05))
    assert off["steady_state_position_error"] == pytest.approx(0.05, abs=1e-3)
    assert off["steady_state_joint_error"] == pytest.approx(0.05, abs=1e-3)


def test_indices_json_has_exactly_the_paper_schema(tmp_path):
    paper = paper_tables()
    s = synthetic_series()
    one = report.flight_indices(s)
    results = {(case, c): one for case in (1, 2) for c in ("ismc", "smc", "pid")}
    doc = report.write_indices_json(tmp_path / "indices.json", results)
    loaded = json.loads((tmp_path / "indices.json").read_text())
    assert loaded == doc
    assert list(loaded["table3_case2_disturbance"]) == ["ismc", "smc", "pid"]  # kept in the file too
    assert set(loaded) == {"table2_case1_no_disturbance", "table3_case2_disturbance"}
    assert list(doc["table2_case1_no_disturbance"]) == ["ismc", "smc", "pid"]  # the paper's order
    for key in loaded:
        assert set(loaded[key]) == set(paper[key])
        for ctrl in loaded[key]:
            # the paper's six first, then ours (no command series at the ground station: no effort)
            assert list(loaded[key][ctrl])[:6] == list(indices.INDEX_NAMES)
            assert set(indices.INDEX_NAMES) == set(paper[key][ctrl])
            assert list(loaded[key][ctrl])[6:] == list(indices.EXTRA_INDEX_NAMES)
            assert all(isinstance(v, float) and math.isfinite(v) for v in loaded[key][ctrl].values())


def test_indices_json_only_holds_what_was_flown():
    one = report.flight_indices(synthetic_series())
    doc = report.indices_document({(1, "ismc"): one})
    assert list(doc) == ["table2_case1_no_disturbance"] and list(doc["table2_case1_no_disturbance"]) == ["ismc"]
    with pytest.raises(ValueError, match="missing indices"):
        report.indices_document({(1, "ismc"): {"overshoot": 1.0}})
    with pytest.raises(ValueError, match="unknown case"):
        report.indices_document({(4, "ismc"): one})
    doc3 = report.indices_document({(3, "pid"): one, (1, "ismc"): one})
    assert list(doc3) == ["table2_case1_no_disturbance", "case3_persistent"]


def test_case3_table_has_no_paper_column():
    one = report.flight_indices(synthetic_series())
    text = report.format_table({(3, "ismc"): one, (3, "smc"): one})
    head = text.splitlines()[1]
    assert text.startswith("Case 3 (persistent") and "not in the paper" in text.splitlines()[0]
    assert "ISMC ours" in head and "paper" not in head and "SMC/ISMC" in head


def test_csv_round_trip(tmp_path):
    s = synthetic_series()
    report.write_series_csv(tmp_path / "f.csv", s)
    back = report.read_series_csv(tmp_path / "f.csv")
    assert set(back) == set(COLUMNS)
    for c in COLUMNS:
        assert np.array_equal(back[c], s[c]), c
    assert (tmp_path / "f.csv").read_text().splitlines()[0] == ",".join(COLUMNS)


def test_table_shows_ours_beside_the_papers():
    one = report.flight_indices(synthetic_series())
    text = report.format_table({(2, "pid"): one})
    assert "Case 2" in text and "Table 3" in text and "PID ours" in text and "PID paper" in text
    row = next(line for line in text.splitlines() if line.startswith("overshoot"))
    assert row.split()[-2:] == [f"{one['overshoot']:.4f}", "23.500"]  # ours beside the paper's
    both = report.format_table({(1, "ismc"): one, (1, "pid"): report.flight_indices(synthetic_series(0.8))})
    # the verdicts of uam-sitl reproduce: slower PID, same zero overshoot and steady state here; the
    # first-order responses lead the 1 s minimum-jerk reference, the slower one by less: RMS within 10 %
    lines = both.rstrip().splitlines()
    assert "  ISMC beats PID on: max_position_tracking_error, max_joint_tracking_error, settling_time_2pct, " \
        "settling_excess_s, disturbance_excursion_position, disturbance_excursion_joint" in lines
    assert lines[-1] == "  PID matches ISMC on: overshoot, steady_state_position_error, steady_state_joint_error, " \
        "max_abs_bias_position, max_abs_bias_joint, rms_position_tracking_error, rms_joint_tracking_error, " \
        "final_position_error, final_joint_error"
    assert "PID/ISMC" in lines[1]


def test_running_max_envelope_of_the_tracking_error_plot():
    t = np.arange(0, 1_000_000, 10_000, dtype=np.int64)
    v = np.zeros(len(t))
    v[10] = 1.0
    env = plots._running_max(t, v, 0.05)  # 5 samples
    assert env[10:15].tolist() == [1.0] * 5 and env[15] == 0.0 and env[9] == 0.0


def test_plots_are_written(tmp_path):
    flights = {"ismc": synthetic_series(0.2), "smc": synthetic_series(0.4), "pid": synthetic_series(0.8)}
    files = plots.plot_case(tmp_path, 1, flights)
    assert [f.name for f in files[3:]] == ["fig_case1_tracking_error.png", "fig_case1_indices.png"]
    files2 = plots.plot_case(tmp_path, 2, flights, {c: report.flight_indices(s) for c, s in flights.items()})
    assert len(files2) == 6 and files2[-1].name == "fig_case2_disturbance.png"
    assert {f.name for f in files}.isdisjoint(f.name for f in files2)
    for f in files + files2:
        data = f.read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 10_000


def test_case3_plots_are_titled_with_the_case(tmp_path, monkeypatch):
    titles = []
    real = plots._save
    monkeypatch.setattr(plots, "_save", lambda fig, path: titles.append(
        (fig._suptitle.get_text() if fig._suptitle else fig.axes[0].get_title())) or real(fig, path))
    flights = {"ismc": synthetic_series(0.2), "pid": synthetic_series(0.8)}
    files = plots.plot_case(tmp_path, 3, flights)
    assert [f.name for f in files] == ["fig_case3_trajectory3d.png", "fig_case3_pose.png", "fig_case3_joints.png",
                                       "fig_case3_tracking_error.png", "fig_case3_indices.png",
                                       "fig_case3_disturbance.png"]
    assert titles[0] == "Case 3 (persistent: 100 g payload + constant bias): 3-D trajectory"
    assert not any("paper Fig" in t for t in titles)
    assert all(f.read_bytes().startswith(PNG_MAGIC) for f in files)


def test_spawned_case3_stack_gets_the_case_s_plant_flags(tmp_path):
    from ground_station import main as gcs_main
    from uam_sitl.plant.uncertainty import parse_plant_flags
    from uam_sitl.scenario import cases

    requests = []

    class Refusing:
        def prestart(self):
            pass

        def start(self, request, run_in):
            requests.append(request)
            raise RuntimeError("no stack in a unit test")

    code = gcs_main.main(["paper", "--spawn", "--case", "3", "--controller", "pid", "--out", str(tmp_path),
                          "--no-progress"], stacks=Refusing())
    assert code == 1 and len(requests) == 1
    assert parse_plant_flags(requests[0].plant_args) == cases.plant_options(3)


def _boom(path):
    raise RuntimeError(f"cannot draw {path}")


def test_figure_pool_draws_the_same_files_in_worker_processes(tmp_path):
    flights = {"ismc": synthetic_series(0.2), "pid": synthetic_series(0.8)}
    (tmp_path / "serial").mkdir()
    (tmp_path / "pool").mkdir()
    serial = plots.plot_case(tmp_path / "serial", 2, flights)
    with plots.FigurePool(2) as pool:
        pool.submit(report.write_series_csv, (tmp_path / "pool" / "case2_ismc.csv", flights["ismc"]))
        pool.submit_case(tmp_path / "pool", 2, flights)
        assert pool._pool is not None  # drawn by forked workers, not here
    files = pool.wait()
    assert files[0] is None and [f.name for f in files[1:]] == [f.name for f in serial]
    for a, b in zip(serial, files[1:]):
        assert b.read_bytes().startswith(PNG_MAGIC) and abs(len(a.read_bytes()) - len(b.read_bytes())) < 0.05 * len(
            a.read_bytes())
    back = report.read_series_csv(tmp_path / "pool" / "case2_ismc.csv")
    assert np.array_equal(back["x"], flights["ismc"]["x"])


def test_figure_pool_raises_a_jobs_error(tmp_path):
    with pytest.raises(RuntimeError, match="cannot draw"):
        with plots.FigurePool(2) as pool:
            pool.submit(_boom, (tmp_path / "x.png",))
    with pytest.raises(RuntimeError, match="cannot draw"):
        plots.FigurePool(1).submit(_boom, (tmp_path / "y.png",))
