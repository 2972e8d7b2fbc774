"""The open CSV session format: one header row, one row per sample, comma-separated.

Required columns (any order, extra columns ignored)::

    time_s, thigh_acc_x..z, thigh_gyr_x..z, shank_acc_x..z, shank_gyr_x..z

Units: seconds, specific force in m/s² (≈ +9.81 along the axis pointing up at rest), angular rate in
rad/s, both in the sensor frame.  The full contract — every rule and every error — is in docs/formats.md.

Reading is two-tier so that clean files are fast and bad files get an exact location: rows are parsed in
chunks with :func:`numpy.loadtxt`; a chunk it refuses (missing values, quotes, a broken row) is re-read
line by line with :func:`float`, which either yields its values or names the line, column and text.
The file is streamed in blocks (never held whole), so memory is about the size of the values read.
"""

from __future__ import annotations

import codecs
import csv
import math
import os
import re
from collections.abc import Callable, Iterable, Iterator, Sequence
from itertools import chain, repeat
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from backend.formats.errors import FormatError
from backend.formats.source import Blocks, open_blocks
from backend.formats.truncation import CutRow, Kinds, cut_row, field_width, tail_start
from estimator.recording import (
    GRAVITY,
    MAX_RATE_HZ,
    MIN_DURATION_S,
    MIN_RATE_HZ,
    Recording,
    check_plausible,
    units_problem,
)
from estimator.warning_codes import AnalysisWarning

SEGMENTS = ("thigh", "shank")
SIGNAL_COLUMNS: tuple[str, ...] = tuple(
    f"{seg}_{sensor}_{axis}" for seg in SEGMENTS for sensor in ("acc", "gyr") for axis in "xyz")
COLUMNS: tuple[str, ...] = ("time_s",) + SIGNAL_COLUMNS
TRUTH_COLUMNS: tuple[str, ...] = ("time_s", "flexion_deg", "varus_deg", "internal_rotation_deg")

MAX_FILL_S = 0.100          # longest run of missing data that is interpolated (k missing samples = k·Δt)
GAP_FACTOR = 1.5            # a time step > 1.5 × the median step means rows are missing
_CHUNK_ROWS = 20_000        # rows per numpy.loadtxt call
# The file is read this many bytes at a time (4 MiB): large enough that the per-block work costs nothing,
# small enough that the few blocks (and their lines) alive at once are little next to the values read — so
# memory is bounded by the output, not the file (a 2 h recording is 175 MB of text, 75 MB of values).
_BLOCK_BYTES = 4 << 20
_SNIFF_BYTES = 4096         # the start of a file searched for NUL bytes (a binary file)
_UTF8_BOM = b"\xef\xbb\xbf"
_TOL = 1e-6                 # relative tolerance on the 100 ms limit (timestamps printed with rounding)

# Cell texts that mean "no sample" (compared after strip() and lower()); anything float() reads as NaN too.
MISSING_TOKENS = frozenset({"", "nan", "-nan", "+nan", "na", "n/a", "null"})
# The same set as a regular expression over whole fields, for the fast path.
_MISSING_FIELD_RE = re.compile(r"(?i)(?<![^,])[ \t]*(?:[+-]?nan|na|n/a|null)?[ \t]*(?![^,])")

_DELIMITERS = ((";", "semicolon"), ("\t", "tab"), ("|", "pipe"))


# ----------------------------------------------------------------------------------------------------
# generic table reading (shared with angles_csv)
# ----------------------------------------------------------------------------------------------------

def _short(text: str, limit: int = 24) -> str:
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _num(x: float) -> str:
    """A time for messages: exact but short (``repr`` of the float)."""
    return repr(float(x))


def _check_start(data: bytes, name: str) -> None:
    """Refuse a file that is not UTF-8 text, from its first bytes (at least the first _SNIFF_BYTES)."""
    if data[:2] in (b"\xff\xfe", b"\xfe\xff"):
        raise FormatError("the file is UTF-16 text; save it as UTF-8 (or ASCII) comma-separated values",
                          file=name)
    if data[:4] == b"PK\x03\x04":
        raise FormatError("this is a zip archive (an Excel workbook?), expected comma-separated text",
                          file=name)
    if b"\x00" in data[:_SNIFF_BYTES]:
        raise FormatError("this is a binary file, expected comma-separated text", file=name)


