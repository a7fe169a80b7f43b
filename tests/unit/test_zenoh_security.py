"""The bus's credentials and access rules (uam_sitl.orchestration.zenoh_security) and how a session is
opened from a --zenoh-config file (uam_sitl.contracts.bus), on loopback with real Zenoh sessions."""

from __future__ import annotations

import dataclasses
import json
import stat
import threading
import time

import pytest
import zenoh

from uam_sitl.contracts import bus
from uam_sitl.orchestration import zenoh_security as zs
from uam_sitl.orchestration.launcher import Stack, StackOptions
from uam_sitl.orchestration.ports import free_port


def _rules_of(acl: dict, subject: str) -> list[dict]:
    names = [r for p in acl["policies"] if subject in p["subjects"] for r in p["rules"]]
    return [r for r in acl["rules"] if r["id"] in names]


def _may(acl: dict, subject: str, message: str, key: str, flow: str = "ingress") -> bool:
    """Whether ``subject`` is allowed ``message`` on ``key`` (a key of the form uam/1/...)."""
    for rule in _rules_of(acl, subject):
        if rule["permission"] == "allow" and flow in rule["flows"] and message in rule["messages"]:
            for expr in rule["key_exprs"]:
                if zenoh.KeyExpr(expr).intersects(zenoh.KeyExpr(key)):
                    return True
    return False


def test_each_role_may_put_only_its_own_keys_and_everyone_declared_may_subscribe():
    creds = zs.generate(2)
    acl = zs.access_control(creds)
    assert acl["enabled"] and acl["default_permission"] == "deny"
    owners = {"arm/state": "plant", "alive/sim": "plant", "arm/torque": "arm", "alive/arm": "arm",
              "arm/control_ack": "arm", "vehicle/state": "autopilot", "arm/setpoint": "autopilot",
              "arm/control": "autopilot", "alive/autopilot": "autopilot"}
    for suffix, owner in owners.items():
        key = f"uam/2/{suffix}"
        message = "liveliness_token" if suffix.startswith("alive/") else "put"
        for role in ("plant", "autopilot", "arm", "tools"):
            assert _may(acl, f"user-{role}", message, key) == (role == owner), (role, message, key)
            assert _may(acl, f"user-{role}", "declare_subscriber", key)
            assert _may(acl, f"user-{role}", "liveliness_query", "uam/*/alive/*")
        # a link this node opened is matched by the remote's Zenoh id: the same rights
        for role in ("plant", "autopilot", "arm"):
            assert _may(acl, f"zid-{role}", message, key) == (role == owner), (role, message, key)
    # the router forwards what the others put; every link may carry what this node sends
    assert _may(acl, "zid-router", "put", "uam/1/arm/torque") and not _may(acl, "user-router", "put", "uam/1/x")
    assert _may(acl, "anyone", "put", "uam/1/arm/state", flow="egress")
    assert not _may(acl, "anyone", "put", "uam/1/arm/state")
    # one Zenoh id per process, listed under its role only
    zids = {s["id"]: s.get("zids") for s in acl["subjects"]}
    assert zids["zid-plant"] == [creds.zids["sim-1"], creds.zids["sim-2"]]
    assert len(set(creds.zids.values())) == len(creds.zids) == 7  # router + 2 x 3 vehicle processes


def test_files_are_private_and_a_tool_gets_no_dictionary(tmp_path):
    creds = zs.generate(1, tls=True, hosts=("10.0.0.1", "router"))
    files = zs.write(creds, tmp_path / "zenoh")
    assert set(files) == {"router", "sim-1", "autopilot-1", "arm-1", "tools"}
    assert stat.S_IMODE((tmp_path / "zenoh").stat().st_mode) == 0o700
    for path in (tmp_path / "zenoh").iterdir():
        assert stat.S_IMODE(path.stat().st_mode) == 0o600, path
    sim = json.loads(files["sim-1"].read_text())
    assert sim["transport"]["auth"]["usrpwd"]["user"] == "plant"
    assert sim["transport"]["auth"]["usrpwd"]["dictionary_file"] == str(tmp_path / "zenoh" / zs.DICTIONARY)
    assert sim["id"] == creds.zids["sim-1"] and sim["access_control"]["default_permission"] == "deny"
    assert sim["transport"]["link"]["tls"]["enable_mtls"] is True
    tools = json.loads(files["tools"].read_text())
    assert tools["mode"] == "client" and "dictionary_file" not in tools["transport"]["auth"]["usrpwd"]
    assert "id" not in tools  # several tool sessions at once
    lines = (tmp_path / "zenoh" / zs.DICTIONARY).read_text().splitlines()
    assert sorted(line.split(":")[0] for line in lines) == sorted(zs.BUS_ROLES)
    # the certificates name the router's addresses
    from cryptography import x509

    cert = x509.load_pem_x509_certificate((tmp_path / "zenoh" / "router.crt.pem").read_bytes())
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert {str(a) for a in san.get_values_for_type(x509.IPAddress)} == {"127.0.0.1", "10.0.0.1"}
    assert set(san.get_values_for_type(x509.DNSName)) == {"localhost", "router"}


