"""The autopilot's side of the onboard bus (Zenoh): arm setpoints out, joint state in, liveliness.

Keys come from ``uam_sitl.contracts.instance.Endpoints`` and payloads from ``uam_sitl.contracts.codec`` only:

* publishes ``uam/S/vehicle/state`` (``codec.VehicleState``, model frame) once per plant step, and
  ``uam/S/arm/setpoint`` (``codec.ArmSetpoint``, rad) before it when the setpoint changed or
  :data:`SETPOINT_REFRESH_US` of sim time passed (a restarted arm controller has its targets within a
  second). Both ride one session, so a step's setpoint reaches the arm controller before that step's
  vehicle state, and waiting for the vehicle state of t_{k-1} is waiting for its setpoint too;
* subscribes ``uam/S/arm/state`` (``codec.ArmState``): the newest one is :attr:`ArmLink.arm_state`;
  :meth:`ArmLink.arm_state_for` hands out the one of a given step (the flight controller's coupling
  terms use t_{k-1}'s, telemetry's NAMED_VALUE_FLOAT q1/q2 t_k's);
* declares the liveliness token ``uam/S/alive/autopilot`` and watches ``uam/S/alive/arm``; changes are
  queued and handed out by :meth:`ArmLink.take_alive_news` in the autopilot's loop.

Zenoh callbacks run on Zenoh's threads: they only decode, store the newest value and append to a
queue. A payload that does not decode is dropped, counted (``bad_arm_state``) and logged. The
constructor does no I/O; :meth:`open` opens the session, :meth:`close` closes it (PITFALLS.md).
"""

from __future__ import annotations

import collections
import logging
import threading

from uam_sitl.contracts import bus, codec
from uam_sitl.contracts.instance import Endpoints

log = logging.getLogger("autopilot.arm_link")

ARM_PROCESS = "arm"
OWN_PROCESS = "autopilot"
HISTORY = 8  # arm states kept, newest last: enough for the steps the autopilot looks back
SETPOINT_REFRESH_US = 1_000_000  # sim time between two publications of an unchanged arm setpoint


def _setpoint_values(sp: codec.ArmSetpoint) -> tuple:
    """The values of ``sp`` without its time, NaN made comparable (NaN == NaN here)."""
    return tuple("nan" if v != v else v for v in (sp.q1, sp.q2, sp.dq1, sp.dq2, sp.ddq1, sp.ddq2))


def setpoint_due(last: codec.ArmSetpoint | None, sp: codec.ArmSetpoint) -> bool:
    """True if ``sp`` is to be published after ``last`` (the last one published): the first, a changed
    one, one :data:`SETPOINT_REFRESH_US` or more after ``last``, or one from a sim clock that went back."""
    if last is None or not 0 <= sp.time_us - last.time_us < SETPOINT_REFRESH_US:
        return True
    return _setpoint_values(sp) != _setpoint_values(last)


