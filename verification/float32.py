"""``float32-robust``: what the single-precision controller's rounding costs,
measured over the operating envelope and carried through eqs. (73)-(76).

The measurement (`measure`) evaluates the float C controller (through its
``_in_double`` adapter: the inputs rounded to float, the float arithmetic,
the outputs widened) and the double CasADi Function on the same controller
inputs: those of the verification's fleet samples (`fleet_samples`: the
fleet box, the consensus manifold, the measurement quantizer's band edges
and dead zones, aimed velocity errors), built by the closed loop itself
(`auvsym.closed_loop.FleetClosedLoop`, the measurement quantizer applied).
It reports the largest error of every output channel, absolutely, relative
to the channel's largest magnitude over the samples and, under the
vehicles' own actuators, relative to the generalized force the actuators
can give on that channel.

The finding carries the float error into the proof. eq. (49) defines tau
by ``psi(tau) = tau (1 + delta tanh(e_v tau / epsilon)) = A``, and the
proof uses the quantizer only through ``e_vk q(tau_k) <= e_vk psi(tau_k) +
c`` (eq. 45), which holds for any argument. The float controller's
``tau_f`` satisfies (49) up to the residual ``r = psi(tau_f) - A`` (``psi``
with the true, double ``e_v``), so V3_dot gains exactly ``sum_i e_v,i^T
r_i``: the term ``e_v^T d`` that a lumped disturbance ``d_i`` of eq. (69)
adds, before (73) bounds it by Young's inequality. `measure` evaluates it,
``p(x)``, on every sample, so ``V3_dot <= -beta_d V3 + kappa_d + p(x)``
(eqs. (74)-(75) with the scenario's own disturbance; without one, Theorem
1's ``beta``, ``kappa``). V3 decreases wherever ``beta_d V3(x) > kappa_d +
p(x)``, so it returns to the level ``max(kappa_d / beta_d, max {V3(x) :
beta_d V3(x) <= kappa_d + p(x)})`` over the samples. Half the samples are
the fleet box's, half the same states scaled (V3 is quadratic in the
errors) to V3 log-uniform in [0.1, 10] times the double level, where that
level is decided.

Young's inequality itself would take ``d_f = max |r_i|``, which float makes
large exactly where ``e_v`` is tiny: near ``e_v = 0`` float cannot resolve
``e_v = nu - alpha`` below about ``|nu| 2^-24``, so ``tanh(e_v tau /
epsilon)`` takes the wrong sign for a large ``tau`` and tau is off by up to
``delta / (1 - delta)`` of itself. The product ``e_v^T r`` is small there;
``d_f`` is not (the evidence gives both, and (76)'s level with ``d_f``).

It holds when Theorem 1's conclusion is in force (eq. (28) and eq54 hold)
and survives the float error: the level grows by at most `FLOAT32_MARGIN`
over the double controller's and, under the vehicles' actuators, stays
below the certified region's c*. The samples bound the error where they
looked; a state they missed can round worse (the check says how many it
looked at).
"""

import dataclasses
import functools

import casadi as ca
import numpy as np

from auvsym.actuation import actuator_layers
from auvsym.closed_loop import FleetClosedLoop, per_agent
from auvsym.control_law import GAIN, INPUTS, OUTPUTS, controller_function

from .results import CheckResult, Counterexample
from .samplers import fleet_samples
from .theorem import disturbance_bound, theorem1

__all__ = ["FLOAT32_MARGIN", "Float32Error", "controller_inputs", "actuator_capacity", "measure", "check_float32_robust",
           "CLAIM"]

#: How much the float controller may raise the level V3 returns to
#: (``kappa_d / beta_d`` of eq. 76) over the double controller's: 1 %.
FLOAT32_MARGIN = 0.01

CLAIM = ("float32-robust (beyond the paper): with the single-precision controller's measured error as a "
         "disturbance (eqs. (69), (73)-(76): its term e_v^T d), Theorem 1's ultimate level grows by at most "
         f"{FLOAT32_MARGIN:.0%} (and stays inside the certified region under the vehicles' actuators)")


