"""MT Manager ``.mtb`` logs: read a two-MTw Awinda recording into a thigh/shank Recording; write test logs.

An ``.mtb`` file is a plain back-to-back sequence of Xbus messages as the Awinda station sent them (§8 of
the Xsens reference): a Configuration (``0x0D``, the master and its device list), MasterSettings,
the station's OutputConfiguration ack ``[(0xC810, update rate)]``, a "recording started" MasterIndication,
then for every frame one MTData2 per MTw (``FA <bid> 36 35 C8 10 2E <snapshot> E0 40 01 <rssi> CS``),
retransmissions of missed frames (``C8 11``), and "recording stopped".

Reading (:func:`read_mtb`):

1. The Xbus parser resynchronises past damaged bytes (reported as a warning with their byte offsets).
   A file that ends inside a message (a crash mid-log, an unplugged receiver, a copy cut short) keeps every
   complete message; the cut one is left out and a warning (``input_truncated``) names its byte offset,
   how many of its bytes are there and whether the log's end (the station's "recording stopped") is
   missing.  A log cut between two messages without that end gets the same warning.  What is left is
   refused, saying where the log is cut, only when it is too short to analyse.
2. Each MTw's snapshots (by the device id inside the snapshot) are merged: a retransmission fills the
   frame it stands for, later copies of a frame are duplicates and dropped.
3. Export row k uses snapshots k−1 and k (:func:`backend.devices.awinda.imu_from_snapshots`): gyro from
   the orientation increment, specific force from the velocity increment — in the sensor frame, m/s² and
   rad/s, as MT Manager exports them.
4. The thigh and shank are aligned on the shared frame number; only frames where both MTws have data are
   kept.  Frames still missing after merging retransmissions, up to 100 ms
   (:data:`~backend.formats.open_csv.MAX_FILL_S`, k missing frames = k / rate), are filled — with the
   *mean* rate and specific force over the gap, computed from the two snapshots around it (exact in
   integral, unlike a linear interpolation) — and reported in ``Recording.warnings``; a longer hole is
   refused, naming the frame / PacketCounter range.
5. Time: ``t = (frame − first kept frame) / update rate``.  The update rate is taken from the
   OutputConfiguration (``0xC810`` frequency), else from the Configuration's sampling period
   (115200 / period) — both inferred, see :mod:`backend.devices.awinda` — or given as ``rate_hz``.

A single-sensor log (an MTi or a lone MTw: MTData2 with Acceleration/RateOfTurn) is refused: a knee
recording needs two sensors.  Messages name the byte offset (``at byte offset N: …``).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from backend.devices import awinda as aw
from backend.devices import mtdata2 as md
from backend.devices.xbus import (
    BID_MASTER,
    MID,
    Configuration,
    DeviceConfiguration,
    DeviceError,
    Message,
    ScanResult,
    Truncation,
    XbusError,
    decode_configuration,
    decode_error,
    decode_output_configuration,
    encode_configuration,
    encode_frame,
    encode_output_configuration,
    format_device_id,
    mid_name,
    parse_device_id,
    period_for_rate_guess,
    rate_from_period_guess,
    scan,
)
from backend.formats.errors import FormatError
from backend.formats.filled import SensorFill, display_name
from backend.formats.open_csv import MAX_FILL_S
from backend.formats.source import load_bytes
from estimator.recording import (
    MAX_RATE_HZ,
    MIN_DURATION_S,
    MIN_RATE_HZ,
    Recording,
    RecordingError,
    check_plausible,
    units_problem,
)
from estimator.warning_codes import AnalysisWarning

_TOL = 1e-6                     # relative tolerance on the 100 ms limit
_RATE_AGREE = 1e-3              # two rate sources must agree to 0.1 %
SEGMENTS = ("thigh", "shank")

DEFAULT_MASTER_ID = 0x012005D6  # an Awinda2 station id (§6.2)
DEFAULT_THIGH_ID = 0x00B4227B   # MTw2 ids as in the OpenSense example data
DEFAULT_SHANK_ID = 0x00B4227C


# ----------------------------------------------------------------------------------------------------
# parsing the log
# ----------------------------------------------------------------------------------------------------

@dataclass
class DeviceStream:
    """All snapshots of one MTw in arrival order: ``raw`` (N, 46) uint8, ``frame_u32`` (N,),
    ``retransmitted`` (N,) bool, ``offsets`` (N,) byte offset of each message, ``bids`` seen."""

    device_id: int
    raw: np.ndarray
    frame_u32: np.ndarray
    retransmitted: np.ndarray
    offsets: np.ndarray
    bids: tuple[int, ...]

    @property
    def label(self) -> str:
        return format_device_id(self.device_id)

    @property
    def snapshots(self) -> np.ndarray:
        return self.raw.reshape(-1).view(aw.SNAPSHOT_DTYPE)


@dataclass
class MtbLog:
    """What :func:`parse_mtb` found in a log (everything :func:`read_mtb` needs, and a bit more)."""

    name: str
    size: int
    n_messages: int
    counts: dict[int, int]
    configuration: Configuration | None = None
    output_configuration: list[tuple[int, int]] | None = None
    master_settings: aw.MasterSettings | None = None
    indications: list[tuple[int, aw.MasterIndication]] = field(default_factory=list)
    streams: dict[int, DeviceStream] = field(default_factory=dict)
    imu_messages: dict[int, int] = field(default_factory=dict)     # bid -> MTData2 with acc/gyr, no snapshot
    imu_first_offset: int | None = None
    device_errors: list[tuple[int, DeviceError]] = field(default_factory=list)
    dropped_bytes: int = 0
    dropped_runs: list[tuple[int, int]] = field(default_factory=list)
    warnings: list[AnalysisWarning] = field(default_factory=list)     # notes on the log (code input_note)
    cut: MtbCut | None = None                                      # the log ends before its end

    def update_rate(self) -> tuple[float | None, str]:
        """(rate Hz, where it came from) from the OutputConfiguration, else the Configuration period."""
        if self.output_configuration is not None:
            r = aw.update_rate_from_output_configuration_guess(self.output_configuration)
            if r is not None:
                return r, "the station's output configuration"
        if self.configuration is not None:
            r = rate_from_period_guess(self.configuration.period)
            if r is not None:
                return r, f"the Configuration's sampling period {self.configuration.period}"
        return None, ""


@dataclass(frozen=True)
class MtbCut:
    """A log that ends before its end: in the middle of a message (``offset`` where it starts, ``expected``
    and ``available`` bytes, ``what`` it is), or after a complete message (``offset`` None) without the
    station's "recording stopped" message.  ``end``: "missing" (a "recording started" but no "recording
    stopped"), "present", or "unknown" (the log has neither, e.g. a raw serial capture); ``kept``: the
    complete messages before the cut."""

    file: str | None
    size: int
    offset: int | None
    expected: int | None
    available: int
    what: str
    end: str
    kept: int

    def warning(self) -> AnalysisWarning:
        name = display_name(self.file) or "the log"
        msgs = f"{self.kept} complete message{'s' if self.kept != 1 else ''}"
        if self.offset is None:
            return AnalysisWarning("input_truncated", (
                f"{name} ends at byte offset {self.size}, after a complete message, without the log's end (the "
                f"station's 'recording stopped' message): the recording was cut off there (a crash, an unplugged "
                f"receiver or a copy cut short). All {self.kept} messages in it are read; whatever the sensors sent "
                f"after it is not in the file."))
        have = (f"{self.available} of its {self.expected} bytes are there ({self.expected - self.available} "
                f"missing)" if self.expected else f"only {self.available} of its bytes are there, not even its "
                f"length")
        end = {"missing": "The log's end (the station's 'recording stopped' message) is missing too: the recording "
                          "was cut off there, and whatever the sensors sent after it is not in the file.",
               "present": "The log's end (the station's 'recording stopped' message) is there, so no measurement "
                          "data are missing.",
               "unknown": "The log has no 'recording started' or 'recording stopped' message of a station, so "
                          "whether more was recorded after it cannot be told."}[self.end]
        return AnalysisWarning("input_truncated", (
            f"{name} is cut off in the middle of an Xbus message at byte offset {self.offset} ({self.what}): "
            f"{have}, and the file ends at byte offset {self.size}. That incomplete message was left out; the "
            f"{msgs} before it are read. {end}"))

    def note(self) -> str:
        """For an error on what is left: where the log is cut."""
        if self.offset is None:
            return (f"the log ends at byte offset {self.size} without its end (no 'recording stopped' message): "
                    f"it is cut short")
        return (f"the log is cut off at byte offset {self.offset}, in the middle of {self.what}, which was left "
                f"out: it is cut short")


def _cut_note(log: MtbLog) -> str:
    return f"; {log.cut.note()}" if log.cut is not None else ""


def _cut_message(data: bytes, t: Any, configuration: Configuration | None) -> str:
    """What the message cut off at ``t.offset`` is, as far as its bytes say: 'an MTData2 message of MTw
    00B4227C', 'a MasterIndication message', 'a message'."""
    if t.available < 3:
        return "a message"
    bid, mid = data[t.offset + 1], data[t.offset + 2]
    label = mid_name(mid)
    art = "an" if label[:1].lower() in "aeiou" or label.startswith(("MT", "MID")) else "a"
    who = ""
    if configuration is not None and 1 <= bid <= len(configuration.devices):
        who = f" of MTw {format_device_id(configuration.device_ids[bid - 1])}"
    return f"{art} {label} message{who}"


