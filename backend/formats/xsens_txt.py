"""Xsens MT Manager text exports (``.txt``, one file per sensor), and pairing a thigh and a shank file.

What is read (reference: docs/formats.md "Xsens formats"; the verified notes on the format are in the
Xsens protocol/format reference §9):

* ``//`` header lines (MT Manager 4.x: ``// Update Rate: 100.0Hz`` …; 2019.2–2022.2: a ``// General
  information:`` block with ``//  DeviceId: 00B42D4B``, and no update rate), then one column-header line,
  then one row per sample.  The header block may be absent if the column header has ``PacketCounter``.
* Delimiter: tab, comma, semicolon or a single space, detected from the column-header line (the candidate
  that occurs most often; a space only if none of the others occurs).  Rows are split on exactly one
  delimiter character: with the space delimiter, empty fields are runs of spaces.
* Columns, by name, in any order: ``PacketCounter`` (required; base-10, zero-padded in 4.x: ``03583``),
  ``SampleTimeFine`` (optional, 10 kHz ticks; empty, ``NaN`` or ``0`` on MTw), ``Acc_X/Y/Z`` in m/s²
  (specific force, sensor frame) and ``Gyr_X/Y/Z`` in rad/s (sensor frame) — both required.  Every other
  column (time, UTC, Mag, Quat, Mat, Euler, …) is ignored.
* Missing values: empty, ``NaN`` (any case) in Acc/Gyr cells.
* Line ends LF, CRLF or CR; UTF-8 (a BOM is skipped) or UTF-16 with a BOM.
* Device id: the ``DeviceId`` header field (2019+), else the last ``_``-separated token of the file name
  when it is 8 hex digits (``MT_012005D6_031-000_00B421AF.txt`` → ``00B421AF``).
* Rate: ``// Update Rate`` if present; else from SampleTimeFine steps (10 kHz ticks) when they are
  non-zero; else the rate the user gives (``rate_hz``, ``--rate``); else an error.
* A file cut short (a last row cut off by the end of the file): the complete rows are read, the cut one is
  left out and described in ``SensorTable.cut`` and a warning ``input_truncated``
  (:mod:`backend.formats.truncation`, which also says what is malformed rather than cut).
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from backend.formats.errors import FormatError
from backend.formats.truncation import CutRow, Kinds, cut_row, tail_start
from backend.formats.xsens_pair import (
    SensorTable,
    check_rate,
    choose_pair,
    decode_text,
    load_bytes,
    pair_tables,
    short,
    unwrap_clock,
)
from estimator.recording import Recording

KIND = "MT Manager text export"
WHAT = "an Xsens MT Manager text export"
ACC = ("Acc_X", "Acc_Y", "Acc_Z")
GYR = ("Gyr_X", "Gyr_Y", "Gyr_Z")
MAG = ("Mag_X", "Mag_Y", "Mag_Z")
STF_HZ = 10_000.0              # SampleTimeFine ticks per second (MTi/MTw)
COUNTER_WRAP = 1 << 16         # PacketCounter is a u16
STF_WRAP = 1 << 32
_MISSING = frozenset({"", "nan", "-nan", "+nan"})
_DEVICE_ID_RE = re.compile(r"^[0-9A-Fa-f]{8}$")
_RATE_RE = re.compile(r"[-+]?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?")


def device_id_from_name(name: str) -> str | None:
    """The MTw id in an MT Manager export name: the last ``_`` token of the stem if it is 8 hex digits."""
    stem = Path(str(name)).name
    if stem.lower().endswith(".txt"):
        stem = stem[:-4]
    token = stem.rsplit("_", 1)[-1]
    return token.upper() if _DEVICE_ID_RE.match(token) else None


def _parse_header_block(lines: list[str], name: str) -> tuple[dict[str, str], int]:
    """The ``//`` key: value map and the index of the column-header line."""
    header: dict[str, str] = {}
    i = 0
    n = len(lines)
    while i < n and (not lines[i].strip() or lines[i].lstrip().startswith("//")):
        s = lines[i].strip()
        if s.startswith("//"):
            body = s[2:]
            if ":" in body:
                k, v = body.split(":", 1)
                header.setdefault(k.strip(), v.strip())
        i += 1
    return header, i


