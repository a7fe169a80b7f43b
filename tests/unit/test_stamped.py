"""``uam_sitl.contracts.stamped``: samples kept in time order and the bounded waits for one of them."""

import collections
import threading
import time

import pytest

from uam_sitl.contracts import codec
from uam_sitl.contracts.stamped import StampedBuffer, insert_in_time_order


def _st(t_us: int, q1: float = 0.0) -> codec.ArmState:
    return codec.ArmState(t_us, q1, 0.0, 0.0, 0.0, 0.0, 0.0)


def _times(buf) -> list[int]:
    return [s.time_us for s in buf]


def test_insert_in_time_order_puts_an_overtaken_sample_in_its_place_once():
    q = collections.deque(maxlen=4)
    states = [_st(t) for t in (10, 30, 20, 20, 40, 50)]
    reordered = [insert_in_time_order(q, st) for st in states]
    assert reordered == [False, False, True, False, False, False]
    assert [s.time_us for s in q] == [20, 30, 40, 50]  # in order, the duplicate 20 not added, oldest dropped


def test_samples_are_kept_in_time_order_and_counted():
    buf = StampedBuffer(8)
    flags = [buf.insert(_st(t)) for t in (10, 30, 20, 20, 40)]
    assert flags == [False, False, True, False, False]
    assert _times(buf) == [10, 20, 30, 40]
    assert buf.newest.time_us == 40 and buf.oldest.time_us == 10
    assert buf.counters["inserted"] == 5 and buf.counters["reordered"] == 1 and buf.counters["duplicates"] == 1


def test_the_first_of_two_samples_with_one_stamp_stays():
    buf = StampedBuffer(4)
    buf.insert(_st(10, q1=1.0))
    buf.insert(_st(10, q1=2.0))
    assert len(buf) == 1 and buf.stamped(10).q1 == 1.0


def test_length_is_bounded_by_dropping_the_oldest():
    buf = StampedBuffer(3)
    for t in range(0, 60, 10):
        buf.insert(_st(t))
    assert _times(buf) == [30, 40, 50]
    assert buf.counters["evicted"] == 3
    buf.insert(_st(35))  # out of order into a full buffer: in its place, the oldest goes
    assert _times(buf) == [35, 40, 50]


def test_lookups_by_stamp():
    buf = StampedBuffer(8)
    for t in (10, 20, 40):
        buf.insert(_st(t))
    assert buf.stamped(20).time_us == 20 and buf.stamped(30) is None
    assert buf.at_or_before(30).time_us == 20 and buf.at_or_before(40).time_us == 40 and buf.at_or_before(5) is None
    assert buf.before(40).time_us == 20 and buf.before(10) is None
    assert _times(buf.take_before(40)) == [10, 20] and _times(buf) == [40]
    buf.clear()
    assert not buf and buf.newest is None


def test_a_wait_is_satisfied_when_the_sample_comes():
    buf = StampedBuffer(8)
    buf.insert(_st(10))
    feeder = threading.Timer(0.02, buf.insert, (_st(20, q1=0.5),))
    feeder.start()
    try:
        got = buf.wait_stamped(20, time.monotonic() + 5.0)
    finally:
        feeder.join()
    assert got is not None and got.q1 == 0.5
    assert buf.counters["timeouts"] == 0


def test_a_wait_that_times_out_returns_none_at_its_deadline():
    buf = StampedBuffer(8)
    buf.insert(_st(10))
    t0 = time.monotonic()
    assert buf.wait_stamped(20, t0 + 0.05) is None
    assert 0.04 <= time.monotonic() - t0 < 1.0
    assert buf.counters["timeouts"] == 1
    assert not buf.wait_until(lambda: False, time.monotonic() - 1.0)  # a deadline passed: no wait at all
    assert buf.counters["timeouts"] == 2


def test_a_wait_ends_at_once_when_a_newer_sample_is_here_or_the_producer_is_gone():
    buf = StampedBuffer(8)
    buf.insert(_st(30))
    t0 = time.monotonic()
    assert buf.wait_stamped(20, t0 + 5.0) is None  # overtaken: the one of 20 will not come any more
    assert buf.wait_stamped(40, t0 + 5.0, gone=lambda: True) is None
    assert time.monotonic() - t0 < 1.0
    assert buf.counters["timeouts"] == 0


def test_an_owner_may_share_its_condition_and_call_while_holding_it():
    cond = threading.Condition()
    buf = StampedBuffer(4, cond)
    with cond:  # re-entrant: the owner's lock is the buffer's
        buf.insert(_st(10))
        assert buf.at_or_before(10).time_us == 10
    assert buf.cond is cond


def test_maxlen_must_be_positive():
    with pytest.raises(ValueError):
        StampedBuffer(0)
