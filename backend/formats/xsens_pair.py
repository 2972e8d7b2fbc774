"""Shared by the Xsens readers: the per-sensor table, choosing the thigh and shank files, and pairing two
sensors sample by sample into one :class:`~estimator.recording.Recording`.

A reader (``xsens_txt``, ``xsens_dot``) turns one file into a :class:`SensorTable`: its samples on an
integer *clock* (MT Manager text: the unwrapped PacketCounter; Xsens DOT: the unwrapped SampleTimeFine in
µs), the signal columns as written (NaN = missing), and two functions: one that fills a short hole of the
signal columns, one that turns the complete columns into specific force and angular rate.

Pairing (:func:`pair_tables`):

1. Each clock is unwrapped within its file (16-bit PacketCounter, 32-bit SampleTimeFine).  The shank
   clock is then shifted by the multiple of the wrap modulus that brings its start closest to the thigh's
   (two files of one recording start within half a wrap of each other: 5.5 min at 100 Hz for the 16-bit
   counter).
2. Only the clock range both sensors cover is kept; samples are matched on the common grid
   ``index = round((clock - start) / ticks_per_sample)``.
3. A hole — samples absent from the file, or present without values — of at most 100 ms
   (:data:`~backend.formats.open_csv.MAX_FILL_S`, k missing samples = k / rate) is interpolated and
   reported in ``Recording.warnings``; a longer hole is refused, naming the file, the missing packet
   counters and the line.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from backend.formats.errors import FormatError
from backend.formats.filled import display_name, from_mask
from backend.formats.open_csv import MAX_FILL_S
from backend.formats.source import load_bytes as _load_source_bytes
from backend.formats.truncation import CutRow
from estimator.recording import MAX_RATE_HZ, MIN_DURATION_S, MIN_RATE_HZ, Recording, check_plausible, units_problem
from estimator.warning_codes import AnalysisWarning

_TOL = 1e-6                 # relative tolerance on the 100 ms limit
RATE_TOL = 1e-3             # two sensors' rates must agree to 0.1 %


def linear_fill(known: np.ndarray, values: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Per-column linear interpolation of ``values`` (K, C) known at grid positions ``known`` (K,) onto
    ``grid`` (M,); a column's NaN entries are skipped; outside the known range the nearest value is held."""
    out = np.empty((grid.size, values.shape[1]))
    for j in range(values.shape[1]):
        ok = np.isfinite(values[:, j])
        out[:, j] = np.interp(grid, known[ok], values[ok, j])
    return out


