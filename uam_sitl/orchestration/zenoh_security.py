"""The onboard bus's credentials and access rules: one Zenoh user per role, one config file per process.

``uam-sitl up`` makes a :class:`Credentials` per run (:func:`generate`), writes it into the run folder
(:func:`write`, every file mode 0600 in a 0700 folder) and hands each process ``--zenoh-config FILE``;
``uam-sitl zenoh-credentials DIR`` writes the same set once for a stack spread over hosts
(docs/INTERFACES.md, "Bus roles, rules and files"). A file holds only the security part of a Zenoh
config; ``uam_sitl.contracts.bus.session_config`` puts the topology (mode, endpoints, scouting) over it.

Roles (Zenoh usernames): ``router``, ``plant`` (uam-sim), ``autopilot``, ``arm`` (uam-arm) and
``tools`` (the launcher's readiness check, ground-station tools, tests: observers). Authentication is
Zenoh's user/password (an HMAC of the password over a nonce; the password never crosses the link);
every listener (the router and each peer's own) refuses a connection without a known user and its
password. Access control (Zenoh ``access_control``, default deny) then lets each role put only its own
keys (:data:`PUTS`, :data:`TOKENS`); everyone declared may subscribe and query liveliness.

Zenoh's user/password check runs one way: the side that accepts a link learns the user of the side
that opened it, not the reverse. A peer's link opened towards the router or another peer of the stack
is therefore matched by the remote's Zenoh id, fixed per process here (:func:`process_zid`); a
duplicate id is refused by the node that already knows it.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import secrets
from dataclasses import dataclass, field
from pathlib import Path

ROUTER, PLANT, AUTOPILOT, ARM, TOOLS = "router", "plant", "autopilot", "arm", "tools"
BUS_ROLES = (ROUTER, PLANT, AUTOPILOT, ARM, TOOLS)
ROLE_OF_KIND = {"router": ROUTER, "sim": PLANT, "autopilot": AUTOPILOT, "arm": ARM}  # launcher kind -> role
KEY_PREFIX = "uam"  # uam_sitl.contracts.instance.Endpoints.key_prefix

# what each role alone may publish, per vehicle uam/S/... (docs/INTERFACES.md "Onboard bus")
PUTS = {
    PLANT: ("arm/state",),
    ARM: ("arm/torque", "arm/control_ack"),
    AUTOPILOT: ("vehicle/state", "arm/setpoint", "arm/control"),
}
TOKENS = {PLANT: ("alive/sim",), ARM: ("alive/arm",), AUTOPILOT: ("alive/autopilot",)}

# Zenoh access-control message kinds
_OBSERVE = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query", "query")
_EVERY_MESSAGE = ("put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                  "liveliness_token", "liveliness_query", "declare_liveliness_subscriber")

DICTIONARY = "usrpwd.txt"  # user:password lines, read by every listener
CA_CERT = "ca.pem"
PASSWORD_BYTES = 24
CERT_DAYS = 30


@dataclass(frozen=True)
class Tls:
    """PEM text of the run's CA and of each process's certificate and key (``{name: (cert, key)}``)."""

    ca_cert: str
    leaves: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Credentials:
    """One stack's bus secrets: a password per role, a Zenoh id per process, optional TLS material.

    processes: the process names that get a config of their own (``router``, ``sim-1``,
    ``autopilot-1``, ``arm-1``, ... and ``tools``); zids: ``{process: 32 hex digits}`` (``tools`` has
    none: several tool sessions may be open at once).
    """

    passwords: dict
    zids: dict
    processes: tuple
    tls: Tls | None = None


def role_of(process: str) -> str:
    """``sim-2`` -> ``plant``; ``router`` -> ``router``; ``tools`` -> ``tools``."""
    if process in (ROUTER, TOOLS):
        return process
    kind = process.rsplit("-", 1)[0]
    if kind not in ROLE_OF_KIND:
        raise ValueError(f"no bus role for process {process!r}")
    return ROLE_OF_KIND[kind]


def process_names(instances: int, kinds=("sim", "autopilot", "arm")) -> tuple:
    """The processes of a stack of ``instances`` vehicles that hold a config of their own."""
    return (ROUTER,) + tuple(f"{k}-{i + 1}" for i in range(instances) for k in kinds) + (TOOLS,)


def generate(instances: int = 1, *, tls: bool = False, hosts: tuple = ()) -> Credentials:
    """Fresh random credentials for ``instances`` vehicles; with ``tls`` a CA and a certificate per
    process valid for loopback and ``hosts`` (addresses or names the router is reached at)."""
    processes = process_names(instances)
    passwords = {role: secrets.token_urlsafe(PASSWORD_BYTES) for role in BUS_ROLES}
    zids = {p: process_zid() for p in processes if p != TOOLS}
    return Credentials(passwords, zids, processes, make_tls(processes, hosts) if tls else None)


def process_zid() -> str:
    """A random Zenoh id (16 bytes, hex; never all zero)."""
    return "1" + secrets.token_hex(15) + "1"


# --- access control ---------------------------------------------------------------------------------------

def _keys(suffixes) -> list:
    return [f"{KEY_PREFIX}/*/{s}" for s in suffixes]


def access_control(creds: Credentials) -> dict:
    """The ``access_control`` section every node of the stack holds (router and peers alike).

    Ingress is what the rules guard: a remote may put, and declare liveliness tokens on, only its
    role's keys, and reply only to liveliness queries on its own tokens; every declared role may
    subscribe and query. Links opened by this node are matched by the remote's Zenoh id; the router
    forwards what the others put, so its links may carry everything. Egress is open to every link
    that exists: a link exists only with a node that passed authentication.
    """
    everything = [f"{KEY_PREFIX}/**"]
    rules = [
        {"id": "observe", "permission": "allow", "flows": ["ingress"], "messages": list(_OBSERVE),
         "key_exprs": everything},
        {"id": "send", "permission": "allow", "flows": ["egress"], "messages": list(_EVERY_MESSAGE),
         "key_exprs": everything},
        {"id": "forward", "permission": "allow", "flows": ["ingress"], "messages": list(_EVERY_MESSAGE),
         "key_exprs": everything},
    ]
    # the router only accepts links, so it is known by its id alone, never by its user
    subjects = [{"id": "anyone"}, {"id": "user-tools", "usernames": [TOOLS]}]
    policies = [{"id": "send", "rules": ["send"], "subjects": ["anyone"]},
                {"id": "tools", "rules": ["observe"], "subjects": ["user-tools"]}]
    router_zids = [z for p, z in creds.zids.items() if p == ROUTER]
    if router_zids:
        subjects.append({"id": "zid-router", "zids": router_zids})
        policies.append({"id": "zid-router", "rules": ["forward"], "subjects": ["zid-router"]})
    for role in (PLANT, AUTOPILOT, ARM):
        own = {"id": f"own-{role}", "permission": "allow", "flows": ["ingress"],
               "messages": ["put", "delete"], "key_exprs": _keys(PUTS[role])}
        token = {"id": f"token-{role}", "permission": "allow", "flows": ["ingress"],
                 "messages": ["liveliness_token", "reply"], "key_exprs": _keys(TOKENS[role])}
        rules += [own, token]
        subjects.append({"id": f"user-{role}", "usernames": [role]})
        policies.append({"id": f"user-{role}", "rules": ["observe", own["id"], token["id"]],
                         "subjects": [f"user-{role}"]})
        zids = [z for p, z in creds.zids.items() if p != ROUTER and role_of(p) == role]
        if zids:
            subjects.append({"id": f"zid-{role}", "zids": zids})
            policies.append({"id": f"zid-{role}", "rules": ["observe", own["id"], token["id"]],
                             "subjects": [f"zid-{role}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def session_security(creds: Credentials, process: str, folder: Path, *, role: str | None = None) -> dict:
    """The security part of ``process``'s Zenoh config (what its ``--zenoh-config`` file holds).

    ``folder`` is where :func:`write` puts the dictionary and certificates (absolute paths in the
    config). ``role`` overrides the user of a ``tools``-like client config (tests acting as a role).
    A ``tools`` config is a client without the dictionary: it opens links to the router only and
    cannot learn another role's password.
    """
    folder = Path(folder).resolve()
    user = role or role_of(process)
    usrpwd = {"user": user, "password": creds.passwords[user]}
    out: dict = {}
    if process == TOOLS:
        out["mode"] = "client"
    else:
        usrpwd["dictionary_file"] = str(folder / DICTIONARY)
        out["id"] = creds.zids[process]
        out["access_control"] = access_control(creds)
    out["transport"] = {"auth": {"usrpwd": usrpwd}}
    if creds.tls is not None:
        cert, key = _leaf_paths(folder, process)
        out["transport"]["link"] = {"tls": {
            "root_ca_certificate": str(folder / CA_CERT),
            "listen_certificate": str(cert), "listen_private_key": str(key),
            "connect_certificate": str(cert), "connect_private_key": str(key),
            "enable_mtls": True, "verify_name_on_connect": True,
        }}
    return out


def dictionary_text(creds: Credentials) -> str:
    return "".join(f"{role}:{creds.passwords[role]}\n" for role in BUS_ROLES)


# --- files ------------------------------------------------------------------------------------------------

def config_path(folder: Path, process: str) -> Path:
    return Path(folder) / f"{process}.json"


def _leaf_paths(folder: Path, process: str) -> tuple[Path, Path]:
    return Path(folder) / f"{process}.crt.pem", Path(folder) / f"{process}.key.pem"


def _write_private(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` readable by its owner only (created 0600, never wider)."""
    path.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(text)