def _note(text: str) -> AnalysisWarning:
    """A note on the log that is neither a fill nor a trim (estimator.warning_codes: ``input_note``)."""
    return AnalysisWarning("input_note", text)


def _places(runs: Sequence[tuple[int, int]], limit: int = 3) -> str:
    parts = [f"{o} ({n} byte{'s' if n != 1 else ''})" for o, n in runs[:limit]]
    more = f" and {len(runs) - limit} more places" if len(runs) > limit else ""
    return ", ".join(parts) + more


def _not_xbus(data: bytes, name: str) -> FormatError:
    head = data[:8]
    if head.startswith(b"PK\x03\x04"):
        what = "this is a zip archive (an Excel workbook?), not an .mtb log"
    elif data[:2] in (b"\xff\xfe", b"\xfe\xff"):
        what = "this is a UTF-16 text file, not an .mtb log"
    else:
        sample = data[:4096]
        try:
            text = sample.decode("utf-8")
            printable = sum(c.isprintable() or c in "\r\n\t" for c in text) / max(1, len(text))
        except UnicodeDecodeError:
            printable = 0.0
        if printable > 0.95:
            hint = (" (an MT Manager text export? read it as xsens-txt)"
                    if ("PacketCounter" in sample.decode("utf-8", "replace") or sample.startswith(b"//")) else "")
            what = f"this is a text file, not an .mtb log{hint}"
        else:
            what = (f"not an Xsens .mtb log: no valid Xbus message in its {len(data)} bytes (it starts "
                    f"{head.hex(' ').upper()}; an .mtb log starts FA FF)")
    return FormatError(f"at byte offset 0: {what}", file=name)


