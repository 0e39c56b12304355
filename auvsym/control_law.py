"""The backstepping control law of the paper, eqs. (12)-(18), (23), (31), (40), (49).

One AUV's controller as a named ``ca.Function`` with exactly the interface of
SPEC section 6 (the C export has the same one):

inputs ``eta(6), nu(6), consensus(3), consensus_rate(3), ref(9), att_ref(9),
offset(3), gains(6)`` with ``gains = [k_e1, k_e2, k_ev, epsilon, delta,
tau_min]``; outputs ``tau(6), e_v(6), alpha(6)``.

Departures from the printed paper (SPEC section 6):

* ``alpha_v1 = R^T (...)``: the paper writes ``R_B^I`` for the earth-to-body
  map too.
* ``alpha_dot`` is the exact derivative of ``alpha`` along ``eta_dot = J nu``,
  the reference derivatives and ``consensus_rate`` (``ca.jtimes``). Under the
  logarithmic quantizer the consensus term is piecewise constant
  (``consensus_rate = 0``) and jumps at switches, so ``alpha`` is
  discontinuous there -- a gap in the paper's backstepping argument.
* ``tau`` appears on both sides of eq. (49) (and (36)); it is solved exactly
  for each channel: ``tau_k (1 + delta tanh(e_vk tau_k / epsilon)) = A_k``.
"""

import functools

import casadi as ca
import numpy as np

from .errors import InadmissibleError
from .kinematics import J, euler_T, euler_T_inv, rotation

__all__ = ["X_STAR", "DELTA_MAX", "NEWTON_ITERATIONS", "INPUTS", "OUTPUTS",
           "control_law", "controller_function", "controller_symbols", "solve_tau",
           "check_delta"]


def _x_star():
    x = 1.2
    for _ in range(50):  # Newton on x tanh x - 1 = 0 (converges from 1.2)
        th = np.tanh(x)
        x -= (x * th - 1) / (th + x * (1 - th * th))
    return x


#: Root of ``x tanh x = 1`` (1.19967864...).
X_STAR = _x_star()
#: ``1 / X_STAR = 0.833557``: eq. (49) has a unique solution iff ``delta < DELTA_MAX``.
DELTA_MAX = 1.0 / X_STAR
#: Fixed Newton iterations of `solve_tau`: 10 reach 6e-16 relative residual
#: over delta in [0, 0.8335] on 2e6 extreme samples (8 leave 6e-12 near the
#: limit; tests check 1e-12 on every call).
NEWTON_ITERATIONS = 10

#: (name, size, unit, meaning) of the controller inputs, SPEC section 6.
INPUTS = (
    ("eta", 6, "m, rad", "own pose [x, y, z, phi, theta, psi] (NED, ZYX Euler)"),
    ("nu", 6, "m/s, rad/s", "own body velocity [u, v, w, p, q, r]"),
    ("consensus", 3, "m", "sum_j a_ij Q(e1i - e1j) from quantized relative measurements"),
    ("consensus_rate", 3, "m/s", "time derivative of consensus (0 under the logarithmic quantizer)"),
    ("ref", 9, "m, m/s, m/s^2", "[eta1d, eta1d_dot, eta1d_ddot] (or observer estimates)"),
    ("att_ref", 9, "rad, rad/s, rad/s^2", "[eta2d, eta2d_dot, eta2d_ddot]"),
    ("offset", 3, "m", "formation offset d_i"),
    ("gains", 6, "-", "[k_e1, k_e2, k_ev, epsilon, delta, tau_min]"),
)
#: (name, size, unit, meaning) of the controller outputs.
OUTPUTS = (
    ("tau", 6, "N, N m", "commanded generalized force, eq. (49), before the hysteresis quantizer"),
    ("e_v", 6, "m/s, rad/s", "velocity error nu - alpha, eqs. (14)-(15)"),
    ("alpha", 6, "m/s, rad/s", "virtual control [alpha_v1, alpha_v2], eqs. (18)/(23), (31)"),
)


def check_delta(delta):
    """Reject ``delta`` outside ``[0, DELTA_MAX)`` (uniqueness of eq. (49))."""
    if not (0 <= delta < DELTA_MAX):
        raise InadmissibleError(
            f"delta = {delta!r}: eq. (49) has a unique solution tau only for "
            f"0 <= delta < 1/x* = {DELTA_MAX:.6f} (x* tanh x* = 1)")