class _TextLines:
    """The lines of a CSV file, decoded and split block by block exactly as the whole file decoded at once.

    Iterating yields, per block read, the list of the lines completed in it (without their line end; CRLF,
    CR and LF all end a line), in order.  After that :attr:`tail` is the text after the last line end (""
    when the file ends with one), :attr:`tail_start` the byte offset where that starts — what
    :func:`~backend.formats.truncation.tail_start` gives for the whole file — and :attr:`size` the file's
    size in bytes.  Undecodable bytes become U+FFFD (they can only matter in ignored columns; in a used cell
    they show up as "not a number"); a UTF-8 BOM is skipped.
    """

    def __init__(self, blocks: Iterable[bytes], name: str) -> None:
        self.blocks, self.name = blocks, name
        self.tail, self.tail_start, self.size = "", 0, 0

    def __iter__(self) -> Iterator[list[str]]:
        it = iter(self.blocks)
        head: list[bytes] = []
        n = 0
        while n < _SNIFF_BYTES:                  # the checks look at the first bytes, whatever the block size
            block = next(it, None)
            if block is None:
                break
            head.append(block)
            n += len(block)
        first = b"".join(head)
        del head
        _check_start(first, self.name)
        # an incremental decoder holds back a character cut by a block boundary: the same text as one decode
        decode = codecs.getincrementaldecoder("utf-8")(errors="replace").decode
        cr = False              # the text so far ends with "\r": held back, it may be the first half of a CRLF
        part: list[str] = []    # the pieces of the line not ended yet
        size = last_end = 0
        skip = 3 if first[:3] == _UTF8_BOM else 0
        for block in chain((first,), it):
            i = max(block.rfind(b"\n"), block.rfind(b"\r"))
            if i >= 0:
                last_end = size + i + 1
            size += len(block)
            text = decode(block[skip:] if skip else block)    # only ``first`` can start with the BOM
            skip = 0
            if cr:
                text, cr = "\r" + text, False
            if text.endswith("\r"):
                text, cr = text[:-1], True
            lines = self._split(text, part)
            if lines:
                yield lines
        text = decode(b"", True) + ("\r" if cr else "")
        lines = self._split(text, part)
        if lines:
            yield lines
        self.tail = "".join(part)
        self.size = size
        # no line end in the whole file: the file's one line starts at 0, or after a BOM
        self.tail_start = last_end or tail_start(first)

    @staticmethod
    def _split(text: str, part: list[str]) -> list[str] | None:
        """The lines that ``text`` completes; ``part`` (the line being read) is updated in place."""
        if "\r" in text:
            text = text.replace("\r\n", "\n").replace("\r", "\n")
        if "\n" not in text:
            if text:
                part.append(text)
            return None
        lines = text.split("\n")
        if part:
            part.append(lines[0])
            lines[0] = "".join(part)
            part.clear()
        part.append(lines.pop())
        return lines


def _split_fields(line: str) -> list[str]:
    if '"' in line:
        return next(csv.reader([line]), [])
    return line.split(",")


def _norm_name(field: str) -> str:
    return field.strip().strip('"').strip().lower()


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _header_hint(found: Sequence[str], limit: int = 6) -> str:
    shown = ", ".join(repr(_short(f.strip(), 30)) for f in found[:limit])
    return shown + (f" and {len(found) - limit} more" if len(found) > limit else "")


class _Table:
    """Parsed numeric columns of a CSV file: ``values[:, j]`` is column ``columns[j]``, NaN = missing."""

    def __init__(self, name: str, columns: Sequence[str], values: np.ndarray, first_line: int,
                 cut: CutRow | None = None) -> None:
        self.name = name
        self.columns = tuple(columns)
        self.values = values
        self.first_line = first_line   # physical line of the first data row; row i is on first_line + i
        self.cut = cut                 # the last row, cut off by the end of the file and left out

    def line(self, row: int) -> int:
        return self.first_line + int(row)


def _parse_header(line: str, line_no: int, name: str, columns: Sequence[str], what: str) -> tuple[list[int], int]:
    """Indexes of the required ``columns`` in the header ``line``, and the number of fields."""
    stripped = line.strip()
    if "," not in line:
        for delim, label in _DELIMITERS:
            if delim in line:
                raise FormatError(f"expected comma-separated values, but the header is {label}-delimited "
                                  f"(found {delim!r}); save the file as CSV with commas",
                                  file=name, line=line_no)
        if len(stripped.split()) > 1:
            raise FormatError("expected comma-separated values, but the header is space-separated; "
                              "save the file as CSV with commas", file=name, line=line_no)
    fields = _split_fields(line)
    names = [_norm_name(f) for f in fields]
    if fields and all(_is_number(f) for f in fields if f.strip()) and any(f.strip() for f in fields):
        raise FormatError(f"no header: the first line holds numbers; it must name the columns "
                          f"({', '.join(columns[:3])}, …)", file=name, line=line_no)
    where: dict[str, list[int]] = {}
    for i, n in enumerate(names):
        where.setdefault(n, []).append(i)
    missing = [c for c in columns if c not in where]
    if len(missing) == len(columns):
        raise FormatError(f"no recognisable {what} header: expected the columns {', '.join(columns)}; "
                          f"found {_header_hint(fields)}", file=name, line=line_no)
    if missing:
        hints = []
        for c in missing:
            near = [f.strip() for f, n in zip(fields, names, strict=True) if n != c and n.startswith(c)]
            if near:
                hints.append(f"{near[0]!r} is not {c!r}")
        plural = "s" if len(missing) > 1 else ""
        raise FormatError(f"missing required column{plural}: {', '.join(missing)}"
                          + (f" (column names must match exactly: {'; '.join(hints)})" if hints else ""),
                          file=name, line=line_no)
    for c in columns:
        if len(where[c]) > 1:
            pos = " and ".join(str(i + 1) for i in where[c])
            raise FormatError(f"appears more than once (fields {pos})",
                              file=name, line=line_no, column=c)
    return [where[c][0] for c in columns], len(fields)


