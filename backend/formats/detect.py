"""One entry point for every input format: ``read_recording(paths, fmt="auto", **pairing)``.

Formats (``fmt``):

* ``"csv"`` — the open CSV session (one file holding both sensors), :mod:`backend.formats.open_csv`;
* ``"xsens-txt"`` — MT Manager text exports, one file per sensor, :mod:`backend.formats.xsens_txt`;
* ``"xsens-dot"`` — Xsens DOT CSV exports, one file per sensor, :mod:`backend.formats.xsens_dot`;
* ``"mtb"`` — MT Manager ``.mtb`` binary logs, :mod:`backend.formats.mtb` (written separately; see the
  hook below);
* ``"auto"`` — sniffed from each file's content (:func:`sniff`).  A file that looks like none of the
  Xsens formats is read as an open CSV, so its errors are the open CSV reader's precise ones.

``pairing`` holds the options of the per-sensor formats: ``thigh_id``, ``shank_id``, ``thigh``,
``shank`` (files) and ``rate_hz``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from backend.formats.errors import FormatError
from estimator.recording import Recording

FORMATS = ("auto", "csv", "xsens-txt", "xsens-dot", "mtb")
PAIRING_OPTIONS = ("thigh_id", "shank_id", "thigh", "shank", "rate_hz")
_OPTION_FLAGS = {"thigh_id": "--thigh-id", "shank_id": "--shank-id", "thigh": "--thigh", "shank": "--shank",
                 "rate_hz": "--rate"}
_SNIFF_BYTES = 8192


def _head(path: Any) -> bytes:
    try:
        with open(os.fspath(path), "rb") as fh:
            return fh.read(_SNIFF_BYTES)
    except FileNotFoundError:
        raise FormatError("no such file", file=str(path)) from None
    except IsADirectoryError:
        raise FormatError("is a directory, expected a file", file=str(path)) from None
    except OSError as exc:
        raise FormatError(f"cannot read the file ({exc.strerror or exc})", file=str(path)) from None


def sniff(path: Any) -> str:
    """The format of one file from its first bytes: "mtb", "xsens-txt", "xsens-dot" or "csv".

    * ``.mtb`` name, or the bytes start with the Xbus preamble and bus id ``FA FF`` → "mtb";
    * first non-blank line starts with ``//`` (MT Manager header), or the first line holds a
      ``PacketCounter`` field separated by tab, semicolon or space → "xsens-txt";
    * first line ``sep=…``, or a ``DeviceTag:`` / ``Measurement Mode:`` line, or a comma-separated
      ``PacketCounter,SampleTimeFine,Quat_W`` header → "xsens-dot";
    * anything else → "csv" (the open CSV reader then says precisely what is wrong).
    """
    head = _head(path)
    if str(path).lower().endswith(".mtb") or head[:2] == b"\xfa\xff":
        return "mtb"
    if head[:3] == b"\xef\xbb\xbf":
        head = head[3:]
    if head[:2] in (b"\xff\xfe", b"\xfe\xff"):
        try:
            text = head.decode("utf-16", errors="replace")
        except UnicodeDecodeError:        # pragma: no cover - errors="replace" does not raise
            return "csv"
        if "PacketCounter" not in text and "//" not in text:
            return "csv"                  # the open CSV reader refuses UTF-16 with its own message
    else:
        text = head.decode("utf-8", errors="replace")
    lines = [ln.strip("\r") for ln in text.replace("\r\n", "\n").replace("\r", "\n").split("\n")]
    nonblank = [ln for ln in lines if ln.strip()]
    if not nonblank:
        return "csv"
    first = nonblank[0].lstrip()
    if first.startswith("//"):
        return "xsens-txt"
    if first.lower().startswith("sep="):
        return "xsens-dot"
    for ln in nonblank[:40]:
        s = ln.strip()
        if s.startswith(("DeviceTag:", "Measurement Mode:")):
            return "xsens-dot"
        if s.startswith("PacketCounter"):
            if s.startswith("PacketCounter,SampleTimeFine,Quat_W") or ("FreeAcc_X" in s and "," in s
                                                                      and "\t" not in s):
                return "xsens-dot"
            return "xsens-txt"
    return "csv"


def _read_mtb(paths: list[str], pairing: dict[str, Any]) -> Recording:
    # ---- HOOK "mtb" --------------------------------------------------------------------------------
    # The .mtb (Xbus binary) reader is written separately in backend/formats/mtb.py.  It is imported
    # lazily so that everything else works before it exists.  Contract assumed here:
    #     read_mtb(paths: list[str] (one .mtb), *, thigh_id=None, shank_id=None, rate_hz=None) -> Recording
    # (an .mtb holds every sensor of the recording, so the thigh and shank are picked by device id).
    try:
        from backend.formats.mtb import read_mtb  # noqa: PLC0415 - lazy on purpose
    except ModuleNotFoundError as exc:
        if exc.name in ("backend.formats.mtb",):
            raise FormatError("mtb reader not available (backend/formats/mtb.py is not installed yet); "
                              "export the recording from MT Manager as text (.txt) instead",
                              file=paths[0] if paths else None) from None
        raise
    opts = {k: v for k, v in pairing.items() if v is not None and k in ("thigh_id", "shank_id", "rate_hz")}
    if pairing.get("thigh") is not None or pairing.get("shank") is not None:
        raise FormatError("--thigh/--shank name text-export files; an .mtb log holds all sensors: pick them "
                          "with --thigh-id/--shank-id")
    return read_mtb(list(paths), **opts)
    # ---- end of HOOK "mtb" -------------------------------------------------------------------------


def _at_most_two(paths: Sequence[str]) -> None:
    """A session is one file (an open CSV or an .mtb log) or two (the thigh's and the shank's export)."""
    if len(paths) > 2:
        names = ", ".join(Path(p).name for p in paths[:5]) + (", …" if len(paths) > 5 else "")
        raise FormatError(f"choose one file (an open CSV session or an .mtb log) or two files (the thigh's and "
                          f"the shank's Xsens export), not {len(paths)} ({names})")


def read_recording(paths: Sequence[str | os.PathLike], fmt: str = "auto", **pairing: Any) -> Recording:
    """Read a session from ``paths`` in format ``fmt`` (see the module docstring) into a Recording.

    ``pairing``: ``thigh_id``, ``shank_id`` (device ids), ``thigh``, ``shank`` (files), ``rate_hz``; they
    apply to the per-sensor Xsens formats only.  ``Recording.recorded_at`` is the start time the files
    state (:mod:`backend.formats.start_time`), None when they state none.  Raises :class:`FormatError` (or
    :class:`~estimator.recording.RecordingError` from the final plausibility check).
    """
    unknown = set(pairing) - set(PAIRING_OPTIONS)
    if unknown:
        raise TypeError(f"unknown pairing option(s): {', '.join(sorted(unknown))}")
    if fmt not in FORMATS:
        raise FormatError(f"unknown format {fmt!r}; expected one of {', '.join(FORMATS)}")
    paths = [os.fspath(p) for p in paths]
    given = {k: v for k, v in pairing.items() if v is not None}
    every = list(paths) + [os.fspath(given[k]) for k in ("thigh", "shank") if k in given
                           and os.fspath(given[k]) not in paths]
    if not every:
        raise FormatError("no input file")
    _at_most_two(every)
    if fmt == "auto":
        kinds = {p: sniff(p) for p in every}
        found = sorted(set(kinds.values()))
        if len(found) > 1:
            listing = "; ".join(f"{Path(p).name}: {k}" for p, k in list(kinds.items())[:4])
            raise FormatError(f"the input files are in different formats ({listing})")
        fmt = found[0]
    if fmt == "csv":
        if len(every) != 1:
            raise FormatError(f"an open CSV session holds both sensors in one file; got {len(every)} files "
                              f"(for Xsens exports use --format xsens-txt or xsens-dot)", file=every[1])
        if given:
            flags = ", ".join(_OPTION_FLAGS[k] for k in given)
            raise FormatError(f"{flags} appl{'ies' if len(given) == 1 else 'y'} to per-sensor Xsens exports; "
                              f"an open CSV session holds both sensors and its own time column", file=every[0])
        from backend.formats.open_csv import read_session_csv
        return read_session_csv(every[0])
    if fmt == "xsens-txt":
        from backend.formats.xsens_txt import read_xsens_txt_pair
        recording = read_xsens_txt_pair(paths, **pairing)
    elif fmt == "xsens-dot":
        from backend.formats.xsens_dot import read_xsens_dot_pair
        recording = read_xsens_dot_pair(paths, **pairing)
    else:
        recording = _read_mtb(every, pairing)
    return _with_start_time(recording, fmt, every)


def _with_start_time(recording: Recording, fmt: str, paths: Sequence[str]) -> Recording:
    """The recording with ``recorded_at`` from the files' headers (backend/formats/start_time.py), unless
    its reader set one already."""
    if recording.recorded_at is not None:
        return recording
    from backend.formats.start_time import start_time

    when = start_time(fmt, paths)
    return recording if when is None else replace(recording, recorded_at=when)


__all__ = ["read_recording", "sniff", "FORMATS"]


@dataclass(frozen=True)
class SensorFile:
    """What one per-sensor file holds, for a person choosing which sensor was on the thigh."""

    file: str             # the file's base name, as the user named it
    device_id: str | None
    rate_hz: float
    duration_s: float
    samples: int


@dataclass(frozen=True)
class SensorPairing:
    """The files of one upload and which is the thigh and which the shank, by the rule of the command line
    (:func:`backend.formats.xsens_pair.choose_pair`): device tags that name the segments ("Femur"/"Tibia",
    "RThigh"/"RShank") decide; anything less clear is the user's choice, never the file order.

    format : as :func:`sniff`; sensors : one per file for the per-sensor formats (empty for an open CSV or an
    .mtb log, which hold both sensors); thigh, shank : indices into ``sensors`` when the tags decide, else
    None; decided_by : "device tags" or None (ask the user).
    """

    format: str
    sensors: tuple[SensorFile, ...] = ()
    thigh: int | None = None
    shank: int | None = None
    decided_by: str | None = None


def describe_sensor_files(paths: Sequence[str | os.PathLike]) -> SensorPairing:
    """Read the files enough to say what each holds and how the command line would pair them.

    Raises :class:`FormatError` like :func:`read_recording` (files in different formats, unreadable ones)."""
    from backend.formats.xsens_dot import read_xsens_dot
    from backend.formats.xsens_pair import check_distinct, pair_by_segment_name
    from backend.formats.xsens_txt import read_xsens_txt

    paths = [os.fspath(p) for p in paths]
    if not paths:
        raise FormatError("no input file")
    _at_most_two(paths)
    kinds = {p: sniff(p) for p in paths}
    found = sorted(set(kinds.values()))
    if len(found) > 1:
        listing = "; ".join(f"{Path(p).name}: {k}" for p, k in list(kinds.items())[:4])
        raise FormatError(f"the input files are in different formats ({listing})")
    fmt = found[0]
    if fmt not in ("xsens-txt", "xsens-dot"):
        return SensorPairing(format=fmt)
    read = read_xsens_txt if fmt == "xsens-txt" else read_xsens_dot
    tables = [read(p, name=Path(p).name) for p in paths]
    if len(tables) == 2:
        check_distinct(*tables)
    sensors = tuple(SensorFile(file=t.name, device_id=t.device_id, rate_hz=float(t.rate_hz),
                               duration_s=float((t.clock[-1] - t.clock[0]) / t.ticks_per_sample / t.rate_hz)
                               if t.n else 0.0, samples=t.n) for t in tables)
    named = pair_by_segment_name(tables)
    if named is None:
        return SensorPairing(format=fmt, sensors=sensors)
    return SensorPairing(format=fmt, sensors=sensors, thigh=tables.index(named[0]), shank=tables.index(named[1]),
                         decided_by="device tags")