def _no_complete_message(data: bytes, t: Truncation | None, name: str) -> FormatError:
    """The error for bytes without one complete Xbus message: a log cut in its first message, or not Xbus."""
    if t is not None and t.offset == 0 and data[1:2] in (b"", b"\xff"):   # a log starts FA FF
        have = f"{t.available} of its {t.expected} bytes" if t.expected else f"only {t.available} bytes"
        return FormatError(f"at byte offset 0: the file ends in the middle of its first Xbus message ({have} "
                           f"are there): the log is cut short, and nothing is left to analyse", file=name)
    return _not_xbus(data, name)


def _damage(data: bytes, res: ScanResult) -> tuple[int, list[tuple[int, int]]]:
    """The damaged bytes the scan skipped (count, runs), without the bytes of a message cut by the end."""
    dropped_bytes, dropped_runs = res.dropped_bytes, list(res.dropped_runs)
    if res.truncated is not None:
        # the cut message is no damage: its bytes (to the end of the file) are not counted as skipped
        t0 = res.truncated.offset
        dropped_bytes -= len(data) - t0
        kept_runs = []
        for o, n in dropped_runs:
            if o + n <= t0:
                kept_runs.append((o, n))
            elif o < t0:
                kept_runs.append((o, t0 - o))
        dropped_runs = kept_runs
    return dropped_bytes, dropped_runs


@dataclass
class _Snapshots:
    """The Awinda snapshots found in the log, in arrival order, with their message's bid, retransmission
    flag and byte offset."""

    snaps: list[bytes] = field(default_factory=list)
    bids: list[int] = field(default_factory=list)
    retx: list[bool] = field(default_factory=list)
    offsets: list[int] = field(default_factory=list)

    def add(self, snap: bytes, bid: int, retransmitted: bool, offset: int) -> None:
        self.snaps.append(snap)
        self.bids.append(bid)
        self.retx.append(retransmitted)
        self.offsets.append(offset)


def _read_mtdata2(log: MtbLog, m: Message, found: _Snapshots, bad: list[tuple[int, str]]) -> None:
    """One MTData2: its snapshots into ``found``, else counted as a single-sensor IMU message, or as bad."""
    p = m.payload
    if aw.is_fast_data_payload(p):
        found.add(p[3:49], m.bid, p[1] == 0x11, m.offset)
        return
    try:
        items = md.decode_mtdata2(p)
    except md.MTData2Error as exc:
        bad.append((m.offset, exc.reason))
        return
    has_snap = False
    for it in items:
        if it.type_id == md.AWINDA_SNAPSHOT:
            found.add(it.data, m.bid, it.retransmitted, m.offset)
            has_snap = True
    if not has_snap and any(it.type_id in (md.ACCELERATION, md.RATE_OF_TURN) for it in items):
        log.imu_messages[m.bid] = log.imu_messages.get(m.bid, 0) + 1
        if log.imu_first_offset is None:
            log.imu_first_offset = m.offset


def _read_setup(log: MtbLog, m: Message, bad_config: list[tuple[int, str]]) -> None:
    """A message that is not MTData2: the configuration, settings, indications and device errors."""
    mid, p = m.mid, m.payload
    if mid == MID.CONFIGURATION and p:
        try:
            cfg = decode_configuration(p)
        except XbusError as exc:
            bad_config.append((m.offset, exc.reason))
            return
        if log.configuration is None:
            log.configuration = cfg
    elif mid == MID.OUTPUT_CONFIGURATION and p:
        try:
            log.output_configuration = decode_output_configuration(p)
        except XbusError as exc:
            bad_config.append((m.offset, exc.reason))
    elif mid == MID.MASTER_SETTINGS and m.bid == BID_MASTER and len(p) >= 24 and log.master_settings is None:
        log.master_settings = aw.decode_master_settings(p)
    elif mid == MID.MASTER_INDICATION:
        log.indications.append((m.offset, aw.decode_master_indication(p)))
    elif mid == MID.ERROR and p:
        log.device_errors.append((m.offset, decode_error(p)))


def _read_messages(log: MtbLog, messages: Sequence[Message]) -> _Snapshots:
    """Count and decode every message into ``log``; the snapshots are returned, undecodable ones noted."""
    found = _Snapshots()
    bad: list[tuple[int, str]] = []
    bad_config: list[tuple[int, str]] = []
    for m in messages:
        log.counts[m.mid] = log.counts.get(m.mid, 0) + 1
        if m.mid == MID.MT_DATA2:
            _read_mtdata2(log, m, found, bad)
        else:
            _read_setup(log, m, bad_config)
    if bad:
        log.warnings.append(_note(f"ignored {len(bad)} MTData2 message{'s' if len(bad) > 1 else ''} that do not "
                                  f"decode (first at byte offset {bad[0][0]}: {bad[0][1]})"))
    if bad_config:
        log.warnings.append(_note(f"ignored {len(bad_config)} configuration message"
                                  f"{'s' if len(bad_config) > 1 else ''} that do not decode (first at byte offset "
                                  f"{bad_config[0][0]}: {bad_config[0][1]})"))
    return found


def _find_cut(log: MtbLog, data: bytes, res: ScanResult) -> None:
    """Whether the log ends before its end (:attr:`MtbLog.cut`); its warning goes first."""
    subtypes = {ind.subtype for _, ind in log.indications}
    end = ("present" if aw.INDICATION_RECORDING_STOPPED in subtypes else
           "missing" if aw.INDICATION_RECORDING_STARTED in subtypes else "unknown")
    if res.truncated is not None:
        t = res.truncated
        log.cut = MtbCut(log.name, len(data), t.offset, t.expected, t.available,
                         _cut_message(data, t, log.configuration), end, len(res.messages))
    elif end == "missing":
        log.cut = MtbCut(log.name, len(data), None, None, 0, "", end, len(res.messages))
    if log.cut is not None:
        log.warnings.insert(0, log.cut.warning())


