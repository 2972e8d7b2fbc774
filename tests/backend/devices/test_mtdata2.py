"""MTData2: the reference's synthetic frame, the four number formats, coordinate bits, round trips."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.devices import mtdata2 as md
from backend.devices.mtdata2 import CoordinateSystem, NumberFormat
from backend.devices.xbus import MID, decode_frame, encode_frame

FORMATS = list(NumberFormat)


def test_reference_synthetic_frame():
    """§5.6: PacketCounter 1234, SampleTimeFine 123456789, Acc, Gyr, Quat in Float32 — byte-exact."""
    payload = md.encode_mtdata2([
        (md.PACKET_COUNTER, 1234), (md.SAMPLE_TIME_FINE, 123456789),
        (md.xdi_for("Acceleration"), (0.1, -0.2, 9.81)), (md.xdi_for("RateOfTurn"), (0.01, 0.02, -0.03)),
        (md.xdi_for("Quaternion"), (1.0, 0.0, 0.0, 0.0))])
    frame = encode_frame(MID.MT_DATA2, payload)
    want = bytes.fromhex(
        "FA FF 36 3D 10 20 02 04 D2 10 60 04 07 5B CD 15 40 20 0C 3D CC CC CD BE 4C CC CD 41 1C F5 C3"
        "80 20 0C 3C 23 D7 0A 3C A3 D7 0A BC F5 C2 8F 20 10 10 3F 80 00 00 00 00 00 00 00 00 00 00 00 00 00 00 5B")
    assert frame == want
    items = md.decode_mtdata2(decode_frame(want).payload)
    assert [it.name for it in items] == ["PacketCounter", "SampleTimeFine", "Acceleration", "RateOfTurn", "Quaternion"]
    assert [it.offset for it in items] == [0, 5, 12, 27, 42]
    assert items[2].value == tuple(float(np.float32(x)) for x in (0.1, -0.2, 9.81))


def test_fixed_point_layouts():
    # FP12.20: int32 / 2^20
    assert md.encode_floats([1.5], NumberFormat.FP1220) == struct.pack(">i", 3 << 19)
    # FP16.32: the 4-byte fraction first, then the int16 integer part
    assert md.encode_floats([-1.5], NumberFormat.FP1632) == bytes.fromhex("80000000FFFE")
    assert md.decode_floats(bytes.fromhex("80000000FFFE"), NumberFormat.FP1632, 1) == (-1.5,)
    assert md.decode_floats(bytes.fromhex("000000000001"), NumberFormat.FP1632, 1) == (1.0,)
    assert md.decode_floats(bytes.fromhex("00000001" "0000"), NumberFormat.FP1632, 1) == (2.0 ** -32,)
    # saturation
    assert md.encode_floats([1e9], NumberFormat.FP1632) == bytes.fromhex("FFFFFFFF7FFF")
    assert md.encode_floats([-1e9], NumberFormat.FP1632) == bytes.fromhex("000000008000")
    assert md.encode_floats([1e9, -1e9], NumberFormat.FP1220) == struct.pack(">ii", 2 ** 31 - 1, -(2 ** 31))
    assert md.encode_floats([math.inf], NumberFormat.FP1220) == struct.pack(">i", 2 ** 31 - 1)
    assert md.encode_floats([math.nan], NumberFormat.FP1632) == bytes(6)
    assert [f.size for f in FORMATS] == [4, 4, 6, 8]


def test_xdi_bits():
    assert md.xdi_for("EulerAngles", NumberFormat.FP1632, CoordinateSystem.NED) == 0x2036
    assert md.xdi_for("Acceleration", NumberFormat.FLOAT64) == 0x4023
    assert md.xdi_for("PacketCounter", NumberFormat.FLOAT64) == 0x1020        # not a float type: no bits
    item = md.decode_mtdata2(md.encode_item(0x203A, (1.0, 2.0, 3.0)))[0]     # NWU, FP16.32
    assert item.number_format == NumberFormat.FP1632 and item.coordinate_system == CoordinateSystem.NWU
    assert item.value == (1.0, 2.0, 3.0) and item.name == "EulerAngles"
    t = md.decode_mtdata2(md.encode_item(md.TEMPERATURE | 3, 36.8125))[0]
    assert t.value == 36.8125 and t.coordinate_system is None
    r = md.decode_mtdata2(md.encode_item(md.AWINDA_SNAPSHOT_RETRANSMITTED, bytes(46)))[0]
    assert r.retransmitted and r.name == "AwindaSnapshot" and r.number_format is None
    m = md.rotation_matrix(range(9))
    assert m[1, 0] == 1 and m[0, 1] == 3                                      # column-major on the wire


def test_decode_errors_name_the_payload_byte():
    good = md.encode_mtdata2([(md.PACKET_COUNTER, 7), (md.xdi_for("Acceleration"), (1.0, 2.0, 3.0))])
    with pytest.raises(md.MTData2Error, match="payload byte 5: Acceleration .* says 12 data bytes, only 11 left"):
        md.decode_mtdata2(good[:-1])
    with pytest.raises(md.MTData2Error, match="payload byte 5: Acceleration in Float32 has 12 data bytes, this "
                                              "packet 8"):
        md.decode_mtdata2(good[:5] + bytes.fromhex("4020 08") + bytes(8))
    with pytest.raises(md.MTData2Error, match="payload byte 20: 2 stray bytes"):
        md.decode_mtdata2(good + b"\x00\x01")
    with pytest.raises(md.MTData2Error, match="PacketCounter has 2 data bytes, this packet 3"):
        md.decode_mtdata2(bytes.fromhex("1020 03 000000"))
    unknown = md.decode_mtdata2(bytes.fromhex("9990 02 abcd"))[0]
    assert unknown.value == bytes.fromhex("abcd") and unknown.name == "XDI 0x9990"
    assert md.encode_mtdata2([unknown]) == bytes.fromhex("9990 02 abcd")


def _expected(x: float, fmt: NumberFormat) -> float:
    if fmt == NumberFormat.FLOAT32:
        return float(np.float32(x))
    if fmt == NumberFormat.FLOAT64:
        return x
    scale = 2.0 ** (20 if fmt == NumberFormat.FP1220 else 32)
    return round(x * scale) / scale


FIXED_RANGE = {NumberFormat.FP1220: 2047.0, NumberFormat.FP1632: 32767.0}


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(FORMATS), st.lists(st.floats(-2047.0, 2047.0, allow_nan=False), min_size=1, max_size=9))
def test_property_float_round_trip_is_the_format_quantisation(fmt, values):
    back = md.decode_floats(md.encode_floats(values, fmt), fmt, len(values))
    assert back == tuple(_expected(v, fmt) for v in values)
    if fmt in FIXED_RANGE:
        lsb = 2.0 ** -(20 if fmt == NumberFormat.FP1220 else 32)
        assert all(abs(b - v) <= lsb / 2 for b, v in zip(back, values, strict=True))
    # decoding is exact: re-encoding the decoded values gives the same bytes
    assert md.encode_floats(back, fmt) == md.encode_floats(values, fmt)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(FORMATS), st.integers(1, 9), st.data())
def test_property_any_bytes_decode_and_reencode_exactly(fmt, count, data):
    raw = data.draw(st.binary(min_size=fmt.size * count, max_size=fmt.size * count))
    vals = md.decode_floats(raw, fmt, count)
    if fmt in (NumberFormat.FLOAT32, NumberFormat.FLOAT64) and any(math.isnan(v) for v in vals):
        return          # NaN payload bits are not preserved by Python floats
    assert md.encode_floats(vals, fmt) == raw


_VALUE = {
    "PacketCounter": st.integers(0, 0xFFFF), "SampleTimeFine": st.integers(0, 2 ** 32 - 1),
    "StatusWord": st.integers(0, 2 ** 32 - 1), "StatusByte": st.integers(0, 255), "Rssi": st.integers(-128, 127),
    "UtcTime": st.fixed_dictionaries({k: st.integers(0, 255) for k in
                                      ("month", "day", "hour", "minute", "second", "flags")}
                                     | {"ns": st.integers(0, 999_999_999), "year": st.integers(0, 65535)}),
}
_FLOAT_TYPES = ["Acceleration", "RateOfTurn", "DeltaV", "DeltaQ", "Quaternion", "EulerAngles", "RotationMatrix",
                "FreeAcceleration", "MagneticField", "Temperature", "LatLon", "AltitudeEllipsoid", "VelocityXYZ"]


@st.composite
def items(draw):
    name = draw(st.sampled_from(_FLOAT_TYPES + list(_VALUE)))
    t = md.BY_NAME[name]
    if t.is_float:
        fmt = draw(st.sampled_from(FORMATS))
        coords = draw(st.sampled_from(list(CoordinateSystem)))
        vals = draw(st.lists(st.floats(-1000, 1000, allow_nan=False), min_size=t.count, max_size=t.count))
        return md.xdi_for(name, fmt, coords), (vals[0] if t.count == 1 else tuple(vals))
    return t.xdi, draw(_VALUE[name])


@settings(max_examples=200, deadline=None)
@given(st.lists(items(), max_size=12))
def test_property_payload_round_trip(packets):
    payload = md.encode_mtdata2(packets)
    got = md.decode_mtdata2(payload)
    assert [g.xdi for g in got] == [x for x, _ in packets]
    for g, (xdi, v) in zip(got, packets, strict=True):
        t = md.data_type(xdi)
        if t.is_float:
            fmt = NumberFormat(xdi & 3)
            want = [_expected(x, fmt) for x in ((v,) if t.count == 1 else v)]
            assert list((g.value,) if t.count == 1 else g.value) == want
            assert g.coordinate_system == (CoordinateSystem(xdi & 0xC) if t.coordinates else None)
        else:
            assert g.value == v
    assert md.encode_mtdata2(got) == payload
