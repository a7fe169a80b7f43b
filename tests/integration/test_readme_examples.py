"""The README's examples are tests: every fenced block of "Run the stack and fly it" and the fixture
example of "Tests" runs as printed against a real stack.

Blocks are read from README.md at test time by their marker, an HTML comment
``<!-- example: NAME -->`` on the line before the fence (no second copy lives here). Only the ports
change: each stack runs on a free port block (``--port-offset``/``--zenoh-port`` appended to the
printed ``uam-sitl up`` line), and the clients' 14550 / 14540 become that block's ports.

One ``uam-sitl up`` (the README's first line) serves the MAVSDK, pymavlink and MAVProxy examples in
turn, as a user would fly them; each ends landed and disarmed. Every process is bounded and stopped.
"""

from __future__ import annotations

import contextlib
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from autopilot.params import ParamStore
from uam_sitl.contracts.instance import API_REMOTE_BASE, GCS_PORT
from uam_sitl.testing import free_port_offset

from .autopilot_support import BIN
from .mavproxy_session import MavproxySession

pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]

README = Path(__file__).resolve().parents[2] / "README.md"
SECTION = "## Run the stack and fly it"
MARKER = re.compile(r"^([ \t]*)<!-- example: ([\w-]+) -->\n\1```(\w*)\n(.*?)\n\1```", re.M | re.S)
FENCE = re.compile(r"^[ \t]*```\w", re.M)
READY_TIMEOUT_S = 120.0
SCRIPT_TIMEOUT_S = 200.0


def readme_examples(text: str) -> dict[str, tuple[str, str]]:
    """name -> (language, code without the fence's indentation) of every marked fenced block of ``text``."""
    return {m.group(2): (m.group(3), _dedent(m.group(4), m.group(1))) for m in MARKER.finditer(text)}


def _dedent(code: str, indent: str) -> str:
    return "\n".join(line[len(indent):] if line.startswith(indent) else line for line in code.split("\n")) + "\n"


def _section(text: str, heading: str) -> str:
    start = text.index(heading + "\n")
    end = text.find("\n## ", start + len(heading))
    return text[start:end if end >= 0 else len(text)]


TEXT = README.read_text()
EXAMPLES = readme_examples(TEXT)


def example(name: str) -> str:
    lang_code = EXAMPLES.get(name)
    if lang_code is None:
        pytest.fail(f"README.md has no block marked <!-- example: {name} -->")
    return lang_code[1]


def command_lines(code: str) -> list[list[str]]:
    """The shell lines of a block as argv lists (comments and blank lines dropped)."""
    return [argv for argv in (shlex.split(line, comments=True) for line in code.splitlines()) if argv]


def test_every_block_of_the_section_is_a_marked_example():
    section = _section(TEXT, SECTION)
    marked = [m.group(2) for m in MARKER.finditer(section)]
    assert len(FENCE.findall(section)) == len(marked), "a fenced block of the section has no example marker"
    assert set(marked) == {"up", "mavproxy", "mavproxy-commands", "mavsdk", "pymavlink", "paper"}
    assert "fixture" in EXAMPLES


# --- a stack started by the README's own command line ------------------------------------------------

class UpProcess:
    """``uam-sitl up ...`` as printed, on a free port block, until READY; stopped with Ctrl-C (SIGINT)."""

    def __init__(self, argv: list[str], run_dir: Path) -> None:
        assert argv[:2] == ["uam-sitl", "up"], argv
        self.offset, self.zenoh_port = free_port_offset(1)
        self.argv = [str(BIN / "uam-sitl"), *argv[1:], "--port-offset", str(self.offset),
                     "--zenoh-port", str(self.zenoh_port), "--run-dir", str(run_dir)]
        self.log_path = run_dir.parent / f"{run_dir.name}.out"
        self.proc: subprocess.Popen | None = None

    @property
    def gcs_port(self) -> int:
        return GCS_PORT + self.offset

    @property
    def api_port(self) -> int:
        return API_REMOTE_BASE + self.offset

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def start(self) -> "UpProcess":
        self._out = open(self.log_path, "w")
        self.proc = subprocess.Popen(self.argv, stdout=self._out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     start_new_session=True)
        end = time.monotonic() + READY_TIMEOUT_S
        while "READY:" not in self.log():
            if time.monotonic() > end or self.proc.poll() is not None:
                self.stop()
                pytest.fail(f"{' '.join(self.argv)} not READY:\n{self.log()}")
            time.sleep(0.2)
        return self

    def stop(self) -> int | None:
        p = self.proc
        if p is None:
            return None
        with contextlib.suppress(ProcessLookupError):
            p.send_signal(signal.SIGINT)
        try:
            p.wait(30)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
            p.wait(10)
        self._out.close()
        self.proc = None
        return p.returncode

    def ports(self, code: str) -> str:
        """``code`` with the default client ports replaced by this stack's."""
        return code.replace(str(GCS_PORT), str(self.gcs_port)).replace(str(API_REMOTE_BASE), str(self.api_port))


