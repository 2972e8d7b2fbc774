"""Xbus framing and the resynchronising parser: reference frames, extended lengths, damage recovery, fuzz."""

from __future__ import annotations

import random
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from backend.devices.xbus import (
    MID,
    Configuration,
    DeviceConfiguration,
    Message,
    XbusError,
    XbusParser,
    decode_configuration,
    decode_device_id,
    decode_error,
    decode_firmware_rev,
    decode_frame,
    decode_product_code,
    encode_configuration,
    encode_frame,
    error_text,
    format_device_id,
    mid_name,
    parse_device_id,
    rate_from_period_guess,
    scan,
)

DATA = Path(__file__).resolve().parents[2] / "data" / "xsens-go" / "testdata"

# §2.2 of the reference: every frame checked there with the checksum rule
REFERENCE_FRAMES = [
    (MID.GOTO_CONFIG, b"", "FA FF 30 00 D1"),
    (MID.GOTO_CONFIG_ACK, b"", "FA FF 31 00 D0"),
    (MID.GOTO_MEASUREMENT, b"", "FA FF 10 00 F1"),
    (MID.GOTO_MEASUREMENT_ACK, b"", "FA FF 11 00 F0"),
    (MID.REQ_DID, b"", "FA FF 00 00 01"),
    (MID.DEVICE_ID, bytes.fromhex("00B4227C"), "FA FF 01 04 00 B4 22 7C AA"),
    (MID.REQ_PRODUCT_CODE, b"", "FA FF 1C 00 E5"),
    (MID.REQ_FW_REV, b"", "FA FF 12 00 EF"),
    (MID.SET_OUTPUT_CONFIGURATION, b"", "FA FF C0 00 41"),
    (MID.RESET, b"", "FA FF 40 00 C1"),
    (MID.WAKE_UP, b"", "FA FF 3E 00 C3"),
    (MID.WAKE_UP_ACK, b"", "FA FF 3F 00 C2"),
    (MID.ERROR, b"\x04", "FA FF 42 01 04 BA"),
    (MID.SET_OUTPUT_CONFIGURATION, bytes.fromhex("10 20 FF FF 10 60 FF FF 40 20 00 64 80 20 00 64 20 10 00 64"),
     "FA FF C0 14 10 20 FF FF 10 60 FF FF 40 20 00 64 80 20 00 64 20 10 00 64 35"),
    (MID.SET_OUTPUT_CONFIGURATION,
     bytes.fromhex("10 20 FF FF 10 60 FF FF 20 10 00 64 40 20 00 64 40 30 00 64 80 20 00 64 C0 20 00 64 E0 20 FF FF"),
     "FA FF C0 20 10 20 FF FF 10 60 FF FF 20 10 00 64 40 20 00 64 40 30 00 64 80 20 00 64 C0 20 00 64 E0 20 FF FF 13"),
]


@pytest.mark.parametrize("mid, payload, hexframe", REFERENCE_FRAMES)
def test_reference_frames(mid, payload, hexframe):
    frame = bytes.fromhex(hexframe)
    assert encode_frame(mid, payload) == frame
    m = decode_frame(frame)
    assert (m.bid, m.mid, m.payload) == (0xFF, mid, payload)


def test_extended_length():
    payload = bytes(range(256)) + bytes(44)                      # 300 bytes
    f = encode_frame(MID.MT_DATA2, payload)
    assert f[:6] == bytes.fromhex("FA FF 36 FF 01 2C") and len(f) == 300 + 7
    assert decode_frame(f).payload == payload
    assert sum(f[1:]) % 256 == 0
    # boundaries: 254 is standard, 255 extended; the .mtb logs hold 15410-byte messages; 65535 is the max
    assert len(encode_frame(1, bytes(254))) == 254 + 5 and encode_frame(1, bytes(254))[3] == 254
    assert encode_frame(1, bytes(255))[3:6] == bytes.fromhex("FF 00 FF")
    for n in (15410, 65535):
        f = encode_frame(0x98, bytes([7]) * n, bid=3)
        m = decode_frame(f)
        assert m.payload == bytes([7]) * n and m.bid == 3 and Message(3, 0x98, m.payload).frame_length == len(f)
    with pytest.raises(ValueError):
        encode_frame(1, bytes(65536))


