"""P1-P3 of section 2.1 (SPEC section 3), on the scenario's vehicles."""

import numpy as np
import sympy as sp

from .results import CheckResult
from .samplers import log_uniform, random_direction
from .symbolic import to_sympy

__all__ = ["check_P1", "check_P2_printed", "check_P2", "check_P3", "velocity_samples"]

#: Relative tolerance for identities evaluated in floating point: the terms
#: are sums of a few dozen products, each rounded to ~1e-16 relative.
IDENTITY_RTOL = 1e-12


def velocity_samples(rng, size):
    """Body velocities with magnitudes log-uniform in [1e-4, 10] (m/s, rad/s),
    shape (size, 6)."""
    return random_direction(rng, size, 6) * log_uniform(rng, 1e-4, 10.0, (size, 1))


def _vehicles(scenario):
    """The fleet's distinct vehicles by content (never by name: two files with
    one name and other numbers are two vehicles)."""
    return [v for v, _ in scenario.vehicles.values()]


def check_P1(scenario):
    """P1: ``M = M^T > 0`` for every vehicle, from eigenvalues (exact)."""
    worst, bad = np.inf, None
    for v in _vehicles(scenario):
        asym = float(np.abs(v.M - v.M.T).max())
        lam = float(np.linalg.eigvalsh(v.M).min())
        if asym > 0 or lam <= 0:
            bad = {"vehicle": v.label, "asymmetry": asym, "lambda_min": lam}
        worst = min(worst, lam if asym == 0 else -asym)
    detail = (f"min eigenvalue of M = {worst:.6g} (> 0); M - M^T = 0 exactly" if bad is None else
              f"{bad['vehicle']}: max |M - M^T| = {bad['asymmetry']:.6g}, min eigenvalue (of M's lower "
              f"triangle, mirrored) = {bad['lambda_min']:.6g}: M is not symmetric positive definite")
    return CheckResult(
        "P1", "P1: the inertia matrix M is symmetric positive definite (section 2.1)",
        "paper", "exact", bad is None, 0, int(bad is not None), worst, bad, detail)


def check_P2_printed(scenario, rng, samples):
    """P2 as printed: ``x^T (M - 2 C(nu)) x = 0`` for every nonzero x.

    False: with C skew, ``x^T (M - 2C) x = x^T M x > 0``.
    """
    v = _vehicles(scenario)[0]
    nu = velocity_samples(rng, samples)
    x = random_direction(rng, samples, 6) * log_uniform(rng, 1e-3, 10.0, (samples, 1))
    C = np.array(v.functions["C"].map(samples)(nu.T)).reshape(6, samples, 6).transpose(1, 0, 2)
    value = np.einsum("ni,nij,nj->n", x, v.M[None] - 2 * C, x)
    scale = np.einsum("ni,ij,nj->n", x, v.M, x) + 2 * np.abs(np.einsum("ni,nij,nj->n", x, C, x))
    viol = np.abs(value) > IDENTITY_RTOL * scale
    k = int(np.argmax(np.abs(value)))
    return CheckResult(
        "P2-printed", "P2 as printed: x^T (M - 2C(nu)) x = 0 for any nonzero x (section 2.1)",
        "printed", "sampled", not viol.any(), samples, int(viol.sum()), float(-np.abs(value[k])),
        {"vehicle": v.label, "x": x[k], "nu": nu[k], "xT(M-2C)x": float(value[k])},
        f"x^T (M - 2C) x = x^T M x > 0 since C is skew: e.g. {value[k]:.6g} at the counterexample; "
        f"the intended property is M_dot - 2C skew (P2)")


def check_P2(scenario, rng, samples, C=None):
    """P2 corrected: ``M_dot - 2C`` skew, i.e. ``C(nu) + C(nu)^T = 0`` (M constant).

    Symbolically (SymPy on the CasADi expression) and on samples.

    Parameters
    ----------
    C : callable, optional
        ``vehicle -> ca.Function nu -> C`` (default: the vehicle's own).
    """
    worst, cex, viol, notes = 0.0, None, 0, []
    nu = velocity_samples(rng, samples)
    for v in _vehicles(scenario):
        f = C(v) if C is not None else v.functions["C"]
        ins, outs = to_sympy(f)
        sym_zero = sp.simplify(outs[0] + outs[0].T) == sp.zeros(6, 6)
        notes.append(f"{v.label}: C + C^T {'== 0 identically (SymPy)' if sym_zero else 'is NOT identically 0'}")
        Cs = np.array(f.map(samples)(nu.T)).reshape(6, samples, 6).transpose(1, 0, 2)
        S = np.abs(Cs + Cs.transpose(0, 2, 1)).max(axis=(1, 2))
        scale = np.abs(Cs).max(axis=(1, 2)) + 1e-300
        bad = S > IDENTITY_RTOL * scale
        viol += int(bad.sum()) + (0 if sym_zero else 1)
        k = int(np.argmax(S / scale))
        if -S[k] < worst or cex is None:
            worst, cex = float(-S[k]), {"vehicle": v.label, "nu": nu[k], "max|C+C^T|": float(S[k])}
    return CheckResult(
        "P2", "P2 (corrected): M_dot - 2C(nu) skew; with constant M, C(nu) + C(nu)^T = 0 (section 2.1)",
        "corrected", "symbolic", viol == 0, samples, viol, worst, None if viol == 0 else cex,
        "; ".join(notes) + f"; max |C + C^T| on samples = {-worst:.3g}")


def check_P3(scenario, rng, samples, D=None):
    """P3: ``D(nu) + D(nu)^T > 0`` for all nu, on samples.

    Parameters
    ----------
    D : callable, optional
        ``vehicle -> ca.Function nu -> D`` (default: the vehicle's own).
    """
    worst, cex, viol = np.inf, None, 0
    nu = velocity_samples(rng, samples)
    nu[: samples // 10] = 0.0  # the linear damping alone
    for v in _vehicles(scenario):
        f = D(v) if D is not None else v.functions["D"]
        Ds = np.array(f.map(samples)(nu.T)).reshape(6, samples, 6).transpose(1, 0, 2)
        lam = np.linalg.eigvalsh(Ds + Ds.transpose(0, 2, 1)).min(axis=1)
        viol += int((lam <= 0).sum())
        k = int(np.argmin(lam))
        if lam[k] < worst:
            worst, cex = float(lam[k]), {"vehicle": v.label, "nu": nu[k], "lambda_min": float(lam[k])}
    return CheckResult(
        "P3", "P3: the damping matrix D(nu) is positive definite, D + D^T > 0 (section 2.1)",
        "paper", "sampled", viol == 0, samples, viol, worst, None if viol == 0 else cex,
        f"min eigenvalue of D + D^T on samples = {worst:.6g} (D = D_L + diag(d_Q |nu|), D_L > 0)")
