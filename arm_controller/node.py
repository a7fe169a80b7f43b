"""The arm controller's Zenoh node: answers every arm state with one joint torque.

Transport and ordering only; the control law is ``uam_sitl.control.joint.JointController`` (or any
object with the same ``update`` method), the target handling is ``arm_controller.targets``.

Keys (``uam_sitl.contracts.instance.Endpoints``), payloads (``uam_sitl.contracts.codec``):

- in:  ``uam/S/arm/state`` (plant), ``uam/S/arm/setpoint`` and ``uam/S/vehicle/state`` (autopilot),
  the autopilot's liveliness token ``uam/S/alive/autopilot``;
- out: ``uam/S/arm/torque`` with ``time_us`` = the answered state's; the liveliness token
  ``uam/S/alive/arm``, declared once a torque subscriber (the plant) is matched and the first arm
  state has arrived: the plant waits for an answer to every state it publishes while the token is
  there, so the token must not come before the plant's samples reach this node (a put right after a
  subscriber is declared is lost, PITFALLS.md; seen: one step of the plant waiting out its bound).

Ordering (ARCHITECTURE.md, "Time step and ordering"): the torque answering the arm state of t_k uses
the vehicle state and the setpoints stamped before t_k, i.e. those of t_{k-1}. They are normally
already here; while the autopilot is alive and keeps pace (its newest state is the one of t_{k-2})
and they are missing, the worker waits for them under the wall-clock bound ``input_timeout_s``, then
goes on with the newest and counts a late input. After a timeout it does not wait again until the
autopilot publishes again (a stalled autopilot costs one timeout, not one per step).

Threads: when the inputs are already here and nothing is queued, the arm-state callback answers on
the Zenoh thread (the common case: no hand-over latency). Otherwise it hands the state to one worker
thread that waits, so a callback never blocks the Zenoh receive thread that delivers the inputs it
would wait for. Answers go out in arm-state order either way.
"""

from __future__ import annotations

import collections
import logging
import math
import queue
import threading
import time
from typing import Callable, Protocol

from uam_sitl.contracts.codec import (
    ArmSetpoint,
    ArmState,
    ArmTorque,
    CodecError,
    VehicleState,
    insert_in_time_order,
)
from uam_sitl.contracts.instance import Endpoints

from .config import ArmConfig
from .targets import JointTargets, apply_setpoint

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
    "deferred",            # arm states answered by the worker (inputs not yet here), not inline
    "older_vehicle_state",  # answered with a vehicle state older than t_{k-1} (lockstep broken or late)
    "reordered_inputs",    # a vehicle state or setpoint that arrived after a newer one (put back in order)
)


_DECLARE_TOKEN = object()  # worker-queue item: declare the liveliness token


class _Limited:
    """Log the first few occurrences of a problem, then every ``every``-th (bad input must not flood)."""

    def __init__(self, first: int = 5, every: int = 1000) -> None:
        self.first, self.every = first, every

    def should(self, count: int) -> bool:
        return count <= self.first or count % self.every == 0


