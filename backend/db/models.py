"""The clinic's data model.

Every row that belongs to a clinic carries ``clinic_id`` so that each query can be scoped to the user's
clinic with one filter (another clinic's ids then simply do not exist: 404).  Raw upload bytes are kept
verbatim in ``upload_file_chunk`` rows of at most 1 MiB each, written and read one chunk at a time so that no
process holds a whole upload in memory (issue 15.6); files stored before revision 0007 keep their bytes in
``upload_file.content`` (deferred, so listing sessions never loads them).  An analysis is a
separate row per run: re-running keeps the previous result as the session's ``current_analysis`` until
the new one is done.
"""

from __future__ import annotations

from datetime import datetime, timezone

from sqlalchemy import JSON, BigInteger, DateTime, Float, ForeignKey, Index, Integer, LargeBinary, String, Text
from sqlalchemy.orm import DeclarativeBase, Mapped, deferred, mapped_column, relationship
from sqlalchemy.types import TypeDecorator

ROLES = ("clinician", "admin")
SIDES = ("right", "left")
TASKS = ("lunge", "squat", "gait", "other")
STATUSES = ("queued", "running", "done", "failed")


def utcnow() -> datetime:
    return datetime.now(timezone.utc)


class Base(DeclarativeBase):
    pass


class UTC(TypeDecorator):
    """Timezone-aware UTC datetimes on every backend (SQLite stores naive ones; UTC is re-attached)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value, dialect):
        if value is not None and value.tzinfo is None:
            value = value.replace(tzinfo=timezone.utc)
        return value.astimezone(timezone.utc) if value is not None else None

    def process_result_value(self, value, dialect):
        if value is not None and value.tzinfo is None:
            value = value.replace(tzinfo=timezone.utc)
        return value


class Clinic(Base):
    __tablename__ = "clinic"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    created_at: Mapped[datetime] = mapped_column(UTC, default=utcnow)


class User(Base):
    __tablename__ = "user_account"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    clinic_id: Mapped[int] = mapped_column(ForeignKey("clinic.id"), index=True)
    email: Mapped[str] = mapped_column(String(320), unique=True)   # stored lower-case
    password_hash: Mapped[str] = mapped_column(String(200))
    role: Mapped[str] = mapped_column(String(20), default="clinician")
    full_name: Mapped[str] = mapped_column(String(200), default="")
    is_active: Mapped[bool] = mapped_column(default=True)
    created_at: Mapped[datetime] = mapped_column(UTC, default=utcnow)
    password_changed_at: Mapped[datetime] = mapped_column(UTC, default=utcnow)
    clinic: Mapped[Clinic] = relationship(lazy="joined")


class LoginSession(Base):
    """A logged-in browser.  Only the SHA-256 of the cookie's token is stored."""
    __tablename__ = "login_session"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    token_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("user_account.id", ondelete="CASCADE"), index=True)
    created_at: Mapped[datetime] = mapped_column(UTC, default=utcnow)
    expires_at: Mapped[datetime] = mapped_column(UTC)
    user: Mapped[User] = relationship(lazy="joined")


class Patient(Base):
    __tablename__ = "patient"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    clinic_id: Mapped[int] = mapped_column(ForeignKey("clinic.id"), index=True)
    display_name: Mapped[str] = mapped_column(String(200))
    pseudonym: Mapped[str] = mapped_column(String(64))             # shown when names must be left out
    external_id: Mapped[str | None] = mapped_column(String(100))   # the clinic's own record number
    date_of_birth: Mapped[str | None] = mapped_column(String(10))  # ISO date, optional
    notes: Mapped[str] = mapped_column(Text, default="")
    created_at: Mapped[datetime] = mapped_column(UTC, default=utcnow)
    created_by: Mapped[int | None] = mapped_column(ForeignKey("user_account.id"))


class RecordingSession(Base):
    __tablename__ = "recording_session"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    clinic_id: Mapped[int] = mapped_column(ForeignKey("clinic.id"), index=True)
    patient_id: Mapped[int] = mapped_column(ForeignKey("patient.id"), index=True)
    format: Mapped[str] = mapped_column(String(20))                 # csv | xsens-txt | xsens-dot | mtb
    side: Mapped[str] = mapped_column(String(5))
    task: Mapped[str] = mapped_column(String(10))
    thigh_id: Mapped[str | None] = mapped_column(String(40))
    shank_id: Mapped[str | None] = mapped_column(String(40))
    sampling_rate_hz: Mapped[float] = mapped_column(Float)
    duration_s: Mapped[float] = mapped_column(Float)
    n_samples: Mapped[int] = mapped_column(Integer)
    recorded_at: Mapped[datetime | None] = mapped_column(UTC)
    uploaded_at: Mapped[datetime] = mapped_column(UTC, default=utcnow)
    uploaded_by: Mapped[int | None] = mapped_column(ForeignKey("user_account.id"))
    source: Mapped[str] = mapped_column(String(500), default="")
    # the reader's notes, [{"code", "text"}] (codes: estimator.warning_codes; plain strings before 0005)
    parse_warnings: Mapped[list] = mapped_column(JSON, default=list)
    clinician_note: Mapped[str] = mapped_column(Text, default="", server_default="")   # printed on the report
    deleted_at: Mapped[datetime | None] = mapped_column(UTC)
    deleted_by: Mapped[int | None] = mapped_column(ForeignKey("user_account.id"))
    current_analysis_id: Mapped[int | None] = mapped_column(
        ForeignKey("analysis.id", use_alter=True, name="fk_session_current_analysis"))
    files: Mapped[list[UploadFile]] = relationship(order_by="UploadFile.position", lazy="selectin")


