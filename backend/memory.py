"""Giving memory back to the operating system after a large job (issue 15.6)."""

from __future__ import annotations


def release_memory() -> None:
    """Collect the reference cycles (matplotlib's figures and WeasyPrint's layout tree hold many) and return
    the freed heap to the operating system.  glibc keeps freed memory in its arenas otherwise: after a 2 h
    recording's analysis about 450 MB stayed with the process, after a long report hundreds of MB."""
    import ctypes
    import gc

    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):      # not glibc (musl, macOS): the collection is all there is
        pass
