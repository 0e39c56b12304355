"""A sweep's definition: what it runs, and its identity.

A sweep is a grid over scenario keys (`Axis`, the Cartesian product of their
values) and, at each grid point, either one nominal run or ``monte_carlo``
runs from perturbed initial conditions (`auvsym.sweep_point.perturbed`: the
`BOX` around each agent's ``eta0``/``nu0``), each draw reproducible from the
sweep's seed and its index. Every run is a `Point`. The definition is
checked once, where it is made (`SweepDefinition`), and named by the digest
of its content: a changed definition is a different sweep.
"""

import dataclasses
import functools
import itertools
import math

import numpy as np

from .errors import AuvsymError, ScenarioError
from .files import digest as content_digest
from .validation import short_text
from .scenario import WORD, Scenario, check_horizon, spans_a_period

__all__ = ["Axis", "Point", "SweepDefinition", "parse_values", "BOX", "MAX_POINTS", "SWEEP_FORMAT"]

#: Version of the sweep's definition and row layout (part of every digest).
SWEEP_FORMAT = 2
#: Half-widths of the Monte-Carlo box around each agent's initial state:
#: position (m, each axis), attitude (rad, roll, pitch and yaw), body
#: velocity (m/s and rad/s, each component). Uniform draws.
BOX = {"position": 1.0, "attitude": 0.05, "velocity": 0.05}
#: Most points of one sweep.
MAX_POINTS = 100_000


def parse_values(text, key="--set"):
    """The values of ``KEY=VALUES``: ``0.1,0.2,0.4``, a range ``a:b:n`` (n
    points, ends included), ``log:a:b:n`` (log-spaced, a, b > 0) or words
    for a key that takes one (``periodic,on-change``; each a
    `auvsym.scenario.WORD`).

    Raises
    ------
    AuvsymError
        Naming `key` and the text.
    """
    def bad(why):
        return AuvsymError(f"{key}: {text!r}: {why}")
    try:
        if text.startswith("log:"):
            a, b, n = text[4:].split(":")
            a, b, n = float(a), float(b), _count(n, bad)
            if not (a > 0 and b > 0):
                raise bad("a log range needs positive ends")
            values = np.geomspace(a, b, n)
        elif ":" in text:
            a, b, n = text.split(":")
            values = np.linspace(float(a), float(b), _count(n, bad))
        else:
            words = [v.strip() for v in text.split(",")]
            if words and all(WORD.fullmatch(v) and not _is_number(v) for v in words):  # "nan", "inf": numbers
                if len(words) > MAX_POINTS:
                    raise bad(f"from 1 to {MAX_POINTS} values")
                return tuple(words)
            values = np.array([float(v) for v in words])
    except AuvsymError:
        raise
    except ValueError:
        raise bad("expected v1,v2,... or a:b:n or log:a:b:n (numbers), or w1,w2,... (words)") from None
    if values.size == 0 or values.size > MAX_POINTS:
        raise bad(f"from 1 to {MAX_POINTS} values")
    if not np.isfinite(values).all():
        raise bad("values must be finite")
    return tuple(float(v) for v in values)


def _is_number(text):
    try:
        float(text)
    except ValueError:
        return False
    return True


def _count(text, bad):
    """The point count ``n`` of a range, checked before any array is built."""
    n = int(text)
    if not 1 <= n <= MAX_POINTS:
        raise bad(f"from 1 to {MAX_POINTS} values")
    return n


@dataclasses.dataclass(frozen=True)
class Axis:
    """One swept key: a dotted scenario key and its values."""

    key: str
    values: tuple

    @classmethod
    def parse(cls, text):
        """From ``KEY=VALUES`` (see `parse_values`)."""
        key, sep, values = text.partition("=")
        if not sep or not key.strip():
            raise AuvsymError(f"--set {text!r}: expected KEY=VALUES, e.g. gains.k_ev=250,500,1000")
        return cls(key.strip(), parse_values(values.strip(), f"--set {key.strip()}"))


@dataclasses.dataclass(frozen=True)
class Point:
    """One run of a sweep."""

    grid: int  #: index of its grid point
    values: tuple  #: ``((key, value), ...)`` of its grid point
    draw: int | None  #: Monte-Carlo draw (None: the nominal run)


