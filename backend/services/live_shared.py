"""Live captures shared by every API process through the database (issue 15.16).

A capture's recorder runs in the API process that started it (its *owner*: the serial port is on that
machine).  Everything else about the capture is in the ``live_capture`` row, so that any API process —
another ``genulab serve`` behind the same proxy, or the same one after a restart — can show, stop and
discard it:

* **Status.**  The owner writes the capture's status (the JSON of GET /api/live/{id}) and a heartbeat into
  the row every :data:`SUPERVISE_S`; another process answers GET from the row.
* **Ports.**  While a recorder runs, its ports are rows of ``live_port`` keyed by (host, port): a second
  start on the same port of the same machine, from any process, is a 409 before any device is touched.
* **Stop and discard** from another process: it writes ``request`` (what, by whom, a token) into the row;
  the owner polls for requests, does exactly what its own route does, and writes the answer (HTTP status
  and body) into ``reply``, which the asking process returns.
* **Ownership** is a flock(2) on ``<capture dir>/.owner.lock``, held by the owner for as long as the
  capture is open.  The kernel releases it the moment the owner dies, however it dies (kill -9, power
  loss), so a process on the capture's data dir — the same ``genulab serve`` restarted, or
  another one on the same data dir — tells an orphan from a capture in use at once, without guessing from
  the heartbeat's age.
* **Recovery** (:meth:`SharedCaptures.recover_orphans`, at start-up and every :data:`RECOVER_S`): an
  orphan's raw Xbus log (``live.mtb``, flushed and fsynced every 0.5 s by the recorder; a log cut
  mid-message is read with the warning ``input_truncated``), else its open CSV, becomes a session with a
  queued analysis, exactly like a stopped capture, with the warning ``input_capture_ended_early`` naming
  why.  Too short or unreadable: the capture is marked ``interrupted`` with the reason, and its files stay
  in ``live/<id>/`` until it is discarded.  Nothing is deleted by recovery.
* **Stopping** (SIGTERM, Ctrl-C; the API's lifespan end): :meth:`SharedCaptures.close_at_shutdown` stops
  the process' recorders, lets go of their ownership and recovers them at once, so a stopped process
  leaves nothing open for a restart that may never come.
"""

from __future__ import annotations

import fcntl
import json
import logging
import os
import secrets
import socket
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import replace
from datetime import timedelta
from pathlib import Path
from typing import Any

from sqlalchemy import delete, select, update
from sqlalchemy.exc import IntegrityError

from backend.db.models import LIVE_ACTIVE, LiveCaptureRow, LivePort, User, utcnow
from estimator.warning_codes import AnalysisWarning

log = logging.getLogger("genulab.live")

HOST = socket.gethostname()
OWNER_LOCK = ".owner.lock"
SUPERVISE_S = 0.5             # the owner writes status and heartbeat, and looks for requests, this often
RECOVER_S = 5.0               # orphaned captures are looked for this often (and at once at start-up)
REMOTE_WAIT_S = 60.0          # a stop or discard sent to the owner waits this long for its answer
CLOSED = ("stored", "discarded", "interrupted")
CLOSED_REPLY_GRACE_S = 5.0    # a closed capture's owner writes its answer this soon after


def process_name() -> str:
    return f"{HOST}:{os.getpid()}:{uuid.uuid4().hex[:8]}"


def jsonable(obj: Any) -> Any:
    return json.loads(json.dumps(obj, default=str))


def take_owner_lock(directory: Path):
    """The open, exclusively flocked ``.owner.lock`` of a capture directory, or None if another live
    process holds it (or the directory is not there: another machine's capture)."""
    try:
        fh = open(directory / OWNER_LOCK, "ab")
    except (FileNotFoundError, NotADirectoryError):
        return None
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        fh.close()
        return None
    return fh


def _cleanup(staging) -> None:
    if hasattr(staging, "cleanup"):
        staging.cleanup()
    else:                                        # (a plain directory)
        import shutil
        shutil.rmtree(staging, ignore_errors=True)


