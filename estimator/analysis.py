"""The one entry point: ``analyze(recording, side) -> KneeKinematics`` (docs/method.md §3).

The pipeline is a chain of stages, each a function with a small dataclass for its result:

1. :func:`condition` → :class:`Conditioned`: low-pass, angular acceleration, vibration check, the quiet
   standing, gyro noise and initial biases;
2. :func:`identify` → :class:`Identification`: knee axis and centre in both sensor frames and their
   relative sign (paper §2.3–2.4);
3. :func:`solve` → :class:`Solution`: smoother pass 1 (no axis constraint) → axis and centre refinement →
   axis sign (flexion positive) and standing-pose segment frames → smoother pass 2 (paper §2.5–2.6);
   :func:`best_solution` solves from both relative signs when the quick check cannot tell them apart;
4. :func:`calibrate` → :class:`Calibration`: the segment frames the angles are expressed in (standing
   pose, or the photo alignment);
5. angles (:mod:`estimator.angles`) and their uncertainty (:mod:`estimator.uncertainty`);
6. :func:`quality_summary`: what was found and the warnings (:mod:`estimator.warning_codes`).

With a photo alignment (:mod:`estimator.alignment`) only stage 4 changes: the segment frames take their long
axes from the photo tilts instead of gravity, so the smoothed sensor orientations — and with them the
motion — are exactly those of the default calibration, re-expressed in the patient's real standing frames.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from estimator import __version__
from estimator import quaternion as qt
from estimator.alignment import PhotoAlignment, segment_frames
from estimator.angles import knee_angles
from estimator.calibration import segment_frame_with_fallback
from estimator.conditioning import (
    QuietWindow,
    angular_acceleration,
    find_standing_window,
    lowpass,
    moving_average,
    vibration,
)
from estimator.joint_axis import JointModel, identify_joint, joint_center_acceleration, relative_sign_errors
from estimator.placement import sensor_order
from estimator.recording import GRAVITY, Recording, check_plausible
from estimator.refinement import refine_axes, refine_centers, relative_angular_velocity
from estimator.smoother import E_UP, SmootherInputs, SmootherResult, preintegrate, smooth, to_full_rate
from estimator.uncertainty import BandInputs, BandModel, angle_uncertainty, smoothed_angle_sd
from estimator.warning_codes import AnalysisWarning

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
    # relative axis sign: the quick acceleration check is ambiguous when its two misfits are this close;
    # then both signs are solved and the better joint-centre fit is kept
    sign_ambiguity_ratio: float = 0.6
    hinge_misfit_warning: float = 0.3  # gyro hinge residual / segment motion above which the user is warned
    # smoother node rates: pass 1 only needs the relative orientation for the axis refinement
    node_rate_pass1_hz: float = 20.0
    node_rate_hz: float = 40.0
    # pass 2's joint-axis constraint (iii), docs/method.md §3.6: "hinge_fit" (default) weights it by how far
    # pass 1 (run without it) found the knee from a hinge (hinge_fit_axis_sigma), so real varus and rotation
    # are not pulled towards zero while a clean hinge still gets a firm constraint; "none" drops it (the
    # joint-centre constraint (ii) alone makes the relative heading observable whenever the knee accelerates,
    # but a still thigh or a slow bench motion leaves heading drift); "flexion" is the paper's schedule
    # σ = axis_base + axis_slope·|flexion|, which squashed secondary motion on the independent family.
    # Pass 1 never uses (iii) here: it only serves the identification.
    axis_weighting: str = "hinge_fit"
    axis_floor: float = 2.0 * DEG
    axis_slow_s: float = 4.0
    axis_decorrelation_s: float = 2.0
    axis_base: float = 0.3 * DEG
    axis_slope: float = 0.15
    # segment frames: "standing" = each from its own axis and gravity; "standing_relative" = one knee axis in
    # the thigh frame, the shank's frame through the standing relative orientation (standing angles 0 exactly)
    frames: str = "standing_relative"
    # prior sd of the knee axis's tilt out of the horizontal in quiet standing (inf: none).  3°: the flexion
    # (transepicondylar) axis of a standing knee is within a few degrees of horizontal (joint line ~3° to the
    # floor, Moreland et al. 1987, JBJS 69-A:745), while in-phase varus/rotation can tilt a functional axis more
    axis_horizontal_prior_sd: float = 3.0 * DEG
    # axis refinement after pass 1 (refine_axes): a sample's weight in the principal direction is
    # |ω_rel| · cos^power(angle between ω_rel and the axis), iterated from the unweighted direction
    axis_refine_cos_power: float = 16.0  # half weight at 17° off the axis
    axis_refine_iterations: int = 8
    # joint-centre refinement after pass 1 (refine_centers): prior sd around the first identification,
    # against the world-frame residual sd of the joint-centre acceleration equality
    refine_centers: bool = True
    center_prior_sd: float = 0.1  # m
    center_residual_sd: float = 0.3  # m/s²
    # Uncertainty model, per angle (flexion, varus, internal rotation), docs/method.md §3.8,
    # estimator.uncertainty.angle_uncertainty: sd = u · hypot(smoother·sd_smoothed, ε·chord),
    # ε = hypot(axis, ambiguity·α), u = (1 + misfit/misfit_reference)^misfit_exponent (·sqrt(misfit/misfit_max)
    # beyond misfit_max).  Fitted by maximum likelihood, then scaled to 95 % pooled ±2·sd coverage, on the
    # genulab-sim and ring validation families only (never on the independent family, which stays held out):
    # ``python bench/calibrate_uncertainty.py`` prints these values; bench/independent.py prints the
    # leave-one-family-out coverage.
    uncertainty_smoother: tuple[float, float, float] = (0.205, 0.310, 0.585)  # scale of the smoothed sd
    uncertainty_axis: tuple[float, float, float] = (0.000 * DEG, 0.000 * DEG, 0.000 * DEG)  # rad per unit chord
    uncertainty_ambiguity: tuple[float, float, float] = (0.012, 0.000, 0.000)  # per unit chord per rad of ambiguity
    # prior sd (rad per unit chord) of the knee's flexion axis against the functional axis the motion defines,
    # not fitted: a coupling exactly in phase with flexion (screw-home rotation, varus rising with flexion)
    # tilts the functional axis and leaves nothing in the data to fit it on.  2°: the functional flexion axis
    # and the transepicondylar axis differ by a few degrees (Churchill et al. 1998, Clin Orthop 356:111), and
    # the screw-home rotation of the last 20–30° of extension is ≈ 5–10° (a 3° tilt gives ≈ 3° of crosstalk
    # at 60° flexion, issue 13).  Crosstalk into flexion is second order (1 − cos), so 0 there.
    uncertainty_axis_definition: tuple[float, float, float] = (0.0, 2.0 * DEG, 2.0 * DEG)
    misfit_reference: float = 0.1  # pass-2 joint-centre misfit, in units of its assumed noise
    misfit_exponent: tuple[float, float, float] = (1.021, 0.000, 0.000)
    # the largest misfit of the fit's training recordings: beyond it the factor grows only as a square root
    misfit_max: float = 0.9
    # a recording outside the calibrated domain (no standing, vertical axis, vibration): at least this wider
    out_of_domain_factor: float = 2.0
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

    def band(self) -> BandModel:
        """The variance model's constants (:mod:`estimator.uncertainty`)."""
        return BandModel(smoother=self.uncertainty_smoother, axis=self.uncertainty_axis,
                         ambiguity=self.uncertainty_ambiguity, misfit_reference=self.misfit_reference,
                         misfit_exponent=self.misfit_exponent, misfit_max=self.misfit_max,
                         out_of_domain=self.out_of_domain_factor,
                         axis_definition=self.uncertainty_axis_definition)


