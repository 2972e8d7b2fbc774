"""The one entry point: ``analyze(recording, side) -> KneeKinematics``.

Pipeline (paper §2): condition the signals → find the quiet standing → identify the knee axis and centre
in both sensor frames → smoother pass 1 (axis constraint loose and constant) → resolve the axis sign
(flexion positive) and build the standing-pose segment frames → smoother pass 2 (axis constraint tight
near extension, loose when flexed, driven by the pass-1 flexion) → Cardan angles with delta-method
uncertainty.

With a photo alignment (:mod:`estimator.alignment`) only the last step changes: the segment frames take
their long axes from the photo tilts instead of gravity, so the smoothed sensor orientations — and with
them the motion — are exactly those of the default calibration, re-expressed in the patient's real
standing frames.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Callable

import numpy as np

from estimator import __version__
from estimator import quaternion as qt
from estimator.alignment import PhotoAlignment, segment_frames
from estimator.angles import knee_angles, knee_angles_jacobian
from estimator.calibration import segment_frame_with_fallback
from estimator.conditioning import angular_acceleration, find_standing_window, lowpass, vibration
from estimator.joint_axis import (JointModel, identify_joint, joint_center_acceleration, lever_matrices,
                                  relative_sign_errors)
from estimator.recording import GRAVITY, Recording, check_plausible
from estimator.smoother import E_UP, SmootherInputs, SmootherResult, preintegrate, smooth, to_full_rate

DEG = np.pi / 180.0


@dataclass(frozen=True)
class EstimatorSettings:
    """Tunable physics of the estimator.  Angles in rad, rates in rad/s, accelerations in m/s².

    The values are sensor-class priors (Xsens MTw to consumer MEMS); the white-noise levels are
    measured from the standing window when there is one.
    """

    cutoff_fraction: float = 0.3  # low-pass cutoff as a fraction of the sampling rate (paper)
    # sensor vibration (estimator.conditioning.vibration): above both thresholds on either sensor, all
    # signals are low-passed at vibration_cutoff_hz instead
    vibration_above_hz: float = 5.0
    vibration_share: float = 0.25
    vibration_rms: float = 1.0  # rad/s
    vibration_cutoff_hz: float = 4.0
    # (i) gravity: σ = base + k_dev·|‖f‖−g|/g + k_rate·‖ω‖ ; skipped above gravity_max
    gravity_base: float = 0.01
    gravity_k_dev: float = 2.0
    gravity_k_rate: float = 0.3
    gravity_max: float = 0.15
    # (ii) joint-centre acceleration direction: σ_a² = white² + (δp·(‖ω‖²+‖ω̇‖))² per segment + (scale·‖a‖)²
    jca_white: float = 0.05
    jca_center_error: float = 0.01  # m
    jca_scale: float = 0.01
    jca_min_norm: float = 2.0  # m/s²: below this the direction is meaningless (free fall)
    jca_decorrelation_s: float = 0.1  # errors are correlated over this time: inflates σ by sqrt(rate·τ)
    # (iii) joint axis: pass 1 constant, pass 2 σ = base + slope·|flexion|
    # relative axis sign: the quick acceleration check is ambiguous when its two misfits are this close;
    # then both signs are solved and the better joint-centre fit is kept
    sign_ambiguity_ratio: float = 0.6
    hinge_misfit_warning: float = 0.3  # gyro hinge residual / segment motion above which the user is warned
    # smoother node rates: pass 1 only needs the relative orientation for the axis refinement
    node_rate_pass1_hz: float = 20.0
    node_rate_hz: float = 40.0
    axis_base: float = 0.3 * DEG
    axis_slope: float = 0.15
    # axis refinement after pass 1 (refine_axes): a sample's weight in the principal direction is
    # |ω_rel| · cos^power(angle between ω_rel and the axis), iterated from the unweighted direction
    axis_refine_cos_power: float = 16.0  # half weight at 17° off the axis
    axis_refine_iterations: int = 8
    # joint-centre refinement after pass 1 (refine_centers): prior sd around the first identification,
    # against the world-frame residual sd of the joint-centre acceleration equality
    refine_centers: bool = True
    center_prior_sd: float = 0.1  # m
    center_residual_sd: float = 0.3  # m/s²
    # Uncertainty model, per angle (flexion, varus, internal rotation), docs/method.md §3.8:
    # sd = (1 + misfit/misfit_reference)^misfit_exponent · hypot(smoother·sd_smoothed, axis·chord),
    # chord = 2·sin(|flexion − flexion_standing|/2)
    # fitted by maximum likelihood, then scaled to 95 % pooled ±2·sd coverage, on simulated recordings whose
    # seeds differ from bench/accuracy.py's: ``python bench/calibrate_uncertainty.py`` prints these values.
    uncertainty_smoother: tuple[float, float, float] = (0.108, 0.276, 0.226)  # scale of the smoothed sd
    uncertainty_axis: tuple[float, float, float] = (0.069 * DEG, 0.109 * DEG, 0.123 * DEG)  # rad per unit chord
    misfit_reference: float = 0.1  # pass-2 joint-centre misfit, in units of its assumed noise
    misfit_exponent: tuple[float, float, float] = (1.494, 0.616, 0.670)
    # the largest misfit of the fit's training recordings: beyond it the power law would be extrapolated
    # (a misfit of 6 made the flexion band ±400°), so the factor stops growing there and a warning says why
    misfit_max: float = 1.8
    # process noise
    gyro_noise_min: float = 0.005 * DEG  # rad/s/√Hz floor for the measured white noise
    gyro_noise_default: float = 0.03 * DEG
    gyro_scale_error: float = 0.005  # relative
    scale_error_time_s: float = 1.0
    bias_walk: float = 0.003 * DEG  # rad/s/√s
    bias_prior: float = 1.0 * DEG  # rad/s, when no standing window gives the bias
    bias_standing: float = 0.1 * DEG  # rad/s, uncertainty of the bias measured in standing
    initial_tilt: float = 5.0 * DEG
    initial_heading: float = 10.0 * DEG


@dataclass(frozen=True)
class QualitySummary:
    """What the analysis found and how much to trust it (JSON-friendly via :meth:`to_dict`).

    axes in sensor coordinates (unit), joint centres in m relative to each sensor; residuals of the
    identification; the standing window (s); warnings in plain words.
    """

    estimator_version: str
    side: str
    rate_hz: float
    duration_s: float
    joint_axis_thigh: tuple[float, float, float]
    joint_axis_shank: tuple[float, float, float]
    joint_center_thigh_m: tuple[float, float, float]
    joint_center_shank_m: tuple[float, float, float]
    axis_gyro_residual_rad_s: float
    center_acc_residual_m_s2: float
    excitation_thigh_rad_s: float
    excitation_shank_rad_s: float
    standing_window_s: tuple[float, float]
    standing_found: bool
    flexion_range_deg: float
    warnings: tuple[str, ...] = field(default=())
    # "standing" (long axes = gravity in the standing window: all angles 0 there) or "photo" (long axes
    # from the photo tilts, estimator.alignment); the mean (flexion, varus, internal rotation) in degrees
    # over the standing window
    calibration: str = "standing"
    standing_angles_deg: tuple[float, float, float] | None = None
    # pass 2's mean squared joint-centre misfit in units of its assumed noise (≈ 0.05–0.2 for a clean
    # recording; larger with accelerometer errors or soft tissue): it widens the uncertainty band
    joint_center_misfit: float | None = None

    def to_dict(self) -> dict:
        return asdict(self)

    @property
    def hinge_misfit(self) -> float:
        """The axis fit's gyro residual as a share of the larger segment's motion (the "do not move like a
        knee" warning fires above ``EstimatorSettings.hinge_misfit_warning``)."""
        return hinge_misfit(self.axis_gyro_residual_rad_s, self.excitation_thigh_rad_s, self.excitation_shank_rad_s)


def hinge_misfit(gyro_residual_rad_s: float, excitation_thigh_rad_s: float, excitation_shank_rad_s: float) -> float:
    """Axis-fit gyro residual / the larger segment's rms angular speed (both rad/s): 0 for a perfect hinge."""
    return gyro_residual_rad_s / max(excitation_thigh_rad_s, excitation_shank_rad_s, 1e-9)


@dataclass(frozen=True)
class KneeKinematics:
    """Knee angles with uncertainty, one value per input sample.

    Angles in degrees (the estimator's edge), sd = one standard deviation.  Signs: flexion +,
    varus (adduction) +, internal rotation + on both legs (see estimator.angles).
    q_world_thigh_sensor, q_world_shank_sensor : (N, 4) smoothed sensor orientations in a z-up world
    frame whose heading is arbitrary.  q_thigh_sensor_segment, q_shank_sensor_segment : (4,) segment frames
    in sensor coordinates (q_sensor_segment).
    """

    time_s: np.ndarray
    flexion_deg: np.ndarray
    flexion_sd_deg: np.ndarray
    varus_deg: np.ndarray
    varus_sd_deg: np.ndarray
    internal_rotation_deg: np.ndarray
    internal_rotation_sd_deg: np.ndarray
    q_world_thigh_sensor: np.ndarray
    q_world_shank_sensor: np.ndarray
    q_thigh_sensor_segment: np.ndarray
    q_shank_sensor_segment: np.ndarray
    side: str
    quality: QualitySummary


ProgressCallback = Callable[[str, float], None]


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _gravity_sigma(acc: np.ndarray, gyr: np.ndarray, rate_hz: float, s: EstimatorSettings) -> np.ndarray:
    dev = np.abs(np.linalg.norm(acc, axis=1) - GRAVITY) / GRAVITY
    sigma = s.gravity_base + s.gravity_k_dev * dev + s.gravity_k_rate * np.linalg.norm(gyr, axis=1)
    # gate on the physical σ, then inflate for the time correlation of the non-gravity acceleration, as
    # for (ii): otherwise the gate lets through samples up to tens of degrees off vertical at full weight
    inflate = np.sqrt(max(1.0, rate_hz * s.jca_decorrelation_s))
    return np.where(sigma > s.gravity_max, np.inf, inflate * sigma)


def _jca_sigma(a_ja, a_jb, gyr_a, dgyr_a, gyr_b, dgyr_b, rate_hz, s: EstimatorSettings) -> np.ndarray:
    norm = 0.5 * (np.linalg.norm(a_ja, axis=1) + np.linalg.norm(a_jb, axis=1))
    lever_a = s.jca_center_error * (np.sum(gyr_a**2, axis=1) + np.linalg.norm(dgyr_a, axis=1))
    lever_b = s.jca_center_error * (np.sum(gyr_b**2, axis=1) + np.linalg.norm(dgyr_b, axis=1))
    sigma_a = np.sqrt(s.jca_white**2 + lever_a**2 + lever_b**2 + (s.jca_scale * norm) ** 2)
    inflate = np.sqrt(max(1.0, rate_hz * s.jca_decorrelation_s))
    sigma = inflate * sigma_a / np.maximum(norm, 1e-6)
    return np.where(norm < s.jca_min_norm, np.inf, sigma)


def _initial_orientations(grav_a, grav_b, axis_a, axis_b):
    """Tilt from gravity; the shank heading chosen so that both axes coincide in the world (straight knee)."""
    q_a = qt.from_two_vectors(grav_a, E_UP)
    q_b = qt.from_two_vectors(grav_b, E_UP)
    wa = qt.rotate(q_a, axis_a)
    wb = qt.rotate(q_b, axis_b)
    wa[2] = 0.0
    wb[2] = 0.0
    if np.linalg.norm(wa) > 1e-3 and np.linalg.norm(wb) > 1e-3:
        psi = np.arctan2(np.cross(wb, wa)[2], np.dot(wb, wa))
        q_b = qt.multiply(qt.from_rotvec(psi * E_UP), q_b)
    return q_a, q_b


def relative_segment_rotation(q_world_thigh_sensor, q_world_shank_sensor, q_thigh_sensor_segment,
                              q_shank_sensor_segment) -> np.ndarray:
    """``q_thigh_shank`` (N, 4) in segment frames from sensor orientations and segment alignments."""
    q_rel = qt.relative(q_world_thigh_sensor, q_world_shank_sensor)
    return qt.multiply(qt.multiply(qt.conjugate(q_thigh_sensor_segment), q_rel), q_shank_sensor_segment)


def analyze(recording: Recording, side: str = "right", *, settings: EstimatorSettings | None = None,
            progress: ProgressCallback | None = None, alignment: PhotoAlignment | None = None) -> KneeKinematics:
    """Knee angles with uncertainty from a thigh/shank recording.

    recording : :class:`Recording` in SI units; side : "right" or "left" (only the signs of varus and
    internal rotation depend on it).  ``progress(stage, fraction)`` is called as stages complete.
    alignment : optional photo tilts of the same leg, taken during the quiet standing at the start; the
        segment long axes then come from them (docs/method.md §2a) and the standing pose keeps its real
        angles.  Without it (default) all angles are 0 in that standing.
    Raises :class:`estimator.recording.RecordingError` for implausible input, ValueError for a side or an
    alignment of the other leg.
    """
    if side not in ("right", "left"):
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    if alignment is not None and alignment.side != side:
        raise ValueError(f"the photo alignment is of the {alignment.side} leg, the analysis of the {side} leg")
    s = settings or EstimatorSettings()
    report = progress or (lambda stage, fraction: None)
    check_plausible(recording)
    warnings: list[str] = list(recording.warnings)
    rate = recording.rate_hz
    dt = 1.0 / rate
    n = recording.n_samples

    # 1. conditioning
    cutoff = s.cutoff_fraction * rate
    # a sensor rattling on a loose strap (most of its rotation above what a segment does) would be taken
    # for the knee's motion: its axis becomes the "flexion axis".  Then every signal is band-limited to
    # what a knee does, and the user is told.
    vibrating = []
    for segment, gyr in (("thigh", recording.thigh_gyr), ("shank", recording.shank_gyr)):
        share, rms, peak_hz = vibration(gyr, rate, s.vibration_above_hz)
        if share > s.vibration_share and rms > s.vibration_rms:
            vibrating.append(f"the {segment} sensor ({100 * share:.0f} % of its rotation above "
                             f"{s.vibration_above_hz:g} Hz, strongest at {peak_hz:.1f} Hz)")
    if vibrating:
        cutoff = min(cutoff, s.vibration_cutoff_hz)
        verb = "vibrates on its segment" if len(vibrating) == 1 else "vibrate on their segments"
        warnings.append(f"{' and '.join(vibrating)} {verb}: strap it tighter.  All signals were low-passed at "
                        f"{cutoff:g} Hz, so knee motion faster than that is smoothed out")
    acc_a = lowpass(recording.thigh_acc, rate, cutoff)
    acc_b = lowpass(recording.shank_acc, rate, cutoff)
    gyr_a = lowpass(recording.thigh_gyr, rate, cutoff)
    gyr_b = lowpass(recording.shank_gyr, rate, cutoff)
    dgyr_a = angular_acceleration(gyr_a, rate)
    dgyr_b = angular_acceleration(gyr_b, rate)
    warnings += _saturation_warnings(recording)

    standing = find_standing_window(acc_a, gyr_a, acc_b, gyr_b, rate)
    st = slice(standing.start, standing.stop)
    if not standing.found_standing:
        warnings.append(
            "no quiet standing found at the start of the recording: the quietest 1 s "
            f"(at {recording.time_s[standing.start] - recording.time_s[0]:.1f} s) was used as the neutral pose, "
            "so angles are relative to that posture")
    report("conditioning", 0.1)

    # 2. joint axis and centre
    joint = identify_joint(acc_a, gyr_a, dgyr_a, acc_b, gyr_b, dgyr_b)
    err_keep, err_flip = relative_sign_errors(joint, acc_a, gyr_a, dgyr_a, acc_b, gyr_b, dgyr_b, st, rate)
    if err_flip < err_keep:
        joint = joint.with_shank_flipped()
    sign_ambiguous = min(err_keep, err_flip) > s.sign_ambiguity_ratio * max(err_keep, err_flip)
    report("joint axis", 0.25)

    # 3. smoother inputs
    noise_a, noise_b, b0_a, b0_b, sigma_b0 = _process_noise(recording, gyr_a, gyr_b, standing, rate, s)
    grav_a, grav_b = _unit(acc_a), _unit(acc_b)
    head = slice(0, max(2, min(n, int(0.2 * rate))))
    p0 = np.diag(np.concatenate([
        np.full(2, s.initial_tilt**2), [s.initial_heading**2],
        np.full(2, s.initial_tilt**2), [s.initial_heading**2],
        np.full(6, sigma_b0**2)]))

    def run_smoother(node_rate_hz: float, joint_model: JointModel, sigma_axis, full_rate: bool = True):
        """One smoother pass on nodes every ``step`` samples with that joint's axes and centres; returns
        (result, nodes, misfit), the result at every sample if ``full_rate`` else at the nodes."""
        axis_a, axis_b = joint_model.axis_thigh, joint_model.axis_shank
        # floor, not round: node rate never below the setting (100 Hz / 40 Hz → step 2, not 3)
        step = max(1, int(np.floor(rate / node_rate_hz + 1e-6)))
        nodes, inc_a = preintegrate(gyr_a, dt, step)
        a_ja = joint_center_acceleration(acc_a[nodes], gyr_a[nodes], dgyr_a[nodes], joint_model.center_thigh)
        a_jb = joint_center_acceleration(acc_b[nodes], gyr_b[nodes], dgyr_b[nodes], joint_model.center_shank)
        _, inc_b = preintegrate(gyr_b, dt, step)
        node_rate = rate / step
        # the initial relative heading comes from the axes (straight knee: both axes one line in the world)
        q0_a, q0_b = _initial_orientations(_unit(grav_a[head].mean(axis=0)), _unit(grav_b[head].mean(axis=0)),
                                           axis_a, axis_b)
        inputs = SmootherInputs(
            dt=step * dt, increment_thigh=inc_a, increment_shank=inc_b, grav_thigh=grav_a[nodes],
            grav_shank=grav_b[nodes], jca_thigh=_unit(a_ja), jca_shank=_unit(a_jb), axis_thigh=axis_a,
            axis_shank=axis_b,
            sigma_grav_thigh=_gravity_sigma(acc_a[nodes], gyr_a[nodes], node_rate, s),
            sigma_grav_shank=_gravity_sigma(acc_b[nodes], gyr_b[nodes], node_rate, s),
            sigma_jca=_jca_sigma(a_ja, a_jb, gyr_a[nodes], dgyr_a[nodes], gyr_b[nodes],
                                 dgyr_b[nodes], node_rate, s),
            sigma_axis=np.broadcast_to(sigma_axis, (n,))[nodes].copy(),
            angle_noise_thigh=_interval_rms(noise_a, nodes), angle_noise_shank=_interval_rms(noise_b, nodes),
            bias_walk=s.bias_walk, q0_thigh=q0_a, q0_shank=q0_b, b0_thigh=b0_a, b0_shank=b0_b, p0=p0)
        result = smooth(inputs)
        # fit of the joint-centre constraint in units of its own noise, at the nodes (decides the sign)
        va = qt.rotate(result.q_world_thigh, inputs.jca_thigh)
        vb = qt.rotate(result.q_world_shank, inputs.jca_shank)
        used = np.isfinite(inputs.sigma_jca)
        misfit = float(np.mean(np.sum((va - vb)[used] ** 2, axis=1) / inputs.sigma_jca[used] ** 2)) if used.any() else 0.0
        return (to_full_rate(result, nodes, gyr_a, gyr_b, dt, n) if full_rate else result), nodes, misfit

    # 4. pass 1 (no axis constraint), refined axes, sign of the axis, segment frames
    def solve(start_joint: JointModel):
        """Pass 1 on its nodes (no axis constraint) → refined axes, axis sign, segment frames → pass 2."""
        result1, nodes1, _ = run_smoother(s.node_rate_pass1_hz, start_joint, np.inf, full_rate=False)
        refined = refine_axes(start_joint, result1, gyr_a[nodes1], gyr_b[nodes1], s)
        if s.refine_centers:
            refined = refine_centers(refined, result1, acc_a[nodes1], gyr_a[nodes1], dgyr_a[nodes1],
                                     acc_b[nodes1], gyr_b[nodes1], dgyr_b[nodes1], s)
        final_joint, seg_a, seg_b, flexion1, vertical = _resolve_sign_and_frames(result1, refined, grav_a, grav_b,
                                                                                 st, side)
        report("smoother pass 1", 0.55)
        sigma_axis = s.axis_base + s.axis_slope * np.abs(np.interp(np.arange(n), nodes1, flexion1))
        result2, _, misfit2 = run_smoother(s.node_rate_hz, final_joint, sigma_axis)
        report("smoother pass 2", 0.9)
        return result2, final_joint, seg_a, seg_b, vertical, misfit2

    start_joint = joint
    pass2, joint, seg_a, seg_b, vertical_axis, misfit = solve(start_joint)
    if sign_ambiguous:
        # Quasi-static motion (a slow squat) fits gravity and gyros equally well with either relative sign
        # (the wrong one turns "shank tilts forward" into "shank tilts back"); usually pass 1 repairs a wrong
        # start, but not always.  Solve from the other start too and keep the better joint-centre fit.
        alternative = solve(start_joint.with_shank_flipped())
        if alternative[-1] < misfit:
            pass2, joint, seg_a, seg_b, vertical_axis, misfit = alternative
    if vertical_axis:
        warnings.append("the knee axis was vertical in the neutral pose (not a standing knee): only the "
                        "flexion angle is meaningful, and without gravity along it, it drifts like a gyro "
                        "integral; varus/valgus and rotation are not reported reliably")
    calibration = "standing"
    if alignment is not None:
        if vertical_axis:
            warnings.append("the photo alignment was not used: the knee axis was vertical in the neutral pose, "
                            "so the photos' tilts cannot be placed; angles are relative to that pose")
        else:
            # Only the segment frames change: pass 2 above (its axis-constraint schedule included) ran on the
            # default frames, so the smoothed sensor orientations are identical with and without photos.
            up_a, up_b = _unit(grav_a[st].mean(axis=0)), _unit(grav_b[st].mean(axis=0))
            seg_a, seg_b = segment_frames(joint.axis_thigh, up_a, joint.axis_shank, up_b, alignment)
            calibration = "photo"
            if not standing.found_standing:
                warnings.append("photo alignment: no quiet standing was found, so the sensors' gravity comes from "
                                "the quietest 1 s; the photos must show that posture for the angles to be right")

    # 6. angles and their uncertainty
    q_ts = relative_segment_rotation(pass2.q_world_thigh, pass2.q_world_shank, seg_a, seg_b)
    flex, var, rot = knee_angles(q_ts, side)
    # the axis term grows with the flexion away from the standing pose that defined the frames
    uncertainty_settings = s
    if vertical_axis or not standing.found_standing or vibrating:
        # outside what the model was calibrated on (standing knees with a horizontal axis, sensors that do
        # not vibrate): keep the
        # filter's own, conservative sd unscaled.  On the encoder rig (bench/real.py, no standing, one trial
        # with a vertical axis) the scaled band covered only 17–82 % of the samples on two of four trials.
        uncertainty_settings = replace(s, uncertainty_smoother=(1.0, 1.0, 1.0))
        warnings.append("the uncertainty band is the filter's own, wider one: its calibration assumes a "
                        "recording that starts with quiet standing on a knee with a horizontal axis, "
                        "with sensors that do not vibrate")
    if misfit > s.misfit_max:
        warnings.append(f"the joint-centre accelerations of the two sensors disagree more than in any recording "
                        f"the uncertainty band was calibrated on (misfit {misfit:.1f}, calibrated up to "
                        f"{s.misfit_max:g}): the band may be too narrow")
    sd = angle_uncertainty(_angle_sd(q_ts, pass2, seg_b, side), flex - np.mean(flex[st]), misfit,
                           uncertainty_settings)
    if calibration == "photo":
        # the photo measurement is one constant error for the whole recording; flexion ≈ thigh − shank
        # sagittal tilt, varus ≈ shank − thigh frontal tilt (estimator.alignment), so their variances add
        sd = np.sqrt(sd**2 + np.array([alignment.thigh.sagittal_sd**2 + alignment.shank.sagittal_sd**2,
                                       alignment.thigh.frontal_sd**2 + alignment.shank.frontal_sd**2, 0.0]))
    flex_range = float(np.ptp(flex) / DEG)
    misfit_of_hinge = hinge_misfit(joint.gyro_residual_rms, joint.excitation_thigh, joint.excitation_shank)
    if misfit_of_hinge > s.hinge_misfit_warning:
        # simulated knees, soft tissue and consumer sensors included, stay below ~0.08
        warnings.append(f"the two sensors do not move like the two sides of a knee (hinge misfit "
                        f"{misfit_of_hinge:.2f} of the segment motion): check that one is on the thigh and one on "
                        "the shank of the same leg and that neither slipped; the angles are not reliable")
    if flex_range < 20.0:
        warnings.append(f"the knee bent only {flex_range:.0f}° in this recording: the joint axis is poorly "
                        "excited, varus/valgus and rotation are less reliable")
    quality = QualitySummary(
        estimator_version=__version__, side=side, rate_hz=float(rate), duration_s=recording.duration_s,
        joint_axis_thigh=tuple(map(float, joint.axis_thigh)), joint_axis_shank=tuple(map(float, joint.axis_shank)),
        joint_center_thigh_m=tuple(map(float, joint.center_thigh)),
        joint_center_shank_m=tuple(map(float, joint.center_shank)),
        axis_gyro_residual_rad_s=joint.gyro_residual_rms, center_acc_residual_m_s2=joint.acc_residual_rms,
        excitation_thigh_rad_s=joint.excitation_thigh, excitation_shank_rad_s=joint.excitation_shank,
        standing_window_s=(float(recording.time_s[standing.start]), float(recording.time_s[standing.stop - 1])),
        standing_found=bool(standing.found_standing), flexion_range_deg=flex_range, warnings=tuple(warnings),
        calibration=calibration, joint_center_misfit=float(misfit),
        standing_angles_deg=tuple(float(np.mean(a[st]) / DEG) for a in (flex, var, rot)))
    report("angles", 1.0)
    return KneeKinematics(
        time_s=recording.time_s.copy(), flexion_deg=flex / DEG, flexion_sd_deg=sd[:, 0] / DEG,
        varus_deg=var / DEG, varus_sd_deg=sd[:, 1] / DEG, internal_rotation_deg=rot / DEG,
        internal_rotation_sd_deg=sd[:, 2] / DEG, q_world_thigh_sensor=pass2.q_world_thigh,
        q_world_shank_sensor=pass2.q_world_shank, q_thigh_sensor_segment=seg_a, q_shank_sensor_segment=seg_b,
        side=side, quality=quality)


def refine_axes(joint: JointModel, result: SmootherResult, gyr_a: np.ndarray, gyr_b: np.ndarray,
                settings: EstimatorSettings | None = None) -> JointModel:
    """Re-estimate the flexion axis as the robust principal direction of the relative angular velocity.

    Seel's norm-matching cost (used for the first estimate) is biased by secondary knee rotations when a
    segment turns about an axis parallel to the knee axis (the thigh in gait and lunges): the secondary
    rates have no counterpart in the other frame and the optimum tilts the axis to create one.  Once the
    smoother has the relative orientation, the relative angular velocity ω_rel = ω_A − R_AB ω_B is
    available directly, and the flexion axis is its dominant direction.

    The plain principal direction (Σ ω ωᵀ) weights a sample by |ω|², so the fastest swings decide, and
    every sample pulls, also where varus/rotation rates dominate (flexion turning points, standing
    noise).  Secondary motion that happens to correlate with the flexion rate over one recording then
    tilts the axis (0.2–0.5° on simulated lunges and gait).  Instead the sample weight is
    |ω|·cos^p θ (θ = angle between ω_rel and the current axis; iteratively reweighted from the plain
    direction): angular speed, as the paper weights its cost, and samples that are not flexion fade
    out.  On 120 held-out simulated recordings (10 scenarios) this lowered the mean varus/rotation
    RMSE on every scenario but one (soft tissue varus +0.02°); gait rotation 0.19 → 0.16°.
    ``gyr_a``/``gyr_b`` (n, 3) rad/s at the smoother's nodes.  Returned axes keep the sign of the input.
    """
    s = settings or EstimatorSettings()
    r_a = qt.to_matrix(result.q_world_thigh)
    r_b = qt.to_matrix(result.q_world_shank)
    w_a = np.einsum("nij,nj->ni", r_a, gyr_a - result.bias_thigh)  # world frame
    w_b = np.einsum("nij,nj->ni", r_b, gyr_b - result.bias_shank)
    rel_world = w_b - w_a
    rel_a = np.einsum("nji,nj->ni", r_a, rel_world)  # thigh sensor frame
    rel_b = np.einsum("nji,nj->ni", r_b, rel_world)  # shank sensor frame
    axes = []
    for rel, old in ((rel_a, joint.axis_thigh), (rel_b, joint.axis_shank)):
        axes.append(robust_principal_direction(rel, s.axis_refine_cos_power, s.axis_refine_iterations, old))
    # the relative sign comes from the smoothed relative orientation (the two axes are one physical line in
    # the world), not from the first estimate, whose relative sign is ambiguous for planar motion
    alignment = np.mean(np.einsum("nij,j,nik,k->n", r_a, axes[0], r_b, axes[1]))
    if alignment < 0:
        axes[1] = -axes[1]
    return replace(joint, axis_thigh=axes[0], axis_shank=axes[1])


def refine_centers(joint: JointModel, result: SmootherResult, acc_a: np.ndarray, gyr_a: np.ndarray,
                   dgyr_a: np.ndarray, acc_b: np.ndarray, gyr_b: np.ndarray, dgyr_b: np.ndarray,
                   settings: EstimatorSettings | None = None) -> JointModel:
    """Re-estimate both joint centres from the joint-centre acceleration equality in the world frame.

    The first identification (Seel's cost) can only use the *magnitudes* of the two joint-centre
    accelerations, ``‖a_jA‖ = ‖a_jB‖``: one equation per sample, blind along the axis, so it fixes the
    centre there by a gauge (the point between the sensors, while the knee centre is a few cm medial of
    laterally strapped sensors).  With pass 1's orientations the full vector equality
    ``R_A (a_A + K_A p_A) = R_B (a_B + K_B p_B)`` (K from :func:`lever_matrices`) holds, three equations
    per sample and linear in (p_A, p_B).  Secondary knee rotations make the position along the axis
    observable too, and it matters: a centre 2–4 cm off along the axis put a 0.1–0.25° flexion offset
    into every simulated walk.  Solved as linear least squares with a Gaussian prior around the first
    identification (sd ``center_prior_sd`` per coordinate against residuals of ``center_residual_sd``,
    pass-1 orientation error × g plus accelerometer errors); the prior decides where the data cannot,
    e.g. a still thigh's centre.  Inputs at the smoother's nodes: specific force (n, 3) m/s², angular
    rate (n, 3) rad/s, angular acceleration (n, 3) rad/s².
    """
    s = settings or EstimatorSettings()
    r_a = qt.to_matrix(result.q_world_thigh)
    r_b = qt.to_matrix(result.q_world_shank)
    k_a = np.einsum("nij,njk->nik", r_a, lever_matrices(gyr_a, dgyr_a))
    k_b = np.einsum("nij,njk->nik", r_b, lever_matrices(gyr_b, dgyr_b))
    design = np.concatenate([k_a, -k_b], axis=2).reshape(-1, 6)
    observed = (np.einsum("nij,nj->ni", r_b, acc_b) - np.einsum("nij,nj->ni", r_a, acc_a)).reshape(-1)
    prior = np.concatenate([joint.center_thigh, joint.center_shank])
    w = s.center_residual_sd / s.center_prior_sd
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


def _interval_rms(noise: np.ndarray, nodes: np.ndarray) -> np.ndarray:
    """RMS of a per-sample noise density over each node interval (the interval ending at the node)."""
    c = np.concatenate([[0.0], np.cumsum(noise**2)])
    out = np.empty(nodes.size)
    out[0] = noise[0]
    lo, hi = nodes[:-1] + 1, nodes[1:] + 1
    out[1:] = np.sqrt((c[hi] - c[lo]) / (hi - lo))
    return out


def _process_noise(recording, gyr_a, gyr_b, standing, rate, s: EstimatorSettings):
    """Per-sample angular random-walk density (rad/√s) and the initial biases from the standing window."""
    st = slice(standing.start, standing.stop)
    if standing.found_standing:
        b0_a, b0_b = gyr_a[st].mean(axis=0), gyr_b[st].mean(axis=0)
        # white-noise density from the raw gyro scatter in standing (std ≈ density·√rate)
        dens = [max(s.gyro_noise_min, float(np.mean(np.std(g[st], axis=0))) / np.sqrt(rate))
                for g in (recording.thigh_gyr, recording.shank_gyr)]
        sigma_b0 = s.bias_standing
    else:
        b0_a = b0_b = np.zeros(3)
        dens = [s.gyro_noise_default, s.gyro_noise_default]
        sigma_b0 = s.bias_prior
    # scale-factor error: an angle error proportional to the rotation, spread over scale_error_time_s
    noise = [np.sqrt(d**2 + (s.gyro_scale_error * np.linalg.norm(g, axis=1)) ** 2 * s.scale_error_time_s)
             for d, g in zip(dens, (gyr_a, gyr_b))]
    return noise[0], noise[1], b0_a, b0_b, sigma_b0


def _resolve_sign_and_frames(result: SmootherResult, joint: JointModel, grav_a, grav_b, st, side):
    """Choose the axis sign that makes flexion positive; build the standing-pose segment frames."""
    up_a = _unit(grav_a[st].mean(axis=0))
    up_b = _unit(grav_b[st].mean(axis=0))
    best = None
    for candidate in (joint, joint.flipped()):
        seg_a, fallback_a = segment_frame_with_fallback(candidate.axis_thigh, up_a)
        seg_b, fallback_b = segment_frame_with_fallback(candidate.axis_shank, up_b)
        q_ts = relative_segment_rotation(result.q_world_thigh, result.q_world_shank, seg_a, seg_b)
        flex = knee_angles(q_ts, side)[0]
        score = np.percentile(flex, 95) + np.percentile(flex, 5)  # > 0 when bending dominates
        if best is None or score > best[0]:
            best = (score, candidate, seg_a, seg_b, flex, fallback_a or fallback_b)
    return best[1], best[2], best[3], best[4], best[5]


def _angle_sd(q_ts, result: SmootherResult, seg_b, side) -> np.ndarray:
    """Delta method: sd (N, 3) rad of (flexion, varus, internal rotation).

    The relative error δθ_B − δθ_A (world) becomes the right perturbation of q_thigh_shank in shank-segment
    coordinates through M = R_segBᵀ R_world_shankᵀ; the angle covariance is J M Σ Mᵀ Jᵀ.
    """
    r_b = qt.to_matrix(result.q_world_shank)  # (N, 3, 3)
    r_seg = qt.to_matrix(seg_b)
    m = np.einsum("ji,njk->nik", r_seg, np.transpose(r_b, (0, 2, 1)))  # R_segᵀ R_bᵀ
    jac = knee_angles_jacobian(q_ts, side)
    t = jac @ m
    cov = t @ result.cov_relative @ np.transpose(t, (0, 2, 1))
    return np.sqrt(np.maximum(np.diagonal(cov, axis1=1, axis2=2), 0.0))


def angle_uncertainty(smoothed_sd: np.ndarray, flexion_from_standing: np.ndarray, misfit: float,
                      settings: EstimatorSettings) -> np.ndarray:
    """sd (N, 3) rad of (flexion, varus, internal rotation) from the smoother's own sd (N, 3) rad, the
    estimated flexion relative to the standing pose (N,) rad and pass 2's joint-centre misfit
    (docs/method.md §3.8).

    Why not the smoothed sd alone: the smoother's noise model is deliberately conservative (pseudo-
    measurement noise inflated for time correlation, scale error as process noise), so it gives the band's
    shape over time but several times its width (the fit scales it by 0.11–0.28 before the misfit
    factor); and the largest error it cannot see is the axis calibration: a flexion axis misplaced by a
    small angle ε in either segment shows up, after a flexion f, as a relative rotation error of
    magnitude ε·2·sin(f/2) (the chord), zero in the standing pose that defines the frames.  The
    joint-centre misfit measures this recording's unmodelled errors (accelerometer scale/bias, soft
    tissue) and widens both terms; the factor is ≥ 1.
    """
    s = settings
    misfit = min(max(misfit, 0.0), s.misfit_max)
    factor = (1.0 + misfit / s.misfit_reference) ** np.asarray(s.misfit_exponent)
    chord = 2.0 * np.abs(np.sin(0.5 * np.asarray(flexion_from_standing)))[:, None]
    return factor * np.hypot(np.asarray(s.uncertainty_smoother) * smoothed_sd,
                             np.asarray(s.uncertainty_axis) * chord)


def _saturation_warnings(recording: Recording) -> list[str]:
    out = []
    for seg in ("thigh", "shank"):
        for kind, arr, unit in (("gyroscope", getattr(recording, f"{seg}_gyr"), "rad/s"),
                                ("accelerometer", getattr(recording, f"{seg}_acc"), "m/s²")):
            peak = np.max(np.abs(arr))
            if peak == 0:
                continue
            at_peak = np.abs(arr) >= peak * 0.9999
            # a clipped sensor sits at the same extreme value for several consecutive samples
            runs = np.sum(at_peak[1:] & at_peak[:-1])
            if runs >= 3:
                out.append(f"the {seg} {kind} appears saturated ({peak:.1f} {unit} reached repeatedly): "
                           "angles during the fastest movements may be wrong")
    return out