@pytest.fixture(scope="module")
def readme_stack(tmp_path_factory):
    """The README's first ``uam-sitl up`` line, running for the client examples."""
    first = command_lines(example("up"))[0]
    up = UpProcess(first, tmp_path_factory.mktemp("readme") / "up").start()
    try:
        yield up
    finally:
        code = up.stop()
    assert code == 0, up.log()


def run_python(code: str, tmp_path: Path, name: str) -> str:
    script = tmp_path / f"readme_{name}_example.py"  # not mavsdk.py: it would shadow the package
    script.write_text(code)
    try:
        res = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=SCRIPT_TIMEOUT_S,
                             cwd=tmp_path)
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"README {name} example did not finish in {SCRIPT_TIMEOUT_S} s: {exc.stdout} {exc.stderr}")
    assert res.returncode == 0, f"README {name} example failed:\n{res.stdout}\n{res.stderr}"
    return res.stdout


# --- the examples ------------------------------------------------------------------------------------

def test_the_second_up_line_starts_and_stops_cleanly(tmp_path):
    lines = command_lines(example("up"))
    assert len(lines) == 2
    up = UpProcess(lines[1], tmp_path / "up").start()
    assert "READY:" in up.log()
    assert up.stop() == 0, up.log()


def test_mavsdk_example(readme_stack, tmp_path):
    pytest.importorskip("mavsdk")
    out = run_python(readme_stack.ports(example("mavsdk")), tmp_path, "mavsdk")
    assert re.search(r"flying at 2\.\d m", out), out
    assert "landed" in out


def test_pymavlink_example(readme_stack, tmp_path):
    out = run_python(readme_stack.ports(example("pymavlink")), tmp_path, "pymavlink")
    flying = re.search(r"flying at (\d+\.\d+) m, mode (\w+)", out)
    assert flying and float(flying.group(1)) > 2.3, out
    landed = re.search(r"landed at (-?\d+\.\d+) m", out)
    assert landed and abs(float(landed.group(1))) < 0.2, out


# what each MAVProxy command of the README shows once it has taken effect
MAVPROXY_EFFECTS = (
    ("param show MIS_TAKEOFF_ALT", "MIS_TAKEOFF_ALT"),
    ("long DO_SET_MODE", "DO_SET_MODE: ACCEPTED"),
    ("arm throttle", "AP: armed"),
    ("takeoff", "AP: takeoff done"),
    ("long NAV_LAND", "AP: landed"),
    ("disarm", "COMPONENT_ARM_DISARM: ACCEPTED"),
)


def test_mavproxy_example(readme_stack, tmp_path):
    (argv,) = command_lines(example("mavproxy"))
    assert argv[0] == "mavproxy.py"
    commands = [line.strip() for line in example("mavproxy-commands").splitlines() if line.strip()]
    with MavproxySession(shlex.split(readme_stack.ports(shlex.join(argv[1:]))), tmp_path / "mavproxy") as mp:
        mp.wait_for(f"Received {len(ParamStore().names())} parameters", 60)
        for line in commands:
            effect = next((e for prefix, e in MAVPROXY_EFFECTS if line.startswith(prefix)), None)
            assert effect is not None, f"the test does not know what {line!r} shows"
            mp.wait_for(effect, 90, mp.send(line))
        log = mp.output()
    if "takeoff 491" in commands:  # 491 m AMSL is 3 m above home (488 m)
        done = re.search(r"AP: takeoff done at (\d+\.\d) m", log)
        assert done and float(done.group(1)) == pytest.approx(3.0, abs=0.15), log
    assert log.rstrip().count("DISARMED") >= 1, log
    assert "ERROR in command" not in log and "fence breach" not in log, log


@pytest.mark.slow
def test_paper_example(tmp_path):
    up_argv, gcs_argv = command_lines(example("paper"))
    up = UpProcess(up_argv, tmp_path / "up").start()
    try:
        assert gcs_argv[:2] == ["uam-gcs", "paper"]
        argv = [str(BIN / "uam-gcs"), *gcs_argv[1:], "--port-offset", str(up.offset), "--out", str(tmp_path / "out"),
                "--no-progress"]
        res = subprocess.run(argv, capture_output=True, text=True, timeout=400)
    finally:
        code = up.stop()
    assert res.returncode == 0, f"{res.stdout}\n{res.stderr}"
    assert code == 0, up.log()
    assert list((tmp_path / "out").rglob("indices.json")), sorted(p.name for p in (tmp_path / "out").rglob("*"))


def test_fixture_example_is_a_passing_test(tmp_path):
    test_file = tmp_path / "test_fixture_example.py"
    test_file.write_text(example("fixture"))
    res = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(test_file)],
                         capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert res.returncode == 0, f"{res.stdout}\n{res.stderr}"
    assert "1 passed" in res.stdout
