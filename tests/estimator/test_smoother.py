"""The error-state EKF + RTS smoother: the numba kernel against the numpy reference, and against the truth.

``tests/data/smoother_case.npz`` holds the SmootherInputs of analyze's second pass on a simulated 60 Hz
lunge (first 6 s); ``tests/data/make_smoother_case.py`` regenerates it and provides the helpers used here.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from estimator import quaternion as qt
from estimator.analysis import EstimatorSettings
from estimator.simulate import simulate
from estimator.smoother import E_UP, SmootherInputs, smooth, smooth_reference

DATA = Path(__file__).resolve().parents[1] / "data"
_spec = importlib.util.spec_from_file_location("make_smoother_case", DATA / "make_smoother_case.py")
case_tools = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(case_tools)

TOL = 1e-9


def _assert_agree(ref, fast, tol=TOL):
    """Quaternions within ``tol`` up to sign, biases within ``tol`` of their scale, cov_relative within
    ``tol`` relative (per sample, Frobenius norm)."""
    for name in ("q_world_thigh", "q_world_shank"):
        a, b = getattr(ref, name), getattr(fast, name)
        assert a.shape == b.shape
        sign = np.where(np.sum(a * b, axis=1) < 0, -1.0, 1.0)[:, None]
        assert np.max(np.abs(a - sign * b)) < tol, name
    for name in ("bias_thigh", "bias_shank"):
        a, b = getattr(ref, name), getattr(fast, name)
        assert np.max(np.abs(a - b)) <= tol * max(np.max(np.abs(a)), 1e-6), name
    a, b = ref.cov_relative, fast.cov_relative
    rel = np.linalg.norm(a - b, axis=(1, 2)) / np.linalg.norm(a, axis=(1, 2))
    assert rel.max() < tol, rel.max()


@pytest.fixture(scope="module")
def case() -> SmootherInputs:
    return case_tools.load_case(DATA / "smoother_case.npz")


@pytest.fixture(scope="module")
def both(case):
    return smooth_reference(case), smooth(case)


def test_case_file_is_small_complete_and_exercises_every_update(case):
    assert (DATA / "smoother_case.npz").stat().st_size < 200_000
    with np.load(DATA / "smoother_case.npz") as z:
        stored = set(z.files) - {"provenance"}
        assert "make_smoother_case.py" in str(z["provenance"])
    assert stored == {f.name for f in dataclasses.fields(SmootherInputs)}
    n = case.increment_thigh.shape[0]
    assert n >= 200 and case.p0.shape == (12, 12)
    # gravity is used in standing and skipped while moving, for both segments
    for sig in (case.sigma_grav_thigh, case.sigma_grav_shank):
        assert 0.2 < np.mean(np.isfinite(sig)) < 0.95
    # joint-centre and (flexion-dependent) axis updates are active; the knee really moves
    assert np.all(np.isfinite(case.sigma_jca)) and np.all(np.isfinite(case.sigma_axis))
    assert np.ptp(case.sigma_axis) > 0
    # the shank turns: its per-node rotation exceeds 1 rad/s times the node spacing somewhere
    assert np.max(np.linalg.norm(qt.to_rotvec(case.increment_shank), axis=1)) > 1.0 * case.dt


def test_numba_matches_reference_on_committed_case(both):
    _assert_agree(*both)


def test_numba_matches_reference_when_updates_are_skipped(case):
    # the branches the committed case does not take: joint-centre and axis updates skipped (σ = inf)
    n = case.increment_thigh.shape[0]
    sigma_jca = case.sigma_jca.copy()
    sigma_jca[::3] = np.inf
    variant = dataclasses.replace(case, sigma_jca=sigma_jca, sigma_axis=np.full(n, np.inf))
    _assert_agree(smooth_reference(variant), smooth(variant))


def test_agreement_check_would_catch_a_small_difference(case, both):
    # the tolerance is meaningful: a 1e-5 rad/s change of one gyro node increment is far outside it
    ref, _ = both
    inc = case.increment_shank.copy()
    inc[150] = qt.multiply(inc[150], qt.from_rotvec(np.array([0.0, 0.0, 1e-5]) * case.dt))
    fast = smooth(dataclasses.replace(case, increment_shank=inc))
    with pytest.raises(AssertionError):
        _assert_agree(ref, fast)


@pytest.mark.parametrize("segment_nodes", [1, 7, 100, 359, 360, 361])
def test_checkpointed_backward_pass_is_bit_identical_for_any_segment_length(case, both, segment_nodes):
    # the kernel keeps P only every segment_nodes nodes and re-runs the filter per segment (memory, issue
    # 15.6); the re-run repeats the same arithmetic, so every output must equal the default's bit for bit,
    # including segments that do not divide the 360 nodes and a single segment longer than the recording
    _, fast = both
    assert case.increment_thigh.shape[0] == 360
    assert fast.q_world_thigh.shape[0] == 360
    other = smooth(case, segment_nodes=segment_nodes)
    for field in dataclasses.fields(fast):
        np.testing.assert_array_equal(getattr(other, field.name), getattr(fast, field.name), err_msg=field.name)


def test_segment_length_below_one_is_refused(case):
    with pytest.raises(ValueError, match="segment_nodes"):
        smooth(case, segment_nodes=0)


def _assert_symmetric_psd(cov):
    scale = np.max(np.linalg.norm(cov, axis=(1, 2)))
    assert np.max(np.abs(cov - np.transpose(cov, (0, 2, 1)))) <= 1e-12 * scale
    eig = np.linalg.eigvalsh(cov)
    assert eig.min() >= -1e-12 * scale, eig.min()
    assert np.all(eig.max(axis=1) > 0)


def test_cov_relative_is_symmetric_positive_semidefinite(both):
    for result in both:
        _assert_symmetric_psd(result.cov_relative)


# ---------------------------------------------------------------------------------- against the truth

@functools.cache
def _noise_free_lunge(rate_hz: float):
    """Noise-free lunge and analyze's pass-2 inputs with the *true* flexion axes and an axis σ driven by
    the true flexion: isolates the smoother from the joint identification.  The initial relative heading
    is 10° wrong (one prior sd): only the joint constraints can remove it."""
    sim = simulate("lunge", noise="none", seed=0, rate_hz=rate_hz)
    passes, _ = case_tools.capture_smoother_inputs(sim.recording, "right")
    s = EstimatorSettings()
    # the smoother runs on nodes every `step` samples (analysis.run_smoother): compare at those samples
    step = int(round(passes[-1].dt * rate_hz))
    nodes = np.arange(0, sim.recording.n_samples, step)
    inp = dataclasses.replace(
        passes[-1], axis_thigh=sim.truth.joint_axis_thigh_sensor, axis_shank=sim.truth.joint_axis_shank_sensor,
        sigma_axis=s.axis_base + s.axis_slope * np.abs(np.radians(sim.truth.flexion_deg[nodes])),
        q0_shank=qt.multiply(qt.from_rotvec(np.radians(10.0) * E_UP), passes[-1].q0_shank))
    q_rel_true = qt.relative(sim.truth.q_world_thigh_sensor[nodes], sim.truth.q_world_shank_sensor[nodes])
    result = smooth(inp)
    return inp, q_rel_true, result, _relative_error_deg(result, q_rel_true)


def _relative_error_deg(result, q_rel_true):
    q_rel = qt.relative(result.q_world_thigh, result.q_world_shank)  # heading-free: any world frame works
    return np.degrees(qt.angle_between(q_rel, q_rel_true))


def test_constraints_and_smoothing_remove_the_initial_heading_error():
    inp, q_rel_true, result, err = _noise_free_lunge(120.0)
    # the backward pass carries the joint constraints to the first sample (a filter alone could not)
    assert err[:20].max() < 0.5, err[:20].max()  # the first ~0.7 s
    assert np.sqrt(np.mean(err**2)) < 0.5, np.sqrt(np.mean(err**2))
    _assert_symmetric_psd(result.cov_relative)
    # control: gravity alone cannot see the relative heading, the 10° error stays
    n = inp.increment_thigh.shape[0]
    gravity_only = smooth(dataclasses.replace(inp, sigma_jca=np.full(n, np.inf), sigma_axis=np.full(n, np.inf)))
    assert np.median(_relative_error_deg(gravity_only, q_rel_true)) > 5.0


@pytest.mark.parametrize("rate_hz", [120.0, 240.0])
def test_relative_orientation_within_1deg_everywhere_on_noise_free_lunge(rate_hz):
    """Regression guard: before the gravity σ got its sqrt(rate·τ) decorrelation inflation (4f013e3) the
    error grew with the rate — analyze's max 0.71° at 60 Hz, 1.13° at 120 Hz, 1.83° at 240 Hz, in the
    step-out swing where the gravity gate let through specific forces up to 44° off vertical at full
    weight.  Since then (this setup, true axes): max 0.30° at 120 Hz, 0.45° at 240 Hz."""
    err = _noise_free_lunge(rate_hz)[3]
    assert err.max() < 1.0, f"max {err.max():.2f}° RMS {np.sqrt(np.mean(err**2)):.2f}°"


# ---------------------------------------------------------------------------------- node grid

def test_preintegration_composes_the_per_sample_rotations():
    from estimator.smoother import preintegrate

    rng = np.random.default_rng(4)
    gyr = rng.normal(0.0, 2.0, (31, 3))
    dt = 0.01
    nodes1, inc1 = preintegrate(gyr, dt, 1)
    nodes3, inc3 = preintegrate(gyr, dt, 3)
    assert np.array_equal(nodes3, np.arange(0, 31, 3))
    # three single steps multiplied = one triple step
    for k in range(1, nodes3.size):
        q = qt.IDENTITY
        for i in range(nodes3[k - 1], nodes3[k]):
            q = qt.multiply(q, inc1[i + 1])
        assert np.allclose(qt.positive_w(q), qt.positive_w(inc3[k]), atol=1e-12)


def test_full_rate_reconstruction_is_exact_at_nodes_and_follows_the_gyro():
    from estimator.smoother import SmootherResult, preintegrate, to_full_rate

    sim = simulate("gait", noise="none", seed=2, rate_hz=120.0, duration_s=12.0)
    rec, tr = sim.recording, sim.truth
    step = 3
    nodes, _ = preintegrate(rec.thigh_gyr, 1 / 120.0, step)
    k = nodes.size
    nodal = SmootherResult(tr.q_world_thigh_sensor[nodes], tr.q_world_shank_sensor[nodes], np.zeros((k, 3)),
                           np.zeros((k, 3)), np.tile(np.eye(3), (k, 1, 1)))
    full = to_full_rate(nodal, nodes, rec.thigh_gyr, rec.shank_gyr, 1 / 120.0, rec.n_samples)
    assert np.allclose(qt.angle_between(full.q_world_thigh[nodes], tr.q_world_thigh_sensor[nodes]), 0, atol=1e-7)
    # between nodes the true (noise-free) motion is recovered from the gyros
    err = np.degrees(qt.angle_between(full.q_world_shank, tr.q_world_shank_sensor))
    assert err.max() < 0.05, err.max()
    # control: holding the node value instead would be far off in the swing
    held = np.degrees(qt.angle_between(tr.q_world_shank_sensor[nodes][np.arange(rec.n_samples) // step],
                                       tr.q_world_shank_sensor))
    assert held.max() > 1.0


@pytest.mark.parametrize("block_samples", [1, 5, 64, 1000])
def test_full_rate_reconstruction_does_not_depend_on_its_block_length(block_samples):
    # to_full_rate runs over blocks of samples to bound its temporaries (issue 15.6); every step is per
    # sample, so any block length must give the single-block result bit for bit (a block boundary that cut
    # a node interval or shifted the gyro rotations by one would not)
    from estimator.smoother import SmootherResult, preintegrate, to_full_rate

    sim = simulate("gait", noise="mtw", seed=4, rate_hz=120.0, duration_s=10.0)
    rec = sim.recording
    n = rec.n_samples - 1                        # the last interval is not a whole one
    rng = np.random.default_rng(0)
    nodes, _ = preintegrate(rec.thigh_gyr[:n], 1 / 120.0, 3)
    k = nodes.size
    nodal = SmootherResult(sim.truth.q_world_thigh_sensor[nodes], sim.truth.q_world_shank_sensor[nodes],
                           rng.normal(0, 0.01, (k, 3)), rng.normal(0, 0.01, (k, 3)), rng.normal(0, 1, (k, 3, 3)))
    args = (nodal, nodes, rec.thigh_gyr[:n], rec.shank_gyr[:n], 1 / 120.0, n)
    whole = to_full_rate(*args, block_samples=n)
    blocked = to_full_rate(*args, block_samples=block_samples)
    for field in dataclasses.fields(whole):
        np.testing.assert_array_equal(getattr(blocked, field.name), getattr(whole, field.name), err_msg=field.name)