@dataclass(frozen=True)
class QualitySummary:
    """What the analysis found and how much to trust it (JSON-friendly via :meth:`to_dict`).

    axes in sensor coordinates (unit), joint centres in m relative to each sensor; residuals of the
    identification; the standing window (s); warnings as (code, text) pairs (:mod:`estimator.warning_codes`).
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
    warnings: tuple[AnalysisWarning, ...] = field(default=())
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
    band_inputs: BandInputs | None = None  # what the band was computed from (estimator.uncertainty)


ProgressCallback = Callable[[str, float], None]


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


# --------------------------------------------------------------------------------------- 1. conditioning

@dataclass(frozen=True)
class SegmentSignals:
    """One segment's conditioned signals, N samples: ``acc`` (N, 3) m/s², ``gyr`` (N, 3) rad/s, ``dgyr``
    (N, 3) rad/s² (all low-passed), ``gravity`` (N, 3) unit specific-force direction, ``angle_noise`` (N,)
    rad/√s process-noise density (gyro white noise plus the scale-factor share, which grows with |ω|) and
    ``bias0`` (3,) rad/s the initial gyro bias."""

    acc: np.ndarray
    gyr: np.ndarray
    dgyr: np.ndarray
    gravity: np.ndarray
    angle_noise: np.ndarray
    bias0: np.ndarray


@dataclass(frozen=True)
class Conditioned:
    """Stage 1's result: both segments' signals, the sampling rate (Hz), the neutral pose (``standing``:
    the quiet standing, or the quietest window if ``standing.found_standing`` is False), whether a sensor
    vibrates on its strap, and the prior sd (rad/s) of the initial biases."""

    rate_hz: float
    thigh: SegmentSignals
    shank: SegmentSignals
    standing: QuietWindow
    vibrating: bool
    bias_sd: float

    @property
    def n(self) -> int:
        return int(self.thigh.acc.shape[0])

    @property
    def standing_slice(self) -> slice:
        return slice(self.standing.start, self.standing.stop)

    def standing_up(self) -> tuple[np.ndarray, np.ndarray]:
        """Unit "up" (3,) of the thigh and the shank sensor in the neutral pose (mean specific force)."""
        st = self.standing_slice
        return _unit(self.thigh.gravity[st].mean(axis=0)), _unit(self.shank.gravity[st].mean(axis=0))


def condition(recording: Recording, s: EstimatorSettings) -> tuple[Conditioned, list[AnalysisWarning]]:
    """Low-pass (paper §2.2), angular acceleration, the vibration and saturation checks, the neutral pose and
    the gyro noise and biases measured there.  Returns the stage's result and its warnings."""
    warnings: list[AnalysisWarning] = []
    rate = recording.rate_hz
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
        warnings.append(AnalysisWarning(
            "sensor_vibration", f"{' and '.join(vibrating)} {verb}: strap it tighter.  All signals were low-passed "
            f"at {cutoff:g} Hz, so knee motion faster than that is smoothed out"))
    filtered = {}
    for segment in ("thigh", "shank"):
        acc = lowpass(getattr(recording, f"{segment}_acc"), rate, cutoff)
        gyr = lowpass(getattr(recording, f"{segment}_gyr"), rate, cutoff)
        filtered[segment] = (acc, gyr, angular_acceleration(gyr, rate))
    warnings += saturation_warnings(recording)

    standing = find_standing_window(filtered["thigh"][0], filtered["thigh"][1], filtered["shank"][0],
                                    filtered["shank"][1], rate)
    st = slice(standing.start, standing.stop)
    if not standing.found_standing:
        warnings.append(AnalysisWarning(
            "no_standing", "no quiet standing found at the start of the recording: the quietest 1 s "
            f"(at {recording.time_s[standing.start] - recording.time_s[0]:.1f} s) was used as the neutral pose, "
            "so angles are relative to that posture"))

    segments = {}
    for segment, (acc, gyr, dgyr) in filtered.items():
        if standing.found_standing:
            bias0 = gyr[st].mean(axis=0)
            # white-noise density from the raw gyro scatter in standing (std ≈ density·√rate)
            raw = getattr(recording, f"{segment}_gyr")
            density = max(s.gyro_noise_min, float(np.mean(np.std(raw[st], axis=0))) / np.sqrt(rate))
        else:
            bias0, density = np.zeros(3), s.gyro_noise_default
        # scale-factor error: an angle error proportional to the rotation, spread over scale_error_time_s
        angle_noise = np.sqrt(density**2 + (s.gyro_scale_error * np.linalg.norm(gyr, axis=1)) ** 2
                              * s.scale_error_time_s)
        segments[segment] = SegmentSignals(acc=acc, gyr=gyr, dgyr=dgyr, gravity=_unit(acc), angle_noise=angle_noise,
                                           bias0=bias0)
    bias_sd = s.bias_standing if standing.found_standing else s.bias_prior
    return Conditioned(rate_hz=rate, thigh=segments["thigh"], shank=segments["shank"], standing=standing,
                       vibrating=bool(vibrating), bias_sd=bias_sd), warnings


