"""Sensor-to-segment alignment: the orientation of each anatomical segment frame in its sensor frame.

Default (standing-pose) calibration, the contract of issue 2:
Z = identified flexion axis (sign chosen so that flexion is positive), Y = gravity "up" measured during
quiet standing, orthogonalised to Z, X = Y × Z.  Both legs use X anterior, Y superior, Z right.

Photo alignment (issue 6, :mod:`estimator.alignment`, :func:`segment_frame_from_long_axis`): Y = the
segment's long axis placed from its photo tilts (kept exactly), Z = flexion axis orthogonalised to Y,
X = Y × Z, so the standing pose keeps its real angles.  The order matters: orthogonalising Y to Z, as the
default does, would remove exactly the frontal-plane tilt (the varus) that the photos measured.
"""

from __future__ import annotations

import numpy as np

from estimator import quaternion as qt


def segment_frame(joint_axis_sensor: np.ndarray, up_sensor: np.ndarray) -> np.ndarray:
    """``q_sensor_segment`` ``(4,)`` from the flexion axis and the segment's long axis, both in sensor coordinates.

    ``joint_axis_sensor`` (3,) becomes segment +Z exactly; ``up_sensor`` (3,) (gravity up during standing,
    or the photo-derived long axis) is orthogonalised to it and becomes +Y; X = Y × Z (anterior).
    Raises ValueError if the two are (nearly) parallel.
    """
    z = np.asarray(joint_axis_sensor, float)
    z = z / np.linalg.norm(z)
    up = np.asarray(up_sensor, float)
    y = up - np.dot(up, z) * z
    ny = np.linalg.norm(y)
    if ny < 0.2 * np.linalg.norm(up):
        raise ValueError("flexion axis is nearly vertical during standing: cannot build the segment frame")
    y = y / ny
    x = np.cross(y, z)
    # columns are the segment axes in sensor coordinates → R_sensor_segment
    return qt.from_matrix(np.stack([x, y, z], axis=1))


def segment_frame_from_long_axis(joint_axis_sensor: np.ndarray, long_axis_sensor: np.ndarray) -> np.ndarray:
    """``q_sensor_segment`` ``(4,)`` with the segment's long axis kept exactly.

    ``long_axis_sensor`` (3,) (distal → proximal, sensor coordinates, any length) becomes +Y exactly;
    ``joint_axis_sensor`` (3,) (the flexion axis, sign resolved) is orthogonalised to it and becomes +Z;
    X = Y × Z (anterior).  Raises ValueError if the two are (nearly) parallel.
    """
    y = np.asarray(long_axis_sensor, float)
    y = y / np.linalg.norm(y)
    j = np.asarray(joint_axis_sensor, float)
    z = j - np.dot(j, y) * y
    nz = np.linalg.norm(z)
    if nz < 0.2 * np.linalg.norm(j):
        raise ValueError("flexion axis is nearly along the segment's long axis: cannot build the segment frame")
    z = z / nz
    x = np.cross(y, z)
    return qt.from_matrix(np.stack([x, y, z], axis=1))


def segment_frame_with_fallback(joint_axis_sensor: np.ndarray, up_sensor: np.ndarray) -> tuple[np.ndarray, bool]:
    """Like :func:`segment_frame`, but when the flexion axis is (nearly) vertical in the neutral pose — a
    hinge turning about the vertical, which is not a knee in standing — the long axis is taken as the
    sensor axis most perpendicular to the flexion axis.  Returns ``(q_sensor_segment, used_fallback)``;
    with the fallback only the flexion angle keeps its meaning.
    """
    try:
        return segment_frame(joint_axis_sensor, up_sensor), False
    except ValueError:
        z = np.asarray(joint_axis_sensor, float) / np.linalg.norm(joint_axis_sensor)
        candidate = np.eye(3)[int(np.argmin(np.abs(z)))]
        return segment_frame(z, candidate), True
