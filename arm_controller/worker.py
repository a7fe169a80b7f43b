"""The threads that answer arm states: inline on the Zenoh thread when nothing has to wait, else on
one worker thread; answers go out in arm-state order either way.

When the inputs are already here and nothing is queued, :meth:`Answerer.submit` answers on the
calling (Zenoh receive) thread: the common case, no hand-over latency. Otherwise it hands the state
to the worker thread, which waits for the inputs (``arm_controller.inputs``, under the wall-clock
bound ``ArmConfig.input_timeout_s``), so a Zenoh callback never blocks the receive thread that
delivers the inputs it would wait for. The worker also runs the node's jobs that must not run on a
Zenoh thread (:meth:`Answerer.call_soon`: declaring the liveliness token).

One answer: the configurations of the joint law due at this step boundary go in force
(``arm_controller.law.LawInForce``), the inputs are selected, the law computes the torques; a law
that raises or gives a non-finite torque is counted and answered with zero torque (the plant must
get an answer every step).
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from typing import Callable

from uam_sitl.contracts.codec import ArmControlAck, ArmState, ArmTorque

from .inputs import InputPolicy, limited
from .law import LawInForce

log = logging.getLogger("arm_controller.node")

_STOP = None  # worker-queue item: look at the stop flag


class Answerer:
    """Answers arm states with torques (module docstring).

    ``policy``: the inputs and their rule; ``law``: the joint law in force; ``publish(torque, acks)``:
    sends one answer and the acknowledgements of the configurations that came in force with it
    (called outside the lock, in arm-state order). ``counters``: the node's.
    """

    def __init__(self, policy: InputPolicy, law: LawInForce, publish: Callable[[ArmTorque, list], None],
                 counters: dict) -> None:
        self.policy = policy
        self.law = law
        self.publish = publish
        self.counters = counters
        self.cond = policy.cond
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._busy = False   # an answer is being computed (inline or by the worker)
        self._pending = 0    # arm states handed to the worker, not yet answered

    # --- life cycle ------------------------------------------------------------------------------------
    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="arm-worker", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        self._queue.put(_STOP)
        with self.cond:
            self.cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=timeout_s)
            self._thread = None

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def call_soon(self, job: Callable[[], None]) -> None:
        """Run ``job()`` on the worker thread (never on a Zenoh callback's)."""
        self._queue.put(job)

    # --- answering --------------------------------------------------------------------------------------
    def submit(self, st: ArmState) -> None:
        """Answer ``st``: here if nothing has to wait, else on the worker thread."""
        with self.cond:
            inline = self._pending == 0 and not self._busy and self.policy.ready_now(st)
            if inline:
                self._busy = True
            else:
                self._pending += 1
                self.counters["deferred"] += 1
        if not inline:
            self._queue.put(st)
            return
        try:
            self._answer_and_publish(st)
        finally:
            with self.cond:
                self._busy = False
                self.cond.notify_all()

    def _run(self) -> None:
        while not self._stop.is_set():
            item = self._queue.get()
            if item is _STOP:
                continue
            if callable(item):
                try:
                    item()
                except Exception as exc:  # noqa: BLE001 - no job may stop the answers
                    self._job_failed(exc)
                continue
            with self.cond:
                while self._busy:  # an inline answer of an earlier state is still going
                    self.cond.wait()
                self._busy = True
            try:
                self._answer_and_publish(item)
            except Exception as exc:  # noqa: BLE001 - one arm state that fails must not stop the worker
                self._job_failed(exc)
            finally:
                with self.cond:
                    self._busy = False
                    self._pending -= 1
                    self.cond.notify_all()

    def _job_failed(self, exc: Exception) -> None:
        """An unexpected exception in handling one input: counted (``worker_errors``), logged
        (rate-limited, with the traceback); the worker goes on with the next one."""
        with self.cond:
            self.counters["worker_errors"] += 1
            n = self.counters["worker_errors"]
        limited(n, "arm controller worker: handling an input failed (%s); %d so far", exc, n, level=logging.ERROR,
                exc_info=True)

    def _answer_and_publish(self, st: ArmState) -> None:
        torque, acks = self.answer_with_acks(st)
        self.publish(torque, acks)

    def answer(self, st: ArmState) -> ArmTorque:
        """The torque answering ``st`` (time_us = st.time_us); waits for late inputs. The acks of the
        configurations that came in force go to ``publish`` with the next published answer."""
        torque, acks = self.answer_with_acks(st)
        if acks:
            self.publish(None, acks)
        return torque

    def answer_with_acks(self, st: ArmState) -> tuple[ArmTorque, list[ArmControlAck]]:
        policy = self.policy
        with self.cond:
            resets = self.counters["time_reset"]
            may_wait = policy.begin(st)
            if self.counters["time_reset"] != resets:
                acks = self.law.flush(st.time_us)
            else:
                acks = []
            if may_wait:
                self._wait_inputs()
                acks += self.law.due(policy.prev_time, st.time_us)
            chosen = policy.select(st)
            law = self.law.law
        try:
            tau1, tau2 = law.update(st.time_us, st, chosen.vehicle_state, chosen.setpoint)
            tau1, tau2 = float(tau1), float(tau2)
            if not (math.isfinite(tau1) and math.isfinite(tau2)):
                raise ValueError(f"non-finite torque ({tau1}, {tau2})")
        except Exception as exc:  # noqa: BLE001 - the plant must get an answer every step
            with self.cond:
                self.counters["law_errors"] += 1
                n = self.counters["law_errors"]
            limited(n, "joint law failed at t=%d us (%s): sending zero torque; %d so far", st.time_us, exc, n,
                    level=logging.ERROR)
            tau1 = tau2 = 0.0
        return ArmTorque(st.time_us, tau1, tau2), acks

    def _wait_inputs(self) -> None:
        """Under ``cond``: wait for the vehicle state of t_{k-1} while it is worth it (bounded)."""
        policy = self.policy
        if self._stop.is_set() or not policy.autopilot_alive or not policy.vs_needed():
            return
        deadline = time.monotonic() + policy.config.input_timeout_s
        arrived = policy.vehicle_states.wait_until(
            lambda: self._stop.is_set() or not policy.autopilot_alive or not policy.vs_needed(), deadline)
        if not arrived:
            policy.input_timed_out()
