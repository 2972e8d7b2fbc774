"""Xsens device simulators on pseudo-terminals: MTis, or an Awinda station with two MTws.

Each simulated device owns a pseudo-terminal (``os.openpty``); a host opens the slave path
(``/dev/pts/N``) with pyserial exactly as it would open ``/dev/ttyUSB0``.  The byte layouts follow the
simulator checklist (§12 of the protocol reference):

**MTi** (:class:`FakeMti`), in Config state after power-up:

* answers ``0x30→0x31``, ``0x00→0x01+ID``, ``0x1C→0x1D+20 B``, ``0x12→0x13+3 B``, ``0x1E→0x1F+2 B``,
  ``0x0C→0x0D+118 B``; ``0xC0`` empty → ``0xC1`` + the current configuration, ``0xC0`` + items → validated,
  ``0xC1`` + the applied configuration (0xFFFF of a float type replaced by the maximum rate);
  anything else → Error ``FA FF 42 01 04 BA``;
* ``0x10 → 0x11``, then every 1/rate s an MTData2 with the configured items in configuration order:
  PacketCounter +1 per packet (wraps at 2¹⁶), SampleTimeFine += 10000/rate (wraps at 2³²);
* accepts ``0x30`` at any time (stops streaming, acks).

**Awinda station** (:class:`FakeAwindaStation`, device id ``0x0120xxxx``, product code ``AW-A2``, MTws
``0x00B4xxxx``): answers the core config messages like an MTi; ReqConfiguration lists the MTws that have
"connected" (0.2 s after EnableMaster); SetOutputConfiguration takes ``[(0xC810, rate)]``;
EnableMaster/DisableMaster/StartRecording/StopRecording get simple acks (their real payloads are unknown,
§13.1).  In Measurement it sends, every frame and for every MTw k, ``FA k 36 35 C8 10 2E <snapshot>
E0 40 01 <rssi> CS`` (encoded with :class:`backend.devices.awinda.SnapshotIntegrator` from the session's
samples; one shared frame counter).  While recording, frames lost to ``loss`` are sent again a few
frames later as retransmissions (``C8 11``), and ``FA FF 46 07 11 …`` / ``… 46 07 12 …`` mark the
recording's start and stop; about once per second a link-statistics indication (``46/18``) is sent.

Fault injection (seeded, reproducible): ``loss`` (probability that a data message is not sent),
``corrupt`` (probability that each byte sent is damaged), ``unplug_after`` (seconds of streamed data,
then the pseudo-terminal is closed — the host sees an unplug), ``fail`` (``{MID: error code}``: answer
those requests with an Error message).  ``speed`` runs the device clock faster than real time (data
times, SampleTimeFine and frame numbers stay those of real time; only the wall clock is compressed).

Also simulated: the device's own baud rate (``baudrate``).  A host whose port is set to another rate gets
no answer (its bytes are dropped) and sees noise instead of data — this is how a host's baud-rate
auto-detection is tested on a pseudo-terminal (the slave's speed is read from the master with tcgetattr).

The samples streamed are a session's (a :class:`~estimator.recording.Recording`); if the device rate
differs from the session's, the signals are linearly interpolated to the device rate.
"""

from __future__ import annotations

import errno
import math
import os
import select
import struct
import termios
import threading
import time
import tty
from dataclasses import dataclass, field

import numpy as np

from backend.devices import awinda as aw
from backend.devices import mtdata2 as md
from backend.devices.xbus import (
    BID_MASTER,
    MID,
    Configuration,
    DeviceConfiguration,
    Message,
    XbusError,
    XbusParser,
    decode_output_configuration,
    encode_configuration,
    encode_frame,
    encode_output_configuration,
    period_for_rate_guess,
)
from estimator.recording import Recording

EVERY_PACKET = 0xFFFF
DEFAULT_THIGH_MTI_ID = 0x03301A01          # simulator values (MTi-3-like); real MTi ids vary by model
DEFAULT_SHANK_MTI_ID = 0x03301A02
DEFAULT_STATION_ID = 0x012005D6            # an Awinda2 station id (§6.2)
DEFAULT_THIGH_MTW_ID = 0x00B4227B
DEFAULT_SHANK_MTW_ID = 0x00B4227C
TX_BUFFER_BYTES = 256 * 1024               # bytes a device queues for a host that does not read
MTI_MAX_RATE_HZ = 400
AWINDA_RATES_HZ = (40, 50, 60, 75, 80, 100, 120)     # simulator's choice; the real table is unknown (§7)
MTI_ITEMS = (md.PACKET_COUNTER, md.SAMPLE_TIME_FINE, md.ACCELERATION, md.RATE_OF_TURN, md.STATUS_WORD)
_ERR_NOT_IMPLEMENTED = 4
_ERR_INVALID_PARAMETER = 33
_CONNECT_DELAY_S = 0.2