def _delimiter(line: str) -> str:
    counts = {d: line.count(d) for d in ("\t", ",", ";")}
    best = max(counts, key=counts.get)
    if counts[best]:
        return best
    return " "


def _groups(names: Sequence[str]) -> str:
    """A short list of what the columns hold: 'PacketCounter, SampleTimeFine, Mag_X..Z, Mat[1][1]..'."""
    out: list[str] = []
    seen: set[str] = set()
    for nm in names:
        if not nm:
            continue
        if re.match(r"^[A-Za-z]+_[XYZ]$", nm):
            key = nm[:-1] + "X..Z"
        elif nm.startswith("Mat["):
            key = "Mat[..]"
        elif re.match(r"^Quat_q[0-3]$", nm):
            key = "Quat_q0..q3"
        elif nm.startswith("UTC_"):
            key = "UTC_*"
        else:
            key = nm
        if key not in seen:
            seen.add(key)
            out.append(key)
    return ", ".join(short(x, 24) for x in out[:10]) + (" …" if len(out) > 10 else "")


def _check_columns(names: list[str], name: str, line_no: int, has_block: bool,
                   need: Sequence[str]) -> dict[str, int]:
    where: dict[str, list[int]] = {}
    for i, nm in enumerate(names):
        where.setdefault(nm, []).append(i)
    if "PacketCounter" not in where:
        if not has_block:
            raise FormatError(f"not {WHAT}: expected '//' header lines and a column header with "
                              f"PacketCounter, Acc_X, …, Gyr_Z; found {_groups(names) or 'nothing'}",
                              file=name, line=line_no)
        raise FormatError(f"no PacketCounter column (found {_groups(names)}); export the packet counter "
                          f"from MT Manager: it is what aligns the thigh and the shank sensor",
                          file=name, line=line_no)
    has_acc = [c for c in ACC if c in where]
    has_gyr = [c for c in GYR if c in where]
    if not has_acc and not has_gyr:
        if any(c in where for c in MAG):
            raise FormatError(f"the file holds magnetometer data (Mag_X..Z) but no accelerometer (Acc_X..Z) "
                              f"or gyroscope (Gyr_X..Z) columns (found {_groups(names)}); export "
                              f"'Acceleration' and 'Rate of turn' in MT Manager", file=name, line=line_no)
        hint = ""
        if any(n.startswith("FreeAcc_") for n in names):
            hint = " (FreeAcc_* has gravity removed and cannot be used)"
        raise FormatError(f"no accelerometer (Acc_X..Z) or gyroscope (Gyr_X..Z) columns; found "
                          f"{_groups(names)}{hint}; export 'Acceleration' and 'Rate of turn' in MT Manager",
                          file=name, line=line_no)
    wanted = (ACC if "Acc" in need else ()) + (GYR if "Gyr" in need else ())
    missing = [c for c in wanted if c not in where]
    partial = [c for c in ACC + GYR if c not in where and (c[:-1] + "X" in where or c[:-1] + "Y" in where
                                                          or c[:-1] + "Z" in where)]
    missing += [c for c in partial if c not in missing]
    if missing:
        what = ("gyroscope" if all(c in missing for c in GYR) else
                "accelerometer" if all(c in missing for c in ACC) else "")
        lead = f"no {what} columns" if what else "missing column" + ("s" if len(missing) > 1 else "")
        raise FormatError(f"{lead}: {', '.join(missing)} (found {_groups(names)}); genulab needs Acc_X..Z "
                          f"(m/s²) and Gyr_X..Z (rad/s)", file=name, line=line_no)
    for c in ("PacketCounter", "SampleTimeFine") + ACC + GYR:
        if c in where and len(where[c]) > 1:
            raise FormatError(f"appears more than once (fields {' and '.join(str(i + 1) for i in where[c])})",
                              file=name, line=line_no, column=c)
    return {c: where[c][0] for c in where}


