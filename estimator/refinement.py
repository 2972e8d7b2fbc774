"""Re-identification of the knee axis and centre from a first smoother pass (docs/method.md §3.5).

The first identification (:mod:`estimator.joint_axis`) works on each sensor's own signals, where the
knee's secondary rotations and the centre's position along the axis are hard to see.  Once a smoother
pass has the two sensor orientations in one world frame, both become direct: the flexion axis is the
dominant direction of the *relative* angular velocity, and the centre solves the world-frame vector
equality of the two joint-centre accelerations.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from estimator import quaternion as qt
from estimator.joint_axis import JointModel, lever_matrices
from estimator.smoother import SmootherResult

BLOCK_SAMPLES = 1 << 16        # samples per block of relative_angular_velocity (memory only)


def relative_angular_velocity(result: SmootherResult, gyr_thigh: np.ndarray,
                              gyr_shank: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ω_rel = R_shank (ω_shank − b_shank) − R_thigh (ω_thigh − b_thigh), (n, 3) rad/s, expressed in the
    thigh and in the shank sensor frame, from a smoother result and the gyros (n, 3) at its samples.

    Computed over blocks of :data:`BLOCK_SAMPLES` samples: the rotation matrices and products are (n, 3, 3)
    and (n, 3) temporaries, about 160 MB at once for a 2 h recording (issue 15.6); every step is per sample,
    so the values do not depend on the blocks."""
    n = gyr_thigh.shape[0]
    out_thigh, out_shank = np.empty((n, 3)), np.empty((n, 3))
    for a in range(0, n, BLOCK_SAMPLES):
        b = min(n, a + BLOCK_SAMPLES)
        r_thigh = qt.to_matrix(result.q_world_thigh[a:b])
        r_shank = qt.to_matrix(result.q_world_shank[a:b])
        w_thigh = np.einsum("nij,nj->ni", r_thigh, gyr_thigh[a:b] - result.bias_thigh[a:b])  # world frame
        w_shank = np.einsum("nij,nj->ni", r_shank, gyr_shank[a:b] - result.bias_shank[a:b])
        rel_world = w_shank - w_thigh
        out_thigh[a:b] = np.einsum("nji,nj->ni", r_thigh, rel_world)
        out_shank[a:b] = np.einsum("nji,nj->ni", r_shank, rel_world)
    return out_thigh, out_shank


def refine_axes(joint: JointModel, result: SmootherResult, gyr_thigh: np.ndarray, gyr_shank: np.ndarray,
                cos_power: float, iterations: int) -> JointModel:
    """Re-estimate the flexion axis as the robust principal direction of the relative angular velocity.

    Seel's norm-matching cost (used for the first estimate) is biased by secondary knee rotations when a
    segment turns about an axis parallel to the knee axis (the thigh in gait and lunges): the secondary
    rates have no counterpart in the other frame and the optimum tilts the axis to create one.  Once the
    smoother has the relative orientation, the relative angular velocity is available directly, and the
    flexion axis is its dominant direction.

    The plain principal direction (Σ ω ωᵀ) weights a sample by |ω|², so the fastest swings decide, and
    every sample pulls, also where varus/rotation rates dominate (flexion turning points, standing
    noise).  Secondary motion that happens to correlate with the flexion rate over one recording then
    tilts the axis (0.2–0.5° on simulated lunges and gait).  Instead the sample weight is
    |ω|·cos^p θ (θ = angle between ω_rel and the current axis; iteratively reweighted from the plain
    direction): angular speed, as the paper weights its cost, and samples that are not flexion fade
    out.  ``gyr_thigh``/``gyr_shank`` (n, 3) rad/s at the smoother's samples.  The relative sign of the
    returned axes comes from the smoothed orientations (the two axes are one physical line in the world),
    not from the first estimate, whose relative sign is ambiguous for planar motion.
    """
    rel_thigh, rel_shank = relative_angular_velocity(result, gyr_thigh, gyr_shank)
    axis_thigh = robust_principal_direction(rel_thigh, cos_power, iterations, joint.axis_thigh)
    axis_shank = robust_principal_direction(rel_shank, cos_power, iterations, joint.axis_shank)
    r_thigh = qt.to_matrix(result.q_world_thigh)
    r_shank = qt.to_matrix(result.q_world_shank)
    if np.mean(np.einsum("nij,j,nik,k->n", r_thigh, axis_thigh, r_shank, axis_shank)) < 0:
        axis_shank = -axis_shank
    return replace(joint, axis_thigh=axis_thigh, axis_shank=axis_shank)


