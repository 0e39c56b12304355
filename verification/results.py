"""Typed results of the claims ledger (SPEC section 9)."""

import dataclasses

import numpy as np

__all__ = ["CheckResult", "Counterexample"]


@dataclasses.dataclass(frozen=True)
class CheckResult:
    """The verdict on one claim of the paper.

    Attributes
    ----------
    id : str
        Check id of SPEC section 9 (e.g. ``"eq54"``).
    claim : str
        The claim in words, with its equation number.
    reading : str
        ``"paper"`` (the paper's claim as stated), ``"printed"`` (a literal
        reading that SPEC supersedes by a corrected check: P2-printed,
        eq8-printed, eq28-literal), ``"corrected"`` (as SPEC reads it, slips
        fixed) or ``"beyond"`` (a property the paper does not state). Every
        failure but a ``"printed"`` one makes ``auvsym verify`` exit 1.
    method : str
        ``"exact"``, ``"symbolic"``, ``"sampled"`` or ``"numeric"``.
    holds : bool
        The claim holds on everything evaluated (True too when it does not
        apply: see `applies`).
    samples : int
        Number of samples evaluated (0 for exact checks).
    violations : int
        Samples on which the claim fails (beyond the stated tolerance).
    worst : float
        The smallest absolute margin (``rhs - lhs`` of the inequality, or the
        analogous quantity; negative means violated), in the claim's units,
        over the samples (the optimizer's is in `falsification`).
    counterexample : dict or None
        The violating sample with the smallest relative margin (or, for
        checks without a scale, the smallest margin): the actual state/input.
    detail : str
        One line of evidence.
    applies : bool
        False when the check does not apply to the scenario (no quantizer,
        ...); its verdict is then ``"n/a"`` and `detail` says why.
    worst_relative : float
        The smallest relative margin over the samples, ``margin / scale``
        with the scale stated by the check (NaN for checks without one). The
        sample that attains it is usually not the one of `worst`.
    falsification : dict or None
        What the optimizer found (`verification.falsify`): starts, the best
        absolute and relative margins, the best point and whether it
        violates the claim; None for checks that are not attacked.
    """

    id: str
    claim: str
    reading: str
    method: str
    holds: bool
    samples: int
    violations: int
    worst: float
    counterexample: dict | None
    detail: str
    applies: bool = True
    worst_relative: float = float("nan")
    falsification: dict | None = None

    @property
    def verdict(self):
        """``"holds"``, ``"fails"`` or ``"n/a"`` (the check does not apply)."""
        if not self.applies:
            return "n/a"
        return "holds" if self.holds else "fails"

    def to_json(self):
        """Plain-data dict (arrays as lists)."""
        d = dataclasses.asdict(self)
        d["verdict"] = self.verdict
        d["worst"] = _plain(self.worst)
        d["worst_relative"] = _plain(self.worst_relative)
        d["falsification"] = None if self.falsification is None else {
            k: _plain(v) for k, v in self.falsification.items()}
        d["counterexample"] = None if self.counterexample is None else {
            k: _plain(v) for k, v in self.counterexample.items()}
        d["holds"] = bool(self.holds)
        return d


def Counterexample(**fields):
    """A counterexample as a dict of named arrays/numbers (shorthand)."""
    return {k: (np.asarray(v, dtype=float) if not isinstance(v, str) else v) for k, v in fields.items()}


def _plain(v):
    if isinstance(v, np.ndarray):
        return [_plain(x) for x in v.tolist()] if v.ndim else _plain(v.item())
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, (np.floating, float)):
        v = float(v)
        return v if np.isfinite(v) else str(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    return v
