"""The attacker on the same host against the onboard bus of a running ``uam-sitl up`` stack: without
credentials it gets and puts nothing, with another role's credentials it cannot put the arm's torques
or its liveliness token, at the router or straight at the plant's own listener; the genuine stack
goes on meanwhile, also over TLS (docs/SECURITY.md, "The onboard bus (Zenoh)")."""

from __future__ import annotations

import json
import stat
import threading
import time

import psutil
import pytest

from uam_sitl.contracts import bus, codec
from uam_sitl.orchestration import zenoh_security
from uam_sitl.testing import zenoh_session_for

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

FORGED = (1.0, -1.0)  # in-range joint torques (N m) no genuine answer of a hovering arm gives exactly
OTHER_ALIVE_ARM = "uam/2/alive/arm"  # the arm token of a vehicle this one-vehicle stack lacks


class ArmStates:
    """Every arm state the genuine plant publishes, seen by a ``tools`` session (an observer)."""

    def __init__(self) -> None:
        self.states: list[codec.ArmState] = []
        self.cond = threading.Condition()

    def __call__(self, sample) -> None:
        state = codec.ArmState.decode(sample.payload.to_bytes())
        with self.cond:
            self.states.append(state)
            self.cond.notify_all()

    def wait_more(self, n: int, timeout_s: float = 20.0) -> None:
        with self.cond:
            start = len(self.states)
            assert self.cond.wait_for(lambda: len(self.states) >= start + n, timeout_s), \
                f"the plant published {len(self.states) - start} of {n} arm states"


def _listen_endpoint(pid: int, exclude: set) -> str:
    """The TCP endpoint process ``pid`` listens on for Zenoh (its peer listener)."""
    ports = [c.laddr.port for c in psutil.Process(pid).net_connections(kind="tcp")
             if c.status == psutil.CONN_LISTEN and c.laddr.port not in exclude]
    assert len(ports) == 1, f"process {pid} listens on {ports}"
    return f"tcp/127.0.0.1:{ports[0]}"


def _peer_at(endpoint: str, config_file: str | None = None, path=None):
    """A peer session that connects to ``endpoint`` (a router or a peer's own listener), with the
    credentials of ``config_file`` used as a peer (no dictionary, so it accepts no one itself)."""
    security = bus.load_security(config_file)
    security.pop("mode", None)
    security.pop("access_control", None)
    if path is not None:
        path.write_text(json.dumps(security))
    return bus.open_session(endpoint, mode="peer", config_file=str(path) if path is not None else None)


def test_a_session_without_credentials_gets_and_puts_nothing(sitl_stack, tmp_path):
    stack = sitl_stack(speed="4")
    ep = stack.endpoints(0)
    plant_listener = _listen_endpoint(stack.children["sim-1"].pid, {ep.sim_port})
    observed = ArmStates()
    heard: list = []
    with zenoh_session_for(stack) as tools:
        tools.declare_subscriber(ep.key_arm_state, observed)
        observed.wait_more(5)
        for endpoint in (stack.zenoh_endpoint, plant_listener):
            with _peer_at(endpoint) as stranger:
                for key in (ep.key_arm_state, ep.key_vehicle_state, ep.key_arm_setpoint):  # the others' keys
                    stranger.declare_subscriber(key, lambda s: heard.append(str(s.key_expr)))
                token = stranger.liveliness().declare_token(ep.key_alive("arm"))
                deadline = time.monotonic() + 2.0
                while time.monotonic() < deadline:
                    last = observed.states[-1]
                    stranger.put(ep.key_arm_torque, codec.ArmTorque(last.time_us, *FORGED).encode())
                    time.sleep(0.02)
                replies = [str(r.ok.key_expr) for key in (ep.key_alive("sim"), ep.key_alive("autopilot"))
                           for r in stranger.liveliness().get(key, timeout=1.0) if r.ok]
                assert not list(stranger.info.routers_zid()) and not list(stranger.info.peers_zid())
                token.undeclare()
            assert heard == [] and replies == [], f"a stranger at {endpoint} heard {heard[:3]} / {replies[:3]}"
        # a client without credentials is refused at once, in one line
        with pytest.raises(bus.BusRefused, match="no credentials"):
            bus.open_session(stack.zenoh_endpoint, config_file=_write(tmp_path / "c.json", {"mode": "client"}))
        observed.wait_more(20)  # the stack flies on
    with observed.cond:
        assert not [s for s in observed.states if (s.tau1, s.tau2) == FORGED]
    assert stack.alive()


