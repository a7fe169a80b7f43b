"""``uam-autopilot --instance I``: the autopilot process (plant link, GCS links, Zenoh arm link).

:class:`Autopilot` wires the socket-free flight logic (``autopilot.vehicle.Vehicle``) to its faces:

* the plant (``autopilot.plant_link``, TCP client to 4560 + i) drives the steps: for each
  HIL_SENSOR(t_k) the vehicle steps on the newest ODOMETRY (or HIL_STATE_QUATERNION with
  ``--state-source hil_state``), the vehicle state and arm setpoint go out on Zenoh
  (``autopilot.arm_link``), then exactly one HIL_ACTUATOR_CONTROLS(t_k) goes back; then the telemetry
  due at t_k is sent;
* the GCS and API UDP links (``autopilot.gcs_link``) are served in the same ``select`` loop: commands
  (``autopilot.command_handler``), parameters (``autopilot.param_protocol``), missions
  (``autopilot.mission_protocol``), MAVLink FTP (``autopilot.ftp``: the parameter file of
  ``autopilot.param_file``, a NAK at once for anything else), HEARTBEAT / TIMESYNC /
  REQUEST_DATA_STREAM (``autopilot.telemetry``); every message first passes
  the per-link rate limits (``autopilot.admission``); with a signing key (``--mavlink-key``) the links
  sign and check frames (``autopilot.gcs_link``) and SETUP_SIGNING is obeyed only on a signed link;
* wall-clock work every loop turn: HEARTBEAT at 1 Hz, ``Vehicle.check_links`` (GCS heartbeat loss),
  arm controller liveliness news, mission re-requests, paced parameter lists, vehicle events ->
  STATUSTEXT / MISSION_CURRENT / MISSION_ITEM_REACHED;
* one joint law for the vehicle and the arm: when the arm controller appears and after every change
  of a parameter of the joint law (``arm_link.joint_law_params()``: UAM_CTRL, ISMC_*, PID_*, a plug-in's), the law
  the vehicle has in force goes to the arm controller (``uam/S/arm/control``); its acknowledgement,
  a refusal or none within ``arm_link.ACK_TIMEOUT_US`` of sim time is reported (STATUSTEXT), and
  telemetry names the law in force on the arm (NAMED_VALUE_FLOAT ``arm_ctrl``).

The constructor does no I/O; :meth:`Autopilot.open` binds and connects, :meth:`Autopilot.run` loops
until the stop flag is set, :meth:`Autopilot.close` releases everything. Counters of every part are
logged at exit (:meth:`Autopilot.counters`).
"""

from __future__ import annotations

import argparse
import logging
import select
import sys
import time

from uam_sitl.contracts import logutil
from uam_sitl.contracts.config import ConfigError, load_config
from uam_sitl.contracts.instance import Endpoints, add_endpoint_arguments, endpoints_from_args
from uam_sitl.contracts.mav import COMP_AUTOPILOT, mavlink
from uam_sitl.contracts.signing import (KeyFileError, SigningKey, is_disable_request, key_file_too_open,
                                        read_key_file)

from . import ftp, param_file
from . import telemetry as tm
from .admission import Admission
from .arm_link import ArmLawReport, ArmLink, joint_law_params
from .command_handler import CommandHandler, addressed_to_us
from .config import AutopilotConfig, load_autopilot_config
from uam_sitl.control import registry
from uam_sitl.control.config import ControlConfig
from uam_sitl.control.estimator import estimate_from_odometry
from .gcs_link import GcsLinks
from .geofence import PLAN_FILE, load_plan, save_plan
from .mission_protocol import MissionProtocol
from .params import ParamStore
from .param_protocol import ParamProtocol, load_notices
from .plant_link import PlantLink, SensorStep, odometry_from_hil_state
from .vehicle import MissionCurrent, MissionItemReached, StatusText, Vehicle

log = logging.getLogger("autopilot")
_first_errors = logutil.LimitedLog(log, first=10, every=None)
_input_errors = logutil.LimitedLog(log, first=10, every=1000)
_limited = logutil.LimitedLog(log, first=5, every=1000)

