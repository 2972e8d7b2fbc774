"""Getting the bytes of an input: a path, a bytes object (a web upload) or an open file object."""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from typing import Any, BinaryIO

from backend.formats.errors import FormatError


def load_bytes(source: Any, name: str | None, *, expected: str = "a file",
               binary: str | None = None) -> tuple[bytes, str]:
    """``(data, name)``: the bytes of ``source`` and the name to use in messages.

    ``expected`` completes "is a directory, expected …".  With ``binary`` (the format's name, e.g.
    "an .mtb log") a file object opened in text mode is refused — a text read has already mangled the
    bytes; otherwise its text is UTF-8 encoded.
    A missing or unreadable file is a :class:`FormatError`; a ``source`` of an unusable type a TypeError
    (a programming error, not bad input).
    """
    if isinstance(source, (bytes, bytearray, memoryview)):
        return bytes(source), name or "uploaded file"
    if hasattr(source, "read"):
        data = source.read()
        if isinstance(data, str):
            if binary:
                raise FormatError(f"{binary} is binary; the file was opened as text", file=name)
            data = data.encode("utf-8")
        return bytes(data), name or str(getattr(source, "name", "uploaded file"))
    fh, name = _open_path(source, name, expected)
    with fh:
        try:
            return fh.read(), name
        except OSError as exc:
            raise FormatError(f"cannot read the file ({exc.strerror or exc})", file=name) from None


def _open_path(source: Any, name: str | None, expected: str) -> tuple[BinaryIO, str]:
    """``source`` (a path) opened for binary reading, and the name to use in messages; its errors as
    :func:`load_bytes` describes them."""
    try:
        path = os.fspath(source)
    except TypeError:
        raise TypeError(f"source must be a path, bytes or a file object, not {type(source).__name__}") from None
    name = name or str(path)
    try:
        return open(path, "rb"), name
    except FileNotFoundError:
        raise FormatError("no such file", file=name) from None
    except IsADirectoryError:
        raise FormatError(f"is a directory, expected {expected}", file=name) from None
    except OSError as exc:
        raise FormatError(f"cannot read the file ({exc.strerror or exc})", file=name) from None


class Blocks:
    """The bytes of an input read in blocks, for readers that stream instead of holding the whole file.

    Iterating yields ``bytes`` blocks of at most ``block_bytes`` from the start of the input; iterating again
    starts over when :attr:`rereadable` (a path, a bytes object, a seekable file object), else it yields what
    is left.  :attr:`size` is the input's size in bytes when it is known before reading (a path, bytes).
    Use it as a context manager: a path is opened by :func:`open_blocks` and closed on exit (a file object
    passed in is left open, where a first full read left it).
    """

    def __init__(self, source: Any, name: str, block_bytes: int, *, fh: Any = None,
                 view: memoryview | None = None) -> None:
        self.name = name
        self.block_bytes = max(1, int(block_bytes))
        self._source, self._fh, self._view = source, fh, view
        # the size in bytes when known up front (a hint: a file may still grow while it is read)
        self.size: int | None = len(view) if view is not None else None
        self._fh_seekable = False            # a path that is a pipe or a device is read once, like a stream
        if fh is not None:
            st = os.fstat(fh.fileno())
            self._fh_seekable = fh.seekable()
            self.size = st.st_size if stat.S_ISREG(st.st_mode) else None
        self._start = None                   # a seekable file object: where it was when handed over
        if source is not None:
            try:
                self._start = source.tell() if source.seekable() else None
            except (AttributeError, OSError, ValueError):
                self._start = None
        self.rereadable = view is not None or self._fh_seekable or self._start is not None
        self._end = None                     # a file object: where a full read left it (restored on close)

    def __enter__(self) -> Blocks:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        if self._end is not None and self._start is not None:
            self._source.seek(self._end)     # a second read (from the start) leaves it where the first did
            self._end = None

    def __iter__(self) -> Iterator[bytes]:
        n = self.block_bytes
        if self._view is not None:
            view = self._view
            for i in range(0, len(view), n):
                yield bytes(view[i: i + n])
            return
        if self._fh is not None:
            fh = self._fh
            if self._fh_seekable:
                fh.seek(0)
            while True:
                try:
                    block = fh.read(n)
                except OSError as exc:
                    raise FormatError(f"cannot read the file ({exc.strerror or exc})", file=self.name) from None
                if not block:
                    return
                yield block
        source = self._source
        if self._start is not None:
            source.seek(self._start)
        while True:
            block = source.read(n)
            if not block:
                if self._start is not None and self._end is None:
                    self._end = source.tell()
                return
            yield block.encode("utf-8") if isinstance(block, str) else bytes(block)


def open_blocks(source: Any, name: str | None, block_bytes: int, *, expected: str = "a file") -> Blocks:
    """:func:`load_bytes` without reading the input whole: the same names, errors and text-mode handling
    (the text of a file object opened in text mode is UTF-8 encoded, block by block)."""
    if isinstance(source, (bytes, bytearray, memoryview)):
        view = memoryview(source)
        if view.ndim != 1 or view.itemsize != 1:
            view = view.cast("B") if view.c_contiguous else memoryview(bytes(view))
        return Blocks(None, name or "uploaded file", block_bytes, view=view)
    if hasattr(source, "read"):
        return Blocks(source, name or str(getattr(source, "name", "uploaded file")), block_bytes)
    fh, name = _open_path(source, name, expected)
    return Blocks(None, name, block_bytes, fh=fh)
