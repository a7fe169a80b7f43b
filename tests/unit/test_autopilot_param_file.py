"""The packed parameter file ``@PARAM/param.pck`` (``autopilot.param_file``): ArduPilot's format, as
MAVProxy's own decoder (``MAVProxy.modules.lib.param_ftp``) reads it."""

from __future__ import annotations

import math
import struct

import pytest
from MAVProxy.modules.lib import param_ftp

from autopilot import param_file as pf
from autopilot.params import ParamStore, float32
from uam_sitl.contracts.mav import mavlink

INT32, REAL32 = mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_REAL32


def test_format_byte_by_byte():
    entries = [pf.ParamEntry("ISMC_K1", REAL32, 5.0, 5.0), pf.ParamEntry("ISMC_K2", REAL32, 2.0, 1.0),
               pf.ParamEntry("NAV_DLL_ACT", INT32, 3, 0)]
    out = pf.pack(entries)
    assert out[:6] == struct.pack("<HHH", 0x671B, 3, 3)
    first = bytes([4, 0 | (7 - 1) << 4]) + b"ISMC_K1" + struct.pack("<f", 5.0)
    second = bytes([4, 6 | (1 - 1) << 4]) + b"2" + struct.pack("<f", 2.0)  # "ISMC_K" shared
    third = bytes([3, 0 | (11 - 1) << 4]) + b"NAV_DLL_ACT" + struct.pack("<i", 3)
    assert out[6:] == first + second + third
    with_defaults = pf.pack(entries, pf.ParamFileQuery(with_defaults=True))
    assert with_defaults[:2] == struct.pack("<H", 0x671C)
    # only the parameters away from their default carry one (flag bit 0 in the high nibble)
    assert with_defaults[6:] == (first + bytes([0x14, 6]) + b"2" + struct.pack("<ff", 2.0, 1.0)
                                 + bytes([0x13, 10 << 4]) + b"NAV_DLL_ACT" + struct.pack("<ii", 3, 0))


def test_mavproxys_decoder_reads_every_parameter_of_the_store():
    store = ParamStore()
    assert store.set("MIS_TAKEOFF_ALT", 3.7)[0] and store.set("NAV_DLL_ACT", 2)[0]
    data = pf.read_only_file(store, "@PARAM/param.pck?withdefaults=1")
    decoded = param_ftp.ftp_param_decode(data)
    names = [n.decode() for n, _v, _t in decoded.params]
    assert names == store.names()  # index order = PARAM_VALUE's param_index
    for (name, value, ptype), (_n, default, _t) in zip(decoded.params, decoded.defaults):
        name = name.decode()
        assert value == store.get(name), name
        assert ptype == (3 if store.param_type(name) == INT32 else 4)
        d = store.definition(name).default
        assert default == (int(d) if ptype == 3 else float32(d)), name
    values = {n.decode(): v for n, v, _t in decoded.params}
    assert values["MIS_TAKEOFF_ALT"] == float32(3.7) and values["NAV_DLL_ACT"] == 2
    assert isinstance(values["NAV_DLL_ACT"], int)


def test_start_and_count_select_a_slice_with_the_total_in_the_header():
    store = ParamStore()
    data = pf.read_only_file(store, "@PARAM/param.pck?start=2&count=3")
    assert struct.unpack_from("<HHH", data) == (0x671B, 3, store.count)
    # MAVProxy's decoder reads whole lists only (it checks the entries against total_params)
    whole_list_header = data[:4] + struct.pack("<H", 3)
    assert [n.decode() for n, _v, _t in param_ftp.ftp_param_decode(
        whole_list_header + data[6:]).params] == store.names()[2:5]
    tail = pf.read_only_file(store, f"@PARAM/param.pck?start={store.count - 1}")
    assert struct.unpack_from("<HHH", tail)[1] == 1


def test_long_names_share_at_most_15_bytes_and_keep_one_of_their_own():
    entries = [pf.ParamEntry("ABCDEFGHIJKLMNOP", REAL32, 1.0, 1.0), pf.ParamEntry("ABCDEFGHIJKLMNOQ", REAL32, 2.0, 2.0),
               pf.ParamEntry("ABCDEFGHIJKLMNO", REAL32, 3.0, 3.0)]
    out = pf.pack(entries)
    decoded = param_ftp.ftp_param_decode(out)
    assert [(n.decode(), v) for n, v, _t in decoded.params] == [
        ("ABCDEFGHIJKLMNOP", 1.0), ("ABCDEFGHIJKLMNOQ", 2.0), ("ABCDEFGHIJKLMNO", 3.0)]
    assert out[6 + 1] == 15 << 4  # 16 name bytes of its own
    # the third is a prefix of the second: 14 shared, its last byte sent
    assert out[6 + 2 + 16 + 4 + 1] == 15 | (0 << 4) and out[6 + 2 + 16 + 4 + 2 + 1 + 4 + 1] == 14


@pytest.mark.parametrize("path", ["@PARAM/param.pck?start=x", "@PARAM/param.pck?withdefaults=2",
                                  "@PARAM/param.pck?count=65535", "@PARAM/param.pck?start=-1"])
def test_queries_that_cannot_be_answered_raise(path):
    with pytest.raises(ValueError):
        pf.parse_path(path)


def test_other_paths_are_not_the_parameter_file_and_unknown_keys_are_ignored():
    for path in ("", "@PARAM", "@PARAM/param.pck2", "/@PARAM/param.pck", "@SYS/threads.txt",
                 "@PARAM/param.pckx?withdefaults=1"):
        assert pf.parse_path(path) is None, path
    assert pf.parse_path("@PARAM/param.pck") == pf.ParamFileQuery()
    assert pf.parse_path("@PARAM/param.pck?") == pf.ParamFileQuery()
    assert pf.parse_path("@PARAM/param.pck?foo=bar&withdefaults=1") == pf.ParamFileQuery(with_defaults=True)


def test_pack_refuses_what_the_format_cannot_carry():
    good = pf.ParamEntry("A", REAL32, 1.0, 1.0)
    with pytest.raises(ValueError):
        pf.pack([good], pf.ParamFileQuery(start=1))  # start beyond the list
    with pytest.raises(ValueError):
        pf.pack([pf.ParamEntry("", REAL32, 1.0, 1.0)])
    with pytest.raises(ValueError):
        pf.pack([pf.ParamEntry("X" * 17, REAL32, 1.0, 1.0)])
    with pytest.raises(ValueError):
        pf.pack([pf.ParamEntry("U8", mavlink.MAV_PARAM_TYPE_UINT8, 1, 1)])
    assert math.isnan(struct.unpack_from("<f", pf.pack([pf.ParamEntry("N", REAL32, math.nan, 0.0)]), 9)[0])
