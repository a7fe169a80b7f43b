"""The shared contracts: frames, Zenoh codec, config loading, instance endpoints."""

import math
import struct

import numpy as np
import pytest

from uam_sitl.contracts import codec, frames
from uam_sitl.contracts.config import ConfigError, load_config, from_dict
from uam_sitl.contracts.instance import endpoints
from uam_sitl.contracts.mav import PX4_MODES, mode_name, px4_custom_mode, px4_mode_parts


# --- frames -----------------------------------------------------------------------------------------
def test_ned_conversion_is_a_rotation_consistent_with_euler():
    rng = np.random.default_rng(1)
    for _ in range(50):
        phi, theta, psi = rng.uniform(-1.2, 1.2, 3)
        r_model = frames.rotation_zyx(phi, theta, psi)
        r_ned = frames.rotation_zyx(*frames.euler_ned_from_model([phi, theta, psi]))
        t = np.diag([1.0, -1.0, -1.0])
        np.testing.assert_allclose(r_ned, t @ r_model @ t, atol=1e-12)
        v = rng.normal(size=3)
        np.testing.assert_allclose(frames.vec_model_from_ned(frames.vec_ned_from_model(v)), v)
        np.testing.assert_allclose(frames.euler_model_from_ned(frames.euler_ned_from_model([phi, theta, psi])),
                                   [phi, theta, psi])
        assert frames.yaw_ned_from_model(psi) == frames.euler_ned_from_model([phi, theta, psi])[2]
    yaws = rng.uniform(-3, 3, 5)
    np.testing.assert_array_equal(frames.yaw_ned_from_model(yaws), [frames.euler_ned_from_model([0, 0, y])[2] for y in yaws])


def test_quaternion_round_trip_and_matches_rotation():
    rng = np.random.default_rng(2)
    for _ in range(50):
        e = rng.uniform([-1.5, -1.4, -3.1], [1.5, 1.4, 3.1])
        q = frames.quaternion_from_euler(*e)
        assert abs(np.linalg.norm(q) - 1) < 1e-12
        np.testing.assert_allclose(frames.euler_from_quaternion(q), e, atol=1e-9)
        w, x, y, z = q
        r_q = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ])
        np.testing.assert_allclose(r_q, frames.rotation_zyx(*e), atol=1e-12)


def test_body_rate_matrix_matches_rotation_derivative():
    phi, theta, psi = 0.3, -0.2, 1.0
    rates = np.array([0.4, -0.7, 0.2])
    h = 1e-6
    r0 = frames.rotation_zyx(phi, theta, psi)
    r1 = frames.rotation_zyx(*(np.array([phi, theta, psi]) + h * rates))
    omega_hat = r0.T @ (r1 - r0) / h  # R^T Rdot = [omega_body]x
    omega = np.array([omega_hat[2, 1], omega_hat[0, 2], omega_hat[1, 0]])
    np.testing.assert_allclose(frames.euler_rates_to_body_rates_matrix(phi, theta) @ rates, omega, atol=1e-5)


# --- codec -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("msg", [
    codec.ArmState(123, 0.1, -0.2, 0.3, -0.4, 0.01, -0.02),
    codec.ArmTorque(2**40, 0.5, -0.25),
    codec.ArmSetpoint(10_000, math.pi / 6, float("nan"), 0.1, 0.0, 0.0, 0.0),
    codec.VehicleState(77, (1, 2, 3, 0.1, 0.2, 0.3), (0, 0, 0, 0, 0, 0), (0.1, 0, 0, 0, 0, 0)),
])
def test_codec_round_trip(msg):
    back = type(msg).decode(msg.encode())
    for f in msg._fields:
        a, b = getattr(msg, f), getattr(back, f)
        if isinstance(a, float) and math.isnan(a):
            assert math.isnan(b)
        elif isinstance(a, tuple):
            assert tuple(float(x) for x in a) == b
        else:
            assert a == b


