"""Speed of the autopilot's MAVLink face (issue 4, "Speed").

* ``command_rtt_*``: COMMAND_LONG -> COMMAND_ACK round trip over loopback UDP against a real
  ``uam-autopilot`` process flying nothing but stepping a real ``uam-sim --speed 1`` (so the loop is as
  busy as in a flight): a raw UDP client sends ``MAV_CMD_NAV_TAKEOFF`` while disarmed (answered by the
  vehicle logic: DENIED) every 20 ms and times each ACK. Targets: median <= 1 ms, p99 <= 5 ms.
* ``control_step_median_us``: one control step in-process (``vehicle_step_median_us``: the part spent
  in ``Vehicle.step``, flight logic + controller), from the plant's bytes (ODOMETRY,
  HIL_STATE_QUATERNION, HIL_GPS, HIL_SENSOR) being read by the autopilot to its HIL_ACTUATOR_CONTROLS
  handed to the TCP socket: MAVLink decode, estimate, ``Vehicle.step`` with the real flight controller
  (armed, taking off), actuator encode + send. The plant is integrated in between, untimed.
  Target: median <= 200 us.

    python -m benchmarks.bench_autopilot [--quick]
"""

from __future__ import annotations

import math
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.common import percentile

BIN = Path(sys.executable).parent


def _spawn_stack(tmp: Path):
    from uam_sitl.testing import free_port_offset

    offset, _zport = free_port_offset(1)
    cfg = tmp / "autopilot.toml"
    cfg.write_text("[autopilot]\nrequire_arm_controller = false\n")
    common = ["--port-offset", str(offset), "--no-zenoh"]
    logs = [open(tmp / "sim.log", "wb"), open(tmp / "autopilot.log", "wb")]
    procs = [subprocess.Popen([str(BIN / "uam-sim"), *common, "--speed", "1"], stdout=logs[0], stderr=subprocess.STDOUT),
             subprocess.Popen([str(BIN / "uam-autopilot"), *common, "--config", str(cfg), "--state-dir",
                               str(tmp / "state")], stdout=logs[1], stderr=subprocess.STDOUT)]
    return offset, procs, logs


def _stop(procs, logs) -> None:
    for p in procs[::-1]:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)
    for f in logs:
        f.close()


def _is_ack(data: bytes) -> bool:
    # MAVLink 2 frame of COMMAND_ACK (77): cheap header check before a full parse
    return len(data) > 10 and data[0] == 0xFD and data[7] == 77 and data[8] == 0 and data[9] == 0


def command_rtt(n: int = 300, period_s: float = 0.02, startup_timeout_s: float = 90.0) -> dict:
    """Round trips (ms) of ``n`` COMMAND_LONGs against a real autopilot + plant at --speed 1."""
    from uam_sitl.contracts.mav import mavlink
    from uam_sitl.contracts.instance import endpoints

    tmp = Path(tempfile.mkdtemp(prefix="bench_autopilot_"))
    offset, procs, logs = _spawn_stack(tmp)
    ep = endpoints(0, port_offset=offset)
    enc = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    dec = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.5)
    dest = ("127.0.0.1", ep.api_local_port)
    cmd = mavlink.MAV_CMD_NAV_TAKEOFF
    nan = math.nan
    rtts: list[float] = []
    lost = 0
    try:
        # wait until the autopilot answers and the plant is stepping (HEARTBEAT + SYS_STATUS)
        end = time.monotonic() + startup_timeout_s
        ready = False
        while time.monotonic() < end and not ready:
            sock.sendto(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(enc), dest)
            try:
                data, _ = sock.recvfrom(65535)
            except OSError:
                continue
            for m in dec.parse_buffer(data) or []:
                if m.get_type() == "SYS_STATUS" and m.onboard_control_sensors_health:
                    ready = True
        if not ready:
            raise RuntimeError(f"autopilot not ready within {startup_timeout_s} s (logs in {tmp})")
        for i in range(n + 10):
            frame = mavlink.MAVLink_command_long_message(1, 1, cmd, 0, nan, nan, nan, nan, nan, nan, nan).pack(enc)
            t0 = time.perf_counter()
            sock.sendto(frame, dest)
            got = False
            while not got:
                try:
                    data = sock.recv(65535)
                except OSError:
                    break
                if _is_ack(data):
                    got = True
            t1 = time.perf_counter()
            if i >= 10:  # the first ones warm the caches
                if got:
                    rtts.append((t1 - t0) * 1e3)
                else:
                    lost += 1
            time.sleep(period_s)
    finally:
        sock.close()
        _stop(procs, logs)
    return {"median_ms": statistics.median(rtts) if rtts else None, "p99_ms": percentile(rtts, 99),
            "n": len(rtts), "lost": lost}


