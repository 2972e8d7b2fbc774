"""Uploads becoming sessions: the readers' messages in an API upload's words, parsing the staged files,
storing a session with its verbatim files and a queued analysis (the caller commits, then enqueues)."""

from __future__ import annotations

import logging
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from datetime import datetime

from sqlalchemy.orm import Session

from backend.db.models import Analysis, RecordingSession, utcnow
from backend.formats.errors import FormatError
from backend.services import upload_store
from backend.services.staging import StagedFile
from estimator.recording import Recording, RecordingError
from estimator.warning_codes import AnalysisWarning

log = logging.getLogger("genulab.jobs")


# CLI flag names in reader and recorder messages → the API's field names (uploads and live captures)
_FLAG_TO_FIELD = {"--thigh-id": "thigh_id", "--shank-id": "shank_id", "--rate": "rate_hz",
                  "--thigh": "thigh_id", "--shank": "shank_id", "--port2": "port2", "--port": "port",
                  "--kind": "kind"}


class UploadRejected(ValueError):
    """The upload cannot become a session; the message names the file, line or field."""


# The readers' advice that only the command line can follow → what an API upload can do (issue 15.14).  An
# upload (POST /api/patients/{id}/sessions, /api/recordings/inspect) has the files, side, task, thigh_id and
# shank_id: its format is always detected from the content (no --format), its files are not named thigh and
# shank (no --thigh/--shank FILE), and it cannot give a sampling rate (no --rate).  Applied before the flag
# renaming below; the command line keeps the readers' own words.
_UPLOAD_ADVICE = (
    (r"\s*\(for Xsens exports use --format xsens-txt or xsens-dot\)",
     " (Xsens exports are recognised from their header lines: upload the MT Manager .txt or Xsens DOT .csv "
     "files as they were exported)"),
    (r"; use --format mtb\b", "; upload an .mtb log as it was recorded (its format is recognised from the "
                               "content)"),
    (r"--thigh-id ID --shank-id ID, or --thigh FILE --shank FILE",
     "give thigh_id and shank_id, the device ids of the two sensors"),
    (r"; on the command line --thigh-id/--shank-id\b", ""),
    (r"give the rate \(rate_hz / --rate\)",
     "an upload cannot give the rate; export the recording from MT Manager as text files, which state it"),
    (r"give it with --rate HZ \(the rate set in MT Manager, e\.g\. 100\)",
     "an upload cannot give the rate; export the files again from MT Manager with SampleTimeFine or the "
     "Update Rate header"),
    (r"use --format [\w-]+", "upload the files as the device software wrote them (the format is recognised "
                              "from the content)"),
)


def api_message(text: str) -> str:
    """A reader's or recorder's message with the command line's flags named as the API's fields."""
    for flag, field in _FLAG_TO_FIELD.items():
        text = re.sub(re.escape(flag) + r"(?![\w-])", field, text)
    return text


def upload_message(exc: Exception, staging_dirs: set[str]) -> str:
    """A reader's message for an API upload: the files named as the client named them, the command line's
    advice replaced by what an upload can do, its flags named as the upload's fields."""
    text = str(exc)
    for d in staging_dirs:           # name the file as the client named it, not where it was staged
        text = text.replace(d + os.sep, "")
    for cli, api in _UPLOAD_ADVICE:
        text = re.sub(cli, api, text)
    return api_message(text)


def warning_dicts(warnings: Iterable | None) -> list[dict]:
    """``[{"code", "text"}]``, each pair once and in order, of :class:`AnalysisWarning`s or of stored
    warnings: ``{"code", "text"}`` dicts, or a plain string (a row written before warnings had codes, e.g.
    by an older worker still running during an upgrade) as code ``note``.  Unknown codes are kept as
    they are (the dashboard and the report show them as a note)."""
    out: list[dict] = []
    seen: set[tuple[str, str]] = set()
    for w in warnings or ():
        if isinstance(w, AnalysisWarning):
            pair = (w.code, w.text)
        elif isinstance(w, Mapping):
            pair = (str(w.get("code") or "note"), str(w.get("text") or ""))
        else:
            pair = ("note", str(w))
        if pair not in seen:
            seen.add(pair)
            out.append({"code": pair[0], "text": pair[1]})
    return out


def parse_staged(files: Sequence[StagedFile], *, thigh_id: str | None = None,
                 shank_id: str | None = None) -> tuple[str, Recording]:
    """(format, Recording) of staged upload files; :class:`UploadRejected` with the reader's message."""
    from backend.formats.detect import read_recording, sniff

    if not files:
        raise UploadRejected("files: no file uploaded")
    staging_dirs = {str(f.path.parent) for f in files}
    try:
        fmt = sniff(files[0].path)
        # device ids pick the sensors in per-sensor formats; for an open CSV they are only labels
        pairing = ({"thigh_id": thigh_id or None, "shank_id": shank_id or None} if fmt != "csv" else {})
        recording = read_recording([f.path for f in files], fmt="auto", **pairing)
    except (FormatError, RecordingError) as exc:
        raise UploadRejected(upload_message(exc, staging_dirs)) from None
    return fmt, recording


def create_session(db: Session, *, clinic_id: int, patient_id: int, user_id: int | None, fmt: str,
                   recording: Recording, side: str, task: str, files: Sequence[StagedFile],
                   thigh_id: str | None, shank_id: str | None, recorded_at: datetime | None) -> Analysis:
    """Add the session, its verbatim files and a queued analysis to ``db`` (the caller commits, then
    enqueues the returned analysis' id).  ``recorded_at``: the time the client gave, else the start time
    the files state (``recording.recorded_at``), else None (the session then shows its upload time)."""
    sess = RecordingSession(
        clinic_id=clinic_id, patient_id=patient_id, format=fmt, side=side, task=task, thigh_id=thigh_id,
        shank_id=shank_id, sampling_rate_hz=float(recording.rate_hz), duration_s=float(recording.duration_s),
        n_samples=int(recording.n_samples), recorded_at=recorded_at or recording.recorded_at,
        uploaded_by=user_id,
        source=str(recording.source)[:500], parse_warnings=warning_dicts(recording.warnings))
    db.add(sess)
    db.flush()
    for i, f in enumerate(files):
        upload_store.store_file(db, session_id=sess.id, position=i, filename=f.filename, path=f.path)
    analysis = Analysis(session_id=sess.id, status="queued", stage="queued", enqueued_at=utcnow())
    db.add(analysis)
    db.flush()
    return analysis


def request_reanalysis(db: Session, session_id: int) -> Analysis:
    """A new queued analysis of the session; the current result stays until the new one is done."""
    analysis = Analysis(session_id=session_id, status="queued", stage="queued", enqueued_at=utcnow())
    db.add(analysis)
    db.flush()
    return analysis