class UploadFile(Base):
    __tablename__ = "upload_file"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("recording_session.id"), index=True)
    position: Mapped[int] = mapped_column(Integer)
    filename: Mapped[str] = mapped_column(String(255))
    size_bytes: Mapped[int] = mapped_column(BigInteger)
    sha256: Mapped[str] = mapped_column(String(64))
    # the whole file, only for files stored before revision 0007; newer ones are in UploadFileChunk
    content: Mapped[bytes | None] = deferred(mapped_column(LargeBinary, nullable=True))


class UploadFileChunk(Base):
    """One piece of an uploaded file: the file is the concatenation of its chunks in ``seq`` order (0, 1, …)."""

    __tablename__ = "upload_file_chunk"
    file_id: Mapped[int] = mapped_column(ForeignKey("upload_file.id"), primary_key=True)
    seq: Mapped[int] = mapped_column(Integer, primary_key=True)
    data: Mapped[bytes] = mapped_column(LargeBinary)


class Analysis(Base):
    __tablename__ = "analysis"
    __table_args__ = (Index("ix_analysis_status_heartbeat", "status", "heartbeat_at"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("recording_session.id"), index=True)
    status: Mapped[str] = mapped_column(String(10), default="queued")
    stage: Mapped[str] = mapped_column(String(40), default="queued")
    progress_pct: Mapped[float] = mapped_column(Float, default=0.0)
    estimator_version: Mapped[str | None] = mapped_column(String(40))
    requested_at: Mapped[datetime] = mapped_column(UTC, default=utcnow)
    enqueued_at: Mapped[datetime | None] = mapped_column(UTC)
    started_at: Mapped[datetime | None] = mapped_column(UTC)
    finished_at: Mapped[datetime | None] = mapped_column(UTC)
    heartbeat_at: Mapped[datetime | None] = mapped_column(UTC)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    worker: Mapped[str | None] = mapped_column(String(200))
    error_message: Mapped[str | None] = mapped_column(Text)
    warnings: Mapped[list] = mapped_column(JSON, default=list)     # [{"code", "text"}], as parse_warnings
    quality: Mapped[dict | None] = mapped_column(JSON)
    # repetitions or strides (estimator.repetitions.Cycle.to_dict()), and the numbers of the ones the
    # clinician excluded from the statistics
    cycles: Mapped[list | None] = mapped_column(JSON)
    excluded_cycles: Mapped[list] = mapped_column(JSON, default=list, server_default="[]")
    result_npz: Mapped[bytes | None] = deferred(mapped_column(LargeBinary))
    # the photo alignment this analysis used (None: the default standing calibration)
    alignment_id: Mapped[int | None] = mapped_column(ForeignKey("session_alignment.id", use_alter=True,
                                                                name="fk_analysis_alignment"))


class SessionPhoto(Base):
    """A standing photo of a session (patient data: stored with the session, verbatim).  Every upload is a
    new row; the newest per view is the current one.  ``detection``: what the detector found
    (candidates, problems, exposure); ``points``: the markers used, detected or placed by hand
    (landmark → {x, y, manual, confidence, …}); ``tilts``: segment → {tilt_deg, sd_deg} in the photo's
    plane, None while the photo cannot be used (``problems`` says why)."""
    __tablename__ = "session_photo"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("recording_session.id"), index=True)
    view: Mapped[str] = mapped_column(String(5))                    # side | front
    filename: Mapped[str] = mapped_column(String(255))
    size_bytes: Mapped[int] = mapped_column(BigInteger)
    sha256: Mapped[str] = mapped_column(String(64))
    width: Mapped[int] = mapped_column(Integer)                     # of the upright (EXIF-turned) image
    height: Mapped[int] = mapped_column(Integer)
    exif_orientation: Mapped[int] = mapped_column(Integer, default=1)
    roll_deg: Mapped[float | None] = mapped_column(Float)           # None: image vertical taken as true vertical
    facing: Mapped[str | None] = mapped_column(String(5))           # side photo: the edge the patient faces
    detection: Mapped[dict] = mapped_column(JSON, default=dict)
    points: Mapped[dict] = mapped_column(JSON, default=dict)
    problems: Mapped[list] = mapped_column(JSON, default=list)
    tilts: Mapped[dict | None] = mapped_column(JSON)
    uploaded_at: Mapped[datetime] = mapped_column(UTC, default=utcnow)
    uploaded_by: Mapped[int | None] = mapped_column(ForeignKey("user_account.id"))
    updated_at: Mapped[datetime] = mapped_column(UTC, default=utcnow)
    content: Mapped[bytes] = deferred(mapped_column(LargeBinary))
    annotated: Mapped[bytes | None] = deferred(mapped_column(LargeBinary))