def write(creds: Credentials, folder: Path, processes=None) -> dict:
    """Write the dictionary, the TLS files and the config of each of ``processes`` (default all)
    into ``folder`` (created 0700). Returns ``{process: config path}``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    os.chmod(folder, 0o700)
    _write_private(folder / DICTIONARY, dictionary_text(creds))
    out = {}
    for process in processes or creds.processes:
        if creds.tls is not None:
            _write_private(folder / CA_CERT, creds.tls.ca_cert)
            cert, key = creds.tls.leaves[process]
            cert_path, key_path = _leaf_paths(folder, process)
            _write_private(cert_path, cert)
            _write_private(key_path, key)
        path = config_path(folder, process)
        _write_private(path, json.dumps(session_security(creds, process, folder), indent=2) + "\n")
        out[process] = path
    return out


def write_role_client(creds: Credentials, folder: Path, role: str, path: Path) -> Path:
    """A client config with ``role``'s user and password (no Zenoh id, no dictionary) at ``path``:
    a tool, or a test, that acts as that role through the router."""
    security = session_security(creds, TOOLS, folder, role=role)
    _write_private(Path(path), json.dumps(security, indent=2) + "\n")
    return Path(path)


# --- TLS ----------------------------------------------------------------------------------------------

def make_tls(processes, hosts=()) -> Tls:
    """A CA and one certificate per process (CN = process name), each valid for 127.0.0.1,
    localhost and ``hosts``, for server and client authentication (mutual TLS)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = datetime.datetime.now(datetime.timezone.utc)
    later = now + datetime.timedelta(days=CERT_DAYS)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "uam-sitl bus CA")])
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name).public_key(ca_key.public_key())
          .serial_number(x509.random_serial_number()).not_valid_before(now).not_valid_after(later)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                       content_commitment=False, key_encipherment=False, data_encipherment=False,
                                       key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    names = [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
    for host in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))

    def pem_key(key) -> str:
        return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                 serialization.NoEncryption()).decode()

    leaves = {}
    for process in processes:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder()
                .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, process)]))
                .issuer_name(ca_name).public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(now).not_valid_after(later)
                .add_extension(x509.SubjectAlternativeName(names), critical=False)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                      ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
                .sign(ca_key, hashes.SHA256()))
        leaves[process] = (cert.public_bytes(serialization.Encoding.PEM).decode(), pem_key(key))
    return Tls(ca.public_bytes(serialization.Encoding.PEM).decode(), leaves)


