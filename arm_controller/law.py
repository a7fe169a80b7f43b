"""The joint law of the arm controller: how one is built, and how the autopilot's replaces it.

:func:`build_joint_law` is the one place a law is constructed from a ``ControlConfig`` (at start and
on a change of controller). The autopilot publishes the law it has in force on ``uam/S/arm/control``
(``codec.ArmControl``: controller, UAM_CTRL index, the joint loop's gains, a sequence number and the
sim time it took effect there). :class:`LawInForce` checks each one (:func:`control_config_for`: a
refused one is answered at once and changes nothing), keeps it until its step, and swaps the law at
a step boundary: for the answer to arm state t_k when t_{k-1} is newer than the configuration's
stamp, i.e. the first answer made with a vehicle state the autopilot computed under the new law.
That rule depends on sim time only, so a lockstep run switches at the same step every time.

The swap is the flight law's (``autopilot.vehicle.Vehicle`` applying a parameter): a new controller
kind is a new law with fresh integral state; new gains of the same kind go into the law in force
(``update_config``, its integrals kept). Every configuration is acknowledged on
``uam/S/arm/control_ack`` (``codec.ArmControlAck``): accepted when it comes in force, refused with
the reason when it arrives (or when its law cannot be built at its step: the law in force stays).

No Zenoh and no threads here: the arm node calls it under its lock.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from typing import Callable

from uam_sitl.contracts.codec import ArmControl, ArmControlAck
from uam_sitl.control import registry
from uam_sitl.control.config import ControlConfig, IsmcGains, PidGains, joint_gains

log = logging.getLogger("arm_controller.law")


def build_joint_law(ccfg: ControlConfig):
    """The joint control law (``uam_sitl.control.joint.JointController``) of ``ccfg``, with its own
    internal model (``ccfg.model``, ``ccfg.params``)."""
    from uam_sitl.control.joint import JointController
    from uam_sitl.model.dynamics import RobotModel
    from uam_sitl.model.params import preset

    return JointController(ccfg, RobotModel(ccfg.model, preset(ccfg.params)))


def control_config_for(ctl: ArmControl, base: ControlConfig) -> ControlConfig:
    """``base`` with the controller, joint-loop gains and plug-in parameters of ``ctl``; ValueError
    (the reason) when ``ctl`` is not one the autopilot can have sent (a controller this arm
    controller's registry does not have, its UAM_CTRL index naming another one, gains out of their
    domain, a plug-in parameter it does not declare or out of its range)."""
    if not registry.is_controller(ctl.controller):
        raise ValueError(f"unknown controller {ctl.controller!r}")
    if registry.index_of(ctl.controller) != ctl.index:
        raise ValueError(f"UAM_CTRL {ctl.index} is not {ctl.controller}")
    ismc = IsmcGains(*ctl.ismc)  # raises ValueError on a gain out of its domain
    pid = PidGains(*ctl.pid)
    cfg = dataclasses.replace(base, controller=ctl.controller, joint_ismc=ismc, joint_pid=pid,
                              law_params=dict(ctl.law_params))
    registry.default_registry().law_param_values(cfg)  # raises ValueError on an undeclared or out-of-range one
    return cfg


def same_joint_law(a: ControlConfig, b: ControlConfig) -> bool:
    """True when ``a`` and ``b`` give the same joint law (kind and gains)."""
    return (a.controller == b.controller and joint_gains(a) == joint_gains(b)
            and dict(a.law_params) == dict(b.law_params))


class LawInForce:
    """The joint law answering arm states, and the configurations waiting for their step.

    ``law``: the law in force (``update(t_us, arm, vehicle, setpoint)``, optionally ``reset()`` and
    ``update_config(cfg)``); ``config``: the ``ControlConfig`` it was built from, None when this arm
    controller has none (then every configuration is refused); ``build``: the constructor of a new
    law (:func:`build_joint_law`). ``counters`` (shared with the node): controls_accepted,
    controls_refused, law_switches.
    """

    def __init__(self, law, config: ControlConfig | None, *, build: Callable = build_joint_law,
                 counters: dict | None = None) -> None:
        self.law = law
        self.config = config
        self.build = build
        self.seq: int | None = None  # sequence number of the configuration in force (None: the start one)
        self._pending: list[tuple[ArmControl, ControlConfig]] = []
        self.counters = counters if counters is not None else {}
        for name in ("controls_accepted", "controls_refused", "law_switches"):
            self.counters.setdefault(name, 0)

    @property
    def controller(self) -> str:
        return self.config.controller if self.config is not None else "?"

    @property
    def index(self) -> int:
        return registry.index_of(self.config.controller) if self.config is not None else 255

    def _ack(self, seq: int, time_us: int, accepted: bool, reason: str = "") -> ArmControlAck:
        return ArmControlAck(seq, time_us, accepted, self.controller, self.index, reason)

    def offer(self, ctl: ArmControl, last_answered_us: int | None) -> ArmControlAck | None:
        """Take ``ctl`` in: None when it waits for its step (:meth:`due`), the refusal otherwise."""
        if self.config is None:
            reason = "no control configuration on this arm controller"
        else:
            try:
                cfg = control_config_for(ctl, self.config)
            except (TypeError, ValueError) as exc:
                reason = str(exc)
            else:
                self._pending.append((ctl, cfg))
                self._pending.sort(key=lambda item: (item[0].time_us, item[0].seq))
                return None
        self.counters["controls_refused"] += 1
        log.warning("arm control configuration %d (%s) refused: %s", ctl.seq, ctl.controller, reason)
        return self._ack(ctl.seq, last_answered_us or 0, False, reason)

    @property
    def pending(self) -> int:
        return len(self._pending)

    def due(self, prev_us: float | None, t_us: int) -> list[ArmControlAck]:
        """Put in force the configurations stamped before ``prev_us`` (t_{k-1}; ``math.inf``: all of
        them), at the step boundary before the answer to the arm state ``t_us``; their acks."""
        if prev_us is None or not self._pending:
            return []
        acks = []
        while self._pending and self._pending[0][0].time_us < prev_us:
            ctl, cfg = self._pending.pop(0)
            try:
                self._put_in_force(cfg, t_us)
            except Exception as exc:  # noqa: BLE001 - the law in force goes on answering
                self.counters["controls_refused"] += 1
                log.error("joint law %s could not be built (%s): the law in force stays", cfg.controller, exc)
                acks.append(self._ack(ctl.seq, t_us, False, f"law not built: {exc}"))
                continue
            self.seq = ctl.seq
            self.counters["controls_accepted"] += 1
            acks.append(self._ack(ctl.seq, t_us, True))
        return acks

    def flush(self, t_us: int) -> list[ArmControlAck]:
        """Put every waiting configuration in force now (sim time went back: their stamps are of a
        run that is over)."""
        return self.due(math.inf, t_us)

    def _put_in_force(self, cfg: ControlConfig, t_us: int) -> None:
        old = self.config
        if same_joint_law(old, cfg):
            self.config = cfg
            return
        if cfg.controller != old.controller or not hasattr(self.law, "update_config"):
            self.law = self.build(cfg)  # a new kind starts with fresh integral state
        else:
            self.law.update_config(cfg)  # new gains of the same kind: integrals kept
        self.config = cfg
        self.counters["law_switches"] += 1
        log.info("joint law %s (ismc %s, pid %s) in force from the arm state of t=%d us", cfg.controller,
                 joint_gains(cfg)[0], joint_gains(cfg)[1], t_us)
