"""Zenoh session set-up shared by every process (PITFALLS.md, "Zenoh").

Multicast scouting is off everywhere; processes are peers that connect to the router's explicit
loopback endpoint (a peer opens even before the router is up and connects when it appears), and listen
on loopback only. Always use the session as a context manager or close it: a session never closed
hangs the interpreter at exit. Never fork a process that holds a session.
"""

from __future__ import annotations

import json

import zenoh


def session_config(router: str, *, mode: str = "peer", listen: list[str] | None = None) -> "zenoh.Config":
    """Config for a session in ``mode`` (``peer``, ``client`` or ``router``) around ``router``.

    ``router`` is the router's endpoint (``tcp/127.0.0.1:7447``): connected to by peers and clients,
    listened on by the router itself.
    """
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "true")
    if mode == "router":
        cfg.insert_json5("listen/endpoints", json.dumps([router] + list(listen or [])))
    else:
        cfg.insert_json5("connect/endpoints", json.dumps([router]))
        # keep retrying the router instead of failing to open while it is not up yet
        cfg.insert_json5("connect/timeout_ms", "-1")
        cfg.insert_json5("connect/exit_on_failure", "false")
        if mode == "peer":
            cfg.insert_json5("listen/endpoints", json.dumps(list(listen or ["tcp/127.0.0.1:0"])))
    # a killed process is seen at once (its links close); a hung one within about a second. Shorter
    # leases expired spuriously on a loaded 2-core machine (keep-alives starved), tripping failsafes.
    cfg.insert_json5("transport/link/tx/lease", "1000")
    return cfg


def direct(callback) -> "zenoh.handlers.Callback":
    """``callback`` run on the Zenoh thread that received the sample (``indirect=False``).

    zenoh-python's default hands every sample to a Python thread of its own first: one more thread
    wake-up per sample, on the lockstep path of every step. Direct callbacks must be quick and never
    wait on anything a Zenoh thread has to deliver (decode, store, notify, at most one put).
    """
    return zenoh.handlers.Callback(callback, indirect=False)


def open_session(router: str, *, mode: str = "peer") -> "zenoh.Session":
    return zenoh.open(session_config(router, mode=mode))
