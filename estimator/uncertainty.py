"""The knee angles' standard deviations (docs/method.md §3.8).

Two steps: the delta method turns the smoother's relative-orientation covariance into the filter's own
angle sd (:func:`smoothed_angle_sd`); a calibrated variance model (:func:`angle_uncertainty`) turns that
and the recording's quality figures into the reported sd.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimator import quaternion as qt
from estimator.angles import knee_angles_jacobian
from estimator.smoother import SmootherResult

# What the ±2·sd band is, in one plain sentence for the dashboard and the report (served by the API with
# the angles, so that both say the same).  The figures are bench/independent.py's pooled ±2·sd coverage per
# family and angle (genulab-sim 98.8/99.9/98.5 %, ring 87.5/97.1/94.0 %, both fitted on; independent, held
# out, 88.1/80.1/95.7 %; docs/method.md §3.8).  Re-measure and update them when the band model changes.
BAND_MEANING = (
    "Shaded: ±2 standard deviations of the estimate. In simulated tests the true angle lay inside it in 80–100 % "
    "of samples (about 93 % on average, lowest for varus/valgus on motion from an independent simulator); it "
    "widens with flexion and when a recording fits the knee model poorly. It does not include a wrong "
    "calibration pose, such as a knee not straight while standing.")


def band_half_width(sd_deg: np.ndarray) -> tuple[float, float] | None:
    """(median, widest) half-width of one angle's ±2·sd band, degrees, over its finite samples; None when
    there are none.  ``sd_deg`` (N,) deg.  What the dashboard shows beside each plot and the PDF prints, from
    the same full-rate series (the API computes it before any decimation)."""
    half = 2.0 * np.asarray(sd_deg, dtype=float)
    half = half[np.isfinite(half)]
    if half.size == 0:
        return None
    return float(np.median(half)), float(np.max(half))


@dataclass(frozen=True)
class BandModel:
    """Constants of the variance model, per angle (flexion, varus, internal rotation).

    smoother : scale of the smoothed sd; axis : rad per unit chord (a fixed axis-calibration error);
    axis_definition : rad per unit chord, the prior sd of where a real knee's flexion axis is against the
    functional axis found from the motion (not fitted: no simulation knows it, see EstimatorSettings);
    ambiguity : per unit chord and per rad of the recording's functional-axis ambiguity
    (:attr:`BandInputs.axis_ambiguity`), the crosstalk term; misfit_reference, misfit_exponent : the
    a-posteriori factor (1 + misfit/reference)^exponent up to misfit_max, the largest misfit of the calibration
    data; beyond it the factor keeps growing, as sqrt(misfit / misfit_max) (out of the calibrated domain the
    band must widen, and the power law would explode: a misfit of 6 once gave ±400°).
    out_of_domain : the least widening of a recording outside the calibrated domain (no quiet standing, a
    vertical knee axis, vibrating sensors).
    """

    smoother: tuple[float, float, float]
    axis: tuple[float, float, float]
    ambiguity: tuple[float, float, float]
    misfit_reference: float
    misfit_exponent: tuple[float, float, float]
    misfit_max: float
    out_of_domain: float = 2.0
    axis_definition: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class BandInputs:
    """What the band is computed from, per recording (kept with the result so that a benchmark can refit the
    :class:`BandModel` without re-running the smoother).

    smoothed_sd : (N, 3) rad, the smoother's own delta-method sd; chord : (N,) 2·sin(|flexion − neutral|/2);
    misfit : pass 2's joint-centre misfit; axis_ambiguity : rad, how far the functional flexion axis can be
    from the knee's own (``estimator.analysis.axis_ambiguity``); in_domain : quiet standing found, knee axis
    not vertical, no vibration; photo_variance : (3,) rad², the photo alignment's constant error (zeros
    without photos); outside_reasons : why the recording is outside the domain, in words for the warning
    (empty when ``in_domain``).
    """

    smoothed_sd: np.ndarray
    chord: np.ndarray
    misfit: float
    axis_ambiguity: float
    in_domain: bool
    photo_variance: np.ndarray
    outside_reasons: tuple[str, ...] = ()


def smoothed_angle_sd(q_thigh_shank: np.ndarray, result: SmootherResult, q_shank_sensor_segment: np.ndarray,
                      side: str) -> np.ndarray:
    """Delta method: the filter's own sd (N, 3) rad of (flexion, varus, internal rotation).

    The relative error δθ_B − δθ_A (world) becomes the right perturbation of q_thigh_shank (N, 4) in
    shank-segment coordinates through M = R_segBᵀ R_world_shankᵀ; the angle covariance is J M Σ Mᵀ Jᵀ.
    """
    r_shank = qt.to_matrix(result.q_world_shank)  # (N, 3, 3)
    r_seg = qt.to_matrix(q_shank_sensor_segment)
    m = np.einsum("ji,njk->nik", r_seg, np.transpose(r_shank, (0, 2, 1)))  # R_segᵀ R_bᵀ
    t = knee_angles_jacobian(q_thigh_shank, side) @ m
    cov = t @ result.cov_relative @ np.transpose(t, (0, 2, 1))
    return np.sqrt(np.maximum(np.diagonal(cov, axis1=1, axis2=2), 0.0))


def angle_uncertainty(inputs: BandInputs, model: BandModel) -> np.ndarray:
    """sd (N, 3) rad of (flexion, varus, internal rotation).

    sd_i = u_i · hypot(smoother_i · sd_smoothed_i, ε_i · chord),
    ε_i = hypot(axis_i, axis_definition_i, ambiguity_i · α)

    Why not the smoothed sd alone: the smoother's noise model is deliberately conservative (pseudo-measurement
    noise inflated for time correlation), so it gives the band's shape over time but not its width; and the
    largest error it cannot see is the flexion axis itself.  An axis misplaced by a small angle ε shows up,
    after a flexion f from the neutral pose that defines the frames, as a relative rotation error ε·2·sin(f/2)
    (the chord): zero in the neutral pose, growing with flexion.  ε has a fixed part (``axis``: identification
    error of a clean hinge), a prior part (``axis_definition``: varus and rotation that move exactly in phase
    with flexion, as in the screw-home coupling, tilt the functional axis and are then invisible in the
    data: no kinematic criterion can tell the tilt from the motion, so that crosstalk is carried by the band
    whatever the recording looks like) and a part proportional to the recording's axis ambiguity α (off-axis
    motion that is only partly in phase).  u_i widens both for this
    recording's unmodelled errors (joint-centre misfit); outside the calibrated domain the band is at least
    ``out_of_domain`` times wider and keeps the smoother's own, unscaled sd.  Photos add their constant error.
    """
    misfit = max(inputs.misfit, 0.0)
    factor = (1.0 + min(misfit, model.misfit_max) / model.misfit_reference) ** np.asarray(model.misfit_exponent)
    if misfit > model.misfit_max:
        factor = factor * np.sqrt(misfit / model.misfit_max)
    eps = np.sqrt(np.asarray(model.axis)**2 + np.asarray(model.axis_definition)**2
                  + (np.asarray(model.ambiguity) * inputs.axis_ambiguity)**2)
    axis_term = eps * np.asarray(inputs.chord)[:, None]
    sd = factor * np.hypot(np.asarray(model.smoother) * inputs.smoothed_sd, axis_term)
    if not inputs.in_domain:
        sd = np.maximum(factor * np.hypot(inputs.smoothed_sd, axis_term), model.out_of_domain * sd)
    return np.sqrt(sd**2 + np.asarray(inputs.photo_variance))
