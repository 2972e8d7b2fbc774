"""The decoders reproduce einride/xsens-go's golden decodes of real MTi recordings exactly.

``tests/data/xsens-go/testdata/N`` (see its PROVENANCE.md): ``output.bin`` holds 100 raw Xbus messages
from a real MTi-G; ``output.golden`` is every data item decoded to text by xsens-go, ``messages.golden``
every frame in hex, ``outputconfig.bin/.golden`` the output configuration.  Sets 1–4 use the four number
formats (Float32, FP12.20, FP16.32, Float64), set 5 orientation, free acceleration, temperature,
magnetic field, pressure and GNSS satellite info.

The text renderer below reproduces xsens-go's layout (Go's shortest float formatting, RFC 3339 times,
binary status words); the *values* come from ``backend.devices.mtdata2`` and are compared item by item.
"""

from __future__ import annotations

import math
from decimal import Decimal
from pathlib import Path

import pytest

from backend.devices import mtdata2 as md
from backend.devices.xbus import MID, decode_output_configuration, encode_frame, scan

DATA = Path(__file__).resolve().parents[2] / "data" / "xsens-go" / "testdata"
SETS = ["1", "2", "3", "4", "5"]


# ----------------------------------------------------------------------------------------------------
# Go's float formatting
# ----------------------------------------------------------------------------------------------------

def _digits(x: float) -> tuple[str, int, str]:
    """(sign, shortest round-trip digits, decimal point position) — the digits Go's strconv uses too."""
    sign = "-" if math.copysign(1.0, x) < 0 else ""
    d = Decimal(repr(abs(x))).normalize()
    _, digits, exp = d.as_tuple()
    ds = "".join(map(str, digits))
    return sign, ds, len(ds) + exp


def _fixed(ds: str, dp: int) -> str:
    if dp <= 0:
        return "0." + "0" * -dp + ds
    if dp >= len(ds):
        return ds + "0" * (dp - len(ds))
    return ds[:dp] + "." + ds[dp:]


def go_g(x: float) -> str:
    """``strconv.FormatFloat(x, 'g', -1, 64)`` (= ``fmt`` ``%v``): exponent form when exp < -4 or ≥ 6."""
    sign, ds, dp = _digits(x)
    if ds == "0":
        return sign + "0"
    exp = dp - 1
    if exp < -4 or exp >= 6:
        mant = ds[0] + ("." + ds[1:] if len(ds) > 1 else "")
        return f"{sign}{mant}e{'-' if exp < 0 else '+'}{abs(exp):02d}"
    return sign + _fixed(ds, dp)


def go_f(x: float) -> str:
    """``strconv.FormatFloat(x, 'f', -1, 64)``: shortest digits, never an exponent."""
    sign, ds, dp = _digits(x)
    return sign + ("0" if ds == "0" else _fixed(ds, dp))


def test_go_float_formatting():
    assert go_g(-0.017374228686094284) == "-0.017374228686094284"
    assert go_g(1.0) == "1"
    assert go_g(1.482850348111242e-05) == "1.482850348111242e-05"
    assert go_g(3345081.75) == "3.34508175e+06"
    assert go_g(703857.625) == "703857.625"
    assert go_g(0.0001) == "0.0001"
    assert go_f(36.8125) == "36.8125" and go_f(1e-7) == "0.0000001" and go_f(2e6) == "2000000"


# ----------------------------------------------------------------------------------------------------
# xsens-go's text layout
# ----------------------------------------------------------------------------------------------------

GO_NAMES = {"UtcTime": "UTCTime", "GnssPvtData": "GNSSPVTData", "GnssSatInfo": "GNSSSatInfo",
            "PositionEcef": "PositionECEF"}
SHOWS_COORDINATES = {"EulerAngles", "Quaternion", "RotationMatrix", "VelocityXYZ"}
SCALARS = {"Temperature", "AltitudeEllipsoid", "AltitudeMsl"}
LABELS = {"Quaternion": "Q0 Q1 Q2 Q3", "DeltaQ": "Q0 Q1 Q2 Q3", "RotationMatrix": "A B C D E F G H I",
          "LatLon": "Lat Lon"}
