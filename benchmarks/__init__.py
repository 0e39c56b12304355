"""Benchmarks of auvsym against a plain NumPy baseline (``python -m benchmarks``)."""

import statistics


def spread(xs):
    """``{"median", "min", "max", "n"}`` of repeated timings: what the benchmark scripts report."""
    return {"median": statistics.median(xs), "min": min(xs), "max": max(xs), "n": len(xs)}
