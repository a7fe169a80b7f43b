"""``uam_sitl.contracts.bus.BusNode`` and ``logutil.LimitedLog`` without a router: a fake session
records what is declared and closed."""

import logging

import pytest

from uam_sitl.contracts import bus
from uam_sitl.contracts.logutil import LimitedLog


class _Entity:
    def __init__(self, log: list, name: str) -> None:
        self.log, self.name = log, name

    def undeclare(self) -> None:
        self.log.append(("undeclare", self.name))

    def declare_matching_listener(self, callback):
        return _Entity(self.log, f"matching:{self.name}")


class _Liveliness:
    def __init__(self, log: list) -> None:
        self.log = log

    def declare_token(self, key):
        return _Entity(self.log, f"token:{key}")

    def declare_subscriber(self, key, callback, history=False):
        assert history
        return _Entity(self.log, f"alive:{key}")


class _Session:
    def __init__(self, log: list, fail_on: str | None = None) -> None:
        self.log, self.fail_on = log, fail_on

    def declare_publisher(self, key, **opts):
        import zenoh

        assert opts["express"] and opts["congestion_control"] == zenoh.CongestionControl.BLOCK
        return _Entity(self.log, f"pub:{key}")

    def declare_subscriber(self, key, handler):
        if key == self.fail_on:
            raise RuntimeError("declaration failed")
        return _Entity(self.log, f"sub:{key}")

    def liveliness(self):
        return _Liveliness(self.log)

    def close(self) -> None:
        self.log.append(("close", "session"))


def test_open_declares_and_close_undeclares_in_reverse_then_closes_the_session():
    log: list = []
    node = bus.BusNode("tcp/127.0.0.1:1", session_factory=lambda router: _Session(log))
    assert not node.is_open  # the constructor opened nothing

    def declare(n):
        pub = n.publisher("a")
        n.matching_listener(pub, lambda status: None)
        n.subscriber("b", lambda sample: None)
        n.liveliness_subscriber("alive/x", lambda sample: None)
        n.token("alive/me")

    node.open(declare)
    assert node.is_open
    node.token("late")  # declared after open: closed with the rest
    node.close()
    assert log == [("undeclare", "token:late"), ("undeclare", "token:alive/me"), ("undeclare", "alive:alive/x"),
                   ("undeclare", "sub:b"), ("undeclare", "matching:pub:a"), ("undeclare", "pub:a"),
                   ("close", "session")]
    node.close()  # twice is harmless
    assert len(log) == 7 and not node.is_open


def test_a_failure_during_open_closes_everything_opened_so_far():
    log: list = []
    node = bus.BusNode("r", session_factory=lambda router: _Session(log, fail_on="bad"))

    def declare(n):
        n.publisher("a")
        n.subscriber("bad", lambda s: None)

    with pytest.raises(RuntimeError):
        node.open(declare)
    assert log == [("undeclare", "pub:a"), ("close", "session")]
    assert not node.is_open
    with pytest.raises(RuntimeError):
        node.publisher("x")  # closed: nothing more is declared


def test_limited_log_logs_the_first_ones_then_every_nth(caplog):
    logger = logging.getLogger("test.limited")
    limited = LimitedLog(logger, first=3, every=10)
    with caplog.at_level(logging.WARNING, logger="test.limited"):
        logged = [n for n in range(1, 31) if limited(n, "event %d", n)]
    assert logged == [1, 2, 3, 10, 20, 30]
    assert [r.getMessage() for r in caplog.records][:2] == ["event 1", "event 2"]
    once = LimitedLog(logger, first=2, every=None)
    assert [n for n in range(1, 2000) if once.should(n)] == [1, 2]
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="test.limited"):
        limited.so_far(4 * 10, "bad frame: %s", "x")
    assert caplog.records[0].getMessage() == "bad frame: x (40 so far)"


def test_an_endpoint_whose_open_fails_closes_what_it_opened_and_stops_its_thread():
    import threading

    from arm_controller.config import ArmConfig
    from arm_controller.node import ArmNode
    from uam_sitl.contracts.instance import endpoints

    class _NoMatching(_Entity):
        def declare_matching_listener(self, callback):
            raise RuntimeError("no matching listener")

    class _FailingLate(_Session):  # fails on the last declaration, after the worker thread started
        def declare_publisher(self, key, **opts):
            return _NoMatching(self.log, f"pub:{key}")

    ep = endpoints(0)
    log: list = []
    node = ArmNode(ArmConfig(), ep, law=None, session_factory=lambda router: _FailingLate(log))
    with pytest.raises(RuntimeError, match="no matching listener"):
        node.open()
    assert log[-1] == ("close", "session")
    assert ("undeclare", f"pub:{ep.key_arm_torque}") in log and ("undeclare", f"sub:{ep.key_arm_state}") in log
    assert not any(t.name == "arm-worker" for t in threading.enumerate())
