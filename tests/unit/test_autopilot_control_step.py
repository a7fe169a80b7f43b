"""The control step on its own, as an in-process loop would call it: estimate + joints of t_{k-1} +
reference -> motor commands, vehicle state with expected acceleration; and the state intake."""

import numpy as np

from autopilot.control_step import ControlStep, StateIntake
from autopilot.setpoints import TargetPath
from uam_sitl.contracts import codec
from uam_sitl.control.config import ControlConfig
from uam_sitl.control.estimator import Estimate, estimate_from_odometry
from uam_sitl.plant.plant import Plant, PlantConfig
from uam_sitl.plant.sensors import odometry_from_state

STEP_US = 10_000


def test_control_step_alone_flies_the_plant_to_a_hover_target():
    control = ControlStep(ControlConfig())
    intake = StateIntake()
    path = TargetPath(ControlConfig().shaping_s)
    plant = Plant(PlantConfig(step_us=STEP_US))
    state, prev_arm = plant.state, None
    path.set_position(0, (0.0, 0.0, -1.0))  # 1 m up (NED)
    for _ in range(500):
        t = state.time_us
        arm = codec.ArmState(t, float(state.q[6]), float(state.q[7]), float(state.dq[6]), float(state.dq[7]),
                             0.0, 0.0)
        intake.take(t, estimate_from_odometry(odometry_from_state(state)), prev_arm or arm)
        prev_arm = arm
        motors, vs = control.step(t, intake.estimate, intake.joints, path.flight_reference(t), idle=False)
        assert motors.shape == (4,) and np.all((0.0 <= motors) & (motors <= 1.0))
        assert vs.time_us == t and np.all(np.isfinite(vs.accel))
        state = plant.step(motors, np.zeros(2))
    assert abs(state.q[2] - 1.0) < 0.05 and abs(state.q[0]) < 0.05  # model frame z up
    assert vs.pose == tuple(intake.estimate.pose.tolist())
    assert control.counters["controller_nonfinite"] == 0
    att = control.last_output.attitude_target  # the controller's output of the last step, for recording
    assert att.shape == (3,) and np.all(np.abs(att[0:2]) < 0.05)


def test_idle_step_cuts_the_motors_and_reports_no_acceleration():
    control = ControlStep(ControlConfig())
    est = Estimate(0, np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0]), np.zeros(6))
    ref = TargetPath(0.0).flight_reference(0)
    motors, vs = control.step(0, est, np.zeros(4), ref, idle=True)
    assert np.all(motors == 0.0) and vs.accel == (0.0,) * 6 and vs.pose[2] == 1.0
    assert control.last_output is None  # no controller output on an idle step
    motors, vs = control.step(0, None, np.zeros(4), ref, idle=True)
    assert vs.pose == (0.0,) * 6  # no estimate yet


def test_intake_keeps_the_last_finite_estimate_and_joints():
    intake = StateIntake()
    assert np.all(intake.pos_ned == 0.0) and intake.yaw_ned == 0.0  # before the first estimate
    good = Estimate(10_000, np.array([1.0, 2.0, 3.0, 0.0, 0.0, 0.5]), np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0]))
    intake.take(10_000, good, codec.ArmState(0, 0.1, 0.2, 0.0, 0.0, 0.0, 0.0))
    assert intake.ok and np.allclose(intake.pos_ned, (1.0, -2.0, -3.0)) and np.allclose(intake.vel_ned, (0.1, 0, 0))
    assert intake.yaw_ned == -0.5
    bad = Estimate(20_000, np.full(6, np.nan), np.zeros(6))
    intake.take(20_000, bad, codec.ArmState(0, np.nan, 0.0, 0.0, 0.0, 0.0, 0.0))
    assert not intake.ok and intake.estimate is good and intake.time_us == 20_000
    assert np.allclose(intake.joints, (0.1, 0.2, 0.0, 0.0))
    assert intake.counters == {"steps": 2, "bad_estimates": 1, "bad_arm_states": 1}
    assert np.allclose(intake.pos_ned, (1.0, -2.0, -3.0))  # the NED view is still the last finite one's
    intake.take(30_000, Estimate(30_000, np.array([4.0, 0.0, 1.0, 0.0, 0.0, 0.0]), np.zeros(6)), None)
    assert intake.ok and np.allclose(intake.pos_ned, (4.0, 0.0, -1.0)) and intake.yaw_ned == 0.0


class _UpdateOnly:
    """A flight controller seen without its compiled tick: ``ControlStep`` then calls ``update``."""

    def __init__(self, controller):
        self._c = controller

    def reset(self):
        self._c.reset()

    def update(self, *args):
        return self._c.update(*args)


def test_compiled_step_gives_the_bits_of_the_update_path():
    from autopilot.control_step import default_controller_factory

    fused = ControlStep(ControlConfig())
    plain = ControlStep(ControlConfig(), lambda cfg: _UpdateOnly(default_controller_factory(cfg)))
    assert fused.controller.compiled
    path = TargetPath(ControlConfig().shaping_s)
    path.set_position(0, (0.5, -0.3, -1.0), 0.4)
    plant = Plant(PlantConfig(step_us=STEP_US))
    state = plant.state
    for _ in range(300):
        t = state.time_us
        est = estimate_from_odometry(odometry_from_state(state))
        joints = np.array([state.q[6], state.q[7], state.dq[6], state.dq[7]])
        ref = path.flight_reference(t)
        m1, vs1 = fused.step(t, est, joints, ref, idle=False)
        m2, vs2 = plain.step(t, est, joints, ref, idle=False)
        assert m1.tobytes() == m2.tobytes() and vs1 == vs2
        assert fused.last_output.attitude_target.tobytes() == plain.last_output.attitude_target.tobytes()
        state = plant.step(m1, np.zeros(2))
    assert state.q[2] > 0.5  # it flew


def test_intake_ned_floats_are_the_frames_arrays_bits():
    from uam_sitl.contracts import frames

    intake = StateIntake()
    est = Estimate(0, np.array([1.5, -0.0, 2.25, 0.1, -0.2, 0.3]), np.array([-0.0, 0.7, -1.1, 0.0, 0.0, 0.0]))
    intake.take(0, est, None)
    pos, vel, yaw = intake.ned_floats
    assert np.array(pos).tobytes() == frames.vec_ned_from_model(est.pose[0:3]).tobytes()
    assert np.array(vel).tobytes() == frames.vec_ned_from_model(est.rates[0:3]).tobytes()
    assert yaw == float(frames.euler_ned_from_model(est.pose[3:6])[2])
    assert intake.pos_ned.tobytes() == frames.vec_ned_from_model(est.pose[0:3]).tobytes()
