"""Live recording of a knee session from Xsens devices: the open CSV and a raw byte log, written as data
arrives.

Two set-ups give the two sensors a knee needs:

* **Awinda**: one station (or dongle) on one port, two MTws chosen by device id.  All MTws share the
  station's frame counter, so thigh and shank are aligned exactly.  Each MTw sends snapshots (integrated
  orientation and velocity); row k of the CSV is reconstructed from snapshots k−1 and k by
  :func:`backend.devices.awinda.imu_from_snapshots`, as MT Manager exports it.  Retransmissions
  (``C8 11``) fill live gaps when the station is in recording state.
* **Two MTis** on two ports (``port``, ``port2``), told apart by their device ids.  Each stream is placed
  on its own SampleTimeFine clock (10 kHz ticks, unwrapped, → sample slots at the configured rate; a
  PacketCounter/SampleTimeFine gap is a lost sample).  Two MTis without a sync cable have independent
  clocks, so the offset between the two streams is estimated once from the host arrival times:
  for each device the lower envelope of (arrival − device time) — the least-delayed packets, as a low
  percentile so that one unusually early packet does not set it — gives the
  host time of its first sample, the slope of that envelope the device-clock rate (so a simulator running
  faster than real time is handled too).  The shank stream is shifted by the rounded difference in
  samples.  The alignment is therefore good to a fraction of a sample, not exact; the residual is in
  :meth:`Recorder.status` (``alignment``).

Files:

* the **open CSV** (:data:`backend.formats.open_csv.COLUMNS` plus the extra columns
  ``thigh_packet_counter``, ``shank_packet_counter`` that readers ignore): the header at once, then rows
  in time order, from the first sample both sensors have to the last one both have.  ``time_s`` =
  slot / rate, starting at 0.  A sample lost on one sensor is a row with ``nan`` in that sensor's
  columns (the reader interpolates ≤ 100 ms and says so); an Awinda gap of ≤ 100 ms between two
  received snapshots is filled with the **mean** rate and specific force over the gap, exact in
  integral (the same rule as :mod:`backend.formats.mtb`), and counted as ``filled``.
* the **raw log**: the exact bytes received on each port after identification (the configuration
  replies, then the data) — a plain sequence of Xbus messages, the ``.mtb`` framing.  Awinda:
  ``out_raw``; two MTis: ``<stem>-thigh<suffix>`` and ``<stem>-shank<suffix>``.

Both are flushed (and fsynced) every ``flush_s`` (default 0.5 s) and rows are held at most ``hold_s``
(0.5 s, to let retransmissions arrive), so a crash or an unplug loses at most the last second (two MTis:
the first rows are written once their clock offset is known, after 1.5 s of data).  On
:meth:`Recorder.stop`, a completed duration, Ctrl-C or an unplug (serial error / EOF) the files are
completed and closed: the CSV is always a valid partial recording.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from backend.devices import awinda as aw
from backend.devices import mtdata2 as md
from backend.devices.awinda_station import DEFAULT_RADIO_CHANNEL, AwindaStation, UncertainStepError
from backend.devices.mti import STF_HZ, DeviceInfo, Mti, MtiSample
from backend.devices.serial_link import Disconnected, LinkError, XbusLink
from backend.devices.xbus import MID, Message, XbusError, decode_error, format_device_id, parse_device_id
from backend.formats.open_csv import COLUMNS, MAX_FILL_S
from estimator.warning_codes import AnalysisWarning

SEGMENTS = ("thigh", "shank")
EXTRA_COLUMNS = ("thigh_packet_counter", "shank_packet_counter")
CSV_COLUMNS = COLUMNS + EXTRA_COLUMNS
STREAM_MAX_PAYLOAD = 254          # while streaming, a corrupted length byte never delays the parser > 254 B
CLOCK_WINDOW_S = 1.5              # device seconds of both MTis used to estimate their clock offset
_NAN6 = (math.nan,) * 6


class RecorderError(LinkError):
    """A recording cannot start (wrong ids, existing files, …).  ``str(err)`` is one line."""


# ----------------------------------------------------------------------------------------------------
# tracks: one segment's rows on the common slot grid
# ----------------------------------------------------------------------------------------------------

@dataclass
class _Track:
    segment: str
    device_id: int
    port: str
    bid: int | None = None
    rows: dict[int, tuple[tuple[float, ...], int | None, bool]] = field(default_factory=dict)
    final_upto: int | None = None          # every row ≤ this slot is final (present or lost)
    max_slot: int | None = None            # highest slot with data
    min_slot: int | None = None            # lowest slot with data
    samples: int = 0                       # data received (messages / snapshots used)
    written: int = 0
    lost: int = 0                          # rows written with nan for this sensor
    filled: int = 0                        # Awinda rows filled with a gap mean
    lost_slots: list[int] = field(default_factory=list)
    filled_slots: list[int] = field(default_factory=list)
    duplicates: int = 0
    late: int = 0                          # arrived after their row was written
    retransmissions_used: int = 0
    rssi: int | None = None
    connected: bool = True

    def put(self, slot: int, values: tuple[float, ...], counter: int | None, filled: bool = False) -> None:
        self.rows[slot] = (values, counter, filled)
        if not (isinstance(values, tuple) and values is _NAN6):
            self.max_slot = slot if self.max_slot is None else max(self.max_slot, slot)
            self.min_slot = slot if self.min_slot is None else min(self.min_slot, slot)


class _MtiTrack(_Track):
    """An MTi's samples → local slots from SampleTimeFine; → common slots once the shift is known."""

    def __init__(self, segment: str, device_id: int, port: str, rate: int) -> None:
        super().__init__(segment, device_id, port)
        self.rate = rate
        self._stf_prev: int | None = None
        self._stf_u = 0                      # unwrapped ticks since the first sample
        self.last_local: int | None = None
        self.shift: int | None = None
        self.pending: list[tuple[int, tuple[float, ...], int]] = []
        self.clock: list[tuple[float, float]] = []     # (device time s, host arrival s)

    def add(self, s: MtiSample, arrival: float) -> None:
        if self._stf_prev is None:
            self._stf_prev = s.sample_time_fine
        else:
            d = (s.sample_time_fine - self._stf_prev) & 0xFFFFFFFF
            if d == 0 or d >= 1 << 31:         # repeated or backwards: not a new sample
                self.duplicates += 1
                return
            self._stf_u += d
            self._stf_prev = s.sample_time_fine
        local = int(round(self._stf_u * self.rate / STF_HZ))
        if self.last_local is not None and local <= self.last_local:
            self.duplicates += 1
            return
        self.last_local = local
        self.samples += 1
        values = tuple(s.acc) + tuple(s.gyr)
        if len(self.clock) < 100_000 and (not self.clock or self.clock[-1][0] < CLOCK_WINDOW_S * 4):
            self.clock.append((self._stf_u / STF_HZ, arrival))
        if self.shift is None:
            self.pending.append((local, values, s.packet_counter))
        else:
            self.put(local + self.shift, values, s.packet_counter)
            self.final_upto = local + self.shift

    def set_shift(self, shift: int) -> None:
        self.shift = shift
        for local, values, pc in self.pending:
            self.put(local + shift, values, pc)
        if self.pending:
            self.final_upto = self.pending[-1][0] + shift
        self.pending = []

    def clock_span(self) -> float:
        return self.clock[-1][0] - self.clock[0][0] if len(self.clock) > 1 else 0.0


