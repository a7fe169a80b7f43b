"""Port blocks for stacks that run beside each other (tests, ``uam-gcs paper --spawn``).

``free_port_offset(instances)`` picks a ``port_offset`` and a Zenoh port such that every port of the
stack is free now and no other process holds the same block (a reservation file per block under
``$TMPDIR/uam-sitl-ports``, holding the owner's pid; a dead owner's claim is taken over).
"""

from __future__ import annotations

import contextlib
import os
import random
import socket
import threading
import time

from uam_sitl.contracts.instance import (
    API_LOCAL_BASE,
    API_REMOTE_BASE,
    GCS_LOCAL_BASE,
    GCS_PORT,
    LOOPBACK,
    SIM_TCP_BASE,
)

# Port blocks: offsets are multiples of OFFSET_STEP, so two stacks of up to 10 instances never share a
# port (the layout's families differ by 10, 30, 40, 3990, 9990 ... never a multiple of 100), and every
# port stays below the Linux ephemeral range (32768+), where the OS hands out ports. The Zenoh router
# of a block listens on ZENOH_BASE + offset, which no other block's port can equal either.
OFFSET_STEP = 100
OFFSET_SLOTS = range(2, 131)  # offsets 200 .. 13000
ZENOH_BASE = 7447
RESERVATION_DIR = os.path.join(os.environ.get("TMPDIR", "/tmp"), "uam-sitl-ports")

_handed_out: set[int] = set()  # slots given out by this process
_handed_lock = threading.Lock()
_rng = random.Random(os.getpid() ^ time.monotonic_ns())  # local RNG: spreads parallel test processes


def _port_free(port: int, kind: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind((LOOPBACK, port))
        except OSError:
            return False
    return True


def bind_error(proto: str, host: str, port: int) -> OSError | None:
    """Why a process of the stack could not bind ``proto`` (``tcp`` | ``udp``) ``host:port`` now, or
    None if it could. Binds the way the stack does: TCP with SO_REUSEADDR (the plant's server and the
    Zenoh router: a port in TIME_WAIT is usable, one that is listened on is not), UDP without (the
    autopilot's sockets: a second vehicle on a port must fail, not share its traffic)."""
    kind = socket.SOCK_STREAM if proto == "tcp" else socket.SOCK_DGRAM
    try:
        with socket.socket(socket.AF_INET, kind) as s:
            if proto == "tcp":
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((host, port))
    except OSError as exc:  # includes socket.gaierror: a host name that does not resolve
        return exc
    return None


def free_port(kind: str = "tcp") -> int:
    """A port on 127.0.0.1 that is free now (``kind`` tcp or udp), chosen by the OS."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM if kind == "tcp" else socket.SOCK_DGRAM) as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


def stack_ports(instances: int, port_offset: int) -> tuple[list[int], list[int]]:
    """(TCP ports, UDP ports) a stack of ``instances`` with ``port_offset`` binds (uam_sitl.contracts.instance layout)."""
    tcp = [SIM_TCP_BASE + i + port_offset for i in range(instances)]
    udp = [GCS_PORT + port_offset]
    for i in range(instances):
        udp += [GCS_LOCAL_BASE + i + port_offset, API_REMOTE_BASE + i + port_offset, API_LOCAL_BASE + i + port_offset]
    return tcp, udp


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _reserve(slot: int) -> bool:
    """Claim ``slot`` across processes (a file holding our pid; a dead owner's claim is taken over)."""
    os.makedirs(RESERVATION_DIR, exist_ok=True)
    path = os.path.join(RESERVATION_DIR, str(slot))
    for _ in range(2):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            try:
                with open(path) as fh:
                    owner = int(fh.read().strip() or 0)
            except (OSError, ValueError):
                owner = 0
            if owner == os.getpid():
                return True
            if owner and _pid_alive(owner):
                return False
            with contextlib.suppress(OSError):
                os.unlink(path)
            continue
        with os.fdopen(fd, "w") as fh:
            fh.write(str(os.getpid()))
        return True
    return False


def free_port_offset(instances: int = 1) -> tuple[int, int]:
    """``(port_offset, zenoh_port)`` of a port block no other test process holds and whose ports are
    all free on 127.0.0.1 now. Up to 10 instances (beyond, the default layout clashes with itself)."""
    if not 1 <= instances <= 10:
        raise ValueError(f"free_port_offset: 1..10 instances, got {instances}")
    slots = list(OFFSET_SLOTS)
    _rng.shuffle(slots)
    for reuse in (False, True):  # first fresh slots, then our own earlier ones (their stacks stopped)
        for slot in slots:
            with _handed_lock:
                if (slot in _handed_out) != reuse:
                    continue
            offset = slot * OFFSET_STEP
            zport = ZENOH_BASE + offset
            tcp, udp = stack_ports(instances, offset)
            if not _reserve(slot):
                continue
            if all(_port_free(p, socket.SOCK_STREAM) for p in tcp + [zport]) and \
                    all(_port_free(p, socket.SOCK_DGRAM) for p in udp):
                with _handed_lock:
                    _handed_out.add(slot)
                return offset, zport
    raise RuntimeError(f"no free port block for {instances} instance(s)")
