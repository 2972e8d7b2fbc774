"""Knee joint axis and joint-centre identification in both sensor frames (paper §2.3–2.4).

The knee is modelled as a hinge with small secondary rotations about a fixed centre.  For a hinge:

* gyroscopes (Seel et al. 2014): the angular-rate components perpendicular to the axis are equal in
  magnitude in both frames, ``‖ω_A × j_A‖ = ‖ω_B × j_B‖``;
* accelerometers: the specific force of the joint centre, ``a_j = a + ω × (ω × p) + ω̇ × p``, is the same
  physical vector seen from both frames, so its component along the axis and its magnitude agree:
  ``j_A·a_jA = j_B·a_jB`` and ``‖a_jA‖ = ‖a_jB‖`` (the paper's cost₂ and cost₃; the paper's labels ⊥/∥
  are swapped — ``j·a`` is the *parallel* component — the maths is the same).

The paper alternates axis and position minimisations; we solve the same costs jointly with one
Levenberg–Marquardt-style least-squares problem over (axis_A, axis_B, p_A, p_B), which is what the
alternation converges to, only faster.  Two deliberate changes, both mathematically motivated:

* the gyro term uses squared norms, ``‖ω_A×j_A‖² − ‖ω_B×j_B‖²``.  It vanishes on the same set, is smooth
  where ``ω ∥ j`` (the plain norm has a kink there, which stalls the solver when one segment only swings
  about the axis, as in the paper's robot test), and weights samples by angular speed — the paper's
  Note 2 weighting — without an extra factor;
* the joint centre is only defined up to a shift along the axis (every axis point obeys the hinge
  equations); like Seel we fix it at the axis point closest to both sensors, via a small regularising
  residual during the solve and an exact projection afterwards.  (After smoother pass 1,
  ``estimator.analysis.refine_centers`` re-estimates both centres from the full world-frame vector
  equality, which does see the along-axis position once the knee has secondary rotations.)

When one segment is (nearly) still its axis is only determined up to a rotation about gravity; any
member of that family gives the same knee angles (it rotates both segment frames about the vertical), so
the solver's pick is fine and we report the segment as weakly excited.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from scipy.optimize import least_squares

from estimator.smoother import _nb_normalize, _nb_qmul

# Relative weights of the acceleration residuals (m/s²) against the gyro residual (rad/s).  The magnitude
# term (which fixes the joint centre) is insensitive to the axis, 1 m/s² ≙ 0.1 rad/s.  The parallel term
# is a pure-hinge assumption: a few degrees of varus/rotation tilt the two axes apart in the world and
# make it g·sin(angle) ≈ 1 m/s², which would drag the axis away from the gyro optimum; it gets a small
# weight so that it only decides what the gyro cannot (the relative sign, and the axis of a still segment).
ACC_WEIGHT = 0.1
PARALLEL_WEIGHT = 0.005
MAX_SAMPLES = 2000
RIDGE_WEIGHT = 0.02  # relative to the gauge weight, per metre of lever arm
# weak prior of each axis towards its start (relative to the gauge weight, per radian): a still segment's
# axis is free about gravity (the paper's robot test), a flat valley in which the fit used to stop at its
# evaluation budget wherever rounding took it; 1° away costs ~1e-4 of a typical data fit elsewhere
AXIS_PRIOR_WEIGHT = 0.01


@dataclass(frozen=True)
class JointModel:
    """Identified knee hinge, all in sensor coordinates.

    axis_thigh, axis_shank : (3,) unit flexion axis in the thigh / shank sensor frame; the two have a
        consistent sign (the same physical direction); the overall sign is resolved later (flexion +).
    center_thigh, center_shank : (3,) m, joint centre relative to each sensor's origin.
    gyro_residual_rms : rad/s, rms of ‖ω_A×j_A‖ − ‖ω_B×j_B‖ on the samples used.
    acc_residual_rms : m/s², rms of the joint-centre acceleration residuals (parallel and magnitude).
    excitation_thigh, excitation_shank : rad/s, rms angular speed of each segment on the samples used.
    n_samples : number of samples the fit used.
    """

    axis_thigh: np.ndarray
    axis_shank: np.ndarray
    center_thigh: np.ndarray
    center_shank: np.ndarray
    gyro_residual_rms: float
    acc_residual_rms: float
    excitation_thigh: float
    excitation_shank: float
    n_samples: int

    def with_shank_flipped(self) -> JointModel:
        """The other relative sign: the shank axis reversed, the thigh axis kept."""
        return JointModel(self.axis_thigh, -self.axis_shank, self.center_thigh, self.center_shank,
                          self.gyro_residual_rms, self.acc_residual_rms, self.excitation_thigh,
                          self.excitation_shank, self.n_samples)

    def flipped(self) -> JointModel:
        """The same hinge with the axis sign reversed in both frames."""
        return JointModel(-self.axis_thigh, -self.axis_shank, self.center_thigh, self.center_shank,
                          self.gyro_residual_rms, self.acc_residual_rms, self.excitation_thigh,
                          self.excitation_shank, self.n_samples)


def joint_center_acceleration(acc: np.ndarray, gyr: np.ndarray, dgyr: np.ndarray, center: np.ndarray) -> np.ndarray:
    """Specific force [m/s²] ``(N, 3)`` at the point ``center`` (3,) m of a rigid segment, sensor frame.

    ``a_j = a + ω × (ω × p) + ω̇ × p`` with a (N,3) m/s², ω (N,3) rad/s, ω̇ (N,3) rad/s².
    """
    p = np.asarray(center, dtype=float)
    return acc + np.cross(gyr, np.cross(gyr, p)) + np.cross(dgyr, p)


def _tangent_basis(j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    j = j / np.linalg.norm(j)
    helper_axis = np.array([1.0, 0.0, 0.0]) if abs(j[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(j, helper_axis)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(j, e1)


def _axis_from(j0: np.ndarray, e1: np.ndarray, e2: np.ndarray, a: float, b: float) -> np.ndarray:
    j = j0 + a * e1 + b * e2
    return j / np.linalg.norm(j)


def select_samples(gyr_a: np.ndarray, gyr_b: np.ndarray, max_samples: int = MAX_SAMPLES) -> np.ndarray:
    """Indices of the samples used for identification: those with relative motion, evenly thinned.

    Samples where neither segment turns carry no information about the axis (paper Note 2).
    """
    speed = np.linalg.norm(gyr_a, axis=1) + np.linalg.norm(gyr_b, axis=1)
    moving = np.flatnonzero(speed > max(0.2, 0.1 * np.percentile(speed, 95)))
    if moving.size < 50:
        moving = np.argsort(speed)[-min(speed.size, 500):]
        moving.sort()
    if moving.size > max_samples:
        moving = moving[np.linspace(0, moving.size - 1, max_samples).astype(int)]
    return moving


def _principal_axis(gyr: np.ndarray) -> np.ndarray:
    w, v = np.linalg.eigh(gyr.T @ gyr)
    return v[:, -1]


def lever_matrices(gyr: np.ndarray, dgyr: np.ndarray) -> np.ndarray:
    """(N, 3, 3) K with ``ω × (ω × p) + ω̇ × p = K p``: ω ωᵀ − |ω|² I + [ω̇]×.

    Precomputed once per fit, so that each residual evaluation is one matrix-vector product per sample
    instead of three cross products (the least-squares fit evaluates the residuals hundreds of times).
    """
    k = gyr[:, :, None] * gyr[:, None, :] - np.einsum("ij,ij->i", gyr, gyr)[:, None, None] * np.eye(3)
    k[:, 0, 1] -= dgyr[:, 2]
    k[:, 0, 2] += dgyr[:, 1]
    k[:, 1, 0] += dgyr[:, 2]
    k[:, 1, 2] -= dgyr[:, 0]
    k[:, 2, 0] -= dgyr[:, 1]
    k[:, 2, 1] += dgyr[:, 0]
    return k


def _residuals(params, j_a0, e1a, e2a, j_b0, e1b, e2b, ga, gb, aa, ab, ka, kb, gyro_scale, gauge_weight):
    """ga, gb (m, 3) rad/s; aa, ab (m, 3) m/s²; ka, kb (m, 3, 3) from :func:`lever_matrices`."""
    ja = _axis_from(j_a0, e1a, e2a, params[0], params[1])
    jb = _axis_from(j_b0, e1b, e2b, params[2], params[3])
    pa = params[4:7]
    pb = params[7:10]
    # gyro: squared perpendicular rates agree (smooth, speed-weighted); scaled back to rad/s.
    # |ω × j|² = |ω|² − (ω·j)² for a unit j
    perp_a = np.einsum("ij,ij->i", ga, ga) - (ga @ ja) ** 2
    perp_b = np.einsum("ij,ij->i", gb, gb) - (gb @ jb) ** 2
    r_gyr = (perp_a - perp_b) / gyro_scale
    a_ja = aa + ka @ pa
    a_jb = ab + kb @ pb
    r_par = a_ja @ ja - a_jb @ jb
    r_mag = np.sqrt(np.einsum("ij,ij->i", a_ja, a_ja)) - np.sqrt(np.einsum("ij,ij->i", a_jb, a_jb))
    # gauge: the axis point closest to both sensors satisfies p_A·j_A + p_B·j_B = 0
    r_gauge = gauge_weight * np.array([pa @ ja + pb @ jb])
    # weak ridge: a still segment's lever arm is unobservable (ω ≈ 0) and would otherwise drift to metres,
    # where gyro noise × lever arm ruins the joint-centre constraint; 0.1 m costs ~1 % of a typical data fit
    r_ridge = RIDGE_WEIGHT * gauge_weight * np.concatenate([pa, pb])
    r_axis_prior = AXIS_PRIOR_WEIGHT * gauge_weight * params[:4]
    return np.concatenate([r_gyr, PARALLEL_WEIGHT * r_par, ACC_WEIGHT * r_mag, r_gauge, r_ridge, r_axis_prior])


def _axis_derivatives(j0, e1, e2, a, b) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The unit axis j = normalize(j0 + a·e1 + b·e2) and its derivatives dj/da, dj/db (3,)."""
    v = j0 + a * e1 + b * e2
    norm = np.linalg.norm(v)
    j = v / norm
    project = np.eye(3) - np.outer(j, j)
    return j, project @ e1 / norm, project @ e2 / norm