def saturation_warnings(recording: Recording) -> list[AnalysisWarning]:
    """A warning per sensor signal that sits at its extreme value for several consecutive samples."""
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
                out.append(AnalysisWarning(
                    "saturation", f"the {seg} {kind} appears saturated ({peak:.1f} {unit} reached repeatedly): "
                    "angles during the fastest movements may be wrong"))
    return out


# ------------------------------------------------------------------------------------- 2. identification

@dataclass(frozen=True)
class Identification:
    """Stage 2's result: the knee hinge in both sensor frames (relative sign from the quick acceleration
    check) and whether that check could not tell the two relative signs apart."""

    joint: JointModel
    sign_ambiguous: bool


def identify(cond: Conditioned, s: EstimatorSettings) -> Identification:
    """Knee axis and centre (:func:`estimator.joint_axis.identify_joint`) and their relative sign by
    integrating from the standing pose (:func:`estimator.joint_axis.relative_sign_errors`)."""
    th, sh = cond.thigh, cond.shank
    joint = identify_joint(th.acc, th.gyr, th.dgyr, sh.acc, sh.gyr, sh.dgyr)
    err_keep, err_flip = relative_sign_errors(joint, th.acc, th.gyr, th.dgyr, sh.acc, sh.gyr, sh.dgyr,
                                              cond.standing_slice, cond.rate_hz)
    if err_flip < err_keep:
        joint = joint.with_shank_flipped()
    return Identification(joint=joint,
                          sign_ambiguous=min(err_keep, err_flip) > s.sign_ambiguity_ratio * max(err_keep, err_flip))


# ------------------------------------------------------------------------------------ 3. smoother passes

@dataclass(frozen=True)
class SmootherPass:
    """One smoother pass: its result (at every sample, or only at its nodes), the node indices (K,) and
    the joint-centre misfit — the mean squared residual of constraint (ii) in units of its own noise."""

    result: SmootherResult
    nodes: np.ndarray
    misfit: float


@dataclass(frozen=True)
class Solution:
    """Stage 3's result: pass 2 at every sample, the final joint (refined axes and centres, sign: flexion
    positive), the standing-pose segment frames (``q_sensor_segment`` (4,) each), whether the flexion axis is
    vertical in the neutral pose (then the long axes are a fallback and only flexion is meaningful), and
    pass 2's joint-centre misfit."""

    result: SmootherResult
    joint: JointModel
    q_thigh_sensor_segment: np.ndarray
    q_shank_sensor_segment: np.ndarray
    vertical_axis: bool
    misfit: float


def _gravity_sigma(acc: np.ndarray, gyr: np.ndarray, rate_hz: float, s: EstimatorSettings) -> np.ndarray:
    dev = np.abs(np.linalg.norm(acc, axis=1) - GRAVITY) / GRAVITY
    sigma = s.gravity_base + s.gravity_k_dev * dev + s.gravity_k_rate * np.linalg.norm(gyr, axis=1)
    # gate on the physical σ, then inflate for the time correlation of the non-gravity acceleration, as
    # for (ii): otherwise the gate lets through samples up to tens of degrees off vertical at full weight
    inflate = np.sqrt(max(1.0, rate_hz * s.jca_decorrelation_s))
    return np.where(sigma > s.gravity_max, np.inf, inflate * sigma)