GO_PVT_LABELS = ("ITOW Year Month Day Hour Min Sec Valid TAcc Nano FixType Flags NumSV Reserved1 Lon Lat Height "
                 "HMSL HAcc VAcc VelN VelE VelD GSpeed HeadMot SAcc HeadAcc HeadVeh GDOP PDOP TDOP VDOP HDOP NDOP "
                 "EDOP").split()


def header(xdi: int) -> str:
    t = md.data_type(xdi)
    assert t is not None, f"unknown XDI 0x{xdi:04X}"
    name = GO_NAMES.get(t.name, t.name)
    if not t.is_float:
        return name
    fmt = md.NumberFormat(xdi & md.XDI_FORMAT_MASK).label
    if t.name in SHOWS_COORDINATES:
        return f"{name}({md.CoordinateSystem(xdi & md.XDI_COORD_MASK).label},{fmt})"
    return f"{name}({fmt})"


def rfc3339nano(v: dict) -> str:
    frac = f"{v['ns']:09d}".rstrip("0")
    return (f"{v['year']:04d}-{v['month']:02d}-{v['day']:02d}T{v['hour']:02d}:{v['minute']:02d}:{v['second']:02d}"
            + (f".{frac}" if frac else "") + "Z")


def render_item(item: md.DataItem) -> list[str]:
    name = item.name
    v = item.value
    lines = [header(item.xdi) + ":"]
    if name in SCALARS:
        lines.append("  " + go_f(v))
    elif item.data_type.is_float:
        labels = LABELS.get(name, "X Y Z").split()
        assert len(labels) == len(v)
        lines += [f"  {lab}:{go_g(x)}" for lab, x in zip(labels, v, strict=True)]
    elif name == "UtcTime":
        lines.append("  " + rfc3339nano(v))
    elif name == "StatusWord":
        lines.append(f"  {v:032b}")
    elif name == "StatusByte":
        lines.append(f"  {v:08b}")
    elif name == "GnssPvtData":
        lines += [f"  {lab}:{v[key]}" for lab, key in zip(GO_PVT_LABELS, md._GNSS_PVT_FIELDS, strict=True)]
    elif name == "GnssSatInfo":
        lines += [f"  ITOW:{v['itow']}", f"  NumSVS:{v['numsvs']}", f"  Res1:{v['res1']}", f"  Res2:{v['res2']}",
                  f"  Res3:{v['res3']}"]
    else:
        assert isinstance(v, int), name
        lines.append(f"  {v}")
    return lines


def golden_blocks(path: Path) -> list[list[list[str]]]:
    """output.golden → per message a list of items, each its text lines."""
    text = path.read_text()
    assert text.endswith("\n\n")
    messages = []
    for block in text[:-2].split("\n\n"):
        items: list[list[str]] = []
        for line in block.split("\n"):
            if line.startswith("  "):
                items[-1].append(line)
            else:
                items.append([line])
        messages.append(items)
    return messages


# ----------------------------------------------------------------------------------------------------
# the tests
# ----------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("n", SETS)
def test_framing_matches_messages_golden(n):
    data = (DATA / n / "output.bin").read_bytes()
    res = scan(data)
    golden = (DATA / n / "messages.golden").read_text().split()
    assert len(golden) == 100
    assert res.dropped_bytes == 0 and res.truncated is None
    assert [m.frame().hex() for m in res.messages] == golden
    # offsets are where each frame starts; frames are back to back
    ends = [m.offset + m.frame_length for m in res.messages]
    assert [m.offset for m in res.messages] == [0] + ends[:-1] and ends[-1] == len(data)
    assert all(m.mid == MID.MT_DATA2 and m.bid == 0xFF for m in res.messages)


