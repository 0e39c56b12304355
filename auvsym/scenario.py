"""Scenario files (SPEC section 11): loading, validation, serialization.

A scenario is a TOML file (or a built-in name: `builtin_scenarios`). The
loader validates every key once, here at the boundary, and returns an
immutable `Scenario`; any problem raises `ScenarioError` naming the file, the
dotted key and the bad value. Expressions of the reference are parsed by the
whitelist parser of `auvsym.reference`, never evaluated.
"""

import dataclasses
import functools
import json
import os
import re
import tomllib
from pathlib import Path

import casadi as ca
import numpy as np

from .control_law import DELTA_MAX, GAINS
from .errors import AuvsymError, ExpressionError, GraphError, ScenarioError
from .files import digest as content_digest
from .files import read_input
from .graph import Graph
from .integrators import FIXED_STEP, INTEGRATORS
from .links import LinkSettings, fit, links_from_table, steps_of
from .plant_integration import MAX_SUBSTEPS, default_substeps
from .kinematics import PITCH_LIMIT
from .quantizers import InputQuantizer, MeasurementQuantizer, input_from_table, measurement_from_table
from .reference import Reference, parse_expression
from .validation import REQUIRED, TableReader, check_name, printable
from .vehicle import load_vehicle, resolve_vehicle

__all__ = ["check_horizon", "Agent", "Gains", "MeasurementQuantizer", "InputQuantizer",
           "ObserverSettings", "SimulationSettings", "Disturbance", "ActuationSettings", "ACTUATION_MODELS", "WEIGHT_RANGE",
           "EPS_RANGE", "Scenario",
           "load_scenario", "builtin_scenarios", "scenario_to_toml", "validated", "INTEGRATORS"]

_DATA = Path(__file__).parent / "data" / "scenarios"


@dataclasses.dataclass(frozen=True)
class Agent:
    """One AUV of the fleet."""

    vehicle: str  #: built-in vehicle name, or the vehicle file's absolute path
    eta0: tuple  #: initial pose (m, rad), shape (6,)
    nu0: tuple  #: initial body velocity (m/s, rad/s), shape (6,)
    offset: tuple  #: formation offset d_i (m), shape (3,)
    pinned: bool  #: sees the reference (distributed observers, b_i = 1)
    model: object = dataclasses.field(compare=False, repr=False, default=None)  #: Vehicle


@dataclasses.dataclass(frozen=True)
class Gains:
    """Controller gains (all > 0)."""

    k_e1: float  #: 1/s, position error gain of eq. (17)
    k_e2: float  #: 1/s, attitude error gain of eq. (31)
    k_ev: float  #: N s/m, velocity error gain of eq. (49)
    epsilon: float  #: smoothing width of the tanh terms of eq. (49)


@dataclasses.dataclass(frozen=True)
class ObserverSettings:
    """Reference observers (SPEC section 7)."""

    mode: str  #: "exact" or "distributed"
    nu: float  #: adaptation gain of eqs. (20), (22)

    @property
    def distributed(self):
        """Whether each agent runs the distributed observers (19)-(22)
        instead of using the true reference."""
        return self.mode == "distributed"


@dataclasses.dataclass(frozen=True)
class SimulationSettings:
    """Sampled-data simulation (SPEC section 10)."""

    duration: float  #: s
    dt: float  #: s, control period (zero-order hold)
    integrator: str  #: CasADi integrator plugin
    #: fixed plant steps per control period (`auvsym.plant_integration`); None: `default_substeps` of the period
    substeps: int | None = None

    def plant_substeps(self, dt=None):
        """The fixed plant steps per control period of `dt` (default: `dt` of this table):
        `substeps` if the file gives it, else ``default_substeps(dt)``."""
        return self.substeps if self.substeps is not None else default_substeps(self.dt if dt is None else dt)


@dataclasses.dataclass(frozen=True)
class Disturbance:
    """Lumped disturbance of eq. (69) (section 3.4)."""

    force: tuple  #: constant generalized force, body frame, shape (6,)
    noise_bound: tuple  #: bound of uniform noise per channel, shape (6,)
    measurement_noise: float  #: m, bound of uniform noise on relative measurements
    seed: int  #: noise seed

    @property
    def d_bar(self):
        """``d_bar_i`` of eq. (70): ``|force| + |noise_bound|``."""
        return float(np.linalg.norm(self.force) + np.linalg.norm(self.noise_bound))


