"""Recording sessions: store an upload, run its analysis, recover analyses lost with a crashed worker.

The raw upload bytes are stored verbatim and never altered; the analysis re-reads them (the worker may be
another machine).  Results are an ``.npz`` of float64 arrays (the same numbers the CLI writes).
"""

from __future__ import annotations

import io
import logging
import os
import re
import shutil
import socket
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta
from pathlib import Path
from typing import BinaryIO

import numpy as np
from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker

from backend.db.engine import overload_reason
from backend.db.models import Analysis, RecordingSession, SessionAlignment, UploadFile, utcnow
from backend.formats.angles_csv import ANGLE_COLUMNS
from backend.formats.errors import FormatError
from backend.services import upload_store
from estimator.recording import Recording, RecordingError
from estimator.warning_codes import AnalysisWarning

log = logging.getLogger("genulab.jobs")

# CLI flag names in reader and recorder messages → the API's field names (uploads and live captures)
_FLAG_TO_FIELD = {"--thigh-id": "thigh_id", "--shank-id": "shank_id", "--rate": "rate_hz",
                  "--thigh": "thigh_id", "--shank": "shank_id", "--port2": "port2", "--port": "port",
                  "--kind": "kind"}


class UploadRejected(ValueError):
    """The upload cannot become a session; the message names the file, line or field."""


@dataclass(frozen=True)
class StagedFile:
    filename: str        # the name the client gave (sanitised to a base name)
    path: Path           # where the bytes are on disk now


def safe_filename(name: str | None, position: int) -> str:
    base = os.path.basename((name or "").replace("\\", "/")).strip()
    base = re.sub(r"[^\w.\- ()+]", "_", base)[:200].lstrip(".")
    return base or f"upload-{position + 1}"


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


def _staged_names(names: Sequence[str | None]) -> list[str]:
    """Safe, distinct base names for the client filenames ``names``."""
    out, used = [], set()
    for i, name in enumerate(names):
        fname = safe_filename(name, i)
        if fname in used:
            fname = f"{i + 1}-{fname}"
        used.add(fname)
        out.append(fname)
    return out


def write_staged(directory: Path, named_sources: Sequence[tuple[str | None, bytes | BinaryIO]]) -> list[StagedFile]:
    """Write ``(client filename, bytes or a binary file object)`` into ``directory`` under safe, distinct
    base names (the readers take paths; names matter for sniffing and for the messages)."""
    staged = []
    for fname, (_, source) in zip(_staged_names([name for name, _ in named_sources]), named_sources, strict=True):
        p = directory / fname
        with open(p, "wb") as out:
            if isinstance(source, (bytes, bytearray, memoryview)):
                out.write(source)
            else:                                    # streamed: an upload may be hundreds of MB
                shutil.copyfileobj(source, out, 1 << 20)
        staged.append(StagedFile(fname, p))
    return staged


# ---- staging directories (issue 15.8) ---------------------------------------------------------------------
#
# Uploads, upload inspections and analyses copy the files into a directory of their own under
# ``<data dir>/tmp`` (the readers take paths) and remove it when done.  A process killed outright (kill -9,
# power loss) cannot, so every staging directory holds a ``.lock`` file on which its process keeps an
# exclusive flock(2) for as long as it uses the directory.  The kernel drops the lock the moment the process
# dies, however it dies, so :func:`sweep_stale_staging` can tell a leftover (lock free) from a directory
# another live process — this one, another worker thread, another `genulab` process on the same data dir,
# another container on the same volume — is parsing right now (lock held), at once and without guessing
# from ages: an age threshold alone must exceed the longest parse plus analysis (minutes for a long
# recording on a busy machine), so each restart after a crash would keep the newest leftovers, a full copy
# of an upload each.  The same flock already guards ``migrate.lock`` in the data dir (backend/db/engine.py),
# so a data dir on a filesystem without working locks is unsupported anyway.  A directory without a
# ``.lock`` is one that its process has only just created (the lock follows mkdtemp within microseconds) or
# one left by a genulab from before this change: it is removed only when older than
# :data:`UNLOCKED_STAGING_MAX_AGE_S`, far beyond both.

