"""One trial of a tune: its scenario, its checks cheapest first, its draws, its objectives.

A trial (`run_trial`, the Dask task on a worker) is the scenario with the
trial's values set, then, each stage only if the one before passed:

1. **the model-level checks** that cost milliseconds (`MODEL_CHECKS`): the
   scenario's validation, eq. (28) with lambda_2, the uniqueness of eq.
   (49)'s tau, the full actuation of every vehicle (under ``[actuation]
   model = "vehicle"``) and the stability of the sampled loop at the
   scenario's control period and over its link (`auvsym.sweep_point.admissibility`);
   a trial that fails one is *pruned*, with the check and its evidence, and
   simulates nothing;
2. **the start against the certified region** (under ``[actuation] model =
   "vehicle"``, about 2 s): a saturating state found by a cheap search bounds
   the certified level ``c*`` from above; a start whose gauge is at least
   that bound lies outside ``Omega(c*)`` for sure, and ``verify``'s
   certified-start would fail (`start_outside_region`);
3. **the simulations** of the tune's Monte-Carlo draws, the same for every
   trial (`auvsym.sweep_point.perturbed`), with the C controllers in the
   loop (`auvsym.sweep_point.simulation_columns`): a draw that diverges
   prunes the trial; one whose actuators are commanded at a limit for more
   than ``max_saturated`` of its steps, or whose commanded |tau| exceeds
   ``max_force`` (a limit on the paper's free 6-vector under the ideal
   actuation), ends it *infeasible* (its constraint above 0; the draws
   after it are not run).

The objectives (`auvsym.tune_definition.OBJECTIVES`) are means over the
draws run. The trial's record (`TrialRecord`) is what the study and
``trials.jsonl`` keep.

It ties the core to ``auvsym.verification`` (the model-level checks), like
`auvsym.sweep_point`.
"""

import dataclasses
import math
import time

import numpy as np

from .errors import AuvsymError, AuvsymRuntimeError, ScenarioError
from .sweep_files import RowStatus
from .simulation import single_threaded
from .sweep_point import admissibility, perturbed, simulation_columns
from .tune_definition import OBJECTIVES

__all__ = ["TrialRecord", "run_trial", "run_draws", "MODEL_CHECKS", "PRUNED_BY", "TRIAL_STATES", "model_checks",
           "start_outside_region", "certify_start", "needs_certificate", "feasible", "merged_draws"]

#: The model-level checks, in the order they run (cheapest first).
MODEL_CHECKS = ("validation", "eq28", "tau-unique", "full-actuation", "sampling-period")
#: What may prune a trial, in the order it runs: the model-level checks, the
#: start against the certified region (`start_outside_region`), a divergence.
PRUNED_BY = (*MODEL_CHECKS, "certified-start", "divergence")
#: Random states and IPOPT runs of the certified region's cheap bound (`start_outside_region`):
#: about 2 s on the BlueROV2 formation, against 17 s for the ledger's search at one start a margin.
REGION_SAMPLES, REGION_SOLVES = 8000, 10
#: How a trial ends.
TRIAL_STATES = ("complete", "pruned", "failed")


def feasible(state, constraints):
    """A trial's feasibility: complete, every constraint value <= 0 (Optuna's convention)."""
    return state == "complete" and all(v <= 0 for v in constraints.values())


@dataclasses.dataclass(frozen=True)
class TrialRecord:
    """One trial's outcome (plain data; ``trials.jsonl`` holds `to_dict`)."""

    number: int
    params: dict
    state: str  #: one of `TRIAL_STATES`
    pruned_by: str | None = None  #: one of `PRUNED_BY`
    reason: str | None = None
    objectives: dict | None = None  #: name -> mean over the draws run
    constraints: dict | None = None  #: name -> value (<= 0: satisfied)
    draws: int = 0  #: draws simulated
    readings: dict | None = None  #: the model-level checks' numbers
    wall_time_s: float = 0.0
    #: `certify_start`'s result, for a trial that was a candidate best under ``model = "vehicle"``
    certified: dict | None = None

    @property
    def feasible(self):
        """Complete with every constraint satisfied (`feasible`)."""
        return feasible(self.state, self.constraints)

    def to_dict(self):
        return {**dataclasses.asdict(self), "feasible": self.feasible}


def needs_certificate(record):
    """Whether a complete trial may be the tune's best only with a certified
    start (it flew its actuators: the cheap region bound was read)."""
    return record["state"] == "complete" and "start_gauge" in (record.get("readings") or {})


