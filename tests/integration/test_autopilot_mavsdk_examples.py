"""What MAVSDK's own examples do, flown against real processes with both MAVSDK generations: a
mission with return-to-launch after it, goto_location, do_orbit, a geofence upload and its breach
(GF_ACTION hold), rally points and an RTL that lands at the closer rally point.

``mavsdk`` 4.x runs in this interpreter; ``mavsdk`` 3.x (gRPC, with the mavsdk_server binary of its
wheel) cannot share a venv with it, so its test makes its own venv once under the cache dir
(``$XDG_CACHE_HOME/uam-sitl/mavsdk3-venv``), installs ``mavsdk<4`` there and runs
``mavsdk3_examples.py`` beside this file in it as a bounded subprocess. Every await is bounded.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from uam_sitl.contracts import geo

from uam_sitl.testing import running_stack

from .autopilot_support import until_async

pytestmark = [pytest.mark.integration, pytest.mark.timeout(400)]

HOME = geo.DEFAULT_HOME
SPEED = "4"  # sim time factor: MAVSDK's own timeouts are wall time


def latlon(n: float, e: float) -> tuple[float, float]:
    lat, lon, _ = geo.geodetic_from_ned(HOME, n, e, 0.0)
    return lat, lon


async def _examples_v4(api_port: int) -> dict:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.geofence import GeofenceAsync
    from mavsdk.asyncio.plugins.mission import MissionAsync
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.action import OrbitYawBehavior
    from mavsdk.plugins.geofence import FenceType, GeofenceData, Point, Polygon
    from mavsdk.plugins.mission import MissionItem, MissionPlan
    from mavsdk.plugins.mission_raw import MissionItem as RawItem
    from mavsdk.plugins.telemetry import FlightMode

    seen: dict = {}
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"udpin://0.0.0.0:{api_port}")
        system = await sdk.first_autopilot(timeout_s=60.0)
        assert system is not None
        tel, action, mission = TelemetryAsync(system), ActionAsync(system), MissionAsync(system)
        fence, raw = GeofenceAsync(system), MissionRawAsync(system)
        await until_async(tel.subscribe_health(), lambda h: h.is_global_position_ok and h.is_home_position_ok
                     and h.is_armable, 90, "a healthy vehicle")
        home = await until_async(tel.subscribe_home(), lambda p: math.isfinite(p.absolute_altitude_m), 30, "home")

        # mission.py: waypoints, return to launch after the mission, wait until landed
        items = []
        for n, e in ((1.0, 0.0), (1.0, 1.0)):
            lat, lon = latlon(n, e)
            items.append(MissionItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=2.0, speed_m_s=1.0,
                                     is_fly_through=True, acceptance_radius_m=0.3, yaw_deg=math.nan,
                                     gimbal_pitch_deg=-45.0, gimbal_yaw_deg=0.0, loiter_time_s=math.nan))
        await mission.set_return_to_launch_after_mission(True)
        await mission.upload_mission(MissionPlan(items))
        await action.arm()
        await mission.start_mission()
        await until_async(tel.subscribe_in_air(), bool, 60, "in the air")
        await until_async(mission.subscribe_mission_progress(), lambda p: p.total > 0 and p.current == p.total, 120,
                     "the mission to finish")
        seen["rtl_mode"] = await until_async(tel.subscribe_flight_mode(), lambda m: m == FlightMode.RETURN_TO_LAUNCH,
                                        30, "RTL after the mission")
        await until_async(tel.subscribe_in_air(), lambda a: not a, 120, "landed after RTL")
        pv = await until_async(tel.subscribe_position_velocity_ned(), lambda p: True, 5, "position")
        seen["after_mission"] = (pv.position.north_m, pv.position.east_m)
        await until_async(tel.subscribe_armed(), lambda a: not a, 60, "auto-disarm")

        # goto_location.py: take off, go 2 m north
        await action.set_takeoff_altitude(2.0)
        await action.arm()
        await action.takeoff()
        await until_async(tel.subscribe_position(), lambda p: p.relative_altitude_m > 1.8, 60, "takeoff")
        lat, lon = latlon(2.0, 0.0)
        await action.goto_location(lat, lon, home.absolute_altitude_m + 2.5, 0.0)
        pv = await until_async(tel.subscribe_position_velocity_ned(),
                          lambda p: abs(p.position.north_m - 2.0) < 0.2 and abs(p.position.down_m + 2.5) < 0.2, 60,
                          "the goto point")
        seen["goto"] = (pv.position.north_m, pv.position.east_m, pv.position.down_m)
        seen["goto_mode"] = await until_async(tel.subscribe_flight_mode(), lambda m: True, 5, "mode")

        # do_orbit.py: circle the point it is at
        await action.do_orbit(1.5, 1.0, OrbitYawBehavior.HOLD_FRONT_TO_CIRCLE_CENTER, lat, lon,
                              home.absolute_altitude_m + 2.5)
        radii = []

        def on_circle(p):
            radii.append(math.hypot(p.position.north_m - 2.0, p.position.east_m))
            return len(radii) > 200

        await until_async(tel.subscribe_position_velocity_ned(), on_circle, 60, "an orbit")
        seen["orbit_radius"] = sum(radii[-100:]) / 100

        # geofence.py: an inclusion square around home the orbit is outside of -> GF_ACTION 2: hold
        square = [Point(*latlon(n, e)) for n, e in ((-1.0, -1.0), (-1.0, 1.0), (1.0, 1.0), (1.0, -1.0))]
        await fence.upload_geofence(GeofenceData(polygons=[Polygon(square, FenceType.INCLUSION)], circles=[]))
        seen["breach_mode"] = await until_async(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 30,
                                           "hold on the fence breach")
        await fence.clear_geofence()
        await until_async(tel.subscribe_position_velocity_ned(),
                     lambda p: math.hypot(p.velocity.north_m_s, p.velocity.east_m_s) < 0.1, 60, "holding still")

        # rally points: from 2.5 m north, RTL lands at the closer one (3 m north), not at home
        glat, glon = latlon(2.5, 0.0)
        await action.goto_location(glat, glon, home.absolute_altitude_m + 2.5, 0.0)
        await until_async(tel.subscribe_position_velocity_ned(),
                     lambda p: abs(p.position.north_m - 2.5) < 0.2 and abs(p.position.east_m) < 0.2, 60, "2.5 m north")
        rlat, rlon = latlon(3.0, 0.0)
        await raw.upload_rally_points([RawItem(0, 6, 5100, 0, 1, 0.0, 0.0, 0.0, 0.0, geo.to_e7(rlat),
                                               geo.to_e7(rlon), 0.0, 2)])
        await action.return_to_launch()
        await until_async(tel.subscribe_in_air(), lambda a: not a, 120, "landed at the rally point")
        pv = await until_async(tel.subscribe_position_velocity_ned(), lambda p: True, 5, "position")
        seen["rally_landing"] = (pv.position.north_m, pv.position.east_m)
    return seen


def assert_landed_at_the_rally_point(north_east) -> None:
    """Landed on the rally point (3 m north), not at home (1 cm off in process with every law)."""
    assert math.hypot(north_east[0] - 3.0, north_east[1]) < 0.3
    assert math.hypot(*north_east) > 2.2


def test_mavsdk4_examples_mission_rtl_goto_orbit_geofence_rally(tmp_path):
    pytest.importorskip("mavsdk")
    with running_stack(speed=SPEED, run_dir=str(tmp_path)) as st:
        seen = asyncio.run(asyncio.wait_for(_examples_v4(st.endpoints(0).api_port), 360))
    assert math.hypot(*seen["after_mission"]) < 0.3  # returned and landed at home
    assert seen["goto"][0] == pytest.approx(2.0, abs=0.2)
    assert seen["orbit_radius"] == pytest.approx(1.5, abs=0.15)
    assert_landed_at_the_rally_point(seen["rally_landing"])


# --- MAVSDK 3.x in its own venv -----------------------------------------------------------------------

MAVSDK3_SCRIPT = Path(__file__).with_name("mavsdk3_examples.py")


def _mavsdk3_python() -> Path:
    """The interpreter of a venv with ``mavsdk<4`` (made and filled once under the cache dir)."""
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    venv = cache / "uam-sitl" / "mavsdk3-venv"
    py = venv / "bin" / "python"
    probe = [str(py), "-c", "import mavsdk, importlib.metadata as m; assert m.version('mavsdk').startswith('3.')"]
    if py.exists() and subprocess.run(probe, capture_output=True, timeout=60).returncode == 0:
        return py
    subprocess.run([sys.executable, "-m", "venv", "--clear", str(venv)], check=True, timeout=120)
    res = subprocess.run([str(py), "-m", "pip", "install", "-q", "mavsdk<4"], capture_output=True, text=True,
                         timeout=300)
    if res.returncode != 0:
        pytest.fail(f"could not install mavsdk<4 into {venv}: {res.stderr[-2000:]}")
    return py


def test_mavsdk3_examples_in_their_own_venv(tmp_path):
    py = _mavsdk3_python()
    with running_stack(speed=SPEED, run_dir=str(tmp_path / "run")) as st:
        lat, lon, _ = geo.geodetic_from_ned(HOME, 0.0, 0.0, 0.0)
        res = subprocess.run([str(py), str(MAVSDK3_SCRIPT), str(st.endpoints(0).api_port), repr(lat), repr(lon)],
                             capture_output=True, text=True, timeout=300, cwd=tmp_path)
        logs = {name: child.log_path.read_text(errors="replace")[-3000:] for name, child in st.children.items()}
        assert res.returncode == 0, f"MAVSDK 3 client failed:\n{res.stdout[-2000:]}\n{res.stderr[-2000:]}\n{logs}"
    seen = json.loads(res.stdout.strip().splitlines()[-1])
    assert seen["version"].startswith("3.")
    assert seen["rtl_seen"] and math.hypot(*seen["after_mission"]) < 0.3
    assert seen["goto"][0] == pytest.approx(2.0, abs=0.2)
    assert seen["orbit_radius"] == pytest.approx(1.5, abs=0.15)
    assert seen["breach_mode"] == "HOLD"
    assert_landed_at_the_rally_point(seen["rally_landing"])