STAGING_PREFIXES = ("staged-", "upload-", "inspect-", "demo-")
STAGING_LOCK = ".lock"                  # client file names never start with a dot (see safe_filename)
UNLOCKED_STAGING_MAX_AGE_S = 6 * 3600.0


class Staging:
    """A fresh staging directory ``tmp_root/<prefix>XXXXXXXX/``, locked while this object holds it.  Use
    as a context manager, or call :meth:`cleanup` (idempotent) in a ``finally``."""

    def __init__(self, tmp_root: Path, prefix: str = "staged-") -> None:
        import fcntl

        if prefix not in STAGING_PREFIXES:
            raise ValueError(f"staging prefix {prefix!r} is not one that sweep_stale_staging knows")
        tmp_root.mkdir(parents=True, exist_ok=True)
        self.path = Path(tempfile.mkdtemp(prefix=prefix, dir=tmp_root))
        try:
            self._lock = open(self.path / STAGING_LOCK, "wb")
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BaseException:
            shutil.rmtree(self.path, ignore_errors=True)
            raise

    def cleanup(self) -> None:
        if self._lock is not None:
            shutil.rmtree(self.path, ignore_errors=True)     # still locked: no sweep takes it meanwhile
            self._lock.close()                               # closing the file releases the lock
            self._lock = None

    def __enter__(self) -> Staging:
        return self

    def __exit__(self, *exc) -> None:
        self.cleanup()


def sweep_stale_staging(tmp_root: Path, *, unlocked_max_age_s: float = UNLOCKED_STAGING_MAX_AGE_S) -> list[Path]:
    """Remove the staging directories under ``tmp_root`` that no live process holds (see above); returns
    them.  Run at the start of `genulab serve` and `genulab worker` and after each analysis.  Never
    raises: a directory that cannot be removed now is tried again next time."""
    import fcntl

    removed: list[Path] = []
    try:
        entries = list(os.scandir(tmp_root))
    except OSError:
        return removed
    now = time.time()
    for entry in entries:
        if not entry.name.startswith(STAGING_PREFIXES):
            continue
        d = Path(entry.path)
        try:
            if not entry.is_dir(follow_symlinks=False):
                continue
            try:
                fh = open(d / STAGING_LOCK, "rb")
            except FileNotFoundError:            # just being created, or left by an older genulab
                if now - entry.stat(follow_symlinks=False).st_mtime > unlocked_max_age_s:
                    shutil.rmtree(d)
                    removed.append(d)
                continue
            with fh:
                try:
                    fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:          # a live process is using it
                    continue
                shutil.rmtree(d)                 # held by us while it goes: nobody else's any more
                removed.append(d)
        except OSError as exc:
            log.warning("could not remove the stale staging directory %s: %s", d, exc)
    if removed:
        log.info("removed %d stale staging director%s under %s (left by a stopped or killed process)",
                 len(removed), "y" if len(removed) == 1 else "ies", tmp_root)
    return removed


def stage_stored_files(db: Session, tmp_root: Path,
                       files: Sequence[tuple[int, str]]) -> tuple[Staging, list[StagedFile]]:
    """The stored uploads ``(file id, client filename)`` copied chunk by chunk into a fresh :class:`Staging`
    (see :mod:`backend.services.upload_store`); the caller calls ``staging.cleanup()`` in a ``finally``."""
    staging = Staging(tmp_root, "staged-")
    try:
        staged = []
        for (file_id, _), fname in zip(files, _staged_names([name for _, name in files]), strict=True):
            with open(staging.path / fname, "wb") as out:
                upload_store.copy_file(db, file_id, out)
            staged.append(StagedFile(fname, staging.path / fname))
        return staging, staged
    except BaseException:                        # e.g. disk full: nothing is left behind
        staging.cleanup()
        raise


def stage_bytes(tmp_root: Path, named_contents: Sequence[tuple[str, bytes]]) -> tuple[Staging, list[StagedFile]]:
    """:func:`write_staged` into a fresh :class:`Staging` under ``tmp_root``; returns (staging, files).  The
    caller calls ``staging.cleanup()`` in a ``finally``."""
    staging = Staging(tmp_root, "staged-")
    try:
        return staging, write_staged(staging.path, named_contents)
    except BaseException:                        # e.g. disk full: nothing is left behind
        staging.cleanup()
        raise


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


