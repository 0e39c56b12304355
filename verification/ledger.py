"""The claims ledger: every check of SPEC section 9 for one scenario."""

import dataclasses
import textwrap
import time
import zlib

import casadi as ca
import numpy as np

from auvsym.budget import LONG_RUN_S, estimate_verification
from auvsym.closed_loop import FleetClosedLoop
from auvsym.run_plan import DEFAULTS

from . import actuation_claims, control_claims, float32, properties, quantizer_claims
from .falsify import FALSIFY_STARTS
from .lyapunov import FleetLyapunov, lyapunov_samples, lyapunov_verdicts
from .observer_bound import observer_checks
from .sampling_period import SampledLinearization, check_link_margin, check_sampling_period
from .theorem import Theorem1, theorem1

__all__ = ["Ledger", "verify", "CHECK_IDS"]

#: Check ids in ledger order (SPEC section 9).
CHECK_IDS = ("P1", "P2-printed", "P2", "P3", "eq8-printed", "log-sector", "lemma1", "eq45",
             "eq28", "eq28-literal", "tau-unique", "tau-residual", "eq30", "eq34", "eq54",
             "eq54-repaired", "eq66-printed", "eq66", "eq73", "node-V", "remark4", "sampling-period",
             "link-margin", "full-actuation", "certified-region", "certified-start", "float32-robust")


#: The checks that decide admissibility, hence the exit code (SPEC section
#: 12): eq. (28) with lambda_2, delta uniqueness, sampled-data stability at
#: dt, P1 for every vehicle, and Theorem 1's conclusion eq. (54) under
#: sampling and falsification; under ``[actuation] model = "vehicle"`` (SPEC
#: section 13) also full actuation and an initial state inside the certified
#: region (under the paper's ideal actuation these three are n/a, which
#: never blocks). The others (the proof's intermediate steps, the printed
#: slips, the quantizer lemmas, remarks) are findings: shown, not counted.
#:
#: P3 (``D + D^T > 0``) is a finding, not a condition, although SPEC section
#: 12 lists it: the proof of Theorem 1 never uses it. The damping enters
#: only through the dynamics in (39), and the law (49) cancels ``D(nu) nu``
#: exactly (no constant of (50)-(56) depends on ``D``); with the input
#: unquantized the closed loop is the same vector field whatever ``D`` is
#: (tests/test_verification.py). The BlueROV2's published damping, zero
#: linear sway, roll and yaw terms, fails P3 at rest and is kept as published.
ADMISSIBILITY = ("eq28", "tau-unique", "sampling-period", "P1", "eq54", "full-actuation",
                 "certified-region", "certified-start")


