"""A tune's definition: what it searches, what it minimises, and its identity.

A tune (`auvsym.tune`) searches scenario keys (`Param`: the dotted keys of
``sweep``, over a range ``a:b``, a log range ``log:a:b`` or a list of
values) for the trial that minimises its objectives (`OBJECTIVES`) subject to
its constraints, on the same Monte-Carlo draws for every trial
(`auvsym.sweep_point.perturbed`). The definition is checked once, where it is
made (`TuneDefinition`): an unknown key, an empty range, a range whose end the
scenario's validation refuses or an unknown objective is bad input, before
anything is written. It is named by the digest of its content: a changed
definition is a different study.
"""

import dataclasses
import functools
import math

from .errors import AuvsymError, ScenarioError
from .files import digest as content_digest
from .scenario import WORD, Scenario, check_horizon, spans_a_period
from .sweep_definition import parse_values

__all__ = ["Param", "Objective", "OBJECTIVES", "TuneDefinition", "TUNE_FORMAT", "parse_objectives"]

#: Version of the tune's definition and trial layout (part of every digest).
TUNE_FORMAT = 1


@dataclasses.dataclass(frozen=True)
class Objective:
    """A quantity a tune minimises: a column of a simulated draw, its mean over the draws."""

    name: str
    column: str  #: the sweep row's column (`auvsym.sweep_files.METRIC_COLUMNS`)
    unit: str
    meaning: str


#: The objectives, by name (``--objective``); each is the mean over the
#: trial's Monte-Carlo draws, each minimised.
OBJECTIVES = {o.name: o for o in (
    Objective("position", "steady_position_error_max", "m",
              "steady-state position error: max over agents of |e1i| over the last 10 % of the horizon"),
    Objective("attitude", "steady_attitude_error_max", "rad", "steady-state attitude error (max over agents)"),
    Objective("formation", "steady_formation_error_max", "m", "steady-state formation error, eq. (4)"),
    Objective("convergence", "convergence_time", "s",
              "time after which max |e1i| stays within 0.05 m (the horizon when it never does)"),
    Objective("force", "tau_peak", "N", "peak commanded |tau| component (N or N m) over agents and time"),
    Objective("bits", "link_bits_per_s", "bit/s",
              "bits a second offered by the links (over the scenario's acoustic link; over the ideal link "
              "the on-change load of the quantized messages, bits_on_change_per_link times the links)"),
)}


def parse_objectives(text):
    """``position`` or ``position,force``: the objectives named, in order.

    Raises
    ------
    AuvsymError
        An unknown name, or one given twice (the known ones listed).
    """
    names = [v.strip() for v in str(text).split(",")]
    out = []
    for name in names:
        if name not in OBJECTIVES:
            shown = name if WORD.fullmatch(name) else "(not a name)"
            raise AuvsymError(f"--objective {shown}: unknown; one or more of {', '.join(OBJECTIVES)}")
        if name in out:
            raise AuvsymError(f"--objective {name}: given twice")
        out.append(name)
    return tuple(out)


@dataclasses.dataclass(frozen=True)
class Param:
    """One searched key: a range ``[low, high]`` (log-scaled if `log`; whole
    numbers for a key that holds an integer) or a list of `choices`."""

    key: str
    low: float | None = None
    high: float | None = None
    log: bool = False
    choices: tuple | None = None
    integer: bool = False

    @classmethod
    def parse(cls, text, scenario):
        """From ``KEY=a:b``, ``KEY=log:a:b`` or ``KEY=v1,v2,...`` (numbers or
        words), checked against `scenario`: the key exists, the range is not
        empty and both its ends (or every value) pass the scenario's
        validation.

        Raises
        ------
        AuvsymError
            Naming the option, the key and the text.
        """
        key, sep, values = text.partition("=")
        key, values = key.strip(), values.strip()
        if not sep or not key:
            raise AuvsymError(f"--tune {text!r}: expected KEY=RANGE, e.g. gains.k_ev=5:50 or gains.k_ev=log:5:50")
        current = scenario.number(key)  # ScenarioError naming an unknown key

        def bad(why):
            return AuvsymError(f"--tune {key}={values!r}: {why}")
        parts = values[4:].split(":") if values.startswith("log:") else values.split(":")
        if len(parts) == 2:
            if isinstance(current, str):
                raise bad(f"{key} takes words: a list w1,w2,...")
            try:
                low, high = float(parts[0]), float(parts[1])
            except ValueError:
                raise bad("expected a:b, log:a:b or v1,v2,...") from None
            if not (math.isfinite(low) and math.isfinite(high)):
                raise bad("the ends must be finite")
            if not low < high:
                raise bad("an empty range: a must be below b")
            log = values.startswith("log:")
            if log and low <= 0:
                raise bad("a log range needs positive ends")
            integer = isinstance(current, int)
            if integer and (not low.is_integer() or not high.is_integer()):
                raise bad(f"{key} is an integer: whole-number ends")
            param = cls(key, low, high, log, None, integer)
        elif values.startswith("log:") or len(parts) > 2:
            raise bad("expected a:b, log:a:b or v1,v2,...")
        else:
            choices = parse_values(values, f"--tune {key}")
            if isinstance(current, str) != isinstance(choices[0], str):
                raise bad(f"{key} takes {'words' if isinstance(current, str) else 'numbers'}")
            if len(set(choices)) != len(choices):
                raise bad("a value given twice")
            param = cls(key, choices=choices)
        for v in param.ends():
            try:
                scenario.with_values({key: v})
            except ScenarioError as exc:
                raise bad(f"{v!r} is refused by the scenario's validation: {exc.reason}") from None
        return param

    def ends(self):
        """The values the scenario must accept: both ends, or every choice."""
        if self.choices is not None:
            return self.choices
        return (int(self.low), int(self.high)) if self.integer else (self.low, self.high)

    def distribution(self):
        """The Optuna distribution of this key."""
        import optuna
        if self.choices is not None:
            return optuna.distributions.CategoricalDistribution(self.choices)
        if self.integer:
            return optuna.distributions.IntDistribution(int(self.low), int(self.high), log=self.log)
        return optuna.distributions.FloatDistribution(self.low, self.high, log=self.log)

    def to_dict(self):
        if self.choices is not None:
            return {"key": self.key, "choices": list(self.choices)}
        return {"key": self.key, "low": self.low, "high": self.high, "log": self.log, "integer": self.integer}


