"""Parameter sweeps: a few short simulations in parallel processes.

Workers get the scenario itself (pickled), not its name: a scenario built or
changed in Python is swept as it is. Each variant is a validated
`Scenario.with_changes`.
"""

import concurrent.futures
import multiprocessing

import numpy as np

from auvsym.scenario import InputQuantizer, MeasurementQuantizer

__all__ = ["sigma_sweep", "delta_sweep", "convergence_time", "BAND"]

#: The paper's position band (section 4): "less than 0.05 m".
BAND = 0.05


def convergence_time(t, position_error, band=BAND):
    """First time after which max_i |e1i| stays within `band` (None if never)."""
    outside = np.flatnonzero(position_error > band)
    if outside.size == 0:
        return float(t[0])
    if outside[-1] == len(t) - 1:
        return None
    return float(t[outside[-1] + 1])


def _point(task):
    """Worker: one short simulation of a scenario variant (runs in a child process)."""
    import casadi as ca
    from auvsym.simulation import DivergenceError, simulate
    scenario, kind, value, duration, agents_lib = task
    sc = _variant(scenario, kind, value)
    controllers = [ca.external(prefix, path) for prefix, path in agents_lib]
    libs = sorted({path for _, path in agents_lib})
    try:
        r = simulate(sc, controllers=controllers, controller_label="c", libraries=libs, duration=duration)
    except DivergenceError as exc:  # a result of the sweep, not a failure of the report
        return {kind: value, "diverged_at": exc.result.summary.diverged.t, "steady_position_error": None,
                "steady_attitude_error": None, "convergence_time": None, "switches": None, "tau_peak": None}
    s = r.summary
    return {kind: value, "diverged_at": None,
            "steady_position_error": s.steady_state.position_error_max,
            "steady_attitude_error": s.steady_state.attitude_error_max,
            "convergence_time": convergence_time(r.data["t"], r.data["position_error_max"]),
            "switches": int(np.sum(s.switches)),
            "tau_peak": float(np.max(s.tau_peak))}


def _variant(sc, kind, value):
    if kind == "sigma":
        return sc.with_changes(measurement=MeasurementQuantizer("logarithmic", value, sc.measurement.u0))
    return sc.with_changes(input=InputQuantizer("hysteresis", value, sc.input.u_min))


def _run(tasks, progress, workers):
    rows = [None] * len(tasks)
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futures = {pool.submit(_point, t): k for k, t in enumerate(tasks)}
        for done, fut in enumerate(concurrent.futures.as_completed(futures), 1):
            rows[futures[fut]] = fut.result()
            if progress:
                progress(f"sweep point {done}/{len(tasks)}")
    return rows


def sigma_sweep(scenario, sigmas, duration, agents_lib, progress=None, workers=2):
    """Steady-state error and convergence time for each sigma (list of dicts)."""
    return _run([(scenario, "sigma", float(s), duration, agents_lib) for s in sigmas], progress, workers)


def delta_sweep(scenario, deltas, duration, agents_lib, kappa_of, progress=None, workers=2):
    """Switch count, peak force and kappa (from ``kappa_of(scenario)``) for each delta."""
    rows = _run([(scenario, "delta", float(d), duration, agents_lib) for d in deltas], progress, workers)
    for row in rows:
        row["kappa"] = float(kappa_of(_variant(scenario, "delta", row["delta"])))
    return rows
