"""The constants of Theorem 1 and its corollaries, slips fixed (SPEC section 8).

* ``l = -(k_e1 + lambda_2(L)) + sigma lambda_max(L)`` (29) -- with the
  algebraic connectivity, not ``lambda_min(L) = 0`` (SPEC section 5);
* ``beta = min{2|l|, 2 k_e2, 2 k_ev / m_bar}`` (55);
* ``kappa`` of (51), with the factor 6 that Theorem 1's statement drops;
* ultimate bounds (58), (60)-(62), envelope (57), disturbances (73)-(76);
* the repaired Theorem 1 (`repaired`, derived in docs/theorem1-repaired.md):
  the proof of (30) writes the cross term with ``Q(e1i - e1j)``, the exact
  ``V1_dot`` has ``e1i - e1j``; the controller's Xi cancels only the
  quantized one, so ``V3_dot`` keeps ``sum_i (g_i - c_i)^T Delta_i``. Bounded
  with the sector and the dead zone of the quantizer and split by Young's
  inequality between ``|l|`` and ``k_ev`` with optimised weights, it gives
  ``beta'``, ``kappa'`` and the premise they need.

The bounds apply only if ``l < 0`` (eq. 28); otherwise they are reported as
not applicable with the reason.
"""

import dataclasses

import numpy as np
from scipy.optimize import minimize, minimize_scalar
from scipy.special import lambertw

__all__ = ["TANH_CONSTANT", "TANH_CONSTANT_EXACT", "Theorem1", "theorem1", "repaired_constants", "disturbance_bound",
           "eq28_sigma_max",
           "theorem_kappa"]

#: The constant of eq. (45) as printed.
TANH_CONSTANT = 0.2785
#: Its exact value: ``max_x |x| - x tanh x = W(1/e)``.
TANH_CONSTANT_EXACT = float(np.real(lambertw(1 / np.e)))


@dataclasses.dataclass(frozen=True)
class Theorem1:
    """Theorem 1's numbers for one scenario (see `theorem1`)."""

    lambda_2: float
    lambda_max: float
    sigma: float
    sigma_max: float  #: (k_e1 + lambda_2) / lambda_max
    sigma_max_literal: float  #: k_e1 / lambda_max (eq. 28 with lambda_min(L) = 0)
    delta: float
    l: float
    m_bar: float  #: max_i lambda_max(M_i)
    m_low: float  #: min_i lambda_min(M_i)
    beta: float
    kappa: float  #: eq. (51)
    kappa_statement: float  #: Theorem 1's statement (no factor 6 on the first term)
    applicable: bool
    reason: str
    bounds: dict
    #: eqs. (73)-(75) (``d_bar``, ``chi``, ``beta_d``, ``kappa_d``, ``V3``) for
    #: a scenario with a disturbance, whether or not eq. (28) holds; else None
    disturbance: dict | None = None
    #: the repaired Theorem 1 (`repaired_constants`): ``premise``, ``reason``,
    #: ``beta``, ``kappa``, the weights, ``bounds``
    repaired: dict | None = None

    @property
    def admissible(self):
        """Eq. (28) with lambda_2: ``sigma < sigma_max``."""
        return self.sigma < self.sigma_max

    def envelope(self, t, V3_0, repaired=False):
        """Eq. (57): ``e^{-beta t} V3(0) + kappa/beta (1 - e^{-beta t})``;
        with `repaired`, the repaired theorem's ``beta'``, ``kappa'``."""
        beta, kappa = ((self.repaired["beta"], self.repaired["kappa"]) if repaired else (self.beta, self.kappa))
        t = np.asarray(t, dtype=float)
        return np.exp(-beta * t) * V3_0 + kappa / beta * (1 - np.exp(-beta * t))

    def to_json(self):
        return dataclasses.asdict(self)


def eq28_sigma_max(scenario):
    """The bound eq. (28) puts on the measurement quantizer's sigma,
    ``(k_e1 + lambda_2) / lambda_max``: the graph's and the gain's, whatever
    the quantizers (infinite for a fleet of one, which has no link)."""
    lmax = scenario.graph.lambda_max
    return (scenario.gains.k_e1 + scenario.graph.lambda_2) / lmax if lmax > 0 else float("inf")


def theorem_kappa(scenario):
    """``kappa`` of eq. (51), with the factor 6 (six channels in the tau_min
    term) that Theorem 1's statement drops: from the gains and the input
    quantizer."""
    eps, tau_min, delta, n = scenario.gains.epsilon, scenario.tau_min, scenario.delta, scenario.n
    return TANH_CONSTANT * eps * 6 * n * tau_min + 6 * TANH_CONSTANT * delta * eps * n


