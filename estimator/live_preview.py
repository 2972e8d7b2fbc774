"""A cheap live flexion preview from two raw IMU streams (for the recording page; not the analysis).

No smoother, no joint-centre model, no uncertainty: each sensor's principal angular-rate axis over the
recent history is its provisional flexion axis; each segment's rotation about it since the reference
posture (the first second, standing still) is a gyro integral blended with the gravity angle
(complementary filter, so it neither drifts nor jumps with accelerations); flexion = shank − thigh with the
sign that makes the knee mostly bend one way.  Arrays: acc (N, 3) m/s², gyr (N, 3) rad/s, sensor frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

REFERENCE_S = 1.0             # the first second of a capture is the flexion preview's zero (stand still)
SETTLED_MOTION_S = 2.0        # seconds of motion after which the provisional axes are usually right
COMPLEMENTARY_TAU_S = 1.0     # time constant of the gyro/gravity blend (gravity wins below ~0.16 Hz)
_MOTION_RAD_S = 0.5           # |ω_thigh| + |ω_shank| above this counts as motion for "settled"



@dataclass(frozen=True)
class PreviewReference:
    """The zero of the preview: each sensor's gravity direction ("up", unit (3,)) and gyro bias (rad/s,
    (3,)) averaged over the first :data:`REFERENCE_S` of the capture, when the patient stands still."""

    up_thigh: np.ndarray
    up_shank: np.ndarray
    gyr_bias_thigh: np.ndarray
    gyr_bias_shank: np.ndarray


@dataclass(frozen=True)
class FlexionPreview:
    """``flexion_rad`` (N,): the preview angle, 0 at the reference posture, bending positive;
    ``motion_s``: seconds of the input with the segments turning (the axes need ~2 s of it);
    ``axis_thigh``, ``axis_shank``: the provisional flexion axes (unit (3,), sensor frames)."""

    flexion_rad: np.ndarray
    motion_s: float
    axis_thigh: np.ndarray
    axis_shank: np.ndarray

    @property
    def settled(self) -> bool:
        return self.motion_s >= SETTLED_MOTION_S


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def preview_reference(thigh_acc: np.ndarray, thigh_gyr: np.ndarray, shank_acc: np.ndarray,
                      shank_gyr: np.ndarray) -> PreviewReference:
    """The reference from samples (N, 3) of the still start (m/s², rad/s); nan rows are ignored."""
    return PreviewReference(_unit(np.nanmean(thigh_acc, axis=0)), _unit(np.nanmean(shank_acc, axis=0)),
                            np.nanmean(thigh_gyr, axis=0), np.nanmean(shank_gyr, axis=0))


def principal_axis(gyr: np.ndarray) -> np.ndarray:
    """Unit (3,) direction of the largest angular-rate energy of ``gyr`` (N, 3): for a knee segment the
    flexion axis (thigh: hip flexion is about a nearly parallel axis).  Its sign is arbitrary."""
    _w, v = np.linalg.eigh(gyr.T @ gyr)
    return v[:, -1]


def segment_angle(acc: np.ndarray, gyr: np.ndarray, rate_hz: float, axis: np.ndarray, up0: np.ndarray,
                  gyr_bias: np.ndarray, tau_s: float = COMPLEMENTARY_TAU_S) -> np.ndarray:
    """Rotation (rad, (N,)) of one sensor about its own ``axis`` since the reference, right-handed about
    ``axis``: a complementary filter of the gyro integral ``∫ axis·(ω − bias) dt`` (right at high
    frequencies, drifts) and the gravity angle (the turn of the measured "up", projected on the plane
    normal to ``axis``, away from ``up0`` — the gravity vector seen by the sensor turns the *other* way
    — right at low frequencies, disturbed by accelerations).  First-order blend with time constant
    ``tau_s``; without gravity in that plane (the axis vertical) the gyro integral alone.

    acc, gyr: (N, 3) m/s², rad/s at ``rate_hz``, finite; axis, up0: unit (3,); gyr_bias (3,) rad/s.
    """
    from scipy.signal import lfilter

    dt = 1.0 / rate_hz
    w = (gyr - gyr_bias) @ axis
    gyro = np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) * dt)])
    ref = up0 - (up0 @ axis) * axis
    if np.linalg.norm(ref) < 0.3 or w.size < 2:
        return gyro
    e1 = ref / np.linalg.norm(ref)
    e2 = np.cross(axis, e1)
    g = _unit(acc)
    gravity = -np.unwrap(np.arctan2(g @ e2, g @ e1))
    a = math.exp(-dt / tau_s)
    d = gravity - gyro
    return gyro + lfilter([1.0 - a], [1.0, -a], d - d[0]) + d[0]


def _fill(x: np.ndarray) -> np.ndarray:
    """Rows with nan (a lost block) take the previous finite row (the first finite one at the start)."""
    bad = ~np.all(np.isfinite(x), axis=1)
    if not bad.any():
        return x
    good = np.flatnonzero(~bad)
    if good.size == 0:
        return np.zeros_like(x)
    idx = np.maximum.accumulate(np.where(bad, 0, np.arange(x.shape[0])))
    idx[: good[0]] = good[0]
    return x[idx]


def flexion_preview(thigh_acc: np.ndarray, thigh_gyr: np.ndarray, shank_acc: np.ndarray, shank_gyr: np.ndarray,
                    rate_hz: float, reference: PreviewReference) -> FlexionPreview:
    """A cheap, provisional knee flexion for the live view — not the analysis.

    Inputs: (N, 3) m/s² and rad/s of each sensor at ``rate_hz`` (nan rows allowed: held).  Method:

    1. provisional flexion axes: each sensor's principal angular-rate direction over the input
       (:func:`principal_axis`; Seel et al.'s hinge idea without the least squares);
    2. each segment's rotation about its axis since the reference posture (:func:`segment_angle`: gyro
       integral blended with the gravity angle, so it neither drifts nor jumps with accelerations);
    3. flexion = shank rotation − thigh rotation about the (common) knee axis.  The axes' signs are
       unknown, and the relative one cannot be had cheaply (the analysis needs the joint-centre
       accelerations and, for slow squats, two smoother runs): of the four sign choices we keep the one
       whose angle is mostly bending (95th + 5th percentile ≥ 0) and hyperextends least — score
       ``P95 − 3·max(0, −P2)`` —, i.e. "a knee bends one way from standing".  Until the first full
       movement (``motion_s`` < 2 s) the shape or the sign can still be wrong.

    Zero is the posture of the reference (the capture's first second), not the anatomical zero of the
    analysis; varus/valgus and rotation are not previewed.  On the simulator (random mounts) it is
    within ~1–2° of the truth for lunges, squats and bench extensions and ~3–6° for gait, once settled.
    """
    ta, tg, sa, sg = (_fill(np.asarray(x, dtype=float)) for x in (thigh_acc, thigh_gyr, shank_acc, shank_gyr))
    n = ta.shape[0]
    wt, ws = tg - reference.gyr_bias_thigh, sg - reference.gyr_bias_shank
    speed = np.linalg.norm(wt, axis=1) + np.linalg.norm(ws, axis=1)
    motion_s = float(np.count_nonzero(speed > _MOTION_RAD_S) / rate_hz)
    j_t, j_s = principal_axis(wt), principal_axis(ws)
    if n < 2:
        return FlexionPreview(np.zeros(n), motion_s, j_t, j_s)
    psi_t = segment_angle(ta, tg, rate_hz, j_t, reference.up_thigh, reference.gyr_bias_thigh)
    psi_s = segment_angle(sa, sg, rate_hz, j_s, reference.up_shank, reference.gyr_bias_shank)
    best: tuple[float, np.ndarray, float, float] | None = None
    for rel in (1.0, -1.0):
        theta = rel * psi_s - psi_t
        lo, hi = np.percentile(theta, [5, 95])
        overall = 1.0 if hi + lo >= 0 else -1.0
        theta = overall * theta
        p2, p95 = np.percentile(theta, [2, 95])
        score = float(p95 - 3.0 * max(0.0, -p2))
        if best is None or score > best[0]:
            best = (score, theta, overall, rel)
    _score, theta, overall, rel = best
    return FlexionPreview(theta, motion_s, overall * j_t, overall * rel * j_s)
