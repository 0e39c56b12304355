"""Tuning: gains a vehicle can fly, found by search and proved by the ledger.

What ``auvsym tune`` does, as a library (`run_tune`, behind
`auvsym.app.tune`). A tune is its definition (`auvsym.tune_definition`: the
searched keys, the objectives, the draws, the digest), its trials
(`auvsym.tune_trial`: the model-level checks, then the simulations, one Dask
task each) and an Optuna study that proposes them:

* **the engine**: Optuna's TPE sampler (multivariate, with a constant liar
  for the trials in flight; Optuna's default since v5 for one objective and
  several), told the constraint (the actuators' saturation above the
  allowed fraction, `optuna.trial.Trial.set_constraint`); a trial pruned by
  a check is told *pruned*;
* **the cluster**: the sweep's (`auvsym.sweep_cluster`): an embedded
  LocalCluster or a ``tcp://`` scheduler, one trial in flight per worker
  thread, the scenario scattered once. A trial compiles nothing: the chunks
  read gains and quantizer numbers from their state (`auvsym.state_layout`),
  so every trial after a worker's first loads its compiled chunk from the
  compile cache. A worker that dies has its trial rescheduled by Dask;
* **resumption**: the study lives in ``study.journal`` in the output
  directory (Optuna's journal storage: a file, no server), named by the
  definition's digest. A rerun with the same definition continues it: the
  finished trials are kept, a trial in flight when the run stopped is marked
  failed (``interrupted``) and asked again with the same values. More
  ``--trials`` continue the same study;
* **the proof**: the best trial (one objective; with several, the Pareto
  trial best in the first) is written as ``tuned.toml``, re-verified by the
  claims ledger at `verify`'s default budget and re-simulated on ``fresh``
  Monte-Carlo draws that the search never used. The tune holds only if both
  do (`TuneResult.exit_code`).

Its files: ``tuned.toml``, ``trials.jsonl``, ``trials.csv``, ``pareto.csv``,
``tune.json`` (definition, digest, engine and versions, totals, best,
proof), and figures (each objective over the trials; the Pareto front; the
parameters' importances, Optuna's PED-ANOVA, with two keys or more).
"""

import contextlib
import csv
import dataclasses
import io
import math
import time
import uuid
import warnings
from pathlib import Path

import numpy as np

from . import runs
from .errors import OutputError
from .files import atomic_write, json_text, output_dir, plain
from .scenario import WORD, scenario_to_toml
from .sweep_cluster import check_scheduler, check_workers, cluster
from .sweep_files import csv_cell
from .tune_definition import OBJECTIVES
from .tune_trial import (PRUNED_BY, TRIAL_STATES, TrialRecord, certify_start, feasible, merged_draws,
                         needs_certificate, run_trial)
from .validation import check_name, printable

__all__ = ["TuneResult", "run_tune", "JOURNAL", "FILES", "pareto_front"]

#: The study's storage in the output directory.
JOURNAL = "study.journal"
#: The tune's files (figures aside).
FILES = ("tune.json", "trials.jsonl", "trials.csv", "pareto.csv", "tuned.toml")


@dataclasses.dataclass(frozen=True)
class TuneResult:
    """What `run_tune` wrote and found."""

    out: object  #: pathlib.Path of the tune's directory
    trials: list  #: every finished trial's record (`auvsym.tune_trial.TrialRecord.to_dict`), by number
    computed: int  #: trials run by this call (the others were finished before)
    best: dict | None  #: the record of the best trial (None: no feasible trial)
    pareto: list  #: the records of the Pareto front (one objective: the best trial)
    proof: dict | None  #: the best trial's re-verification and fresh draws (None: not run)
    summary: dict  #: the content of ``tune.json``
    figures: dict  #: figure id -> path

    @property
    def exit_code(self):
        """0 when the best trial's proof holds, else 1 (SPEC section 15)."""
        return 0 if self.proof is not None and self.proof["holds"] else 1


def pareto_front(records, names):
    """The feasible records no other feasible record dominates on objectives `names` (by trial number)."""
    feasible = [r for r in records if r["feasible"]]
    vals = [[r["objectives"][n] for n in names] for r in feasible]
    front = [r for r, v in zip(feasible, vals)
             if not any(all(a <= b for a, b in zip(w, v)) and any(a < b for a, b in zip(w, v)) for w in vals)]
    return sorted(front, key=lambda r: r["number"])


