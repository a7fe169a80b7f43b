"""One stack across three hosts: network namespaces joined by a bridge, the paper's case 1 flown.

Host A runs the router, the plant and the arm controller (``uam-sitl up --role router,sim,arm``),
host B the autopilot (``--role autopilot``: plant and router on A, GCS and API streams to C), host C
the ground station (``uam-gcs paper --case 1 --controller ismc`` against the running stack). The
flight is deterministic, so its indices and recorded series must equal a single-host flight's
(``uam-gcs paper --spawn``) byte for byte. The bus between hosts is TLS to the router (the processes
are Zenoh clients of it, ``uam_sitl.contracts.bus.session_config``), with the credentials written once
by ``uam-sitl zenoh-credentials DIR --tls --hosts <router address>`` and handed to both hosts.

The hosts are namespaces this test creates (``uamh<pid>-a`` ...), each with one veth into a fourth
namespace holding the bridge, addressed in 10.231.0.0/24: the test range exists only inside them.
Everything is removed in the fixture's teardown, also on failure. Needs root and ``ip`` with netns
support; otherwise skipped, saying why.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]

SUBNET = "10.231.0"
HOSTS = {"a": f"{SUBNET}.1", "b": f"{SUBNET}.2", "c": f"{SUBNET}.3"}
ROUTER = f"tcp/{HOSTS['a']}:7447"
ROOT = Path(__file__).resolve().parents[2]
READY_TIMEOUT_S = 90.0
FLIGHT_TIMEOUT_S = 300.0


def _run(*argv: str, check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run(list(argv), capture_output=True, text=True, timeout=30)
    if check and proc.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)}: exit {proc.returncode}: {proc.stderr.strip()}")
    return proc


def _netns_unavailable() -> str | None:
    """Why namespaces cannot be made here, or None."""
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2) to create network namespaces"
    if os.geteuid() != 0:
        return "creating network namespaces needs root"
    return None


class Hosts:
    """Three namespaces ``<prefix>-a|b|c`` and a switch namespace ``<prefix>-sw`` with a bridge; each
    host has ``eth0`` (its address in HOSTS) and ``lo``. :meth:`remove` deletes them (idempotent)."""

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix
        self.made: list[str] = []

    def ns(self, host: str) -> str:
        return f"{self.prefix}-{host}"

    def create(self) -> "Hosts":
        sw = self.ns("sw")
        self._add(sw)
        _run("ip", "-n", sw, "link", "add", "br0", "type", "bridge")
        _run("ip", "-n", sw, "link", "set", "br0", "up")
        for host, addr in HOSTS.items():
            ns = self.ns(host)
            self._add(ns)
            _run("ip", "-n", ns, "link", "add", "eth0", "type", "veth", "peer", "name", f"p-{host}", "netns", sw)
            _run("ip", "-n", sw, "link", "set", f"p-{host}", "master", "br0")
            _run("ip", "-n", sw, "link", "set", f"p-{host}", "up")
            _run("ip", "-n", ns, "addr", "add", f"{addr}/24", "dev", "eth0")
            _run("ip", "-n", ns, "link", "set", "eth0", "up")
            _run("ip", "-n", ns, "link", "set", "lo", "up")
        return self

    def _add(self, ns: str) -> None:
        _run("ip", "netns", "add", ns)
        self.made.append(ns)

    def remove(self) -> None:
        for ns in reversed(self.made):
            _run("ip", "netns", "delete", ns, check=False)
        self.made.clear()

    def command(self, host: str, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.ns(host), *argv]


class Proc:
    """A command in a namespace, its own process group, merged output kept and read by a thread."""

    def __init__(self, argv: list[str], env: dict) -> None:
        self.argv = argv
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     text=True, env=env, start_new_session=True)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def output(self, n: int = 40) -> str:
        return "\n".join(self.lines[-n:])

    def wait_line(self, prefix: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if any(line.startswith(prefix) for line in self.lines):
                return
            if self.proc.poll() is not None:
                time.sleep(0.2)  # let the reader take the last lines
                raise AssertionError(f"{' '.join(self.argv)} exited {self.proc.returncode}:\n{self.output()}")
            time.sleep(0.1)
        raise AssertionError(f"no {prefix!r} within {timeout_s} s from {' '.join(self.argv)}:\n{self.output()}")

    def stop(self, timeout_s: float = 15.0) -> int | None:
        """SIGTERM (the launcher stops its children), SIGKILL to the group if it lingers."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                pass
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            pass
        return self.proc.returncode


