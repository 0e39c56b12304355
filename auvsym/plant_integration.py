"""The plant between control samples: the control period and the plant's step apart.

``[simulation] dt`` is the control period: the controller runs, and its
command is held (zero-order hold), once a period. The plant, eqs. (1) and
(3), is advanced over the period by a fixed-step plugin
(`auvsym.integrators.FIXED_STEP`) in ``substeps`` equal steps of ``dt /
substeps``, or by an adaptive plugin (``cvodes``, ``idas``) that chooses
its own. So a 20 Hz autopilot drives an accurately integrated vehicle.

``substeps`` defaults to `default_substeps`: ``ceil(dt / PLANT_STEP)``,
one step at the paper's 10 kHz and at 200 Hz (today's runs, bit for bit)
and 10 at 20 Hz.

`integration_error` checks the fixed steps against ``cvodes`` at tight
tolerances on states and forces of the run itself; a run reports it
(``summary.json``'s ``integration``), and says so on stderr when it exceeds
`INTEGRATION_TOL`: the substeps are then too few for the run's motion.
"""

import math

import casadi as ca
import numpy as np

from .closed_loop import agent_rhs
from .integrators import FIXED_STEP, INTEGRATOR_OPTIONS

__all__ = ["PLANT_STEP", "MAX_SUBSTEPS", "INTEGRATION_TOL", "REFERENCE_OPTIONS", "default_substeps",
           "agent_rhs_function", "plant_step", "integration_error", "integration_section", "describe_integration"]

#: s: the longest plant step of the default substeps. The fourth-order
#: Runge-Kutta step's error against cvodes over a 20 Hz period, for
#: paper-admissible's REMUS 100 along its reference with the forces that
#: hold it there 20 % off: 1.2e-9 in 10 steps of 5 ms, 1.8e-8 in 5 of 10 ms,
#: 7.5e-6 in one (tests/test_plant_integration.py). A motion far more violent
#: (1 m/s and 1 rad/s at once) needs finer steps: the check says so.
PLANT_STEP = 5e-3
#: The most substeps a file may ask for (a 1 s period in 0.1 ms steps).
MAX_SUBSTEPS = 10_000
#: The largest difference from cvodes (inf-norm of the state after one
#: period, SI units) a run accepts without saying its substeps are too few.
INTEGRATION_TOL = 1e-8
#: cvodes as the reference: tolerances far below `INTEGRATION_TOL`.
REFERENCE_OPTIONS = {"abstol": 1e-13, "reltol": 1e-13, "max_num_steps": 100_000}


def default_substeps(dt):
    """``ceil(dt / PLANT_STEP)`` (at least 1; a period within 1e-9 of a multiple counts as it)."""
    return max(1, math.ceil(dt / PLANT_STEP - 1e-9))


def agent_rhs_function(vehicle):
    """One agent's plant right-hand side, eqs. (1) and (3): ``rhs(x_i, force_i) -> x_i_dot``."""
    xs, fs = ca.SX.sym("xs", 12), ca.SX.sym("fs", 6)
    return ca.Function("agent_rhs", [xs, fs], [agent_rhs(vehicle, xs[0:6], xs[6:12], fs)])


def plant_step(vehicle, dt, integrator, substeps):
    """One agent's plant over one control period: ``plant(x_i, force_i) ->
    x_i_next``, the force held, `substeps` steps of the fixed-step
    `integrator` (one: the same Function as a single step over `dt`; more:
    one step over ``dt / substeps`` accumulated, a loop in the generated C)."""
    if integrator not in FIXED_STEP:
        raise ValueError(f"plant_step: {integrator!r} is not a fixed-step plugin ({', '.join(FIXED_STEP)})")
    xs, fs = ca.SX.sym("xs", 12), ca.SX.sym("fs", 6)
    opts = dict(INTEGRATOR_OPTIONS[integrator], simplify=True)
    integ = ca.integrator("agent_plant", integrator, {"x": xs, "p": fs, "ode": agent_rhs_function(vehicle)(xs, fs)},
                          0.0, dt / substeps, opts).expand()
    one = ca.Function("agent_plant", [xs, fs], [integ(x0=xs, p=fs)["xf"]])
    if substeps == 1:
        return one
    steps = one.fold(substeps)
    xm, fm = ca.MX.sym("xs", 12), ca.MX.sym("fs", 6)
    return ca.Function("agent_plant", [xm, fm], [steps(xm, ca.repmat(fm, 1, substeps))])


