"""MAVLink 2 message signing: the key file, the 48-bit timestamp and a checking parser (INTERFACES.md,
"MAVLink signing and rate limits").

The key file holds one passphrase on one line: ``uam-sitl keygen`` writes 32 random bytes as 64 hex
characters, mode 0600. The 32-byte signing secret is SHA-256 of the passphrase's ASCII text, as
MAVProxy (``signing key PASSPHRASE``), QGroundControl and Mission Planner derive theirs, so each of
them signs with the same secret when given the file's text.

A signed frame carries a link id, a 48-bit timestamp (10 us units since 2015-01-01 00:00 UTC) and the
first 6 bytes of SHA-256(secret + header + payload + CRC + link id + timestamp).
:class:`SigningMAVLink` checks them as the signing specification asks, which pymavlink's own
``MAVLink.check_signature`` does not fully do:

* the signature is checked *before* the timestamp is remembered: pymavlink stores the timestamp of a
  frame whose signature is wrong, so one forged frame stamped 2^48 - 1 made every later genuine frame
  of that stream a "replay" (a denial of service by anyone without the key), and a flood of forged
  frames of random (link id, system, component) grew its table without bound;
* a frame is a replay when its timestamp is not newer than the last accepted one of the same
  (link id, system id, component id) stream; a stream not seen before is accepted when its timestamp
  is at most one minute older than our own clock (pymavlink's rule, kept);
* our own timestamp follows the wall clock (never below it) besides the +1 per frame sent, so frames
  replayed from an earlier run are older than a minute once the clock has moved on;
* each refusal is counted by its reason (unsigned, bad signature, replay, stale new stream).

Unsigned frames are accepted only of :data:`UNSIGNED_ALLOWED` (the specification's RADIO_STATUS, which
radios inject). No I/O here except :func:`read_key_file` and :func:`write_key_file`.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import stat
import time
from dataclasses import dataclass
from pathlib import Path

from .mav import mavlink

EPOCH_2015_UNIX_S = 1_420_070_400  # 2015-01-01 00:00:00 UTC, the signing timestamp's origin
TICKS_PER_S = 100_000  # the timestamp counts 10 us
NEW_STREAM_MAX_AGE_TICKS = 60 * TICKS_PER_S  # a new stream may be at most a minute behind our clock
KEY_FILE_MODE = 0o600
PASSPHRASE_BYTES = 32  # uam-sitl keygen: this many random bytes, written as hex
MIN_PASSPHRASE_CHARS = 16
UNSIGNED_ALLOWED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS})
SIGNATURE_REFUSED = "Invalid signature"  # pymavlink's reason of a MAVLink_bad_data the check refused

# the counters of SigningMAVLink.signing_counters, by verdict
VERDICTS = ("good", "unsigned", "unsigned_allowed", "bad_signature", "replay", "stale_stream")


class KeyFileError(ValueError):
    """A key file that cannot be read or does not hold a usable passphrase; the message says which."""


@dataclass(frozen=True)
class SigningKey:
    """A passphrase and the 32-byte secret derived from it (SHA-256 of its ASCII text)."""

    passphrase: str
    secret: bytes

    @classmethod
    def from_passphrase(cls, passphrase: str) -> "SigningKey":
        return cls(passphrase, secret_from_passphrase(passphrase))

    def __repr__(self) -> str:  # never print the secret
        return "SigningKey(<hidden>)"


def secret_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte signing secret of ``passphrase``: SHA-256 of its ASCII text (MAVProxy's rule)."""
    return hashlib.sha256(passphrase.encode("ascii")).digest()


def check_passphrase(text: str, where: str = "passphrase") -> str:
    """``text`` stripped; KeyFileError unless printable ASCII, no blanks, at least MIN_PASSPHRASE_CHARS."""
    p = text.strip()
    if not p.isascii() or not p.isprintable() or any(c.isspace() for c in p):
        raise KeyFileError(f"{where}: the passphrase must be one word of printable ASCII")
    if len(p) < MIN_PASSPHRASE_CHARS:
        raise KeyFileError(f"{where}: the passphrase has {len(p)} characters, at least {MIN_PASSPHRASE_CHARS} needed "
                           f"(uam-sitl keygen FILE writes one)")
    return p


def new_passphrase() -> str:
    """A fresh passphrase: PASSPHRASE_BYTES random bytes (``secrets``) as hex."""
    return secrets.token_hex(PASSPHRASE_BYTES)


def write_key_file(path, *, force: bool = False) -> SigningKey:
    """Write a new passphrase to ``path`` (mode 0600, created so: never readable by others, not even
    briefly); FileExistsError if it exists and not ``force``."""
    p = Path(path)
    passphrase = new_passphrase()
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if force else os.O_EXCL)
    fd = os.open(p, flags, KEY_FILE_MODE)
    try:
        os.fchmod(fd, KEY_FILE_MODE)  # an existing file overwritten with --force keeps no wider mode
        os.write(fd, (passphrase + "\n").encode("ascii"))
    finally:
        os.close(fd)
    return SigningKey.from_passphrase(passphrase)