# ---- results ------------------------------------------------------------------------------------------

def encode_result(kinematics) -> bytes:
    buf = io.BytesIO()
    np.savez_compressed(buf, **{c: np.asarray(getattr(kinematics, c), dtype=np.float64) for c in ANGLE_COLUMNS})
    return buf.getvalue()


def decode_result(blob: bytes) -> dict[str, np.ndarray]:
    with np.load(io.BytesIO(blob)) as z:
        return {c: z[c] for c in ANGLE_COLUMNS}


# ---- running an analysis --------------------------------------------------------------------------------

def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}:{threading.get_ident()}:{uuid.uuid4().hex[:8]}"


def _claim(db_factory: sessionmaker[Session], analysis_id: int, me: str) -> bool:
    with db_factory() as db:
        now = utcnow()
        res = db.execute(update(Analysis).where(Analysis.id == analysis_id, Analysis.status == "queued")
                         .values(status="running", stage="parse", progress_pct=0.0, attempts=Analysis.attempts + 1,
                                 started_at=now, heartbeat_at=now, worker=me, error_message=None))
        db.commit()
        return res.rowcount == 1


class _Heartbeat(threading.Thread):
    """Touches ``heartbeat_at`` while the analysis runs, so a crashed worker's job can be told from a slow one."""

    def __init__(self, db_factory, analysis_id: int, me: str, every_s: float) -> None:
        super().__init__(daemon=True, name=f"heartbeat-{analysis_id}")
        self.db_factory, self.analysis_id, self.me, self.every_s = db_factory, analysis_id, me, every_s
        self.stop_event = threading.Event()

    def run(self) -> None:
        while not self.stop_event.wait(self.every_s):
            try:
                with self.db_factory() as db:
                    db.execute(update(Analysis).where(Analysis.id == self.analysis_id, Analysis.worker == self.me,
                                                      Analysis.status == "running").values(heartbeat_at=utcnow()))
                    db.commit()
            except Exception as exc:   # a busy database must not kill the heartbeat; try again next beat
                reason = overload_reason(exc)
                log.warning("heartbeat of analysis %s failed%s", self.analysis_id, f": {reason}" if reason else "",
                            exc_info=reason is None)


def _finish(db_factory, analysis_id: int, me: str, **values) -> bool:
    with db_factory() as db:
        res = db.execute(update(Analysis).where(Analysis.id == analysis_id, Analysis.worker == me,
                                                Analysis.status == "running")
                         .values(finished_at=utcnow(), **values))
        ok = res.rowcount == 1
        if ok and values.get("status") == "done":
            sess_id = db.scalar(select(Analysis.session_id).where(Analysis.id == analysis_id))
            # the newest finished analysis becomes the session's result (an older re-run never wins)
            db.execute(update(RecordingSession).where(
                RecordingSession.id == sess_id,
                (RecordingSession.current_analysis_id.is_(None)) | (RecordingSession.current_analysis_id < analysis_id))
                .values(current_analysis_id=analysis_id))
        db.commit()
        return ok


class JobHandedBack(Exception):
    """Raised inside a running analysis whose worker is shutting down (see ``run_analysis(stop=)``)."""


def hand_back(db_factory, analysis_id: int, me: str, stage: str = "handed back by a stopping worker") -> bool:
    """A running analysis of worker ``me`` back to ``queued`` (its worker is stopping, or the database was
    overloaded): not an attempt lost, so ``attempts`` is given back too.  False when ``me`` no longer has
    it.  The caller enqueues it."""
    with db_factory() as db:
        res = db.execute(update(Analysis).where(Analysis.id == analysis_id, Analysis.worker == me,
                                                Analysis.status == "running")
                         .values(status="queued", stage=stage, worker=None,
                                 progress_pct=0.0, attempts=Analysis.attempts - 1, enqueued_at=utcnow()))
        db.commit()
        return res.rowcount == 1


