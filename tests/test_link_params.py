"""Tests for fcbridge.link.params: the parameter table and the parameter protocol handlers."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from fcbridge.link.constants import mavlink
from fcbridge.link.framing import MavCodec
from fcbridge.link.params import Int32Encoding, ParamDef, ParamTable, ParamType, int32_to_wire, param_value_from_wire

R, I = ParamType.REAL32, ParamType.INT32


def pid(m) -> str:
    v = m.param_id
    return v.decode() if isinstance(v, bytes) else v


def table(**kw) -> ParamTable:
    defs = [
        ParamDef("ROLL_LIMIT_DEG", R, 60.0, 5.0, 85.0, "roll limit", "deg"),
        ParamDef("NZ_LIM_MIN", R, 0.0, -2.0, 1.0, "min n_z", "g"),
        ParamDef("NZ_LIM_MAX", R, 3.0, 1.0, 9.0, "max n_z", "g"),
        ParamDef("SR1_EXTRA1", I, 100, 0, 1000, "rate", "Hz"),
    ]
    return ParamTable(defs, **kw)


def test_request_list_returns_every_param_with_count_and_index():
    t = table()
    r = t.request_list()
    assert [m.param_index for m in r.messages] == [0, 1, 2, 3]
    assert {m.param_count for m in r.messages} == {4}
    assert [pid(m) for m in r.messages] == ["ROLL_LIMIT_DEG", "NZ_LIM_MIN", "NZ_LIM_MAX", "SR1_EXTRA1"]
    assert r.messages[3].param_type == I and r.messages[0].param_type == R
    assert r.changed == () and r.rejected == ()


def test_request_read_by_index_and_by_name():
    t = table()
    assert pid(t.request_read(b"", 2).messages[0]) == "NZ_LIM_MAX"
    m = t.request_read("ROLL_LIMIT_DEG", -1).messages[0]
    assert m.param_index == 0 and m.param_value == 60.0
    assert t.request_read(b"NOPE", -1).messages == ()
    assert t.request_read(b"", 99).messages == ()


@pytest.mark.parametrize(
    "name, value, reason",
    [
        ("ROLL_LIMIT_DEG", 120.0, "not in [5, 85]"),
        ("NZ_LIM_MIN", -2.5, "not in [-2, 1]"),
        ("SR1_EXTRA1", 1001.0, "not in [0, 1000]"),
        ("SR1_EXTRA1", 49.6, "not an integer"),
    ],
)
def test_set_outside_the_parameter_is_refused_and_reply_carries_current_value(name, value, reason):
    t = table()
    before = dict(t.values())
    r = t.set(name, value)
    assert r.changed == () and r.rejected[0].reason == reason
    assert r.messages[0].param_value == before[name] and dict(t.values()) == before


def test_set_either_end_as_the_wire_carries_it_is_accepted():
    t = table()
    for name, end in (("NZ_LIM_MAX", 1.0), ("ROLL_LIMIT_DEG", 85.0), ("SR1_EXTRA1", 1000.0)):
        assert t.set(name, end).rejected == () and t.value(name) == end
    narrow = ParamTable([ParamDef("RHO", R, 0.05, 0.01, 0.1, "ρ")])
    for end in (0.01, 0.1):
        wire = float(np.float32(end))  # a ground station sends the float32 next to the end, on either side
        assert narrow.set("RHO", wire).rejected == ()


def test_a_clamping_table_clamps_and_replies_the_stored_value():
    t = table(clamp_to_range=True)
    r = t.set("ROLL_LIMIT_DEG", 120.0)
    assert r.messages[0].param_value == 85.0 and t.value("ROLL_LIMIT_DEG") == 85.0
    assert r.changed[0].new_value == 85.0 and r.changed[0].clamped and r.changed[0].old_value == 60.0


def test_set_real32_stores_the_float32_value():
    t = table()
    r = t.set("NZ_LIM_MAX", 2.1)
    assert r.messages[0].param_value == t.value("NZ_LIM_MAX") != 2.1
    assert t.value("NZ_LIM_MAX") == pytest.approx(2.1, abs=1e-6)


def test_a_clamping_table_rounds_int32():
    t = table(clamp_to_range=True)
    t.set("SR1_EXTRA1", 49.6)
    assert t.value("SR1_EXTRA1") == 50.0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_set_non_finite_is_rejected_and_reply_carries_current_value(bad):
    t = table()
    r = t.set("NZ_LIM_MAX", bad)
    assert r.changed == () and r.rejected[0].reason == "non-finite value"
    assert r.messages[0].param_value == 3.0 and t.value("NZ_LIM_MAX") == 3.0


def test_set_unknown_name_changes_nothing_and_replies_nothing():
    t = table()
    before = dict(t.values())
    r = t.set("DOES_NOT_EXIST", 1.0)
    assert r.messages == () and r.changed == () and r.rejected[0].reason == "unknown parameter"
    assert dict(t.values()) == before
    assert t.set(b"\xff\xfe", 1.0).messages == ()


def test_validator_refuses_unsafe_in_range_value():
    t = table(validators={"NZ_LIM_MIN": lambda v, cur: None if v < cur["NZ_LIM_MAX"] else "must be < NZ_LIM_MAX"})
    t.set("NZ_LIM_MAX", 1.0)
    r = t.set("NZ_LIM_MIN", 1.0)
    assert r.rejected[0].reason == "must be < NZ_LIM_MAX" and t.value("NZ_LIM_MIN") == 0.0
    assert r.messages[0].param_value == 0.0


def test_unchanged_value_reports_no_change_but_still_replies():
    t = table()
    r = t.set("ROLL_LIMIT_DEG", 60.0)
    assert r.changed == () and len(r.messages) == 1


def test_handle_dispatches_wire_messages():
    gcs = MavCodec(255, 190)
    t = table()
    rx = MavCodec(1, 1)
    [m] = rx.decode(gcs.encode(gcs.mav.param_set_encode(1, 1, b"ROLL_LIMIT_DEG", 45.0, R)))
    r = t.handle(m)
    assert r is not None and t.value("ROLL_LIMIT_DEG") == 45.0
    [m] = rx.decode(gcs.encode(gcs.mav.param_request_list_encode(1, 1)))
    assert len(t.handle(m).messages) == 4
    [m] = rx.decode(gcs.encode(gcs.mav.param_request_read_encode(1, 1, b"NZ_LIM_MIN", -1)))
    assert pid(t.handle(m).messages[0]) == "NZ_LIM_MIN"
    [m] = rx.decode(gcs.encode(gcs.mav.heartbeat_encode(6, 8, 0, 0, 4)))
    assert t.handle(m) is None


def test_param_value_messages_encode():
    codec = MavCodec(1, 1)
    for m in table().request_list().messages:
        assert len(codec.encode(m)) > 12


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(name="THIS_NAME_IS_TOO_LONG"),
        dict(name="bad name"),
        dict(default=100.0),
        dict(min_value=math.nan),
        dict(param_type=I, default=1.5),
    ],
)
def test_bad_definitions_are_refused(kwargs):
    base = dict(name="OK", param_type=R, default=1.0, min_value=0.0, max_value=2.0, description="")
    base.update(kwargs)
    with pytest.raises(ValueError):
        ParamDef(**base)


def test_duplicate_names_and_bad_initial_values_are_refused():
    d = ParamDef("A", R, 1.0, 0.0, 2.0, "")
    with pytest.raises(ValueError):
        ParamTable([d, d])
    with pytest.raises(ValueError):
        ParamTable([d], values={"A": 5.0})
    with pytest.raises(ValueError):
        ParamTable([d], validators={"B": lambda v, cur: None})
    assert ParamTable([d], values={"A": 1.5}).value("A") == 1.5


def test_sixteen_character_name_is_allowed():
    t = ParamTable([ParamDef("ABCDEFGHIJKLMNOP", R, 1.0, 0.0, 2.0, "")])
    assert t.request_read("ABCDEFGHIJKLMNOP", -1).messages[0].param_index == 0


# -- integer encodings (C cast: ArduPilot; bytewise: PX4)


@pytest.mark.parametrize("value", [0, 1, 3, -1, 1000, 123456, 2**31 - 1, -(2**31)])
@pytest.mark.parametrize("encoding", list(Int32Encoding))
def test_an_int32_comes_back_from_its_wire_value(value, encoding):
    wire = int32_to_wire(value, encoding)
    assert param_value_from_wire(wire, I, encoding) == value


def test_bytewise_puts_the_integers_bytes_in_the_float_as_mavproxy_reads_them():
    # MAVProxy's PX4 reading: struct.pack(">f", param_value) then struct.unpack(">i", ...)
    for v in (1, 4, 2**20, -(2**31)):
        wire = int32_to_wire(v, Int32Encoding.BYTEWISE)
        assert struct.unpack(">i", struct.pack(">f", wire))[0] == v
    assert int32_to_wire(1, Int32Encoding.BYTEWISE) == 2.0**-149  # the smallest denormal: bits 0x00000001
    assert int32_to_wire(1, Int32Encoding.C_CAST) == 1.0


def test_a_real32_or_a_c_cast_value_is_the_float_itself():
    for enc in Int32Encoding:
        assert param_value_from_wire(2.5, R, enc) == 2.5
    assert param_value_from_wire(6.0, I, Int32Encoding.C_CAST) == 6.0
    # the smaller integer types sit in the low bytes of the union (MAVProxy's ">xxh" for INT16)
    int16 = struct.unpack("<f", struct.pack("<hxx", -45))[0]
    assert param_value_from_wire(int16, mavlink.MAV_PARAM_TYPE_INT16, Int32Encoding.BYTEWISE) == -45
    assert math.isnan(param_value_from_wire(1e300, I, Int32Encoding.BYTEWISE))  # no float32: no integer


def test_a_bytewise_table_sends_and_reads_integers_bytewise():
    t = table(int32_encoding=Int32Encoding.BYTEWISE)
    m = t.param_value_message("SR1_EXTRA1")
    assert m.param_type == I and m.param_value == int32_to_wire(100, Int32Encoding.BYTEWISE)
    assert t.param_value_message("ROLL_LIMIT_DEG").param_value == 60.0  # REAL32 unchanged
    r = t.set_from_wire(b"SR1_EXTRA1", int32_to_wire(250, Int32Encoding.BYTEWISE))
    assert (
        t.value("SR1_EXTRA1") == 250 and r.changed and r.messages[0].param_value == int32_to_wire(250, t.int32_encoding)
    )
    # a C-cast 7.0 here is the integer 1088421888: refused (out of range), the reply carries the current value
    r = t.set_from_wire(b"SR1_EXTRA1", 7.0)
    assert t.value("SR1_EXTRA1") == 250 and r.rejected and r.rejected[0].requested == 1088421888
    codec = MavCodec(255, 190)
    msg = codec.decode(
        codec.encode(codec.mav.param_set_encode(1, 1, b"SR1_EXTRA1", int32_to_wire(9, t.int32_encoding), I))
    )
    assert t.handle(msg[0]).changed and t.value("SR1_EXTRA1") == 9


def test_a_c_cast_table_reads_the_float_as_the_integer():
    t = table()
    assert t.int32_encoding is Int32Encoding.C_CAST
    t.set_from_wire(b"SR1_EXTRA1", 7.0)
    assert t.value("SR1_EXTRA1") == 7 and t.param_value_message("SR1_EXTRA1").param_value == 7.0


def test_either_encoding_takes_the_other_only_where_the_tables_own_is_no_value():
    defs = [ParamDef("MODE", I, 0, 0, 3, "mode"), ParamDef("WIDE", I, 0, 0, 2**31 - 1, "wide")]
    t = ParamTable(defs, int32_encoding=Int32Encoding.BYTEWISE, either_int32_encoding=True)
    r = t.set_from_wire(b"MODE", 2.0)  # C cast: bytewise it is 1073741824, no mode
    assert t.value("MODE") == 2 and r.messages[0].param_value == 2.0  # echoed as sent
    r = t.set_from_wire(b"MODE", int32_to_wire(1, Int32Encoding.BYTEWISE))
    assert t.value("MODE") == 1 and r.messages[0].param_value == int32_to_wire(1, Int32Encoding.BYTEWISE)
    # where the table's own encoding gives a value, it is the one taken (C cast 5.0 is 1084227584 bytewise)
    t.set_from_wire(b"WIDE", 5.0)
    assert t.value("WIDE") == 1084227584
    # neither: refused with the own encoding's reason
    r = t.set_from_wire(b"MODE", 2.5)
    assert t.value("MODE") == 1 and r.rejected[0].reason == "not in [0, 3]"
    strict = ParamTable(defs, int32_encoding=Int32Encoding.BYTEWISE)
    assert strict.set_from_wire(b"MODE", 2.0).rejected and strict.value("MODE") == 0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e300, -1e300])
@pytest.mark.parametrize("encoding", list(Int32Encoding))
def test_garbage_for_an_integer_in_either_encoding_is_refused_and_nothing_changes(bad, encoding):
    t = ParamTable([ParamDef("MODE", I, 1, 0, 3, "mode")], int32_encoding=encoding, either_int32_encoding=True)
    r = t.set_from_wire(b"MODE", bad)
    assert t.value("MODE") == 1 and r.rejected and not r.changed
    assert r.messages and r.messages[0].param_value == int32_to_wire(1, encoding)  # the current value, as sent