def _floats(cells: list[str], lines: list[int], name: str, col: str) -> np.ndarray:
    """Cells → float array, missing tokens → NaN; a non-number or infinity names its line."""
    try:
        arr = np.array(cells, dtype=float)
        fast = True
    except ValueError:
        fast = False
    if fast:
        bad = np.flatnonzero(np.isinf(arr))
        if bad.size:
            raise FormatError("infinite value", file=name, line=lines[bad[0]], column=col)
        return arr
    out = np.empty(len(cells))
    for r, c in enumerate(cells):
        tok = c.strip()
        if tok.lower() in _MISSING:
            out[r] = math.nan
            continue
        try:
            if "_" in tok or not tok.isascii():
                raise ValueError
            v = float(tok)
        except ValueError:
            raise FormatError(f"not a number: {short(tok, 24)!r}", file=name, line=lines[r], column=col) from None
        if math.isinf(v):
            raise FormatError("infinite value", file=name, line=lines[r], column=col)
        out[r] = v
    return out


def _counters(cells: list[str], lines: list[int], name: str) -> np.ndarray:
    out = np.empty(len(cells), np.int64)
    for r, c in enumerate(cells):
        tok = c.strip()
        if not tok.isdigit() or not tok.isascii() or len(tok) > 12:
            if not tok or tok.lower() in _MISSING:
                raise FormatError("packet counter has no value (every row needs one)", file=name,
                                  line=lines[r], column="PacketCounter")
            raise FormatError(f"packet counter is not a whole number: {short(tok, 24)!r}", file=name,
                              line=lines[r], column="PacketCounter")
        out[r] = int(tok)
    return out


def _column_header(lines: list[str], h: int, name: str, need: Sequence[str]) -> tuple[str, int, dict[str, int]]:
    """The column header line ``lines[h]``: (delimiter, number of fields, column → field index)."""
    has_block = h > 0 and any(ln.lstrip().startswith("//") for ln in lines[:h])
    if h >= len(lines):
        raise FormatError("the file ends inside the '//' header: there is no column header line "
                          "(truncated?)", file=name, line=_last_line(lines))
    header_line = lines[h]
    header_no = h + 1
    delim = _delimiter(header_line)
    names = [f.strip() for f in header_line.split(delim)]
    while names and not names[-1]:
        names.pop()
    try:
        idx = _check_columns(names, name, header_no, has_block, need)
    except FormatError as exc:
        if h == len(lines) - 1 and header_line.strip():      # no line end after it: cut in the column header
            raise FormatError(f"{exc.reason}; the file ends in the middle of this line, the column header: it is "
                              f"cut short", file=name, line=header_no, column=exc.column) from None
        raise
    return delim, len(names), idx


def _split_rows(body: list[str], h: int, delim: str, nf: int, last: int, name: str) -> list[list[str]]:
    """The data rows after the column header ``lines[h]``, each split up to field ``last`` (the rest of a
    row is checked by counting delimiters); a malformed row is refused."""
    header_no = h + 1
    counts = [ln.count(delim) for ln in body]
    rows: list[list[str]] = []
    for r, (ln, k) in enumerate(zip(body, counts, strict=True)):
        if k != nf - 1 or not ln.strip() or ln.lstrip().startswith("//"):
            _bad_row(ln, k + 1, nf, h + 2 + r, delim, header_no, name)
        rows.append(ln.split(delim, last + 1))
    return rows


def _file_rate(header: dict[str, str], idx: dict[str, int], cols: dict[int, list[str]], row_lines: list[int],
               counter: np.ndarray, name: str) -> tuple[float | None, str]:
    """The rate the file states (Hz, where from): the 'Update Rate' header, else SampleTimeFine steps."""
    file_rate, source_txt = None, ""
    ur = header.get("Update Rate")
    if ur is not None:
        m = _RATE_RE.search(ur)
        if m and float(m.group(0)) > 0:      # 'Update Rate: Unknown' counts as no rate
            file_rate, source_txt = float(m.group(0)), f"'Update Rate: {ur}' in the header"
    if file_rate is None and "SampleTimeFine" in idx:
        stf = _floats(cols[idx["SampleTimeFine"]], row_lines, name, "SampleTimeFine")
        ok = np.isfinite(stf) & (stf > 0)
        if ok.sum() >= 2:
            s = stf[ok].astype(np.int64)
            dstf = np.diff(s) % STF_WRAP
            dpc = np.diff(counter[ok])
            good = (dpc > 0) & (dstf > 0)
            if good.any():
                ticks = float(np.median(dstf[good] / dpc[good]))
                file_rate, source_txt = STF_HZ / ticks, "SampleTimeFine steps"
    return file_rate, source_txt


