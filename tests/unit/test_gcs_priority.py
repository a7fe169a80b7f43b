"""The ground station's flying thread gives way; the stacks it starts do not inherit that (Linux)."""

from __future__ import annotations

import os
import subprocess
import sys
import threading

import pytest

from ground_station.config import GcsConfig
from ground_station.priority import Spawner, lower_thread_priority

linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="niceness is per thread on Linux only")


def _sleeper() -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])


def _niceness_of(proc: subprocess.Popen) -> int:
    try:
        return os.getpriority(os.PRIO_PROCESS, proc.pid)
    finally:
        proc.kill()
        proc.wait(5)


def _in_thread(fn):
    """fn() on a fresh thread (so the test's own thread keeps its niceness); its result or exception."""
    box: dict = {}

    def target():
        try:
            box["value"] = fn()
        except BaseException as exc:  # noqa: BLE001 - handed to the test
            box["error"] = exc

    t = threading.Thread(target=target)
    t.start()
    t.join(30)
    if "error" in box:
        raise box["error"]
    return box["value"]


@linux_only
def test_lowered_thread_starts_children_at_its_niceness_but_the_spawner_at_the_original():
    base = os.getpriority(os.PRIO_PROCESS, 0)
    if base >= 19:
        pytest.skip("already at the lowest priority: nothing to lower")
    target = min(19, base + 5)

    def fly():
        with Spawner() as spawner:
            now = lower_thread_priority(target)
            direct = _niceness_of(_sleeper())
            spawned = _niceness_of(spawner.run(_sleeper))
            return now, direct, spawned

    now, direct, spawned = _in_thread(fly)
    assert now == target
    assert direct == target          # a child of the lowered thread inherits its niceness ...
    assert spawned == base           # ... one started by the spawner keeps the original
    assert os.getpriority(os.PRIO_PROCESS, 0) == base  # and this thread was never touched


@linux_only
def test_lower_thread_priority_never_raises_priority_and_checks_its_range():
    base = os.getpriority(os.PRIO_PROCESS, 0)
    assert _in_thread(lambda: lower_thread_priority(0)) == base  # 0: left as it is
    with pytest.raises(ValueError):
        lower_thread_priority(20)
    with pytest.raises(ValueError):
        lower_thread_priority(-1)


def test_spawner_passes_results_and_exceptions_back():
    with Spawner() as spawner:
        assert spawner.run(lambda: threading.current_thread().name).startswith("gcs-spawner")

        def fail():
            raise RuntimeError("router did not come up")

        with pytest.raises(RuntimeError, match="router did not come up"):
            spawner.run(fail)
    with pytest.raises(RuntimeError, match="not open"):
        spawner.run(lambda: None)


def test_recording_niceness_is_validated():
    assert GcsConfig().recording_niceness == 10
    with pytest.raises(ValueError, match="recording_niceness"):
        GcsConfig(recording_niceness=25)


def _own_niceness() -> int:
    return os.getpriority(os.PRIO_PROCESS, 0)


@linux_only
def test_figure_workers_are_forked_by_the_spawner_and_raise_their_niceness_per_job():
    from ground_station.plots import FigurePool

    base = os.getpriority(os.PRIO_PROCESS, 0)
    if base >= 17:
        pytest.skip("too close to the lowest priority")

    def fly():
        with Spawner() as spawner:
            lower_thread_priority(base + 2)  # the flying thread
            with FigurePool(2, start_in=spawner.run) as pool:
                pool.submit(_own_niceness, ())
                pool.submit(_own_niceness, (), niceness=base + 1)
                return pool.wait()

    plain, niced = _in_thread(fly)
    assert plain == base          # forked by the spawner: not the flying thread's niceness
    assert niced == base + 1      # raised by the job itself
