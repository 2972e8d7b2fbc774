"""Uploaded files in the database, verbatim, one chunk of at most :data:`CHUNK_BYTES` per row.

Storing and reading a file goes chunk by chunk, so that neither the API (storing an upload) nor a worker
(staging it for an analysis) ever holds a whole file in memory: a 2 h recording is about 180 MB of CSV
(issue 15.6).  Each chunk is read with its own query, which streams the same way on SQLite and PostgreSQL
(psycopg would otherwise fetch a whole result set into the client).  Files stored before revision 0007
have their bytes in ``upload_file.content`` and are read from there.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import BinaryIO

from sqlalchemy import insert, select
from sqlalchemy.orm import Session

from backend.db.models import UploadFile, UploadFileChunk

CHUNK_BYTES = 1 << 20      # 1 MiB: few rows per file, small enough for every driver's parameter buffers


class StoredFileDamaged(RuntimeError):
    """The stored bytes of an upload are not the ones that were uploaded (a chunk missing or altered)."""


def store_file(db: Session, *, session_id: int, position: int, filename: str, path: Path) -> UploadFile:
    """Add the file at ``path`` to ``db`` as upload ``position`` of the session, with its size and SHA-256;
    the caller commits.  Reads and inserts one chunk at a time."""
    row = UploadFile(session_id=session_id, position=position, filename=filename, size_bytes=0, sha256="",
                     content=None)
    db.add(row)
    db.flush()                                   # its id, for the chunks
    digest, size = hashlib.sha256(), 0
    with open(path, "rb") as fh:
        seq = 0
        while data := fh.read(CHUNK_BYTES):
            db.execute(insert(UploadFileChunk), [{"file_id": row.id, "seq": seq, "data": data}])
            digest.update(data)
            size += len(data)
            seq += 1
    row.size_bytes, row.sha256 = size, digest.hexdigest()
    return row


def copy_file(db: Session, file_id: int, out: BinaryIO) -> int:
    """Write the stored bytes of upload ``file_id`` to ``out``, one chunk at a time; returns their size.
    Raises :class:`StoredFileDamaged` when a chunk is missing or the bytes do not have the stored size and
    SHA-256, so that an analysis never runs on bytes other than the clinic's upload."""
    filename, size_bytes, sha256, legacy = db.execute(
        select(UploadFile.filename, UploadFile.size_bytes, UploadFile.sha256, UploadFile.content)
        .where(UploadFile.id == file_id)).one()
    digest, size = hashlib.sha256(), 0
    if legacy is not None:
        pieces = [legacy]
    else:
        seqs = db.scalars(select(UploadFileChunk.seq).where(UploadFileChunk.file_id == file_id)
                          .order_by(UploadFileChunk.seq)).all()
        if seqs != list(range(len(seqs))):
            missing = sorted(set(range(max(seqs, default=-1) + 1)) - set(seqs))
            raise StoredFileDamaged(f"the stored copy of {filename!r} is damaged: chunk {missing[0]} is missing")
        pieces = (db.scalar(select(UploadFileChunk.data).where(UploadFileChunk.file_id == file_id,
                                                                UploadFileChunk.seq == seq)) for seq in seqs)
    for data in pieces:
        out.write(data)
        digest.update(data)
        size += len(data)
    if size != size_bytes or digest.hexdigest() != sha256:
        raise StoredFileDamaged(f"the stored copy of {filename!r} is damaged: {size} bytes with SHA-256 "
                                f"{digest.hexdigest()[:12]}…, uploaded {size_bytes} bytes with {sha256[:12]}…")
    return size