def test_decode_frame_errors_name_the_byte():
    good = encode_frame(MID.DEVICE_ID, bytes.fromhex("00B4227C"))
    with pytest.raises(XbusError, match="byte offset 0: expected the preamble"):
        decode_frame(b"\x00" + good[1:])
    with pytest.raises(XbusError, match=r"byte offset 8: bad checksum 0xAB \(expected 0xAA\)"):
        decode_frame(good[:-1] + b"\xab")
    with pytest.raises(XbusError, match="truncated"):
        decode_frame(good[:-2])
    with pytest.raises(XbusError, match="byte offset 9: 1 bytes after"):
        decode_frame(good + b"\x00")


def test_payload_helpers():
    assert decode_error(b"\x04").text == "message invalid or not implemented"
    assert str(decode_error(b"\x21")) == "device error 33 (0x21): invalid parameter"
    assert error_text(17) == "bus initialisation failure" and error_text(200) == "unknown error"
    assert decode_device_id(bytes.fromhex("00B4227C")) == 0x00B4227C
    assert decode_product_code(b"MTi-30-2A8G4" + b" " * 8) == "MTi-30-2A8G4"
    assert decode_firmware_rev(bytes((4, 0, 2))) == (4, 0, 2)
    assert format_device_id(0x00B4227B) == "00B4227B"
    assert parse_device_id("00b4227b") == parse_device_id("0x00B4227B") == parse_device_id(0x00B4227B)
    for bad in ("00B4227G", "", "123456789", True, -1):
        with pytest.raises(ValueError):
            parse_device_id(bad)
    assert mid_name(0x31) == "GoToConfigAck" and mid_name(0x36) == "MTData2" and mid_name(0x9C) == "MID 0x9C"
    assert mid_name(0xC1) == "OutputConfiguration/GotoOperationalAck"


def test_configuration_round_trip_and_layout():
    devs = tuple(DeviceConfiguration(d, 0x35, 2, 0, bytes((0, 0, 4, 14, 0, 0, 0, 0)))
                 for d in (0x00B4227B, 0x00B4227C))
    cfg = Configuration(0x012005D6, 1152, devs, date="20250101", time="12000000")
    p = encode_configuration(cfg)
    assert len(p) == 98 + 20 * 2
    assert p[:6] == bytes.fromhex("01 20 05 D6 04 80") and p[96:98] == b"\x00\x02"
    assert p[98:102] == bytes.fromhex("00 B4 22 7B")
    back = decode_configuration(p)
    assert back == cfg
    assert back.devices[0].firmware_guess() == (4, 14, 0)
    assert rate_from_period_guess(1152) == 100.0 and rate_from_period_guess(960) == 120.0
    with pytest.raises(XbusError, match="for 2 devices has 138 bytes"):
        decode_configuration(p[:-1])


# ----------------------------------------------------------------------------------------------------
# the parser
# ----------------------------------------------------------------------------------------------------

def golden_stream(n: str = "1") -> bytes:
    return (DATA / n / "output.bin").read_bytes()


def frames_of(data: bytes) -> list[tuple[int, bytes]]:
    """(offset, frame bytes) of a clean stream."""
    res = scan(data)
    assert res.dropped_bytes == 0
    return [(m.offset, m.frame()) for m in res.messages]


def check_recovery(data: bytes, real: list[tuple[int, bytes]], res) -> int:
    """Every message reported is really at its offset; every real (intact) frame is recovered unless an
    accepted message overlaps it (a false frame whose checksum passed by chance, 1/256 per candidate).
    Returns the number of real frames recovered."""
    got = {m.offset: m for m in res.messages}
    spans = sorted((m.offset, m.offset + m.frame_length) for m in res.messages)
    for m in res.messages:
        assert data[m.offset:m.offset + m.frame_length] == m.frame()
    assert res.dropped_bytes == len(data) - sum(b - a for a, b in spans)
    recovered = 0
    for off, fr in real:
        if off in got and got[off].frame() == fr:
            recovered += 1
            continue
        overlapping = [s for s in spans if s[0] < off + len(fr) and off < s[1]]
        assert overlapping, f"intact frame at byte offset {off} not recovered"
    return recovered