def integration_error(vehicle, dt, integrator, substeps, states, forces):
    """The fixed steps against cvodes: ``(error, k)``, the largest inf-norm
    difference of the state after one period over the rows of `states`
    (N, 12) and `forces` (N, 6), and the row where it occurs."""
    states, forces = np.atleast_2d(states), np.atleast_2d(forces)
    xs, fs = ca.SX.sym("xs", 12), ca.SX.sym("fs", 6)
    ref = ca.integrator("plant_reference", "cvodes", {"x": xs, "p": fs, "ode": agent_rhs_function(vehicle)(xs, fs)},
                        0.0, dt, REFERENCE_OPTIONS)
    step = plant_step(vehicle, dt, integrator, substeps)
    n = states.shape[0]
    fixed = np.array(step.map(n)(states.T, forces.T)).T
    exact = np.array(ref.map(n)(x0=states.T, p=forces.T)["xf"]).T
    diff = np.max(np.abs(fixed - exact), axis=1)
    k = int(np.argmax(diff))
    return float(diff[k]), k


#: Saved samples per run at which `integration_section` checks the plant (evenly spaced, the last among them).
CHECKED_SAMPLES = 8
#: The most (sample, agent) pairs checked, whatever the fleet's size.
MAX_CHECKS = 64


def integration_section(scenario, dt, integrator, substeps, data):
    """The ``integration`` section of ``summary.json``: how the plant was
    advanced between control samples and, for a fixed-step plugin, its
    difference from cvodes (`integration_error`) over one period from
    `CHECKED_SAMPLES` saved samples of the run (states, and the force
    applied there: ``force`` under ``[actuation] model = "vehicle"``, else
    the quantized command ``q_tau``), per agent up to `MAX_CHECKS` pairs."""
    if substeps is None:
        return {"integrator": integrator, "substeps": None, "plant_step_s": None,
                "note": f"{integrator} chooses its own steps (tolerances {INTEGRATOR_OPTIONS[integrator]})"}
    out = {"integrator": integrator, "substeps": int(substeps), "plant_step_s": dt / substeps,
           "tolerance": INTEGRATION_TOL, "checked": 0, "error_vs_cvodes": None, "worst": None, "within": None}
    t = data["t"]
    finite = np.flatnonzero(np.all(np.isfinite(data["eta"]), axis=(1, 2)) & np.all(np.isfinite(data["nu"]),
                                                                                   axis=(1, 2)))
    if finite.size == 0:
        return out
    rows = np.unique(finite[np.linspace(0, finite.size - 1, min(CHECKED_SAMPLES, finite.size)).round().astype(int)])
    force = data["force"] if "force" in data else data["q_tau"]
    pairs = [(r, i) for r in rows for i in range(scenario.n)][:MAX_CHECKS]
    worst, checked = (-1.0, None), 0
    for vehicle, agents in scenario.vehicles.values():
        mine = [(r, i) for r, i in pairs if i in agents]
        if not mine:
            continue
        X = np.array([np.r_[data["eta"][r, i], data["nu"][r, i]] for r, i in mine])
        F = np.array([force[r, i] for r, i in mine])
        try:
            err, k = integration_error(vehicle, dt, integrator, substeps, X, F)
        except RuntimeError:  # cvodes gave up (a run near divergence): these pairs are not checked
            continue
        checked += len(mine)
        if worst[1] is None or not err <= worst[0]:  # a NaN of the fixed steps is the worst
            worst = (err, mine[k])
    if worst[1] is None:
        return out
    r, i = worst[1]
    out.update(checked=checked, error_vs_cvodes=worst[0], worst={"t": float(t[r]), "agent": i + 1},
               within=bool(worst[0] <= INTEGRATION_TOL))
    return out


def describe_integration(section):
    """The ``integration`` section in a line of text (``auvsym simulate``, the report)."""
    if section is None:
        return []
    if section["substeps"] is None:
        return [f"plant: {section['note']}"]
    n = section["substeps"]
    head = (f"plant: {section['integrator']}, {n} step{'s' if n != 1 else ''} of {section['plant_step_s']:.3g} s "
            f"a control period")
    if section["error_vs_cvodes"] is None:
        return [head + "; no finite sample to check against cvodes"]
    w = section["worst"]
    verdict = ("within" if section["within"] else "above")
    advice = "" if section["within"] else ": the substeps are too few for this motion, raise [simulation] substeps"
    return [f"{head}; against cvodes over one period at {section['checked']} (sample, agent) pairs: "
            f"{section['error_vs_cvodes']:.3g} (agent {w['agent']}, t = {w['t']:.6g} s), {verdict} the "
            f"tolerance {section['tolerance']:g}{advice}"]
