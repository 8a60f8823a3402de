"""Quaternion and rotation helpers against scipy's Rotation and basic identities."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from aerial_mobility import math_utils as mu


def random_quaternions(n, seed=0):
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_R_of_q_matches_scipy_and_is_a_rotation():
    q = random_quaternions(200)
    R = mu.quat_to_R(q)
    np.testing.assert_allclose(R, Rotation.from_quat(q, scalar_first=True).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    for qi, Ri in zip(q[:20], R[:20]):                     # single-item path, same numbers
        np.testing.assert_allclose(mu.quat_to_R(qi), Ri, atol=1e-15)


def test_multiply_matches_scipy_composition():
    q1, q2 = random_quaternions(50, 1), random_quaternions(50, 2)
    product = mu.quat_multiply(q1, q2)
    scipy_product = (Rotation.from_quat(q1, scalar_first=True)
                     * Rotation.from_quat(q2, scalar_first=True)).as_quat(scalar_first=True)
    # q and -q are the same rotation
    sign = np.sign(np.sum(product * scipy_product, axis=1, keepdims=True))
    np.testing.assert_allclose(product, sign * scipy_product, atol=1e-12)
    np.testing.assert_allclose(mu.quat_multiply(q1[0], q2[0]), product[0], atol=1e-15)


def test_conjugate_inverts_and_rotate_matches_matrix():
    q = random_quaternions(10, 3)
    np.testing.assert_allclose(mu.quat_multiply(q, mu.quat_conjugate(q)),
                               np.tile([1.0, 0, 0, 0], (10, 1)), atol=1e-12)
    v = np.random.default_rng(4).normal(size=(10, 3))
    np.testing.assert_allclose(mu.quat_rotate(q, v),
                               Rotation.from_quat(q, scalar_first=True).apply(v), atol=1e-12)


def test_exp_of_zero_is_identity_and_exp_is_unit():
    np.testing.assert_array_equal(mu.quat_exp(np.zeros(3)), [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(mu.quat_exp(np.zeros((2, 3))), [[1.0, 0, 0, 0]] * 2)
    v = np.array([0.3, -0.2, 0.9])
    e = mu.quat_exp(v)
    assert np.linalg.norm(e) == pytest.approx(1.0, abs=1e-15)
    # exp([0, v]) is the rotation by 2|v| about v/|v|
    np.testing.assert_allclose(mu.quat_to_R(e), Rotation.from_rotvec(2 * v).as_matrix(), atol=1e-12)


def test_integration_keeps_unit_norm_and_follows_body_rates():
    q = np.array([1.0, 0.0, 0.0, 0.0])
    omega = np.array([0.0, 0.0, 1.0])                     # 1 rad/s about body z
    for _ in range(1000):
        q = mu.quat_integrate(q, omega, 0.001)
        assert abs(np.linalg.norm(q) - 1.0) < 1e-12
    np.testing.assert_allclose(mu.R_to_euler_rpy(mu.quat_to_R(q)), [0, 0, 1.0], atol=1e-9)
    # right multiplication: a body rate after a 90-degree yaw turns about the *body* x axis
    q_yawed = Rotation.from_euler("z", 90, degrees=True).as_quat(scalar_first=True)
    q_next = mu.quat_integrate(q_yawed, np.array([0.1, 0, 0]), 1.0)
    expected = (Rotation.from_quat(q_yawed, scalar_first=True)
                * Rotation.from_rotvec([0.1, 0, 0])).as_matrix()
    np.testing.assert_allclose(mu.quat_to_R(q_next), expected, atol=1e-12)


def test_euler_hat_vee_rot_z_axis_angle():
    R = Rotation.from_quat(random_quaternions(30, 5), scalar_first=True).as_matrix()
    np.testing.assert_allclose(mu.R_to_euler_rpy(R), Rotation.from_matrix(R).as_euler("xyz"),
                               atol=1e-10)
    a, b = np.array([1.0, -2.0, 0.5]), np.array([0.3, 0.1, -1.0])
    np.testing.assert_allclose(mu.hat(a) @ b, np.cross(a, b), atol=1e-15)
    np.testing.assert_allclose(mu.cross(a, b), np.cross(a, b), atol=1e-15)
    np.testing.assert_allclose(mu.vee(mu.hat(a)), a)
    np.testing.assert_allclose(mu.rot_z(0.7), Rotation.from_euler("z", 0.7).as_matrix(), atol=1e-15)
    axis = np.array([1.0, 2.0, 2.0]) / 3.0
    np.testing.assert_allclose(mu.axis_angle_to_R(axis, 0.4),
                               Rotation.from_rotvec(0.4 * axis).as_matrix(), atol=1e-12)
