"""Uploaded files stored in chunks (backend/services/upload_store.py, issue 15.6): the bytes come back
verbatim on SQLite and PostgreSQL, files stored before the chunks still read, damage is detected, and
neither storing nor reading holds a whole file in memory."""

from __future__ import annotations

import hashlib
import io
import os
import tracemalloc
from datetime import UTC, datetime

import pytest
from sqlalchemy import delete, func, select, update

from backend.db.engine import migrate, session_factory
from backend.db.models import Clinic, Patient, RecordingSession, UploadFile, UploadFileChunk
from backend.services.upload_store import CHUNK_BYTES, StoredFileDamaged, copy_file, store_file

pytest_plugins = ["tests.backend.service.servers"]


@pytest.fixture(params=["sqlite", "postgresql"])
def db(request, tmp_path):
    url = (f"sqlite:///{tmp_path / 'genulab.db'}" if request.param == "sqlite"
           else request.getfixturevalue("pg_url"))
    migrate(url, tmp_path / "migrate.lock")
    with session_factory(url)() as s:
        yield s


def _session_id(db) -> int:
    clinic = Clinic(name="Chunk Clinic")
    db.add(clinic)
    db.flush()
    patient = Patient(clinic_id=clinic.id, display_name="P1", pseudonym="P-0001")
    db.add(patient)
    db.flush()
    sess = RecordingSession(clinic_id=clinic.id, patient_id=patient.id, format="csv", side="right",
                            task="lunge", sampling_rate_hz=100.0, duration_s=1.0, n_samples=100,
                            recorded_at=datetime(2026, 1, 1, tzinfo=UTC))
    db.add(sess)
    db.flush()
    return sess.id


def _copied(db, file_id: int) -> bytes:
    out = io.BytesIO()
    size = copy_file(db, file_id, out)
    assert size == len(out.getvalue())
    return out.getvalue()


@pytest.mark.parametrize("size", [0, 1, CHUNK_BYTES, 2 * CHUNK_BYTES + 12345])
def test_a_file_comes_back_verbatim_in_chunks_of_at_most_one_mib(db, tmp_path, size):
    content = os.urandom(size)
    path = tmp_path / "walk.csv"
    path.write_bytes(content)
    row = store_file(db, session_id=_session_id(db), position=0, filename="walk.csv", path=path)
    db.commit()
    assert (row.size_bytes, row.sha256) == (size, hashlib.sha256(content).hexdigest())
    assert db.scalar(select(UploadFile.content).where(UploadFile.id == row.id)) is None
    lengths = db.scalars(select(func.length(UploadFileChunk.data)).where(UploadFileChunk.file_id == row.id)
                         .order_by(UploadFileChunk.seq)).all()
    assert lengths == [min(CHUNK_BYTES, size - i) for i in range(0, size, CHUNK_BYTES)]
    assert _copied(db, row.id) == content


def test_a_file_stored_whole_before_the_chunks_still_reads(db):
    content = b"time_s,thigh_acc_x\n0.0,1.0\n"
    row = UploadFile(session_id=_session_id(db), position=0, filename="old.csv", size_bytes=len(content),
                     sha256=hashlib.sha256(content).hexdigest(), content=content)
    db.add(row)
    db.commit()
    assert _copied(db, row.id) == content


def _stored(db, tmp_path, size=3 * CHUNK_BYTES) -> int:
    path = tmp_path / "long.csv"
    path.write_bytes(os.urandom(size))
    row = store_file(db, session_id=_session_id(db), position=0, filename="long.csv", path=path)
    db.commit()
    return row.id


def test_a_missing_chunk_is_damage_named_by_file_and_chunk(db, tmp_path):
    file_id = _stored(db, tmp_path)
    db.execute(delete(UploadFileChunk).where(UploadFileChunk.file_id == file_id, UploadFileChunk.seq == 1))
    db.commit()
    with pytest.raises(StoredFileDamaged, match=r"'long.csv' is damaged: chunk 1 is missing"):
        copy_file(db, file_id, io.BytesIO())


@pytest.mark.parametrize("damage", ["altered", "last chunk lost"])
def test_altered_or_shortened_bytes_are_damage(db, tmp_path, damage):
    file_id = _stored(db, tmp_path)
    if damage == "altered":
        db.execute(update(UploadFileChunk).where(UploadFileChunk.file_id == file_id, UploadFileChunk.seq == 2)
                   .values(data=b"x" * CHUNK_BYTES))
    else:
        db.execute(delete(UploadFileChunk).where(UploadFileChunk.file_id == file_id, UploadFileChunk.seq == 2))
    db.commit()
    with pytest.raises(StoredFileDamaged, match=r"'long.csv' is damaged: \d+ bytes with SHA-256"):
        copy_file(db, file_id, io.BytesIO())


class _Sink(io.RawIOBase):
    def writable(self):
        return True

    def write(self, b):
        return len(b)


def test_storing_and_reading_hold_a_few_chunks_not_the_file(db, tmp_path):
    size = 48 * CHUNK_BYTES
    path = tmp_path / "long.csv"
    with open(path, "wb") as fh:
        for _ in range(48):
            fh.write(os.urandom(CHUNK_BYTES))
    sid = _session_id(db)
    tracemalloc.start()
    try:
        row = store_file(db, session_id=sid, position=0, filename="long.csv", path=path)
        db.commit()
        _, store_peak = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        assert copy_file(db, row.id, _Sink()) == size
        _, copy_peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    # a whole-file read would be 48 MiB; the chunks go one (plus the driver's copy) at a time
    assert store_peak < 6 * CHUNK_BYTES, store_peak
    assert copy_peak < 6 * CHUNK_BYTES, copy_peak