def _jacobian(params, j_a0, e1a, e2a, j_b0, e1b, e2b, ga, gb, aa, ab, ka, kb, gyro_scale, gauge_weight):
    """Closed-form d(residuals)/d(params), rows in :func:`_residuals`' order, shape (3m + 11, 10).

    Why: the fit evaluates the Jacobian ~30 times; by finite differences each costs 10 residual
    evaluations.  ``tests/estimator/test_joint_axis.py`` checks it against finite differences.
    """
    ja, dja_a, dja_b = _axis_derivatives(j_a0, e1a, e2a, params[0], params[1])
    jb, djb_a, djb_b = _axis_derivatives(j_b0, e1b, e2b, params[2], params[3])
    pa, pb = params[4:7], params[7:10]
    m = ga.shape[0]
    jac = np.zeros((3 * m + 11, 10))
    # gyro rows: (|ga|² − (ga·ja)² − |gb|² + (gb·jb)²) / scale
    ga_j, gb_j = ga @ ja, gb @ jb
    jac[:m, 0] = -2.0 * ga_j * (ga @ dja_a) / gyro_scale
    jac[:m, 1] = -2.0 * ga_j * (ga @ dja_b) / gyro_scale
    jac[:m, 2] = 2.0 * gb_j * (gb @ djb_a) / gyro_scale
    jac[:m, 3] = 2.0 * gb_j * (gb @ djb_b) / gyro_scale
    # parallel rows: PARALLEL_WEIGHT · (a_jA·jA − a_jB·jB), a_j = a + K p
    a_ja, a_jb = aa + ka @ pa, ab + kb @ pb
    rows = slice(m, 2 * m)
    jac[rows, 0] = PARALLEL_WEIGHT * (a_ja @ dja_a)
    jac[rows, 1] = PARALLEL_WEIGHT * (a_ja @ dja_b)
    jac[rows, 2] = -PARALLEL_WEIGHT * (a_jb @ djb_a)
    jac[rows, 3] = -PARALLEL_WEIGHT * (a_jb @ djb_b)
    jac[rows, 4:7] = PARALLEL_WEIGHT * np.einsum("i,nij->nj", ja, ka)
    jac[rows, 7:10] = -PARALLEL_WEIGHT * np.einsum("i,nij->nj", jb, kb)
    # magnitude rows: ACC_WEIGHT · (|a_jA| − |a_jB|)
    unit_a = a_ja / np.sqrt(np.einsum("ij,ij->i", a_ja, a_ja))[:, None]
    unit_b = a_jb / np.sqrt(np.einsum("ij,ij->i", a_jb, a_jb))[:, None]
    rows = slice(2 * m, 3 * m)
    jac[rows, 4:7] = ACC_WEIGHT * np.einsum("ni,nij->nj", unit_a, ka)
    jac[rows, 7:10] = -ACC_WEIGHT * np.einsum("ni,nij->nj", unit_b, kb)
    # gauge row: w · (pA·jA + pB·jB)
    g = 3 * m
    jac[g, 0], jac[g, 1] = gauge_weight * (pa @ dja_a), gauge_weight * (pa @ dja_b)
    jac[g, 2], jac[g, 3] = gauge_weight * (pb @ djb_a), gauge_weight * (pb @ djb_b)
    jac[g, 4:7], jac[g, 7:10] = gauge_weight * ja, gauge_weight * jb
    # ridge rows (lever arms) and axis-prior rows: linear
    jac[g + 1:g + 7, 4:10] = RIDGE_WEIGHT * gauge_weight * np.eye(6)
    jac[g + 7:g + 11, 0:4] = AXIS_PRIOR_WEIGHT * gauge_weight * np.eye(4)
    return jac