def _split_streams(log: MtbLog, found: _Snapshots) -> None:
    """One :class:`DeviceStream` per MTw (by the device id inside the snapshot), in the Configuration's
    order, then in order of first appearance."""
    raw = np.frombuffer(b"".join(found.snaps), dtype=np.uint8).reshape(-1, aw.SNAPSHOT.size)
    arr = raw.reshape(-1).view(aw.SNAPSHOT_DTYPE)
    dev = arr["device_id"].astype(np.int64)
    bids_a = np.asarray(found.bids, dtype=np.int64)
    retx_a = np.asarray(found.retx, dtype=bool)
    off_a = np.asarray(found.offsets, dtype=np.int64)
    uniq, first_seen = np.unique(dev, return_index=True)
    order = [int(d) for d in uniq[np.argsort(first_seen)]]
    if log.configuration is not None:
        listed = [d for d in log.configuration.device_ids if d in order]
        order = listed + [d for d in order if d not in listed]
    for d in order:
        sel = np.flatnonzero(dev == d)
        log.streams[d] = DeviceStream(d, raw[sel], arr["frame"][sel].astype(np.int64), retx_a[sel], off_a[sel],
                                      tuple(sorted(set(bids_a[sel].tolist()))))


def parse_mtb(data: bytes, name: str = "mtb log") -> MtbLog:
    """Parse a whole ``.mtb`` log (bytes).  Raises :class:`FormatError` (with a byte offset) when the bytes
    are not Xbus at all; damaged bytes and undecodable messages become warnings, and a log that ends before
    its end (cut in a message, or without its "recording stopped") is described in :attr:`MtbLog.cut`."""
    data = bytes(data)
    if not data:
        raise FormatError("the file is empty", file=name)
    res = scan(data)
    if not res.messages:
        raise _no_complete_message(data, res.truncated, name)
    dropped_bytes, dropped_runs = _damage(data, res)
    counts: dict[int, int] = {}
    log = MtbLog(name, len(data), len(res.messages), counts, dropped_bytes=dropped_bytes,
                 dropped_runs=dropped_runs)
    if dropped_bytes:
        log.warnings.append(_note(f"skipped {dropped_bytes} damaged byte{'s' if dropped_bytes != 1 else ''} "
                                  f"that are not part of a valid Xbus message, at byte offsets "
                                  f"{_places(dropped_runs)}"))
    found = _read_messages(log, res.messages)
    _find_cut(log, data, res)
    if log.device_errors:
        o, e = log.device_errors[0]
        log.warnings.append(_note(f"the log holds {len(log.device_errors)} device error message"
                                  f"{'s' if len(log.device_errors) > 1 else ''} (first at byte offset {o}: {e})"))
    if found.snaps:
        _split_streams(log, found)
    return log


# ----------------------------------------------------------------------------------------------------
# reading a Recording
# ----------------------------------------------------------------------------------------------------

def _load(source: Any, name: str | None) -> tuple[bytes, str]:
    if isinstance(source, (list, tuple)):
        if len(source) != 1:
            raise FormatError(f"an .mtb log holds all sensors of a recording: give one file, not {len(source)}",
                              file=str(source[1]) if len(source) > 1 else None)
        source = source[0]
    return load_bytes(source, name, expected="an .mtb file", binary="an .mtb log")


def _select(log: MtbLog, thigh_id: Any, shank_id: Any) -> tuple[DeviceStream, DeviceStream]:
    name = log.name
    if not log.streams:
        if log.imu_messages:
            n_dev = len(log.configuration.devices) if log.configuration else len(log.imu_messages)
            ids = ", ".join(format_device_id(d) for d in (log.configuration.device_ids if log.configuration else ()))
            who = f" (device {ids})" if ids else ""
            if n_dev <= 1 and len(log.imu_messages) <= 1:
                raise FormatError(f"at byte offset {log.imu_first_offset}: this is a single-sensor log{who}: "
                                  f"MTData2 with acceleration and rate of turn from one device. A knee recording "
                                  f"needs two sensors, one on the thigh and one on the shank: record both MTws "
                                  f"through an Awinda station (or export both from MT Manager as text)", file=name)
            raise FormatError(f"at byte offset {log.imu_first_offset}: MTData2 acceleration/rate-of-turn logs of "
                              f"several devices{who} are not supported; only Awinda (MTw snapshot) logs are",
                              file=name)
        kinds = ", ".join(f"{mid_name(k)} ×{v}" for k, v in list(log.counts.items())[:5])
        raise FormatError(f"no MTw measurement data: the log's {log.n_messages} Xbus messages ({kinds}) hold no "
                          f"Awinda snapshot (MTData2 XDI 0xC810){_cut_note(log)}", file=name)
    streams = log.streams
    listing = ", ".join(s.label for s in streams.values())
    if len(streams) < 2:
        only = next(iter(streams.values()))
        listed = ""
        if log.configuration is not None and len(log.configuration.devices) > 1:
            ids = ", ".join(format_device_id(d) for d in log.configuration.device_ids)
            listed = f"; the Configuration lists {ids} but the others sent no data"
        raise FormatError(f"at byte offset {int(only.offsets[0])}: only one MTw ({only.label}) sent data{listed}. "
                          f"A knee recording needs two sensors, one on the thigh and one on the shank"
                          f"{_cut_note(log)}", file=name)

    def parse(v: Any, seg: str) -> int | None:
        if v is None or v == "":
            return None
        try:
            d = parse_device_id(v)
        except ValueError as exc:
            raise FormatError(f"{seg}_id: {exc}", file=name) from None
        if d not in streams:
            raise FormatError(f"no data from the {seg} MTw {format_device_id(d)} in this log; it holds data from "
                              f"{listing}", file=name)
        return d

    t, s = parse(thigh_id, "thigh"), parse(shank_id, "shank")
    if t is None and s is None:
        raise FormatError(f"say which MTw is on the thigh and which on the shank (thigh_id/shank_id; on the "
                          f"command line --thigh-id/--shank-id): the log holds data from {listing}", file=name)
    if t is not None and s is not None and t == s:
        raise FormatError(f"the thigh and the shank MTw are the same device ({format_device_id(t)})", file=name)
    if t is None or s is None:
        others = [d for d in streams if d != (t if t is not None else s)]
        if len(others) != 1:
            missing = "shank_id" if s is None else "thigh_id"
            raise FormatError(f"the log holds {len(streams)} MTws ({listing}): give {missing} as well", file=name)
        if t is None:
            t = others[0]
        else:
            s = others[0]
    return streams[t], streams[s]


