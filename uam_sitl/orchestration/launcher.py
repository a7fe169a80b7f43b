"""``uam-sitl up``: a Zenoh router and N vehicle stacks (plant, autopilot, arm controller) as processes.

The logic is the :class:`Stack` class, used by ``uam-sitl up``, by ``uam-gcs paper --spawn`` and by the
test fixtures (``uam_sitl.testing``)::

    with Stack(StackOptions(instances=2, speed="max")) as stack:   # start() + stop()
        stack.wait_ready(30)                 # every process's liveliness token is seen
        ep = stack.endpoints(0)              # uam_sitl.contracts.instance.Endpoints of instance 0

Processes are plain subprocesses of the same interpreter (``python -m <module>``); the launcher never
holds a Zenoh session while it starts them (docs/CLIENTS.md, "Zenoh": never fork with a session open). Instance ``i``
has system id ``i + 1``, ports ``uam_sitl.contracts.instance.endpoints(i, port_offset=...)`` and keys
``uam/<i+1>/...``. Every process writes its stdout+stderr to ``<run_dir>/<name>.log``
(``router``, ``sim-1``, ``autopilot-1``, ``arm-1``, ...); each autopilot gets a fresh parameter
directory ``<run_dir>/state-<S>`` so no persisted parameters leak into a spawned stack.

Starting: every address the stack's processes bind is tried first (:meth:`Stack.binds`); one that is
taken ends ``start()`` with :class:`AddressInUse` (one line: the address, whose it is, the option that
moves it; ``uam-sitl up`` exits 2) before anything starts. The vehicle processes start once their own
router has said it listens, so no process joins another stack's bus. ``StackOptions`` may name only
a part of a stack (``uam-sitl up --role``) and the addresses of the rest (INTERFACES.md, "Across hosts").
The bus is authenticated by default: ``start()`` writes the run's credentials into
``<run_dir>/zenoh/`` and gives each process its ``--zenoh-config`` (``zenoh_security``;
:meth:`Stack.zenoh_config_file`).

Stopping: SIGTERM to the vehicle processes, then to the router, SIGKILL to whatever is left after
``stop_timeout_s`` (5 s). On Linux each child also gets SIGTERM if the launcher dies
(``PR_SET_PDEATHSIG``), so a killed test run leaves nothing behind. Call ``start()``/``stop()`` from
the same thread: that signal follows the thread that started the child.
"""

from __future__ import annotations

import argparse
import atexit
import dataclasses
import errno
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import weakref
from dataclasses import dataclass
from pathlib import Path

from uam_sitl.control import registry
from uam_sitl.orchestration import forkserver
from uam_sitl.contracts.config import ConfigError, default_run_dir, load_config
from uam_sitl.contracts.speed import parse_speed
from uam_sitl.contracts.instance import LOOPBACK, Endpoints, endpoints, split_endpoint
from uam_sitl.orchestration.ports import bind_error
from uam_sitl.plant.uncertainty import (DISTURBANCE_KINDS, add_plant_arguments, parse_plant_flags, plant_flags,
                                        plant_options_from_args)
from uam_sitl.scenario import cases

log = logging.getLogger("uam_sitl.orchestration.launcher")

PROCESS_KINDS = ("sim", "autopilot", "arm")  # per instance, started in this order
ROLES = ("router",) + PROCESS_KINDS  # what ``uam-sitl up --role`` may start (one part of a stack per host)
MODULES = {  # process kind -> module run with ``python -m``
    "router": "uam_sitl.orchestration.router",
    "sim": "uam_sitl.sim.main",
    "autopilot": "autopilot.main",
    "arm": "arm_controller.main",
}
DISTURBANCES = DISTURBANCE_KINDS
ZENOH_PORT = 7447
TAIL_LINES = 20


class StackError(RuntimeError):
    """A stack that cannot start or become ready; the message names the process and shows its log tail."""


class AddressInUse(StackError):
    """An address the stack would bind is taken (or not this host's): one line naming it and the
    option that moves it. Raised before any process starts."""