# ----------------------------------------------------------------------------------------------------
# shared clock and session
# ----------------------------------------------------------------------------------------------------

class World:
    """The simulation clock shared by devices of one rig: device time runs ``speed`` × wall time from
    the moment the first device starts measuring (so two MTis measure the same instants)."""

    def __init__(self, speed: float = 1.0) -> None:
        if not speed > 0:
            raise ValueError(f"speed must be positive, not {speed!r}")
        self.speed = float(speed)
        self.t0: float | None = None
        self._lock = threading.Lock()

    def start(self, wall: float) -> float:
        with self._lock:
            if self.t0 is None:
                self.t0 = wall
            return self.t0

    def device_time(self, wall: float) -> float:
        return 0.0 if self.t0 is None else (wall - self.t0) * self.speed

    def wall_time(self, device_time: float) -> float:
        return (self.t0 or 0.0) + device_time / self.speed


class Session:
    """A session's signals at a device rate: ``signals(segment, rate)`` → (acc (N, 3), gyr (N, 3))."""

    def __init__(self, recording: Recording) -> None:
        self.recording = recording
        self.rate_hz = recording.rate_hz
        self._cache: dict[tuple[str, float], tuple[np.ndarray, np.ndarray]] = {}

    def signals(self, segment: str, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
        key = (segment, float(rate_hz))
        if key not in self._cache:
            r = self.recording
            acc, gyr = getattr(r, f"{segment}_acc"), getattr(r, f"{segment}_gyr")
            if abs(rate_hz - self.rate_hz) > 1e-9 * rate_hz:
                t = r.time_s - r.time_s[0]
                tn = np.arange(0.0, t[-1] + 0.5 / rate_hz, 1.0 / rate_hz)
                tn = tn[tn <= t[-1]]
                acc = np.stack([np.interp(tn, t, acc[:, j]) for j in range(3)], axis=1)
                gyr = np.stack([np.interp(tn, t, gyr[:, j]) for j in range(3)], axis=1)
            self._cache[key] = (np.asarray(acc, dtype=float), np.asarray(gyr, dtype=float))
        return self._cache[key]


# ----------------------------------------------------------------------------------------------------
# the pseudo-terminal endpoint
# ----------------------------------------------------------------------------------------------------

@dataclass
class FaultStats:
    """What the device did to its output: ``dropped``/``corrupted``/``overflowed`` sample indexes (per
    segment) of data messages not sent / sent with damaged bytes / lost to a full TX buffer;
    ``retransmitted``: indexes sent again as retransmissions; ``corrupted_bytes`` in all."""

    dropped: dict[str, list[int]] = field(default_factory=dict)
    corrupted: dict[str, list[int]] = field(default_factory=dict)
    overflowed: dict[str, list[int]] = field(default_factory=dict)
    retransmitted: dict[str, list[int]] = field(default_factory=dict)
    sent: dict[str, int] = field(default_factory=dict)
    delivered: dict[str, set[int]] = field(default_factory=dict)
    corrupted_bytes: int = 0

    def add(self, what: str, segment: str, index: int) -> None:
        getattr(self, what).setdefault(segment, []).append(index)

    def intact(self, segment: str) -> set[int]:
        """Sample indexes of ``segment`` queued at least once without damage (what a host can receive)."""
        return set(self.delivered.get(segment, ()))


class FakeXbusDevice:
    """Base of the simulated devices: a pseudo-terminal, an Xbus parser for the host's requests, an
    output queue with fault injection.  Subclasses implement :meth:`handle` and :meth:`emit_due`."""

    label = "device"

    def __init__(self, *, device_id: int, world: World, baudrate: int = 115200, loss: float = 0.0,
                 corrupt: float = 0.0, unplug_after: float | None = None, fail: dict[int, int] | None = None,
                 seed: int = 0) -> None:
        for name, p in (("loss", loss), ("corrupt", corrupt)):
            if not 0.0 <= p < 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1), not {p!r}")
        self.device_id = int(device_id)
        self.world = world
        self.baudrate = int(baudrate)
        self._speed_code = getattr(termios, f"B{self.baudrate}", None)
        if self._speed_code is None:
            raise ValueError(f"baud rate {baudrate} has no termios constant here")
        self.loss = float(loss)
        self.corrupt = float(corrupt)
        self.unplug_after = unplug_after
        self.fail = dict(fail or {})
        self.rng = np.random.default_rng(seed)
        self.stats = FaultStats()
        self.master_fd, self._slave_fd = os.openpty()
        tty.setraw(self._slave_fd)                 # no echo, no CR/LF or XON/XOFF handling before the host opens
        self.slave_path = os.ttyname(self._slave_fd)
        os.set_blocking(self.master_fd, False)
        self._parser = XbusParser(max_payload=2048)
        self._out = bytearray()
        self._out_marks: list[tuple[int, str, int]] = []   # (end offset in _out, segment, index) of data frames
        self.closed = False
        self.unplugged = False
        self.measuring = False
        self.measure_start_device_time: float | None = None
        self._baud_checked = 0.0
        self._baud_ok = True
        self.requests: list[int] = []              # MIDs received, in order (for tests)

    # -------------------------------------------------------------------------------- plumbing
    def fileno(self) -> int:
        return self.master_fd

    def _baud_matches(self, wall: float) -> bool:
        if wall - self._baud_checked > 0.02:
            self._baud_checked = wall
            try:
                attrs = termios.tcgetattr(self.master_fd)
                self._baud_ok = attrs[4] == self._speed_code
            except termios.error:
                self._baud_ok = True
        return self._baud_ok

    def on_readable(self, wall: float) -> None:
        try:
            data = os.read(self.master_fd, 65536)
        except BlockingIOError:
            return
        except OSError as exc:
            if exc.errno == errno.EIO:          # no slave open right now (cannot happen while we hold one)
                return
            raise
        if not data:
            return
        if not self._baud_matches(wall):
            return                              # at a wrong baud rate the device sees only noise
        for msg in self._parser.feed(data):
            self.requests.append(msg.mid)
            if msg.mid in self.fail:
                self.reply_error(self.fail[msg.mid])
            else:
                self.handle(msg, wall)

    def reply(self, mid: int, payload: bytes = b"", bid: int = BID_MASTER) -> None:
        self.queue(encode_frame(mid, payload, bid=bid))

    def reply_error(self, code: int) -> None:
        self.reply(MID.ERROR, bytes((code & 0xFF,)))

    def queue(self, frame: bytes, segment: str | None = None, index: int = -1) -> None:
        """Queue bytes for the host, damaging some if ``corrupt`` > 0; data frames carry their sample
        index so that faults can be reported per sample."""
        if len(self._out) + len(frame) > TX_BUFFER_BYTES:
            if segment is not None:
                self.stats.add("overflowed", segment, index)
            return
        if self.corrupt > 0.0:
            n = int(self.rng.binomial(len(frame), self.corrupt))
            if n:
                buf = bytearray(frame)
                for pos in self.rng.choice(len(buf), size=n, replace=False):
                    buf[int(pos)] ^= int(self.rng.integers(1, 256))
                frame = bytes(buf)
                self.stats.corrupted_bytes += n
                if segment is not None:
                    self.stats.add("corrupted", segment, index)
                segment = None                  # damaged: not delivered intact
        self._out += frame
        if segment is not None:
            self.stats.sent[segment] = self.stats.sent.get(segment, 0) + 1
            self.stats.delivered.setdefault(segment, set()).add(index)

    def wants_write(self) -> bool:
        return bool(self._out)

    def on_writable(self, wall: float) -> None:
        if not self._out:
            return
        data = bytes(self._out)
        if not self._baud_matches(wall):
            data = self.rng.integers(0, 256, size=len(data), dtype=np.uint8).tobytes()
        try:
            n = os.write(self.master_fd, data)
        except BlockingIOError:
            return
        except OSError as exc:
            if exc.errno == errno.EIO:
                return
            raise
        del self._out[:n]

    def unplug(self) -> None:
        """Close the pseudo-terminal: for the host, the device was unplugged.  What was already sent
        (queued before the unplug time) still reaches a host that reads (up to 0.5 s of waiting)."""
        end = time.monotonic() + 0.5
        while self._out and time.monotonic() < end:
            _r, w, _x = select.select([], [self.master_fd], [], max(0.0, end - time.monotonic()))
            if w:
                self.on_writable(time.monotonic())
        self.unplugged = True
        self.close()

    def data_limit(self) -> float:
        """Device time (s) before which data is sent: the unplug time, or infinity."""
        if self.unplug_after is None or self.measure_start_device_time is None:
            return math.inf
        return self.measure_start_device_time + self.unplug_after

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            for fd in (self.master_fd, self._slave_fd):
                try:
                    os.close(fd)
                except OSError:
                    pass

    def check_unplug(self, wall: float) -> None:
        if (self.unplug_after is not None and self.measuring and self.measure_start_device_time is not None
                and self.world.device_time(wall) - self.measure_start_device_time >= self.unplug_after):
            self.unplug()

    def drop(self) -> bool:
        return self.loss > 0.0 and float(self.rng.random()) < self.loss

    # -------------------------------------------------------------------------------- for subclasses
    def handle(self, msg: Message, wall: float) -> None:
        raise NotImplementedError

    def emit_due(self, wall: float) -> float | None:
        """Queue the data due by ``wall``; return the wall time of the next data message (or None)."""
        return None

    def start_measuring(self, wall: float) -> None:
        self.world.start(wall)
        self.measuring = True
        if self.measure_start_device_time is None:
            self.measure_start_device_time = self.world.device_time(wall)