@dataclasses.dataclass(frozen=True)
class Ledger:
    """All verdicts for one scenario (and one controller)."""

    scenario: object
    theorem: Theorem1
    checks: tuple
    samples: int
    seed: int
    wall_time_s: float
    controller: dict = dataclasses.field(default_factory=lambda: {"source": "paper"})
    falsify: int = 0  #: optimizer starts per attacked check

    def __getitem__(self, check_id):
        for c in self.checks:
            if c.id == check_id:
                return c
        raise KeyError(check_id)

    @property
    def blocking(self):
        """The failing checks of `ADMISSIBILITY`: what makes the scenario
        (with this controller) not admissible."""
        return [c for c in self.checks if c.id in ADMISSIBILITY and c.verdict == "fails"]

    @property
    def admissible(self):
        """Every check of `ADMISSIBILITY` holds (SPEC section 12)."""
        return not self.blocking

    @property
    def failed(self):
        """Every check that fails, counted or not (findings included)."""
        return [c for c in self.checks if c.verdict == "fails"]

    @property
    def exit_code(self):
        """0 admissible, else 1 (SPEC section 12)."""
        return 0 if self.admissible else 1

    def to_json(self):
        """The JSON object of SPEC section 12."""
        th = self.theorem
        return {
            "scenario": self.scenario.name, "scenario_digest": self.scenario.digest,
            "controller": self.controller,
            "admissible": bool(self.admissible), "lambda_2": th.lambda_2, "lambda_max": th.lambda_max,
            "sigma": th.sigma, "sigma_max": th.sigma_max, "sigma_max_literal": th.sigma_max_literal,
            "delta": th.delta, "l": th.l, "beta": th.beta, "kappa": th.kappa,
            "kappa_statement": th.kappa_statement, "m_bar": th.m_bar, "m_low": th.m_low,
            "bounds_applicable": th.applicable, "bounds_reason": th.reason, "bounds": th.bounds,
            "repaired": th.repaired, "samples": self.samples, "seed": self.seed, "falsify_starts": self.falsify,
            "wall_time_s": self.wall_time_s, "admissibility_checks": list(ADMISSIBILITY),
            "blocking": [c.id for c in self.blocking], "failed": [c.id for c in self.failed],
            "exit_code": self.exit_code, "assumptions": self.assumptions, "checks": [c.to_json() for c in self.checks],
        }

    @property
    def assumptions(self):
        """Under which of Theorem 1's assumptions the checks were evaluated (SPEC section 14)."""
        links = self.scenario.links
        where = ("the scenario's link is the ideal one too" if links.ideal else
                 f"the scenario's link ({links.medium}, {links.schedule}, loss {links.loss:g}) enters "
                 f"sampling-period (the sampled loop over it, loss-free) and link-margin only")
        return ("Theorem 1 is continuous-time and loss-free: the paper's claims (P1 to eq73, node-V, remark4) "
                "are evaluated in continuous time with every message at once, every period; sampling-period "
                f"holds the command over the scenario's dt = {self.scenario.simulation.dt:g} s; {where}")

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
        rep = th.repaired
        if rep["premise"]:
            b = rep["bounds"]
            lines.append(f"repaired Theorem 1 (docs/theorem1-repaired.md): beta' = {rep['beta']:.6g}, kappa' = "
                         f"{rep['kappa']:.6g}; V3 <= {b['V3']:.4g}, |e_cc| <= {b['e_cc']:.4g} m, |e2| <= "
                         f"{b['e2']:.4g} rad, |e_v| <= {b['e_v']:.4g}")
        else:
            lines.append(f"repaired Theorem 1: premise fails: {rep['reason']}")
        lines += textwrap.wrap(f"assumptions: {self.assumptions}", width, subsequent_indent="  ")
        lines += ["", f"{'id':<16}{'verdict':<9}{'reading':<11}{'method':<10}{'samples':>9}"
                      f"{'violations':>11}{'worst':>12}{'worst rel':>12}{'optimizer':>12}"]
        for c in self.checks:
            mark = "*" if c.id in ADMISSIBILITY else " "
            opt = "" if c.falsification is None else _g(c.falsification["best_margin"])
            lines.append(f"{c.id + mark:<16}{c.verdict.upper() if c.verdict == 'fails' else c.verdict:<9}"
                         f"{c.reading:<11}{c.method:<10}{c.samples:>9}{c.violations:>11}{_g(c.worst):>12}"
                         f"{_g(c.worst_relative):>12}{opt:>12}")
        lines += ["* decides admissibility (the exit code); the others are findings, shown and not counted.",
                  "worst: smallest absolute margin (negative: violated); worst rel: smallest margin / scale; "
                  "optimizer: the smallest margin multistart IPOPT found", "", "evidence:"]
        for c in self.checks:
            lines.append(f"  {c.id} ({c.verdict}): {c.claim}")
            lines += textwrap.wrap(c.detail, width, initial_indent="      ", subsequent_indent="      ")
            if c.falsification is not None:
                lines += textwrap.wrap(_describe_falsification(c.falsification), width, initial_indent="      ",
                                       subsequent_indent="        ")
            if c.counterexample and c.verdict == "fails":
                cex = ", ".join(f"{k} = {_short(v)}" for k, v in c.counterexample.items())
                lines += textwrap.wrap("counterexample: " + cex, width, initial_indent="      ",
                                       subsequent_indent="        ")
        blocking, failed = [c.id for c in self.blocking], [c.id for c in self.failed]
        lines += ["", f"not admissible because of: {', '.join(blocking)}" if blocking else "admissible: every "
                  f"check of {', '.join(ADMISSIBILITY)} holds",
                  f"failing findings (not counted): {', '.join(f for f in failed if f not in blocking) or 'none'}; "
                  f"exit code {self.exit_code}"]
        return "\n".join(lines)


def _g(v):
    return "" if v is None or (isinstance(v, float) and np.isnan(v)) else f"{v:.4g}"


def _describe_falsification(f):
    what = "counterexample" if f["violates"] else "closest approach"
    point = ", ".join(f"{k} = {_short(np.asarray(v))}" for k, v in f["point"].items())
    return (f"optimizer: {f['starts']} starts, {f['runs']} IPOPT runs ({f['converged']} converged, "
            f"{f['seconds']:.1f} s), "
            f"best margin {f['best_margin']:.4g} (relative {f['best_relative']:.4g}); {what}: {point}")


def _short(v):
    if isinstance(v, np.ndarray):
        return np.array2string(v, precision=4, max_line_width=10_000, threshold=40)
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def _rng(seed, stream):
    """The random stream of one check (or group): seeded by `seed` and the
    stream's name, so a check's samples do not depend on which other checks
    ran before it (tau-residual is skipped for a user's controller)."""
    return np.random.default_rng([seed, zlib.crc32(stream.encode())])


def initial_tau_max(scenario, controller=None):
    """``|tau_k|`` per channel of each agent's controller at t = 0, max over agents (6,)."""
    loop = FleetClosedLoop(scenario, controller)
    tau = ca.vertcat(*loop.control(loop.x, loop.t)["tau"])
    f = ca.Function("tau0", [loop.x, loop.t], [tau])
    return np.abs(np.array(f(loop.initial_state, 0.0)).reshape(scenario.n, 6)).max(axis=0)


