"""The campaign's pieces without a cluster: sampling, statistics, storage, bad input."""

import dataclasses
import json
import math
import socket

import numpy as np
import pyarrow.parquet as pq
import pytest

from uam_sitl.control.config import ControlConfig
from uam_sitl.orchestration.cli import main
from uam_sitl.paper.campaign import cli, runner, sampling, stats, storage
from uam_sitl.plant.plant import PlantConfig
from uam_sitl.scenario import indices


# --- sampling ---------------------------------------------------------------------------------------------

def test_samples_are_a_deterministic_prefix_of_one_seeded_generator():
    a = sampling.draw_samples(5, 7, 0.2, "bias")
    assert a == sampling.draw_samples(5, 7, 0.2, "bias")
    assert a[:3] == sampling.draw_samples(3, 7, 0.2, "bias")  # more samples keep the ones drawn
    assert a != sampling.draw_samples(5, 8, 0.2, "bias")
    assert [s.index for s in a] == [0, 1, 2, 3, 4] and len({s.noise_seed for s in a}) == 5
    for s in a:
        factors = [f for _n, f in s.param_scale] + [s.thrust_coefficient_scale, s.motor_time_constant_scale]
        assert [n for n, _f in s.param_scale] == list(sampling.SCALED_PARAMS)
        assert all(0.8 <= f <= 1.2 for f in factors) and len(set(factors)) == len(factors)
        assert np.linalg.norm(s.force_world_n) <= sampling.BIAS_FORCE_MAX_N + 1e-12
        assert np.linalg.norm(s.torque_body_nm) <= sampling.BIAS_TORQUE_MAX_NM + 1e-12
        assert all(abs(j) <= sampling.BIAS_JOINT_MAX_NM for j in s.joint_nm)
        assert s.onset_s == 0.0 and s.phase_rad == 0.0 and s.disturbance == "bias"
        assert not sampling.is_nominal(s)


def test_the_scenario_decides_what_the_plant_gets_from_the_same_draws():
    step = sampling.draw_samples(4, 3, 0.1, "step")
    slow = sampling.draw_samples(4, 3, 0.1, "slow")
    paper = sampling.draw_samples(4, 3, 0.1, "paper")
    assert [s.param_scale for s in step] == [s.param_scale for s in paper]  # same block of variates
    assert all(10.0 + 3.0 <= s.onset_s <= 40.0 + 7.0 and 3.0 <= s.onset_s % 10.0 <= 7.0 for s in step)
    assert all(0.0 <= s.phase_rad < 2 * math.pi and s.phase_rad != 0.0 for s in slow)
    assert all(s.force_world_n == (0.0, 0.0, 0.0) and s.joint_nm == (0.0, 0.0) for s in paper)
    nominal = sampling.draw_samples(2, 3, 0.0, "paper")
    assert all(sampling.is_nominal(s) for s in nominal)
    pc = sampling.plant_config_for(nominal[0], PlantConfig())
    assert pc.disturbance == "paper" and dataclasses.replace(pc, disturbance="none") == PlantConfig()


def test_a_mismatched_sample_needs_the_plant_uncertainty_options():
    s = sampling.draw_samples(1, 0, 0.2, "bias")[0]
    if not sampling.plant_options_available():
        with pytest.raises(sampling.PlantOptionsUnavailable):
            sampling.plant_config_for(s, PlantConfig())
        return
    pc = sampling.plant_config_for(s, PlantConfig())
    assert pc.disturbance == "bias" and dict(pc.uncertainty.param_scale) == dict(s.param_scale)
    assert pc.uncertainty.thrust_coefficient_scale == s.thrust_coefficient_scale
    assert pc.model == PlantConfig().model and pc.step_us == PlantConfig().step_us
    assert pc.bias.force_world_n == s.force_world_n and pc.bias.joint_nm == s.joint_nm


@pytest.mark.parametrize("n, u, scenario, match", [(0, 0.2, "bias", "samples"), (3, -0.1, "bias", "uncertainty"),
                                                    (3, 1.0, "bias", "uncertainty"), (3, 0.2, "gusty", "scenario")])
def test_bad_sampling_input_is_refused(n, u, scenario, match):
    with pytest.raises(ValueError, match=match):
        sampling.draw_samples(n, 0, u, scenario)


# --- statistics on synthetic paired data ---------------------------------------------------------------------

