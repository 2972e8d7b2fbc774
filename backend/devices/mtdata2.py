"""MTData2 (``0x36``) payloads: the data-identifier (XDI) table, the four number formats, coordinate bits (§5).

A payload is a sequence of packets ``XDI (u16 BE) | SIZE (u8) | DATA[SIZE]``.  The XDI's upper 12 bits
(``XDI & 0xFFF0``) name the data type; for floating-point types bits 0–1 select the number format and bits
2–3 the coordinate system of the orientation / acceleration / rate / magnetic / velocity / position
groups::

    format:     0 Float32 (4 B)   1 FP12.20 (4 B)   2 FP16.32 (6 B)   3 Float64 (8 B)
    coordinates 0x0 ENU           0x4 NED           0x8 NWU

* Float32 / Float64: IEEE-754 big-endian.
* FP12.20: int32 BE, value = raw / 2²⁰.
* FP16.32: 6 bytes, **first the fraction (u32 BE), then the integer part (i16 BE)**,
  value = ((int << 32) | frac) / 2³².  Both fixed-point formats are exact in float64.

Decoded values: a float type gives a ``float`` (one component) or a tuple of floats in wire order
(Quaternion ``(w, x, y, z)``, EulerAngles ``(roll, pitch, yaw)`` in degrees, RotationMatrix as the 9
values in wire order — column-major, see :func:`rotation_matrix`); a one-field integer type gives an
``int``; a record type gives a dict; Awinda snapshots are returned as their raw 46 bytes (decode them with
:func:`backend.devices.awinda.decode_snapshot`); unknown XDIs as raw bytes.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import numpy as np

XDI_TYPE_MASK = 0xFFF0          # XDI_FullTypeMask
XDI_FORMAT_MASK = 0x0003        # XDI_SubFormatMask (float types)
XDI_COORD_MASK = 0x000C         # XDI_CoordSysMask (float types of the groups below)
XDI_RETRANSMISSION_FLAG = 0x0001  # on AwindaSnapshot: 0xC811 = a retransmitted snapshot


class NumberFormat(IntEnum):
    FLOAT32 = 0
    FP1220 = 1
    FP1632 = 2
    FLOAT64 = 3

    @property
    def size(self) -> int:
        return (4, 4, 6, 8)[self]

    @property
    def label(self) -> str:
        return ("Float32", "FP1220", "FP1632", "Float64")[self]


class CoordinateSystem(IntEnum):
    ENU = 0x0
    NED = 0x4
    NWU = 0x8

    @property
    def label(self) -> str:
        return {0x0: "EastNorthUp", 0x4: "NorthEastDown", 0x8: "NorthWestUp"}[self]


class MTData2Error(ValueError):
    """A payload that is not valid MTData2.  ``offset``: byte offset inside the payload."""

    def __init__(self, message: str, offset: int) -> None:
        super().__init__(f"payload byte {offset}: {message}")
        self.offset = offset
        self.reason = message


# ----------------------------------------------------------------------------------------------------
# number formats
# ----------------------------------------------------------------------------------------------------

_FP1220_SCALE = float(2 ** 20)
_FP1632_SCALE = float(2 ** 32)
_I32_MIN, _I32_MAX = -(2 ** 31), 2 ** 31 - 1
_I48_MIN, _I48_MAX = -(2 ** 47), 2 ** 47 - 1


def decode_floats(data: bytes, fmt: NumberFormat | int, count: int) -> tuple[float, ...]:
    """``count`` values in number format ``fmt`` from the start of ``data`` (which must be long enough)."""
    fmt = NumberFormat(fmt)
    if fmt == NumberFormat.FLOAT32:
        return struct.unpack_from(f">{count}f", data)
    if fmt == NumberFormat.FLOAT64:
        return struct.unpack_from(f">{count}d", data)
    if fmt == NumberFormat.FP1220:
        return tuple(v / _FP1220_SCALE for v in struct.unpack_from(f">{count}i", data))
    raw = struct.unpack_from(">" + "Ih" * count, data)
    return tuple(((raw[2 * k + 1] << 32) | raw[2 * k]) / _FP1632_SCALE for k in range(count))


def _fixed(x: float, scale: float, lo: int, hi: int) -> int:
    """round(x · scale) saturated to [lo, hi]; NaN → 0 (the fixed formats cannot hold it)."""
    if math.isnan(x):
        return 0
    if math.isinf(x):
        return hi if x > 0 else lo
    return max(lo, min(hi, round(x * scale)))


def encode_floats(values: Sequence[float], fmt: NumberFormat | int) -> bytes:
    """Encode values in number format ``fmt``.  Fixed-point formats round to nearest and saturate
    (FP12.20 to the int32 range, FP16.32 to 0x7FFF:FFFFFFFF / 0x8000:00000000)."""
    fmt = NumberFormat(fmt)
    vals = [float(v) for v in values]
    if fmt == NumberFormat.FLOAT32:
        # values beyond the float32 range become ±inf, as a C cast would
        with np.errstate(over="ignore", invalid="ignore"):
            return np.asarray(vals, dtype=">f8").astype(">f4").tobytes()
    if fmt == NumberFormat.FLOAT64:
        return struct.pack(f">{len(vals)}d", *vals)
    if fmt == NumberFormat.FP1220:
        return struct.pack(f">{len(vals)}i", *(_fixed(v, _FP1220_SCALE, _I32_MIN, _I32_MAX) for v in vals))
    out = []
    for v in vals:
        r = _fixed(v, _FP1632_SCALE, _I48_MIN, _I48_MAX)
        out.append(struct.pack(">Ih", r & 0xFFFFFFFF, r >> 32))
    return b"".join(out)


def quantize(values: Sequence[float], fmt: NumberFormat | int) -> tuple[float, ...]:
    """What a value becomes after an encode → decode trip in ``fmt`` (the format's quantisation)."""
    return decode_floats(encode_floats(values, fmt), fmt, len(values))


# ----------------------------------------------------------------------------------------------------
# the XDI table (§5.3)
# ----------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class DataType:
    """One row of the XDI table.

    ``count``: number of float components (float types) — else None.  ``layout``: struct format and
    field names for record types.  ``coordinates``: whether XDI bits 2–3 give a coordinate system.
    """

    xdi: int
    name: str
    count: int | None = None
    layout: tuple[str, tuple[str, ...]] | None = None
    coordinates: bool = False
    unit: str = ""

    @property
    def is_float(self) -> bool:
        return self.count is not None


_GNSS_PVT_FIELDS = ("itow", "year", "month", "day", "hour", "min", "sec", "valid", "tacc", "nano", "fixtype",
                    "flags", "numsv", "reserved1", "lon", "lat", "height", "hmsl", "hacc", "vacc", "veln", "vele",
                    "veld", "gspeed", "headmot", "sacc", "headacc", "headveh", "gdop", "pdop", "tdop", "vdop",
                    "hdop", "ndop", "edop")

_TYPES: tuple[DataType, ...] = (
    DataType(0x0810, "Temperature", count=1, unit="°C"),
    DataType(0x1010, "UtcTime", layout=(">IHBBBBBB", ("ns", "year", "month", "day", "hour", "minute", "second",
                                                      "flags"))),
    DataType(0x1020, "PacketCounter", layout=(">H", ("value",))),
    DataType(0x1030, "Itow", layout=(">I", ("value",)), unit="ms"),
    DataType(0x1060, "SampleTimeFine", layout=(">I", ("value",)), unit="1/10000 s"),
    DataType(0x1070, "SampleTimeCoarse", layout=(">I", ("value",)), unit="s"),
    DataType(0x1080, "FrameRange", layout=(">HH", ("first", "last"))),
    DataType(0x1090, "PacketCounter8", layout=(">B", ("value",))),
    DataType(0x10A0, "SampleTime64", layout=(">Q", ("value",))),
    DataType(0x10B0, "PacketCounter32", layout=(">I", ("value",))),
    DataType(0x2010, "Quaternion", count=4, coordinates=True),
    DataType(0x2020, "RotationMatrix", count=9, coordinates=True),
    DataType(0x2030, "EulerAngles", count=3, coordinates=True, unit="deg"),
    DataType(0x3010, "BaroPressure", layout=(">I", ("value",)), unit="Pa"),
    DataType(0x4010, "DeltaV", count=3, coordinates=True, unit="m/s"),
    DataType(0x4020, "Acceleration", count=3, coordinates=True, unit="m/s²"),
    DataType(0x4030, "FreeAcceleration", count=3, coordinates=True, unit="m/s²"),
    DataType(0x4040, "AccelerationHR", count=3, coordinates=True, unit="m/s²"),
    DataType(0x5010, "AltitudeMsl", count=1, coordinates=True, unit="m"),
    DataType(0x5020, "AltitudeEllipsoid", count=1, coordinates=True, unit="m"),
    DataType(0x5030, "PositionEcef", count=3, coordinates=True, unit="m"),
    DataType(0x5040, "LatLon", count=2, coordinates=True, unit="deg"),
    DataType(0x7010, "GnssPvtData", layout=(">IHBBBBBBIiBBBBiiiiIIiiiiiIIi7H", _GNSS_PVT_FIELDS)),
    DataType(0x7020, "GnssSatInfo"),               # variable length: see _decode_sat_info
    DataType(0x8020, "RateOfTurn", count=3, coordinates=True, unit="rad/s"),
    DataType(0x8030, "DeltaQ", count=4, coordinates=True),
    DataType(0x8040, "RateOfTurnHR", count=3, coordinates=True, unit="rad/s"),
    DataType(0xA010, "RawAccGyrMagTemp", layout=(">9Hh", ("acc_x", "acc_y", "acc_z", "gyr_x", "gyr_y", "gyr_z",
                                                          "mag_x", "mag_y", "mag_z", "temperature"))),
    DataType(0xB010, "AnalogIn1", layout=(">H", ("value",))),
    DataType(0xB020, "AnalogIn2", layout=(">H", ("value",))),
    DataType(0xC020, "MagneticField", count=3, coordinates=True, unit="a.u."),
    DataType(0xC030, "MagneticFieldCorrected", count=3, coordinates=True, unit="a.u."),
    DataType(0xC810, "AwindaSnapshot"),            # 46 raw bytes (backend.devices.awinda)
    DataType(0xC820, "FullSnapshot", layout=(">HQ4i3q3iiBBH", ("frame", "timestamp", "iq0", "iq1", "iq2", "iq3",
                                                               "iv0", "iv1", "iv2", "mag0", "mag1", "mag2", "baro",
                                                               "acc_clip", "gyr_clip", "status"))),
    DataType(0xD010, "VelocityXYZ", count=3, coordinates=True, unit="m/s"),
    DataType(0xE010, "StatusByte", layout=(">B", ("value",))),
    DataType(0xE020, "StatusWord", layout=(">I", ("value",))),
    DataType(0xE040, "Rssi", layout=(">b", ("value",)), unit="dBm"),
    DataType(0xE080, "DeviceId", layout=(">I", ("value",))),
    DataType(0xE090, "LocationId", layout=(">H", ("value",))),
)

DATA_TYPES: dict[int, DataType] = {t.xdi: t for t in _TYPES}
BY_NAME: dict[str, DataType] = {t.name: t for t in _TYPES}

# convenient constants (full types, format/coordinate bits 0)
TEMPERATURE = 0x0810
UTC_TIME = 0x1010
PACKET_COUNTER = 0x1020
SAMPLE_TIME_FINE = 0x1060
SAMPLE_TIME_COARSE = 0x1070
QUATERNION = 0x2010
ROTATION_MATRIX = 0x2020
EULER_ANGLES = 0x2030
BARO_PRESSURE = 0x3010
DELTA_V = 0x4010
ACCELERATION = 0x4020
FREE_ACCELERATION = 0x4030
ALTITUDE_ELLIPSOID = 0x5020
POSITION_ECEF = 0x5030
LAT_LON = 0x5040
GNSS_PVT_DATA = 0x7010
GNSS_SAT_INFO = 0x7020
RATE_OF_TURN = 0x8020
DELTA_Q = 0x8030
MAGNETIC_FIELD = 0xC020
AWINDA_SNAPSHOT = 0xC810
AWINDA_SNAPSHOT_RETRANSMITTED = 0xC811
VELOCITY_XYZ = 0xD010
STATUS_BYTE = 0xE010
STATUS_WORD = 0xE020
RSSI = 0xE040
DEVICE_ID = 0xE080

AWINDA_SNAPSHOT_SIZE = 46

STATUS_WORD_BITS: dict[str, int] = {
    "self_test_ok": 0x01, "orientation_valid": 0x02, "gps_valid": 0x04, "no_rotation": 0x18,
    "representative_motion": 0x20, "external_clock_synced": 0x40, "filter_input_start": 0x80,
    "clip_acc_x": 0x100, "clip_acc_y": 0x200, "clip_acc_z": 0x400, "clip_gyr_x": 0x800, "clip_gyr_y": 0x1000,
    "clip_gyr_z": 0x2000, "clip_mag_x": 0x4000, "clip_mag_y": 0x8000, "clip_mag_z": 0x10000,
    "retransmitted": 0x40000, "clipping_detected": 0x80000, "interpolated": 0x100000, "sync_in": 0x200000,
    "sync_out": 0x400000, "filter_mode": 0x3800000,
}


def data_type(xdi: int) -> DataType | None:
    """The table row of an XDI (any format/coordinate bits), or None if unknown."""
    return DATA_TYPES.get(xdi & XDI_TYPE_MASK)


def xdi_for(name_or_type: str | int, fmt: NumberFormat | int = NumberFormat.FLOAT32,
            coordinates: CoordinateSystem | int = CoordinateSystem.ENU) -> int:
    """The XDI of a data type (a name from the table or a full type) in a number format / coordinate system."""
    t = BY_NAME[name_or_type] if isinstance(name_or_type, str) else DATA_TYPES[name_or_type & XDI_TYPE_MASK]
    xdi = t.xdi
    if t.is_float:
        xdi |= int(NumberFormat(fmt))
        if t.coordinates:
            xdi |= int(CoordinateSystem(coordinates))
    return xdi


def xdi_name(xdi: int) -> str:
    t = data_type(xdi)
    return t.name if t else f"XDI 0x{xdi:04X}"


@dataclass(frozen=True)
class DataItem:
    """One MTData2 packet.  ``xdi`` as on the wire; ``offset`` of its XDI inside the payload."""

    xdi: int
    data: bytes
    value: Any
    offset: int = 0

    @property
    def data_type(self) -> DataType | None:
        return data_type(self.xdi)

    @property
    def name(self) -> str:
        return xdi_name(self.xdi)

    @property
    def type_id(self) -> int:
        return self.xdi & XDI_TYPE_MASK

    @property
    def number_format(self) -> NumberFormat | None:
        t = self.data_type
        return NumberFormat(self.xdi & XDI_FORMAT_MASK) if t is not None and t.is_float else None

    @property
    def coordinate_system(self) -> CoordinateSystem | None:
        t = self.data_type
        if t is None or not (t.is_float and t.coordinates):
            return None
        bits = self.xdi & XDI_COORD_MASK
        return CoordinateSystem(bits) if bits in (0x0, 0x4, 0x8) else None

    @property
    def retransmitted(self) -> bool:
        """For AwindaSnapshot: XDI 0xC811 marks a retransmission."""
        return self.type_id == AWINDA_SNAPSHOT and bool(self.xdi & XDI_RETRANSMISSION_FLAG)


def _decode_sat_info(data: bytes, where: int) -> dict:
    if len(data) < 8:
        raise MTData2Error(f"GnssSatInfo needs at least 8 bytes, has {len(data)}", where)
    itow, nsv, r1, r2, r3 = struct.unpack_from(">IBBBB", data, 0)
    if len(data) != 8 + 4 * nsv:
        raise MTData2Error(f"GnssSatInfo for {nsv} satellites has {8 + 4 * nsv} bytes, not {len(data)}", where)
    sats = tuple(dict(zip(("gnss_id", "sv_id", "cno", "flags"), struct.unpack_from(">BBBB", data, 8 + 4 * k),
                          strict=True))
                 for k in range(nsv))
    return {"itow": itow, "numsvs": nsv, "res1": r1, "res2": r2, "res3": r3, "satellites": sats}


def _encode_sat_info(v: dict) -> bytes:
    sats = v.get("satellites", ())
    out = struct.pack(">IBBBB", v["itow"], len(sats), v.get("res1", 0), v.get("res2", 0), v.get("res3", 0))
    return out + b"".join(struct.pack(">BBBB", s["gnss_id"], s["sv_id"], s["cno"], s["flags"]) for s in sats)


def decode_value(xdi: int, data: bytes, where: int = 0) -> Any:
    """Decode one packet's data.  Raises :class:`MTData2Error` (offset ``where``) on a size mismatch."""
    t = data_type(xdi)
    if t is None:
        return bytes(data)
    if t.is_float:
        fmt = NumberFormat(xdi & XDI_FORMAT_MASK)
        need = fmt.size * t.count
        if len(data) != need:
            raise MTData2Error(f"{t.name} in {fmt.label} has {need} data bytes, this packet {len(data)}", where)
        vals = decode_floats(data, fmt, t.count)
        return vals[0] if t.count == 1 else vals
    if t.xdi == GNSS_SAT_INFO:
        return _decode_sat_info(data, where)
    if t.xdi == AWINDA_SNAPSHOT:
        if len(data) != AWINDA_SNAPSHOT_SIZE:
            raise MTData2Error(f"AwindaSnapshot has {AWINDA_SNAPSHOT_SIZE} data bytes, this packet {len(data)}",
                               where)
        return bytes(data)
    fmt, names = t.layout  # type: ignore[misc]
    size = struct.calcsize(fmt)
    if len(data) != size:
        raise MTData2Error(f"{t.name} has {size} data bytes, this packet {len(data)}", where)
    vals = struct.unpack(fmt, data)
    return vals[0] if names == ("value",) else dict(zip(names, vals, strict=True))


def encode_value(xdi: int, value: Any) -> bytes:
    """Inverse of :func:`decode_value` (the data bytes only)."""
    t = data_type(xdi)
    if t is None or t.xdi == AWINDA_SNAPSHOT:
        return bytes(value)
    if t.is_float:
        vals = (value,) if np.ndim(value) == 0 else tuple(value)
        if len(vals) != t.count:
            raise ValueError(f"{t.name} has {t.count} components, got {len(vals)}")
        return encode_floats(vals, xdi & XDI_FORMAT_MASK)
    if t.xdi == GNSS_SAT_INFO:
        return _encode_sat_info(value)
    fmt, names = t.layout  # type: ignore[misc]
    if names == ("value",):
        return struct.pack(fmt, value)
    return struct.pack(fmt, *(value[n] for n in names))


def decode_mtdata2(payload: bytes) -> list[DataItem]:
    """All packets of an MTData2 payload, in order.  Raises :class:`MTData2Error` with the payload offset
    when a packet overruns the payload or has the wrong size for its type (XSPUB drops the whole payload in
    that case)."""
    payload = bytes(payload)
    items: list[DataItem] = []
    o, n = 0, len(payload)
    while o < n:
        if o + 3 > n:
            raise MTData2Error(f"{n - o} stray bytes after the last packet (a packet header has 3)", o)
        xdi, size = struct.unpack_from(">HB", payload, o)
        if o + 3 + size > n:
            raise MTData2Error(f"{xdi_name(xdi)} (XDI 0x{xdi:04X}) says {size} data bytes, only {n - o - 3} left", o)
        data = payload[o + 3:o + 3 + size]
        items.append(DataItem(xdi, data, decode_value(xdi, data, o), o))
        o += 3 + size
    return items


def encode_item(xdi: int, value: Any) -> bytes:
    data = encode_value(xdi, value)
    if len(data) > 255:
        raise ValueError(f"{xdi_name(xdi)}: {len(data)} data bytes, a packet holds at most 255")
    return struct.pack(">HB", xdi, len(data)) + data


def encode_mtdata2(items: Iterable[tuple[int, Any] | DataItem]) -> bytes:
    """Encode packets ``(xdi, value)`` (or :class:`DataItem`) into an MTData2 payload, in the given order."""
    out = []
    for it in items:
        if isinstance(it, DataItem):
            out.append(encode_item(it.xdi, it.value))
        else:
            out.append(encode_item(*it))
    return b"".join(out)


def as_dict(items: Iterable[DataItem]) -> dict[str, Any]:
    """``{type name: value}`` of one payload's items (the last wins if a type repeats)."""
    return {it.name: it.value for it in items}


def rotation_matrix(values: Sequence[float]) -> np.ndarray:
    """The 3×3 matrix of a RotationMatrix item: the 9 wire values are **column-major** (element (row j,
    column i) at k = 3i + j, XSPUB ``XsMatrixVariant``)."""
    return np.asarray(values, dtype=float).reshape(3, 3).T


__all__ = [
    "NumberFormat", "CoordinateSystem", "MTData2Error", "DataType", "DataItem", "DATA_TYPES", "BY_NAME",
    "data_type", "xdi_for", "xdi_name", "decode_floats", "encode_floats", "quantize", "decode_value",
    "encode_value", "decode_mtdata2", "encode_item", "encode_mtdata2", "as_dict", "rotation_matrix",
    "STATUS_WORD_BITS", "AWINDA_SNAPSHOT", "AWINDA_SNAPSHOT_RETRANSMITTED", "AWINDA_SNAPSHOT_SIZE", "RSSI",
    "PACKET_COUNTER", "SAMPLE_TIME_FINE", "ACCELERATION", "RATE_OF_TURN", "QUATERNION", "DELTA_V", "DELTA_Q",
    "XDI_TYPE_MASK", "XDI_FORMAT_MASK", "XDI_COORD_MASK", "XDI_RETRANSMISSION_FLAG",
]