def solve_tau(A, e_v, epsilon, delta, iterations=NEWTON_ITERATIONS):
    """Solve ``tau_k (1 + delta tanh(e_vk tau_k / epsilon)) = A_k`` elementwise.

    With ``b = A e_v / epsilon`` and ``y = |e_v tau / epsilon|`` the equation
    is ``y (1 + s delta tanh y) = |b|``, ``s = sign(b)``: strictly increasing
    in ``y >= 0`` for ``delta < DELTA_MAX``, with the root bracketed by
    ``[|b|/(1+delta), |b|/(1-delta)]``. A fixed number of bracketed Newton
    steps from the asymptotic guess ``|b|/(1 + s delta tanh(|b|/(1+s delta)))``
    (bisection when a step leaves the bracket) gives ``y``; then
    ``tau = A y / |b|`` (``tau = A`` when ``b = 0``). Branch-free, so it
    generates C.

    Parameters
    ----------
    A, e_v : casadi SX, shape (6,)
    epsilon, delta : scalar expressions

    Returns
    -------
    tau : casadi SX, shape (6,)
    """
    # reciprocals of the scalars once, so the six channels multiply (divisions
    # are as dear as tanh in the generated C)
    r_plus, r_minus = 1 / (1 + delta), 1 / (1 - delta)
    b = A * e_v * (1 / epsilon)
    s = ca.if_else(b < 0, -1, 1)
    bb = ca.fabs(b)
    lo, hi = bb * r_plus, bb * r_minus
    y = bb / (1 + s * delta * ca.tanh(bb * ca.if_else(b < 0, r_minus, r_plus)))
    y = ca.fmin(ca.fmax(y, lo), hi)
    for _ in range(iterations):
        th = ca.tanh(y)
        f = y * (1 + s * delta * th) - bb
        fp = 1 + s * delta * (th + y * (1 - th * th))
        lo = ca.if_else(f < 0, y, lo)
        hi = ca.if_else(f > 0, y, hi)
        y_newton = y - f / fp
        inside = ca.logic_and(y_newton > lo, y_newton < hi)
        y = ca.if_else(f == 0, y, ca.if_else(inside, y_newton, 0.5 * (lo + hi)))
    ratio = ca.if_else(bb > 0, y / ca.fmax(bb, 1e-300), 1)
    return A * ratio


def control_law(vehicle, eta, nu, consensus, consensus_rate, ref, att_ref, offset, gains,
                iterations=NEWTON_ITERATIONS):
    """Symbolic control law of one AUV (SPEC section 6).

    All arguments but `vehicle` must be SX symbols (or vertcats of SX
    symbols) of the sizes of `INPUTS`; ``alpha_dot`` is formed with
    ``ca.jtimes`` with respect to them.

    Returns
    -------
    dict of casadi.SX
        ``tau, e_v, alpha, alpha_dot, e1, e2, Xi, A`` (``A`` is the right-hand
        side of eq. (49) before the ``delta`` term).
    """
    k_e1, k_e2, k_ev, epsilon, delta, tau_min = (gains[i] for i in range(6))
    eta1, eta2 = eta[0:3], eta[3:6]
    eta1d, eta1d_dot = ref[0:3], ref[3:6]
    eta2d, eta2d_dot = att_ref[0:3], att_ref[3:6]
    R, T = rotation(eta2), euler_T(eta2)

    e1 = eta1 - eta1d - offset                                       # (12)
    e2 = eta2 - eta2d                                                # (13)
    alpha_v1 = ca.mtimes(R.T, -k_e1 * e1 - consensus + eta1d_dot)    # (18), (23)
    alpha_v2 = ca.mtimes(T, -k_e2 * e2 + eta2d_dot)                  # (31)
    alpha = ca.vertcat(alpha_v1, alpha_v2)
    e_v = nu - alpha                                                 # (14)-(15)

    z = ca.vertcat(eta, consensus, ref[0:6], att_ref[0:6])
    z_dot = ca.vertcat(ca.mtimes(J(eta), nu), consensus_rate, ref[3:9], att_ref[3:9])
    alpha_dot = ca.jtimes(alpha, z, z_dot)

    Xi = ca.vertcat(ca.mtimes(R.T, consensus), ca.mtimes(euler_T_inv(eta2).T, e2))  # (40)
    M = ca.DM(vehicle.M)
    A = (ca.mtimes(M, alpha_dot) + ca.mtimes(vehicle.C(nu), nu) + ca.mtimes(vehicle.D(nu), nu)
         + vehicle.g(eta) - Xi - k_ev * e_v - tau_min * ca.tanh(e_v * (1 / epsilon)))
    tau = solve_tau(A, e_v, epsilon, delta, iterations)              # (49)
    return {"tau": tau, "e_v": e_v, "alpha": alpha, "alpha_dot": alpha_dot,
            "e1": e1, "e2": e2, "Xi": Xi, "A": A}


def controller_symbols():
    """Fresh SX symbols for the controller inputs, in `INPUTS` order."""
    return [ca.SX.sym(name, size) for name, size, _, _ in INPUTS]


@functools.lru_cache(maxsize=None)
def controller_function(vehicle, name="auvsym_controller"):
    """The controller of one AUV of type `vehicle` as a named ``ca.Function``.

    Inputs and outputs are exactly `INPUTS` and `OUTPUTS`. The vehicle
    parameters are compiled in; gains are runtime inputs.
    """
    syms = controller_symbols()
    out = control_law(vehicle, *syms)
    # common subexpressions (the rotation and Euler matrices built for alpha and
    # again inside J(eta) for alpha_dot) computed once: fewer VM instructions
    return ca.Function(name, syms, ca.cse([out[n] for n, *_ in OUTPUTS]),
                       [n for n, *_ in INPUTS], [n for n, *_ in OUTPUTS])
