"""Helpers of the ``test_autopilot_*`` integration tests: a plant + autopilot pair as real processes on
free loopback ports, and a pymavlink client with bounded waits.

Every wait has a timeout; :class:`AutopilotStack` stops (SIGTERM, then SIGKILL) every process it
started, also when the test fails, and keeps their logs under the test's tmp_path for the report.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from uam_sitl.contracts.instance import endpoints
from uam_sitl.contracts.mav import mavlink, mavutil
from uam_sitl.testing import free_port_offset

BIN = Path(sys.executable).parent
M = mavlink
GCS_SYSID, GCS_COMPID = 255, 190


class AutopilotStack:
    """``uam-sim`` + ``uam-autopilot`` (instance 0) on a free port block; a context manager.

    zenoh: False -> the autopilot runs ``--no-zenoh`` (and needs no arm controller to arm); True -> it
    uses the bus and the caller runs a router on ``self.zenoh_router``. The plant always runs
    ``--no-zenoh`` (no arm controller in these tests: it would hold the lockstep for torques).
    autopilot_toml: extra lines of the ``[autopilot]`` section; sim: start the plant too.
    """

    def __init__(self, tmp_path: Path, *, zenoh: bool = False, speed: str = "1", autopilot_toml: str = "",
                 sim: bool = True, extra_args: tuple = (), state_dir: Path | None = None) -> None:
        self.tmp = Path(tmp_path)
        self.zenoh = zenoh
        self.speed = speed
        self.sim_enabled = sim
        self.extra_args = tuple(extra_args)
        self.offset, self.zenoh_port = free_port_offset(1)
        self.zenoh_router = f"tcp/127.0.0.1:{self.zenoh_port}"
        self.ep = endpoints(0, port_offset=self.offset, zenoh_router=self.zenoh_router)
        self.config = self.tmp / "autopilot.toml"
        lines = ["[autopilot]"]
        if not zenoh:
            lines.append("require_arm_controller = false")
        lines.append(autopilot_toml)
        self.config.write_text("\n".join(lines) + "\n")
        self.state_dir = state_dir or (self.tmp / "state")
        self.procs: dict[str, subprocess.Popen] = {}
        self._logs: list = []

    def _common(self, zenoh: bool) -> list[str]:
        args = ["--port-offset", str(self.offset), "--zenoh", self.zenoh_router]
        return args + ([] if zenoh else ["--no-zenoh"])

    def _spawn(self, name: str, argv: list[str]) -> subprocess.Popen:
        log = open(self.tmp / f"{name}.log", "ab")
        self._logs.append(log)
        p = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        self.procs[name] = p
        return p

    def start_sim(self) -> None:
        self._spawn("sim", [str(BIN / "uam-sim"), *self._common(False), "--speed", self.speed])

    def start_autopilot(self, *extra: str) -> subprocess.Popen:
        return self._spawn("autopilot", [str(BIN / "uam-autopilot"), *self._common(self.zenoh), "--config", str(self.config),
                                         "--state-dir", str(self.state_dir), *self.extra_args, *extra])

    def stop_process(self, name: str, timeout: float = 5.0) -> int | None:
        p = self.procs.pop(name, None)
        if p is None:
            return None
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        return p.returncode

    def __enter__(self) -> "AutopilotStack":
        try:
            if self.sim_enabled:
                self.start_sim()
            self.start_autopilot()
        except BaseException:
            self.close()
            raise
        return self

    def close(self) -> dict:
        codes = {}
        for name in list(self.procs)[::-1]:
            codes[name] = self.stop_process(name)
        for log in self._logs:
            log.close()
        self._logs = []
        return codes

    def __exit__(self, *exc) -> None:
        self.close()

    def log_text(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text(errors="replace")

    def client(self, link: str = "api") -> "Client":
        """A client listening where the autopilot sends (``api``: 14540+i, ``gcs``: 14550)."""
        port = self.ep.api_port if link == "api" else self.ep.gcs_port
        return Client(f"udpin:127.0.0.1:{port}", self.ep.sysid)


class Client:
    """A pymavlink connection (MAVLink 2, sysid 255 / compid 190) with bounded waits."""

    def __init__(self, url: str, target_system: int = 1) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=GCS_SYSID, source_component=GCS_COMPID,
                                               dialect="common")
        self.mav = self.conn.mav
        self.target = target_system
        self.seen: list = []  # every message received by recv_until, for later inspection
        # Telemetry keeps coming while a test is not reading: a big receive buffer keeps an answer from
        # being dropped behind it (loopback UDP drops what does not fit), and drain() empties it.
        with contextlib.suppress(OSError):
            self.conn.port.setsockopt(socket.SOL_SOCKET, getattr(socket, "SO_RCVBUFFORCE", socket.SO_RCVBUF),
                                      8 << 20)

    def drain(self) -> None:
        """Read everything already received (kept in :attr:`seen`)."""
        while True:
            m = self.conn.recv_match(blocking=False)
            if m is None:
                return
            self.seen.append(m)

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def recv_until(self, pred, timeout: float):
        """The first message for which ``pred(msg)`` is true, or None after ``timeout`` seconds."""
        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return None
            m = self.conn.recv_match(blocking=True, timeout=min(left, 0.2))
            if m is None or m.get_type() == "BAD_DATA":
                continue
            self.seen.append(m)
            if pred(m):
                return m

    def wait(self, mtype: str, timeout: float = 5.0, cond=None):
        return self.recv_until(lambda m: m.get_type() == mtype and (cond is None or cond(m)), timeout)

    def mark(self) -> int:
        """A position in :attr:`seen`; :meth:`since` searches what came after it."""
        return len(self.seen)

    def since(self, mark: int, mtype: str, cond=None) -> list:
        return [m for m in self.seen[mark:] if m.get_type() == mtype and (cond is None or cond(m))]

    def wait_since(self, mark: int, mtype: str, timeout: float = 3.0, cond=None):
        """The first ``mtype`` message after ``mark``, already received or arriving within ``timeout``."""
        got = self.since(mark, mtype, cond)
        return got[0] if got else self.wait(mtype, timeout, cond)

    def collect(self, duration: float, mtype: str | None = None, cond=None) -> list:
        """Every message (of ``mtype``, matching ``cond``) received during ``duration`` seconds."""
        out = []
        end = time.monotonic() + duration
        while time.monotonic() < end:
            m = self.conn.recv_match(blocking=True, timeout=min(0.1, max(0.0, end - time.monotonic())))
            if m is None or m.get_type() == "BAD_DATA":
                continue
            self.seen.append(m)
            if (mtype is None or m.get_type() == mtype) and (cond is None or cond(m)):
                out.append(m)
        return out

    def collect_n(self, mtype: str, n: int, timeout: float = 10.0, cond=None) -> list:
        """Up to ``n`` messages of ``mtype`` (fewer only when ``timeout`` seconds pass first)."""
        out = []
        end = time.monotonic() + timeout
        while len(out) < n and time.monotonic() < end:
            m = self.wait(mtype, end - time.monotonic(), cond)
            if m is not None:
                out.append(m)
        return out

    def heartbeat(self) -> None:
        self.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def wait_heartbeat(self, timeout: float = 20.0, cond=None):
        """HEARTBEAT of the vehicle (sysid ``target``, component 1), sending ours meanwhile."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.heartbeat()
            m = self.wait("HEARTBEAT", min(1.0, max(0.05, end - time.monotonic())),
                          lambda h: h.get_srcSystem() == self.target and h.get_srcComponent() == 1
                          and (cond is None or cond(h)))
            if m is not None:
                return m
        return None

    def command(self, cmd: int, *params, confirmation: int = 0, timeout: float = 3.0):
        """COMMAND_LONG; returns its first COMMAND_ACK (None on timeout)."""
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(self.target, 1, cmd, confirmation, *p)
        return self.wait("COMMAND_ACK", timeout, lambda a: a.command == cmd)

    def acks_for(self, cmd: int, expected: int = 1, timeout: float = 6.0, settle: float = 1.0) -> list:
        """COMMAND_ACKs of ``cmd``: waits (up to ``timeout``) for ``expected`` of them, then listens
        ``settle`` seconds more, so a surplus ACK is caught too (the machine may be slow: generous)."""
        out = []
        end = time.monotonic() + timeout
        while len(out) < expected and time.monotonic() < end:
            a = self.wait("COMMAND_ACK", end - time.monotonic(), lambda a: a.command == cmd)
            if a is not None:
                out.append(a)
        return out + self.collect(settle, "COMMAND_ACK", lambda a: a.command == cmd)

    def set_param(self, name: str, value: float, ptype: int, timeout: float = 3.0):
        from uam_sitl.contracts.mav import encode_param_value as encode_value

        self.mav.param_set_send(self.target, 1, name.encode(), encode_value(value, ptype), ptype)
        return self.wait("PARAM_VALUE", timeout, lambda p: p.param_id == name)

    def read_param(self, name: str, timeout: float = 3.0):
        self.mav.param_request_read_send(self.target, 1, name.encode(), -1)
        return self.wait("PARAM_VALUE", timeout, lambda p: p.param_id == name)

    def wait_sensors_healthy(self, bits: int, timeout: float = 20.0):
        return self.wait("SYS_STATUS", timeout, lambda s: (s.onboard_control_sensors_health & bits) == bits)


