"""The result of a simulation run: saved samples and a typed summary.

`Summary` is what ``summary.json`` holds (SPEC section 12), as a typed
object; `Summary.to_dict` is its one serialisation.
"""

import dataclasses

import numpy as np

from . import channel_load, lyapunov_jumps
from .links import links_section
from .plant_integration import integration_section
from .quantizers import hysteresis_levels

__all__ = ["METRICS", "ACCUMULATORS", "Metrics", "Divergence", "Summary", "SimulationResult", "build_summary", "formation_error",
           "convergence_time", "steady_state_window", "steady_state_start", "BAND", "STEADY_STATE_FROM",
           "actuators_section", "describe_actuators", "IDEAL_NOTE"]

#: The paper's position band (section 4): "less than 0.05 m".
BAND = 0.05

#: Where the steady-state window starts, as a fraction of the horizon: it is
#: the last 10 % (`steady_state_window`).
STEADY_STATE_FROM = 0.9

#: Summary metrics (SPEC section 12), in the order of the step's accumulators.
METRICS = ("position_error_max", "attitude_error_max", "velocity_error_max",
           "formation_error_max", "centroid_error")


#: The step's state slices a summary is built from (`auvsym.fleet_step.FleetStep.slices`).
ACCUMULATORS = ("tau_peak", "switches", "ss", "msg_count", "msg_min", "msg_max", "tau_changes", "sw_last",
                "sw_longest", "v3", "sat_count", "sat_longest", "residual_max", "unconverged", "links")

#: What the summary says of the paper's ideal actuation.
IDEAL_NOTE = ("ideal actuation, the paper's assumption (eq. (3)): q(tau) is applied as the generalized force, "
              "without actuator limits")


@dataclasses.dataclass(frozen=True)
class Metrics:
    """Error metrics of the fleet at one time or over a window."""

    position_error_max: float  #: m, max over agents of |e1i|
    attitude_error_max: float  #: rad, max over agents of |e2i|
    velocity_error_max: float  #: m/s and rad/s, max over agents of |e_vi|
    formation_error_max: float  #: m, eq. (4): max over pairs of |e1i - e1j|
    centroid_error: float  #: m, eq. (5) read as |mean_i e1i|

    @classmethod
    def of(cls, values):
        """From values in the order of `METRICS`."""
        return cls(*(float(v) for v in values))


@dataclasses.dataclass(frozen=True)
class Divergence:
    """Where a diverging run stopped."""

    t: float  #: s
    agent: int  #: agent number from 1 (0: a fleet-level quantity)
    what: str  #: what happened, in words


@dataclasses.dataclass(frozen=True)
class Summary:
    """The summary of a run (``summary.json``)."""

    scenario: str
    scenario_digest: str
    completed: bool
    steps: int
    dt: float  #: s
    duration: float  #: s, simulated
    integrator: str
    controller: str  #: "c" or "casadi"
    jit: str  #: "off" or "chunk" (`auvsym.run_plan.JitMode`)
    wall_time_s: float
    saved_samples: int
    final: Metrics
    steady_state: Metrics  #: maxima over `steady_state_window`, at every step
    steady_state_window: tuple  #: s, (start, end): `steady_state_window`, the last 10 % of the horizon
    centroid_offset_literal: float  #: m, eq. (5) read literally at the end
    tau_peak: tuple  #: N, N m; (n, 6) nested: max |tau| per agent and channel
    switches: tuple  #: (n, 6) nested: hysteresis output changes
    levels_used: tuple | None  #: (n, 6) nested, Remark 4; None without input quantizer
    #: how the formation error was taken: "every step", or "saved samples"
    #: for fleets beyond `auvsym.fleet_step.PAIRWISE_MAX` agents
    formation_error_sampling: str = "every step"
    diverged: Divergence | None = None
    files: dict | None = None  #: SHA-256 of the files written with it
    #: a user's controller file (`auvsym.user_controller.UserController.to_json`), if one ran
    controller_file: dict | None = None
    #: bits on every link, periodic and send-on-change, against floats (`auvsym.channel_load.communication`)
    communication: dict | None = None
    #: command changes per second and the longest hold per channel (`auvsym.channel_load.actuation`)
    actuation: dict | None = None
    #: V3's jumps against its flow (`auvsym.lyapunov_jumps.section`)
    v3_jumps: dict | None = None
    #: the actuators (`actuators_section`): the model, and under ``vehicle`` per agent
    #: and actuator the time saturated and the allocation's residual
    actuators: dict | None = None
    #: how the plant was advanced between control samples, and its difference
    #: from cvodes (`auvsym.plant_integration.integration_section`)
    integration: dict | None = None
    #: the links' messages: sent, lost, their age at use, the bits against the
    #: channel (`auvsym.links.links_section`); None under the ideal link
    links: dict | None = None
    #: the C controllers' reals: "double" or "single" (`auvsym.run_plan.RunPlan.precision`)
    precision: str = "double"

    def to_dict(self):
        """Plain data in the layout of ``summary.json``."""
        d = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name in ("diverged", "files", "controller_file", "communication", "actuation",
                          "v3_jumps", "actuators", "integration", "links") and value is None:
                continue
            if dataclasses.is_dataclass(value):
                value = dataclasses.asdict(value)
            elif isinstance(value, tuple):
                value = _lists(value)
            d[f.name] = value
        return d


