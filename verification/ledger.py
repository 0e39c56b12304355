"""The claims ledger: every check of SPEC section 9 for one scenario."""

import dataclasses
import textwrap
import time

import casadi as ca
import numpy as np

from auvsym.budget import LONG_RUN_S, estimate_verification
from auvsym.closed_loop import FleetClosedLoop

from . import control_claims, properties, quantizer_claims
from .lyapunov import lyapunov_checks
from .sampling_period import check_sampling_period
from .theorem import Theorem1, theorem1

__all__ = ["Ledger", "verify", "CHECK_IDS"]

#: Check ids in ledger order (SPEC section 9).
CHECK_IDS = ("P1", "P2-printed", "P2", "P3", "eq8-printed", "log-sector", "lemma1", "eq45",
             "eq28", "eq28-literal", "tau-unique", "tau-residual", "eq30", "eq34", "eq54",
             "node-V", "remark4", "sampling-period")


@dataclasses.dataclass(frozen=True)
class Ledger:
    """All verdicts for one scenario."""

    scenario: object
    theorem: Theorem1
    checks: tuple
    samples: int
    seed: int
    wall_time_s: float

    def __getitem__(self, check_id):
        for c in self.checks:
            if c.id == check_id:
                return c
        raise KeyError(check_id)

    @property
    def admissible(self):
        """Eq. (28) with lambda_2 holds and eq. (49) has a unique solution."""
        return self.theorem.admissible and self["tau-unique"].holds

    @property
    def failed(self):
        """Checks that fail, except literal readings superseded by a corrected check."""
        return [c for c in self.checks if not c.holds and c.reading != "printed"]

    @property
    def exit_code(self):
        """0 admissible with no failed (corrected) claim, else 1 (SPEC section 12)."""
        return 0 if self.admissible and not self.failed else 1

    def to_json(self):
        """The JSON object of SPEC section 12."""
        th = self.theorem
        return {
            "scenario": self.scenario.name, "scenario_digest": self.scenario.digest,
            "admissible": bool(self.admissible), "lambda_2": th.lambda_2, "lambda_max": th.lambda_max,
            "sigma": th.sigma, "sigma_max": th.sigma_max, "sigma_max_literal": th.sigma_max_literal,
            "delta": th.delta, "l": th.l, "beta": th.beta, "kappa": th.kappa,
            "kappa_statement": th.kappa_statement, "m_bar": th.m_bar, "m_low": th.m_low,
            "bounds_applicable": th.applicable, "bounds_reason": th.reason, "bounds": th.bounds,
            "samples": self.samples, "seed": self.seed, "wall_time_s": self.wall_time_s,
            "failed": [c.id for c in self.failed], "exit_code": self.exit_code,
            "checks": [c.to_json() for c in self.checks],
        }

    def table(self, width=100):
        """A readable report: header, verdict table, evidence of each check."""
        th, sc = self.theorem, self.scenario
        lines = [
            f"auvsym verify {sc.name}  (seed {self.seed}, {self.samples} samples per sampled check, "
            f"{self.wall_time_s:.1f} s)",
            f"graph: lambda_2 = {th.lambda_2:.6g}, lambda_max = {th.lambda_max:.6g}; sigma = {th.sigma:g}, "
            f"sigma_max = {th.sigma_max:.6g} (literal eq. 28: {th.sigma_max_literal:.6g}); delta = {th.delta:g}"
            f" -> {'ADMISSIBLE' if self.admissible else 'NOT ADMISSIBLE'}",
            f"Theorem 1: l = {th.l:.6g}, beta = {th.beta:.6g}, kappa = {th.kappa:.6g} "
            f"(statement without the factor 6: {th.kappa_statement:.6g})",
        ]
        if th.applicable:
            b = th.bounds
            lines.append(f"ultimate bounds: V3 <= {b['V3']:.4g}, |e_cc| <= {b['e_cc']:.4g} m, "
                         f"|e2| <= {b['e2']:.4g} rad, |e_v| <= {b['e_v']:.4g} (60)-(62)")
        else:
            lines.append(f"ultimate bounds (60)-(62): not applicable: {th.reason}")
        lines += ["", f"{'id':<16}{'verdict':<9}{'reading':<11}{'method':<10}{'samples':>9}"
                      f"{'violations':>12}{'worst':>13}"]
        for c in self.checks:
            verdict = "holds" if c.holds else "FAILS"
            lines.append(f"{c.id:<16}{verdict:<9}{c.reading:<11}{c.method:<10}{c.samples:>9}"
                         f"{c.violations:>12}{c.worst:>13.4g}")
        lines += ["", "evidence:"]
        for c in self.checks:
            lines.append(f"  {c.id} ({'holds' if c.holds else 'FAILS'}): {c.claim}")
            lines += textwrap.wrap(c.detail, width, initial_indent="      ", subsequent_indent="      ")
            if c.counterexample and not c.holds:
                cex = ", ".join(f"{k} = {_short(v)}" for k, v in c.counterexample.items())
                lines += textwrap.wrap("counterexample: " + cex, width, initial_indent="      ",
                                       subsequent_indent="        ")
        failed = [c.id for c in self.failed]
        lines += ["", f"failed (corrected or as-stated claims): {', '.join(failed) if failed else 'none'}; "
                      f"exit code {self.exit_code}"]
        return "\n".join(lines)