def test_paired_statistics_with_known_answers():
    other = np.linspace(1.0, 2.0, 10)
    st = stats.paired(0.5 * other, other, seed=1)
    assert st["wins"] == 10 and st["n"] == 10 and st["median_ratio"] == pytest.approx(0.5)
    assert st["ci95"] == pytest.approx([0.5, 0.5])
    assert st["p_value"] == pytest.approx(2 / 2**10)  # exact signed-rank test: every difference negative
    ratios = np.array([0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3])
    st = stats.paired(ratios, np.ones(11), seed=1)
    assert st["median_ratio"] == pytest.approx(0.8) and st["wins"] == 7
    lo, hi = st["ci95"]
    assert 0.3 <= lo < 0.8 < hi <= 1.3
    assert st == stats.paired(ratios, np.ones(11), seed=1)  # seeded bootstrap


def test_paired_statistics_edge_cases():
    same = stats.paired([1.0, 2.0], [1.0, 2.0])
    assert same["wins"] == 0 and same["p_value"] == 1.0 and same["median_ratio"] == 1.0
    empty = stats.paired([], [])
    assert empty == {"wins": 0, "n": 0, "median_ratio": None, "ci95": None, "p_value": None}
    gaps = stats.paired([1.0, np.nan, 3.0], [2.0, 1.0, np.inf])
    assert gaps["n"] == 1 and gaps["median_ratio"] == 0.5 and gaps["ci95"] is None
    assert stats.distribution([1.0, 2.0, np.nan, 3.0]) == {"median": 2.0, "p10": 1.2, "p90": 2.8}


def _rows(n_samples=3, controllers=("ismc", "smc"), factor=None):
    samples = sampling.draw_samples(n_samples, 0, 0.1, "bias")
    jobs = runner.make_jobs(samples, controllers, runner.Sweep(), PlantConfig(), ControlConfig(), 1_000_000)
    rows = []
    for j in jobs:
        row = runner.base_row(j)
        scale = (factor or {}).get(j.controller, 1.0)
        row.update({name: scale * (1 + j.sample.index) for name in indices.ALL_INDEX_NAMES}, status="ok")
        rows.append(row)
    return rows


def test_the_summary_has_the_documented_schema():
    import pyarrow as pa

    rows = _rows(factor={"ismc": 0.5, "smc": 1.0})
    rows[-1]["status"], rows[-1]["reason"] = "diverged", "diverged at t = 1.00 s"
    table = pa.Table.from_pylist(rows, schema=storage.SCHEMA)
    doc = stats.summary(table, 3, 0, ["ismc", "smc"])
    assert list(doc)[:5] == ["samples", "seed", "controllers", "indices", "paired"]
    assert doc["controllers"] == ["ismc", "smc"] and list(doc["paired"]) == ["ismc_vs_smc"]
    one = doc["paired"]["ismc_vs_smc"]["rms_thrust"]
    assert set(one) == {"wins", "n", "median_ratio", "ci95", "p_value"} and one["n"] == 2  # the diverged pair out
    assert one["median_ratio"] == pytest.approx(0.5) and doc["not_ok"]["smc"] == {"diverged": 1, "failed": 0}
    assert doc["indices"]["ismc"]["overshoot"]["median"] == pytest.approx(1.0)
    json.dumps(doc, allow_nan=False)  # strict JSON: no NaN
    assert "ISMC/smc" in stats.format_summary(doc)


# --- storage ----------------------------------------------------------------------------------------------

MANIFEST = {"seed": 0, "samples": 3, "scenario": "bias"}


def same_rows(a, b) -> bool:
    """Equal tables, NaN equal to NaN (the no-sweep value)."""
    return a.schema.equals(b.schema) and json.dumps(a.to_pylist()) == json.dumps(b.to_pylist())