@dataclasses.dataclass(frozen=True)
class Float32Error:
    """What float32 costs on the samples (`measure`)."""

    samples: int  #: fleet samples evaluated (each one controller call per agent)
    #: per output (``tau``, ``e_v``, ``alpha``): the largest |float - double| of each of its 6 channels
    error: dict
    #: per output: the largest |double| of each channel over the samples (the error's scale)
    scale: dict
    #: the largest |psi(tau_f) - psi(tau)| (Euclidean, N and N m) over agents and samples: d_f
    residual: float
    #: the largest sum_i e_v,i^T r_i over the samples (W: what float adds to V3_dot), >= 0
    power: float
    #: the generalized force the actuators can give on each channel (at rest), or None (ideal)
    capacity: list | None
    #: the sample of the largest residual: agent (1-based), its controller input and both taus
    worst: dict
    non_finite: int = 0  #: samples where either controller returned a non-finite output
    #: per sample: V3 and p(x) = sum_i e_v,i^T r_i
    V3: np.ndarray = dataclasses.field(default=None, repr=False)
    p: np.ndarray = dataclasses.field(default=None, repr=False)

    def relative(self):
        """Per output, each channel's error over its scale."""
        return {k: [e / s if s > 0 else 0.0 for e, s in zip(self.error[k], self.scale[k])] for k in self.error}

    def to_json(self):
        out = {"samples": self.samples, "max_abs_error": self.error, "scale": self.scale,
               "relative_error": self.relative(), "eq49_residual": self.residual, "v3_dot_added": self.power,
               "non_finite": self.non_finite,
               "worst": {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in self.worst.items()}}
        if self.capacity is not None:
            out["actuator_capacity"] = self.capacity
            out["error_over_capacity"] = [e / c if c > 0 else float("inf")
                                          for e, c in zip(self.error["tau"], self.capacity)]
        return out


@functools.lru_cache(maxsize=8)
def _inputs_function(scenario):
    """``(e1, e2, e_v, t) -> inputs`` (45 n): each agent's controller input
    (SPEC section 6 order) at the fleet state of those errors."""
    loop = FleetClosedLoop(scenario)
    n = scenario.n
    E1, E2, EV, T = ca.SX.sym("e1", 3 * n), ca.SX.sym("e2", 3 * n), ca.SX.sym("e_v", 6 * n), ca.SX.sym("t")
    x = loop.state_from_errors(E1, E2, EV, T)
    e1, _ = loop.errors(x, T)
    c, c_rate = loop.consensus(e1, loop.e1_dot(x, T))
    ref, att = loop.reference(T)
    rows = [ca.vertcat(eta, nu, c[i], c_rate[i], ref, att, loop.offsets[i], loop.gains)
            for i, (eta, nu) in enumerate(loop.split(x))]
    V3 = loop.lyapunov(per_agent(E1, 3, n), per_agent(E2, 3, n), per_agent(EV, 6, n))["V3"]
    return ca.Function("controller_inputs", [E1, E2, EV, T], [ca.vertcat(*rows), V3])


def controller_inputs(scenario, rng, samples, level=None):
    """The controller inputs of `samples` fleet samples: an array (samples,
    n, 45), and V3 at each (samples,). With a `level`, the second half of
    the samples are scaled to V3 log-uniform in [0.1, 10] `level`."""
    s = fleet_samples(rng, scenario, samples)
    f = _inputs_function(scenario).map(samples)
    e1, e2, e_v = s["e1"].T, s["e2"].T, s["e_v"].T
    if level is not None and np.isfinite(level) and level > 0:
        _, V3 = f(e1, e2, e_v, s["t"][None, :])
        V3 = np.array(V3).ravel()
        half = np.arange(samples) >= samples // 2
        target = level * np.exp(rng.uniform(np.log(0.1), np.log(10.0), samples))
        k = np.where(half & (V3 > 0), np.sqrt(target / np.where(V3 > 0, V3, 1.0)), 1.0)
        e1, e2, e_v = e1 * k, e2 * k, e_v * k
    z, V3 = f(e1, e2, e_v, s["t"][None, :])
    return np.array(z).T.reshape(samples, scenario.n, -1), np.array(V3).ravel()


def _split(z):
    """The 8 inputs of SPEC section 6 from rows of 45 columns (k, 45)."""
    out, at = [], 0
    for _, size, *_ in INPUTS:
        out.append(z[:, at:at + size].T)
        at += size
    return out


def _psi(tau, e_v, gains):
    """The left side of eq. (49), in double: ``tau (1 + delta tanh(e_v tau / epsilon))``."""
    eps, delta = gains[:, GAIN["epsilon"]][:, None], gains[:, GAIN["delta"]][:, None]
    return tau * (1 + delta * np.tanh(e_v * tau / eps))


