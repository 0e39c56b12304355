"""The files of a sweep: rows as they finish, resumption, the summary.

``points.jsonl`` holds one JSON row per finished point, appended by a single
``write`` of the whole line to a file opened for appending, then flushed to
disk: a crash leaves at most one torn last line, which the next run drops.
``points.csv`` holds the same rows (fixed columns). ``sweep.json`` is the
sweep's definition, the engine and versions, the totals and, per grid point,
the Monte-Carlo mean, std and max of each metric and the fraction of draws
that diverged; it is rewritten (atomically) as the sweep ends.

A rerun of the same definition (same digest) keeps the rows and skips their
points. A changed definition starts a new sweep: the old files move to
``previous/<old digest>/`` and are never mixed with the new rows.
"""

import csv
import dataclasses
import enum
import io
import json
import math
import os
import re
import shutil
from pathlib import Path

import numpy as np

from .errors import AuvsymRuntimeError, OutputError
from .files import atomic_write, json_text, open_append, plain
from .summary import METRICS

__all__ = ["SweepFiles", "SweepRow", "RowStatus", "aggregate", "csv_cell", "IDENTITY", "CHECK_COLUMNS",
           "METRIC_COLUMNS", "FILES", "STATUSES"]


class RowStatus(enum.StrEnum):
    """How a sweep point ended."""

    OK = "ok"  #: simulated to its end
    DIVERGED = "diverged"  #: the simulation diverged (`auvsym.simulation.DivergenceError`)
    INADMISSIBLE = "inadmissible"  #: its scenario is refused (`auvsym.errors.ScenarioError`)
    FAILED = "failed"  #: its run failed (bad input, no compiler, a task lost with its worker)


#: The statuses of a row, as the files write them.
STATUSES = tuple(s.value for s in RowStatus)
#: The columns that identify a row (the swept keys follow them).
IDENTITY = ("key", "grid", "draw", "seed")
#: The columns of a row that reached its checks and its simulation, after its status and reason.
CHECK_COLUMNS = ("sigma_max", "eq28_holds", "spectral_radius", "sampling_stable", "diverged_t", "diverged_agent")
#: The metrics of a row, in column order (steady state: maxima over the last
#: 10 % of the horizon, `auvsym.summary.steady_state_window`; final: at the end).
METRIC_COLUMNS = (tuple(f"steady_{m}" for m in METRICS) + tuple(f"final_{m}" for m in METRICS)
                  + ("tau_peak", "switches", "convergence_time")
                  # the load (`auvsym.channel_load`): bit/s per link, means over the links; command changes
                  # per s, means over agents and channels
                  + ("bits_periodic_per_link", "bits_on_change_per_link", "bits_float64_per_link",
                     "command_changes_per_s", "command_changes_unquantized_per_s")
                  # V3's jumps against its flow (`auvsym.lyapunov_jumps`)
                  + ("v3_flow_change", "v3_jump_change", "v3_jump_increase", "v3_jumps")
                  # the actuators under [actuation] model = "vehicle" (`auvsym.summary.actuators_section`; empty
                  # under the paper's ideal actuation): maxima over agents and actuators
                  + ("saturated_fraction_max", "longest_saturated_s", "allocation_residual_max")
                  # the links under [links] medium = "acoustic" (`auvsym.links.links_section`; empty over the
                  # ideal link): lost over sent, the oldest message used, the bits a second sent, and the same
                  # run over the ideal link
                  + ("messages_lost_fraction", "message_age_max_s", "link_bits_per_s",
                     "ideal_link_steady_formation_error_max"))
#: The files of a sweep directory (figures aside).
FILES = ("points.jsonl", "points.csv", "sweep.json")


