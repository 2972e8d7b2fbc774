"""Knee axis and centre identification: identify_joint → resolve_relative_sign → analyze's refinement.

The simulated knee's flexion axis is the segment +Z axis; ``truth.joint_axis_*_sensor`` gives it in each
sensor frame (nominal mount).  The stages are observed inside a real ``analyze`` run (the functions are
wrapped, not replaced), so the test checks exactly what the product computes.
"""

from __future__ import annotations

import dataclasses
from unittest import mock

import numpy as np
import pytest

from estimator import analysis
from estimator import quaternion as qt
from estimator.conditioning import angular_acceleration
from estimator.joint_axis import joint_center_acceleration, resolve_relative_sign
from estimator.simulate import simulate

CASES = {
    # name: simulate(...) arguments
    "lunge": dict(task="lunge", noise="mtw", seed=0),
    "gait": dict(task="gait", noise="mtw", seed=0, duration_s=20.0),
    "lunge_random_mount": dict(task="lunge", noise="mtw", seed=0, mount="random"),
    "bench": dict(task="bench", noise="mtw", seed=0, repetitions=3),
}


def _angle_up_to_sign_deg(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    c = abs(a @ b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.degrees(np.arccos(min(1.0, c))))


def _sign(a, b) -> float:
    return float(np.sign(np.asarray(a, float) @ np.asarray(b, float)))


def _analyze_observed(sim):
    """analyze(), recording the JointModel after identify_joint and after resolve_relative_sign, and the
    conditioned signals resolve_relative_sign was given."""
    seen = {}

    def observe(name, real):
        def wrapper(*args, **kwargs):
            out = real(*args, **kwargs)
            seen[name] = out
            seen[name + "_args"] = args
            return out
        return wrapper

    def observe_sign(real):
        # analyze asks relative_sign_errors for both misfits and keeps the smaller one (= resolve_relative_sign)
        def wrapper(joint, *args, **kwargs):
            keep, flip = real(joint, *args, **kwargs)
            seen["resolved"] = joint.with_shank_flipped() if flip < keep else joint
            seen["resolved_args"] = (joint,) + args
            return keep, flip
        return wrapper

    with mock.patch.object(analysis, "identify_joint", observe("identified", analysis.identify_joint)), \
            mock.patch.object(analysis, "relative_sign_errors", observe_sign(analysis.relative_sign_errors)):
        kin = analysis.analyze(sim.recording, sim.truth.side)
    assert {"identified", "resolved"} <= set(seen), "analyze no longer calls identify_joint/relative_sign_errors"
    return kin, seen


@pytest.fixture(scope="module")
def runs():
    cache = {}

    def get(name):
        if name not in cache:
            args = dict(CASES[name])
            sim = simulate(args.pop("task"), **args)
            cache[name] = (sim, *_analyze_observed(sim))
        return cache[name]
    return get


@pytest.mark.parametrize("name", ["lunge", "gait", "lunge_random_mount"])
def test_flexion_axis_recovered_in_both_sensor_frames(name, runs):
    sim, kin, seen = runs(name)
    tr = sim.truth
    final = (kin.quality.joint_axis_thigh, kin.quality.joint_axis_shank)
    true = (tr.joint_axis_thigh_sensor, tr.joint_axis_shank_sensor)
    for est, ref, seg in zip(final, true, ("thigh", "shank"), strict=True):
        assert abs(np.linalg.norm(est) - 1.0) < 1e-9
        err = _angle_up_to_sign_deg(est, ref)
        assert err < 1.0, f"{name} {seg} axis off by {err:.2f}°"
    # one physical direction: both agree with the truth or both are flipped
    assert _sign(final[0], true[0]) == _sign(final[1], true[1])
    # and analyze chose the sign that makes flexion positive, which is segment +Z for both legs
    assert _sign(final[0], true[0]) == 1.0
    # the stages on the way: the first (norm-matching) estimate is only a start — secondary rotations bias
    # it by 5–10° on the thigh in lunges and gait (seeds 0–2), which the refinement removes —
    # and resolve_relative_sign made the pair consistent (identify_joint alone gets it wrong in gait)
    ident, resolved = seen["identified"], seen["resolved"]
    for est, ref in zip((ident.axis_thigh, ident.axis_shank), true, strict=True):
        assert _angle_up_to_sign_deg(est, ref) < 15.0
    assert _sign(resolved.axis_thigh, true[0]) == _sign(resolved.axis_shank, true[1])


@pytest.mark.parametrize("name", ["lunge", "gait"])
def test_resolve_relative_sign_fixes_either_starting_sign(name, runs):
    sim, _, seen = runs(name)
    tr = sim.truth
    args = seen["resolved_args"]
    assert len(args) == 9, "resolve_relative_sign(joint, 6 signals, standing, rate) is called differently now"
    joint, signals, standing, rate = args[0], args[1:7], args[7], args[8]
    for start in (joint, dataclasses.replace(joint, axis_shank=-joint.axis_shank)):
        out = resolve_relative_sign(start, *signals, standing, rate)
        assert _sign(out.axis_thigh, tr.joint_axis_thigh_sensor) == _sign(out.axis_shank, tr.joint_axis_shank_sensor)


@pytest.mark.parametrize("name", ["lunge", "gait"])
def test_resolve_relative_sign_with_standing_at_the_end(name, runs):
    """find_standing_window accepts a quiet stretch anywhere in the first 20 s, so the only standing can be
    at the end of a (short) recording: the sign check then integrates backwards over the motion before
    it (it used to look only after the standing, found no motion and returned the wrong sign)."""
    sim, _, seen = runs(name)
    tr = sim.truth
    args = seen["resolved_args"]
    joint, signals, rate = args[0], args[1:7], args[8]
    n = sim.recording.n_samples
    end_standing = slice(n - int(1.5 * rate), n - int(0.2 * rate))  # truly still in both tasks
    for start in (joint, dataclasses.replace(joint, axis_shank=-joint.axis_shank)):
        out = resolve_relative_sign(start, *signals, end_standing, rate)
        assert _sign(out.axis_thigh, tr.joint_axis_thigh_sensor) == _sign(out.axis_shank, tr.joint_axis_shank_sensor)


def test_bench_shank_axis_and_thigh_axis_inclination(runs):
    """Bench: the thigh never moves, so nothing distinguishes thigh axes that differ by a rotation about
    gravity (the hinge equations only see the thigh through gravity, which such a rotation leaves alone).
    Any member of that family gives the same knee angles (it turns the thigh segment frame about the
    vertical, a common heading), so only its angle to gravity is defined — and for a horizontal axis even
    its sign is such a rotation (180° about the vertical).  The shank moves and its axis is fully defined."""
    sim, kin, _ = runs("bench")
    tr, rec = sim.truth, sim.recording
    ja, jb = np.asarray(kin.quality.joint_axis_thigh), np.asarray(kin.quality.joint_axis_shank)
    assert _angle_up_to_sign_deg(jb, tr.joint_axis_shank_sensor) < 1.0
    assert _sign(jb, tr.joint_axis_shank_sensor) == 1.0
    still = rec.time_s < tr.standing_window_s[1]
    up = rec.thigh_acc[still].mean(axis=0)
    up /= np.linalg.norm(up)
    incl_est = np.degrees(np.arccos(ja @ up))
    incl_true = np.degrees(np.arccos(tr.joint_axis_thigh_sensor @ up))
    assert abs(incl_est - incl_true) < 1.0, (incl_est, incl_true)
    # the free rotation about gravity costs nothing in the knee angles
    for est, true in ((kin.flexion_deg, tr.flexion_deg), (kin.varus_deg, tr.varus_deg),
                      (kin.internal_rotation_deg, tr.internal_rotation_deg)):
        assert np.sqrt(np.mean((est - true) ** 2)) < 1.0


# ----------------------------------------------------------------------------- joint-centre acceleration

def test_joint_center_acceleration_hand_computed():
    # ω = 2 rad/s about z, ω̇ = 1 rad/s² about z, point 1 m along x, sensor reads gravity along z:
    # centripetal ω×(ω×p) = −ω²p = (−4, 0, 0); tangential ω̇×p = (0, 1, 0)
    acc = np.array([[0.0, 0.0, 9.81], [1.0, 2.0, 3.0]])
    gyr = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 0.0]])
    dgyr = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    out = joint_center_acceleration(acc, gyr, dgyr, np.array([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(out, [[-4.0, 1.0, 9.81], [1.0, 2.0, 3.0]], atol=1e-15)
    # a general case written out by components: ω = (1, 2, 3), p = (0.1, −0.2, 0.3)
    w, p, dw = np.array([1.0, 2.0, 3.0]), np.array([0.1, -0.2, 0.3]), np.array([0.5, 0.0, -1.0])
    w_x_p = np.array([w[1] * p[2] - w[2] * p[1], w[2] * p[0] - w[0] * p[2], w[0] * p[1] - w[1] * p[0]])
    centripetal = w * (w @ p) - p * (w @ w)  # ω×(ω×p) = ω(ω·p) − p|ω|²
    tangential = np.array([dw[1] * p[2] - dw[2] * p[1], dw[2] * p[0] - dw[0] * p[2], dw[0] * p[1] - dw[1] * p[0]])
    got = joint_center_acceleration(np.zeros((1, 3)), w[None], dw[None], p)[0]
    np.testing.assert_allclose(got, centripetal + tangential, atol=1e-14)
    assert not np.allclose(w_x_p, 0)


def test_joint_center_acceleration_is_one_vector_seen_from_both_segments():
    sim = simulate("lunge", noise="none", seed=0)
    rec, tr = sim.recording, sim.truth
    world = {}
    for seg in ("thigh", "shank"):
        gyr = getattr(rec, f"{seg}_gyr")
        a_j = joint_center_acceleration(getattr(rec, f"{seg}_acc"), gyr, angular_acceleration(gyr, rec.rate_hz),
                                        getattr(tr, f"joint_center_{seg}_sensor"))
        world[seg] = qt.rotate(getattr(tr, f"q_world_{seg}_sensor"), a_j)
    mismatch = np.linalg.norm(world["thigh"] - world["shank"], axis=1)
    assert mismatch.max() < 0.02, mismatch.max()
    # control: at the sensor origins (p = 0) the two specific forces differ by metres per second squared
    origin = np.linalg.norm(qt.rotate(tr.q_world_thigh_sensor, rec.thigh_acc)
                            - qt.rotate(tr.q_world_shank_sensor, rec.shank_acc), axis=1)
    assert origin.max() > 1.0


# ----------------------------------------------------------------------------- closed-form Jacobian

def test_identification_jacobian_equals_finite_differences():
    """The closed-form Jacobian handed to least_squares is the derivative of the residuals it fits."""
    from scipy.optimize._numdiff import approx_derivative

    from estimator import joint_axis as ja
    from estimator.conditioning import lowpass

    rec = simulate("gait", seed=3).recording
    rate = rec.rate_hz
    ga, gb = (lowpass(g, rate, 0.3 * rate) for g in (rec.thigh_gyr, rec.shank_gyr))
    aa, ab = (lowpass(a, rate, 0.3 * rate) for a in (rec.thigh_acc, rec.shank_acc))
    idx = ja.select_samples(ga, gb)[:300]
    ka = ja.lever_matrices(ga[idx], angular_acceleration(ga, rate)[idx])
    kb = ja.lever_matrices(gb[idx], angular_acceleration(gb, rate)[idx])
    j_a0 = np.array([0.1, 0.2, 0.97]) / np.linalg.norm([0.1, 0.2, 0.97])
    j_b0 = np.array([0.0, -0.3, 0.95]) / np.linalg.norm([0.0, -0.3, 0.95])
    args = (j_a0, *ja._tangent_basis(j_a0), j_b0, *ja._tangent_basis(j_b0), ga[idx], gb[idx], aa[idx], ab[idx],
            ka, kb, 2.0, np.sqrt(idx.size))
    x = np.array([0.05, -0.02, 0.1, 0.03, 0.02, -0.1, 0.05, -0.03, 0.2, 0.01])
    numeric = approx_derivative(lambda p: ja._residuals(p, *args), x, method="3-point")
    closed = ja._jacobian(x, *args)
    assert closed.shape == numeric.shape
    np.testing.assert_allclose(closed, numeric, atol=1e-6 * np.abs(numeric).max())
    # the lever-arm matrices are the cross products they replace
    p = np.array([0.03, -0.2, 0.05])
    np.testing.assert_allclose(aa[idx] + ka @ p,
                               joint_center_acceleration(aa[idx], ga[idx], angular_acceleration(ga, rate)[idx], p),
                               atol=1e-12)
