"""Photo-based sensor-to-segment alignment (paper §2.7): segment tilts read from two photos → segment frames.

The default calibration (:mod:`estimator.calibration`) takes each segment's long axis to be vertical in
the standing pose, so every knee reads 0° when standing.  With two photos taken during that standing —
one from the lateral side of the measured leg, one from the front — the tilt of the thigh (hip → knee)
and of the shank (knee → ankle) against true vertical is known, and the long axis can be placed where it
really is.

Tilt convention (radians inside, degrees only at the edges; identical on both legs)
------------------------------------------------------------------------------------
Each segment's tilt is the angle of its long axis from the vertical, measured in one anatomical plane:

* **sagittal tilt** (side photo): the angle of the segment's projection on the sagittal plane, **positive
  when the distal end is anterior of the proximal end** (thigh: the knee ahead of the hip, i.e. hip
  flexion; shank: the ankle ahead of the knee);
* **frontal tilt** (front photo): the angle of the projection on the frontal plane, **positive when the
  distal end is medial of the proximal end** (thigh: the knee nearer the midline than the hip, i.e. hip
  adduction; shank: the ankle nearer the midline than the knee).

With these signs, for the small angles of a standing knee, ::

    knee flexion ≈ thigh sagittal tilt − shank sagittal tilt     (a flexion contracture: > 0)
    knee varus   ≈ shank frontal tilt − thigh frontal tilt       (genu varum: > 0, valgum: < 0)

(:func:`standing_knee_angles` gives the exact values).  In a frame with X anterior, Y up and Z to the
subject's right, the unit long axis pointing from the distal to the proximal end is ::

    u ∝ (−tan(sagittal), 1, s · tan(frontal)),      s = +1 right leg, −1 left leg

because the lateral direction is +Z on the right leg and −Z on the left leg.

From tilts to the segment frame in sensor coordinates
-----------------------------------------------------
A sensor in quiet standing knows "up" (gravity) but not its heading; the identified knee flexion axis
supplies it.  Its horizontal projection is the subject's right (the axis sign is already resolved so that
flexion is positive, which makes segment +Z point to the subject's right on both legs), and up × right is
anterior.  The long axis ``u`` above is built in that horizontal frame, then
:func:`estimator.calibration.segment_frame_from_long_axis` makes Y = u exactly, Z = flexion axis
orthogonalised to Y, X = Y × Z (:func:`photo_segment_frame`).

Which tilts are used (:func:`segment_frames`, what ``analyze`` does).  The flexion axis is fixed in the
femur and perpendicular to its long axis (Grood & Suntay), and the sensor sees that axis against gravity,
so the IMU already knows the thigh's frontal tilt: it is the one that makes the thigh's long axis
perpendicular to the flexion axis (:func:`hinge_frontal_tilt`).  The photos are used for what the IMU
cannot see:

* the sagittal tilts of thigh and shank (rotations about the flexion axis itself), as measured;
* the frontal tilt of the shank *relative to the thigh*, i.e. the photo's shank − thigh frontal tilt added
  to the thigh's IMU frontal tilt.

Two things follow.  The thigh's Z is exactly the flexion axis, so a frontal error of the photo cannot
misalign it and leak flexion into varus and rotation during motion (the classic cross-talk).  And a camera
roll that was not corrected — the same angle on both segments of a photo — cancels: in the front photo
through the difference, in the side photo because equal rotations of both segments about the flexion axis
commute with flexion.  A leg turned by ψ about the vertical against the camera mixes the two planes by
≈ ψ·tilt, negligible for the few degrees of a standing pose.

"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimator import quaternion as qt
from estimator.angles import SIDES, knee_angles
from estimator.calibration import segment_frame_from_long_axis

__all__ = ["SegmentTilts", "PhotoAlignment", "long_axis_world", "tilts_from_long_axis", "long_axis_sensor",
           "photo_segment_frame", "hinge_frontal_tilt", "segment_frames", "standing_knee_angles", "MAX_TILT"]

MAX_TILT = np.deg2rad(45.0)  # a standing segment tilted further than this is not a standing pose


@dataclass(frozen=True)
class SegmentTilts:
    """Tilts of one segment in standing, rad (signs: module docstring); ``*_sd`` one standard deviation of
    the photo measurement, rad (marker placement on the skin is not included)."""

    sagittal: float
    frontal: float
    sagittal_sd: float = 0.0
    frontal_sd: float = 0.0

    def __post_init__(self):
        for name in ("sagittal", "frontal", "sagittal_sd", "frontal_sd"):
            v = getattr(self, name)
            if not np.isfinite(v):
                raise ValueError(f"{name} tilt must be a finite number of radians, got {v!r}")
        for name in ("sagittal", "frontal"):
            if abs(getattr(self, name)) > MAX_TILT:
                raise ValueError(f"{name} tilt {np.degrees(getattr(self, name)):.1f}° is beyond "
                                 f"±{np.degrees(MAX_TILT):.0f}°: not a standing segment")
        if self.sagittal_sd < 0 or self.frontal_sd < 0:
            raise ValueError("tilt standard deviations must not be negative")


@dataclass(frozen=True)
class PhotoAlignment:
    """Both segments' standing tilts for one leg (``side`` "right" or "left")."""

    side: str
    thigh: SegmentTilts
    shank: SegmentTilts

    def __post_init__(self):
        if self.side not in SIDES:
            raise ValueError(f"side must be 'right' or 'left', got {self.side!r}")


def _side_sign(side: str) -> float:
    if side not in SIDES:
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    return 1.0 if side == "right" else -1.0


