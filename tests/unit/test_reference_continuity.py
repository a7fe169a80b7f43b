"""The references the flight logic hands the controllers have no velocity steps, the allocation keeps
its priorities with the per-step rotor bounds of the lag-compensated cascade, and the sequence of
MAVSDK's examples (reposition, orbit, a fence hold, reposition, RTL to a rally point) flies clean with
every law, in process.

A velocity step in the reference, or an allocation that gave up thrust or roll/pitch for yaw, used to
send the vehicle into seconds of +-34 deg tilt oscillation, or into the ground, after an orbit."""

import math

import numpy as np
import pytest

from autopilot.setpoints import VELOCITY_SLEW_MPS2, TargetPath
from uam_sitl.contracts import frames, geo
from uam_sitl.contracts.mav import mavlink as M
from uam_sitl.control.allocation import Allocator, allocate_thrusts
from uam_sitl.control.config import ControlConfig
from uam_sitl.model.rotors import RotorConfig

from .autopilot_sim import STEP_US, Sim
from .test_autopilot_px4_commands import HOME, NAN, RALLY, RALLY_POINT, item, latlon, reposition, square_fence

DT = STEP_US * 1e-6


def ref_velocity_ned(path: TargetPath, t_us: int) -> np.ndarray:
    """The velocity of the FlightReference ``path`` hands out at ``t_us`` (NED m/s; advances it)."""
    return frames.vec_ned_from_model(path.flight_reference(t_us).vel)


# --- the setpoint path ------------------------------------------------------------------------------

def test_a_velocity_target_starts_from_the_shaped_reference_velocity_and_slews():
    path = TargetPath(2.0)
    path.set_position(0, (4.0, 0.0, 0.0))
    t = 1_000_000  # mid-transition: the shaped reference moves north
    shaped = path.reference_velocity_ned(t)
    assert shaped[0] > 1.0
    path.set_velocity(t, (0.0, 1.0, 0.0))  # east
    last = ref_velocity_ned(path, t)
    assert np.allclose(last, shaped)  # no step on the switch
    for k in range(1, 400):
        ref = path.flight_reference(t + k * STEP_US)
        v, acc = frames.vec_ned_from_model(ref.vel), frames.vec_ned_from_model(ref.acc)
        assert np.linalg.norm(v - last) <= VELOCITY_SLEW_MPS2 * DT + 1e-12
        assert np.allclose(acc, (v - last) / DT)  # the acceleration feed-forward is the slew's
        last = v
    assert np.allclose(last, (0.0, 1.0, 0.0))


def test_stop_at_hands_a_cruise_to_the_shaper_without_a_step_and_without_overshoot():
    path = TargetPath(2.0)
    path.set_velocity(0, (1.0, 0.0, 0.0))
    t = 0
    for _ in range(200):  # up to cruise speed (1 m/s)
        t += STEP_US
        ref_velocity_ned(path, t)
    moving = path.reference_velocity_ned(t)
    pos, _ = path.target_ned()
    stop = pos + moving * 0.5 * path.shaping_s  # the shaper's stopping distance from 1 m/s
    path.stop_at(t, stop)
    assert not path.velocity_mode
    last = path.reference_velocity_ned(t)
    assert np.allclose(last, moving)
    north = []
    for k in range(1, 260):
        v = path.reference_velocity_ned(t + k * STEP_US)
        assert np.linalg.norm(v - last) < 0.02  # ~1.5 m/s^2 peak: 0.015 m/s per step
        last = v
        north.append(path.reference_ned(t + k * STEP_US)[0])
    assert max(north) <= stop[0] + 1e-9 and north[-1] == pytest.approx(stop[0]) and path.at_rest(t + 259 * STEP_US)


# --- the allocation's priorities with per-rotor (per-step) bounds --------------------------------------

@pytest.fixture(scope="module")
def alloc():
    return Allocator.from_rotors(RotorConfig())


def test_a_large_yaw_demand_never_costs_thrust_with_per_rotor_bounds(alloc):
    """Rotors 1, 2 at 616 rad/s, 3, 4 stopped (a yaw step half done): the most thrust they reach in one
    step is 2 x 4.5 + 2 x 1.29 N, with a yaw moment; yaw fractions on a grid found 5.2 N only."""
    lo, hi = np.array([0.99, 0.99, 0.0, 0.0]), np.array([4.5, 4.5, 1.29, 1.29])
    f, sat = allocate_thrusts(alloc.B, [17.0, 0.0, 0.0, -5.0], hi, lo)
    assert np.all(f >= lo - 1e-12) and np.all(f <= hi + 1e-12)
    wrench = alloc.A @ f
    assert wrench[0] == pytest.approx(2 * 4.5 + 2 * 1.29, abs=1e-9) and sat[0]
    assert wrench[1:3] == pytest.approx([0.0, 0.0], abs=1e-9) and not sat[1] and not sat[2]
    assert wrench[3] < 0.0 and sat[3]  # the demanded direction, cut


