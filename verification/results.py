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
    samples : int
        Number of samples evaluated (0 for exact checks).
    violations : int
        Samples on which the claim fails (beyond the stated tolerance).
    worst : float
        Worst margin (``rhs - lhs`` of the inequality, or the analogous
        quantity; negative means violated), in the claim's units.
    counterexample : dict or None
        The sample with the worst margin: the actual state/input.
    detail : str
        One line of evidence.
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

    def to_json(self):
        """Plain-data dict (arrays as lists)."""
        d = dataclasses.asdict(self)
        d["worst"] = _plain(self.worst)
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
