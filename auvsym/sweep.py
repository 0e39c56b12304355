"""Sweeps and Monte Carlo on Dask: what ``auvsym sweep`` does, as a library.

A sweep is its definition (`auvsym.sweep_definition`: the grid over scenario
keys, the Monte-Carlo draws, the digest), its points (`auvsym.sweep_point`:
one run and its row each), the cluster they run on (`auvsym.sweep_cluster`)
and its files (`auvsym.sweep_files`: rows written by the client as points
finish, so that an interrupted sweep resumes where it stopped). This module
runs a whole sweep into its directory (`run_sweep`, behind `auvsym.app.sweep`)
and the report's sigma and delta sweeps (`report_sweeps`).

It ties the core to ``auvsym.verification`` (eq. (28), kappa) and
``auvsym.reports`` (figures), like `auvsym.app`.
"""

import contextlib
import dataclasses
import time
from pathlib import Path

from . import runs
from .budget import LONG_RUN_S, estimate_sweep
from .files import output_dir
from .run_plan import DEFAULTS, default_save_every
from .sweep_cluster import check_scheduler, check_workers, cluster, run_points
from .sweep_definition import Axis, SweepDefinition
from .sweep_files import METRIC_COLUMNS, STATUSES, RowStatus, SweepFiles, SweepRow, aggregate

__all__ = ["SweepResult", "run_sweep", "report_sweeps", "report_link_sweep"]


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """What `run_sweep` wrote and found."""

    out: object  #: pathlib.Path of the sweep directory
    rows: list  #: every row, those of earlier runs of the same sweep first
    computed: int  #: points run by this call (the others were already done)
    summary: dict  #: the content of ``sweep.json`` (plain JSON data)
    figures: dict  #: figure id -> path


def run_sweep(definition, out=None, scheduler="local", workers=None, progress=None, notify=None):
    """Run a sweep into `out` (default ``auvsym-out/<scenario>/sweep``),
    skipping the points a previous run of the same definition finished.

    Parameters
    ----------
    definition : SweepDefinition
    scheduler, workers :
        See `auvsym.sweep_cluster.run_points`.
    progress : callable, optional
        ``progress(done, total, failures, eta_s)`` after each point.
    notify : callable, optional
        ``notify(text)`` at each stage.

    Returns
    -------
    SweepResult
    """
    say = notify or (lambda _: None)
    check_scheduler(scheduler)
    workers = check_workers(scheduler, workers)
    out = Path(out) if out is not None else runs.default_out(definition.scenario, "sweep")
    points = definition.points()
    estimate = _estimate(definition, len(points), workers)  # refused here if one run cannot fit in memory
    if estimate.seconds > LONG_RUN_S:
        say(f"long run ahead: {estimate.describe()}")
    columns = SweepRow.columns([a.key for a in definition.axes])
    with output_dir(out) as out, contextlib.ExitStack() as stack:
        # a remote scheduler is reached before anything is written: one that cannot be leaves no sweep.json
        client = stack.enter_context(cluster(scheduler, workers)) if scheduler != "local" else None
        files = SweepFiles(out, definition.to_dict(), definition.digest, columns,
                           {definition.key(p): (p.grid, p.draw) for p in points}, say)
        todo = [p for p in points if definition.key(p) not in files.done]
        say(f"sweep of {len(points)} points ({len(points) - len(todo)} already done) on "
            f"{'a local cluster' if scheduler == 'local' else scheduler}")
        start, failures = time.perf_counter(), [0]

        def on_row(row):
            files.append(row)
            failures[0] += row.status in (RowStatus.FAILED, RowStatus.INADMISSIBLE)
            if progress:
                done = len(files.rows) - (len(points) - len(todo))
                eta = (time.perf_counter() - start) / done * (len(todo) - done)
                progress(len(files.rows), len(points), failures[0], eta)
        if todo:
            client = client or stack.enter_context(cluster(scheduler, workers))
            run_points(definition, todo, on_row=on_row, client=client)
        summary = _summary(definition, files.rows, scheduler, time.perf_counter() - start)
        figures = _figures(definition, summary, out)
        summary["figures"] = {k: p.name for k, p in figures.items()}
        return SweepResult(out, list(files.rows), len(todo), files.write_summary(summary), figures)


def _summary(definition, rows, scheduler, wall):
    import casadi
    import distributed

    from . import __version__
    statuses = [r["status"] for r in rows]
    return {"state": "complete", "scheduler": scheduler, "wall_time_s": wall,
            "versions": {"auvsym": __version__, "casadi": casadi.__version__, "dask": distributed.__version__},
            "totals": {"points": len(definition.points()), "rows": len(rows),
                       **{s: statuses.count(s) for s in STATUSES}},
            "grid": aggregate(rows, definition.grid(), METRIC_COLUMNS)}


def _figures(definition, summary, out):
    """The sweep's figures (1-D: a line per metric; 2-D: heatmaps)."""
    from .reports.figures import sweep_figures
    sigma_max = None
    if any(a.key == "quantizer.measurement.sigma" for a in definition.axes):
        from .verification import eq28_sigma_max
        sigma_max = eq28_sigma_max(definition.scenario)
    return sweep_figures([a.key for a in definition.axes], summary["grid"], out, sigma_max)


