"""Vectorised unit-quaternion algebra, scalar-first ``[w, x, y, z]``.

Conventions (the whole package uses them):

* A quaternion ``q_a_b`` maps coordinates in frame *b* to coordinates in frame *a*:
  ``v_a = rotate(q_a_b, v_b)`` (= ``q ⊗ [0, v] ⊗ q*``).  ``q_world_thigh`` is the thigh
  sensor's orientation in the world.  Composition: ``q_a_c = multiply(q_a_b, q_b_c)``.
* Rotation vectors are ``angle * unit_axis`` in radians; ``from_rotvec`` / ``to_rotvec`` are the
  exponential and logarithm maps.  ``to_rotvec`` returns the short rotation (angle ≤ π).
* Every function accepts a single quaternion ``(4,)`` or an array ``(..., 4)`` and broadcasts.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "IDENTITY",
    "multiply",
    "conjugate",
    "normalize",
    "rotate",
    "from_rotvec",
    "to_rotvec",
    "from_matrix",
    "to_matrix",
    "from_two_vectors",
    "relative",
    "angle_between",
    "positive_w",
]

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def multiply(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p ⊗ q``; shapes ``(..., 4)`` broadcast."""
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(np.broadcast_shapes(p.shape, q.shape))  # written in place: no np.stack copy
    out[..., 0] = pw * qw - px * qx - py * qy - pz * qz
    out[..., 1] = pw * qx + px * qw + py * qz - pz * qy
    out[..., 2] = pw * qy - px * qz + py * qw + pz * qx
    out[..., 3] = pw * qz + px * qy - py * qx + pz * qw
    return out


def conjugate(q: np.ndarray) -> np.ndarray:
    """Conjugate (= inverse for unit quaternions), ``(..., 4)``."""
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def normalize(q: np.ndarray) -> np.ndarray:
    """Scale to unit norm, ``(..., 4)``."""
    q = np.asarray(q, dtype=float)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def positive_w(q: np.ndarray) -> np.ndarray:
    """The same rotation with ``w ≥ 0`` (quaternions q and -q are one rotation)."""
    q = np.asarray(q, dtype=float)
    return np.where(q[..., :1] < 0, -q, q)


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v`` ``(..., 3)`` by ``q`` ``(..., 4)``: returns ``q ⊗ v ⊗ q*``."""
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    w = q[..., :1]
    u = q[..., 1:]
    # v' = v + 2w (u × v) + 2 u × (u × v), valid for unit q
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def from_rotvec(rotvec: np.ndarray) -> np.ndarray:
    """Exponential map: rotation vector ``(..., 3)`` [rad] → unit quaternion ``(..., 4)``."""
    rv = np.asarray(rotvec, dtype=float)
    angle = np.linalg.norm(rv, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(half)/angle with a Taylor expansion near zero to stay exact for tiny rotations
    small = angle < 1e-8
    safe = np.where(small, 1.0, angle)
    k = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / safe)
    return np.concatenate([np.cos(half), k * rv], axis=-1)


def to_rotvec(q: np.ndarray) -> np.ndarray:
    """Logarithm map: unit quaternion ``(..., 4)`` → rotation vector ``(..., 3)`` [rad], angle ≤ π."""
    q = positive_w(normalize(q))
    w = np.clip(q[..., :1], -1.0, 1.0)
    u = q[..., 1:]
    s = np.linalg.norm(u, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, w)
    small = s < 1e-12
    k = np.where(small, 2.0 / np.where(w == 0, 1.0, w), angle / np.where(small, 1.0, s))
    return k * u


def to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix ``(..., 3, 3)`` with ``v_a = R @ v_b`` for ``q = q_a_b``."""
    q = normalize(q)
    w, x, y, z = np.moveaxis(q, -1, 0)
    r = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return r.reshape(q.shape[:-1] + (3, 3))


def from_matrix(r: np.ndarray) -> np.ndarray:
    """Rotation matrix ``(..., 3, 3)`` → unit quaternion ``(..., 4)`` with ``w ≥ 0``.

    Uses the numerically stable branch on the largest diagonal term (Shepperd's method).
    """
    r = np.asarray(r, dtype=float)
    shape = r.shape[:-2]
    m = r.reshape(-1, 3, 3)
    out = np.empty((m.shape[0], 4))
    tr = np.trace(m, axis1=1, axis2=2)
    diag = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    branch = np.argmax(diag, axis=1)
    for b in range(4):
        idx = branch == b
        if not np.any(idx):
            continue
        mm = m[idx]
        if b == 0:
            s = 2.0 * np.sqrt(1.0 + tr[idx])
            out[idx] = np.stack([0.25 * s, (mm[:, 2, 1] - mm[:, 1, 2]) / s,
                                 (mm[:, 0, 2] - mm[:, 2, 0]) / s, (mm[:, 1, 0] - mm[:, 0, 1]) / s], axis=1)
        elif b == 1:
            s = 2.0 * np.sqrt(1.0 + mm[:, 0, 0] - mm[:, 1, 1] - mm[:, 2, 2])
            out[idx] = np.stack([(mm[:, 2, 1] - mm[:, 1, 2]) / s, 0.25 * s,
                                 (mm[:, 0, 1] + mm[:, 1, 0]) / s, (mm[:, 0, 2] + mm[:, 2, 0]) / s], axis=1)
        elif b == 2:
            s = 2.0 * np.sqrt(1.0 + mm[:, 1, 1] - mm[:, 0, 0] - mm[:, 2, 2])
            out[idx] = np.stack([(mm[:, 0, 2] - mm[:, 2, 0]) / s, (mm[:, 0, 1] + mm[:, 1, 0]) / s,
                                 0.25 * s, (mm[:, 1, 2] + mm[:, 2, 1]) / s], axis=1)
        else:
            s = 2.0 * np.sqrt(1.0 + mm[:, 2, 2] - mm[:, 0, 0] - mm[:, 1, 1])
            out[idx] = np.stack([(mm[:, 1, 0] - mm[:, 0, 1]) / s, (mm[:, 0, 2] + mm[:, 2, 0]) / s,
                                 (mm[:, 1, 2] + mm[:, 2, 1]) / s, 0.25 * s], axis=1)
    return positive_w(normalize(out)).reshape(shape + (4,))


def from_two_vectors(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Shortest rotation taking direction ``a`` to direction ``b`` (both ``(..., 3)``, any length)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    c = np.cross(a, b)
    d = np.sum(a * b, axis=-1, keepdims=True)
    q = np.concatenate([1.0 + d, c], axis=-1)
    # antiparallel: rotate by π about any axis orthogonal to a
    anti = (1.0 + d[..., 0]) < 1e-12
    if np.any(anti):
        aa = np.broadcast_to(a, q.shape[:-1] + (3,))[anti]
        helper_axis = np.where(np.abs(aa[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
        perp = np.cross(aa, helper_axis)
        q[anti] = np.concatenate([np.zeros((perp.shape[0], 1)), perp], axis=-1)
    return normalize(q)


def relative(q_w_a: np.ndarray, q_w_b: np.ndarray) -> np.ndarray:
    """``q_a_b = q_w_a* ⊗ q_w_b``: orientation of frame b expressed in frame a."""
    return multiply(conjugate(q_w_a), q_w_b)


def angle_between(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Rotation angle [rad] of ``p* ⊗ q`` (geodesic distance), shape ``(...)``."""
    d = np.abs(np.sum(normalize(p) * normalize(q), axis=-1))
    return 2.0 * np.arccos(np.clip(d, -1.0, 1.0))