class _AwindaTrack(_Track):
    """One MTw's snapshots (by unwrapped frame) → rows from consecutive snapshots, gaps ≤ 100 ms filled
    with the gap mean, longer gaps nan."""

    def __init__(self, segment: str, device_id: int, port: str, rate: float) -> None:
        super().__init__(segment, device_id, port)
        self.rate = float(rate)
        self.max_fill = int(math.floor(MAX_FILL_S * self.rate * (1 + 1e-6)))    # missing frames filled
        self.snaps: dict[int, aw.Snapshot] = {}
        self.left: int | None = None        # frame of the last snapshot used as a left end
        self.left_snap: aw.Snapshot | None = None
        self.emitted: int | None = None     # every frame ≤ this has a row (or never will)
        self.max_frame: int | None = None
        self.missing_snapshots = 0

    def add(self, frame: int, snap: aw.Snapshot, retransmitted: bool, rssi: int | None) -> None:
        if rssi is not None and not retransmitted:
            self.rssi = rssi
        if (self.emitted is not None and frame <= self.emitted) or (self.left is not None and frame <= self.left):
            if retransmitted:
                self.late += 1
            else:
                self.duplicates += 1
            return
        if frame in self.snaps:
            self.duplicates += 1
            return
        self.snaps[frame] = snap
        self.samples += 1
        if retransmitted:
            self.retransmissions_used += 1
        self.max_frame = frame if self.max_frame is None else max(self.max_frame, frame)

    def finalize(self, upto: int, ref: int) -> None:
        """Make rows for every frame ≤ ``upto`` that can be made (slot = frame − ``ref``)."""
        present = sorted(f for f in self.snaps if f <= upto)
        if self.left is None:
            if not present:
                return
            self.left = self.emitted = present[0]       # the first snapshot only starts the chain
            self.left_snap = self.snaps.pop(present[0])
            present = present[1:]
        chain = [self.left] + present
        if present:
            snaps = [self.left_snap] + [self.snaps.pop(f) for f in present]
            iq = np.array([s.iq for s in snaps], dtype=np.int64)
            iv = np.array([s.iv for s in snaps], dtype=np.int64)
            st = np.array([s.status for s in snaps], dtype=np.int64)
            acc, gyr, span = aw.imu_from_snapshots(iq, st, iv, np.asarray(chain, dtype=np.int64), self.rate)
            for k in range(len(present)):
                a, f = chain[k], chain[k + 1]
                gap = int(span[k]) - 1
                self.missing_snapshots += gap
                values = tuple(acc[k].tolist()) + tuple(gyr[k].tolist())
                start = max(a, self.emitted) + 1
                for fr in range(start, f + 1):
                    if gap == 0:
                        self.put(fr - ref, values, fr & 0xFFFF)
                    elif gap <= self.max_fill:         # the gap mean: no single packet's data
                        self.put(fr - ref, values, None, filled=True)
                    else:
                        self.put(fr - ref, _NAN6, None)
                self.emitted = f
            self.left, self.left_snap = chain[-1], snaps[-1]
        # a silent MTw: once the gap is too long to fill, its frames up to `upto` are lost for good
        if self.emitted is not None and upto - self.left > self.max_fill + 1 and upto > self.emitted:
            for fr in range(self.emitted + 1, upto + 1):
                self.put(fr - ref, _NAN6, None)
            self.emitted = upto
        if self.emitted is not None:
            self.final_upto = self.emitted - ref


