"""``uam-gcs paper``: fly the paper's Section 4 through MAVLink and write the results.

    uam-gcs paper [--case 1|2|3|both|all] [--controller ismc|smc|pid|PLUGIN|all] [--spawn] [--speed 1|F|max]
                  [--out DIR] [--instance I] [address options] [--config FILE] [--view] [--record FILE.rrd]

Cases (``uam_sitl.scenario.cases``): 1 no disturbance, 2 the paper's disturbance, 3 persistent (a
100 g payload and a constant bias; not in the paper); ``both`` = 1 and 2, ``all`` (default) = 1, 2, 3.
Without ``--spawn`` it flies the vehicle of a stack that is already running; the disturbance is the
plant's option, and the arm controller's law its own, so start that stack to match the flight:
``uam-sitl up --controller ismc --case K`` (or the equivalent plant flags), then
``uam-gcs paper --case K --controller ismc``. With ``--spawn`` it starts a fresh stack per
(case, controller) on free ports (``--speed max`` by default), its plant with the case's options,
and stops it afterwards, also on failure; the stacks come from the
:class:`ground_station.stacks.StackStarter` the ``uam-gcs`` command hands in
(``uam_sitl.orchestration.gcs``: the launcher).

Outputs under ``--out`` (default ``runs/<timestamp>/``): ``case<C>_<ctrl>.tlog`` (MAVLink log, both
directions), ``case<C>_<ctrl>.csv`` (the recorded series, see ``ground_station.recorder.COLUMNS``),
``indices.json`` (the paper's table layout), ``fig_*.png``, ``run.json`` (wall times, counters,
peak memory of the spawned processes) and, with --spawn, each stack's process logs in
``stack-case<C>-<ctrl>/``. ``--view`` streams every flight to a Rerun viewer, ``--record FILE.rrd``
writes the same to a file (``ground_station.view``; entities named ``case<C>_<ctrl>``; the extra
``view``). Exit code 0 when every flight succeeded, 1 otherwise, 2 on bad options.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import logging
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Callable

from uam_sitl.control import registry
from uam_sitl.contracts.config import ConfigError, default_run_dir, load_config
from uam_sitl.contracts.instance import add_endpoint_arguments, endpoints_from_args
from uam_sitl.contracts.logutil import flush_logs, setup_logging
from uam_sitl.contracts.signing import KeyFileError, read_key_file
from uam_sitl.contracts.speed import parse_speed
from uam_sitl.plant.uncertainty import plant_flags
from uam_sitl.scenario import cases

from .config import GcsConfig
from .priority import Spawner, lower_thread_priority
from .stacks import StackRequest, StackStarter

log = logging.getLogger("gcs")

CASES = {"1": (1,), "2": (2,), "3": (3,), "both": (1, 2), "all": tuple(cases.CASES)}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="uam-gcs", description="Ground station of uam-sitl")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("paper", help="fly the paper's Section 4 scenario and write indices, tlogs, plots",
                       description="\n\n".join(__doc__.split("\n\n")[2:4]),
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--case", choices=tuple(CASES), default="all",
                   help="1 no disturbance, 2 disturbance, 3 persistent, both (1, 2), all (1, 2, 3; default)")
    p.add_argument("--controller", choices=registry.controller_names() + ("all",), default="all",
                   help="a law of the registry (plug-ins: uam-sitl controllers) or all of them (default)")
    p.add_argument("--spawn", action="store_true", help="start a fresh stack per flight")
    p.add_argument("--speed", default=None, help="with --spawn: sim speed 1, a factor F or max (default max)")
    p.add_argument("--out", default=None, help="output folder (default runs/<timestamp>/)")
    p.add_argument("--listen", default=None,
                   help="address the GCS UDP port is bound to (default 127.0.0.1 with --spawn, else 0.0.0.0)")
    p.add_argument("--config", default=None, help="TOML file ([gcs] section; also given to spawned stacks)")
    p.add_argument("--mavlink-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing key file (uam-sitl keygen): sign every frame, accept only signed ones; "
                        "with --spawn the stacks sign with it too")
    p.add_argument("--ready-timeout", type=float, default=60.0, help="with --spawn: wall s for a stack to come up")
    p.add_argument("--log-level", default="WARNING", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--view", action="store_true", help="stream the flights to a Rerun viewer (extra 'view')")
    p.add_argument("--record", default=None, metavar="FILE.rrd",
                   help="write the flights' Rerun recording to FILE.rrd (open it with: rerun FILE.rrd)")
    add_endpoint_arguments(p)
    return parser


def peak_rss_mb(pid: int, field: str = "VmHWM") -> float | None:
    """VmHWM (peak resident set; or another /proc status ``field`` such as VmRSS) of process ``pid``
    in MB, from /proc (None if unavailable)."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith(field + ":"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