@dataclass(frozen=True)
class StackOptions:
    """What ``uam-sitl up`` starts (TOML ``[launcher]`` for the same fields, command line over it).

    instances: number of vehicles (sysids 1..N); controller, disturbance, speed: passed to the
    processes (``--speed`` 1 | factor | max); config: TOML file given to every process; run_dir:
    the log folder (default ``runs/<timestamp>/``); port_offset: shifts every MAVLink/TCP port;
    zenoh_port: the router's TCP port on 127.0.0.1; processes: which kinds to start per instance;
    extra_args: ``((kind, (arg, ...)), ...)`` appended to that kind's command line;
    plant_args: ``uam-sim`` plant flags (``uam_sitl.plant.uncertainty.plant_flags``: bias, payload,
    mismatch; a ``--disturbance`` among them overrides ``disturbance``), checked here; noise_seed,
    odometry_noise: the plant's sensor noise (``uam-sim --noise-seed N [--odometry-noise]``);
    stop_timeout_s: wall-clock bound of ``stop()`` before SIGKILL; orphan_guard: children get
    SIGTERM if the launcher dies (Linux); fork_server: start the processes as forks of a warmed-up
    template (``uam_sitl.orchestration.forkserver``; Linux; ~0.9 s of start-up CPU less per process, and ~15 %
    shorter lockstep steps) instead of fresh interpreters (``[launcher] fork_server = false``).

    Across hosts (``uam-sitl up --role ...``): start_router: whether this launcher starts the router
    (False: the processes join the one at ``router``); router: the router's endpoint
    (``tcp/ADDR:PORT``; default ``tcp/127.0.0.1:<zenoh_port>``), listened on by the router and
    connected to by every process; host: the plant's address (it listens there, the autopilot
    connects there); gcs_host, api_host: where the autopilot sends its GCS / offboard-API streams
    (default ``host``); udp_bind: local address of the autopilot's UDP sockets
    (``uam_sitl.contracts.instance.Endpoints``).

    The bus (``uam_sitl.orchestration.zenoh_security``): zenoh_auth: every process joins with its
    role's credentials under the access rules, written per run into ``<run_dir>/zenoh/`` (False: an
    open bus, ``--zenoh-open``); zenoh_tls: the links are TLS (mutual, a per-run CA; endpoints
    ``tls/ADDR:PORT``); zenoh_credentials: a folder written by ``uam-sitl zenoh-credentials`` to use
    instead of fresh credentials (every host of a stack spread over hosts holds the same set).

    MAVLink signing: mavlink_key: key file (``uam-sitl keygen``) every autopilot signs its GCS and API
    links with (``uam-autopilot --mavlink-key``); api_link_unsigned: leave the API link unsigned (MAVSDK).
    """

    instances: int = 1
    controller: str = "ismc"
    disturbance: str = "none"
    speed: str = "1"
    config: str | None = None
    run_dir: str | None = None
    port_offset: int = 0
    zenoh_port: int = ZENOH_PORT
    log_level: str = "INFO"
    processes: tuple = PROCESS_KINDS
    extra_args: tuple = ()
    plant_args: tuple = ()
    noise_seed: int | None = None
    odometry_noise: bool = False
    stop_timeout_s: float = 5.0
    orphan_guard: bool = True
    fork_server: bool = True
    start_router: bool = True
    router: str | None = None
    host: str = LOOPBACK
    gcs_host: str | None = None
    api_host: str | None = None
    udp_bind: str | None = None
    zenoh_auth: bool = True
    zenoh_tls: bool = False
    zenoh_credentials: str | None = None
    mavlink_key: str | None = None
    api_link_unsigned: bool = False

    def __post_init__(self) -> None:
        if not 1 <= self.instances <= 254:
            raise ValueError(f"instances must be 1..254, got {self.instances}")
        if not registry.is_controller(self.controller):
            raise ValueError(f"controller must be one of {', '.join(registry.controller_names())}, "
                             f"got {self.controller!r}")
        if self.disturbance not in DISTURBANCES:
            raise ValueError(f"disturbance must be one of {', '.join(DISTURBANCES)}, got {self.disturbance!r}")
        parse_speed(str(self.speed))
        parse_plant_flags(self.plant_args)
        if self.odometry_noise and self.noise_seed is None:
            raise ValueError("odometry_noise needs noise_seed (--odometry-noise needs --noise-seed)")
        if not 0 < self.zenoh_port < 65536:
            raise ValueError(f"zenoh_port must be 1..65535, got {self.zenoh_port}")
        unknown = set(self.processes) - set(PROCESS_KINDS)
        if unknown:
            raise ValueError(f"processes: unknown kind(s) {sorted(unknown)}; known {PROCESS_KINDS}")
        if self.stop_timeout_s <= 0:
            raise ValueError(f"stop_timeout_s must be > 0, got {self.stop_timeout_s}")
        if self.router is not None:
            split_endpoint(self.router)
        if (self.zenoh_tls or self.zenoh_credentials) and not self.zenoh_auth:
            raise ValueError("zenoh_tls and zenoh_credentials need zenoh_auth (--zenoh-open turns them off)")
        if self.api_link_unsigned and not self.mavlink_key:
            raise ValueError("api_link_unsigned needs a key (--api-link-unsigned needs --mavlink-key)")

    @property
    def signing_summary(self) -> str:
        """One line: which MAVLink links are signed (printed at start-up)."""
        if not self.mavlink_key:
            return "MAVLink signing: off (GCS and API links unsigned; --mavlink-key FILE signs them)"
        api = "UNSIGNED (--api-link-unsigned)" if self.api_link_unsigned else "signed"
        return f"MAVLink signing: key {self.mavlink_key}; GCS link signed, API link {api}"

    @property
    def router_listen(self) -> str:
        """The endpoint the router listens on (``tls/`` on a TLS bus)."""
        endpoint = self.router or f"tcp/{LOOPBACK}:{self.zenoh_port}"
        return "tls/" + endpoint.partition("/")[2] if self.zenoh_tls else endpoint

    @property
    def zenoh_endpoint(self) -> str:
        """The endpoint every process connects to: the router's (a router on every interface,
        ``0.0.0.0``, is reached on loopback by the processes beside it)."""
        proto, host, port = split_endpoint(self.router_listen)
        return f"{proto}/{LOOPBACK}:{port}" if host == "0.0.0.0" else self.router_listen


@dataclass(frozen=True)
class Bind:
    """One address a process of the stack binds: protocol (``tcp`` | ``udp``), host, port, whose it is
    (``plant of instance 0``), the option that moves its port and the one that sets its address."""

    proto: str
    host: str
    port: int
    owner: str
    hint: str
    address_option: str

    def problem(self, exc: OSError) -> str:
        """The one line that says this address cannot be had, and what to pass instead."""
        where = f"{self.proto.upper()} {self.host}:{self.port} ({self.owner})"
        if getattr(exc, "errno", None) == errno.EADDRINUSE:
            return f"{where} is in use: pass {self.hint}"
        what = exc.strerror or str(exc)
        return f"{where} cannot be bound ({what}): pass {self.address_option} with an address of this host"


@dataclass
class Child:
    """One started process: its name (``sim-1``), kind, instance (None for the router), command and log."""

    name: str
    kind: str
    instance: int | None
    argv: list
    log_path: Path
    popen: "subprocess.Popen | forkserver.ForkedProcess | None" = None
    reported: bool = False  # its death was already reported by poll_dead()
    log_start: int = 0  # size of its log before it started (a run folder may be reused)

    @property
    def pid(self) -> int | None:
        return self.popen.pid if self.popen else None

    @property
    def returncode(self) -> int | None:
        return self.popen.poll() if self.popen else None

    def running(self) -> bool:
        return self.popen is not None and self.popen.poll() is None


