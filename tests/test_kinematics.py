"""Eqs. (1)-(2): R in SO(3), T and its inverse, the pitch singularity."""

import numpy as np
import pytest

from auvsym.errors import PitchSingularityError
from auvsym.kinematics import J, PITCH_LIMIT, check_pitch, euler_T, euler_T_inv, rotation

rng = np.random.default_rng(11)
ANGLES = [rng.uniform([-np.pi, -1.5, -np.pi], [np.pi, 1.5, np.pi]) for _ in range(20)]


def euler_rate_matrix(phi, theta):
    """Textbook ZYX Euler-rate matrix (Fossen 2011, eq. 2.41), written out here
    independently of the module."""
    s, c, t = np.sin, np.cos, np.tan
    return np.array([[1, s(phi) * t(theta), c(phi) * t(theta)],
                     [0, c(phi), -s(phi)],
                     [0, s(phi) / c(theta), c(phi) / c(theta)]])


@pytest.mark.parametrize("eta2", ANGLES)
def test_rotation_is_in_SO3(eta2):
    R = np.array(rotation(eta2))
    # 1e-14: a product of three rotations costs a few ulps per entry
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
    assert abs(np.linalg.det(R) - 1) < 1e-14


@pytest.mark.parametrize("eta2", ANGLES)
def test_rotation_matches_elementary_rotations(eta2):
    phi, theta, psi = eta2
    Rx = np.array([[1, 0, 0], [0, np.cos(phi), -np.sin(phi)], [0, np.sin(phi), np.cos(phi)]])
    Ry = np.array([[np.cos(theta), 0, np.sin(theta)], [0, 1, 0], [-np.sin(theta), 0, np.cos(theta)]])
    Rz = np.array([[np.cos(psi), -np.sin(psi), 0], [np.sin(psi), np.cos(psi), 0], [0, 0, 1]])
    np.testing.assert_allclose(np.array(rotation(eta2)), Rz @ Ry @ Rx, atol=1e-15)


@pytest.mark.parametrize("eta2", ANGLES)
def test_T_times_inverse_is_identity(eta2):
    T, Ti = np.array(euler_T(eta2)), np.array(euler_T_inv(eta2))
    # |theta| <= 1.5: cond(T) <= 1/cos(1.5) ~ 14, so 1e-13 is a few ulps times cond
    np.testing.assert_allclose(T @ Ti, np.eye(3), atol=1e-13)
    np.testing.assert_allclose(Ti, euler_rate_matrix(eta2[0], eta2[1]), rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("eta2", ANGLES[:5])
def test_J_is_block_diagonal(eta2):
    eta = np.r_[1.0, 2.0, 3.0, eta2]
    Jn = np.array(J(eta))
    np.testing.assert_allclose(Jn[:3, :3], np.array(rotation(eta2)), atol=1e-15)
    np.testing.assert_allclose(Jn[3:, 3:], np.array(euler_T_inv(eta2)), atol=1e-15)
    assert not Jn[:3, 3:].any() and not Jn[3:, :3].any()


def test_det_T_is_cos_theta():
    for theta in np.linspace(-1.5, 1.5, 7):
        assert abs(np.linalg.det(np.array(euler_T([0.3, theta, 0.1]))) - np.cos(theta)) < 1e-15


@pytest.mark.parametrize("theta", [np.pi / 2, -np.pi / 2, PITCH_LIMIT, 2.0, np.nan])
def test_pitch_singularity_rejected(theta):
    with pytest.raises(PitchSingularityError, match="pitch"):
        check_pitch(theta)


def test_pitch_just_inside_accepted():
    check_pitch([0.0, np.nextafter(PITCH_LIMIT, 0), -1.0])
