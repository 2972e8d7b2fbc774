"""When a recording started, as its file states it: a timezone-aware datetime in UTC, or None.

Each format says it differently (see the Xsens reference, §8–§10):

* **Xsens DOT CSV** — the header line ``StartTime: ,2021-08-20_20:21:13_829 GMT+8`` (date, time,
  milliseconds, and the phone's time zone: ``GMT+8``, ``GMT-05:30``, ``UTC``, or an abbreviation such as
  ``CET``).  An abbreviation is read only when it names one offset (``CET``, ``CEST``, ``PDT``, …); an
  ambiguous one (``CST``, ``IST``, ``BST``) or an unknown one gives None rather than a wrong hour.
* **MT Manager text export** — the ``UTC_*`` columns of the first sample when ``UTC_Valid`` says the UTC
  time is valid (bit 2, 0x04: an MTi with a GNSS or a synchronised clock; an MTw writes them empty), else a
  ``// Start Time:`` header value that carries its offset (ISO 8601, or the DOT form above).  MT Manager
  4.x writes ``// Start Time: Unknown``; 2019 and later write no start time: None.
* **MT Manager .mtb log** — the Configuration message's date (``YYYYMMDD``) and time (``HHMMSScc``), the
  recording PC's clock when the log started.  The log does not say the PC's time zone, so the time is read
  as the local time of the machine reading it (as ``genulab report --date`` reads a time without offset):
  right when genulab runs in the clinic's time zone.  An all-zero or malformed field gives None.
* **open CSV session** — it has no start time: None.

For a pair of per-sensor files the earlier of the two start times is the session's.  Nothing here raises
for a start time it cannot read: a missing date never stops an analysis.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable
from datetime import UTC, datetime, timedelta, timezone
from pathlib import Path

_HEAD_BYTES = 65536

# abbreviations that name one UTC offset (hours); ambiguous ones (CST: China/US Central, IST: India/Ireland/
# Israel, BST: British Summer/Bangladesh) are left out on purpose
ZONE_OFFSETS_H = {
    "UTC": 0, "GMT": 0, "Z": 0, "WET": 0, "WEST": 1, "CET": 1, "CEST": 2, "MET": 1, "MEST": 2, "EET": 2,
    "EEST": 3, "MSK": 3, "GST": 4, "PKT": 5, "ICT": 7, "WIB": 7, "HKT": 8, "SGT": 8, "AWST": 8, "JST": 9,
    "KST": 9, "ACST": 9.5, "ACDT": 10.5, "AEST": 10, "AEDT": 11, "NZST": 12, "NZDT": 13, "NST": -3.5,
    "NDT": -2.5, "AST": -4, "ADT": -3, "EST": -5, "EDT": -4, "CDT": -5, "MST": -7, "MDT": -6, "PST": -8,
    "PDT": -7, "AKST": -9, "AKDT": -8, "HST": -10, "BRT": -3, "ART": -3,
}

_DOT_TIME = re.compile(r"(\d{4})-(\d{1,2})-(\d{1,2})[_T ](\d{1,2}):(\d{2}):(\d{2})(?:[_.,](\d{1,6}))?\s*(.*)$")
_OFFSET = re.compile(r"(?:(?:GMT|UTC)\s*)?([+-])(\d{1,2})(?::?(\d{2}))?$", re.IGNORECASE)


def zone_of(text: str) -> timezone | None:
    """The fixed offset a zone text names (``GMT+8``, ``UTC-05:30``, ``+0100``, ``CET``, ``UTC``), or None."""
    t = text.strip()
    if not t:
        return None
    m = _OFFSET.fullmatch(t)
    if m:
        hours, minutes = int(m.group(2)), int(m.group(3) or 0)
        if hours > 14 or minutes >= 60:
            return None
        delta = timedelta(hours=hours, minutes=minutes)
        return timezone(-delta if m.group(1) == "-" else delta)
    hours = ZONE_OFFSETS_H.get(t.upper())
    return None if hours is None else timezone(timedelta(hours=hours))


def parse_stamp(text: str) -> datetime | None:
    """``2021-08-20_20:21:13_829 GMT+8`` (the DOT form) or an ISO 8601 time with its offset → UTC; None
    when there is no date, no zone, or the zone is ambiguous."""
    t = text.strip().strip(",").strip()
    m = _DOT_TIME.match(t)
    if m:
        y, mo, d, h, mi, s = (int(g) for g in m.groups()[:6])
        frac = m.group(7) or ""
        zone = zone_of(m.group(8))
        if zone is None:
            return None
        try:
            local = datetime(y, mo, d, h, mi, s, int(frac.ljust(6, "0")[:6]) if frac else 0, tzinfo=zone)
        except ValueError:
            return None
        return local.astimezone(UTC)
    try:
        dt = datetime.fromisoformat(t)
    except ValueError:
        return None
    return dt.astimezone(UTC) if dt.utcoffset() is not None else None


def _text_head(path: str) -> str:
    try:
        with open(path, "rb") as fh:
            data = fh.read(_HEAD_BYTES)
    except OSError:
        return ""
    if data[:2] in (b"\xff\xfe", b"\xfe\xff"):
        return data.decode("utf-16", errors="replace")
    return data.decode("utf-8-sig", errors="replace")


def dot_start_time(path: str | os.PathLike) -> datetime | None:
    """The ``StartTime`` header line of an Xsens DOT CSV export, in UTC (None if absent or unreadable)."""
    for line in _text_head(os.fspath(path)).splitlines()[:40]:
        key, _, value = line.partition(":")
        if key.strip().lower() == "starttime":
            return parse_stamp(value)
        if key.strip().startswith("PacketCounter"):
            break
    return None


def _utc_columns(header: list[str], row: list[str]) -> datetime | None:
    col = {name.strip(): i for i, name in enumerate(header)}
    need = ("UTC_Year", "UTC_Month", "UTC_Day", "UTC_Hour", "UTC_Minute", "UTC_Second", "UTC_Valid")
    if not all(k in col for k in need) or len(row) < len(header):
        return None
    try:
        valid = int(float(row[col["UTC_Valid"]]))
        y, mo, d, h, mi, s = (int(float(row[col[k]])) for k in need[:6])
        nano = int(float(row[col["UTC_Nano"]])) if "UTC_Nano" in col and row[col["UTC_Nano"]].strip() else 0
        if not valid & 0x04 or y < 1980:
            return None
        return datetime(y, mo, d, h, mi, s, tzinfo=UTC) + timedelta(microseconds=nano // 1000)
    except (ValueError, OverflowError):
        return None


def txt_start_time(path: str | os.PathLike) -> datetime | None:
    """An MT Manager text export's start: the first sample's valid ``UTC_*`` time, else a ``// Start Time``
    header that names its offset; None otherwise."""
    from backend.formats.xsens_txt import _delimiter

    lines = _text_head(os.fspath(path)).splitlines()
    header_value = None
    for i, line in enumerate(lines):
        s = line.strip()
        if not s:
            continue
        if s.startswith("//"):
            key, _, value = s[2:].partition(":")
            if key.strip().lower() == "start time":
                header_value = value.strip()
            continue
        delim = _delimiter(line)
        names = line.rstrip("\r").split(delim)
        first = next((ln for ln in lines[i + 1:] if ln.strip()), None)
        if first is not None:
            found = _utc_columns(names, first.rstrip("\r").split(delim))
            if found is not None:
                return found
        break
    if header_value and header_value.lower() != "unknown":
        return parse_stamp(header_value)
    return None


def mtb_start_time(path: str | os.PathLike) -> datetime | None:
    """The .mtb Configuration's date and time, read as this machine's local time, in UTC (see the module
    docstring); None when the log has no Configuration or its fields are zero or malformed."""
    from backend.devices.xbus import BID_MASTER, MID, XbusError, decode_configuration, scan

    try:
        with open(os.fspath(path), "rb") as fh:
            data = fh.read(_HEAD_BYTES)
    except OSError:
        return None
    for m in scan(data).messages:
        if m.mid == MID.CONFIGURATION and m.bid == BID_MASTER and m.payload:
            try:
                cfg = decode_configuration(m.payload)
            except XbusError:
                return None
            return configuration_time(cfg.date, cfg.time)
    return None


def configuration_time(date: str, time: str) -> datetime | None:
    """``YYYYMMDD`` and ``HHMMSScc`` (cc: hundredths) as this machine's local time, in UTC; None if zero or
    malformed."""
    if not (re.fullmatch(r"\d{8}", date or "") and re.fullmatch(r"\d{8}", time or "")) or date == "00000000":
        return None
    try:
        local = datetime(int(date[:4]), int(date[4:6]), int(date[6:]), int(time[:2]), int(time[2:4]),
                         int(time[4:6]), int(time[6:]) * 10000)
    except ValueError:
        return None
    return local.astimezone().astimezone(UTC)


_BY_FORMAT = {"xsens-dot": dot_start_time, "xsens-txt": txt_start_time, "mtb": mtb_start_time}


def start_time(fmt: str, paths: Iterable[str | os.PathLike]) -> datetime | None:
    """The recording's start for files of format ``fmt`` (as :func:`backend.formats.detect.sniff` names
    it): the earliest start any of them states, or None."""
    read = _BY_FORMAT.get(fmt)
    if read is None:
        return None
    found = [t for t in (read(Path(p)) for p in paths) if t is not None]
    return min(found) if found else None


__all__ = ["start_time", "dot_start_time", "txt_start_time", "mtb_start_time", "parse_stamp", "zone_of"]