def _jca_sigma(a_j_thigh, a_j_shank, thigh: SegmentSignals, shank: SegmentSignals, nodes, rate_hz,
               s: EstimatorSettings) -> np.ndarray:
    norm = 0.5 * (np.linalg.norm(a_j_thigh, axis=1) + np.linalg.norm(a_j_shank, axis=1))
    lever = [s.jca_center_error * (np.sum(seg.gyr[nodes] ** 2, axis=1) + np.linalg.norm(seg.dgyr[nodes], axis=1))
             for seg in (thigh, shank)]
    sigma_a = np.sqrt(s.jca_white**2 + lever[0] ** 2 + lever[1] ** 2 + (s.jca_scale * norm) ** 2)
    inflate = np.sqrt(max(1.0, rate_hz * s.jca_decorrelation_s))
    sigma = inflate * sigma_a / np.maximum(norm, 1e-6)
    return np.where(norm < s.jca_min_norm, np.inf, sigma)


def _initial_orientations(up_thigh, up_shank, axis_thigh, axis_shank):
    """Tilt from gravity; the shank heading chosen so that both axes coincide in the world (straight knee)."""
    q_thigh = qt.from_two_vectors(up_thigh, E_UP)
    q_shank = qt.from_two_vectors(up_shank, E_UP)
    w_thigh = qt.rotate(q_thigh, axis_thigh)
    w_shank = qt.rotate(q_shank, axis_shank)
    w_thigh[2] = 0.0
    w_shank[2] = 0.0
    if np.linalg.norm(w_thigh) > 1e-3 and np.linalg.norm(w_shank) > 1e-3:
        psi = np.arctan2(np.cross(w_shank, w_thigh)[2], np.dot(w_shank, w_thigh))
        q_shank = qt.multiply(qt.from_rotvec(psi * E_UP), q_shank)
    return q_thigh, q_shank


def _interval_rms(noise: np.ndarray, nodes: np.ndarray) -> np.ndarray:
    """RMS of a per-sample noise density over each node interval (the interval ending at the node)."""
    c = np.concatenate([[0.0], np.cumsum(noise**2)])
    out = np.empty(nodes.size)
    out[0] = noise[0]
    lo, hi = nodes[:-1] + 1, nodes[1:] + 1
    out[1:] = np.sqrt((c[hi] - c[lo]) / (hi - lo))
    return out


def smoother_pass(cond: Conditioned, joint: JointModel, sigma_axis: float | np.ndarray, node_rate_hz: float,
                  s: EstimatorSettings, *, full_rate: bool = True) -> SmootherPass:
    """One smoother pass on nodes at ≥ ``node_rate_hz`` with that joint's axes and centres and the axis
    constraint's σ (rad; a scalar, or (N,) per sample; ``inf`` = off).  The result is at every sample if
    ``full_rate``, else at the nodes."""
    th, sh = cond.thigh, cond.shank
    rate, n = cond.rate_hz, cond.n
    dt = 1.0 / rate
    # floor, not round: node rate never below the setting (100 Hz / 40 Hz → step 2, not 3)
    step = max(1, int(np.floor(rate / node_rate_hz + 1e-6)))
    nodes, inc_thigh = preintegrate(th.gyr, dt, step)
    _, inc_shank = preintegrate(sh.gyr, dt, step)
    a_j_thigh = joint_center_acceleration(th.acc[nodes], th.gyr[nodes], th.dgyr[nodes], joint.center_thigh)
    a_j_shank = joint_center_acceleration(sh.acc[nodes], sh.gyr[nodes], sh.dgyr[nodes], joint.center_shank)
    node_rate = rate / step
    # the initial relative heading comes from the axes (straight knee: both axes one line in the world)
    head = slice(0, max(2, min(n, int(0.2 * rate))))
    q0_thigh, q0_shank = _initial_orientations(_unit(th.gravity[head].mean(axis=0)),
                                               _unit(sh.gravity[head].mean(axis=0)), joint.axis_thigh,
                                               joint.axis_shank)
    p0 = np.diag(np.concatenate([
        np.full(2, s.initial_tilt**2), [s.initial_heading**2],
        np.full(2, s.initial_tilt**2), [s.initial_heading**2],
        np.full(6, cond.bias_sd**2)]))
    inputs = SmootherInputs(
        dt=step * dt, increment_thigh=inc_thigh, increment_shank=inc_shank, grav_thigh=th.gravity[nodes],
        grav_shank=sh.gravity[nodes], jca_thigh=_unit(a_j_thigh), jca_shank=_unit(a_j_shank),
        axis_thigh=joint.axis_thigh, axis_shank=joint.axis_shank,
        sigma_grav_thigh=_gravity_sigma(th.acc[nodes], th.gyr[nodes], node_rate, s),
        sigma_grav_shank=_gravity_sigma(sh.acc[nodes], sh.gyr[nodes], node_rate, s),
        sigma_jca=_jca_sigma(a_j_thigh, a_j_shank, th, sh, nodes, node_rate, s),
        sigma_axis=np.broadcast_to(sigma_axis, (n,))[nodes].copy(),
        angle_noise_thigh=_interval_rms(th.angle_noise, nodes), angle_noise_shank=_interval_rms(sh.angle_noise, nodes),
        bias_walk=s.bias_walk, q0_thigh=q0_thigh, q0_shank=q0_shank, b0_thigh=th.bias0, b0_shank=sh.bias0, p0=p0)
    result = smooth(inputs)
    # fit of the joint-centre constraint in units of its own noise, at the nodes (decides the sign)
    v_thigh = qt.rotate(result.q_world_thigh, inputs.jca_thigh)
    v_shank = qt.rotate(result.q_world_shank, inputs.jca_shank)
    used = np.isfinite(inputs.sigma_jca)
    misfit = (float(np.mean(np.sum((v_thigh - v_shank)[used] ** 2, axis=1) / inputs.sigma_jca[used] ** 2))
              if used.any() else 0.0)
    if full_rate:
        result = to_full_rate(result, nodes, th.gyr, sh.gyr, dt, n)
    return SmootherPass(result=result, nodes=nodes, misfit=misfit)