M = mavlink
# The arm state of step t_k comes over Zenoh while HIL_SENSOR(t_k) comes over TCP: wait this long for
# it (wall) when it is late, so that the flight does not depend on which transport won the race.
ARM_STATE_WAIT_S = 0.2
DEFAULT_STEP_US = 10_000
SLOW_STEP_WALL_S = 0.05  # a Vehicle.step slower than this is logged (the plant's lockstep bound is 0.5 s)
MAX_STEP_US = 100_000
LOOP_TIMEOUT_WALL_S = 0.02  # longest select wait: bounds the latency of wall-clock work
CHECK_LINKS_WALL_S = 0.1  # Vehicle.check_links period (GCS heartbeat loss is judged in wall seconds)
PLANT_STALE_WALL_S = 1.5  # no step for this long: SYS_STATUS goes out with the heartbeat (wall time)
BAD_INPUT_REPORT_WALL_S = 10.0  # how often new bad-input counts are summarised in the log
BAD_INPUT_COUNTERS = ("rx_bad_crc", "rx_bad_frame", "rx_unknown_msg", "rx_errors", "rx_bad", "bad_odometry",
                      "bad_arm_state", "setpoints_rejected", "param_refused", "param_unknown", "out_of_sequence",
                      "bad_requests", "unsupported", "command_errors", "step_errors", "bad_hil_state",
                      "sensor_time_not_increasing", "param_type_mismatch", "input_errors", "rx_unsigned",
                      "rx_bad_signature", "rx_replay", "rate_limited", "setup_signing_refused")
STATE_SOURCES = ("odometry", "hil_state")
GCS_TYPES = (M.MAV_TYPE_GCS, M.MAV_TYPE_ONBOARD_CONTROLLER)