def refine_centers(joint: JointModel, result: SmootherResult, acc_thigh: np.ndarray, gyr_thigh: np.ndarray,
                   dgyr_thigh: np.ndarray, acc_shank: np.ndarray, gyr_shank: np.ndarray, dgyr_shank: np.ndarray,
                   prior_sd_m: float, residual_sd_m_s2: float) -> JointModel:
    """Re-estimate both joint centres from the joint-centre acceleration equality in the world frame.

    The first identification (Seel's cost) can only use the *magnitudes* of the two joint-centre
    accelerations, ``‖a_jA‖ = ‖a_jB‖``: one equation per sample, blind along the axis, so it fixes the
    centre there by a gauge (the point between the sensors, while the knee centre is a few cm medial of
    laterally strapped sensors).  With a smoother pass's orientations the full vector equality
    ``R_A (a_A + K_A p_A) = R_B (a_B + K_B p_B)`` (K from :func:`lever_matrices`) holds, three equations
    per sample and linear in (p_A, p_B).  Secondary knee rotations make the position along the axis
    observable too, and it matters: a centre 2–4 cm off along the axis put a 0.1–0.25° flexion offset
    into every simulated walk.  Solved as linear least squares with a Gaussian prior around the first
    identification (sd ``prior_sd_m`` per coordinate against residuals of ``residual_sd_m_s2``, the
    orientation error × g plus accelerometer errors); the prior decides where the data cannot, e.g. a
    still thigh's centre.  Inputs at the smoother's samples: specific force (n, 3) m/s², angular rate
    (n, 3) rad/s, angular acceleration (n, 3) rad/s².
    """
    r_thigh = qt.to_matrix(result.q_world_thigh)
    r_shank = qt.to_matrix(result.q_world_shank)
    k_thigh = np.einsum("nij,njk->nik", r_thigh, lever_matrices(gyr_thigh, dgyr_thigh))
    k_shank = np.einsum("nij,njk->nik", r_shank, lever_matrices(gyr_shank, dgyr_shank))
    design = np.concatenate([k_thigh, -k_shank], axis=2).reshape(-1, 6)
    observed = (np.einsum("nij,nj->ni", r_shank, acc_shank)
                - np.einsum("nij,nj->ni", r_thigh, acc_thigh)).reshape(-1)
    prior = np.concatenate([joint.center_thigh, joint.center_shank])
    w = residual_sd_m_s2 / prior_sd_m
    solution = np.linalg.lstsq(np.vstack([design, w * np.eye(6)]), np.concatenate([observed, w * prior]),
                               rcond=None)[0]
    return replace(joint, center_thigh=solution[:3], center_shank=solution[3:])


def robust_principal_direction(rates: np.ndarray, cos_power: float, iterations: int,
                               sign_like: np.ndarray | None = None) -> np.ndarray:
    """Unit axis (3,) along which the angular rates (n, 3) mostly point (sign of ``sign_like``).

    Starts from the principal direction of Σ ω ωᵀ; then each iteration takes the principal direction
    of Σ wᵢ ωᵢ ωᵢᵀ with wᵢ = cos^p θᵢ / |ωᵢ| (so a sample counts with |ω|·cos^p θ, not |ω|²).
    ``cos_power = 0`` with ``iterations = 0`` is the plain principal direction.
    """
    speed = np.linalg.norm(rates, axis=1)
    moving = speed > 1e-9
    rates, speed = rates[moving], speed[moving]
    axis = np.linalg.eigh(rates.T @ rates)[1][:, -1]
    for _ in range(iterations):
        cos = np.abs(rates @ axis) / speed
        weight = cos**cos_power / speed
        new = np.linalg.eigh((rates * weight[:, None]).T @ rates)[1][:, -1]
        converged = abs(new @ axis) > np.cos(1e-6)
        axis = new
        if converged:
            break
    if sign_like is not None and axis @ sign_like < 0:
        axis = -axis
    return axis