def _sampler(definition, resumed):
    """Optuna's TPE (its default since v5 for one objective and several:
    multivariate, a constant liar for the trials in flight), seeded by the
    tune's seed and the trials the study already holds (`resumed`): a
    resumed study draws new values, not its first run's again."""
    import optuna
    seed = int(np.random.SeedSequence([definition.seed, resumed]).generate_state(1)[0])
    return optuna.samplers.TPESampler(seed=seed, multivariate=True, constant_liar=True)


def _journal(out):
    """Optuna's journal storage on ``out/study.journal``: never through a link (the file and its lock)."""
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend, JournalFileOpenLock
    path = out / JOURNAL
    for p in (path, out / (JOURNAL + ".lock")):
        if p.is_symlink() or (p.exists() and not p.is_file()):
            raise OutputError(f"{p}: is not a regular file (a link?); auvsym writes the study there and never "
                              f"through a link: remove it")
    return JournalStorage(JournalFileBackend(str(path), lock_obj=JournalFileOpenLock(str(path) + ".lock")))


def _open_study(definition, out):
    import optuna
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(storage=_journal(out), study_name=f"auvsym-{definition.digest[:32]}",
                                directions=definition.directions, sampler=_sampler(definition, 0),
                                load_if_exists=True)
    study.sampler = _sampler(definition, len(study.get_trials(deepcopy=False)))
    study.set_user_attr("definition", plain(definition.to_dict()))
    return study


def _recover(study):
    """Trials left running by an interrupted run: failed (``interrupted``),
    and their values asked again first. Returns how many."""
    from optuna.trial import TrialState
    left = study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
    for t in left:  # failed without a record: what `_interrupted` counts
        study.tell(t.number, state=TrialState.FAIL)
        study.enqueue_trial(t.params, user_attrs={"repeats": t.number})
    return len(left)


def _interrupted(study):
    """Trials a run left in flight (failed without a record, `_recover`)."""
    from optuna.trial import TrialState
    return sum("record" not in t.user_attrs for t in study.get_trials(deepcopy=False, states=(TrialState.FAIL,)))


def _finished(study, definition):
    """The records of the finished trials (interrupted ones aside), by
    number; a record that is not one this definition writes (a journal
    edited by hand) is dropped, and feasibility is recomputed, never read."""
    from optuna.trial import TrialState
    done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL))
    out = []
    for t in done:
        r = t.user_attrs.get("record")
        if _valid_record(r, t.number, definition):
            cert = r.get("certified")
            if cert is not None:  # read back: its verdict recomputed from its numbers
                cert = {**cert, "holds": "error" not in cert and cert["start_gauge"] < cert["c_star"]}
            out.append({**r, "certified": cert, "feasible": feasible(r["state"], r["constraints"] or {})})
    return sorted(out, key=lambda r: r["number"])