@dataclasses.dataclass(frozen=True)
class SweepDefinition:
    """What a sweep runs.

    Parameters
    ----------
    scenario : Scenario
    axes : tuple of Axis
        Several axes form the Cartesian product (none: the scenario alone).
    monte_carlo : int
        Draws per grid point (0: one nominal run each).
    seed : int
        Seed of the draws.
    duration : float, optional
        Simulated seconds of each run (default: the scenario's).

    Raises
    ------
    AuvsymError
        An unknown key (named), a key given twice, too many points, or a
        `duration` shorter than one control period or over which the
        reference leaves its domain (`auvsym.scenario.check_horizon`).
    """

    scenario: Scenario
    axes: tuple = ()
    monte_carlo: int = 0
    seed: int = 0
    duration: float | None = None

    def __post_init__(self):
        keys = [a.key for a in self.axes]
        for k in keys:
            if keys.count(k) > 1:
                raise AuvsymError(f"--set {k}: given twice")
        for a in self.axes:
            self._check_kind(a)
        if self.monte_carlo < 0:
            raise AuvsymError(f"--monte-carlo {self.monte_carlo}: must be >= 0")
        if self.duration is not None and not (math.isfinite(self.duration) and self.duration > 0):
            raise AuvsymError(f"--duration {self.duration!r}: must be a positive number of seconds")
        if self.duration is not None:  # as `--set simulation.duration=` would, before any point runs
            self._check_horizon(keys)
        count = math.prod(len(a.values) for a in self.axes) * max(1, self.monte_carlo)
        if count > MAX_POINTS:
            raise AuvsymError(f"{count} points: at most {MAX_POINTS} in one sweep")

    def _check_kind(self, axis):
        """`axis`'s values of the kind its key holds; a word axis's every
        word one the key takes (a typo is bad input, not a sweep of refused
        points)."""
        current = self.scenario.number(axis.key)  # ScenarioError naming an unknown key
        words = [isinstance(v, str) for v in axis.values]
        if isinstance(current, str) != all(words) or (any(words) and not all(words)):
            kind = "words (e.g. a,b)" if isinstance(current, str) else "numbers"
            shown = ",".join(str(v) for v in axis.values)
            raise AuvsymError(f"--set {axis.key}: {short_text(shown)!r}: {axis.key} takes {kind}")
        if isinstance(current, str):
            for v in axis.values:
                try:
                    self.scenario.with_values({axis.key: v})
                except ScenarioError as exc:
                    raise AuvsymError(f"--set {axis.key}={v}: {exc.reason}") from None

    def _check_horizon(self, keys):
        """`duration` against the scenario's reference and, unless it is
        swept, its control period (`auvsym.scenario.spans_a_period`)."""
        dt = self.scenario.simulation.dt
        if "simulation.dt" not in keys and not spans_a_period(self.duration, dt):
            raise AuvsymError(f"duration {self.duration!r} s is shorter than one control period dt = {dt!r} s")
        check_horizon(self.scenario, self.duration)

    def grid(self):
        """The grid points, each ``((key, value), ...)`` in axis order."""
        return [tuple(zip([a.key for a in self.axes], combo))
                for combo in itertools.product(*[a.values for a in self.axes])]

    def points(self):
        """Every run: each grid point, nominal or with its draws."""
        draws = range(self.monte_carlo) if self.monte_carlo else [None]
        return [Point(g, values, d) for g, values in enumerate(self.grid()) for d in draws]

    def to_dict(self):
        """The definition as plain data (in ``sweep.json``)."""
        return {"format": SWEEP_FORMAT, "scenario": self.scenario.name, "scenario_digest": self.scenario.digest,
                "axes": [{"key": a.key, "values": list(a.values)} for a in self.axes],
                "monte_carlo": self.monte_carlo, "seed": self.seed, "duration": self.duration,
                "box": BOX}

    @functools.cached_property
    def digest(self):
        """SHA-256 of `to_dict`: a changed definition is a different sweep."""
        return content_digest(self.to_dict())

    def key(self, point):
        """A point's identity: the definition and its grid point and draw."""
        return content_digest({"sweep": self.digest, "grid": point.grid, "draw": point.draw})[:32]