# waits between tries to give a running analysis back when the database is overloaded: 15 s in all, well
# inside JOB_STALE_AFTER_S (the heartbeat keeps beating meanwhile, so recovery does not count an attempt)
_BUSY_BACKOFF_S = (0.5, 1.0, 2.0, 4.0, 7.5)


def _back_when_busy(db_factory, analysis_id: int, me: str, exc: BaseException) -> str:
    """The database was overloaded mid-analysis: the analysis goes back to ``queued`` with its attempt
    given back ("busy"; the caller enqueues it again).  An overload is no fault of the recording."""
    log.warning("analysis %s goes back to the queue: %s", analysis_id, overload_reason(exc))
    for delay in (0.0, *_BUSY_BACKOFF_S):
        time.sleep(delay)
        try:
            hand_back(db_factory, analysis_id, me, stage="queued again: the database was busy")
            return "busy"
        except Exception as again:
            if overload_reason(again) is None:
                raise
    # still unreachable: the row stays running and the recovery loop re-queues it once its heartbeat is stale
    log.warning("analysis %s: the database stayed busy; recovery will re-queue it", analysis_id)
    return "busy"


@dataclass(frozen=True)
class _JobInputs:
    """What an analysis job reads from the database before it starts (the session is not held meanwhile)."""

    stored: list[tuple[int, str]]          # (upload file id, client filename) in upload order
    side: str
    task: str
    thigh_id: str | None
    shank_id: str | None
    previous_cycles: tuple[list, list]     # the current analysis' cycles and exclusions (carried over)
    alignment_doc: dict | None             # the newest saved photo alignment, None: default calibration
    alignment_id: int | None


def _load_job(db_factory: sessionmaker[Session], analysis_id: int) -> _JobInputs:
    with db_factory() as db:
        analysis = db.get(Analysis, analysis_id)
        sess = db.get(RecordingSession, analysis.session_id)
        files = db.scalars(select(UploadFile).where(UploadFile.session_id == sess.id)
                           .order_by(UploadFile.position)).all()
        previous = db.get(Analysis, sess.current_analysis_id) if sess.current_analysis_id else None
        # the newest saved photo alignment (backend/services/photos.py), None: default calibration
        saved = db.scalar(select(SessionAlignment).where(SessionAlignment.session_id == sess.id,
                                                         SessionAlignment.removed_at.is_(None))
                          .order_by(SessionAlignment.id.desc()).limit(1))
        return _JobInputs(
            stored=[(f.id, f.filename) for f in files], side=sess.side, task=sess.task, thigh_id=sess.thigh_id,
            shank_id=sess.shank_id,
            previous_cycles=(previous.cycles or [], previous.excluded_cycles or []) if previous else ([], []),
            alignment_doc=saved.document if saved is not None else None,
            alignment_id=saved.id if saved is not None else None)


def _progress_reporter(db_factory: sessionmaker[Session], analysis_id: int, me: str,
                       stop: threading.Event | None) -> Callable[..., None]:
    """``progress(stage, fraction, force=False)``: stores the stage and % (at most every 0.2 s unless
    forced); raises :class:`JobHandedBack` once ``stop`` is set."""
    last_report = [0.0]

    def progress(stage: str, fraction: float, force: bool = False) -> None:
        if stop is not None and stop.is_set():
            raise JobHandedBack(analysis_id)
        now = time.monotonic()
        if not force and now - last_report[0] < 0.2:
            return
        last_report[0] = now
        with db_factory() as db:
            db.execute(update(Analysis).where(Analysis.id == analysis_id, Analysis.worker == me)
                       .values(stage=stage[:40], progress_pct=round(100.0 * fraction, 1), heartbeat_at=utcnow()))
            db.commit()

    return progress


def _read_stored_recording(db_factory: sessionmaker[Session], tmp_root: Path, job: _JobInputs) -> Recording:
    """The session's stored upload, staged chunk by chunk and parsed; the staging is gone on return."""
    staging = None
    try:
        with db_factory() as db:
            try:
                staging, staged = stage_stored_files(db, tmp_root, job.stored)
            except upload_store.StoredFileDamaged as exc:
                raise UploadRejected(f"{exc}; upload the recording again") from None
        return parse_staged(staged, thigh_id=job.thigh_id, shank_id=job.shank_id)[1]
    finally:                   # the recording is in memory: the copy on disk is not needed any more
        if staging is not None:
            staging.cleanup()


