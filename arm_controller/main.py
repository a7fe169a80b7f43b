"""``uam-arm --instance I``: the arm controller process (Zenoh only, no MAVLink).

Options: ``--config FILE`` (sections ``[arm]`` and ``[control]``), ``--controller NAME`` (a name of
``uam_sitl.control.registry``: ismc, smc, pid or a plug-in's),
``--log-file``, ``--log-level`` and the common address options (``uam_sitl.contracts.instance``). Runs until
SIGINT/SIGTERM, then closes its Zenoh session and flushes its log.
"""

from __future__ import annotations

import argparse
import logging
import sys

from uam_sitl.contracts.config import ConfigError, load_config, with_overrides
from uam_sitl.contracts.instance import add_endpoint_arguments, endpoints_from_args
from uam_sitl.contracts.logutil import StopFlag, flush_logs, setup_logging
from uam_sitl.control import registry

from .config import ArmConfig
from .law import build_joint_law as build_from_config

STATUS_PERIOD_S = 10.0  # wall-clock period of the counters line in the log


def control_config(controller: str, config_path=None):
    """The ``[control]`` section of ``config_path`` (gains, plug-in parameters, internal model, limits)
    over the paper's defaults, with ``controller`` (a name of ``uam_sitl.control.registry``): the
    configuration the joint law starts from."""
    from uam_sitl.control.config import ControlConfig

    return with_overrides(load_config(config_path, ControlConfig, "control"), "--controller", controller=controller)


def build_joint_law(controller: str, config_path=None):
    """The joint control law for ``controller`` and the ``[control]`` section of ``config_path``
    (built by ``arm_controller.law.build_joint_law``)."""
    return build_from_config(control_config(controller, config_path))


def warm_up(law) -> None:
    """Run the law once on a resting arm and reset it: the compiled model kernels load on the first
    call (about 0.5 s), which must not delay the first answer of a lockstep run."""
    from uam_sitl.contracts.codec import ArmSetpoint, ArmState

    law.update(0, ArmState(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), None, ArmSetpoint(0, 0.0, 0.0))
    reset = getattr(law, "reset", None)
    if reset is not None:
        reset()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uam-arm", description="UAM arm controller: arm state -> joint torques (Zenoh)")
    add_endpoint_arguments(p)
    p.add_argument("--config", default=None, help="TOML file (sections [arm], [control])")
    p.add_argument("--controller", choices=registry.controller_names(), default=None,
                   help="joint law (default: config, else ismc; plug-ins: uam-sitl controllers)")
    p.add_argument("--log-file", default=None, help="also log to this file")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    ep = endpoints_from_args(args)
    log = setup_logging(f"arm-{ep.sysid}", args.log_level, args.log_file)
    try:
        cfg = with_overrides(load_config(args.config, ArmConfig, "arm"), "--controller", controller=args.controller)
        ccfg = control_config(cfg.controller, args.config)
        law = build_from_config(ccfg)
        warm_up(law)
    except ConfigError as exc:
        log.error("bad configuration: %s", exc)
        print(f"uam-arm: {exc}", file=sys.stderr)
        flush_logs()
        return 2
    stop = StopFlag().install()

    from .node import ArmNode

    node = ArmNode(cfg, ep, law, control=ccfg, build_law=build_from_config)
    try:
        with node:
            while not stop.wait(STATUS_PERIOD_S):
                log.info("counters %s", node.counters)
    finally:
        log.info("arm controller %d stopped (%s); counters %s", ep.sysid, stop.signal_name or "exit", node.counters)
        logging.shutdown()
    return 0


from uam_sitl.contracts.logutil import exit_process


def run_main() -> None:
    """Console-script entry (``uam-arm``): :func:`main`, then :func:`exit_process`."""
    exit_process(main())


if __name__ == "__main__":
    run_main()