@dataclass
class _Rows:
    frame: np.ndarray          # (K,) unwrapped frames of the kept snapshots
    offsets: np.ndarray        # (K,) byte offset of each kept snapshot's message
    acc: np.ndarray            # (K-1, 3) per pair
    gyr: np.ndarray
    span: np.ndarray           # (K-1,)
    merged: aw.MergedStream


def _rows(stream: DeviceStream, reference: int, rate: float) -> _Rows:
    merged = aw.merge_snapshots(stream.frame_u32, stream.retransmitted, stream.raw)
    # put every device on the same continuous frame scale (merge unwrapped each relative to its own start)
    frame = aw.unwrap_u32(merged.frame & 0xFFFFFFFF, reference)
    order = np.argsort(frame, kind="stable")
    keep = merged.index[order]
    frame = frame[order]
    snaps = stream.snapshots[keep]
    acc, gyr, span = aw.imu_from_snapshots(snaps["iq"], snaps["status"], snaps["iv"], frame, rate)
    return _Rows(frame, stream.offsets[keep], acc, gyr, span, merged)


def _fmt_t(x: float) -> str:
    return f"{x:.3f}"


def _frames(a: int, b: int) -> str:
    """'frame 300' or 'frames 50–52' (frame numbers as in the log, u32)."""
    return f"frame {a & 0xFFFFFFFF}" if a == b else f"frames {a & 0xFFFFFFFF}–{b & 0xFFFFFFFF}"


def _update_rate(log: MtbLog, rate_hz: Any, warnings: list[AnalysisWarning]) -> float:
    """The update rate in Hz: ``rate_hz`` if given (a note when the log says otherwise), else the log's;
    refused when unknown or out of range."""
    name = log.name
    rate, rate_from = log.update_rate()
    if rate_hz is not None:
        try:
            r = float(rate_hz)
        except (TypeError, ValueError):
            raise FormatError(f"rate_hz must be a number, got {rate_hz!r}", file=name) from None
        if not np.isfinite(r) or r <= 0:
            raise FormatError(f"rate_hz must be positive, got {rate_hz!r}", file=name)
        if rate is not None and abs(r - rate) > _RATE_AGREE * r:
            warnings.append(_note(f"update rate {r:g} Hz given, the log says {rate:g} Hz ({rate_from}); used "
                                  f"{r:g} Hz"))
        rate, rate_from = r, "the given rate"
    elif rate is None:
        raise FormatError("the log does not say its update rate (it has no output configuration or Configuration "
                          "message): give the rate (rate_hz / --rate)", file=name)
    else:
        cfg = log.configuration
        by_period = rate_from_period_guess(cfg.period) if cfg is not None else None
        if by_period is not None and abs(by_period - rate) > _RATE_AGREE * rate:
            warnings.append(_note(f"the Configuration's sampling period {cfg.period} means {by_period:.4g} Hz, "
                                  f"the station's output configuration {rate:g} Hz; used {rate:g} Hz"))
    if not (MIN_RATE_HZ * (1 - _TOL) <= rate <= MAX_RATE_HZ * (1 + _TOL)):
        raise FormatError(f"update rate {rate:g} Hz (from {rate_from}) is outside {MIN_RATE_HZ:.0f}–"
                          f"{MAX_RATE_HZ:.0f} Hz", file=name)
    return rate


@dataclass(frozen=True)
class _Kept:
    """The frames kept, ``start``–``end`` (unwrapped), at ``rate`` Hz, in the log ``name``."""

    start: int
    end: int
    rate: float
    name: str

    @property
    def n(self) -> int:
        return self.end - self.start + 1


def _kept_frames(log: MtbLog, rows: Mapping[str, _Rows], streams: Mapping[str, DeviceStream], rate: float,
                 warnings: list[AnalysisWarning]) -> _Kept:
    """The frames where both MTws sent data, refused when none or too short; what is cut off is reported."""
    name = log.name
    # frames where both MTws have a direct row (snapshots at f-1 and f): the kept range is from the first
    # to the last of them, so its ends never need filling
    direct = [r.frame[1:][r.span == 1] for r in rows.values()]
    both = np.intersect1d(direct[0], direct[1], assume_unique=True)
    if both.size == 0:
        ranges = "; ".join(f"{seg} frames {int(r.frame[0]) & 0xFFFFFFFF}–{int(r.frame[-1]) & 0xFFFFFFFF}"
                           for seg, r in rows.items())
        raise FormatError(f"the thigh MTw {streams['thigh'].label} and the shank MTw {streams['shank'].label} have "
                          f"no frames in common ({ranges}){_cut_note(log)}", file=name)
    start, end = int(both[0]), int(both[-1])
    n = end - start + 1
    duration = (n - 1) / rate
    if duration < MIN_DURATION_S:
        raise FormatError(f"the recording is {duration:.2f} s long (frames {start & 0xFFFFFFFF}–{end & 0xFFFFFFFF} "
                          f"where both MTws sent data, {rate:g} Hz), at least {MIN_DURATION_S:.0f} s are needed"
                          f"{_cut_note(log)}", file=name)
    trimmed = [(seg, int(r.frame[0]) + 1, int(r.frame[-1])) for seg, r in rows.items()
               if (start - int(r.frame[0]) - 1) / rate > MAX_FILL_S or (int(r.frame[-1]) - end) / rate > MAX_FILL_S]
    if trimmed:
        spans = ", ".join(f"{seg} {a & 0xFFFFFFFF}–{b & 0xFFFFFFFF}" for seg, a, b in trimmed)
        warnings.append(AnalysisWarning("input_trimmed", f"kept frames {start & 0xFFFFFFFF}–{end & 0xFFFFFFFF}, "
                                        f"where both MTws sent data ({spans})"))
    return _Kept(start, end, rate, name)


