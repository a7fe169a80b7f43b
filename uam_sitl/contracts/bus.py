"""Zenoh session set-up shared by every process, and :class:`BusNode`, one process's endpoint.

Multicast scouting is off everywhere; processes are peers that connect to the router's explicit
loopback endpoint (a peer opens even before the router is up and connects when it appears), and listen
on loopback only; with the router on another host they are clients of it (:func:`session_config`).
Each process's ``--zenoh-config`` file adds its credentials, the access rules and TLS
(``uam_sitl.orchestration.zenoh_security``). Always use the session as a context manager or close it:
a session never closed hangs the interpreter at exit. Never fork a process that holds a session.
"""

from __future__ import annotations

import json
import logging
import threading
from pathlib import Path
from typing import Callable

import zenoh

log = logging.getLogger("uam_sitl.contracts.bus")

CLIENT_TIMEOUT_MS = 5000  # a tool's client session gives up joining the bus after this (wall time)


def session_config(router: str, *, mode: str = "peer", listen: list[str] | None = None,
                   config_file: str | None = None) -> "zenoh.Config":
    """Config for a session in ``mode`` (``peer``, ``client`` or ``router``) around ``router``.

    ``router`` is the router's endpoint (``tcp/127.0.0.1:7447``, or ``tls/...`` on an encrypted bus):
    connected to by peers and clients, listened on by the router itself. A ``peer`` whose router is
    not on loopback (the stack spread over hosts, INTERFACES.md "Across hosts") is opened as a
    ``client``: all its traffic goes through the router. ``config_file``: the process's security
    config (a JSON object in Zenoh's config schema: credentials, access control, TLS;
    ``uam_sitl.orchestration.zenoh_security``); the topology above is put over it, except a ``mode``
    the file names (a tool's ``client``).
    """
    return zenoh.Config.from_json5(json.dumps(session_config_dict(router, mode=mode, listen=listen,
                                                                  security=load_security(config_file))))


def load_security(config_file: str | None) -> dict:
    """The JSON object of a ``--zenoh-config`` file ({} for None); ValueError naming the file."""
    if config_file is None:
        return {}
    try:
        data = json.loads(Path(config_file).read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"zenoh config {config_file}: {exc}") from exc
    if not isinstance(data, dict):
        raise ValueError(f"zenoh config {config_file}: not a JSON object")
    return data


def session_config_dict(router: str, *, mode: str = "peer", listen: list[str] | None = None,
                        security: dict | None = None) -> dict:
    """:func:`session_config` as a plain dict (pure)."""
    out = json.loads(json.dumps(security or {}))  # a deep copy
    mode = out.pop("mode", mode)
    if mode == "peer" and not _on_loopback(router):
        # a router on another host: peers would gossip their loopback locators, which the peers on
        # other hosts cannot reach, and their samples would not arrive; a client sends all through it
        mode = "client"
    out["mode"] = mode
    # two peers that learn of each other open one link, from the one of smaller id: links opened
    # from both sides at once were both refused now and then on an authenticated bus, leaving the
    # two peers without a link and their samples undelivered
    out["scouting"] = {"multicast": {"enabled": False},
                       "gossip": {"enabled": True, "autoconnect_strategy": {"peer": {"to_peer": "greater-zid"}}}}
    proto = router.partition("/")[0]
    if mode == "router":
        out["listen"] = {"endpoints": [router] + list(listen or [])}
        # nothing to scout (multicast off, no endpoint to connect to): without this, open() waits
        # Zenoh's scouting delay (500 ms) before it returns, nearly all of a stack's router start-up
        out["scouting"]["delay"] = 0
    else:
        # keep retrying the router instead of failing to open while it is not up yet; a tool (a
        # client by its file) gives up after CLIENT_TIMEOUT_MS and says why (open_session)
        retry = not (security or {}).get("mode") == "client"
        out["connect"] = {"endpoints": [router], "timeout_ms": -1 if retry else CLIENT_TIMEOUT_MS,
                          "exit_on_failure": not retry}
        if mode == "peer":
            out["listen"] = {"endpoints": list(listen or [f"{proto}/127.0.0.1:0"])}
    # a killed process is seen at once (its links close); a hung one within about a second. Shorter
    # leases expired spuriously on a loaded 2-core machine (keep-alives starved), tripping failsafes.
    transport = out.setdefault("transport", {})
    transport.setdefault("link", {}).setdefault("tx", {})["lease"] = 1000
    return out


def _on_loopback(endpoint: str) -> bool:
    """Whether Zenoh endpoint ``tcp/ADDR:PORT`` names this host's loopback."""
    host = endpoint.partition("/")[2].rpartition(":")[0].strip("[]")
    return host.startswith("127.") or host in ("localhost", "::1")


def direct(callback) -> "zenoh.handlers.Callback":
    """``callback`` run on the Zenoh thread that received the sample (``indirect=False``).

    zenoh-python's default hands every sample to a Python thread of its own first: one more thread
    wake-up per sample, on the lockstep path of every step. Direct callbacks must be quick and never
    wait on anything a Zenoh thread has to deliver (decode, store, notify, at most one put).
    """
    return zenoh.handlers.Callback(callback, indirect=False)


