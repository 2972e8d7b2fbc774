"""fake_device: the simulators' bytes are exactly the reference's (§12 checklist), read raw from the
pseudo-terminal with pyserial; fault injection does what it says."""

from __future__ import annotations

import struct
import time
from itertools import pairwise

import numpy as np
import pytest
import serial

from backend.devices import awinda as aw
from backend.devices.fake_device import FakeRig, parse_fail
from backend.devices.xbus import MID, XbusParser, encode_frame

pytestmark = pytest.mark.usefixtures("time_limit")


def _cs(body: bytes) -> bytes:
    return bytes([(-sum(body)) & 0xFF])


def _exchange(ser: serial.Serial, request_hex: str, n: int) -> bytes:
    ser.write(bytes.fromhex(request_hex))
    return ser.read(n)


def _read_for(ser: serial.Serial, seconds: float) -> bytes:
    """Everything that arrives within ``seconds`` (a pseudo-terminal buffers only 4 KiB)."""
    out = bytearray()
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        out += ser.read(max(1, ser.in_waiting))
    return bytes(out)


def test_mti_config_bytes(lunge):
    with FakeRig.mti_pair(lunge.recording, segments=("thigh",)) as rig:
        with serial.Serial(rig.paths["thigh"], 115200, timeout=1.0) as ser:
            assert _exchange(ser, "FA FF 30 00 D1", 5) == bytes.fromhex("FA FF 31 00 D0")
            assert _exchange(ser, "FA FF 00 00 01", 9) == bytes.fromhex("FA FF 01 04 03 30 1A 01") + _cs(
                bytes.fromhex("FF 01 04 03 30 1A 01"))
            assert _exchange(ser, "FA FF 77 00 8A", 6) == bytes.fromhex("FA FF 42 01 04 BA")   # unknown MID
            code = _exchange(ser, "FA FF 1C 00 E5", 25)
            assert code[:4] == bytes.fromhex("FA FF 1D 14") and code[4:24] == b"MTi-3-8A7G6".ljust(20)
            assert _exchange(ser, "FA FF 12 00 EF", 8)[:7] == bytes.fromhex("FA FF 13 03 01 0C 00")
            assert len(_exchange(ser, "FA FF 0C 00 F5", 123)[4:-1]) == 118        # 98 + 20·1 (§4)
            # SetOutputConfiguration: 0xFFFF on a float type is replaced by the maximum rate
            req = encode_frame(0xC0, bytes.fromhex("10 20 FF FF 10 60 FF FF 40 20 FF FF 80 20 FF FF"))
            ser.write(req)
            ack = ser.read(21)
            assert ack == encode_frame(0xC1, bytes.fromhex("10 20 FF FF 10 60 FF FF 40 20 01 90 80 20 01 90"))
            # an item the simulator cannot produce: invalid parameter
            ser.write(encode_frame(0xC0, bytes.fromhex("20 10 00 64")))
            assert ser.read(6) == bytes.fromhex("FA FF 42 01 21 9D")
            ser.write(encode_frame(0xC0, b""))                                        # empty: the current one
            assert ser.read(21) == ack


def test_mti_data_bytes(lunge):
    rec = lunge.recording
    with FakeRig.mti_pair(rec, speed=20) as rig:
        frames = {}
        for seg in ("thigh", "shank"):
            with serial.Serial(rig.paths[seg], 115200, timeout=1.0) as ser:
                ser.write(encode_frame(0xC0, bytes.fromhex("10 20 FF FF 10 60 FF FF 40 20 00 64 80 20 00 64")))
                assert ser.read(21)[2] == 0xC1
                assert _exchange(ser, "FA FF 10 00 F1", 5) == bytes.fromhex("FA FF 11 00 F0")
                frames[seg] = _read_for(ser, 0.1)      # 2 s of device time at speed 20
                ser.write(bytes.fromhex("FA FF 30 00 D1"))
            dev = rig.devices[seg]
            first = bytes(frames[seg][:47])
            i = (struct.unpack(">H", first[7:9])[0] - dev.pc0) % 65536
            acc = np.float32(getattr(rec, f"{seg}_acc")[i])
            gyr = np.float32(getattr(rec, f"{seg}_gyr")[i])
            stf = (dev.stf0 + i * 100) & 0xFFFFFFFF
            # built by hand from §5: FA FF 36 2A | 10 20 02 pc | 10 60 04 stf | 40 20 0C acc | 80 20 0C gyr | CS
            body = (bytes.fromhex("FF 36 2A 10 20 02") + struct.pack(">H", (dev.pc0 + i) & 0xFFFF)
                    + bytes.fromhex("10 60 04") + struct.pack(">I", stf) + bytes.fromhex("40 20 0C")
                    + struct.pack(">3f", *acc) + bytes.fromhex("80 20 0C") + struct.pack(">3f", *gyr))
            assert first == b"\xFA" + body + _cs(body)
            msgs = XbusParser().feed(frames[seg])
            pcs = [struct.unpack(">H", m.payload[3:5])[0] for m in msgs]
            stfs = [struct.unpack(">I", m.payload[8:12])[0] for m in msgs]
            assert len(msgs) > 100 and all((b - a) % 65536 == 1 for a, b in pairwise(pcs))
            assert all((b - a) % 2 ** 32 == 100 for a, b in pairwise(stfs))