def _fill_gaps(seg: str, r: _Rows, label: str, p0: int, span: np.ndarray, kept: _Kept,
               warnings: list[AnalysisWarning]) -> None:
    """Report the frames still missing in pairs ``p0``… (filled by repeating the pair's row); refuse a gap
    longer than the limit."""
    start, rate = kept.start, kept.rate
    limit = MAX_FILL_S * rate * (1 + _TOL)
    gaps = np.flatnonzero(span > 1) + p0               # pair indices with missing frames
    missing = r.span[gaps] - 1
    if not gaps.size:
        return
    long_ = np.flatnonzero(missing > limit)
    if long_.size:
        g = int(gaps[long_[0]])
        m = int(missing[long_[0]])
        f0, f1 = int(r.frame[g]) + 1, int(r.frame[g + 1]) - 1
        raise FormatError(
            f"at byte offset {int(r.offsets[g + 1])}: {seg} MTw {label}: frames {f0 & 0xFFFFFFFF}–"
            f"{f1 & 0xFFFFFFFF} (PacketCounter {f0 & 0xFFFF}–{f1 & 0xFFFF}, t={_fmt_t((f0 - start) / rate)}–"
            f"{_fmt_t((f1 - start) / rate)} s) are missing even after merging retransmissions: "
            f"{m} samples, {m / rate * 1000:.0f} ms at {rate:g} Hz; at most {MAX_FILL_S * 1000:.0f} ms of "
            f"missing data can be interpolated", file=kept.name)
    places = [f"{_frames(int(r.frame[g]) + 1, int(r.frame[g + 1]) - 1)} "
              f"(t={_fmt_t((int(r.frame[g]) + 1 - start) / rate)} s)" for g in gaps[:3].tolist()]
    more = f" and {gaps.size - 3} more" if gaps.size > 3 else ""
    # the share filled and the longest gap, with the loud warning above the limits (issue 14.7)
    fill = SensorFill(segment=seg, file=None,     # one log: the MTw is named in `where`
                      filled=int(missing.sum()), total=int(span.sum()),
                      longest=int(missing.max()), rate_hz=float(rate),
                      where=f"MTw {label}, {', '.join(places)}{more}",
                      how="lost on the radio link even after retransmissions, filled with the mean rate "
                          "and specific force over each gap")
    warnings.append(fill.warning())


def _segment_signals(seg: str, r: _Rows, label: str, kept: _Kept,
                     warnings: list[AnalysisWarning]) -> tuple[np.ndarray, np.ndarray]:
    """One MTw's (acc, gyr) over the kept frames, gaps filled; fills and dropped duplicates reported."""
    a = int(np.searchsorted(r.frame, kept.start))      # r.frame[a] == start, pair a-1 gives row `start`
    b = int(np.searchsorted(r.frame, kept.end))
    p0, p1 = a - 1, b - 1
    span = r.span[p0:p1 + 1]
    _fill_gaps(seg, r, label, p0, span, kept, warnings)
    if r.merged.duplicates:
        conflict = (f", {r.merged.conflicts} of them with different content (the first copy was kept)"
                    if r.merged.conflicts else "")
        warnings.append(_note(f"{seg} MTw {label}: dropped {r.merged.duplicates} duplicate sample"
                              f"{'s' if r.merged.duplicates > 1 else ''}{conflict}"))
    acc = np.repeat(r.acc[p0:p1 + 1], span, axis=0)
    gyr = np.repeat(r.gyr[p0:p1 + 1], span, axis=0)
    assert acc.shape[0] == kept.n
    return acc, gyr


def _check_units(signals: Mapping[str, tuple[np.ndarray, np.ndarray]], streams: Mapping[str, DeviceStream],
                 n: int, name: str) -> None:
    """Refuse signals that are not finite or not in m/s² and rad/s."""
    problems = []
    for seg, (acc, gyr) in signals.items():
        if not (np.all(np.isfinite(acc)) and np.all(np.isfinite(gyr))):
            problems.append(f"{seg} MTw {streams[seg].label}: the signals are not finite")
            continue
        p = units_problem(acc, np.zeros_like(gyr)) or units_problem(np.tile([0.0, 0.0, 9.81], (n, 1)), gyr)
        if p:
            problems.append(f"{seg} MTw {streams[seg].label}: {p}")
    if problems:
        raise FormatError("; ".join(problems) + " — not plausible MTw data", file=name)


def _recording(signals: Mapping[str, tuple[np.ndarray, np.ndarray]], kept: _Kept,
               warnings: list[AnalysisWarning]) -> Recording:
    """The Recording, ``t = (frame − start) / rate``, checked to be plausible."""
    name = kept.name
    t = (np.arange(kept.n, dtype=float)) / kept.rate
    rec = Recording(time_s=t, thigh_acc=signals["thigh"][0], thigh_gyr=signals["thigh"][1],
                    shank_acc=signals["shank"][0], shank_gyr=signals["shank"][1], warnings=tuple(warnings),
                    source=name)
    try:
        check_plausible(rec)
    except RecordingError as exc:
        msg = str(exc)
        prefix = f"{name}: "
        raise FormatError(msg[len(prefix):] if msg.startswith(prefix) else msg, file=name) from None
    return rec