@dataclasses.dataclass(frozen=True)
class SweepRow:
    """One point's row: the one schema of ``points.jsonl``, ``points.csv``
    (`columns`) and, through them, ``sweep.json`` and the report's sweeps.

    A row that `reached` its checks and simulation holds every column (None
    where nothing was taken, e.g. the metrics of a diverged run); one refused
    before (an inadmissible scenario, a task lost for good) only its
    identity, status, reason and wall time.
    """

    key: str  #: the point's identity (`auvsym.sweep_definition.SweepDefinition.key`)
    grid: int  #: index of its grid point
    draw: int | None  #: Monte-Carlo draw (None: the nominal run)
    seed: int | None  #: seed of the draw (None: the nominal run)
    values: tuple  #: ``((key, value), ...)`` of its grid point
    status: RowStatus = RowStatus.OK
    reason: str | None = None  #: why it is not ok, in words
    reached: bool = False  #: whether it reached its checks and simulation
    sigma_max: float | None = None  #: eq. (28)'s bound on sigma, of the point's graph
    eq28_holds: bool | None = None
    spectral_radius: float | None = None  #: of the sampled linearized loop at the point's dt
    sampling_stable: bool | None = None
    diverged_t: float | None = None  #: s
    diverged_agent: int | None = None  #: agent number from 1 (0: the fleet)
    metrics: dict = dataclasses.field(default_factory=dict)  #: `METRIC_COLUMNS` -> value (absent: None)
    wall_time_s: float | None = None

    @staticmethod
    def columns(keys):
        """The CSV columns of a sweep over the swept `keys`."""
        return [*IDENTITY, *keys, "status", "reason", *CHECK_COLUMNS, *METRIC_COLUMNS, "wall_time_s"]

    def value(self, key):
        """The value of the swept `key` at this row's grid point."""
        return dict(self.values)[key]

    def to_dict(self):
        """The row as the files hold it (one JSON object of ``points.jsonl``)."""
        row = {**{c: getattr(self, c) for c in IDENTITY}, **dict(self.values), "status": self.status.value,
               "reason": self.reason}
        if self.reached:
            row.update({c: getattr(self, c) for c in CHECK_COLUMNS})
            row.update({c: self.metrics.get(c) for c in METRIC_COLUMNS})
        row["wall_time_s"] = self.wall_time_s
        return row


class SweepFiles:
    """The output directory of one sweep (the caller holds its lock).

    Parameters
    ----------
    out : pathlib.Path
    definition : dict
        The sweep's definition (`auvsym.sweep_definition.SweepDefinition.to_dict`).
    digest : str
        Its digest.
    columns : sequence of str
        The CSV columns.
    points : dict
        ``key -> (grid, draw)`` of every point of the definition: a row read
        back is kept only if it is one of them, once.
    notify : callable, optional
        ``notify(text)`` when an older sweep is moved aside.
    """

    def __init__(self, out, definition, digest, columns, points, notify=None):
        self.out, self.digest, self.columns = Path(out), digest, list(columns)
        self.definition, self.points = definition, points
        self.out.mkdir(parents=True, exist_ok=True)
        old = _definition_digest(self.out)
        leftover = old is None and any((self.out / name).exists() for name in FILES)
        if (old is not None and old != digest) or leftover:
            # a digest read back is a path component only if it is hex, as we write it
            previous = self.out / "previous"
            if previous.is_symlink() or (previous.exists() and not previous.is_dir()):
                raise OutputError(f"{previous}: is not a directory (a link?); auvsym moves an older sweep "
                                  f"there and never through a link: remove it")
            aside = _free(previous / (old[:16] if old else "unidentified"))
            aside.mkdir(parents=True, exist_ok=True)
            for name in [*FILES, *(p.name for p in self.out.glob("*.png"))]:
                if (self.out / name).exists():
                    shutil.move(str(self.out / name), str(aside / name))
            if notify:
                notify(f"{self.out} held another sweep (definition {old[:16] if old else 'unknown'}): "
                       f"moved to {aside}")
        self.rows = self._read_rows() if old == digest else []
        # the files start as exactly the rows kept (a torn last line dropped)
        atomic_write(self.out / "points.jsonl", "".join(json.dumps(plain(r)) + "\n" for r in self.rows))
        atomic_write(self.out / "points.csv", self._csv(self.rows, header=True))
        self.write_summary({"state": "running"})

    @property
    def done(self):
        """Keys of the points already finished."""
        return {r["key"] for r in self.rows}

    def _read_rows(self):
        """The rows of ``points.jsonl`` that are points of this definition,
        each once; a torn last line, a line that is not UTF-8 or JSON, and a
        row that is not one of `points` (or repeats one) are dropped."""
        rows, seen = [], set()
        try:
            lines = (self.out / "points.jsonl").read_bytes().splitlines()
        except OSError:
            return rows
        for line in lines:
            try:
                row = json.loads(line.decode("utf-8"))
            except ValueError:  # a torn last line of an interrupted run, or not ours
                continue
            if self._valid(row) and row["key"] not in seen:
                seen.add(row["key"])
                rows.append(row)
        return rows

    def _valid(self, row):
        if not (isinstance(row, dict) and isinstance(row.get("key"), str) and row["key"] in self.points):
            return False
        if (row.get("grid"), row.get("draw")) != self.points[row["key"]] or row.get("status") not in STATUSES:
            return False
        return all(v is None or isinstance(v, (str, bool, int)) or (isinstance(v, float) and math.isfinite(v))
                   for v in row.values())

    def append(self, row):
        """Add a finished point's row (a `SweepRow`, or its `SweepRow.to_dict`)
        to both row files; `rows` holds it as the files do."""
        row = row.to_dict() if isinstance(row, SweepRow) else row
        self.rows.append(row)
        _append(self.out / "points.jsonl", json.dumps(plain(row)) + "\n")
        _append(self.out / "points.csv", self._csv([row], header=False))

    def _csv(self, rows, header):
        buf = io.StringIO()
        w = csv.DictWriter(buf, self.columns, extrasaction="ignore", lineterminator="\n")
        if header:
            w.writeheader()
        for r in rows:
            w.writerow({k: csv_cell(r.get(k)) for k in self.columns})
        return buf.getvalue()

    def write_summary(self, extra):
        """Write ``sweep.json``: the definition, its digest and `extra`; return its content."""
        content = plain({"definition": self.definition, "digest": self.digest, **extra})
        atomic_write(self.out / "sweep.json", json_text(content))
        return content


