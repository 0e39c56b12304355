"""Claims about the gains and the control law: eq. (28), eq. (45), the
uniqueness and the accuracy of tau in eq. (49)."""

import casadi as ca
import numpy as np
from scipy.optimize import minimize_scalar

from auvsym.control_law import (DELTA_MAX, GAIN, SOLVE_ITERATIONS, X_STAR, control_law, controller_symbols,
                                solve_tau)

from .results import CheckResult
from .samplers import log_uniform, random_direction, signed_log_uniform
from .theorem import TANH_CONSTANT, TANH_CONSTANT_EXACT

__all__ = ["check_eq28", "check_eq28_literal", "check_eq45", "check_tau_unique",
           "check_tau_residual"]

#: Largest admissible relative residual of eq. (49) (SPEC section 6).
TAU_RTOL = 1e-12


def _no_links(check_id, claim, reading):
    """The verdict of a graph condition for a fleet of one: ``n/a``."""
    return CheckResult(check_id, claim, reading, "exact", True, 0, 0, float("nan"), None,
                       "not applicable: a fleet of one has no link (L = 0): lambda_2(L) does not exist and "
                       "eq. (28) bounds a consensus the fleet does not have", applies=False)


def check_eq28(th):
    """Eq. (28) with the algebraic connectivity: ``sigma < (k_e1 + lambda_2)/lambda_max``
    (``n/a`` for a fleet of one)."""
    claim = "eq. (28) (corrected, lambda_2 for lambda_min): sigma < (k_e1 + lambda_2(L)) / lambda_max(L)"
    if th.lambda_max == 0:
        return _no_links("eq28", claim, "corrected")
    holds = th.sigma < th.sigma_max
    return CheckResult(
        "eq28", claim, "corrected", "exact", holds, 0, int(not holds), th.sigma_max - th.sigma,
        None if holds else {"sigma": th.sigma, "sigma_max": th.sigma_max, "l": th.l},
        f"lambda_2 = {th.lambda_2:.6g}, lambda_max = {th.lambda_max:.6g}: sigma_max = {th.sigma_max:.6g}, "
        f"sigma = {th.sigma:g}, l = {th.l:.6g} ({'< 0' if th.l < 0 else '>= 0: Theorem 1 does not apply'})")


def check_eq28_literal(th):
    """Eq. (28) as printed, with ``lambda_min(L) = 0``: ``sigma < k_e1/lambda_max``
    (``n/a`` for a fleet of one)."""
    claim = "eq. (28) as printed: sigma < (k_e1 + lambda_min(L)) / lambda_max(L), lambda_min(L) = 0"
    if th.lambda_max == 0:
        return _no_links("eq28-literal", claim, "printed")
    holds = th.sigma < th.sigma_max_literal
    return CheckResult(
        "eq28-literal", claim, "printed", "exact", holds, 0, int(not holds), th.sigma_max_literal - th.sigma,
        None if holds else {"sigma": th.sigma, "sigma_max_literal": th.sigma_max_literal},
        f"lambda_min(L) = 0 for every graph, so the literal bound is k_e1/lambda_max = "
        f"{th.sigma_max_literal:.6g}; sigma = {th.sigma:g}")


def check_eq45(rng, samples, constant=TANH_CONSTANT):
    """Eq. (45): ``0 <= |rho| - rho tanh(rho/eps) <= constant * eps``.

    Exact part: ``max_x |x| - x tanh x = W(1/e)`` (found numerically and
    compared with the Lambert W value); sampled part over rho, eps.
    """
    res = minimize_scalar(lambda x: -(x - x * np.tanh(x)), bounds=(0, 10), method="bounded",
                          options={"xatol": 1e-12})
    found = -res.fun
    rho = signed_log_uniform(rng, 1e-6, 1e3, samples)
    eps = log_uniform(rng, 1e-4, 1e2, samples)
    gap = np.abs(rho) - rho * np.tanh(rho / eps)
    margin = np.minimum(constant * eps - gap, gap + 1e-15 * np.abs(rho))
    k = int(np.argmin(margin / eps))
    holds = bool(margin.min() >= 0) and found <= constant
    return CheckResult(
        "eq45", f"eq. (45): 0 <= |rho| - rho tanh(rho/eps) <= {constant} eps",
        "paper", "exact", holds, samples, int((margin < 0).sum()) + int(found > constant),
        float(constant - TANH_CONSTANT_EXACT),
        None if holds else {"rho": float(rho[k]), "eps": float(eps[k]), "gap": float(gap[k])},
        f"max_x |x| - x tanh x = {found:.10f} (numeric) = W(1/e) = {TANH_CONSTANT_EXACT:.10f}; "
        f"{constant} is it rounded {'up' if constant >= TANH_CONSTANT_EXACT else 'DOWN'}")


def check_tau_unique(scenario):
    """Eq. (49) has a unique solution iff ``delta < 1/x*`` (``x* tanh x* = 1``)."""
    delta = scenario.delta
    holds = delta < DELTA_MAX
    return CheckResult(
        "tau-unique", "eq. (49) (tau on both sides) has a unique solution: delta < 1/x* = 0.833557",
        "beyond", "exact", holds, 0, int(not holds), DELTA_MAX - delta,
        None if holds else {"delta": delta},
        f"tau_k (1 + delta tanh(e_vk tau_k/eps)) is strictly increasing in tau_k iff "
        f"delta x* < 1, x* = {X_STAR:.8f}; delta = {delta:g}")


