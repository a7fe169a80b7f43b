"""The arm controller's Zenoh node: answers every arm state with one joint torque.

Transport only. The t_{k-1} input rule is ``arm_controller.inputs``, the threads that answer are
``arm_controller.worker``, the joint law and its replacement by the autopilot's is
``arm_controller.law``, the target handling ``arm_controller.targets``.

Keys (``uam_sitl.contracts.instance.Endpoints``), payloads (``uam_sitl.contracts.codec``):

- in:  ``uam/S/arm/state`` (plant), ``uam/S/arm/setpoint``, ``uam/S/vehicle/state`` and
  ``uam/S/arm/control`` (autopilot), the autopilot's liveliness token ``uam/S/alive/autopilot``;
- out: ``uam/S/arm/torque`` with ``time_us`` = the answered state's; ``uam/S/arm/control_ack``; the
  liveliness token ``uam/S/alive/arm``, declared once a torque subscriber (the plant) is matched and
  the first arm state has arrived: the plant waits for an answer to every state it publishes while
  the token is there, so the token must not come before the plant's samples reach this node (a put
  right after a subscriber is declared is lost; seen: one step of the plant waiting out its bound).

Every callback runs on the Zenoh thread that received the sample: it decodes, stores, and answers
the arm states whose inputs are all here, the new one or one that waited for this input; an arm
state still missing its inputs waits for them (``arm_controller.worker``). A payload that does
not decode is dropped, counted (``garbled_<input>``) and logged.
"""

from __future__ import annotations

import logging
from typing import Callable, Protocol

from uam_sitl.contracts import bus
from uam_sitl.contracts.codec import (
    ArmControl,
    ArmControlAck,
    ArmSetpoint,
    ArmState,
    ArmTorque,
    CodecError,
    VehicleState,
)
from uam_sitl.contracts.instance import Endpoints
from uam_sitl.control.config import ControlConfig

from .config import ArmConfig
from .inputs import InputPolicy, limited
from .law import LawInForce, build_joint_law
from .targets import JointTargets
from .worker import Answerer

log = logging.getLogger("arm_controller.node")


class JointLaw(Protocol):
    """What the node needs of the joint control law (``uam_sitl.control.joint.JointController``)."""

    def update(self, t_us: int, arm_state: ArmState, vehicle_state: VehicleState | None,
               arm_setpoint: ArmSetpoint) -> tuple[float, float]:
        """Joint motor torques (N m) at sim time ``t_us``; ``vehicle_state`` None: hold the joints."""


COUNTERS = (
    "arm_states",          # arm states received (decoded)
    "torques",             # torques published
    "vehicle_states",      # vehicle states received
    "setpoints",           # setpoints received
    "garbled_arm_state",   # payloads that did not decode, per key
    "garbled_vehicle_state",
    "garbled_setpoint",
    "clamped_targets",     # joint targets outside the range, clamped
    "nan_targets",         # joint targets NaN, ignored (joint keeps its target)
    "late_vehicle_state",  # vehicle state of t_{k-1} not there within input_timeout_s
    "no_vehicle_state",    # torques computed without a vehicle state (joints held)
    "duplicate_arm_state",  # an arm state with the same time as the previous one
    "time_reset",          # sim time went back (plant restarted): history cleared
    "law_errors",          # the law raised or returned a non-finite torque (zero torque sent)
    "worker_errors",       # an unexpected exception in handling one input (logged; the worker goes on)
    "deferred",            # arm states whose inputs were not here on arrival (answered when they come, or late)
    "older_vehicle_state",  # answered with a vehicle state older than t_{k-1} (lockstep broken or late)
    "reordered_inputs",    # a vehicle state or setpoint that arrived after a newer one (put back in order)
    "future_inputs",       # ... stamped beyond the step after the newest arm state: refused, never kept
    "controls",            # joint-law configurations received (uam/S/arm/control)
    "garbled_control",     # ... that did not decode (no answer: their number is unknown)
    "controls_accepted",   # ... put in force at their step (acknowledged)
    "controls_refused",    # ... refused (acknowledged with the reason; the law in force stays)
    "law_switches",        # configurations that changed the joint law
    "acks",                # acknowledgements published
)


