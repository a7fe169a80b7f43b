"""Reusable test helpers for SITL integration tests: free ports, a running stack, a MAVLink link and a
Zenoh session, all cleaned up even when the test fails.

Plain context managers (any test runner, scripts)::

    from uam_sitl.testing import running_stack, mavlink_connection, zenoh_session_for
    with running_stack(instances=2, speed="max") as stack:          # free ports picked for you
        with mavlink_connection(stack, 1) as link:                  # HEARTBEAT of sysid 2 seen
            link.mav.command_long_send(...)
        with zenoh_session_for(stack) as z:
            z.declare_subscriber(stack.endpoints(0).key_arm_torque, print)

pytest fixtures (this module is a pytest plugin, entry point ``uam_sitl``; or import the fixture
names into a test module / ``conftest.py``), each a factory whose products are stopped at teardown::

    def test_two(sitl_stack, mavlink_link, zenoh_session):
        stack = sitl_stack(instances=2, controller="pid")   # started, ready
        link = mavlink_link(stack, 0)                         # pymavlink mavutil connection
        z = zenoh_session(stack)                              # zenoh.Session on the stack's router

Ports: ``free_port_offset(instances)`` picks a ``port_offset`` and a Zenoh port such that every
port of the stack is free now and no other test process holds the same block (a reservation file per
block under ``$TMPDIR/uam-sitl-ports``), so tests run beside each other.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from uam_sitl.contracts.instance import LOOPBACK
from uam_sitl.orchestration.launcher import Stack, StackOptions
from uam_sitl.orchestration.ports import free_port, free_port_offset, stack_ports  # noqa: F401 - re-exported for tests

HEARTBEAT_TIMEOUT_S = 30.0
READY_TIMEOUT_S = 60.0


class BusSample:
    """A stand-in for a received ``zenoh.Sample`` (``payload.to_bytes()``, ``kind``, ``key_expr``), to
    drive a subscriber callback with chosen bytes in a unit test, without a session."""

    class _Payload:
        def __init__(self, data: bytes) -> None:
            self._data = data

        def to_bytes(self) -> bytes:
            return self._data

    def __init__(self, data: bytes, kind=None, key_expr: str = "test") -> None:
        self.payload = self._Payload(data)
        self.kind = kind
        self.key_expr = key_expr


def stack_options(**options) -> StackOptions:
    """StackOptions with free ports unless ``port_offset``/``zenoh_port`` are given."""
    if "port_offset" not in options or "zenoh_port" not in options:
        offset, zport = free_port_offset(options.get("instances", 1))
        options.setdefault("port_offset", offset)
        options.setdefault("zenoh_port", zport)
    return StackOptions(**options)


@contextlib.contextmanager
def running_stack(ready_timeout: float = READY_TIMEOUT_S, **options):
    """A started and ready :class:`Stack` (free ports by default); stopped on exit, also on error."""
    stack = Stack(stack_options(**options))
    try:
        stack.start()
        stack.wait_ready(ready_timeout)
        yield stack
    finally:
        stack.stop()


def wait_heartbeat(conn, sysid: int, timeout: float = HEARTBEAT_TIMEOUT_S):
    """The first HEARTBEAT from ``sysid``, component 1 on ``conn``; TimeoutError after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError(f"no HEARTBEAT from system {sysid} within {timeout} s")
        msg = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=min(left, 0.5))
        if msg is not None and msg.get_srcSystem() == sysid and msg.get_srcComponent() == 1:
            return msg


def open_mavlink(stack: Stack, instance: int = 0, link: str = "api", timeout: float = HEARTBEAT_TIMEOUT_S):
    """A pymavlink ``mavutil`` connection listening on instance ``instance``'s ``api`` port (one per
    instance) or the ``gcs`` port (shared by every instance), after its HEARTBEAT arrived. The caller
    closes it (or use :func:`mavlink_connection`)."""
    from uam_sitl.contracts.mav import GCS_COMPID, GCS_SYSID, mavutil

    ep = stack.endpoints(instance)
    port = {"api": ep.api_port, "gcs": ep.gcs_port}[link]
    conn = mavutil.mavlink_connection(f"udpin:{LOOPBACK}:{port}", source_system=GCS_SYSID,
                                      source_component=GCS_COMPID)
    try:
        wait_heartbeat(conn, ep.sysid, timeout)
    except BaseException:
        conn.close()
        raise
    return conn