_PLAIN_NUMBER_CHARS = str.maketrans("", "", "0123456789.eE+-,")


def _normalize_missing(lines: list[str]) -> list[str]:
    """Rewrite missing-value fields ("", NA, null, …) as "nan" on the lines that may hold one."""
    out = list(lines)
    for i, ln in enumerate(lines):
        if ",," in ln or ln[:1] == "," or ln[-1:] == "," or ln.translate(_PLAIN_NUMBER_CHARS):
            out[i] = _MISSING_FIELD_RE.sub("nan", ln)
    return out


def _loadtxt_chunk(lines: list[str], nf: int, idx: list[int]) -> np.ndarray | None:
    """Fast path: the values of a chunk of clean rows, or None when the careful parser must look.

    Callers send no chunk with quotes (numpy would not unquote the way the csv module does).
    """
    if lines.count("") or list(map(str.count, lines, repeat(",", len(lines)))).count(nf - 1) != len(lines):
        return None
    for attempt in range(2):
        try:
            vals = np.loadtxt(lines, delimiter=",", usecols=idx, comments=None, dtype=float, ndmin=2,
                              quotechar=None)
        except ValueError:
            if attempt == 1:
                return None
            lines = _normalize_missing(lines)          # then try once more
            continue
        return vals if vals.shape == (len(lines), len(idx)) else None
    return None


def _careful_chunk(lines: list[str], first_line: int, nf: int, idx: list[int], columns: Sequence[str],
                   name: str) -> np.ndarray:
    """Slow path: per-line parsing that either returns the values or names the exact bad spot."""
    out = np.empty((len(lines), len(idx)))
    nan = math.nan
    for r, line in enumerate(lines):
        line_no = first_line + r
        if not line.strip():
            raise FormatError("blank line inside the data (blank lines are allowed only at the end)",
                              file=name, line=line_no)
        fields = _split_fields(line)
        if len(fields) != nf:
            hint = ""
            for delim, label in _DELIMITERS:
                if delim in line and len(fields) < nf:
                    hint = f" (the row looks {label}-delimited)"
                    break
            raise FormatError(f"row has {len(fields)} fields, the header has {nf}{hint}",
                              file=name, line=line_no)
        for j, (k, col) in enumerate(zip(idx, columns, strict=True)):
            tok = fields[k].strip()
            try:
                if "_" in tok or not tok.isascii():    # float() takes these, numpy.loadtxt not
                    raise ValueError
                out[r, j] = float(tok)
            except ValueError:
                if tok.strip('"').strip().lower() in MISSING_TOKENS:
                    out[r, j] = nan
                else:
                    raise FormatError(f"not a number: {_short(tok)!r}", file=name, line=line_no,
                                      column=col) from None
    return out


def _last_field(line: str) -> str:
    return _split_fields(line)[-1] if '"' in line else line.rsplit(",", 1)[-1]