def test_store_resumes_and_keeps_every_key_once(tmp_path):
    rows = _rows()
    store = storage.ResultStore(tmp_path)
    store.open(MANIFEST)
    for row in rows[:4]:
        store.write(row)
    store.write(rows[0])  # the same flight stored again: still one row
    (store.parts / ".leftover.123.tmp").write_bytes(b"half a part")
    again = storage.ResultStore(tmp_path)
    again.open(dict(MANIFEST, samples=5))  # more samples: the same campaign
    assert not list(again.parts.glob(".*.tmp"))
    assert again.done_keys() == {r["key"] for r in rows[:4]}
    for row in rows[4:]:
        again.write(row)
    table = again.write_results()
    assert table.column("key").to_pylist() == [r["key"] for r in rows]  # sorted by sample, controller
    assert same_rows(pq.read_table(tmp_path / storage.RESULTS), table)
    # results.parquet alone (parts gone) still counts, and merges once with a re-stored part
    for p in again.parts.glob("*.parquet"):
        p.unlink()
    third = storage.ResultStore(tmp_path)
    third.open(MANIFEST)
    assert third.done_keys() == {r["key"] for r in rows}
    third.write(rows[1])
    assert third.merged().num_rows == len(rows)


def test_store_refuses_a_corrupt_results_file_and_another_campaign(tmp_path):
    bad = tmp_path / storage.RESULTS
    bad.write_bytes(b"PAR1 this is not parquet")
    with pytest.raises(storage.CorruptResults, match="not a readable parquet"):
        storage.ResultStore(tmp_path).open(MANIFEST)
    assert bad.read_bytes() == b"PAR1 this is not parquet" and not (tmp_path / storage.PARTS).exists()
    other = tmp_path / "other"
    storage.ResultStore(other).open(MANIFEST)
    with pytest.raises(storage.CampaignMismatch, match="seed"):
        storage.ResultStore(other).open(dict(MANIFEST, seed=1))


# --- the command's bad input -----------------------------------------------------------------------------------

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("argv, flag", [
    (["--scenario", "gusty"], "--scenario"),
    (["--controllers", "ismc,lqr"], "--controllers"),
    (["--sweep", "NOPE_K=1,2"], "--sweep"),
    (["--sweep", "ISMC_K2=0.3,1e6"], "--sweep"),
    (["--samples", "0"], "--samples"),
    (["--uncertainty", "-0.1"], "--uncertainty"),
    (["--sitl", "9", "--samples", "2"], "--sitl"),
    (["--config", "/nonexistent/campaign.toml"], "--config"),
])
def test_bad_input_is_one_line_naming_the_flag_exit_2_nothing_written(tmp_path, capsys, argv, flag):
    out = tmp_path / "out"
    assert main(["campaign", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith(f"uam-sitl campaign: {flag}:"), err
    assert not out.exists()


def test_an_unreachable_scheduler_is_refused_with_nothing_written(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(cli, "CONNECT_TIMEOUT_S", 2.0)
    out = tmp_path / "out"
    argv = ["campaign", "--out", str(out), "--scenario", "paper", "--uncertainty", "0",
            "--scheduler", f"tcp://127.0.0.1:{_free_port()}"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("uam-sitl campaign: --scheduler: cannot reach"), err
    assert not out.exists()


def test_a_corrupt_results_file_in_out_is_refused_and_kept(tmp_path, capsys):
    (tmp_path / storage.RESULTS).write_bytes(b"garbage")
    assert main(["campaign", "--out", str(tmp_path), "--scenario", "paper", "--uncertainty", "0"]) == 2
    err = capsys.readouterr().err
    assert "--out:" in err and "not a readable parquet" in err
    assert (tmp_path / storage.RESULTS).read_bytes() == b"garbage" and sorted(p.name for p in tmp_path.iterdir()) \
        == [storage.RESULTS]


def test_a_sweep_retunes_the_controllers_of_each_flight():
    sweep = runner.parse_sweep("ISMC_K2=0.3,1,3", ControlConfig())
    assert sweep.points() == ((0, "ISMC_K2", 0.3), (1, "ISMC_K2", 1.0), (2, "ISMC_K2", 3.0))
    samples = sampling.draw_samples(1, 0, 0.0, "paper")
    jobs = runner.make_jobs(samples, ("ismc", "pid-matched"), sweep, PlantConfig(), ControlConfig(), 1_000_000)
    assert len({j.key for j in jobs}) == 6
    cfgs = [runner.control_config_for(j) for j in jobs]
    assert [c.ismc.k2 for c in cfgs] == [0.3, 1.0, 3.0] * 2 and cfgs[3].controller == "pid-matched"
    with pytest.raises(ValueError, match="UAM_CTRL"):
        runner.parse_sweep("UAM_CTRL=0,1", ControlConfig())
