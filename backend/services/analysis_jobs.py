"""Analysis jobs: claim a queued analysis, keep its heartbeat, run it to done or failed (or hand it back on
shutdown, or back to the queue when the database is overloaded), and recover analyses lost with a crashed
worker.  The raw upload bytes are never altered: the job re-reads them (the worker may be another machine)."""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from datetime import timedelta
from pathlib import Path

import numpy as np
from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker

from backend.db.engine import overload_reason
from backend.db.models import Analysis, RecordingSession, SessionAlignment, UploadFile, utcnow
from backend.formats.errors import FormatError
from backend.services import upload_store
from backend.services.results import encode_result
from backend.services.staging import stage_stored_files, sweep_stale_staging
from backend.services.uploads import UploadRejected, parse_staged, warning_dicts
from estimator.recording import Recording

log = logging.getLogger("genulab.jobs")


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