def _lyapunov(scenario, theorem, rng, samples, controller, falsify, say):
    """The Lyapunov checks (`verification.lyapunov`) and, on the same fleet
    samples and from the same random stream, the observer's eq. (66)
    (`verification.observer_bound`)."""
    fl = FleetLyapunov(scenario, theorem, controller)
    s = lyapunov_samples(fl, rng, samples)
    return lyapunov_verdicts(fl, s, falsify, say) + observer_checks(fl, rng, s)


def verify(scenario, samples=DEFAULTS.samples, seed=0, tau_max=None, progress=None, controller=None,
           falsify=FALSIFY_STARTS, float32_error=None):
    """Run every check of the ledger on `scenario`.

    Parameters
    ----------
    samples : int
        Samples per sampled check (> 0).
    seed : int
        Seed of every sampler and of the optimizer's starts (>= 0); the same
        seed gives the same ledger.
    tau_max : array-like (6,), optional
        Bound of ``|tau_k|`` for Remark 4 (default: the controllers' output at
        the initial state; a simulation's peak is better).
    progress : callable, optional
        ``progress(check_id)`` before each group of checks (e.g. to stderr).
    controller : auvsym.user_controller.UserController, optional
        A user's controller judged in place of the paper's (every agent):
        the checks that depend on the controller (eq30, eq34, eq54, node-V,
        sampling-period, remark4's tau bound) use it; tau-residual, a
        property of the paper's eq. (49) solver, is then ``n/a``.
    falsify : int
        Optimizer starts per attacked inequality (`verification.falsify`);
        0 samples only.
    float32_error : verification.float32.Float32Error, optional
        What the single-precision C controller's rounding measured
        (`verification.float32.measure`): ``float32-robust`` judges it; without
        it that check is n/a.

    Returns
    -------
    Ledger
    """
    estimate = estimate_verification(scenario.n, samples)  # refuses what cannot fit in memory
    if controller is not None:
        controller.require_symbolic()
    start = time.perf_counter()
    say = progress or (lambda _: None)
    if estimate.seconds > LONG_RUN_S:
        say(f"long run ahead: {estimate.describe()}")
    th = theorem1(scenario)
    per_agent = None if controller is None else [controller.function] * scenario.n
    checks = []
    say("P1-P3")
    checks += [properties.check_P1(scenario), properties.check_P2_printed(scenario, _rng(seed, "P2-printed"), samples),
               properties.check_P2(scenario, _rng(seed, "P2"), samples),
               properties.check_P3(scenario, _rng(seed, "P3"), samples)]
    say("quantizers")
    checks += [quantizer_claims.check_eq8_printed(scenario, _rng(seed, "eq8-printed"), samples),
               quantizer_claims.check_log_sector(scenario, _rng(seed, "log-sector"), samples),
               quantizer_claims.check_lemma1(scenario, _rng(seed, "lemma1"), samples)]
    say("eq45, eq28, tau")
    checks += [control_claims.check_eq45(_rng(seed, "eq45"), samples), control_claims.check_eq28(th),
               control_claims.check_eq28_literal(th), control_claims.check_tau_unique(scenario)]
    if controller is None:
        checks.append(control_claims.check_tau_residual(scenario, _rng(seed, "tau-residual"), samples))
    else:
        checks.append(control_claims.tau_residual_not_applicable(controller.label))
    say("Lyapunov (eq30, eq34, eq54, eq54-repaired, node-V, eq73, eq66)")
    checks += _lyapunov(scenario, th, _rng(seed, "lyapunov"), samples, per_agent, falsify, say)
    say("remark4, sampling-period")
    if tau_max is None:
        tau_max, source = initial_tau_max(scenario, per_agent), "controller output at t = 0"
    else:
        source = "given"
    lin = SampledLinearization.of(scenario, controller=per_agent)  # one linearization for both
    checks += [quantizer_claims.check_remark4(scenario, tau_max, source),
               check_sampling_period(scenario, per_agent, lin), check_link_margin(scenario, per_agent, lin)]
    checks.append(actuation_claims.check_full_actuation(scenario))
    if not scenario.actuation.ideal:
        say("certified-region")
    checks += actuation_claims.check_certified_region(scenario, th, {c.id: c for c in checks},
                                                      _rng(seed, "certified-region"), samples, falsify, per_agent)
    checks.append(float32.check_float32_robust(scenario, th, {c.id: c for c in checks}, float32_error))
    order = {cid: k for k, cid in enumerate(CHECK_IDS)}
    checks.sort(key=lambda c: order[c.id])
    return Ledger(scenario=scenario, theorem=th, checks=tuple(checks), samples=samples, seed=seed,
                  wall_time_s=time.perf_counter() - start,
                  controller={"source": "paper"} if controller is None else controller.to_json(),
                  falsify=falsify)