def test_codec_wire_bytes_are_the_header_and_the_little_endian_fields():
    """The step payloads' bytes (INTERFACES.md "Onboard bus"): b"UA", kind, schema version, then the
    fields; a bytearray or memoryview of them decodes as the bytes do."""
    header = b"UA" + bytes((codec.ArmTorque.KIND, codec.SCHEMA_VERSION))
    torque = codec.ArmTorque(7, 0.5, -0.25)
    assert torque.encode() == header + struct.pack("<Q2d", 7, 0.5, -0.25)
    state = codec.ArmState(123, 0.1, -0.2, 0.3, -0.4, 0.01, -0.02, 113)
    assert state.encode() == b"UA\x01\x01" + struct.pack("<Q6dQ", 123, 0.1, -0.2, 0.3, -0.4, 0.01, -0.02, 113)
    sp = codec.ArmSetpoint(10, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6)
    assert sp.encode() == b"UA\x03\x01" + struct.pack("<Q6d", 10, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6)
    vs = codec.VehicleState(77, (1, 2, 3, 0.1, 0.2, 0.3), (0, 0, 0, 0, 0, 0), (0.1, 0, 0, 0, 0, 0))
    assert vs.encode() == b"UA\x04\x01" + struct.pack("<Q18d", 77, 1, 2, 3, 0.1, 0.2, 0.3, *[0] * 6, 0.1, *[0] * 5)
    for buf in (bytearray(torque.encode()), memoryview(torque.encode())):
        assert codec.ArmTorque.decode(buf) == torque


def test_codec_rejects_garbage_wrong_kind_version_and_nonfinite():
    good = codec.ArmTorque(5, 0.1, 0.2).encode()
    with pytest.raises(codec.CodecError):
        codec.ArmTorque.decode(good[:-1])
    with pytest.raises(codec.CodecError):
        codec.ArmState.decode(good)  # another kind
    with pytest.raises(codec.CodecError, match="schema version"):
        codec.ArmTorque.decode(good[:3] + bytes([99]) + good[4:])
    with pytest.raises(codec.CodecError):
        codec.ArmTorque.decode(b"\x00" * len(good))
    nan_torque = good[:4] + struct.pack("<Q2d", 5, float("nan"), 0.0)
    with pytest.raises(codec.CodecError, match="non-finite"):
        codec.ArmTorque.decode(nan_torque)
    with pytest.raises(codec.CodecError):
        codec.ArmTorque.decode("not bytes")


# --- config ------------------------------------------------------------------------------------------
from dataclasses import dataclass, field  # noqa: E402


@dataclass(frozen=True)
class _Inner:
    gain: float = 1.0


@dataclass(frozen=True)
class _Cfg:
    step_us: int = 10_000
    name: str = "full"
    inner: _Inner = field(default_factory=_Inner)


def test_config_loads_toml_and_names_bad_keys(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('[sim]\nstep_us = 5000\n[sim.inner]\ngain = 2\n')
    cfg = load_config(p, _Cfg, "sim")
    assert cfg == _Cfg(step_us=5000, inner=_Inner(gain=2.0))
    p.write_text('[sim]\nstep_usec = 5000\n')
    with pytest.raises(ConfigError, match=r"c\.toml.*step_usec"):
        load_config(p, _Cfg, "sim")
    p.write_text('[sim]\nstep_us = "fast"\n')
    with pytest.raises(ConfigError, match="step_us"):
        load_config(p, _Cfg, "sim")
    p.write_text('[sim\n')
    with pytest.raises(ConfigError, match="c.toml"):
        load_config(p, _Cfg, "sim")
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.toml", _Cfg, "sim")
    assert load_config(None, _Cfg) == _Cfg()
    with pytest.raises(ConfigError):
        from_dict(_Cfg, {"inner": 3})


# --- instance & modes ----------------------------------------------------------------------------------
def test_instance_ports_and_keys_follow_the_contract():
    ep = endpoints(2)
    assert (ep.sysid, ep.sim_port, ep.gcs_port, ep.gcs_local_port, ep.api_port, ep.api_local_port) == (
        3, 4562, 14550, 18572, 14542, 14582)
    assert ep.key_arm_state == "uam/3/arm/state" and ep.key_alive("arm") == "uam/3/alive/arm"
    shifted = endpoints(0, port_offset=1000, zenoh_router="tcp/127.0.0.1:9000")
    assert shifted.sim_port == 5560 and shifted.zenoh_router.endswith("9000")
    with pytest.raises(ValueError):
        endpoints(-1)


def test_px4_mode_encoding():
    assert px4_custom_mode(*PX4_MODES["AUTO.MISSION"]) == (4 << 16) | (4 << 24)
    for name, parts in PX4_MODES.items():
        assert mode_name(px4_custom_mode(*parts)) == name
        assert px4_mode_parts(px4_custom_mode(*parts)) == parts
