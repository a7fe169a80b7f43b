"""The threads that answer arm states: the Zenoh thread that brings the last input an answer needs,
and one worker thread for the answers whose inputs are late; answers go out in arm-state order.

When the inputs are already here and nothing is queued, :meth:`Answerer.submit` answers on the
calling (Zenoh receive) thread: the common case, no hand-over latency. Otherwise the arm state is
deferred, and answered as soon as its inputs are here by the thread that brought them
(:meth:`Answerer.answer_deferred`, called after each vehicle state and liveliness change): no
thread wakes up for it on the lockstep path. The worker thread only answers a deferred state whose
vehicle state did not come within ``ArmConfig.input_timeout_s`` (wall clock), with the inputs there
are (``arm_controller.inputs``); it waits on a condition of its own (the inputs' lock, its own
notifications), which the inputs arriving every step do not wake, until the deadline of the oldest
deferred state (a deferral wakes it only when it has none). A Zenoh callback never waits for
anything a Zenoh thread delivers. The worker also runs the node's jobs that must not run on a
Zenoh thread (:meth:`Answerer.call_soon`: declaring the liveliness token).

One answer: the configurations of the joint law due at this step boundary go in force
(``arm_controller.law.LawInForce``), the inputs are selected, the law computes the torques; a law
that raises or gives a non-finite torque is counted and answered with zero torque (the plant must
get an answer every step).
"""

from __future__ import annotations

import collections
import logging
import math
import threading
import time
from typing import Callable

from uam_sitl.contracts.codec import ArmControlAck, ArmState, ArmTorque

from .inputs import InputPolicy, limited
from .law import LawInForce