def test_a_session_config_keeps_the_topology_and_adds_the_file():
    plain = bus.session_config_dict("tcp/127.0.0.1:7447")
    assert plain["mode"] == "peer" and plain["listen"]["endpoints"] == ["tcp/127.0.0.1:0"]
    assert plain["scouting"]["multicast"]["enabled"] is False and plain["connect"]["timeout_ms"] == -1
    security = {"id": "12ab", "transport": {"auth": {"usrpwd": {"user": "arm", "password": "x"}}}}
    tls = bus.session_config_dict("tls/127.0.0.1:7447", security=security)
    assert tls["listen"]["endpoints"] == ["tls/127.0.0.1:0"] and tls["id"] == "12ab"
    assert tls["transport"]["auth"]["usrpwd"]["user"] == "arm" and tls["transport"]["link"]["tx"]["lease"] == 1000
    assert security == {"id": "12ab", "transport": {"auth": {"usrpwd": {"user": "arm", "password": "x"}}}}
    tool = bus.session_config_dict("tcp/127.0.0.1:7447", security={"mode": "client"})
    assert tool["mode"] == "client" and "listen" not in tool
    assert tool["connect"]["timeout_ms"] == bus.CLIENT_TIMEOUT_MS and tool["connect"]["exit_on_failure"]
    # a router has nothing to scout: no scouting delay before its open() returns
    router = bus.session_config_dict("tcp/127.0.0.1:7447", mode="router")
    assert router["scouting"]["delay"] == 0 and router["listen"]["endpoints"] == ["tcp/127.0.0.1:7447"]
    assert "delay" not in plain["scouting"]
    # across hosts a peer is a client of the router, with or without a file
    assert bus.session_config_dict("tcp/10.0.0.1:7447", security=security)["mode"] == "client"


def test_the_launcher_hands_each_process_its_file_and_turns_it_off_only_when_asked(tmp_path):
    stack = Stack(StackOptions(run_dir=str(tmp_path)))
    stack._prepare_bus()
    for kind, name in (("sim", "sim-1"), ("autopilot", "autopilot-1"), ("arm", "arm-1")):
        argv = stack.command(kind, 0)
        assert argv[argv.index("--zenoh-config") + 1] == str(tmp_path / "zenoh" / f"{name}.json")
    assert stack.command("router")[-2:] == ["--zenoh-config", str(tmp_path / "zenoh" / "router.json")]
    assert "access control" in stack.bus_summary()
    open_stack = Stack(StackOptions(run_dir=str(tmp_path / "open"), zenoh_auth=False))
    open_stack._prepare_bus()
    assert "--zenoh-config" not in open_stack.command("sim", 0) and "OPEN" in open_stack.bus_summary()
    assert StackOptions(zenoh_tls=True).router_listen.startswith("tls/127.0.0.1:")
    with pytest.raises(ValueError):
        StackOptions(zenoh_auth=False, zenoh_tls=True)


@pytest.fixture
def secured_router(tmp_path):
    """A router holding the credentials of a fresh set, and the set's folder and files."""
    from uam_sitl.orchestration.router import open_router

    creds = zs.generate(1)
    files = zs.write(creds, tmp_path / "zenoh")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(endpoint, str(files["router"]))
    try:
        yield endpoint, creds, files
    finally:
        router.close()


def _tampered(files, tmp_path, **changes):
    data = json.loads(files["tools"].read_text())
    data["transport"]["auth"]["usrpwd"].update(changes)
    path = tmp_path / "tampered.json"
    path.write_text(json.dumps(data))
    return str(path)