def test_roll_keeps_priority_when_the_rotor_bounds_force_a_yaw_moment(alloc):
    """Rotors 1, 2 slow, 3, 4 fast (a yaw moment spun them apart): no thrust fits every rotor without a
    yaw moment. Roll/pitch still come first (they used to be dropped to 0 here), then thrust, with the
    yaw moment the rotors force."""
    lo, hi = np.array([0.0, 0.0, 5.0, 5.0]), np.array([1.3, 1.3, 8.47, 8.47])
    f, sat = allocate_thrusts(alloc.B, [17.0, 0.3, 0.0, 0.0], hi, lo)
    assert np.all(f >= lo - 1e-9) and np.all(f <= hi + 1e-9)
    wrench = alloc.A @ f
    assert wrench[1:3] == pytest.approx([0.3, 0.0], abs=1e-6) and not sat[1] and not sat[2]
    assert wrench[0] == pytest.approx(17.0, abs=1e-6) and not sat[0]
    assert wrench[3] > 0.0 and sat[3]
    # roll/pitch beyond reach: scaled together, still the most the bounds allow
    f, sat = allocate_thrusts(alloc.B, [17.0, 3.0, 1.5, 0.0], hi, lo)
    wrench = alloc.A @ f
    assert sat[1] and sat[2] and wrench[2] / wrench[1] == pytest.approx(0.5, rel=1e-6)
    assert wrench[1] > 0.3 and np.all(f >= lo - 1e-9) and np.all(f <= hi + 1e-9)


# --- flights (in process) ---------------------------------------------------------------------------

def _tracked(sim):
    """Step hook recording the largest tilt (deg) while airborne."""
    worst = {"tilt": 0.0}
    step = sim.step

    def tracked():
        step()
        q = sim.state.q
        if not sim.state.on_ground:
            worst["tilt"] = max(worst["tilt"], math.degrees(math.hypot(q[3], q[4])))

    sim.step = tracked
    return worst


@pytest.mark.parametrize("law", ["ismc", "smc", "pid"])
def test_the_mavsdk_examples_sequence_flies_clean_with_each_law(law):
    """goto 2 m north (the orbit starts before it arrives, as MAVSDK's example does), orbit r = 1.5 m,
    an inclusion fence it is outside of (hold), goto 2.5 m north, RTL to the closer rally point."""
    sim = Sim(control=ControlConfig(controller=law), joints="real")
    v = sim.vehicle
    assert v.params.set("GF_ACTION", 2)[0]
    worst = _tracked(sim)
    sim.run(0.2)
    assert sim.command(400, 1.0).result == 0 and sim.command(22, 0, 0, 0, NAN, 0, 0, HOME.alt_m + 2.0).result == 0
    assert sim.run(30.0, until=lambda s: -s.ned()[2] > 1.8)
    assert reposition(sim, 2.0, 0.0, 2.5, yaw=0.0).result == 0
    assert sim.run(60.0, until=lambda s: abs(s.ned()[0] - 2.0) < 0.2 and abs(s.ned()[2] + 2.5) < 0.2)
    lat, lon = latlon(2.0, 0.0)
    assert sim.command(34, 1.5, 1.0, 0.0, NAN, geo.to_e7(lat), geo.to_e7(lon), HOME.alt_m + 2.5,
                       frame=M.MAV_FRAME_GLOBAL_INT).result == 0
    sim.run(5.0)
    radii = []
    for _ in range(100):
        sim.run(0.05)
        radii.append(math.hypot(sim.ned()[0] - 2.0, sim.ned()[1]))
    assert np.mean(radii) == pytest.approx(1.5, abs=0.05) and max(radii) < 1.6
    assert v.fence.replace(square_fence(half=1.0)) == M.MAV_MISSION_ACCEPTED
    assert sim.run(5.0, until=lambda s: s.vehicle.mode == "AUTO.LOITER")
    sim.run(0.5)
    v.fence.clear()
    assert sim.run(30.0, until=lambda s: math.hypot(*s.vehicle.intake.vel_ned[:2]) < 0.1)
    assert reposition(sim, 2.5, 0.0, 2.5, yaw=0.0).result == 0
    assert sim.run(30.0, until=lambda s: abs(s.ned()[0] - 2.5) < 0.2 and abs(s.ned()[1]) < 0.2)
    assert v.rally.replace([item(0, RALLY_POINT, n=3.0, e=0.0, mtype=RALLY)]) == M.MAV_MISSION_ACCEPTED
    assert sim.command(20).result == 0
    assert sim.run(40.0, until=lambda s: s.vehicle.landed_state == M.MAV_LANDED_STATE_ON_GROUND)
    assert math.hypot(sim.ned()[0] - 3.0, sim.ned()[1]) < 0.1
    assert worst["tilt"] < 15.0
    assert sim.plant.counters["touchdowns"] <= 2 and sim.plant.counters["crashes"] == 0


@pytest.mark.parametrize("law", ["ismc", "smc", "pid"])
def test_a_raw_yaw_step_of_180_deg_keeps_the_altitude(law):
    """Raw steps (no shaping): the yaw loop asks for far more yaw moment than the rotors have; the
    allocation gives it what is left after roll/pitch and thrust (it used to drop the thrust: a fall)."""
    sim = Sim(control=ControlConfig(controller=law, shaping_s=0.0), joints="real")
    v = sim.vehicle
    sim.run(0.2)
    assert sim.command(400, 1.0).result == 0 and sim.command(22, 0, 0, 0, NAN, 0, 0, HOME.alt_m + 2.5).result == 0
    assert sim.run(30.0, until=lambda s: -s.ned()[2] > 2.3)
    sim.run(4.0)
    assert reposition(sim, 0.0, 0.0, 2.5, yaw=180.0).result == 0
    worst = 0.0
    for _ in range(600):
        sim.step()
        worst = max(worst, float(np.linalg.norm(sim.ned() - np.array([0.0, 0.0, -2.5]))))
    assert worst < 0.05
    assert abs(abs(v.intake.yaw_ned) - math.pi) < 0.05