def test_awinda_stream_bytes(lunge):
    with FakeRig.awinda(lunge.recording, speed=20, loss=0.05, seed=3) as rig:
        dev = rig.devices["station"]
        with serial.Serial(rig.paths["station"], 115200, timeout=1.0) as ser:
            assert _exchange(ser, "FA FF 00 00 01", 9) == bytes.fromhex("FA FF 01 04 01 20 05 D6") + _cs(
                bytes.fromhex("FF 01 04 01 20 05 D6"))
            assert _exchange(ser, "FA FF 1C 00 E5", 25)[4:24] == b"AW-A2".ljust(20)
            ser.write(encode_frame(0xC0, bytes.fromhex("C8 10 00 64")))
            assert ser.read(9) == encode_frame(0xC1, bytes.fromhex("C8 10 00 64"))
            assert _exchange(ser, "FA FF B2 01 13 3B", 5) == encode_frame(0xB3)         # EnableMaster ch 19
            time.sleep(0.25)                                                            # MTws connect
            assert _exchange(ser, "FA FF 10 00 F1", 5) == bytes.fromhex("FA FF 11 00 F0")
            ser.write(encode_frame(0xCC))                                               # StartRecording
            data = _read_for(ser, 0.5)
            ser.write(encode_frame(0x30))
    msgs = XbusParser().feed(data)
    mids = [m.mid for m in msgs]
    assert MID.START_RECORDING_ACK in mids
    start = [m for m in msgs if m.mid == MID.MASTER_INDICATION and m.payload[0] == 0x11]
    assert len(start) == 1 and len(start[0].payload) == 7                       # FA FF 46 07 11 …
    data_msgs = [m for m in msgs if m.mid == MID.MT_DATA2]
    retx = set()
    seg_of = {1: "thigh", 2: "shank"}
    for m in data_msgs:
        raw = m.frame()
        assert raw[:4] == bytes((0xFA, m.bid, 0x36, 0x35)) and raw[7 + 46:7 + 49] == bytes.fromhex("E0 40 01")
        assert raw[4:7] in (bytes.fromhex("C8 10 2E"), bytes.fromhex("C8 11 2E"))
        snap = aw.decode_snapshot(raw[7:53])
        assert snap.device_id == {1: 0x00B4227B, 2: 0x00B4227C}[m.bid]
        if raw[5] == 0x11:
            retx.add((seg_of[m.bid], snap.frame - dev.first_frame))
    sent_again = {(seg, j) for seg, js in dev.stats.retransmitted.items() for j in js}
    dropped = {(seg, j) for seg, js in dev.stats.dropped.items() for j in js}
    assert retx and retx <= sent_again <= dropped
    # per frame: one message per MTw, in a fixed non-bid order (2 then 1), sharing the frame number
    live = [m for m in data_msgs if m.payload[1] == 0x10]
    assert {m.bid for m in live} == {1, 2}


def test_loss_and_unplug(lunge):
    with FakeRig.mti_pair(lunge.recording, segments=("thigh",), speed=20, loss=0.1, unplug_after=2.0,
                          seed=5) as rig:
        dev = rig.devices["thigh"]
        with serial.Serial(rig.paths["thigh"], 115200, timeout=0.5) as ser:
            assert _exchange(ser, "FA FF 10 00 F1", 5) == bytes.fromhex("FA FF 11 00 F0")
            got = bytearray()
            with pytest.raises(serial.SerialException):
                while True:
                    got += ser.read(max(1, ser.in_waiting))
        assert rig.wait(2.0) and dev.unplugged
    msgs = XbusParser().feed(bytes(got))
    received = {(struct.unpack(">H", m.payload[3:5])[0] - dev.pc0) % 65536 for m in msgs}
    dropped = set(dev.stats.dropped["thigh"])
    first = min(received | dropped)
    # the device sent exactly 2 s of data at 100 Hz (each sample sent or dropped), then the unplug
    assert dev.stats.intact("thigh") | dropped == set(range(first, first + 200))
    assert received.isdisjoint(dropped) and 10 <= len(dropped) <= 35
    # the host got all of it but what was in flight when the port went away (a hangup discards it)
    assert set(range(first, first + 180)) <= received | dropped


def test_parse_fail():
    assert parse_fail("C0:33") == (0xC0, 33) and parse_fail("b2") == (0xB2, 4)
    with pytest.raises(ValueError, match="MID in hex and the code in decimal"):
        parse_fail("xyz")