def test_a_wrong_or_missing_password_is_refused_in_one_line(secured_router, tmp_path):
    endpoint, creds, files = secured_router
    with bus.open_session(endpoint, config_file=str(files["tools"])) as ok:
        assert [str(z) for z in ok.info.routers_zid()]
    t0 = time.monotonic()
    with pytest.raises(bus.BusRefused) as refused:
        bus.open_session(endpoint, config_file=_tampered(files, tmp_path, password="guess"))
    message = str(refused.value)
    assert "\n" not in message and endpoint in message and "'tools'" in message and "credentials" in message
    assert time.monotonic() - t0 < bus.CLIENT_TIMEOUT_MS / 1000 + 3
    with pytest.raises(bus.BusRefused):
        bus.open_session(endpoint, config_file=_tampered(files, tmp_path, user="nobody"))
    with pytest.raises(bus.BusRefused, match="no credentials"):
        bus.open_session(endpoint, mode="client", config_file=_write(tmp_path / "none.json", {"mode": "client"}))
    # a peer without credentials opens, alone: no router, no neighbour
    with bus.open_session(endpoint) as stranger:
        time.sleep(1.0)
        assert not list(stranger.info.routers_zid()) and not list(stranger.info.peers_zid())


def _write(path, data) -> str:
    path.write_text(json.dumps(data))
    return str(path)


def test_a_role_puts_its_keys_and_no_one_else_does(secured_router, tmp_path):
    """Through the router: the plant's file (a peer) hears the arm's torque, not the tool's or the
    autopilot's; a tool hears the plant's state but its own put reaches no one."""
    endpoint, creds, files = secured_router
    autopilot_as_client = zs.write_role_client(creds, files["tools"].parent, "autopilot", tmp_path / "ap.json")
    arm_as_client = zs.write_role_client(creds, files["tools"].parent, "arm", tmp_path / "arm.json")
    got: dict = {"plant": [], "tools": []}
    cond = threading.Condition()

    def record(who):
        def on(sample):
            with cond:
                got[who].append((str(sample.key_expr), sample.payload.to_bytes()))
                cond.notify_all()
        return on

    with bus.open_session(endpoint, config_file=str(files["sim-1"])) as plant, \
            bus.open_session(endpoint, config_file=str(files["tools"])) as tool, \
            bus.open_session(endpoint, config_file=str(autopilot_as_client)) as autopilot, \
            bus.open_session(endpoint, config_file=str(arm_as_client)) as arm:
        plant.declare_subscriber("uam/1/arm/torque", record("plant"))
        tool.declare_subscriber("uam/1/arm/state", record("tools"))
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not (got["plant"] and got["tools"]):
            for session, key, payload in ((tool, "uam/1/arm/torque", b"tool"), (autopilot, "uam/1/arm/torque", b"ap"),
                                          (arm, "uam/1/arm/torque", b"arm"), (plant, "uam/1/arm/state", b"state")):
                session.put(key, payload)
            time.sleep(0.1)
        time.sleep(0.3)
        tokens = [str(r.ok.key_expr) for r in tool.liveliness().get("uam/**", timeout=1.0) if r.ok]
    with cond:
        assert {p for _, p in got["plant"]} == {b"arm"}, got["plant"]
        assert {p for _, p in got["tools"]} == {b"state"}, got["tools"]
    assert tokens == []


def test_zenoh_credentials_writes_a_set_that_up_uses_on_every_host(tmp_path, capsys):
    from uam_sitl.orchestration import cli, launcher

    assert cli.main(["zenoh-credentials", str(tmp_path / "set"), "--instances", "2"]) == 0
    out = capsys.readouterr().out
    assert "autopilot-2" in out and "usrpwd.txt" in out and "--zenoh-credentials" in out
    parser = cli.build_parser()
    args = parser.parse_args(["up", "--role", "autopilot", "--instances", "2", "--zenoh-credentials", str(tmp_path / "set"),
                              "--run-dir", str(tmp_path / "run")])
    opts, _ = launcher.options_from_args(args)
    stack = Stack(opts)
    stack._prepare_bus()
    argv = stack.command("autopilot", 1)
    assert argv[argv.index("--zenoh-config") + 1] == str(tmp_path / "set" / "autopilot-2.json")
    assert stack.zenoh_config_file() == str(tmp_path / "set" / "tools.json")
    assert not (tmp_path / "run" / "zenoh").exists()  # nothing fresh: the given set
    # a set without TLS files given with --zenoh-tls, or one that lacks a file, is refused by name
    tls = Stack(dataclasses.replace(opts, zenoh_tls=True))
    with pytest.raises(launcher.StackError, match="--tls"):
        tls._prepare_bus()
    (tmp_path / "set" / "autopilot-2.json").unlink()
    with pytest.raises(launcher.StackError, match="autopilot-2.json"):
        Stack(opts)._prepare_bus()
    assert launcher.options_from_args(parser.parse_args(["up", "--zenoh-open"]))[0].zenoh_auth is False