# ----------------------------------------------------------------------------------------------------
# MTi
# ----------------------------------------------------------------------------------------------------

class FakeMti(FakeXbusDevice):
    """An MTi streaming one segment (``thigh`` or ``shank``) of a session."""

    label = "MTi"

    def __init__(self, session: Session, segment: str, *, device_id: int, world: World,
                 product_code: str = "MTi-3-8A7G6", firmware: tuple[int, int, int] = (1, 12, 0),
                 packet_counter0: int = 0, sample_time_fine0: int = 0, **kw) -> None:
        super().__init__(device_id=device_id, world=world, **kw)
        self.session = session
        self.segment = segment
        self.product_code = product_code
        self.firmware = firmware
        self.pc0 = int(packet_counter0) & 0xFFFF
        self.stf0 = int(sample_time_fine0) & 0xFFFFFFFF
        self.config: list[tuple[int, int]] = [(md.PACKET_COUNTER, EVERY_PACKET), (md.SAMPLE_TIME_FINE, EVERY_PACKET),
                                              (md.ACCELERATION, 100), (md.RATE_OF_TURN, 100)]
        self.rate = 100
        self.next_index: int | None = None
        self.ended = False

    # the data message of sample i
    def data_payload(self, i: int, acc: np.ndarray, gyr: np.ndarray) -> bytes:
        items = []
        for xdi, _f in self.config:
            t = xdi & md.XDI_TYPE_MASK
            if t == md.PACKET_COUNTER:
                items.append((xdi, (self.pc0 + i) & 0xFFFF))
            elif t == md.SAMPLE_TIME_FINE:
                items.append((xdi, (self.stf0 + round(i * 10000 / self.rate)) & 0xFFFFFFFF))
            elif t == md.ACCELERATION:
                items.append((xdi, acc[i]))
            elif t == md.RATE_OF_TURN:
                items.append((xdi, gyr[i]))
            elif t == md.STATUS_WORD:
                items.append((xdi, 0x00000001))
        return md.encode_mtdata2(items)

    def _validate(self, cfg: list[tuple[int, int]]) -> list[tuple[int, int]] | None:
        applied = []
        rates = set()
        for xdi, freq in cfg:
            t = md.data_type(xdi)
            if t is None or t.xdi not in MTI_ITEMS or (xdi & md.XDI_COORD_MASK):
                return None
            if t.is_float:
                f = MTI_MAX_RATE_HZ if freq == EVERY_PACKET else freq
                if not 1 <= f <= MTI_MAX_RATE_HZ:
                    return None
                rates.add(f)
                applied.append((xdi, f))
            else:
                applied.append((xdi, freq))
        if len(rates) != 1:                     # the simulator streams every float item at one rate
            return None
        self.rate = rates.pop()
        return applied

    def handle(self, msg: Message, wall: float) -> None:
        mid = msg.mid
        if mid == MID.GOTO_CONFIG:
            self.measuring = False
            self.reply(MID.GOTO_CONFIG_ACK)
        elif mid == MID.GOTO_MEASUREMENT:
            self.reply(MID.GOTO_MEASUREMENT_ACK)
            if not self.measuring:
                self.start_measuring(wall)
                # the first sample at or after now on the shared clock
                first = int(np.ceil(self.world.device_time(wall) * self.rate - 1e-9))
                self.next_index = max(first, self.next_index or 0)
        elif mid == MID.REQ_DID:
            self.reply(MID.DEVICE_ID, struct.pack(">I", self.device_id))
        elif self.measuring:
            self.reply_error(_ERR_NOT_IMPLEMENTED)      # configuration only in Config state
        elif mid == MID.REQ_PRODUCT_CODE:
            self.reply(MID.PRODUCT_CODE, self.product_code.encode("ascii").ljust(20, b" ")[:20])
        elif mid == MID.REQ_FW_REV:
            self.reply(MID.FIRMWARE_REV, bytes(self.firmware))
        elif mid == MID.REQ_HARDWARE_VERSION:
            self.reply(MID.HARDWARE_VERSION, bytes((1, 0)))
        elif mid == MID.REQ_CONFIGURATION:
            dev = DeviceConfiguration(self.device_id, data_length=0, output_mode=0, output_settings=0,
                                      reserved=bytes((0, 0)) + bytes(self.firmware) + bytes(3))
            cfg = Configuration(self.device_id, period_for_rate_guess(self.rate), (dev,), date="20260101",
                                time="12000000")
            self.reply(MID.CONFIGURATION, encode_configuration(cfg))
        elif mid == MID.SET_OUTPUT_CONFIGURATION:
            if msg.payload:
                try:
                    want = decode_output_configuration(msg.payload)
                except XbusError:
                    self.reply_error(_ERR_INVALID_PARAMETER)
                    return
                applied = self._validate(want)
                if applied is None:
                    self.reply_error(_ERR_INVALID_PARAMETER)
                    return
                self.config = applied
                self.next_index = None
            self.reply(MID.OUTPUT_CONFIGURATION, encode_output_configuration(self.config))
        else:
            self.reply_error(_ERR_NOT_IMPLEMENTED)

    def emit_due(self, wall: float) -> float | None:
        if not self.measuring or self.ended or self.next_index is None:
            return None
        acc, gyr = self.session.signals(self.segment, self.rate)
        due_until = self.world.device_time(wall)
        limit = self.data_limit()
        i = self.next_index
        while i < acc.shape[0] and i / self.rate <= due_until and i / self.rate < limit:
            if self.drop():
                self.stats.add("dropped", self.segment, i)
            else:
                self.queue(encode_frame(MID.MT_DATA2, self.data_payload(i, acc, gyr)), self.segment, i)
            i += 1
        self.next_index = i
        if i >= acc.shape[0]:
            self.ended = True
            return None
        return self.world.wall_time(i / self.rate)