def _choose_rate(file_rate: float | None, source_txt: str, rate_hz: float | None, header: dict[str, str],
                 name: str) -> tuple[float, str]:
    """(rate, where from): the file's, else the user's; refused when they disagree or neither is there."""
    if file_rate is not None:
        if rate_hz is not None and abs(float(rate_hz) - file_rate) > 1e-3 * file_rate:
            raise FormatError(f"the file's rate is {file_rate:.6g} Hz ({source_txt}), but {float(rate_hz):.6g} "
                              f"Hz was given (--rate); leave --rate out", file=name)
        return check_rate(file_rate, name, source_txt), source_txt
    if rate_hz is not None:
        return check_rate(float(rate_hz), name, "given with --rate"), "given with --rate"
    ur = header.get("Update Rate")
    version = header.get("MT Manager version")
    why = (f"MT Manager {version} does not write it" if version else
           f"'Update Rate: {short(ur)}'" if ur is not None else "no 'Update Rate' header line")
    raise FormatError(f"the file does not state its sampling rate ({why}, and SampleTimeFine is empty); "
                      f"give it with --rate HZ (the rate set in MT Manager, e.g. 100)", file=name)


def _device_ids(header: dict[str, str], name: str) -> tuple[str | None, tuple[str, ...]]:
    """(device id, every id the file goes by, lower case): the DeviceId header field, else the file name's."""
    dev_header = header.get("DeviceId", "").strip() or None
    dev_name = device_id_from_name(name)
    device_id = (dev_header.upper() if dev_header else None) or dev_name
    ids = tuple(sorted({x.lower() for x in (dev_header, dev_name) if x}))
    return device_id, ids


def read_xsens_txt(source: str | os.PathLike | bytes, *, name: str | None = None,
                   rate_hz: float | None = None, need: Sequence[str] = ("Acc", "Gyr")) -> SensorTable:
    """Read one MT Manager text export into a :class:`~backend.formats.xsens_pair.SensorTable`.

    ``values`` holds ``Acc_X..Z`` (m/s²) and ``Gyr_X..Z`` (rad/s), NaN where a cell is empty/NaN;
    ``clock``/``counter`` are the unwrapped PacketCounter.  ``need`` names the signals that must be
    there (a file without either is always refused); a signal that is not there is all NaN and missing
    from ``signals``.  ``rate_hz`` is used when the file states no rate (MT Manager 2019+ without
    SampleTimeFine); a file rate that disagrees with it is an error.
    Raises :class:`FormatError` naming the file, line and column.
    """
    data, name = load_bytes(source, name)
    text = decode_text(data, name, WHAT)
    if not text.strip():
        raise FormatError("the file is empty", file=name)
    lines = text.split("\n")
    header, h = _parse_header_block(lines, name)
    delim, nf, idx = _column_header(lines, h, name, need)
    header_no = h + 1
    # data rows: everything after the header up to the last non-blank line
    end = len(lines)
    while end > h + 1 and not lines[end - 1].strip():
        end -= 1
    cut = _cut_last_row(lines, h, end, delim, nf, idx, data, name)
    if cut is not None:
        end -= 1
    # only the used columns are split off (the rest of a row is checked by counting delimiters)
    used = [idx[c] for c in ("PacketCounter", "SampleTimeFine") + ACC + GYR if c in idx]
    body = lines[h + 1: end]
    rows = _split_rows(body, h, delim, nf, max(used), name)
    row_lines = list(range(h + 2, h + 2 + len(body)))
    if not rows:
        if cut is not None:
            raise FormatError(f"no complete data row after the column header: {cut.note()}; there is nothing "
                              f"left to analyse", file=name, line=cut.line)
        raise FormatError("no data rows after the column header (truncated?)", file=name, line=header_no)
    cols = {j: [f[j] for f in rows] for j in used}
    lines_arr = np.asarray(row_lines, np.int64)
    raw_pc = _counters(cols[idx["PacketCounter"]], row_lines, name)
    wrap = COUNTER_WRAP if raw_pc.max() < COUNTER_WRAP else 0
    counter = unwrap_clock(raw_pc, wrap, lines_arr, name, "PacketCounter")
    nan = np.full(len(rows), np.nan)
    values = np.column_stack([_floats(cols[idx[c]], row_lines, name, c) if c in idx else nan
                              for c in ACC + GYR])
    signals = tuple(g for g, cs in (("Acc", ACC), ("Gyr", GYR)) if cs[0] in idx)

    # the rate: header, else SampleTimeFine, else the user's
    file_rate, source_txt = _file_rate(header, idx, cols, row_lines, counter, name)
    rate, rate_source = _choose_rate(file_rate, source_txt, rate_hz, header, name)
    device_id, ids = _device_ids(header, name)
    return SensorTable(name=name, device_id=device_id, kind=KIND, clock=counter, clock_wrap=wrap,
                       ticks_per_sample=1.0, counter=counter, counter_wrap=wrap, rate_hz=rate,
                       rate_source=rate_source, values=values, lines=lines_arr, header=header, ids=ids,
                       signals=signals, cut=cut, warnings=[cut.warning()] if cut is not None else [])


