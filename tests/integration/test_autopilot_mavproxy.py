"""MAVProxy (a real ground station) connects to the autopilot's GCS port and downloads its parameters.

MAVProxy runs as a daemon in its own process group, killed at the end even when the test fails.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time

import pytest

from autopilot.params import ParamStore

from .autopilot_support import BIN, AutopilotStack

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]


def _parse_parm(path) -> dict:
    out = {}
    for line in path.read_text().splitlines():
        parts = line.split()
        if len(parts) >= 2 and not line.startswith("#"):
            out[parts[0]] = float(parts[1])
    return out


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
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGTERM)
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
                p.wait(5)
            out.close()
        log = (workdir / "out.txt").read_text()
        assert "Detected vehicle 1:1" in log, log
        assert set(params) == set(expected), f"MAVProxy saved {sorted(params)}"
        assert params["ISMC_K1"] == pytest.approx(5.0)
        assert params["MIS_TAKEOFF_ALT"] == pytest.approx(2.5)
    assert "stopped (SIGTERM)" in st.log_text("autopilot")  # and it shut down cleanly