# ----------------------------------------------------------------------------------------------------
# Awinda station + MTws
# ----------------------------------------------------------------------------------------------------

class FakeAwindaStation(FakeXbusDevice):
    """An Awinda2 station with two MTws (thigh, shank) streaming a session as snapshots."""

    label = "Awinda station"

    def __init__(self, session: Session, *, world: World, device_id: int = DEFAULT_STATION_ID,
                 mtw_ids: dict[str, int] | None = None, first_frame: int = 0x00012345,
                 firmware: tuple[int, int, int] = (4, 6, 2), retransmit_delay: tuple[int, int] = (3, 20),
                 **kw) -> None:
        super().__init__(device_id=device_id, world=world, **kw)
        self.session = session
        self.mtw_ids = dict(mtw_ids or {"thigh": DEFAULT_THIGH_MTW_ID, "shank": DEFAULT_SHANK_MTW_ID})
        # bus id k = k-th device of the Configuration; the station lists the MTws in ascending id order
        order = sorted(self.mtw_ids.items(), key=lambda kv: kv[1])
        self.bus_ids = {seg: k + 1 for k, (seg, _d) in enumerate(order)}
        self.first_frame = int(first_frame) & 0xFFFFFFFF
        self.firmware = firmware
        self.rate = 100
        self.retransmit_delay = retransmit_delay
        self.radio_on_wall: float | None = None
        self.recording = False
        self.recording_started_index: int | None = None
        self._frames: dict[str, np.ndarray] | None = None    # per segment: (N+1, 58) encoded frames
        self._snaps: dict[str, np.ndarray] | None = None
        self.next_frame = 0                                  # index j: snapshot j, frame first_frame + j
        self._stream_start_device: float = 0.0
        self._retx: list[tuple[int, str, int]] = []          # (due index, segment, snapshot index)
        self._next_stats_index = 0
        self.ended = False

    def connected_mtws(self, wall: float) -> list[int]:
        if self.radio_on_wall is None or wall - self.radio_on_wall < _CONNECT_DELAY_S:
            return []
        return sorted(self.mtw_ids.values())

    def _prepare(self) -> None:
        self._frames, self._snaps = {}, {}
        for seg, dev in self.mtw_ids.items():
            acc, gyr = self.session.signals(seg, self.rate)
            snaps = aw.SnapshotIntegrator(dev, self.rate, first_frame=self.first_frame).run_array(acc, gyr)
            rssi = -45 - (self.rng.integers(0, 12, size=snaps.shape[0]))
            self._snaps[seg] = snaps
            self._frames[seg] = aw.encode_data_messages(self.bus_ids[seg], snaps, rssi=rssi)

    def handle(self, msg: Message, wall: float) -> None:
        """Answer one command: the mode, recording and ReqDID commands in any state, the others in Config only."""
        handler = self._ANY_STATE_HANDLERS.get(msg.mid)
        if handler is None and not self.measuring:
            handler = self._CONFIG_HANDLERS.get(msg.mid)
        if handler is None:
            self.reply_error(_ERR_NOT_IMPLEMENTED)
            return
        handler(self, msg, wall)

    # ---------------------------------------------------------------- commands accepted in any state
    def _on_goto_config(self, msg: Message, wall: float) -> None:
        self.measuring = False
        if self.recording:
            self._recording_indication(False)
        self.recording = False
        self.reply(MID.GOTO_CONFIG_ACK)

    def _on_goto_measurement(self, msg: Message, wall: float) -> None:
        self.reply(MID.GOTO_MEASUREMENT_ACK)
        if not self.measuring:
            if self._frames is None:
                self._prepare()
            self.start_measuring(wall)
            self._stream_start_device = self.world.device_time(wall) - self.next_frame / self.rate

    def _on_req_did(self, msg: Message, wall: float) -> None:
        self.reply(MID.DEVICE_ID, struct.pack(">I", self.device_id))

    def _on_start_recording(self, msg: Message, wall: float) -> None:
        if not self.measuring:
            self.reply_error(_ERR_NOT_IMPLEMENTED)
            return
        self.reply(MID.START_RECORDING_ACK)
        if not self.recording:
            self.recording = True
            self.recording_started_index = self.next_frame
            self._recording_indication(True)

    def _on_stop_recording(self, msg: Message, wall: float) -> None:
        self.reply(MID.STOP_RECORDING_ACK)
        if self.recording:
            self.recording = False
            self._recording_indication(False)

    # ---------------------------------------------------------------- commands accepted in Config only
    def _on_req_product_code(self, msg: Message, wall: float) -> None:
        self.reply(MID.PRODUCT_CODE, b"AW-A2".ljust(20, b" "))

    def _on_req_fw_rev(self, msg: Message, wall: float) -> None:
        self.reply(MID.FIRMWARE_REV, bytes(self.firmware))

    def _on_req_hardware_version(self, msg: Message, wall: float) -> None:
        self.reply(MID.HARDWARE_VERSION, bytes((2, 0)))

    def _on_req_configuration(self, msg: Message, wall: float) -> None:
        devs = tuple(DeviceConfiguration(d, reserved=bytes((0, 0, 4, 14, 0, 0, 0, 0)))
                     for d in self.connected_mtws(wall))
        cfg = Configuration(self.device_id, period_for_rate_guess(self.rate), devs, date="20260101",
                            time="12000000")
        self.reply(MID.CONFIGURATION, encode_configuration(cfg))

    def _on_req_master_settings(self, msg: Message, wall: float) -> None:
        self.reply(MID.MASTER_SETTINGS, aw.encode_master_settings(self.device_id))

    def _on_set_output_configuration(self, msg: Message, wall: float) -> None:
        """An empty payload asks for the current configuration; otherwise one snapshot item at an Awinda rate."""
        if msg.payload:
            try:
                want = decode_output_configuration(msg.payload)
            except XbusError:
                self.reply_error(_ERR_INVALID_PARAMETER)
                return
            if (len(want) != 1 or (want[0][0] & md.XDI_TYPE_MASK) != md.AWINDA_SNAPSHOT
                    or want[0][1] not in AWINDA_RATES_HZ):
                self.reply_error(_ERR_INVALID_PARAMETER)
                return
            self.rate = want[0][1]
            self._frames = None
            self.next_frame = 0
        self.reply(MID.OUTPUT_CONFIGURATION, encode_output_configuration([(md.AWINDA_SNAPSHOT, self.rate)]))

    def _on_enable_master(self, msg: Message, wall: float) -> None:
        """Radio on, on the channel of the 1-byte payload (11..25)."""
        if len(msg.payload) != 1 or not 11 <= msg.payload[0] <= 25:
            self.reply_error(_ERR_INVALID_PARAMETER)
            return
        self.radio_on_wall = wall
        self.reply(MID.ENABLE_MASTER_ACK)

    def _on_disable_master(self, msg: Message, wall: float) -> None:
        self.radio_on_wall = None
        self.reply(MID.DISABLE_MASTER_ACK)

    _ANY_STATE_HANDLERS = {MID.GOTO_CONFIG: _on_goto_config, MID.GOTO_MEASUREMENT: _on_goto_measurement,
                           MID.REQ_DID: _on_req_did, MID.START_RECORDING: _on_start_recording,
                           MID.STOP_RECORDING: _on_stop_recording}
    _CONFIG_HANDLERS = {MID.REQ_PRODUCT_CODE: _on_req_product_code, MID.REQ_FW_REV: _on_req_fw_rev,
                        MID.REQ_HARDWARE_VERSION: _on_req_hardware_version,
                        MID.REQ_CONFIGURATION: _on_req_configuration,
                        MID.REQ_MASTER_SETTINGS: _on_req_master_settings,
                        MID.SET_OUTPUT_CONFIGURATION: _on_set_output_configuration,
                        MID.ENABLE_MASTER: _on_enable_master, MID.DISABLE_MASTER: _on_disable_master}

    def _recording_indication(self, started: bool) -> None:
        frame = self.first_frame + self.next_frame
        ms = int(self.next_frame * 1000 / self.rate)
        self.reply(MID.MASTER_INDICATION, aw.encode_recording_indication(started, ms, frame))

    def emit_due(self, wall: float) -> float | None:
        if not self.measuring or self.ended or self._frames is None:
            return None
        if not self.connected_mtws(wall):
            return wall + 0.01
        n = next(iter(self._frames.values())).shape[0]
        due_until = self.world.device_time(wall) - self._stream_start_device
        limit = self.data_limit() - self._stream_start_device
        j = self.next_frame
        segs = sorted(self._frames, key=lambda s: -self.bus_ids[s])          # a fixed, non-bid order
        while j < n and j / self.rate <= due_until and j / self.rate < limit:
            for seg in segs:
                if self.drop():
                    self.stats.add("dropped", seg, j)
                    if self.recording:
                        lo, hi = self.retransmit_delay
                        self._retx.append((j + int(self.rng.integers(lo, hi + 1)), seg, j))
                else:
                    self.queue(self._frames[seg][j].tobytes(), seg, j)
            if self._retx:
                for item in [r for r in self._retx if r[0] <= j]:
                    self._retx.remove(item)
                    _due, seg, k = item
                    frame = aw.encode_data_messages(self.bus_ids[seg], self._snaps[seg][k:k + 1],
                                                    rssi=-50, retransmitted=True)[0]
                    self.stats.add("retransmitted", seg, k)
                    self.queue(frame.tobytes(), seg, k)
            if j >= self._next_stats_index:
                self._next_stats_index = j + self.rate
                self.reply(MID.MASTER_INDICATION, aw.encode_link_statistics_guess(
                    {d: 0 for d in sorted(self.mtw_ids.values())}))
            j += 1
        self.next_frame = j
        if j >= n:
            self.ended = True
            return None
        return self.world.wall_time(self._stream_start_device + j / self.rate)


