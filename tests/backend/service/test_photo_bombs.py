"""Issue 15.5: decompression bombs through the photo upload, over real HTTP against `genulab serve` on
127.0.0.1.  Only JPEG and PNG are accepted (by signature); the size their header declares is checked before
anything is decoded (also a JPEG whose header the old hand-written parser could not walk), so a small file
declaring a huge image gets a quick 422 naming the file, and the server's memory stays small.  The files
here are a few hundred bytes that *declare* big images; none is ever decoded."""

from __future__ import annotations

import io
import struct
import time
import zlib

import cv2
import numpy as np
import pytest
from PIL import Image

from tests.backend.service.harness import Api


def _put(api: Api, sid: int, name: str, content: bytes):
    return api.http.put(f"/api/sessions/{sid}/photos/side", headers=api._csrf(),
                        files={"file": (name, content, "application/octet-stream")})


def _jpeg(w: int, h: int, fill: bool = False) -> bytes:
    """A 300² JPEG whose frame header says w×h (the entropy data then runs short: a decoder that believed
    it fills w×h×3 bytes).  ``fill``: 0xFF fill bytes before the frame marker, as the JPEG standard allows."""
    j = cv2.imencode(".jpg", np.full((300, 300, 3), 128, np.uint8))[1].tobytes()
    i = j.index(b"\xff\xc0")
    sof = j[i:i + 5] + struct.pack(">HH", h, w) + j[i + 9:]
    return j[:i] + (b"\xff\xff\xff" if fill else b"") + sof


def _png(w: int, h: int) -> bytes:
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    chunk = lambda t, d: struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d))  # noqa: E731
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\x00" * 64))
            + chunk(b"IEND", b""))


def _webp(w: int, h: int) -> bytes:
    """A lossless WebP whose VP8L header says w×h (the 10 KB WebP of 16383² decoded for 174 s and 4.8 GB)."""
    b = io.BytesIO()
    Image.new("RGB", (300, 400), (90, 120, 150)).save(b, "WEBP", lossless=True)
    data = bytearray(b.getvalue())
    assert data[12:16] == b"VP8L" and data[20] == 0x2F
    bits = struct.unpack("<I", data[21:25])[0]
    bits = (bits & ~((1 << 28) - 1)) | (w - 1) | ((h - 1) << 14)
    data[21:25] = struct.pack("<I", bits)
    return bytes(data)


def _tiff(w: int, h: int) -> bytes:
    """A minimal TIFF header declaring w×h, 8-bit RGB, uncompressed (the 15 MB TIFF of 30000² took 15.7 GB)."""
    entries = [(256, 4, 1, w), (257, 4, 1, h), (258, 3, 1, 8), (259, 3, 1, 1), (262, 3, 1, 2), (273, 4, 1, 8),
               (277, 3, 1, 3), (278, 4, 1, h), (279, 4, 1, w * h * 3)]
    ifd = struct.pack("<H", len(entries)) + b"".join(struct.pack("<HHII", *e) for e in entries) + b"\0\0\0\0"
    return b"II*\x00" + struct.pack("<I", 8 + 64) + bytes(64) + ifd


def _peak_rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as fh:
        return next(int(line.split()[1]) for line in fh if line.startswith("VmHWM")) / 1024


@pytest.fixture(scope="module")
def photo_session(sqlite_server, lunge_csv):
    api = Api(sqlite_server.base_url)
    from tests.backend.service.conftest import CLINIC_A
    api.login(*CLINIC_A[:2])
    pid = api.create_patient("Photo Bombs")
    r = api.upload(pid, [("lunge.csv", lunge_csv)])
    assert r.status_code == 201, r.text
    return api, r.json()["id"]


def test_only_jpeg_and_png_are_accepted(photo_session):
    """A WebP or TIFF of an ordinary size is refused by its signature, naming the file and the format."""
    api, sid = photo_session
    for name, content, fmt in (("side.webp", _webp(300, 400), "WebP"), ("side.tif", _tiff(300, 400), "TIFF")):
        r = _put(api, sid, name, content)
        assert r.status_code == 422, (name, r.status_code, r.text)
        detail = r.json()["detail"]
        assert name in detail and fmt in detail and "JPEG or PNG" in detail, detail
    ok = cv2.imencode(".png", np.full((400, 300, 3), 200, np.uint8))[1].tobytes()
    assert _put(api, sid, "ok.png", ok).status_code == 201          # a PNG still goes through


def test_declared_size_is_checked_before_decoding(photo_session, sqlite_server):
    api, sid = photo_session
    cases = [
        # a JPEG with fill bytes before its frame header: the old parser gave up and OpenCV decoded it
        ("fill.jpg", _jpeg(7100, 7100, fill=True), "7100×7100"),
        ("big.jpg", _jpeg(8000, 8000), "8000×8000"),
        ("big.png", _png(8000, 8000), "8000×8000"),
        ("bomb.jpg", _jpeg(30000, 30000, fill=True), "30000×30000"),
        ("bomb.png", _png(60000, 60000), "more than 50 MP"),
        ("bomb.webp", _webp(16383, 16383), "WebP"),
        ("bomb.tif", _tiff(30000, 30000), "TIFF"),
    ]
    for name, content, said in cases:
        assert len(content) < 4000, (name, len(content))
        t0 = time.monotonic()
        r = _put(api, sid, name, content)
        took = time.monotonic() - t0
        assert r.status_code == 422, (name, r.status_code, r.text[:300])
        detail = r.json()["detail"]
        assert name in detail and said in detail, (name, detail)
        assert took < 5, (name, took)                                 # refused from the header, not decoded
    assert _peak_rss_mb(sqlite_server.proc.pid) < 1000, _peak_rss_mb(sqlite_server.proc.pid)
    assert api.get("/api/health").status_code == 200


def test_a_jpeg_without_a_size_or_with_thousands_of_scans_is_refused(photo_session):
    api, sid = photo_session
    no_height = _jpeg(4000, 0)
    r = _put(api, sid, "dnl.jpg", no_height)
    assert r.status_code == 422 and "dnl.jpg" in r.json()["detail"], r.text
    j = cv2.imencode(".jpg", np.full((300, 300, 3), 128, np.uint8))[1].tobytes()
    scans = j[:-2] + b"\xff\xda\x00\x08\x01\x01\x00\x00\x3f\x00" * 1500 + j[-2:]
    r = _put(api, sid, "scans.jpg", scans)
    assert r.status_code == 422 and "scans.jpg" in r.json()["detail"] and "scans" in r.json()["detail"], r.text
