"""The whole system: scaling with the number of vehicles, the Zenoh round trip, memory per process.

- ``instances``: for N = 1, 2, 4 vehicles started the way ``uam-sitl up`` starts them (``Stack``) at
  ``--speed max``, the wall time per simulated second of the vehicles' clocks (sim time read from their
  telemetry, ``SYSTEM_TIME.time_boot_ms``/ATTITUDE), and the real-time ratio. Lockstep runs from the first
  actuator message on, armed or not, so the figure is the stack's cost per step for N vehicles.
- ``zenoh_rtt``: a Zenoh router and a real ``uam-arm`` process; this process plays the plant, publishes
  ``uam/S/arm/state`` stamped t_k and times the ``uam/S/arm/torque`` stamped t_k that answers it.
- ``peak_rss_mb``: VmHWM of every process of the 1-vehicle stack (target <= 200 MB each).

Wall time is measured here, only here (benchmarks carry the timing targets; the tests do not).
"""

from __future__ import annotations

import contextlib
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from benchmarks.common import free_port, peak_rss_mb, percentile

INSTANCES = (1, 2, 4)
STEP_US = 10_000
ZENOH_ROUNDS = 2000
ZENOH_ROUNDS_QUICK = 500


# --- Zenoh state -> torque round trip through a running arm controller ------------------------------

@contextlib.contextmanager
def _process(argv: list[str], log_path: Path):
    """A child process with its output in ``log_path``; SIGTERM then SIGKILL on the way out."""
    fh = open(log_path, "wb")
    proc = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
        fh.close()


