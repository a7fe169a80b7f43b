"""The plant's side of the Zenoh arm bus (INTERFACES.md, "Onboard bus").

Publishes ``uam/S/arm/state`` (``codec.ArmState``: sim time t_k, joint angles/rates, torques applied)
every step, takes ``uam/S/arm/torque`` (``codec.ArmTorque``), declares the liveliness token
``uam/S/alive/sim`` and watches ``uam/S/alive/arm``.

In lockstep the plant waits for the torque stamped t_k (:meth:`ArmBus.wait_torque`), but only while it
can expect one: the arm controller's token is present, the state publisher has a matching
subscriber (a put before the subscriber is matched is lost, so waiting then would only time out),
*and* the arm controller answers: after :data:`GIVE_UP_STEPS` steps in a row without its torque the
plant stops waiting for it (a token alone, which anyone on the bus can declare, does not hold the
lockstep) until a torque answering a published step arrives again. Otherwise it holds the last
torque without waiting.

Stamps are checked on arrival: a torque is kept only when it answers one of the last
:data:`TORQUE_WINDOW` arm states the plant published; one stamped later than the newest is
``torque_future``, any other ``torque_past``; both are dropped and counted, so a torque from the
future never stands in for the answer of a step to come.

The constructor does no I/O; ``open()`` opens the session (``uam_sitl.contracts.bus.BusNode``),
``close()`` closes it (always: a session left open hangs the interpreter at exit).
"""

from __future__ import annotations

import collections
import logging

import zenoh

from uam_sitl.contracts import bus, codec
from uam_sitl.contracts.instance import Endpoints
from uam_sitl.contracts.stamped import StampedBuffer
from uam_sitl.sim.sim_link import limited_log

log = logging.getLogger("uam_sitl.sim.arm_bus")
_limited = limited_log(log)

TORQUE_WINDOW = 8  # published arm states a torque may answer (the free run takes late answers too)
GIVE_UP_STEPS = 3  # lockstep steps in a row without the arm's torque before the plant stops waiting


