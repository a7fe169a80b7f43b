"""The autopilot's side of the onboard bus (Zenoh): arm setpoints and the joint law out, joint state
and acknowledgements in, liveliness.

Keys come from ``uam_sitl.contracts.instance.Endpoints`` and payloads from ``uam_sitl.contracts.codec`` only:

* publishes ``uam/S/vehicle/state`` (``codec.VehicleState``, model frame) once per plant step, and
  ``uam/S/arm/setpoint`` (``codec.ArmSetpoint``, rad) before it when the setpoint changed or
  :data:`SETPOINT_REFRESH_US` of sim time passed (a restarted arm controller has its targets within a
  second). Both ride one session, so a step's setpoint reaches the arm controller before that step's
  vehicle state, and waiting for the vehicle state of t_{k-1} is waiting for its setpoint too;
* publishes ``uam/S/arm/control`` (``codec.ArmControl``: the joint law in force, :func:`control_message`)
  when the arm controller appears and whenever a parameter of the joint law changes, between two
  steps, so it too comes before the next vehicle state; subscribes ``uam/S/arm/control_ack``
  (``codec.ArmControlAck``), handed out by :meth:`ArmLink.take_acks`. :class:`ArmLawReport` follows
  the answers: which law is in force on the arm, and what to tell the operator;
* subscribes ``uam/S/arm/state`` (``codec.ArmState``): the newest one is :attr:`ArmLink.arm_state`;
  :meth:`ArmLink.arm_state_for` hands out the one of a given step (the flight controller's coupling
  terms use t_{k-1}'s, telemetry's NAMED_VALUE_FLOAT q1/q2 t_k's);
* declares the liveliness token ``uam/S/alive/autopilot`` and watches ``uam/S/alive/arm``. The arm
  controller counts as alive while its token is there *and* the plant's arm states say it answers in
  lockstep (``lockstep.arm_answers``: the torque the plant applied is recent), so a token declared by
  anyone else does not hide a dead arm controller; changes are queued and handed out by
  :meth:`ArmLink.take_alive_news` in the autopilot's loop.

Stamps are checked (``lockstep.beyond_next_step``): an arm state stamped beyond the step after the
autopilot's current one is refused on arrival and counted (``future_arm_state``); it is never waited
for, never pushes a true one out of the history, never judges the arm controller.

Zenoh callbacks run on Zenoh's threads: they only decode, store and append to a queue. A payload
that does not decode is dropped, counted (``bad_arm_state``, ``bad_control_ack``) and logged. The
constructor does no I/O; :meth:`open` opens the session (``uam_sitl.contracts.bus.BusNode``),
:meth:`close` closes it.
"""

from __future__ import annotations

import collections
import logging
import time

from uam_sitl.contracts import bus, codec, lockstep
from uam_sitl.contracts.instance import Endpoints
from uam_sitl.contracts.logutil import LimitedLog
from uam_sitl.contracts.stamped import StampedBuffer
from uam_sitl.control import registry
from uam_sitl.control.config import ControlConfig, joint_gains

log = logging.getLogger("autopilot.arm_link")
_limited = LimitedLog(log, first=10, every=1000)
_first_only = LimitedLog(log, first=10, every=None)

ARM_PROCESS = "arm"
OWN_PROCESS = "autopilot"
HISTORY = 8  # arm states kept, newest last: enough for the steps the autopilot looks back
SETPOINT_REFRESH_US = 1_000_000  # sim time between two publications of an unchanged arm setpoint
ACK_TIMEOUT_US = 1_000_000  # sim time the arm controller has to acknowledge a joint law


def joint_law_params() -> frozenset:
    """The parameters of the joint law: the controller, the gains of the loops the joints share and
    every plug-in's own parameters (the registry's, plug-ins included)."""
    return frozenset(p.name for p in registry.parameters()
                     if p.name == "UAM_CTRL" or p.path is None or p.path.split(".")[0] in ("ismc", "pid"))


def _setpoint_values(sp: codec.ArmSetpoint) -> tuple:
    """The values of ``sp`` without its time, NaN made comparable (NaN == NaN here)."""
    return tuple("nan" if v != v else v for v in (sp.q1, sp.q2, sp.dq1, sp.dq2, sp.ddq1, sp.ddq2))