def theorem1(scenario, beta=None, kappa=None):
    """Theorem 1's constants and bounds for `scenario`.

    Parameters
    ----------
    beta, kappa : float, optional
        Overrides (tests feed wrong constants to show the checks can fail).

    Returns
    -------
    Theorem1
    """
    g, gains = scenario.graph, scenario.gains
    lam2, lmax = g.lambda_2, g.lambda_max
    sigma, delta, n = scenario.sigma, scenario.delta, scenario.n
    l = -(gains.k_e1 + lam2) + sigma * lmax
    eig = [np.linalg.eigvalsh(a.model.M) for a in scenario.agents]
    m_bar, m_low = max(e[-1] for e in eig), min(e[0] for e in eig)
    if beta is None:
        beta = min(2 * abs(l), 2 * gains.k_e2, 2 * gains.k_ev / m_bar)
    eps, tau_min = gains.epsilon, scenario.tau_min
    kappa_stmt = TANH_CONSTANT * eps * n * tau_min + 6 * TANH_CONSTANT * delta * eps * n
    if kappa is None:
        kappa = theorem_kappa(scenario)
    sigma_max = eq28_sigma_max(scenario)
    sigma_max_literal = gains.k_e1 / lmax if lmax > 0 else float("inf")
    applicable = l < 0
    reason = ("l < 0: eq. (28) holds" if applicable else
              f"l = {l:.6g} >= 0: eq. (28) is violated (sigma = {sigma:g} >= sigma_max = "
              f"{sigma_max:.6g}); step (52) of the proof needs l < 0")
    bounds = {}
    if applicable:
        bounds = _ultimate(kappa, beta, m_low)
    disturbance = (disturbance_bound(scenario, l, m_bar, kappa, scenario.disturbance.d_bar)
                   if scenario.disturbance is not None else None)
    if applicable and disturbance is not None:
        bounds["disturbance"] = disturbance                       # (76)
    return Theorem1(lambda_2=lam2, lambda_max=lmax, sigma=sigma,
                    sigma_max=sigma_max, sigma_max_literal=sigma_max_literal,
                    delta=delta, l=l, m_bar=m_bar, m_low=m_low, beta=beta, kappa=kappa,
                    kappa_statement=kappa_stmt, applicable=applicable, reason=reason,
                    bounds=bounds, disturbance=disturbance,
                    repaired=repaired_constants(scenario, l, beta, kappa, m_bar, m_low, lmax))