def _photo_alignment(job: _JobInputs):
    if job.alignment_doc is None:
        return None
    from backend.photo.alignment_file import alignment_from_document

    try:
        return alignment_from_document(job.alignment_doc, f"photo alignment {job.alignment_id}")
    except FormatError as exc:
        raise UploadRejected(str(exc)) from None


def _analyse_and_store(db_factory: sessionmaker[Session], analysis_id: int, me: str, job: _JobInputs,
                       recording: Recording, progress: Callable[..., None]) -> str:
    from estimator import __version__
    from estimator.analysis import analyze
    from estimator.repetitions import find_cycles, flag_outlier_cycles

    alignment = _photo_alignment(job)
    # the estimator reports 0..1 per stage; parsing took the first 5 %, storing takes the last 2 %
    kin = analyze(recording, side=job.side, alignment=alignment,
                  progress=lambda st, fr: progress(st, 0.05 + 0.93 * fr, force=True))
    found = find_cycles(job.task, kin.time_s, kin.flexion_deg, shank_gyr=recording.shank_gyr,
                        q_shank_sensor_segment=kin.q_shank_sensor_segment)
    cycles = [c.to_dict() for c in flag_outlier_cycles(kin.time_s, kin.flexion_deg, kin.flexion_sd_deg, found)]
    warnings = warning_dicts(list(recording.warnings) + list(kin.quality.warnings))
    ok = _finish(db_factory, analysis_id, me, status="done", stage="done", progress_pct=100.0,
                 estimator_version=__version__, result_npz=encode_result(kin),
                 quality=_jsonable(kin.quality.to_dict()), warnings=warnings, cycles=_jsonable(cycles),
                 excluded_cycles=carry_over_exclusions(*job.previous_cycles, cycles), alignment_id=job.alignment_id)
    return "done" if ok else "superseded"


def _failed(db_factory: sessionmaker[Session], analysis_id: int, me: str, exc: Exception) -> str:
    """The job stopped with ``exc``: back to the queue when the database is overloaded ("busy"), else
    failed with the user's reason (:class:`UploadRejected`) or the internal error named."""
    if overload_reason(exc) is not None:
        return _back_when_busy(db_factory, analysis_id, me, exc)
    if isinstance(exc, UploadRejected):
        message = str(exc)
    else:
        log.exception("analysis %s failed", analysis_id, exc_info=exc)
        message = f"the analysis stopped with an internal error ({type(exc).__name__}: {exc})"
    try:
        _finish(db_factory, analysis_id, me, status="failed", stage="failed", error_message=message)
    except Exception as busy:
        if overload_reason(busy) is None:
            raise
        return _back_when_busy(db_factory, analysis_id, me, busy)
    return "failed"


def run_analysis(db_factory: sessionmaker[Session], analysis_id: int, tmp_root: Path, *,
                 heartbeat_s: float = 2.0, me: str | None = None, stop: threading.Event | None = None) -> str:
    """Run one queued analysis to done/failed.  Returns the final status, or "skipped" when the analysis
    was not queued (another worker has it, or it was already finished: duplicates in the queue are harmless).
    ``stop`` set (the worker is shutting down): the analysis stops at its next progress report and is
    handed back (:func:`hand_back`, "handed back"; the caller enqueues it again).  The database overloaded
    (pool timeout, "database is locked", server unreachable): "busy", the analysis is ``queued`` again with
    ``attempts`` unchanged and the caller enqueues it again after a pause — never "failed"."""
    me = me or worker_name()
    try:
        claimed = _claim(db_factory, analysis_id, me)
    except Exception as exc:
        if overload_reason(exc) is None:
            raise
        log.warning("analysis %s not started: %s; it stays queued", analysis_id, overload_reason(exc))
        return "busy"          # the claim was rolled back: still queued, attempts unchanged
    if not claimed:
        return "skipped"
    beat = _Heartbeat(db_factory, analysis_id, me, heartbeat_s)
    beat.start()
    progress = _progress_reporter(db_factory, analysis_id, me, stop)
    try:
        job = _load_job(db_factory, analysis_id)
        recording = _read_stored_recording(db_factory, tmp_root, job)
        progress("parsed", 0.05, force=True)
        return _analyse_and_store(db_factory, analysis_id, me, job, recording, progress)
    except JobHandedBack:
        return "handed back" if hand_back(db_factory, analysis_id, me) else "superseded"
    except Exception as exc:
        return _failed(db_factory, analysis_id, me, exc)
    finally:
        beat.stop_event.set()
        sweep_stale_staging(tmp_root)      # what a killed job on this data dir left behind
        from backend.memory import release_memory

        release_memory()                   # a long recording's arrays are freed: give the heap back