class ArmLink:
    """Zenoh session, publishers, subscriber and liveliness of one autopilot (see module docstring)."""

    def __init__(self, ep: Endpoints) -> None:
        self.ep = ep
        self._session = None
        self._pub_setpoint = None
        self._pub_vehicle = None
        self._entities: list = []
        self._lock = threading.Lock()
        self._arm_state_cv = threading.Condition(self._lock)
        self._alive_news: collections.deque = collections.deque()
        self._arm_state: codec.ArmState | None = None
        self._history: collections.deque = collections.deque(maxlen=HISTORY)
        self._last_setpoint: codec.ArmSetpoint | None = None  # the last one published
        self.counters = {"arm_states": 0, "bad_arm_state": 0, "published": 0, "publish_errors": 0,
                         "setpoints_published": 0,
                         "arm_alive_changes": 0, "late_arm_state": 0, "reordered_arm_state": 0}

    # --- lifecycle -----------------------------------------------------------------------------------
    def open(self) -> "ArmLink":
        self._last_setpoint = None
        import zenoh

        # before any declaration: the liveliness subscriber (history=True) may call back at once
        self._put_kind = zenoh.SampleKind.PUT
        self._session = bus.open_session(self.ep.zenoh_router)
        try:
            s = self._session
            # lockstep data: BLOCK, never DROP. Zenoh's default drops a sample when its transmit queue
            # stays full for 1 ms, which a starved Zenoh thread on a loaded machine allows: the arm
            # controller then answered with an older vehicle state and two runs parted
            block = zenoh.CongestionControl.BLOCK
            self._pub_setpoint = s.declare_publisher(self.ep.key_arm_setpoint, express=True, congestion_control=block)
            self._pub_vehicle = s.declare_publisher(self.ep.key_vehicle_state, express=True, congestion_control=block)
            self._entities += [self._pub_setpoint, self._pub_vehicle]
            self._entities.append(s.declare_subscriber(self.ep.key_arm_state, bus.direct(self._on_arm_state)))
            self._entities.append(s.liveliness().declare_token(self.ep.key_alive(OWN_PROCESS)))
            self._entities.append(s.liveliness().declare_subscriber(
                self.ep.key_alive(ARM_PROCESS), self._on_arm_alive, history=True))
        except Exception:
            self.close()
            raise
        log.info("zenoh: connected towards %s; arm state %s, alive %s", self.ep.zenoh_router,
                 self.ep.key_arm_state, self.ep.key_alive(ARM_PROCESS))
        return self

    def close(self) -> None:
        for e in reversed(self._entities):
            try:
                e.undeclare()
            except Exception:  # noqa: BLE001 - closing the session below frees them anyway
                pass
        self._entities = []
        if self._session is not None:
            try:
                self._session.close()
            finally:
                self._session = None

    # --- callbacks (Zenoh threads) ---------------------------------------------------------------------
    def _on_arm_state(self, sample) -> None:
        try:
            st = codec.ArmState.decode(sample.payload.to_bytes())
        except codec.CodecError as exc:
            with self._lock:
                self.counters["bad_arm_state"] += 1
                n = self.counters["bad_arm_state"]
            if n <= 10 or n % 1000 == 0:
                log.warning("dropped arm state payload (%d so far): %s", n, exc)
            return
        with self._lock:
            self.counters["arm_states"] += 1
            self._take_in_order(st)
            self._arm_state = self._history[-1]
            self._arm_state_cv.notify_all()

    def _take_in_order(self, st: codec.ArmState) -> None:
        """Under ``_lock``: keep the history in time order (``codec.insert_in_time_order``; one that
        arrives after a newer one is counted ``reordered_arm_state``). One older than all of it means
        the plant restarted (sim time went back), and the history starts over."""
        if self._history and st.time_us < self._history[0].time_us:
            self._history.clear()
        if codec.insert_in_time_order(self._history, st):
            self.counters["reordered_arm_state"] += 1

    def _on_arm_alive(self, sample) -> None:
        alive = sample.kind == self._put_kind
        with self._lock:
            self._alive_news.append(alive)
            self.counters["arm_alive_changes"] += 1
        log.info("arm controller %s (%s)", "alive" if alive else "LOST", sample.key_expr)

    # --- loop side ------------------------------------------------------------------------------------------
    @property
    def arm_state(self) -> codec.ArmState | None:
        """Newest joint state received (None before the first)."""
        return self._arm_state

    def arm_state_for(self, time_us: int, step_us: int, timeout_s: float) -> codec.ArmState | None:
        """The newest joint state stamped at or before ``time_us``, waiting up to ``timeout_s`` wall
        seconds for the one stamped ``time_us`` while the plant's arm bus is flowing (the newest state
        is of the step before). The plant sends it beside HIL_SENSOR but over another transport, so
        which arrives first is a race; taking it by its stamp keeps lockstep runs deterministic.
        With no recent state (no bus, or a plant without one) it returns at once; on a timeout it
        counts ``late_arm_state`` and returns the newest older one (None when there is none)."""
        with self._lock:
            st = self._arm_state
            if st is not None and time_us - step_us <= st.time_us < time_us:
                if not self._arm_state_cv.wait_for(
                        lambda: self._arm_state is not None and self._arm_state.time_us >= time_us, timeout_s):
                    self.counters["late_arm_state"] += 1
            for old in reversed(self._history):
                if old.time_us <= time_us:
                    return old
            return None

    def take_alive_news(self) -> list[bool]:
        """Arm controller liveliness changes since the last call, in order (True = alive)."""
        with self._lock:
            news = list(self._alive_news)
            self._alive_news.clear()
        return news

    def publish(self, vehicle_state: codec.VehicleState, arm_setpoint: codec.ArmSetpoint) -> None:
        """Publish one step's arm setpoint (if due: :func:`setpoint_due`), then its vehicle state (never
        raises: counted instead). The order matters: see the module docstring."""
        if self._session is None:
            return
        try:
            if setpoint_due(self._last_setpoint, arm_setpoint):
                self._pub_setpoint.put(arm_setpoint.encode())
                self._last_setpoint = arm_setpoint
                self.counters["setpoints_published"] += 1
            self._pub_vehicle.put(vehicle_state.encode())
            self.counters["published"] += 1
        except Exception as exc:  # noqa: BLE001 - the flight goes on without the bus
            self.counters["publish_errors"] += 1
            if self.counters["publish_errors"] <= 10:
                log.warning("zenoh publish failed: %s", exc)