def repaired_constants(scenario, l, beta, kappa, m_bar, m_low, lmax):
    """The repaired Theorem 1 (docs/theorem1-repaired.md, step by step).

    With ``omega = (1 - sigma) u0 / (1 + sigma)`` (the log quantizer's error
    beyond ``sigma |u|``, reached in its dead zone) and ``omega_bar =
    sqrt(3) omega sqrt(sum_e a_e)``, for weights ``theta_1, theta_2,
    theta_3 > 0``::

        l'     = l + (theta_1 + theta_2) / 2                       (R7)
        k_ev'  = k_ev - lambda_max sigma^2 / (2 theta_2) - theta_3 / 2
        beta'  = min{2 |l'|, 2 k_e2, 2 k_ev' / m_bar}              (R8)
        kappa' = kappa + lambda_max omega_bar^2 (lambda_max / (2 theta_1) + 1 / (2 theta_3))

    and ``V3_dot <= -beta' V3 + kappa'`` whenever ``l' < 0`` and ``k_ev' >
    0``. Weights with both exist iff ``l < 0`` and ``lambda_max sigma^2 < 4
    |l| k_ev`` (the premise, R9); they are chosen to minimise the ultimate
    bound ``kappa' / beta'`` (Nelder-Mead on their logarithms; any feasible
    weights give a valid bound, so the optimiser's accuracy only affects
    how tight it is). Without the log quantizer the gap is 0 and the
    constants are the paper's.

    Returns
    -------
    dict
        ``premise`` (bool), ``reason``, ``omega``, ``omega_bar``,
        ``theta`` ([theta_1, theta_2, theta_3] or None), ``l``, ``k_ev``,
        ``beta``, ``kappa`` (the repaired ones; None without the premise)
        and ``bounds`` (58), (60)-(62) with them.
    """
    k_e2, k_ev = scenario.gains.k_e2, scenario.gains.k_ev
    sigma = scenario.sigma
    quantized = scenario.measurement.quantized
    omega = scenario.measurement.omega
    omega_bar = float(np.sqrt(3) * omega * np.sqrt(sum(scenario.graph.weights)))
    out = {"omega": omega, "omega_bar": omega_bar, "theta": None, "l": None, "k_ev": None, "beta": None,
           "kappa": None, "bounds": {}}
    if not l < 0:
        return {**out, "premise": False, "reason": f"l = {l:.6g} >= 0: eq. (28) fails, and with it (R9)"}
    if not quantized or lmax == 0:
        why = "unquantized measurements" if not quantized else "a fleet of one (no link, no consensus term)"
        return {**out, "premise": True, "reason": f"{why}: no gap, the paper's constants",
                "l": l, "k_ev": k_ev, "beta": beta, "kappa": kappa, "bounds": _ultimate(kappa, beta, m_low)}
    need = lmax * sigma ** 2
    if not need < 4 * abs(l) * k_ev:
        return {**out, "premise": False,
                "reason": f"lambda_max sigma^2 = {need:.6g} >= 4 |l| k_ev = {4 * abs(l) * k_ev:.6g}: no weights "
                          f"make l' < 0 and k_ev' > 0 (R9)"}

    def constants(theta):
        t1, t2, t3 = theta
        lp = l + (t1 + t2) / 2
        kp = k_ev - need / (2 * t2) - t3 / 2
        if not (lp < 0 and kp > 0):
            return None
        beta = min(2 * abs(lp), 2 * k_e2, 2 * kp / m_bar)
        kap = kappa + lmax * omega_bar ** 2 * (lmax / (2 * t1) + 1 / (2 * t3))
        return lp, kp, beta, kap

    def objective(log_theta):
        c = constants(np.exp(log_theta))
        return np.inf if c is None else c[3] / c[2]

    # starts: theta_2 at the geometric middle of its interval (need / (2 k_ev), 2 |l|), the others a
    # fraction of what is left of |l| and of k_ev; each start is feasible, so the best is finite
    t2 = np.sqrt(need / (2 * k_ev) * 2 * abs(l))
    starts = [np.log([frac * (2 * abs(l) - t2), t2, frac * 2 * (k_ev - need / (2 * t2))]) for frac in (0.5, 0.1, 0.01)]
    ends = [minimize(objective, s, method="Nelder-Mead", options={"xatol": 1e-10, "fatol": 1e-14, "maxiter": 4000}).x
            for s in starts]
    theta = np.exp(min(starts + ends, key=objective))
    lp, kp, beta, kap = constants(theta)
    return {**out, "premise": True,
            "reason": f"l < 0 and lambda_max sigma^2 = {need:.6g} < 4 |l| k_ev = {4 * abs(l) * k_ev:.6g} (R9)",
            "theta": theta.tolist(), "l": float(lp), "k_ev": float(kp), "beta": float(beta), "kappa": float(kap),
            "bounds": _ultimate(kap, beta, m_low)}


def _ultimate(kappa, beta, m_low):
    """The ultimate bounds (58), (60)-(62) and Theorem 1's delta for ``kappa``, ``beta``."""
    return {"V3": float(kappa / beta), "e_cc": float(np.sqrt(2 * kappa / beta)), "e2": float(np.sqrt(2 * kappa / beta)),
            "e_v": float(np.sqrt(2 * kappa / (beta * m_low))), "delta_theorem": float(np.sqrt(kappa / beta))}


def disturbance_bound(scenario, l, m_bar, kappa, d_bar):
    """Eqs. (73)-(76) for a disturbance bound `d_bar` (|d_i| <= d_bar), with
    one chi for all agents, chosen in (0, 2 k_ev) to minimize the bound
    kappa_d / beta_d (the paper leaves chi free)."""
    gains, n = scenario.gains, scenario.n

    def ratio(chi):
        beta_d = min(2 * abs(l), 2 * gains.k_e2, 2 * (gains.k_ev - chi / 2) / m_bar)
        return (kappa + n * d_bar ** 2 / (2 * chi)) / beta_d

    res = minimize_scalar(ratio, bounds=(1e-9 * gains.k_ev, 2 * gains.k_ev * (1 - 1e-9)), method="bounded")
    chi = float(res.x)
    beta_d = min(2 * abs(l), 2 * gains.k_e2, 2 * (gains.k_ev - chi / 2) / m_bar)
    kappa_d = kappa + n * d_bar ** 2 / (2 * chi)
    return {"d_bar": d_bar, "chi": chi, "beta_d": beta_d, "kappa_d": kappa_d,
            "V3": kappa_d / beta_d}
