"""backend.photo.image: EXIF orientation (all eight, both byte orders), and clear refusals of non-images."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from backend.photo.errors import PhotoError
from backend.photo.image import exif_orientation, load_photo
from tests.backend.photo.synthetic import _store_turned, add_exif_orientation


def _pattern() -> np.ndarray:
    """A 300×400 (w×h) upright image whose every corner differs: red top-left, green top-right, blue bottom."""
    img = np.full((400, 300, 3), 128, np.uint8)
    img[:100, :100] = (0, 0, 255)
    img[:100, -100:] = (0, 255, 0)
    img[-100:, :100] = (255, 0, 0)
    img[-100:, -100:] = (255, 255, 255)
    return img


@pytest.mark.parametrize("big_endian", [False, True])
@pytest.mark.parametrize("orientation", range(1, 9))
def test_exif_orientation_is_applied(orientation, big_endian):
    upright = _pattern()
    stored = _store_turned(upright, orientation)
    jpeg = cv2.imencode(".jpg", stored, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes()
    if orientation != 1:
        jpeg = add_exif_orientation(jpeg, orientation, big_endian=big_endian)
    assert exif_orientation(jpeg) == orientation
    photo = load_photo(jpeg, "p.jpg")
    assert photo.exif_orientation == orientation
    assert (photo.width, photo.height) == (300, 400)
    # corners back where they belong (JPEG: compare block means)
    got = photo.bgr.astype(float)
    for sl in ((slice(10, 90), slice(10, 90)), (slice(10, 90), slice(-90, -10)), (slice(-90, -10), slice(10, 90))):
        assert np.abs(got[sl].mean(axis=(0, 1)) - upright[sl].mean(axis=(0, 1))).max() < 8


def test_refusals_name_the_file():
    with pytest.raises(PhotoError, match="side.jpg: the file is empty"):
        load_photo(b"", "side.jpg")
    with pytest.raises(PhotoError, match="side.jpg: not a readable image"):
        load_photo(b"this is a CSV file\n1,2,3\n", "side.jpg")
    with pytest.raises(PhotoError, match="HEIC"):
        load_photo(b"\x00\x00\x00\x18ftypheic\x00\x00\x00\x00mif1heic" + bytes(64), "IMG_0001.HEIC")
    tiny = cv2.imencode(".png", np.zeros((100, 80, 3), np.uint8))[1].tobytes()
    with pytest.raises(PhotoError, match="only 80×100 pixels"):
        load_photo(tiny, "t.png")
    # a truncated JPEG is not an image either, and never a traceback from OpenCV
    good = cv2.imencode(".jpg", _pattern())[1].tobytes()
    with pytest.raises(PhotoError, match="not a readable image"):
        load_photo(good[:200], "cut.jpg")


def test_unreadable_exif_is_ignored():
    good = cv2.imencode(".jpg", _pattern())[1].tobytes()
    broken = good[:2] + b"\xff\xe1\x00\x10Exif\x00\x00II*\x00\xff\xff" + good[2:]
    assert exif_orientation(broken) == 1
    assert exif_orientation(b"not a jpeg") == 1