def setpoint_due(last: codec.ArmSetpoint | None, sp: codec.ArmSetpoint) -> bool:
    """True if ``sp`` is to be published after ``last`` (the last one published): the first, a changed
    one, one :data:`SETPOINT_REFRESH_US` or more after ``last``, or one from a sim clock that went back."""
    if last is None or not 0 <= sp.time_us - last.time_us < SETPOINT_REFRESH_US:
        return True
    if (sp.q1, sp.q2, sp.dq1, sp.dq2, sp.ddq1, sp.ddq2) == (last.q1, last.q2, last.dq1, last.dq2, last.ddq1, last.ddq2):
        return False  # the same values (most steps): no NaN to make comparable
    return _setpoint_values(sp) != _setpoint_values(last)


def control_message(seq: int, time_us: int, cfg: ControlConfig) -> codec.ArmControl:
    """The joint law of ``cfg`` as the arm controller is told it: controller, its UAM_CTRL index, the
    joint loop's gains (``joint_gains``) and a plug-in's parameters (``cfg.law_params``), numbered
    ``seq``, in force from after sim time ``time_us``."""
    ismc, pid = joint_gains(cfg)
    return codec.ArmControl(seq, time_us, cfg.controller, registry.index_of(cfg.controller),
                            (ismc.k1, ismc.k2, ismc.W, ismc.Q, ismc.lam), (pid.kp, pid.ki, pid.kd),
                            tuple(sorted(dict(cfg.law_params).items())))


class ArmLawReport:
    """What the autopilot knows of the joint law on the arm controller (no Zenoh, sim time only).

    :meth:`sent` numbers each configuration; :meth:`on_ack` takes the arm's answers, :meth:`poll`
    looks for one not answered within ``timeout_us`` of sim time. Both return what the operator is to
    be told, as (MAV_SEVERITY, text) pairs: a refusal or a missing answer is a WARNING, a change of
    the law in force on the arm an INFO. :attr:`in_force`: the (controller, UAM_CTRL index) the arm
    last acknowledged, None before its first answer.
    """

    WARNING = 4  # MAV_SEVERITY_WARNING
    INFO = 6  # MAV_SEVERITY_INFO

    def __init__(self, timeout_us: int = ACK_TIMEOUT_US) -> None:
        self.timeout_us = timeout_us
        self.seq = 0
        self.outstanding: codec.ArmControl | None = None
        self._sent_at_us = 0
        self.in_force: tuple[str, int] | None = None
        self.counters = {"controls_sent": 0, "controls_acked": 0, "controls_refused": 0, "control_ack_timeouts": 0,
                         "control_acks_other": 0}

    @property
    def in_force_index(self) -> int | None:
        return None if self.in_force is None else self.in_force[1]

    def sent(self, time_us: int, cfg: ControlConfig) -> codec.ArmControl:
        """The next configuration to send (the law of ``cfg`` at sim time ``time_us``); it is awaited."""
        self.seq += 1
        msg = control_message(self.seq, time_us, cfg)
        self.outstanding = msg
        self._sent_at_us = time_us
        self.counters["controls_sent"] += 1
        return msg

    def forget(self) -> None:
        """The arm controller is gone: nothing is awaited, its law is unknown until the next one says."""
        self.outstanding = None
        self.in_force = None

    def on_ack(self, ack: codec.ArmControlAck) -> list[tuple[int, str]]:
        out = []
        before = self.in_force
        self.in_force = (ack.controller, ack.index)
        awaited = self.outstanding is not None and ack.seq == self.outstanding.seq
        if not awaited:
            self.counters["control_acks_other"] += 1  # an earlier one's, or one of another autopilot run
        else:
            self.outstanding = None
        if not ack.accepted:
            self.counters["controls_refused"] += 1
            out.append((self.WARNING, f"arm refused law (keeps {ack.controller}): {ack.reason}"))
        else:
            self.counters["controls_acked"] += 1
            if before is not None and before != self.in_force:
                out.append((self.INFO, f"arm law {ack.controller} in force"))
        return out

    def poll(self, time_us: int) -> list[tuple[int, str]]:
        if self.outstanding is None:
            return []
        if time_us < self._sent_at_us:  # the plant restarted: the wait starts over on the new clock
            self._sent_at_us = time_us
        if time_us - self._sent_at_us < self.timeout_us:
            return []
        late, self.outstanding = self.outstanding, None
        self.counters["control_ack_timeouts"] += 1
        return [(self.WARNING, f"arm did not ack law {late.controller} (seq {late.seq})")]