def test_clean_stream_zero_dropped_and_streaming_equals_whole():
    data = golden_stream("4")
    whole = scan(data)
    parser = XbusParser(lookahead=True)
    streamed = []
    rng = random.Random(1)
    i = 0
    while i < len(data):
        k = rng.randint(1, 97)
        streamed += parser.feed(data[i:i + k])
        i += k
    streamed += parser.finish()
    assert streamed == whole.messages and parser.dropped_bytes == 0 and parser.truncated is None
    assert parser.messages == 100


def test_garbage_without_preambles_costs_nothing_and_is_located():
    real = frames_of(golden_stream("2"))
    rng = random.Random(2)
    parts, garbage_runs, pos, shifted = [], [], 0, []
    for k, (_, fr) in enumerate(real):
        if k % 7 == 3:
            g = bytes(rng.choice([b for b in range(256) if b != 0xFA]) for _ in range(rng.randint(1, 40)))
            parts.append(g)
            garbage_runs.append((pos, len(g)))
            pos += len(g)
        parts.append(fr)
        shifted.append((pos, fr))
        pos += len(fr)
    data = b"".join(parts)
    res = scan(data)
    assert [(m.offset, m.frame()) for m in res.messages] == shifted
    assert res.dropped_runs == garbage_runs
    assert res.dropped_bytes == sum(n for _, n in garbage_runs)


@pytest.mark.parametrize("where", ["preamble", "length", "payload", "checksum"])
def test_flipped_byte_loses_only_its_frame(where):
    real = frames_of(golden_stream("1"))
    data = bytearray(b"".join(fr for _, fr in real))
    k = 40
    off, fr = real[k]
    pos = off + {"preamble": 0, "length": 3, "payload": 20, "checksum": len(fr) - 1}[where]
    data[pos] ^= 0x5A
    res = scan(bytes(data))
    got = [(m.offset, m.frame()) for m in res.messages]
    assert got == real[:k] + real[k + 1:]
    assert res.dropped_runs == [(off, len(fr))] and res.truncated is None


def test_truncated_frame_in_the_middle_and_at_the_end():
    real = frames_of(golden_stream("3"))
    k = 10
    off, fr = real[k]
    cut = 30
    data = b"".join(f for _, f in real[:k]) + fr[:-cut] + b"".join(f for _, f in real[k + 1:])
    res = scan(data)
    expect = real[:k] + [(o - cut, f) for o, f in real[k + 1:]]
    assert [(m.offset, m.frame()) for m in res.messages] == expect
    assert res.dropped_runs == [(off, len(fr) - cut)]
    # cut at the very end: reported as truncated with its offset and lengths
    last_off, last = real[-1]
    res = scan(b"".join(f for _, f in real)[:-5])
    assert len(res.messages) == 99
    assert res.truncated is not None and res.truncated.offset == last_off
    assert res.truncated.expected == len(last) and res.truncated.available == len(last) - 5
    # while streaming the incomplete frame waits; finish() reports it
    p = XbusParser()
    assert len(p.feed(b"".join(f for _, f in real)[:-5])) == 99
    assert p.pending == len(last) - 5 and p.offset == last_off
    assert p.finish() == [] and p.truncated.offset == last_off


@pytest.mark.parametrize("storm, lost", [(b"\xfa", 2), (b"\xfa\xff\x36\xff\xff\xff", 0), (b"\xfa\xff\x36\xfe", 0),
                                         (b"\xfa\x00\xfa\xff", 0)])
