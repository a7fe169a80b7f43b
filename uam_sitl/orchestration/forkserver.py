"""Start a stack's processes by forking a warmed-up template instead of a fresh interpreter.

A fresh ``python -m uam_sitl.sim.main`` spends ~0.9 s of CPU before it does anything: imports
(numpy, pymavlink, zenoh, numba: ~0.35 s) and numba's first cached-kernel load (its target context,
which imports scipy.linalg for its BLAS check: ~0.4 s). Three of them at once on two cores made a
stack take 1.2-1.5 s to come up, a fifth of the CPU of a whole paper flight. The standard library's
``forkserver`` start method keeps one template process that has imported the three programs and
loaded their kernels (:mod:`uam_sitl.orchestration._forkserver_template`); each process is a fork of it, a new
process with its own pid, log, Zenoh session and sockets, started in ~0.05 s, and named after
its program (``uam-sim-1``, ``uam-autopilot-1``, ...: ``ps -e``, ``pgrep``), since its command line is
the template's.

Forking is safe here because the template opens nothing: no Zenoh session, no socket, no file
(docs/CLIENTS.md, "Zenoh": never fork a process that holds a Zenoh session). The template process itself ends
with the process that started it (the forkserver watches its parent's pipe); every child asks the
kernel for SIGTERM when the template dies (``PR_SET_PDEATHSIG``), as ``launcher._guarded_argv`` does
for an exec'd child.

:class:`ForkedProcess` gives a forked child the part of ``subprocess.Popen`` that
``uam_sitl.orchestration.launcher.Stack`` uses (pid, poll, wait, send_signal, terminate, kill, returncode).
"""

from __future__ import annotations

import ctypes
import faulthandler
import importlib
import logging
import multiprocessing
import multiprocessing.forkserver
import os
import signal
import subprocess
import sys
import threading

TEMPLATE_MODULE = "uam_sitl.orchestration._forkserver_template"
log = logging.getLogger("uam_sitl.orchestration.forkserver")
PR_SET_PDEATHSIG = 1
PR_SET_NAME = 15

_lock = threading.Lock()
_context = None
_forked = False  # a process was forked from the template: it has loaded


def available() -> bool:
    """The forkserver start method exists on Linux (and other POSIX systems), not on Windows."""
    return sys.platform.startswith("linux") and "forkserver" in multiprocessing.get_all_start_methods()


def prestart() -> None:
    """Start the template process now (it loads for ~1 s), so the first stack does not wait for it.
    Call it from a thread at the priority the processes should have: they inherit the template's.
    On a fresh install the kernels are compiled first (``uam_sitl.orchestration.warmup``), as ``Stack.start`` does,
    so the template only loads them. A no-op where the fork server is not :func:`available`."""
    if not available():
        return
    from uam_sitl.orchestration.warmup import ensure_compiled

    ensure_compiled(echo=lambda text: log.warning("%s", text))
    _ctx()
    multiprocessing.forkserver.ensure_running()


def loaded() -> bool:
    """A process has been forked from the template already: it has loaded, and a fork now starts in
    ~0.05 s (before that, the first fork waits for the template's ~1 s of loading)."""
    return _forked


def server_pid() -> int | None:
    """The template process's pid, once started (for its memory figure), else None."""
    from multiprocessing import forkserver as mp_forkserver

    return getattr(mp_forkserver._forkserver, "_forkserver_pid", None)  # noqa: SLF001 - read only


def _ctx():
    global _context
    with _lock:
        if _context is None:
            ctx = multiprocessing.get_context("forkserver")
            ctx.set_forkserver_preload([TEMPLATE_MODULE])
            _context = ctx
        return _context


def _child(module: str, argv: list[str], log_path: str, env: dict[str, str], title: str) -> None:
    """In the forked child: named ``title`` (``ps``, ``top``, ``pgrep``), the template's environment
    replaced by ``env``, stdin from /dev/null, stdout and stderr into ``log_path``, then ``module``'s
    ``main(argv)`` and out without finalisation (as every program leaves, ``logutil.exit_process``)."""
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    libc.prctl(PR_SET_NAME, ctypes.c_char_p(title.encode()[:15]), 0, 0, 0)
    # multiprocessing hands every child the write end of the pipe whose closing tells the template its
    # starter is gone (so children could start processes of their own). Held here, it would keep the
    # template, and so this process, alive after a starter that was killed: drop it.
    from multiprocessing import forkserver as mp_forkserver

    alive_fd = getattr(mp_forkserver._forkserver, "_forkserver_alive_fd", None)  # noqa: SLF001
    if alive_fd is not None:
        os.close(alive_fd)
        mp_forkserver._forkserver._forkserver_alive_fd = None  # noqa: SLF001
    os.environ.clear()
    os.environ.update(env)
    null = os.open(os.devnull, os.O_RDONLY)
    out = os.open(log_path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    os.dup2(null, 0)
    os.dup2(out, 1)
    os.dup2(out, 2)
    os.close(null)
    os.close(out)
    # as in a fresh interpreter (each program installs its own handlers)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # kill -USR1 PID: every thread's stack in the log
    if env.get("PYTHONUNBUFFERED"):  # read at interpreter start, which was the template's
        sys.stdout.reconfigure(write_through=True)
    from uam_sitl.contracts.logutil import exit_process

    code = 1
    try:
        code = importlib.import_module(module).main(list(argv))
    except SystemExit as exc:  # argparse errors and the like: as the interpreter treats them
        code = exc.code
        if code is not None and not isinstance(code, int):
            print(code, file=sys.stderr)
            code = 1
    except BaseException:  # noqa: BLE001 - what python -m would print before exiting 1
        import traceback

        traceback.print_exc()
    exit_process(code or 0)


class ForkedProcess:
    """A process forked from the template running ``module.main(argv)``; the ``Popen`` subset that
    ``Stack`` uses. ``args`` is the equivalent command line, for messages."""

    def __init__(self, module: str, argv: list[str], log_path, env: dict[str, str], *, title: str) -> None:
        self.args = [sys.executable, "-m", module, *argv]
        self._proc = _ctx().Process(target=_child, args=(module, list(argv), str(log_path), dict(env), title),
                                    name=title, daemon=True)
        self._proc.start()
        self.pid = self._proc.pid
        global _forked
        _forked = True

    @property
    def returncode(self) -> int | None:
        return self._proc.exitcode

    def poll(self) -> int | None:
        return self._proc.exitcode

    def wait(self, timeout: float | None = None) -> int:
        self._proc.join(timeout)
        if self._proc.exitcode is None:
            raise subprocess.TimeoutExpired(self.args, timeout)
        return self._proc.exitcode

    def send_signal(self, sig: int) -> None:
        if self._proc.exitcode is None:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)