def _wait_for_line(path: Path, text: str, proc, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if text in path.read_text(errors="replace"):
            return
        if proc.poll() is not None:
            raise RuntimeError(f"{proc.args[:3]} exited with {proc.returncode}: {path.read_text()[-800:]}")
        time.sleep(0.05)
    raise TimeoutError(f"{path.name}: no {text!r} within {timeout_s} s")


def zenoh_round_trip(rounds: int = ZENOH_ROUNDS, *, instance: int = 0, secure: bool = False, tls: bool = False) -> dict:
    """Median / p99 of the arm state -> torque round trip (microseconds) through a real ``uam-arm``;
    ``secure``: every session with its role's credentials under the access rules, as ``uam-sitl up``
    runs them (``tls``: and mutual TLS), this process as the plant."""
    from uam_sitl.contracts.bus import open_session
    from uam_sitl.contracts.codec import ArmState, ArmTorque
    from uam_sitl.contracts.instance import endpoints
    from uam_sitl.orchestration.router import READY_LINE

    router = f"{'tls' if tls else 'tcp'}/127.0.0.1:{free_port()}"
    ep = endpoints(instance, zenoh_router=router)
    with tempfile.TemporaryDirectory(prefix="uam-bench-") as tmp:
        tmp = Path(tmp)
        files = {}
        if secure or tls:
            from uam_sitl.orchestration import zenoh_security

            files = zenoh_security.write(zenoh_security.generate(instance + 1, tls=tls), tmp / "zenoh")
        def security(name: str) -> list:
            return ["--zenoh-config", str(files[name])] if files else []
        with _process([sys.executable, "-m", "uam_sitl.orchestration.router", "--listen", router, *security("router")],
                      tmp / "router.log") as rp:
            _wait_for_line(tmp / "router.log", READY_LINE, rp, 20)
            with _process([sys.executable, "-m", "arm_controller.main", "--instance", str(instance),
                           "--zenoh", router, "--log-level", "WARNING", *security(f"arm-{instance + 1}")],
                          tmp / "arm.log") as ap:
                session = open_session(router, config_file=str(files[f"sim-{instance + 1}"]) if files else None)
                try:
                    return _measure_rtt(session, ep, rounds, ap, ArmState, ArmTorque)
                except (RuntimeError, TimeoutError) as exc:
                    raise RuntimeError(f"{exc}; log tail: {(tmp / 'arm.log').read_text()[-1500:]}") from None
                finally:
                    session.close()


def _measure_rtt(session, ep, rounds, arm_proc, ArmState, ArmTorque) -> dict:
    got: dict[int, float] = {}
    cond = threading.Condition()

    def on_torque(sample):
        try:
            t = ArmTorque.decode(bytes(sample.payload)).time_us
        except ValueError:
            return
        now = time.perf_counter()
        with cond:
            got.setdefault(t, now)
            cond.notify_all()

    alive = threading.Event()
    session.liveliness().declare_subscriber(ep.key_alive("arm"), lambda s: alive.set(), history=True)
    session.declare_subscriber(ep.key_arm_torque, on_torque)
    pub = session.declare_publisher(ep.key_arm_state)
    deadline = time.monotonic() + 30
    probe = ArmState(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).encode()
    while not (alive.is_set() and pub.matching_status.matching):
        if arm_proc.poll() is not None:
            raise RuntimeError(f"uam-arm exited with {arm_proc.returncode}")
        if time.monotonic() > deadline:
            raise TimeoutError("the arm controller did not come up within 30 s")
        if pub.matching_status.matching:
            pub.put(probe)  # it declares its token once our states reach it (t = 0: not timed)
        time.sleep(0.02)
    rtts, lost = [], 0
    warmup = 50
    for k in range(1, rounds + warmup + 1):
        t_us = k * STEP_US
        t0 = time.perf_counter()
        pub.put(ArmState(t_us, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).encode())
        with cond:
            ok = cond.wait_for(lambda: t_us in got, timeout=1.0)
        if not ok:
            lost += 1
            continue
        if k > warmup:
            rtts.append((got[t_us] - t0) * 1e6)
    rtts.sort()
    return {"zenoh_rtt_median_us": {"value": percentile(rtts, 50), "unit": "us"},
            "zenoh_rtt_p99_us": {"value": percentile(rtts, 99), "unit": "us"},
            "zenoh_rtt_lost": {"value": lost, "unit": "msgs"}}


# --- N vehicles: wall time per simulated second ------------------------------------------------------

def _sim_time_s(link, timeout_s: float = 5.0) -> float:
    """The vehicle's clock now (s): the newest time_boot_ms after draining what is queued on ``link``."""
    newest = None
    drain_until = time.monotonic() + 0.5
    while time.monotonic() < drain_until:
        msg = link.recv_match(blocking=False)
        if msg is None:
            break
        if getattr(msg, "time_boot_ms", 0):
            newest = msg.time_boot_ms
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = link.recv_match(type=["SYSTEM_TIME", "ATTITUDE", "LOCAL_POSITION_NED"], blocking=True, timeout=0.5)
        if msg is not None and getattr(msg, "time_boot_ms", 0):
            return max(msg.time_boot_ms, newest or 0) / 1000.0
    if newest is not None:
        return newest / 1000.0
    raise TimeoutError("no telemetry with time_boot_ms")


def stack_scaling(n: int, window_s: float) -> dict:
    """Wall seconds per simulated second with ``n`` vehicles at --speed max (median over vehicles)."""
    from uam_sitl.testing import open_mavlink, running_stack

    with tempfile.TemporaryDirectory(prefix="uam-bench-") as tmp:
        with running_stack(instances=n, speed="max", run_dir=tmp, log_level="WARNING") as stack:
            links = [open_mavlink(stack, i) for i in range(n)]
            try:
                t0 = [_sim_time_s(l) for l in links]
                w0 = time.perf_counter()
                time.sleep(window_s)
                t1 = [_sim_time_s(l) for l in links]
                wall = time.perf_counter() - w0
                rss = {c.name: peak_rss_mb(c.pid) for c in stack.children.values()} if n == 1 else {}
            finally:
                for l in links:
                    l.close()
    sim = sorted(b - a for a, b in zip(t0, t1))
    per_vehicle = sim[len(sim) // 2]
    out = {f"wall_per_sim_s_{n}": {"value": wall / per_vehicle if per_vehicle > 0 else None, "unit": "s/s"},
           f"realtime_ratio_{n}": {"value": per_vehicle / wall, "unit": "x"}}
    if rss:
        out["peak_rss_mb"] = {k: {"value": v, "unit": "MB", "target": "<= 200"} for k, v in rss.items()
                              if v is not None}
        vals = [v for v in rss.values() if v is not None]
        out["peak_rss_mb_max"] = {"value": max(vals) if vals else None, "unit": "MB"}
    return out


def run(quick: bool = False, instances=INSTANCES) -> dict:
    out: dict = {}
    out.update(zenoh_round_trip(ZENOH_ROUNDS_QUICK if quick else ZENOH_ROUNDS))
    window = 3.0 if quick else 6.0
    for n in instances:
        out.update(stack_scaling(n, window))
    base = out.get("wall_per_sim_s_1", {}).get("value")
    for n in instances[1:]:
        v = out.get(f"wall_per_sim_s_{n}", {}).get("value")
        if base and v:
            out[f"growth_{n}_vs_1"] = {"value": v / base, "unit": "x"}
    return out


if __name__ == "__main__":
    import json

    print(json.dumps(run(quick="--quick" in sys.argv), indent=2, default=str))