@pytest.fixture
def hosts():
    why = _netns_unavailable()
    if why:
        pytest.skip(why)
    h = Hosts(f"uamh{os.getpid()}")
    try:
        try:
            h.create()
        except RuntimeError as exc:
            pytest.skip(f"cannot create network namespaces here: {exc}")
        yield h
    finally:
        h.remove()


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep),
                PYTHONUNBUFFERED="1", MAVLINK20="1")


def _gcs_paper(argv_prefix: list[str], out: Path, extra: list[str], env: dict) -> subprocess.CompletedProcess:
    argv = [*argv_prefix, sys.executable, "-m", "uam_sitl.orchestration.gcs", "paper", "--case", "1",
            "--controller", "ismc", "--out", str(out), "--no-progress", *extra]
    return subprocess.run(argv, capture_output=True, text=True, env=env, timeout=FLIGHT_TIMEOUT_S,
                          stdin=subprocess.DEVNULL)


def test_case_1_flown_across_three_hosts_gives_the_single_host_indices(hosts, tmp_path):
    env = _env()
    credentials = tmp_path / "zenoh"
    made = subprocess.run([sys.executable, "-m", "uam_sitl.orchestration.cli", "zenoh-credentials", str(credentials),
                           "--tls", "--hosts", HOSTS["a"]], capture_output=True, text=True, env=env, timeout=60)
    assert made.returncode == 0, made.stdout + made.stderr
    up = [sys.executable, "-m", "uam_sitl.orchestration.cli", "up", "--controller", "ismc", "--router", ROUTER,
          "--host", HOSTS["a"], "--zenoh-credentials", str(credentials), "--zenoh-tls"]
    procs = []
    try:
        host_a = Proc(hosts.command("a", [*up, "--role", "router,sim,arm", "--speed", "max",
                                          "--run-dir", str(tmp_path / "host-a")]), env)
        procs.append(host_a)
        host_a.wait_line("READY", READY_TIMEOUT_S)
        host_b = Proc(hosts.command("b", [*up, "--role", "autopilot", "--gcs-host", HOSTS["c"],
                                          "--api-host", HOSTS["c"], "--run-dir", str(tmp_path / "host-b")]), env)
        procs.append(host_b)
        host_b.wait_line("READY", READY_TIMEOUT_S)

        flown = _gcs_paper(hosts.command("c", []), tmp_path / "across", [], env)
        assert flown.returncode == 0, f"ground station on host C:\n{flown.stdout[-3000:]}\n{flown.stderr[-3000:]}"
        assert host_a.proc.poll() is None and host_b.proc.poll() is None, host_a.output() + host_b.output()
    finally:
        codes = [p.stop() for p in procs]
    assert codes == [0, 0], "\n".join(p.output() for p in procs)
    # each host ran its own part and nothing else
    assert {p.name for p in (tmp_path / "host-a").glob("*.log")} >= {"router.log", "sim-1.log", "arm-1.log"}
    assert not (tmp_path / "host-a" / "autopilot-1.log").exists()
    assert {p.name for p in (tmp_path / "host-b").glob("*.log")} & {"router.log", "sim-1.log", "arm-1.log"} == set()
    assert "plant tcp 10.231.0.1:4560" in (tmp_path / "host-b" / "autopilot-1.log").read_text()
    assert f"listening on tls/{HOSTS['a']}:7447" in (tmp_path / "host-a" / "router.log").read_text()
    assert "TLS (mutual)" in host_b.output(200), host_b.output()

    single = _gcs_paper([], tmp_path / "single", ["--spawn"], env)
    assert single.returncode == 0, f"single-host flight:\n{single.stdout[-3000:]}\n{single.stderr[-3000:]}"
    across = (tmp_path / "across" / "indices.json").read_bytes()
    here = (tmp_path / "single" / "indices.json").read_bytes()
    assert across == here, f"across hosts:\n{across.decode()}\nsingle host:\n{here.decode()}"
    # the recorded series too, sample for sample
    assert (tmp_path / "across" / "case1_ismc.csv").read_bytes() == (tmp_path / "single" / "case1_ismc.csv").read_bytes()
    assert json.loads(across)["table2_case1_no_disturbance"]["ismc"]
