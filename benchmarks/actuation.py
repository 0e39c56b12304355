"""The cost of flying the actuators (SPEC section 13), side by side in one run.

    python -m benchmarks.actuation [--rounds N] [--out FILE]

* ``step_us``: seconds per fleet step (compiled chunk, CasADi controllers
  inlined) of ``bluerov2-formation`` under ``[actuation] model = "vehicle"``
  (allocation for 8 thrusters, lag, force) and the same scenario under
  ``"ideal"``, rounds interleaved; their ratio is the figure the issue
  bounds (<= 2);
* ``certified_region_s``: wall time of ``certified-region`` at verify's
  default budget (10^4 samples, 8 starts) on ``bluerov2-formation``.

Prints a JSON object (medians, min, max) and writes it to ``--out`` if given.
"""

import argparse
import json
import statistics
import sys
import time

import numpy as np

from auvsym.fleet_step import FleetStep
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


def _stats(xs):
    return {"median": statistics.median(xs), "min": min(xs), "max": max(xs), "n": len(xs)}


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
    out = {f"step_{k}_us": _stats(v) for k, v in times.items()}
    out["step_ratio_vehicle_over_ideal"] = statistics.median(times["vehicle"]) / statistics.median(times["ideal"])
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