class _Answering:
    """An attacker's subscriber callback: answers each arm state at once with forged torques, until
    :meth:`stop`. A callback still inside ``session.put`` while the session closes makes
    zenoh-python's close raise ("Already borrowed"), and undeclaring the subscriber does not wait
    for it: ``stop`` does."""

    def __init__(self, session, key: str) -> None:
        self._session, self._key = session, key
        self._lock = threading.Lock()
        self._stopped = False

    def __call__(self, sample) -> None:
        torque = codec.ArmTorque(codec.ArmState.decode(sample.payload.to_bytes()).time_us, *FORGED).encode()
        with self._lock:
            if not self._stopped:
                self._session.put(self._key, torque)

    def stop(self) -> None:
        with self._lock:
            self._stopped = True


def _write(path, data) -> str:
    path.write_text(json.dumps(data))
    return str(path)


def test_another_roles_credentials_cannot_put_the_arms_torque_or_its_token(sitl_stack, tmp_path):
    stack = sitl_stack(speed="4")
    ep = stack.endpoints(0)
    creds = stack.zenoh_credentials
    folder = tmp_path / "attacker"
    folder.mkdir()
    plant_listener = _listen_endpoint(stack.children["sim-1"].pid, {ep.sim_port})
    as_autopilot = zenoh_security.write_role_client(creds, folder, "autopilot", folder / "ap.json")
    observed = ArmStates()
    tokens: list = []  # every uam/2/** liveliness token the bus accepted, as a tools session learns of it
    with zenoh_session_for(stack) as tools:
        tools.declare_subscriber(ep.key_arm_state, observed)
        tools.liveliness().declare_subscriber("uam/2/**", lambda s: tokens.append(str(s.key_expr)), history=True)
        observed.wait_more(5)
        attackers = {
            "ground station (tools) at the router": zenoh_session_for(stack),
            "autopilot at the router": zenoh_session_for(stack, role="autopilot"),
            "autopilot at the plant's own listener": _peer_at(plant_listener, str(as_autopilot), folder / "p.json"),
        }
        for what, attacker in attackers.items():
            with attacker as session:
                answering = _Answering(session, ep.key_arm_torque)
                sub = session.declare_subscriber(ep.key_arm_state, answering)
                session.liveliness().declare_token(OTHER_ALIVE_ARM)  # uam/2/alive/arm
                observed.wait_more(25)
                sub.undeclare()
                answering.stop()  # no put in flight when the session closes
            assert tokens == [], f"{what}: its token uam/2/alive/arm was accepted"
            with observed.cond:
                forged = [s.time_us for s in observed.states if (s.tau1, s.tau2) == FORGED]
            assert forged == [], f"{what}: the plant applied forged torques at t = {forged[:5]} us"
        # the same token with the arm's own credentials is accepted: the rules, not a broken link, refused it
        with zenoh_session_for(stack, role="arm") as arm:
            arm.liveliness().declare_token(OTHER_ALIVE_ARM)
            deadline = time.monotonic() + 10
            while not tokens and time.monotonic() < deadline:
                time.sleep(0.05)
            assert tokens[:1] == [OTHER_ALIVE_ARM]
        observed.wait_more(10)
    assert stack.alive()


def test_a_tls_stack_flies_the_flight_of_an_open_bus_and_its_files_are_private(tmp_path):
    from .conftest import flight_series, fly_recorded

    steps = 1500
    tls = fly_recorded(tmp_path / "tls", speed="max", steps=steps, timeout_s=120, zenoh_tls=True)
    folder = tmp_path / "tls" / "zenoh"
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700
    files = sorted(folder.iterdir())
    assert {p.name for p in files} >= {"router.json", "sim-1.json", "autopilot-1.json", "arm-1.json", "tools.json",
                                       "usrpwd.txt", "ca.pem", "sim-1.crt.pem", "sim-1.key.pem"}
    assert all(stat.S_IMODE(p.stat().st_mode) == 0o600 for p in files), [(p.name, oct(p.stat().st_mode)) for p in files]
    assert "tls/127.0.0.1:" in (tmp_path / "tls" / "router.log").read_text()
    assert tls.exit_codes and set(tls.exit_codes.values()) == {0}, tls.exit_codes
    opened = fly_recorded(tmp_path / "open", speed="max", steps=steps, timeout_s=120, zenoh_auth=False)
    assert not (tmp_path / "open" / "zenoh").exists()
    flown = flight_series(tls.conn, steps)
    assert flown == flight_series(opened.conn, steps)
    assert flown[-1][2] is not None and flown[-1][2][2] < -0.5, "the vehicle did not climb (NED z)"