# --- uam-sitl zenoh-credentials DIR ---------------------------------------------------------------------

def add_arguments(parser) -> None:
    parser.add_argument("folder", metavar="DIR", help="where to write the files (created mode 0700)")
    parser.add_argument("--instances", "-n", type=int, default=1, help="vehicles of the stack (default 1)")
    parser.add_argument("--tls", action="store_true",
                        help="also a CA and a certificate per process (then: uam-sitl up --zenoh-tls)")
    parser.add_argument("--hosts", default="", metavar="ADDR[,ADDR...]",
                        help="with --tls: the addresses or names the router is reached at (its certificate "
                             "names them; loopback always)")


def run(args) -> int:
    """Write one stack's credentials into ``args.folder`` and say which host needs which files."""
    if not 1 <= args.instances <= 254:
        print(f"uam-sitl zenoh-credentials: --instances must be 1..254, got {args.instances}")
        return 2
    hosts = tuple(h.strip() for h in args.hosts.split(",") if h.strip())
    creds = generate(args.instances, tls=args.tls, hosts=hosts)
    files = write(creds, Path(args.folder))
    shared = [DICTIONARY] + ([CA_CERT] if args.tls else [])
    print(f"wrote the bus credentials of {args.instances} vehicle(s) into {args.folder} (mode 0600):")
    for process, path in files.items():
        own = [path.name] + ([f"{process}.crt.pem", f"{process}.key.pem"] if args.tls else [])
        needs = own + (shared if process != TOOLS else shared[1:])
        print(f"  {process:<12} {role_of(process):<9} {' '.join(needs)}")
    print("copy each host the files of its processes (same folder path) and pass "
          f"uam-sitl up --role ... --zenoh-credentials {args.folder}" + (" --zenoh-tls" if args.tls else ""))
    return 0