def _signal_note(returncode: int | None) -> str:
    """`` (SIGKILL)`` for a process ended by a signal (a negative exit code), else ''."""
    if returncode is None or returncode >= 0:
        return ""
    try:
        return f" ({signal.Signals(-returncode).name})"
    except ValueError:
        return f" (signal {-returncode})"


def _read_from(path, offset: int) -> str:
    """Text of file ``path`` from byte ``offset`` on ('' if it does not exist)."""
    try:
        with open(path, "rb") as fh:
            fh.seek(offset)
            return fh.read().decode("utf-8", "replace")
    except OSError:
        return ""


def log_tail(path, lines: int = TAIL_LINES) -> str:
    """The last ``lines`` lines of the text file ``path`` ('' if it does not exist)."""
    try:
        with open(path, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - 64 * 1024))
            data = fh.read().decode("utf-8", "replace")
    except OSError:
        return ""
    return "\n".join(data.splitlines()[-lines:])


def _guarded_argv(module: str, args: list, parent_pid: int, title: str | None = None) -> list:
    """``python -c`` that sets PR_SET_PDEATHSIG = SIGTERM, exits if the parent is already gone, then
    runs ``module`` as ``__main__`` with ``args`` (one interpreter, no extra exec). SIGUSR1 makes the
    child dump every thread's Python stack into its log (``kill -USR1 PID`` on a hung process).
    ``title``: the process's name (PR_SET_NAME, as a forked child is named; ``ps``, ``pgrep``)."""
    code = (
        "import ctypes, faulthandler, os, runpy, signal, sys\n"
        f"ctypes.CDLL(None, use_errno=True).prctl(1, {int(signal.SIGTERM)}, 0, 0, 0)\n"
        + (f"ctypes.CDLL(None).prctl(15, {title.encode()[:15]!r}, 0, 0, 0)\n" if title else "")
        + "faulthandler.register(signal.SIGUSR1, all_threads=True)\n"
        f"os.getppid() == {parent_pid} or sys.exit(3)\n"
        f"sys.argv = [{module!r}] + sys.argv[1:]\n"
        f"runpy.run_module({module!r}, run_name='__main__', alter_sys=True)\n"
    )
    return [sys.executable, "-c", code, *args]


_LIVE_STACKS: "weakref.WeakSet[Stack]" = weakref.WeakSet()


@atexit.register
def _stop_live_stacks() -> None:  # last resort: an interpreter that exits stops what it started
    for stack in list(_LIVE_STACKS):
        try:
            stack.stop()
        except Exception:  # noqa: BLE001
            pass