@contextlib.contextmanager
def mavlink_connection(stack: Stack, instance: int = 0, link: str = "api", timeout: float = HEARTBEAT_TIMEOUT_S):
    """:func:`open_mavlink` as a context manager: the connection is closed on exit."""
    conn = open_mavlink(stack, instance, link, timeout)
    try:
        yield conn
    finally:
        conn.close()


def open_bus_session(stack_or_endpoint, role: str = "tools"):
    """A Zenoh session on a stack's router (or an endpoint string: a peer of an open bus). On a stack
    with bus credentials it is a client with ``role``'s user (default ``tools``: it may subscribe and
    query, not publish; ``plant``, ``autopilot``, ``arm``: a test acting as that role)."""
    from uam_sitl.contracts.bus import open_session

    if isinstance(stack_or_endpoint, str):
        return open_session(stack_or_endpoint)
    stack = stack_or_endpoint
    config = stack.zenoh_config_file("tools")
    if config is not None and role != "tools":
        from uam_sitl.orchestration import zenoh_security

        if stack.zenoh_credentials is None:
            raise ValueError("a session as another role needs the credentials the stack made itself")
        folder = Path(config).parent
        config = str(zenoh_security.write_role_client(stack.zenoh_credentials, folder, role,
                                                      folder / f"as-{role}.json"))
    return open_session(stack.zenoh_endpoint, config_file=config)


def stop_process_group(proc: subprocess.Popen, term_wait_s: float = 5.0, kill_wait_s: float = 5.0) -> None:
    """Stop ``proc`` and its children (started with ``start_new_session=True``): SIGTERM to its process
    group, and SIGKILL if it has not exited within ``term_wait_s``; returns once it has been reaped."""
    for sig, wait_s in ((signal.SIGTERM, term_wait_s), (signal.SIGKILL, kill_wait_s)):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)
        try:
            proc.wait(wait_s)
            return
        except subprocess.TimeoutExpired:
            continue


@contextlib.contextmanager
def zenoh_session_for(stack_or_endpoint, role: str = "tools"):
    """:func:`open_bus_session` as a context manager: closed on exit."""
    session = open_bus_session(stack_or_endpoint, role)
    try:
        yield session
    finally:
        session.close()


# --- pytest plugin ---------------------------------------------------------------------------------------
# The fixtures exist only under pytest (loaded as a plugin or imported by a conftest/test module, pytest
# is imported then); other users of the helpers above (``uam-gcs --spawn``) do not pay for importing it.
pytest = sys.modules.get("pytest")

if pytest is not None:

    @pytest.fixture
    def sitl_stack(tmp_path_factory):
        """Factory: ``sitl_stack(instances=1, ready_timeout=60, **StackOptions fields)`` starts a stack
        on free ports (logs under pytest's tmp dir unless ``run_dir`` is given), waits until it is ready
        and returns it; every stack is stopped at teardown, pass or fail."""
        stacks: list[Stack] = []

        def make(ready_timeout: float = READY_TIMEOUT_S, **options) -> Stack:
            options.setdefault("run_dir", str(tmp_path_factory.mktemp("sitl")))
            stack = Stack(stack_options(**options))
            stacks.append(stack)
            stack.start()
            stack.wait_ready(ready_timeout)
            return stack

        yield make
        for stack in reversed(stacks):
            stack.stop()

    @pytest.fixture
    def mavlink_link():
        """Factory: ``mavlink_link(stack, instance=0, link="api")`` -> a pymavlink connection that has
        seen the vehicle's HEARTBEAT; closed at teardown."""
        conns = []

        def make(stack: Stack, instance: int = 0, link: str = "api", timeout: float = HEARTBEAT_TIMEOUT_S):
            conn = open_mavlink(stack, instance, link, timeout)
            conns.append(conn)
            return conn

        yield make
        for conn in conns:
            conn.close()

    @pytest.fixture
    def zenoh_session():
        """Factory: ``zenoh_session(stack_or_endpoint, role="tools")`` -> an open zenoh.Session
        (:func:`open_bus_session`); closed at teardown."""
        sessions = []

        def make(stack_or_endpoint, role: str = "tools"):
            s = open_bus_session(stack_or_endpoint, role)
            sessions.append(s)
            return s

        yield make
        for s in sessions:
            s.close()
