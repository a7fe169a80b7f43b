"""Ports, system ids and Zenoh keys of one vehicle instance: the single place they are computed.

Instance ``i`` counts from 0 and has MAVLink system id ``S = i + 1`` (INTERFACES.md). Every address
can be overridden (tests run several stacks side by side on free ports; the parts of one stack may
run on different hosts, INTERFACES.md "Across hosts").

Addresses: ``host`` is the plant's (the plant listens there, the autopilot connects there, and by
default the autopilot sends its GCS and API streams there too); ``gcs_host`` / ``api_host`` are
where the autopilot sends those streams when they go elsewhere; ``udp_bind`` is the local address
of the autopilot's two UDP sockets; ``zenoh_router`` the router every process connects to, and
``zenoh_config`` the process's bus credentials and access rules (``uam_sitl.contracts.bus``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

SIM_TCP_BASE = 4560  # plant <-> autopilot, PX4 simulator API; plant listens on 4560 + i
GCS_PORT = 14550  # ground station listens (udpin); autopilot sends here
GCS_LOCAL_BASE = 18570  # autopilot's local port for the GCS link: 18570 + i
API_REMOTE_BASE = 14540  # offboard API client (MAVSDK) listens on 14540 + i
API_LOCAL_BASE = 14580  # autopilot's local port for the API link: 14580 + i
ZENOH_ROUTER = "tcp/127.0.0.1:7447"
LOOPBACK = "127.0.0.1"


@dataclass(frozen=True)
class Endpoints:
    """Every address of one instance. Frozen: derive variants with ``dataclasses.replace``."""

    instance: int
    host: str = LOOPBACK
    sim_port: int = SIM_TCP_BASE
    gcs_port: int = GCS_PORT
    gcs_local_port: int = GCS_LOCAL_BASE
    api_port: int = API_REMOTE_BASE
    api_local_port: int = API_LOCAL_BASE
    zenoh_router: str = ZENOH_ROUTER
    key_prefix: str = "uam"
    gcs_host: str | None = None  # None: ``host``
    api_host: str | None = None  # None: ``host``
    udp_bind: str | None = None  # None: ``host`` if it is loopback, else every interface
    zenoh_config: str | None = None  # the process's bus credentials file (--zenoh-config); None: an open bus

    @property
    def sysid(self) -> int:
        return self.instance + 1

    # --- MAVLink addresses -------------------------------------------------------------------------
    @property
    def gcs_target(self) -> tuple[str, int]:
        """(host, UDP port) the autopilot sends its ground-station stream to."""
        return (self.gcs_host or self.host, self.gcs_port)

    @property
    def api_target(self) -> tuple[str, int]:
        """(host, UDP port) the autopilot sends its offboard-API stream to."""
        return (self.api_host or self.host, self.api_port)

    @property
    def udp_bind_host(self) -> str:
        """Local address of the autopilot's GCS and API sockets: loopback stays loopback; with the
        plant on another host (``--host sim`` in docker/compose.yaml) every interface."""
        if self.udp_bind:
            return self.udp_bind
        return self.host if is_loopback(self.host) else "0.0.0.0"

    # --- Zenoh keys (INTERFACES.md "Onboard bus") ---------------------------------------------
    @property
    def ns(self) -> str:
        return f"{self.key_prefix}/{self.sysid}"

    @property
    def key_arm_state(self) -> str:
        return f"{self.ns}/arm/state"

    @property
    def key_arm_torque(self) -> str:
        return f"{self.ns}/arm/torque"

    @property
    def key_arm_setpoint(self) -> str:
        return f"{self.ns}/arm/setpoint"

    @property
    def key_vehicle_state(self) -> str:
        return f"{self.ns}/vehicle/state"

    @property
    def key_arm_control(self) -> str:
        return f"{self.ns}/arm/control"

    @property
    def key_arm_control_ack(self) -> str:
        return f"{self.ns}/arm/control_ack"

    def key_alive(self, process: str) -> str:
        """Liveliness token key of ``process`` (``sim``, ``autopilot``, ``arm``)."""
        return f"{self.ns}/alive/{process}"


def is_loopback(host: str) -> bool:
    return host.startswith("127.") or host == "localhost"


def split_endpoint(endpoint: str) -> tuple[str, str, int]:
    """``"tcp/127.0.0.1:7447"`` -> ``("tcp", "127.0.0.1", 7447)``; ValueError naming it otherwise."""
    proto, sep, rest = endpoint.partition("/")
    host, colon, port = rest.rpartition(":")
    if not (sep and colon and host and port.isdigit() and 0 < int(port) < 65536):
        raise ValueError(f"a Zenoh endpoint is PROTO/ADDR:PORT (e.g. {ZENOH_ROUTER}), got {endpoint!r}")
    return proto, host.strip("[]"), int(port)


def endpoints(instance: int, *, port_offset: int = 0, **overrides) -> Endpoints:
    """Default endpoints of ``instance``; ``port_offset`` shifts every port (parallel test stacks),
    ``overrides`` replace single fields (e.g. ``sim_port=...``, ``zenoh_router=...``)."""
    if instance < 0 or instance > 253:
        raise ValueError(f"instance must be 0..253 (MAVLink system id 1..254), got {instance}")
    ep = Endpoints(
        instance=instance,
        sim_port=SIM_TCP_BASE + instance + port_offset,
        gcs_port=GCS_PORT + port_offset,
        gcs_local_port=GCS_LOCAL_BASE + instance + port_offset,
        api_port=API_REMOTE_BASE + instance + port_offset,
        api_local_port=API_LOCAL_BASE + instance + port_offset,
    )
    overrides = {k: v for k, v in overrides.items() if v is not None}
    return replace(ep, **overrides) if overrides else ep


def add_endpoint_arguments(parser) -> None:
    """The command-line options every process shares for its addresses."""
    parser.add_argument("--instance", "-i", type=int, default=0, help="vehicle instance (sysid = I + 1)")
    parser.add_argument("--port-offset", type=int, default=0, help="shift every port by this much")
    parser.add_argument("--host", default=None,
                        help="address of the plant: it listens there, the autopilot connects there and sends its "
                             "GCS/API streams there unless --gcs-host/--api-host say otherwise (default 127.0.0.1)")
    parser.add_argument("--sim-port", type=int, default=None, help="PX4 simulator TCP port (default 4560+I)")
    parser.add_argument("--gcs-port", type=int, default=None, help="ground station UDP port (default 14550)")
    parser.add_argument("--api-port", type=int, default=None, help="offboard API UDP port (default 14540+I)")
    parser.add_argument("--gcs-host", default=None, help="host the autopilot sends its GCS stream to (default --host)")
    parser.add_argument("--api-host", default=None,
                        help="host the autopilot sends its offboard API stream to (default --host)")
    parser.add_argument("--udp-bind", default=None,
                        help="local address of the autopilot's UDP sockets (default --host if loopback, else 0.0.0.0)")
    parser.add_argument("--zenoh", dest="zenoh_router", default=None,
                        help=f"Zenoh router endpoint (default {ZENOH_ROUTER})")
    parser.add_argument("--zenoh-config", default=None, metavar="FILE",
                        help="this process's Zenoh security config: credentials, access rules, TLS "
                             "(uam-sitl up writes one per process; uam-sitl zenoh-credentials for several hosts)")


def endpoints_from_args(args) -> Endpoints:
    return endpoints(
        args.instance,
        port_offset=args.port_offset,
        host=args.host,
        sim_port=args.sim_port,
        gcs_port=args.gcs_port,
        api_port=args.api_port,
        zenoh_router=args.zenoh_router,
        gcs_host=args.gcs_host,
        api_host=args.api_host,
        udp_bind=args.udp_bind,
        zenoh_config=getattr(args, "zenoh_config", None),
    )
