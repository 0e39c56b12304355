"""Kinematics of one AUV, eqs. (1)-(2) of the paper (SPEC section 1).

``eta = [x, y, z, phi, theta, psi]`` (NED position, ZYX Euler angles) and
``nu = [u, v, w, p, q, r]`` (body velocities). The paper writes ``R_B^I`` for
both directions; here ``R`` maps body to earth (``eta1_dot = R nu1``) and
``R.T`` earth to body.

Every function takes and returns CasADi SX/MX (or anything ``ca`` accepts,
including NumPy arrays, in which case the result is a ``ca.DM``).
"""

import casadi as ca
import numpy as np

from .errors import PitchSingularityError

__all__ = ["PITCH_LIMIT", "skew", "rotation", "euler_T", "euler_T_inv", "J",
           "check_pitch"]

#: Largest admissible ``|theta|`` (rad): ``det T = cos(theta)`` vanishes at pi/2.
PITCH_LIMIT = np.pi / 2 - 1e-3


def skew(a):
    """Cross-product matrix: ``skew(a) @ b = a x b``.

    Parameters
    ----------
    a : array-like or casadi expression, shape (3,)
    """
    return ca.vertcat(
        ca.horzcat(0, -a[2], a[1]),
        ca.horzcat(a[2], 0, -a[0]),
        ca.horzcat(-a[1], a[0], 0),
    )


def rotation(eta2):
    """Body-to-earth rotation ``R = Rz(psi) Ry(theta) Rx(phi)`` (SPEC section 1).

    Parameters
    ----------
    eta2 : shape (3,)
        ``[phi, theta, psi]`` in rad.

    Returns
    -------
    R : shape (3, 3)
        ``eta1_dot = R @ nu1``.
    """
    phi, theta, psi = eta2[0], eta2[1], eta2[2]
    cph, sph = ca.cos(phi), ca.sin(phi)
    cth, sth = ca.cos(theta), ca.sin(theta)
    cps, sps = ca.cos(psi), ca.sin(psi)
    Rx = ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, cph, -sph), ca.horzcat(0, sph, cph))
    Ry = ca.vertcat(ca.horzcat(cth, 0, sth), ca.horzcat(0, 1, 0), ca.horzcat(-sth, 0, cth))
    Rz = ca.vertcat(ca.horzcat(cps, -sps, 0), ca.horzcat(sps, cps, 0), ca.horzcat(0, 0, 1))
    return ca.mtimes([Rz, Ry, Rx])


def euler_T(eta2):
    """The matrix ``T(eta2)`` of eq. (2): ``nu2 = T @ eta2_dot``.

    ``det T = cos(theta)``; see `check_pitch`.
    """
    phi, theta = eta2[0], eta2[1]
    cph, sph = ca.cos(phi), ca.sin(phi)
    cth, sth = ca.cos(theta), ca.sin(theta)
    return ca.vertcat(
        ca.horzcat(1, 0, -sth),
        ca.horzcat(0, cph, cth * sph),
        ca.horzcat(0, -sph, cth * cph),
    )


def euler_T_inv(eta2):
    """``T(eta2)^{-1}``, the Euler-rate matrix: ``eta2_dot = T^{-1} @ nu2``.

    Closed form of the inverse of eq. (2) (Fossen's ``T_Theta``); defined for
    ``cos(theta) != 0``. Tests check ``T @ T_inv = I``.
    """
    phi, theta = eta2[0], eta2[1]
    cph, sph = ca.cos(phi), ca.sin(phi)
    cth, tth = ca.cos(theta), ca.tan(theta)
    return ca.vertcat(
        ca.horzcat(1, sph * tth, cph * tth),
        ca.horzcat(0, cph, -sph),
        ca.horzcat(0, sph / cth, cph / cth),
    )


def J(eta):
    """Kinematic transformation of eq. (1): ``eta_dot = J(eta) @ nu``.

    Parameters
    ----------
    eta : shape (6,)

    Returns
    -------
    J : shape (6, 6)
        ``blkdiag(R(eta2), T(eta2)^{-1})``.
    """
    eta2 = eta[3:6]
    return ca.diagcat(rotation(eta2), euler_T_inv(eta2))


def check_pitch(theta, what="theta"):
    """Reject a pitch angle at or beyond the singularity of ``T``.

    Parameters
    ----------
    theta : float or array-like
        Pitch angle(s) in rad.
    what : str
        Name used in the error message.

    Raises
    ------
    PitchSingularityError
        If any ``|theta| >= pi/2 - 1e-3`` (or is not finite).
    """
    th = np.asarray(theta, dtype=float)
    bad = ~np.isfinite(th) | (np.abs(th) >= PITCH_LIMIT)
    if np.any(bad):
        value = float(th.flat[int(np.argmax(bad))])
        raise PitchSingularityError(
            f"{what} = {value!r}: pitch must satisfy |theta| < pi/2 - 1e-3 "
            f"(T(eta2) of eq. (2) is singular at +-pi/2)")