def model_checks(sc):
    """``(None, readings)`` when every model-level check holds, else
    ``((check id, evidence), readings)`` of the first that fails."""
    from .verification.actuation_claims import check_full_actuation
    from .verification.control_claims import check_eq28, check_tau_unique
    from .verification.theorem import theorem1
    readings = {}
    th = theorem1(sc)
    for check in (check_eq28(th), check_tau_unique(sc), check_full_actuation(sc)):
        readings[check.id] = check.worst
        if check.verdict == "fails":
            return (check.id, check.detail), readings
    adm = admissibility(sc)
    readings.update(sigma_max=adm["sigma_max"], spectral_radius=adm["spectral_radius"])
    if not adm["sampling_stable"]:
        return ("sampling-period", f"the sampled loop's spectral radius {adm['spectral_radius']:.6g} >= 1 at dt = "
                                   f"{sc.simulation.dt:g} s" + ("" if sc.links.ideal else " over the link")), readings
    return None, readings


def start_outside_region(sc, seed):
    """``(None or evidence, readings)``: whether the scenario's start lies
    outside the certified region ``Omega(c*)`` for sure (under ``[actuation]
    model = "vehicle"``; None under the ideal actuation). A saturating state
    found by `verification.actuation_claims.CertifiedRegion.upper_bound`
    bounds ``c*`` from above; a start whose gauge is at least that bound is
    outside, so ``verify``'s certified-start fails. Below it the start may
    still be outside: the proof's ``verify`` decides."""
    if sc.actuation.ideal:
        return None, {}
    from .verification.actuation_claims import CertifiedRegion
    region = CertifiedRegion(sc)
    bound, _, _ = region.upper_bound(np.random.default_rng([seed, 1]), REGION_SAMPLES, REGION_SOLVES)
    start = region.gauge_of(region.loop.initial_state)[0]
    readings = {"region_bound": bound if math.isfinite(bound) else None, "start_gauge": start}
    if start >= bound:
        return (f"the start's gauge max(V3, m_low k_e1^2 Vn) = {start:.6g} >= {bound:.6g}, the gauge of a "
                f"saturating state found (an upper bound of c*): the start is outside Omega(c*)"), readings
    return None, readings


#: The certification of a candidate best (`certify_start`): the ledger's search at one IPOPT start per broken
#: margin and these samples (about 17 s on the BlueROV2 formation; `verify`'s default budget is 8 starts).
CERTIFY_STARTS, CERTIFY_SAMPLES = 1, 1000


def certify_start(scenario, params, seed):
    """Whether the trial's start lies inside its certified region
    ``Omega(c*)``, ``c*`` found as the ledger's ``certified-region`` finds it
    (`verification.actuation_claims.CertifiedRegion.level`) at a smaller
    budget (`CERTIFY_STARTS`, `CERTIFY_SAMPLES`): the Dask task the tune runs
    for a trial that would be its best (`auvsym.tune`), before it may be.

    Returns
    -------
    dict
        ``holds``, ``c_star``, ``start_gauge``, ``solves``, ``wall_time_s``.
    """
    from .verification.actuation_claims import CertifiedRegion
    start = time.perf_counter()
    with single_threaded():
        sc = scenario.with_values(params)
        region = CertifiedRegion(sc)
        lv = region.level(np.random.default_rng([seed, 2]), CERTIFY_STARTS, CERTIFY_SAMPLES)
        g0 = region.gauge_of(region.loop.initial_state)[0]
    return {"holds": bool(g0 < lv["c_star"]), "c_star": lv["c_star"], "start_gauge": float(g0),
            "solves": lv["solves"], "wall_time_s": time.perf_counter() - start}


def run_draws(sc, seed, draws, duration, max_saturated, max_force=None, stop_early=True):
    """Simulate draws `draws` of `seed` of `sc` (`auvsym.sweep_point.perturbed`).

    Returns
    -------
    dict
        ``metrics`` (one dict of row columns per draw run), ``diverged``
        (``(draw, reason)`` or None), ``failed`` (the error or None),
        ``saturated_max`` (largest fraction of steps an actuator was at a
        limit; 0 under the ideal actuation), ``force_max`` (largest peak
        commanded |tau| component) and ``over`` (the draws above
        `max_saturated` or `max_force`). With `stop_early`, the first
        divergence, failure or draw over a limit ends it.
    """
    out = {"metrics": [], "diverged": None, "failed": None, "saturated_max": 0.0, "force_max": 0.0, "over": []}
    with single_threaded():
        for d in draws:
            if _draw(sc, seed, d, duration, max_saturated, max_force, out) and stop_early:
                break
    return out


def _draw(sc, seed, d, duration, max_saturated, max_force, out):
    """One draw of `run_draws` into `out`; True if it ended the draws (a divergence, a failure, a limit)."""
    cols = simulation_columns(perturbed(sc, seed, d), duration)
    if cols.get("status") == RowStatus.DIVERGED:
        out["diverged"] = (d, f"draw {d} diverged at t = {cols['diverged_t']:g} s (agent "
                              f"{cols['diverged_agent']}): {cols['reason']}")
    elif cols.get("status") == RowStatus.FAILED:
        out["failed"] = f"draw {d}: {cols['reason']}"
    else:
        m = cols["metrics"]
        out["metrics"].append(m)
        sat = m.get("saturated_fraction_max") or 0.0
        out["saturated_max"] = max(out["saturated_max"], sat)
        out["force_max"] = max(out["force_max"], m["tau_peak"])
        if sat > max_saturated or (max_force is not None and m["tau_peak"] > max_force):
            out["over"].append(d)
    return bool(out["diverged"] or out["failed"] or out["over"])