def _cut_last_row(lines: list[str], h: int, end: int, delim: str, nf: int, idx: dict[str, int], data: bytes,
                  name: str) -> CutRow | None:
    """The last data row when the file is cut off in its middle (no line end after it, and what is there is
    the start of a row: :func:`backend.formats.truncation.cut_row`), else None."""
    if end != len(lines) or end <= h + 1:
        return None
    kinds = Kinds({idx["PacketCounter"]: "integer",
                   **{idx[c]: "number" for c in ("SampleTimeFine",) + ACC + GYR if c in idx}}, _MISSING)

    def last_fields_above() -> Iterator[str]:
        return (ln.split(delim, nf)[nf - 1] for ln in lines[h + 1: end - 1] if ln.count(delim) >= nf - 1)

    fields = lines[end - 1].split(delim)
    if not cut_row(fields, nf, kinds, last_fields_above):
        return None
    return CutRow(name, end, tail_start(data), len(data), len(fields), nf, end - 1 - (h + 1))


def _bad_row(ln: str, n_fields: int, nf: int, line_no: int, delim: str, header_no: int, name: str) -> None:
    """Raise the error for a data row that is blank, a '//' line, or has the wrong number of fields (a row
    with extra empty fields at the end is accepted: returns)."""
    if not ln.strip():
        raise FormatError("blank line inside the data", file=name, line=line_no)
    if ln.lstrip().startswith("//"):
        raise FormatError("a '//' header line inside the data (two exports joined into one file?)",
                          file=name, line=line_no)
    if n_fields > nf and not any(x.strip() for x in ln.split(delim)[nf:]):
        return
    # (a last row cut off by the end of the file was left out before: this one is malformed)
    raise FormatError(f"row has {n_fields} fields, the column header (line {header_no}) has {nf}"
                      + (" — a different delimiter?" if n_fields == 1 else ""), file=name, line=line_no)


def _last_line(lines: list[str]) -> int:
    n = len(lines)
    while n > 1 and not lines[n - 1].strip():
        n -= 1
    return n


def read_xsens_txt_pair(files: Sequence[Any] = (), thigh_id: str | None = None, shank_id: str | None = None,
                        thigh: Any = None, shank: Any = None, rate_hz: float | None = None) -> Recording:
    """Read a thigh and a shank MT Manager export into one :class:`~estimator.recording.Recording`.

    The sensors are chosen by device id among ``files`` (``thigh_id``/``shank_id``, case-insensitive; the
    id is the header's DeviceId or the file name's last ``_`` token), or given as ``thigh``/``shank``
    files.  PacketCounters are unwrapped (16 bit), only the counter range both files cover is kept, the
    samples are matched by counter, holes up to 100 ms are interpolated (a warning), longer ones refused.
    Time starts at 0 at the first common packet.  Raises :class:`FormatError`, and
    :class:`~estimator.recording.RecordingError` from the final plausibility check.
    """
    t, s = choose_pair(files, lambda f: read_xsens_txt(f, rate_hz=rate_hz), thigh_id=thigh_id,
                       shank_id=shank_id, thigh=thigh, shank=shank, kind="MT Manager")
    return pair_tables(t, s)


__all__ = ["read_xsens_txt", "read_xsens_txt_pair", "device_id_from_name"]
