"""``uam-sim --instance I``: the plant process (physics + PX4 simulator API + the plant's arm bus).

Orchestration only: the physics is ``uam_sitl.plant.plant.Plant``, the step loop
``uam_sitl.plant.loop`` (the one the in-process reference runs too), the MAVLink transport
``uam_sitl.sim.sim_link``, the Zenoh side ``uam_sitl.sim.arm_bus``. :class:`SimServer` is the loop's
backend over that transport, the lockstep of docs/ARCHITECTURE.md ("Time step and ordering"); tests
can run it in a thread with a stand-in plant (any object with ``.state``, ``.step(motors, torques)``
and ``.reset()``).

Per step k at sim time t_k: send ODOMETRY, HIL_STATE_QUATERNION, [HIL_GPS], HIL_SENSOR (t_k) and
publish ``uam/S/arm/state`` (t_k); in lockstep wait (wall clock, ``lockstep_timeout_s``) for the
HIL_ACTUATOR_CONTROLS and, while the arm controller is alive, the torque stamped t_k; then integrate
to t_{k+1}. Before the first HIL_ACTUATOR_CONTROLS with the lockstep flag, and after a disconnect, it
free-runs (no waiting; motors off after a disconnect). Its trust in the lockstep peer is bounded
(docs/SECURITY.md, "Lockstep with a bounded trust"): after ``motor_stop_after_s`` of wall time without
a usable reply for its step it stops the motors (``motor_stops``), and it stops waiting for an arm
controller that does not answer (``uam_sitl.sim.arm_bus``).

Options: docs/SIM.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import sys
import time
from dataclasses import dataclass

import numpy as np

from uam_sitl.contracts import config as cfgmod, geo
from uam_sitl.plant import loop as plant_loop, sensors
from uam_sitl.plant.uncertainty import add_plant_arguments, plant_options_from_args
from uam_sitl.contracts.instance import Endpoints, add_endpoint_arguments, endpoints_from_args
from uam_sitl.contracts.logutil import StopFlag, flush_logs, setup_logging
from uam_sitl.contracts.speed import parse_speed
from uam_sitl.sim.sim_link import (
    ActuatorCommand,
    RejectedCommand,
    SensorSetup,
    SimLink,
    encode_step,
    limited_log,
)

log = logging.getLogger("uam_sitl.sim")
_limited = limited_log(log)

SECTION = "sim"
WAIT_SLICE_S = 0.1  # a lockstep wait looks at the stop flag this often (wall clock, s)


@dataclass(frozen=True)
class SimConfig:
    """The plant process's own settings (TOML section ``[sim]``; the plant's physics settings share
    the section, see :func:`load_sim_config`).

    speed: ``"1"`` real time, ``"F"`` F x real time, ``"max"`` as fast as lockstep allows.
    lockstep_timeout_s: wall-clock bound on waiting for a step's actuator reply / arm torque (s).
    free_run_speed: pace of free-run (no autopilot in lockstep) when speed is ``max`` (x real time):
        nobody waits for the plant then, so it does not spin a core.
    gps_period_us: sim time between HIL_GPS messages (us; 100 000 = 10 Hz).
    noise_seed: seed of the sensor noise generator; None = exact sensors (no noise).
    odometry_noise: with ``noise_seed``, ODOMETRY (the autopilot's state source) carries the same
        motion-capture noise as the in-process loop's (``sensors.noisy_odometry``); False: it stays
        exact while HIL_SENSOR, HIL_GPS and HIL_STATE_QUATERNION are noisy.
    status_period_s: wall time between counter log lines (s).
    motor_stop_after_s: in lockstep, wall time (s) without a usable HIL_ACTUATOR_CONTROLS for the step
        waited for (late, or rejected) after which the motors are stopped (commands 0) until one comes.
    home: geodetic origin of the local NED frame.
    """

    speed: str = "1"
    lockstep_timeout_s: float = 0.5
    free_run_speed: float = 1.0
    gps_period_us: int = 100_000
    noise_seed: int | None = None
    odometry_noise: bool = False
    status_period_s: float = 10.0
    motor_stop_after_s: float = 1.0
    home: geo.Home = geo.DEFAULT_HOME

    def __post_init__(self) -> None:
        parse_speed(self.speed)
        if not (math.isfinite(self.lockstep_timeout_s) and self.lockstep_timeout_s > 0):
            raise ValueError(f"lockstep_timeout_s must be > 0, got {self.lockstep_timeout_s}")
        if not (math.isfinite(self.free_run_speed) and self.free_run_speed > 0):
            raise ValueError(f"free_run_speed must be > 0, got {self.free_run_speed}")
        if self.gps_period_us <= 0:
            raise ValueError(f"gps_period_us must be > 0, got {self.gps_period_us}")
        if self.odometry_noise and self.noise_seed is None:
            raise ValueError("odometry_noise needs noise_seed (the seed of the noise)")
        if not self.status_period_s > 0:
            raise ValueError(f"status_period_s must be > 0, got {self.status_period_s}")
        if not (math.isfinite(self.motor_stop_after_s) and self.motor_stop_after_s > 0):
            raise ValueError(f"motor_stop_after_s must be > 0, got {self.motor_stop_after_s}")

    @property
    def speed_factor(self) -> float:
        return parse_speed(self.speed)


def _plant_config_class():
    from uam_sitl.plant.plant import PlantConfig

    return PlantConfig


def load_sim_config(path, plant_config_cls=None):
    """(SimConfig, PlantConfig) from section ``[sim]`` of TOML ``path`` (None: defaults).

    Keys that are fields of ``SimConfig`` go to it, the others to the plant's config; a key of
    neither fails with :class:`uam_sitl.contracts.config.ConfigError` naming the file and the key."""
    plant_cls = plant_config_cls or _plant_config_class()
    if path is None:
        return SimConfig(), plant_cls()
    data = cfgmod.read_toml(path).get(SECTION, {})
    where = f"{path}:[{SECTION}]"
    if not isinstance(data, dict):
        raise cfgmod.ConfigError(f"{where}: expected a table")
    sim_keys = {f.name for f in dataclasses.fields(SimConfig)}
    plant_keys = {f.name for f in dataclasses.fields(plant_cls)}
    unknown = sorted(set(data) - sim_keys - plant_keys)
    if unknown:
        raise cfgmod.ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; known: "
                                 f"{', '.join(sorted(sim_keys | plant_keys))}")
    sim = cfgmod.from_dict(SimConfig, {k: v for k, v in data.items() if k in sim_keys}, where)
    plant = cfgmod.from_dict(plant_cls, {k: v for k, v in data.items() if k in plant_keys and k not in sim_keys},
                             where)
    return sim, plant


class Pacer:
    """Keeps sim time at ``factor`` x wall time: :meth:`delay` says how long to sleep (s) after a step.

    Re-anchors when the factor changes (free-run <-> lockstep) and when it fell more than
    ``MAX_LAG_S`` behind (a late reply), instead of racing to catch up. ``math.inf``: never sleeps."""

    MAX_LAG_S = 0.25

    def __init__(self) -> None:
        self._factor = None
        self._wall0 = 0.0
        self._sim0_us = 0

    def delay(self, factor: float, sim_us: int, now: float) -> float:
        if factor != self._factor:
            self._factor, self._wall0, self._sim0_us = factor, now, sim_us
            return 0.0
        if not math.isfinite(factor):
            return 0.0
        delay = self._wall0 + (sim_us - self._sim0_us) / 1e6 / factor - now
        if delay < -self.MAX_LAG_S:
            self._wall0, self._sim0_us = now, sim_us
            return 0.0
        return max(0.0, delay)


class SimServer(plant_loop.Backend):
    """The plant process: ``open()`` (bind, connect the bus), ``run(stop_flag)``, ``close()``.

    ``run`` is ``uam_sitl.plant.loop.run`` with this server as the backend (``exchange``, ``stepped``,
    ``plant_failed``): the MAVLink link and the arm bus are its transport. ``plant``: object with
    ``.state -> PlantState``, ``.step(motors(4) 0..1, torques(2) N m) -> PlantState`` and
    ``.reset()``. ``link``: a :class:`SimLink` (default: on ``endpoints``). ``arm_bus``: an
    ``ArmBus`` or None (no Zenoh). ``gravity``: the plant's g for the accelerometer (m/s^2).
    The constructor does no I/O.
    """

    def __init__(self, config: SimConfig, endpoints: Endpoints, plant, *, link: SimLink | None = None,
                 arm_bus=None, gravity: float = sensors.G0, clock=time.monotonic) -> None:
        self.config = config
        self.endpoints = endpoints
        self.plant = plant
        self.link = link if link is not None else SimLink(endpoints.host, endpoints.sim_port, endpoints.sysid)
        self.arm_bus = arm_bus
        self._clock = clock
        rng = np.random.default_rng(config.noise_seed) if config.noise_seed is not None else None
        # the odometry's own generator: its draws do not shift the other sensors' noise
        odometry_rng = np.random.default_rng([config.noise_seed, 1]) if config.odometry_noise else None
        self.setup = SensorSetup(home=config.home, g=gravity,
                                 noise=sensors.SensorNoise() if rng is not None else None, rng=rng,
                                 odometry_rng=odometry_rng)
        self.lockstep = False
        self.motors = np.zeros(4)
        self.torques = np.zeros(2)
        self.torque_time_us = 0  # stamp of the arm torque in self.torques (0: none yet)
        self._last_reply_wall = 0.0  # wall time of the last usable reply in lockstep (or of its start)
        self.motors_stopped = False  # stopped for want of a reply (motor_stop_after_s)
        self._opened = False
        self._next_gps_us = 0  # sim time of the next HIL_GPS
        # one run's loop state (set by run()): stop flag, speeds, pacer, next status log, steps
        self._stop = None
        self._speed = self._free_speed = 1.0
        self._pacer = Pacer()
        self._next_status = 0.0
        self._step_i = 0
        self._counters = {k: 0 for k in ("steps", "lockstep_starts", "late_replies", "stale_replies",
                                         "late_torque", "torque_in_lockstep", "plant_failures",
                                         "sensor_values_clamped", "publish_errors", "motor_stops")}

    # --- lifecycle -----------------------------------------------------------------------------------------
    def open(self) -> "SimServer":
        if self._opened:
            return self
        self.link.open()
        try:
            if self.arm_bus is not None:
                self.arm_bus.open()
        except Exception:
            self.link.close()
            raise
        self._opened = True
        return self

    def close(self) -> None:
        if not self._opened:
            return
        self._opened = False
        try:
            self.link.close()
        finally:
            if self.arm_bus is not None:
                self.arm_bus.close()

    @property
    def counters(self) -> dict:
        """Every counter of the process: the loop's, the link's, the bus's and the plant's."""
        out = dict(self._counters)
        out.update(self.link.counters)
        if self.arm_bus is not None:
            out.update(self.arm_bus.counters)
        out.update({f"plant_{k}": v for k, v in dict(getattr(self.plant, "counters", {}) or {}).items()})
        return out

    @property
    def time_us(self) -> int:
        return self.plant.state.time_us

    # --- the loop: uam_sitl.plant.loop with this server as its backend ----------------------------------
    def run(self, stop) -> None:
        """Step until ``stop.is_set()`` (a ``StopFlag`` or ``threading.Event``). Opens first if needed
        (and then closes at the end)."""
        own = not self._opened
        if own:
            self.open()
        try:
            self._begin(stop)
            plant_loop.run(self.plant, self, stop=stop)
        finally:
            log.info("plant stopped at sim time %.3f s; counters %s", self.time_us / 1e6, self.counters)
            if own:
                self.close()

    def _count(self, key: str) -> int:
        self._counters[key] += 1
        return self._counters[key]

    def _enter_free_run(self, why: str) -> None:
        if self.lockstep:
            log.info("lockstep ended (%s): free-running at sim time %.3f s", why, self.time_us / 1e6)
        self.lockstep = False

    def _begin(self, stop) -> None:
        cfg = self.config
        self._stop = stop
        self._speed = cfg.speed_factor
        self._free_speed = self._speed if math.isfinite(self._speed) else cfg.free_run_speed
        self._pacer = Pacer()
        self._next_gps_us = self.plant.state.time_us
        self._next_status = self._clock() + cfg.status_period_s
        self._step_i = 0

    def exchange(self, state):
        """Backend, step k: publish the state at t_k, take the answers to t_k (in lockstep: wait for
        them); the commands to hold, or None when stopped while waiting."""
        link, t_k = self.link, state.time_us
        # connections: every step while nobody is connected, now and then while one is
        if (not link.connected or self._step_i % 128 == 0) and link.poll_accept():
            self._enter_free_run("new connection")
            self.motors = np.zeros(4)
        self._publish(state)
        if self.lockstep:
            if not self._answers_in_lockstep(t_k, self._stop):
                return None  # stopped while waiting
        else:
            self._answers_in_free_run(t_k)
        return self.motors, self.torques

    def stepped(self, state) -> None:
        """Backend, after the step: count it, pace (lockstep at the requested speed, free-run too; at
        max: at free_run_speed), log the counters now and then."""
        self._step_i += 1
        self._counters["steps"] = self._step_i
        now = self._clock()
        delay = self._pacer.delay(self._speed if self.lockstep else self._free_speed, state.time_us, now)
        if delay > 0:
            self._stop.wait(delay)
        if now >= self._next_status:
            self._next_status = now + self.config.status_period_s
            log.info("sim time %.1f s, %s, counters %s", state.time_us / 1e6,
                     "lockstep" if self.lockstep else "free-run", self.counters)

    def plant_failed(self, exc: FloatingPointError) -> bool:
        """Backend: the physics failed (a non-finite state, e.g. a vehicle tumbled through 90 deg
        pitch): log it, count it, drop the autopilot, whose clock would otherwise jump back (it
        reconnects and starts over), and have the loop put the vehicle back to its initial state."""
        n = self._count("plant_failures")
        log.error("plant failure (%d so far): %s; resetting the vehicle to its initial state", n, exc)
        self._enter_free_run("plant reset")
        self.link.drop_client("plant reset")
        self.motors = np.zeros(4)
        self.torques = np.zeros(2)
        self.torque_time_us = 0
        self._next_gps_us = 0
        return True

    def _publish(self, state) -> None:
        """Step k's MAVLink messages to the autopilot (HIL_GPS every gps_period_us), then its arm state.

        The autopilot's reply is the longer way round each step (measured: the torque is back first in
        three steps of four), and the autopilot needs the joints of t_k only after its reply (its
        flight controller takes those of t_{k-1}): the TCP frame goes first, the Zenoh put after it.

        A state beyond what the messages carry is bounded first (``sensors.bounded_state``, counted);
        an unexpected failure to publish is logged (rate-limited) and counted, and the plant goes on."""
        t_k = state.time_us
        state, n_clamped = sensors.bounded_state(state)
        if n_clamped:
            self._counters["sensor_values_clamped"] += n_clamped
            _limited.so_far(self._counters["sensor_values_clamped"],
                            "state at t=%d us out of the sensors' range: %d value(s) bounded", t_k, n_clamped)
        try:
            if self.link.connected:
                with_gps = t_k >= self._next_gps_us
                if with_gps:
                    self._next_gps_us = t_k + self.config.gps_period_us
                self.link.send(encode_step(self.link.mav, state, self.setup, with_gps=with_gps, bounded=True))
            if self.arm_bus is not None:
                self.arm_bus.publish_state(sensors.arm_state_from_bounded(state, self.torque_time_us))
        except Exception:  # noqa: BLE001 - no state may stop the plant
            n = self._count("publish_errors")
            _limited(n, "publishing the state at t=%d us failed (%d so far)", t_k, n, level=logging.ERROR,
                     exc_info=True)

    def _answers_in_lockstep(self, t_k: int, stop) -> bool:
        """Wait (bounded) for the actuator reply and the arm torque stamped ``t_k`` and take them; late
        ones are counted and the last values held. False when ``stop`` was set meanwhile."""
        link, bus, timeout = self.link, self.arm_bus, self.config.lockstep_timeout_s
        deadline = self._clock() + timeout
        reply = self._wait_reply(t_k, deadline, stop)
        if not link.connected:
            self._enter_free_run("autopilot disconnected")
            self.motors = np.zeros(4)
        elif reply is None and stop.is_set():
            return False
        elif isinstance(reply, ActuatorCommand):
            self._take_reply(reply)
        else:
            if reply is None:
                n = self._count("late_replies")
                _limited.so_far(n, "no HIL_ACTUATOR_CONTROLS for t=%d us within %.3f s: holding the last command",
                                t_k, timeout)
            # (a RejectedCommand answers the step too: the last command is held)
            self._stop_motors_if_silent(t_k)
        if bus is None:
            return True
        if not (self.lockstep and bus.expects_torque):
            self._take_latest_torque()
            return True
        torque = self._wait_torque(t_k, deadline, stop)
        if torque is None and stop.is_set():
            return False
        if torque is None:
            n = self._count("late_torque")
            _limited.so_far(n, "no arm torque for t=%d us within %.3f s: holding the last torque", t_k, timeout)
            bus.torque_missed(t_k)
        else:
            self._counters["torque_in_lockstep"] += 1
            self.torques = np.array([torque.tau1, torque.tau2])
            self.torque_time_us = torque.time_us
        return True

    def _take_reply(self, reply: ActuatorCommand) -> None:
        """A usable reply for the step waited for: its motor commands are in force."""
        self.motors = np.asarray(reply.motors, dtype=float)
        self._last_reply_wall = self._clock()
        if self.motors_stopped:
            self.motors_stopped = False
            log.info("autopilot answers again at t=%d us: motor commands in force", reply.time_us)
        if not reply.lockstep:
            self._enter_free_run("autopilot cleared the lockstep flag")

    def _stop_motors_if_silent(self, t_k: int) -> None:
        """No usable reply for ``motor_stop_after_s`` of wall time: stop the motors (once per silence),
        so a peer that answered once and went silent does not hold its last command for ever."""
        silent_s = self._clock() - self._last_reply_wall
        if self.motors_stopped or silent_s < self.config.motor_stop_after_s:
            return
        self.motors_stopped = True
        self.motors = np.zeros(4)
        n = self._count("motor_stops")
        log.warning("no usable HIL_ACTUATOR_CONTROLS for %.2f s of wall time (t=%d us, peer %s): motors stopped "
                    "(%d so far) until the autopilot answers", silent_s, t_k, self.link.peer, n)

    def _answers_in_free_run(self, t_k: int) -> None:
        """Take whatever arrived, without waiting; the first reply with the lockstep flag starts lockstep."""
        link = self.link
        if link.connected:
            for cmd in link.poll(0.0):
                if isinstance(cmd, ActuatorCommand):
                    self.motors = np.asarray(cmd.motors, dtype=float)
                    if cmd.lockstep and not self.lockstep:
                        self.lockstep = True
                        self.motors_stopped = False
                        self._last_reply_wall = self._clock()
                        self._count("lockstep_starts")
                        log.info("lockstep started at sim time %.3f s (first HIL_ACTUATOR_CONTROLS with the "
                                 "lockstep flag)", t_k / 1e6)
            if not link.connected:
                self.motors = np.zeros(4)
        if self.arm_bus is not None:
            self._take_latest_torque()

    def _wait_reply(self, t_k: int, deadline: float, stop):
        """The actuator reply stamped ``t_k`` (ActuatorCommand or RejectedCommand), or None when none
        came before ``deadline``, the autopilot disconnected or ``stop`` was set (looked at every
        ``WAIT_SLICE_S``). Replies to other steps are counted."""
        link, clock = self.link, self._clock
        while True:
            remaining = deadline - clock()
            found = None
            for cmd in link.poll(min(WAIT_SLICE_S, max(0.0, remaining))):
                if cmd.time_us == t_k:
                    found = cmd
                else:
                    n = self._count("stale_replies")
                    _limited.so_far(n, "HIL_ACTUATOR_CONTROLS for t=%d us while waiting for t=%d us ignored",
                                    cmd.time_us, t_k)
            if found is not None:
                if isinstance(found, RejectedCommand):
                    log.debug("step t=%d answered with a rejected command: holding", t_k)
                return found
            if not link.connected or remaining <= 0 or stop.is_set():
                return None

    def _wait_torque(self, t_k: int, deadline: float, stop):
        """The arm torque stamped ``t_k``, or None at ``deadline`` or when ``stop`` is set."""
        clock = self._clock
        while True:
            latest = self.arm_bus.latest_torque()
            if latest is not None and latest.time_us >= t_k:
                # here already (the usual case: before the autopilot's reply), or a newer answer is,
                # and the one for t_k will not come
                return latest if latest.time_us == t_k else None
            end = min(deadline, clock() + WAIT_SLICE_S)
            torque = self.arm_bus.wait_torque(t_k, end)
            if torque is not None or end >= deadline or stop.is_set() or not self.arm_bus.expects_torque:
                return torque

    def _take_latest_torque(self) -> None:
        latest = self.arm_bus.latest_torque()
        if latest is not None:
            self.torques = np.array([latest.tau1, latest.tau2])
            self.torque_time_us = latest.time_us


# --- command line ------------------------------------------------------------------------------------------

def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uam-sim", description="The UAM plant: physics, PX4 simulator MAVLink "
                                "API (TCP 4560+I) and the plant's side of the Zenoh arm bus.")
    add_endpoint_arguments(p)
    p.add_argument("--config", default=None, help="TOML file; section [sim]")
    p.add_argument("--speed", default=None, help="1 (real time, default), F (F x real time) or max")
    p.add_argument("--model", default=None, choices=("paper", "full"), help="dynamics model (default full)")
    p.add_argument("--params", default=None, choices=("paper", "physical"), help="parameter preset")
    p.add_argument("--lockstep-timeout", type=float, default=None, metavar="S",
                   help="wall-clock bound on a lockstep reply (s, default 0.5)")
    p.add_argument("--noise-seed", type=int, default=None, metavar="N", help="turn sensor noise on, seeded N")
    p.add_argument("--odometry-noise", action="store_true",
                   help="with --noise-seed: noise on ODOMETRY too, the autopilot's state source (motion-capture size)")
    add_plant_arguments(p)  # --disturbance, the bias, payload and mismatch options (docs/SIM.md)
    p.add_argument("--no-zenoh", action="store_true", help="no arm bus (plant and MAVLink only)")
    p.add_argument("--log-file", default=None, help="also log to this file")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    return p


def configure(args):
    """(SimConfig, PlantConfig) from ``--config`` and the options; raises ConfigError naming the
    file/key or the option."""
    sim_cfg, plant_cfg = load_sim_config(args.config)
    if args.speed is not None:
        try:
            parse_speed(args.speed)
        except ValueError as exc:
            raise cfgmod.ConfigError(f"--speed: {exc}") from None
    if args.lockstep_timeout is not None and not args.lockstep_timeout > 0:
        raise cfgmod.ConfigError(f"--lockstep-timeout: must be > 0 s, got {args.lockstep_timeout}")
    sim_cfg = cfgmod.with_overrides(sim_cfg, "option", speed=args.speed, lockstep_timeout_s=args.lockstep_timeout,
                                    noise_seed=args.noise_seed, odometry_noise=args.odometry_noise or None)
    plant_cfg = cfgmod.with_overrides(plant_cfg, "option --model/--params", model=args.model, params=args.params)
    try:
        options = plant_options_from_args(args, {"bias": plant_cfg.bias, "uncertainty": plant_cfg.uncertainty})
    except ValueError as exc:  # the message names the flag
        raise cfgmod.ConfigError(str(exc)) from None
    plant_cfg = cfgmod.with_overrides(plant_cfg, "option --disturbance", **options)
    return sim_cfg, plant_cfg


def main(argv=None) -> int:
    """``uam-sim``. With ``argv`` None (the console script, ``python -m``) the process is left with
    ``os._exit`` once logs and stdio are flushed, skipping interpreter finalisation: garbage collection
    of zenoh objects there was seen to spin for seconds after the session was closed (as in
    ``arm_controller.main.exit_process``). With an ``argv`` list it returns the exit code."""
    code = _main(argv)
    if argv is None:
        _exit_process(code)
    return code


from uam_sitl.contracts.logutil import exit_process as _exit_process


def _main(argv) -> int:
    args = build_parser().parse_args(argv)
    logger = setup_logging(f"sim{args.instance}", args.log_level, args.log_file)
    try:
        ep = endpoints_from_args(args)
        sim_cfg, plant_cfg = configure(args)
    except (cfgmod.ConfigError, ValueError) as exc:
        print(f"uam-sim: error: {exc}", file=sys.stderr)
        logger.error("bad configuration: %s", exc)
        flush_logs()
        return 2
    stop = StopFlag().install()

    from uam_sitl.plant.plant import Plant

    plant = Plant(plant_cfg)
    Plant(plant_cfg).step(np.zeros(4), np.zeros(2))  # compile/load the kernels (the types the loop passes) now
    arm_bus = None
    if not args.no_zenoh:
        from uam_sitl.sim.arm_bus import ArmBus

        arm_bus = ArmBus(ep)
    server = SimServer(sim_cfg, ep, plant, arm_bus=arm_bus, gravity=plant_gravity(plant_cfg))
    try:
        server.open()
    except OSError as exc:
        logger.error("%s", exc)
        print(f"uam-sim: error: {exc}", file=sys.stderr)
        flush_logs()
        return 1
    logger.info("uam-sim instance %d (sysid %d): speed %s, lockstep timeout %.3f s, %s, zenoh %s, noise %s",
                ep.instance, ep.sysid, sim_cfg.speed, sim_cfg.lockstep_timeout_s, plant_cfg,
                "off" if arm_bus is None else ep.zenoh_router,
                "off" if sim_cfg.noise_seed is None else f"seed {sim_cfg.noise_seed}")
    try:
        server.run(stop)
    finally:
        server.close()
        logger.info("uam-sim stopped (%s)", stop.signal_name or "exit")
        flush_logs()
        logging.shutdown()
    return 0


def plant_gravity(plant_cfg) -> float:
    """The plant's gravity (m/s^2), which the accelerometer must read at rest."""
    return float(plant_cfg.uam_params.g)


if __name__ == "__main__":
    sys.exit(main())