def long_axis_world(sagittal: float, frontal: float, side: str) -> np.ndarray:
    """Unit long axis (distal → proximal) ``(3,)`` in a frame X anterior, Y up, Z to the subject's right,
    from the segment's sagittal and frontal tilt (rad)."""
    u = np.array([-np.tan(sagittal), 1.0, _side_sign(side) * np.tan(frontal)])
    return u / np.linalg.norm(u)


def tilts_from_long_axis(u: np.ndarray, side: str) -> tuple[float, float]:
    """Inverse of :func:`long_axis_world`: ``u`` ``(3,)`` (distal → proximal, any length, X anterior, Y up,
    Z right) → (sagittal, frontal) tilt, rad."""
    u = np.asarray(u, float)
    return float(np.arctan2(-u[0], u[1])), float(np.arctan2(_side_sign(side) * u[2], u[1]))


def long_axis_sensor(joint_axis_sensor: np.ndarray, up_sensor: np.ndarray, tilts: SegmentTilts,
                     side: str) -> np.ndarray:
    """The segment's unit long axis ``(3,)`` in sensor coordinates.

    joint_axis_sensor : (3,) flexion axis in the sensor frame, sign resolved (points to the subject's
        right in standing); up_sensor : (3,) gravity "up" in the sensor frame during quiet standing (the
        mean specific force; any length).  Raises ValueError when the flexion axis is (nearly) vertical:
        then it cannot give the heading.
    """
    up = np.asarray(up_sensor, float)
    up = up / np.linalg.norm(up)
    j = np.asarray(joint_axis_sensor, float)
    j = j / np.linalg.norm(j)
    right = j - np.dot(j, up) * up
    if np.linalg.norm(right) < 0.2:
        raise ValueError("flexion axis is nearly vertical during standing: the photo tilts cannot be placed")
    right = right / np.linalg.norm(right)
    anterior = np.cross(up, right)
    u = long_axis_world(tilts.sagittal, tilts.frontal, side)
    return u[0] * anterior + u[1] * up + u[2] * right


def photo_segment_frame(joint_axis_sensor: np.ndarray, up_sensor: np.ndarray, tilts: SegmentTilts,
                        side: str) -> np.ndarray:
    """``q_sensor_segment`` ``(4,)``: Y = photo long axis (:func:`long_axis_sensor`), Z = flexion axis
    orthogonalised to Y, X = Y × Z.  Raises ValueError for a (nearly) vertical flexion axis."""
    return segment_frame_from_long_axis(joint_axis_sensor,
                                        long_axis_sensor(joint_axis_sensor, up_sensor, tilts, side))


def hinge_frontal_tilt(joint_axis_sensor: np.ndarray, up_sensor: np.ndarray, side: str) -> float:
    """Frontal tilt (rad) of a long axis perpendicular to the flexion axis, seen by one sensor in standing.

    With β the elevation of the (sign-resolved, rightward) flexion axis above the horizontal, a long axis
    perpendicular to it leans towards the lower end: frontal tilt = −s·β (s = +1 right leg, −1 left leg).
    """
    j = np.asarray(joint_axis_sensor, float)
    up = np.asarray(up_sensor, float)
    sin_beta = float(np.dot(j, up) / (np.linalg.norm(j) * np.linalg.norm(up)))
    return -_side_sign(side) * float(np.arcsin(np.clip(sin_beta, -1.0, 1.0)))


def segment_frames(axis_thigh: np.ndarray, up_thigh: np.ndarray, axis_shank: np.ndarray, up_shank: np.ndarray,
                   alignment: PhotoAlignment) -> tuple[np.ndarray, np.ndarray]:
    """(q_thigh_sensor_segment, q_shank_sensor_segment) ``(4,)`` each from the photo alignment.

    axis_* : (3,) sign-resolved flexion axis in each sensor frame; up_* : (3,) gravity "up" in each sensor
    frame during the standing of the photos.  Thigh: sagittal tilt from the photo, frontal tilt from the
    flexion axis (so its Z is exactly that axis); shank: sagittal tilt from the photo, frontal tilt = the
    flexion axis's + (shank − thigh) frontal tilt of the photo.  See the module docstring for why.
    Raises ValueError for a (nearly) vertical flexion axis.
    """
    side = alignment.side
    t, b = alignment.thigh, alignment.shank
    thigh = SegmentTilts(t.sagittal, hinge_frontal_tilt(axis_thigh, up_thigh, side))
    shank = SegmentTilts(b.sagittal, hinge_frontal_tilt(axis_shank, up_shank, side) + (b.frontal - t.frontal))
    return (photo_segment_frame(axis_thigh, up_thigh, thigh, side),
            photo_segment_frame(axis_shank, up_shank, shank, side))


def standing_knee_angles(alignment: PhotoAlignment) -> tuple[float, float, float]:
    """(flexion, varus, internal rotation) in rad of the standing knee as the photos show it.

    Both segment frames are built in the photo frame (X anterior, Y up, Z right) with the flexion axis
    along Z; internal rotation is therefore 0 up to second-order terms (photos cannot show it).
    """
    z = np.array([0.0, 0.0, 1.0])
    frames = [qt.to_matrix(segment_frame_from_long_axis(z, long_axis_world(t.sagittal, t.frontal, alignment.side)))
              for t in (alignment.thigh, alignment.shank)]
    q_ts = qt.from_matrix(frames[0].T @ frames[1])
    f, v, r = knee_angles(q_ts, alignment.side)
    return float(f), float(v), float(r)
