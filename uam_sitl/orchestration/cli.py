"""``uam-sitl``: the one command of the plant package.

Subcommands (each implemented in its own module, which provides ``add_arguments(parser)`` and
``run(args) -> int``):

- ``up``        start a Zenoh router and N vehicle stacks (``uam_sitl.orchestration.launcher``)
- ``router``    a Zenoh router alone, a Python session in router mode (``uam_sitl.orchestration.router``)
- ``reproduce`` the paper's Section 4 in-process, no sockets (``uam_sitl.paper.reproduce``)
- ``warmup``    compile and cache the numba kernels once (``uam_sitl.orchestration.warmup``)
- ``controllers`` list the controllers (built-in and plug-ins), their UAM_CTRL index and parameters
  (``uam_sitl.orchestration.controllers``)
- ``zenoh-credentials`` write a stack's bus credentials once, for a stack spread over hosts
  (``uam_sitl.orchestration.zenoh_security``)
- ``keygen``    write a MAVLink 2 signing key file (``uam_sitl.orchestration.keygen``)
- ``campaign``  a Monte Carlo campaign of paired in-process flights on Dask (``uam_sitl.paper.campaign.cli``)
"""

from __future__ import annotations

import argparse
import importlib
import sys

SUBCOMMANDS = {
    "up": ("uam_sitl.orchestration.launcher", "start the router and N vehicle stacks (plant, autopilot, arm controller)"),
    "router": ("uam_sitl.orchestration.router", "run a Zenoh router (Python session in router mode)"),
    "reproduce": ("uam_sitl.paper.reproduce", "reproduce the paper's Section 4 in-process and print the indices"),
    "warmup": ("uam_sitl.orchestration.warmup", "compile and cache every numba kernel (done once per install)"),
    "controllers": ("uam_sitl.orchestration.controllers",
                    "list the controllers (built-in and plug-ins) with their UAM_CTRL index and parameters"),
    "zenoh-credentials": ("uam_sitl.orchestration.zenoh_security",
                          "write one stack's Zenoh bus credentials (and TLS files) for uam-sitl up --zenoh-credentials"),
    "keygen": ("uam_sitl.orchestration.keygen", "write a MAVLink 2 signing key file (32 random bytes, hex, mode 0600)"),
    "campaign": ("uam_sitl.paper.campaign.cli",
                 "Monte Carlo campaign: N plant samples flown with every controller on Dask, paired statistics"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="uam-sitl", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module, helptext) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=helptext, description=helptext)
        importlib.import_module(module).add_arguments(p)
        p.set_defaults(_module=module)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return int(importlib.import_module(args._module).run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