# ----------------------------------------------------------------------------------------------------
# clock offset of two MTis
# ----------------------------------------------------------------------------------------------------

ENVELOPE_PERCENTILE = 10.0        # "least delayed" = this percentile of the delays, not the single minimum


def _envelope_line(tau: np.ndarray, host: np.ndarray) -> tuple[float, float]:
    """Lower envelope ``host ≈ a + b·tau`` of (device time, arrival) points: slope between the low
    percentiles of the first and last third, then ``a`` = the low percentile of ``host − b·tau``.

    Why a percentile and not the minimum: a single packet can arrive with less delay than all the others
    of its stream (the first one, released together with the GoToMeasurement acknowledgement, skips the
    frame parser's look-ahead wait), and the other stream has no such packet; the minimum then shifts one
    stream's line by most of a packet interval and the two clocks look up to half a sample apart.
    """
    if tau.size < 2 or tau[-1] - tau[0] <= 0:
        return (float(host.min()) if host.size else 0.0), 1.0
    b = float(np.polyfit(tau, host, 1)[0]) if tau.size > 2 else 1.0
    n3 = max(1, tau.size // 3)
    span = float(np.median(tau[-n3:]) - np.median(tau[:n3]))
    if span > 0:
        for _ in range(3):
            r = host - b * tau
            b += float(np.percentile(r[-n3:], ENVELOPE_PERCENTILE) - np.percentile(r[:n3], ENVELOPE_PERCENTILE)) / span
    b = b if b > 0 else 1.0
    return float(np.percentile(host - b * tau, ENVELOPE_PERCENTILE)), b


def estimate_slot_shift(ref: np.ndarray, other: np.ndarray, rate_hz: float) -> tuple[int, float, float]:
    """Shift that puts ``other``'s local slots on ``ref``'s grid (``ref slot = other slot + shift``).

    ``ref``, ``other``: (N, 2) arrays of (device time since the device's first sample, host arrival time),
    seconds.  Returns ``(shift, residual in samples, host seconds per device second)``.
    """
    ref = np.asarray(ref, dtype=float)
    other = np.asarray(other, dtype=float)
    a_r, b_r = _envelope_line(ref[:, 0], ref[:, 1])
    a_o, b_o = _envelope_line(other[:, 0], other[:, 1])
    b = 0.5 * (b_r + b_o)
    a_r = float(np.percentile(ref[:, 1] - b * ref[:, 0], ENVELOPE_PERCENTILE))
    a_o = float(np.percentile(other[:, 1] - b * other[:, 0], ENVELOPE_PERCENTILE))
    x = (a_o - a_r) * rate_hz / b
    k = int(round(x))
    return k, x - k, b


# ----------------------------------------------------------------------------------------------------
# the sources (one per port)
# ----------------------------------------------------------------------------------------------------

class _Source:
    def __init__(self, link: XbusLink, raw_path: Path | None) -> None:
        self.link = link
        self.raw_path = raw_path
        self.raw = None
        self.errors: list[str] = []

    def open_raw(self, overwrite: bool = False) -> None:
        if self.raw_path is not None:
            self.raw = open(self.raw_path, "wb" if overwrite else "xb")
            self.link.set_raw_sink(self.raw.write)

    def consume(self, msgs: list[Message], arrival: float, rec: Recorder) -> None:
        raise NotImplementedError

    def stop_device(self) -> None:
        raise NotImplementedError


class _MtiSource(_Source):
    def __init__(self, link: XbusLink, raw_path: Path | None, mti: Mti, track: _MtiTrack) -> None:
        super().__init__(link, raw_path)
        self.mti = mti
        self.track = track

    def consume(self, msgs: list[Message], arrival: float, rec: Recorder) -> None:
        for s in self.mti.samples_from(msgs):
            self.track.add(s, arrival)
        if self.mti.events.errors:
            rec._warn_many(self.mti.events.errors)
            self.mti.events.errors.clear()

    def stop_device(self) -> None:
        self.mti.stop()


class _AwindaSource(_Source):
    def __init__(self, link: XbusLink, raw_path: Path | None, station: AwindaStation,
                 tracks: dict[int, _AwindaTrack]) -> None:
        super().__init__(link, raw_path)
        self.station = station
        self.tracks = tracks               # by MTw device id
        self.ref: int | None = None        # first frame seen (unwrapped reference)
        self.max_frame: int | None = None
        self.other_mtws: dict[int, int] = {}
        self.bad_payloads = 0
        self.indications: list[str] = []

    def consume(self, msgs: list[Message], arrival: float, rec: Recorder) -> None:
        for m in msgs:
            if m.mid == MID.MT_DATA2:
                try:
                    s = aw.decode_data_message(m)
                except (md.MTData2Error, ValueError):
                    self.bad_payloads += 1
                    continue
                if s is None:
                    self.bad_payloads += 1
                    continue
                track = self.tracks.get(s.snapshot.device_id)
                if track is None:
                    self.other_mtws[s.snapshot.device_id] = self.other_mtws.get(s.snapshot.device_id, 0) + 1
                    continue
                track.bid = s.bid
                if self.ref is None:
                    self.ref = s.snapshot.frame
                frame = int(aw.unwrap_u32(np.array([s.snapshot.frame]), self.ref)[0])
                if frame < self.ref:
                    track.late += 1
                    continue
                self.max_frame = frame if self.max_frame is None else max(self.max_frame, frame)
                track.add(frame, s.snapshot, s.retransmitted, s.rssi)
            elif m.mid == MID.MASTER_INDICATION:
                ind = aw.decode_master_indication(m.payload)
                if ind.certain:
                    self.indications.append(ind.name)
            elif m.mid in (MID.ERROR, MID.WARNING):
                try:
                    rec._warn(f"{self.link.port}: {self.station.name} reported {decode_error(m.payload)}",
                              "input_device_error")
                except XbusError:
                    pass

    def finalize(self, hold_frames: int, final: bool = False) -> None:
        if self.ref is None or self.max_frame is None:
            return
        upto = self.max_frame if final else self.max_frame - hold_frames
        for t in self.tracks.values():
            t.finalize(upto, self.ref)

    def stop_device(self) -> None:
        self.station.stop()


# ----------------------------------------------------------------------------------------------------
# the recorder
# ----------------------------------------------------------------------------------------------------

class Recorder:
    """Record thigh and shank from an Awinda station (``port``) or two MTis (``port``, ``port2``).

    ``thigh_id``, ``shank_id``: device ids (``"00B4227B"`` or int) of the two sensors; ``rate_hz``: the
    output / update rate; ``out_csv``: the open CSV; ``out_raw``: the raw log (default ``out_csv`` with
    the suffix ``.mtb``); ``duration_s``: stop by itself after that much data (None: until :meth:`stop`).

    ``kind``: ``"auto"`` (from the first device's id), ``"awinda"`` or ``"mti"``.  ``baudrate``: tried
    first (all rates of :data:`~backend.devices.serial_link.BAUD_RATES` are tried anyway).  Awinda
    options: ``radio_channel`` (None: leave the radio as it is), ``retransmissions`` (put the station in
    recording state, an undocumented step: if refused, recording goes on without and a warning says so),
    ``connect_timeout_s`` (wait for the MTws).  ``overwrite``: replace existing output files (default:
    refuse, so nothing stored is lost).

    :meth:`start` connects and configures (raising :class:`~backend.devices.serial_link.LinkError`
    subclasses with a one-line reason), then records in background threads.  :meth:`latest_samples` and
    :meth:`status` may be called from any thread.
    """

    def __init__(self, port: str, thigh_id: Any, shank_id: Any, rate_hz: float, out_csv: str | os.PathLike,
                 out_raw: str | os.PathLike | None = None, *, port2: str | None = None,
                 duration_s: float | None = None, kind: str = "auto", baudrate: int | None = None,
                 radio_channel: int | None = DEFAULT_RADIO_CHANNEL, retransmissions: bool = True,
                 number_format: md.NumberFormat | int = md.NumberFormat.FLOAT32, hold_s: float = 0.5,
                 flush_s: float = 0.5, connect_timeout_s: float = 20.0, preview_s: float = 10.0,
                 overwrite: bool = False) -> None:
        if kind not in ("auto", "awinda", "mti"):
            raise ValueError(f"kind must be 'auto', 'awinda' or 'mti', not {kind!r}")
        rate = int(rate_hz) if float(rate_hz).is_integer() else None
        if rate is None or not (1 <= rate <= 2000):
            raise RecorderError(f"the rate must be a whole number of Hz (1..2000), not {rate_hz!r}")
        try:
            self.thigh_id = parse_device_id(thigh_id)
            self.shank_id = parse_device_id(shank_id)
        except ValueError as exc:
            raise RecorderError(str(exc)) from None
        if self.thigh_id == self.shank_id:
            raise RecorderError(f"the thigh and shank ids are the same ({format_device_id(self.thigh_id)})")
        if duration_s is not None and not duration_s > 0:
            raise RecorderError(f"the duration must be positive, not {duration_s!r}")
        self.port, self.port2 = str(port), (str(port2) if port2 else None)
        self.rate = rate
        self.out_csv = Path(out_csv)
        self.out_raw = Path(out_raw) if out_raw is not None else self.out_csv.with_suffix(".mtb")
        self.duration_s = duration_s
        self.kind = kind
        self.baudrate = baudrate
        self.radio_channel = radio_channel
        self.retransmissions = retransmissions
        self.number_format = md.NumberFormat(number_format)
        self.hold_slots = max(1, int(round(hold_s * rate)))
        self.flush_s = float(flush_s)
        self.connect_timeout_s = float(connect_timeout_s)
        self.overwrite = overwrite

        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._done = threading.Event()
        self._threads: list[threading.Thread] = []
        self._sources: list[_Source] = []
        self._tracks: dict[str, _Track] = {}
        self._csv = None
        self._pending_lines: list[str] = []
        self._preview: deque = deque(maxlen=max(1, int(preview_s * rate)))
        self._next_slot: int | None = None
        self._start_slot: int | None = None
        self._rows_written = 0
        self._max_rows = int(round(duration_s * rate)) if duration_s else None
        self._warnings: list[AnalysisWarning] = []
        self._error: str | None = None
        self._state = "idle"
        self._stop_reason: str | None = None
        self._alignment: dict[str, float] | None = None
        self._devices: list[DeviceInfo] = []
        self._started_at: float | None = None
        self._discarded_lead = 0
        self._discarded_tail = 0

    # -------------------------------------------------------------------------------- public API
    @property
    def raw_paths(self) -> list[Path]:
        if self.port2 is None:
            return [self.out_raw]
        stem, suffix = self.out_raw.with_suffix(""), self.out_raw.suffix or ".mtb"
        return [stem.with_name(f"{stem.name}-{seg}{suffix}") for seg in SEGMENTS]

    def start(self) -> Recorder:
        """Connect, configure and start recording.  Raises a :class:`LinkError` subclass on failure
        (nothing is left open and no output file is left behind)."""
        if self._state != "idle":
            raise RecorderError("this recorder was already started")
        self._check_outputs()
        self._state = "connecting"
        if self.kind == "awinda" and self.port2 is not None:
            raise RecorderError("an Awinda station uses one port; --port2 is for a second MTi")
        try:
            if self.port2 is not None or self.kind == "mti":
                self._start_mti_pair()
            else:
                self._start_awinda()
            # unbuffered: whole lines go to the file in one write at each flush, so even a crash leaves
            # only complete rows
            self._csv = open(self.out_csv, "wb" if self.overwrite else "xb", buffering=0)
            self._pending_lines.append(",".join(CSV_COLUMNS))
            self._flush()
        except BaseException:
            self._abort_start()
            raise
        self._state = "recording"
        self._started_at = time.monotonic()
        for src in self._sources:
            t = threading.Thread(target=self._reader, args=(src,), name=f"genulab-read-{src.link.port}", daemon=True)
            self._threads.append(t)
        sup = threading.Thread(target=self._supervise, name="genulab-recorder", daemon=True)
        for t in self._threads:
            t.start()
        sup.start()
        self._supervisor = sup
        return self

    def stop(self, timeout: float = 10.0) -> None:
        """Stop recording: the devices are told to stop, the files completed and closed.  Idempotent."""
        if self._state in ("idle",):
            return
        if self._stop_reason is None:
            self._stop_reason = "stopped"
        self._stop.set()
        sup = getattr(self, "_supervisor", None)
        if sup is not None and sup is not threading.current_thread():
            sup.join(timeout)

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until the recording has ended (duration reached, unplug, :meth:`stop`); True if it has."""
        return self._done.wait(timeout)

    @property
    def finished(self) -> bool:
        return self._done.is_set()

    def __enter__(self) -> Recorder:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def latest_samples(self, seconds: float | None = None) -> dict[str, np.ndarray]:
        """The most recently written rows (for a live preview): ``time_s`` (N,), ``thigh_acc``,
        ``thigh_gyr``, ``shank_acc``, ``shank_gyr`` (N, 3) — nan where a sample was lost."""
        with self._lock:
            rows = list(self._preview)
        if seconds is not None:
            rows = rows[-max(0, int(round(seconds * self.rate))):] if seconds > 0 else []
        if not rows:
            empty = np.empty((0, 3))
            return {"time_s": np.empty(0), "thigh_acc": empty, "thigh_gyr": empty.copy(),
                    "shank_acc": empty.copy(), "shank_gyr": empty.copy()}
        a = np.array(rows, dtype=float)
        return {"time_s": a[:, 0], "thigh_acc": a[:, 1:4], "thigh_gyr": a[:, 4:7], "shank_acc": a[:, 7:10],
                "shank_gyr": a[:, 10:13]}

    def status(self) -> dict[str, Any]:
        """A JSON-ready summary: state, sensors (ids, port, bus id, RSSI, samples, lost, filled),
        dropped packets, skipped bytes, samples written, warnings (``{"code", "text"}``, codes of
        estimator.warning_codes), error."""
        with self._lock:
            sensors = []
            for seg in SEGMENTS:
                t = self._tracks.get(seg)
                if t is None:
                    continue
                d = {"segment": seg, "device_id": format_device_id(t.device_id), "port": t.port,
                     "connected": t.connected, "samples_received": t.samples, "samples_written": t.written,
                     "lost_samples": t.lost, "lost_times_s": [round(self._time(s), 6) for s in t.lost_slots[:100]],
                     "duplicates": t.duplicates, "late": t.late, "rssi_dbm": t.rssi}
                if isinstance(t, _AwindaTrack):
                    d.update(bus_id=t.bid, filled_samples=t.filled,
                             filled_times_s=[round(self._time(s), 6) for s in t.filled_slots[:100]],
                             missing_snapshots=t.missing_snapshots,
                             retransmissions_used=t.retransmissions_used)
                sensors.append(d)
            skipped = sum(s.link.parser.dropped_bytes for s in self._sources)
            received = sum(s.link.bytes_received for s in self._sources)
            dropped = sum((t.missing_snapshots if isinstance(t, _AwindaTrack) else t.lost)
                          for t in self._tracks.values())
            return {
                "state": self._state, "kind": self._kind_label(), "rate_hz": self.rate,
                "ports": [p for p in (self.port, self.port2) if p],
                "devices": [{"port": d.port, "device_id": d.id_text, "product_code": d.product_code,
                             "baudrate": d.baudrate} for d in self._devices],
                "sensors": sensors, "samples_written": self._rows_written,
                "duration_s": self._rows_written / self.rate, "dropped_packets": dropped,
                "skipped_bytes": skipped, "bytes_received": received, "alignment": self._alignment,
                "warnings": [w.to_dict() for w in self._warnings], "error": self._error,
                "stop_reason": self._stop_reason,
                "out_csv": str(self.out_csv), "raw_files": [str(p) for p in self.raw_paths],
            }

    # -------------------------------------------------------------------------------- start-up
    def _kind_label(self) -> str:
        return "mti" if (self.port2 is not None or self.kind == "mti") else "awinda"

    def _check_outputs(self) -> None:
        if self.overwrite:
            return
        for p in [self.out_csv, *self.raw_paths]:
            if p.exists():
                raise RecorderError(f"{p}: the file exists; choose another name or delete it first")

    def _abort_start(self) -> None:
        for src in self._sources:
            try:
                if src.link.is_open:
                    try:
                        src.stop_device()           # leave no device streaming
                    except (LinkError, XbusError):
                        pass
                src.link.close()
            finally:
                if src.raw is not None:
                    src.raw.close()
                    _unlink(src.raw_path)
        if self._csv is not None:
            self._csv.close()
            _unlink(self.out_csv)
            self._csv = None
        self._sources = []
        self._state = "failed"
        self._done.set()

    def _open_link(self, port: str) -> XbusLink:
        link = XbusLink(port, self.baudrate)
        link.open()
        return link

    def _start_mti_pair(self) -> None:
        if self.port2 is None:
            raise RecorderError("a knee needs two sensors: with MTis give two ports (--port and --port2)")
        found: dict[int, tuple[XbusLink, Mti, DeviceInfo]] = {}
        links = []
        try:
            for port in (self.port, self.port2):
                link = self._open_link(port)
                links.append(link)
                mti = Mti(link)
                info = mti.connect()
                if info.is_wireless_master:
                    raise RecorderError(f"{port}: device {info.id_text} is an Awinda station; record it with one "
                                        f"--port and the MTw ids (no --port2)")
                found[info.device_id] = (link, mti, info)
        except BaseException:
            for link in links:
                link.close()
            raise
        paths = dict(zip(SEGMENTS, self.raw_paths, strict=True))
        for seg, want in (("thigh", self.thigh_id), ("shank", self.shank_id)):
            if want not in found:
                for link in links:
                    link.close()
                have = ", ".join(f"{i.port} is {i.id_text}" for _l, _m, i in found.values())
                raise RecorderError(f"no MTi has the {seg} id {format_device_id(want)} ({have})")
        for seg, want in (("thigh", self.thigh_id), ("shank", self.shank_id)):
            link, mti, info = found[want]
            mti.name = f"the {seg} MTi"
            track = _MtiTrack(seg, info.device_id, link.port, self.rate)
            self._tracks[seg] = track
            self._sources.append(_MtiSource(link, paths[seg], mti, track))
            self._devices.append(info)
        for src in self._sources:
            src.open_raw(self.overwrite)
            src.mti.identify(src.link.baudrate)      # the raw log starts with the device's own description
            src.mti.request_configuration()
            src.mti.configure(self.rate, self.number_format)
            src.link.set_max_payload(STREAM_MAX_PAYLOAD)
        for src in self._sources:                    # back to back: the streams start close together
            src.mti.start()
        for src in self._sources:
            src.link.set_lookahead(True)

    def _start_awinda(self) -> None:
        link = self._open_link(self.port)
        src: _AwindaSource | None = None
        try:
            station = AwindaStation(link)
            probe = Mti(link)                         # same core sequence: find the rate, ask the id
            info = probe.connect()
            if not info.is_wireless_master:
                if self.kind == "awinda":
                    raise RecorderError(f"{self.port}: device {info.id_text} is not an Awinda station or dongle")
                raise RecorderError(f"{self.port}: device {info.id_text} is an MTi; a knee needs two MTis — give "
                                    f"the second one's port with --port2")
            tracks = {d: _AwindaTrack(seg, d, self.port, self.rate)
                      for seg, d in (("thigh", self.thigh_id), ("shank", self.shank_id))}
            for t in tracks.values():
                self._tracks[t.segment] = t
            src = _AwindaSource(link, self.raw_paths[0], station, tracks)
            self._sources.append(src)
            src.open_raw(self.overwrite)
            sinfo = station.identify()
            if sinfo.flow_control:
                link.set_flow_control(True)
            self._devices.append(sinfo)
            station.set_update_rate_guess(self.rate)
            if self.radio_channel is not None:
                station.enable_radio_uncertain(self.radio_channel)
            station.wait_for_mtws_guess([self.thigh_id, self.shank_id], timeout=self.connect_timeout_s)
            for d, bid in station.bus_ids().items():
                if d in tracks:
                    tracks[d].bid = bid
            link.set_max_payload(STREAM_MAX_PAYLOAD)
            station.start()
            if self.retransmissions:
                try:
                    station.start_recording_uncertain()
                except UncertainStepError as exc:
                    self._warn(f"{exc}; recording without retransmissions", "input_no_retransmissions")
            link.set_lookahead(True)
        except BaseException:
            if src is None:
                link.close()
            raise

    # -------------------------------------------------------------------------------- threads
    def _reader(self, src: _Source) -> None:
        link = src.link
        while not self._stop.is_set():
            try:
                msgs = link.read_messages(0.1)      # first what came with the GoToMeasurement ack
            except (Disconnected, LinkError) as exc:
                rest = link.finish()                 # a last complete frame held for its look-ahead byte
                with self._lock:
                    if rest:
                        src.consume(rest, time.monotonic(), self)
                    for t in self._tracks_of(src):
                        t.connected = False
                    if self._error is None:
                        self._error = str(exc)
                    self._stop_reason = "disconnected"
                self._stop.set()
                return
            arrival = time.monotonic()
            if msgs:
                with self._lock:
                    src.consume(msgs, arrival, self)

    def _tracks_of(self, src: _Source) -> list[_Track]:
        if isinstance(src, _MtiSource):
            return [src.track]
        if isinstance(src, _AwindaSource):
            return list(src.tracks.values())
        return []

    def _supervise(self) -> None:
        last_flush = time.monotonic()
        try:
            while True:
                stopping = self._stop.wait(0.05)
                with self._lock:
                    rows = self._advance(final=False)
                self._write(rows)
                now = time.monotonic()
                if now - last_flush >= self.flush_s:
                    self._flush()
                    last_flush = now
                if self._max_rows is not None and self._rows_written >= self._max_rows:
                    if self._stop_reason is None:
                        self._stop_reason = "duration reached"
                    self._stop.set()
                    stopping = True
                if stopping:
                    break
            for t in self._threads:
                t.join(2.0)
            if self._stop_reason != "disconnected":
                for src in self._sources:
                    try:
                        src.link.set_lookahead(False)    # answers must come out at once now
                        src.stop_device()
                        with self._lock:
                            src.consume(src.link.read_messages(0.0), time.monotonic(), self)
                    except LinkError as exc:
                        self._warn(f"stopping the device: {exc}", "input_device_not_stopped")
            else:                                   # the unplugged port is gone; stop the others
                for src in self._sources:
                    if all(t.connected for t in self._tracks_of(src)):
                        try:
                            src.link.set_lookahead(False)
                            src.stop_device()
                        except LinkError:
                            pass
            with self._lock:
                rows = self._advance(final=True)
            self._write(rows)
        except BaseException as exc:                 # never leave files open on a bug
            self._error = self._error or f"internal error while recording: {exc!r}"
            raise
        finally:
            self._close_files()
            self._state = "disconnected" if self._stop_reason == "disconnected" else "stopped"
            self._done.set()

    # -------------------------------------------------------------------------------- rows
    def _time(self, slot: int) -> float:
        return (slot - (self._start_slot or 0)) / self.rate

    def _advance(self, final: bool) -> list[tuple]:
        """Under the lock: settle the alignment, finalise rows, return the rows to write."""
        kind = self._kind_label()
        if not self._settle_alignment(kind, final):
            return []
        tracks = [self._tracks[s] for s in SEGMENTS]
        if any(t.max_slot is None for t in tracks):
            return []
        if self._start_slot is None and not self._choose_start_slot(tracks):
            return []
        out = self._pop_rows(tracks, self._writable_upto(kind, tracks, final))
        self._discard_unwritable(tracks, final)
        return out

    def _settle_alignment(self, kind: str, final: bool) -> bool:
        """MTis: align their clocks (False while that cannot be done yet); Awinda: finalise the snapshots."""
        if kind == "mti":
            return self._align_mtis(final)
        for src in self._sources:
            if isinstance(src, _AwindaSource):
                src.finalize(self.hold_slots, final)
        return True

    def _choose_start_slot(self, tracks: list[_Track]) -> bool:
        """Start at the first final slot that every sensor has values for (False: none yet)."""
        lo = max(t.min_slot for t in tracks)
        upto = min(t.final_upto if t.final_upto is not None else -1 for t in tracks)
        c = lo
        while c <= upto:
            if all(_has_values(t.rows.get(c)) for t in tracks):
                break
            c += 1
        if c > upto:
            return False
        self._start_slot = self._next_slot = c
        for t in tracks:                            # rows before the start are not written
            for s in [s for s in t.rows if s < c]:
                del t.rows[s]
                self._discarded_lead += 1
        return True

    def _writable_upto(self, kind: str, tracks: list[_Track], final: bool) -> int:
        """The last slot whose row can be written now."""
        if final:
            upto = min(t.max_slot for t in tracks)
            while upto >= self._next_slot and not all(_has_values(t.rows.get(upto)) for t in tracks):
                upto -= 1
        elif kind == "mti":
            # each MTi stream is in order; a stream that lags more than the hold is declared lost there
            top = max(t.max_slot for t in tracks)
            upto = min(max(t.final_upto if t.final_upto is not None else -1, top - self.hold_slots) for t in tracks)
        else:
            upto = min(t.final_upto if t.final_upto is not None else -1 for t in tracks)
        return upto

    def _pop_rows(self, tracks: list[_Track], upto: int) -> list[tuple]:
        """The rows from the next slot through ``upto`` (within the row limit), counting lost and filled samples."""
        out = []
        c = self._next_slot
        while c <= upto:
            if self._max_rows is not None and self._rows_written + len(out) >= self._max_rows:
                break
            row = [self._time(c)]
            counters = []
            for t in tracks:
                r = t.rows.pop(c, None)
                if r is None or not _has_values(r):
                    row.extend(_NAN6)
                    counters.append(None)
                    t.lost += 1
                    if len(t.lost_slots) < 10_000:
                        t.lost_slots.append(c)
                else:
                    row.extend(r[0])
                    counters.append(r[1])
                    t.written += 1
                    if r[2]:
                        t.filled += 1
                        if len(t.filled_slots) < 10_000:
                            t.filled_slots.append(c)
            out.append((row, counters))
            c += 1
        self._next_slot = c
        return out

    def _discard_unwritable(self, tracks: list[_Track], final: bool) -> None:
        """Drop the data for rows already written (late) and, at the end, the rows that cannot be completed."""
        c = self._next_slot
        for t in tracks:                                # data for rows already written: too late
            old = [s for s in t.rows if s < c]
            for s in old:
                del t.rows[s]
            t.late += len(old)
        if final:
            for t in tracks:
                self._discarded_tail += sum(1 for s in t.rows if s >= c)
                t.rows.clear()

    def _align_mtis(self, final: bool) -> bool:
        th, sh = self._tracks["thigh"], self._tracks["shank"]
        assert isinstance(th, _MtiTrack) and isinstance(sh, _MtiTrack)
        if th.shift is not None and sh.shift is not None:
            return True
        enough = th.clock_span() >= CLOCK_WINDOW_S and sh.clock_span() >= CLOCK_WINDOW_S
        if not enough and not (final and len(th.clock) > 1 and len(sh.clock) > 1):
            return False
        shift, residual, scale = estimate_slot_shift(np.array(th.clock), np.array(sh.clock), self.rate)
        th.set_shift(0)
        sh.set_shift(shift)
        self._alignment = {"shank_shift_samples": shift, "residual_samples": round(residual, 3),
                           "host_seconds_per_device_second": round(scale, 6)}
        if abs(residual) > 0.3:
            self._warn(f"the two MTis' clocks are {abs(residual):.2f} samples from a whole-sample offset: "
                       f"thigh and shank may be misaligned by one sample (no hardware sync)", "input_clock_offset")
        return True

    def _write(self, rows: list[tuple]) -> None:
        if not rows or self._csv is None:
            return
        lines = []
        for row, counters in rows:
            fields = [repr(row[0])] + [("nan" if v != v else repr(v)) for v in row[1:]]
            fields += ["" if c is None else str(c) for c in counters]
            lines.append(",".join(fields))
        self._pending_lines.extend(lines)
        with self._lock:
            self._rows_written += len(rows)
            self._preview.extend(r for r, _c in rows)

    def _flush(self) -> None:
        if self._pending_lines and self._csv is not None and not self._csv.closed:
            data = ("\n".join(self._pending_lines) + "\n").encode("ascii")
            self._pending_lines = []
            view = memoryview(data)
            while view:
                n = self._csv.write(view)
                view = view[n:]
        for fh in [self._csv] + [s.raw for s in self._sources]:
            if fh is None or fh.closed:
                continue
            try:
                fh.flush()
                os.fsync(fh.fileno())
            except (OSError, ValueError):
                pass

    def _close_files(self) -> None:
        self._flush()
        for src in self._sources:
            src.link.set_raw_sink(None)
            src.link.close()
            if src.raw is not None:
                src.raw.close()
        if self._csv is not None:
            self._csv.close()
        if self._discarded_tail and self._stop_reason != "duration reached":
            self._warn(f"{self._discarded_tail} trailing samples that only one sensor had were not written",
                       "input_trimmed")

    def _warn(self, text: str, code: str = "input_note") -> None:
        w = AnalysisWarning(code, text)
        if w not in self._warnings and len(self._warnings) < 200:
            self._warnings.append(w)

    def _warn_many(self, texts: list[str]) -> None:
        for t in texts:
            self._warn(t)


def _has_values(r) -> bool:
    return r is not None and r[0] is not _NAN6


def _unlink(p: Path | None) -> None:
    if p is None:
        return
    try:
        p.unlink()
    except OSError:
        pass


__all__ = ["Recorder", "RecorderError", "CSV_COLUMNS", "EXTRA_COLUMNS", "estimate_slot_shift"]
