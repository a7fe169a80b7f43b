"""The telemetry streams on the wire: every stream message, built once per step for all links
(``Telemetry.stream_messages``) and framed per link (``UdpLink.pack`` of a ``mavframe.Packed``), gives
the bytes pymavlink's ``msg.pack`` gives for the same fields and sequence number; a signed link's
frames carry the same message, signed with the link's key."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot import telemetry as tm
from autopilot.config import AutopilotConfig
from autopilot.gcs_link import UdpLink
from autopilot.params import ParamStore
from autopilot.setpoints import PositionTarget
from autopilot.vehicle import Vehicle
from uam_sitl.contracts import codec
from uam_sitl.contracts.mav import COMP_AUTOPILOT, mavlink as M, new_mavlink
from uam_sitl.contracts.signing import SigningKey, new_signing_mavlink
from uam_sitl.plant.sensors import Odometry

KEY = SigningKey.from_passphrase("telemetry frames " * 3)
F32 = np.float32


def _snapshots(time_us: int) -> list[tm.Snapshot]:
    """A flying vehicle's snapshot (every field set, some targets not commanded) and an all-zero one
    (MAVLink 2's trailing-zero truncation)."""
    config = AutopilotConfig()
    vehicle = Vehicle(config, ParamStore())
    q = np.array([0.9, 0.1, -0.2, 0.37])
    flying = tm.Snapshot(
        time_us=time_us, status_source=lambda: vehicle.status,
        position_target=PositionTarget((1.5, -2.0, -3.0), (0.25, math.nan, 0.0), yaw=0.3),
        odometry=Odometry(time_us, np.array([1.25, -0.5, -2.0], F32), (q / np.linalg.norm(q)).astype(F32),
                          np.array([0.5, -0.25, -0.125], F32), np.array([0.1, -0.2, 0.3], F32)),
        hil_gps=M.MAVLink_hil_gps_message(time_us, 3, 473977420, 85455940, 488000, 80, 120, 150, 10, -20, 5, 9000,
                                          10),
        arm_state=codec.ArmState(time_us, 0.4, -0.3, 0.01, 0.02, 0.1, 0.2, 0),
        arm_setpoint=codec.ArmSetpoint(time_us, 0.5, math.nan), motors=(0.61, 0.6, 0.59, 0.62), home=config.home,
        link_errors=3, arm_law=1)
    z3 = np.zeros(3, F32)
    still = tm.Snapshot(
        time_us=time_us, status_source=lambda: vehicle.status, position_target=PositionTarget((0.0, 0.0, 0.0)),
        odometry=Odometry(time_us, z3, np.array([1, 0, 0, 0], F32), z3, z3), hil_gps=None, arm_state=None,
        arm_setpoint=None, motors=(0.0, 0.0, 0.0, 0.0), home=config.home)
    return [flying, still]


def _every_stream_each_step(telemetry: tm.Telemetry, link: str) -> None:
    for msgid in tm.BUILDERS:
        assert telemetry.set_message_interval(link, msgid, 10_000) == M.MAV_RESULT_ACCEPTED


@pytest.mark.parametrize("which", [0, 1])
def test_every_stream_message_is_framed_as_pymavlink_packs_it(which):
    telemetry = tm.Telemetry(7)
    _every_stream_each_step(telemetry, "gcs")
    link = UdpLink("gcs", ("127.0.0.1", 0), ("127.0.0.1", 9), 7)
    reference = new_mavlink(7, COMP_AUTOPILOT)
    types = set()
    for k in range(3):  # the link's sequence numbers go on from step to step
        t_us = (k + 1) * 10_000
        snap = _snapshots(t_us)[which]
        due = telemetry.stream_messages(t_us, lambda: snap)
        for item in due["gcs"]:
            reference.seq = link._tx.seq
            assert link.pack(item) == item.msg.pack(reference), item.msg.get_type()
            types.add(item.msg.id)
    want = set(tm.BUILDERS) if which == 0 else set(tm.BUILDERS) - {M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT}
    assert types == want  # the still one has no arm: no NAMED_VALUE_FLOAT


def test_a_message_due_on_two_links_is_built_once():
    telemetry = tm.Telemetry(1)
    _every_stream_each_step(telemetry, "gcs")
    snaps = []

    def snapshot():
        snaps.append(_snapshots(0)[0])
        return snaps[-1]

    due = telemetry.stream_messages(0, snapshot)  # at 0 every default stream is due on "api" too
    assert len(snaps) == 1
    on_api = {item.msg.id: item for item in due["api"]}
    shared = [item for item in due["gcs"] if on_api.get(item.msg.id) is item]
    assert M.MAVLINK_MSG_ID_ATTITUDE in {item.msg.id for item in shared}
    assert telemetry.counters["stream_messages"] == len(due["gcs"]) + len(due["api"])


def test_a_signed_link_signs_the_stream_messages():
    telemetry = tm.Telemetry(7)
    _every_stream_each_step(telemetry, "gcs")
    signed = UdpLink("gcs", ("127.0.0.1", 0), ("127.0.0.1", 9), 7, signing_key=KEY)
    receiver = new_signing_mavlink(255, 190, KEY)
    snap = _snapshots(10_000)[0]
    items = telemetry.stream_messages(10_000, lambda: snap)["gcs"]
    for item in items:
        frame = signed.pack(item)
        assert frame[2] & M.MAVLINK_IFLAG_SIGNED
        (got,) = receiver.parse_buffer(frame)
        assert got.get_type() == item.msg.get_type() and got.get_signed()
        assert frame[10:10 + frame[1]] == item.body  # the same payload as on an unsigned link
