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

__all__ = ["X_STAR", "DELTA_MAX", "SOLVE_ITERATIONS", "GAINS", "GAIN", "INPUTS", "OUTPUTS",
           "control_law", "virtual_control", "controller_function", "controller_symbols", "operation_count", "solve_tau",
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
#: ``sech^2 x* = 1 - 1/x*^2``: with ``x* tanh x* = 1`` the Taylor coefficients
#: of ``y (1 - delta tanh y)`` at its inflection point ``x*`` are rational in it.
SECH2_X_STAR = 1.0 - 1.0 / X_STAR ** 2
#: Fixed Halley iterations of `solve_tau`. From its clipped initial guess,
#: 3 reach a relative residual of 2.6e-15 at worst over ``0 <= delta <
#: DELTA_MAX`` and ``|b|`` from 1e-300 to 1e300 (a 2-D grid of 1.9e7 points,
#: densest at the inflection, and an adversarial search); 2 leave 2.6e-5.
#: `tests/test_control_law.py` checks the 1e-12 of SPEC section 6.
SOLVE_ITERATIONS = 3
#: What the Halley step adds to its denominator, per precision of the C: the
#: smallest positive normal number of the type. It only turns 0/0 into a zero
#: step; 1e-300 rounds to 0 in float, so single precision takes float's own.
ZERO_GUARD = {"double": 1e-300, "single": 2.0 ** -126}
#: ``delta`` above which the cubic guess is considered (below it the
#: asymptotic guess is good everywhere), and the half-width in ``y`` of the
#: window around ``x*`` where it replaces the asymptotic one.
CUBIC_GUESS_DELTA = 0.4
CUBIC_GUESS_WINDOW = 2.0

#: The layout of the controller input ``gains`` (SPEC section 6): the one
#: place that fixes its order. `GAIN` maps a name to its index.
GAINS = ("k_e1", "k_e2", "k_ev", "epsilon", "delta", "tau_min")
GAIN = {name: k for k, name in enumerate(GAINS)}
#: (name, size, unit, meaning) of the controller inputs, SPEC section 6.
INPUTS = (
    ("eta", 6, "m, rad", "own pose [x, y, z, phi, theta, psi] (NED, ZYX Euler)"),
    ("nu", 6, "m/s, rad/s", "own body velocity [u, v, w, p, q, r]"),
    ("consensus", 3, "m", "sum_j a_ij Q(e1i - e1j) from quantized relative measurements"),
    ("consensus_rate", 3, "m/s", "time derivative of consensus (0 under the logarithmic quantizer)"),
    ("ref", 9, "m, m/s, m/s^2", "[eta1d, eta1d_dot, eta1d_ddot] (or observer estimates)"),
    ("att_ref", 9, "rad, rad/s, rad/s^2", "[eta2d, eta2d_dot, eta2d_ddot]"),
    ("offset", 3, "m", "formation offset d_i"),
    ("gains", len(GAINS), "-", f"[{', '.join(GAINS)}]"),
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


@functools.lru_cache(maxsize=None)
def _tau_stages(n, guard=ZERO_GUARD["double"]):
    """The solve of eq. (49) on ``n`` channels as SX Functions, in call order.

    Each batch of library calls (the cubic guess's ``log`` and ``exp``, the
    ``tanh`` of each step) is a stage of its own, so the generated C issues the
    ``n`` independent calls back to back instead of one channel's whole chain
    after another (measured: a controller call 11 % faster). Called on SX the
    stages inline into one expression: the same arithmetic, bit for bit.
    """
    v = lambda name: ca.SX.sym(name, n)
    A, e_v, y, th, bb, sd, u2 = (v(k) for k in ("A", "e_v", "y", "tanh", "bb", "sd", "u2"))
    arg_p = v("cardano_arg")
    epsilon, delta = ca.SX.sym("epsilon"), ca.SX.sym("delta")
    # reciprocals of the scalars once, so the channels multiply (a division
    # has several times the latency of a multiplication)
    r_plus, r_minus = 1 / (1 + delta), 1 / (1 - delta)
    p = 1 - delta * X_STAR                       # psi'(x*), s = -1
    q = delta * (X_STAR * SECH2_X_STAR / 3)      # psi'''(x*) / 6, s = -1
    stages = {}

    b = A * e_v * (1 / epsilon)
    neg = b < 0
    abs_b = ca.fabs(b)
    h = ca.fabs(abs_b - (X_STAR - delta)) * (0.5 / q)
    stages["setup"] = ca.Function(
        "tau_setup", [A, e_v, epsilon, delta],
        ca.cse([abs_b, ca.if_else(neg, -delta, delta), h + ca.sqrt(h * h + (p * (1 / (3 * q))) ** 3)]),
        ["A", "e_v", "epsilon", "delta"], ["bb", "sd", "cardano_arg"])
    stages["guess_calls"] = ca.Function(
        # u^2 = arg^(2/3) as exp(2/3 log arg): 1.5 times faster than pow in
        # glibc, and a guess needs no last-bit accuracy (arg = 0 gives 0)
        "tau_guess_calls", [arg_p], [ca.exp(ca.log(arg_p) * (2 / 3))],
        ["cardano_arg"], ["u2"])

    lo, hi = bb * r_plus, bb * r_minus
    # the asymptotic guess with the Pade [3/2] approximant of tanh, which is 1
    # at x = 3 (within 2 % of tanh; a library tanh here cost 4 to 8 % of the call)
    x = bb * ca.if_else(sd < 0, r_minus, r_plus)
    x2 = x * x
    y_asym = bb / (1 + sd * ca.if_else(x < 3, x * (27 + x2) / (27 + 9 * x2), 1))
    r = bb - (X_STAR - delta)
    a = ca.fabs(r)
    e = a * u2 / ((q * u2 + p * (1 / 3)) * u2 + p * p * (1 / (9 * q)))
    y_cubic = X_STAR + ca.if_else(r < 0, -e, e)
    w = CUBIC_GUESS_WINDOW
    use_cubic = ca.logic_and(ca.logic_and(sd < 0, delta > CUBIC_GUESS_DELTA), a < p * w + q * w ** 3)
    stages["guess"] = ca.Function(
        "tau_guess", [bb, sd, u2, delta],
        [ca.fmin(ca.fmax(ca.if_else(use_cubic, y_cubic, y_asym), lo), hi)],
        ["bb", "sd", "u2", "delta"], ["y"])

    stages["tanh"] = ca.Function("tau_tanh", [y], [ca.tanh(y)], ["y"], ["tanh"])
    sech2 = 1 - th * th
    f = y * (1 + sd * th) - bb
    fp = 1 + sd * (th + y * sech2)
    fpp = 2 * sd * sech2 * (1 - y * th)
    # 2 fp^2 - f fpp >= 1.67 fp^2 > 0 on every iterate of the tests' grid; the
    # guard (1e-300 in double) only turns 0/0 (f = fp = 0: delta within an
    # ulp of DELTA_MAX and y exactly x*) into a zero step
    stages["halley"] = ca.Function(
        "tau_halley", [y, th, bb, sd], [y - 2 * f * fp / (2 * fp * fp - f * fpp + guard)],
        ["y", "tanh", "bb", "sd"], ["y_next"])
    # b = 0: tau = A (the unselected 0/0 is masked, in C as in the VM)
    stages["tau"] = ca.Function("tau_scale", [A, y, bb], [A * ca.if_else(bb > 0, y / bb, 1)],
                                ["A", "y", "bb"], ["tau"])
    return stages


def solve_tau(A, e_v, epsilon, delta, iterations=SOLVE_ITERATIONS, precision="double"):
    """Solve ``tau_k (1 + delta tanh(e_vk tau_k / epsilon)) = A_k`` elementwise.

    With ``b = A e_v / epsilon``, ``s = sign(b)`` and ``y = |e_v tau / epsilon|``
    the equation is ``psi(y) = y (1 + s delta tanh y) = |b|``: strictly
    increasing in ``y >= 0`` for ``delta < DELTA_MAX``, with the root bracketed
    by ``[|b|/(1+delta), |b|/(1-delta)]``. Then ``tau = A y / |b|`` (``tau = A``
    when ``b = 0``).

    The hard case is ``s = -1`` with ``delta`` near ``DELTA_MAX``: ``psi`` has
    its inflection at ``x*`` (for every ``delta``), where ``psi'(x*) = 1 -
    delta x*`` tends to 0 and the root becomes nearly triple, so Newton's
    method crawls there (10 bracketed Newton steps from the asymptotic guess
    left a residual of 7e-4). Two initial guesses cover the range:

    * asymptotic, ``|b| / (1 + s delta tanh(|b| / (1 + s delta)))``: exact as
      ``y -> 0`` and ``y -> oo``, with a Pade approximant for this ``tanh``;
    * cubic, for ``s = -1`` and ``delta > CUBIC_GUESS_DELTA`` within
      `CUBIC_GUESS_WINDOW` of ``x*``: the root of the Taylor model ``psi(x*) +
      p e + q e^3`` (``psi(x*) = x* - delta``, ``p = 1 - delta x*``, ``q =
      delta x* sech^2(x*) / 3``), by Cardano's formula in the cancellation-free
      form ``e = r / (q u^2 + p/3 + p^2 / (9 q u^2))``.

    The guess is clipped to the bracket, then `iterations` Halley steps follow
    (third order; ``psi''`` costs no extra transcendental). A bisection
    safeguard never triggered from these guesses, on the grid or in the
    adversarial search, and took 40 % of a step's operations, so there is
    none; the tests check the residual where it is hardest. Branch-free, so
    it generates C.

    Parameters
    ----------
    A, e_v : casadi SX or MX, shape (n,)
    epsilon, delta : scalar expressions
    precision : {"double", "single"}
        The C type the stages are generated for (`ZERO_GUARD`).

    Returns
    -------
    tau : same type as `A`, shape (n,)
    """
    st = _tau_stages(A.numel(), ZERO_GUARD[precision])
    bb, sd, cardano_arg = st["setup"](A, e_v, epsilon, delta)
    y = st["guess"](bb, sd, st["guess_calls"](cardano_arg), delta)
    for _ in range(iterations):
        y = st["halley"](y, st["tanh"](y), bb, sd)
    return st["tau"](A, y, bb)


def virtual_control(eta, consensus, ref, att_ref, offset, gains):
    """The errors and the virtual control of one AUV: ``(e1, e2, alpha)``,
    eqs. (12), (13), (18)/(23) and (31). Independent of the vehicle and of
    ``nu``; `control_law` and the verification's Lyapunov functions (whose
    ``e_v = nu - alpha`` is the paper's, whatever controller is judged) share
    this one definition."""
    k_e1, k_e2 = gains[GAIN["k_e1"]], gains[GAIN["k_e2"]]
    eta2 = eta[3:6]
    e1 = eta[0:3] - ref[0:3] - offset                                # (12)
    e2 = eta2 - att_ref[0:3]                                         # (13)
    alpha_v1 = ca.mtimes(rotation(eta2).T, -k_e1 * e1 - consensus + ref[3:6])  # (18), (23)
    alpha_v2 = ca.mtimes(euler_T(eta2), -k_e2 * e2 + att_ref[3:6])   # (31)
    return e1, e2, ca.vertcat(alpha_v1, alpha_v2)


def control_law(vehicle, eta, nu, consensus, consensus_rate, ref, att_ref, offset, gains,
                iterations=SOLVE_ITERATIONS):
    """Symbolic control law of one AUV (SPEC section 6).

    All arguments but `vehicle` must be SX symbols (or vertcats of SX
    symbols) of the sizes of `INPUTS`; ``alpha_dot`` is formed with
    ``ca.jtimes`` with respect to them.

    Returns
    -------
    dict of casadi.SX
        ``tau, e_v, alpha, alpha_dot, e1, e2, Xi, A`` (``A`` is the right-hand
        side of eq. (49) before the ``delta`` term); no ``tau`` when
        `iterations` is None.
    """
    k_ev, epsilon, delta, tau_min = (gains[GAIN[name]] for name in ("k_ev", "epsilon", "delta", "tau_min"))
    eta2 = eta[3:6]
    R = rotation(eta2)
    e1, e2, alpha = virtual_control(eta, consensus, ref, att_ref, offset, gains)
    e_v = nu - alpha                                                 # (14)-(15)

    z = ca.vertcat(eta, consensus, ref[0:6], att_ref[0:6])
    z_dot = ca.vertcat(ca.mtimes(J(eta), nu), consensus_rate, ref[3:9], att_ref[3:9])
    alpha_dot = ca.jtimes(alpha, z, z_dot)

    Xi = ca.vertcat(ca.mtimes(R.T, consensus), ca.mtimes(euler_T_inv(eta2).T, e2))  # (40)
    M = ca.DM(vehicle.M)
    A = (ca.mtimes(M, alpha_dot) + ca.mtimes(vehicle.C(nu), nu) + ca.mtimes(vehicle.D(nu), nu)
         + vehicle.g(eta) - Xi - k_ev * e_v - tau_min * ca.tanh(e_v * (1 / epsilon)))
    out = {"e_v": e_v, "alpha": alpha, "alpha_dot": alpha_dot, "e1": e1, "e2": e2, "Xi": Xi, "A": A}
    if iterations is not None:
        out["tau"] = solve_tau(A, e_v, epsilon, delta, iterations)   # (49)
    return out


def controller_symbols():
    """Fresh SX symbols for the controller inputs, in `INPUTS` order."""
    return [ca.SX.sym(name, size) for name, size, _, _ in INPUTS]


@functools.lru_cache(maxsize=None)
def controller_function(vehicle, name="auvsym_controller", precision="double"):
    """The controller of one AUV of type `vehicle` as a named ``ca.Function``.

    `precision` is that of the C it is generated as (``"double"`` or
    ``"single"``): it picks the Halley step's `ZERO_GUARD`, the one constant
    of the law that float cannot hold.

    Inputs and outputs are exactly `INPUTS` and `OUTPUTS`. The vehicle
    parameters are compiled in; gains are runtime inputs. An MX Function over
    SX stages: the explicit part (``A``, ``e_v``, ``alpha``), then the stages
    of `solve_tau`. Called on SX it inlines to `control_law`, bit for bit.
    """
    syms = controller_symbols()
    out = control_law(vehicle, *syms, iterations=None)
    # common subexpressions (the rotation and Euler matrices built for alpha and
    # again inside J(eta) for alpha_dot) computed once: fewer VM instructions
    explicit = ca.Function(f"{name}_explicit", syms, ca.cse([out["A"], out["e_v"], out["alpha"]]),
                           [n for n, *_ in INPUTS], ["A", "e_v", "alpha"])
    args = [ca.MX.sym(n, size) for n, size, _, _ in INPUTS]
    A, e_v, alpha = explicit(*args)
    tau = solve_tau(A, e_v, args[7][GAIN["epsilon"]], args[7][GAIN["delta"]], precision=precision)
    return ca.Function(name, args, [tau, e_v, alpha], [n for n, *_ in INPUTS], [n for n, *_ in OUTPUTS])


def operation_count(f, _memo=None):
    """Elementary operations of one evaluation of `f` at most: its SX
    instructions, or for an MX Function those of the SX Functions it calls,
    once per call; a ``Function.conditional`` counts its longest case (one
    runs: the count is the longest path, e.g. the allocation's with every
    step of its iterations). Each Function is counted once (a memo), so
    nested conditionals cost linear time."""
    memo = {} if _memo is None else _memo
    key = hash(f)
    if key not in memo:
        if f.is_a("SXFunction"):
            memo[key] = int(f.n_instructions())
        elif f.class_name() == "Switch":
            memo[key] = max(operation_count(g, memo) for g in f.find_functions(1))
        else:
            memo[key] = sum(operation_count(f.instruction_MX(k).which_function(), memo)
                            for k in range(f.n_instructions()) if f.instruction_MX(k).is_call())
    return memo[key]
