"""MAVProxy as a user runs it, for the integration tests: ``mavproxy.py`` in its own process group, its
prompt fed line by line on stdin, every output line kept with the wall time it arrived.

Every wait is bounded; :meth:`MavproxySession.close` ends MAVProxy (stdin closed, as Ctrl-D, then
SIGTERM, then SIGKILL to its process group), also when the test fails.
"""

from __future__ import annotations

import contextlib
import subprocess
import threading
import time
from pathlib import Path

import pytest

from uam_sitl.testing import stop_process_group

from .autopilot_support import BIN

MAVPROXY = BIN / "mavproxy.py"


class MavproxySession:
    """``mavproxy.py ARGS`` in ``workdir`` (its logs and mav.parm land there); a context manager."""

    def __init__(self, args: list[str], workdir: Path) -> None:
        if not MAVPROXY.exists():
            pytest.fail(f"MAVProxy is a test dependency (pyproject [test]) but {MAVPROXY} is missing")
        self.argv = [str(MAVPROXY), *args]
        self.workdir = Path(workdir)
        self.lines: list[tuple[float, str]] = []  # (monotonic s, line)
        self._lock = threading.Lock()
        self.proc: subprocess.Popen | None = None

    def __enter__(self) -> "MavproxySession":
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.started = time.monotonic()
        self.proc = subprocess.Popen(self.argv, cwd=self.workdir, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, bufsize=1, start_new_session=True)
        threading.Thread(target=self._read, daemon=True).start()
        return self

    def _read(self) -> None:
        for line in self.proc.stdout:
            with self._lock:
                self.lines.append((time.monotonic(), line.rstrip("\n")))

    def send(self, line: str) -> int:
        """Type ``line`` at the prompt; returns the output index from which its effects are looked for."""
        with self._lock:
            mark = len(self.lines)
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        return mark

    def output(self) -> str:
        with self._lock:
            return "\n".join(line for _, line in self.lines)

    def wait_for(self, text: str, timeout: float, since: int = 0) -> tuple[float, str]:
        """The first output line from index ``since`` on that contains ``text``: (arrival time, line)."""
        end = time.monotonic() + timeout
        while True:
            with self._lock:
                for t, line in self.lines[since:]:
                    if text in line:
                        return t, line
            if time.monotonic() > end or self.proc.poll() is not None:
                pytest.fail(f"MAVProxy: no {text!r} within {timeout} s; its output:\n{self.output()}")
            time.sleep(0.05)

    def close(self) -> None:
        p = self.proc
        if p is None:
            return
        with contextlib.suppress(OSError):
            p.stdin.close()  # end of input: MAVProxy exits as on Ctrl-D
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            stop_process_group(p)
        self.proc = None

    def __exit__(self, *exc) -> None:
        self.close()