def merged_draws(client, sc, seed, draws, duration, max_saturated, max_force=None):
    """`run_draws` of each of `draws` as a task of its own on `client`, every
    draw run (none stops the others), merged: ``metrics``, ``diverged`` and
    ``failed`` (the reasons), ``over`` (the draws over a limit),
    ``saturated_max``, ``force_max``."""
    scattered = client.scatter(sc, broadcast=True, hash=False)
    results = client.gather([client.submit(run_draws, scattered, seed, [d], duration, max_saturated, max_force, False,
                                           pure=False) for d in draws])
    return {"metrics": [m for r in results for m in r["metrics"]],
            "diverged": [r["diverged"][1] for r in results if r["diverged"]],
            "failed": [r["failed"] for r in results if r["failed"]],
            "over": [d for r in results for d in r["over"]],
            "saturated_max": max((r["saturated_max"] for r in results), default=0.0),
            "force_max": max((r["force_max"] for r in results), default=0.0)}


def objective_values(metrics, names, horizon, links):
    """The objectives `names` over the draws' `metrics` (means; a draw that
    never converged counts the horizon; `links` the directed links, for the
    on-change load over the ideal link)."""
    out = {}
    for name in names:
        col = OBJECTIVES[name].column
        vals = []
        for m in metrics:
            v = m.get(col)
            if name == "convergence" and v is None:
                v = horizon
            elif name == "bits" and v is None:
                v = (m.get("bits_on_change_per_link") or 0.0) * links
            vals.append(float(v))
        out[name] = float(np.mean(vals))
    return out


def constraint_values(runs, max_saturated, max_force):
    """The constraints of the draws `runs` (`run_draws`), each <= 0 when it holds."""
    out = {"saturation": runs["saturated_max"] - max_saturated}
    if max_force is not None:
        out["force"] = runs["force_max"] - max_force
    return out


def _over(runs, max_saturated, max_force):
    """Why the first draw over a limit is, in words."""
    d, m = runs["over"][0], runs["metrics"][-1]
    sat = m.get("saturated_fraction_max") or 0.0
    if sat > max_saturated:
        return f"draw {d}: an actuator at a limit for {100 * sat:.3g} % of the steps (> {100 * max_saturated:g} %)"
    return f"draw {d}: a commanded |tau| component of {m['tau_peak']:.6g} (> {max_force:g})"


def run_trial(scenario, number, params, objectives, monte_carlo, seed, duration, max_saturated, max_force=None):
    """One trial (module docstring, the Dask task; its runs on one thread, one
    worker per core): its `TrialRecord` as plain data (`to_dict`)."""
    with single_threaded():
        return _run_trial(scenario, number, params, objectives, monte_carlo, seed, duration, max_saturated,
                          max_force)


def _run_trial(scenario, number, params, objectives, monte_carlo, seed, duration, max_saturated, max_force):
    start = time.perf_counter()

    def record(state, **kw):
        return TrialRecord(number, dict(params), state, wall_time_s=time.perf_counter() - start, **kw).to_dict()
    try:
        sc = scenario.with_values(params)
    except ScenarioError as exc:
        return record("pruned", pruned_by="validation", reason=str(exc))
    try:
        failed, readings = model_checks(sc)
    except (AuvsymError, AuvsymRuntimeError) as exc:
        return record("failed", reason=f"{type(exc).__name__}: {exc}")
    if failed is not None:
        return record("pruned", pruned_by=failed[0], reason=failed[1], readings=readings)
    try:
        outside, region = start_outside_region(sc, seed)
    except (AuvsymError, AuvsymRuntimeError) as exc:
        return record("failed", reason=f"{type(exc).__name__}: {exc}", readings=readings)
    readings.update(region)
    if outside is not None:
        return record("pruned", pruned_by="certified-start", reason=outside, readings=readings)
    horizon = duration if duration is not None else sc.simulation.duration
    runs = run_draws(sc, seed, range(monte_carlo), duration, max_saturated, max_force)
    n = len(runs["metrics"])
    if runs["diverged"]:
        return record("pruned", pruned_by="divergence", reason=runs["diverged"][1], readings=readings, draws=n + 1)
    if runs["failed"]:
        return record("failed", reason=runs["failed"], readings=readings, draws=n + 1)
    values = objective_values(runs["metrics"], objectives, horizon, len(sc.graph.directed_edges))
    if not all(math.isfinite(v) for v in values.values()):  # a NaN objective is a violation, never a best
        return record("failed", reason=f"an objective is not finite: {values}", readings=readings, draws=n)
    return record("complete", objectives=values, draws=n, readings=readings,
                  constraints=constraint_values(runs, max_saturated, max_force),
                  reason=_over(runs, max_saturated, max_force) if runs["over"] else None)