def actuator_capacity(scenario):
    """Per channel, the generalized force the actuators can give alone, at
    rest: ``sum_j |B_kj| max(|u_min,j|, |u_max,j|)``, the smallest over the
    fleet's vehicles; None under ideal actuation."""
    layers = actuator_layers(scenario)
    if not layers:
        return None
    caps = []
    for layer in layers.values():
        nu = ca.DM.zeros(6)
        B = np.abs(np.array(ca.evalf(layer.B(nu))))
        lo, hi = (np.abs(np.array(ca.evalf(v))).ravel() for v in layer.ranges(nu))
        caps.append(B @ np.maximum(lo, hi))
    return np.min(caps, axis=0).tolist()


def double_level(scenario, theorem):
    """``(kappa_d, beta_d)`` of the double controller: eqs. (74)-(75) with the
    scenario's disturbance, else Theorem 1's ``(kappa, beta)``; None where the
    theorem does not apply (eq. 28 fails)."""
    if not theorem.applicable:
        return None
    d_bar = 0.0 if scenario.disturbance is None else scenario.disturbance.d_bar
    if d_bar > 0:
        b = disturbance_bound(scenario, theorem.l, theorem.m_bar, theorem.kappa, d_bar)
        return b["kappa_d"], b["beta_d"]
    return theorem.kappa, theorem.beta


def measure(scenario, single, rng, samples, capacity=None, double=None):
    """The float controllers' error against double (module docstring).

    Parameters
    ----------
    single : list of ca.Function
        Per agent, the single-precision controller called from double (the
        compiled ``<prefix>_in_double``).
    capacity : list of float, optional
        The actuators' generalized force per channel.
    double : list of ca.Function, optional
        Per agent, the double-precision reference (default the paper's law,
        `controller_function`; a user's controller for its own C).

    Returns
    -------
    Float32Error
    """
    kb = double_level(scenario, theorem1(scenario))
    z, V3 = controller_inputs(scenario, rng, samples, None if kb is None else kb[0] / kb[1])
    names = [n for n, *_ in OUTPUTS]
    err = {k: np.zeros(6) for k in names}
    scale = {k: np.zeros(6) for k in names}
    residual, worst, non_finite = 0.0, {}, 0
    power = np.zeros(samples)
    for i, agent in enumerate(scenario.agents):
        rows = z[:, i, :]
        reference = controller_function(agent.model) if double is None else double[i]
        d_out = [np.array(v).T for v in reference.map(samples)(*_split(rows))]
        f_out = [np.array(v).T for v in single[i].map(samples)(*_split(rows))]
        finite = np.all([np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)
                         for a, b in zip(d_out, f_out)], axis=0)
        non_finite += int((~finite).sum())
        for k, a, b in zip(names, d_out, f_out):
            err[k] = np.maximum(err[k], np.abs(a - b)[finite].max(axis=0, initial=0.0))
            scale[k] = np.maximum(scale[k], np.abs(a)[finite].max(axis=0, initial=0.0))
        gains, e_v = rows[:, 39:45], d_out[1]
        dr = _psi(f_out[0], e_v, gains) - _psi(d_out[0], e_v, gains)
        power += np.where(finite, np.sum(e_v * np.where(np.isfinite(dr), dr, 0.0), axis=1), 0.0)
        r = np.linalg.norm(dr, axis=1)
        r[~finite] = -1.0
        k = int(np.argmax(r))
        if r[k] > residual or not worst:
            residual = max(residual, float(r[k]))
            worst = {"agent": i + 1, "input": rows[k], "tau_double": d_out[0][k], "tau_single": f_out[0][k],
                     "residual": float(r[k])}
    return Float32Error(samples=samples, error={k: v.tolist() for k, v in err.items()},
                        scale={k: v.tolist() for k, v in scale.items()}, residual=residual,
                        power=max(0.0, float(power.max(initial=0.0))), V3=V3, p=power,
                        capacity=None if capacity is None else [float(c) for c in capacity], worst=worst,
                        non_finite=non_finite)