class ArmNode:
    """One arm controller. The constructor does no I/O; ``open()`` (or ``with``) starts it.

    ``law`` is the joint control law; ``session_factory(router) -> zenoh.Session`` opens the session
    (default ``uam_sitl.contracts.bus.open_session``). ``counters`` counts every event of ``COUNTERS``.
    """

    def __init__(self, config: ArmConfig, endpoints: Endpoints, law: JointLaw, *,
                 session_factory: Callable | None = None) -> None:
        self.config = config
        self.endpoints = endpoints
        self.law = law
        self.counters: dict[str, int] = {name: 0 for name in COUNTERS}
        self._session_factory = session_factory
        self._session = None
        self._entities: list = []
        self._publisher = None
        self._cond = threading.Condition()
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._worker: threading.Thread | None = None
        self._stop = threading.Event()
        self._limited = _Limited()
        # state guarded by _cond
        self._vehicle_states: collections.deque = collections.deque(maxlen=config.history)
        self._setpoints: collections.deque = collections.deque(maxlen=config.history)
        self._targets = JointTargets()
        self._prev_time: int | None = None     # t_{k-1}: time of the previous arm state answered
        self._prev2_time: int | None = None    # t_{k-2}
        self._autopilot_alive = False
        self._vs_stalled = False               # a wait timed out; don't wait until new input arrives
        self._busy = False                     # an answer is being computed (inline or by the worker)
        self._pending = 0                      # arm states handed to the worker, not yet answered
        self._token = None                     # liveliness token uam/S/alive/arm, once torques can arrive
        self._got_arm_state = False            # an arm state has arrived (the plant's samples reach us)
        self.on_torque: Callable[[ArmTorque], None] | None = None  # hook for tests and telemetry

    # --- life cycle ------------------------------------------------------------------------------------
    def open(self) -> "ArmNode":
        """Open the Zenoh session, declare publisher, subscribers and the liveliness token, start the worker."""
        import zenoh

        from uam_sitl.contracts.bus import direct, open_session

        factory = self._session_factory or open_session
        ep = self.endpoints
        self._session = factory(ep.zenoh_router)
        s = self._session
        self._publisher = s.declare_publisher(ep.key_arm_torque, congestion_control=zenoh.CongestionControl.BLOCK,
                                              express=True)
        self._entities = [
            s.declare_subscriber(ep.key_vehicle_state, direct(self._on_vehicle_state)),
            s.declare_subscriber(ep.key_arm_setpoint, direct(self._on_setpoint)),
            s.liveliness().declare_subscriber(ep.key_alive("autopilot"), self._on_autopilot_liveliness,
                                              history=True),
            s.declare_subscriber(ep.key_arm_state, direct(self._on_arm_state)),
        ]
        self._stop.clear()
        self._worker = threading.Thread(target=self._run_worker, name="arm-worker", daemon=True)
        self._worker.start()
        # The liveliness token says "torques reach the plant": declared (by the worker: never from a
        # Zenoh callback) once the torque publisher has a subscriber. A plant that sees the token and
        # waits for torques then never waits for ones lost before the route existed (PITFALLS.md).
        self._entities.append(self._publisher.declare_matching_listener(self._on_torque_matching))
        if self._publisher.matching_status.matching:
            self._queue.put(_DECLARE_TOKEN)
        log.info("arm controller %d up: %s -> %s, controller %s, q1 [%.3f, %.3f], q2 [%.3f, %.3f] rad",
                 ep.sysid, ep.key_arm_state, ep.key_arm_torque, self.config.controller,
                 self.config.q1_min, self.config.q1_max, self.config.q2_min, self.config.q2_max)
        return self

    def close(self) -> None:
        """Stop the worker, undeclare everything and close the session (idempotent)."""
        self._stop.set()
        self._queue.put(None)
        with self._cond:
            self._cond.notify_all()
        if self._worker is not None:
            self._worker.join(timeout=2.0)
            self._worker = None
        for ent in reversed(self._entities):
            try:
                ent.undeclare()
            except Exception:  # noqa: BLE001 - closing must go on
                pass
        self._entities = []
        if self._token is not None:
            try:
                self._token.undeclare()
            except Exception:  # noqa: BLE001
                pass
            self._token = None
        if self._publisher is not None:
            try:
                self._publisher.undeclare()
            except Exception:  # noqa: BLE001
                pass
            self._publisher = None
        if self._session is not None:
            self._session.close()
            self._session = None
            log.info("arm controller %d closed; counters %s", self.endpoints.sysid, self.counters)

    def __enter__(self) -> "ArmNode":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def torque_matched(self) -> bool:
        """True once a subscriber of ``uam/S/arm/torque`` (the plant) is connected to this node."""
        pub = self._publisher
        return pub is not None and bool(pub.matching_status.matching)

    @property
    def autopilot_alive(self) -> bool:
        return self._autopilot_alive

    @property
    def targets(self) -> JointTargets:
        return self._targets

    # --- Zenoh callbacks (Zenoh threads: decode, store, hand over; never block) -------------------------
    def _garbled(self, what: str, key: str, exc: Exception) -> None:
        name = f"garbled_{what}"
        with self._cond:
            self.counters[name] += 1
            n = self.counters[name]
        if self._limited.should(n):
            log.warning("dropped a payload on %s that does not decode (%s); %d so far", key, exc, n)

    def _on_arm_state(self, sample) -> None:
        try:
            st = ArmState.decode(sample.payload.to_bytes())
        except CodecError as exc:
            self._garbled("arm_state", self.endpoints.key_arm_state, exc)
            return
        if not self._got_arm_state:
            self._got_arm_state = True
            self._queue.put(_DECLARE_TOKEN)  # the plant's samples reach us now: we may say we are here
        with self._cond:
            inline = self._pending == 0 and not self._busy and self._ready_now(st)
            if inline:
                self._busy = True
            else:
                self._pending += 1
                self.counters["deferred"] += 1
        if not inline:
            self._queue.put(st)
            return
        try:  # fast path: inputs here, nothing queued: answer on this thread (no hand-over latency)
            self._publish(self.answer(st))
        finally:
            with self._cond:
                self._busy = False
                self._cond.notify_all()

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

    def _on_autopilot_liveliness(self, sample) -> None:
        import zenoh

        alive = sample.kind == zenoh.SampleKind.PUT
        with self._cond:
            changed = alive != self._autopilot_alive
            self._autopilot_alive = alive
            if not alive:  # its last state goes stale: hold the joints until it is back
                self._vehicle_states.clear()
            self._cond.notify_all()
        if changed:
            log.log(logging.INFO if alive else logging.WARNING, "autopilot %s",
                    "alive" if alive else "gone: holding the joints")

    # --- inputs (also the entry points of the in-process tests) ------------------------------------------
    def push_vehicle_state(self, vs: VehicleState) -> None:
        with self._cond:
            self.counters["vehicle_states"] += 1
            self._insert_in_order(self._vehicle_states, vs)
            self._vs_stalled = False
            self._cond.notify_all()

    def push_setpoint(self, sp: ArmSetpoint) -> None:
        with self._cond:
            self.counters["setpoints"] += 1
            self._insert_in_order(self._setpoints, sp)
            self._cond.notify_all()

    def _insert_in_order(self, items: collections.deque, item) -> None:
        """Under ``_cond``: add ``item`` to ``items`` in time order (``codec.insert_in_time_order``); one
        that arrives after a newer one is counted ``reordered_inputs``."""
        if insert_in_time_order(items, item):
            self.counters["reordered_inputs"] += 1

    def set_autopilot_alive(self, alive: bool) -> None:
        with self._cond:
            self._autopilot_alive = alive
            if not alive:
                self._vehicle_states.clear()
            self._cond.notify_all()

    # --- the work --------------------------------------------------------------------------------------
    def _run_worker(self) -> None:
        while not self._stop.is_set():
            st = self._queue.get()
            if st is None:
                continue
            if st is _DECLARE_TOKEN:
                self._declare_token()
                continue
            with self._cond:
                while self._busy:  # an inline answer of an earlier state is still going
                    self._cond.wait()
                self._busy = True
            try:
                self._publish(self.answer(st))
            finally:
                with self._cond:
                    self._busy = False
                    self._pending -= 1
                    self._cond.notify_all()

    def _on_torque_matching(self, status) -> None:
        if status.matching and self._token is None:
            self._queue.put(_DECLARE_TOKEN)

    def _declare_token(self) -> None:
        if self._token is not None or self._session is None or self._stop.is_set():
            return
        if not (self._got_arm_state and self.torque_matched()):
            return  # the other of the two events queues this again
        key = self.endpoints.key_alive("arm")
        self._token = self._session.liveliness().declare_token(key)
        log.info("torque subscriber (plant) matched and its arm states arrive: liveliness token %s declared", key)

    @property
    def token_declared(self) -> bool:
        return self._token is not None

    def _publish(self, torque: ArmTorque) -> None:
        pub = self._publisher
        if pub is not None and not self._stop.is_set():
            try:
                pub.put(torque.encode())
            except Exception as exc:  # noqa: BLE001 - a closing session must not kill the worker
                log.warning("torque put failed: %s", exc)
                return
            with self._cond:
                self.counters["torques"] += 1
        if self.on_torque is not None:
            self.on_torque(torque)

    def _ready_now(self, st: ArmState) -> bool:
        """Under ``_cond``: True if answering ``st`` needs no wait (so a Zenoh thread may do it)."""
        prev = self._prev_time
        if prev is None or st.time_us <= prev or not self._autopilot_alive:
            return True
        return not self._vs_needed(prev, self._prev2_time)

    def _vs_needed(self, prev: int, prev2: int | None) -> bool:
        """The vehicle state of t_{k-1} is missing and worth waiting for.

        In lockstep the one of t_{k-2} is here for sure (the answer to t_{k-1} used it), so only the one
        of t_{k-1} can be in flight: wait while the newest is older than t_{k-1}. A newest state older
        than t_{k-2} means the plant is not waiting for the autopilot (free run before lockstep), and one
        newer than t_{k-1} (the autopilot's first, at start-up) means t_{k-1}'s will not come: nothing to
        wait for. (Samples are kept in time order, so one that arrives after a newer one still takes its
        place.) Setpoints are not waited for: the autopilot publishes one only when it changes, and
        before that step's vehicle state on the same session (autopilot.arm_link), so the setpoint of
        t_{k-1}, if any, is here once its vehicle state is."""
        if self._vs_stalled or not self._vehicle_states or prev2 is None:
            return False
        return prev2 <= self._vehicle_states[-1].time_us < prev

    def _wait_inputs(self, prev: int, prev2: int | None) -> None:
        """Wait (under ``_cond``) for the vehicle state stamped t_{k-1} = ``prev``; count a late one."""
        deadline = None
        while not self._stop.is_set() and self._autopilot_alive:
            if not self._vs_needed(prev, prev2):
                return
            now = time.monotonic()
            if deadline is None:
                deadline = now + self.config.input_timeout_s
            if now >= deadline:
                self._vs_stalled = True
                self.counters["late_vehicle_state"] += 1
                n = self.counters["late_vehicle_state"]
                if self._limited.should(n):
                    log.warning("vehicle state of t=%d us not here within %.3f s: using the newest (%d late)",
                                prev, self.config.input_timeout_s, n)
                return
            self._cond.wait(deadline - now)

    def _reset_history(self, t_us: int) -> None:
        self.counters["time_reset"] += 1
        log.warning("sim time went back to %d us (previous %s): plant restarted, history cleared",
                    t_us, self._prev_time)
        self._vehicle_states.clear()
        self._setpoints.clear()
        self._prev_time = self._prev2_time = None

    def _select(self, st: ArmState) -> VehicleState | None:
        """Under ``_cond``: apply the setpoints stamped before ``st`` and pick its vehicle state."""
        t = st.time_us
        while self._setpoints and self._setpoints[0].time_us < t:
            sp = self._setpoints.popleft()
            self._targets, clamped = apply_setpoint(self._targets, sp, self.config)
            nan = [j for j, v in (("q1", sp.q1), ("q2", sp.q2)) if math.isnan(v)]
            if nan:
                self.counters["nan_targets"] += len(nan)
            if clamped:
                self.counters["clamped_targets"] += len(clamped)
                n = self.counters["clamped_targets"]
                if self._limited.should(n):
                    log.warning("arm setpoint t=%d us: %s outside the joint range, clamped to q1=%.4f q2=%.4f rad "
                                "(requested q1=%.4f q2=%.4f); %d so far", sp.time_us, ",".join(clamped),
                                self._targets.q1, self._targets.q2, sp.q1, sp.q2, n)
        vs = None
        for cand in reversed(self._vehicle_states):
            if cand.time_us < t:
                vs = cand
                break
        if vs is not None and t - vs.time_us > self.config.max_vehicle_state_age_us:
            vs = None
        if vs is not None and self._prev_time is not None and vs.time_us < self._prev_time:
            self.counters["older_vehicle_state"] += 1
            n = self.counters["older_vehicle_state"]
            if self._limited.should(n):
                log.warning("arm state t=%d us answered with the vehicle state of t=%d us, older than t_{k-1}=%d us "
                            "(newest %s, t_{k-2}=%s, autopilot alive %s); %d so far", t, vs.time_us, self._prev_time,
                            self._vehicle_states[-1].time_us if self._vehicle_states else None, self._prev2_time,
                            self._autopilot_alive, n)
        return vs

    def answer(self, st: ArmState) -> ArmTorque:
        """The torque answering arm state ``st`` (time_us = st.time_us); waits for late inputs."""
        with self._cond:
            self.counters["arm_states"] += 1
            if self._prev_time is not None:
                if st.time_us < self._prev_time:
                    self._reset_history(st.time_us)
                elif st.time_us == self._prev_time:
                    self.counters["duplicate_arm_state"] += 1
            if self._prev_time is not None and st.time_us > self._prev_time:
                self._wait_inputs(self._prev_time, self._prev2_time)
            vs = self._select(st)
            if vs is None:
                self.counters["no_vehicle_state"] += 1
            if self._prev_time is None or st.time_us > self._prev_time:
                self._prev2_time, self._prev_time = self._prev_time, st.time_us
            setpoint = self._targets.as_setpoint(st.time_us)
        try:
            tau1, tau2 = self.law.update(st.time_us, st, vs, setpoint)
            tau1, tau2 = float(tau1), float(tau2)
            if not (math.isfinite(tau1) and math.isfinite(tau2)):
                raise ValueError(f"non-finite torque ({tau1}, {tau2})")
        except Exception as exc:  # noqa: BLE001 - the plant must get an answer every step
            with self._cond:
                self.counters["law_errors"] += 1
                n = self.counters["law_errors"]
            if self._limited.should(n):
                log.error("joint law failed at t=%d us (%s): sending zero torque; %d so far", st.time_us, exc, n)
            tau1 = tau2 = 0.0
        return ArmTorque(st.time_us, tau1, tau2)