def csv_cell(value):
    """A CSV cell of `value`: empty for None, and a text that a spreadsheet
    would read as a formula (it starts with ``= + - @``, a tab or a carriage
    return) prefixed with ``'``, as OWASP recommends; numbers stay numbers."""
    if value is None:
        return ""
    if isinstance(value, str) and value[:1] in ("=", "+", "-", "@", "\t", "\r"):
        return "'" + value
    return value


def _append(path, text):
    """Append `text` by one write of a file opened for appending (never
    through a link), then flush it to disk.

    Raises
    ------
    auvsym.errors.AuvsymRuntimeError
        The write failed (disk full, file size limit).
    """
    fd = open_append(path)
    try:
        data = text.encode()
        while data:
            data = data[os.write(fd, data):]
        os.fsync(fd)
    except OSError as exc:
        raise AuvsymRuntimeError(f"cannot write {path}: {exc.strerror or exc}") from None
    finally:
        os.close(fd)


def _definition_digest(out):
    """The digest in ``out/sweep.json`` if it is one (64 hex digits), else None."""
    try:
        digest = json.loads((out / "sweep.json").read_text()).get("digest")
    except (OSError, ValueError, AttributeError):
        return None
    return digest if isinstance(digest, str) and re.fullmatch(r"[0-9a-f]{64}", digest) else None


def _free(path):
    """`path`, or `path`-2, -3, ... if it exists."""
    k, candidate = 1, path
    while os.path.lexists(candidate):  # a dangling link counts as taken: it is never followed
        k += 1
        candidate = path.with_name(f"{path.name}-{k}")
    return candidate


def aggregate(rows, grid, metrics):
    """Per grid point: the number of runs, the fraction that diverged, and the
    mean, std and max of each metric over the runs that completed.

    Parameters
    ----------
    rows : list of dict
        Rows as the files hold them (`SweepRow.to_dict`).
    grid : list of tuple
        ``((key, value), ...)`` per grid point (`SweepDefinition.grid`).
    metrics : sequence of str
    """
    out = []
    for g, values in enumerate(grid):
        runs = [r for r in rows if r["grid"] == g]
        entry = {"grid": g, **dict(values), "runs": len(runs),
                 "diverged_fraction": (sum(r["status"] == RowStatus.DIVERGED for r in runs) / len(runs))
                 if runs else None,
                 "failed": sum(r["status"] in (RowStatus.FAILED, RowStatus.INADMISSIBLE) for r in runs)}
        for m in metrics:
            vals = np.array([r[m] for r in runs if r.get(m) is not None], dtype=float)
            entry[m] = ({"mean": float(vals.mean()), "std": float(vals.std()), "max": float(vals.max())}
                        if vals.size else None)
        out.append(entry)
    return out