class ArmBus:
    """Zenoh endpoint of the plant. ``counters``: torque_received, bad_torque (undecodable or
    non-finite, dropped), torque_future / torque_past (stamped after the newest published arm state /
    with no step of the window: dropped), stale_torque (arrived after a newer one, put in its place),
    arm_appeared, arm_lost, arm_not_answering (times the plant stopped waiting for the arm)."""

    def __init__(self, endpoints: Endpoints, *, session_factory=None) -> None:
        self.endpoints = endpoints
        self._bus = bus.BusNode(endpoints.zenoh_router, session_factory=session_factory,
                                config_file=endpoints.zenoh_config)
        self._pub = None
        self._torques: StampedBuffer[codec.ArmTorque] = StampedBuffer(TORQUE_WINDOW)
        self._cond = self._torques.cond
        self._published: collections.deque = collections.deque(maxlen=TORQUE_WINDOW)  # stamps, oldest first
        self._arm_alive = False
        self._matched = False
        self._missed = 0  # lockstep steps in a row the arm's torque did not come
        self.counters = {k: 0 for k in ("torque_received", "bad_torque", "torque_future", "torque_past",
                                        "stale_torque", "arm_appeared", "arm_lost", "arm_not_answering")}

    def open(self) -> "ArmBus":
        self._bus.open(self._declare)
        ep = self.endpoints
        log.info("arm bus on %s: publishing %s, taking %s", ep.zenoh_router, ep.key_arm_state, ep.key_arm_torque)
        return self

    def _declare(self, node: bus.BusNode) -> None:
        ep = self.endpoints
        self._pub = node.publisher(ep.key_arm_state)
        node.matching_listener(self._pub, self._on_matching)
        self._matched = bus.matched(self._pub)
        node.subscriber(ep.key_arm_torque, self._on_torque)
        node.liveliness_subscriber(ep.key_alive("arm"), self._on_arm_alive)
        node.token(ep.key_alive("sim"))

    def close(self) -> None:
        self._bus.close()
        self._pub = None

    def __enter__(self) -> "ArmBus":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    # --- callbacks (Zenoh threads) ----------------------------------------------------------------------
    def _on_matching(self, status) -> None:
        self._matched = bool(status.matching)
        log.info("arm/state subscriber %s", "matched" if self._matched else "gone")

    def _on_torque(self, sample) -> None:
        try:
            torque = codec.ArmTorque.decode(sample.payload.to_bytes())
        except codec.CodecError as exc:
            with self._cond:
                self.counters["bad_torque"] += 1
                n = self.counters["bad_torque"]
            _limited.so_far(n, "arm torque payload dropped: %s", exc)
            return
        with self._cond:
            self.counters["torque_received"] += 1
            refused = torque_refusal(torque.time_us, self._published)
            if refused is None:
                if self._torques.insert(torque):
                    self.counters["stale_torque"] += 1
                self._missed = 0
                return
            self.counters[refused] += 1
            n = self.counters[refused]
            newest = self._published[-1] if self._published else None
        _limited.so_far(n, "arm torque stamped t=%d us dropped (%s; newest arm state published t=%s us)",
                        torque.time_us, refused, newest)

    def _on_arm_alive(self, sample) -> None:
        alive = sample.kind == zenoh.SampleKind.PUT
        with self._cond:
            if alive == self._arm_alive:
                return
            self._arm_alive = alive
            self.counters["arm_appeared" if alive else "arm_lost"] += 1
            self._cond.notify_all()
        if alive:
            log.info("arm controller is alive (%s)", sample.key_expr)
        else:
            log.warning("arm controller lost (%s): holding the last torque", sample.key_expr)

    # --- the plant's side ---------------------------------------------------------------------------------
    @property
    def arm_alive(self) -> bool:
        return self._arm_alive

    @property
    def answering(self) -> bool:
        """False once the arm controller missed :data:`GIVE_UP_STEPS` lockstep steps in a row, until a
        torque answering a published step arrives again."""
        return self._missed < GIVE_UP_STEPS

    @property
    def expects_torque(self) -> bool:
        """True when a torque answering each published state can be expected."""
        return self._arm_alive and self._matched and self.answering

    def torque_missed(self, t_us: int) -> None:
        """The torque answering ``t_us`` did not come in lockstep; the :data:`GIVE_UP_STEPS`-th miss in
        a row ends the waiting for it (counted ``arm_not_answering``, logged)."""
        with self._cond:
            self._missed += 1
            gave_up = self._missed == GIVE_UP_STEPS
            if gave_up:
                self.counters["arm_not_answering"] += 1
        if gave_up:
            log.warning("arm controller has not answered %d steps in a row (t=%d us): not waiting for its torque "
                        "until it answers again (its liveliness token alone does not count)", GIVE_UP_STEPS, t_us)

    def publish_state(self, state: codec.ArmState) -> None:
        """Publish the arm state of one step; its stamp is one a torque may answer from now on. A stamp
        not after the last one means the plant restarted: torques of the old clock are dropped."""
        with self._cond:
            if self._published and state.time_us <= self._published[-1]:
                self._published.clear()
                self._torques.clear()
            self._published.append(state.time_us)
        self._pub.put(state.encode())

    def latest_torque(self) -> codec.ArmTorque | None:
        return self._torques.newest

    def wait_torque(self, time_us: int, deadline: float) -> codec.ArmTorque | None:
        """The torque stamped ``time_us``, waiting until ``deadline`` (``time.monotonic()``) at most.
        Returns None when it did not come in time, a newer one came instead (this step's answer will
        not come any more) or the arm controller went away meanwhile."""
        return self._torques.wait_stamped(time_us, deadline, gone=lambda: not self._arm_alive)


def torque_refusal(stamp_us: int, published) -> str | None:
    """Why a torque stamped ``stamp_us`` is refused, given the stamps of the arm states the plant
    ``published`` (oldest first, the last few): ``"torque_future"`` when it is stamped after the
    newest (no arm state of that step exists yet), ``"torque_past"`` when it answers none of them;
    None when it answers one of them."""
    if not published or stamp_us > published[-1]:
        return "torque_future"
    return None if stamp_us in published else "torque_past"