@pytest.mark.parametrize("n", SETS)
def test_mtdata2_decodes_match_output_golden_item_by_item(n):
    messages = scan((DATA / n / "output.bin").read_bytes()).messages
    golden = golden_blocks(DATA / n / "output.golden")
    assert len(golden) == len(messages) == 100
    compared = 0
    for k, (msg, want) in enumerate(zip(messages, golden, strict=True)):
        items = md.decode_mtdata2(msg.payload)
        got = [render_item(it) for it in items]
        assert len(got) == len(want), f"message {k}: {len(got)} items, golden has {len(want)}"
        for it, g, w in zip(items, got, want, strict=True):
            assert g == w, f"message {k} (byte offset {msg.offset}), {it.name} at payload byte {it.offset}"
            compared += 1
    assert compared > 1000


@pytest.mark.parametrize("n", SETS)
def test_golden_whole_text_identical(n):
    """The concatenated rendering is byte-identical to output.golden (nothing extra, nothing missing)."""
    messages = scan((DATA / n / "output.bin").read_bytes()).messages
    text = "".join("\n".join(line for it in md.decode_mtdata2(m.payload) for line in render_item(it)) + "\n\n"
                   for m in messages)
    assert text == (DATA / n / "output.golden").read_text()


@pytest.mark.parametrize("n", SETS)
def test_output_configuration_matches_golden(n):
    raw = (DATA / n / "outputconfig.bin").read_bytes()
    cfg = decode_output_configuration(raw)
    lines = []
    for xdi, freq in cfg:
        lines.append(header(xdi) + ":")
        lines.append("  Max" if freq == 0xFFFF else f"  {freq} Hz")
    assert "\n".join(lines) == (DATA / n / "outputconfig.golden").read_text()
    # and the configuration re-encodes to the same bytes, also inside a SetOutputConfiguration frame
    from backend.devices.xbus import decode_frame, encode_output_configuration
    assert encode_output_configuration(cfg) == raw
    assert decode_frame(encode_frame(MID.SET_OUTPUT_CONFIGURATION, raw)).payload == raw


@pytest.mark.parametrize("n", SETS)
def test_reencoding_real_payloads_is_byte_exact(n):
    """decode → encode of every real payload gives the same bytes, in every number format."""
    for m in scan((DATA / n / "output.bin").read_bytes()).messages:
        assert md.encode_mtdata2(md.decode_mtdata2(m.payload)) == m.payload


def test_number_formats_of_the_sets():
    fmts = {}
    for n in SETS[:4]:
        m = scan((DATA / n / "output.bin").read_bytes()).messages[0]
        acc = [it for it in md.decode_mtdata2(m.payload) if it.type_id == md.ACCELERATION][0]
        fmts[n] = acc.number_format
    assert fmts == {"1": md.NumberFormat.FLOAT32, "2": md.NumberFormat.FP1220, "3": md.NumberFormat.FP1632,
                    "4": md.NumberFormat.FLOAT64}


def test_worked_frame_of_the_reference():
    """§5.5: the first message of set 1, field by field."""
    m = scan((DATA / "1" / "output.bin").read_bytes()).messages[0]
    d = md.as_dict(md.decode_mtdata2(m.payload))
    assert d["PacketCounter"] == 43398 and d["SampleTimeFine"] == 51703123
    assert d["StatusWord"] == 0x01800007
    assert d["UtcTime"] == dict(ns=121900000, year=2019, month=1, day=20, hour=13, minute=47, second=24, flags=0x37)
    assert [round(x, 7) for x in d["Acceleration"]] == [-0.0173742, -7.2557449, -1.2095525]
    assert [round(x, 7) for x in d["RateOfTurn"]] == [-0.0029657, 0.0022035, 0.0017226]
    # FP16.32 example of the reference: set 3, PacketCounter 43598
    for m in scan((DATA / "3" / "output.bin").read_bytes()).messages:
        items = md.decode_mtdata2(m.payload)
        d = md.as_dict(items)
        if d.get("PacketCounter") == 43598 and "Acceleration" in d:
            acc = [it for it in items if it.name == "Acceleration"][0]
            assert len(acc.data) == 18
            assert d["Acceleration"] == (0.04618605226278305, -7.263570785522461, -1.2180986404418945)
            break
    else:
        pytest.fail("PacketCounter 43598 not found in set 3")
