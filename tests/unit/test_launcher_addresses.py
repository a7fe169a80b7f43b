"""``uam-sitl up``'s addresses without starting anything: roles, the address options and where they
go, the check of every address the stack binds, and the Zenoh mode across hosts."""

from __future__ import annotations

import argparse
import json
import socket

import pytest

from uam_sitl.contracts import bus
from uam_sitl.contracts.instance import add_endpoint_arguments, endpoints, endpoints_from_args, split_endpoint
from uam_sitl.orchestration import launcher
from uam_sitl.orchestration.launcher import AddressInUse, Stack, StackOptions


def _up(*argv: str) -> StackOptions:
    parser = argparse.ArgumentParser()
    launcher.add_arguments(parser)
    return launcher.options_from_args(parser.parse_args(list(argv)))[0]


def test_roles_parse_into_what_the_launcher_starts():
    assert launcher.parse_roles("all") == launcher.ROLES
    assert launcher.parse_roles("arm,router,sim") == ("router", "sim", "arm")  # start order
    for bad in ("", "gcs", "sim,plant"):
        with pytest.raises(argparse.ArgumentTypeError, match="roles are router, sim, autopilot, arm"):
            launcher.parse_roles(bad)
    default = _up()
    assert (default.start_router, default.processes) == (True, launcher.PROCESS_KINDS)
    only = _up("--role", "autopilot", "--router", "tcp/10.0.0.1:7447")
    assert (only.start_router, only.processes) == (False, ("autopilot",))


def test_address_options_reach_the_processes_that_use_them(tmp_path):
    opts = _up("--role", "sim,autopilot", "--router", "tcp/10.0.0.1:7447", "--host", "10.0.0.1",
               "--gcs-host", "10.0.0.3", "--api-host", "10.0.0.4", "--run-dir", str(tmp_path))
    stack = Stack(opts)
    ep = stack.endpoints(0)
    assert (ep.host, ep.gcs_target, ep.api_target, ep.udp_bind_host) == \
        ("10.0.0.1", ("10.0.0.3", 14550), ("10.0.0.4", 14540), "0.0.0.0")
    sim, autopilot = stack.command("sim", 0), stack.command("autopilot", 0)
    for argv in (sim, autopilot):
        assert argv[argv.index("--zenoh") + 1] == "tcp/10.0.0.1:7447"
        assert argv[argv.index("--host") + 1] == "10.0.0.1"
    assert "--gcs-host" not in sim
    assert autopilot[autopilot.index("--gcs-host") + 1] == "10.0.0.3"
    assert autopilot[autopilot.index("--api-host") + 1] == "10.0.0.4"
    # on one host nothing changes: the command lines carry no address beyond the router's
    plain = Stack(StackOptions(run_dir=str(tmp_path)))
    assert "--host" not in plain.command("autopilot", 0) and "--gcs-host" not in plain.command("autopilot", 0)
    assert plain.zenoh_endpoint == "tcp/127.0.0.1:7447"
    # a router on every interface is reached on loopback by the processes beside it
    assert Stack(StackOptions(router="tcp/0.0.0.0:7500")).zenoh_endpoint == "tcp/127.0.0.1:7500"
    assert Stack(StackOptions(router="tcp/0.0.0.0:7500")).command("router")[1] == "tcp/0.0.0.0:7500"


def test_process_endpoint_options():
    parser = argparse.ArgumentParser()
    add_endpoint_arguments(parser)
    ep = endpoints_from_args(parser.parse_args(["--host", "sim", "--gcs-host", "gcs", "--udp-bind", "10.1.1.1"]))
    assert (ep.gcs_target, ep.api_target, ep.udp_bind_host) == (("gcs", 14550), ("sim", 14540), "10.1.1.1")
    assert endpoints(0).udp_bind_host == "127.0.0.1" and endpoints(0).gcs_target == ("127.0.0.1", 14550)
    assert split_endpoint("tcp/router:7447") == ("tcp", "router", 7447)
    for bad in ("router:7447", "tcp/router", "tcp/:7447", "tcp/h:99999"):
        with pytest.raises(ValueError, match="PROTO/ADDR:PORT"):
            split_endpoint(bad)
    with pytest.raises(ValueError, match="PROTO/ADDR:PORT"):
        StackOptions(router="7447")


def test_every_bound_address_is_listed_router_first():
    stack = Stack(StackOptions(instances=2, port_offset=100, zenoh_port=7600))
    binds = [(b.proto, b.host, b.port) for b in stack.binds()]
    assert binds == [("tcp", "127.0.0.1", 7600),
                     ("tcp", "127.0.0.1", 4660), ("udp", "127.0.0.1", 18670), ("udp", "127.0.0.1", 14680),
                     ("tcp", "127.0.0.1", 4661), ("udp", "127.0.0.1", 18671), ("udp", "127.0.0.1", 14681)]
    # a part of a stack binds only its own
    arm_only = Stack(StackOptions(start_router=False, processes=("arm",), router="tcp/10.0.0.1:7447"))
    assert arm_only.binds() == []


@pytest.mark.parametrize("proto", ["tcp", "udp"])
def test_an_address_in_use_is_one_line_naming_it_and_the_option(proto):
    kind = socket.SOCK_STREAM if proto == "tcp" else socket.SOCK_DGRAM
    with socket.socket(socket.AF_INET, kind) as taken:
        taken.bind(("127.0.0.1", 0))
        if proto == "tcp":
            taken.listen(1)
        port = taken.getsockname()[1]
        if proto == "tcp":  # the router's port
            stack = Stack(StackOptions(zenoh_port=port, processes=()))
            line = (f"TCP 127.0.0.1:{port} (Zenoh router) is in use: pass --zenoh-port P "
                    f"(or --port-offset N for the vehicles' ports)")
        else:  # the autopilot's GCS link: 18570 + offset
            stack = Stack(StackOptions(port_offset=port - 18570, zenoh_port=port, start_router=False,
                                       processes=("autopilot",)))
            line = f"UDP 127.0.0.1:{port} (GCS link of autopilot 0) is in use: pass --port-offset N"
        with pytest.raises(AddressInUse) as err:
            stack.start()
    assert str(err.value) == line
    assert stack.run_dir is None and not stack.children  # nothing was made or started


def test_an_address_not_of_this_host_names_the_option_that_sets_it():
    stack = Stack(StackOptions(host="192.0.2.1", start_router=False, processes=("sim",)))  # TEST-NET-1
    with pytest.raises(AddressInUse, match=r"TCP 192\.0\.2\.1:4560 \(plant of instance 0\) cannot be bound "
                                           r"\(.*\): pass --host with an address of this host"):
        stack.check_addresses()


def test_processes_are_zenoh_clients_of_a_router_on_another_host():
    def mode(router):
        return json.loads(bus.session_config(router).get_json("mode"))

    assert mode("tcp/127.0.0.1:7447") == "peer"
    assert mode("tcp/localhost:7447") == "peer"
    assert mode("tcp/10.231.0.1:7447") == "client"
    assert mode("tcp/router:7447") == "client"
    assert json.loads(bus.session_config("tcp/10.231.0.1:7447", mode="router").get_json("mode")) == "router"
