"""Secondary knee motion (varus, rotation) is tracked, not squashed or invented, and the band says how right the
angles are (issue 13).  Noise-free recordings, so every failure is a modelling fault, not noise.

The recordings come from both simulators: ``estimator/simulate.py`` (written with the estimator) and the
independent family ``bench/validation/independent_sim.py`` (other code, other secondary-motion models; the
estimator is never tuned on it, these tests only check it)."""

from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest

from bench.validation import genulab_sim_family, independent_sim
from bench.validation.metrics import remove_constant_rotations, span_deg
from estimator.analysis import EstimatorSettings, analyze
from estimator.angles import knee_rotation
from estimator.uncertainty import BandInputs, angle_uncertainty


def _angles(kin) -> np.ndarray:
    return np.stack([kin.flexion_deg, kin.varus_deg, kin.internal_rotation_deg], axis=1)


def _truth(rec) -> np.ndarray:
    return np.stack([rec.flexion_deg, rec.varus_deg, rec.internal_rotation_deg], axis=1)


def _residual(kin, rec) -> float:
    q = knee_rotation(*np.radians(_angles(kin)).T, rec.side)
    return remove_constant_rotations(q, rec.q_thigh_shank)[2]


@pytest.fixture(scope="module")
def still_thigh_play():
    """The independent check's case 1: thigh still, shank flexing 0→70°, axial-rotation and varus wobble
    uncorrelated with flexion (model (b))."""
    rec = independent_sim.generate("still_thigh_play", seed=0, noise="none")
    return rec, analyze(rec.to_recording(), side=rec.side)


@pytest.mark.parametrize("recording", ["still_thigh_play", "squat_play"])
def test_secondary_ranges_are_within_ten_percent_of_the_truth(recording, still_thigh_play):
    """The joint-axis constraint must not pull real varus and rotation towards zero (ratio < 1) or push them
    up (ratio > 1).  With pass 2's axis constraint on the paper's flexion schedule (estimator ≤ 0.3) the still
    thigh's varus range came out 1.65× and its rotation 1.22× the truth's."""
    if recording == "still_thigh_play":
        rec, kin = still_thigh_play
    else:
        rec = independent_sim.generate(recording, seed=0, noise="none")
        kin = analyze(rec.to_recording(), side=rec.side)
    est, true = _angles(kin), _truth(rec)
    for i, name in ((1, "varus"), (2, "rotation")):
        ratio = span_deg(est[:, i]) / span_deg(true[:, i])
        assert abs(ratio - 1.0) <= 0.10, f"{recording} {name}: range {span_deg(est[:, i]):.2f}° for a true " \
                                          f"{span_deg(true[:, i]):.2f}° (ratio {ratio:.2f})"


def test_secondary_ranges_on_the_own_simulator_with_play():
    """The same on estimator/simulate.py's knee with play (model (b)) on a bench."""
    rec = genulab_sim_family.generate("bench_play", seed=100, noise="none")
    kin = analyze(rec.to_recording(), side=rec.side)
    est, true = _angles(kin), _truth(rec)
    for i in (1, 2):
        assert abs(span_deg(est[:, i]) / span_deg(true[:, i]) - 1.0) <= 0.10


def test_tracking_is_free_of_convention_errors_noise_free(still_thigh_play):
    """After removing two constant frame rotations (any axis convention), the relative orientation is within
    0.3° RMS of the truth (it was 1.81° with the paper's axis schedule)."""
    rec, kin = still_thigh_play
    assert _residual(kin, rec) <= 0.3


def test_the_axis_constraint_follows_the_hinge_fit(monkeypatch):
    """A perfect hinge (the still-thigh bench without play) keeps a tight axis constraint, close to the floor;
    the same bench with play a loose one (≥ 5× wider), so that (iii) does not pull the play towards zero."""
    from estimator.analysis import condition, hinge_fit_axis_sigma, identify, smoother_pass

    s = EstimatorSettings()
    hinge_bench = dict(independent_sim._SCENARIOS["still_thigh_play"], play_rotation_deg=0.0, play_varus_deg=0.0)
    monkeypatch.setitem(independent_sim._SCENARIOS, "still_thigh_hinge", hinge_bench)

    def sigma(rec):
        cond, _ = condition(rec.to_recording(), s)
        ident = identify(cond, s)
        p1 = smoother_pass(cond, ident.joint, np.inf, s.node_rate_pass1_hz, s, full_rate=False)
        return hinge_fit_axis_sigma(p1.result, ident.joint, cond.rate_hz / (p1.nodes[1] - p1.nodes[0]), s)

    hinge_rec = independent_sim.generate("still_thigh_hinge", seed=0, noise="none")
    assert np.ptp(hinge_rec.varus_deg) == 0 and np.ptp(hinge_rec.internal_rotation_deg) == 0
    hinge = sigma(hinge_rec)
    play = sigma(independent_sim.generate("still_thigh_play", seed=0, noise="none"))
    assert hinge < 2.5 * s.axis_floor and play > 5 * hinge, (np.degrees(hinge), np.degrees(play))


