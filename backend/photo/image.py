"""Decode a photo (JPEG, PNG, WebP, …) into an upright BGR array, honouring the EXIF orientation.

Phones store the sensor's pixels as they were read out and record in EXIF tag 0x0112 how to turn them for
display; a portrait photo is often stored landscape with orientation 6.  OpenCV is told to ignore the tag
(``IMREAD_IGNORE_ORIENTATION``) and it is applied here explicitly, so the behaviour does not depend on the
OpenCV build and the orientation that was applied can be reported.  Marker pixel coordinates everywhere in
genulab refer to the upright image.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import cv2
import numpy as np

from backend.photo.errors import PhotoError

MAX_PIXELS = 50_000_000   # a 50 MP photo is the largest accepted (decoding bomb guard)
MIN_SIDE_PX = 240


@dataclass(frozen=True)
class Photo:
    """An upright photo: ``bgr`` (H, W, 3) uint8; ``exif_orientation`` 1–8 as stored (1 = none)."""

    bgr: np.ndarray
    exif_orientation: int
    name: str

    @property
    def width(self) -> int:
        return int(self.bgr.shape[1])

    @property
    def height(self) -> int:
        return int(self.bgr.shape[0])


def exif_orientation(data: bytes) -> int:
    """The EXIF orientation (1–8) of a JPEG, 1 when absent or unreadable (never raises)."""
    try:
        return _jpeg_orientation(data)
    except (struct.error, IndexError, ValueError):
        return 1


def _jpeg_orientation(data: bytes) -> int:
    if data[:2] != b"\xff\xd8":
        return 1
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            return 1
        marker = data[i + 1]
        if marker in (0xD9, 0xDA):  # end of image / start of scan: no EXIF before the pixels
            return 1
        length = struct.unpack(">H", data[i + 2:i + 4])[0]
        if marker == 0xE1 and data[i + 4:i + 10] == b"Exif\x00\x00":
            return _tiff_orientation(data[i + 10:i + 2 + length])
        i += 2 + length
    return 1


def _tiff_orientation(tiff: bytes) -> int:
    order = {b"II": "<", b"MM": ">"}.get(tiff[:2])
    if order is None or struct.unpack(order + "H", tiff[2:4])[0] != 42:
        return 1
    ifd = struct.unpack(order + "I", tiff[4:8])[0]
    count = struct.unpack(order + "H", tiff[ifd:ifd + 2])[0]
    for k in range(count):
        entry = tiff[ifd + 2 + 12 * k: ifd + 14 + 12 * k]
        tag, typ = struct.unpack(order + "HH", entry[:4])
        if tag == 0x0112:
            fmt, raw = ("H", entry[8:10]) if typ == 3 else ("I", entry[8:12])
            value = struct.unpack(order + fmt, raw)[0]
            return int(value) if 1 <= value <= 8 else 1
    return 1


def apply_orientation(img: np.ndarray, orientation: int) -> np.ndarray:
    """Turn the stored pixels ``img`` (H, W, …) upright for EXIF ``orientation`` 1–8."""
    if orientation == 2:
        return cv2.flip(img, 1)
    if orientation == 3:
        return cv2.rotate(img, cv2.ROTATE_180)
    if orientation == 4:
        return cv2.flip(img, 0)
    if orientation == 5:
        return cv2.transpose(img)
    if orientation == 6:
        return cv2.rotate(img, cv2.ROTATE_90_CLOCKWISE)
    if orientation == 7:
        return cv2.rotate(cv2.transpose(img), cv2.ROTATE_180)
    if orientation == 8:
        return cv2.rotate(img, cv2.ROTATE_90_COUNTERCLOCKWISE)
    return img


def load_photo(data: bytes, name: str = "photo") -> Photo:
    """Decode ``data`` (the file's bytes) → an upright :class:`Photo`; :class:`PhotoError` naming ``name``
    if it is not a decodable image or is too small/too large."""
    if not isinstance(data, (bytes, bytearray, memoryview)) or len(data) == 0:
        raise PhotoError(f"{name}: the file is empty")
    data = bytes(data)
    head = data[:32]
    if head[4:12] in (b"ftypheic", b"ftypheix", b"ftypmif1", b"ftyphevc"):
        raise PhotoError(f"{name}: HEIC/HEIF photos cannot be read; set the phone camera to 'most compatible' "
                         "(JPEG) or export the photo as JPEG")
    size = _header_size(data)
    if size is not None and size[0] * size[1] > MAX_PIXELS:
        raise PhotoError(f"{name}: the image is {size[0]}×{size[1]} pixels, more than {MAX_PIXELS // 1_000_000} MP")
    buf = np.frombuffer(data, dtype=np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    if img is None:
        raise PhotoError(f"{name}: not a readable image (JPEG, PNG or WebP expected)")
    orientation = exif_orientation(data)
    img = np.ascontiguousarray(apply_orientation(img, orientation))
    if min(img.shape[:2]) < MIN_SIDE_PX:
        raise PhotoError(f"{name}: the image is only {img.shape[1]}×{img.shape[0]} pixels; at least "
                         f"{MIN_SIDE_PX} pixels on each side are needed")
    return Photo(bgr=img, exif_orientation=orientation, name=name)


def _header_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a JPEG SOF or PNG IHDR header without decoding, None if not found."""
    try:
        if data[:8] == b"\x89PNG\r\n\x1a\n":
            return struct.unpack(">II", data[16:24])
        if data[:2] == b"\xff\xd8":
            i = 2
            while i + 9 < len(data):
                if data[i] != 0xFF:
                    return None
                marker = data[i + 1]
                length = struct.unpack(">H", data[i + 2:i + 4])[0]
                if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
                    h, w = struct.unpack(">HH", data[i + 5:i + 9])
                    return w, h
                i += 2 + length
    except struct.error:
        return None
    return None


def encode_jpeg(img: np.ndarray, quality: int = 90) -> bytes:
    """BGR array → JPEG bytes."""
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # pragma: no cover - OpenCV always encodes a valid uint8 BGR array
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()