def control_step(n: int = 1000, warmup: int = 150) -> dict:
    """Per-step latency (us) of the autopilot in-process, state bytes in -> actuator bytes out."""
    from autopilot.command_handler import decode_command
    from autopilot.config import AutopilotConfig
    from autopilot.main import Autopilot
    from autopilot.params import ParamStore
    from uam_sitl.contracts.instance import endpoints
    from uam_sitl.contracts.mav import COMP_SIM, mavlink, new_mavlink
    from uam_sitl.plant.plant import Plant, PlantConfig
    from uam_sitl.sim.sim_link import SensorSetup, encode_step

    config = AutopilotConfig(require_arm_controller=False)
    ap = Autopilot(endpoints(0), config, ParamStore(), zenoh=False)  # GCS links never opened: no UDP
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    ap.plant.port = server.getsockname()[1]
    assert ap.plant.poll_connect(time.monotonic()), "in-process plant link did not connect"
    plant_sock, _ = server.accept()
    plant_sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    ap.housekeeping(time.monotonic())  # plant link news -> vehicle
    plant = Plant(PlantConfig())
    setup = SensorSetup(home=config.home)
    pmav = new_mavlink(1, COMP_SIM)
    rx = new_mavlink(1, COMP_SIM)
    lat_us: list[float] = []
    vehicle_us: list[float] = []  # the flight logic + controller alone, for the breakdown
    real_step = ap.vehicle.step

    def timed_step(*a, **kw):
        t = time.perf_counter_ns()
        out = real_step(*a, **kw)
        vehicle_us.append((time.perf_counter_ns() - t) / 1e3)
        return out

    ap.vehicle.step = timed_step
    motors = (0.0, 0.0, 0.0, 0.0)
    try:
        for k in range(warmup + n):
            if k == warmup // 2:
                r1 = ap.vehicle.request(decode_command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0)),
                                        ap.time_us)
                r2 = ap.vehicle.request(decode_command(mavlink.MAV_CMD_NAV_TAKEOFF, (math.nan,) * 7), ap.time_us)
                if r1.result != mavlink.MAV_RESULT_ACCEPTED or r2.result != mavlink.MAV_RESULT_ACCEPTED:
                    raise RuntimeError(f"benchmark vehicle did not arm/take off: {r1} {r2}")
            plant_sock.sendall(encode_step(pmav, plant.state, setup, with_gps=(k % 20 == 0)))
            t0 = time.perf_counter_ns()
            steps = []
            while not steps:  # the bytes are in the socket already; read until the step is complete
                steps = ap.plant.read()
            for st in steps:
                ap.on_step(st, time.monotonic())
            t1 = ap.plant.last_tx_perf_ns
            if k >= warmup:
                lat_us.append((t1 - t0) / 1e3)
            data = b""
            msgs = []
            while not msgs:
                data = plant_sock.recv(4096)
                msgs = [m for m in (rx.parse_buffer(data) or []) if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
            motors = tuple(msgs[-1].controls[:4])
            plant.step(motors, (0.0, 0.0))
        z = float(plant.state.q[2])
    finally:
        plant_sock.close()
        server.close()
        ap.close()
    return {"median_us": statistics.median(lat_us), "p99_us": percentile(lat_us, 99), "n": len(lat_us),
            "vehicle_step_median_us": statistics.median(vehicle_us[warmup:]), "final_height_m": z}


def run(quick: bool = False) -> dict:
    step = control_step(n=300 if quick else 1000)
    rtt = command_rtt(n=100 if quick else 300)
    return {
        "command_rtt_median_ms": {"value": rtt["median_ms"], "unit": "ms", "target": "<= 1"},
        "command_rtt_p99_ms": {"value": rtt["p99_ms"], "unit": "ms", "target": "<= 5"},
        "control_step_median_us": {"value": step["median_us"], "unit": "us", "target": "<= 200"},
        "control_step_p99_us": {"value": step["p99_us"], "unit": "us"},
        "vehicle_step_median_us": {"value": step["vehicle_step_median_us"], "unit": "us"},
        "note": (f"{rtt['n']} round trips ({rtt['lost']} unanswered) vs uam-autopilot + uam-sim --speed 1; "
                 f"{step['n']} in-process steps while taking off (height {step['final_height_m']:.2f} m "
                 f"at the end); host load {os.getloadavg()[0]:.1f}"),
    }


def main() -> None:
    import argparse
    import json

    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_autopilot", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    args = p.parse_args()
    print(json.dumps(run(quick=args.quick), indent=1))


if __name__ == "__main__":
    main()