class ArmNode:
    """One arm controller. The constructor does no I/O; ``open()`` (or ``with``) starts it.

    ``law`` is the joint control law at start; ``control``: the ``ControlConfig`` it was built from
    (the base of the autopilot's configurations; None: they are all refused), ``build_law``: the
    constructor of a new law (``arm_controller.law.build_joint_law``). ``session_factory(router) ->
    zenoh.Session`` opens the session (default ``uam_sitl.contracts.bus.open_session``).
    ``counters`` counts every event of ``COUNTERS``.
    """

    def __init__(self, config: ArmConfig, endpoints: Endpoints, law: JointLaw, *,
                 control: ControlConfig | None = None, build_law: Callable = build_joint_law,
                 session_factory: Callable | None = None) -> None:
        self.config = config
        self.endpoints = endpoints
        self.counters: dict[str, int] = {name: 0 for name in COUNTERS}
        self._bus = bus.BusNode(endpoints.zenoh_router, session_factory=session_factory,
                                config_file=endpoints.zenoh_config)
        self._publisher = None
        self._ack_publisher = None
        self._token = None                     # liveliness token uam/S/alive/arm, once torques can arrive
        self._got_arm_state = False            # an arm state has arrived (the plant's samples reach us)
        self.inputs = InputPolicy(config, self.counters)
        self._cond = self.inputs.cond
        self.law_in_force = LawInForce(law, control, build=build_law, counters=self.counters)
        self._answerer = Answerer(self.inputs, self.law_in_force, self._publish, self.counters)
        self.on_torque: Callable[[ArmTorque], None] | None = None  # hook for tests and telemetry
        self.on_ack: Callable[[ArmControlAck], None] | None = None  # hook for tests

    @property
    def law(self) -> JointLaw:
        """The joint law in force."""
        return self.law_in_force.law

    # --- life cycle ------------------------------------------------------------------------------------
    def open(self) -> "ArmNode":
        """Open the Zenoh session, declare publishers and subscribers, start the worker; on any
        failure everything opened is closed again."""
        try:
            self._bus.open(self._declare)
        except BaseException:
            self._answerer.stop()
            raise
        ep = self.endpoints
        log.info("arm controller %d up: %s -> %s, controller %s, q1 [%.3f, %.3f], q2 [%.3f, %.3f] rad",
                 ep.sysid, ep.key_arm_state, ep.key_arm_torque, self.config.controller,
                 self.config.q1_min, self.config.q1_max, self.config.q2_min, self.config.q2_max)
        return self

    def _declare(self, node: bus.BusNode) -> None:
        ep = self.endpoints
        self._publisher = node.publisher(ep.key_arm_torque)
        self._ack_publisher = node.publisher(ep.key_arm_control_ack)
        node.subscriber(ep.key_vehicle_state, self._on_vehicle_state)
        node.subscriber(ep.key_arm_setpoint, self._on_setpoint)
        node.subscriber(ep.key_arm_control, self._on_control)
        node.liveliness_subscriber(ep.key_alive("autopilot"), self._on_autopilot_liveliness)
        node.subscriber(ep.key_arm_state, self._on_arm_state)
        self._answerer.start()
        # The liveliness token says "torques reach the plant": declared (by the worker: never from a
        # Zenoh callback) once the torque publisher has a subscriber. A plant that sees the token and
        # waits for torques then never waits for ones lost before the route existed.
        node.matching_listener(self._publisher, self._on_torque_matching)
        if bus.matched(self._publisher):
            self._answerer.call_soon(self._declare_token)

    def close(self) -> None:
        """Stop the worker, undeclare everything and close the session (idempotent)."""
        self._answerer.stop()
        was_open = self._bus.is_open
        self._bus.close()
        self._token = self._publisher = self._ack_publisher = None
        if was_open:
            log.info("arm controller %d closed; counters %s", self.endpoints.sysid, self.counters)

    def __enter__(self) -> "ArmNode":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def torque_matched(self) -> bool:
        """True once a subscriber of ``uam/S/arm/torque`` (the plant) is connected to this node."""
        return bus.matched(self._publisher)

    @property
    def autopilot_alive(self) -> bool:
        return self.inputs.autopilot_alive

    @property
    def targets(self) -> JointTargets:
        return self.inputs.targets

    @property
    def token_declared(self) -> bool:
        return self._token is not None

    # --- Zenoh callbacks (Zenoh threads: decode, store, hand over; never block) -------------------------
    def _garbled(self, what: str, key: str, exc: Exception) -> None:
        name = f"garbled_{what}"
        with self._cond:
            self.counters[name] += 1
            n = self.counters[name]
        limited(n, "dropped a payload on %s that does not decode (%s); %d so far", key, exc, n)

    def _on_arm_state(self, sample) -> None:
        try:
            st = ArmState.decode(sample.payload.to_bytes())
        except CodecError as exc:
            self._garbled("arm_state", self.endpoints.key_arm_state, exc)
            return
        if not self._got_arm_state:
            self._got_arm_state = True
            self._answerer.call_soon(self._declare_token)  # the plant's samples reach us: we may say we are here
        self._answerer.submit(st)

    def _on_vehicle_state(self, sample) -> None:
        try:
            vs = VehicleState.decode(sample.payload.to_bytes())
        except CodecError as exc:
            self._garbled("vehicle_state", self.endpoints.key_vehicle_state, exc)
            return
        self.push_vehicle_state(vs)

    def _on_setpoint(self, sample) -> None:
        try:
            sp = ArmSetpoint.decode(sample.payload.to_bytes())
        except CodecError as exc:
            self._garbled("setpoint", self.endpoints.key_arm_setpoint, exc)
            return
        self.push_setpoint(sp)

    def _on_control(self, sample) -> None:
        try:
            ctl = ArmControl.decode(sample.payload.to_bytes())
        except CodecError as exc:
            self._garbled("control", self.endpoints.key_arm_control, exc)
            return
        self.push_control(ctl)

    def _on_autopilot_liveliness(self, sample) -> None:
        import zenoh

        self.set_autopilot_alive(sample.kind == zenoh.SampleKind.PUT)

    def _on_torque_matching(self, status) -> None:
        if status.matching and self._token is None:
            self._answerer.call_soon(self._declare_token)

    # --- inputs (also the entry points of the in-process tests) ------------------------------------------
    def push_vehicle_state(self, vs: VehicleState) -> None:
        with self._cond:
            self.inputs.push_vehicle_state(vs)  # a state kept notifies the waiters (StampedBuffer.insert)
        self._answerer.answer_deferred()  # an arm state that waited for it is answered on this thread

    def push_setpoint(self, sp: ArmSetpoint) -> None:
        with self._cond:
            self.inputs.push_setpoint(sp)

    def push_control(self, ctl: ArmControl) -> None:
        """A configuration of the joint law: waits for its step, or is refused at once."""
        with self._cond:
            self.counters["controls"] += 1
            refusal = self.law_in_force.offer(ctl, self.inputs.prev_time)
        if refusal is not None:
            self._publish(None, [refusal])

    def set_autopilot_alive(self, alive: bool) -> None:
        with self._cond:
            changed = self.inputs.set_autopilot_alive(alive)
            self._cond.notify_all()
        if changed:
            log.log(logging.INFO if alive else logging.WARNING, "autopilot %s",
                    "alive" if alive else "gone: holding the joints")
        self._answerer.answer_deferred()  # gone: nothing to wait for any more

    # --- answers -----------------------------------------------------------------------------------------
    def answer(self, st: ArmState) -> ArmTorque:
        """The torque answering arm state ``st`` (time_us = st.time_us); waits for late inputs."""
        return self._answerer.answer(st)

    def _declare_token(self) -> None:
        if self._token is not None or not self._bus.is_open or self._answerer.stopping:
            return
        if not (self._got_arm_state and self.torque_matched()):
            return  # the other of the two events queues this again
        key = self.endpoints.key_alive("arm")
        self._token = self._bus.token(key)
        log.info("torque subscriber (plant) matched and its arm states arrive: liveliness token %s declared", key)

    def _publish(self, torque: ArmTorque | None, acks: list) -> None:
        """One answer (None: acks only) and the acknowledgements that go with it, torque first."""
        if torque is not None:
            pub = self._publisher
            if pub is not None and not self._answerer.stopping:
                try:
                    pub.put(torque.encode())
                except Exception as exc:  # noqa: BLE001 - a closing session must not kill the worker
                    log.warning("torque put failed: %s", exc)
                    return
                with self._cond:
                    self.counters["torques"] += 1
            if self.on_torque is not None:
                self.on_torque(torque)
        for ack in acks:
            log.log(logging.INFO if ack.accepted else logging.WARNING,
                    "control configuration %d: %s, joint law %s in force (from t=%d us)%s", ack.seq,
                    "accepted" if ack.accepted else "refused", ack.controller, ack.time_us,
                    f": {ack.reason}" if ack.reason else "")
            pub = self._ack_publisher
            if pub is not None:
                try:
                    pub.put(ack.encode())
                except Exception as exc:  # noqa: BLE001
                    log.warning("control ack put failed: %s", exc)
                    continue
                with self._cond:
                    self.counters["acks"] += 1
            if self.on_ack is not None:
                self.on_ack(ack)
