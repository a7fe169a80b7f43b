"""The plant's side of the Zenoh arm bus (INTERFACES.md, "Onboard bus").

Publishes ``uam/S/arm/state`` (``codec.ArmState``: sim time t_k, joint angles/rates, torques applied)
every step, takes ``uam/S/arm/torque`` (``codec.ArmTorque``), declares the liveliness token
``uam/S/alive/sim`` and watches ``uam/S/alive/arm``.

In lockstep the plant waits for the torque stamped t_k (:meth:`ArmBus.wait_torque`), but only while it
can expect one: the arm controller's token is present *and* the state publisher has a matching
subscriber (a put before the subscriber is matched is lost, so waiting then would only time out).
Otherwise it holds the last torque without waiting.

The constructor does no I/O; ``open()`` opens the session (``uam_sitl.contracts.bus.BusNode``),
``close()`` closes it (always: a session left open hangs the interpreter at exit).
"""

from __future__ import annotations

import logging

import zenoh

from uam_sitl.contracts import bus, codec
from uam_sitl.contracts.instance import Endpoints
from uam_sitl.contracts.stamped import StampedBuffer
from uam_sitl.sim.sim_link import limited_log

log = logging.getLogger("uam_sitl.sim.arm_bus")
_limited = limited_log(log)


class ArmBus:
    """Zenoh endpoint of the plant. ``counters``: torque_received, bad_torque (undecodable, dropped),
    stale_torque (older than the newest one, ignored), arm_appeared, arm_lost."""

    def __init__(self, endpoints: Endpoints, *, session_factory=None) -> None:
        self.endpoints = endpoints
        self._bus = bus.BusNode(endpoints.zenoh_router, session_factory=session_factory,
                                config_file=endpoints.zenoh_config)
        self._pub = None
        # the newest torque only: one older than it answers a step the plant has left
        self._torques: StampedBuffer[codec.ArmTorque] = StampedBuffer(1)
        self._cond = self._torques.cond
        self._arm_alive = False
        self._matched = False
        self.counters = {k: 0 for k in ("torque_received", "bad_torque", "stale_torque", "arm_appeared",
                                        "arm_lost")}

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
            if self._torques.insert(torque):
                self.counters["stale_torque"] += 1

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
    def expects_torque(self) -> bool:
        """True when a torque answering each published state can be expected."""
        return self._arm_alive and self._matched

    def publish_state(self, state: codec.ArmState) -> None:
        self._pub.put(state.encode())

    def latest_torque(self) -> codec.ArmTorque | None:
        return self._torques.newest

    def wait_torque(self, time_us: int, deadline: float) -> codec.ArmTorque | None:
        """The torque stamped ``time_us``, waiting until ``deadline`` (``time.monotonic()``) at most.
        Returns None when it did not come in time, a newer one came instead (this step's answer will
        not come any more) or the arm controller went away meanwhile."""
        return self._torques.wait_stamped(time_us, deadline, gone=lambda: not self._arm_alive)