#: The values of ``[actuation] model`` (SPEC section 13).
ACTUATION_MODELS = ("ideal", "vehicle")
#: The allocation's weights a file may give. The allocation factors ``(W B)'
#: (W B) + eps I`` without pivoting: a spread of weights beyond 1e12 (squared
#: in it) leaves it at the end of double precision (1e12 made it NaN).
WEIGHT_RANGE = (1e-6, 1e6)
#: The allocation's regularization a file may give: below, it is lost in the
#: rounding of ``(W B)' (W B)``; above, it outweighs the force it allocates
#: (|W B|^2 is of order 1 to 10 for the built-in vehicles).
EPS_RANGE = (1e-12, 1e-2)


@dataclasses.dataclass(frozen=True)
class ActuationSettings:
    """How the commanded force reaches the plant (SPEC section 13).

    ``ideal`` is the paper's assumption (eq. (3)): the quantized command
    ``q(tau)`` is the applied generalized force, whatever its size.
    ``vehicle`` flies each vehicle's actuators (`auvsym.actuation`):
    allocation within their limits, their lag, and the force they apply.
    """

    model: str = "ideal"  #: one of `ACTUATION_MODELS`
    weights: tuple = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)  #: diagonal of the allocation's W (surge ... yaw)
    eps: float = 1e-6  #: the allocation's regularization eps_u (`auvsym.allocation.DEFAULT_EPS`)

    @property
    def ideal(self):
        """Whether the paper's ideal actuation is assumed (no actuator limits)."""
        return self.model == "ideal"


@dataclasses.dataclass(frozen=True)
class TuningOrigin:
    """``[tuning]``: the study of `auvsym tune` a scenario (``tuned.toml``) came from."""

    study: str  #: the study's digest (hex)
    trial: int  #: the trial's number
    directory: str  #: the tune's output directory, absolute, when it was written (``tune.json`` is there; "": unknown)

    def to_dict(self):
        return dataclasses.asdict(self)


_HEX = re.compile(r"[0-9a-f]{16,64}")