def carry_over_exclusions(old_cycles: list[dict], old_excluded: list[int], new_cycles: list[dict]) -> list[int]:
    """The excluded cycles of a new analysis: the clinician's exclusions of the cycles it finds again (start
    within 0.3 s), and its outliers (``outlier`` set), unless the clinician had included that very outlier
    again in the previous analysis."""
    def match(c: dict) -> dict | None:
        hits = [o for o in old_cycles if abs(o["start_s"] - c["start_s"]) <= 0.3]
        return hits[0] if hits else None

    excluded_old = set(old_excluded)
    keep = []
    for c in new_cycles:
        old = match(c)
        if old is not None and old["number"] in excluded_old:
            keep.append(c["number"])
        elif c.get("outlier") and not (old is not None and old.get("outlier") and old["number"] not in excluded_old):
            keep.append(c["number"])
    return sorted(set(keep))


def _jsonable(obj):
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if np.isfinite(v) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


# ---- recovery -------------------------------------------------------------------------------------------

def recover_lost_analyses(db_factory: sessionmaker[Session], *, stale_after_s: float, max_attempts: int,
                          enqueue: Callable[[int], None]) -> dict[str, list[int]]:
    """Analyses whose worker died: running with a heartbeat older than ``stale_after_s`` are re-queued
    (or failed with the reason after ``max_attempts``); queued ones not picked up for 5× that long are
    enqueued again (a lost queue message; duplicates are harmless, see :func:`run_analysis`)."""
    out: dict[str, list[int]] = {"requeued": [], "failed": [], "reenqueued": []}
    now = utcnow()
    cutoff = now - timedelta(seconds=stale_after_s)
    with db_factory() as db:
        lost = db.execute(select(Analysis.id, Analysis.attempts, Analysis.heartbeat_at)
                          .where(Analysis.status == "running", Analysis.heartbeat_at < cutoff)).all()
        for aid, attempts, beat in lost:
            where = (Analysis.id == aid, Analysis.status == "running", Analysis.heartbeat_at < cutoff)
            if attempts >= max_attempts:
                msg = (f"the analysis was interrupted {attempts} times (its worker stopped or crashed; last sign "
                       f"of life {beat:%Y-%m-%d %H:%M:%S} UTC); not retried again")
                res = db.execute(update(Analysis).where(*where).values(status="failed", stage="failed",
                                                                       error_message=msg, finished_at=now))
                if res.rowcount:
                    out["failed"].append(aid)
            else:
                res = db.execute(update(Analysis).where(*where).values(
                    status="queued", stage="re-queued after a worker stopped", worker=None, progress_pct=0.0,
                    enqueued_at=now))
                if res.rowcount:
                    out["requeued"].append(aid)
        forgotten = db.scalars(select(Analysis.id).where(
            Analysis.status == "queued", Analysis.enqueued_at < now - timedelta(seconds=5 * stale_after_s))).all()
        for aid in forgotten:
            res = db.execute(update(Analysis).where(Analysis.id == aid, Analysis.status == "queued")
                             .values(enqueued_at=now))
            if res.rowcount:
                out["reenqueued"].append(aid)
        db.commit()
    for aid in out["requeued"] + out["reenqueued"]:
        enqueue(aid)
    if any(out.values()):
        log.warning("recovered analyses: %s", out)
    return out
