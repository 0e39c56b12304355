"""Benchmarks of auvsym against a plain NumPy baseline (``python -m benchmarks``)."""
