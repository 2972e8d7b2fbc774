"""Marker pixels → segment tilts (the sign convention is :mod:`estimator.alignment`'s).

In an upright photo with x to the right and y down, the direction from a segment's proximal marker P to its
distal marker D makes the angle ``atan2(Dx − Px, Dy − Py)`` with the image's downward direction, positive
towards the image's right edge.  The camera roll ``roll_deg`` is the same kind of angle for true down
(gravity) — 0 when the phone was held exactly upright — so the segment's angle from true vertical is the
difference.  Which image direction is anterior (side photo) or medial (front photo) turns it into the
anatomical tilt:

* side photo: the patient faces the image's right edge (right leg, default) or left edge (left leg,
  default; ``facing`` overrides) → sagittal tilt = ±(angle − roll), + when anterior is the image's right;
* front photo: the patient faces the camera, so the subject's left is the image's right: medial is the
  image's right for the right leg, the image's left for the left leg → frontal tilt = ±(angle − roll).
"""

from __future__ import annotations

import numpy as np

from estimator.alignment import MAX_TILT

SEGMENTS = {"thigh": ("hip", "knee"), "shank": ("knee", "ankle")}


def default_facing(leg: str) -> str:
    """The image edge the patient faces in a side photo taken from the lateral side of ``leg``."""
    return "right" if leg == "right" else "left"


def image_angle(p: tuple[float, float], d: tuple[float, float]) -> float:
    """Angle (rad) of the direction proximal ``p`` → distal ``d`` (pixels) from the image's downward
    direction, positive towards the image's right edge."""
    return float(np.arctan2(d[0] - p[0], d[1] - p[1]))


def anatomical_sign(view: str, leg: str, facing: str | None = None) -> float:
    """+1 if the image's right edge is anterior (side photo) / medial (front photo), else −1."""
    if view == "side":
        return 1.0 if (facing or default_facing(leg)) == "right" else -1.0
    if view == "front":
        return 1.0 if leg == "right" else -1.0
    raise ValueError(f"view must be 'side' or 'front', got {view!r}")


def segment_tilts(points: dict[str, tuple[float, float]], view: str, leg: str, *, facing: str | None = None,
                  roll_deg: float = 0.0, sd_px: dict[str, float] | None = None) -> tuple[dict, list[str]]:
    """Tilts of thigh and shank from the ``points`` {"hip", "knee", "ankle"} → (x, y) px of one photo.

    Returns ``({"thigh": (tilt_rad, sd_rad), "shank": (…)}, problems)``: the sagittal tilts for a side
    photo, the frontal tilts for a front photo; ``problems`` says in plain words when the markers cannot be
    a standing leg (out of order, knee not between hip and ankle, a segment tilted beyond 45°).
    """
    sign = anatomical_sign(view, leg, facing)
    roll = np.deg2rad(roll_deg)
    down = np.array([np.sin(roll), np.cos(roll)])  # true down in image coordinates
    problems: list[str] = []
    v = {k: float(np.dot(np.asarray(points[k], float), down)) for k in ("hip", "knee", "ankle")}
    if not (v["hip"] < v["knee"] < v["ankle"]):
        order = " above ".join(sorted(v, key=v.get))
        problems.append(f"the markers are in the order {order} from the top; expected hip above knee above ankle "
                        "(are the colours swapped, or is the photo upside down?)")
    out = {}
    lengths = {}
    for seg, (prox, dist) in SEGMENTS.items():
        p, d = np.asarray(points[prox], float), np.asarray(points[dist], float)
        length = float(np.linalg.norm(d - p))
        lengths[seg] = length
        tilt = sign * (image_angle(p, d) - roll)
        tilt = float((tilt + np.pi) % (2 * np.pi) - np.pi)
        sd = 0.0
        if sd_px is not None and length > 0:
            sd = float(np.hypot(sd_px.get(prox, 0.0), sd_px.get(dist, 0.0)) / length)
        out[seg] = (tilt, sd)
        if abs(tilt) > MAX_TILT and not problems:
            plane = "sagittal" if view == "side" else "frontal"
            problems.append(f"the {seg} line is tilted {np.degrees(tilt):.0f}° in the {plane} plane, beyond "
                            f"±{np.degrees(MAX_TILT):.0f}°: not a standing leg, or a marker was found in the "
                            "wrong place")
    if not problems and min(lengths.values()) > 0:
        ratio = lengths["thigh"] / lengths["shank"]
        if not (0.4 <= ratio <= 2.5):
            problems.append(f"the thigh line is {ratio:.1f} times as long as the shank line: the knee marker is "
                            "not between hip and ankle, or a marker was found in the wrong place")
    return out, problems