def resolve_sign_and_frames(result: SmootherResult, joint: JointModel, cond: Conditioned, side: str):
    """Choose the axis sign that makes flexion positive; build the standing-pose segment frames.

    Returns (joint with that sign, q_thigh_sensor_segment, q_shank_sensor_segment, flexion (K,) rad at the
    result's samples, whether a segment frame needed the vertical-axis fallback)."""
    up_thigh, up_shank = cond.standing_up()
    best = None
    for candidate in (joint, joint.flipped()):
        seg_thigh, fallback_thigh = segment_frame_with_fallback(candidate.axis_thigh, up_thigh)
        seg_shank, fallback_shank = segment_frame_with_fallback(candidate.axis_shank, up_shank)
        q_ts = relative_segment_rotation(result.q_world_thigh, result.q_world_shank, seg_thigh, seg_shank)
        flex = knee_angles(q_ts, side)[0]
        score = np.percentile(flex, 95) + np.percentile(flex, 5)  # > 0 when bending dominates
        if best is None or score > best[0]:
            best = (score, candidate, seg_thigh, seg_shank, flex, fallback_thigh or fallback_shank)
    return best[1:]


def solve(cond: Conditioned, start_joint: JointModel, side: str, s: EstimatorSettings,
          report: ProgressCallback) -> Solution:
    """Pass 1 on its nodes (no axis constraint) → refined axes and centres, axis sign, segment frames →
    pass 2 (the axis constraint weighted by ``axis_weighting``) → segment frames (docs/method.md §3.5–3.6)."""
    th, sh = cond.thigh, cond.shank
    pass1 = smoother_pass(cond, start_joint, np.inf, s.node_rate_pass1_hz, s, full_rate=False)
    nodes = pass1.nodes
    refined = refine_axes(start_joint, pass1.result, th.gyr[nodes], sh.gyr[nodes], s.axis_refine_cos_power,
                          s.axis_refine_iterations)
    if s.refine_centers:
        refined = refine_centers(refined, pass1.result, th.acc[nodes], th.gyr[nodes], th.dgyr[nodes],
                                 sh.acc[nodes], sh.gyr[nodes], sh.dgyr[nodes], s.center_prior_sd,
                                 s.center_residual_sd)
    joint, seg_thigh, seg_shank, flexion1, vertical = resolve_sign_and_frames(pass1.result, refined, cond, side)
    report("smoother pass 1", 0.55)
    if s.axis_weighting == "none":
        sigma_axis = np.inf  # a non-finite σ skips the update (estimator.smoother)
    elif s.axis_weighting == "hinge_fit":
        sigma_axis = hinge_fit_axis_sigma(pass1.result, joint, cond.rate_hz / (nodes[1] - nodes[0]), s)
    elif s.axis_weighting == "flexion":
        sigma_axis = s.axis_base + s.axis_slope * np.abs(np.interp(np.arange(cond.n), nodes, flexion1))
    else:
        raise ValueError(f"axis_weighting must be 'hinge_fit', 'flexion' or 'none', got {s.axis_weighting!r}")
    pass2 = smoother_pass(cond, joint, sigma_axis, s.node_rate_hz, s)
    if s.frames == "standing_relative":
        joint, seg_thigh, seg_shank, vertical = standing_relative_frames(pass2.result, joint, cond, s)
    report("smoother pass 2", 0.9)
    return Solution(result=pass2.result, joint=joint, q_thigh_sensor_segment=seg_thigh,
                    q_shank_sensor_segment=seg_shank, vertical_axis=vertical, misfit=pass2.misfit)


