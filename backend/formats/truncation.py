"""A file cut short: its last row (or, in an ``.mtb`` log, its last Xbus message) ends with the file.

A recording that crashed, a receiver unplugged mid-log or a copy cut short leaves a file that ends at an
arbitrary byte, usually in the middle of a row.  The text readers keep every complete row, leave the cut one
out and say so in one warning (code ``input_truncated``); the ``.mtb`` reader does the same with the cut
message (:mod:`backend.formats.mtb`).

Only the **last** row may be cut, and only when nothing follows it — not even a line end — and what is
there could be the start of a valid row:

* fewer fields than the header, every complete field valid as in any row, and the last one a valid start
  of its value (``-``, ``0.``, ``1e-`` of a number, ``Na`` of ``NaN``; anything in a column that is not
  read); or
* every field, but the last value cut short: not a valid value yet (``1e-``), or narrower than that field
  in every row above — fewer decimals for a number (exports write numbers with a fixed number of decimals,
  so ``-0.46362`` below ``0.463623`` is a number cut short), fewer characters for anything else.

A last row with a line end after it, a row with too many fields or a bad value in a complete field is
malformed, not cut: it is refused as before, naming its line.  So is a bad row anywhere else.  A file cut
exactly at the end of a row cannot be told from a complete one (nothing in it is incomplete).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass

from backend.formats.filled import display_name
from estimator.warning_codes import AnalysisWarning

CODE = "input_truncated"

# the start of a plain decimal number: sign, digits, point, exponent — each part possibly not yet complete
_NUMBER_START = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d*)?(?:[eE][+-]?\d*)?")


def number_ok(tok: str, missing: frozenset[str]) -> bool:
    """A complete number cell as the readers take it: a finite plain number, or a missing-value token."""
    tok = tok.strip().strip('"').strip()
    if tok.lower() in missing:
        return True
    if "_" in tok or not tok.isascii():
        return False
    try:
        return math.isfinite(float(tok))
    except ValueError:
        return False


def integer_ok(tok: str) -> bool:
    tok = tok.strip().strip('"').strip()
    return tok.isascii() and tok.isdigit() and len(tok) <= 12


def number_start_ok(tok: str, missing: frozenset[str]) -> bool:
    """Could ``tok`` be the beginning of a number cell (or of a missing-value token) cut off by the end of
    the file?"""
    tok = tok.strip().lstrip('"').strip()
    if not tok.isascii():
        return False
    low = tok.lower()
    if any(m.startswith(low) for m in missing if m):
        return True
    return _NUMBER_START.fullmatch(tok) is not None


def integer_start_ok(tok: str) -> bool:
    tok = tok.strip().lstrip('"').strip()
    return tok == "" or (tok.isascii() and tok.isdigit() and len(tok) <= 12)


@dataclass(frozen=True)
class Kinds:
    """What each read column of a row holds: ``{field index: "number" | "integer"}``; other fields are not
    read (any text).  ``missing``: the tokens that mean "no value" in a number column (lower case)."""

    of: Mapping[int, str]
    missing: frozenset[str]

    def complete_ok(self, j: int, tok: str) -> bool:
        kind = self.of.get(j)
        if kind == "number":
            return number_ok(tok, self.missing)
        if kind == "integer":
            return integer_ok(tok)
        return True

    def start_ok(self, j: int, tok: str) -> bool:
        """``tok`` ends the file: a character cut in half there was decoded as U+FFFD (in UTF-16 even a
        digit is two bytes), so one U+FFFD at its end is not held against it."""
        if tok.endswith("\ufffd"):
            tok = tok[:-1]
        kind = self.of.get(j)
        if kind == "number":
            return number_start_ok(tok, self.missing)
        if kind == "integer":
            return integer_start_ok(tok)
        return True


_DECIMALS = re.compile(r"[+-]?\d*\.(\d*)")


def field_width(tok: str) -> int:
    """How wide a field is written: the decimals of a number with a decimal point, else its characters."""
    tok = tok.strip().strip('"').strip()
    m = _DECIMALS.match(tok)
    return len(m.group(1)) if m else len(tok)


def cut_row(fields: Sequence[str], nf: int, kinds: Kinds, last_fields_above: Callable[[], Iterable[str]]) -> bool:
    """Is ``fields`` (the split last line of a file that ends without a line end) a row cut off by the end
    of the file?  ``nf``: the fields of a row; ``last_fields_above()``: the last field of each row above
    (only asked for when the row has all its fields).  False for a complete row and for a malformed one."""
    k = len(fields)
    if k == 0 or k > nf:
        return False
    if not all(kinds.complete_ok(j, tok) for j, tok in enumerate(fields[:-1])):
        return False                                   # a bad complete field: malformed, not cut
    last = fields[-1]
    if k < nf:
        return kinds.start_ok(k - 1, last)
    if not kinds.complete_ok(k - 1, last):
        return kinds.start_ok(k - 1, last)             # e.g. '1e-': a value not complete yet
    shortest = min(map(field_width, last_fields_above()), default=None)
    return shortest is not None and field_width(last) < shortest


def tail_start(data: bytes) -> int:
    """Byte offset where the last line of ``data`` starts (after the last line end; UTF-16 with a BOM is
    searched in whole code units)."""
    if data[:2] in (b"\xff\xfe", b"\xfe\xff"):
        ends = (b"\n\x00", b"\r\x00") if data[:2] == b"\xff\xfe" else (b"\x00\n", b"\x00\r")
        i = 2 + (len(data) - 2) // 2 * 2 - 2
        while i >= 2:
            if data[i:i + 2] in ends:
                return i + 2
            i -= 2
        return 2
    start = max(data.rfind(b"\n"), data.rfind(b"\r")) + 1
    if start == 0 and data[:3] == b"\xef\xbb\xbf":
        start = 3
    return start


@dataclass(frozen=True)
class CutRow:
    """The last row of a text file, cut off by the end of the file and left out.

    file : the file (shown by its base name); line : its physical line (1-based); start : the byte offset
    where it starts; size : the file's size in bytes (where it ends); fields : the fields it has (the last
    one cut short); nf : the fields of a row; kept : the complete data rows before it.
    """

    file: str | None
    line: int
    start: int
    size: int
    fields: int
    nf: int
    kept: int

    @property
    def name(self) -> str:
        return display_name(self.file) or "the file"

    def what(self) -> str:
        if self.fields < self.nf:
            return (f"only {self.fields} of the row's {self.nf} fields are there, the last of them cut short "
                    f"({self.nf - self.fields} missing)")
        return f"that row has all its {self.nf} fields, but its last value is cut short"

    def warning(self) -> AnalysisWarning:
        rows = f"{self.kept} complete row{'s' if self.kept != 1 else ''}"
        return AnalysisWarning(CODE, (
            f"{self.name} is cut off in the middle of line {self.line}, at byte offset {self.size} (the end of "
            f"the file): {self.what()}. The incomplete row ({self.size - self.start} bytes from byte offset "
            f"{self.start}) was left out; the {rows} before it are analysed. Whatever was recorded after it "
            f"is not in the file."))

    def note(self) -> str:
        """For an error on what is left: where the file is cut."""
        return (f"the file is cut off in the middle of line {self.line} (byte offset {self.size}), and that "
                f"incomplete row was left out")

    def named_note(self) -> str:
        return f"{self.name} is cut off in the middle of line {self.line}, which was left out"


__all__ = ["CODE", "CutRow", "Kinds", "cut_row", "field_width", "tail_start", "number_ok", "integer_ok",
           "number_start_ok", "integer_start_ok"]
