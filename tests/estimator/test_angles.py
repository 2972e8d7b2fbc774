import numpy as np
import pytest

from estimator import quaternion as qt
from estimator.angles import knee_angles, knee_angles_jacobian, knee_angles_jacobian_numeric, knee_rotation
from estimator.calibration import segment_frame


@pytest.mark.parametrize("side", ["right", "left"])
def test_cardan_roundtrip(side):
    rng = np.random.default_rng(0)
    f = rng.uniform(-0.2, 2.4, 500)
    v = rng.uniform(-0.4, 0.4, 500)
    r = rng.uniform(-0.6, 0.6, 500)
    got = knee_angles(knee_rotation(f, v, r, side), side)
    assert np.allclose(got, (f, v, r), atol=1e-12)


def test_sign_meaning_right_leg():
    # flexion: the shank's long axis (segment +Y) tilts anteriorly (+X of the thigh)
    y_in_thigh = qt.rotate(knee_rotation(0.5, 0.0, 0.0, "right"), [0.0, 1.0, 0.0])
    assert y_in_thigh[0] > 0.4
    # varus on the right leg: the shank's +Y tilts laterally (+Z = right), so its distal end goes medially
    y_in_thigh = qt.rotate(knee_rotation(0.0, 0.1, 0.0, "right"), [0.0, 1.0, 0.0])
    assert y_in_thigh[2] > 0.09
    # internal rotation on the right leg: the anterior tibia (+X) turns medially (-Z = left)
    x_in_thigh = qt.rotate(knee_rotation(0.0, 0.0, 0.1, "right"), [1.0, 0.0, 0.0])
    assert x_in_thigh[2] < -0.09


def test_left_leg_is_mirror_of_right():
    # mirroring through the sagittal plane (z → -z) maps a right knee rotation to the left knee's
    m = np.diag([1.0, 1.0, -1.0])
    q_right = knee_rotation(0.7, 0.05, 0.12, "right")
    r_left = m @ qt.to_matrix(q_right) @ m
    got = knee_angles(qt.from_matrix(r_left), "left")
    assert np.allclose(got, (0.7, 0.05, 0.12), atol=1e-12)


def test_jacobian_matches_finite_rotation():
    q = knee_rotation(1.0, 0.05, -0.1, "right")
    jac = knee_angles_jacobian(q, "right")
    d = np.array([1e-4, -2e-4, 3e-4])
    lin = np.array(knee_angles(q, "right")) + jac @ d
    got = np.array(knee_angles(qt.multiply(q, qt.from_rotvec(d)), "right"))
    assert np.allclose(lin, got, atol=1e-7)


@pytest.mark.parametrize("side", ["right", "left"])
def test_closed_form_jacobian_equals_central_differences(side):
    rng = np.random.default_rng(7)
    n = 500
    q = knee_rotation(rng.uniform(-0.3, 2.6, n), rng.uniform(-0.5, 0.5, n), rng.uniform(-0.8, 0.8, n), side)
    np.testing.assert_allclose(knee_angles_jacobian(q, side), knee_angles_jacobian_numeric(q, side), atol=1e-8)


def test_segment_frame_axes():
    axis = np.array([0.3, -0.2, 0.9])
    up = np.array([0.1, 1.0, 0.2])
    q = segment_frame(axis, up)
    r = qt.to_matrix(q)
    assert np.allclose(r[:, 2], axis / np.linalg.norm(axis))
    assert np.dot(r[:, 1], up) > 0 and abs(np.dot(r[:, 1], r[:, 2])) < 1e-12
    assert np.isclose(np.linalg.det(r), 1.0)