class Stack:
    """A router plus ``options.instances`` vehicle stacks. No I/O in the constructor.

    ``start()`` creates the run folder and starts the processes (router first, waiting until it
    accepts TCP connections); ``wait_ready(timeout)`` waits until every process's liveliness token
    is seen; ``stop()`` ends them all; ``endpoints(i)`` gives instance i's addresses; ``alive()``
    tells whether every process still runs; ``poll_dead()`` reports each death once.
    """

    def __init__(self, options: StackOptions | None = None) -> None:
        self.options = options or StackOptions()
        self.run_dir: Path | None = Path(self.options.run_dir) if self.options.run_dir else None
        self.children: dict[str, Child] = {}
        self._lock = threading.Lock()
        self._started = False
        self.zenoh_credentials = None  # zenoh_security.Credentials made for this run (None: given or open)
        self._bus_files: dict = {}  # process name -> its --zenoh-config

    # --- addresses -------------------------------------------------------------------------------------
    def endpoints(self, instance: int) -> Endpoints:
        if not 0 <= instance < self.options.instances:
            raise IndexError(f"instance {instance} not in this stack (0..{self.options.instances - 1})")
        o = self.options
        return endpoints(instance, port_offset=o.port_offset, zenoh_router=o.zenoh_endpoint, host=o.host,
                         gcs_host=o.gcs_host, api_host=o.api_host, udp_bind=o.udp_bind)

    @property
    def zenoh_endpoint(self) -> str:
        return self.options.zenoh_endpoint

    def endpoint_table(self) -> str:
        """The table ``uam-sitl up`` prints: per instance its sysid, ports and Zenoh keys."""
        rows = [("inst", "sysid", "sim tcp", "GCS udp (local)", "API udp (local)", "zenoh keys")]
        for i in range(self.options.instances):
            ep = self.endpoints(i)
            gcs_host, api_host = ep.gcs_target[0], ep.api_target[0]
            rows.append((str(i), str(ep.sysid), f"{ep.host}:{ep.sim_port}",
                         f"{gcs_host}:{ep.gcs_port} ({ep.gcs_local_port})",
                         f"{api_host}:{ep.api_port} ({ep.api_local_port})", f"{ep.ns}/{{arm/state,arm/torque,"
                         f"arm/setpoint,vehicle/state,alive/*}}"))
        widths = [max(len(r[c]) for r in rows) for c in range(len(rows[0]))]
        lines = ["  ".join(cell.ljust(w) for cell, w in zip(r, widths)).rstrip() for r in rows]
        lines.insert(1, "  ".join("-" * w for w in widths))
        started = [k for k in ROLES if (k == "router" and self.options.start_router) or k in self.options.processes]
        lines.append(f"zenoh router: {self.zenoh_endpoint}   here: {', '.join(started)}   logs: {self.run_dir}")
        lines.append(self.bus_summary())
        lines.append("MAVLink: a GCS listens on udp GCS port (QGC/MAVProxy: udpin:0.0.0.0:PORT), "
                     "MAVSDK on the API port (udpin://0.0.0.0:PORT)")
        lines.append(self.options.signing_summary)
        return "\n".join(lines)

    # --- command lines ---------------------------------------------------------------------------------
    def _extra(self, kind: str) -> list:
        out: list = []
        for k, args in self.options.extra_args:
            if k == kind:
                out.extend(str(a) for a in args)
        return out

    def command(self, kind: str, instance: int | None = None) -> list:
        """The arguments (after the module) of process ``kind`` of ``instance``."""
        o = self.options
        security = self._bus_files.get(kind if instance is None else f"{kind}-{instance + 1}")
        bus_args = ["--zenoh-config", str(security)] if security else []
        if kind == "router":
            return ["--listen", o.router_listen, "--log-level", o.log_level] + bus_args
        common = ["--instance", str(instance), "--port-offset", str(o.port_offset), "--zenoh", o.zenoh_endpoint,
                  "--log-level", o.log_level] + bus_args
        if o.host != LOOPBACK:
            common += ["--host", o.host]
        for option, value in (("--gcs-host", o.gcs_host), ("--api-host", o.api_host), ("--udp-bind", o.udp_bind)):
            if value is not None and kind == "autopilot":
                common += [option, value]
        if o.config:
            common += ["--config", str(o.config)]
        if kind == "sim":
            args = common + ["--speed", str(o.speed), "--disturbance", o.disturbance] + [str(a) for a in o.plant_args]
            if o.noise_seed is not None:
                args += [f"--noise-seed={o.noise_seed}"] + (["--odometry-noise"] if o.odometry_noise else [])
        elif kind == "autopilot":
            args = common + ["--controller", o.controller, "--state-dir", str(self._state_dir(instance))]
            if o.mavlink_key:
                args += ["--mavlink-key", str(o.mavlink_key)] + (["--api-link-unsigned"] if o.api_link_unsigned else [])
        elif kind == "arm":
            args = common + ["--controller", o.controller]
        else:
            raise ValueError(f"unknown process kind {kind!r}")
        return args + self._extra(kind)

    def _state_dir(self, instance: int) -> Path:
        return self.run_dir / f"state-{instance + 1}"

    def _report_reused_state(self, instance: int) -> None:
        """Say (WARNING) which parameters a reused run folder's autopilot will carry over; UAM_CTRL
        is left out, ``--controller`` sets it."""
        from autopilot.params import PARAMS_FILE, decode_file

        path = self._state_dir(instance) / PARAMS_FILE
        if not path.exists():
            return
        try:
            values = decode_file(path)
        except ValueError as exc:
            log.warning("%s is unusable (%s): the autopilot moves it aside and uses the defaults", path, exc)
            return
        values.pop("UAM_CTRL", None)
        if values:
            log.warning("reused run folder: autopilot %d carries over %s (from %s)", instance + 1,
                        " ".join(f"{n}={v:g}" for n, v in sorted(values.items())), path)

    # --- addresses it binds ----------------------------------------------------------------------------
    def binds(self) -> list[Bind]:
        """Every address a process of this stack binds, the router's first."""
        o = self.options
        vehicle_hint = "--port-offset N" + (" (or --zenoh-port P for the router)" if o.start_router else "")
        out = []
        if o.start_router:
            _, host, port = split_endpoint(o.router_listen)
            out.append(Bind("tcp", host, port, "Zenoh router",
                            "--router tcp/ADDR:PORT" if o.router else "--zenoh-port P (or --port-offset N for the "
                                                                      "vehicles' ports)", "--router tcp/ADDR:PORT"))
        for i in range(o.instances):
            ep = self.endpoints(i)
            if "sim" in o.processes:
                out.append(Bind("tcp", ep.host, ep.sim_port, f"plant of instance {i}", vehicle_hint, "--host"))
            if "autopilot" in o.processes:
                for port, link in ((ep.gcs_local_port, "GCS"), (ep.api_local_port, "API")):
                    out.append(Bind("udp", ep.udp_bind_host, port, f"{link} link of autopilot {i}", vehicle_hint,
                                    "--udp-bind"))
        return out

    def check_addresses(self) -> None:
        """Raise :class:`AddressInUse` for the first address of :meth:`binds` that cannot be bound now."""
        for b in self.binds():
            exc = bind_error(b.proto, b.host, b.port)
            if exc is not None:
                raise AddressInUse(b.problem(exc))

    # --- life cycle ------------------------------------------------------------------------------------
    def start(self, router_timeout_s: float = 10.0) -> "Stack":
        """Check every address the stack binds (:class:`AddressInUse`, nothing started), create the run
        folder, start the router (and wait until it says it listens), then every vehicle process.
        Raises StackError (after stopping what it started) if the router does not come up: no vehicle
        process starts before its own router listens, so none joins another stack's bus."""
        if self._started:
            raise StackError("stack already started")
        self.check_addresses()
        # a fresh install compiles its kernels once here, not in three processes racing their deadlines
        from uam_sitl.orchestration.warmup import ensure_compiled

        ensure_compiled(echo=lambda text: log.warning("%s", text))
        if self.run_dir is None:
            self.run_dir = default_run_dir()
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self._prepare_bus()
        (log.info if self.options.zenoh_auth else log.warning)("%s", self.bus_summary())
        self._started = True
        _LIVE_STACKS.add(self)
        try:
            if self.options.start_router:
                self._spawn("router", "router", None)
                self._wait_router(router_timeout_s)
            for i in range(self.options.instances):
                self._state_dir(i).mkdir(parents=True, exist_ok=True)
                self._report_reused_state(i)
                for kind in PROCESS_KINDS:
                    if kind in self.options.processes:
                        self._spawn(f"{kind}-{i + 1}", kind, i)
        except BaseException:
            self.stop()
            raise
        log.info("stack started in %s: %s", self.run_dir, ", ".join(f"{c.name}[{c.pid}]" for c in self.children.values()))
        return self

    # --- the bus's credentials (uam_sitl.orchestration.zenoh_security) ---------------------------------
    def _prepare_bus(self) -> None:
        """Each process's ``--zenoh-config``: fresh credentials written into ``<run_dir>/zenoh/``, or
        those of ``zenoh_credentials``; none on an open bus."""
        from uam_sitl.orchestration import zenoh_security as zs

        o = self.options
        if not o.zenoh_auth:
            self._bus_files = {}
            return
        names = zs.process_names(o.instances)
        if o.zenoh_credentials:
            folder = Path(o.zenoh_credentials)
            files = {n: zs.config_path(folder, n) for n in names}
            wanted = [n for n in names if n == zs.TOOLS or (n == zs.ROUTER and o.start_router)
                      or n.rsplit("-", 1)[0] in o.processes]  # this host's part and the readiness check
            missing = [str(files[n]) for n in wanted if not files[n].is_file()]
            if missing:
                raise StackError(f"--zenoh-credentials {folder}: no {', '.join(missing)} "
                                 f"(uam-sitl zenoh-credentials {folder} --instances {o.instances} writes them)")
            if (folder / zs.CA_CERT).is_file() != o.zenoh_tls:
                raise StackError(f"--zenoh-credentials {folder}: written {'with' if not o.zenoh_tls else 'without'} "
                                 f"--tls; pass {'--zenoh-tls' if not o.zenoh_tls else 'credentials made with --tls'}")
            self._bus_files = files
        else:
            self.zenoh_credentials = zs.generate(o.instances, tls=o.zenoh_tls,
                                                 hosts=(split_endpoint(o.router_listen)[1],))
            self._bus_files = zs.write(self.zenoh_credentials, self.run_dir / "zenoh")

    def zenoh_config_file(self, process: str = "tools") -> str | None:
        """The ``--zenoh-config`` of ``process`` (``router``, ``sim-1``, ..., ``tools``: a client that
        observes); None on an open bus."""
        path = self._bus_files.get(process)
        return None if path is None else str(path)

    def bus_summary(self) -> str:
        """The start-up line that says how the bus is protected."""
        o = self.options
        if not o.zenoh_auth:
            return "zenoh bus: OPEN (--zenoh-open): any process that reaches the router or a peer may join and publish"
        folder = o.zenoh_credentials or self.run_dir / "zenoh"  # where _prepare_bus finds or writes them
        return (f"zenoh bus: authenticated users, access control (default deny)"
                f"{', TLS (mutual)' if o.zenoh_tls else ''}; credentials in {folder}")

    def _spawn(self, name: str, kind: str, instance: int | None) -> Child:
        module = MODULES[kind]
        args = self.command(kind, instance)
        log_path = self.run_dir / f"{name}.log"
        log_start = log_path.stat().st_size if log_path.exists() else 0
        env = dict(os.environ, PYTHONUNBUFFERED="1", MAVLINK20="1")
        # The router is a fresh interpreter while the fork server's template has not forked yet (the
        # first stack): it needs none of the template's programs or kernels, and so it listens while
        # the template loads, which the vehicle processes then start from at once. Once the template
        # has loaded, the router is forked from it too: ~0.05 s to listen instead of ~0.6 s.
        forked = kind != "router" or forkserver.loaded()
        if self.options.fork_server and forkserver.available() and forked:
            popen = forkserver.ForkedProcess(module, args, log_path, env, title=f"uam-{name}")
            argv = popen.args
        else:
            if self.options.orphan_guard and sys.platform.startswith("linux"):
                argv = _guarded_argv(module, args, os.getpid(), title=f"uam-{name}")
            else:
                argv = [sys.executable, "-m", module, *args]
            with open(log_path, "ab") as fh:
                popen = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=fh, stderr=subprocess.STDOUT,
                                         env=env, close_fds=True)
        child = Child(name, kind, instance, argv, log_path, popen, log_start=log_start)
        with self._lock:
            self.children[name] = child
        log.debug("started %s pid %d: %s %s", name, popen.pid, module, " ".join(args))
        return child

    def _wait_router(self, timeout_s: float) -> None:
        """Until our router has said it listens (its log's ready line) and accepts TCP. A port that
        accepts is not enough: another stack's router may hold it, and our processes would join it."""
        from uam_sitl.orchestration.router import READY_LINE

        router = self.children["router"]
        _, host, port = split_endpoint(self.zenoh_endpoint)
        deadline = time.monotonic() + timeout_s
        while True:
            if not router.running():
                bind = self.binds()[0]
                exc = bind_error(bind.proto, bind.host, bind.port)
                if exc is not None:  # taken between the check and the router's start
                    raise AddressInUse(bind.problem(exc))
                raise StackError(self.describe_death(router, "the Zenoh router exited at start"))
            if READY_LINE in _read_from(router.log_path, router.log_start):
                try:
                    with socket.create_connection((host, port), timeout=0.2):
                        return
                except OSError:
                    pass
            if time.monotonic() > deadline:
                raise StackError(f"the Zenoh router did not listen on {self.options.router_listen} within "
                                 f"{timeout_s} s\n" + log_tail(router.log_path))
            time.sleep(0.02)

    def restart(self, name: str) -> Child:
        """Start process ``name`` (``arm-1``, ...) again with the same command line, after it ended."""
        old = self.children[name]
        if old.running():
            raise StackError(f"{name} is still running (pid {old.pid})")
        return self._spawn(name, old.kind, old.instance)

    def send_signal(self, name: str, sig: int = signal.SIGKILL) -> None:
        """Send ``sig`` to process ``name`` (fault tests: kill one process in flight)."""
        child = self.children[name]
        if child.running():
            child.popen.send_signal(sig)

    def expected_tokens(self) -> list[str]:
        """The liveliness keys of every vehicle process (``uam/S/alive/<kind>``)."""
        return [self.endpoints(i).key_alive(kind) for i in range(self.options.instances)
                for kind in PROCESS_KINDS if kind in self.options.processes]

    def wait_ready(self, timeout: float = 30.0, cancel=None) -> None:
        """Wait until every vehicle process's liveliness token is seen on the router (a real signal,
        no sleeps). Raises StackError naming the process if one dies or the timeout passes, or if
        ``cancel()`` (optional callable) returns True (e.g. a SIGINT while starting)."""
        from uam_sitl.contracts.bus import open_session

        expected = set(self.expected_tokens())
        deadline = time.monotonic() + timeout
        seen: set[str] = set()
        with open_session(self.zenoh_endpoint, config_file=self.zenoh_config_file()) as session:
            while True:
                for child in list(self.children.values()):
                    if not child.running():
                        raise StackError(self.describe_death(child, "a process exited while the stack started"))
                try:
                    for reply in session.liveliness().get(f"{self.endpoints(0).key_prefix}/*/alive/*",
                                                          timeout=0.2):
                        if reply.ok is not None:
                            seen.add(str(reply.ok.key_expr))
                except Exception as exc:  # noqa: BLE001 - not connected yet: retry
                    log.debug("liveliness query failed: %s", exc)
                missing = expected - seen
                if cancel is not None and cancel():
                    raise StackError("start cancelled")
                if not missing:
                    alive = [c.name for c in self.children.values() if c.running()]
                    log.info("stack ready: %d processes alive (%s); %d liveliness tokens seen", len(alive),
                             ", ".join(alive), len(expected))
                    return
                if time.monotonic() > deadline:
                    raise StackError(f"stack not ready after {timeout} s: no liveliness token from "
                                     f"{', '.join(sorted(missing))}\n"
                                     + "\n".join(f"--- {c.name} (pid {c.pid}) log tail:\n{log_tail(c.log_path, 8)}"
                                                 for c in self.children.values()))
                time.sleep(0.05)

    def alive(self) -> bool:
        """True while every started process runs."""
        return self._started and all(c.running() for c in self.children.values())

    def poll_dead(self) -> list[Child]:
        """The processes that ended since the last call (each reported once)."""
        out = []
        with self._lock:
            for c in self.children.values():
                if not c.reported and c.popen is not None and c.popen.poll() is not None:
                    c.reported = True
                    out.append(c)
        return out

    def describe_death(self, child: Child, what: str = "exited") -> str:
        return (f"{what}: {child.name} (pid {child.pid}) exit code {child.returncode}{_signal_note(child.returncode)}; "
                f"last lines of {child.log_path}:\n{log_tail(child.log_path)}")

    def cpu_seconds(self) -> dict[str, float]:
        """CPU time (user + system, s) used so far by each running process (Linux /proc)."""
        out = {}
        tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
        for c in list(self.children.values()):
            if not c.running():
                continue
            try:
                with open(f"/proc/{c.pid}/stat") as fh:
                    fields = fh.read().rsplit(")", 1)[1].split()
                out[c.name] = (int(fields[11]) + int(fields[12])) / tick
            except (OSError, IndexError, ValueError):
                continue
        return out

    def stop(self) -> dict[str, int | None]:
        """SIGTERM every vehicle process, then the router; SIGKILL what is left after
        ``stop_timeout_s``. Returns ``{name: exit code}``. Idempotent."""
        with self._lock:
            children = list(self.children.values())
        if not self._started:
            return {c.name: c.returncode for c in children}
        cpu = self.cpu_seconds()
        if cpu:
            log.info("CPU time used (s): %s", ", ".join(f"{k} {v:.2f}" for k, v in cpu.items()))
        total = self.options.stop_timeout_s
        deadline = time.monotonic() + total
        vehicles = [c for c in children if c.kind != "router"]
        routers = [c for c in children if c.kind == "router"]
        for group, share in ((vehicles, 0.7), (routers, 1.0)):
            for c in group:
                if c.running():
                    try:
                        c.popen.send_signal(signal.SIGTERM)
                    except ProcessLookupError:
                        pass
            group_deadline = time.monotonic() + max(0.0, deadline - time.monotonic()) * share
            for c in group:
                try:
                    c.popen.wait(timeout=max(0.0, group_deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
        for c in children:
            if c.running():
                log.warning("%s (pid %d) did not stop within %.1f s of SIGTERM: SIGKILL", c.name, c.pid, total)
                c.popen.kill()
            if c.popen is not None:
                try:
                    c.popen.wait(timeout=2.0)
                except subprocess.TimeoutExpired:  # pragma: no cover - SIGKILL does not fail
                    pass
        self._started = False
        _LIVE_STACKS.discard(self)
        return {c.name: c.returncode for c in children}

    def __enter__(self) -> "Stack":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


# --- uam-sitl up ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class LauncherConfig:
    """TOML ``[launcher]``: defaults of ``uam-sitl up`` (the command line overrides them)."""

    instances: int = 1
    controller: str = "ismc"
    disturbance: str = "none"
    speed: str = "1"
    port_offset: int = 0
    zenoh_port: int = ZENOH_PORT
    ready_timeout_s: float = 60.0
    stop_timeout_s: float = 5.0
    fork_server: bool = True  # processes forked from a warmed-up template (StackOptions.fork_server)
    zenoh_auth: bool = True  # bus credentials and access rules (StackOptions.zenoh_auth; --zenoh-open)


def add_arguments(parser) -> None:
    parser.add_argument("--instances", "-n", type=int, default=None, help="number of vehicles (default 1)")
    parser.add_argument("--controller", choices=registry.controller_names(), default=None,
                        help="flight and joint law (default ismc; plug-ins: uam-sitl controllers)")
    parser.add_argument("--case", choices=tuple(str(c) for c in cases.CASES), default=None,
                        help="start the plant of this case of uam-gcs paper (3: payload + bias; the flags below "
                             "override its options)")
    add_plant_arguments(parser)  # --disturbance, bias, payload and mismatch: passed on to uam-sim
    parser.add_argument("--noise-seed", type=int, default=None, metavar="N",
                        help="sensor noise on, seeded N, passed on to uam-sim")
    parser.add_argument("--odometry-noise", action="store_true",
                        help="with --noise-seed: noise on ODOMETRY too, the autopilot's state source")
    parser.add_argument("--speed", default=None, help="sim speed: 1 (real time), a factor F, or max (default 1)")
    parser.add_argument("--config", default=None, help="TOML file given to every process (also [launcher])")
    parser.add_argument("--run-dir", default=None, help="folder of every process's log (default runs/<timestamp>/)")
    parser.add_argument("--port-offset", type=int, default=None, help="shift every MAVLink/TCP port by N")
    parser.add_argument("--zenoh-port", type=int, default=None, help=f"Zenoh router TCP port (default {ZENOH_PORT})")
    parser.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    parser.add_argument("--on-death", choices=ON_DEATH, default="stop",
                        help="when a process dies: stop the whole stack and exit 1 (default), or keep the rest running")
    add_bus_arguments(parser)
    hosts = parser.add_argument_group("across hosts", "one part of a stack per host (INTERFACES.md, 'Across hosts')")
    hosts.add_argument("--role", type=parse_roles, default=None, metavar="ROLE[,ROLE...]",
                       help=f"what to start here: {', '.join(ROLES)} or all (default all)")
    hosts.add_argument("--router", default=None, metavar="tcp/ADDR:PORT",
                       help="the Zenoh router's endpoint: the router (role router) listens there, every process "
                            "connects there (default tcp/127.0.0.1:<zenoh port>)")
    hosts.add_argument("--host", default=None, metavar="ADDR",
                       help="the plant's address: it listens there (role sim), the autopilot connects there "
                            "(role autopilot) (default 127.0.0.1)")
    hosts.add_argument("--gcs-host", default=None, metavar="ADDR",
                       help="where the autopilot sends its GCS stream, UDP 14550 (default --host)")
    hosts.add_argument("--api-host", default=None, metavar="ADDR",
                       help="where the autopilot sends its offboard API stream, UDP 14540+I (default --host)")
    hosts.add_argument("--udp-bind", default=None, metavar="ADDR",
                       help="local address of the autopilot's UDP sockets (default --host if loopback, else 0.0.0.0)")
    signing = parser.add_argument_group("MAVLink signing", "docs/SECURITY.md, 'MAVLink 2 signing'")
    signing.add_argument("--mavlink-key", default=None, metavar="FILE",
                         help="sign the autopilots' GCS and API links with this key file (uam-sitl keygen FILE)")
    signing.add_argument("--api-link-unsigned", action="store_true",
                         help="with --mavlink-key, leave the API link unsigned (MAVSDK cannot sign)")
    parser.add_argument("--view", action="store_true",
                        help="stream every vehicle's telemetry to a Rerun viewer (extra 'view'; ground_station.view)")
    parser.add_argument("--record", default=None, metavar="FILE.rrd",
                        help="write every vehicle's telemetry as a Rerun recording (open it with: rerun FILE.rrd)")


def add_bus_arguments(parser) -> None:
    """How the Zenoh bus is protected (docs/SECURITY.md; uam_sitl.orchestration.zenoh_security)."""
    bus = parser.add_argument_group("bus security", "Zenoh credentials and access rules: on unless --zenoh-open")
    bus.add_argument("--zenoh-open", action="store_true", default=None,
                     help="an open bus: no credentials, no access rules (also [launcher] zenoh_auth = false)")
    bus.add_argument("--zenoh-tls", action="store_true",
                     help="TLS (mutual, a per-run CA) on every Zenoh link; the router's endpoint becomes tls/ADDR:PORT")
    bus.add_argument("--zenoh-credentials", default=None, metavar="DIR",
                     help="use the credentials in DIR (uam-sitl zenoh-credentials DIR) instead of fresh ones: "
                          "every host of a stack spread over hosts gets the same set")


def parse_roles(text: str) -> tuple[str, ...]:
    """``"router,sim,arm"`` -> those roles in start order; ``"all"`` -> every role."""
    names = [n.strip() for n in str(text).split(",") if n.strip()]
    if names == ["all"]:
        return ROLES
    unknown = [n for n in names if n not in ROLES]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"roles are {', '.join(ROLES)} or all, got {text!r}")
    return tuple(r for r in ROLES if r in names)


def _open_view(args, instances: int):
    """``--view``/``--record``: the Rerun recording of the vehicles (``ground_station.view``). Raises
    ``ground_station.view.ViewUnavailable``."""
    from ground_station.view import open_recording

    return open_recording(args.view, args.record, [f"uam_{i + 1}" for i in range(instances)])


def _start_view(recording, stack: "Stack"):
    """A ``ground_station.view.TelemetryWatcher`` on every instance's GCS link (a listener beside the
    user's ground station), started; None without a recording."""
    if recording is None:
        return None
    from ground_station.view import TelemetryWatcher

    from uam_sitl.contracts.signing import read_key_file

    vehicles = {ep.sysid: (ep.host, ep.gcs_local_port)
                for ep in (stack.endpoints(i) for i in range(stack.options.instances))}
    key = read_key_file(stack.options.mavlink_key) if stack.options.mavlink_key else None
    return TelemetryWatcher(recording, vehicles, signing_key=key).start()


def _stop_view(watcher, recording) -> None:
    if watcher is not None:
        watcher.stop()
    if recording is not None:
        from ground_station.view import close_recording

        close_recording(recording)


def options_from_args(args) -> tuple[StackOptions, LauncherConfig]:
    """StackOptions from the ``[launcher]`` section of ``--config`` overridden by the command line."""
    cfg = load_config(args.config, LauncherConfig, "launcher")
    cfg = dataclasses.replace(cfg, **{k: getattr(args, k) for k in
                                      ("instances", "controller", "disturbance", "speed", "port_offset", "zenoh_port")
                                      if getattr(args, k, None) is not None})
    roles = getattr(args, "role", None) or ROLES
    addresses = {k: getattr(args, k) for k in ("gcs_host", "api_host", "udp_bind") if getattr(args, k, None)}
    if getattr(args, "host", None):
        addresses["host"] = args.host
    try:
        opts = StackOptions(instances=cfg.instances, controller=cfg.controller, disturbance=cfg.disturbance,
                            speed=str(cfg.speed), config=args.config, run_dir=args.run_dir,
                            port_offset=cfg.port_offset, zenoh_port=cfg.zenoh_port, log_level=args.log_level,
                            stop_timeout_s=cfg.stop_timeout_s, fork_server=cfg.fork_server,
                            start_router="router" in roles, processes=tuple(k for k in PROCESS_KINDS if k in roles),
                            router=getattr(args, "router", None), plant_args=plant_args_from_args(args),
                            noise_seed=getattr(args, "noise_seed", None),
                            odometry_noise=bool(getattr(args, "odometry_noise", False)),
                            zenoh_auth=cfg.zenoh_auth and not getattr(args, "zenoh_open", None),
                            zenoh_tls=bool(getattr(args, "zenoh_tls", False)),
                            zenoh_credentials=getattr(args, "zenoh_credentials", None),
                            mavlink_key=getattr(args, "mavlink_key", None),
                            api_link_unsigned=bool(getattr(args, "api_link_unsigned", False)),
                            **addresses)
        if opts.mavlink_key:
            # imported here: it loads pymavlink (~0.5 s), which `uam-sitl up` needs only with a key
            from uam_sitl.contracts.signing import read_key_file

            read_key_file(opts.mavlink_key)  # a key file that cannot be used stops here, not in each autopilot
    except ValueError as exc:
        raise ConfigError(f"{args.config}:[launcher] or options: {exc}" if args.config else str(exc)) from exc
    return opts, cfg


def plant_args_from_args(args) -> tuple:
    """The ``uam-sim`` plant flags of ``--case`` and the plant options (``--disturbance`` is the
    StackOptions field, not among them unless ``--case`` sets it); ValueError naming the flag."""
    case = getattr(args, "case", None)
    base = cases.plant_options(int(case)) if case is not None else {}
    options = plant_options_from_args(args, base)
    if case is None:
        options.pop("disturbance", None)
    return tuple(plant_flags(options))


ON_DEATH = ("stop", "keep")  # what `uam-sitl up` does when a process dies (--on-death)


def run(args) -> int:
    from uam_sitl.contracts.logutil import StopFlag, flush_logs, setup_logging

    setup_logging("launcher", args.log_level)
    try:
        opts, cfg = options_from_args(args)
    except ConfigError as exc:
        print(f"uam-sitl up: {exc}", file=sys.stderr)
        return 2
    recording = None
    if getattr(args, "view", False) or getattr(args, "record", None):
        from ground_station.view import ViewUnavailable

        try:
            recording = _open_view(args, opts.instances)
        except ViewUnavailable as exc:  # no extra, or no viewer
            print(f"uam-sitl up: {exc}", file=sys.stderr)
            return 2
    stop = StopFlag().install()
    stack = Stack(opts)
    try:
        stack.start()
    except AddressInUse as exc:  # no vehicle process was started (start() stopped a router it began)
        print(f"uam-sitl up: {exc}", file=sys.stderr, flush=True)
        return 2
    except StackError as exc:
        log.error("%s", exc)
        stack.stop()
        flush_logs()
        return 1
    try:
        launcher_log = logging.FileHandler(stack.run_dir / "launcher.log")
        launcher_log.setFormatter(logging.getLogger().handlers[0].formatter)
        logging.getLogger().addHandler(launcher_log)
        stack.wait_ready(cfg.ready_timeout_s, cancel=stop.is_set)
    except StackError as exc:
        log.error("%s", exc)
        stack.stop()
        _stop_view(None, recording)
        flush_logs()
        return 1
    log.info("%s", opts.signing_summary)
    print(stack.endpoint_table(), flush=True)
    print("READY: all processes up; Ctrl-C or SIGTERM stops them", flush=True)
    watcher = None
    code = 0
    try:
        watcher = _start_view(recording, stack)
        while code == 0 and not stop.wait(0.2):
            code = _report_deaths(stack, getattr(args, "on_death", "stop"))
    finally:
        _stop_view(watcher, recording)
        codes = stack.stop()
        log.info("stack stopped (%s): exit codes %s", stop.signal_name or ("a process died" if code else "exit"), codes)
        flush_logs()
    return code


def _report_deaths(stack: "Stack", on_death: str) -> int:
    """Report each process that died since the last look (name, pid, exit code or signal, log tail);
    1 when the stack is to stop for it (``on_death`` "stop"), else 0."""
    dead = stack.poll_dead()
    for child in dead:
        log.error("%s", stack.describe_death(child, "process died"))
    if dead and on_death == "stop":
        log.error("stopping the stack: %s died (--on-death keep keeps the rest running)",
                  ", ".join(c.name for c in dead))
        return 1
    return 0


def main(argv=None) -> int:
    """``python -m uam_sitl.orchestration.launcher``: the same as ``uam-sitl up``."""
    parser = argparse.ArgumentParser(prog="uam-sitl up", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    from uam_sitl.contracts.logutil import exit_process

    exit_process(main())  # no interpreter finalisation (see uam_sitl.contracts.logutil.exit_process)
