"""The example plug-in (examples/uam-controller-example) installed the way a user installs one, then
used through every door: listed by ``uam-sitl controllers``, flown in-process by ``uam-sitl reproduce
--controller stsmc``, selected by ``--controller stsmc`` in a real stack whose autopilot serves its
parameters over MAVLink, and flown through the processes by ``uam-gcs paper --spawn``. A broken
plug-in on the path is skipped with one line and breaks nothing.

The package goes into a temporary ``--target`` folder (never the shared venv); that folder on
PYTHONPATH / sys.path is what makes ``importlib.metadata`` find its entry point. Every command runs
in a subprocess, except the stack test, which swaps the registry of this process for one that sees
the folder (``monkeypatch``: restored after the test) and starts fresh interpreters (no fork server:
a template started earlier in this session would not have the folder on its path).
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from uam_sitl.control import registry

pytestmark = [pytest.mark.integration, pytest.mark.timeout(900)]

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "uam-controller-example"
NAME = "stsmc"


def _setuptools_builds_wheels() -> bool:
    """Whether this interpreter can build a wheel without pip's isolated build environment
    (setuptools >= 70.1 has bdist_wheel itself; older ones need the ``wheel`` package)."""
    try:
        import setuptools
    except ImportError:
        return False
    major, minor = (int(x) for x in setuptools.__version__.split(".")[:2])
    return (major, minor) >= (70, 1) or importlib.util.find_spec("wheel") is not None


@pytest.fixture(scope="module")
def plugin_dir(tmp_path_factory) -> Path:
    """The example installed into a temporary target folder."""
    target = tmp_path_factory.mktemp("plugin-target")
    isolation = ["--no-build-isolation"] if _setuptools_builds_wheels() else []
    cmd = [sys.executable, "-m", "pip", "install", "--no-deps", *isolation, "--target", str(target), str(EXAMPLE)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert list(target.glob("uam_controller_example-*.dist-info/entry_points.txt"))
    return target


def _env(*paths: Path) -> dict:
    old = os.environ.get("PYTHONPATH")
    return dict(os.environ, PYTHONUNBUFFERED="1",
                PYTHONPATH=os.pathsep.join([*map(str, paths), *([old] if old else [])]))


def _run(args, env, timeout=400.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, env=env, timeout=timeout)


def test_controllers_command_lists_the_plugin_and_skips_a_broken_one(plugin_dir, tmp_path):
    # a second distribution on the path whose module does not import
    broken = tmp_path / "broken"
    (broken / "broken_ctrl-0.1.dist-info").mkdir(parents=True)
    (broken / "broken_ctrl-0.1.dist-info" / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-ctrl\n"
                                                                   "Version: 0.1\n")
    (broken / "broken_ctrl-0.1.dist-info" / "entry_points.txt").write_text(
        "[uam_sitl.controllers]\nbroken = broken_ctrl:CONTROLLER\n")
    (broken / "broken_ctrl.py").write_text("raise ImportError('this plug-in is broken on purpose')\n")
    proc = _run(["-m", "uam_sitl.orchestration.cli", "controllers"], _env(plugin_dir, broken), 120)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert any(line.split()[:2] == ["4", NAME] for line in lines), proc.stdout
    k1 = next(line for line in lines if line.split()[:1] == ["STW_K1"])
    assert k1.split()[1:4] == ["5", "[0,", "100]"]
    assert "UAM_CTRL" in proc.stdout and "4 STSMC" in proc.stdout
    assert "skipped plug-ins:" in proc.stdout and "this plug-in is broken on purpose" in proc.stdout
    warnings = [line for line in proc.stderr.splitlines() if "controller plug-in skipped" in line]
    assert len(warnings) == 1 and "broken" in warnings[0]
    doc = json.loads(_run(["-m", "uam_sitl.orchestration.cli", "controllers", "--json"], _env(plugin_dir), 120).stdout)
    entry = next(c for c in doc["controllers"] if c["name"] == NAME)
    assert entry["index"] == 4 and {p["name"] for p in entry["params"]} >= {"STW_K1", "STW_ATT_W"}
    assert doc["skipped"] == []


@pytest.fixture(scope="module")
def reproduced(plugin_dir, tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    """``uam-sitl reproduce --controller stsmc --case both`` run once: (its --out folder, the process)."""
    out = tmp_path_factory.mktemp("reproduce")
    proc = _run(["-m", "uam_sitl.orchestration.cli", "reproduce", "--controller", NAME, "--case", "both",
                 "--out", str(out)], _env(plugin_dir))
    return out, proc


def test_reproduce_flies_the_plugin_in_process_and_it_tracks(reproduced):
    out, proc = reproduced
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "STSMC ours" in proc.stdout
    doc = json.loads((out / "indices.json").read_text())
    for case in ("table2_case1_no_disturbance", "table3_case2_disturbance"):
        ix = doc[case][NAME]
        assert all(math.isfinite(v) for v in ix.values())
        # the bounds the ISMC meets in the tests of the built-in laws, with room: it tracks, it settles
        assert ix["max_position_tracking_error"] < 0.02 and ix["max_joint_tracking_error"] < 0.05
        assert ix["steady_state_position_error"] < 0.01 and ix["steady_state_joint_error"] < 0.02
        assert ix["settling_time_2pct"] < 5.0
    assert (out / f"series_case1_{NAME}.npz").exists()


def test_a_stack_flies_the_plugin_and_serves_its_parameters(plugin_dir, monkeypatch, sitl_stack, mavlink_link):
    from uam_sitl.contracts.mav import mavlink

    monkeypatch.syspath_prepend(str(plugin_dir))
    monkeypatch.setenv("PYTHONPATH", _env(plugin_dir)["PYTHONPATH"])
    monkeypatch.setattr(registry, "_default", registry.Registry.from_entry_points())
    assert registry.index_of(NAME) == 4
    stack = sitl_stack(controller=NAME, speed="max", fork_server=False)
    link = mavlink_link(stack)
    sysid = stack.endpoints(0).sysid

    def read(name: str, timeout: float = 10.0):
        link.mav.param_request_read_send(sysid, 1, name.encode(), -1)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = link.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
            if msg is not None and msg.param_id == name:
                return msg
        pytest.fail(f"no PARAM_VALUE {name} within {timeout} s")

    ctrl = read("UAM_CTRL")
    assert ctrl.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", ctrl.param_value))[0] == 4  # INT32 sent bytewise (PX4)
    k1 = read("STW_K1")
    assert k1.param_value == pytest.approx(5.0) and k1.param_type == mavlink.MAV_PARAM_TYPE_REAL32
    link.mav.param_set_send(sysid, 1, b"STW_K1", 6.0, mavlink.MAV_PARAM_TYPE_REAL32)
    deadline = time.monotonic() + 10
    while True:  # the echo of the set
        msg = link.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
        if msg is not None and msg.param_id == "STW_K1":
            break
        assert time.monotonic() < deadline, "no PARAM_VALUE answer to the PARAM_SET"
    assert msg.param_value == pytest.approx(6.0)
    log = (stack.run_dir / "arm-1.log").read_text()
    assert "controller plug-in skipped" not in log
    for child in stack.children.values():
        assert child.running(), f"{child.name} exited"


def test_gcs_paper_flies_the_plugin_through_the_processes(plugin_dir, reproduced, tmp_path):
    from tests.integration.test_gcs_paper import ABS_FLOOR, REL_TOL
    from uam_sitl.scenario.indices import INDEX_NAMES

    out = tmp_path / "gcs"
    proc = _run(["-m", "uam_sitl.orchestration.gcs", "paper", "--spawn", "--case", "1", "--controller", NAME,
                 "--out", str(out), "--no-progress"], _env(plugin_dir))
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    ix = json.loads((out / "indices.json").read_text())["table2_case1_no_disturbance"][NAME]
    assert all(math.isfinite(v) for v in ix.values())
    assert ix["max_position_tracking_error"] < 0.05 and ix["steady_state_position_error"] < 0.01
    assert ix["max_joint_tracking_error"] < 0.1
    assert (out / f"case1_{NAME}.tlog").exists() and (out / f"case1_{NAME}.csv").exists()
    # the processes fly the plug-in as the in-process loop does (the test of the built-in laws' rule)
    ref = json.loads((reproduced[0] / "indices.json").read_text())["table2_case1_no_disturbance"][NAME]
    bad = {k: (ix[k], ref[k]) for k in INDEX_NAMES if abs(ix[k] - ref[k]) > max(REL_TOL * abs(ref[k]), ABS_FLOOR[k])}
    assert not bad, f"flown vs in-process beyond 10 %: {bad}"
