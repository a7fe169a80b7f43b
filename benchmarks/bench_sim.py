"""Speed of the plant process ``uam-sim`` in lockstep at ``--speed max`` (MAVLink only, no Zenoh).

A real ``uam-sim`` subprocess on a free loopback port; this process plays a minimal autopilot that
answers every HIL_SENSOR at once with constant hover motor commands. Figures, after a warm-up:

- ``realtime_ratio``: sim seconds per wall second of plant + scripted autopilot;
- ``step_round_trip_us``: wall time per lockstep step (both sides);
- ``plant_cpu_us_per_step``: CPU time (user + system, from /proc) of the uam-sim process per step:
  physics, sensor frame, packing ODOMETRY/HIL_STATE_QUATERNION/HIL_SENSOR (+HIL_GPS at 10 Hz),
  socket I/O and parsing the reply. The whole stack's 20x at 10 ms steps leaves 500 us per step for
  every process together.

    python -m benchmarks.bench_sim [--steps N]
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import time

from uam_sitl.contracts.mav import new_mavlink
from uam_sitl.model.rotors import RotorConfig, command_from_thrust
from uam_sitl.plant.plant import PlantConfig
from uam_sitl.testing import free_port

WARMUP_STEPS = 500
CONNECT_TIMEOUT_S = 60.0


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` (Linux /proc)."""
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _connect(port: int, proc: subprocess.Popen) -> socket.socket:
    end = time.monotonic() + CONNECT_TIMEOUT_S
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise RuntimeError(f"uam-sim exited with {proc.returncode}")
        try:
            s = socket.create_connection(("127.0.0.1", port), timeout=5)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            return s
        except OSError:
            time.sleep(0.1)
    raise RuntimeError(f"uam-sim not listening on {port} after {CONNECT_TIMEOUT_S} s")


def run(quick: bool = False, steps: int | None = None) -> dict:
    steps = steps or (2000 if quick else 6000)
    cfg = PlantConfig()
    hover = float(command_from_thrust(RotorConfig(), cfg.uam_params.total_mass * cfg.uam_params.g / 4.0))
    controls = [hover] * 4 + [0.0] * 12
    port = free_port("tcp")
    proc = subprocess.Popen([sys.executable, "-m", "uam_sitl.sim.main", "--sim-port", str(port), "--no-zenoh",
                             "--speed", "max", "--lockstep-timeout", "5", "--log-level", "WARNING"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    sock = None
    try:
        sock = _connect(port, proc)
        sock.settimeout(10)
        mav = new_mavlink(1, 1)
        n = 0
        t0 = c0 = sim0 = sim_last = None
        while n < WARMUP_STEPS + steps:
            data = sock.recv(65536)
            if not data:
                raise RuntimeError("uam-sim closed the connection")
            for m in mav.parse_buffer(data) or []:
                if m.get_type() != "HIL_SENSOR":
                    continue
                sock.sendall(mav.hil_actuator_controls_encode(m.time_usec, controls, 0, 1).pack(mav))
                n += 1
                if n == WARMUP_STEPS:
                    t0, c0, sim0 = time.perf_counter(), _cpu_s(proc.pid), m.time_usec
                sim_last = m.time_usec
        wall = time.perf_counter() - t0
        cpu = _cpu_s(proc.pid) - c0
        measured = n - WARMUP_STEPS
        return {
            "realtime_ratio": {"value": (sim_last - sim0) / 1e6 / wall, "unit": "x", "target": ">= 20"},
            "step_round_trip_us": {"value": wall / measured * 1e6, "unit": "us"},
            "plant_cpu_us_per_step": {"value": cpu / measured * 1e6, "unit": "us", "target": "<= 150"},
            "steps": measured,
        }
    finally:
        if sock is not None:
            sock.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_sim", description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=6000, help="measured lockstep steps (after a warm-up)")
    args = p.parse_args(argv)
    res = run(steps=args.steps)
    for k, v in res.items():
        if isinstance(v, dict):
            print(f"{k:24s} {v['value']:10.1f} {v['unit']:3s} {('target ' + v['target']) if 'target' in v else ''}")
        else:
            print(f"{k:24s} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
