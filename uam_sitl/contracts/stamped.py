"""Samples stamped with sim time, kept in time order, and the bounded waits for one of them.

Every lockstep consumer of the onboard bus waits for a sample of a given step: the plant for the
torque answering t_k, the autopilot for the arm state of t_k, the arm controller for the vehicle
state of t_{k-1}. The sample comes on a Zenoh thread; the consumer waits on a condition variable
with a wall-clock bound and goes on without it when it is late. :class:`StampedBuffer` is that
buffer; the rules of *when* to wait stay with each consumer (they differ), the mechanism is here.
Which sample answers which step is ``uam_sitl.contracts.lockstep``: its rules read a buffer as a
time-ordered sequence (iterable both ways).

A sample is any object with an integer ``time_us`` (sim time, microseconds), e.g. the payloads of
``uam_sitl.contracts.codec``. Zenoh delivers one publisher's samples in order on one link, but a
consumer must not depend on that across the router and a direct peer link: a sample that arrives
after a newer one is put in its place.
"""

from __future__ import annotations

import collections
import threading
import time
from typing import Callable, Generic, TypeVar

T = TypeVar("T")

COUNTERS = (
    "inserted",    # samples taken in
    "reordered",   # of those, ones that arrived after a newer one (put in their place)
    "duplicates",  # samples with the stamp of one already kept (not added: the first one stays)
    "evicted",     # oldest samples dropped to keep at most maxlen
    "timeouts",    # bounded waits that ended at their deadline
)


def _insert(samples: collections.deque, sample) -> tuple[bool, bool]:
    """Add ``sample`` in ``time_us`` order unless one with its stamp is there: (added, reordered)."""
    if not samples or samples[-1].time_us < sample.time_us:  # the usual case: the newest, appended
        samples.append(sample)
        return True, False
    later = []
    while samples and samples[-1].time_us > sample.time_us:
        later.append(samples.pop())
    added = not (samples and samples[-1].time_us == sample.time_us)
    if added:
        samples.append(sample)
    reordered = added and bool(later)
    while later:
        samples.append(later.pop())
    return added, reordered


def insert_in_time_order(samples: collections.deque, sample) -> bool:
    """Add ``sample`` to ``samples`` (a deque, oldest first) keeping them in ``time_us`` order; a
    second one with the same stamp is not added. Returns True when it went in before a newer one."""
    return _insert(samples, sample)[1]


class StampedBuffer(Generic[T]):
    """At most ``maxlen`` samples in ``time_us`` order, oldest first, guarded by :attr:`cond`.

    Every method takes :attr:`cond` itself; ``cond`` may be shared with other state of the owner (a
    ``threading.Condition()`` is re-entrant, so the owner may call these while holding it, and a
    wait releases it). :meth:`insert` notifies the waiters. ``counters``: :data:`COUNTERS`.
    """

    def __init__(self, maxlen: int, cond: threading.Condition | None = None) -> None:
        if maxlen < 1:
            raise ValueError(f"maxlen must be >= 1, got {maxlen}")
        self.maxlen = maxlen
        self.cond = cond if cond is not None else threading.Condition()
        self._samples: collections.deque = collections.deque(maxlen=maxlen)
        self.counters = {name: 0 for name in COUNTERS}

    # --- writing (a Zenoh thread) ------------------------------------------------------------------
    def insert(self, sample: T) -> bool:
        """Take ``sample`` in its time-order place; True when it arrived after a newer one."""
        with self.cond:
            full = len(self._samples) == self.maxlen
            added, reordered = _insert(self._samples, sample)
            self.counters["inserted"] += 1
            if not added:
                self.counters["duplicates"] += 1
            elif full:
                self.counters["evicted"] += 1
            if reordered:
                self.counters["reordered"] += 1
            self.cond.notify_all()
            return reordered

    def clear(self) -> None:
        with self.cond:
            self._samples.clear()

    def take_before(self, t_us: int) -> list[T]:
        """Remove and return the samples stamped before ``t_us``, oldest first."""
        with self.cond:
            out = []
            while self._samples and self._samples[0].time_us < t_us:
                out.append(self._samples.popleft())
            return out

    def drop_after(self, t_us: int) -> int:
        """Remove the samples stamped after ``t_us`` (ones a consumer refuses once it knows its step,
        ``uam_sitl.contracts.lockstep.beyond_next_step``); returns how many."""
        samples = self._samples
        if not samples or samples[-1].time_us <= t_us:
            return 0  # the usual case, seen without the lock: an insert racing with it comes after it
        with self.cond:
            n = 0
            while self._samples and self._samples[-1].time_us > t_us:
                self._samples.pop()
                n += 1
            return n

    def drop_oldest(self, n: int) -> None:
        """Remove the ``n`` oldest samples (those a caller holding :attr:`cond` has just taken, e.g.
        ``uam_sitl.contracts.lockstep.setpoints_due`` of this buffer)."""
        with self.cond:
            for _ in range(min(n, len(self._samples))):
                self._samples.popleft()

    # --- reading -------------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._samples)

    def __bool__(self) -> bool:
        return bool(self._samples)

    def __iter__(self):
        with self.cond:
            return iter(list(self._samples))

    def __reversed__(self):
        """Newest first, over a snapshot (so the rules of ``uam_sitl.contracts.lockstep`` read it)."""
        with self.cond:
            return reversed(self._samples.copy())

    @property
    def newest(self) -> T | None:
        samples = self._samples
        return samples[-1] if samples else None

    @property
    def oldest(self) -> T | None:
        samples = self._samples
        return samples[0] if samples else None

    def stamped(self, t_us: int) -> T | None:
        """The sample stamped ``t_us`` (None when there is none)."""
        with self.cond:
            for s in reversed(self._samples):
                if s.time_us <= t_us:
                    return s if s.time_us == t_us else None
            return None

    def at_or_before(self, t_us: int) -> T | None:
        """The newest sample stamped at or before ``t_us`` (None when there is none)."""
        with self.cond:
            for s in reversed(self._samples):
                if s.time_us <= t_us:
                    return s
            return None

    def before(self, t_us: int) -> T | None:
        """The newest sample stamped strictly before ``t_us`` (None when there is none)."""
        with self.cond:
            for s in reversed(self._samples):
                if s.time_us < t_us:
                    return s
            return None

    # --- bounded waits (the consumer's thread) ----------------------------------------------------------
    def wait_until(self, ready: Callable[[], bool], deadline: float) -> bool:
        """Wait on :attr:`cond` until ``ready()`` (called with ``cond`` held) is true or the wall clock
        (``time.monotonic()``) reaches ``deadline``; returns the last ``ready()``. A wait that ends at
        its deadline counts ``timeouts``."""
        with self.cond:
            while not ready():
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    self.counters["timeouts"] += 1
                    return False
                self.cond.wait(remaining)
            return True

    def wait_stamped(self, t_us: int, deadline: float, *, gone: Callable[[], bool] = lambda: False) -> T | None:
        """The sample stamped ``t_us``, waiting until ``deadline`` (``time.monotonic()``) at most.

        Returns it as soon as it is here; None when a newer one is here and it is not (it will not
        come any more), when ``gone()`` (called with ``cond`` held: its producer went away), or at the
        deadline."""
        with self.cond:
            def settled() -> bool:
                newest = self.newest
                return (newest is not None and newest.time_us >= t_us) or gone()

            if not self.wait_until(settled, deadline):
                return None
            return self.stamped(t_us)