def _tuning(r):
    """The optional [tuning] table (`TuningOrigin`): a hex study digest, a
    trial number and an absolute directory of printable text (it is shown
    and linked, never opened)."""
    if not r.has("tuning"):
        return None
    t = r.table("tuning")
    study = t.string("study", max_length=64)
    if not _HEX.fullmatch(study):
        raise t.error("study", study, "must be a study's digest: 16 to 64 lower-case hex digits")
    trial = t.integer("trial", maximum=10 ** 9)
    directory = t.string("directory", "", max_length=4096)
    if directory and (not os.path.isabs(directory) or printable(directory) != directory):
        raise t.error("directory", directory, "must be an absolute path of printable characters (or empty)")
    t.finish()
    return TuningOrigin(study, trial, directory)


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A validated, immutable scenario."""

    name: str
    description: str
    agents: tuple
    graph: Graph
    gains: Gains
    measurement: MeasurementQuantizer
    input: InputQuantizer
    reference: Reference
    observer: ObserverSettings
    simulation: SimulationSettings
    disturbance: Disturbance | None
    actuation: ActuationSettings = ActuationSettings()
    #: the links between the vehicles (`auvsym.links`); default the paper's ideal link
    links: LinkSettings = LinkSettings()
    #: where `auvsym tune` found it (``[tuning]``, `TuningOrigin`; provenance: not in the digest)
    tuning: "TuningOrigin | None" = None
    source: str = dataclasses.field(default="<memory>", compare=False)

    @property
    def n(self):
        """Number of agents."""
        return len(self.agents)

    @property
    def sigma(self):
        """Effective sigma (0 with no measurement quantizer)."""
        return self.measurement.theorem_sigma

    @property
    def delta(self):
        """Effective delta (0 with no input quantizer)."""
        return self.input.theorem_delta

    @property
    def tau_min(self):
        """Effective tau_min of eq. (49) (0 with no input quantizer)."""
        return self.input.tau_min

    def gains_vector(self):
        """Controller input ``gains``, in the layout `auvsym.control_law.GAINS`."""
        g = self.gains
        values = {"k_e1": g.k_e1, "k_e2": g.k_e2, "k_ev": g.k_ev, "epsilon": g.epsilon,
                  "delta": self.delta, "tau_min": self.tau_min}
        return np.array([values[name] for name in GAINS])

    def with_changes(self, **fields):
        """A validated copy with some fields replaced (e.g. ``measurement=...``).

        The copy goes through the same validation as a scenario file (the
        agents keep their vehicle models), so a change that a file could not
        make (``sigma = 5``, a disconnected graph) raises here, not later.

        Raises
        ------
        ScenarioError
            Naming the dotted key and the bad value.
        """
        return validated(dataclasses.replace(self, **fields))

    def number(self, key):
        """The setting at dotted file key `key` (e.g. ``"gains.k_ev"`` or
        ``"links.policy"``): what `with_values` may set, a number or a word
        (`WORD`).

        Raises
        ------
        ScenarioError
            `key` names no number or word of this scenario's tables.
        """
        found = _setting_slot(_file_data(self), key)
        if found is None:
            raise ScenarioError(self.source, key, "(no such key)", _NOT_A_SETTING)
        table, leaf = found
        return table[leaf]

    def with_values(self, values):
        """A validated copy with dotted file keys set, e.g.
        ``{"gains.k_ev": 500.0, "quantizer.measurement.sigma": 0.3}``.

        A key must name a number or a string of a table of this scenario's
        file schema (`to_dict`, every default filled in; not the agent list,
        the graph's lists or a quantizer parameter of kind ``"none"``); a
        string is set only to a `WORD` (``{"links.policy": "on-change"}``).
        The copy is validated as a file would be.

        Raises
        ------
        ScenarioError
            An unknown key (named), or a value the file could not hold.
        """
        data = _file_data(self)
        src = f"{self.source} (changed in Python)"
        for key, value in values.items():
            found = _setting_slot(data, key)
            if found is None:
                raise ScenarioError(src, key, value, _NOT_A_SETTING)
            table, leaf = found
            if isinstance(table[leaf], str) != isinstance(value, str):
                raise ScenarioError(src, key, value, "a word" if isinstance(table[leaf], str) else "a number")
            if isinstance(value, str) and not WORD.fullmatch(value):
                raise ScenarioError(src, key, value, _NOT_A_WORD)
            if isinstance(table[leaf], int) and isinstance(value, float) and value.is_integer():
                value = int(value)  # an integer key (a seed) swept over integral numbers
            table[leaf] = value
        return _build(TableReader(src, data, ScenarioError), None, self.name,
                      models=[a.model for a in self.agents])

    def to_dict(self):
        """The resolved scenario as plain data, in the file schema."""
        d = {
            "name": self.name,
            "description": self.description,
            "agent": [{"vehicle": a.vehicle, "eta0": list(a.eta0), "nu0": list(a.nu0),
                       "offset": list(a.offset), "pinned": a.pinned} for a in self.agents],
            "graph": {"edges": [[i + 1, j + 1] for i, j in self.graph.edges],
                      "weights": list(self.graph.weights)},
            "gains": dataclasses.asdict(self.gains),
            "quantizer": {"measurement": dataclasses.asdict(self.measurement),
                          "input": dataclasses.asdict(self.input)},
            "reference": {"position": list(self.reference.position),
                          "attitude": list(self.reference.attitude)},
            "observer": dataclasses.asdict(self.observer),
            "simulation": {k: v for k, v in dataclasses.asdict(self.simulation).items()
                           if k != "substeps" or v is not None},
            "actuation": {"model": self.actuation.model, "weights": list(self.actuation.weights),
                          "eps": self.actuation.eps},
            "links": dataclasses.asdict(self.links),
        }
        if self.disturbance is not None:
            dist = dataclasses.asdict(self.disturbance)
            dist["force"], dist["noise_bound"] = list(dist["force"]), list(dist["noise_bound"])
            d["disturbance"] = dist
        if self.tuning is not None:
            d["tuning"] = self.tuning.to_dict()
        return d

    @functools.cached_property
    def digest(self):
        """SHA-256 of the canonical JSON of `to_dict`, each agent's vehicle
        given by its content digest instead of its file (reproducibility
        stamp: it changes when any number of the scenario or of a vehicle
        changes, and not when a file is moved)."""
        d = self.to_dict()
        for agent, a in zip(d["agent"], self.agents):
            agent["vehicle"] = a.model.digest
        if self.actuation == ActuationSettings():  # the paper's: the digests of scenarios without the table stay
            del d["actuation"]
        if self.links == LinkSettings():  # likewise the ideal link
            del d["links"]
        d.pop("tuning", None)  # provenance: a tuned scenario runs as the same numbers set by hand
        if d["simulation"].get("substeps") == default_substeps(self.simulation.dt):
            del d["simulation"]["substeps"]  # the default's number given: the same run
        return content_digest(d)

    @property
    def vehicles(self):
        """The distinct vehicles of the fleet, by content, in order of first
        appearance: ``{digest: (Vehicle, [agent indices])}``."""
        out = {}
        for i, a in enumerate(self.agents):
            out.setdefault(a.model.digest, (a.model, []))[1].append(i)
        return out


# ----- loading ------------------------------------------------------------

def builtin_scenarios():
    """``[(name, description), ...]`` of the built-in scenarios."""
    out = []
    for path in sorted(_DATA.glob("*.toml")):
        data = tomllib.loads(path.read_text())
        out.append((path.stem, data.get("description", "")))
    return out


def load_scenario(name_or_path):
    """Load and validate a scenario from a built-in name or a TOML path.

    Scenario files are untrusted input: nothing in them is executed, and
    every value is validated here (names against
    `auvsym.validation.NAME_GRAMMAR`, numbers within
    `auvsym.validation.MAGNITUDE_MAX`, expressions by a whitelist parser).

    Raises
    ------
    ScenarioError
        With the file, the dotted key and the bad value.
    """
    text_path = str(name_or_path)
    builtin = _DATA / f"{text_path}.toml"
    if check_name(text_path) is None and not text_path.endswith(".toml") and builtin.is_file():
        path, src = builtin, f"<built-in scenario {text_path}>"
    else:
        path, src = Path(text_path), text_path
        if not os.path.lexists(path):
            names = ", ".join(n for n, _ in builtin_scenarios())
            raise ScenarioError(src, "<file>", text_path,
                                f"no such file or built-in scenario (built-in: {names})")
    data = read_input(path, src, ScenarioError)
    return _build(TableReader(src, data, ScenarioError), path.parent, default_name=path.stem)


def _positive(x):
    return x > 0


#: A number that must be positive (keyword arguments of `TableReader.number`).
_POSITIVE = dict(check=_positive, reason="must be positive")


def spans_a_period(duration, dt):
    """The one rule of a run's horizon: at least one control period,
    ``dt <= duration`` (a scenario's [simulation] table and every run plan,
    `auvsym.run_plan`, apply it)."""
    return dt <= duration


#: Most agents a scenario may have.
MAX_AGENTS = 100_000


def _build(r, base_dir, default_name, models=None):
    """The `Scenario` of the file data read by `r` (a TableReader), every
    key validated; `models` (one Vehicle per agent) instead of reading the
    vehicle files."""
    name = r.name("name", default_name)
    description = r.string("description", "")
    agents = _agents(r, base_dir, models)
    graph = _graph(r, len(agents))

    gt = r.table("gains", required=True)
    pos = dict(check=_positive, reason="must be positive")
    gains = Gains(k_e1=gt.number("k_e1", **pos), k_e2=gt.number("k_e2", **pos),
                  k_ev=gt.number("k_ev", **pos), epsilon=gt.number("epsilon", 0.05, **pos))
    gt.finish()

    qt = r.table("quantizer")
    mt = qt.table("measurement")
    meas = measurement_from_table(mt)
    mt.finish()
    it = qt.table("input")
    inp = input_from_table(it, DELTA_MAX)
    it.finish()
    qt.finish()

    sim, reference = _simulation(r)
    obs = _observer(r, agents)
    dist = _disturbance(r)
    actuation = _actuation(r, agents)
    links = _links(r, graph, meas, sim)
    tuning = _tuning(r)
    r.finish()
    return Scenario(name=name, description=description, agents=tuple(agents), graph=graph,
                    gains=gains, measurement=meas, input=inp, reference=reference,
                    observer=obs, simulation=sim, disturbance=dist, actuation=actuation, links=links,
                    tuning=tuning, source=r.src)


def _links(r, graph, measurement, sim):
    """The optional [links] table (`auvsym.links`): the schedule a whole
    number of control periods, its messages within the channel's bit rate."""
    if not r.has("links"):
        return LinkSettings()
    lt = r.table("links")
    settings = links_from_table(lt)
    if settings.ideal:
        return settings
    key = "slot" if settings.schedule == "tdma" else "period"
    try:
        steps_of(getattr(settings, key), sim.dt)
    except ValueError as exc:
        raise lt.error(key, getattr(settings, key), str(exc)) from None
    reason = fit(settings, measurement, graph.directed_edges, graph.n)
    if reason is not None:
        raise lt.error("bit_rate", settings.bit_rate, f"the messages do not fit the channel: {reason}")
    return settings


def _agents(r, base_dir, models):
    """The [[agent]] tables (`_agent`), at most `MAX_AGENTS`."""
    tables = r.tables("agent", "agent")
    if len(tables) > MAX_AGENTS:
        raise r.error("agent", f"<{len(tables)} tables>", f"at most {MAX_AGENTS} agents are supported")
    vehicles = {}
    models = models or [None] * len(tables)
    return [_agent(a, base_dir, vehicles, model) for a, model in zip(tables, models)]


def _graph(r, n):
    """The [graph] table of a fleet of `n` agents (optional for one)."""
    g = r.table("graph", required=n > 1)
    edges_raw = g.raw("edges", REQUIRED if n > 1 else [])
    if not isinstance(edges_raw, list):
        raise g.error("edges", edges_raw, "must be a list of [i, j] pairs")
    edges = []
    for k, e in enumerate(edges_raw):
        if (not isinstance(e, list) or len(e) != 2
                or not all(isinstance(v, int) and not isinstance(v, bool) for v in e)):
            raise ScenarioError(r.src, f"graph.edges[{k}]", e, "must be a pair [i, j] of agent numbers")
        if not all(1 <= v <= n for v in e):
            raise ScenarioError(r.src, f"graph.edges[{k}]", e, f"names an agent outside 1..{n}")
        edges.append((e[0] - 1, e[1] - 1))
    weights = g.vector("weights", len(edges), [1.0] * len(edges))
    for k, w in enumerate(weights):
        if not w > 0:
            raise ScenarioError(r.src, f"graph.weights[{k}]", w, "must be a positive number")
    g.finish()
    try:
        return Graph.from_edges(n, edges, weights)
    except GraphError as exc:
        raise ScenarioError(r.src, "graph.edges", edges_raw, str(exc)) from None


def _simulation(r):
    """The [simulation] and [reference] tables, the reference checked over
    the horizon (`_check_reference`)."""
    st = r.table("simulation")
    sim = SimulationSettings(duration=st.number("duration", 60.0, **_POSITIVE),
                             dt=st.number("dt", 1e-4, **_POSITIVE),
                             integrator=st.string("integrator", "rk", INTEGRATORS),
                             substeps=(st.integer("substeps", minimum=1, maximum=MAX_SUBSTEPS)
                                       if st.has("substeps") else None))
    if not spans_a_period(sim.duration, sim.dt):
        raise st.error("dt", sim.dt, f"must not exceed simulation.duration = {sim.duration}")
    if sim.substeps is not None and sim.integrator not in FIXED_STEP:
        raise st.error("substeps", sim.substeps, f"has no meaning with integrator = {sim.integrator!r}, which "
                       f"chooses its own steps (fixed-step: {', '.join(FIXED_STEP)})")
    st.finish()

    rt = r.table("reference")
    reference = Reference(
        position=_expressions(rt, "position", ["40*sin(0.025*t)", "40*(1-cos(0.025*t))", "0.05*t"]),
        attitude=_expressions(rt, "attitude", ["0", "0", "0.025*t"]))
    rt.finish()
    _check_reference(r.src, reference, sim.duration)
    return sim, reference


def _observer(r, agents):
    """The [observer] table (distributed observers need a pinned agent)."""
    ot = r.table("observer")
    obs = ObserverSettings(mode=ot.string("mode", "exact", ("exact", "distributed")),
                           nu=ot.number("nu", 1.0, **_POSITIVE))
    ot.finish()
    if obs.distributed and not any(a.pinned for a in agents):
        raise ScenarioError(r.src, "agent.pinned", False,
                            "observer.mode = 'distributed' needs at least one pinned agent")
    return obs


def _disturbance(r):
    """The optional [disturbance] table (None without one)."""
    if not r.has("disturbance"):
        return None
    dt_ = r.table("disturbance")
    dist = Disturbance(force=dt_.vector("force", 6, [0.0] * 6),
                       noise_bound=dt_.vector("noise_bound", 6, [0.0] * 6, nonneg=True),
                       measurement_noise=dt_.number("measurement_noise", 0.0, check=lambda x: x >= 0,
                                                    reason="must be non-negative"),
                       seed=dt_.integer("seed", 1))
    dt_.finish()
    return dist


def _actuation(r, agents):
    """The optional [actuation] table (SPEC section 13); ``model = "vehicle"``
    needs every agent's vehicle to have actuators or a ``[limits]`` box."""
    if not r.has("actuation"):
        return ActuationSettings()
    at = r.table("actuation")
    default = ActuationSettings()
    settings = ActuationSettings(
        model=at.string("model", default.model, choices=ACTUATION_MODELS),
        weights=at.vector("weights", 6, list(default.weights)),
        eps=at.number("eps", default.eps, check=lambda x: EPS_RANGE[0] <= x <= EPS_RANGE[1],
                      reason=f"must be in [{EPS_RANGE[0]:g}, {EPS_RANGE[1]:g}]"))
    if not all(WEIGHT_RANGE[0] <= w <= WEIGHT_RANGE[1] for w in settings.weights):
        raise at.error("weights", list(settings.weights),
                       f"each must be in [{WEIGHT_RANGE[0]:g}, {WEIGHT_RANGE[1]:g}]")
    if not settings.ideal:
        for k, agent in enumerate(agents):
            if not agent.model.flown_actuators:
                what = ("its [limits] box has no positive limit" if agent.model.limits
                        else "it has no [[actuator]] tables and no [limits] box")
                raise at.error("model", settings.model, f"agent {k + 1}'s vehicle {agent.vehicle!r} cannot be "
                                                        f"flown: {what}")
    at.finish()
    return settings


def _agent(a, base_dir, vehicles, model=None):
    """One [[agent]] table; `vehicles` caches the vehicles read so far; a
    given `model` is used instead of reading the vehicle."""
    vehicle = a.string("vehicle", "remus100", max_length=4096)
    if model is None:
        path, src = resolve_vehicle(vehicle, str(base_dir))
        if vehicle not in vehicles:
            try:
                vehicles[vehicle] = load_vehicle(vehicle, str(base_dir))
            except AuvsymError as exc:
                raise a.error("vehicle", vehicle, str(exc)) from None
        model = vehicles[vehicle]
        vehicle = vehicle if src.startswith("<built-in") else str(path.resolve())
    eta0 = a.vector("eta0", 6)
    if abs(eta0[4]) >= PITCH_LIMIT:
        raise ScenarioError(a.src, a.key("eta0[4]"), eta0[4],
                            "pitch must satisfy |theta| < pi/2 - 1e-3 (T(eta2) of eq. (2) is singular)")
    agent = Agent(vehicle=vehicle, eta0=eta0, nu0=a.vector("nu0", 6, [0.0] * 6),
                  offset=a.vector("offset", 3), pinned=a.boolean("pinned", False), model=model)
    a.finish()
    return agent


def _expressions(t, key, default):
    value = t.raw(key, default)
    if not isinstance(value, list) or len(value) != 3:
        raise t.error(key, value, "must be a list of 3 expression strings")
    sym = ca.SX.sym("t")
    for k, text in enumerate(value):
        try:
            parse_expression(text, sym)
        except ExpressionError as exc:
            raise ScenarioError(t.src, f"{t.key(key)}[{k}]", text, str(exc)) from None
    return tuple(value)


def check_horizon(scenario, duration):
    """Check the scenario's reference over ``[0, duration]`` (a run longer or
    shorter than the scenario's own, e.g. ``--duration``), as loading checks
    it over the scenario's duration.

    Raises
    ------
    ScenarioError
        Not finite, or past the pitch limit, somewhere on that horizon.
    """
    if float(duration) != scenario.simulation.duration:
        duration = float(duration)
        _check_reference(f"scenario {scenario.name!r} over {duration:g} s", scenario.reference, duration)


def _check_reference(src, reference, duration):
    """The reference must be finite and keep |theta_d| < pi/2 - 1e-3 on a
    grid of 2001 points over [0, duration] (a grid check, not a proof)."""
    t = np.linspace(0.0, duration, 2001)
    ref, att = reference.evaluate(t)
    for arr, key, texts in ((ref, "reference.position", reference.position),
                            (att, "reference.attitude", reference.attitude)):
        bad = ~np.isfinite(arr)
        if bad.any():
            k, c = np.argwhere(bad)[0]
            raise ScenarioError(src, f"{key}[{c % 3}]", texts[c % 3],
                                f"is not finite (or has a non-finite derivative) at t = {t[k]:g}")
    k = int(np.argmax(np.abs(att[:, 1])))
    if abs(att[k, 1]) >= PITCH_LIMIT:
        raise ScenarioError(src, "reference.attitude[1]", reference.attitude[1],
                            f"reaches |theta_d| = {abs(att[k, 1]):.6g} >= pi/2 - 1e-3 at t = {t[k]:g}")


_NOT_A_SETTING = ("not a number or word of this scenario's tables (a dotted key such as gains.k_ev, "
                  "quantizer.measurement.sigma or links.policy; see docs/scenario.md)")
#: A word a key may be set to (``links.policy = "on-change+heartbeat"``): what
#: the tables' choices are made of, and nothing else reaches a row or a file.
WORD = re.compile(r"[a-z][a-z0-9+_-]{0,31}")
_NOT_A_WORD = "a word of lower-case letters, digits, '+', '_' and '-' (at most 32, from a letter)"


def _setting_slot(data, key):
    """``(table, leaf)`` of dotted `key` in file data `data` if it names a
    number or a string of a table (not a list, a boolean or a top-level
    string such as the description), else None."""
    *tables, leaf = key.split(".")
    if not tables or tables[0] == "tuning":  # provenance, not a setting
        return None
    table = data
    for name in tables:
        table = table.get(name) if isinstance(table, dict) else None
    if (not isinstance(table, dict) or leaf not in table or isinstance(table[leaf], bool)
            or not isinstance(table[leaf], (int, float, str))):
        return None
    return table, leaf


# ----- writing ------------------------------------------------------------

def validated(scenario):
    """`scenario` checked as a file would be (see `Scenario.with_changes`)."""
    src = f"{scenario.source} (changed in Python)"
    return _build(TableReader(src, _file_data(scenario), ScenarioError), None, scenario.name,
                  models=[a.model for a in scenario.agents])


def _file_data(scenario):
    """`Scenario.to_dict` without the keys a file may not give (sigma, delta of
    a quantizer of kind "none")."""
    d = scenario.to_dict()
    d["quantizer"] = {"measurement": scenario.measurement.file_table(), "input": scenario.input.file_table()}
    return d


def scenario_to_toml(scenario):
    """The resolved scenario as TOML text that `load_scenario` reads back to
    the same values."""
    d = _file_data(scenario)
    lines = [f"# resolved scenario {json.dumps(scenario.name)} (from {json.dumps(scenario.source)}), every default filled in",
             f"name = {_toml(d['name'])}", f"description = {_toml(d['description'])}", ""]
    for agent in d["agent"]:
        lines.append("[[agent]]")
        lines += [f"{k} = {_toml(v)}" for k, v in agent.items()]
        lines.append("")
    for section in ("graph", "gains"):
        lines.append(f"[{section}]")
        lines += [f"{k} = {_toml(v)}" for k, v in d[section].items()]
        lines.append("")
    for sub in ("measurement", "input"):
        lines.append(f"[quantizer.{sub}]")
        lines += [f"{k} = {_toml(v)}" for k, v in d["quantizer"][sub].items()]
        lines.append("")
    for section in ("reference", "observer", "simulation", "disturbance", "actuation", "links", "tuning"):
        if section in d:
            lines.append(f"[{section}]")
            lines += [f"{k} = {_toml(v)}" for k, v in d[section].items()]
            lines.append("")
    return "\n".join(lines)


def _toml(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def _toml_string(text):
    """A TOML basic string: quotes, backslashes and control characters
    escaped, every other character (any Unicode) written as is."""
    out = ['"']
    for ch in text:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ch < " " or ch == "\x7f":
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)
