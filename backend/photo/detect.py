"""Find the coloured skin markers in one upright photo.

Per landmark colour (:mod:`backend.photo.palette`):

1. **threshold** in HSV (8-bit, full 0–255 hue scale; a wrapping hue range is two ``inRange`` calls),
   with minimum saturation and brightness;
2. **morphology**: opening (removes JPEG/noise speckles) then closing (fills specular holes), with a
   structuring element that grows with the image size;
3. **contours** (external), at several chroma levels (a vivid marker touching a duller area of similar
   hue separates from it at a higher level): candidates between a minimum area (a few pixels across) and
   0.5 % of the image, scored by *roundness* — from the isoperimetric circularity 4πA/P² and the fill of
   the minimum enclosing circle — times their colour contrast with the surroundings, so that squares,
   stripes, blotches and speckles of a coloured area lose against a round marker on skin;
4. **sub-pixel centroid**: an alpha matte along the colour axis from the surrounding skin to the marker's
   own colour, α = clip((p−b)·(m−b)/|m−b|², 0, 1) per pixel (p pixel, m marker median, b ring median,
   all BGR), and the α-weighted centroid; edge pixels that are half marker count half.

Problems that make the photo unusable are collected, not raised (the caller decides; the CLI and API turn
them into a :class:`~backend.photo.errors.PhotoError` with an annotated image): the photo under- or
over-exposed, a marker missing, two (nearly) equally good candidates of one colour.

Pixel coordinates: x to the right, y down, (0, 0) the centre of the top-left pixel of the upright image.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import cv2
import numpy as np

from backend.photo.image import Photo
from backend.photo.palette import DEFAULT_PALETTE, LANDMARKS, MarkerColour

SIZE_RATIO = 2.0           # a marker's radius this many times the others': something else
AMBIGUITY_RATIO = 0.8      # a second candidate scoring ≥ this fraction of the best makes the colour ambiguous
MIN_ROUNDNESS = 0.35       # below this a blob is not a marker at all
MAX_AREA_FRACTION = 0.005  # of the image
# exposure (V = max(B, G, R), 0–255, on a ≤ 800 px copy)
DARK_P98 = 60.0            # the brightest 2 % darker than this: under-exposed
DARK_MEDIAN = 18.0
CLIPPED_FRACTION = 0.30    # more than this fraction of pixels clipped white: over-exposed


@dataclass
class Candidate:
    """A blob of a marker colour: centroid (px, sub-pixel), area (px²), equivalent radius (px), roundness
    0–1, score (= roundness), and its bounding box (x, y, w, h)."""

    x: float
    y: float
    area_px: float
    radius_px: float
    roundness: float
    score: float
    bbox: tuple[int, int, int, int]
    contrast: float = 0.0

    def to_dict(self) -> dict:
        return {"x": round(self.x, 2), "y": round(self.y, 2), "area_px": round(self.area_px, 1),
                "radius_px": round(self.radius_px, 2), "roundness": round(self.roundness, 3)}


@dataclass
class Marker:
    """The chosen marker of one landmark.  ``sd_px``: one standard deviation of the centroid, px;
    ``confidence`` 0–1 (roundness, contrast and how clearly it beat the next candidate); ``manual``:
    placed or moved by hand."""

    landmark: str
    colour: str
    x: float
    y: float
    radius_px: float = 0.0
    roundness: float = 0.0
    confidence: float = 1.0
    sd_px: float = 0.5
    manual: bool = False

    def to_dict(self) -> dict:
        d = asdict(self)
        for k in ("x", "y", "radius_px", "sd_px"):
            d[k] = round(float(d[k]), 2)
        d["roundness"] = round(float(d["roundness"]), 3)
        d["confidence"] = round(float(d["confidence"]), 3)
        return d


@dataclass
class PhotoDetection:
    """What was found in one photo.  ``markers``: landmark → :class:`Marker` for the ones found
    unambiguously; ``candidates``: landmark → all candidates, best first; ``problems``: plain-words reasons
    the photo cannot be used as it is (empty when all three markers were found); ``exposure``: median and
    98th percentile of the brightness (0–255) and the clipped fraction."""

    view: str
    width: int
    height: int
    exif_orientation: int
    markers: dict[str, Marker] = field(default_factory=dict)
    candidates: dict[str, list[Candidate]] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    exposure: dict = field(default_factory=dict)
    palette: dict[str, str] = field(default_factory=dict)


def exposure_stats(bgr: np.ndarray) -> dict:
    """{"median", "p98", "clipped_fraction"} of the brightness V = max(B, G, R) on a ≤ 800 px copy."""
    scale = 800.0 / max(bgr.shape[:2])
    small = cv2.resize(bgr, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) if scale < 1 else bgr
    v = small.max(axis=2)
    clipped = np.mean(np.all(small >= 250, axis=2))
    return {"median": float(np.median(v)), "p98": float(np.percentile(v, 98)), "clipped_fraction": float(clipped)}


def exposure_problem(stats: dict) -> str | None:
    """A plain-words reason when the photo is too dark or too bright to find markers in, else None."""
    if stats["p98"] < DARK_P98 or stats["median"] < DARK_MEDIAN:
        return (f"the photo is under-exposed (too dark: median brightness {stats['median']:.0f}/255); "
                "take it again with more light or the flash")
    if stats["clipped_fraction"] > CLIPPED_FRACTION:
        return (f"the photo is over-exposed ({100 * stats['clipped_fraction']:.0f}% of it is pure white); "
                "take it again without direct light or flash on the skin")
    return None


def _kernel_size(shape) -> int:
    k = int(round(min(shape[:2]) / 500.0))
    return max(3, k | 1)


CHROMA_LEVELS = (35, 55, 85, 130)  # chroma max(B,G,R) − min(B,G,R) thresholds, 0–255
MIN_CONTRAST = 20.0               # |marker − surroundings| (BGR) below this: a speckle of a coloured area


def colour_mask(hsv: np.ndarray, colour: MarkerColour, chroma: np.ndarray | None = None,
                level: float = 0.0) -> np.ndarray:
    """uint8 mask (0/255) of the pixels of ``colour`` in an 8-bit ``HSV_FULL`` image (hue 0–255 ≙ 0–360°),
    optionally also with ``chroma`` (H, W) ≥ ``level``."""
    s_min = int(np.ceil(colour.min_saturation * 255))
    v_min = int(np.ceil(colour.min_value * 255))
    mask = np.zeros(hsv.shape[:2], np.uint8)
    for lo, hi in colour.hue_ranges:  # two ranges for a hue that wraps through 0°
        h_lo = int(np.floor(lo / 360.0 * 256.0))
        h_hi = min(255, int(np.ceil(hi / 360.0 * 256.0)) - 1) if hi < 360.0 else 255
        mask |= cv2.inRange(hsv, (h_lo, s_min, v_min), (h_hi, 255, 255))
    if chroma is not None and level > 0:
        mask &= np.where(chroma >= level, 255, 0).astype(np.uint8)
    return mask


def _roundness(contour: np.ndarray, area: float) -> float:
    perimeter = cv2.arcLength(contour, True)
    if perimeter <= 0 or area <= 0:
        return 0.0
    circularity = min(1.0, 4.0 * np.pi * area / perimeter**2)
    (_, _), r_enc = cv2.minEnclosingCircle(contour)
    fill = min(1.0, area / (np.pi * max(r_enc, 1e-6) ** 2))
    # digitised discs: circularity ≈ 0.85–0.9 and fill ≈ 0.8–0.9 for radii ≥ 3 px; squares ≈ 0.75 and 0.64
    return float(np.sqrt(circularity * fill) if circularity > 0 else 0.0) ** 1.5


def _subpixel_centroid(bgr: np.ndarray, contour: np.ndarray, bbox) -> tuple[float, float, float]:
    """α-matte centroid (x, y) and the marker/skin colour contrast |m − b| (0–441) of one blob."""
    x, y, w, h = bbox
    r_eq = 0.5 * max(w, h)
    pad = int(max(4, np.ceil(0.6 * r_eq)))
    x0, y0 = max(0, x - pad), max(0, y - pad)
    x1, y1 = min(bgr.shape[1], x + w + pad), min(bgr.shape[0], y + h + pad)
    roi = bgr[y0:y1, x0:x1].astype(np.float64)
    blob = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.drawContours(blob, [contour - np.array([x0, y0])], -1, 255, thickness=cv2.FILLED)
    k3 = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
    core = cv2.erode(blob, k3, iterations=max(1, int(r_eq // 4)))
    if not core.any():
        core = blob
    near = cv2.dilate(blob, k3, iterations=2)
    ring = cv2.dilate(blob, k3, iterations=pad) & ~cv2.dilate(blob, k3, iterations=3)
    m = np.median(roi[core > 0], axis=0)
    b = np.median(roi[ring > 0], axis=0) if ring.any() else np.zeros(3)
    axis = m - b
    contrast = float(np.linalg.norm(axis))
    if contrast < 10.0:  # marker barely differs from its surroundings: binary moments
        mom = cv2.moments(blob, binaryImage=True)
        return x0 + mom["m10"] / mom["m00"], y0 + mom["m01"] / mom["m00"], contrast
    alpha = np.clip(((roi - b) @ axis) / contrast**2, 0.0, 1.0) * (near > 0)
    total = alpha.sum()
    yy, xx = np.mgrid[y0:y1, x0:x1]
    return float((alpha * xx).sum() / total), float((alpha * yy).sum() / total), contrast


def find_candidates(bgr: np.ndarray, hsv: np.ndarray, colour: MarkerColour,
                    chroma: np.ndarray | None = None) -> list[Candidate]:
    """All round-enough, contrasting blobs of ``colour``, best first.

    The colour mask is taken at several chroma levels (:data:`CHROMA_LEVELS`): a vivid marker touching a
    duller area of a similar hue (navy shorts next to a blue marker, a green floor) merges with it at a low
    level and stands alone at a higher one.  The same object found at several levels counts once, in its
    best-scoring version.
    """
    if chroma is None:
        chroma = (bgr.max(axis=2).astype(np.int16) - bgr.min(axis=2)).astype(np.uint8)
    n_px = bgr.shape[0] * bgr.shape[1]
    min_area = max(12.0, 4e-6 * n_px)
    max_area = MAX_AREA_FRACTION * n_px
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (_kernel_size(bgr.shape),) * 2)
    found: list[Candidate] = []
    for level in CHROMA_LEVELS:
        mask = colour_mask(hsv, colour, chroma, level)
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, k)
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, k)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        for c in contours:
            area = float(cv2.contourArea(c))
            if not (min_area <= area <= max_area):
                continue
            roundness = _roundness(c, area)
            if roundness < MIN_ROUNDNESS:
                continue
            bbox = tuple(int(v) for v in cv2.boundingRect(c))
            cx, cy, contrast = _subpixel_centroid(bgr, c, bbox)
            if contrast < MIN_CONTRAST:
                continue
            score = roundness * min(1.0, contrast / 60.0)
            found.append(Candidate(x=cx, y=cy, area_px=area, radius_px=float(np.sqrt(area / np.pi)),
                                   roundness=roundness, score=score, bbox=bbox, contrast=contrast))
    found.sort(key=lambda c: -c.score)
    out: list[Candidate] = []
    for c in found:
        if all(np.hypot(c.x - o.x, c.y - o.y) > max(c.radius_px, o.radius_px) for o in out):
            out.append(c)
    return out


def _centroid_sd(c: Candidate) -> float:
    """One standard deviation of a centroid, px: 0.15 px plus noise that shrinks with the blob's size and
    contrast (measured on the synthetic photos: ≲ 0.3 px for markers 8–30 px across)."""
    return float(0.15 + 6.0 / (max(c.contrast, 10.0) * np.sqrt(max(c.radius_px, 1.0))))


def detect_markers(photo: Photo, view: str, palette: dict[str, MarkerColour] | None = None) -> PhotoDetection:
    """Markers of the three landmarks in ``photo`` (``view`` "side" or "front", used in messages).

    Never raises for a bad photo: problems are listed in ``PhotoDetection.problems``.
    """
    palette = palette or DEFAULT_PALETTE
    det = PhotoDetection(view=view, width=photo.width, height=photo.height, exif_orientation=photo.exif_orientation,
                         palette={k: v.name for k, v in palette.items()})
    det.exposure = exposure_stats(photo.bgr)
    problem = exposure_problem(det.exposure)
    if problem:
        det.problems.append(problem)
        return det
    hsv = cv2.cvtColor(photo.bgr, cv2.COLOR_BGR2HSV_FULL)
    chroma = cv2.subtract(photo.bgr.max(axis=2), photo.bgr.min(axis=2))
    ambiguous = {}
    for landmark in LANDMARKS:
        colour = palette[landmark]
        cands = find_candidates(photo.bgr, hsv, colour, chroma)
        det.candidates[landmark] = cands
        if not cands:
            det.problems.append(f"no {colour.name} ({landmark}) marker found")
            continue
        rivals = [c for c in cands[1:] if c.score >= AMBIGUITY_RATIO * cands[0].score]
        if rivals:
            ambiguous[landmark] = [cands[0]] + rivals
            continue
        det.markers[landmark] = _marker(landmark, colour, cands)
    # an ambiguous colour is resolved only by size: exactly one of the equally round candidates has the
    # size of the markers found unambiguously (all markers are the same size on the skin)
    sizes = [m.radius_px for m in det.markers.values()]
    for landmark, group in ambiguous.items():
        colour = palette[landmark]
        if sizes:
            ref = float(np.median(sizes))
            fits = [c for c in group if 0.7 <= c.radius_px / ref <= 1.4]
            if len(fits) == 1:
                det.markers[landmark] = _marker(landmark, colour, [fits[0]] + [c for c in group if c is not fits[0]],
                                                resolved_by_size=True)
                continue
        where = " and ".join(f"({c.x:.0f}, {c.y:.0f})" for c in group[:3])
        det.problems.append(f"two equally good {colour.name} ({landmark}) candidates at {where}: cover or remove "
                            "the other one, or place the marker by hand")
    # all markers are the same size on the skin: one much smaller or larger is something else
    if len(det.markers) == len(LANDMARKS):
        ref = float(np.median([m.radius_px for m in det.markers.values()]))
        for landmark, m in det.markers.items():
            if not (1 / SIZE_RATIO <= m.radius_px / ref <= SIZE_RATIO):
                det.problems.append(f"the {m.colour} ({landmark}) blob at ({m.x:.0f}, {m.y:.0f}) is "
                                    f"{m.radius_px / ref:.1f} times the size of the other markers: probably not "
                                    "the marker; place it by hand")
    return det


def _marker(landmark: str, colour: MarkerColour, cands: list[Candidate], resolved_by_size: bool = False) -> Marker:
    best = cands[0]
    ratio = cands[1].score / best.score if len(cands) > 1 else 0.0
    contrast_factor = min(1.0, best.contrast / 60.0)
    confidence = min(1.0, best.roundness / 0.7) * contrast_factor * (1.0 - ratio**2)
    if resolved_by_size:
        confidence *= 0.5
    return Marker(landmark=landmark, colour=colour.name, x=best.x, y=best.y, radius_px=best.radius_px,
                  roundness=best.roundness, confidence=float(np.clip(confidence, 0.0, 1.0)), sd_px=_centroid_sd(best))