def report_sweeps(scenario, sigmas, deltas, duration, workers=DEFAULTS.report_workers, progress=None):
    """The report's sweeps: sigma of eq. (7) (the measurement quantizer
    switched on if it is off) and delta of eq. (9) (likewise the input
    quantizer), nominal runs on one embedded cluster.

    Returns
    -------
    dict
        ``{"sigma": rows, "delta": rows}``, each row in the report's layout
        (the swept value, ``diverged_at``, ``steady_position_error``,
        ``steady_attitude_error``, ``convergence_time``, ``switches``,
        ``tau_peak``; delta rows also ``kappa`` of eq. (51)).
    """
    from .scenario import InputQuantizer, MeasurementQuantizer
    from .verification import theorem_kappa
    m, q = scenario.measurement, scenario.input
    bases = {"sigma": scenario.with_changes(measurement=MeasurementQuantizer("logarithmic", sigmas[0], m.u0))
             if not m.quantized else scenario,
             "delta": scenario.with_changes(input=InputQuantizer("hysteresis", deltas[0], q.u_min))
             if not q.quantized else scenario}
    keys = {"sigma": "quantizer.measurement.sigma", "delta": "quantizer.input.delta"}
    out = {}
    with cluster("local", workers) as client:
        for swept, values in (("sigma", sigmas), ("delta", deltas)):
            d = SweepDefinition(bases[swept], (Axis(keys[swept], tuple(float(v) for v in values)),), duration=duration)
            done = [0]

            def tick(_row, swept=swept, total=len(values)):
                done[0] += 1
                if progress:
                    progress(f"{swept} sweep point {done[0]}/{total}")
            rows = sorted(run_points(d, d.points(), on_row=tick, client=client), key=lambda r: r.grid)
            out[swept] = [_report_row(swept, keys[swept], r) for r in rows]
    for row in out["delta"]:
        row["kappa"] = float(theorem_kappa(bases["delta"].with_values({keys["delta"]: row["delta"]})))
    return out


def _report_row(swept, key, r):
    """A `SweepRow` in the report's layout (``report.json``'s sweeps)."""
    m = r.metrics
    return {swept: r.value(key), "diverged_at": r.diverged_t,
            "steady_position_error": m.get("steady_position_error_max"),
            "steady_attitude_error": m.get("steady_attitude_error_max"),
            "convergence_time": m.get("convergence_time"), "switches": m.get("switches"),
            "tau_peak": m.get("tau_peak"), "status": r.status.value, "reason": r.reason,
            **({c: m.get(c) for c in ("bits_periodic_per_link", "bits_on_change_per_link",
                                      "bits_float64_per_link")} if swept == "sigma" else {})}


def _estimate(definition, points, workers):
    """The sweep's cost (`auvsym.budget.estimate_sweep`) at its duration and dt."""
    sim = definition.scenario.simulation
    duration = definition.duration or sim.duration
    return estimate_sweep(definition.scenario.n, duration / sim.dt, default_save_every(sim.dt), points,
                          workers, key=f"sweep of {points} points of {duration:g} s at dt {sim.dt:g} s")


def report_link_sweep(scenario, factors, losses, duration, workers=DEFAULTS.report_workers, progress=None):
    """The report's sweep of an acoustic link: its slot (or message period)
    times each of `factors` (whole control periods) against each loss in
    `losses`, nominal runs on one embedded cluster (each beside the same run
    over the ideal link, `auvsym.runs`).

    Returns
    -------
    list of dict
        One per point: ``interval_s`` (the slot or period), ``loss``,
        ``diverged_at``, ``steady_formation_error``, ``ideal_link_formation_error``,
        ``message_age_max``, ``lost_fraction``, ``status``, ``reason``.
    """
    key = "links.slot" if scenario.links.schedule == "tdma" else "links.period"
    base = scenario.links.slot if scenario.links.schedule == "tdma" else scenario.links.period
    axes = (Axis(key, tuple(float(f * base) for f in factors)), Axis("links.loss", tuple(float(v) for v in losses)))
    d = SweepDefinition(scenario, axes, duration=duration)
    done, total = [0], len(factors) * len(losses)

    def tick(_row):
        done[0] += 1
        if progress:
            progress(f"link sweep point {done[0]}/{total}")
    with cluster("local", workers) as client:
        rows = sorted(run_points(d, d.points(), on_row=tick, client=client), key=lambda r: r.grid)
    return [{"interval_s": r.value(key), "loss": r.value("links.loss"), "diverged_at": r.diverged_t,
             "steady_formation_error": r.metrics.get("steady_formation_error_max"),
             "ideal_link_formation_error": r.metrics.get("ideal_link_steady_formation_error_max"),
             "message_age_max": r.metrics.get("message_age_max_s"),
             "lost_fraction": r.metrics.get("messages_lost_fraction"), "status": r.status.value, "reason": r.reason}
            for r in rows]