class _Progress:
    """tqdm bar of sim seconds of one flight (no-op when disabled)."""

    def __init__(self, desc: str, enabled: bool) -> None:
        self.bar = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=50.0, desc=desc, unit="sim s", leave=True, mininterval=0.25,
                            bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.0f} sim s [{elapsed}]")

    def __call__(self, sim_s: float) -> None:
        if self.bar is not None and sim_s > self.bar.n:
            self.bar.update(sim_s - self.bar.n)  # redraws at most every mininterval

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def fly_one(args, cfg: GcsConfig, out: Path, case: int, controller: str, run_info: dict,
            spawner: Spawner, stacks: StackStarter | None, recording=None, stops: list | None = None,
            before_flight: Callable[[], None] | None = None) -> dict:
    """One flight (starting its own stack with --spawn, from ``spawner``'s thread); returns its
    recorded series. The calling thread flies at ``cfg.recording_niceness`` (priority.py).
    ``recording``: a Rerun recording stream the flight's telemetry is logged to (``--view``/``--record``).
    ``stops``: after a flight that succeeded, its stack is stopped on a thread appended to this list
    (the caller joins it; the outputs are made meanwhile). Without ``stops``, or when the flight
    failed, the stack is stopped before this returns. ``before_flight()`` is called once the stack is
    ready, before the first message to the vehicle."""
    from .link import VehicleLink
    from .paper import fly_paper

    name = f"case{case}_{controller}"
    signing_key = read_key_file(args.mavlink_key) if args.mavlink_key else None
    info: dict = {"case": case, "controller": controller, "signed": signing_key is not None}
    run_info["flights"][name] = info
    stack = None
    viewer = None  # the flight's ground_station.view.FlightLogger (--view/--record)
    started = time.monotonic()
    try:
        if args.spawn:
            plant_args = tuple(plant_flags(cases.plant_options(case)))
            info["plant_args"] = list(plant_args)
            stack = stacks.start(StackRequest(controller=controller, plant_args=plant_args,
                                              speed=str(args.speed or "max"), config=args.config,
                                              run_dir=str(out / f"stack-case{case}-{controller}"),
                                              ready_timeout_s=args.ready_timeout, mavlink_key=args.mavlink_key),
                                 spawner.run)
            ep = stack.endpoints(0)
            listen = args.listen or ep.host
        else:
            ep = endpoints_from_args(args)
            listen = args.listen or "0.0.0.0"
        info["startup_wall_s"] = time.monotonic() - started
        if before_flight is not None:
            before_flight()
        info["gcs_niceness"] = lower_thread_priority(cfg.recording_niceness)
        progress = _Progress(f"case {case} {controller.upper()}", not args.no_progress)
        try:
            with VehicleLink(listen, ep.gcs_port, ep.sysid, cfg, tlog_path=out / f"{name}.tlog",
                             signing_key=signing_key) as link:
                if recording is not None:
                    from .view import FlightLogger

                    viewer = FlightLogger(recording, name)
                    link.listeners.append(viewer)
                flight = fly_paper(link, case, controller, cfg, progress=progress,
                                   watchdog=stack.check_alive if stack is not None else None)
        finally:
            progress.close()
            if viewer is not None:
                viewer.flush()
        info["flight_wall_s"] = flight.wall_s["flight"]  # arm -> mission complete
        info["setup_wall_s"] = flight.wall_s["setup"]
        info["land_wall_s"] = flight.wall_s["land"]
        if stack is not None:  # stopped before the series is made: at --speed max it would go on stepping
            info["peak_rss_mb"] = stack.peak_rss_mb()
            if stops is None:
                _stop_stack(stack, info)
            else:
                stops.append(threading.Thread(target=_stop_stack, args=(stack, info), name="gcs-stack-stop"))
                stops[-1].start()
            stack = None
        info["counters"] = flight.counters
        info["t0_us"] = flight.t0_us
        info["shaping_s"] = flight.shaping_s
        series = flight.series()
        info["samples"] = int(len(series["t_us"]))
        info["gaps"] = flight.recorder.counters["gaps"]
        return {"series": series, "shaping_s": flight.shaping_s}
    finally:
        if stack is not None:
            _stop_stack(stack, info)
        info["total_wall_s"] = time.monotonic() - started
        info["gcs_rss_mb_after"] = peak_rss_mb(os.getpid(), "VmRSS")