def hinge_fit_axis_sigma(result: SmootherResult, joint: JointModel, result_rate_hz: float,
                         s: EstimatorSettings) -> float:
    """σ (rad) per pass-2 node of the axis constraint (iii), from how far pass 1 found the knee from a hinge.

    Pass 1 runs without (iii).  The mismatch of its two world axes, ``R_thigh j_thigh − R_shank j_shank``
    (its size ≈ the angle between them), is the knee's varus and rotation plus, slowly, pass 1's relative
    heading drift.  Its part faster than ``axis_slow_s`` is secondary motion, which (iii) must not pull towards
    zero: σ is that motion's RMS inflated by sqrt(node rate · ``axis_decorrelation_s``), because secondary
    motion is correlated over about that time and a σ per node would otherwise add up to a tight constraint
    within a second; ``axis_floor`` keeps a clean hinge (an encoder rig) from an over-tight constraint.
    """
    w_thigh = qt.rotate(result.q_world_thigh, joint.axis_thigh)
    w_shank = qt.rotate(result.q_world_shank, joint.axis_shank)
    mismatch = w_thigh - w_shank
    window = max(1, int(round(s.axis_slow_s * result_rate_hz)))
    fast = mismatch - moving_average(mismatch, window)
    rms = float(np.sqrt(np.mean(np.sum(fast**2, axis=1))))
    inflate = np.sqrt(max(1.0, s.node_rate_hz * s.axis_decorrelation_s))
    return float(np.hypot(inflate * rms, s.axis_floor))


def standing_relative_frames(result: SmootherResult, joint: JointModel, cond: Conditioned, s: EstimatorSettings):
    """Segment frames in which the neutral pose is exactly the zero of all three angles.

    The two sensors' flexion axes are identified separately, so in the neutral pose their world directions
    differ by their identification errors, and frames built from each alone read that difference as a
    standing varus or rotation.  Here the knee has *one* axis: the mean of the thigh's and the shank's
    (carried into the thigh frame by the neutral pose's relative orientation), optionally pulled towards
    the horizontal (``axis_horizontal_prior_sd``: the flexion axis of a standing knee is close to
    horizontal, while a functional axis can tilt by several degrees when varus or rotation move in phase
    with flexion); the thigh frame is built from it and gravity, the shank frame is the thigh frame carried
    by the neutral pose's relative orientation.  Returns (joint with those axes, q_thigh_sensor_segment,
    q_shank_sensor_segment, whether the vertical-axis fallback was needed).
    """
    st = cond.standing_slice
    q_rel = qt.relative(result.q_world_thigh[st], result.q_world_shank[st])  # shank → thigh sensor frame
    q_rel = qt.normalize(np.mean(q_rel * np.sign(q_rel @ q_rel[0])[:, None], axis=0))  # mean of a still pose
    axis = _unit(joint.axis_thigh + qt.rotate(q_rel, joint.axis_shank))
    up_thigh, _ = cond.standing_up()
    if cond.standing.found_standing and np.isfinite(s.axis_horizontal_prior_sd):
        tilt = float(axis @ up_thigh)
        ambiguity = axis_ambiguity(result, joint, cond)
        keep = s.axis_horizontal_prior_sd**2 / (s.axis_horizontal_prior_sd**2 + ambiguity**2)
        axis = _unit(axis - (1.0 - keep) * tilt * up_thigh)
    seg_thigh, vertical = segment_frame_with_fallback(axis, up_thigh)
    seg_shank = qt.multiply(qt.conjugate(q_rel), seg_thigh)
    axis_shank = qt.rotate(qt.conjugate(q_rel), axis)
    return replace(joint, axis_thigh=axis, axis_shank=axis_shank), seg_thigh, seg_shank, vertical


def axis_ambiguity(result: SmootherResult, joint: JointModel, cond: Conditioned) -> float:
    """How far (rad) a functional flexion axis can be from the knee's own: the RMS of the relative angular
    velocity off the axis over its RMS along it.  Secondary motion that moves in phase with flexion tilts a
    functional axis by up to that ratio (Cauchy–Schwarz), and no kinematic criterion can tell the two apart."""
    rel_thigh, _ = relative_angular_velocity(result, cond.thigh.gyr, cond.shank.gyr)
    along = rel_thigh @ joint.axis_thigh
    off = rel_thigh - along[:, None] * joint.axis_thigh
    return float(np.sqrt(np.sum(off**2) / max(np.sum(along**2), 1e-12)))


def best_solution(cond: Conditioned, ident: Identification, side: str, s: EstimatorSettings,
                  report: ProgressCallback) -> Solution:
    """:func:`solve` from the identified relative sign; when the quick check was ambiguous, from the other
    one too, keeping the better pass-2 joint-centre fit.

    Why: quasi-static motion (a slow squat) fits gravity and gyros equally well with either relative sign
    (the wrong one turns "shank tilts forward" into "shank tilts back"); usually pass 1 repairs a wrong
    start, but not always."""
    solution = solve(cond, ident.joint, side, s, report)
    if ident.sign_ambiguous:
        alternative = solve(cond, ident.joint.with_shank_flipped(), side, s, report)
        if alternative.misfit < solution.misfit:
            solution = alternative
    return solution


# ----------------------------------------------------------------------------------- 4. segment frames

@dataclass(frozen=True)
class Calibration:
    """Stage 4's result: the segment frames the angles are expressed in (``q_sensor_segment`` (4,) each) and
    their origin, "standing" (long axes = gravity in the standing window: all angles 0 there) or "photo"."""

    q_thigh_sensor_segment: np.ndarray
    q_shank_sensor_segment: np.ndarray
    name: str