log = logging.getLogger("arm_controller.node")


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
        # the worker's own condition on the inputs' lock: notified for a deferred state, a job, the
        # stop, not for every input (the inputs' ``cond`` is notified on each)
        self._wake = threading.Condition(self.cond)
        self._deferred: collections.deque = collections.deque()  # (arm state, wall-clock deadline), oldest first
        self._jobs: collections.deque = collections.deque()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._busy = False   # an answer is being computed (on whichever thread)
        # the worker waits without a deadline (nothing deferred it could answer): a new deferred state
        # must wake it. Otherwise it wakes at the deadline of the oldest, before any later one's.
        self._worker_idle = False

    # --- life cycle ------------------------------------------------------------------------------------
    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="arm-worker", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        with self.cond:
            self._wake.notify_all()
            self.cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=timeout_s)
            self._thread = None

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def call_soon(self, job: Callable[[], None]) -> None:
        """Run ``job()`` on the worker thread (never on a Zenoh callback's)."""
        with self.cond:
            self._jobs.append(job)
            self._wake.notify()

    # --- answering --------------------------------------------------------------------------------------
    def submit(self, st: ArmState) -> None:
        """Answer ``st``: here if nothing has to wait, else once its inputs are here (deferred)."""
        with self.cond:
            inline = not self._deferred and not self._busy and self.policy.ready_now(st)
            if not inline:
                self._defer(st, time.monotonic() + self.policy.config.input_timeout_s)
                return
            self._busy = True
            try:  # its inputs are here: chosen under this one hold of the lock (no wait)
                law, chosen, acks = self._inputs_for(st, None)
            except BaseException:
                self._busy = False
                raise
        try:
            self.publish(self._torque(law, st, chosen), acks)
        finally:
            with self.cond:
                self._busy = False
            self.answer_deferred()  # those that came meanwhile, now their turn

    def _defer(self, st: ArmState, deadline: float) -> None:
        """Under ``cond``: queue ``st`` until its inputs are here, or the wall clock reaches ``deadline``."""
        self._deferred.append((st, deadline))
        self.counters["deferred"] += 1
        if self._worker_idle:
            self._wake.notify()

    def answer_deferred(self) -> None:
        """Answer, on this thread, the deferred arm states whose inputs are here now, oldest first
        (an input or the autopilot's liveliness has just changed, or an answer has just gone out).
        Never waits: a state still missing its inputs stays for them, or for the worker at its bound."""
        while self._deferred:
            with self.cond:
                if self._busy or not self._deferred:
                    return
                st, deadline = self._deferred[0]
                if not self.policy.ready_now(st):
                    if self._worker_idle:
                        self._wake.notify()  # the worker waits for this one's deadline now
                    return
                self._deferred.popleft()
                self._busy = True
            self._answer_deferred(st, deadline)

    def _answer_deferred(self, st: ArmState, deadline: float) -> None:
        """Answer a deferred ``st`` (``_busy`` set) with the inputs there are at ``deadline`` at the
        latest; an unexpected exception is counted, not raised."""
        try:
            self._answer_and_publish(st, deadline)
        except Exception as exc:  # noqa: BLE001 - one arm state that fails must not stop the answers
            self._job_failed(exc)
        finally:
            with self.cond:
                self._busy = False

    def _next_for_worker(self):
        """Wait (under the lock) for the worker's next item: a job, or the oldest deferred state once it
        is its turn and its inputs are here or its deadline has passed (then ``_busy`` is set). None
        when stopping. A state comes as (state, deadline)."""
        with self.cond:
            while not self._stop.is_set():
                if self._jobs:
                    return self._jobs.popleft()
                if self._deferred and not self._busy:
                    st, deadline = self._deferred[0]
                    remaining = deadline - time.monotonic()
                    if remaining <= 0 or self.policy.ready_now(st):
                        self._busy = True
                        return self._deferred.popleft()
                    self._wake.wait(remaining)
                else:
                    self._worker_idle = True
                    self._wake.wait()
                    self._worker_idle = False
            return None

    def _run(self) -> None:
        while not self._stop.is_set():
            item = self._next_for_worker()
            if item is None:
                continue
            if not isinstance(item, tuple):  # a job
                try:
                    item()
                except Exception as exc:  # noqa: BLE001 - no job may stop the answers
                    self._job_failed(exc)
                continue
            self._answer_deferred(*item)  # its deadline has passed: the inputs there are answer it
            self.answer_deferred()

    def _job_failed(self, exc: Exception) -> None:
        """An unexpected exception in handling one input: counted (``worker_errors``), logged
        (rate-limited, with the traceback); the answers go on with the next one."""
        with self.cond:
            self.counters["worker_errors"] += 1
            n = self.counters["worker_errors"]
        limited(n, "arm controller worker: handling an input failed (%s); %d so far", exc, n, level=logging.ERROR,
                exc_info=True)

    def _answer_and_publish(self, st: ArmState, deadline: float | None = None) -> None:
        torque, acks = self.answer_with_acks(st, deadline)
        self.publish(torque, acks)

    def answer(self, st: ArmState) -> ArmTorque:
        """The torque answering ``st`` (time_us = st.time_us); waits for late inputs. The acks of the
        configurations that came in force go to ``publish`` with the next published answer."""
        torque, acks = self.answer_with_acks(st)
        if acks:
            self.publish(None, acks)
        return torque

    def answer_with_acks(self, st: ArmState, deadline: float | None = None) -> tuple[ArmTorque, list[ArmControlAck]]:
        """The torque answering ``st`` and the acks of the configurations that came in force with it;
        late inputs are waited for until ``deadline`` (wall clock; None: ``input_timeout_s`` from now)."""
        with self.cond:
            law, chosen, acks = self._inputs_for(st, deadline)
        return self._torque(law, st, chosen), acks

    def _inputs_for(self, st: ArmState, deadline: float | None):
        """Under ``cond``: count ``st`` in, wait for its late inputs until ``deadline``, put in force the
        configurations due, select its inputs. Returns (the law in force, the inputs, the acks)."""
        policy = self.policy
        resets = self.counters["time_reset"]
        may_wait = policy.begin(st)
        if self.counters["time_reset"] != resets:
            acks = self.law.flush(st.time_us)
        else:
            acks = []
        if may_wait:
            self._wait_inputs(deadline)
            acks += self.law.due(policy.prev_time, st.time_us)
        chosen = policy.select(st)
        return self.law.law, chosen, acks

    def _torque(self, law, st: ArmState, chosen) -> ArmTorque:
        """The torque of ``law`` answering ``st`` with its ``chosen`` inputs; zero torque (counted,
        logged) when the law raises or gives a non-finite one: the plant must get an answer every step."""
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
        return ArmTorque(st.time_us, tau1, tau2)

    def _wait_inputs(self, deadline: float | None) -> None:
        """Under ``cond``: wait for the vehicle state of t_{k-1} while it is worth it, until ``deadline``
        (None: ``input_timeout_s`` from now)."""
        policy = self.policy
        if self._stop.is_set() or not policy.autopilot_alive or not policy.vs_needed():
            return
        if deadline is None:
            deadline = time.monotonic() + policy.config.input_timeout_s
        arrived = policy.vehicle_states.wait_until(
            lambda: self._stop.is_set() or not policy.autopilot_alive or not policy.vs_needed(), deadline)
        if not arrived:
            policy.input_timed_out()
