"""HIL sensor functions (uam_sitl.plant.sensors) and the geodesy (uam_sitl.contracts.geo): frames, units, noise."""

import math

import numpy as np
import pytest

from uam_sitl.contracts import frames, geo
from uam_sitl.plant import sensors
from uam_sitl.plant.state import PlantState

G = 9.81


def make_state(q=None, dq=None, ddq=None, time_us=0):
    z3 = np.zeros(4)
    return PlantState(
        time_us=time_us,
        q=np.zeros(8) if q is None else np.asarray(q, dtype=float),
        dq=np.zeros(8) if dq is None else np.asarray(dq, dtype=float),
        ddq=np.zeros(8) if ddq is None else np.asarray(ddq, dtype=float),
        rotor_speed=z3, rotor_thrust=z3, joint_torque=np.zeros(2), disturbance=np.zeros(8), on_ground=True,
    )


def test_level_at_rest_reads_specific_force_up():
    imu = sensors.imu_from_state(make_state(time_us=1234), g=G)
    np.testing.assert_allclose(imu.accel_frd, [0.0, 0.0, -G], atol=1e-12)
    np.testing.assert_allclose(imu.gyro_frd, 0.0, atol=1e-12)
    assert imu.time_us == 1234


def test_free_fall_reads_zero_specific_force():
    st = make_state(ddq=[0, 0, -G, 0, 0, 0, 0, 0], q=[0, 0, 5, 0.3, -0.2, 1.0, 0, 0])
    np.testing.assert_allclose(sensors.specific_force_frd(st, G), 0.0, atol=1e-12)


def test_rolled_vehicle_sees_gravity_on_body_y():
    # model roll +phi (FLU about x) is NED roll +phi: right wing down, gravity shows on +y FRD... as
    # specific force -g*[0, -sin, cos] in FRD: f = R^T(-g_ned).
    phi = 0.4
    imu = sensors.imu_from_state(make_state(q=[0, 0, 0, phi, 0, 0, 0, 0]), g=G)
    np.testing.assert_allclose(imu.accel_frd, [0.0, -G * math.sin(phi), -G * math.cos(phi)], atol=1e-12)


def test_pitch_up_model_is_nose_up_in_frd():
    # model theta > 0 about FLU y (left) is nose DOWN; NED pitch = -theta. Nose down: f_x = -g sin(pitch_ned)
    theta = 0.3
    acc = sensors.specific_force_frd(make_state(q=[0, 0, 0, 0, theta, 0, 0, 0]), G)
    pitch_ned = -theta
    np.testing.assert_allclose(acc, [G * math.sin(pitch_ned), 0.0, -G * math.cos(pitch_ned)], atol=1e-12)


def test_gyro_yaw_rate_sign_flips_to_frd():
    # model psi_dot > 0 is counter-clockwise seen from above (NWU); FRD yaw rate is then negative
    g = sensors.body_rates_frd(make_state(dq=[0, 0, 0, 0, 0, 0.5, 0, 0]))
    np.testing.assert_allclose(g, [0, 0, -0.5], atol=1e-12)


def test_mag_rotates_with_yaw():
    field = sensors.EARTH_FIELD_NED_GAUSS
    level = sensors.mag_from_state(make_state())
    np.testing.assert_allclose(level, field, atol=1e-12)
    # NED yaw +90 deg (nose east): north component of the field appears on body -y (left)
    st = make_state(q=[0, 0, 0, 0, 0, -math.pi / 2, 0, 0])  # model psi = -yaw_ned
    mag = sensors.mag_from_state(st)
    np.testing.assert_allclose(mag, [field[1], -field[0], field[2]], atol=1e-12)
    assert np.linalg.norm(mag) == pytest.approx(np.linalg.norm(field))


def test_baro_isa_sea_level_and_home():
    assert sensors.isa_pressure_hpa(0.0) == pytest.approx(1013.25)
    home = geo.Home(alt_m=0.0)
    b0 = sensors.baro_from_state(make_state(), home=home)
    assert b0.pressure_hpa == pytest.approx(1013.25)
    assert b0.temperature_c == pytest.approx(15.0)
    # at the default home 488 m: ISA gives about 955.98 hPa (tables: 954.61 at 500 m); 1 m up lowers it by about 0.114 hPa
    b = sensors.baro_from_state(make_state())
    assert b.pressure_hpa == pytest.approx(955.98, abs=0.02)
    up = sensors.baro_from_state(make_state(q=[0, 0, 1.0, 0, 0, 0, 0, 0]))
    assert b.pressure_hpa - up.pressure_hpa == pytest.approx(0.113, abs=0.005)
    assert up.altitude_m == pytest.approx(489.0, abs=1e-6)


def test_gps_position_velocity_units():
    # model: x north 10 m, y west 20 m (east -20), z up 3 m; velocity north 1 m/s, west 2 m/s, up 0.5 m/s
    st = make_state(q=[10, 20, 3, 0, 0, 0, 0, 0], dq=[1, 2, 0.5, 0, 0, 0, 0, 0])
    fix = sensors.gps_from_state(st)
    n, e, d = geo.ned_from_geodetic(geo.DEFAULT_HOME, fix.lat_e7 * 1e-7, fix.lon_e7 * 1e-7, fix.alt_mm / 1000)
    assert n == pytest.approx(10.0, abs=0.02)  # degE7 ~ 1.1 cm
    assert e == pytest.approx(-20.0, abs=0.02)
    assert d == pytest.approx(-3.0, abs=1e-3)
    assert (fix.vn_cms, fix.ve_cms, fix.vd_cms) == (100, -200, -50)
    assert fix.vel_cms == round(math.hypot(1, 2) * 100)
    assert fix.cog_cdeg == round((math.degrees(math.atan2(-2, 1)) % 360) * 100)
    assert fix.fix_type == 3