def _short(v):
    if isinstance(v, np.ndarray):
        return np.array2string(v, precision=4, max_line_width=10_000, threshold=40)
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def initial_tau_max(scenario):
    """``|tau_k|`` per channel of each agent's controller at t = 0, max over agents (6,)."""
    loop = FleetClosedLoop(scenario)
    tau = ca.vertcat(*loop.control(loop.x, loop.t)["tau"])
    f = ca.Function("tau0", [loop.x, loop.t], [tau])
    return np.abs(np.array(f(loop.initial_state, 0.0)).reshape(scenario.n, 6)).max(axis=0)


def verify(scenario, samples=10_000, seed=0, tau_max=None, progress=None):
    """Run every check of the ledger on `scenario`.

    Parameters
    ----------
    samples : int
        Samples per sampled check (> 0).
    seed : int
        Seed of every sampler (>= 0); the same seed gives the same ledger.
    tau_max : array-like (6,), optional
        Bound of ``|tau_k|`` for Remark 4 (default: the controllers' output at
        the initial state; a simulation's peak is better).
    progress : callable, optional
        ``progress(check_id)`` before each group of checks (e.g. to stderr).

    Returns
    -------
    Ledger
    """
    estimate = estimate_verification(scenario.n, samples)  # refuses what cannot fit in memory
    start = time.perf_counter()
    rng = np.random.default_rng(seed)
    say = progress or (lambda _: None)
    if estimate.seconds > LONG_RUN_S:
        say(f"long run ahead: {estimate.describe()}")
    th = theorem1(scenario)
    checks = []
    say("P1-P3")
    checks += [properties.check_P1(scenario), properties.check_P2_printed(scenario, rng, samples),
               properties.check_P2(scenario, rng, samples), properties.check_P3(scenario, rng, samples)]
    say("quantizers")
    checks += [quantizer_claims.check_eq8_printed(scenario, rng, samples),
               quantizer_claims.check_log_sector(scenario, rng, samples),
               quantizer_claims.check_lemma1(scenario, rng, samples)]
    say("eq45, eq28, tau")
    checks += [control_claims.check_eq45(rng, samples), control_claims.check_eq28(th),
               control_claims.check_eq28_literal(th), control_claims.check_tau_unique(scenario),
               control_claims.check_tau_residual(scenario, rng, samples)]
    say("Lyapunov (eq30, eq34, eq54, node-V)")
    checks += lyapunov_checks(scenario, th, rng, samples)
    say("remark4, sampling-period")
    if tau_max is None:
        tau_max, source = initial_tau_max(scenario), "controller output at t = 0"
    else:
        source = "given"
    checks += [quantizer_claims.check_remark4(scenario, tau_max, source),
               check_sampling_period(scenario)]
    order = {cid: k for k, cid in enumerate(CHECK_IDS)}
    checks.sort(key=lambda c: order[c.id])
    return Ledger(scenario=scenario, theorem=th, checks=tuple(checks), samples=samples, seed=seed,
                  wall_time_s=time.perf_counter() - start)