def px4_mode(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


HEALTH_BITS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
               | M.MAV_SYS_STATUS_SENSOR_GPS)
PREARM_BIT = M.MAV_SYS_STATUS_PREARM_CHECK


@contextlib.contextmanager
def healthy_client(stack: "AutopilotStack", link: str = "api"):
    """``stack.client(link)`` once it has heard the vehicle's HEARTBEAT and seen its sensors healthy."""
    with stack.client(link) as c:
        assert c.wait_heartbeat(30) is not None, stack.log_text("autopilot")
        assert c.wait_sensors_healthy(HEALTH_BITS, 30) is not None, "plant never made the sensors healthy"
        yield c


def raw_udp(port_to: int, payload: bytes, bind_port: int = 0) -> socket.socket:
    """Send ``payload`` from a fresh UDP socket; the socket is returned (caller closes it)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", bind_port))
    s.sendto(payload, ("127.0.0.1", port_to))
    return s


@contextlib.contextmanager
def zenoh_router(endpoint: str):
    """A Zenoh router session in the test process (docs/CLIENTS.md: always closed)."""
    from uam_sitl.contracts import bus

    s = bus.open_session(endpoint, mode="router")
    try:
        yield s
    finally:
        s.close()


async def until_async(agen, pred, timeout: float, what: str):
    """The first item of async generator ``agen`` (a MAVSDK subscription) with ``pred(item)``; the test
    fails after ``timeout`` s of wall time, naming ``what`` it waited for."""
    async def first():
        async for item in agen:
            if pred(item):
                return item
    try:
        return await asyncio.wait_for(first(), timeout)
    except asyncio.TimeoutError:
        pytest.fail(f"MAVSDK: timed out waiting for {what}")
