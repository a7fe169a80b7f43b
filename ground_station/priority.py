"""The ground station gives way to the lockstep processes it records.

At ``--speed max`` the plant, the autopilot and the arm controller run one step after the other as
fast as two cores allow; the ground station only reads their telemetry (its UDP buffer absorbs a
late read) and is in no step's path. Giving it a lower scheduling priority (a higher niceness) lets
the autopilot, which sets the pace of every step, wake first (six interleaved pairs of one-flight
runs, niceness 0 against 10: 5.82 s against 5.64 s on average, five of the six pairs faster).

Linux keeps niceness per thread, and a thread's processes and threads inherit it. So the flying
thread lowers its own priority (:func:`lower_thread_priority`), and the stacks it flies are started
by a :class:`Spawner` thread created before that, which keeps the original priority: the stack
processes do not inherit the ground station's. (With the fork server, the stack processes are forks
of its template, which the spawner thread starts: they have its priority, the original.)
"""

from __future__ import annotations

import concurrent.futures
import logging
import os
import sys
from typing import Callable, TypeVar

log = logging.getLogger("gcs.priority")

T = TypeVar("T")


def lower_thread_priority(niceness: int) -> int:
    """Raise the calling thread's niceness to ``niceness`` (0..19; never lowers it). Returns the
    niceness in force after. Linux only (elsewhere niceness is per process and would pass to every
    process started later): a no-op there, as for ``niceness`` 0."""
    if not 0 <= niceness <= 19:
        raise ValueError(f"niceness must be in 0..19, got {niceness}")
    if not sys.platform.startswith("linux"):
        return 0
    current = os.getpriority(os.PRIO_PROCESS, 0)  # Linux: the calling thread's
    if niceness > current:
        os.setpriority(os.PRIO_PROCESS, 0, niceness)
        log.debug("ground station thread niceness %d -> %d", current, niceness)
    return os.getpriority(os.PRIO_PROCESS, 0)


class Spawner:
    """One worker thread, created on :meth:`open` (before the caller lowers its priority), that runs
    the calls which start processes (``Stack.start``) so those keep the original priority."""

    def __init__(self) -> None:
        self._pool: concurrent.futures.ThreadPoolExecutor | None = None

    def open(self) -> "Spawner":
        self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="gcs-spawner")
        self._pool.submit(lambda: None).result()  # the thread exists from here on, at this priority
        return self

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def __enter__(self) -> "Spawner":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def run(self, fn: Callable[[], T]) -> T:
        """``fn()`` on the spawner thread; its result or its exception. Should the caller be
        interrupted (Ctrl-C) while waiting, ``fn`` is let finish first, so whatever it started is
        known and can be stopped by the caller's cleanup."""
        if self._pool is None:
            raise RuntimeError("Spawner not open")
        future = self._pool.submit(fn)
        try:
            return future.result()
        except BaseException:
            concurrent.futures.wait([future])
            raise
