"""Test harness: the real plant (``uam_sitl.plant.plant.Plant``), the arm's joint controller and a
:class:`~autopilot.vehicle.Vehicle`, stepped in-process in the lockstep order of docs/ARCHITECTURE.md
(no sockets). Used by the ``test_autopilot_*`` tests."""

from __future__ import annotations

import numpy as np

from autopilot.command_handler import decode_command, decode_set_mode
from autopilot.config import AutopilotConfig
from uam_sitl.control.config import ControlConfig
from uam_sitl.control.estimator import estimate_from_odometry
from autopilot.params import ParamStore
from autopilot.vehicle import Vehicle
from uam_sitl.contracts import codec
from uam_sitl.plant.plant import Plant, PlantConfig
from uam_sitl.plant.sensors import odometry_from_state

STEP_US = 10_000


def mav_command(vehicle: Vehicle, cmd: int, params: tuple, t_us: int, frame=None):
    """COMMAND_LONG / COMMAND_INT params as the MAVLink face hands them to the vehicle -> CommandResult."""
    return vehicle.request(decode_command(cmd, params, frame), t_us)


def mav_set_mode(vehicle: Vehicle, base_mode: int, custom_mode: int, t_us: int) -> int:
    """The SET_MODE message as the MAVLink face hands it to the vehicle -> MAV_RESULT."""
    return vehicle.request(decode_set_mode(base_mode, custom_mode), t_us).result


class JointPD:
    """A plain joint PD standing in for the arm controller (its own tests cover the real one): the
    tests here are about the flight logic, which only publishes the joint setpoints."""

    def __init__(self, kp=(2.0,1.0), kd=(0.3,0.1), limit=1.0):
        self.kp, self.kd, self.limit = np.asarray(kp), np.asarray(kd), limit

    def update(self, _t_us, arm, _vehicle_state, sp):
        q, dq = np.array([arm.q1, arm.q2]), np.array([arm.dq1, arm.dq2])
        target = np.array([sp.q1, sp.q2])
        target = np.where(np.isfinite(target), target, q)
        return tuple(np.clip(self.kp * (target - q) - self.kd * dq, -self.limit, self.limit))


class RealArm:
    """The arm controller's logic as ``uam_sitl.paper.inprocess`` runs it: target handling
    (``arm_controller.targets.apply_setpoint``) + the control package's ``JointController``."""

    def __init__(self, control: ControlConfig):
        from arm_controller.config import ArmConfig
        from arm_controller.targets import JointTargets
        from uam_sitl.control.joint import JointController
        from uam_sitl.model.dynamics import RobotModel

        self.cfg = ArmConfig()
        self.targets = JointTargets(0.0, 0.0)
        self.jc = JointController(control, RobotModel(control.model, control.params), STEP_US)
        self.first = True

    def update(self, t_us, arm, vehicle_state, sp):
        from arm_controller.targets import apply_setpoint

        if not self.first:
            self.targets, _ = apply_setpoint(self.targets, sp, self.cfg)
        self.first = False
        return self.jc.update(t_us, arm, vehicle_state, self.targets.as_setpoint(t_us))


class Sim:
    """Plant + vehicle + joint controller; ``run(seconds)`` steps and records every step."""

    def __init__(self, vehicle: Vehicle | None = None, *, params: ParamStore | None = None,
                 config: AutopilotConfig | None = None, control: ControlConfig | None = None,
                 joints: str = "pd"):
        self.control = control or ControlConfig()
        self.params = params or ParamStore()
        self.vehicle = vehicle or Vehicle(config or AutopilotConfig(arm_alive_at_start=True), self.params,
                                          control_config=self.control)
        self.plant = Plant(PlantConfig(step_us=STEP_US))
        self.joint = JointPD() if joints == "pd" else RealArm(self.control)
        self.state = self.plant.state
        self.prev_vs = None
        self.prev_sp = None
        self.prev_arm = None
        self.log: list[tuple] = []  # (t_us, mode, armed, ned position, raw target NED, arm setpoint, joints)
        self.events: list = []
        self.out = None

    @property
    def t_us(self) -> int:
        return self.state.time_us

    def ned(self) -> np.ndarray:
        q = self.state.q
        return np.array([q[0], -q[1], -q[2]])

    def step(self) -> None:
        st = self.state
        t = st.time_us
        est = estimate_from_odometry(odometry_from_state(st))
        arm = codec.ArmState(t, float(st.q[6]), float(st.q[7]), float(st.dq[6]), float(st.dq[7]),
                             float(st.joint_torque[0]), float(st.joint_torque[1]))
        # as in SITL (ARCHITECTURE.md): the autopilot's joints are those of t_{k-1}
        out = self.vehicle.step(t, est, arm if self.prev_arm is None else self.prev_arm)
        self.prev_arm = arm
        self.out = out
        tau = (0.0, 0.0)
        sp = self.prev_sp if self.prev_sp is not None else codec.ArmSetpoint(t, 0.0, 0.0)
        tau = self.joint.update(t, arm, self.prev_vs, sp)
        self.prev_vs, self.prev_sp = out.vehicle_state, out.arm_setpoint
        self.events.extend(self.vehicle.drain_events())
        self.log.append((t, self.vehicle.mode, self.vehicle.armed, self.ned(), out.position_target.pos,
                         (out.arm_setpoint.q1, out.arm_setpoint.q2), (float(st.q[6]), float(st.q[7]))))
        self.state = self.plant.step(out.motor_commands, np.asarray(tau, dtype=float))

    def run(self, seconds: float, until=None) -> bool:
        """Step ``seconds`` of sim time or until ``until(sim)`` is true (then True)."""
        for _ in range(round(seconds * 1e6 / STEP_US)):
            self.step()
            if until is not None and until(self):
                return True
        return False

    def command(self, cmd: int, *params: float, frame=None):
        p = list(params) + [0.0] * (7 - len(params))
        res = mav_command(self.vehicle, cmd, tuple(p), self.t_us, frame=frame)
        self.events.extend(self.vehicle.drain_events())
        return res

    def texts(self) -> list[str]:
        return [e.text for e in self.events if type(e).__name__ == "StatusText"]