def tau_residual_not_applicable(label):
    """tau-residual for a user's controller: ``n/a`` (its eq. (49), if any,
    is inside it; eq54 judges the tau it gives)."""
    return CheckResult("tau-residual", "the exported tau solves eq. (49) with relative residual <= 1e-12",
                       "beyond", "sampled", True, 0, 0, float("nan"), None,
                       f"not applicable: the controller is a user's ({label}); its A of eq. (49) is internal "
                       f"to it, so the residual cannot be formed. eq54 judges the tau it gives.", applies=False)


def check_tau_residual(scenario, rng, samples, iterations=None):
    """The exported tau solves eq. (49) with relative residual <= 1e-12 on samples.

    Two sample sets, half each:

    * controller evaluations with inputs spread over decades (states,
      references, consensus) and the scenario's gains;
    * the dimensionless equation ``y (1 + delta tanh y) = b`` over every
      admissible ``delta`` (the generated C takes ``delta`` at run time): half
      aimed at ``b < 0``, ``delta`` near ``DELTA_MAX`` and ``|b|`` near ``x* -
      delta``, where the root is nearly triple and Newton's method crawls, the
      rest over ``|b|`` in 1e-12..1e12.

    ``iterations`` overrides the solver's step count (tests).
    """
    vehicle = scenario.agents[0].model
    syms = controller_symbols()
    kw = {} if iterations is None else {"iterations": iterations}
    out = control_law(vehicle, *syms, **kw)
    f = ca.Function("law", syms, [out["tau"], out["e_v"], out["A"]])
    n = max(samples // 2, 1)
    def spread(rows, hi=30.0):
        return (random_direction(rng, n, rows) * log_uniform(rng, 1e-4, hi, (n, 1))).T
    eta = spread(6)
    eta[3:6] = rng.uniform(-np.pi, np.pi, (3, n))
    eta[4] = rng.uniform(-1.4, 1.4, n)
    att = spread(9, 1.0)
    att[1] = rng.uniform(-1.4, 1.4, n)
    gains = np.repeat(scenario.gains_vector()[:, None], n, axis=1)
    args = [eta, spread(6, 10.0), spread(3), spread(3), spread(9), att, spread(3), gains]
    tau, e_v, A = (np.array(o) for o in f.map(n)(*args))
    eps, delta = gains[GAIN["epsilon"]], gains[GAIN["delta"]]
    lhs = tau * (1 + delta * np.tanh(e_v * tau / eps))
    rel = np.abs(lhs - A) / np.maximum(np.abs(A), 1e-300)

    # the equation alone, over the admissible delta
    b_sym, d_sym = ca.SX.sym("b"), ca.SX.sym("delta")
    g = ca.Function("eq49", [b_sym, d_sym], [solve_tau(b_sym, ca.SX(1), 1.0, d_sym, **kw)])
    m = n
    hard = rng.random(m) < 0.5
    d = np.where(hard, DELTA_MAX * (1 - 10.0 ** rng.uniform(-16, -1, m)), rng.uniform(0, DELTA_MAX, m))
    d = np.minimum(d, np.nextafter(DELTA_MAX, 0))
    b = np.where(hard, -np.maximum(X_STAR - d + rng.uniform(-0.4, 1.2, m), 0.0),
                 signed_log_uniform(rng, 1e-12, 1e12, m))
    y = np.array(g.map(m)(b, d)).ravel()
    rel_eq = np.abs(y * (1 + d * np.tanh(y)) - b) / np.maximum(np.abs(b), 1e-300)

    worst = max(rel.max(), rel_eq.max())
    holds = bool(worst <= TAU_RTOL)
    if holds:
        counterexample = None
    elif rel.max() >= rel_eq.max():
        k = np.unravel_index(np.argmax(rel), rel.shape)
        counterexample = {"A": float(A[k]), "e_v": float(e_v[k]), "tau": float(tau[k]),
                          "residual": float(rel[k])}
    else:
        k = int(np.argmax(rel_eq))
        counterexample = {"b": float(b[k]), "delta": float(d[k]), "y": float(y[k]),
                          "residual": float(rel_eq[k])}
    steps = iterations or SOLVE_ITERATIONS
    return CheckResult(
        "tau-residual", "the exported tau solves eq. (49) with relative residual <= 1e-12",
        "beyond", "sampled", holds, n * 6 + m, int((rel > TAU_RTOL).sum() + (rel_eq > TAU_RTOL).sum()),
        float(TAU_RTOL - worst), counterexample,
        f"max relative residual {rel.max():.3g} over {n} controller evaluations x 6 channels "
        f"(delta = {scenario.delta:g}) and {rel_eq.max():.3g} over {m} samples of the equation with "
        f"0 <= delta < 1/x* (half where the root is nearly triple); {steps} Halley steps")
