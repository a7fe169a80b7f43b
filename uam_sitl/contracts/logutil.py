"""Logging and shutdown shared by every process: line-buffered logs flushed on SIGINT/SIGTERM, and
:class:`LimitedLog` for events that may repeat without end (bad input must not flood a log)."""

from __future__ import annotations

import logging
import signal
import sys
import time


def setup_logging(name: str, level: str = "INFO", logfile: str | None = None) -> logging.Logger:
    """Root logging to stderr (and ``logfile``); every record is flushed as it is written."""
    fmt = logging.Formatter(f"%(asctime)s {name} %(levelname)s %(name)s: %(message)s")
    root = logging.getLogger()
    root.handlers.clear()
    handlers: list[logging.Handler] = [logging.StreamHandler(sys.stderr)]
    if logfile:
        handlers.append(logging.FileHandler(logfile, mode="a"))
    for h in handlers:
        h.setFormatter(fmt)
        root.addHandler(h)
    root.setLevel(getattr(logging, level.upper(), logging.INFO))
    return logging.getLogger(name)


class LimitedLog:
    """Log an event that may repeat without end: its first ``first`` occurrences, then every
    ``every``-th (``every`` None: none after the first ones).

    ``count`` is the number of occurrences so far, kept by the caller (usually one of its counters);
    the object keeps no state of its own, so one instance serves many events of a module.
    """

    def __init__(self, logger: logging.Logger, first: int = 5, every: int | None = 1000,
                 level: int = logging.WARNING) -> None:
        self.logger, self.first, self.every, self.level = logger, first, every, level

    def should(self, count: int) -> bool:
        """True when the ``count``-th occurrence is to be logged."""
        return count <= self.first or (self.every is not None and count % self.every == 0)

    def __call__(self, count: int, msg: str, *args, level: int | None = None, exc_info: bool = False) -> bool:
        """Log ``msg % args`` if the ``count``-th occurrence is due (``exc_info``: with the exception
        being handled); True when it was logged."""
        if not self.should(count):
            return False
        self.logger.log(self.level if level is None else level, msg, *args, exc_info=exc_info)
        return True

    def so_far(self, count: int, msg: str, *args) -> bool:
        """As calling it, with `` (N so far)`` appended to the message."""
        return self(count, msg + " (%d so far)", *args, count)


def flush_logs() -> None:
    for h in logging.getLogger().handlers:
        try:
            h.flush()
        except Exception:  # noqa: BLE001 - flushing must never raise at shutdown
            pass


class StopFlag:
    """Set by SIGINT/SIGTERM; the main loop polls ``is_set()`` or waits on it, then exits cleanly.

    The signal handler only assigns attributes. It runs between two bytecodes of the main thread,
    which may hold a lock at that moment: ``threading.Event.set()`` from the handler deadlocked the
    launcher once (the main thread was inside ``Event.wait`` holding the event's lock). The stop is
    logged by the first ``is_set()`` that sees it, outside the handler.
    """

    POLL_S = 0.05  # longest sleep of wait() between looks at the flag

    def __init__(self) -> None:
        self._set = False
        self._logged = False
        self.signal_name: str | None = None

    def install(self) -> "StopFlag":
        """Install handlers (main thread only)."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, _frame) -> None:
        self.signal_name = signal.Signals(signum).name
        self._set = True

    def set(self) -> None:
        self._set = True

    def is_set(self) -> bool:
        if self._set and self.signal_name is not None and not self._logged:
            self._logged = True
            logging.getLogger("shutdown").info("received %s, stopping", self.signal_name)
            flush_logs()
        return self._set

    def wait(self, timeout: float | None = None) -> bool:
        """Sleep until set (True) or ``timeout`` seconds have passed (False)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self.is_set():
            if deadline is None:
                time.sleep(self.POLL_S)
                continue
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            time.sleep(min(self.POLL_S, remaining))
        return True


def exit_process(code: int) -> None:
    """Leave the process now with ``code``: logs and stdio flushed, interpreter finalisation skipped.

    Finalising after a Zenoh session was closed was seen to spin for seconds in garbage collection,
    past the 5 s a process has after SIGTERM; every process has closed its sockets and sessions and
    flushed its logs before it gets here, so nothing is lost."""
    import os

    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:  # noqa: BLE001
            pass
    os._exit(code)