@dataclasses.dataclass(frozen=True)
class TuneDefinition:
    """What a tune searches.

    Parameters
    ----------
    scenario : Scenario
    params : tuple of Param
    objectives : tuple of str
        Names of `OBJECTIVES` (one: a best trial; several: a Pareto front).
    trials : int
        Trials of the study (those of an earlier run of the same definition count).
    monte_carlo : int
        Draws each trial is simulated on (the same draws for every trial).
    seed : int
        Seed of the draws and of the sampler.
    duration : float, optional
        Simulated seconds of each draw (default: the scenario's).
    max_saturated : float
        The largest fraction of steps an actuator may be commanded at a limit
        (under ``[actuation] model = "vehicle"``).
    fresh : int
        Fresh draws (not used by the search) the best trial is re-simulated on.
    max_force : float, optional
        The largest peak commanded ``|tau|`` component (N or N m) a draw may
        reach: the limit on the paper's free 6-vector that a vehicle without
        an actuator model still has.
    """

    scenario: Scenario
    params: tuple
    objectives: tuple = ("position",)
    trials: int = 50
    monte_carlo: int = 3
    seed: int = 0
    duration: float | None = None
    max_saturated: float = 0.0
    fresh: int = 20
    max_force: float | None = None

    def __post_init__(self):
        if not self.params:
            raise AuvsymError("--tune: at least one KEY=RANGE to search")
        keys = [p.key for p in self.params]
        for k in keys:
            if keys.count(k) > 1:
                raise AuvsymError(f"--tune {k}: given twice")
        for name in self.objectives:
            if name not in OBJECTIVES:
                raise AuvsymError(f"--objective {name}: unknown; one or more of {', '.join(OBJECTIVES)}")
        if not 1 <= self.trials <= 100_000:
            raise AuvsymError(f"--trials {self.trials}: from 1 to 100000")
        if not 1 <= self.monte_carlo <= 1000:
            raise AuvsymError(f"--monte-carlo {self.monte_carlo}: from 1 to 1000 draws a trial")
        if not 0 <= self.fresh <= 1000:
            raise AuvsymError(f"--fresh {self.fresh}: from 0 to 1000 draws")
        if not (math.isfinite(self.max_saturated) and 0 <= self.max_saturated <= 1):
            raise AuvsymError(f"--max-saturated {self.max_saturated!r}: a fraction in [0, 1]")
        if self.max_force is not None and not (math.isfinite(self.max_force) and self.max_force > 0):
            raise AuvsymError(f"--max-force {self.max_force!r}: a positive force (N)")
        if self.duration is not None:
            if not (math.isfinite(self.duration) and self.duration > 0):
                raise AuvsymError(f"--duration {self.duration!r}: must be a positive number of seconds")
            if "simulation.dt" not in keys and not spans_a_period(self.duration, self.scenario.simulation.dt):
                raise AuvsymError(f"duration {self.duration!r} s is shorter than one control period")
            check_horizon(self.scenario, self.duration)

    @property
    def horizon(self):
        """Simulated seconds of each draw."""
        return self.duration if self.duration is not None else self.scenario.simulation.duration

    @property
    def directions(self):
        return ["minimize"] * len(self.objectives)

    def to_dict(self):
        """The definition as plain data (in ``tune.json``)."""
        return {"format": TUNE_FORMAT, "scenario": self.scenario.name, "scenario_digest": self.scenario.digest,
                "params": [p.to_dict() for p in self.params], "objectives": list(self.objectives),
                "trials": self.trials, "monte_carlo": self.monte_carlo, "seed": self.seed,
                "duration": self.duration, "max_saturated": self.max_saturated, "max_force": self.max_force,
                "fresh": self.fresh}

    @functools.cached_property
    def digest(self):
        """SHA-256 of `to_dict` without the trial budget and the proof's
        draws (more trials continue the same study)."""
        d = self.to_dict()
        del d["trials"], d["fresh"]
        return content_digest(d)