def import_in_background(module: str) -> threading.Thread:
    """Import ``module`` on a daemon thread, so that its CPU (matplotlib's ~0.5 s for the figures) is
    spent beside the stack's start-up (mostly waiting for the fork server's template) instead of
    before it; ``join()`` the thread returned before work that must not share the GIL with it. An
    ``import`` of it elsewhere waits for this one to finish (the module's import lock) and raises its
    error, if any. The thread keeps the caller's priority: at a lower one it would, on a busy
    machine, hold the GIL while descheduled and stall the caller (seen: 3 s)."""
    def load() -> None:
        try:
            importlib.import_module(module)
        except BaseException:  # noqa: BLE001 - raised again by the import that needs the module
            log.debug("background import of %s failed", module, exc_info=True)

    thread = threading.Thread(target=load, name=f"gcs-import-{module}", daemon=True)
    thread.start()
    return thread


def _stop_stack(stack, info: dict) -> None:
    info["cpu_s"] = stack.cpu_seconds()  # per process, start-up to landing (benchmarks/bench_gcs)
    info["exit_codes"] = stack.stop()


def run_paper(args, stacks: StackStarter | None = None) -> int:
    if args.spawn and stacks is None:
        print("uam-gcs: --spawn needs the launcher: run the uam-gcs command "
              "(python -m uam_sitl.orchestration.gcs)", file=sys.stderr)
        return 2
    recording = None
    if args.view or args.record:
        from .view import ViewUnavailable, close_recording, open_recording

        try:
            names = [f"case{c}_{k}" for c in CASES[args.case]
                     for k in (registry.controller_names() if args.controller == "all" else (args.controller,))]
            recording = open_recording(args.view, args.record, names)
        except ViewUnavailable as exc:
            print(f"uam-gcs: {exc}", file=sys.stderr)
            return 2
    try:
        with Spawner() as spawner:
            return _run_paper(args, spawner, stacks, recording)
    finally:
        if recording is not None:
            close_recording(recording)


