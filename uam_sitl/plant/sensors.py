"""What the plant's sensors report, as pure functions of the plant state (no MAVLink, no sockets).

``odometry_from_state`` is the full-precision pose feed (MAVLink ODOMETRY, float32 fields, NED/FRD,
like a motion-capture system). The in-process reproduction passes its state through exactly this
function and the autopilot's ``estimate_from_odometry``, so SITL and in-process see the same numbers.
``arm_state_from_state`` is the joint state the plant publishes on ``uam/S/arm/state``, in both too.

The functions the plant publishes through (``odometry_from_state``, ``arm_state_from_state``,
``hil_frame_from_state``) take any state: :func:`bounded_state` first replaces non-finite values by 0 and
clamps the rest into ``STATE_LIMITS`` (far beyond any flight, inside every MAVLink field's range and
the ISA formulas' domain), so the readings are always finite and every message encodes and decodes.
A state within the limits passes unchanged (bit for bit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from uam_sitl.contracts import codec, frames, geo
from uam_sitl.plant.state import PlantState
from uam_sitl.contracts.linalg import matvec


# |value| limits of a state the sensors report (bounded_state): position north/west (m), height (m;
# ISA and alt_mm stay valid), Euler and joint angles (rad), velocities (m/s, rad/s), accelerations
# (m/s^2, rad/s^2), joint torques (N m)
POSITION_LIMIT_M = 1.0e6
HEIGHT_LIMIT_M = 1.0e4
ANGLE_LIMIT_RAD = 1.0e4
RATE_LIMIT = 1.0e3
ACCEL_LIMIT = 1.0e5
TORQUE_LIMIT_NM = 1.0e6
STATE_LIMITS = ((POSITION_LIMIT_M, POSITION_LIMIT_M, HEIGHT_LIMIT_M) + (ANGLE_LIMIT_RAD,) * 5  # q
                + (RATE_LIMIT,) * 8  # dq
                + (ACCEL_LIMIT,) * 8  # ddq
                + (TORQUE_LIMIT_NM,) * 2)  # joint_torque


def _bounded(values: list) -> tuple[list, int]:
    out, n = [], 0
    for v, lim in zip(values, STATE_LIMITS):
        if not -lim <= v <= lim:  # also NaN
            n += 1
            v = 0.0 if v != v else max(-lim, min(lim, v))
        out.append(v)
    return out, n


def bounded_state(state: PlantState) -> tuple[PlantState, int]:
    """(``state`` with q, dq, ddq and joint_torque inside ``STATE_LIMITS``, number of values changed):
    non-finite values become 0, the others are clamped. ``state`` itself when nothing is out of range."""
    values = state.q.tolist() + state.dq.tolist() + state.ddq.tolist() + state.joint_torque.tolist()
    # every |value| is at most their sum, and every limit is at least RATE_LIMIT (NaN/inf fail here)
    if sum(map(abs, values)) <= RATE_LIMIT or all(-lim <= v <= lim for v, lim in zip(values, STATE_LIMITS)):
        return state, 0
    out, n = _bounded(values)
    return state._replace(q=np.array(out[0:8]), dq=np.array(out[8:16]), ddq=np.array(out[16:24]),
                          joint_torque=np.array(out[24:26])), n


@dataclass(frozen=True)
class Odometry:
    """Ground-truth pose and twist as MAVLink ODOMETRY carries them (float32).

    position_ned: m, world NED. q_ned_frd: [w, x, y, z] body FRD -> world NED.
    velocity_ned: m/s, world NED (ODOMETRY velocity_frame = MAV_FRAME_LOCAL_NED).
    rates_frd: body angular rates (rad/s), FRD.
    """

    time_us: int
    position_ned: np.ndarray
    q_ned_frd: np.ndarray
    velocity_ned: np.ndarray
    rates_frd: np.ndarray


def arm_state_from_state(state: PlantState, torque_time_us: int = 0) -> codec.ArmState:
    """The joints at ``state.time_us``: angles (rad), rates (rad/s) and the torques applied over the
    step that ended there (N m), which answered the arm state stamped ``torque_time_us`` (us; 0: none)."""
    return arm_state_from_bounded(bounded_state(state)[0], torque_time_us)


def arm_state_from_bounded(state: PlantState, torque_time_us: int = 0) -> codec.ArmState:
    """:func:`arm_state_from_state` of a state already passed through :func:`bounded_state` (the plant
    process bounds each step's state once for all its messages)."""
    q, dq, tau = state.q, state.dq, state.joint_torque
    q, dq = q.tolist(), dq.tolist()  # Python floats: one call each, not an indexing and float() a value
    tau1, tau2 = tau.tolist()
    return codec.ArmState(state.time_us, q[6], q[7], dq[6], dq[7], tau1, tau2, int(torque_time_us))


ODOMETRY_FIELDS = 13  # packed float32 ODOMETRY: position_ned (3), q_ned_frd (4), velocity_ned (3), rates_frd (3)


@njit(cache=True)
def odometry_kernel(q, dq):
    """ODOMETRY of model-frame q, dq (8,) packed in one float32 array (``ODOMETRY_FIELDS``).

    The arithmetic of ``frames.euler_ned_from_model``, ``frames.quaternion_from_euler``,
    ``frames.euler_rates_to_body_rates_matrix`` with ``linalg.matvec`` and ``frames.vec_ned_from_model``,
    in their order (the same bits).
    """
    out = np.empty(ODOMETRY_FIELDS, dtype=np.float32)
    # position and velocity, NWU -> NED
    out[0], out[1], out[2] = q[0] * 1.0, q[1] * -1.0, q[2] * -1.0
    out[7], out[8], out[9] = dq[0] * 1.0, dq[1] * -1.0, dq[2] * -1.0
    # attitude: R_ned_frd's Euler angles [phi, -theta, -psi], as a quaternion [w, x, y, z]
    roll, pitch, yaw = q[3], -q[4], -q[5]
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    out[3] = cr * cp * cy + sr * sp * sy
    out[4] = sr * cp * cy - cr * sp * sy
    out[5] = cr * sp * cy + sr * cp * sy
    out[6] = cr * cp * sy - sr * sp * cy
    # body rates omega_flu = W [phi', theta', psi'], FLU -> FRD
    cf, sf = math.cos(q[3]), math.sin(q[3])
    ct, st = math.cos(q[4]), math.sin(q[4])
    w = np.empty((3, 3))
    w[0, 0], w[0, 1], w[0, 2] = 1.0, 0.0, -st
    w[1, 0], w[1, 1], w[1, 2] = 0.0, cf, sf * ct
    w[2, 0], w[2, 1], w[2, 2] = 0.0, -sf, cf * ct
    omega = matvec(w, dq[3:6])
    out[10], out[11], out[12] = omega[0] * 1.0, omega[1] * -1.0, omega[2] * -1.0
    return out


def odometry_from_state(state: PlantState) -> Odometry:
    """The plant's ODOMETRY at ``state.time_us`` (float32 fields, NED/FRD; one compiled call), of the
    state bounded as every published frame is (``bounded_state``)."""
    state, _ = bounded_state(state)
    packed = odometry_kernel(state.q, state.dq)
    return Odometry(state.time_us, packed[0:3], packed[3:7], packed[7:10], packed[10:13])


# =====================================================================================================
# HIL sensors: what the PX4 simulator API's HIL_SENSOR, HIL_GPS and HIL_STATE_QUATERNION carry.
#
# Pure functions of the plant state (model frame NWU/FLU in, MAVLink NED/FRD out, through ``frames``).
# Noise is optional: pass a ``SensorNoise`` and a local ``numpy.random.Generator``; with either one None
# (the default) the readings are exact. ODOMETRY and the ground truth never get noise.
# =====================================================================================================

G0 = 9.80665  # m/s^2, standard gravity used by the ISA barometric formula

# Earth magnetic field at the default home (Zurich, WMM: ~0.48 G, declination ~+3 deg, inclination
# ~63 deg), world NED, gauss. A fixed field: the plant does not model its variation with position.
EARTH_FIELD_NED_GAUSS = (0.21523, 0.00771, 0.42741)

# International Standard Atmosphere, troposphere
ISA_P0_PA = 101325.0
ISA_T0_K = 288.15
ISA_LAPSE_K_PER_M = 0.0065
ISA_R_J_PER_KG_K = 287.05287  # specific gas constant of dry air
_ISA_EXPONENT = G0 / (ISA_R_J_PER_KG_K * ISA_LAPSE_K_PER_M)


@dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of white Gaussian sensor noise (used only when a Generator is given).

    Values of the order of PX4's SITL sensor models."""

    accel_mps2: float = 0.02  # m/s^2 per axis
    gyro_radps: float = 0.002  # rad/s per axis
    mag_gauss: float = 0.002  # gauss per axis
    baro_hpa: float = 0.012  # hPa (~0.1 m)
    gps_pos_m: float = 0.3  # m, horizontal and vertical
    gps_vel_mps: float = 0.05  # m/s per axis
    # the pose feed (``noisy_odometry``, in-process only): a motion-capture system's order
    odom_pos_m: float = 0.0005  # m per axis
    odom_vel_mps: float = 0.005  # m/s per axis
    odom_att_rad: float = 0.001  # rad per body axis (a small rotation), the rates take gyro_radps


@dataclass(frozen=True)
class Imu:
    """accel_frd: specific force (m/s^2, body FRD; a level vehicle at rest reads [0, 0, -g]).
    gyro_frd: body angular rate (rad/s, FRD)."""

    time_us: int
    accel_frd: np.ndarray
    gyro_frd: np.ndarray


@dataclass(frozen=True)
class Baro:
    """pressure_hpa: static pressure (hPa, ISA); altitude_m: pressure altitude AMSL (m);
    temperature_c: ISA air temperature (deg C)."""

    time_us: int
    pressure_hpa: float
    altitude_m: float
    temperature_c: float


@dataclass(frozen=True)
class GpsFix:
    """A GPS fix in HIL_GPS units: lat/lon degE7, alt mm AMSL, velocities cm/s NED, ground speed cm/s,
    course over ground cdeg (0..35999; 65535 when not moving), eph/epv as HDOP/VDOP x 100."""

    time_us: int
    lat_e7: int
    lon_e7: int
    alt_mm: int
    vn_cms: int
    ve_cms: int
    vd_cms: int
    vel_cms: int
    cog_cdeg: int
    eph: int = 70
    epv: int = 100
    satellites: int = 12
    fix_type: int = 3  # 3D fix


@dataclass(frozen=True)
class GroundTruth:
    """HIL_STATE_QUATERNION content: attitude q_ned_frd [w, x, y, z] (body FRD -> world NED), body
    rates (rad/s, FRD), position lat/lon degE7 + alt mm AMSL, velocity cm/s NED, specific force in
    body FRD in milli-g (int)."""

    time_us: int
    q_ned_frd: np.ndarray
    rates_frd: np.ndarray
    lat_e7: int
    lon_e7: int
    alt_mm: int
    vel_ned_cms: tuple
    accel_frd_mg: tuple


def _r_ned_frd(state: PlantState) -> np.ndarray:
    """Rotation body FRD -> world NED of the state."""
    roll, pitch, yaw = frames.euler_ned_from_model(state.q[3:6])
    return frames.rotation_zyx(roll, pitch, yaw)


def _noisy(value: np.ndarray, std: float, rng) -> np.ndarray:
    return value + rng.normal(0.0, std, size=value.shape)


def _use_noise(noise, rng) -> bool:
    return noise is not None and rng is not None


ODOMETRY_NOISE_DRAWS = 12  # standard normals per noisy ODOMETRY: position, velocity, attitude, rates (3 each)


def odometry_noise_stds(noise: SensorNoise) -> np.ndarray:
    """[position m, velocity m/s, attitude rad, rates rad/s]: the stds ``noisy_odometry_kernel`` takes."""
    return np.array([noise.odom_pos_m, noise.odom_vel_mps, noise.odom_att_rad, noise.gyro_radps])


def noisy_odometry(odo: Odometry, noise: SensorNoise, rng: np.random.Generator) -> Odometry:
    """``odo`` with white Gaussian noise of ``noise``'s odom_* stds (rates: gyro_radps), drawn from
    ``rng`` (``ODOMETRY_NOISE_DRAWS`` standard normals per call, in a fixed order), still float32:
    position and velocity (NED) per axis, attitude as a small body rotation q (x) [1, dtheta / 2]
    (normalised). One compiled call (``noisy_odometry_kernel``)."""
    packed = np.concatenate((odo.position_ned, odo.q_ned_frd, odo.velocity_ned, odo.rates_frd)).astype(np.float64)
    out = noisy_odometry_kernel(packed, rng.standard_normal(ODOMETRY_NOISE_DRAWS), odometry_noise_stds(noise))
    return Odometry(odo.time_us, out[0:3], out[3:7], out[7:10], out[10:13])


@njit(cache=True)
def noisy_odometry_kernel(odo, z, stds):
    """``noisy_odometry`` of ODOMETRY packed as ``odometry_kernel`` packs it (float64 values), with
    the standard normals ``z`` (12,: position, velocity, attitude, rates) and ``stds``
    (``odometry_noise_stds``): the packed noisy ODOMETRY, float32. Each noise value is
    ``0.0 + std * z`` (``Generator.normal(0.0, std)`` of the same draws)."""
    out = np.empty(ODOMETRY_FIELDS, dtype=np.float32)
    for i in range(3):
        out[i] = odo[i] + (0.0 + stds[0] * z[i])
        out[7 + i] = odo[7 + i] + (0.0 + stds[1] * z[3 + i])
        out[10 + i] = odo[10 + i] + (0.0 + stds[3] * z[9 + i])
    a = 0.5 * (0.0 + stds[2] * z[6])
    b = 0.5 * (0.0 + stds[2] * z[7])
    c = 0.5 * (0.0 + stds[2] * z[8])
    w, x, y, zq = odo[3], odo[4], odo[5], odo[6]
    q0 = w - x * a - y * b - zq * c
    q1 = x + w * a + y * c - zq * b
    q2 = y + w * b + zq * a - x * c
    q3 = zq + w * c + x * b - y * a
    n = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    out[3], out[4], out[5], out[6] = q0 / n, q1 / n, q2 / n, q3 / n
    return out


def specific_force_frd(state: PlantState, g: float = G0) -> np.ndarray:
    """Specific force (m/s^2, body FRD): R^T (a - g_vec), what an accelerometer measures.

    ``g`` is the model's gravity (m/s^2). World acceleration from ``state.ddq`` (model NWU)."""
    a_ned = frames.vec_ned_from_model(state.ddq[0:3])
    g_ned = np.array([0.0, 0.0, g])
    return matvec(np.ascontiguousarray(_r_ned_frd(state).T), np.asarray(a_ned - g_ned, dtype=float))


def body_rates_frd(state: PlantState) -> np.ndarray:
    """Body angular rate (rad/s, FRD) from the Euler-angle rates of the state."""
    q, dq = state.q, state.dq
    omega_flu = matvec(frames.euler_rates_to_body_rates_matrix(q[3], q[4]), np.ascontiguousarray(dq[3:6]))
    return frames.vec_ned_from_model(omega_flu)


def imu_from_state(state: PlantState, *, g: float = G0, noise: SensorNoise | None = None,
                   rng: np.random.Generator | None = None) -> Imu:
    """Accelerometer + gyro reading (body FRD, m/s^2 and rad/s)."""
    acc = specific_force_frd(state, g)
    gyro = body_rates_frd(state)
    if _use_noise(noise, rng):
        acc = _noisy(acc, noise.accel_mps2, rng)
        gyro = _noisy(gyro, noise.gyro_radps, rng)
    return Imu(state.time_us, acc, gyro)


def mag_from_state(state: PlantState, *, field_ned=EARTH_FIELD_NED_GAUSS, noise: SensorNoise | None = None,
                   rng: np.random.Generator | None = None) -> np.ndarray:
    """Magnetometer reading (gauss, body FRD): the fixed earth field ``field_ned`` rotated into the body."""
    mag = matvec(np.ascontiguousarray(_r_ned_frd(state).T), np.asarray(field_ned, dtype=float))
    if _use_noise(noise, rng):
        mag = _noisy(mag, noise.mag_gauss, rng)
    return mag


def isa_pressure_hpa(altitude_m: float) -> float:
    """ISA static pressure (hPa) at ``altitude_m`` AMSL (troposphere)."""
    return ISA_P0_PA * (1.0 - ISA_LAPSE_K_PER_M * altitude_m / ISA_T0_K) ** _ISA_EXPONENT / 100.0


def isa_altitude_m(pressure_hpa: float) -> float:
    """Inverse of :func:`isa_pressure_hpa`: pressure altitude AMSL (m)."""
    return ISA_T0_K / ISA_LAPSE_K_PER_M * (1.0 - (pressure_hpa * 100.0 / ISA_P0_PA) ** (1.0 / _ISA_EXPONENT))


def baro_from_state(state: PlantState, *, home: geo.Home = geo.DEFAULT_HOME, noise: SensorNoise | None = None,
                    rng: np.random.Generator | None = None) -> Baro:
    """Barometer: ISA pressure at the vehicle's altitude AMSL (home altitude + model z up)."""
    alt = home.alt_m + float(state.q[2])
    p = isa_pressure_hpa(alt)
    if _use_noise(noise, rng):
        p = float(p + rng.normal(0.0, noise.baro_hpa))
    temp_c = ISA_T0_K - ISA_LAPSE_K_PER_M * alt - 273.15
    return Baro(state.time_us, p, isa_altitude_m(p), temp_c)


def _cms(v: float) -> int:
    """m/s -> cm/s, rounded and clamped to int16 (HIL_* velocity fields)."""
    return max(-32767, min(32767, int(round(v * 100.0))))


def gps_from_state(state: PlantState, *, home: geo.Home = geo.DEFAULT_HOME, noise: SensorNoise | None = None,
                   rng: np.random.Generator | None = None) -> GpsFix:
    """GPS fix: lat/lon/alt from ``home`` + NED position (flat earth, ``geo``), NED velocity in cm/s."""
    pos = frames.vec_ned_from_model(state.q[0:3])
    vel = frames.vec_ned_from_model(state.dq[0:3])
    if _use_noise(noise, rng):
        pos = _noisy(pos, noise.gps_pos_m, rng)
        vel = _noisy(vel, noise.gps_vel_mps, rng)
    lat, lon, alt = geo.geodetic_from_ned(home, *pos)
    ground = math.hypot(vel[0], vel[1])
    if ground > 0.05:
        cog = int(round(math.degrees(math.atan2(vel[1], vel[0])) * 100.0)) % 36000
    else:
        cog = 65535  # unknown
    return GpsFix(
        time_us=state.time_us,
        lat_e7=geo.to_e7(lat), lon_e7=geo.to_e7(lon), alt_mm=int(round(alt * 1000.0)),
        vn_cms=_cms(vel[0]), ve_cms=_cms(vel[1]), vd_cms=_cms(vel[2]),
        vel_cms=min(65534, int(round(ground * 100.0))), cog_cdeg=cog,
    )


def ground_truth_from_state(state: PlantState, *, home: geo.Home = geo.DEFAULT_HOME, g: float = G0) -> GroundTruth:
    """Exact attitude quaternion (NED/FRD), body rates, position and velocity (HIL_STATE_QUATERNION)."""
    roll, pitch, yaw = frames.euler_ned_from_model(state.q[3:6])
    pos = frames.vec_ned_from_model(state.q[0:3])
    vel = frames.vec_ned_from_model(state.dq[0:3])
    lat, lon, alt = geo.geodetic_from_ned(home, *pos)
    acc_mg = specific_force_frd(state, g) / G0 * 1000.0
    return GroundTruth(
        time_us=state.time_us,
        q_ned_frd=frames.quaternion_from_euler(roll, pitch, yaw),
        rates_frd=body_rates_frd(state),
        lat_e7=geo.to_e7(lat), lon_e7=geo.to_e7(lon), alt_mm=int(round(alt * 1000.0)),
        vel_ned_cms=(_cms(vel[0]), _cms(vel[1]), _cms(vel[2])),
        accel_frd_mg=tuple(max(-32767, min(32767, int(round(a)))) for a in acc_mg),
    )


class HilFrame(NamedTuple):
    """Everything one step's MAVLink messages carry, computed once per step (the plant's hot path).

    The same values as the single functions above (tests check it), as tuples of Python floats
    (MAVLink NED/FRD): pos_ned (m), q_ned_frd [w, x, y, z], vel_frd (m/s, body FRD: ODOMETRY's twist),
    rates_frd (rad/s, exact), accel_frd / gyro_frd (the IMU's reading, m/s^2 and rad/s, noisy if
    asked), mag_frd (gauss), baro, gps (None when not asked for), and the ground truth in
    HIL_STATE_QUATERNION's integers: lat_e7, lon_e7, alt_mm, vel_ned_cms, accel_frd_mg. A NamedTuple:
    one is built every step."""

    time_us: int
    pos_ned: tuple
    q_ned_frd: tuple
    vel_frd: tuple
    rates_frd: tuple
    accel_frd: tuple
    gyro_frd: tuple
    mag_frd: tuple
    baro: Baro
    gps: GpsFix | None
    lat_e7: int
    lon_e7: int
    alt_mm: int
    vel_ned_cms: tuple
    accel_frd_mg: tuple


def _rt_mul(r, v):
    """R^T v for a row-major 3x3 ``r`` (9-tuple) and a 3-vector ``v``."""
    return (r[0] * v[0] + r[3] * v[1] + r[6] * v[2],
            r[1] * v[0] + r[4] * v[1] + r[7] * v[2],
            r[2] * v[0] + r[5] * v[1] + r[8] * v[2])


def hil_frame_from_state(state: PlantState, *, home: geo.Home = geo.DEFAULT_HOME, g: float = G0,
                         with_gps: bool = True, field_ned=EARTH_FIELD_NED_GAUSS,
                         noise: SensorNoise | None = None, rng: np.random.Generator | None = None) -> HilFrame:
    """One step's sensor frame in plain float arithmetic (no small numpy arrays: ~10 us instead of
    ~50 us). The formulas are those of ``frames`` (rotation_zyx, quaternion_from_euler, the NWU/NED
    flip, euler_rates_to_body_rates_matrix) written out; the unit tests hold them equal. Any state:
    it is bounded first (:func:`bounded_state`)."""
    return hil_frame_from_bounded(bounded_state(state)[0], home=home, g=g, with_gps=with_gps, field_ned=field_ned,
                                  noise=noise, rng=rng)


def _mg(a: float) -> int:
    """Specific force (m/s^2) -> milli-g, rounded and clamped to int16 (HIL_STATE_QUATERNION)."""
    return max(-32767, min(32767, int(round(a * (1000.0 / G0)))))


def hil_frame_from_bounded(state: PlantState, *, home: geo.Home = geo.DEFAULT_HOME, g: float = G0,
                           with_gps: bool = True, field_ned=EARTH_FIELD_NED_GAUSS,
                           noise: SensorNoise | None = None, rng: np.random.Generator | None = None) -> HilFrame:
    """:func:`hil_frame_from_state` of a state already passed through :func:`bounded_state`."""
    x, y, z, phi, theta, psi = state.q[0:6].tolist()
    dx, dy, dz, dphi, dtheta, dpsi = state.dq[0:6].tolist()
    ax, ay, az = state.ddq[0:3].tolist()
    # NED/FRD attitude: roll = phi, pitch = -theta, yaw = -psi (frames.euler_ned_from_model)
    cr, sr = math.cos(phi), math.sin(phi)
    cp, sp = math.cos(-theta), math.sin(-theta)
    cy, sy = math.cos(-psi), math.sin(-psi)
    r = (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr,  # frames.rotation_zyx, row-major
         sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr,
         -sp, cp * sr, cp * cr)
    chr_, shr = math.cos(phi / 2), math.sin(phi / 2)
    chp, shp = math.cos(-theta / 2), math.sin(-theta / 2)
    chy, shy = math.cos(-psi / 2), math.sin(-psi / 2)
    quat = (chr_ * chp * chy + shr * shp * shy, shr * chp * chy - chr_ * shp * shy,
            chr_ * shp * chy + shr * chp * shy, chr_ * chp * shy - shr * shp * chy)
    pos = (x, -y, -z)
    vel = (dx, -dy, -dz)
    # body rates: omega_flu = W(phi, theta) [dphi, dtheta, dpsi], then FLU -> FRD
    cf, sf, ct, st = cr, sr, math.cos(theta), math.sin(theta)
    rates = (dphi - st * dpsi, -(cf * dtheta + sf * ct * dpsi), -(-sf * dtheta + cf * ct * dpsi))
    acc = _rt_mul(r, (ax, -ay, -az - g))
    mag = _rt_mul(r, field_ned)
    lat, lon, alt = geo.geodetic_from_ned(home, pos[0], pos[1], pos[2])
    acc_mg = (_mg(acc[0]), _mg(acc[1]), _mg(acc[2]))
    acc_m, gyro_m = acc, rates
    if _use_noise(noise, rng):
        acc_m = tuple(_noisy(np.array(acc), noise.accel_mps2, rng).tolist())
        gyro_m = tuple(_noisy(np.array(rates), noise.gyro_radps, rng).tolist())
        mag = tuple(_noisy(np.array(mag), noise.mag_gauss, rng).tolist())
    return HilFrame(
        time_us=state.time_us, pos_ned=pos, q_ned_frd=quat, vel_frd=_rt_mul(r, vel), rates_frd=rates,
        accel_frd=acc_m, gyro_frd=gyro_m, mag_frd=mag,
        baro=baro_from_state(state, home=home, noise=noise, rng=rng),
        gps=gps_from_state(state, home=home, noise=noise, rng=rng) if with_gps else None,
        lat_e7=geo.to_e7(lat), lon_e7=geo.to_e7(lon), alt_mm=int(round(alt * 1000.0)),
        vel_ned_cms=(_cms(vel[0]), _cms(vel[1]), _cms(vel[2])), accel_frd_mg=acc_mg,
    )