# ----------------------------------------------------------------------------------------------------
# running devices
# ----------------------------------------------------------------------------------------------------

class FakeRig:
    """Simulated devices served by one background thread.

    ``FakeRig.mti_pair(recording, …)`` — two MTis (``devices['thigh']``, ``devices['shank']``);
    ``FakeRig.awinda(recording, …)`` — one station (``devices['station']``) with two MTws.
    ``paths``: ``{name: slave path}``.  Use as a context manager or call :meth:`start` / :meth:`stop`.
    """

    def __init__(self, devices: dict[str, FakeXbusDevice], world: World) -> None:
        self.devices = devices
        self.world = world
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None

    @property
    def paths(self) -> dict[str, str]:
        return {k: d.slave_path for k, d in self.devices.items()}

    @classmethod
    def mti_pair(cls, recording: Recording, *, speed: float = 1.0, loss: float = 0.0, corrupt: float = 0.0,
                 unplug_after: float | None = None, fail: dict[int, int] | None = None, seed: int = 0,
                 baudrate: int = 115200, thigh_id: int = DEFAULT_THIGH_MTI_ID, shank_id: int = DEFAULT_SHANK_MTI_ID,
                 segments: tuple[str, ...] = ("thigh", "shank")) -> FakeRig:
        world = World(speed)
        session = Session(recording)
        ids = {"thigh": thigh_id, "shank": shank_id}
        # independent device clocks: different counters; the thigh's PacketCounter wraps after 0.48 s,
        # the shank's SampleTimeFine after 10 s
        starts = {"thigh": (0xFFD0, 123_456_789), "shank": (17, 2 ** 32 - 100_000)}
        devs = {seg: FakeMti(session, seg, device_id=ids[seg], world=world, packet_counter0=starts[seg][0],
                             sample_time_fine0=starts[seg][1], baudrate=baudrate, loss=loss, corrupt=corrupt,
                             unplug_after=unplug_after, fail=fail, seed=seed + k)
                for k, seg in enumerate(segments)}
        return cls(devs, world)

    @classmethod
    def awinda(cls, recording: Recording, *, speed: float = 1.0, loss: float = 0.0, corrupt: float = 0.0,
               unplug_after: float | None = None, fail: dict[int, int] | None = None, seed: int = 0,
               baudrate: int = 115200, station_id: int = DEFAULT_STATION_ID,
               thigh_id: int = DEFAULT_THIGH_MTW_ID, shank_id: int = DEFAULT_SHANK_MTW_ID,
               first_frame: int = 0x00012345) -> FakeRig:
        world = World(speed)
        dev = FakeAwindaStation(Session(recording), world=world, device_id=station_id,
                                mtw_ids={"thigh": thigh_id, "shank": shank_id}, first_frame=first_frame,
                                baudrate=baudrate, loss=loss, corrupt=corrupt, unplug_after=unplug_after,
                                fail=fail, seed=seed)
        return cls({"station": dev}, world)

    def start(self) -> FakeRig:
        self._thread = threading.Thread(target=self._run, name="genulab-fake-device", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        for d in self.devices.values():
            d.close()

    def __enter__(self) -> FakeRig:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def finished(self) -> bool:
        """All devices unplugged (closed)."""
        return all(d.closed for d in self.devices.values())

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until the serving thread ends (all devices unplugged, or :meth:`stop`)."""
        if self._thread is not None:
            self._thread.join(timeout)
            return not self._thread.is_alive()
        return True

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                live = [d for d in self.devices.values() if not d.closed]
                if not live:
                    return
                wall = time.monotonic()
                next_due = wall + 0.05
                for d in live:
                    t = d.emit_due(wall)
                    if t is not None:
                        next_due = min(next_due, t)
                    d.check_unplug(wall)
                live = [d for d in live if not d.closed]
                for d in live:
                    if d.wants_write():
                        d.on_writable(wall)
                rlist = [d for d in live]
                wlist = [d for d in live if d.wants_write()]
                timeout = max(0.0, next_due - time.monotonic())
                if not rlist:
                    continue
                r, w, _ = select.select(rlist, wlist, [], timeout)
                wall = time.monotonic()
                for d in r:
                    if not d.closed:
                        d.on_readable(wall)
                for d in w:
                    if not d.closed:
                        d.on_writable(wall)
        except BaseException as exc:          # surfaced to the owner (tests, CLI) instead of dying silently
            self.error = exc
            raise
        finally:
            pass


def parse_fail(spec: str) -> tuple[int, int]:
    """``"C0"`` or ``"C0:33"`` (hex MID, decimal error code, default 4) → (mid, code)."""
    mid_text, _, code_text = spec.partition(":")
    try:
        mid = int(mid_text, 16)
        code = int(code_text) if code_text else _ERR_NOT_IMPLEMENTED
    except ValueError:
        raise ValueError(f"--fail takes MID[:CODE] with the MID in hex and the code in decimal, e.g. C0:33; "
                         f"not {spec!r}") from None
    if not (0 <= mid <= 0xFF and 0 <= code <= 0xFF):
        raise ValueError(f"--fail {spec!r}: MID and code must each fit in a byte")
    return mid, code


__all__ = ["World", "Session", "FaultStats", "FakeXbusDevice", "FakeMti", "FakeAwindaStation", "FakeRig",
           "parse_fail", "DEFAULT_THIGH_MTI_ID", "DEFAULT_SHANK_MTI_ID", "DEFAULT_STATION_ID",
           "DEFAULT_THIGH_MTW_ID", "DEFAULT_SHANK_MTW_ID", "AWINDA_RATES_HZ"]
