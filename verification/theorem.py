"""The constants of Theorem 1 and its corollaries, slips fixed (SPEC section 8).

* ``l = -(k_e1 + lambda_2(L)) + sigma lambda_max(L)`` (29) -- with the
  algebraic connectivity, not ``lambda_min(L) = 0`` (SPEC section 5);
* ``beta = min{2|l|, 2 k_e2, 2 k_ev / m_bar}`` (55);
* ``kappa`` of (51), with the factor 6 that Theorem 1's statement drops;
* ultimate bounds (58), (60)-(62), envelope (57), disturbances (73)-(76).

The bounds apply only if ``l < 0`` (eq. 28); otherwise they are reported as
not applicable with the reason.
"""

import dataclasses

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.special import lambertw

__all__ = ["TANH_CONSTANT", "TANH_CONSTANT_EXACT", "Theorem1", "theorem1"]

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

    @property
    def admissible(self):
        """Eq. (28) with lambda_2: ``sigma < sigma_max``."""
        return self.sigma < self.sigma_max

    def envelope(self, t, V3_0):
        """Eq. (57): ``e^{-beta t} V3(0) + kappa/beta (1 - e^{-beta t})``."""
        t = np.asarray(t, dtype=float)
        return np.exp(-self.beta * t) * V3_0 + self.kappa / self.beta * (1 - np.exp(-self.beta * t))

    def to_json(self):
        return dataclasses.asdict(self)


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
        kappa = TANH_CONSTANT * eps * 6 * n * tau_min + 6 * TANH_CONSTANT * delta * eps * n
    applicable = l < 0
    reason = ("l < 0: eq. (28) holds" if applicable else
              f"l = {l:.6g} >= 0: eq. (28) is violated (sigma = {sigma:g} >= sigma_max = "
              f"{(gains.k_e1 + lam2) / lmax:.6g}); step (52) of the proof needs l < 0")
    bounds = {}
    if applicable:
        bounds = {
            "V3": kappa / beta,                                   # (58)
            "e_cc": float(np.sqrt(2 * kappa / beta)),             # (60)
            "e2": float(np.sqrt(2 * kappa / beta)),               # (61)
            "e_v": float(np.sqrt(2 * kappa / (beta * m_low))),    # (62)
            "delta_theorem": float(np.sqrt(kappa / beta)),        # Theorem 1's delta
        }
    disturbance = _disturbance_bound(scenario, l, m_bar, kappa) if scenario.disturbance is not None else None
    if applicable and disturbance is not None:
        bounds["disturbance"] = disturbance                       # (76)
    return Theorem1(lambda_2=lam2, lambda_max=lmax, sigma=sigma,
                    sigma_max=(gains.k_e1 + lam2) / lmax, sigma_max_literal=gains.k_e1 / lmax,
                    delta=delta, l=l, m_bar=m_bar, m_low=m_low, beta=beta, kappa=kappa,
                    kappa_statement=kappa_stmt, applicable=applicable, reason=reason,
                    bounds=bounds, disturbance=disturbance)


def _disturbance_bound(scenario, l, m_bar, kappa):
    """Eqs. (73)-(76) with one chi for all agents, chosen in (0, 2 k_ev) to
    minimize the bound kappa_d / beta_d (the paper leaves chi free)."""
    gains, n = scenario.gains, scenario.n
    d_bar = scenario.disturbance.d_bar

    def ratio(chi):
        beta_d = min(2 * abs(l), 2 * gains.k_e2, 2 * (gains.k_ev - chi / 2) / m_bar)
        return (kappa + n * d_bar ** 2 / (2 * chi)) / beta_d

    res = minimize_scalar(ratio, bounds=(1e-9 * gains.k_ev, 2 * gains.k_ev * (1 - 1e-9)), method="bounded")
    chi = float(res.x)
    beta_d = min(2 * abs(l), 2 * gains.k_e2, 2 * (gains.k_ev - chi / 2) / m_bar)
    kappa_d = kappa + n * d_bar ** 2 / (2 * chi)
    return {"d_bar": d_bar, "chi": chi, "beta_d": beta_d, "kappa_d": kappa_d,
            "V3": kappa_d / beta_d}
