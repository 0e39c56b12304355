"""A real loop rate over a real link (SPEC section 14), side by side in one run.

    python -m benchmarks.links [--rounds N] [--out FILE]

* ``wall_20hz_s``: wall time of ``simulate`` on the built-in
  ``bluerov2-acoustic`` (60 s, 20 Hz control, 10 plant substeps a period,
  4 BlueROV2 on their thrusters, the TDMA acoustic link), compile cached
  (one warm-up run first);
* ``wall_10khz_s``: the same scenario at the paper's dt = 1e-4 s (one plant
  step a period; the link's 50 ms slot is 500 periods);
* ``speedup``: their ratio, rounds interleaved;
* ``loop_20hz_s``, ``loop_10khz_s``, ``loop_speedup``: the simulation loop
  alone (``summary.json``'s ``wall_time_s``: the chunks, their records and
  the trajectory's text, without the code generation, the graph building
  and the run over the ideal link beside it).

Prints a JSON object (medians, min, max) and writes it to ``--out`` if given.
"""

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

from auvsym import app
from benchmarks import emit, spread
from auvsym.scenario import load_scenario


def _timed(scenario, out):
    """``(wall time, loop time)`` of `auvsym.app.simulate` as the CLI runs it (the C controllers, files written)."""
    t0 = time.perf_counter()
    result = app.simulate(scenario, out)
    return time.perf_counter() - t0, result.summary.wall_time_s


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--out")
    args = p.parse_args(argv)
    fast = load_scenario("bluerov2-acoustic")
    slow = fast.with_values({"simulation.dt": 1e-4})
    work = Path(tempfile.mkdtemp(prefix="auvsym-bench-links-"))
    cases = {"20hz": fast, "10khz": slow}
    for name, sc in cases.items():  # warm-up: the compile cache
        print(f"warming up {name} ...", file=sys.stderr)
        _timed(sc, work / f"warm-{name}")
    times = {name: [] for name in cases}
    loops = {name: [] for name in cases}
    for r in range(args.rounds):
        for name, sc in cases.items():
            wall, loop = _timed(sc, work / f"{name}-{r}")
            times[name].append(wall)
            loops[name].append(loop)
        print(f"round {r + 1}/{args.rounds}", file=sys.stderr)
    out = {f"wall_{name}_s": spread(v) for name, v in times.items()}
    out["speedup"] = statistics.median(times["10khz"]) / statistics.median(times["20hz"])
    out.update({f"loop_{name}_s": spread(v) for name, v in loops.items()})
    out["loop_speedup"] = statistics.median(loops["10khz"]) / statistics.median(loops["20hz"])
    emit(out, args.out)


if __name__ == "__main__":
    main()
