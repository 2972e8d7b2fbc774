"""Reading a generated PDF the way a test must: text per page (pdfplumber), font dictionaries (pypdf),
page images (pdftoppm from poppler-utils).  Independent of the report code on purpose."""

from __future__ import annotations

import functools
import io
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np


@functools.lru_cache(maxsize=4)
def _document(pdf: bytes):
    """The parsed PDF, kept for the next question about the same bytes (pdfminer's parse is the slow part;
    pdfplumber caches each page's objects on the page)."""
    import pdfplumber

    return pdfplumber.open(io.BytesIO(pdf))


@functools.lru_cache(maxsize=4)
def _texts(pdf: bytes) -> tuple[str, ...]:
    return tuple(p.extract_text() or "" for p in _document(pdf).pages)


def pages_text(pdf: bytes) -> list[str]:
    return list(_texts(pdf))


def lines(pdf: bytes) -> list[str]:
    return [ln.strip() for text in pages_text(pdf) for ln in text.splitlines()]


def printed(value: float | None, decimals: int) -> str:
    """How a number is printed in the report's tables: fixed decimals, U+2212 minus, no negative zero."""
    if value is None:
        return "–"
    s = f"{value:.{decimals}f}"
    if s.startswith("-"):
        s = s[1:] if float(s) == 0 else "\u2212" + s[1:]
    return s


def find(pdf: bytes, text: str) -> list[tuple[int, dict]]:
    """(page index, bbox in PDF points from the top-left) of every occurrence of ``text``."""
    out = []
    for i, page in enumerate(_document(pdf).pages):
        for hit in page.search(re.escape(text), regex=True):
            out.append((i, {k: hit[k] for k in ("x0", "x1", "top", "bottom")}))
    return out


def font_embedding(pdf: bytes) -> tuple[list[str], list[str]]:
    """(embedded, not embedded) base font names of every font used on every page, Form XObjects included."""
    from pypdf import PdfReader
    from pypdf.generic import IndirectObject

    def res(obj):
        return obj.get_object() if isinstance(obj, IndirectObject) else obj

    embedded, missing, seen = [], [], set()

    def walk(resources):
        resources = res(resources) or {}
        for _, font in (res(resources.get("/Font")) or {}).items():
            font = res(font)
            if id(font) in seen:
                continue
            seen.add(id(font))
            descs = [res(d) for d in res(font.get("/DescendantFonts")) or []] or [font]
            fd = [res(d.get("/FontDescriptor")) for d in descs if d.get("/FontDescriptor") is not None]
            ok = bool(fd) and all(any(k in f for k in ("/FontFile", "/FontFile2", "/FontFile3")) for f in fd)
            (embedded if ok else missing).append(str(font.get("/BaseFont")))
        for _, xo in (res(resources.get("/XObject")) or {}).items():
            xo = res(xo)
            if xo.get("/Subtype") == "/Form" and "/Resources" in xo:
                walk(xo["/Resources"])

    for page in PdfReader(io.BytesIO(pdf)).pages:
        walk(page.get("/Resources"))
    return embedded, missing


def render_page(pdf: bytes, page: int, dpi: int, workdir: Path) -> np.ndarray:
    """Page ``page`` (1-based) as an (H, W, 3) uint8 RGB array, rendered by poppler's pdftoppm."""
    from PIL import Image

    exe = shutil.which("pdftoppm")
    assert exe, "pdftoppm not found: apt-get install poppler-utils"
    src = workdir / "report.pdf"
    src.write_bytes(pdf)
    subprocess.run([exe, "-r", str(dpi), "-f", str(page), "-l", str(page), "-png", "-singlefile", str(src),
                    str(workdir / f"page-{page}")], check=True, timeout=60)
    return np.asarray(Image.open(workdir / f"page-{page}.png").convert("RGB"))


def colour_mask(img: np.ndarray, hex_colour: str, tol: int = 40) -> np.ndarray:
    """Pixels within ``tol`` (per channel) of a colour."""
    rgb = np.array([int(hex_colour[i:i + 2], 16) for i in (1, 3, 5)])
    return np.all(np.abs(img.astype(int) - rgb) <= tol, axis=-1)