def _run_paper(args, spawner: Spawner, stacks: StackStarter | None, recording=None) -> int:
    if args.spawn:
        spawner.run(stacks.prestart)  # the stacks' template loads meanwhile (uam-gcs asked for it first)
    from .report import flight_indices, format_table, write_indices_json, write_series_csv

    try:
        cfg = load_config(args.config, GcsConfig, "gcs")
    except ConfigError as exc:
        print(f"uam-gcs: {exc}", file=sys.stderr)
        return 2
    # matplotlib, for the figures, beside the start-up; done before a flight's exchanges with the
    # vehicle start, so that it never holds the GIL the link waits for (on a busy machine: seconds)
    plots_import = import_in_background("ground_station.plots")
    if args.speed is not None and not args.spawn:
        print("uam-gcs: --speed needs --spawn (the running stack's plant sets its own speed)", file=sys.stderr)
        return 2
    if args.speed is not None:
        try:
            parse_speed(args.speed)
        except ValueError as exc:
            print(f"uam-gcs: --speed: {exc}", file=sys.stderr)
            return 2
    if args.mavlink_key:
        try:
            read_key_file(args.mavlink_key)
        except KeyFileError as exc:
            print(f"uam-gcs: {exc}", file=sys.stderr)
            return 2
    out = Path(args.out) if args.out else default_run_dir()
    out.mkdir(parents=True, exist_ok=True)
    cases = CASES[args.case]
    controllers = registry.controller_names() if args.controller == "all" else (args.controller,)
    if not args.spawn and len(cases) * len(controllers) > 1:
        print("uam-gcs: without --spawn, fly one --case and one --controller against a stack started to match "
              "(each flight needs a fresh vehicle at the origin; the stack sets the disturbance and the arm's law)",
              file=sys.stderr)
        return 2
    run_info: dict = {"flights": {}, "gcs_pid": os.getpid()}
    t_all = time.monotonic()
    results: dict = {}
    failures = []
    remaining = len(cases) * len(controllers)  # flights still to fly
    stops: list = []  # threads stopping the stacks of the flights that succeeded
    with contextlib.ExitStack() as outputs:
        outputs.callback(lambda: [t.join() for t in stops])  # joined last: their exit codes go in run.json
        pool: list = []

        def figures():  # the pool, made once the first outputs are ready (plots imports matplotlib)
            if not pool:
                from .plots import FigurePool

                pool.append(outputs.enter_context(FigurePool(cfg.figure_workers or os.cpu_count() or 1,
                                                             start_in=spawner.run)))
            return pool[0]

        for case in cases:
            flights = {}
            drawn = False  # the case's figures submitted
            for ctrl in controllers:
                remaining -= 1
                # outputs drawn while another flight follows give way to its lockstep chain
                niceness = cfg.recording_niceness if remaining else 0
                try:
                    rec = fly_one(args, cfg, out, case, ctrl, run_info, spawner, stacks, recording, stops,
                                  before_flight=plots_import.join)
                except Exception as exc:  # noqa: BLE001 - one failed flight is reported, the others still fly
                    log.error("case %d %s failed: %s", case, ctrl, exc, exc_info=log.isEnabledFor(logging.DEBUG))
                    print(f"uam-gcs: case {case} {ctrl}: FAILED: {exc}", file=sys.stderr)
                    run_info["flights"][f"case{case}_{ctrl}"]["error"] = str(exc)
                    failures.append((case, ctrl))
                    continue
                results[(case, ctrl)] = flight_indices(rec["series"])
                flights[ctrl] = rec["series"]
                if ctrl == controllers[-1]:  # the case is complete: its figures first, the longer jobs
                    figures().submit_case(out, case, flights, {c: results[(case, c)] for c in flights},
                                          niceness=niceness)
                    drawn = True
                figures().submit(write_series_csv, (out / f"case{case}_{ctrl}.csv", rec["series"]),
                                 niceness=niceness)
            if flights and not drawn:
                figures().submit_case(out, case, flights, {c: results[(case, c)] for c in flights},
                                      niceness=niceness)
        if results:
            write_indices_json(out / "indices.json", results)
            print(format_table(results))
        t_figures = time.monotonic()
    run_info["figures_wait_s"] = time.monotonic() - t_figures  # figures still being drawn after the table
    run_info["total_wall_s"] = time.monotonic() - t_all
    run_info["gcs_peak_rss_mb"] = peak_rss_mb(os.getpid())
    times = os.times()
    run_info["gcs_cpu_s"] = times.user + times.system  # this process only (children excluded)
    # its figure workers (FigurePool's forked processes, waited for above) and the stack processes that
    # are its own children: exec'd ones (the Zenoh routers; all without the fork server), not the forks
    run_info["gcs_workers_cpu_s"] = times.children_user + times.children_system
    (out / "run.json").write_text(json.dumps(run_info, indent=2, sort_keys=True, default=str) + "\n")
    print(f"outputs in {out}")
    flush_logs()
    return 1 if failures else 0


def _exit_on_sigterm(signum, _frame) -> None:
    """SIGTERM ends the run like Ctrl-C: the exception unwinds through every ``finally``, so spawned
    stacks are stopped and logs flushed."""
    raise SystemExit(128 + signum)


def main(argv=None, stacks: StackStarter | None = None) -> int:
    """The ground station's command line; ``stacks`` starts the stacks of ``--spawn``."""
    args = build_parser().parse_args(argv)
    setup_logging("gcs", args.log_level)
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    if args.command == "paper":
        return run_paper(args, stacks)
    return 2  # pragma: no cover - argparse requires a command


if __name__ == "__main__":
    sys.exit(main())