def _lists(value):
    return [_lists(v) for v in value] if isinstance(value, (tuple, list)) else value


def _nested(array, kind=float):
    return tuple(tuple(kind(v) for v in row) for row in array)


@dataclasses.dataclass
class SimulationResult:
    """A simulated run: saved samples, summary, status."""

    scenario: object
    data: dict  #: arrays keyed as in trajectory.npz (t, eta, nu, tau, q_tau, e1, e2, e_v, V3, ...)
    summary: Summary
    completed: bool
    #: the body of ``trajectory.csv`` (`auvsym.simulation_files.csv_rows` of
    #: the records), formatted while the run went on; None: format at writing
    csv_body: object = dataclasses.field(default=None, repr=False, compare=False)


def build_summary(scenario, step, data, accumulators, steps, wall, completed, diverged=None):
    """The `Summary` of a run.

    Parameters
    ----------
    scenario : auvsym.scenario.Scenario
    step : auvsym.fleet_step.FleetStep
        The step that was run (period, horizon, integrator, modes).
    data : dict
        Saved records (`FleetStep.unpack`).
    accumulators : dict of numpy.ndarray
        The `ACCUMULATORS` slices of the final state: ``tau_peak`` (6n,),
        ``switches`` (6n,), ``ss`` (5,), the load counters (`auvsym.channel_load`)
        and the jump accounting (`auvsym.lyapunov_jumps`); the summary's
        load and jump sections only when all of them are given.

    For a fleet whose step does not take the formation error every step
    (``step.formation_every_step`` false), ``data["formation_error_max"]`` is
    filled here from the saved samples.
    """
    n = scenario.n
    empty = data["t"].size == 0
    every_step = getattr(step, "formation_every_step", True)
    ss = np.array(accumulators["ss"], dtype=float)
    if not every_step:  # eq. (4) on the saved samples only: O(n^2) a sample
        data["formation_error_max"] = formation_error(data["e1"])
        window = data["t"] >= steady_state_start(step.duration, step.dt)
        ss[METRICS.index("formation_error_max")] = (data["formation_error_max"][window].max()
                                                    if window.any() else float("nan"))
    # the window not run to its end, or holding no step (a horizon of a step or two): no steady state
    # (null, never 0 = perfect); the step accumulates at t = k dt >= steady_state_start
    if not completed or (steps - 1) * step.dt < steady_state_start(step.duration, step.dt):
        ss[:] = float("nan")
    final = Metrics.of(float("nan") if empty else data[name][-1] for name in METRICS)
    centroid_literal = (float("nan") if empty else float(np.linalg.norm(
        np.mean(data["eta"][-1, :, 0:3], axis=0) - scenario.reference.evaluate(data["t"][-1])[0][0, 0:3])))
    tau_peak = accumulators["tau_peak"].reshape(n, 6)
    sections = _sections(scenario, step, accumulators, steps) if set(ACCUMULATORS) <= set(accumulators) else {}
    return Summary(
        scenario=scenario.name, scenario_digest=scenario.digest, completed=completed, steps=int(steps),
        dt=step.dt, duration=steps * step.dt, integrator=step.integrator, controller=step.controller_label,
        jit=step.jit, wall_time_s=wall, saved_samples=int(data["t"].size), final=final,
        steady_state=Metrics.of(ss),
        steady_state_window=steady_state_window(step.duration),
        centroid_offset_literal=centroid_literal, tau_peak=_nested(tau_peak),
        switches=_nested(accumulators["switches"].reshape(n, 6), int),
        levels_used=_levels_used(scenario, tau_peak),
        formation_error_sampling="every step" if every_step else "saved samples", diverged=diverged,
        integration=integration_section(scenario, step.dt, step.integrator, step.substeps, data), **sections)


def steady_state_window(duration):
    """``(start, end)`` in s of the steady-state window of a run of
    `duration` s: the last 10 % of the horizon (`STEADY_STATE_FROM`)."""
    return (STEADY_STATE_FROM * duration, duration)


