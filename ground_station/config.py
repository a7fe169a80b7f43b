"""Configuration of the ground station (``[gcs]`` section of a TOML file).

Every wait of the ground station is bounded by one of these wall-clock limits (the ground station
lives on wall time, INTERFACES.md "Time"); all *flight* timing comes from the vehicle's sim time.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class GcsConfig:
    """Ground-station settings. Durations named ``*_s`` are wall-clock seconds (bounds on waits)."""

    heartbeat_timeout_s: float = 20.0  # first HEARTBEAT of the vehicle (component 1)
    health_timeout_s: float = 20.0  # SYS_STATUS showing every required sensor healthy + prearm ok
    command_ack_timeout_s: float = 1.0  # one try of a COMMAND_LONG / PARAM_SET / mission message
    command_in_progress_timeout_s: float = 5.0  # after an IN_PROGRESS ack
    retries: int = 4  # tries of one command / parameter / mission message before giving up
    mode_timeout_s: float = 5.0  # HEARTBEAT confirming a mode or arming state
    flight_timeout_s: float = 600.0  # the whole 50 s sequence (bound for --speed 1 runs too)
    land_timeout_s: float = 120.0  # NAV_LAND until the vehicle reports disarmed
    stall_timeout_s: float = 10.0  # no telemetry at all for this long during a flight: fail
    telemetry_interval_us: int = 10_000  # SET_MESSAGE_INTERVAL for the recorded streams (= sim step)
    acceptance_radius_m: float = 1000.0  # waypoints are "reached" at once: the delays set the timing
    socket_rcvbuf_bytes: int = 4 * 1024 * 1024  # UDP receive buffer: --speed max telemetry bursts
    # Arm only once the vehicle's telemetry shows this much sim time since its boot (0 = at once).
    # Flights armed in the stack's first ~0.3 sim s were seen to lift off a few steps later or earlier
    # from run to run (start-up of the lockstep); from 1 s on, the first 10 s were identical.
    arm_not_before_s: float = 1.0
    # Niceness of the ground station's flying thread (0 = as started, up to 19): it only reads
    # telemetry, so the lockstep processes it records go first on a busy machine (priority.py).
    recording_niceness: int = 10
    # Processes that draw the figures (plots.FigurePool; 0 = one per CPU, 1 = in the ground station).
    figure_workers: int = 0

    def __post_init__(self) -> None:
        for name in ("heartbeat_timeout_s", "health_timeout_s", "command_ack_timeout_s",
                     "command_in_progress_timeout_s", "mode_timeout_s", "flight_timeout_s",
                     "land_timeout_s", "stall_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.retries < 1:
            raise ValueError(f"retries must be >= 1, got {self.retries}")
        if not self.arm_not_before_s >= 0:
            raise ValueError(f"arm_not_before_s must be >= 0, got {self.arm_not_before_s}")
        if not 0 <= self.recording_niceness <= 19:
            raise ValueError(f"recording_niceness must be in 0..19, got {self.recording_niceness}")
        if self.figure_workers < 0:
            raise ValueError(f"figure_workers must be >= 0, got {self.figure_workers}")
        if self.telemetry_interval_us <= 0:
            raise ValueError(f"telemetry_interval_us must be > 0, got {self.telemetry_interval_us}")
