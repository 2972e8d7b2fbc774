"""Knee angles: the Grood & Suntay / ISB Cardan convention, and its uncertainty.

Segment frames (both legs): X anterior, Y superior (proximal), Z to the subject's right.
The knee rotation ``R_thigh_shank`` maps shank-segment coordinates to thigh-segment coordinates and is
decomposed intrinsically Z-X'-Y'':

* right leg: ``R_thigh_shank = Rz(-flexion) · Rx(varus) · Ry(internal_rotation)``
* left leg:  ``R_thigh_shank = Rz(-flexion) · Rx(-varus) · Ry(-internal_rotation)``

so flexion (knee bending), varus (adduction: distal shank towards the midline) and internal rotation
(anterior tibia turning towards the midline) are positive on both legs.  Angles are radians inside the
estimator; degrees only at the edges.
"""

from __future__ import annotations

import numpy as np

from estimator import quaternion as qt

SIDES = ("right", "left")
_BLOCK_SAMPLES = 1 << 16      # samples per block of knee_angles (memory only)


def _side_sign(side: str) -> float:
    if side not in SIDES:
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    return 1.0 if side == "right" else -1.0


def knee_rotation(flexion: np.ndarray, varus: np.ndarray, internal_rotation: np.ndarray, side: str) -> np.ndarray:
    """Angles [rad] ``(...)`` → ``q_thigh_shank`` ``(..., 4)`` (segment frames)."""
    s = _side_sign(side)
    flexion, varus, internal_rotation = np.broadcast_arrays(
        np.asarray(flexion, float), np.asarray(varus, float), np.asarray(internal_rotation, float))
    zeros = np.zeros_like(flexion)
    qz = qt.from_rotvec(np.stack([zeros, zeros, -flexion], axis=-1))
    qx = qt.from_rotvec(np.stack([s * varus, zeros, zeros], axis=-1))
    qy = qt.from_rotvec(np.stack([zeros, s * internal_rotation, zeros], axis=-1))
    return qt.multiply(qt.multiply(qz, qx), qy)


def knee_angles(q_thigh_shank: np.ndarray, side: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``q_thigh_shank`` ``(..., 4)`` → (flexion, varus, internal_rotation) in rad, each ``(...)``.

    With R = Rz(a)·Rx(b)·Ry(c): R[2,1] = sin b, R[2,0] = -cos b sin c, R[2,2] = cos b cos c,
    R[0,1] = -sin a cos b, R[1,1] = cos a cos b.  Singular only at |b| = 90°, far outside a knee's range.
    """
    s = _side_sign(side)
    q = np.asarray(q_thigh_shank)
    flat = q.reshape(-1, 4)
    out = np.empty((3, flat.shape[0]))
    # in blocks: the rotation matrices of a whole 2 h recording would be a 52 MB temporary (issue 15.6); the
    # angles are per sample, so the blocks do not change them
    for i in range(0, flat.shape[0], _BLOCK_SAMPLES):
        r = qt.to_matrix(flat[i:i + _BLOCK_SAMPLES])
        out[1, i:i + _BLOCK_SAMPLES] = s * np.arcsin(np.clip(r[..., 2, 1], -1.0, 1.0))
        out[2, i:i + _BLOCK_SAMPLES] = s * np.arctan2(-r[..., 2, 0], r[..., 2, 2])
        out[0, i:i + _BLOCK_SAMPLES] = -np.arctan2(-r[..., 0, 1], r[..., 1, 1])
    shape = q.shape[:-1]
    return out[0].reshape(shape)[()], out[1].reshape(shape)[()], out[2].reshape(shape)[()]   # [()]: 0-d → scalar


def knee_angles_jacobian(q_thigh_shank: np.ndarray, side: str) -> np.ndarray:
    """d(flexion, varus, internal_rotation) / dδ, shape ``(..., 3, 3)``.

    δ is a small rotation vector [rad] applied on the right, in shank-segment coordinates:
    ``q' = q_thigh_shank ⊗ exp(δ)``; used for the delta-method uncertainty.  Closed form: with
    R = Rz(a)·Rx(b)·Ry(c), a right perturbation is δ = m_a da + m_b db + m_c dc with
    m_a = Ry(c)ᵀRx(b)ᵀe_z = (−sin c cos b, sin b, cos c cos b), m_b = Ry(c)ᵀe_x = (cos c, 0, sin c),
    m_c = e_y; inverted by hand (singular only at cos b = 0, far outside a knee's range).
    :func:`knee_angles_jacobian_numeric` is the central-difference reference it is tested against.
    """
    sign = _side_sign(side)
    r = qt.to_matrix(np.asarray(q_thigh_shank, dtype=float))
    sb = np.clip(r[..., 2, 1], -1.0, 1.0)
    cb = np.sqrt(1.0 - sb**2)
    c = np.arctan2(-r[..., 2, 0], r[..., 2, 2])
    sc, cc = np.sin(c), np.cos(c)
    zero, one = np.zeros_like(sb), np.ones_like(sb)
    # rows: da, db, dc as functions of δ; then flexion = −a, varus = s·b, rotation = s·c
    jac = np.stack([np.stack([sc / cb, zero, -cc / cb], axis=-1),
                    np.stack([sign * cc, zero, sign * sc], axis=-1),
                    np.stack([sign * sb * sc / cb, sign * one, -sign * sb * cc / cb], axis=-1)], axis=-2)
    return jac


def knee_angles_jacobian_numeric(q_thigh_shank: np.ndarray, side: str, step: float = 1e-6) -> np.ndarray:
    """Reference for :func:`knee_angles_jacobian`: central differences of :func:`knee_angles`."""
    q = np.asarray(q_thigh_shank, dtype=float)
    jac = np.empty(q.shape[:-1] + (3, 3))
    for k in range(3):
        d = np.zeros(3)
        d[k] = step
        ap = np.stack(knee_angles(qt.multiply(q, qt.from_rotvec(d)), side), axis=-1)
        am = np.stack(knee_angles(qt.multiply(q, qt.from_rotvec(-d)), side), axis=-1)
        diff = ap - am
        diff = (diff + np.pi) % (2 * np.pi) - np.pi  # flexion may wrap at ±180°
        jac[..., :, k] = diff / (2 * step)
    return jac
