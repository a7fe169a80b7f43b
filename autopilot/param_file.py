"""``@PARAM/param.pck``: the whole parameter list as one packed file, for MAVLink FTP (pure functions).

MAVProxy (``param`` module) and other ArduPilot-aware ground stations download the parameter list as
this one file over MAVLink FTP instead of one PARAM_VALUE per parameter. The format is ArduPilot's
(``libraries/AP_Filesystem/README.md``, decoded by MAVProxy's ``lib/param_ftp.py``); all of it is
little-endian:

* header, 6 bytes: ``magic`` u16 (0x671b, or 0x671c when defaults are included), ``num_params`` u16
  (entries in this file), ``total_params`` u16 (parameters the vehicle has);
* then one entry per parameter, in the store's order (entry k has PARAM_VALUE's ``param_index``
  ``start + k``):

  - byte 0: ``type`` in bits 0-3 (1 INT8, 2 INT16, 3 INT32, 4 FLOAT), ``flags`` in bits 4-7 (bit 0:
    a default value follows the value);
  - byte 1: ``common_len`` in bits 0-3 (leading name bytes shared with the previous entry's name,
    0..15), ``name_len - 1`` in bits 4-7 (the name bytes that follow, 1..16);
  - the ``name_len`` name bytes, the value (4 bytes: i32 or IEEE float32), and with flag bit 0 the
    default in the same type.

A reader skips zero bytes before an entry. ArduPilot pads with them so that a value never straddles
two FTP read blocks of a file it generates lazily, read by read; this vehicle packs the file once
when a session opens it and serves every read of that session from those bytes, so no value can be
split between two versions and no padding is written.

The path may carry a query, as ArduPilot's: ``@PARAM/param.pck?withdefaults=1&start=N&count=C``
(defaults included for the parameters not at their default; entries from index N on; at most C of
them, 0 = all). Unknown keys are ignored.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Sequence

from uam_sitl.contracts.mav import mavlink

PATH = "@PARAM/param.pck"
MAGIC = 0x671B
MAGIC_WITH_DEFAULTS = 0x671C
HEADER = struct.Struct("<HHH")  # magic, num_params, total_params
FLAG_DEFAULT = 0x1

# MAV_PARAM_TYPE -> (packed type code, struct format of one value)
PACKED_TYPES = {
    mavlink.MAV_PARAM_TYPE_INT32: (3, "<i"),
    mavlink.MAV_PARAM_TYPE_REAL32: (4, "<f"),
}
MAX_NAME = 16  # MAVLink param_id length
MAX_COMMON = 15  # 4 bits
MAX_INDEX = 0xFFFF  # header counts are u16


@dataclass(frozen=True)
class ParamEntry:
    """One parameter as packed: id, MAV_PARAM_TYPE (INT32/REAL32), value and default (int for INT32)."""

    name: str
    param_type: int
    value: float
    default: float


@dataclass(frozen=True)
class ParamFileQuery:
    """What a request for the file asks for: defaults included, first index, count (0 = all)."""

    with_defaults: bool = False
    start: int = 0
    count: int = 0


def parse_path(path: str) -> ParamFileQuery | None:
    """The query of ``path`` when it names the parameter file, None when it names another file.

    Raises ValueError for a query this file cannot answer (a value that is not a number,
    ``withdefaults`` other than 0/1, ``start``/``count`` beyond u16)."""
    name, sep, query = path.partition("?")
    if name != PATH:
        return None
    fields = {}
    for item in query.split("&") if sep else ():
        key, _, text = item.partition("=")
        if key in ("withdefaults", "start", "count"):
            if not text.isdigit():
                raise ValueError(f"{key}={text!r} is not a non-negative integer")
            fields[key] = int(text)
    if fields.get("withdefaults", 0) > 1:
        raise ValueError("withdefaults must be 0 or 1")
    if any(fields.get(k, 0) >= MAX_INDEX for k in ("start", "count")):
        raise ValueError(f"start and count must be below {MAX_INDEX}")
    return ParamFileQuery(bool(fields.get("withdefaults", 0)), fields.get("start", 0), fields.get("count", 0))


def _common_prefix(a: bytes, b: bytes) -> int:
    n = 0
    for x, y in zip(a, b):
        if x != y:
            break
        n += 1
    return n


def pack(entries: Sequence[ParamEntry], query: ParamFileQuery = ParamFileQuery()) -> bytes:
    """The packed file of ``entries`` (every parameter of the vehicle, in index order) for ``query``.

    Raises ValueError when ``query.start`` is not below the number of parameters (ArduPilot refuses
    that read too), when there are more than 65534 parameters, for a name that is not 1..16 ASCII
    characters or a type other than INT32/REAL32."""
    total = len(entries)
    if total >= MAX_INDEX:
        raise ValueError(f"{total} parameters do not fit the u16 counts")
    if query.start >= total:
        raise ValueError(f"start {query.start} is not below the {total} parameters")
    chosen = entries[query.start:]
    if query.count:
        chosen = chosen[:query.count]
    out = bytearray(HEADER.pack(MAGIC_WITH_DEFAULTS if query.with_defaults else MAGIC, len(chosen), total))
    previous = b""
    for e in chosen:
        name = e.name.encode("ascii")
        if not 0 < len(name) <= MAX_NAME:
            raise ValueError(f"parameter id {e.name!r} must have 1..{MAX_NAME} characters")
        if e.param_type not in PACKED_TYPES:
            raise ValueError(f"{e.name}: MAV_PARAM_TYPE {e.param_type} is not INT32 or REAL32")
        code, fmt = PACKED_TYPES[e.param_type]
        common = min(_common_prefix(previous, name), MAX_COMMON, len(name) - 1)  # at least one name byte
        rest = name[common:]
        value = struct.pack(fmt, e.value)
        add_default = query.with_defaults and struct.pack(fmt, e.default) != value
        out += bytes([code | ((FLAG_DEFAULT if add_default else 0) << 4), common | ((len(rest) - 1) << 4)])
        out += rest + value
        if add_default:
            out += struct.pack(fmt, e.default)
        previous = name
    return bytes(out)


def entries_of(store) -> list[ParamEntry]:
    """Every parameter of an ``autopilot.params.ParamStore``, in index order, with its default as
    stored (float32-rounded for REAL32)."""
    out = []
    for name in store.names():
        d = store.definition(name)
        default = int(d.default) if d.param_type == mavlink.MAV_PARAM_TYPE_INT32 else float(d.default)
        out.append(ParamEntry(name, d.param_type, store.get(name), default))
    return out


def read_only_file(store, path: str) -> bytes | None:
    """The bytes of ``path`` for an FTP OpenFileRO (None: no such file), the parameter file packed
    from ``store`` now. Raises ValueError for a query that cannot be answered."""
    query = parse_path(path)
    if query is None:
        return None
    return pack(entries_of(store), query)