class ArmLink:
    """Zenoh session, publishers, subscribers and liveliness of one autopilot (see module docstring)."""

    def __init__(self, ep: Endpoints, *, session_factory=None) -> None:
        self.ep = ep
        self._bus = bus.BusNode(ep.zenoh_router, session_factory=session_factory, config_file=ep.zenoh_config)
        self._pub_setpoint = None
        self._pub_vehicle = None
        self._pub_control = None
        self._history: StampedBuffer[codec.ArmState] = StampedBuffer(HISTORY)
        self._lock = self._history.cond
        self._alive_news: collections.deque = collections.deque()
        self._acks: collections.deque = collections.deque()
        self._arm_state: codec.ArmState | None = None
        self._last_setpoint: codec.ArmSetpoint | None = None  # the last one published
        self._current_us: int | None = None  # the autopilot's current step t_k (sim time, us), once known
        self._step_us: int | None = None
        self._token_alive = False  # the arm controller's liveliness token is there
        self._answering = True  # the plant's newest arm state says the arm controller answers
        self.counters = {"arm_states": 0, "bad_arm_state": 0, "published": 0, "publish_errors": 0,
                         "setpoints_published": 0,
                         "arm_alive_changes": 0, "late_arm_state": 0, "reordered_arm_state": 0,
                         "controls_published": 0, "control_acks": 0, "bad_control_ack": 0,
                         "future_arm_state": 0, "arm_not_answering": 0}

    # --- lifecycle -----------------------------------------------------------------------------------
    def open(self) -> "ArmLink":
        self._last_setpoint = None
        import zenoh

        # before any declaration: the liveliness subscriber (history) may call back at once
        self._put_kind = zenoh.SampleKind.PUT
        self._bus.open(self._declare)
        log.info("zenoh: connected towards %s; arm state %s, alive %s", self.ep.zenoh_router,
                 self.ep.key_arm_state, self.ep.key_alive(ARM_PROCESS))
        return self

    def _declare(self, node: bus.BusNode) -> None:
        ep = self.ep
        self._pub_setpoint = node.publisher(ep.key_arm_setpoint)
        self._pub_vehicle = node.publisher(ep.key_vehicle_state)
        self._pub_control = node.publisher(ep.key_arm_control)
        node.subscriber(ep.key_arm_state, self._on_arm_state)
        node.subscriber(ep.key_arm_control_ack, self._on_control_ack)
        node.token(ep.key_alive(OWN_PROCESS))
        node.liveliness_subscriber(ep.key_alive(ARM_PROCESS), self._on_arm_alive)

    def close(self) -> None:
        self._bus.close()
        self._pub_setpoint = self._pub_vehicle = self._pub_control = None

    @property
    def is_open(self) -> bool:
        return self._bus.is_open

    # --- callbacks (Zenoh threads) ---------------------------------------------------------------------
    def _on_arm_state(self, sample) -> None:
        try:
            st = codec.ArmState.decode(sample.payload.to_bytes())
        except codec.CodecError as exc:
            with self._lock:
                self.counters["bad_arm_state"] += 1
                n = self.counters["bad_arm_state"]
            _limited(n, "dropped arm state payload (%d so far): %s", n, exc)
            return
        with self._lock:
            self.counters["arm_states"] += 1
            if lockstep.beyond_next_step(st.time_us, self._current_us, self._step_us):
                self.counters["future_arm_state"] += 1
                n = self.counters["future_arm_state"]
                refused = True
            else:
                refused = False
                self._take_in_order(st)
                self._arm_state = self._history.newest
                news = self._judge_answers(self._arm_state)
        if refused:
            _limited(n, "arm state stamped t=%d us refused: beyond the step after t=%s us (%d so far)",
                     st.time_us, self._current_us, n)
        elif news is not None:
            log.log(logging.INFO if news else logging.WARNING,
                    "arm controller %s (plant: last torque applied t=%d us, arm state t=%d us)",
                    "answers in lockstep again" if news else "NOT answering in lockstep",
                    self._arm_state.torque_time_us, self._arm_state.time_us)

    def _judge_answers(self, newest: codec.ArmState) -> bool | None:
        """Under ``_lock``: whether the arm controller answers, from the plant's ``newest`` arm state;
        the new verdict when it changed (queued as alive news when the token is there), else None."""
        answering = lockstep.arm_answers(newest)
        if answering == self._answering:
            return None
        self._answering = answering
        if not answering:
            self.counters["arm_not_answering"] += 1
        if self._token_alive:
            self._alive_news.append(answering)
        return answering

    def _take_in_order(self, st: codec.ArmState) -> None:
        """Under ``_lock``: keep the history in time order (one that arrives after a newer one is
        counted ``reordered_arm_state``). One older than all of it means the plant restarted (sim time
        went back), and the history starts over."""
        oldest = self._history.oldest
        if oldest is not None and st.time_us < oldest.time_us:
            self._history.clear()
        if self._history.insert(st):
            self.counters["reordered_arm_state"] += 1

    def _on_control_ack(self, sample) -> None:
        try:
            ack = codec.ArmControlAck.decode(sample.payload.to_bytes())
        except codec.CodecError as exc:
            with self._lock:
                self.counters["bad_control_ack"] += 1
                n = self.counters["bad_control_ack"]
            _limited(n, "dropped arm control ack payload (%d so far): %s", n, exc)
            return
        with self._lock:
            self.counters["control_acks"] += 1
            self._acks.append(ack)

    def _on_arm_alive(self, sample) -> None:
        token = sample.kind == self._put_kind
        with self._lock:
            self._token_alive = token
            self._alive_news.append(token and self._answering)
            self.counters["arm_alive_changes"] += 1
            answering = self._answering
        log.info("arm controller token %s (%s)%s", "declared" if token else "LOST", sample.key_expr,
                 "" if answering else "; the plant says it does not answer in lockstep")

    # --- loop side ------------------------------------------------------------------------------------------
    @property
    def arm_state(self) -> codec.ArmState | None:
        """Newest joint state received (None before the first)."""
        return self._arm_state

    def arm_state_for(self, time_us: int, step_us: int, timeout_s: float) -> codec.ArmState | None:
        """The joint state of the step at ``time_us``: the one the step after it, t = ``time_us +
        step_us``, is answered with by the lockstep rule (``lockstep.flight_control_arm_state``, the
        newest stamped before t). The flight controller of t_k asks for t_{k-1}'s, telemetry for t_k's.

        While the plant's arm bus is flowing (the newest state is of the step before ``time_us``) it
        first waits up to ``timeout_s`` wall seconds for the one stamped ``time_us``: the plant sends
        it beside HIL_SENSOR but over another transport, so which arrives first is a race; taking it
        by its stamp keeps lockstep runs deterministic. With no recent state (no bus, or a plant
        without one) it returns at once; on a timeout it counts ``late_arm_state`` and returns the
        newest older one (None when there is none)."""
        history = self._history
        with self._lock:
            st = history.newest
            if st is not None and time_us - step_us <= st.time_us < time_us:
                deadline = time.monotonic() + timeout_s
                if not history.wait_until(lambda: history.newest is not None and history.newest.time_us >= time_us,
                                          deadline):
                    self.counters["late_arm_state"] += 1
            return lockstep.flight_control_arm_state(history, time_us + step_us)

    def begin_step(self, t_us: int, step_us: int) -> None:
        """The autopilot's current step is ``t_us`` (sim time, us), steps of ``step_us``: arm states
        stamped after ``t_us + step_us`` are refused from now on, and any kept from before the step
        was known are dropped (counted ``future_arm_state``)."""
        with self._lock:
            self._current_us, self._step_us = t_us, step_us
            dropped = self._history.drop_after(t_us + step_us)
            if dropped:
                self.counters["future_arm_state"] += dropped
                self._arm_state = self._history.newest

    def take_alive_news(self) -> list[bool]:
        """Arm controller liveliness news since the last call, in order (True = alive: its token is
        there and it answers in lockstep)."""
        with self._lock:
            news = list(self._alive_news)
            self._alive_news.clear()
        return news

    def take_acks(self) -> list[codec.ArmControlAck]:
        """The arm controller's acknowledgements since the last call, in order."""
        with self._lock:
            acks = list(self._acks)
            self._acks.clear()
        return acks

    @property
    def control_matched(self) -> bool:
        """True when the arm controller's subscriber of ``uam/S/arm/control`` is connected (a put
        before that is lost)."""
        return bus.matched(self._pub_control)

    def publish_control(self, ctl: codec.ArmControl) -> bool:
        """Send the joint law ``ctl`` (never raises: counted instead); True when it went out."""
        if self._pub_control is None:  # not open
            return False
        try:
            self._pub_control.put(ctl.encode())
        except Exception as exc:  # noqa: BLE001 - the flight goes on without the bus
            self.counters["publish_errors"] += 1
            _first_only(self.counters["publish_errors"], "zenoh publish failed: %s", exc)
            return False
        self.counters["controls_published"] += 1
        return True

    def publish(self, vehicle_state: codec.VehicleState, arm_setpoint: codec.ArmSetpoint) -> None:
        """Publish one step's arm setpoint (if due: :func:`setpoint_due`), then its vehicle state (never
        raises: counted instead). The order matters: see the module docstring."""
        if self._pub_vehicle is None:  # not open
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
            _first_only(self.counters["publish_errors"], "zenoh publish failed: %s", exc)
