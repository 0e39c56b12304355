"""``python -m benchmarks [--quick]``: run the benchmark suite (see README.md here)."""

import argparse

from .run import run

parser = argparse.ArgumentParser(prog="python -m benchmarks", description="auvsym benchmarks")
parser.add_argument("--quick", action="store_true", help="fewer repeats and sizes (under 3 minutes)")
run(quick=parser.parse_args().quick)
