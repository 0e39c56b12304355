"""One point of a sweep: its scenario, its checks, its simulation, its row.

A point (`auvsym.sweep_definition.Point`) is the scenario with its grid
point's values set and, for a Monte-Carlo draw, its initial states perturbed
(`perturbed`). Its run (`run_point`, the Dask task on a worker) is the
admissibility checks that cost nothing (eq. (28), the sampled-data
stability at its ``dt``) and a simulation with the compiled C controller in
the loop (`auvsym.runs`). A point that diverges or fails is a row, never
the end of the sweep.

It ties the core to ``auvsym.verification`` (admissibility), like
`auvsym.app`.
"""

import dataclasses
import time

import numpy as np

from . import runs
from .errors import AuvsymError, AuvsymRuntimeError, ScenarioError
from .run_plan import ControllerSource, make_plan
from .simulation import single_threaded
from .summary import METRICS, convergence_time
from .sweep_definition import BOX
from .sweep_files import RowStatus, SweepRow

__all__ = ["perturbed", "run_point", "row_head", "admissibility", "simulation_columns"]

def perturbed(scenario, seed, draw):
    """`scenario` with initial states drawn uniformly in the `BOX` around each
    agent's, and a disturbance seed and a links' seed of its own (draw `draw`
    of `seed`: the same for every grid point, so that points are compared on
    the same draws)."""
    rng = np.random.default_rng([seed, draw])
    agents = []
    for a in scenario.agents:
        d_pos = rng.uniform(-1, 1, 3) * BOX["position"]
        d_att = rng.uniform(-1, 1, 3) * BOX["attitude"]
        d_vel = rng.uniform(-1, 1, 6) * BOX["velocity"]
        agents.append(dataclasses.replace(a, eta0=tuple(np.r_[a.eta0[:3] + d_pos, np.add(a.eta0[3:], d_att)]),
                                          nu0=tuple(np.add(a.nu0, d_vel))))
    changes = {"agents": tuple(agents)}
    if scenario.disturbance is not None:
        changes["disturbance"] = dataclasses.replace(scenario.disturbance, seed=int(rng.integers(2 ** 31)))
    if not scenario.links.ideal:  # the losses of a draw of their own too
        changes["links"] = dataclasses.replace(scenario.links, seed=int(rng.integers(2 ** 31)))
    return scenario.with_changes(**changes)


def run_point(scenario, point, seed, duration, key):
    """One point of a sweep (the Dask task, on a worker): its row.

    Returns
    -------
    auvsym.sweep_files.SweepRow
        Its identity (``key``, grid point, draw and its ``seed``), status
        (`auvsym.sweep_files.RowStatus`) and reason, the admissibility
        readings, the metrics and the wall time.
    """
    start = time.perf_counter()
    with single_threaded():  # one worker per core
        return _run_point(scenario, point, seed, duration, key, start)


def _run_point(scenario, point, seed, duration, key, start):
    try:
        sc = scenario.with_values(dict(point.values))
        if point.draw is not None:
            sc = perturbed(sc, seed, point.draw)
    except ScenarioError as exc:
        row = row_head(point, seed, key, status=RowStatus.INADMISSIBLE, reason=str(exc))
    else:
        row = row_head(point, seed, key, reached=True, **admissibility(sc), **simulation_columns(sc, duration))
    return dataclasses.replace(row, wall_time_s=time.perf_counter() - start)


def row_head(point, seed, key, **columns):
    """The row of `point` with its identity and the other `columns` given
    (`auvsym.sweep_files.SweepRow`)."""
    return SweepRow(key, point.grid, point.draw, seed if point.draw is not None else None, point.values, **columns)