class SessionAlignment(Base):
    """A saved photo alignment (backend/photo/alignment_file.py document).  The newest one not removed is
    used by the session's analyses; removing it returns to the default calibration."""
    __tablename__ = "session_alignment"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("recording_session.id"), index=True)
    document: Mapped[dict] = mapped_column(JSON)
    side_photo_id: Mapped[int | None] = mapped_column(ForeignKey("session_photo.id"))
    front_photo_id: Mapped[int | None] = mapped_column(ForeignKey("session_photo.id"))
    created_at: Mapped[datetime] = mapped_column(UTC, default=utcnow)
    created_by: Mapped[int | None] = mapped_column(ForeignKey("user_account.id"))
    removed_at: Mapped[datetime | None] = mapped_column(UTC)
    removed_by: Mapped[int | None] = mapped_column(ForeignKey("user_account.id"))


class AuditEvent(Base):
    """Who saw or changed which patient's data, when.  Append-only."""
    __tablename__ = "audit_event"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    at: Mapped[datetime] = mapped_column(UTC, default=utcnow, index=True)
    clinic_id: Mapped[int | None] = mapped_column(ForeignKey("clinic.id"), index=True)
    user_id: Mapped[int | None] = mapped_column(ForeignKey("user_account.id"))
    action: Mapped[str] = mapped_column(String(40))
    patient_id: Mapped[int | None] = mapped_column(ForeignKey("patient.id"), index=True)
    session_id: Mapped[int | None] = mapped_column(ForeignKey("recording_session.id"))
    client: Mapped[str | None] = mapped_column(String(100))
    detail: Mapped[dict] = mapped_column(JSON, default=dict)


LIVE_ACTIVE = ("connecting", "recording", "stopped", "disconnected")   # a capture not yet stored nor closed


class LiveCaptureRow(Base):
    """A live capture (backend/services/live.py), visible to every API process: the process that runs its
    recorder (``owner``, on machine ``host``) writes its status every second (``status``: the JSON of
    GET /api/live/{id}; ``heartbeat_at``), and other processes reach it through ``request`` (stop or
    discard, by whom), answered in ``reply``.  ``state``: connecting | recording | stopped | disconnected
    while it is open; stored | discarded | interrupted when closed (``error`` says why it was
    interrupted).  ``directory``: where its raw logs are, on ``host``."""
    __tablename__ = "live_capture"
    __table_args__ = (Index("ix_live_capture_clinic_state", "clinic_id", "state"),)
    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    clinic_id: Mapped[int] = mapped_column(ForeignKey("clinic.id"))
    user_id: Mapped[int | None] = mapped_column(ForeignKey("user_account.id"))
    patient_id: Mapped[int] = mapped_column(ForeignKey("patient.id"))
    side: Mapped[str] = mapped_column(String(10))
    task: Mapped[str] = mapped_column(String(10))
    thigh_id: Mapped[str] = mapped_column(String(40))
    shank_id: Mapped[str] = mapped_column(String(40))
    rate_hz: Mapped[int] = mapped_column(Integer)
    kind: Mapped[str] = mapped_column(String(10))
    port: Mapped[str] = mapped_column(String(300))
    port2: Mapped[str | None] = mapped_column(String(300))
    host: Mapped[str] = mapped_column(String(255))
    directory: Mapped[str] = mapped_column(String(1000))
    state: Mapped[str] = mapped_column(String(12), default="connecting")
    owner: Mapped[str | None] = mapped_column(String(200))
    heartbeat_at: Mapped[datetime | None] = mapped_column(UTC)
    started_at: Mapped[datetime] = mapped_column(UTC, default=utcnow)
    ended_at: Mapped[datetime | None] = mapped_column(UTC)
    status: Mapped[dict] = mapped_column(JSON, default=dict)
    request: Mapped[dict | None] = mapped_column(JSON)
    reply: Mapped[dict | None] = mapped_column(JSON)
    session_id: Mapped[int | None] = mapped_column(ForeignKey("recording_session.id"))
    analysis_id: Mapped[int | None] = mapped_column(Integer)
    error: Mapped[str | None] = mapped_column(Text)


class LivePort(Base):
    """A serial port of machine ``host`` that a live capture holds while its recorder runs: the primary
    key makes a second capture on it, from any API process, a clear 409."""
    __tablename__ = "live_port"
    host: Mapped[str] = mapped_column(String(255), primary_key=True)
    port: Mapped[str] = mapped_column(String(300), primary_key=True)
    capture_id: Mapped[str] = mapped_column(ForeignKey("live_capture.id"), index=True)