def identify_joint(thigh_acc: np.ndarray, thigh_gyr: np.ndarray, thigh_dgyr: np.ndarray,
                   shank_acc: np.ndarray, shank_gyr: np.ndarray, shank_dgyr: np.ndarray,
                   *, max_samples: int = MAX_SAMPLES) -> JointModel:
    """Identify the knee axis and centre in both sensor frames.

    Inputs (N, 3): low-passed specific force [m/s²], angular rate [rad/s] and angular acceleration
    [rad/s²] of the thigh (A) and shank (B) sensors.  Multi-start least squares: the principal rotation
    axis of each gyro, both relative signs, and — for a nearly still segment whose principal axis is
    meaningless — the sensor axes as extra starts.  Returns the best fit.
    """
    idx = select_samples(thigh_gyr, shank_gyr, max_samples)
    ga, gb = thigh_gyr[idx], shank_gyr[idx]
    aa, ab = thigh_acc[idx], shank_acc[idx]
    ka, kb = lever_matrices(ga, thigh_dgyr[idx]), lever_matrices(gb, shank_dgyr[idx])
    exc_a = float(np.sqrt(np.mean(np.sum(ga**2, axis=1))))
    exc_b = float(np.sqrt(np.mean(np.sum(gb**2, axis=1))))
    gyro_scale = 2.0 * max(exc_a, exc_b, 1e-3)
    # regularisation of the along-axis gauge: 1 cm of shift costs like a 0.01 rad/s gyro residual
    gauge_weight = np.sqrt(idx.size) * 1.0

    starts_a = [_principal_axis(ga)]
    starts_b = [_principal_axis(gb)]
    # a still segment's axis is only defined up to a rotation about gravity: two extra starts suffice
    basis = [np.array(v, float) for v in ([1, 0, 0],)]
    if exc_a < 0.3 * exc_b:
        starts_a += basis
    if exc_b < 0.3 * exc_a:
        starts_b += basis

    best = None
    for ja0 in starts_a:
        for jb0 in starts_b:
            for sign in (1.0, -1.0):
                j_a0 = ja0 / np.linalg.norm(ja0)
                j_b0 = sign * jb0 / np.linalg.norm(jb0)
                e1a, e2a = _tangent_basis(j_a0)
                e1b, e2b = _tangent_basis(j_b0)
                args = (j_a0, e1a, e2a, j_b0, e1b, e2b, ga, gb, aa, ab, ka, kb, gyro_scale, gauge_weight)
                x0 = np.zeros(10)
                try:
                    # a short run per start is enough to rank them; only the best is polished below
                    sol = least_squares(_residuals, x0, jac=_jacobian, args=args, method="trf",
                                        loss="soft_l1", f_scale=0.05, x_scale="jac", max_nfev=15, tr_solver="lsmr")
                except (ValueError, np.linalg.LinAlgError):  # pragma: no cover - degenerate data
                    continue
                if best is None or sol.cost < best[0].cost:
                    best = (sol, args)
    if best is None:  # pragma: no cover
        raise ValueError("joint axis identification failed: not enough motion")
    sol, args = best
    if sol.status == 0:  # stopped by the evaluation budget: continue from where it got to
        sol = least_squares(_residuals, sol.x, jac=_jacobian, args=args, method="trf", loss="soft_l1",
                            f_scale=0.05, x_scale="jac", max_nfev=100, tr_solver="lsmr")
    j_a0, e1a, e2a, j_b0, e1b, e2b = args[:6]
    ja = _axis_from(j_a0, e1a, e2a, sol.x[0], sol.x[1])
    jb = _axis_from(j_b0, e1b, e2b, sol.x[2], sol.x[3])
    pa, pb = sol.x[4:7].copy(), sol.x[7:10].copy()
    # exact gauge: move both points along the common axis to the point closest to both sensors (Seel)
    shift = -0.5 * (pa @ ja + pb @ jb)
    pa += shift * ja
    pb += shift * jb
    r = _residuals(np.concatenate([[0, 0, 0, 0], pa, pb]), ja, *_tangent_basis(ja), jb, *_tangent_basis(jb),
                   *args[6:])
    m = idx.size
    return JointModel(
        axis_thigh=ja, axis_shank=jb, center_thigh=pa, center_shank=pb,
        gyro_residual_rms=float(np.sqrt(np.mean(r[:m] ** 2)) * gyro_scale / max(2 * exc_b, 1e-9)),
        acc_residual_rms=float(np.sqrt(np.mean(r[m:3 * m] ** 2)) / ACC_WEIGHT),
        excitation_thigh=exc_a, excitation_shank=exc_b, n_samples=int(m),
    )


