"""MAVSDK (the ``mavsdk`` 4.x package from PyPI) flies the autopilot like a PX4: discovery on the API
port, health, arm, takeoff, an offboard position setpoint, an uploaded mission run to completion, land.

Real processes (uam-sim + uam-autopilot, no arm controller needed); every await is bounded.
"""

from __future__ import annotations

import asyncio
import math

import pytest

from uam_sitl.contracts import geo

from .autopilot_support import AutopilotStack, until_async

pytestmark = [pytest.mark.integration, pytest.mark.timeout(400)]

mavsdk = pytest.importorskip("mavsdk")


async def _fly(api_port: int) -> dict:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission import MissionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.mission import MissionItem, MissionPlan
    from mavsdk.plugins.offboard import PositionNedYaw

    seen: dict = {}
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"udpin://0.0.0.0:{api_port}")
        system = await sdk.first_autopilot(timeout_s=60.0)
        assert system is not None, "MAVSDK did not discover the vehicle on the API port"
        seen["sysid"] = await system.get_system_id()
        tel, action = TelemetryAsync(system), ActionAsync(system)
        offboard, mission = OffboardAsync(system), MissionAsync(system)

        health = await until_async(tel.subscribe_health(), lambda h: h.is_global_position_ok and h.is_home_position_ok
                              and h.is_armable and h.is_local_position_ok, 90, "a healthy, armable vehicle")
        seen["health"] = health
        await action.set_takeoff_altitude(2.0)  # MAVSDK writes MIS_TAKEOFF_ALT
        seen["takeoff_alt"] = await action.get_takeoff_altitude()
        await action.arm()
        await until_async(tel.subscribe_armed(), bool, 20, "armed")
        await action.takeoff()
        await until_async(tel.subscribe_position(), lambda p: p.relative_altitude_m > 1.8, 120, "takeoff to 2 m")

        # offboard: a setpoint first, then start; fly 1 m north at 2 m up
        await offboard.set_position_ned(PositionNedYaw(1.0, 0.0, -2.0, 0.0))
        await offboard.start()
        pv = await until_async(tel.subscribe_position_velocity_ned(),
                          lambda p: abs(p.position.north_m - 1.0) < 0.15 and abs(p.position.down_m + 2.0) < 0.15,
                          120, "the offboard position setpoint")
        seen["offboard"] = (pv.position.north_m, pv.position.east_m, pv.position.down_m)
        await offboard.stop()

        # a mission in the global frame around home: two waypoints, then done
        home = geo.DEFAULT_HOME
        items = []
        for north, east in ((1.0, 1.0), (0.0, 0.0)):
            lat, lon, _ = geo.geodetic_from_ned(home, north, east, 0.0)
            items.append(MissionItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=2.0, speed_m_s=1.0,
                                     is_fly_through=False, acceptance_radius_m=0.3, yaw_deg=math.nan,
                                     loiter_time_s=0.5))
        await mission.set_return_to_launch_after_mission(False)
        await mission.upload_mission(MissionPlan(items))
        downloaded = await mission.download_mission()
        seen["downloaded"] = len(downloaded.mission_items)
        await mission.start_mission()
        await until_async(mission.subscribe_mission_progress(),
                     lambda p: p.total > 0 and p.current == p.total, 180, "the mission to finish")
        seen["finished"] = await mission.is_mission_finished()

        await action.land()
        await until_async(tel.subscribe_in_air(), lambda a: not a, 180, "landing")
        await until_async(tel.subscribe_armed(), lambda a: not a, 60, "auto-disarm")
    return seen


def test_mavsdk_discovers_arms_flies_offboard_and_a_mission(tmp_path):
    with AutopilotStack(tmp_path, speed="2") as st:
        seen = asyncio.run(asyncio.wait_for(_fly(st.ep.api_port), 380))
    assert seen["sysid"] == st.ep.sysid
    assert seen["takeoff_alt"] == pytest.approx(2.0)
    assert seen["downloaded"] == 2
    assert seen["finished"] is True