class BusRefused(RuntimeError):
    """A tool's session could not join the bus: one line naming the router, the user and why."""


def open_session(router: str, *, mode: str = "peer", config_file: str | None = None) -> "zenoh.Session":
    """Open a session (:func:`session_config`). A client that cannot join (wrong or missing
    credentials, no router) raises :class:`BusRefused`; a peer opens and waits for neighbours."""
    security = load_security(config_file)
    cfg = zenoh.Config.from_json5(json.dumps(session_config_dict(router, mode=mode, security=security)))
    try:
        return zenoh.open(cfg)
    except zenoh.ZError as exc:
        user = security.get("transport", {}).get("auth", {}).get("usrpwd", {}).get("user")
        who = f"user {user!r}" if user else "no credentials"
        why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise BusRefused(f"cannot join the Zenoh bus at {router} ({who}): wrong or missing credentials, "
                         f"or no router there ({why})") from None


class BusNode:
    """One process's endpoint on the onboard bus: its session and everything declared on it.

    ``open(declare)`` opens the session towards ``router`` (``session_factory(router)``, default
    :func:`open_session` with the process's ``config_file``, its ``--zenoh-config``) and runs
    ``declare(self)``, in which the owner declares its publishers, subscribers and liveliness with
    the methods below; if anything fails, everything opened so far
    is closed and the exception goes on. Entities declared later (a liveliness token declared once
    its conditions hold) are closed with the rest. :meth:`close` undeclares in reverse order and
    closes the session; it never raises and may be called twice. The constructor does no I/O.

    Every publisher is one of lockstep data: ``express`` (no batching: one sample per step) and
    congestion control BLOCK, never DROP. Zenoh's default drops a sample when its transmit queue
    stays full for 1 ms, which a starved Zenoh thread on a loaded machine allows: a consumer then
    answered with an older sample and two runs parted.
    """

    def __init__(self, router: str, *, session_factory: Callable | None = None,
                 config_file: str | None = None) -> None:
        self.router = router
        self._session_factory = session_factory or (lambda r: open_session(r, config_file=config_file))
        self._session = None
        self._entities: list = []
        self._lock = threading.Lock()

    @property
    def session(self):
        return self._session

    @property
    def is_open(self) -> bool:
        return self._session is not None

    def open(self, declare: Callable[["BusNode"], None] | None = None) -> "BusNode":
        self._session = self._session_factory(self.router)
        try:
            if declare is not None:
                declare(self)
        except BaseException:
            self.close()
            raise
        return self

    def close(self) -> None:
        with self._lock:
            entities, self._entities = self._entities, []
            session, self._session = self._session, None
        for ent in reversed(entities):
            try:
                ent.undeclare()
            except Exception:  # noqa: BLE001 - closing the session below frees them anyway
                pass
        if session is not None:
            try:
                session.close()
            except Exception as exc:  # noqa: BLE001 - closing must go on
                log.warning("zenoh session close failed: %s", exc)

    def __enter__(self) -> "BusNode":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def _keep(self, entity):
        with self._lock:
            if self._session is None:  # closed meanwhile (a late declaration from another thread)
                closed = True
            else:
                closed = False
                self._entities.append(entity)
        if closed:
            try:
                entity.undeclare()
            except Exception:  # noqa: BLE001
                pass
        return entity

    def _open_session(self):
        if self._session is None:
            raise RuntimeError("bus node is not open")
        return self._session

    # --- declarations -------------------------------------------------------------------------------
    def publisher(self, key: str):
        """A lockstep publisher of ``key`` (express, BLOCK)."""
        return self._keep(self._open_session().declare_publisher(
            key, express=True, congestion_control=zenoh.CongestionControl.BLOCK))

    def subscriber(self, key: str, callback):
        """A subscriber of ``key`` whose ``callback(sample)`` runs on the receiving Zenoh thread
        (:func:`direct`: it must be quick and never wait on anything a Zenoh thread delivers)."""
        return self._keep(self._open_session().declare_subscriber(key, direct(callback)))

    def matching_listener(self, publisher, callback):
        """``callback(status)`` whenever ``publisher`` gains its first or loses its last subscriber."""
        return self._keep(publisher.declare_matching_listener(callback))

    def token(self, key: str):
        """The liveliness token ``key`` (gone when this node closes or its process dies)."""
        return self._keep(self._open_session().liveliness().declare_token(key))

    def liveliness_subscriber(self, key: str, callback):
        """``callback(sample)`` for each appearance (PUT) and loss (DELETE) of the token ``key``,
        starting with the tokens already there (history); on a Python thread of Zenoh's."""
        return self._keep(self._open_session().liveliness().declare_subscriber(key, callback, history=True))


def matched(publisher) -> bool:
    """True when ``publisher`` has a subscriber now (a put before that is lost)."""
    return publisher is not None and bool(publisher.matching_status.matching)
