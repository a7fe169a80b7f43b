"""``uam-sitl router [--listen tcp/127.0.0.1:7447]``: a Zenoh router as a Python session in router mode.

There is no ``zenohd`` binary in the Python package (docs/CLIENTS.md, "Zenoh"): a Python session opened with ``mode: "router"``
routes for the peers and clients that connect to it. Multicast scouting is off
(``uam_sitl.contracts.bus.session_config``). Runs until SIGINT/SIGTERM, then closes the session.
"""

from __future__ import annotations

import logging

from uam_sitl.contracts.instance import ZENOH_ROUTER
from uam_sitl.contracts.logutil import StopFlag, flush_logs, setup_logging

READY_LINE = "zenoh router listening on"  # printed (and logged) once the session is open


def add_arguments(parser) -> None:
    parser.add_argument("--listen", default=ZENOH_ROUTER, help=f"endpoint to listen on (default {ZENOH_ROUTER})")
    parser.add_argument("--zenoh-config", default=None, metavar="FILE",
                        help="the router's Zenoh security config: credentials dictionary, access rules, TLS "
                             "(uam_sitl.orchestration.zenoh_security; default: an open bus)")
    parser.add_argument("--log-file", default=None, help="also log to this file")
    parser.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))


def open_router(listen: str = ZENOH_ROUTER, config_file: str | None = None):
    """Open and return a Zenoh session in router mode listening on ``listen`` (caller closes it);
    ``config_file``: its security config (``uam_sitl.contracts.bus.session_config``)."""
    import zenoh

    from uam_sitl.contracts.bus import session_config

    return zenoh.open(session_config(listen, mode="router", config_file=config_file))


def run(args) -> int:
    log = setup_logging("router", args.log_level, args.log_file)
    stop = StopFlag().install()
    try:
        session = open_router(args.listen, getattr(args, "zenoh_config", None))
    except Exception as exc:  # noqa: BLE001 - e.g. the port is taken: say so and fail
        log.error("cannot open a Zenoh router on %s: %s", args.listen, exc)
        flush_logs()
        return 1
    try:
        log.info("%s %s (zid %s; %s)", READY_LINE, args.listen, session.zid(),
                 f"credentials and access rules of {args.zenoh_config}" if getattr(args, "zenoh_config", None)
                 else "open bus: no authentication")
        print(f"{READY_LINE} {args.listen}", flush=True)
        stop.wait()
    finally:
        session.close()
        log.info("zenoh router stopped (%s)", stop.signal_name or "exit")
        logging.shutdown()
    return 0


def main(argv=None) -> int:
    """``python -m uam_sitl.orchestration.router``: the same as ``uam-sitl router`` (the launcher uses it: no need to
    import every ``uam-sitl`` subcommand to start a router)."""
    import argparse

    parser = argparse.ArgumentParser(prog="uam-sitl router", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    from uam_sitl.contracts.logutil import exit_process

    exit_process(main())  # no interpreter finalisation (see uam_sitl.contracts.logutil.exit_process)
