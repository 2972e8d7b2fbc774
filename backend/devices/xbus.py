"""Xbus message framing (§2), message identifiers (§3), error codes (§3.4) and the Configuration (§4).

A frame is::

    standard (payload 0..254 B):  FA | BID | MID | LEN | DATA[LEN] | CS
    extended (any uint16 length): FA | BID | MID | FF | LEN_HI | LEN_LO | DATA[LEN] | CS

with ``CS = -(sum of BID..last DATA byte) & 0xFF``, so that the bytes from BID through CS sum to 0 mod 256.
Multi-byte payload fields are big-endian.

:class:`XbusParser` is the resynchronising streaming parser of §2.1: it scans for the preamble, waits for
the whole frame, and on a bad checksum drops **one** byte (never the candidate frame) and rescans, so a
damaged byte costs at most the frame it is in.  Checksums are checked in O(1) from a running prefix sum,
so a "checksum storm" (a stream of false preambles with long lengths) stays linear in time.

Pure Python + numpy; no serial port here.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

PREAMBLE = 0xFA
EXTENDED_LENGTH = 0xFF          # LEN byte that announces a 2-byte big-endian length
MAX_STANDARD_PAYLOAD = 254
MAX_PAYLOAD = 0xFFFF

BID_MASTER = 0xFF               # master / stand-alone device; hosts send with this BID
BID_BROADCAST = 0x00
BID_FIRST_MT = 0x01             # first MT on a bus; on an Awinda station: MTw k has BID k (1..32)


class MID(IntEnum):
    """Xbus message identifiers (XSPUB ``xsxbusmessageid.h``; §3.2, §3.3).  Acknowledge = request + 1.

    Some values are shared by two messages (``SET_OUTPUT_CONFIGURATION`` = ``GOTO_OPERATIONAL``,
    ``REQ_BATTERY_LEVEL`` = InitTrackMode); :func:`mid_name` names both.
    """

    REQ_DID = 0x00
    DEVICE_ID = 0x01
    SET_PERIOD = 0x04
    REQ_PERIOD_ACK = 0x05
    REQ_CONFIGURATION = 0x0C
    CONFIGURATION = 0x0D
    RESTORE_FACTORY_DEF = 0x0E
    RESTORE_FACTORY_DEF_ACK = 0x0F
    GOTO_MEASUREMENT = 0x10
    GOTO_MEASUREMENT_ACK = 0x11
    REQ_FW_REV = 0x12
    FIRMWARE_REV = 0x13
    SET_BAUDRATE = 0x18
    SET_BAUDRATE_ACK = 0x19
    REQ_PRODUCT_CODE = 0x1C
    PRODUCT_CODE = 0x1D
    REQ_HARDWARE_VERSION = 0x1E
    HARDWARE_VERSION = 0x1F
    SET_NO_ROTATION = 0x22
    SET_NO_ROTATION_ACK = 0x23
    SET_SYNC_STATION_MODE = 0x2A
    SET_SYNC_STATION_MODE_ACK = 0x2B
    SET_SYNC_SETTINGS = 0x2C
    SET_SYNC_SETTINGS_ACK = 0x2D
    GOTO_CONFIG = 0x30
    GOTO_CONFIG_ACK = 0x31
    MT_DATA = 0x32
    REQ_DATA = 0x34
    REQ_DATA_ACK = 0x35
    MT_DATA2 = 0x36
    REQ_RETRANSMISSION = 0x3C
    REQ_RETRANSMISSION_ACK = 0x3D
    WAKE_UP = 0x3E
    WAKE_UP_ACK = 0x3F
    RESET = 0x40
    RESET_ACK = 0x41
    ERROR = 0x42
    WARNING = 0x43
    MASTER_INDICATION = 0x46
    XSB_DATA = 0x47
    SET_OPTION_FLAGS = 0x48
    SET_OPTION_FLAGS_ACK = 0x49
    END_OF_RECORDING = 0x4E
    END_OF_RECORDING_ACK = 0x4F
    DISCARD_RETRANSMISSIONS = 0x54
    DISCARD_RETRANSMISSIONS_ACK = 0x55
    REQ_AVAILABLE_FILTER_PROFILES = 0x62
    AVAILABLE_FILTER_PROFILES = 0x63
    SET_FILTER_PROFILE = 0x64
    SET_FILTER_PROFILE_ACK = 0x65
    KEEP_ALIVE = 0x70
    KEEP_ALIVE_ACK = 0x71
    SET_CONNECTION_SETTINGS = 0x78
    SET_CONNECTION_SETTINGS_ACK = 0x79
    REQ_STATION_OPTIONS = 0x7C
    REQ_STATION_OPTIONS_ACK = 0x7D
    SET_LOCATION_ID = 0x84
    SET_LOCATION_ID_ACK = 0x85
    REQ_BATTERY_LEVEL = 0x88
    BATTERY_LEVEL = 0x89
    REQ_MASTER_SETTINGS = 0x8A
    MASTER_SETTINGS = 0x8B
    EMTS_DATA = 0x91
    RESET_ORIENTATION = 0xA4
    RESET_ORIENTATION_ACK = 0xA5
    SCAN_CHANNELS = 0xB0
    SCAN_CHANNELS_ACK = 0xB1
    ENABLE_MASTER = 0xB2
    ENABLE_MASTER_ACK = 0xB3
    DISABLE_MASTER = 0xB4
    DISABLE_MASTER_ACK = 0xB5
    REQ_RADIO_CHANNEL = 0xB6
    REQ_RADIO_CHANNEL_ACK = 0xB7
    SET_CLIENT_PRIORITY = 0xB8
    SET_CLIENT_PRIORITY_ACK = 0xB9
    SET_WIRELESS_CONFIG = 0xBA
    SET_WIRELESS_CONFIG_ACK = 0xBB
    UPDATE_BIAS = 0xBC
    UPDATE_BIAS_ACK = 0xBD
    SET_OUTPUT_CONFIGURATION = 0xC0
    OUTPUT_CONFIGURATION = 0xC1
    SET_TRANSPORT_MODE = 0xC2
    SET_TRANSPORT_MODE_ACK = 0xC3
    ACCEPT_MTW = 0xC4
    ACCEPT_MTW_ACK = 0xC5
    REJECT_MTW = 0xC6
    REJECT_MTW_ACK = 0xC7
    INFO_REQUEST = 0xC8
    INFO_REQUEST_ACK = 0xC9
    REQ_FRAME_RATES = 0xCA
    REQ_FRAME_RATES_ACK = 0xCB
    START_RECORDING = 0xCC
    START_RECORDING_ACK = 0xCD
    STOP_RECORDING = 0xCE
    STOP_RECORDING_ACK = 0xCF
    SET_ERROR_MODE = 0xDA
    SET_ERROR_MODE_ACK = 0xDB
    SET_ALIGNMENT_ROTATION = 0xEC
    SET_ALIGNMENT_ROTATION_ACK = 0xED
    EXTENDED_MESSAGE_ID = 0xEE
    SET_DEVICE_ID_CONTEXT = 0xFE
    SET_DEVICE_ID_CONTEXT_ACK = 0xFF


GOTO_OPERATIONAL = MID.SET_OUTPUT_CONFIGURATION          # Awinda master: same value (§3.3)
GOTO_OPERATIONAL_ACK = MID.OUTPUT_CONFIGURATION
INIT_TRACK_MODE = MID.REQ_BATTERY_LEVEL

_SHARED_NAMES = {0xC0: "SetOutputConfiguration/GotoOperational", 0xC1: "OutputConfiguration/GotoOperationalAck",
                 0x88: "ReqBatteryLevel/InitTrackMode", 0x89: "BatteryLevel/InitTrackModeAck"}


def mid_name(mid: int) -> str:
    """A readable name for a message identifier, e.g. ``'MTData2'``, ``'GoToConfigAck'``, ``'MID 0x9C'``."""
    if mid in _SHARED_NAMES:
        return _SHARED_NAMES[mid]
    try:
        m = MID(mid)
    except ValueError:
        return f"MID 0x{mid:02X}"
    special = {MID.MT_DATA2: "MTData2", MID.MT_DATA: "MTData", MID.REQ_DID: "ReqDID", MID.DEVICE_ID: "DeviceID",
               MID.REQ_FW_REV: "ReqFWRev", MID.FIRMWARE_REV: "FirmwareRev", MID.EMTS_DATA: "EmtsData",
               MID.GOTO_CONFIG: "GoToConfig", MID.GOTO_CONFIG_ACK: "GoToConfigAck",
               MID.GOTO_MEASUREMENT: "GoToMeasurement", MID.GOTO_MEASUREMENT_ACK: "GoToMeasurementAck"}
    if m in special:
        return special[m]
    return "".join(part.capitalize() for part in m.name.split("_"))


# ----------------------------------------------------------------------------------------------------
# errors (§3.4)
# ----------------------------------------------------------------------------------------------------

ERROR_CODES: dict[int, str] = {
    0: "OK",
    1: "no bus communication",
    2: "InitBus/SetBID not issued",
    3: "period invalid",
    4: "message invalid or not implemented",
    32: "baud rate out of range",
    33: "invalid parameter",
    35: "TX PC buffer full",
    36: "TX PC buffer overflow",
    37: "wireless subsystem failed",
    40: "device error",
    41: "data overflow (baud rate too low)",
    42: "sample buffer full during communication outage",
    43: "external trigger misbehaving",
    44: "sample stream ordering error",
    45: "power dip",
    46: "current limiter",
    47: "temperature out of range",
    48: "battery low",
    49: "filter profile not available",
    50: "non-volatile settings invalid",
    51: "control denied",
}


def error_text(code: int) -> str:
    """The meaning of a device error code (payload of an Error ``0x42`` message)."""
    if code in ERROR_CODES:
        return ERROR_CODES[code]
    if 16 <= code <= 21:
        return "bus initialisation failure"
    if 24 <= code <= 30:
        return "measurement/timer failure"
    return "unknown error"


@dataclass(frozen=True)
class DeviceError:
    """A decoded Error (``0x42``) message: ``code`` and its meaning."""

    code: int
    text: str

    def __str__(self) -> str:
        return f"device error {self.code} (0x{self.code:02X}): {self.text}"


def decode_error(payload: bytes) -> DeviceError:
    """Decode the payload of an Error message (1 byte code; tolerates a longer payload, reads byte 0)."""
    if len(payload) < 1:
        raise XbusError("an Error message needs a 1-byte error code, the payload is empty")
    return DeviceError(payload[0], error_text(payload[0]))


class XbusError(ValueError):
    """Bytes that are not a valid Xbus frame or payload.  ``offset`` is the byte offset it concerns."""

    def __init__(self, message: str, offset: int | None = None) -> None:
        super().__init__(f"byte offset {offset}: {message}" if offset is not None else message)
        self.offset = offset
        self.reason = message


# ----------------------------------------------------------------------------------------------------
# frames
# ----------------------------------------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class Message:
    """One Xbus message.  ``offset``: byte offset of its preamble in the stream it was read from."""

    bid: int
    mid: int
    payload: bytes
    offset: int = 0

    @property
    def frame_length(self) -> int:
        """Length of the whole frame in bytes (``LEN + 5`` standard, ``LEN + 7`` extended)."""
        return len(self.payload) + (5 if len(self.payload) <= MAX_STANDARD_PAYLOAD else 7)

    @property
    def name(self) -> str:
        return mid_name(self.mid)

    def frame(self) -> bytes:
        """The message encoded as a frame (standard or extended length, with checksum)."""
        return encode_frame(self.mid, self.payload, bid=self.bid)


def checksum(body: bytes) -> int:
    """Checksum byte for ``body`` = the bytes BID .. last data byte."""
    return (-sum(body)) & 0xFF


def encode_frame(mid: int, payload: bytes = b"", *, bid: int = BID_MASTER) -> bytes:
    """Encode one frame.  Payloads up to 254 bytes use the standard length byte, longer ones the extended
    2-byte length (as XSPUB and ETHZ do).  Raises ValueError for a payload over 65535 bytes or a BID/MID
    outside 0..255."""
    payload = bytes(payload)
    n = len(payload)
    if not (0 <= bid <= 0xFF and 0 <= mid <= 0xFF):
        raise ValueError(f"bid and mid must be bytes, got bid={bid}, mid={mid}")
    if n > MAX_PAYLOAD:
        raise ValueError(f"payload of {n} bytes is longer than the Xbus maximum of {MAX_PAYLOAD}")
    if n <= MAX_STANDARD_PAYLOAD:
        header = bytes((bid, mid, n))
    else:
        header = bytes((bid, mid, EXTENDED_LENGTH, n >> 8, n & 0xFF))
    body = header + payload
    return bytes((PREAMBLE,)) + body + bytes((checksum(body),))


def decode_frame(data: bytes) -> Message:
    """Decode exactly one frame (no bytes before or after it).  Raises :class:`XbusError` naming the byte
    offset of the problem."""
    data = bytes(data)
    if not data:
        raise XbusError("no bytes, expected an Xbus frame", 0)
    if data[0] != PREAMBLE:
        raise XbusError(f"expected the preamble 0xFA, found 0x{data[0]:02X}", 0)
    if len(data) < 5:
        raise XbusError(f"frame is truncated: {len(data)} bytes, a frame has at least 5", len(data))
    ln, hl = data[3], 4
    if ln == EXTENDED_LENGTH:
        if len(data) < 7:
            raise XbusError(f"extended-length frame is truncated: {len(data)} bytes, at least 7 needed", len(data))
        ln, hl = (data[4] << 8) | data[5], 6
    end = hl + ln + 1
    if len(data) < end:
        raise XbusError(f"frame is truncated: the length field says {end} bytes, only {len(data)} present",
                        len(data))
    if len(data) > end:
        raise XbusError(f"{len(data) - end} bytes after the end of the frame", end)
    if sum(data[1:end]) & 0xFF:
        raise XbusError(f"bad checksum 0x{data[end - 1]:02X} (expected 0x{checksum(data[1:end - 1]):02X})",
                        end - 1)
    return Message(data[1], data[2], data[hl:end - 1], 0)


@dataclass
class _Drops:
    """Dropped (skipped) byte runs: ``runs`` is a list of (offset, length), adjacent runs merged."""

    total: int = 0
    runs: list[tuple[int, int]] = field(default_factory=list)
    max_runs: int = 10_000

    def add(self, offset: int, length: int) -> None:
        if length <= 0:
            return
        self.total += length
        if self.runs and self.runs[-1][0] + self.runs[-1][1] == offset:
            o, n = self.runs[-1]
            self.runs[-1] = (o, n + length)
        elif len(self.runs) < self.max_runs:
            self.runs.append((offset, length))


@dataclass(frozen=True)
class Truncation:
    """A frame cut off by the end of the stream: it starts at ``offset`` and would be ``expected`` bytes
    long, but only ``available`` bytes were left."""

    offset: int
    expected: int | None
    available: int


def _frame_reader(buf: bytearray, max_payload: int) -> Callable[[int], tuple[int, int]]:
    """The candidate test of one scan over ``buf`` (which must not change meanwhile): ``frame_at(i)``."""
    n = len(buf)
    # prefix[k] = sum(buf[:k]) mod 256; the frame [i, end) is valid iff prefix[end] == prefix[i + 1]
    prefix = np.zeros(n + 1, dtype=np.uint8)
    np.cumsum(np.frombuffer(bytes(buf), dtype=np.uint8), dtype=np.uint8, out=prefix[1:])
    pre = prefix.tobytes()            # bytes indexing is faster than numpy scalar indexing

    def frame_at(i: int) -> tuple[int, int]:
        """(status, end) of the candidate at i: 1 valid, 0 bad checksum / too long, -1 incomplete
        (end = expected total length, or -1 if even the length is not there yet)."""
        if i + 4 > n:
            return -1, -1
        ln, hl = buf[i + 3], 4
        if ln == EXTENDED_LENGTH:
            if i + 6 > n:
                return -1, -1
            ln, hl = (buf[i + 4] << 8) | buf[i + 5], 6
        if ln > max_payload:
            return 0, 0
        end = i + hl + ln + 1
        if end > n:
            return -1, end
        return (1 if pre[end] == pre[i + 1] else 0), end

    return frame_at


def _overlap_test(buf: bytearray, frame_at: Callable[[int], tuple[int, int]], *, eof: bool,
                  wait: bool) -> Callable[[int, int], bool | None]:
    """The tie-break of :class:`XbusParser` for one scan over ``buf``: ``confirmed_inside(i, end)``."""
    n = len(buf)

    def confirmed_inside(i: int, end: int) -> bool | None:
        """Does a valid frame followed by a preamble (or the end of the stream) start inside (i, end)?
        None: cannot tell before more bytes arrive."""
        j = buf.find(PREAMBLE, i + 1, end)
        while j >= 0:
            st, e = frame_at(j)
            if st == 1:
                if e < n:
                    if buf[e] == PREAMBLE:
                        return True
                elif eof:
                    return True
                elif wait:
                    return None
            elif st < 0 and wait:
                return None
            j = buf.find(PREAMBLE, j + 1, end)
        return False

    return confirmed_inside


class XbusParser:
    """Resynchronising streaming Xbus parser (§2.1).

    ``feed(data)`` returns the complete, checksum-valid messages found so far (with their stream byte
    offsets); an incomplete frame at the end of the data is kept until more bytes arrive.

    Tie-break against chance checksum matches (1 in 256 false candidates in garbage pass the checksum): a
    real frame is normally followed by the next preamble; a valid frame that is *not* is accepted unless a
    frame that is so followed starts inside it (then it is a false frame overlapping real ones).  With
    ``lookahead=True`` a frame is returned only once the byte after it has arrived, so streaming gives
    exactly the messages of a whole-buffer :func:`scan`; the default (``False``, for request/acknowledge
    traffic) returns a frame that ends the received data at once.  ``finish()``
    declares the end of the stream: a still-incomplete candidate is then dropped one byte at a time like a
    bad one (the frames inside it are recovered) and, if nothing valid follows it, reported in
    :attr:`truncated`.

    Counters: :attr:`dropped_bytes` (bytes that belong to no valid message), :attr:`dropped_runs`
    (``(offset, length)`` of each run of dropped bytes), :attr:`messages` (count of messages returned).

    ``max_payload`` bounds the accepted payload length (default 65535, anything).  A live reader that
    knows its messages are short can lower it, so that a false preamble with a huge length field never
    delays the following frames.
    """

    def __init__(self, *, max_payload: int = MAX_PAYLOAD, lookahead: bool = False) -> None:
        self.lookahead = bool(lookahead)
        self._buf = bytearray()
        self._base = 0              # stream offset of self._buf[0]
        self._drops = _Drops()
        self.max_payload = int(max_payload)
        self.messages = 0
        self.truncated: Truncation | None = None
        self._finished = False

    @property
    def dropped_bytes(self) -> int:
        return self._drops.total

    @property
    def dropped_runs(self) -> list[tuple[int, int]]:
        return list(self._drops.runs)

    @property
    def offset(self) -> int:
        """Stream offset of the first byte not yet consumed (pending bytes start here)."""
        return self._base

    @property
    def pending(self) -> int:
        """Bytes received but not yet part of a message (an incomplete frame)."""
        return len(self._buf)

    def feed(self, data: bytes) -> list[Message]:
        if self._finished:
            raise RuntimeError("feed() after finish()")
        self._buf += data
        return self._scan(eof=False)

    def finish(self) -> list[Message]:
        self._finished = True
        return self._scan(eof=True)

    def _scan(self, *, eof: bool) -> list[Message]:
        buf = self._buf
        n = len(buf)
        out: list[Message] = []
        if n == 0:
            return out
        frame_at = _frame_reader(buf, self.max_payload)
        wait = self.lookahead and not eof        # may decisions wait for bytes not yet received?
        confirmed_inside = _overlap_test(buf, frame_at, eof=eof, wait=wait)
        base = self._base
        drops = self._drops
        truncated: Truncation | None = None
        i = 0
        while i < n:
            j = buf.find(PREAMBLE, i)
            if j < 0:
                drops.add(base + i, n - i)
                i = n
                break
            if j > i:
                drops.add(base + i, j - i)
                i = j
            st, end = frame_at(i)
            if st == 1:
                # the tie-break of the class docstring: True = a false frame, None = cannot tell yet
                if end < n:
                    verdict = False if buf[end] == PREAMBLE else confirmed_inside(i, end)
                else:
                    verdict = None if wait else False
                if verdict is None:
                    break
                if verdict:
                    drops.add(base + i, 1)
                    i += 1
                    continue
                out.append(Message(buf[i + 1], buf[i + 2], bytes(buf[i + (6 if buf[i + 3] == EXTENDED_LENGTH else 4):
                                                                    end - 1]), base + i))
                truncated = None
                i = end
                continue
            if st == 0:
                drops.add(base + i, 1)               # bad checksum: resynchronise by one byte
                i += 1
                continue
            # the candidate at i is incomplete
            if not eof:
                break
            if truncated is None:
                truncated = Truncation(base + i, end - i if end > 0 else None, n - i)
            drops.add(base + i, 1)
            i += 1
        del buf[:i]
        self._base = base + i
        self.messages += len(out)
        if eof:
            self.truncated = truncated
        return out


def iter_messages(data: bytes, *, max_payload: int = MAX_PAYLOAD) -> Iterator[Message]:
    """All valid messages in a complete byte string (a file), with their byte offsets."""
    parser = XbusParser(max_payload=max_payload, lookahead=True)
    yield from parser.feed(data)
    yield from parser.finish()


@dataclass(frozen=True)
class ScanResult:
    """The messages of a complete byte string plus what was skipped (see :func:`scan`)."""

    messages: list[Message]
    dropped_bytes: int
    dropped_runs: list[tuple[int, int]]
    truncated: Truncation | None
    size: int


def scan(data: bytes, *, max_payload: int = MAX_PAYLOAD) -> ScanResult:
    """Parse a complete byte string (e.g. an ``.mtb`` file) and report dropped bytes and truncation."""
    parser = XbusParser(max_payload=max_payload, lookahead=True)
    msgs = parser.feed(data)
    msgs += parser.finish()
    return ScanResult(msgs, parser.dropped_bytes, parser.dropped_runs, parser.truncated, len(data))


# ----------------------------------------------------------------------------------------------------
# payloads of a few core messages
# ----------------------------------------------------------------------------------------------------

def encode_output_configuration(config: Iterable[tuple[int, int]]) -> bytes:
    """Payload of SetOutputConfiguration / OutputConfiguration: ``(XDI, frequency)`` pairs, u16 BE each.
    A frequency of 0xFFFF means "every packet" (maximum rate)."""
    return b"".join(struct.pack(">HH", xdi, freq) for xdi, freq in config)


def decode_output_configuration(payload: bytes) -> list[tuple[int, int]]:
    """Inverse of :func:`encode_output_configuration`.  Raises :class:`XbusError` (payload offset) when the
    length is not a multiple of 4."""
    if len(payload) % 4:
        raise XbusError(f"output configuration of {len(payload)} bytes is not a list of 4-byte entries",
                        len(payload) - len(payload) % 4)
    return [struct.unpack_from(">HH", payload, k) for k in range(0, len(payload), 4)]


def decode_device_id(payload: bytes) -> int:
    """DeviceID (``0x01``) payload: u32 BE."""
    if len(payload) != 4:
        raise XbusError(f"a DeviceID payload has 4 bytes, not {len(payload)}")
    return struct.unpack(">I", payload)[0]


def decode_product_code(payload: bytes) -> str:
    """ProductCode (``0x1D``) payload: ASCII padded with spaces (or NULs) to 20 bytes."""
    return payload.decode("ascii", errors="replace").rstrip(" \x00")


def decode_firmware_rev(payload: bytes) -> tuple[int, ...]:
    """FirmwareRev (``0x13``): (major, minor, revision) or, with 11 bytes, + (build, svn revision)."""
    if len(payload) == 3:
        return tuple(payload)
    if len(payload) == 11:
        return tuple(payload[:3]) + struct.unpack(">II", payload[3:])
    raise XbusError(f"a FirmwareRev payload has 3 or 11 bytes, not {len(payload)}")


def format_device_id(device_id: int) -> str:
    """Device ids as Xsens prints them: 8 upper-case hex digits (``00B4227B``)."""
    return f"{device_id:08X}"


def parse_device_id(text: int | str) -> int:
    """``'00B4227B'``, ``'0x00b4227b'`` or an int → int.  Raises ValueError for anything else."""
    if isinstance(text, bool):
        raise ValueError(f"not a device id: {text!r}")
    if isinstance(text, int):
        if not 0 <= text <= 0xFFFFFFFF:
            raise ValueError(f"device id {text} is outside 0..0xFFFFFFFF")
        return text
    s = str(text).strip()
    if s.lower().startswith("0x"):
        s = s[2:]
    if not (1 <= len(s) <= 8) or any(c not in "0123456789abcdefABCDEF" for c in s):
        raise ValueError(f"not a device id (8 hex digits, e.g. 00B4227B): {text!r}")
    return int(s, 16)


# ----------------------------------------------------------------------------------------------------
# Configuration (0x0D), §4
# ----------------------------------------------------------------------------------------------------

_CFG_HEAD = struct.Struct(">IHHHHI8s8s64sH")       # 98 bytes
_CFG_DEVICE = struct.Struct(">IHHI8s")              # 20 bytes per device
PERIOD_CLOCK_HZ = 115200.0


@dataclass(frozen=True)
class DeviceConfiguration:
    """One device entry of the Configuration message (20 bytes)."""

    device_id: int
    data_length: int = 0
    output_mode: int = 0
    output_settings: int = 0
    reserved: bytes = bytes(8)

    def firmware_guess(self) -> tuple[int, int, int]:
        """INFERRED [I] (§4): bytes +14..+16 of the entry (= reserved[2:5]) held the device firmware
        (major, minor, revision) in the logs seen.  Not documented; use for display only."""
        return tuple(self.reserved[2:5])  # type: ignore[return-value]


@dataclass(frozen=True)
class Configuration:
    """The Configuration message (``0x0D``): ``98 + 20·N`` bytes (§4)."""

    master_id: int
    period: int
    devices: tuple[DeviceConfiguration, ...]
    output_skip_factor: int = 0
    syncin_mode: int = 0
    syncin_skip_factor: int = 0
    syncin_offset: int = 0
    date: str = "00000000"          # ASCII YYYYMMDD
    time: str = "00000000"          # ASCII HHMMSScc
    reserved: bytes = bytes(64)

    @property
    def device_ids(self) -> tuple[int, ...]:
        return tuple(d.device_id for d in self.devices)


def encode_configuration(cfg: Configuration) -> bytes:
    def ascii8(s: str) -> bytes:
        b = s.encode("ascii")
        if len(b) != 8:
            raise ValueError(f"date/time fields are 8 ASCII characters, got {s!r}")
        return b

    head = _CFG_HEAD.pack(cfg.master_id, cfg.period, cfg.output_skip_factor, cfg.syncin_mode,
                          cfg.syncin_skip_factor, cfg.syncin_offset, ascii8(cfg.date), ascii8(cfg.time),
                          bytes(cfg.reserved).ljust(64, b"\0")[:64], len(cfg.devices))
    return head + b"".join(_CFG_DEVICE.pack(d.device_id, d.data_length, d.output_mode, d.output_settings,
                                            bytes(d.reserved).ljust(8, b"\0")[:8]) for d in cfg.devices)


def decode_configuration(payload: bytes) -> Configuration:
    """Decode a Configuration payload.  Raises :class:`XbusError` (payload offset) when its length does
    not match the device count."""
    if len(payload) < _CFG_HEAD.size:
        raise XbusError(f"a Configuration message has at least {_CFG_HEAD.size} bytes, this one {len(payload)}",
                        len(payload))
    (master, period, skip, sync_mode, sync_skip, sync_offset, date, time, reserved,
     n) = _CFG_HEAD.unpack_from(payload, 0)
    need = _CFG_HEAD.size + _CFG_DEVICE.size * n
    if len(payload) != need:
        raise XbusError(f"a Configuration for {n} devices has {need} bytes, this one {len(payload)}", 96)
    devices = tuple(DeviceConfiguration(*_CFG_DEVICE.unpack_from(payload, _CFG_HEAD.size + _CFG_DEVICE.size * k))
                    for k in range(n))
    return Configuration(master, period, devices, skip, sync_mode, sync_skip, sync_offset,
                         date.decode("ascii", errors="replace"), time.decode("ascii", errors="replace"),
                         reserved)


def rate_from_period_guess(period: int) -> float | None:
    """INFERRED [I] (§4): the Configuration's sampling period counts ticks of 1/115200 s (1152 ↔ 100 Hz in
    every log seen).  Returns the rate in Hz, or None for a zero period."""
    return PERIOD_CLOCK_HZ / period if period > 0 else None


def period_for_rate_guess(rate_hz: float) -> int:
    """Inverse of :func:`rate_from_period_guess` (rounded to whole ticks), for encoders."""
    return int(round(PERIOD_CLOCK_HZ / rate_hz))


__all__ = [
    "PREAMBLE", "BID_MASTER", "BID_BROADCAST", "BID_FIRST_MT", "MID", "mid_name", "ERROR_CODES", "error_text",
    "DeviceError", "decode_error", "XbusError", "Message", "checksum", "encode_frame", "decode_frame",
    "XbusParser", "Truncation", "iter_messages", "scan", "ScanResult", "encode_output_configuration",
    "decode_output_configuration", "decode_device_id", "decode_product_code", "decode_firmware_rev",
    "format_device_id", "parse_device_id", "DeviceConfiguration", "Configuration", "encode_configuration",
    "decode_configuration", "rate_from_period_guess", "period_for_rate_guess",
]
