"""Staging: the client's files copied under safe names into a locked directory of their own under
``<data dir>/tmp`` (the readers take paths), and the sweep that removes what a killed process left."""

from __future__ import annotations

import logging
import os
import re
import shutil
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from sqlalchemy.orm import Session

from backend.services import upload_store

log = logging.getLogger("genulab.jobs")


@dataclass(frozen=True)
class StagedFile:
    filename: str        # the name the client gave (sanitised to a base name)
    path: Path           # where the bytes are on disk now


def safe_filename(name: str | None, position: int) -> str:
    base = os.path.basename((name or "").replace("\\", "/")).strip()
    base = re.sub(r"[^\w.\- ()+]", "_", base)[:200].lstrip(".")
    return base or f"upload-{position + 1}"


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