def _finite(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _valid_record(r, number, definition):
    """`r` is a trial record of `definition` for trial `number` (`auvsym.tune_trial.TrialRecord.to_dict`)."""
    keys = {p.key for p in definition.params}
    if not (isinstance(r, dict) and r.get("number") == number and r.get("state") in TRIAL_STATES
            and isinstance(r.get("params"), dict) and set(r["params"]) == keys
            and all(_finite(v) or (isinstance(v, str) and WORD.fullmatch(v)) for v in r["params"].values())
            and (r.get("reason") is None or isinstance(r["reason"], str))
            and (r.get("pruned_by") is None or r["pruned_by"] in PRUNED_BY)
            and _finite(r.get("draws", 0)) and _finite(r.get("wall_time_s", 0.0))):
        return False
    cert = r.get("certified")
    if cert is not None and not (isinstance(cert, dict) and ("error" in cert or (
            _finite(cert.get("c_star")) and _finite(cert.get("start_gauge"))))):
        return False
    if r["state"] != "complete":
        return True
    obj, cons = r.get("objectives"), r.get("constraints")
    return (isinstance(obj, dict) and set(obj) == set(definition.objectives) and all(map(_finite, obj.values()))
            and isinstance(cons, dict) and cons and all(map(_finite, cons.values())))


def _tell(study, trial, record, names):
    from optuna.trial import TrialState
    trial.set_user_attr("record", plain(record))
    if record["state"] == "complete":
        for name, value in record["constraints"].items():  # <= 0 feasible: the sampler prefers those
            trial.set_constraint(name, float(value))
        study.tell(trial, [record["objectives"][n] for n in names])
    elif record["state"] == "pruned":
        study.tell(trial, state=TrialState.PRUNED)
    else:
        study.tell(trial, state=TrialState.FAIL)


def eligible(record):
    """Whether a finished trial may be the tune's best: feasible and, if it
    flew its actuators, with its start certified (`auvsym.tune_trial.certify_start`)."""
    return record["feasible"] and (not needs_certificate(record) or bool((record.get("certified") or {}).get("holds")))


def _dominated(record, others, names):
    """Some record of `others` is at least as good as `record` on every objective."""
    v = [record["objectives"][n] for n in names]
    return any(all(o["objectives"][n] <= x for n, x in zip(names, v)) for o in others)


def _failed_record(number, params, exc):
    return TrialRecord(number, params, "failed", reason=f"{type(exc).__name__}: {exc}").to_dict()


def _certified(record, cert):
    """`record` with its start's certificate (`auvsym.tune_trial.certify_start`, or the error that stopped it)."""
    record = {**record, "certified": cert, "constraints": dict(record["constraints"])}
    if "error" in cert:
        record["constraints"]["certified_start"] = 1.0
        record["reason"] = f"the start could not be certified: {cert['error']}"
    else:
        record["constraints"]["certified_start"] = cert["start_gauge"] - cert["c_star"]
        if not cert["holds"]:
            record["reason"] = (f"the start's gauge {cert['start_gauge']:.6g} >= c* = {cert['c_star']:.6g}: outside "
                                f"its certified region (certify_start, {cert['solves']} IPOPT runs)")
    record["feasible"] = feasible(record["state"], record["constraints"])
    return record


def _run(study, definition, client, todo, progress, say, before):
    """Run `todo` trials, one task in flight per worker thread. A trial that
    flew its actuators and would be the best so far (no eligible trial as
    good on every objective) is certified first (`auvsym.tune_trial.certify_start`,
    a task of its own), and told to the study with its certificate."""
    from distributed import as_completed
    dists = {p.key: p.distribution() for p in definition.params}
    scenario = client.scatter(definition.scenario, broadcast=True, hash=False)
    slots = max(1, sum(client.nthreads().values()))
    pending, queue = {}, as_completed()
    run_id = uuid.uuid4().hex[:8]
    best = [r for r in before if eligible(r)]
    asked = done = 0
    start = time.perf_counter()

    def submit():
        trial = study.ask(dists)
        params = {k: (v if isinstance(v, str) else (int(v) if isinstance(v, int) else float(v)))
                  for k, v in trial.params.items()}
        fut = client.submit(run_trial, scenario, trial.number, params, definition.objectives, definition.monte_carlo,
                            definition.seed, definition.duration, definition.max_saturated, definition.max_force,
                            key=f"auvsym-trial-{run_id}-{trial.number}", pure=False)
        pending[fut] = ("trial", trial, params)
        queue.add(fut)
    for _ in range(min(slots, todo)):
        submit()
        asked += 1
    for fut in queue:
        kind, trial, held = pending.pop(fut)
        if kind == "trial":
            try:
                record = fut.result()
            except Exception as exc:  # noqa: BLE001 -- a task lost for good (its worker killed too often) fails alone
                record = _failed_record(trial.number, held, exc)
            if record["feasible"] and needs_certificate(record) and not _dominated(record, best, definition.objectives):
                say(f"trial {record['number']} would be the best so far: certifying its start")
                cfut = client.submit(certify_start, scenario, record["params"], definition.seed,
                                     key=f"auvsym-certify-{run_id}-{trial.number}", pure=False)
                pending[cfut] = ("certify", trial, record)
                queue.add(cfut)
                continue
        else:
            try:
                record = _certified(held, fut.result())
            except Exception as exc:  # noqa: BLE001 -- as a trial's task
                record = _certified(held, {"holds": False, "error": f"{type(exc).__name__}: {exc}"})
        _tell(study, trial, record, definition.objectives)
        if eligible(record):
            best.append(record)
        done += 1
        if progress:
            progress(done, todo, (time.perf_counter() - start) / done * (todo - done))
        if asked < todo:
            submit()
            asked += 1


def _best(records, names):
    """The best `eligible` record (one objective), or the Pareto record best in the first; and the front."""
    front = pareto_front([r for r in records if eligible(r)], names)
    best = min(front, key=lambda r: (r["objectives"][names[0]], r["number"])) if front else None
    return best, front


def _columns(definition):
    keys = [p.key for p in definition.params]
    return (["number", "state", "pruned_by", "feasible", *keys, *definition.objectives, "saturation_excess",
             "force_excess", "certified", "draws", "wall_time_s", "reason"])


def _csv(records, definition):
    keys = [p.key for p in definition.params]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(_columns(definition))
    for r in records:
        obj, cons = r["objectives"] or {}, r["constraints"] or {}
        w.writerow([csv_cell(v) for v in (r["number"], r["state"], r["pruned_by"], r["feasible"],
                                          *(r["params"].get(k) for k in keys),
                                          *(obj.get(n) for n in definition.objectives), cons.get("saturation"),
                                          cons.get("force"), (r.get("certified") or {}).get("holds"),
                                          r["draws"], r["wall_time_s"], r["reason"])])
    return buf.getvalue()


def _totals(records, interrupted):
    states = [r["state"] for r in records]
    return {"trials": len(records), "complete": states.count("complete"),
            "feasible": sum(r["feasible"] for r in records), "pruned": states.count("pruned"),
            "pruned_by": {c: sum(r["pruned_by"] == c for r in records) for c in PRUNED_BY},
            "failed": states.count("failed"), "interrupted": interrupted,
            "certified": sum(r.get("certified") is not None for r in records),
            "certified_holds": sum(bool((r.get("certified") or {}).get("holds")) for r in records),
            "eligible": sum(eligible(r) for r in records)}


def tuned_scenario(definition, best, out):
    """The scenario of the best trial, named, described and marked (``[tuning]``) as tuned in `out`."""
    from .scenario import TuningOrigin
    sc = definition.scenario.with_values(best["params"])
    name = f"{sc.name}-tuned" if check_name(f"{sc.name}-tuned") is None else sc.name
    return sc.with_changes(name=name, description=(f"{sc.description} (tuned by auvsym tune: study "
                                                   f"{definition.digest[:16]}, trial {best['number']})"),
                           tuning=TuningOrigin(definition.digest, best["number"], _shown(Path(out).resolve())))


def _shown(path):
    """`path` as ``[tuning] directory`` holds it: "" if it is not printable text (it would not load back)."""
    text = str(path)
    return text if printable(text) == text else ""


def _tuned_toml(definition, best, tuned, engine, proof):
    """``tuned.toml``: the best scenario, with a header of how it was found
    and whether its proof holds (our numbers and keys only)."""
    obj = ", ".join(f"{n} = {best['objectives'][n]:.6g} {OBJECTIVES[n].unit}" for n in definition.objectives)
    if proof is None:
        proved = "not proved (--no-proof)"
    elif proof["holds"]:
        proved = (f"proof holds: verify exits 0 at its default budget, and {len(proof['fresh']['draws'])} fresh "
                  f"Monte-Carlo draws stay within the limits")
    else:
        proved = "proof FAILS: " + "; ".join(proof["why"])
    header = [f"# tuned by auvsym tune: trial {best['number']} of study {definition.digest[:16]} "
              f"({engine['sampler']}, optuna {engine['optuna']})",
              "# searched: " + ", ".join(_describe_param(p) for p in definition.params),
              f"# objectives (means over {definition.monte_carlo} Monte-Carlo draws of {definition.horizon:g} s, "
              f"seed {definition.seed}): {obj}",
              "# best values: " + ", ".join(f"{k} = {_value(v)}" for k, v in best["params"].items()),
              f"# {proved} (tune.json)"]
    # one line each, whatever a reason holds (a newline would end the comment and start TOML)
    return "\n".join(printable(line) for line in header) + "\n" + scenario_to_toml(tuned)


def _describe_param(p):
    if p.choices is not None:
        return f"{p.key} in {{{', '.join(_value(v) for v in p.choices)}}}"
    return f"{p.key} in [{p.low:g}, {p.high:g}]{' (log)' if p.log else ''}"


def _value(v):
    return v if isinstance(v, str) else f"{v:.6g}"


def _prove(definition, tuned, client, say):
    """The best trial's proof: `auvsym verify` at its default budget, and
    ``fresh`` draws never used by the search (draws ``monte_carlo`` on)."""
    from .run_plan import DEFAULTS
    from .verification import verify
    say("proving the best trial: the claims ledger at verify's default budget")
    ledger = verify(tuned, samples=DEFAULTS.samples, seed=DEFAULTS.seed, falsify=DEFAULTS.falsify,
                    progress=lambda s: say(f"verify: {s}"))  # `auvsym verify`'s defaults, the one table
    draws = range(definition.monte_carlo, definition.monte_carlo + definition.fresh)
    say(f"proving the best trial: {definition.fresh} fresh Monte-Carlo draws")
    runs_ = merged_draws(client, tuned, definition.seed, draws, definition.duration, definition.max_saturated,
                         definition.max_force)
    diverged, failed, over, sat, force = (runs_[k] for k in ("diverged", "failed", "over", "saturated_max",
                                                             "force_max"))
    fresh_holds = not (diverged or failed or over)
    verify_holds = ledger.exit_code == 0
    why = []
    if not verify_holds:
        why.append(f"verify: not admissible ({', '.join(c.id for c in ledger.blocking)} fail)")
    if diverged or failed:
        why.append(f"fresh draws: {len(diverged)} diverged, {len(failed)} failed" +
                   (f" ({(diverged or failed)[0]})" if diverged or failed else ""))
    if over:
        why.append(f"fresh draws: {len(over)} over a limit: actuators at a limit for up to {100 * sat:.3g} % of "
                   f"the steps (allowed {100 * definition.max_saturated:g} %)" +
                   ("" if definition.max_force is None else
                    f", a commanded |tau| up to {force:.6g} (allowed {definition.max_force:g})"))
    metrics = runs_["metrics"]
    box = _certified_box(tuned, ledger, definition.seed, draws)
    return {"holds": verify_holds and fresh_holds, "certified_box": box, "verify": {"exit_code": ledger.exit_code,
                                                             "blocking": [c.id for c in ledger.blocking],
                                                             "samples": ledger.samples,
                                                             "falsify": ledger.falsify},
            "fresh": {"draws": list(draws), "holds": fresh_holds, "diverged": len(diverged), "failed": len(failed),
                      "over_limits": len(over), "saturated_max": sat, "force_max": force,
                      "objectives": _fresh_objectives(metrics, definition, tuned) if metrics else None},
            "why": why}


def _certified_box(tuned, ledger, seed, draws):
    """Whether the fresh draws start inside the certified region ``Omega(c*)``
    of the ledger's ``certified-region`` (None under the ideal actuation or
    without a region): ``{"c_star", "inside", "draws", "gauge_max"}``, the
    gauge ``max(V3, m_low k_e1^2 Vn)`` of each draw's initial state. A reading
    of the proof (every Monte-Carlo start certified not to saturate), not
    part of `holds`."""
    if tuned.actuation.ideal:
        return None
    cx = ledger["certified-region"].counterexample
    if not cx or "c_star" not in cx or not float(cx["c_star"]) > 0:
        return None
    from .closed_loop import FleetClosedLoop
    from .sweep_point import perturbed
    from .verification.actuation_claims import CertifiedRegion
    region, c_star = CertifiedRegion(tuned), float(cx["c_star"])
    gauges = [region.gauge_of(FleetClosedLoop(perturbed(tuned, seed, d)).initial_state)[0] for d in draws]
    return {"c_star": c_star, "inside": int(sum(g < c_star for g in gauges)), "draws": len(gauges),
            "gauge_max": float(max(gauges)) if gauges else None}


def _fresh_objectives(metrics, definition, tuned):
    from .tune_trial import objective_values
    return objective_values(metrics, definition.objectives, definition.horizon, len(tuned.graph.directed_edges))


def run_tune(definition, out=None, scheduler="local", workers=None, progress=None, notify=None, prove=True):
    """Run a tune into `out` (default ``auvsym-out/<scenario>/tune``),
    continuing the study an earlier run of the same definition left there.

    Parameters
    ----------
    definition : auvsym.tune_definition.TuneDefinition
    scheduler, workers :
        See `auvsym.sweep_cluster.run_points`.
    progress : callable, optional
        ``progress(done, total, eta_s)`` after each trial of this call.
    notify : callable, optional
        ``notify(text)`` at each stage.
    prove : bool
        Re-verify and re-simulate the best trial (`_prove`).

    Returns
    -------
    TuneResult
    """
    import casadi
    import distributed
    import optuna

    from . import __version__
    say = notify or (lambda _: None)
    check_scheduler(scheduler)
    workers = check_workers(scheduler, workers)
    out = Path(out) if out is not None else runs.default_out(definition.scenario, "tune")
    start = time.perf_counter()
    with output_dir(out) as out, contextlib.ExitStack() as stack:
        client = stack.enter_context(cluster(scheduler, workers)) if scheduler != "local" else None
        # a run that stops leaves no tune.json posing as complete (trials.* are rewritten from the study)
        atomic_write(out / "tune.json", json_text({"state": "running", "digest": definition.digest}))
        study = _open_study(definition, out)
        interrupted = _recover(study)
        before = _finished(study, definition)
        todo = max(0, definition.trials - len(before))
        say(f"tune of {definition.trials} trials ({len(before)} already done"
            f"{f', {interrupted} interrupted to repeat' if interrupted else ''}) on "
            f"{'a local cluster' if scheduler == 'local' else scheduler}")
        if todo or prove:
            client = client or stack.enter_context(cluster(scheduler, workers))
        if todo:
            _run(study, definition, client, todo, progress, say, before)
        records = _finished(study, definition)
        interrupted_total = _interrupted(study)
        best, front = _best(records, definition.objectives)
        sampler = type(study.sampler).__name__
        engine = {"library": "optuna", "optuna": optuna.__version__, "sampler": sampler,
                  "storage": JOURNAL}
        atomic_write(out / "trials.jsonl", "".join(json_text(r, indent=None) for r in records))
        atomic_write(out / "trials.csv", _csv(records, definition))
        atomic_write(out / "pareto.csv", _csv(front, definition))
        proof = tuned = None
        if best is not None:
            tuned = tuned_scenario(definition, best, out)
            if prove:
                proof = _prove(definition, tuned, client, say)
            atomic_write(out / "tuned.toml", _tuned_toml(definition, best, tuned, engine, proof))
        elif (out / "tuned.toml").exists():
            from .files import remove
            remove(out / "tuned.toml")  # no feasible trial: no best poses as one
        importances = _importances(study, definition)
        from .reports.figures import tune_figures
        figures = tune_figures(records, definition.objectives, [r["number"] for r in front], importances, out)
        summary = {"state": "complete", "definition": definition.to_dict(), "digest": definition.digest,
                   "engine": engine, "scheduler": scheduler,
                   "versions": {"auvsym": __version__, "casadi": casadi.__version__, "optuna": optuna.__version__,
                                "dask": distributed.__version__},
                   "totals": _totals(records, interrupted_total), "computed": todo,
                   "best": None if best is None else {"number": best["number"], "params": best["params"],
                                                      "objectives": best["objectives"],
                                                      "scenario": tuned.name, "file": "tuned.toml"},
                   "pareto": [r["number"] for r in front], "proof": proof, "importances": importances,
                   "figures": {k: p.name for k, p in figures.items()}, "wall_time_s": time.perf_counter() - start,
                   "exit_code": 0 if proof is not None and proof["holds"] else 1}
        atomic_write(out / "tune.json", json_text(plain(summary)))
        return TuneResult(out, records, todo, best, front, proof, summary, figures)


def _importances(study, definition):
    """Optuna's PED-ANOVA importances of the keys for each objective (its
    default since v5, which needs no scikit-learn; two keys or more, enough
    complete trials): how much each key decides whether a trial is among the
    best."""
    import optuna
    from optuna.trial import TrialState
    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if len(definition.params) < 2 or len(complete) < 4:
        return None
    out = {}
    for k, name in enumerate(definition.objectives):
        try:
            with warnings.catch_warnings():  # it says it ranks for low targets: we minimise
                warnings.simplefilter("ignore", UserWarning)
                imp = optuna.importance.get_param_importances(
                    study, evaluator=optuna.importance.PedAnovaImportanceEvaluator(),
                    target=lambda t, k=k: t.values[k])
        except (RuntimeError, ValueError):  # too few distinct trials for the evaluator
            return None
        out[name] = {key: float(v) for key, v in imp.items() if math.isfinite(v)}
    return out
