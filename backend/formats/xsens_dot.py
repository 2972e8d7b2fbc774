"""Xsens DOT CSV exports, in either of the two DOT app modes that genulab can use.

* **"Inertial data Mode - Rate Quantities"** (the better one for genulab): the calibrated accelerometer
  ``Acc_X/Y/Z`` (specific force, m/s², sensor frame) and gyroscope ``Gyr_X/Y/Z`` (**deg/s**, sensor frame;
  converted to rad/s here), plus the magnetometer, which genulab does not use.  These are exactly the
  inputs the estimator wants; holes ≤ 100 ms are filled linearly.
* **"Sensor fusion Mode - Extended (Quaternion)"**: the file does not hold the raw accelerometer and
  gyroscope but the orientation quaternion of the DOT's sensor-fusion filter and the *free acceleration*
  (gravity removed, in the earth frame).  genulab needs specific force and angular rate in the sensor
  frame, so they are reconstructed (below).

The mode is recognised from the columns (``Quat_W`` … or ``Acc_X`` …), not from the ``Measurement Mode``
line, whose wording changes between app versions.

Conventions (Xsens DOT user manual §4.1–4.2, the same as for the MTw in the Xsens format reference §9.4):

* ``Quat_W, Quat_X, Quat_Y, Quat_Z`` is a unit Hamilton quaternion, scalar first, ``q = q_L_S``: it rotates
  sensor-frame vectors into the local earth frame L, ``v_L = R(q)·v_S``; L is East-North-Up (z up).
* ``FreeAcc_X/Y/Z`` (m/s²) is the acceleration in L with the local gravity deducted:
  ``a_free = R(q)·f_S − g·e_z``, where ``f_S`` is the specific force an accelerometer measures (+g up at
  rest) and ``e_z = (0, 0, 1)`` the up axis of L.
* ``SampleTimeFine`` is the device clock in µs (wraps at 2³²; after the app's sync the clocks of all
  sensors agree); ``PacketCounter`` counts samples (gaps = dropped packets).

Reconstruction, per sample i on the uniform sample grid (holes ≤ 100 ms filled first: the quaternion by
slerp — a constant rate across the hole — the free acceleration linearly):

* specific force   ``f_S[i] = R(q[i])ᵀ · (a_free[i] + g·e_z)``  with g = 9.81 m/s² (genulab's value; the
  DOT's own local-gravity constant is not published in the export — an offset of a few mm/s² at most);
* angular rate     ``ω_S[i] = log(q[i-1]* ⊗ q[i+1]) / (2Δt)``  (central difference; ``log`` = rotation
  vector of the short rotation).  With ``q(t+τ) = q(t) ⊗ exp(ω_S τ / 2)`` for a body-frame rate ``ω_S``,
  ``q[i-1]* ⊗ q[i+1]`` is exactly the rotation over 2Δt, expressed in the sensor frame, so a constant rate
  comes back exactly and a varying one with an error O(Δt²·ω̈).  The first and last samples use the
  one-sided difference over Δt.

Limits: the reconstructed gyro is the derivative of the *filtered* orientation, so it carries the
filter's corrections and is smoothed by it; at 60 Hz a rotation faster than π per 2Δt (94 rad/s) cannot
be represented.  Both are far from knee motion, but the result is not a raw gyro.

Pairing two sensors: by SampleTimeFine (the synchronised clock), not by PacketCounter — the two counters
of one recording may be offset (the real example pair: the thigh's packet 1 is the shank's packet 2).  The
files must say ``SyncStatus: Synced``.

A file cut short (the DOT app writes no line end after the last row, so a row is cut only when what is there
is the start of a row: :mod:`backend.formats.truncation`) keeps its complete rows; the cut one is left out
with a warning ``input_truncated``.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

from backend.formats.errors import FormatError
from backend.formats.truncation import CutRow, Kinds, cut_row, tail_start
from backend.formats.xsens_pair import (
    SensorTable,
    check_rate,
    choose_pair,
    decode_text,
    linear_fill,
    load_bytes,
    pair_tables,
    short,
    split_acc_gyr,
    unwrap_clock,
)
from estimator import quaternion as quat
from estimator.recording import GRAVITY, Recording

KIND = "Xsens DOT CSV"
WHAT = "an Xsens DOT CSV export"
QUAT = ("Quat_W", "Quat_X", "Quat_Y", "Quat_Z")
FREE_ACC = ("FreeAcc_X", "FreeAcc_Y", "FreeAcc_Z")
STF_HZ = 1_000_000.0           # DOT SampleTimeFine: µs
WRAP = 1 << 32                 # DOT PacketCounter and SampleTimeFine are u32
_MISSING = frozenset({"", "nan", "-nan", "+nan"})
_RATE_RE = re.compile(r"\d+(?:\.\d*)?")
UP = np.array([0.0, 0.0, 1.0])
ACC = ("Acc_X", "Acc_Y", "Acc_Z")
GYR = ("Gyr_X", "Gyr_Y", "Gyr_Z")
DEG = math.pi / 180.0


# ----------------------------------------------------------------------------------------------------
# reconstruction (pure functions over arrays)
# ----------------------------------------------------------------------------------------------------

def specific_force(q_l_s: np.ndarray, free_acc_l: np.ndarray, g: float = GRAVITY) -> np.ndarray:
    """Specific force in the sensor frame, (N, 3) m/s²: ``R(q)ᵀ (a_free + g e_z)``.

    ``q_l_s`` (N, 4) scalar-first maps sensor to earth (ENU) coordinates; ``free_acc_l`` (N, 3) m/s² is
    the earth-frame acceleration without gravity.
    """
    return quat.rotate(quat.conjugate(q_l_s), np.asarray(free_acc_l, float) + g * UP)


def angular_rate(q_l_s: np.ndarray, dt: float) -> np.ndarray:
    """Angular rate in the sensor frame, (N, 3) rad/s, from orientations ``q_l_s`` (N, 4) sampled every
    ``dt`` s: central differences ``log(q[i-1]* ⊗ q[i+1]) / 2dt``, one-sided at the two ends."""
    q = quat.normalize(np.asarray(q_l_s, float))
    n = q.shape[0]
    w = np.zeros((n, 3))
    if n < 2:
        return w
    if n > 2:
        w[1:-1] = quat.to_rotvec(quat.multiply(quat.conjugate(q[:-2]), q[2:])) / (2.0 * dt)
    w[0] = quat.to_rotvec(quat.multiply(quat.conjugate(q[0]), q[1])) / dt
    w[-1] = quat.to_rotvec(quat.multiply(quat.conjugate(q[-2]), q[-1])) / dt
    return w


def slerp_fill(known: np.ndarray, values: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Fill the DOT columns (quaternion 0–3, free acceleration 4–6) on ``grid`` from the samples at
    ``known``: the quaternion by slerp between its neighbours (nearest at the ends), the rest linearly."""
    out = np.empty((grid.size, values.shape[1]))
    for j in range(4, values.shape[1]):
        ok = np.isfinite(values[:, j])
        out[:, j] = np.interp(grid, known[ok], values[ok, j])
    q = quat.normalize(values[:, :4])
    k = np.searchsorted(known, grid, side="right") - 1          # the known sample at or before each point
    k = np.clip(k, 0, known.size - 1)
    k1 = np.clip(k + 1, 0, known.size - 1)
    span = (known[k1] - known[k]).astype(float)
    frac = np.where(span > 0, (grid - known[k]) / np.where(span > 0, span, 1.0), 0.0)
    frac = np.clip(frac, 0.0, 1.0)
    rel = quat.to_rotvec(quat.multiply(quat.conjugate(q[k]), q[k1]))  # short way
    out[:, :4] = quat.multiply(q[k], quat.from_rotvec(frac[:, None] * rel))
    return out


