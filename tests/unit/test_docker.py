"""docker/: the compose file runs only the project's own commands with options they accept, and the
Dockerfile installs the project the way the README does. There is no Docker engine here, so these
checks parse the files and build each process's real argparse parser."""

from __future__ import annotations

import argparse
import importlib
import re
import shlex
import sys
from pathlib import Path

import pytest
import yaml

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from uam_sitl.contracts.instance import endpoints

ROOT = Path(__file__).resolve().parents[2]
DOCKER = ROOT / "docker"
PROCESS_SERVICES = {"router", "sim", "autopilot", "arm"}
ZENOH_SERVICES = {"sim", "autopilot", "arm"}
_VAR = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)(?::?-([^}]*))?\}")


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def _compose() -> dict:
    return yaml.safe_load((DOCKER / "compose.yaml").read_text())


def _interpolate(arg: str) -> str:
    """Compose's ``${VAR:-default}`` with the variable unset: the default (what `docker compose` runs)."""
    def sub(m):
        if m.group(2) is None:
            raise AssertionError(f"{arg!r}: ${{{m.group(1)}}} has no default; the service would get ''")
        return m.group(2)
    return _VAR.sub(sub, arg)


def _command(service: dict) -> list[str]:
    cmd = service.get("command")
    assert cmd, "service has no command"
    argv = shlex.split(cmd) if isinstance(cmd, str) else [str(a) for a in cmd]
    return [_interpolate(a) for a in argv]


def _parser_builder(script: str):
    """The argparse parser of console script ``script``, from the module its entry point names."""
    target = _pyproject()["project"]["scripts"][script]
    module_name = target.split(":")[0]
    mod = importlib.import_module(module_name)
    for name in ("build_parser", "make_parser", "create_parser", "get_parser"):
        fn = getattr(mod, name, None)
        if callable(fn):
            return fn
    pytest.fail(f"{module_name} (console script {script}) exposes no build_parser(): cannot check the "
                f"options compose.yaml passes to it")


def _parse(script: str, args: list[str]) -> argparse.Namespace:
    parser = _parser_builder(script)()
    try:
        return parser.parse_args(args)
    except SystemExit as exc:  # argparse reports a bad option by exiting
        raise AssertionError(f"{script} {' '.join(args)}: rejected by its parser (exit {exc.code})") from None


def _option(argv: list[str], name: str) -> str | None:
    for i, a in enumerate(argv):
        if a == name and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith(name + "="):
            return a.split("=", 1)[1]
    return None


def test_compose_has_one_service_per_process_and_a_gcs_profile():
    services = _compose()["services"]
    assert set(services) == PROCESS_SERVICES | {"gcs", "credentials"}
    assert services["gcs"].get("profiles") == ["gcs"]
    for name in PROCESS_SERVICES:
        assert not services[name].get("profiles"), f"{name} must start by default"
    for name, svc in services.items():
        for dep in svc.get("depends_on", []) or []:
            assert dep in services, f"{name} depends on unknown service {dep}"
        assert svc.get("build", {}).get("dockerfile") == "docker/Dockerfile", name


@pytest.mark.parametrize("service", sorted(PROCESS_SERVICES | {"gcs"}))
def test_every_command_is_a_console_script_with_options_it_accepts(service):
    scripts = _pyproject()["project"]["scripts"]
    argv = _command(_compose()["services"][service])
    assert argv[0] in scripts, f"{service}: {argv[0]} is not a console script of the project ({sorted(scripts)})"
    ns = _parse(argv[0], argv[1:])
    assert ns is not None


def test_each_process_service_is_one_role_of_uam_sitl_up():
    services = _compose()["services"]
    for name in PROCESS_SERVICES:
        argv = _command(services[name])
        assert argv[:2] == ["uam-sitl", "up"], f"{name}: runs {argv[:2]}, not `uam-sitl up --role {name}`"
        assert _option(argv, "--role") == name, f"{name}: --role {_option(argv, '--role')}"
        ns = _parse("uam-sitl", argv[1:])
        assert ns.role == (name,)


def test_every_role_joins_the_bus_with_the_credentials_the_init_service_wrote():
    from uam_sitl.orchestration import launcher

    services = _compose()["services"]
    argv = _command(services["credentials"])
    assert argv[:2] == ["uam-sitl", "zenoh-credentials"]
    folder = _parse("uam-sitl", argv[1:]).folder
    mounts = {v.split(":")[1]: v.split(":")[0] for v in services["credentials"]["volumes"]}
    assert folder in mounts, f"the credentials are written outside every volume: {folder}"
    for name in PROCESS_SERVICES:
        svc = services[name]
        args = _parse("uam-sitl", _command(svc)[1:])
        assert args.zenoh_credentials == folder and not args.zenoh_open, name
        assert f"{mounts[folder]}:{folder}" in svc["volumes"], f"{name} does not mount the credentials volume"
        assert svc["depends_on"]["credentials"] == {"condition": "service_completed_successfully"}, name
        opts, _ = launcher.options_from_args(args)
        assert opts.zenoh_auth and opts.zenoh_credentials == folder