class SharedCaptures:
    """The database side of one process' :class:`~backend.services.live.LiveRegistry`."""

    def __init__(self, db_factory, *, tmp_root: Path, enqueue: Callable[[int], None],
                 stale_after_s: float = 30.0) -> None:
        self.db_factory = db_factory
        self.stale_after_s = stale_after_s
        self.tmp_root = tmp_root
        self.enqueue = enqueue
        self.me = process_name()
        self.handler: Callable[[Any, dict], tuple[int, dict]] | None = None   # (capture, request) → reply
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._released: set[str] = set()

    # ---- the owner's side ---------------------------------------------------------------------------
    def claim(self, cap) -> None:
        """The capture's row and its ports, committed before the device is touched; :class:`LiveError`
        "busy" if a port is held by another capture (of any process on this machine)."""
        from backend.services.live import LiveError

        req = cap.request
        with self.db_factory() as db:
            taken = db.execute(select(LivePort.port, LivePort.capture_id).where(
                LivePort.host == HOST, LivePort.port.in_(cap.ports))).first()
            if taken is None:
                db.add(LiveCaptureRow(
                    id=cap.id, clinic_id=cap.clinic_id, user_id=cap.user_id, patient_id=req.patient_id,
                    side=req.side, task=req.task, thigh_id=req.thigh_id, shank_id=req.shank_id,
                    rate_hz=req.rate_hz, kind=req.kind, port=req.port, port2=req.port2, host=HOST,
                    directory=str(cap.directory), state="connecting", owner=self.me, heartbeat_at=utcnow(),
                    started_at=cap.started_at, status=jsonable(cap.status())))
                db.flush()
                for p in cap.ports:
                    db.add(LivePort(host=HOST, port=p, capture_id=cap.id))
                try:
                    db.commit()
                    return
                except IntegrityError:           # another process claimed it in between
                    db.rollback()
                    taken = db.execute(select(LivePort.port, LivePort.capture_id).where(
                        LivePort.host == HOST, LivePort.port.in_(cap.ports))).first()
        port = taken[0] if taken else cap.ports[0]
        raise LiveError("busy", f"port: {port} is already recording (another capture is running on it; "
                                f"stop that one first)")

    def forget(self, cap) -> None:
        """A start that failed: no row, no ports."""
        with self.db_factory() as db:
            db.execute(delete(LivePort).where(LivePort.capture_id == cap.id))
            db.execute(delete(LiveCaptureRow).where(LiveCaptureRow.id == cap.id))
            db.commit()

    def release_ports(self, capture_id: str, db=None) -> None:
        if db is not None:
            db.execute(delete(LivePort).where(LivePort.capture_id == capture_id))
            return
        with self.db_factory() as s:
            s.execute(delete(LivePort).where(LivePort.capture_id == capture_id))
            s.commit()
        self._released.add(capture_id)

    def publish(self, cap, db=None) -> None:
        """The capture's status and the owner's heartbeat into its row (while it is open)."""
        st = cap.status()
        values = dict(state=st["state"], status=jsonable(st), heartbeat_at=utcnow(), owner=self.me,
                      started_at=cap.started_at)
        where = (LiveCaptureRow.id == cap.id, LiveCaptureRow.state.in_(LIVE_ACTIVE))
        if db is not None:
            db.execute(update(LiveCaptureRow).where(*where).values(**values))
            return
        with self.db_factory() as s:
            s.execute(update(LiveCaptureRow).where(*where).values(**values))
            s.commit()

    def mark_stored(self, db, cap, session_id: int, analysis_id: int, reply: dict | None = None) -> None:
        """In the caller's transaction (the one that adds the session)."""
        st = jsonable(cap.status())
        st.update(state="stored", session_id=session_id, can_store=False)
        values = dict(state="stored", status=st, session_id=session_id, analysis_id=analysis_id,
                      ended_at=utcnow(), heartbeat_at=utcnow())
        if reply is not None:
            values["reply"] = reply
        db.execute(update(LiveCaptureRow).where(LiveCaptureRow.id == cap.id).values(**values))
        self.release_ports(cap.id, db)

    def mark_discarded(self, capture_id: str, db=None) -> None:
        def run(s) -> None:
            s.execute(update(LiveCaptureRow).where(LiveCaptureRow.id == capture_id)
                      .values(state="discarded", ended_at=utcnow()))
            s.execute(delete(LivePort).where(LivePort.capture_id == capture_id))
        if db is not None:
            return run(db)
        with self.db_factory() as s:
            run(s)
            s.commit()

    # ---- any process' side ---------------------------------------------------------------------------
    def row(self, capture_id: str, clinic_id: int) -> LiveCaptureRow | None:
        with self.db_factory() as db:
            row = db.get(LiveCaptureRow, capture_id)
            if row is None or row.clinic_id != clinic_id or row.state == "discarded":
                return None
            db.expunge(row)
            return row

    def rows_of_clinic(self, clinic_id: int, kept_s: float) -> list[LiveCaptureRow]:
        cutoff = utcnow() - timedelta(seconds=kept_s)
        with self.db_factory() as db:
            rows = db.scalars(select(LiveCaptureRow).where(
                LiveCaptureRow.clinic_id == clinic_id, LiveCaptureRow.state != "discarded")
                .order_by(LiveCaptureRow.started_at)).all()
            rows = [r for r in rows if r.state != "stored" or (r.ended_at or r.started_at) >= cutoff]
            for r in rows:
                db.expunge(r)
            return rows

    def busy_ports(self) -> dict[str, tuple[str, int]]:
        """Port of this machine → (capture id, clinic id), for every process' running recorders."""
        with self.db_factory() as db:
            rows = db.execute(select(LivePort.port, LiveCaptureRow.id, LiveCaptureRow.clinic_id)
                              .join(LiveCaptureRow, LiveCaptureRow.id == LivePort.capture_id)
                              .where(LivePort.host == HOST)).all()
        return {p: (cid, clinic) for p, cid, clinic in rows}

    def ask_owner(self, row: LiveCaptureRow, action: str, *, user_id: int, client: str | None,
                  timeout_s: float = REMOTE_WAIT_S) -> tuple[int, dict]:
        """Send ``action`` ("stop" | "discard") to the process that runs the capture and wait for its
        answer: (HTTP status, body).  An orphan this process can see is recovered first."""
        if row.state in CLOSED:
            return self.closed_answer(row, action)
        if take_lock_is_free(Path(row.directory)):          # (recovered only if it is this data dir's)
            self.recover_orphans(only=row.id)
            fresh = self._get(row.id)
            if fresh is not None and fresh.state in CLOSED:
                return self.closed_answer(fresh, action)
        if row.heartbeat_at is not None and (utcnow() - row.heartbeat_at).total_seconds() > self.stale_after_s:
            return 409, {"detail": f"the API process running live capture {row.id} ({row.owner}) has not been heard "
                                   f"from since {row.heartbeat_at:%Y-%m-%d %H:%M:%S} UTC, and its folder is not "
                                   f"on this server; the capture is stored from its files when an API process "
                                   f"on the data dir of live/{row.id}/ ({row.host}) starts"}
        token = secrets.token_hex(8)
        with self.db_factory() as db:
            current = db.get(LiveCaptureRow, row.id)
            pending = current.request and (current.reply or {}).get("id") != current.request.get("id")
            if pending:
                return 409, {"detail": f"a {current.request.get('action')} of live capture {row.id} is already "
                                       f"under way; try again in a few seconds"}
            res = db.execute(update(LiveCaptureRow).where(LiveCaptureRow.id == row.id,
                                                          LiveCaptureRow.state.in_(LIVE_ACTIVE))
                             .values(request={"id": token, "action": action, "user_id": user_id,
                                              "client": client, "at": utcnow().isoformat()}))
            db.commit()
            if not res.rowcount:
                fresh = db.get(LiveCaptureRow, row.id)
                return self.closed_answer(fresh, action)
        deadline = time.monotonic() + timeout_s
        closed_since = None
        while time.monotonic() < deadline:
            time.sleep(0.1)
            fresh = self._get(row.id)
            if fresh is None:
                return 404, {"detail": f"no live capture {row.id}"}
            if fresh.reply and fresh.reply.get("id") == token:
                return int(fresh.reply["status"]), fresh.reply["body"]
            if (fresh.request or {}).get("id") != token:
                return 409, {"detail": f"another stop or discard of live capture {row.id} came first"}
            if fresh.state in CLOSED:
                # the owner commits the capture's new state first, then its answer: wait for that a
                # little; no answer (the owner died in between, or recovery closed it) → what the row says
                closed_since = closed_since or time.monotonic()
                if time.monotonic() - closed_since > CLOSED_REPLY_GRACE_S:
                    return self.closed_answer(fresh, action)
        beat = f"{row.heartbeat_at:%H:%M:%S} UTC" if row.heartbeat_at else "never"
        return 504, {"detail": f"the API process running live capture {row.id} ({row.owner}) did not answer "
                               f"within {timeout_s:g} s (its last sign of life: {beat}); nothing was changed, "
                               f"try again"}

    @staticmethod
    def closed_answer(row: LiveCaptureRow, action: str) -> tuple[int, dict]:
        if row.state == "stored":
            if action == "discard":
                return 204, {}
            return 409, {"detail": f"live capture {row.id} was already stored as session {row.session_id}"}
        if row.state == "interrupted":
            return 409, {"detail": f"live capture {row.id} was interrupted: {row.error}"}
        return 404, {"detail": f"no live capture {row.id}"}

    def _get(self, capture_id: str) -> LiveCaptureRow | None:
        with self.db_factory() as db:
            row = db.get(LiveCaptureRow, capture_id)
            if row is not None:
                db.expunge(row)
            return row

    # ---- the supervisor thread -------------------------------------------------------------------------
    def start(self, registry) -> None:
        self.registry = registry
        if self._thread is None:
            self._thread = threading.Thread(target=self._loop, name="genulab-live-shared", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()

    def _loop(self) -> None:
        next_recover = 0.0
        while not self._stop.is_set():
            try:
                self.tick()
                if time.monotonic() >= next_recover:
                    next_recover = time.monotonic() + RECOVER_S
                    self.recover_orphans()
            except Exception as exc:          # database briefly unreachable: next period
                from backend.db.engine import overload_reason

                reason = overload_reason(exc)
                log.warning("live capture supervision failed: %s", reason or exc, exc_info=reason is None)
            self._stop.wait(SUPERVISE_S)

    def tick(self) -> None:
        """Status and heartbeat of this process' open captures; their finished recorders' ports freed;
        requests from other processes answered."""
        caps = self.registry.open_captures()
        if not caps:
            return
        for cap in caps:
            self.publish(cap)
            if cap.recorder is not None and cap.finished and cap.id not in self._released:
                self.release_ports(cap.id)
        with self.db_factory() as db:
            rows = db.execute(select(LiveCaptureRow.id, LiveCaptureRow.request, LiveCaptureRow.reply).where(
                LiveCaptureRow.id.in_([c.id for c in caps]), LiveCaptureRow.request.is_not(None))).all()
        by_id = {c.id: c for c in caps}
        for cid, req, reply in rows:
            if not req or (reply or {}).get("id") == req.get("id") or self.handler is None:
                continue
            try:
                status, body = self.handler(by_id[cid], req)
            except Exception as exc:
                log.exception("live capture %s: %s requested by another process failed", cid, req.get("action"))
                status, body = 500, {"detail": f"internal error ({type(exc).__name__}); it has been logged"}
            with self.db_factory() as db:
                db.execute(update(LiveCaptureRow).where(LiveCaptureRow.id == cid).values(
                    reply={"id": req["id"], "status": status, "body": jsonable(body)}))
                db.commit()

    def close_at_shutdown(self, registry) -> None:
        """This process is stopping (SIGTERM, Ctrl-C): its open captures' recorders are stopped (files
        complete and closed), then each is stored — or marked interrupted — right here as an orphan, so
        that nothing waits for a restart that may never come."""
        caps = registry.open_captures()
        for cap in caps:
            try:
                cap.stop_recorder()
                self.publish(cap)
            except Exception:
                log.warning("stopping live capture %s failed", cap.id, exc_info=True)
            cap.release_ownership()
        for cap in caps:
            try:
                self.recover_orphans(only=cap.id, reason=f"the API process running it ({self.me}) was stopped "
                                                         f"during the capture")
            except Exception:
                log.warning("live capture %s: not stored at shutdown; the next start stores it", cap.id,
                            exc_info=True)

    # ---- recovery --------------------------------------------------------------------------------------
    def recover_orphans(self, only: str | None = None, reason: str | None = None) -> list[str]:
        """Close every open capture of this process' data dir whose owner is gone (see the module's
        docstring).  Returns the ids closed."""
        registry = getattr(self, "registry", None)
        local = {c.id for c in registry.open_captures()} if registry is not None else set()
        with self.db_factory() as db:
            q = select(LiveCaptureRow).where(LiveCaptureRow.state.in_(LIVE_ACTIVE))
            if only is not None:
                q = q.where(LiveCaptureRow.id == only)
            rows = db.scalars(q).all()
            for r in rows:
                db.expunge(r)
        done = []
        root = registry.root.resolve() if registry is not None else None
        for row in rows:
            if row.id in local or (root is not None and Path(row.directory).resolve().parent != root):
                continue                     # (another data dir's: its own `genulab serve` stores it)
            lock = take_owner_lock(Path(row.directory))
            if lock is None:                 # its owner lives, or it is another machine's
                continue
            try:
                with self.db_factory() as db:
                    owner = LiveCaptureRow.owner == row.owner if row.owner else LiveCaptureRow.owner.is_(None)
                    res = db.execute(update(LiveCaptureRow).where(LiveCaptureRow.id == row.id,
                                                                  LiveCaptureRow.state == row.state, owner)
                                     .values(owner=self.me, heartbeat_at=utcnow()))
                    db.commit()
                if not res.rowcount:
                    continue
                self._close_orphan(row, reason)
                done.append(row.id)
            except Exception:
                log.exception("recovering live capture %s failed; tried again later", row.id)
            finally:
                lock.close()
        return done

    def _close_orphan(self, row: LiveCaptureRow, reason: str | None = None) -> None:
        from backend.services import audit
        from backend.services.live import MIN_STORE_S, RawFile, _sha256
        from backend.services.staging import stage_bytes
        from backend.services.uploads import UploadRejected, create_session, parse_staged

        d = Path(row.directory)
        beat = f"{row.heartbeat_at:%Y-%m-%d %H:%M:%S} UTC" if row.heartbeat_at else "unknown"
        reason = reason or (f"the API process running it ({row.owner}) stopped or was killed; its last sign "
                            f"of life was at {beat}")
        stamp = f"live-{row.started_at:%Y%m%d-%H%M%S}"
        candidates = [p for p in (d / "live.mtb", d / "live.csv") if p.is_file() and p.stat().st_size > 0]
        refusals: list[str] = []
        for path in candidates:
            staging, staged = stage_bytes(self.tmp_root, [(stamp + path.suffix, path.read_bytes())])
            try:
                try:
                    fmt, recording = parse_staged(staged, thigh_id=row.thigh_id, shank_id=row.shank_id)
                except UploadRejected as exc:
                    refusals.append(str(exc))
                    continue
                if recording.duration_s < MIN_STORE_S:
                    refusals.append(f"{stamp + path.suffix}: only {recording.duration_s:.1f} s of data from both "
                                    f"sensors; at least {MIN_STORE_S:g} s are needed for an analysis")
                    continue
                ended = AnalysisWarning("input_capture_ended_early",
                                        f"the capture ended early: {reason}; the session was made from what "
                                        f"it had written to {path.name}")
                recording = replace(recording, warnings=tuple(recording.warnings) + (ended,))
                raw = [RawFile(p.name, p.stat().st_size, _sha256(p)) for p in sorted(d.glob("*.mtb"))]
                with self.db_factory() as db:
                    analysis = create_session(db, clinic_id=row.clinic_id, patient_id=row.patient_id,
                                              user_id=row.user_id, fmt=fmt, recording=recording, side=row.side,
                                              task=row.task, files=staged, thigh_id=row.thigh_id,
                                              shank_id=row.shank_id, recorded_at=row.started_at)
                    user = db.get(User, row.user_id) if row.user_id is not None else None
                    audit.record(db, user, "session_uploaded", patient_id=row.patient_id,
                                 session_id=analysis.session_id, clinic_id=row.clinic_id, source="live",
                                 capture_id=row.id, recovered=True, reason=reason, recovered_from=path.name,
                                 files=[s.filename for s in staged], ports=[p for p in (row.port, row.port2) if p],
                                 duration_s=round(float(recording.duration_s), 3),
                                 raw_files=[{"filename": r.filename, "size_bytes": r.size_bytes,
                                             "sha256": r.sha256, "kept_in": f"live/{row.id}/"} for r in raw])
                    st = dict(row.status or {})
                    st.update(state="stored", session_id=analysis.session_id, can_store=False,
                              duration_s=round(float(recording.duration_s), 3), samples=int(recording.n_samples),
                              error=reason, stop_reason="recovered",
                              raw_files=[r.filename for r in raw],
                              warnings=[{"code": w.code, "text": w.text} for w in recording.warnings])
                    db.execute(update(LiveCaptureRow).where(LiveCaptureRow.id == row.id).values(
                        state="stored", session_id=analysis.session_id, analysis_id=analysis.id, status=st,
                        ended_at=utcnow(), error=reason))
                    db.execute(delete(LivePort).where(LivePort.capture_id == row.id))
                    db.commit()
                    aid, sid = analysis.id, analysis.session_id
            finally:
                _cleanup(staging)
            log.warning("live capture %s: %s; stored what it recorded (%s, %.1f s) as session %s",
                        row.id, reason, path.name, recording.duration_s, sid)
            try:
                self.enqueue(aid)
            except Exception:      # the session is stored; the analyses' recovery loop enqueues it later
                log.warning("could not enqueue analysis %s", aid, exc_info=True)
            return
        if candidates:
            why = "; ".join(refusals)
            error = (f"{reason}. What it recorded cannot become a session ({why}). Its files are kept in "
                     f"live/{row.id}/ on {row.host} until the capture is discarded")
        else:
            error = f"{reason}, before anything was recorded"
        st = dict(row.status or {})
        st.update(state="interrupted", can_store=False, error=error)
        with self.db_factory() as db:
            db.execute(update(LiveCaptureRow).where(LiveCaptureRow.id == row.id).values(
                state="interrupted", status=st, ended_at=utcnow(), error=error))
            db.execute(delete(LivePort).where(LivePort.capture_id == row.id))
            db.commit()
        log.warning("live capture %s interrupted: %s", row.id, error)


def take_lock_is_free(directory: Path) -> bool:
    """Whether a capture directory is here and no live process owns it (the lock is let go at once)."""
    fh = take_owner_lock(directory)
    if fh is None:
        return False
    fh.close()
    return True
