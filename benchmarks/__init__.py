"""Benchmarks of auvsym against a plain NumPy baseline (``python -m benchmarks``)."""

import statistics


def spread(xs):
    """``{"median", "min", "max", "n"}`` of repeated timings: what the benchmark scripts report."""
    return {"median": statistics.median(xs), "min": min(xs), "max": max(xs), "n": len(xs)}


def emit(result, out=None):
    """Print a benchmark's result as JSON and write it to `out` if given (``--out``)."""
    import json
    from pathlib import Path
    text = json.dumps(result, indent=2)
    print(text)
    if out:
        Path(out).write_text(text + "\n")