def calibrate(cond: Conditioned, solution: Solution,
              alignment: PhotoAlignment | None) -> tuple[Calibration, list[AnalysisWarning]]:
    """The standing-pose frames of :func:`solve`, or — with a photo alignment — frames whose long axes
    come from the photo tilts (docs/method.md §2a)."""
    standing = Calibration(solution.q_thigh_sensor_segment, solution.q_shank_sensor_segment, "standing")
    if alignment is None:
        return standing, []
    if solution.vertical_axis:
        return standing, [AnalysisWarning(
            "photo_not_used", "the photo alignment was not used: the knee axis was vertical in the neutral pose, "
            "so the photos' tilts cannot be placed; angles are relative to that pose")]
    # Only the segment frames change: pass 2 (its axis-constraint schedule included) ran on the default
    # frames, so the smoothed sensor orientations are identical with and without photos.
    up_thigh, up_shank = cond.standing_up()
    seg_thigh, seg_shank = segment_frames(solution.joint.axis_thigh, up_thigh, solution.joint.axis_shank, up_shank,
                                          alignment)
    warnings = []
    if not cond.standing.found_standing:
        warnings.append(AnalysisWarning(
            "photo_without_standing", "photo alignment: no quiet standing was found, so the sensors' gravity "
            "comes from the quietest 1 s; the photos must show that posture for the angles to be right"))
    return Calibration(seg_thigh, seg_shank, "photo"), warnings


def relative_segment_rotation(q_world_thigh_sensor, q_world_shank_sensor, q_thigh_sensor_segment,
                              q_shank_sensor_segment) -> np.ndarray:
    """``q_thigh_shank`` (N, 4) in segment frames from sensor orientations and segment alignments."""
    q_rel = qt.relative(q_world_thigh_sensor, q_world_shank_sensor)
    return qt.multiply(qt.multiply(qt.conjugate(q_thigh_sensor_segment), q_rel), q_shank_sensor_segment)


# ------------------------------------------------------------------------------------- 5. uncertainty

def band_inputs(cond: Conditioned, solution: Solution, q_thigh_shank: np.ndarray, flexion: np.ndarray, side: str,
                calibration: Calibration, alignment: PhotoAlignment | None) -> BandInputs:
    """What the band is computed from (:class:`estimator.uncertainty.BandInputs`)."""
    smoothed = smoothed_angle_sd(q_thigh_shank, solution.result, calibration.q_shank_sensor_segment, side)
    # the axis term grows with the flexion away from the neutral pose that defined the frames
    chord = 2.0 * np.abs(np.sin(0.5 * (flexion - np.mean(flexion[cond.standing_slice]))))
    photo = np.zeros(3)
    if calibration.name == "photo":
        # the photo measurement is one constant error for the whole recording; flexion ≈ thigh − shank
        # sagittal tilt, varus ≈ shank − thigh frontal tilt (estimator.alignment), so their variances add
        photo = np.array([alignment.thigh.sagittal_sd**2 + alignment.shank.sagittal_sd**2,
                          alignment.thigh.frontal_sd**2 + alignment.shank.frontal_sd**2, 0.0])
    outside = []
    if not cond.standing.found_standing:
        outside.append("there is no quiet standing at the start")
    if solution.vertical_axis:
        outside.append("the knee axis was vertical (not a standing knee)")
    if cond.vibrating:
        outside.append("a sensor vibrated on its strap")
    return BandInputs(smoothed_sd=smoothed, chord=chord, misfit=float(solution.misfit),
                      axis_ambiguity=axis_ambiguity(solution.result, solution.joint, cond), in_domain=not outside,
                      photo_variance=photo, outside_reasons=tuple(outside))


def _and(items: list[str]) -> str:
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def uncertainty(inputs: BandInputs, s: EstimatorSettings) -> tuple[np.ndarray, list[AnalysisWarning]]:
    """sd (N, 3) rad of (flexion, varus, internal rotation) and the band's warning (docs/method.md §3.8).

    One warning (``band_widened``) per recording, whatever widened the band: it lists every reason, and says
    that how well the widened band holds is not known only when the misfit is beyond the calibrated range
    (there the widening is an extrapolation, see :func:`estimator.uncertainty.angle_uncertainty`)."""
    band = s.band()
    reasons = list(inputs.outside_reasons)
    if not inputs.in_domain and not reasons:           # BandInputs built by hand without the reasons
        reasons.append("the recording is outside what the band was calibrated on")
    # outside the domain (no standing, vertical axis, vibration): on the encoder rig (bench/real.py, no
    # standing, one trial with a vertical axis) the scaled band covered only 17–82 % of the samples on two of
    # four trials, so it is widened to at least out_of_domain_factor times the calibrated band
    beyond = inputs.misfit > band.misfit_max
    if beyond:
        reasons.append("the two sensors fit the knee model worse than any recording the band was calibrated on "
                       f"(joint-centre misfit {inputs.misfit:.1f}, calibrated up to {band.misfit_max:g})")
    warnings = []
    if reasons:
        text = f"The uncertainty band is widened because {_and(reasons)}."
        if beyond:
            text += " How well the widened band holds is not known, so the real error may be larger."
        warnings.append(AnalysisWarning("band_widened", text))
    return angle_uncertainty(inputs, band), warnings


# ------------------------------------------------------------------------------------------ 6. quality