def read_key_file(path) -> SigningKey:
    """The key of key file ``path``; KeyFileError naming the file and what is wrong with it."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise KeyFileError(f"key file {p}: {exc.strerror or exc}") from None
    if len(raw) > 4096:
        raise KeyFileError(f"key file {p}: {len(raw)} bytes, not a passphrase (uam-sitl keygen FILE writes one)")
    try:
        text = raw.decode("ascii")
    except UnicodeDecodeError:
        raise KeyFileError(f"key file {p}: not ASCII text") from None
    return SigningKey.from_passphrase(check_passphrase(text, f"key file {p}"))


def key_file_too_open(path) -> bool:
    """True when group or others may read key file ``path`` (the caller warns)."""
    try:
        return bool(os.stat(path).st_mode & (stat.S_IRWXG | stat.S_IRWXO))
    except OSError:
        return False


def signing_timestamp(unix_s: float | None = None) -> int:
    """The signing timestamp of Unix time ``unix_s`` (default now): 10 us units since 2015-01-01 UTC."""
    now = time.time() if unix_s is None else unix_s
    return int(max(0.0, now - EPOCH_2015_UNIX_S) * TICKS_PER_S)


def frame_signature(secret: bytes, frame: bytes) -> bytes:
    """The 6-byte signature of a signed frame ``frame`` (its last 6 bytes are the signature itself)."""
    return hashlib.sha256(secret + bytes(frame[:-6])).digest()[:6]


def frame_link_and_timestamp(frame: bytes) -> tuple[int, int]:
    """(link id, 48-bit timestamp) of a signed frame (the 13 bytes before its end, less the signature)."""
    link_id = frame[-13]
    timestamp = int.from_bytes(bytes(frame[-12:-6]), "little")
    return link_id, timestamp


class SigningMAVLink(mavlink.MAVLink):
    """A pymavlink MAVLink encoder/decoder that signs what it packs and checks what it parses as the
    module docstring says. ``secret`` None: no signing (the plain pymavlink behaviour).

    Signed frames accepted are marked by pymavlink (``msg.get_signed()``). ``signing_counters`` holds
    the count of each verdict (:data:`VERDICTS`); ``last_refusal`` the verdict of the last refused frame.
    """

    def __init__(self, file, srcSystem: int = 0, srcComponent: int = 0, *, secret: bytes | None = None,
                 link_id: int = 0) -> None:
        super().__init__(file, srcSystem=srcSystem, srcComponent=srcComponent)
        self.robust_parsing = True  # bad frames are dropped and counted, never raised
        self.signing_counters = {v: 0 for v in VERDICTS}
        self.last_refusal: str | None = None
        self._signed_refusal = False  # the frame being decoded was signed and refused by check_signature
        self.set_secret(secret, link_id=link_id)

    @property
    def signed(self) -> bool:
        return self.signing.secret_key is not None

    def set_secret(self, secret: bytes | None, *, link_id: int | None = None, timestamp: int = 0) -> None:
        """Sign and check with ``secret`` (32 bytes; None: stop signing). Known streams are forgotten
        on a new secret; our clock never goes back."""
        s = self.signing
        if secret is None:
            s.secret_key, s.sign_outgoing, s.allow_unsigned_callback = None, False, None
            return
        if len(secret) != 32:
            raise ValueError(f"a MAVLink signing secret has 32 bytes, got {len(secret)}")
        if s.secret_key != bytes(secret):
            s.stream_timestamps = {}
        s.secret_key = bytes(secret)
        s.sign_outgoing = True
        s.allow_unsigned_callback = self._allow_unsigned
        if link_id is not None:
            s.link_id = int(link_id) & 0xFF
        s.timestamp = max(s.timestamp, int(timestamp), signing_timestamp())

    def follow_clock(self, unix_s: float | None = None) -> None:
        """Our timestamp, at least the wall clock's (before packing: a fresh receiver takes our frames)."""
        if self.signed:
            self.signing.timestamp = max(self.signing.timestamp, signing_timestamp(unix_s))

    def _refuse(self, verdict: str) -> bool:
        self.signing_counters[verdict] += 1
        self.last_refusal = verdict
        self._signed_refusal = True
        return False

    def check_signature(self, msgbuf, srcSystem: int, srcComponent: int) -> bool:
        """pymavlink's hook for a signed frame: signature first, then the stream's timestamp."""
        s = self.signing
        if not hmac.compare_digest(frame_signature(s.secret_key, msgbuf), bytes(msgbuf[-6:])):
            return self._refuse("bad_signature")
        link_id, timestamp = frame_link_and_timestamp(msgbuf)
        stream = (link_id, srcSystem, srcComponent)
        last = s.stream_timestamps.get(stream)
        if last is not None and timestamp <= last:
            return self._refuse("replay")
        if last is None and timestamp + NEW_STREAM_MAX_AGE_TICKS < s.timestamp:
            return self._refuse("stale_stream")
        s.stream_timestamps[stream] = timestamp
        s.timestamp = max(s.timestamp, timestamp)
        self.signing_counters["good"] += 1
        self._signed_refusal = False
        return True

    def _allow_unsigned(self, _mav, msg_id: int) -> bool:
        """pymavlink's callback for a frame unsigned or refused above: only UNSIGNED_ALLOWED pass."""
        was_signed, self._signed_refusal = self._signed_refusal, False
        allowed = msg_id in UNSIGNED_ALLOWED
        if allowed:
            self.signing_counters["unsigned_allowed"] += 1
        elif not was_signed:
            self.signing_counters["unsigned"] += 1
            self.last_refusal = "unsigned"
        return allowed


def new_signing_mavlink(sysid: int, compid: int, key: SigningKey | None, link_id: int = 0,
                        file=None) -> SigningMAVLink:
    """A MAVLink 2 encoder/decoder with our ids, signing and checking with ``key`` (None: unsigned)."""
    return SigningMAVLink(file, sysid, compid, secret=None if key is None else key.secret, link_id=link_id)


def is_disable_request(secret_key, initial_timestamp: int) -> bool:
    """SETUP_SIGNING with an all-zero key and timestamp 0 means "stop signing" (the specification)."""
    return int(initial_timestamp) == 0 and not any(bytes(secret_key))