def read_mtb(source: str | os.PathLike | bytes | Sequence[str | os.PathLike], *, thigh_id: Any = None,
             shank_id: Any = None, name: str | None = None, rate_hz: float | None = None) -> Recording:
    """Read a two-MTw Awinda ``.mtb`` log into a thigh/shank :class:`~estimator.recording.Recording`.

    ``source``: a path (or a one-element list of paths), the file's bytes (``name`` then names it in
    messages) or a binary file object.  ``thigh_id`` / ``shank_id``: MTw device ids (``'00B4227B'`` or an
    int); which sensor is which is never guessed — with two MTws one id is enough.  ``rate_hz`` overrides
    the update rate read from the log.

    Raises :class:`FormatError` for anything wrong with the file (byte offsets in the message).  Filled
    gaps, skipped damaged bytes, dropped duplicates and a log cut short (its complete messages are read:
    code ``input_truncated``) are reported in ``Recording.warnings``.
    """
    data, name = _load(source, name)
    log = parse_mtb(data, name)
    thigh, shank = _select(log, thigh_id, shank_id)
    warnings = list(log.warnings)
    rate = _update_rate(log, rate_hz, warnings)
    reference = int(min(int(thigh.frame_u32[0]), int(shank.frame_u32[0])))
    rows = {"thigh": _rows(thigh, reference, rate), "shank": _rows(shank, reference, rate)}
    streams = {"thigh": thigh, "shank": shank}
    kept = _kept_frames(log, rows, streams, rate, warnings)
    signals = {seg: _segment_signals(seg, r, streams[seg].label, kept, warnings) for seg, r in rows.items()}
    _check_units(signals, streams, kept.n, name)
    return _recording(signals, kept, warnings)


# ----------------------------------------------------------------------------------------------------
# writing logs (tests, simulator)
# ----------------------------------------------------------------------------------------------------

def encode_awinda_log(sensors: Mapping[int, tuple[np.ndarray, np.ndarray]], *, rate_hz: float,
                      master_id: int = DEFAULT_MASTER_ID, first_frame: int = 0,
                      lost: Mapping[int, Sequence[int]] | None = None, retransmit: bool = True,
                      retransmit_delay: int = 20, duplicates: Mapping[int, Sequence[int]] | None = None,
                      initial_state: Mapping[int, Mapping[str, Sequence[float]]] | None = None,
                      silent_devices: Sequence[int] = (), rssi: int = -50, date: str = "20250101",
                      time: str = "12000000") -> bytes:
    """Encode an Awinda ``.mtb`` log as MT Manager writes it (§8), from each MTw's specific force and
    angular rate.

    ``sensors``: ``{device_id: (acc (N, 3) m/s², gyr (N, 3) rad/s)}`` in the sensor frame, all with the same
    N.  Each MTw sends N + 1 snapshots, frames ``first_frame … first_frame + N`` (the first is the start
    state; decoded row k is sample k − 1 of the input), so reading the log back gives the N samples.

    ``lost``: ``{device_id: snapshot indices 0..N}`` missing from the live stream; with ``retransmit`` they
    are sent ``retransmit_delay`` frames later with XDI 0xC811, else never.  ``duplicates``: indices sent
    twice live.  ``initial_state``: ``{device_id: {"q0": (4,), "v0": (3,)}}`` start of the integration
    (e.g. a velocity near the 28-bit wrap).  ``silent_devices``: ids listed in the Configuration that send
    nothing.  Devices are listed in ascending id order; MTw k of the list has bus id k.
    """
    lost = {d: set(int(i) for i in v) for d, v in (lost or {}).items()}
    duplicates = {d: set(int(i) for i in v) for d, v in (duplicates or {}).items()}
    initial_state = dict(initial_state or {})
    ids = sorted(set(int(d) for d in sensors) | set(int(d) for d in silent_devices))
    bid_of = {d: k + 1 for k, d in enumerate(ids)}
    n = None
    frames: dict[int, list[bytes]] = {}
    for d, (acc, gyr) in sensors.items():
        acc = np.asarray(acc, dtype=float)
        if n is None:
            n = acc.shape[0]
        elif acc.shape[0] != n:
            raise ValueError("all sensors need the same number of samples")
        st = initial_state.get(d, {})
        integ = aw.SnapshotIntegrator(d, rate_hz, q0=st.get("q0", (1.0, 0.0, 0.0, 0.0)),
                                      v0=st.get("v0", (0.0, 0.0, 0.0)), first_frame=first_frame)
        arr = integ.run_array(acc, gyr)
        live = aw.encode_data_messages(bid_of[d], arr, rssi=rssi)
        retx = aw.encode_data_messages(bid_of[d], arr, rssi=rssi, retransmitted=True)
        frames[d] = [live.tobytes(), retx.tobytes()]
    if n is None:
        raise ValueError("no sensors")
    cfg = Configuration(master_id, period_for_rate_guess(rate_hz),
                        tuple(DeviceConfiguration(d, 0, 0, 0, bytes((0, 0, 4, 14, 0, 0, 0, 0))) for d in ids),
                        date=date, time=time)
    out = [encode_frame(MID.CONFIGURATION, encode_configuration(cfg)),
           encode_frame(MID.MASTER_SETTINGS, aw.encode_master_settings(master_id)),
           encode_frame(MID.OUTPUT_CONFIGURATION,
                        encode_output_configuration([(md.AWINDA_SNAPSHOT, int(round(rate_hz)))])),
           encode_frame(MID.MASTER_INDICATION, aw.encode_recording_indication(True, 1000, first_frame))]
    size = 58
    pending: dict[int, list[tuple[int, int]]] = {}        # frame index at which to send -> [(device, index)]
    order = list(reversed(list(sensors)))                  # not BID order, like the real station
    per_second = max(1, int(round(rate_hz)))
    for k in range(n + 1):
        for d in order:
            live = frames[d][0]
            if k in lost.get(d, ()):
                if retransmit:
                    pending.setdefault(min(n, k + retransmit_delay), []).append((d, k))
            else:
                out.append(live[k * size:(k + 1) * size])
                if k in duplicates.get(d, ()):
                    out.append(live[k * size:(k + 1) * size])
        for d, i in pending.pop(k, []):
            out.append(frames[d][1][i * size:(i + 1) * size])
        if k % per_second == per_second - 1:
            out.append(encode_frame(MID.MASTER_INDICATION, aw.encode_link_statistics_guess({d: 0 for d in ids})))
    for key in sorted(pending):
        for d, i in pending[key]:
            out.append(frames[d][1][i * size:(i + 1) * size])
    last = first_frame + n
    out.append(encode_frame(MID.MASTER_INDICATION, aw.encode_recording_indication(False, 1000 + 10 * n, last)))
    out.append(encode_frame(MID.MASTER_INDICATION, aw.encode_flushed_indication_guess(last)))
    return b"".join(out)


