"""MAVProxy (a real ground station) connects to the autopilot's GCS port, downloads its parameters and
flies it with its own commands, typed at its prompt as a user does.

MAVProxy runs in its own process group, killed at the end even when the test fails.
"""

from __future__ import annotations

import subprocess
import time

import pytest

from autopilot.params import ParamStore
from uam_sitl.testing import stop_process_group

from .autopilot_support import BIN, AutopilotStack
from .mavproxy_session import MavproxySession

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]


def _parse_parm(path) -> dict:
    out = {}
    for line in path.read_text().splitlines():
        parts = line.split()
        if len(parts) >= 2 and not line.startswith("#"):
            out[parts[0]] = float(parts[1])
    return out


def _exit_counters(log_text: str) -> dict:
    """The counters the autopilot logs when it stops (``name=value`` after "counters: ")."""
    line = next(line for line in log_text.splitlines() if "stopped (" in line and "counters: " in line)
    return dict(item.split("=", 1) for item in line.split("counters: ", 1)[1].split())


def test_mavproxy_connects_and_downloads_the_parameter_list(tmp_path):
    mavproxy = BIN / "mavproxy.py"
    if not mavproxy.exists():
        pytest.fail(f"MAVProxy is a test dependency (pyproject [test]) but {mavproxy} is missing")
    workdir = tmp_path / "mavproxy"
    workdir.mkdir()
    expected = ParamStore().names()
    with AutopilotStack(tmp_path) as st:
        out = open(workdir / "out.txt", "w")
        p = subprocess.Popen(
            [str(mavproxy), "--master", f"udpin:127.0.0.1:{st.ep.gcs_port}", "--daemon", "--non-interactive",
             "--state-basedir", str(workdir), "--logfile", str(workdir / "mav.tlog"),
             "--default-modules", "param,link,mode"],
            cwd=workdir, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
        try:
            parm = workdir / "mav.parm"
            end = time.monotonic() + 120
            params: dict = {}
            while time.monotonic() < end and p.poll() is None:
                if parm.exists():
                    params = _parse_parm(parm)
                    if len(params) >= len(expected):
                        break
                time.sleep(0.5)
        finally:
            stop_process_group(p, term_wait_s=10.0)
            out.close()
        log = (workdir / "out.txt").read_text()
        assert "Detected vehicle 1:1" in log, log
        assert set(params) == set(expected), f"MAVProxy saved {sorted(params)}"
        assert params["ISMC_K1"] == pytest.approx(5.0)
        assert params["MIS_TAKEOFF_ALT"] == pytest.approx(2.5)
    assert "stopped (SIGTERM)" in st.log_text("autopilot")  # and it shut down cleanly


# MAVProxy fetches @PARAM/param.pck over MAVLink FTP at its first 1 Hz parameter poll; the transfer
# itself takes milliseconds (benchmarks/bench_mavproxy.py measures the time after connect).
PARAMS_AFTER_CONNECT_S = 3.0


def test_mavproxy_flies_with_its_own_commands(tmp_path):
    """Default modules (FTP, fence, ...), commands on stdin: params, mode, arm, takeoff, land, disarm."""
    expected = len(ParamStore().names())
    with AutopilotStack(tmp_path) as st, MavproxySession(
            ["--master", f"udpin:127.0.0.1:{st.ep.gcs_port}", "--state-basedir", str(tmp_path / "mavproxy")],
            tmp_path / "mavproxy") as mp:
        t_connect, _ = mp.wait_for("Detected vehicle 1:1", 60)
        t_params, line = mp.wait_for(f"Received {expected} parameters", 30)
        assert line.endswith("(ftp)"), line  # the packed file over MAVLink FTP, not PARAM_REQUEST_LIST
        print(f"MAVProxy: {expected} parameters {t_params - t_connect:.2f} s after connect")
        assert t_params - t_connect < PARAMS_AFTER_CONNECT_S, f"parameters {t_params - t_connect:.2f} s after connect"
        _, saved = mp.wait_for(f"Saved {expected} parameters to ", 10)
        parm = mp.workdir / saved.split(" to ", 1)[1].strip()  # MAVProxy's mav.parm (relative to its cwd)
        via_ftp = parm.read_text()
        store = ParamStore()
        assert _parse_parm(parm) == pytest.approx({n: float(v) for n, v in store.values().items()}, abs=1e-6)
        # the same list as PARAM_VALUEs (PARAM_REQUEST_LIST, as QGroundControl asks): the same file
        mp.send("set param_ftp 0")
        mark = mp.send("param fetch")
        _, line = mp.wait_for(f"Received {expected} parameters", 30, mark)
        assert "(ftp)" not in line, line
        mp.wait_for(f"Saved {expected} parameters to", 10, mark)
        assert parm.read_text() == via_ftp
        mp.wait_for("AP: plant link up", 30)

        mark = mp.send("param show MIS_TAKEOFF_ALT")
        mp.wait_for("MIS_TAKEOFF_ALT  2.5", 10, mark)
        # MAVProxy's `mode NAME` cannot send a PX4 mode (pymavlink maps PX4 names to tuples, which
        # MAVProxy passes as one float: docs/CLIENTS.md); `long DO_SET_MODE 1 main sub` is PX4's own encoding
        mark = mp.send("long DO_SET_MODE 1 4 3")
        mp.wait_for("DO_SET_MODE: ACCEPTED", 10, mark)
        mark = mp.send("arm throttle")
        mp.wait_for("COMPONENT_ARM_DISARM: ACCEPTED", 10, mark)
        mp.wait_for("ARMED", 10, mark)

        mark = mp.send("takeoff 2.5")  # param7 = 2.5 m AMSL, below home: PX4 climbs to MIS_TAKEOFF_ALT
        mp.wait_for("NAV_TAKEOFF: ACCEPTED", 10, mark)
        mp.wait_for("AP: Using minimum takeoff altitude: 2.50 m", 10, mark)
        mp.wait_for("Mode TAKEOFF", 10, mark)
        mp.wait_for("AP: takeoff done", 60, mark)
        # `mode NUMBER` sends DO_SET_MODE with that base mode, read as PX4 reads base-mode flags
        mark = mp.send("mode 4")  # AUTO_ENABLED -> MISSION, denied: there is no mission
        mp.wait_for("AP: mission: no mission uploaded", 10, mark)
        mark = mp.send("mode 72")  # MANUAL_INPUT | GUIDED -> POSCTL
        mp.wait_for("DO_SET_MODE: ACCEPTED", 10, mark)
        mp.wait_for("Mode POSCTL", 10, mark)

        mark = mp.send("land")  # DO_LAND_START: no landing sequence in the (empty) mission
        mp.wait_for("command : 189, result : 6", 10, mark)
        mp.wait_for("AP: planned mission landing not available", 10, mark)
        mark = mp.send("long NAV_LAND")  # PX4's land here
        mp.wait_for("NAV_LAND: ACCEPTED", 10, mark)
        mp.wait_for("Mode LAND", 10, mark)
        mp.wait_for("AP: landed", 60, mark)
        mark = mp.send("disarm")
        mp.wait_for("DISARMED", 10, mark)
        log = mp.output()
    assert "fence breach" not in log, log
    assert "ERROR in command" not in log, log
    autopilot_log = st.log_text("autopilot")
    assert "stopped (SIGTERM)" in autopilot_log
    counters = _exit_counters(autopilot_log)
    assert counters.get("ftp.files_opened") == "1" and counters.get("params.param_lists") == "1", counters