class _Values:
    """The values of the data rows, chunk after chunk, in one array allocated once for the whole file.

    Its rows are estimated from the file's size and the length of the first chunk's rows, with a margin;
    memory pages never written are never resident, so the margin costs address space, not memory.  Should
    the estimate fall short (later rows much shorter) or the size be unknown (a file object), another
    array is started and the pieces are joined at the end.
    """

    def __init__(self, ncols: int, size: int | None) -> None:
        self.ncols, self.size = ncols, size
        self.nf = 1                              # fields of a row, once the header is read
        self.parts: list[np.ndarray] = []
        self.buf: np.ndarray | None = None
        self.n = 0                               # rows used in buf
        self.total = 0

    def add(self, vals: np.ndarray, chunk: list[str], final: bool) -> None:
        k = len(vals)
        if self.buf is None and final:
            self.buf, self.n = vals, k           # everything fits in one chunk: no copy
            self.total += k
            return
        if self.buf is None or self.n + k > len(self.buf):
            if self.buf is not None:
                self.parts.append(self.buf[: self.n])
                cap = max(k, self.total // 2)
            elif self.size is not None:
                chars = sum(map(len, chunk)) + k     # ≤ the chunk's bytes: the estimate errs on the high side
                guess = int(self.size / (chars / k) * 1.2) + _CHUNK_ROWS
                # ... and never above what the file can hold: a row has nf - 1 commas and a line end
                cap = max(k, min(guess, (self.size + 1) // self.nf + 1))
            else:
                cap = 4 * k
            self.buf, self.n = np.empty((cap, self.ncols)), 0
        self.buf[self.n: self.n + k] = vals
        self.n += k
        self.total += k

    def result(self) -> np.ndarray:
        if self.buf is None:
            return np.empty((0, self.ncols))
        last = self.buf[: self.n]
        return np.concatenate(self.parts + [last]) if self.parts else last


def _last_fields(blocks: Blocks, name: str, first: int, stop: int) -> Iterator[str]:
    """The last field of each physical line ``first`` ≤ line < ``stop`` (1-based), the file read again."""
    line_no = 0
    for lines in _TextLines(blocks, name):
        lo, hi = max(first - 1 - line_no, 0), min(stop - 1 - line_no, len(lines))
        if lo < hi:
            yield from map(_last_field, lines[lo:hi])
        line_no += len(lines)
        if line_no >= stop - 1:
            return


def _read_table(source: Any, name: str | None, columns: Sequence[str], what: str, *,
                allow_cut: bool = False) -> _Table:
    """The table of a CSV file.  With ``allow_cut`` a last row cut off by the end of the file (the rule is
    in :mod:`backend.formats.truncation`) is left out and described in ``table.cut``.

    The file is streamed in blocks of :data:`_BLOCK_BYTES`: memory is the values plus a few blocks, and the
    values, errors and ``cut`` are those of reading the whole text at once.
    """
    with open_blocks(source, name, _BLOCK_BYTES, expected="a CSV file") as blocks:
        return _stream_table(blocks, columns, what, allow_cut)


class _TableStream:
    """The state of reading a table block after block: the header, the data rows not parsed yet (parsed a
    chunk at a time into ``values``) and the blank lines that may or may not be inside the data."""

    def __init__(self, blocks: Blocks, columns: Sequence[str], what: str, allow_cut: bool) -> None:
        self.blocks, self.columns, self.what = blocks, columns, what
        self.name = blocks.name
        self.text = _TextLines(blocks, self.name)
        self.header = False
        self.idx: list[int] = []
        self.nf = 0
        self.first_line = 0            # physical line of the first data row
        self.line_no = 0               # physical lines completed so far
        self.rows: list[str] = []      # data rows not parsed yet
        self.blanks: list[str] = []    # blank lines after the last data row: inside the data only if a row follows
        self.parsed = 0                # data rows parsed (they precede rows[0])
        self.values = _Values(len(columns), blocks.size)
        # the narrowest last field of the rows above the last, for cut_row: found lazily by reading the file
        # again when it is asked for (rarely: a cut file whose last row has all its fields); a stream that cannot
        # be read again is measured chunk by chunk instead (that costs about 1 µs a row)
        self.eager = allow_cut and not blocks.rereadable
        self.narrowest: list[str] = []

    def parse(self, final: bool) -> None:
        """Parse the rows not parsed yet, a whole chunk at a time (with ``final`` the last, short one too)."""
        rows, nf, idx = self.rows, self.nf, self.idx
        c0 = 0
        while len(rows) - c0 >= _CHUNK_ROWS or (final and c0 < len(rows)):
            chunk = rows[c0: c0 + _CHUNK_ROWS]
            # Quotes are decided per chunk (they used to send the whole file to the careful parser): the
            # fast path only sees chunks without a quote, where it either returns the very values the
            # careful parser would or refuses the chunk (which the careful parser then reads or names the
            # bad line of), so the values and the first error, in line order, are the same.
            quoted = any(map(str.__contains__, chunk, repeat('"')))
            vals = None if quoted else _loadtxt_chunk(chunk, nf, idx)
            if vals is None:
                vals = _careful_chunk(chunk, self.first_line + self.parsed, nf, idx, self.columns, self.name)
            if self.eager:
                self.narrowest = [min(chain(self.narrowest, map(_last_field, chunk)), key=field_width)]
            c0 += len(chunk)
            self.values.add(vals, chunk, final and c0 == len(rows) and self.parsed == 0)
            self.parsed += len(chunk)
        del rows[:c0]

    def take(self, lines: list[str]) -> None:
        """The lines completed in one block: the header (the first non-blank line), then data rows."""
        k = 0
        if not self.header:
            while k < len(lines) and not lines[k].strip():
                k += 1                                     # leading blank lines
            if k == len(lines):
                self.line_no += k
                return
            self.header = True
            self.first_line = self.line_no + k + 2
            self.idx, self.nf = _parse_header(lines[k], self.first_line - 1, self.name, self.columns, self.what)
            self.values.nf = self.nf
            k += 1
        self.line_no += len(lines)
        e = len(lines)
        while e > k and not lines[e - 1].strip():
            e -= 1
        if e == k:
            self.blanks += lines[k:]
            return
        if self.blanks:
            self.rows += self.blanks                       # a row follows: they are inside the data
            self.blanks = []
        self.rows += lines[k:e]
        self.blanks = lines[e:]
        if len(self.rows) >= _CHUNK_ROWS:
            self.parse(final=False)

    def refuse_no_header(self, tail: str, open_end: bool) -> NoReturn:
        """No line end after the header (or no header): the file is empty or has only a header."""
        name = self.name
        if not tail.strip():
            raise FormatError("the file is empty", file=name)
        header_line = self.line_no + 1
        try:
            _parse_header(tail, header_line, name, self.columns, self.what)
        except FormatError as exc:
            if open_end:
                raise FormatError(f"{exc.reason}; the file ends in the middle of this line, its header: it is "
                                  f"cut short", file=name, line=header_line, column=exc.column) from None
            raise
        cut_note = " (and it ends in the middle of it: cut short?)" if open_end else ""
        raise FormatError(f"no data rows: the file has only a header{cut_note}", file=name, line=header_line)

    def take_tail(self, tail: str, open_end: bool) -> CutRow | None:
        """The last line (``tail``, without a line end): a data row, or the cut row left out (returned)."""
        cut = None
        if tail.strip():
            self.rows += self.blanks                       # inside the data: the last line follows them
            above = self.parsed + len(self.rows)           # data rows above the last line
            if open_end:
                cut = self._cut_tail(tail, above)
            if cut is None:
                self.rows.append(tail)
        return cut

    def _cut_tail(self, tail: str, above: int) -> CutRow | None:
        """The last line if it is a row cut off by the end of the file (:func:`cut_row`), else None."""
        name = self.name
        tail_line = self.line_no + 1
        kinds = Kinds({j: "number" for j in self.idx}, MISSING_TOKENS)
        if self.eager:
            last_fields = lambda: chain(self.narrowest, map(_last_field, self.rows))  # noqa: E731
        else:
            last_fields = lambda: _last_fields(self.blocks, name, self.first_line, tail_line)  # noqa: E731
        fields = _split_fields(tail)
        if not cut_row(fields, self.nf, kinds, last_fields):
            return None
        cut = CutRow(name, tail_line, self.text.tail_start, self.text.size, len(fields), self.nf, above)
        if not above:
            raise FormatError(f"no complete data row: {cut.note()}; there is nothing left to analyse",
                              file=name, line=cut.line)
        return cut


def _stream_table(blocks: Blocks, columns: Sequence[str], what: str, allow_cut: bool) -> _Table:
    name = blocks.name
    stream = _TableStream(blocks, columns, what, allow_cut)
    for lines in stream.text:
        stream.take(lines)
    # the end of the file: the last line (text.tail, without a line end) can be judged now
    tail = stream.text.tail
    open_end = allow_cut and bool(tail.strip())    # the last line has no line end: it may be cut
    if not stream.header:
        stream.refuse_no_header(tail, open_end)
    cut = stream.take_tail(tail, open_end)
    if not stream.parsed and not stream.rows:
        raise FormatError("no data rows: the file has only a header", file=name, line=stream.first_line - 1)
    stream.parse(final=True)
    table = _Table(name, columns, stream.values.result(), stream.first_line, cut)
    inf = np.isinf(table.values)
    if inf.any():
        r, j = np.argwhere(inf)[0]
        raise FormatError("infinite value", file=name, line=table.line(r), column=columns[j])
    return table


def _require_time(table: _Table, col: int = 0) -> np.ndarray:
    """The time column: present on every row and strictly increasing."""
    t = table.values[:, col]
    name, cname = table.name, table.columns[col]
    bad = np.flatnonzero(np.isnan(t))
    if bad.size:
        raise FormatError("time has no value (every row needs a time)", file=name,
                          line=table.line(bad[0]), column=cname)
    dt = np.diff(t)
    bad = np.flatnonzero(~(dt > 0))
    if bad.size:
        r = int(bad[0]) + 1
        verb = "repeats" if dt[r - 1] == 0 else "goes backwards"
        raise FormatError(f"time {verb}: t={_num(t[r])} s follows t={_num(t[r - 1])} s on line "
                          f"{table.line(r - 1)}; time must increase strictly", file=name,
                          line=table.line(r), column=cname)
    return t


# ----------------------------------------------------------------------------------------------------
# missing data
# ----------------------------------------------------------------------------------------------------

def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and stop (exclusive) indexes of the runs of True in a 1-D boolean mask."""
    d = np.diff(np.concatenate(([0], mask.view(np.int8), [0])))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def _describe_columns(cols: Sequence[str]) -> str:
    """'column 'thigh_acc_x'', 'columns thigh_acc_x..z, shank_gyr_y' or 'all signal columns'."""
    if len(cols) == 1:
        return f"column {cols[0]!r}"
    if set(cols) == set(SIGNAL_COLUMNS):
        return "all signal columns"
    parts: list[str] = []
    done: set[str] = set()
    for c in cols:
        if c in done:
            continue
        stem = c[:-1]
        triple = [stem + a for a in "xyz"]
        if c.endswith("x") and all(t in cols for t in triple):
            parts.append(f"{stem}x..z")
            done.update(triple)
        else:
            parts.append(c)
            done.add(c)
    return "columns " + ", ".join(parts)


def _times_list(times: Sequence[float], limit: int = 3) -> str:
    shown = ", ".join(f"{x:.3f}" for x in times[:limit])
    more = f" and {len(times) - limit} more places" if len(times) > limit else ""
    return f"t={shown} s{more}"


def _too_long(n_missing: np.ndarray | int, dt: float) -> np.ndarray | bool:
    return np.asarray(n_missing) * dt > MAX_FILL_S * (1 + _TOL)


def _fill_time_gaps(t: np.ndarray, sig: np.ndarray, table: _Table, dt_med: float,
                    warnings: list[AnalysisWarning]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Insert NaN rows where time steps show missing rows (> GAP_FACTOR × the median step).

    Returns the new time, signals (NaN on inserted rows), the physical line of each row (inserted rows:
    the line after the gap) and a mask of inserted rows.
    """
    n = t.size
    lines = table.first_line + np.arange(n)
    dt = np.diff(t)
    gaps = np.flatnonzero(dt > GAP_FACTOR * dt_med)
    if gaps.size == 0:
        return t, sig, lines, np.zeros(n, bool)
    k = np.rint(dt[gaps] / dt_med).astype(np.int64) - 1          # samples missing in each gap (≥ 1)
    long_ = np.flatnonzero(_too_long(k, dt_med))
    if long_.size:
        g, kk = int(gaps[long_[0]]), int(k[long_[0]])
        raise FormatError(
            f"time jumps from t={_num(t[g])} s (line {lines[g]}) to t={_num(t[g + 1])} s: a gap of "
            f"{dt[g]:.3f} s, {kk} samples missing at {1 / dt_med:.4g} Hz ({kk * dt_med * 1000:.0f} ms); "
            f"at most {MAX_FILL_S * 1000:.0f} ms of missing data can be interpolated",
            file=table.name, line=int(lines[g + 1]), column="time_s")
    n_new = n + int(k.sum())
    shift = np.zeros(n, np.int64)
    shift[gaps + 1] = k
    pos = np.arange(n) + np.cumsum(shift)                        # new index of each original row
    t_new = np.empty(n_new)
    sig_new = np.full((n_new, sig.shape[1]), np.nan)
    lines_new = np.empty(n_new, np.int64)
    inserted = np.ones(n_new, bool)
    t_new[pos], sig_new[pos], lines_new[pos], inserted[pos] = t, sig, lines, False
    for g, kk in zip(gaps.tolist(), k.tolist(), strict=True):
        p = pos[g]
        frac = np.arange(1, kk + 1) / (kk + 1)
        t_new[p + 1: p + 1 + kk] = t[g] + frac * (t[g + 1] - t[g])   # evenly inside the gap
        lines_new[p + 1: p + 1 + kk] = lines[g + 1]
    total = int(k.sum())
    where = _times_list(t[gaps].tolist())
    if gaps.size == 1:
        warnings.append(AnalysisWarning("input_samples_filled", f"time gap after line {lines[gaps[0]]}: inserted "
                                        f"{total} interpolated sample{'s' if total > 1 else ''} around {where}"))
    else:
        warnings.append(AnalysisWarning("input_samples_filled", f"{gaps.size} time gaps: inserted {total} "
                                        f"interpolated samples around {where}"))
    return t_new, sig_new, lines_new, inserted


def _fill_missing(t: np.ndarray, sig: np.ndarray, lines: np.ndarray, inserted: np.ndarray, dt_med: float,
                  name: str, warnings: list[AnalysisWarning]) -> np.ndarray:
    """Interpolate runs of NaN ≤ 100 ms per column (nearest value at the ends); longer runs → FormatError."""
    sig = sig.copy()
    reports: dict[tuple, list[str]] = {}
    for j, col in enumerate(SIGNAL_COLUMNS):
        y = sig[:, j]
        miss = np.isnan(y)
        if not miss.any():
            continue
        from_file = miss & ~inserted
        if miss.all():
            raise FormatError(f"column has no values (lines {lines[0]}–{lines[-1]})", file=name, column=col)
        starts, stops = _runs(miss)
        long_ = np.flatnonzero(_too_long(stops - starts, dt_med))
        if long_.size:
            a, b = int(starts[long_[0]]), int(stops[long_[0]])
            orig = np.flatnonzero(~inserted[a:b]) + a
            la, lb = int(lines[orig[0]]), int(lines[orig[-1]])
            gap_note = " including a time gap" if inserted[a:b].any() else ""
            edge = " at the start" if a == 0 else " at the end" if b == y.size else ""
            raise FormatError(
                f"{b - a} consecutive missing samples{edge} on lines {la}–{lb}{gap_note} "
                f"(t={t[a]:.3f}–{t[b - 1]:.3f} s, {(b - a) * dt_med * 1000:.0f} ms); at most "
                f"{MAX_FILL_S * 1000:.0f} ms of missing data can be interpolated",
                file=name, line=la, column=col)
        ok = ~miss
        y[miss] = np.interp(t[miss], t[ok], y[ok])    # np.interp holds the end values: nearest at the ends
        if from_file.any():
            fs, fe = _runs(from_file)
            key = (tuple(fs.tolist()), tuple(fe.tolist()))
            reports.setdefault(key, []).append(col)
    for (fs, fe), cols in reports.items():
        count = int(sum(e - s for s, e in zip(fs, fe, strict=True)))
        ends = []
        if fs[0] == 0:
            ends.append("start")
        if fe[-1] == t.size:
            ends.append("end")
        note = f" (nearest value at the {' and '.join(ends)})" if ends else ""
        warnings.append(AnalysisWarning(
            "input_samples_filled", f"interpolated {count} missing sample{'s' if count > 1 else ''} in "
            f"{_describe_columns(cols)} around {_times_list([t[s] for s in fs])}{note}"))
    return sig


def _check_units(sig: np.ndarray, name: str) -> None:
    problems = []
    zeros = np.zeros((sig.shape[0], 3))
    at_rest = np.tile([0.0, 0.0, GRAVITY], (sig.shape[0], 1))
    for s, seg in enumerate(SEGMENTS):
        acc, gyr = sig[:, 6 * s: 6 * s + 3], sig[:, 6 * s + 3: 6 * s + 6]
        # units_problem checks the accelerometer first; test each sensor on its own to name both
        p = units_problem(acc, zeros)
        if p:
            problems.append(f"columns {seg}_acc_x..z: {p}")
        p = units_problem(at_rest, gyr)
        if p:
            problems.append(f"columns {seg}_gyr_x..z: {p}")
    if problems:
        raise FormatError("; ".join(problems), file=name)


# ----------------------------------------------------------------------------------------------------
# public API
# ----------------------------------------------------------------------------------------------------

def read_session_csv(source: str | os.PathLike | bytes, *, name: str | None = None) -> Recording:
    """Read an open-CSV session into a :class:`~estimator.recording.Recording`.

    ``source`` is a path, or the file's bytes (a web upload; ``name`` then names it in messages).
    Raises :class:`FormatError` (file, 1-based physical line, column) for any bad input — see
    docs/formats.md for the rules — and :class:`~estimator.recording.RecordingError` from the final
    :func:`~estimator.recording.check_plausible`.  Short runs of missing samples are interpolated and
    reported in ``Recording.warnings`` (code ``input_samples_filled``).  A last row cut off by the end of
    the file (a crash, a copy cut short) is left out and reported (code ``input_truncated``).
    """
    table = _read_table(source, name, COLUMNS, "session", allow_cut=True)
    name = table.name
    cut = table.cut
    # what is left of a file cut short is refused where the cut is, saying so
    cut_note, cut_line = (f"; {cut.note()}", cut.line) if cut else ("", None)
    t = _require_time(table)
    n = t.size
    if n < 2:
        raise FormatError(f"only one data row; at least {MIN_DURATION_S:.0f} s of data are needed{cut_note}",
                          file=name, line=cut_line or table.first_line)
    dt_med = float(np.median(np.diff(t)))
    rate = 1.0 / dt_med
    if not (MIN_RATE_HZ <= rate <= MAX_RATE_HZ):
        hint = ""
        if 1.0 <= dt_med <= 25.0:
            hint = " — is time_s in milliseconds? It must be in seconds"
        raise FormatError(f"sampling rate is {rate:.4g} Hz (median time step {dt_med:.4g} s), expected "
                          f"{MIN_RATE_HZ:.0f}–{MAX_RATE_HZ:.0f} Hz{hint}", file=name, column="time_s")
    duration = float(t[-1] - t[0])
    if duration < MIN_DURATION_S:
        raise FormatError(f"the recording is {duration:.2f} s long (lines {table.first_line}–"
                          f"{table.line(n - 1)}), at least {MIN_DURATION_S:.0f} s are needed{cut_note}",
                          file=name, line=cut_line, column=None if cut else "time_s")
    warnings: list[AnalysisWarning] = [cut.warning()] if cut else []
    sig = table.values[:, 1:]
    t, sig, lines, inserted = _fill_time_gaps(t, sig, table, dt_med, warnings)
    if np.isnan(sig).any():
        sig = _fill_missing(t, sig, lines, inserted, dt_med, name, warnings)
    _check_units(sig, name)
    rec = Recording(time_s=t, thigh_acc=sig[:, 0:3], thigh_gyr=sig[:, 3:6], shank_acc=sig[:, 6:9],
                    shank_gyr=sig[:, 9:12], warnings=tuple(warnings), source=name)
    check_plausible(rec)
    return rec


def _write_table(path: str | os.PathLike, columns: Sequence[str], arrays: Sequence[np.ndarray],
                 formats: Sequence[Callable[[float], str]]) -> None:
    """Write columns to ``path`` atomically (a temporary file renamed into place)."""
    arrays = [np.asarray(a, dtype=float) for a in arrays]
    n = arrays[0].shape[0]
    for c, a in zip(columns, arrays, strict=True):
        if a.shape != (n,):
            raise ValueError(f"{c}: shape {a.shape}, expected ({n},)")
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    cols = [list(map(f, a.tolist())) for f, a in zip(formats, arrays, strict=True)]
    try:
        with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(",".join(columns) + "\n")
            for start in range(0, n, 50_000):
                stop = min(n, start + 50_000)
                fh.write("\n".join(map(",".join, zip(*(c[start:stop] for c in cols), strict=True))))
                fh.write("\n")
        os.replace(tmp, path)
    except OSError as exc:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise FormatError(f"cannot write the file ({exc.strerror or exc})", file=str(path)) from None


def _exact(x: float) -> str:
    """Shortest text that reads back as the same float64 (``repr``)."""
    return repr(x)


def write_session_csv(path: str | os.PathLike, recording: Recording) -> None:
    """Write ``recording`` as an open-CSV session (the :data:`COLUMNS`, exact float64 round trip)."""
    r = recording
    arrays = [r.time_s, *np.asarray(r.thigh_acc).T, *np.asarray(r.thigh_gyr).T,
              *np.asarray(r.shank_acc).T, *np.asarray(r.shank_gyr).T]
    _write_table(path, COLUMNS, arrays, [_exact] * len(COLUMNS))


def _get(obj: Any, key: str) -> np.ndarray:
    return np.asarray(obj[key] if isinstance(obj, dict) else getattr(obj, key), dtype=float)


def write_truth_csv(path: str | os.PathLike, truth: Any) -> None:
    """Write a simulation's true knee angles: :data:`TRUTH_COLUMNS`, degrees, one row per sample.

    ``truth`` has (or maps) ``time_s``, ``flexion_deg``, ``varus_deg``, ``internal_rotation_deg``,
    each ``(N,)``.
    """
    _write_table(path, TRUTH_COLUMNS, [_get(truth, c) for c in TRUTH_COLUMNS], [_exact] * len(TRUTH_COLUMNS))


def read_truth_csv(source: str | os.PathLike | bytes, *, name: str | None = None) -> dict[str, np.ndarray]:
    """Read a truth CSV written by :func:`write_truth_csv` into ``{column: (N,) array}``."""
    table = _read_table(source, name, TRUTH_COLUMNS, "truth")
    _require_time(table)
    return {c: table.values[:, j].copy() for j, c in enumerate(TRUTH_COLUMNS)}


__all__ = ["COLUMNS", "SIGNAL_COLUMNS", "TRUTH_COLUMNS", "MAX_FILL_S", "read_session_csv",
           "write_session_csv", "write_truth_csv", "read_truth_csv"]