def encode_mtb(thigh_acc: np.ndarray, thigh_gyr: np.ndarray, shank_acc: np.ndarray, shank_gyr: np.ndarray, *,
               rate_hz: float, thigh_id: int = DEFAULT_THIGH_ID, shank_id: int = DEFAULT_SHANK_ID,
               lost: Mapping[str, Sequence[int]] | None = None,
               duplicates: Mapping[str, Sequence[int]] | None = None,
               initial_state: Mapping[str, Mapping[str, Sequence[float]]] | None = None, **kw: Any) -> bytes:
    """:func:`encode_awinda_log` for a thigh and a shank MTw; ``lost`` / ``duplicates`` /
    ``initial_state`` are keyed by ``"thigh"`` / ``"shank"``.  Other keywords pass through."""
    ids = {"thigh": int(thigh_id), "shank": int(shank_id)}

    def by_id(m: Mapping[str, Any] | None) -> dict[int, Any]:
        return {ids[k]: v for k, v in (m or {}).items()}

    return encode_awinda_log({ids["thigh"]: (thigh_acc, thigh_gyr), ids["shank"]: (shank_acc, shank_gyr)},
                             rate_hz=rate_hz, lost=by_id(lost), duplicates=by_id(duplicates),
                             initial_state=by_id(initial_state), **kw)


def write_mtb(path: str | os.PathLike, recording: Recording, *, thigh_id: int = DEFAULT_THIGH_ID,
              shank_id: int = DEFAULT_SHANK_ID, rate_hz: float | None = None, **kw: Any) -> None:
    """Write ``recording`` as a two-MTw Awinda ``.mtb`` log (atomically: a temporary file renamed into
    place).  The rate defaults to the recording's; its time stamps are otherwise not stored (frames are
    uniform)."""
    r = recording
    data = encode_mtb(r.thigh_acc, r.thigh_gyr, r.shank_acc, r.shank_gyr, rate_hz=rate_hz or r.rate_hz,
                      thigh_id=thigh_id, shank_id=shank_id, **kw)
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    except OSError as exc:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise FormatError(f"cannot write the file ({exc.strerror or exc})", file=str(path)) from None


def encode_mti_log(acc: np.ndarray, gyr: np.ndarray, *, rate_hz: float = 100.0, device_id: int = 0x00771234,
                   fmt: md.NumberFormat = md.NumberFormat.FLOAT32) -> bytes:
    """A single-device MTi-style log: Configuration (1 device), OutputConfiguration, then MTData2 with
    PacketCounter, SampleTimeFine, Acceleration and RateOfTurn per sample (what an MTi or a wired MTw
    sends).  :func:`read_mtb` refuses it (one sensor); used in tests and by the simulator."""
    acc = np.asarray(acc, dtype=float)
    gyr = np.asarray(gyr, dtype=float)
    cfg = Configuration(device_id, period_for_rate_guess(rate_hz), (DeviceConfiguration(device_id),))
    xa, xg = md.xdi_for("Acceleration", fmt), md.xdi_for("RateOfTurn", fmt)
    oc = [(md.PACKET_COUNTER, 0xFFFF), (md.SAMPLE_TIME_FINE, 0xFFFF), (xa, int(rate_hz)), (xg, int(rate_hz))]
    out = [encode_frame(MID.CONFIGURATION, encode_configuration(cfg)),
           encode_frame(MID.OUTPUT_CONFIGURATION, encode_output_configuration(oc))]
    step = int(round(10000 / rate_hz))
    for k in range(acc.shape[0]):
        out.append(encode_frame(MID.MT_DATA2, md.encode_mtdata2(
            [(md.PACKET_COUNTER, k & 0xFFFF), (md.SAMPLE_TIME_FINE, (k * step) & 0xFFFFFFFF),
             (xa, tuple(acc[k])), (xg, tuple(gyr[k]))])))
    return b"".join(out)


__all__ = ["read_mtb", "parse_mtb", "MtbLog", "DeviceStream", "encode_awinda_log", "encode_mtb", "write_mtb",
           "encode_mti_log", "DEFAULT_MASTER_ID", "DEFAULT_THIGH_ID", "DEFAULT_SHANK_ID"]