def steady_state_start(duration, dt):
    """The first time, s, a step at ``t = k dt`` counts as steady state: the
    window's start (`steady_state_window`) less half a control period, so
    that the step at the start counts whatever the rounding of ``k dt``."""
    return steady_state_window(duration)[0] - 0.5 * dt


def _sections(scenario, step, acc, steps):
    """The ``communication``, ``actuation`` and ``v3_jumps`` sections."""
    n = scenario.n
    quantized = step.loop.quantized
    links = (acc["msg_count"], acc["msg_min"], acc["msg_max"]) if quantized else (None, None, None)
    comm = channel_load.communication(step.edges, *links, steps, step.dt, scenario.sigma if quantized else None,
                              scenario.measurement.u0 if quantized else None)
    shape = lambda name: acc[name].reshape(n, 6)  # noqa: E731
    act = channel_load.actuation(shape("switches"), shape("tau_changes"), shape("sw_last"), shape("sw_longest"), steps,
                         step.dt, scenario.input.quantized)
    m = len(step.edges)
    return {"communication": comm, "actuation": act, "v3_jumps": lyapunov_jumps.section(acc["v3"]),
            "actuators": actuators_section(scenario, step, acc, steps),
            "links": links_section(scenario.links, scenario.measurement, step.edges, n,
                                   np.asarray(acc["links"]).reshape(m, -1).T if step.n_links else None, steps,
                                   step.dt)}


def actuators_section(scenario, step, acc, steps):
    """The ``actuators`` section of ``summary.json``: the actuation model and,
    under ``vehicle`` (`auvsym.actuation`), per agent its vehicle, the
    largest allocation residual ``|B u - q(tau)|`` (N), the steps whose
    allocation did not converge, and per actuator the fraction of steps it
    was commanded at a limit and the longest such run (s)."""
    if scenario.actuation.ideal:
        return {"model": "ideal", "note": IDEAL_NOTE}
    M, n = step.n_act, scenario.n
    count, longest = acc["sat_count"].reshape(n, M), acc["sat_longest"].reshape(n, M)
    agents = []
    for i, agent in enumerate(scenario.agents):
        layer = step.layers[agent.model.digest]
        agents.append({
            "agent": i + 1, "vehicle": agent.model.label,
            "residual_max": float(acc["residual_max"][i]), "unconverged_steps": int(acc["unconverged"][i]),
            "actuators": [{"name": a.name, "type": a.kind,
                           "saturated_fraction": float(count[i, k]) / steps if steps else 0.0,
                           "longest_saturated_s": float(longest[i, k]) * step.dt}
                          for k, a in enumerate(layer.actuators)]})
    return {"model": "vehicle", "allocation": step.allocation_label, "weights": list(scenario.actuation.weights),
            "eps": scenario.actuation.eps, "agents": agents}


def describe_actuators(section):
    """The ``actuators`` section in a few lines of text (``auvsym simulate``, the report)."""
    if section is None:
        return []
    if section["model"] == "ideal":
        return [f"actuators: {section['note']}"]
    lines = []
    for agent in section["agents"]:
        sat = [a for a in agent["actuators"] if a["saturated_fraction"] > 0]
        worst = ", ".join(f"{a['name']} {100 * a['saturated_fraction']:.3g} % (longest {a['longest_saturated_s']:.3g} s)"
                          for a in sat) or "none saturated"
        conv = "" if not agent["unconverged_steps"] else f"; {agent['unconverged_steps']} allocations did not converge"
        lines.append(f"actuators of agent {agent['agent']} ({agent['vehicle']}): {worst}; allocation residual "
                     f"|B u - q(tau)| <= {agent['residual_max']:.3g} N{conv}")
    return lines


def formation_error(e1):
    """Eq. (4) on samples: ``max_{i<j} |e1i - e1j|`` for each sample of `e1`,
    shape (N, n, 3) -> (N,)."""
    from scipy.spatial.distance import pdist
    if e1.shape[1] < 2:
        return np.zeros(e1.shape[0])
    return np.array([pdist(sample).max() for sample in e1])


def _levels_used(scenario, tau_peak):
    """Remark 4: positive hysteresis levels reachable with |tau_k| <= peak, (n, 6)."""
    inp = scenario.input
    if not inp.quantized:
        return None
    return tuple(tuple(int(hysteresis_levels(inp.delta, inp.u_min, float(v)).size) for v in row)
                 for row in tau_peak)


def convergence_time(t, position_error, band=BAND):
    """First time after which max_i |e1i| stays within `band` (None if never)."""
    outside = np.flatnonzero(position_error > band)
    if outside.size == 0:
        return float(t[0])
    if outside[-1] == len(t) - 1:
        return None
    return float(t[outside[-1] + 1])
