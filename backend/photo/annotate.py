"""The annotated preview of one photo: what was found, drawn on a (≤ 1600 px) copy, as JPEG bytes.

Chosen markers: a white-and-black ring with the landmark's name; other candidates of the colour: thin
yellow rings with "?"; the thigh and shank lines with their tilt; problems in a red banner at the top.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from backend.photo.detect import PhotoDetection
from backend.photo.image import encode_jpeg

MAX_SIDE_PX = 1600


def _text(img, text, org, scale, colour=(255, 255, 255), thickness=1):
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), thickness + 2, cv2.LINE_AA)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, thickness, cv2.LINE_AA)


@dataclass(frozen=True)
class _Canvas:
    """The reduced copy being drawn on: its pixel ``scale`` from the photo, font scale and line width."""

    img: np.ndarray
    scale: float
    fs: float
    lw: int


def annotate(bgr: np.ndarray, detection: PhotoDetection | None, *, points: dict | None = None,
             tilts_deg: dict | None = None, problems: list[str] | None = None, title: str = "") -> bytes:
    """JPEG bytes of the annotated photo.  ``points``: landmark → (x, y) px actually used (e.g. moved by
    hand; default the detection's markers); ``tilts_deg``: segment → tilt in degrees to print."""
    cv = _canvas(bgr)
    if points is None and detection is not None:
        points = {k: (m.x, m.y) for k, m in detection.markers.items()}
    points = points or {}
    if detection is not None:
        _draw_other_candidates(cv, detection, points)
    _draw_segment_lines(cv, points)
    _draw_chosen_markers(cv, detection, points)
    if tilts_deg:
        _draw_tilts(cv, points, tilts_deg)
    _draw_banner(cv, title, problems or [])
    return encode_jpeg(cv.img, 88)


def _canvas(bgr: np.ndarray) -> _Canvas:
    """A copy of the photo reduced to at most MAX_SIDE_PX, with the font scale and line width for its size."""
    scale = min(1.0, MAX_SIDE_PX / max(bgr.shape[:2]))
    img = cv2.resize(bgr, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) if scale < 1 else bgr.copy()
    fs = max(0.45, img.shape[1] / 1400.0)
    lw = max(1, int(round(img.shape[1] / 600.0)))
    return _Canvas(img, scale, fs, lw)


def _draw_other_candidates(cv: _Canvas, detection: PhotoDetection, points: dict) -> None:
    """Thin yellow rings with "?" on the candidates of each colour that are not the point used."""
    img, scale, fs, lw = cv.img, cv.scale, cv.fs, cv.lw
    for landmark, cands in detection.candidates.items():
        for c in cands:
            if landmark in points and np.hypot(c.x - points[landmark][0], c.y - points[landmark][1]) < 1.0:
                continue
            centre = (int(round(c.x * scale)), int(round(c.y * scale)))
            cv2.circle(img, centre, int(c.radius_px * scale) + 3 * lw, (0, 230, 255), lw, cv2.LINE_AA)
            _text(img, f"{landmark}?", (centre[0] + 6 * lw, centre[1] - 4 * lw), 0.8 * fs, (0, 230, 255))


def _draw_segment_lines(cv: _Canvas, points: dict) -> None:
    """The thigh (hip–knee) and shank (knee–ankle) lines."""
    for a, b in (("hip", "knee"), ("knee", "ankle")):
        if a in points and b in points:
            pa = tuple(int(round(v * cv.scale)) for v in points[a])
            pb = tuple(int(round(v * cv.scale)) for v in points[b])
            cv2.line(cv.img, pa, pb, (255, 255, 255), cv.lw, cv2.LINE_AA)


def _draw_chosen_markers(cv: _Canvas, detection: PhotoDetection | None, points: dict) -> None:
    """A white-and-black ring with a cross and the landmark's name on each point used."""
    img, scale, fs, lw = cv.img, cv.scale, cv.fs, cv.lw
    for landmark, (x, y) in points.items():
        r = 10 * lw
        if detection is not None and landmark in detection.markers:
            r = int(detection.markers[landmark].radius_px * scale) + 4 * lw
        centre = (int(round(x * scale)), int(round(y * scale)))
        cv2.circle(img, centre, r + lw, (0, 0, 0), lw + 2, cv2.LINE_AA)
        cv2.circle(img, centre, r, (255, 255, 255), lw, cv2.LINE_AA)
        cv2.drawMarker(img, centre, (255, 255, 255), cv2.MARKER_CROSS, 2 * r // 3, 1, cv2.LINE_AA)
        _text(img, landmark, (centre[0] + r + 4 * lw, centre[1] + 4 * lw), fs)


def _draw_tilts(cv: _Canvas, points: dict, tilts_deg: dict) -> None:
    """Each segment's tilt, printed at the middle of its line."""
    scale, fs = cv.scale, cv.fs
    for seg, (a, b) in (("thigh", ("hip", "knee")), ("shank", ("knee", "ankle"))):
        if seg in tilts_deg and a in points and b in points:
            mid = ((points[a][0] + points[b][0]) / 2 * scale, (points[a][1] + points[b][1]) / 2 * scale)
            _text(cv.img, f"{seg} {tilts_deg[seg]:+.1f} deg", (int(mid[0]) - int(200 * fs), int(mid[1])), fs,
                  (255, 255, 160))


def _draw_banner(cv: _Canvas, title: str, problems: list[str]) -> None:
    """The title, then each problem wrapped to the image width on a red band, from the top down."""
    img, fs = cv.img, cv.fs
    y = int(28 * fs)
    if title:
        _text(img, title, (8, y), fs)
        y += int(28 * fs)
    for p in problems:
        for ln in _wrap(p, fs, img.shape[1] - 16):
            (tw, th), _ = cv2.getTextSize(ln, cv2.FONT_HERSHEY_SIMPLEX, fs, 1)
            cv2.rectangle(img, (4, y - th - 6), (12 + tw, y + 6), (0, 0, 170), cv2.FILLED)
            cv2.putText(img, ln, (8, y), cv2.FONT_HERSHEY_SIMPLEX, fs, (255, 255, 255), 1, cv2.LINE_AA)
            y += th + 14


def _wrap(text: str, fs: float, width: int) -> list[str]:
    """``text`` as lines no wider than ``width`` px at font scale ``fs`` (a wider word gets a line of its own)."""
    words, line = text.split(), ""
    lines = []
    for w in words:
        if cv2.getTextSize(line + " " + w, cv2.FONT_HERSHEY_SIMPLEX, fs, 1)[0][0] > width:
            lines.append(line)
            line = w
        else:
            line = (line + " " + w).strip()
    lines.append(line)
    return lines