def quality_summary(recording: Recording, cond: Conditioned, solution: Solution, calibration: Calibration,
                    angles: tuple[np.ndarray, np.ndarray, np.ndarray], side: str, warnings: list[AnalysisWarning],
                    s: EstimatorSettings) -> QualitySummary:
    """What the analysis found and how much to trust it; adds the hinge-fit and flexion-range warnings."""
    joint = solution.joint
    warnings = list(warnings)
    flex_range = float(np.ptp(angles[0]) / DEG)
    misfit_of_hinge = hinge_misfit(joint.gyro_residual_rms, joint.excitation_thigh, joint.excitation_shank)
    if misfit_of_hinge > s.hinge_misfit_warning:
        # simulated knees, soft tissue and consumer sensors included, stay below ~0.08
        warnings.append(AnalysisWarning(
            "not_a_knee", f"the two sensors do not move like the two sides of a knee (hinge misfit "
            f"{misfit_of_hinge:.2f} of the segment motion): check that one is on the thigh and one on the shank "
            "of the same leg and that neither slipped; the angles are not reliable"))
    if flex_range < 20.0:
        warnings.append(AnalysisWarning(
            "little_flexion", f"the knee bent only {flex_range:.0f}° in this recording: the joint axis is poorly "
            "excited, varus/valgus and rotation are less reliable"))
    order = sensor_order(joint.center_thigh, joint.center_shank, *cond.standing_up())
    # only where the two sensors agree on the knee centre as well as in the calibration recordings: a poorly
    # identified centre may lie on either side of a sensor (estimator.placement)
    if order.looks_swapped and solution.misfit <= s.band().misfit_max:
        warnings.append(AnalysisWarning(
            "sensors_swapped", f"The knee centre lies {order.knee_above_thigh_sensor_m * 100:.0f} cm above the "
            f"sensor named thigh and {-order.knee_above_shank_sensor_m * 100:.0f} cm below the one named shank, "
            "the reverse of a real leg: the two sensors were probably swapped (varus/valgus and rotation then "
            "have the wrong sign)"))
    standing = cond.standing
    st = cond.standing_slice
    return QualitySummary(
        estimator_version=__version__, side=side, rate_hz=float(cond.rate_hz), duration_s=recording.duration_s,
        joint_axis_thigh=tuple(map(float, joint.axis_thigh)), joint_axis_shank=tuple(map(float, joint.axis_shank)),
        joint_center_thigh_m=tuple(map(float, joint.center_thigh)),
        joint_center_shank_m=tuple(map(float, joint.center_shank)),
        axis_gyro_residual_rad_s=joint.gyro_residual_rms, center_acc_residual_m_s2=joint.acc_residual_rms,
        excitation_thigh_rad_s=joint.excitation_thigh, excitation_shank_rad_s=joint.excitation_shank,
        standing_window_s=(float(recording.time_s[standing.start]), float(recording.time_s[standing.stop - 1])),
        standing_found=bool(standing.found_standing), flexion_range_deg=flex_range, warnings=tuple(warnings),
        calibration=calibration.name, joint_center_misfit=float(solution.misfit),
        standing_angles_deg=tuple(float(np.mean(a[st]) / DEG) for a in angles))


# ------------------------------------------------------------------------------------------ the pipeline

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
    # readers' notes: coded ones as they are, plain strings as notes on the file
    warnings = [w if isinstance(w, AnalysisWarning) else AnalysisWarning("input_note", str(w))
                for w in recording.warnings]

    cond, found = condition(recording, s)
    warnings += found
    report("conditioning", 0.1)
    ident = identify(cond, s)
    report("joint axis", 0.25)
    solution = best_solution(cond, ident, side, s, report)
    if solution.vertical_axis:
        warnings.append(AnalysisWarning(
            "vertical_axis", "the knee axis was vertical in the neutral pose (not a standing knee): only the "
            "flexion angle is meaningful, and without gravity along it, it drifts like a gyro integral; "
            "varus/valgus and rotation are not reported reliably"))
    calibration, found = calibrate(cond, solution, alignment)
    warnings += found

    q_ts = relative_segment_rotation(solution.result.q_world_thigh, solution.result.q_world_shank,
                                     calibration.q_thigh_sensor_segment, calibration.q_shank_sensor_segment)
    flex, var, rot = knee_angles(q_ts, side)
    terms = band_inputs(cond, solution, q_ts, flex, side, calibration, alignment)
    sd, found = uncertainty(terms, s)
    warnings += found
    quality = quality_summary(recording, cond, solution, calibration, (flex, var, rot), side, warnings, s)
    report("angles", 1.0)
    return KneeKinematics(
        time_s=recording.time_s.copy(), flexion_deg=flex / DEG, flexion_sd_deg=sd[:, 0] / DEG,
        varus_deg=var / DEG, varus_sd_deg=sd[:, 1] / DEG, internal_rotation_deg=rot / DEG,
        internal_rotation_sd_deg=sd[:, 2] / DEG, q_world_thigh_sensor=solution.result.q_world_thigh,
        q_world_shank_sensor=solution.result.q_world_shank,
        q_thigh_sensor_segment=calibration.q_thigh_sensor_segment,
        q_shank_sensor_segment=calibration.q_shank_sensor_segment, side=side, quality=quality, band_inputs=terms)
