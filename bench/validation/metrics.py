"""Figures of the validation benchmark: angle errors, the convention-free residual, ranges and coverage.

Pure numpy; quaternions scalar-first, angles in degrees (the benchmark's edge).
"""

from __future__ import annotations

import numpy as np

from estimator import quaternion as qt

ANGLES = ("flexion", "varus", "internal_rotation")


def _mean(q: np.ndarray) -> np.ndarray:
    """Chordal L2 mean (4,) of unit quaternions (n, 4) (Markley's eigenvector method)."""
    return np.linalg.eigh(q.T @ q)[1][:, -1]


def remove_constant_rotations(q_est: np.ndarray, q_true: np.ndarray,
                              iterations: int = 50) -> tuple[np.ndarray, np.ndarray, float]:
    """The residual of an estimated relative orientation after removing two constant frame rotations.

    Finds constant rotations A, B minimising the RMS angle between ``q_est(t)`` and ``A ⊗ q_true(t) ⊗ B``
    (both (N, 4), scalar-first; NaN rows are ignored) and returns ``(A, B, rms_deg)``.  A and B absorb any
    choice of segment frames on either side (axis convention, sensor mounting, a functional instead of an
    anatomical axis), so what remains is tracking error.  Alternating chordal means from A = mean(q_est ⊗
    q_true*), B = I, then Gauss–Newton on the residual rotation vectors over the six parameters.
    """
    ok = np.all(np.isfinite(q_est), axis=1) & np.all(np.isfinite(q_true), axis=1)
    if not ok.any():
        return np.full(4, np.nan), np.full(4, np.nan), float("nan")
    est, true = qt.normalize(q_est[ok]), qt.normalize(q_true[ok])
    step = max(1, int(ok.sum()) // 3000)  # the fit needs no more samples than that; the figure uses all
    est_s, true_s = est[::step], true[::step]
    a = _mean(qt.multiply(est_s, qt.conjugate(true_s)))
    b = qt.IDENTITY.copy()
    for _ in range(iterations):
        a_new = _mean(qt.multiply(est_s, qt.conjugate(qt.multiply(true_s, b))))
        b_new = _mean(qt.multiply(qt.conjugate(qt.multiply(a_new, true_s)), est_s))
        moved = max(qt.angle_between(a_new, a), qt.angle_between(b_new, b))
        a, b = a_new, b_new
        if moved < 1e-9:
            break

    def residual(x):
        model = qt.multiply(qt.multiply(qt.multiply(qt.from_rotvec(x[:3]), a), true_s),
                            qt.multiply(b, qt.from_rotvec(x[3:])))
        return qt.to_rotvec(qt.multiply(qt.conjugate(model), est_s)).ravel()

    x = np.zeros(6)
    r = residual(x)
    for _ in range(10):  # Gauss–Newton with a numerical Jacobian: the chordal start is already close
        jac = np.stack([(residual(x + 1e-6 * e) - r) / 1e-6 for e in np.eye(6)], axis=1)
        # a hinge leaves a rotation about its axis undetermined (A·R(φ), R(−φ)·B): rcond drops that direction
        # instead of taking a huge step along it, and a step that does not lower the cost is refused
        dx = np.linalg.lstsq(jac, -r, rcond=1e-6)[0]
        r_new = residual(x + dx)
        if r_new @ r_new >= r @ r:
            break
        x, r = x + dx, r_new
        if np.max(np.abs(dx)) < 1e-10:
            break
    a = qt.multiply(qt.from_rotvec(x[:3]), a)
    b = qt.multiply(b, qt.from_rotvec(x[3:]))
    angle = qt.angle_between(qt.multiply(qt.multiply(a, true), b), est)
    return a, b, float(np.degrees(np.sqrt(np.mean(angle**2))))


def wrap_deg(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a, float) + 180.0) % 360.0 - 180.0


def rmse_deg(est: np.ndarray, truth: np.ndarray) -> float:
    """RMS of (est − truth) wrapped to ±180°, over finite samples (NaN if none)."""
    err = wrap_deg(np.asarray(est) - np.asarray(truth))
    err = err[np.isfinite(err)]
    return float(np.sqrt(np.mean(err**2))) if err.size else float("nan")


def span_deg(x: np.ndarray, low: float = 1.0, high: float = 99.0) -> float:
    """The range of an angle, robust to single spikes: its ``high``-th minus ``low``-th percentile."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.percentile(x, high) - np.percentile(x, low)) if x.size else float("nan")


def coverage_pct(est: np.ndarray, truth: np.ndarray, sd: np.ndarray, k: float = 2.0) -> float:
    """% of samples with |est − truth| ≤ k·sd (NaN counts as not covered)."""
    err = np.abs(wrap_deg(np.asarray(est) - np.asarray(truth)))
    covered = err <= k * np.asarray(sd)
    return float(100.0 * np.mean(np.where(np.isfinite(err) & np.isfinite(sd), covered, False)))
