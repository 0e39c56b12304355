"""Plausible slips in the control law, written the way a user writes a
controller (README, "Your own controller"): the paper's law built from
auvsym's model, with one edit each. `law(vehicle, None)` is the exact law."""

import casadi as ca

from auvsym.control_law import GAIN, INPUTS, OUTPUTS, controller_symbols, solve_tau, virtual_control
from auvsym.kinematics import J, euler_T, euler_T_inv, rotation

#: mutation -> what it gets wrong
MUTATIONS = {
    "no-M-alpha-dot": "A omits the M alpha_dot term",
    "no-coriolis": "A omits C(nu) nu",
    "no-damping": "A omits D(nu) nu",
    "no-restoring": "A omits g(eta)",
    "xi-sign": "+Xi instead of -Xi in A",
    "xi-frame": "Xi with R instead of R^T (earth-frame consensus)",
    "alpha-frame": "alpha_v1 with R instead of R^T",
    "k-ev-sign": "+k_ev e_v instead of -k_ev e_v",
    "k-ev-gain": "k_ev / 100 in A (a wrong gain index or unit)",
    "alpha-dot-frozen": "alpha_dot taken with eta frozen (only the reference moves)",
    "xi-attitude-T": "Xi's attitude part with T^T instead of T^-T",
    "offset-ignored": "e1 without the formation offset d_i in alpha",
    "consensus-sign": "+consensus instead of -consensus in alpha_v1",
    "alpha-T-inverse": "alpha_v2 with T^-1 instead of T",
    "tau-equals-A": "tau = A: eq. (49)'s delta term ignored",
    "robust-sign": "+tau_min tanh(e_v / eps) instead of -",
}


def law(vehicle, mutation=None, name="user_law"):
    """The control law of SPEC section 6 for `vehicle`, with `mutation`
    (a key of `MUTATIONS`) applied, as a Function with the interface."""
    eta, nu, c, c_rate, ref, att, d, gains = syms = controller_symbols()
    eta2 = eta[3:6]
    R = rotation(eta2)
    e1, e2, alpha = virtual_control(eta, c, ref, att, d, gains)
    k_e1, k_e2 = gains[GAIN["k_e1"]], gains[GAIN["k_e2"]]
    if mutation == "alpha-frame":
        alpha = ca.vertcat(ca.mtimes(R, -k_e1 * e1 - c + ref[3:6]), alpha[3:6])
    elif mutation == "offset-ignored":
        alpha = ca.vertcat(ca.mtimes(R.T, -k_e1 * (e1 + d) - c + ref[3:6]), alpha[3:6])
    elif mutation == "consensus-sign":
        alpha = ca.vertcat(ca.mtimes(R.T, -k_e1 * e1 + c + ref[3:6]), alpha[3:6])
    elif mutation == "alpha-T-inverse":
        alpha = ca.vertcat(alpha[0:3], ca.mtimes(euler_T_inv(eta2), -k_e2 * e2 + att[3:6]))
    e_v = nu - alpha
    z = ca.vertcat(eta, c, ref[0:6], att[0:6])
    eta_dot = ca.DM.zeros(6) if mutation == "alpha-dot-frozen" else ca.mtimes(J(eta), nu)
    z_dot = ca.vertcat(eta_dot, c_rate, ref[3:9], att[3:9])
    alpha_dot = ca.jtimes(alpha, z, z_dot)
    xi_pos = ca.mtimes(R if mutation == "xi-frame" else R.T, c)
    xi_att = ca.mtimes((euler_T(eta2) if mutation == "xi-attitude-T" else euler_T_inv(eta2)).T, e2)
    Xi = ca.vertcat(xi_pos, xi_att)
    k_ev, eps, delta, tau_min = (gains[GAIN[k]] for k in ("k_ev", "epsilon", "delta", "tau_min"))
    M = ca.DM(vehicle.M)
    terms = {
        "M alpha_dot": 0 if mutation == "no-M-alpha-dot" else ca.mtimes(M, alpha_dot),
        "C nu": 0 if mutation == "no-coriolis" else ca.mtimes(vehicle.C(nu), nu),
        "D nu": 0 if mutation == "no-damping" else ca.mtimes(vehicle.D(nu), nu),
        "g": 0 if mutation == "no-restoring" else vehicle.g(eta),
        "Xi": Xi if mutation == "xi-sign" else -Xi,
        "k_ev": {"k-ev-sign": k_ev * e_v, "k-ev-gain": -k_ev / 100 * e_v}.get(mutation, -k_ev * e_v),
        "robust": (1 if mutation == "robust-sign" else -1) * tau_min * ca.tanh(e_v / eps),
    }
    A = sum(terms.values(), ca.SX.zeros(6))
    tau = A if mutation == "tau-equals-A" else solve_tau(A, e_v, eps, delta)
    return ca.Function(name, syms, [tau, e_v, alpha], [n for n, *_ in INPUTS], [n for n, *_ in OUTPUTS])


def nan_controller_file(path, threshold, value, vehicle=None):
    """Save, at `path`, the paper's law for `vehicle` (default: the
    ``paper-admissible`` vehicle) returning `value` (NaN or inf) on every
    channel wherever ``|e_v|_inf > threshold``: a trusted controller file
    with a broken branch. Returns `path`."""
    from auvsym.control_law import controller_function
    from auvsym.scenario import load_scenario
    vehicle = vehicle or load_scenario("paper-admissible").agents[0].model
    args = controller_symbols()
    tau, e_v, alpha = controller_function(vehicle, name="broken").call(args)
    tau = ca.if_else(ca.norm_inf(e_v) > threshold, ca.DM.ones(6) * value, tau)
    ca.Function("broken", args, [tau, e_v, alpha], [n for n, *_ in INPUTS], [n for n, *_ in OUTPUTS]).save(str(path))
    return path
