"""What the ground station needs from whoever starts stacks for ``uam-gcs paper --spawn``.

The ground station is a MAVLink client: it does not start processes itself. The orchestration layer
(``uam_sitl.orchestration.gcs``, the ``uam-gcs`` command) hands it a :class:`StackStarter`; run
without one (``python -m ground_station.main``), ``--spawn`` is refused with a message.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol

from uam_sitl.contracts.instance import Endpoints


@dataclass(frozen=True)
class StackRequest:
    """One fresh single-vehicle stack for one flight.

    controller: law name (the registry's); plant_args: the plant's ``uam-sim`` flags of the case
    (``uam_sitl.plant.uncertainty.plant_flags`` of ``uam_sitl.scenario.cases.plant_options``:
    disturbance, bias, payload, mismatch); speed: the plant's ``--speed`` text; config: TOML file given
    to every process (or None); run_dir: where its process logs go; ready_timeout_s: wall seconds for
    it to come up; mavlink_key: the signing key file its autopilot signs both links with (or None).
    """

    controller: str
    plant_args: tuple
    speed: str
    config: str | None
    run_dir: str
    ready_timeout_s: float
    mavlink_key: str | None = None


class RunningStack(Protocol):
    """A started, ready stack."""

    def endpoints(self, instance: int) -> Endpoints: ...

    def check_alive(self) -> None:
        """Raise RuntimeError naming the process (and its log tail) if one of the stack's died."""

    def peak_rss_mb(self) -> dict:
        """{process name: peak resident memory (MB)} of the live processes."""

    def cpu_seconds(self) -> dict:
        """{process name: CPU seconds used so far}."""

    def stop(self) -> dict:
        """Stop every process; {process name: exit code}."""


class StackStarter(Protocol):
    def prestart(self) -> None:
        """Start loading what stacks need (the fork-server template) while the caller imports."""

    def start(self, request: StackRequest, run_in: Callable) -> RunningStack:
        """Start a stack, its processes started through ``run_in(fn)`` (the caller's thread of the
        right priority), and wait until it is ready (raises on failure, stopping what it started)."""
