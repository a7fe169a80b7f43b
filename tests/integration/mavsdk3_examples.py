"""A MAVSDK-Python 3.x client (gRPC, with its wheel's mavsdk_server) doing what MAVSDK's examples do:
mission with return-to-launch after it, goto_location, do_orbit, geofence upload and breach, rally
points and RTL. Run by ``test_autopilot_mavsdk_examples.py`` in a venv of its own (it cannot share
one with mavsdk 4.x):

    python mavsdk3_examples.py API_PORT HOME_LAT HOME_LON

Prints one JSON line of what it saw; exits non-zero (with a message) when a step times out.
Positions are local NED metres about the home point given; ``latlon`` uses a flat-earth step, good
to millimetres over these few metres.
"""

import asyncio
import importlib.metadata
import json
import math
import os
import socket
import sys

from mavsdk import System
from mavsdk.action import OrbitYawBehavior
from mavsdk.geofence import FenceType, GeofenceData, Point, Polygon
from mavsdk.mission import MissionItem, MissionPlan
from mavsdk.mission_raw import MissionItem as RawItem
from mavsdk.telemetry import FlightMode

EARTH_RADIUS_M = 6_378_137.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def until(agen, pred, timeout: float, what: str):
    async def first():
        async for item in agen:
            if pred(item):
                return item
    try:
        return await asyncio.wait_for(first(), timeout)
    except asyncio.TimeoutError:
        raise SystemExit(f"MAVSDK 3: timed out waiting for {what}")


async def main(api_port: int, home_lat: float, home_lon: float) -> dict:
    def latlon(n, e):
        return (home_lat + math.degrees(n / EARTH_RADIUS_M),
                home_lon + math.degrees(e / (EARTH_RADIUS_M * math.cos(math.radians(home_lat)))))

    seen = {"version": importlib.metadata.version("mavsdk")}
    drone = System(port=free_port())
    await drone.connect(system_address=f"udpin://0.0.0.0:{api_port}")
    await until(drone.core.connection_state(), lambda s: s.is_connected, 60, "the connection")
    tel, action, mission = drone.telemetry, drone.action, drone.mission
    await until(tel.health(), lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable, 90,
                "a healthy vehicle")
    home = await until(tel.home(), lambda p: math.isfinite(p.absolute_altitude_m), 30, "home")

    # mission example: two waypoints, return to launch after the mission, until landed
    items = []
    for n, e in ((1.0, 0.0), (1.0, 1.0)):
        lat, lon = latlon(n, e)
        items.append(MissionItem(lat, lon, 2.0, 1.0, True, -45.0, 0.0, MissionItem.CameraAction.NONE, math.nan,
                                 math.nan, 0.3, math.nan, math.nan, MissionItem.VehicleAction.NONE))
    await mission.set_return_to_launch_after_mission(True)
    await mission.upload_mission(MissionPlan(items))
    await action.arm()
    await mission.start_mission()
    await until(tel.in_air(), bool, 60, "in the air")
    await until(tel.flight_mode(), lambda m: m == FlightMode.RETURN_TO_LAUNCH, 120, "RTL after the mission")
    seen["rtl_seen"] = True
    await until(tel.in_air(), lambda a: not a, 120, "landed after RTL")
    pv = await until(tel.position_velocity_ned(), lambda p: True, 5, "position")
    seen["after_mission"] = (pv.position.north_m, pv.position.east_m)
    await until(tel.armed(), lambda a: not a, 60, "auto-disarm")

    # goto_location example
    await action.set_takeoff_altitude(2.0)
    await action.arm()
    await action.takeoff()
    await until(tel.position(), lambda p: p.relative_altitude_m > 1.8, 60, "takeoff")
    lat, lon = latlon(2.0, 0.0)
    await action.goto_location(lat, lon, home.absolute_altitude_m + 2.5, 0.0)
    pv = await until(tel.position_velocity_ned(),
                     lambda p: abs(p.position.north_m - 2.0) < 0.2 and abs(p.position.down_m + 2.5) < 0.2, 60,
                     "the goto point")
    seen["goto"] = (pv.position.north_m, pv.position.east_m, pv.position.down_m)

    # do_orbit example
    await action.do_orbit(1.5, 1.0, OrbitYawBehavior.HOLD_FRONT_TO_CIRCLE_CENTER, lat, lon,
                          home.absolute_altitude_m + 2.5)
    radii = []

    def on_circle(p):
        radii.append(math.hypot(p.position.north_m - 2.0, p.position.east_m))
        return len(radii) > 200

    await until(tel.position_velocity_ned(), on_circle, 60, "an orbit")
    seen["orbit_radius"] = sum(radii[-100:]) / 100

    # geofence example: an inclusion square about home the orbit lies outside of -> hold (GF_ACTION 2)
    square = [Point(*latlon(n, e)) for n, e in ((-1.0, -1.0), (-1.0, 1.0), (1.0, 1.0), (1.0, -1.0))]
    await drone.geofence.upload_geofence(GeofenceData([Polygon(square, FenceType.INCLUSION)], []))
    mode = await until(tel.flight_mode(), lambda m: m == FlightMode.HOLD, 30, "hold on the fence breach")
    seen["breach_mode"] = mode.name
    await drone.geofence.clear_geofence()
    await until(tel.position_velocity_ned(),
                lambda p: math.hypot(p.velocity.north_m_s, p.velocity.east_m_s) < 0.1, 60, "holding still")

    # rally point 3 m north; from 2.5 m north RTL lands there rather than at home
    glat, glon = latlon(2.5, 0.0)
    await action.goto_location(glat, glon, home.absolute_altitude_m + 2.5, 0.0)
    await until(tel.position_velocity_ned(),
                lambda p: abs(p.position.north_m - 2.5) < 0.2 and abs(p.position.east_m) < 0.2, 60, "2.5 m north")
    rlat, rlon = latlon(3.0, 0.0)
    await drone.mission_raw.upload_rally_points([RawItem(0, 6, 5100, 0, 1, 0.0, 0.0, 0.0, 0.0, round(rlat * 1e7),
                                                         round(rlon * 1e7), 0.0, 2)])
    await action.return_to_launch()
    await until(tel.in_air(), lambda a: not a, 120, "landed at the rally point")
    pv = await until(tel.position_velocity_ned(), lambda p: True, 5, "position")
    seen["rally_landing"] = (pv.position.north_m, pv.position.east_m)
    return seen


if __name__ == "__main__":
    port, lat0, lon0 = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
    try:
        result = asyncio.run(asyncio.wait_for(main(port, lat0, lon0), 240))
    except BaseException as exc:  # noqa: BLE001 - report and leave at once (gRPC streams would linger)
        print(f"FAILED: {exc!r}", file=sys.stderr, flush=True)
        os._exit(1)
    print(json.dumps(result), flush=True)
    os._exit(0)  # the bundled mavsdk_server and its gRPC threads are not waited for