class Autopilot:
    """One vehicle's autopilot process (see the module docstring).

    ep: the instance's addresses; config: ``AutopilotConfig``; params: a loaded ``ParamStore``;
    zenoh: use the arm bus (False: no arm state, no arm setpoints, no liveliness);
    state_source: ``odometry`` (full precision, default) or ``hil_state`` (HIL_STATE_QUATERNION);
    vehicle: inject a ready Vehicle (tests, benchmarks); controller_factory, control_config (the
    ``[control]`` section): passed to the Vehicle; gcs_key, api_key: the MAVLink signing key of each
    link (None: unsigned; :func:`signing_keys` reads them from the configuration).
    """

    def __init__(self, ep: Endpoints, config: AutopilotConfig, params: ParamStore, *, zenoh: bool = True,
                 state_source: str = "odometry", vehicle: Vehicle | None = None, controller_factory=None,
                 control_config: ControlConfig | None = None, gcs_key: SigningKey | None = None,
                 api_key: SigningKey | None = None) -> None:
        if state_source not in STATE_SOURCES:
            raise ValueError(f"state_source must be one of {STATE_SOURCES}, got {state_source!r}")
        self.ep = ep
        self.config = config
        self.params = params
        self.state_source = state_source
        self.vehicle = vehicle if vehicle is not None else Vehicle(
            config, params, controller_factory=controller_factory, control_config=control_config)
        # load the default controllers' compiled kernels in open(), not on the arming tick
        self.vehicle_controller_warmup = vehicle is None and controller_factory is None
        self.plant = PlantLink(ep.host, ep.sim_port, ep.sysid)
        self.links = GcsLinks(ep, gcs_key=gcs_key, api_key=api_key)
        self.admission = Admission()
        self.arm_link = ArmLink(ep) if zenoh else None
        self.arm_law = ArmLawReport()
        self._arm_alive = False
        self._arm_law_due = False  # the joint law is to be sent once the arm controller listens
        self.telemetry = tm.Telemetry(ep.sysid, tuple(link.name for link in self.links.links))
        self.time_us = 0
        self._step_us = DEFAULT_STEP_US
        self._arm_of_step = None  # the arm state the last step used (t_k), for telemetry
        self._odometry = None
        self._arm_setpoint = None
        self._motors = (0.0, 0.0, 0.0, 0.0)  # last motor commands sent (0..1) and whether armed then
        self._last_armed = False
        self._last_step_wall = -1e9
        self._next_check_wall = 0.0
        self._unhandled_types: set[str] = set()
        self._next_bad_report_wall = 0.0
        self._bad_reported: dict[str, int] = {}
        self.param_proto = ParamProtocol(params, self._reply, self.statustext, self._announce)
        self.ftp = ftp.FtpServer(lambda path: param_file.read_only_file(params, path))
        # what the parameter file gave at start, told to each link once a ground station is there
        self._param_notices = load_notices(params)
        self._noticed_links: set = set()
        self.mission_proto = MissionProtocol(self.vehicle.mission, self._reply, self.broadcast, self.statustext,
                                             self._mission_current_msg, lambda: self.time_us,
                                             fence_store=self.vehicle.fence, rally_store=self.vehicle.rally,
                                             on_stored=lambda _mtype: self._save_plan())
        self.commands = CommandHandler(
            self.vehicle, self.telemetry, self.snapshot, lambda: self.time_us, self._reply, self.statustext,
            ep.sysid, extra={M.MAV_CMD_DO_SET_MISSION_CURRENT: self.mission_proto.set_current_command})
        self.counters = {"steps": 0, "slow_steps": 0, "steps_without_state": 0, "stale_state": 0, "bad_hil_state": 0,
                         "step_errors": 0, "rx_own_echo": 0, "rx_unhandled": 0, "timesync": 0,
                         "statustexts": 0, "ftp_answers": 0, "input_errors": 0, "gcs_heartbeat_ignored": 0,
                         "setup_signing": 0, "setup_signing_refused": 0}
        # after the Vehicle's own listener (registered when it was built): it has the new law in force
        params.add_listener(self._on_param)

    # --- lifecycle ------------------------------------------------------------------------------------
    @property
    def plan_path(self):
        """``<state dir>/geofence.json`` beside params.json (None when parameters are not stored)."""
        return None if self.params.path is None else self.params.path.with_name(PLAN_FILE)

    def _load_plan(self) -> None:
        """The stored geofence and rally points; an unusable file is moved aside (error, STATUSTEXT)."""
        if self.plan_path is None:
            return
        fence, rally, error = load_plan(self.plan_path)
        for store, items in ((self.vehicle.fence, fence), (self.vehicle.rally, rally)):
            if items and store.replace(items) != M.MAV_MISSION_ACCEPTED:
                error = f"{self.plan_path.name}: stored {store.kind} item {store.rejected_index} refused"
        if error is not None:
            log.error("%s", error)
            self.statustext(M.MAV_SEVERITY_ERROR, error[:150])
        elif fence or rally:
            log.info("loaded %d fence item(s), %d rally point(s) from %s", len(fence), len(rally), self.plan_path)

    def _save_plan(self) -> None:
        if self.plan_path is None:
            return
        error = save_plan(self.plan_path, self.vehicle.fence.items, self.vehicle.rally.items)
        if error is not None:
            log.error("%s", error)
            self.statustext(M.MAV_SEVERITY_ERROR, error[:150])

    def open(self) -> "Autopilot":
        self._load_plan()
        if self.vehicle_controller_warmup:
            from .vehicle import warm_up_controllers

            t0 = time.monotonic()
            warm_up_controllers(self.vehicle.control_config_in_force)
            log.info("flight controllers warmed up in %.2f s", time.monotonic() - t0)
        self.links.open()
        if self.arm_link is not None:
            try:
                self.arm_link.open()
            except Exception:
                self.links.close()
                raise
        ep = self.ep
        log.info("autopilot sysid %d: plant tcp %s:%d, gcs udp %s:%d->%s:%d, api udp %s:%d->%s:%d, zenoh %s",
                 ep.sysid, ep.host, ep.sim_port, ep.udp_bind_host, ep.gcs_local_port, *ep.gcs_target,
                 ep.udp_bind_host, ep.api_local_port, *ep.api_target, ep.zenoh_router if self.arm_link else "off")
        log.info("MAVLink signing: %s", ", ".join(f"{link.name} link {'signed' if link.signed else 'UNSIGNED'}"
                                                   for link in self.links.links))
        return self

    def close(self) -> None:
        self.plant.close()
        self.links.close()
        if self.arm_link is not None:
            self.arm_link.close()

    def all_counters(self) -> dict:
        out = {f"autopilot.{k}": v for k, v in self.counters.items()}
        for name, part in (("plant", self.plant), ("commands", self.commands), ("params", self.param_proto),
                           ("admission", self.admission),
                           ("mission", self.mission_proto), ("telemetry", self.telemetry),
                           ("arm_link", self.arm_link), ("arm_law", self.arm_law), ("vehicle", self.vehicle),
                           ("param_store", self.params), ("ftp", self.ftp)):
            counters = getattr(part, "counters", None)
            if isinstance(counters, dict):
                out.update({f"{name}.{k}": v for k, v in counters.items()})
        out.update(self.links.counters)
        return out

    # --- sending helpers ------------------------------------------------------------------------------
    def _reply(self, reply, msg) -> None:
        reply.link.send(msg, reply.addr)

    def _announce(self, reply, msg) -> None:
        """``msg`` to every link but the one ``reply`` came in on."""
        wall = time.monotonic()
        for link in self.links.links:
            if link is not reply.link:
                link.send(msg, wall_s=wall)

    def broadcast(self, msg) -> None:
        self.links.broadcast(msg, time.monotonic())

    def statustext(self, severity: int, text: str) -> None:
        self.counters["statustexts"] += 1
        log.info("STATUSTEXT[%d] %s", severity, text)
        for m in self.telemetry.statustext(severity, text):
            self.broadcast(m)

    def _mission_current_msg(self):
        return tm.mission_current_message(self.vehicle.status)

    def snapshot(self) -> tm.Snapshot:
        errors = sum(link.counters["rx_bad_crc"] + link.counters["rx_bad_frame"] + link.counters["rx_errors"]
                     for link in self.links.links)
        return tm.Snapshot(
            time_us=self.time_us, status_source=lambda: self.vehicle.status,
            position_target=self.vehicle.position_target, odometry=self._odometry, hil_gps=self.plant.hil_gps,
            arm_state=self._arm_of_step,
            arm_setpoint=self._arm_setpoint, motors=self._motors, home=self.config.home, link_errors=errors,
            arm_law=self.arm_law.in_force_index, home_down_m=float(self.vehicle.home_ned[2]))

    # --- one joint law for the vehicle and the arm -----------------------------------------------------------
    def _on_param(self, name: str, value) -> None:
        if name in joint_law_params():
            self._arm_law_due = True
            self._send_arm_law()  # now, between two steps: before the next step's vehicle state

    def _send_arm_law(self) -> None:
        """The vehicle's joint law to the arm controller, if one is there and listens (else later)."""
        link = self.arm_link
        if link is None or not self._arm_law_due or not self._arm_alive or not link.control_matched:
            return
        self._arm_law_due = False
        ctl = self.arm_law.sent(self.time_us, self.vehicle.control_config)
        link.publish_control(ctl)
        log.info("joint law %s (seq %d) sent to the arm controller at t=%d us", ctl.controller, ctl.seq, ctl.time_us)

    def follow_arm(self) -> None:
        """The arm controller's liveliness news, the joint law to send it, its answers (each loop turn)."""
        for alive in self.arm_link.take_alive_news():
            self.vehicle.set_arm_controller_alive(alive, self.time_us)
            self._arm_alive = alive
            if alive:
                self._arm_law_due = True  # a (new) arm controller learns the law in force
            else:
                self.arm_law.forget()
        self._send_arm_law()
        self._follow_arm_law()

    def _follow_arm_law(self) -> None:
        """The arm controller's answers and the missing ones -> STATUSTEXT."""
        reports = []
        for ack in self.arm_link.take_acks():
            log.log(logging.INFO if ack.accepted else logging.WARNING,
                    "arm controller: configuration %d %s, law %s in force%s", ack.seq,
                    "accepted" if ack.accepted else "refused", ack.controller,
                    f" ({ack.reason})" if ack.reason else "")
            reports += self.arm_law.on_ack(ack)
        reports += self.arm_law.poll(self.time_us)
        for severity, text in reports:
            self.statustext(severity, text)

    # --- the plant step -------------------------------------------------------------------------------
    def _state_for(self, step: SensorStep):
        if self.state_source == "hil_state":
            if step.hil_state is None:
                return None
            try:
                return odometry_from_hil_state(step.hil_state.get(), self.config.home)
            except ValueError as exc:
                self.counters["bad_hil_state"] += 1
                log.warning("dropped HIL_STATE_QUATERNION: %s", exc)
                return None
        return step.odometry

    def on_step(self, step: SensorStep, wall_s: float) -> None:
        """One plant step: vehicle, bus, exactly one HIL_ACTUATOR_CONTROLS, then telemetry."""
        t = step.time_us
        self._last_step_wall = wall_s
        if not step.advances:  # a repeated or older t_k: answer it (lockstep) with what is in force
            self.plant.send_actuators(t, self._motors, self._last_armed)
            return
        if 0 < t - self.time_us <= MAX_STEP_US:
            self._step_us = t - self.time_us  # the plant's step, learnt from consecutive HIL_SENSORs
        self.time_us = t
        odo = self._state_for(step)
        armed = False
        motors = (0.0, 0.0, 0.0, 0.0)
        out = None
        if odo is None:
            self.counters["steps_without_state"] += 1
        else:
            if odo.time_us != t:
                self.counters["stale_state"] += 1
            self._odometry = odo
            try:
                # the coupling terms use the joints of t_{k-1}, as the arm controller uses the vehicle
                # state of t_{k-1}: neither waits for the other within a step (ARCHITECTURE.md)
                arm = None
                if self.arm_link is not None:
                    self.arm_link.begin_step(t, self._step_us)  # arm states beyond t + step refused
                    arm = self.arm_link.arm_state_for(t - self._step_us, self._step_us, ARM_STATE_WAIT_S)
                t_step = time.perf_counter()
                out = self.vehicle.step(t, estimate_from_odometry(odo), arm)
                spent = time.perf_counter() - t_step
                if spent > SLOW_STEP_WALL_S:
                    self.counters["slow_steps"] += 1
                    log.warning("vehicle step at t=%d us took %.0f ms (wall)", t, spent * 1e3)
                self._arm_setpoint = out.arm_setpoint
                motors = out.motor_commands
                armed = bool(self.vehicle.armed)
            except Exception:  # noqa: BLE001 - answer the step even when the logic failed
                self.counters["step_errors"] += 1
                _first_errors(self.counters["step_errors"], "vehicle step failed at t=%d us; motors off", t,
                              level=logging.ERROR, exc_info=True)
        # the plant waits for this reply: send it first; the arm controller needs this step's vehicle
        # state only for the next arm state, which the plant publishes after stepping on this reply
        self.plant.send_actuators(t, motors, armed)
        if out is not None and self.arm_link is not None:
            self.arm_link.publish(out.vehicle_state, out.arm_setpoint)
        # telemetry reports the joints of this step (t_k), not whichever newer state arrived since;
        # the plant sent them before this step's HIL_SENSOR, so this rarely waits
        self._arm_of_step = (self.arm_link.arm_state_for(t, self._step_us, ARM_STATE_WAIT_S)
                             if self.arm_link is not None else None)
        self._motors = tuple(map(float, motors)) if armed else (0.0, 0.0, 0.0, 0.0)
        self._last_armed = armed
        self.counters["steps"] += 1
        self._send_streams(t, wall_s)
        self._forward_events()

    def _send_streams(self, time_us: int, wall_s: float) -> None:
        due = self.telemetry.stream_messages(time_us, self.snapshot)
        for link in self.links.links:
            msgs = due.get(link.name)
            if msgs:
                link.send_many(msgs, wall_s=wall_s)  # one datagram per step and link, as PX4 batches

    def _forward_events(self) -> None:
        """Vehicle events -> STATUSTEXT / MISSION_ITEM_REACHED / MISSION_CURRENT on every link."""
        heartbeat_now = False
        for ev in self.vehicle.drain_events():
            if isinstance(ev, StatusText):
                self.statustext(ev.severity, ev.text)
            elif isinstance(ev, MissionItemReached):
                self.broadcast(M.MAVLink_mission_item_reached_message(ev.seq))
            elif isinstance(ev, MissionCurrent):
                in_mission = 1 if self.vehicle.status.mode == "AUTO.MISSION" else 0
                self.broadcast(M.MAVLink_mission_current_message(max(0, ev.seq), ev.total, ev.state, in_mission))
            else:  # ModeChanged, ArmedChanged: they come with their own StatusText
                log.info("vehicle event %s", ev)
                heartbeat_now = True
        if heartbeat_now:
            # an extra HEARTBEAT at once, besides the 1 Hz ones: a mode shorter than a second (a
            # takeoff at --speed max) is still seen, and clients waiting for a mode see it promptly
            self.broadcast(tm.heartbeat(self.vehicle.status))
            self.telemetry.counters["heartbeats_on_change"] += 1

    # --- GCS messages -----------------------------------------------------------------------------------
    def dispatch(self, rec, wall_s: float) -> None:
        msg = rec.msg
        if msg.get_srcSystem() == self.ep.sysid and msg.get_srcComponent() == COMP_AUTOPILOT:
            self.counters["rx_own_echo"] += 1
            return
        if not self.admission.admit(rec.link.name, msg, wall_s):
            _limited.so_far(self.admission.counters["rate_limited"], "rate limit: dropped %s from %d/%d on the %s link",
                            msg.get_type(), msg.get_srcSystem(), msg.get_srcComponent(), rec.link.name)
            return
        t = msg.get_type()
        if t == "HEARTBEAT":
            if msg.type in GCS_TYPES:
                self._gcs_heartbeat(rec, wall_s)
                self._tell_param_notices(rec)
            return
        if t == "SETUP_SIGNING":
            self._setup_signing(rec)
            return
        if t == "TIMESYNC":
            answer = tm.timesync_reply(msg, self.time_us)
            if answer is not None:
                self.counters["timesync"] += 1
                self._reply(rec, answer)
            return
        if t == "REQUEST_DATA_STREAM":
            if addressed_to_us(msg, self.ep.sysid):
                self.telemetry.request_data_stream(rec.link.name, int(msg.req_stream_id), int(msg.req_message_rate),
                                                   int(msg.start_stop))
            return
        if t == "FILE_TRANSFER_PROTOCOL":
            answers = self.ftp.answer(msg, self.ep.sysid, wall_s) if addressed_to_us(msg, self.ep.sysid) else []
            if answers:
                self.counters["ftp_answers"] += len(answers)
                rec.link.send_many(answers, rec.addr)
            return
        if t.startswith("PARAM_"):
            if addressed_to_us(msg, self.ep.sysid) and self.param_proto.handle(msg, rec):
                return
        elif t.startswith("MISSION_"):
            if addressed_to_us(msg, self.ep.sysid) and self.mission_proto.handle(rec, wall_s):
                return
        elif self.commands.handle(rec, wall_s):
            self._forward_events()
            return
        self.counters["rx_unhandled"] += 1
        if t not in self._unhandled_types:  # log each kind once; the counter keeps the total
            self._unhandled_types.add(t)
            log.info("ignoring %s from %d/%d on the %s link (not handled)", t, msg.get_srcSystem(),
                     msg.get_srcComponent(), rec.link.name)

    def _tell_param_notices(self, rec) -> None:
        """The parameter file's start-up notices (``load_notices``) to a link's first ground station."""
        if not self._param_notices or rec.link in self._noticed_links:
            return
        self._noticed_links.add(rec.link)
        for severity, text in self._param_notices:
            self.counters["statustexts"] += 1
            for m in self.telemetry.statustext(severity, text):
                self._reply(rec, m)

    def _gcs_heartbeat(self, rec, wall_s: float) -> None:
        """A GCS HEARTBEAT keeps the GCS link alive only from the ground station: signed with the key
        when any link is signed (an unsigned API link's clients do not count), and from the system
        that was heard first (``LinkFailsafes.gcs_heartbeat``)."""
        signed_stack = any(link.signed for link in self.links.links)
        if (signed_stack and not rec.authenticated) or not self.vehicle.gcs_heartbeat(wall_s, rec.msg.get_srcSystem()):
            self.counters["gcs_heartbeat_ignored"] += 1
            _limited.so_far(self.counters["gcs_heartbeat_ignored"], "GCS HEARTBEAT of %d/%d on the %s link not "
                            "counted for the GCS link (%s)", rec.msg.get_srcSystem(), rec.msg.get_srcComponent(),
                            rec.link.name, "not signed" if signed_stack and not rec.authenticated
                            else "another system is the ground station")

    def _setup_signing(self, rec) -> None:
        """SETUP_SIGNING: a new key for the link it came on, only signed with that link's key. The key
        lives until the process ends; turning signing off over MAVLink (all-zero key) is refused."""
        msg, link = rec.msg, rec.link
        if not addressed_to_us(msg, self.ep.sysid):
            return
        if not (link.signed and rec.authenticated):
            self.counters["setup_signing_refused"] += 1
            _limited.so_far(self.counters["setup_signing_refused"], "SETUP_SIGNING from %d/%d on the %s link "
                            "ignored: the link is not signed", msg.get_srcSystem(), msg.get_srcComponent(), link.name)
            return
        if is_disable_request(msg.secret_key, msg.initial_timestamp):
            self.counters["setup_signing_refused"] += 1
            log.warning("SETUP_SIGNING on the %s link: turning signing off over MAVLink is refused", link.name)
            self.statustext(M.MAV_SEVERITY_WARNING, "signing cannot be turned off over MAVLink")
            return
        link.set_signing_secret(bytes(msg.secret_key), int(msg.initial_timestamp))
        self.counters["setup_signing"] += 1
        log.warning("SETUP_SIGNING from %d/%d: the %s link signs with a new key (until restart)",
                    msg.get_srcSystem(), msg.get_srcComponent(), link.name)
        self.statustext(M.MAV_SEVERITY_NOTICE, f"signing key of the {link.name} link changed")

    # --- wall-clock work --------------------------------------------------------------------------------
    def housekeeping(self, wall_s: float) -> None:
        for connected in self.plant.take_link_news():
            self.vehicle.set_plant_connected(connected)
        if self.arm_link is not None:
            self.follow_arm()
        if wall_s >= self._next_check_wall:
            self._next_check_wall = wall_s + CHECK_LINKS_WALL_S
            self.vehicle.check_links(wall_s)
        self.heartbeat_if_due(wall_s)
        self.mission_proto.poll(wall_s)
        self.param_proto.poll(wall_s)
        self._forward_events()
        if wall_s >= self._next_bad_report_wall:
            self._next_bad_report_wall = wall_s + BAD_INPUT_REPORT_WALL_S
            self.report_bad_input()

    def heartbeat_if_due(self, wall_s: float) -> None:
        """The 1 Hz HEARTBEAT (wall time), with SYS_STATUS while the plant is silent."""
        if not self.telemetry.heartbeat_due(wall_s):
            return
        self.broadcast(tm.heartbeat(self.vehicle.status))
        if wall_s - self._last_step_wall > PLANT_STALE_WALL_S:  # no sim time: keep health visible
            snap = self.snapshot()
            for m in tm.sys_status(snap) + tm.extended_sys_state(snap):
                self.broadcast(m)

    def report_bad_input(self) -> dict:
        """Log (WARNING) the bad-input counters that grew since the last report; returns the growth."""
        now = {k: v for k, v in self.all_counters().items() if k.rsplit(".", 1)[-1] in BAD_INPUT_COUNTERS}
        grown = {k: v - self._bad_reported.get(k, 0) for k, v in now.items() if v > self._bad_reported.get(k, 0)}
        self._bad_reported = now
        if grown:
            log.warning("bad input dropped and counted since the last report: %s",
                        " ".join(f"{k}+{v}" for k, v in sorted(grown.items())))
        return grown

    def poll_once(self, timeout_s: float = LOOP_TIMEOUT_WALL_S) -> None:
        """One loop turn: connect, wait for input (at most ``timeout_s``), serve it, wall-clock work."""
        wall = time.monotonic()
        self.plant.poll_connect(wall)
        fds = [link for link in self.links.links if link.is_open]
        if self.plant.connected:
            fds.append(self.plant)
        if self.param_proto.busy:
            timeout_s = min(timeout_s, 0.002)
        timeout_s = min(timeout_s, self.telemetry.seconds_to_heartbeat(wall))
        try:
            readable, _, _ = select.select(fds, [], [], timeout_s)
        except InterruptedError:
            readable = []
        wall = time.monotonic()
        if self.plant in readable:
            for step in self.plant.read():
                self._guarded(self.on_step, step, wall)
        for link in self.links.links:
            if link in readable:
                for rec in link.receive(wall):
                    self._guarded(self.dispatch, rec, wall)
                    # between two messages too: a burst of costly ones must not hold the heartbeat back
                    self.heartbeat_if_due(time.monotonic())
        self._guarded(self.housekeeping, time.monotonic())

    def _guarded(self, handle, *args) -> None:
        """``handle(*args)``; an unexpected exception is counted (``input_errors``) and logged
        (the first ones, then every 1000th, with the traceback), and the loop goes on."""
        try:
            handle(*args)
        except Exception:  # noqa: BLE001 - no input may stop the autopilot
            self.counters["input_errors"] += 1
            n = self.counters["input_errors"]
            _input_errors(n, "%s failed (%d so far)", getattr(handle, "__name__", handle), n, level=logging.ERROR,
                          exc_info=True)

    def run(self, stop_flag) -> None:
        """Loop until ``stop_flag.is_set()`` (checked at least every ``LOOP_TIMEOUT_WALL_S``)."""
        while not stop_flag.is_set():
            self.poll_once()