def test_checksum_storm(storm, lost):
    """Thousands of false preambles (some announcing 65535-byte frames) before, between and after real
    frames, in linear time (prefix-sum checksums).  Every real frame is recovered except where a false
    candidate starting in the storm passes the checksum by chance (1 in 256) *and* ends right before the
    next real preamble, so that it is indistinguishable from a real frame: with the all-0xFA storm that
    happens once here and swallows two real frames (each about 255 false candidates overlap a real frame)."""
    real = frames_of(golden_stream("5"))
    noise = storm * (20000 // len(storm))
    parts = [noise]
    shifted = []
    pos = len(noise)
    for k, (_, fr) in enumerate(real):
        shifted.append((pos, fr))
        parts.append(fr)
        pos += len(fr)
        if k % 25 == 0:
            parts.append(storm * 50)
            pos += len(storm) * 50
    parts.append(noise)
    data = b"".join(parts)
    res = scan(data)
    assert check_recovery(data, shifted, res) == len(real) - lost
    # streamed in small chunks, the same messages come out
    p = XbusParser(lookahead=True)
    out = []
    for i in range(0, len(data), 4096):
        out += p.feed(data[i:i + 4096])
    out += p.finish()
    assert out == res.messages


def test_max_payload_limits_waiting_for_false_frames():
    real = frames_of(golden_stream("1"))[:5]
    data = b"\xfa\xff\x36\xff\xff\xff" + b"".join(f for _, f in real)
    p = XbusParser()
    assert p.feed(data) == []                       # waits for the announced 65535-byte frame
    assert [m.frame() for m in p.finish()] == [f for _, f in real]      # ... until the stream ends
    p2 = XbusParser(max_payload=2048)                   # a bound: the false header is dropped at once
    assert [m.frame() for m in p2.feed(data)] == [f for _, f in real] and p2.dropped_bytes == 6


def test_feed_after_finish_refused():
    p = XbusParser()
    p.finish()
    with pytest.raises(RuntimeError):
        p.feed(b"\xfa")


@st.composite
def damaged_streams(draw):
    n = draw(st.integers(1, 12))
    frames = []
    for _ in range(n):
        size = draw(st.sampled_from([0, 1, 5, 53, 254, 255, 300]))
        payload = draw(st.binary(min_size=size, max_size=size))
        frames.append(encode_frame(draw(st.integers(0, 255)), payload, bid=draw(st.integers(0, 255))))
    parts, real, pos = [], [], 0
    for fr in frames:
        g = draw(st.binary(max_size=12) | st.just(b"\xfa") | st.just(b"\xfa\xff\x36\xff"))
        parts.append(g)
        pos += len(g)
        real.append((pos, fr))
        parts.append(fr)
        pos += len(fr)
    parts.append(draw(st.binary(max_size=8)))
    return b"".join(parts), real


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(damaged_streams(), st.integers(1, 64))
def test_property_recovery_after_garbage(case, chunk):
    data, real = case
    res = scan(data)
    check_recovery(data, real, res)
    p = XbusParser(lookahead=True)
    out = []
    for i in range(0, len(data), chunk):
        out += p.feed(data[i:i + chunk])
    out += p.finish()
    assert out == res.messages and p.dropped_bytes == res.dropped_bytes


@settings(max_examples=150, deadline=None)
@given(st.data())
def test_property_flipped_byte(data_):
    real = frames_of(golden_stream("1"))[:20]
    data = bytearray(b"".join(f for _, f in real))
    pos = data_.draw(st.integers(0, len(data) - 1))
    data[pos] ^= data_.draw(st.integers(1, 255))
    res = scan(bytes(data))
    damaged = [k for k, (o, f) in enumerate(real) if o <= pos < o + len(f)][0]
    intact = [r for k, r in enumerate(real) if k != damaged]
    check_recovery(bytes(data), intact, res)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=3000) | damaged_streams().map(lambda c: c[0]), st.integers(1, 300), st.booleans())
def test_fuzz_parser_never_raises(data, chunk, lookahead):
    p = XbusParser(lookahead=lookahead)
    out = []
    for i in range(0, len(data), chunk):
        out += p.feed(data[i:i + chunk])
    out += p.finish()
    for m in out:
        assert data[m.offset:m.offset + m.frame_length] == m.frame()
    assert [m.offset for m in out] == sorted(m.offset for m in out)
    assert p.dropped_bytes + sum(m.frame_length for m in out) == len(data)
    if lookahead:
        assert out == scan(data).messages


def test_default_parser_returns_a_frame_that_ends_the_data_at_once():
    """Request/acknowledge traffic: the ack is the last thing received and must not wait for more."""
    ack = encode_frame(MID.GOTO_CONFIG_ACK)
    p = XbusParser()
    assert p.feed(b"\x00\x13" + ack) == [Message(0xFF, MID.GOTO_CONFIG_ACK, b"", 2)]
    assert p.dropped_bytes == 2 and p.pending == 0
    p = XbusParser(lookahead=True)
    assert p.feed(ack) == [] and p.feed(ack) == [Message(0xFF, MID.GOTO_CONFIG_ACK, b"", 0)]
    assert p.finish() == [Message(0xFF, MID.GOTO_CONFIG_ACK, b"", 5)]