def check_float32_robust(scenario, theorem, checks, error, inflate=1.0):
    """``float32-robust`` from a `Float32Error` (None: not measured).

    `checks` are the ledger's verdicts so far by id (eq54, certified-region);
    `inflate` scales the measured residual (a test drives the check with it).
    """
    if error is None:
        return CheckResult("float32-robust", CLAIM, "beyond", "numeric", True, 0, 0, float("nan"), None,
                           "not applicable: the single-precision controller was not measured (auvsym verify "
                           "--precision single compiles and measures it)", applies=False)
    if error.non_finite:
        return CheckResult("float32-robust", CLAIM, "beyond", "numeric", False, error.samples, error.non_finite,
                           float("nan"), Counterexample(**{k: v for k, v in error.worst.items() if k != "agent"}),
                           f"{error.non_finite} of {error.samples * scenario.n} controller calls gave a non-finite "
                           f"output in float or double")
    if not (theorem.applicable and checks["eq54"].verdict == "holds"):
        why = theorem.reason if not theorem.applicable else "eq54 fails"
        return CheckResult("float32-robust", CLAIM, "beyond", "numeric", True, error.samples, 0, float("nan"),
                           None, f"not applicable: Theorem 1's conclusion is not in force ({why}), so there is no "
                                 f"bound for float32 to keep; measured: max |r| = {error.residual * inflate:.3g}",
                           applies=False)
    p_f, d_f = error.power * inflate, error.residual * inflate
    d_bar = 0.0 if scenario.disturbance is None else scenario.disturbance.d_bar
    kappa0, beta0 = double_level(scenario, theorem)
    level0 = kappa0 / beta0
    p = np.maximum(error.p * inflate, 0.0)
    slack = beta0 * error.V3 - kappa0 - p  # V3 decreases where > 0
    undecided = slack <= 0
    level = max(level0, float(error.V3[undecided].max(initial=0.0)))
    k_worst = int(np.argmax(np.where(undecided, error.V3, -np.inf))) if undecided.any() else None
    young = disturbance_bound(scenario, theorem.l, theorem.m_bar, theorem.kappa, d_bar + d_f)["V3"]
    growth = level / level0 - 1.0
    holds = growth <= FLOAT32_MARGIN
    region = checks.get("certified-region")
    c_star = None
    if region is not None and region.applies and region.counterexample is not None:
        c_star = float(region.counterexample.get("c_star", np.nan))
    inside = c_star is None or not np.isfinite(c_star) or level < c_star
    holds = holds and inside
    rel = max(max(v) for v in error.relative().values())
    cap = ("" if error.capacity is None else
           "; over the actuators' capacity per channel: "
           + ", ".join(f"{e / c:.2g}" if c > 0 else "inf" for e, c in zip(error.error["tau"], error.capacity)))
    detail = (f"{error.samples} samples x {scenario.n} agents; largest float32 error of tau per channel: "
              + ", ".join(f"{e:.3g}" for e in error.error["tau"]) + f" (largest relative error of any output "
              f"{rel:.3g}{cap}); float adds p(x) = sum_i e_v,i^T r_i to V3_dot (r the eq. (49) residual of the "
              f"float tau), at most {p_f:.4g} W" + (f" (the measured {error.power:.4g} x {inflate:g})" if inflate != 1.0
                                                  else "")
              + f"; {int((undecided & (error.V3 > level0)).sum())} samples above the double level have {beta0:.6g} V3 "
              f"<= {kappa0:.6g} + p(x) (float stops V3 decreasing there): V3 returns to "
              f"{level:.6g} against {level0:.6g} in double ({growth:+.3g}, allowed +{FLOAT32_MARGIN:.0%})"
              + ("" if c_star is None else f"; certified region c* = {c_star:.6g}: {'inside' if inside else 'OUTSIDE'}")
              + f". Through Young's inequality (73)-(76) instead, d_f = max |r| = {d_f:.4g} gives V3 <= {young:.4g}: "
              f"float makes r large only where e_v is tiny (it cannot resolve e_v below about |nu| 2^-24).")
    return CheckResult("float32-robust", CLAIM, "beyond", "numeric", holds, error.samples, int(not holds),
                       FLOAT32_MARGIN - growth,
                       None if holds else Counterexample(p=float(p[k_worst]) if k_worst is not None else p_f,
                                                         V3=level, V3_double=level0,
                                                         **({"c_star": c_star} if c_star is not None else {})),
                       detail, worst_relative=(FLOAT32_MARGIN - growth) / FLOAT32_MARGIN)