def split_acc_gyr(values: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Columns 0–2 are the specific force (m/s²), 3–5 the angular rate (rad/s), already in the sensor frame."""
    return values[:, 0:3], values[:, 3:6]


@dataclass
class SensorTable:
    """One sensor's samples as read from one file.

    Attributes
    ----------
    name : the file, for messages.
    device_id : the sensor's id (MTw: 8 hex digits; DOT: the DeviceTag), or None if the file has none.
    kind : "MT Manager text export" or "Xsens DOT CSV", for messages.
    clock : (N,) int64, strictly increasing, unwrapped sample clock.
    clock_wrap : modulus at which the clock as written wraps (2**16, 2**32), 0 if it does not.
    ticks_per_sample : clock ticks from one sample to the next (PacketCounter: 1; DOT: µs per sample).
    counter : (N,) int64 unwrapped packet counter (for messages; the same as ``clock`` for MT Manager).
    counter_wrap : modulus of the counter as written in the file (messages print counters as in the file).
    rate_hz : sampling rate, Hz;  rate_source : where it came from (for messages).
    values : (N, C) signal columns as written, NaN = missing.  column_groups : for each column, the
        index of the group it belongs to (a quaternion is one group: missing if any component is).
    lines : (N,) physical line of each sample in the file.
    fill : fills holes: ``fill(known_idx, known_values, grid_idx) -> (M, C)``.
    to_imu : ``to_imu(values (M, C), rate_hz) -> (acc (M,3) m/s², gyr (M,3) rad/s)`` in the sensor frame.
    header : the file's header fields.  warnings : notes from reading the file alone (``AnalysisWarning``s
        with ``input_*`` codes).  cut : the last row, when the file is cut off in its middle (left out;
        :mod:`backend.formats.truncation`).
    """

    name: str
    device_id: str | None
    kind: str
    clock: np.ndarray
    clock_wrap: int
    ticks_per_sample: float
    counter: np.ndarray
    counter_wrap: int
    rate_hz: float
    rate_source: str
    values: np.ndarray
    lines: np.ndarray
    fill: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray] = linear_fill
    to_imu: Callable[[np.ndarray, float], tuple[np.ndarray, np.ndarray]] = split_acc_gyr
    column_groups: tuple[int, ...] | None = None
    header: dict[str, str] = field(default_factory=dict)
    ids: tuple[str, ...] = ()            # every name the sensor answers to for --thigh-id/--shank-id
    signals: tuple[str, ...] = ("Acc", "Gyr")   # what the file holds (MT Manager: "Acc", "Gyr")
    warnings: list[AnalysisWarning] = field(default_factory=list)
    cut: CutRow | None = None

    @property
    def n(self) -> int:
        return int(self.clock.size)

    def counter_text(self, c: int) -> str:
        return str(int(c) % self.counter_wrap if self.counter_wrap else int(c))


# ----------------------------------------------------------------------------------------------------
# file reading helpers shared by the text readers
# ----------------------------------------------------------------------------------------------------

def load_bytes(source: Any, name: str | None) -> tuple[bytes, str]:
    """The bytes of a path, bytes object or file object, and the name to use in messages."""
    return _load_source_bytes(source, name, expected="a file")


def decode_text(data: bytes, name: str, what: str) -> str:
    """Text of an export: UTF-8 (BOM allowed) or UTF-16 with a BOM; CRLF/CR become LF; binary is refused.

    A character cut in half by the end of the file (a file cut short) becomes U+FFFD, as undecodable UTF-8
    does, so the last line is seen as cut."""
    if data[:2] in (b"\xff\xfe", b"\xfe\xff"):
        try:
            text = data.decode("utf-16")
        except UnicodeDecodeError as exc:
            if exc.end < len(data) or exc.reason not in ("truncated data", "unexpected end of data"):
                raise FormatError(f"the file starts like UTF-16 text but does not decode; expected {what}",
                                  file=name) from None
            text = data[:exc.start].decode("utf-16") + "\ufffd"
    else:
        head = data[:4096]
        if head[:2] == b"\xfa\xff":
            raise FormatError(f"this is binary Xbus data (an .mtb log?), not {what}; use --format mtb",
                              file=name)
        if b"\x00" in head:
            raise FormatError(f"this is a binary file, expected {what}", file=name)
        if data[:3] == b"\xef\xbb\xbf":
            data = data[3:]
        text = data.decode("utf-8", errors="replace")
    if "\x00" in text:
        raise FormatError(f"this is a binary file, expected {what}", file=name)
    if "\r" in text:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    return text


def short(text: str, limit: int = 30) -> str:
    return text if len(text) <= limit else text[: limit - 1] + "…"


def unwrap_clock(raw: np.ndarray, wrap: int, lines: np.ndarray, name: str, what: str) -> np.ndarray:
    """Unwrap a counter that wraps at ``wrap`` (0: does not wrap); it must increase from row to row.

    A step is taken modulo ``wrap``; a step of 0 is a repeated sample and a step of more than half the
    modulus is read as going backwards (refused: a 16-bit counter cannot tell a 5-minute hole from that).
    """
    raw = np.asarray(raw, dtype=np.int64)
    if raw.size < 2:
        return raw.copy()
    d = np.diff(raw)
    if wrap:
        d = d % wrap
        bad = np.flatnonzero((d == 0) | (d > wrap // 2))
    else:
        bad = np.flatnonzero(d <= 0)
    if bad.size:
        r = int(bad[0]) + 1
        if raw[r] == raw[r - 1]:
            raise FormatError(f"{what} {raw[r]} repeats (also on line {lines[r - 1]}); every sample must "
                              f"have its own {what}", file=name, line=int(lines[r]), column=what)
        raise FormatError(f"{what} goes backwards: {raw[r]} follows {raw[r - 1]} on line {lines[r - 1]}",
                          file=name, line=int(lines[r]), column=what)
    return np.concatenate(([raw[0]], raw[0] + np.cumsum(d)))


def check_rate(rate: float, name: str, source: str) -> float:
    if not np.isfinite(rate) or not (MIN_RATE_HZ <= rate <= MAX_RATE_HZ * (1 + 1e-9)):
        raise FormatError(f"sampling rate {rate:.4g} Hz ({source}) is outside "
                          f"{MIN_RATE_HZ:.0f}–{MAX_RATE_HZ:.0f} Hz", file=name)
    return float(rate)


# ----------------------------------------------------------------------------------------------------
# choosing the thigh and the shank file
# ----------------------------------------------------------------------------------------------------

THIGH_NAMES = ("thigh", "femur", "upperleg", "upper_leg", "upper leg")
SHANK_NAMES = ("shank", "tibia", "lowerleg", "lower_leg", "lower leg", "shin")


def pair_by_segment_name(tables: list[SensorTable]) -> tuple[SensorTable, SensorTable] | None:
    """(thigh, shank) when there are two sensors and their device ids name the segments (a DOT DeviceTag
    set to "Femur"/"Tibia", "RThigh"/"RShank"): one says thigh and not shank, the other the reverse.
    Anything less clear is left to the user."""
    if len(tables) != 2:
        return None

    def says(table: SensorTable, names: tuple[str, ...]) -> bool:
        return any(word in (table.device_id or "").lower() for word in names)

    thighs = [t for t in tables if says(t, THIGH_NAMES) and not says(t, SHANK_NAMES)]
    shanks = [t for t in tables if says(t, SHANK_NAMES) and not says(t, THIGH_NAMES)]
    if len(thighs) == 1 and len(shanks) == 1 and thighs[0] is not shanks[0]:
        return thighs[0], shanks[0]
    return None


def choose_pair(files: Sequence[Any], read: Callable[[Any], SensorTable], *, thigh_id: str | None = None,
                shank_id: str | None = None, thigh: Any = None, shank: Any = None,
                kind: str = "Xsens") -> tuple[SensorTable, SensorTable]:
    """Read the files and pick the thigh and the shank sensor.

    Either ``thigh`` and ``shank`` name the two files, or ``thigh_id``/``shank_id`` pick them among
    ``files`` by device id (with two files, one id is enough: the other file is the other segment).  Two
    sensors whose device ids name their segments ("Femur"/"Tibia", "LThigh"/"LShank") need neither.
    Which file is which is never guessed from the order: swapping them would swap the knee angles.
    """
    files = list(files or [])
    if (thigh is None) != (shank is None):
        raise FormatError("give both --thigh FILE and --shank FILE (or pick the sensors with --thigh-id/"
                          "--shank-id)")
    if thigh is not None:
        if thigh_id or shank_id:
            raise FormatError("give either --thigh/--shank files or --thigh-id/--shank-id, not both")
        extra = [f for f in files if os.fspath(f) not in (os.fspath(thigh), os.fspath(shank))]
        if extra:
            raise FormatError(f"with --thigh and --shank, no other input files are used; remove "
                              f"{', '.join(map(str, extra[:3]))}", file=str(extra[0]))
        t, s = read(thigh), read(shank)
        check_distinct(t, s)
        return t, s
    if not files:
        raise FormatError("no input files")
    if len(files) == 1:
        raise FormatError(f"an {kind} export holds one sensor per file: give the thigh and the shank file",
                          file=str(files[0]))
    tables = [read(f) for f in files]
    if not thigh_id and not shank_id:
        named = pair_by_segment_name(tables)
        if named is not None:
            check_distinct(*named)
            return named
        listing = "; ".join(f"{t.name} (device {t.device_id or 'unknown'})" for t in tables[:4])
        raise FormatError(f"say which sensor is on the thigh and which on the shank: --thigh-id ID "
                          f"--shank-id ID, or --thigh FILE --shank FILE (files: {listing})")

    def pick(dev: str, seg: str) -> SensorTable:
        key = dev.strip().lower()
        hits = [t for t in tables if key in t.ids]
        if not hits:
            listing = ", ".join(f"{t.name} ({t.device_id or 'no device id'})" for t in tables[:6])
            raise FormatError(f"no file for the {seg} sensor {dev!r} among {listing}")
        if len(hits) > 1:
            raise FormatError(f"{len(hits)} files are from the {seg} sensor {dev!r}: "
                              f"{', '.join(h.name for h in hits[:4])}; give one file per sensor",
                              file=hits[1].name)
        return hits[0]

    t = pick(thigh_id, "thigh") if thigh_id else None
    s = pick(shank_id, "shank") if shank_id else None
    if t is None or s is None:
        known = t or s
        others = [x for x in tables if x is not known]
        if len(others) != 1:
            missing = "--thigh-id" if t is None else "--shank-id"
            raise FormatError(f"{len(tables)} files: give {missing} as well")
        if t is None:
            t = others[0]
        else:
            s = others[0]
    check_distinct(t, s)
    return t, s


def check_distinct(t: SensorTable, s: SensorTable) -> None:
    if os.path.abspath(t.name) == os.path.abspath(s.name) and not t.name.startswith("uploaded"):
        raise FormatError("the thigh and the shank file are the same file", file=s.name)
    if t.device_id and s.device_id and t.device_id.lower() == s.device_id.lower():
        raise FormatError(f"both files are from the same sensor (device {t.device_id}): {t.name} and "
                          f"{s.name}; give one file from the thigh sensor and one from the shank sensor",
                          file=s.name)


# ----------------------------------------------------------------------------------------------------
# pairing
# ----------------------------------------------------------------------------------------------------

def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def _ranges_text(items: list[str], limit: int = 3) -> str:
    return ", ".join(items[:limit]) + (f" and {len(items) - limit} more" if len(items) > limit else "")


def _fill_table(tab: SensorTable, seg: str, pos: np.ndarray, rows: slice, m: int,
                warnings: list[AnalysisWarning]) -> tuple[np.ndarray, np.ndarray]:
    """The table's rows ``rows`` sit at grid positions ``pos`` of a grid of ``m`` samples: fill the holes
    (≤ 100 ms) and return ``(acc, gyr)`` (m, 3) on the grid."""
    vals = tab.values[rows]
    lines = tab.lines[rows]
    counter = tab.counter[rows]
    dt = 1.0 / tab.rate_hz
    groups = tab.column_groups or tuple(range(vals.shape[1]))
    # a sample is missing when its row is absent or any of its values is
    grid_vals = np.full((m, vals.shape[1]), np.nan)
    grid_vals[pos] = vals
    # a group (a quaternion) with one missing component is missing as a whole
    for g in set(groups):
        cols = [j for j, gg in enumerate(groups) if gg == g]
        if len(cols) > 1:
            bad = np.isnan(grid_vals[:, cols]).any(axis=1)
            grid_vals[np.ix_(bad, cols)] = np.nan
    missing = np.isnan(grid_vals).any(axis=1)
    present_row = np.zeros(m, bool)
    present_row[pos] = True
    if missing.all():
        raise FormatError(f"no complete sample in the part both sensors recorded (lines "
                          f"{lines[0]}–{lines[-1]})", file=tab.name)
    starts, stops = _runs(missing)
    # grid position -> row index (for line numbers and counters)
    row_at = np.full(m, -1, np.int64)
    row_at[pos] = np.arange(pos.size)
    notes: list[str] = []
    n_missing = 0
    for a, b in zip(starts.tolist(), stops.tolist(), strict=True):
        k = b - a
        before = int(row_at[a - 1]) if a > 0 else -1     # the rows around the hole are present
        after = int(row_at[b]) if b < m else -1
        # packet counters of the hole, as written in the file (rows that are there count with their own)
        if before >= 0:
            c0 = int(counter[before]) + 1
        else:
            c0 = int(counter[after]) - k
        c1 = c0 + k - 1
        crange = tab.counter_text(c0) if k == 1 else f"{tab.counter_text(c0)}–{tab.counter_text(c1)}"
        absent = int((~present_row[a:b]).sum())
        if absent == k:
            what = f"packet{'s' if k > 1 else ''} {crange} {'are' if k > 1 else 'is'} missing"
        elif absent == 0:
            la, lb = int(lines[row_at[a]]), int(lines[row_at[b - 1]])
            what = (f"packet{'s' if k > 1 else ''} {crange} (line{'s' if k > 1 else ''} "
                    f"{la}{'–' + str(lb) if k > 1 else ''}) {'have' if k > 1 else 'has'} no values")
        else:
            what = f"packets {crange} are missing or have no values"
        line = int(lines[after]) if after >= 0 else int(lines[before])
        ms = k * dt * 1000
        if k * dt > MAX_FILL_S * (1 + _TOL):
            edge = " at the start of the common part" if a == 0 else " at the end of the common part" \
                if b == m else ""
            where = (f"between line {lines[before]} and line {lines[after]}" if before >= 0 and after >= 0
                     else f"next to line {line}")
            raise FormatError(f"{seg} sensor: {what}{edge}: {k} samples, {ms:.0f} ms at {tab.rate_hz:.4g} Hz "
                              f"({where}); at most {MAX_FILL_S * 1000:.0f} ms of missing data can be "
                              f"interpolated", file=tab.name, line=line, column="PacketCounter")
        n_missing += k
        notes.append(crange)
    if starts.size:
        known = np.flatnonzero(~missing)
        filled = tab.fill(known, grid_vals[known], np.arange(m, dtype=float))
        # keep every value that was there (a row with one missing column keeps its other columns)
        keep = np.isfinite(grid_vals)
        filled[keep] = grid_vals[keep]
        fill = from_mask(seg, tab.name, missing, tab.rate_hz,
                         where=f"packet{'s' if n_missing > 1 else ''} {_ranges_text(notes)}")
        warnings.append(fill.warning())
    else:
        filled = grid_vals
    return tab.to_imu(filled, tab.rate_hz)


def _check_pairable(tabs: dict[str, SensorTable]) -> None:
    """Each table has 2 samples or more, and the two have the same rate, clock and kind."""
    for seg, t in tabs.items():
        if t.n < 2:
            where = {"file": t.name, "line": t.cut.line} if t.cut else {"file": t.name}
            raise FormatError(f"{seg} sensor: only {t.n} sample{'s' if t.n != 1 else ''}"
                              + (f"; {t.cut.note()}" if t.cut else ""), **where)
    thigh, shank = tabs["thigh"], tabs["shank"]
    if abs(thigh.rate_hz - shank.rate_hz) > RATE_TOL * thigh.rate_hz:
        raise FormatError(f"the sensors have different rates: thigh {thigh.rate_hz:.6g} Hz "
                          f"({thigh.rate_source}, {thigh.name}), shank {shank.rate_hz:.6g} Hz "
                          f"({shank.rate_source}, {shank.name})", file=shank.name)
    if thigh.clock_wrap != shank.clock_wrap or thigh.kind != shank.kind:
        raise FormatError(f"cannot pair a {thigh.kind} with a {shank.kind}", file=shank.name)


def pair_tables(thigh: SensorTable, shank: SensorTable) -> Recording:
    """Align the thigh and shank tables on their common clock range and build the Recording."""
    check_distinct(thigh, shank)
    tabs = {"thigh": thigh, "shank": shank}
    cut = [t for t in tabs.values() if t.cut is not None]
    # what is left of a file cut short is refused where it is cut, saying so
    cut_note = "".join(f"; {t.cut.named_note()}" for t in cut)
    cut_at = {"file": cut[0].name, "line": cut[0].cut.line} if cut else {"file": shank.name}
    _check_pairable(tabs)
    ticks = 0.5 * (thigh.ticks_per_sample + shank.ticks_per_sample)
    rate = 0.5 * (thigh.rate_hz + shank.rate_hz)
    # bring the shank clock next to the thigh clock (a multiple of the wrap modulus)
    shift = 0
    if thigh.clock_wrap:
        w = thigh.clock_wrap
        shift = int(np.round((thigh.clock[0] - shank.clock[0]) / w)) * w
    s_clock = shank.clock + shift
    lo = max(int(thigh.clock[0]), int(s_clock[0]))
    hi = min(int(thigh.clock[-1]), int(s_clock[-1]))

    def span(t: SensorTable, c: np.ndarray) -> str:
        first, last = t.counter_text(t.counter[0]), t.counter_text(t.counter[-1])
        return f"{t.name}: packets {first}–{last}, {(c[-1] - c[0]) / ticks / t.rate_hz:.1f} s"

    if hi < lo:
        raise FormatError(f"the thigh and shank files do not overlap in time ({span(thigh, thigh.clock)}; "
                          f"{span(shank, s_clock)}); give two files of the same recording{cut_note}", **cut_at)
    m = int(np.round((hi - lo) / ticks)) + 1
    duration = (m - 1) / rate
    if duration < MIN_DURATION_S:
        raise FormatError(f"the thigh and shank files overlap for only {duration:.2f} s "
                          f"({span(thigh, thigh.clock)}; {span(shank, s_clock)}); at least "
                          f"{MIN_DURATION_S:.0f} s are needed{cut_note}", **cut_at)
    warnings: list[AnalysisWarning] = list(thigh.warnings) + list(shank.warnings)
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    dropped: list[str] = []
    for seg, t, c in (("thigh", thigh, thigh.clock), ("shank", shank, s_clock)):
        i0 = int(np.searchsorted(c, lo, side="left"))
        i1 = int(np.searchsorted(c, hi, side="right"))
        pos = np.round((c[i0:i1] - lo) / ticks).astype(np.int64)
        dup = np.flatnonzero(np.diff(pos) <= 0)
        if dup.size:
            r = i0 + int(dup[0]) + 1
            raise FormatError(f"{seg} sensor: two samples fall on the same sample time (lines "
                              f"{t.lines[r - 1]} and {t.lines[r]}); the sample clock is irregular",
                              file=t.name, line=int(t.lines[r]))
        # said only for a sensor that lost samples, in the clinic's words (issue 14.12)
        ends = [f"{which} sample" if k == 1 else f"{which} {k} samples"
                for k, which in ((i0, "first"), (t.n - i1, "last")) if k]
        lost_s = (i0 + t.n - i1) / t.rate_hz
        if ends and lost_s > MAX_FILL_S:      # a sample or two at the ends is not worth a clinician's attention
            dropped.append(f"the {seg} sensor's {' and '.join(ends)} ({lost_s:.1f} s)")
        out[seg] = _fill_table(t, seg, pos, slice(i0, i1), m, warnings)
        acc, gyr = out[seg]
        p = units_problem(acc, gyr)
        if p:
            raise FormatError(f"{seg} sensor: {p}", file=t.name)
    if dropped:
        warnings.append(AnalysisWarning("input_trimmed", f"Only the {duration:.1f} s both sensors recorded are "
                                        f"analysed; left out: " + "; ".join(dropped) + "."))
    # identical data in both files: the same sensor exported twice under two names
    a_t, a_s = out["thigh"][0], out["shank"][0]
    if np.array_equal(a_t, a_s) and np.array_equal(out["thigh"][1], out["shank"][1]):
        raise FormatError(f"the thigh and shank files hold identical data ({thigh.name}, {shank.name}): the "
                          f"same sensor twice?", file=shank.name)
    time_s = np.arange(m) / rate
    rec = Recording(time_s=time_s, thigh_acc=out["thigh"][0], thigh_gyr=out["thigh"][1],
                    shank_acc=out["shank"][0], shank_gyr=out["shank"][1], warnings=tuple(warnings),
                    source=f"{display_name(thigh.name)} + {display_name(shank.name)}")
    check_plausible(rec)
    return rec


__all__ = ["SensorTable", "choose_pair", "pair_tables", "linear_fill", "split_acc_gyr", "load_bytes",
           "decode_text", "unwrap_clock"]