def test_ground_truth_quaternion_matches_frames():
    q = [0, 0, 1, 0.1, 0.2, 0.3, 0, 0]
    gt = sensors.ground_truth_from_state(make_state(q=q), g=G)
    expected = frames.quaternion_from_euler(*frames.euler_ned_from_model(q[3:6]))
    np.testing.assert_allclose(gt.q_ned_frd, expected, atol=1e-12)
    assert gt.alt_mm == 489000
    # the quaternion agrees with the float32 odometry feed
    odo = sensors.odometry_from_state(make_state(q=q))
    np.testing.assert_allclose(gt.q_ned_frd, odo.q_ned_frd, atol=1e-6)


def test_noise_is_seeded_local_and_off_by_default():
    st = make_state()
    exact = sensors.imu_from_state(st)
    assert np.array_equal(exact.accel_frd, sensors.imu_from_state(st, noise=sensors.SensorNoise()).accel_frd)
    a = sensors.imu_from_state(st, noise=sensors.SensorNoise(), rng=np.random.default_rng(7))
    b = sensors.imu_from_state(st, noise=sensors.SensorNoise(), rng=np.random.default_rng(7))
    c = sensors.imu_from_state(st, noise=sensors.SensorNoise(), rng=np.random.default_rng(8))
    assert np.array_equal(a.accel_frd, b.accel_frd)
    assert not np.array_equal(a.accel_frd, c.accel_frd)
    assert not np.array_equal(a.accel_frd, exact.accel_frd)
    assert np.all(np.abs(a.accel_frd - exact.accel_frd) < 0.2)  # 10 sigma


@pytest.mark.parametrize("ned", [(0.0, 0.0, 0.0), (123.4, -56.7, -8.9), (-1500.0, 2500.0, 30.0)])
def test_geo_round_trip(ned):
    lat, lon, alt = geo.geodetic_from_ned(geo.DEFAULT_HOME, *ned)
    back = geo.ned_from_geodetic(geo.DEFAULT_HOME, lat, lon, alt)
    np.testing.assert_allclose(back, ned, atol=1e-8)


def test_geo_scale_one_degree_latitude():
    lat, _, _ = geo.geodetic_from_ned(geo.DEFAULT_HOME, 111194.93, 0.0, 0.0)
    assert lat - geo.DEFAULT_HOME.lat_deg == pytest.approx(1.0, abs=1e-6)
    assert geo.to_e7(47.397742) == 473977420
    assert geo.from_e7(473977420) == pytest.approx(47.397742)


def test_geo_home_validates():
    with pytest.raises(ValueError, match="latitude"):
        geo.Home(lat_deg=95.0)
    with pytest.raises(ValueError, match="longitude"):
        geo.Home(lon_deg=float("nan"))


@pytest.mark.parametrize("seed", range(5))
def test_hil_frame_equals_the_single_functions(seed):
    rng = np.random.default_rng(seed)
    q = np.concatenate([rng.uniform(-5, 5, 3), rng.uniform(-1.2, 1.2, 3), rng.uniform(-1, 1, 2)])
    st = make_state(q=q, dq=rng.uniform(-2, 2, 8), ddq=rng.uniform(-3, 3, 8), time_us=777)
    f = sensors.hil_frame_from_state(st, g=G, with_gps=True)
    imu = sensors.imu_from_state(st, g=G)
    gt = sensors.ground_truth_from_state(st, g=G)
    odo = sensors.odometry_from_state(st)
    np.testing.assert_allclose(f.accel_frd, imu.accel_frd, atol=1e-12)
    np.testing.assert_allclose(f.gyro_frd, imu.gyro_frd, atol=1e-12)
    np.testing.assert_allclose(f.rates_frd, gt.rates_frd, atol=1e-12)
    np.testing.assert_allclose(f.q_ned_frd, gt.q_ned_frd, atol=1e-12)
    np.testing.assert_allclose(f.mag_frd, sensors.mag_from_state(st), atol=1e-12)
    np.testing.assert_allclose(np.float32(f.pos_ned), odo.position_ned, atol=0)
    r = frames.rotation_zyx(*frames.euler_ned_from_model(q[3:6]))
    np.testing.assert_allclose(r @ np.array(f.vel_frd), frames.vec_ned_from_model(st.dq[0:3]), atol=1e-12)
    assert (f.lat_e7, f.lon_e7, f.alt_mm, f.vel_ned_cms, f.accel_frd_mg) == \
        (gt.lat_e7, gt.lon_e7, gt.alt_mm, gt.vel_ned_cms, gt.accel_frd_mg)
    assert f.gps == sensors.gps_from_state(st)
    assert f.baro == sensors.baro_from_state(st)
    assert sensors.hil_frame_from_state(st, with_gps=False).gps is None


def test_hil_frame_noise_is_seeded():
    st = make_state()
    a = sensors.hil_frame_from_state(st, noise=sensors.SensorNoise(), rng=np.random.default_rng(3))
    b = sensors.hil_frame_from_state(st, noise=sensors.SensorNoise(), rng=np.random.default_rng(3))
    exact = sensors.hil_frame_from_state(st)
    assert a.accel_frd == b.accel_frd and a.gps == b.gps
    assert a.accel_frd != exact.accel_frd and a.mag_frd != exact.mag_frd
    assert a.q_ned_frd == exact.q_ned_frd  # ground truth never gets noise