# --- command line ------------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uam-autopilot", description="the UAM autopilot (PX4-like MAVLink vehicle)")
    add_endpoint_arguments(p)
    p.add_argument("--config", default=None, help="TOML file; sections [autopilot] and [control]")
    p.add_argument("--controller", default=None, choices=registry.controller_names(),
                   help="set parameter UAM_CTRL at start (0 ismc, 1 smc, 2 pid, plug-ins: uam-sitl controllers)")
    p.add_argument("--state-dir", default=None,
                   help="directory of params.json (default $XDG_STATE_HOME/uam-sitl/instance-I)")
    p.add_argument("--state-source", default="odometry", choices=STATE_SOURCES,
                   help="state estimate from ODOMETRY (full precision, default) or HIL_STATE_QUATERNION")
    p.add_argument("--no-zenoh", action="store_true", help="no arm bus (no arm state/setpoints/liveliness)")
    p.add_argument("--mavlink-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing key file (uam-sitl keygen): sign the GCS and API links "
                        "(default [autopilot] signing_key_file)")
    p.add_argument("--api-link-unsigned", action="store_true",
                   help="with a key, leave the API link unsigned (MAVSDK cannot sign)")
    p.add_argument("--log-file", default=None, help="also log to this file")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    return p


def signing_keys(config: AutopilotConfig, key_file: str | None = None,
                 api_link_unsigned: bool = False) -> tuple[SigningKey | None, SigningKey | None]:
    """(GCS link key, API link key) of ``--mavlink-key`` (else ``[autopilot] signing_key_file``):
    both links signed, the API link unsigned with ``api_link_unsigned`` (or the config's); (None, None)
    without a key file. KeyFileError for a file that cannot be used."""
    path = key_file or config.signing_key_file
    if not path:
        return None, None
    key = read_key_file(path)
    if key_file_too_open(path):
        log.warning("key file %s may be read by other users (chmod 600 it)", path)
    return key, (None if api_link_unsigned or config.api_link_unsigned else key)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    logutil.setup_logging("uam-autopilot", args.log_level, args.log_file)
    try:
        ep = endpoints_from_args(args)
        config: AutopilotConfig = load_autopilot_config(args.config)
        control_config = load_config(args.config, ControlConfig, "control")
    except (ConfigError, ValueError) as exc:
        log.error("bad configuration: %s", exc)
        print(f"uam-autopilot: bad configuration: {exc}", file=sys.stderr)
        return 2
    try:
        gcs_key, api_key = signing_keys(config, args.mavlink_key, args.api_link_unsigned)
    except KeyFileError as exc:
        log.error("%s", exc)
        print(f"uam-autopilot: {exc}", file=sys.stderr)
        return 2
    params = ParamStore.for_instance(args.instance, args.state_dir)
    params.load()
    if args.controller is not None:
        accepted, _, reason = params.set("UAM_CTRL", registry.index_of(args.controller))
        if not accepted:
            log.error("--controller %s: %s", args.controller, reason)
            return 2
        params.carried_over.pop("UAM_CTRL", None)  # this run's, from the command line
    if params.carried_over:
        log.warning("parameters carried over from %s: %s", params.path,
                    " ".join(f"{n}={v:g}" for n, v in params.carried_over.items()))
    log.info("parameters: %s", params.path)
    params.start_writer()  # off the lockstep loop from here on; params.close() writes what is pending
    stop = logutil.StopFlag().install()
    try:
        ap = Autopilot(ep, config, params, zenoh=not args.no_zenoh, state_source=args.state_source,
                       control_config=control_config, gcs_key=gcs_key, api_key=api_key)
    except (ConfigError, ValueError) as exc:
        log.error("bad configuration: %s", exc)
        params.close()
        return 2
    try:
        ap.open()
    except Exception as exc:  # noqa: BLE001 - a port in use, a Zenoh endpoint that does not parse, ...
        log.error("cannot start: %s", exc)
        ap.close()
        params.close()
        logutil.flush_logs()
        return 1
    try:
        ap.run(stop)
    finally:
        ap.close()
        params.close()
        ap.report_bad_input()
        log.info("stopped (%s); counters: %s", stop.signal_name or "exit",
                 " ".join(f"{k}={v}" for k, v in sorted(ap.all_counters().items()) if v))
        logutil.flush_logs()
    return 0


def run_main() -> None:
    """Console-script entry (``uam-autopilot``): :func:`main`, then leave without finalisation."""
    logutil.exit_process(main())


if __name__ == "__main__":
    run_main()