def test_services_reach_each_other_by_service_name():
    services = _compose()["services"]
    router_argv = _command(services["router"])
    listen = _option(router_argv, "--router")
    assert listen and listen.startswith("tcp/0.0.0.0:"), "the router must listen on every interface"
    port = listen.rsplit(":", 1)[1]
    for name in ZENOH_SERVICES:
        argv = _command(services[name])
        assert _option(argv, "--router") == f"tcp/router:{port}", f"{name} must connect to the router service"
        assert "router" in (services[name].get("depends_on") or []), name
        assert _option(argv, "--instances") in (None, "1")  # vehicle instance 0 (sysid 1)
    # the autopilot finds the plant by its service name; the plant listens on every interface
    assert _option(_command(services["autopilot"]), "--host") == "sim"
    assert _option(_command(services["sim"]), "--host") == "0.0.0.0"
    # the autopilot sends its GCS stream to its --host (the plant's address): the ground station
    # service listens there, in the plant's network namespace, on every interface
    assert services["gcs"].get("network_mode") == "service:sim"
    assert _option(_command(services["gcs"]), "--listen") == "0.0.0.0"
    assert {"sim", "autopilot"} <= set(services["gcs"].get("depends_on") or [])


def test_the_launcher_of_each_role_starts_only_that_role_with_the_service_addresses():
    from uam_sitl.orchestration import launcher

    services = _compose()["services"]
    started = {}
    for name in PROCESS_SERVICES:
        args = _parse("uam-sitl", _command(services[name])[1:])
        opts, _ = launcher.options_from_args(args)
        stack = launcher.Stack(opts)
        started[name] = (opts.start_router, opts.processes)
        if name != "router":
            assert stack.zenoh_endpoint == f"tcp/router:{launcher.split_endpoint(stack.zenoh_endpoint)[2]}"
            assert stack.command(name, 0)[stack.command(name, 0).index("--zenoh") + 1] == stack.zenoh_endpoint
    assert started == {"router": (True, ()), "sim": (False, ("sim",)), "autopilot": (False, ("autopilot",)),
                       "arm": (False, ("arm",))}
    autopilot = launcher.Stack(launcher.options_from_args(_parse("uam-sitl", _command(services["autopilot"])[1:]))[0])
    ep = autopilot.endpoints(0)
    assert (ep.host, ep.sim_port, ep.udp_bind_host) == ("sim", 4560, "0.0.0.0")


def test_gcs_ports_are_published_for_a_ground_station_on_the_host():
    ep = endpoints(0)
    ports = _compose()["services"]["autopilot"].get("ports") or []
    published = {str(p) for p in ports}
    for port in (ep.gcs_local_port, ep.api_local_port):
        assert f"{port}:{port}/udp" in published, f"autopilot UDP {port} not published: {published}"


def _readme_install_spec() -> str:
    """What the README's run line installs: the argument of ``pip install`` (e.g. ``-e .``)."""
    text = (ROOT / "README.md").read_text()
    m = re.search(r"pip install ((?:-e )?(?:\.|'\.\[[^\]]*\]'))(?=\s|$)", text)
    assert m, "README names no `pip install` of the project"
    return m.group(1)


def test_dockerfile_installs_what_the_readme_installs_as_a_non_root_user():
    text = (DOCKER / "Dockerfile").read_text()
    lines = [l.strip() for l in re.sub(r"\\\n", " ", text).splitlines() if l.strip() and not l.strip().startswith("#")]
    froms = [l for l in lines if l.upper().startswith("FROM ")]
    assert froms and re.match(r"FROM python:[0-9.]+-slim", froms[0]), froms
    spec = _readme_install_spec()
    runs = [l for l in lines if l.upper().startswith("RUN ")]
    installs = [r for r in runs if re.search(r"pip install " + re.escape(spec) + r"(\s|$|&)", r)]
    assert installs, f"the Dockerfile does not `pip install {spec}` as the README does"
    # everything the pyproject builds from is copied in before it is installed
    copied = " ".join(l for l in lines if l.upper().startswith("COPY "))
    needed = ["pyproject.toml", _pyproject()["project"]["readme"]]
    needed += [pat.rstrip("*") for pat in _pyproject()["tool"]["setuptools"]["packages"]["find"]["include"]]
    for item in needed:
        assert re.search(rf"(^|\s|/){re.escape(item)}(\s|/|$)", copied), f"Dockerfile does not COPY {item}"
    # runs as a non-root user, set after the install
    users = [i for i, l in enumerate(lines) if l.upper().startswith("USER ")]
    assert users, "no USER: the container would run as root"
    user = lines[users[-1]].split()[1]
    assert user not in ("root", "0")
    assert users[-1] > lines.index(installs[0])