def test_standing_pose_is_exactly_zero_with_one_knee_axis():
    """frames="standing_relative": one knee axis, the shank frame carried by the neutral pose, so all three
    angles are 0 in the neutral window to numerical precision, even with random sensor mounts."""
    rec = genulab_sim_family.generate("squat_random", seed=100, noise="mtw")
    kin = analyze(rec.to_recording(), side=rec.side)
    t0, t1 = kin.quality.standing_window_s
    window = (kin.time_s >= t0) & (kin.time_s <= t1)
    mean = np.abs(_angles(kin)[window].mean(axis=0))
    assert np.all(mean < 0.05), mean


# ------------------------------------------------------------------------------------------------ the band

def _inputs(**kw) -> BandInputs:
    base = dict(smoothed_sd=np.full((5, 3), np.radians(0.5)), chord=2 * np.sin(np.radians([0, 10, 30, 45, 60]) / 2),
                misfit=0.1, axis_ambiguity=0.05, in_domain=True, photo_variance=np.zeros(3))
    base.update(kw)
    return BandInputs(**base)


def test_band_carries_the_axis_definition_crosstalk_growing_with_flexion():
    """The axis-definition (crosstalk) term: zero in the neutral pose, growing with flexion, at least the prior
    (uncertainty_axis_definition · chord) for varus and rotation whatever the recording, and never narrower for
    a recording whose functional axis is more ambiguous."""
    s = EstimatorSettings()
    model = s.band()
    inputs = _inputs(smoothed_sd=np.zeros((5, 3)))
    sd = angle_uncertainty(inputs, model)
    np.testing.assert_allclose(sd[0], 0.0, atol=1e-12)  # neutral pose, nothing else uncertain
    assert np.all(np.diff(sd[:, 1:], axis=0) > 0)
    prior = np.asarray(s.uncertainty_axis_definition)[1:] * inputs.chord[:, None]
    assert np.all(sd[:, 1:] >= prior - 1e-12)
    assert s.uncertainty_axis_definition[1] > 0 and s.uncertainty_axis_definition[2] > 0
    # at 60° flexion (chord 1) a 2° axis-definition sd is 2° of varus and rotation
    np.testing.assert_allclose(sd[4, 1:] / prior[4], 1.0, rtol=0.05)
    wide = angle_uncertainty(_inputs(smoothed_sd=np.zeros((5, 3)), axis_ambiguity=0.3), model)
    assert np.all(wide >= sd - 1e-12)


def test_band_widens_out_of_the_calibrated_domain():
    """No standing, a vertical axis or vibration (in_domain False), and misfits beyond the largest calibrated
    one, give a wider band, never the same one (before issue 13 the misfit factor stopped at misfit_max)."""
    s = EstimatorSettings()
    model = s.band()
    inside = angle_uncertainty(_inputs(), model)
    outside = angle_uncertainty(_inputs(in_domain=False), model)
    assert np.all(outside >= s.out_of_domain_factor * inside - 1e-12)
    # up to misfit_max the fitted power law (its exponent may be 0 for an angle); beyond it every angle widens
    within = [angle_uncertainty(_inputs(misfit=m), model) for m in (0.1, 0.5 * s.misfit_max, s.misfit_max)]
    for narrow, wide in pairwise(within):
        assert np.all(wide >= narrow)
    beyond = [within[-1]] + [angle_uncertainty(_inputs(misfit=m), model) for m in (2 * s.misfit_max, 6.4, 100.0)]
    for narrow, wide in pairwise(beyond):
        assert np.all(wide > narrow)


def test_band_covers_the_flexion_coupled_rotation_it_cannot_see():
    """Model (c): rotation rising with flexion tilts the functional axis, which no IMU-only calibration can
    separate (docs/method.md §4).  The band carries that crosstalk: ±2·sd contains the full truth (coupling
    included) on most samples (coverage was 54 % before the axis-ambiguity term)."""
    rec = independent_sim.generate("lunge_screw_home", seed=0, noise="none")
    kin = analyze(rec.to_recording(), side=rec.side)
    err = np.abs(_angles(kin) - _truth(rec))
    sd = np.stack([kin.flexion_sd_deg, kin.varus_sd_deg, kin.internal_rotation_sd_deg], axis=1)
    coverage = 100 * np.mean(err <= 2 * sd, axis=0)
    assert np.all(coverage[1:] >= 80.0), coverage
