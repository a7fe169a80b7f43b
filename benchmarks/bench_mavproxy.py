"""MAVProxy against the stack as a user starts it (issue 16): how soon the parameter list is there.

* ``params_after_connect_s``: wall time from MAVProxy's "Detected vehicle 1:1" to its "Received N
  parameters" line, MAVProxy (default modules, so MAVLink FTP first) started afresh ``starts`` times
  against one running stack (``uam-sitl up``'s processes, ``--speed 1``, free ports). MAVProxy
  polls for parameters at 1 Hz from its start, so the figure is the rest of that second plus the
  transfer. Target: < 1 s.
* ``params_via_ftp``: the fraction of those starts whose list came over MAVLink FTP
  (``@PARAM/param.pck``, MAVProxy prints "(ftp)"); the rest came as PARAM_VALUEs.
* ``ftp_param_file_ms``: the transfer alone, as MAVProxy makes it (OpenFileRO, BurstReadFile until
  the short last packet, TerminateSession), by a raw UDP client on the autopilot's API port; median
  of ``transfers``.

    python -m benchmarks.bench_mavproxy [--quick]
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from uam_sitl.testing import stop_process_group

MAVPROXY = Path(sys.executable).parent / "mavproxy.py"
CONNECT_TIMEOUT_S = 60.0
PARAMS_TIMEOUT_S = 30.0


def _lines_with_times(proc: subprocess.Popen, out: list) -> None:
    for line in proc.stdout:
        out.append((time.monotonic(), line.rstrip("\n")))


def _first(lines: list, text: str, timeout_s: float, proc: subprocess.Popen) -> tuple[float, str]:
    """The first (time, line) of ``lines`` containing ``text``; RuntimeError after ``timeout_s``."""
    end = time.monotonic() + timeout_s
    seen = 0
    while True:
        for t, line in lines[seen:]:
            if text in line:
                return t, line
        seen = len(lines)
        if time.monotonic() > end or proc.poll() is not None:
            tail = "\n".join(line for _, line in lines[-20:])
            raise RuntimeError(f"MAVProxy printed no {text!r} within {timeout_s} s; last lines:\n{tail}")
        time.sleep(0.01)


def one_start(gcs_port: int, workdir: Path, n_params: int) -> tuple[float, bool]:
    """Start MAVProxy on the GCS port: (seconds from connect to the parameter list, whether via FTP)."""
    workdir.mkdir(parents=True, exist_ok=True)
    proc = subprocess.Popen(
        [str(MAVPROXY), "--master", f"udpin:127.0.0.1:{gcs_port}", "--daemon", "--non-interactive",
         "--state-basedir", str(workdir)],
        cwd=workdir, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        bufsize=1, start_new_session=True)
    lines: list = []
    threading.Thread(target=_lines_with_times, args=(proc, lines), daemon=True).start()
    try:
        t_connect, _ = _first(lines, "Detected vehicle 1:1", CONNECT_TIMEOUT_S, proc)
        t_params, line = _first(lines, f"Received {n_params} parameters", PARAMS_TIMEOUT_S, proc)
        return t_params - t_connect, line.endswith("(ftp)")
    finally:
        stop_process_group(proc)


def ftp_transfer_ms(api_port: int, transfers: int) -> list[float]:
    """Wall ms of ``transfers`` downloads of ``@PARAM/param.pck`` over UDP from ``api_port``."""
    import socket
    import struct

    from autopilot import ftp
    from uam_sitl.contracts.mav import mavlink

    enc = mavlink.MAVLink(None, srcSystem=255, srcComponent=230)
    dec = mavlink.MAVLink(None)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(2.0)
    path = b"@PARAM/param.pck?withdefaults=1"

    def send(seq: int, opcode: int, session: int, size: int = 0, data: bytes = b"") -> None:
        payload = (ftp.HEADER.pack(seq, session, opcode, size or len(data), 0, 0, 0, 0) + data).ljust(251, b"\0")
        sock.sendto(mavlink.MAVLink_file_transfer_protocol_message(0, 1, 1, list(payload)).pack(enc),
                    ("127.0.0.1", api_port))

    def answers():
        while True:
            for m in dec.parse_buffer(sock.recv(65535)) or []:
                if m.get_type() == "FILE_TRANSFER_PROTOCOL":
                    yield bytes(m.payload)

    out = []
    try:
        for i in range(transfers):
            session = i % 256
            t0 = time.perf_counter()
            send(0, ftp.OP_OPEN_FILE_RO, session, data=path)
            got = answers()
            opened = next(got)
            if ftp.HEADER.unpack_from(opened)[2] != ftp.OP_ACK:
                raise RuntimeError(f"OpenFileRO of {path!r} NAKed")
            size = struct.unpack_from("<I", opened, ftp.HEADER.size)[0]
            send(1, ftp.OP_BURST_READ_FILE, session, size=ftp.MAX_DATA)
            received = 0
            while received < size:
                head = ftp.HEADER.unpack_from(next(got))
                if head[2] != ftp.OP_ACK:
                    raise RuntimeError(f"burst read NAKed at {received} of {size} bytes")
                received += head[3]
            send(2, ftp.OP_TERMINATE_SESSION, session)
            next(got)
            out.append((time.perf_counter() - t0) * 1e3)
    finally:
        sock.close()
    return out


def run(quick: bool = False) -> dict:
    from autopilot.params import ParamStore
    from uam_sitl.testing import running_stack

    if not MAVPROXY.exists():
        raise RuntimeError(f"{MAVPROXY} is missing (MAVProxy is in the [test] extra)")
    starts = 3 if quick else 8
    n_params = ParamStore().count
    times, via_ftp = [], []
    tmp = Path(tempfile.mkdtemp(prefix="bench_mavproxy_"))
    with running_stack(speed="1", run_dir=str(tmp / "run")) as stack:
        gcs_port = stack.endpoints(0).gcs_port
        for i in range(starts):
            dt, ftp = one_start(gcs_port, tmp / f"mavproxy{i}", n_params)
            times.append(dt)
            via_ftp.append(ftp)
        transfers = ftp_transfer_ms(stack.endpoints(0).api_local_port, 20 if quick else 100)
    return {
        "params_after_connect_s": {"value": statistics.median(times), "unit": "s", "target": "< 1"},
        "params_after_connect_max_s": {"value": max(times), "unit": "s"},
        "params_via_ftp": {"value": sum(via_ftp) / len(via_ftp), "unit": "fraction"},
        "ftp_param_file_ms": {"value": statistics.median(transfers), "unit": "ms"},
        "note": (f"{starts} MAVProxy starts against one stack (--speed 1): "
                 + " ".join(f"{t:.2f}" for t in times) + f" s; host load {os.getloadavg()[0]:.1f}"),
    }


def main() -> None:
    import argparse
    import json

    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_mavproxy", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    args = p.parse_args()
    print(json.dumps(run(quick=args.quick), indent=1))


if __name__ == "__main__":
    main()