def _standing_relative(up_a: np.ndarray, axis_a: np.ndarray, up_b: np.ndarray, axis_b: np.ndarray) -> np.ndarray:
    """``q_A_B`` (4,) at standing: the rotation taking the shank's (axis, up) pair onto the thigh's."""
    from estimator import quaternion as qt

    def frame(axis, up):
        z = axis / np.linalg.norm(axis)
        y = up - (up @ z) * z
        y /= np.linalg.norm(y)
        return np.stack([np.cross(y, z), y, z], axis=1)

    return qt.from_matrix(frame(axis_a, up_a) @ frame(axis_b, up_b).T)


def relative_sign_errors(joint: JointModel, thigh_acc, thigh_gyr, thigh_dgyr, shank_acc, shank_gyr, shank_dgyr,
                         standing: slice, rate_hz: float, window_s: float = 8.0) -> tuple[float, float]:
    """Mean misfit [rad] of the joint-centre accelerations for the current and the flipped shank axis sign.

    Makes the two axes point the same physical way without relying on a tilted hinge.

    The gyro cost is blind to the relative sign and the parallel-acceleration term is blind too when the
    motion is planar about a horizontal axis (j·a_j ≈ 0 in both frames).  So for each sign we start from
    the standing pose (axes and gravity aligned), integrate the relative orientation with the gyros over
    the first ``window_s`` of motion and measure how well it maps the shank's joint-centre acceleration onto
    the thigh's (and backwards over the ``window_s`` before the standing, when there is motion before it).
    The wrong sign makes the integrated knee turn the wrong way, which the accelerations
    contradict within the first movement — but only through accelerations other than gravity: for
    slow, quasi-static motion (a squat) gravity is the same vector in the initial frame whatever the
    sign, so the two misfits come out alike and the caller needs another cue (see analysis).
    """
    from estimator import quaternion as qt

    n = thigh_gyr.shape[0]
    st = np.arange(n)[standing]
    bias_a = thigh_gyr[standing].mean(axis=0)
    bias_b = shank_gyr[standing].mean(axis=0)
    up_a = thigh_acc[standing].mean(axis=0)
    up_b = shank_acc[standing].mean(axis=0)
    a_ja = joint_center_acceleration(thigh_acc, thigh_gyr, thigh_dgyr, joint.center_thigh)
    a_jb = joint_center_acceleration(shank_acc, shank_gyr, shank_dgyr, joint.center_shank)
    dt = 1.0 / rate_hz
    window = int(window_s * rate_hz)
    first, last = (int(st[0]), int(st[-1])) if st.size else (0, 0)
    # the motion after the standing window, integrated forwards from it, and the motion before it,
    # integrated backwards (a recording whose only quiet standing is at its end); both when both exist
    spans = [(last, min(n, last + window), 1), (first, max(-1, first - window), -1)]
    total = [0.0, 0.0]
    count = 0
    for begin, end, direction in spans:
        idx = np.arange(begin, end, direction)
        if idx.size < 2:
            continue
        w_a = 0.5 * (thigh_gyr[idx[:-1]] + thigh_gyr[idx[1:]]) - bias_a
        w_b = 0.5 * (shank_gyr[idx[:-1]] + shank_gyr[idx[1:]]) - bias_b
        # relative orientation kinematics q̇_AB = ½(q_AB ⊗ ω_B − ω_A ⊗ q_AB); backwards in time the rates
        # change sign
        step_a = qt.from_rotvec(-direction * w_a * dt)
        step_b = qt.from_rotvec(direction * w_b * dt)
        for k, sign in enumerate((1.0, -1.0)):
            q = _standing_relative(up_a, joint.axis_thigh, up_b, sign * joint.axis_shank)
            qs = _integrate_relative(q, step_a, step_b)
            mapped = qt.rotate(qs, a_jb[idx])
            cosang = np.sum(mapped * a_ja[idx], axis=1) / np.maximum(
                np.linalg.norm(mapped, axis=1) * np.linalg.norm(a_ja[idx], axis=1), 1e-9)
            total[k] += float(np.sum(np.arccos(np.clip(cosang, -1.0, 1.0))))
        count += idx.size
    if count == 0:
        return 0.0, 0.0
    return total[0] / count, total[1] / count


def resolve_relative_sign(joint: JointModel, thigh_acc, thigh_gyr, thigh_dgyr, shank_acc, shank_gyr, shank_dgyr,
                          standing: slice, rate_hz: float, window_s: float = 8.0) -> JointModel:
    """The joint with the shank axis sign that :func:`relative_sign_errors` prefers."""
    keep, flip = relative_sign_errors(joint, thigh_acc, thigh_gyr, thigh_dgyr, shank_acc, shank_gyr, shank_dgyr,
                                      standing, rate_hz, window_s)
    return joint.with_shank_flipped() if flip < keep else joint


@numba.njit(cache=True)
def _integrate_relative(q0, step_a, step_b):
    """q_AB over time from q0 (4,) with per-step thigh (inverse) and shank rotations (K, 4)."""
    out = np.empty((step_a.shape[0] + 1, 4))
    out[0] = q0
    q = q0.copy()
    for k in range(step_a.shape[0]):
        q = _nb_normalize(_nb_qmul(_nb_qmul(step_a[k], q), step_b[k]))
        out[k + 1] = q
    return out
