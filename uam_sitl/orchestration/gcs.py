"""``uam-gcs``: the ground station program, given the launcher to start stacks for ``--spawn``.

The ground station itself (``ground_station``) is a MAVLink client and imports no process code;
this module is the one place that joins it to :class:`uam_sitl.orchestration.launcher.Stack`.

``uam-gcs paper --spawn`` starts the fork server's template (``forkserver.prestart``) before
anything else, so its ~1 s of loading runs beside the ground station's own imports (this module
imports the standard library and ``forkserver`` only, the rest where it is used).
"""

from __future__ import annotations

import sys
import time
from typing import TYPE_CHECKING, Callable

from uam_sitl.orchestration import forkserver

if TYPE_CHECKING:
    from uam_sitl.orchestration.launcher import Stack

WATCHDOG_PERIOD_WALL_S = 0.1  # the flight loop turns once per datagram: look at the children less often


class LaunchedStack:
    """A :class:`Stack` as the ground station sees it (``ground_station.stacks.RunningStack``)."""

    def __init__(self, stack: Stack) -> None:
        self._stack = stack
        self._next_check = 0.0

    def endpoints(self, instance: int):
        return self._stack.endpoints(instance)

    def check_alive(self) -> None:
        now = time.monotonic()
        if now < self._next_check:
            return
        self._next_check = now + WATCHDOG_PERIOD_WALL_S
        dead = self._stack.poll_dead()
        if dead:
            raise RuntimeError(self._stack.describe_death(dead[0], "a stack process died during the flight"))

    def peak_rss_mb(self) -> dict:
        from ground_station.main import peak_rss_mb

        out = {c.name: peak_rss_mb(c.pid) for c in self._stack.children.values() if c.running()}
        template = forkserver.server_pid() if self._stack.options.fork_server else None
        if template is not None:  # the process every one of the stack's was forked from
            out["forkserver"] = peak_rss_mb(template)
        return out

    def cpu_seconds(self) -> dict:
        return self._stack.cpu_seconds()

    def stop(self) -> dict:
        return self._stack.stop()


class LauncherStarter:
    """``ground_station.stacks.StackStarter`` on the launcher, each stack on a free port block."""

    def prestart(self) -> None:
        forkserver.prestart()

    def start(self, request, run_in: Callable) -> LaunchedStack:
        """``request``: a ``ground_station.stacks.StackRequest``."""
        from uam_sitl.orchestration.launcher import Stack, StackOptions
        from uam_sitl.orchestration.ports import free_port_offset

        offset, zenoh_port = free_port_offset(1)  # port blocks reserved across processes
        stack = Stack(StackOptions(instances=1, controller=request.controller, plant_args=tuple(request.plant_args),
                                   speed=request.speed, config=request.config, run_dir=request.run_dir,
                                   port_offset=offset, zenoh_port=zenoh_port, mavlink_key=request.mavlink_key))
        try:
            run_in(stack.start)
            stack.wait_ready(request.ready_timeout_s)
        except BaseException:
            stack.stop()
            raise
        return LaunchedStack(stack)


def build_parser():
    """The command line of ``uam-gcs`` (``ground_station.main.build_parser``)."""
    from ground_station.main import build_parser as gcs_parser

    return gcs_parser()


def _spawns_stacks(argv: list[str]) -> bool:
    """Whether ``argv`` asks for ``paper --spawn`` (a look before the parser: a wrong guess only
    starts the template early or late)."""
    return "paper" in argv and "--spawn" in argv and not {"-h", "--help"} & set(argv)


def main(argv=None) -> int:
    if _spawns_stacks(sys.argv[1:] if argv is None else list(argv)):
        forkserver.prestart()  # this thread still has the priority the stack processes should have
    from ground_station import main as gcs_main

    return gcs_main.main(argv, stacks=LauncherStarter())


if __name__ == "__main__":
    from uam_sitl.contracts.logutil import exit_process

    # without interpreter finalisation (~0.1 s here): every stack is stopped, every file closed and
    # the logs flushed by now; the fork server's template ends when this process does
    exit_process(main())