def dot_to_imu(values: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Complete DOT columns (N, 7) = quaternion + free acceleration → (specific force, angular rate)."""
    q = quat.normalize(values[:, :4])
    return specific_force(q, values[:, 4:7]), angular_rate(q, 1.0 / rate_hz)


# ----------------------------------------------------------------------------------------------------
# reading
# ----------------------------------------------------------------------------------------------------

def _floats(cells: list[str], lines: list[int], name: str, col: str) -> np.ndarray:
    try:
        arr = np.array(cells, dtype=float)
    except ValueError:
        arr = None
    if arr is None:
        arr = np.empty(len(cells))
        for r, c in enumerate(cells):
            tok = c.strip()
            if tok.lower() in _MISSING:
                arr[r] = math.nan
                continue
            try:
                if "_" in tok or not tok.isascii():
                    raise ValueError
                arr[r] = float(tok)
            except ValueError:
                raise FormatError(f"not a number: {short(tok, 24)!r}", file=name, line=lines[r],
                                  column=col) from None
    bad = np.flatnonzero(np.isinf(arr))
    if bad.size:
        raise FormatError("infinite value", file=name, line=lines[bad[0]], column=col)
    return arr


def _ints(cells: list[str], lines: list[int], name: str, col: str) -> np.ndarray:
    out = np.empty(len(cells), np.int64)
    for r, c in enumerate(cells):
        tok = c.strip()
        if not (tok.isascii() and tok.isdigit() and len(tok) <= 12):
            what = "has no value" if not tok or tok.lower() in _MISSING else \
                f"is not a whole number: {short(tok, 24)!r}"
            raise FormatError(f"{col} {what} (every row needs one)" if "no value" in what else f"{col} {what}",
                              file=name, line=lines[r], column=col)
        out[r] = int(tok)
    return out


def _find_column_header(lines: list[str], name: str) -> tuple[str, dict[str, str], int]:
    """(delimiter, header key → value, index of the column-header line) from the lines before the column
    header (a first ``sep=`` line sets the delimiter)."""
    delim = ","
    header: dict[str, str] = {}
    h = None
    for i, ln in enumerate(lines[:200]):
        s = ln.strip()
        if i == 0 and s.lower().startswith("sep=") and len(s) >= 5:
            delim = s[4]
            continue
        if s.split(delim, 1)[0].strip() == "PacketCounter":
            h = i
            break
        if delim in s:
            k, v = s.split(delim, 1)
            header.setdefault(k.strip().rstrip(":").strip(), v.strip())
    if h is None:
        if {"DeviceTag", "OutputRate", "Measurement Mode", "SyncStatus"} & set(header):
            raise FormatError("the file ends before the column header (PacketCounter, SampleTimeFine, "
                              "Quat_W, …): truncated?", file=name, line=len(lines))
        raise FormatError(f"not {WHAT}: no column header with PacketCounter, SampleTimeFine, Quat_W, …",
                          file=name, line=1)
    return delim, header, h


def _columns(header_line: str, delim: str, header: dict[str, str], h: int,
             name: str) -> tuple[int, dict[str, int], bool, tuple[str, ...]]:
    """(number of fields, column → field index, rate-quantities mode?, the signal columns of the mode);
    refused when a column of the mode is missing."""
    names = [f.strip() for f in header_line.split(delim)]
    while names and not names[-1]:
        names.pop()
    where = {nm: i for i, nm in reversed(list(enumerate(names)))}
    # the sensor-fusion mode if the file has a quaternion column, else rate quantities (raw inertial data)
    rate_quantities = not any(c in where for c in QUAT)
    signal_cols = ACC + GYR if rate_quantities else QUAT + FREE_ACC
    need = ("PacketCounter", "SampleTimeFine") + signal_cols
    missing = [c for c in need if c not in where]
    if missing:
        mode = header.get("Measurement Mode")
        raise FormatError(f"missing column{'s' if len(missing) > 1 else ''} {', '.join(missing)}"
                          + (f" (measurement mode {mode!r})" if mode else "")
                          + "; genulab reads DOT recordings made in 'Inertial data Mode - Rate Quantities' "
                            "(PacketCounter, SampleTimeFine, Acc_X..Z, Gyr_X..Z) or in 'Sensor fusion Mode - "
                            "Extended (Quaternion)' (PacketCounter, SampleTimeFine, Quat_W..Z, FreeAcc_X..Z)",
                          file=name, line=h + 1)
    return len(names), where, rate_quantities, signal_cols


def _cut_last_row(lines: list[str], h: int, end: int, delim: str, nf: int, where: dict[str, int],
                  signal_cols: tuple[str, ...], data: bytes, name: str) -> CutRow | None:
    """The last data row when the file is cut off in its middle (no line end after it, and what is there is
    the start of a row: :func:`backend.formats.truncation.cut_row`), else None."""
    if not (end == len(lines) and end > h + 1):       # no line end after the last row: it may be cut
        return None
    kinds = Kinds({**{where[c]: "integer" for c in ("PacketCounter", "SampleTimeFine")},
                   **{where[c]: "number" for c in signal_cols}}, _MISSING)

    def last_fields_above() -> Iterator[str]:
        return (ln.split(delim, nf)[nf - 1] for ln in lines[h + 1: end - 1] if ln.count(delim) >= nf - 1)

    fields = lines[end - 1].split(delim)
    if cut_row(fields, nf, kinds, last_fields_above):
        return CutRow(name, end, tail_start(data), len(data), len(fields), nf, end - 1 - (h + 1))
    return None


def _split_rows(lines: list[str], h: int, end: int, delim: str, nf: int,
                name: str) -> tuple[list[list[str]], list[int]]:
    """The data rows ``lines[h + 1: end]`` split into fields, and their line numbers; a blank row or one with
    the wrong number of fields is refused (extra empty fields at the end are dropped)."""
    rows, row_lines = [], []
    for i in range(h + 1, end):
        ln = lines[i]
        if not ln.strip():
            raise FormatError("blank line inside the data", file=name, line=i + 1)
        f = ln.split(delim)
        if len(f) != nf:
            if len(f) > nf and not any(x.strip() for x in f[nf:]):
                f = f[:nf]
            else:
                raise FormatError(f"row has {len(f)} fields, the column header (line {h + 1}) has {nf}",
                                  file=name, line=i + 1)
        rows.append(f)
        row_lines.append(i + 1)
    return rows, row_lines


def _check_unit_quaternions(values: np.ndarray, lines_arr: np.ndarray, name: str) -> None:
    qn = np.linalg.norm(values[:, :4], axis=1)
    bad = np.flatnonzero(np.isfinite(qn) & (np.abs(qn - 1.0) > 0.01))
    if bad.size:
        raise FormatError(f"the quaternion is not a unit quaternion (norm {qn[bad[0]]:.4g})", file=name,
                          line=int(lines_arr[bad[0]]), column="Quat_W")


def _rate(stf: np.ndarray, pc: np.ndarray, header: dict[str, str], rate_hz: float | None,
          name: str) -> tuple[float, float, str]:
    """(SampleTimeFine ticks per packet, rate Hz, where from): the median step, checked against the header's
    OutputRate and the given rate."""
    ticks = float(np.median(np.diff(stf) / np.diff(pc)))
    rate = STF_HZ / ticks
    source_txt = "SampleTimeFine steps"
    out_rate = header.get("OutputRate")
    if out_rate:
        m = _RATE_RE.search(out_rate)
        if m and abs(float(m.group(0)) - rate) > 0.01 * rate:
            raise FormatError(f"SampleTimeFine steps give {rate:.4g} Hz but the header says OutputRate "
                              f"{out_rate}", file=name)
    if rate_hz is not None and abs(float(rate_hz) - rate) > 0.01 * rate:
        raise FormatError(f"the file's rate is {rate:.6g} Hz ({source_txt}), but {float(rate_hz):.6g} Hz "
                          f"was given (--rate); leave --rate out", file=name)
    check_rate(rate, name, source_txt)
    return ticks, rate, source_txt


def _check_synced(header: dict[str, str], lines: list[str], name: str) -> None:
    sync = header.get("SyncStatus")
    if sync is not None and sync.strip().lower() != "synced":
        raise FormatError(f"SyncStatus is {sync!r}: the sensors were not synchronised, so their clocks "
                          f"cannot be matched; synchronise the DOTs in the Xsens DOT app before recording",
                          file=name, line=_line_of(lines, "SyncStatus"))


def read_xsens_dot(source: str | os.PathLike | bytes, *, name: str | None = None,
                   rate_hz: float | None = None) -> SensorTable:
    """Read one Xsens DOT CSV into a :class:`~backend.formats.xsens_pair.SensorTable` (values: specific force
    and angular rate in rad/s for a rate-quantities file, quaternion w,x,y,z and free acceleration for a
    sensor-fusion file; NaN = missing; clock: SampleTimeFine µs; id: the DeviceTag).

    The rate is the median SampleTimeFine step per packet (the device clock; ``OutputRate`` must agree
    within 1 %).  ``rate_hz``, if given, must agree too.
    """
    data, name = load_bytes(source, name)
    text = decode_text(data, name, WHAT)
    if not text.strip():
        raise FormatError("the file is empty", file=name)
    lines = text.split("\n")
    delim, header, h = _find_column_header(lines, name)
    nf, where, rate_quantities, signal_cols = _columns(lines[h], delim, header, h, name)
    end = len(lines)
    while end > h + 1 and not lines[end - 1].strip():
        end -= 1
    cut = _cut_last_row(lines, h, end, delim, nf, where, signal_cols, data, name)
    if cut is not None:
        end -= 1
    rows, row_lines = _split_rows(lines, h, end, delim, nf, name)
    if len(rows) < 2:
        if cut is not None:
            raise FormatError(f"fewer than 2 complete data rows after the column header: {cut.note()}; there "
                              f"is too little left to analyse", file=name, line=cut.line)
        raise FormatError("fewer than 2 data rows after the column header (truncated?)", file=name,
                          line=h + 1)
    cols = list(zip(*rows, strict=True))
    lines_arr = np.asarray(row_lines, np.int64)
    pc = unwrap_clock(_ints(list(cols[where["PacketCounter"]]), row_lines, name, "PacketCounter"), WRAP,
                      lines_arr, name, "PacketCounter")
    stf = unwrap_clock(_ints(list(cols[where["SampleTimeFine"]]), row_lines, name, "SampleTimeFine"), WRAP,
                       lines_arr, name, "SampleTimeFine")
    values = np.column_stack([_floats(list(cols[where[c]]), row_lines, name, c) for c in signal_cols])
    if rate_quantities:
        values[:, 3:6] *= DEG  # the DOT writes the gyroscope in deg/s
    else:
        _check_unit_quaternions(values, lines_arr, name)
    ticks, rate, source_txt = _rate(stf, pc, header, rate_hz, name)
    _check_synced(header, lines, name)
    tag = header.get("DeviceTag") or None
    ids = tuple(sorted({x.lower() for x in (tag, header.get("DeviceAddress")) if x}))
    common = dict(name=name, device_id=tag, kind=KIND, clock=stf, clock_wrap=WRAP, ticks_per_sample=ticks,
                  counter=pc, counter_wrap=WRAP, rate_hz=rate, rate_source=source_txt, values=values,
                  lines=lines_arr, header=header, ids=ids, cut=cut,
                  warnings=[cut.warning()] if cut is not None else [])
    if rate_quantities:
        return SensorTable(**common, fill=linear_fill, to_imu=split_acc_gyr, signals=("Acc", "Gyr"))
    return SensorTable(**common, fill=slerp_fill, to_imu=dot_to_imu, column_groups=(0, 0, 0, 0, 1, 2, 3),
                       signals=("Quat", "FreeAcc"))


def _line_of(lines: list[str], key: str) -> int | None:
    for i, ln in enumerate(lines[:200]):
        if ln.startswith(key):
            return i + 1
    return None


def read_xsens_dot_pair(files: Sequence[Any] = (), thigh_id: str | None = None, shank_id: str | None = None,
                        thigh: Any = None, shank: Any = None, rate_hz: float | None = None) -> Recording:
    """Read a thigh and a shank Xsens DOT CSV into one :class:`~estimator.recording.Recording`.

    Sensors are picked by DeviceTag (``thigh_id``/``shank_id``) or given as files; samples are matched on
    the synchronised SampleTimeFine clock, holes ≤ 100 ms are filled (linearly; a quaternion by slerp), and
    for a sensor-fusion file specific force and angular rate are reconstructed (see the module docstring).
    """
    t, s = choose_pair(files, lambda f: read_xsens_dot(f, rate_hz=rate_hz), thigh_id=thigh_id,
                       shank_id=shank_id, thigh=thigh, shank=shank, kind="Xsens DOT")
    return pair_tables(t, s)


__all__ = ["read_xsens_dot", "read_xsens_dot_pair", "specific_force", "angular_rate", "slerp_fill",
           "dot_to_imu"]