def admissibility(sc):
    """The checks that cost nothing: eq. (28) and the sampled loop at dt."""
    from .verification import eq28_sigma_max
    from .verification.sampling_period import SampledLinearization
    from .verification.link_loop import LinkedLoop
    sigma_max = eq28_sigma_max(sc)
    lin = SampledLinearization.of(sc)
    # over the scenario's link when it is not the ideal one (the real rates, as verify's sampling-period)
    rho = (lin.spectral_radius(sc.simulation.dt) if sc.links.ideal else
           LinkedLoop.of(sc, lin, sc.simulation.dt, sc.links).spectral_radius())
    return {"sigma_max": sigma_max, "eq28_holds": bool(sc.sigma < sigma_max),
            "spectral_radius": rho, "sampling_stable": bool(rho < 1)}


def simulation_columns(sc, duration):
    """The simulation's columns of a point's row (the C controllers in the loop)."""
    from .simulation import DivergenceError
    try:
        plan = make_plan(sc, duration, controller=ControllerSource.C)  # checked before anything compiles
        result = runs.simulate(plan, compiled=runs.compile_controllers(sc))
    except DivergenceError as exc:
        d = exc.result.summary.diverged
        return {"status": RowStatus.DIVERGED, "reason": d.what, "diverged_t": d.t, "diverged_agent": d.agent}
    except (AuvsymError, AuvsymRuntimeError) as exc:
        return {"status": RowStatus.FAILED, "reason": str(exc)}
    s = result.summary
    metrics = {}
    for m in METRICS:
        metrics[f"steady_{m}"] = getattr(s.steady_state, m)
        metrics[f"final_{m}"] = getattr(s.final, m)
    metrics.update(tau_peak=float(np.max(s.tau_peak)), switches=int(np.sum(s.switches)),
                   convergence_time=convergence_time(result.data["t"], result.data["position_error_max"]))
    metrics.update(_load_columns(s))
    metrics.update(_actuator_columns(s.actuators))
    metrics.update(_link_columns(s.links))
    return {"metrics": metrics}


def _link_columns(section):
    """The link columns of a row (None under the paper's ideal link)."""
    names = ("messages_lost_fraction", "message_age_max_s", "link_bits_per_s", "ideal_link_steady_formation_error_max")
    if section is None:
        return dict.fromkeys(names)
    rows = section["per_link"]
    sent = sum(r["sent"] for r in rows)
    ideal = section.get("ideal_link") or {}
    return dict(zip(names, (sum(r["lost"] for r in rows) / sent if sent else None,
                            max((r["age_at_use_max_s"] for r in rows), default=None), section["offered_bits_per_s"],
                            ideal.get("steady_formation_error_max"))))


def _actuator_columns(section):
    """The actuator columns of a row (None under the paper's ideal actuation)."""
    if section is None or section["model"] == "ideal":
        return dict.fromkeys(("saturated_fraction_max", "longest_saturated_s", "allocation_residual_max"))
    acts = [a for agent in section["agents"] for a in agent["actuators"]]
    return {"saturated_fraction_max": max(a["saturated_fraction"] for a in acts),
            "longest_saturated_s": max(a["longest_saturated_s"] for a in acts),
            "allocation_residual_max": max(agent["residual_max"] for agent in section["agents"])}


def _load_columns(s):
    """The load and jump columns of a row from a run's `Summary`."""
    comm, act, v3 = s.communication, s.actuation, s.v3_jumps
    mean = lambda d: d["mean"] if d else None  # noqa: E731
    quantized = act["quantized_changes_per_s"]
    return {"bits_periodic_per_link": mean(comm["periodic_bits_per_s"]),
            "bits_on_change_per_link": mean(comm["on_change_bits_per_s"]),
            "bits_float64_per_link": comm["float64_bits_per_s"],
            "command_changes_per_s": float(np.mean(quantized)) if quantized is not None else None,
            "command_changes_unquantized_per_s": float(np.mean(act["unquantized_changes_per_s"])),
            "v3_flow_change": v3["flow_change"], "v3_jump_change": v3["jump_change"],
            "v3_jump_increase": v3["jump_increase"], "v3_jumps": v3["jumps"]}
