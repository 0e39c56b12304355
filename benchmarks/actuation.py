"""The cost of flying the actuators (SPEC section 13), side by side in one run.

    python -m benchmarks.actuation [--rounds N] [--out FILE]

* ``step_us``: seconds per fleet step (compiled chunk, CasADi controllers
  inlined) of ``bluerov2-formation`` under ``[actuation] model = "vehicle"``
  (allocation for 8 thrusters, lag, force) and the same scenario under
  ``"ideal"``, rounds interleaved; their ratio is the figure the issue
  bounds (<= 2);
* ``c_law_ns``, ``c_allocation_ns``, ``c_law_and_allocation_ns``: the
  exported controller of ``bluerov2-formation`` (`auvsym.codegen`) in a C
  loop (``bench_allocation.c``, the generated code's flags), for forces
  (uniform per channel up to 5, 60 and 400 N or N m) inside the thrusters'
  limits, saturating some of them (3.6 of 8 on average) and most of them
  (6.9 of 8);
* ``certified_region_s``: wall time of ``certified-region`` at verify's
  default budget (10^4 samples, 8 starts) on ``bluerov2-formation``.

Prints a JSON object (medians, min, max) and writes it to ``--out`` if given.
"""

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks import spread
from auvsym.codegen import generate
from auvsym.fleet_step import FleetStep
from auvsym.toolchain import GENERATED_C_FLAGS, C_FLAGS, run_compiler
from auvsym.run_plan import DEFAULTS
from auvsym.scenario import ActuationSettings, load_scenario
from auvsym.verification.actuation_claims import check_certified_region
from auvsym.verification.ledger import verify

BLOCK = 100
BLOCKS = 20


def _runner(scenario):
    sim = FleetStep(scenario, jit=True)
    run = sim.block_runner(BLOCKS, BLOCK)
    z, w = sim.initial_state(), np.zeros((sim.nw, BLOCKS * BLOCK))
    run(z, w)

    def once():
        t0 = time.perf_counter()
        run(z, w)
        return (time.perf_counter() - t0) / (BLOCKS * BLOCK)
    return once


def c_figures(scenario, repeats):
    """The exported controller and allocation timed in C (`bench_allocation.c`)."""
    work = Path(tempfile.mkdtemp(prefix="auvsym-bench-alloc-"))
    gen = generate(scenario, 0, work / "code")
    exe, inc = work / "bench_allocation", f"-I{gen.out_dir}"
    run_compiler([*GENERATED_C_FLAGS, "-c", str(gen.files["c"]), "-o", str(work / "gen.o")])
    run_compiler([*C_FLAGS, inc, "-c", str(gen.files["api_c"]), "-o", str(work / "api.o")])
    run_compiler([*C_FLAGS, inc, str(Path(__file__).parent / "bench_allocation.c"), str(work / "api.o"),
                  str(work / "gen.o"), "-o", str(exe), "-lm"])
    out = {}
    for label, scale in (("inside", 5.0), ("some_saturating", 60.0), ("saturating", 400.0)):
        lines = subprocess.run([str(exe), "200000", str(repeats), str(scale)], capture_output=True, text=True,
                               check=True).stdout.split("\n")
        rows = [[float(v) for v in ln.split()] for ln in lines if ln.strip()]
        for k, name in enumerate(("c_law_ns", "c_allocation_ns", "c_law_and_allocation_ns")):
            out[f"{name}_{label}"] = spread([r[k] for r in rows])
        out[f"saturated_fraction_{label}"] = rows[0][3]
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=7)
    p.add_argument("--out")
    args = p.parse_args(argv)
    vehicle = load_scenario("bluerov2-formation")
    ideal = vehicle.with_changes(actuation=ActuationSettings())
    print("compiling the two steps ...", file=sys.stderr)
    runs = {"vehicle": _runner(vehicle), "ideal": _runner(ideal)}
    times = {k: [] for k in runs}
    for r in range(args.rounds):
        for k, once in runs.items():
            times[k].append(once() * 1e6)
        print(f"round {r + 1}/{args.rounds}", file=sys.stderr)
    out = {f"step_{k}_us": spread(v) for k, v in times.items()}
    out["step_ratio_vehicle_over_ideal"] = statistics.median(times["vehicle"]) / statistics.median(times["ideal"])
    print("the exported controller and allocation in C ...", file=sys.stderr)
    out.update(c_figures(vehicle, args.rounds))
    print("certified-region at the default budget ...", file=sys.stderr)
    ledger = verify(vehicle, samples=200, falsify=1)  # the verdicts certified-region reads (eq54, node-V)
    by_id = {c.id: c for c in ledger.checks}
    t0 = time.perf_counter()
    region, _ = check_certified_region(vehicle, ledger.theorem, by_id, np.random.default_rng(0), DEFAULTS.samples,
                                       DEFAULTS.falsify)
    out["certified_region_s"] = time.perf_counter() - t0
    out["certified_region_c_star"] = float(region.counterexample["c_star"])
    text = json.dumps(out, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
