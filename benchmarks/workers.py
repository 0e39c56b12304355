"""What a second worker buys a sweep and a tune on this 2-core machine, side by side in one run.

    python -m benchmarks.workers [--rounds N] [--out FILE]

* ``sweep``: `auvsym sweep` of 8 points of 10 s on ``paper-admissible``
  (``gains.k_ev`` over 8 values), on a local cluster of 1 worker and of 2;
* ``tune``: `auvsym tune` of 100 trials on ``paper-admissible``
  (``gains.k_ev`` and ``quantizer.input.delta``, 1 draw of 2 s each, no
  proof), 1 worker and 2. (A tune is many trials: at 16 trials of the
  BlueROV2 formation, 8 a minute on one worker, the cluster's start and each
  worker's first trial were most of the wall time, and the ratio 1.19.)

Each is timed from the call to its return (the cluster's start included),
the compile cache warm (one run of each first), rounds interleaved; the
figure is points (trials) a minute, and the ratio 2 workers / 1. The issue's
bound: 1.7x.
"""

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

from auvsym import app
from benchmarks import emit, spread

SWEEP = ("paper-admissible", ["gains.k_ev=400,500,600,700,800,900,1000,1100"], 10.0)
TUNE = ("paper-admissible", ["gains.k_ev=log:300:1200", "quantizer.input.delta=0.05:0.4"], 100, 2.0)


def _sweep(workers, out):
    name, sets, duration = SWEEP
    t0 = time.perf_counter()
    res = app.sweep(name, sets=sets, duration=duration, workers=workers, out=out)
    return len(res.rows) / (time.perf_counter() - t0) * 60


def _tune(workers, out):
    name, keys, trials, duration = TUNE
    t0 = time.perf_counter()
    res = app.tune(name, keys, trials=trials, monte_carlo=1, duration=duration, workers=workers, out=out,
                   prove=False)
    return res.computed / (time.perf_counter() - t0) * 60


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--out")
    args = p.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="auvsym-bench-workers-"))
    jobs = {"sweep": _sweep, "tune": _tune}
    print("warming up the compile cache ...", file=sys.stderr)
    for name, job in jobs.items():
        job(2, work / f"warm-{name}")
    rates = {(name, w): [] for name in jobs for w in (1, 2)}
    for r in range(args.rounds):
        for name, job in jobs.items():
            for w in (1, 2):
                rates[name, w].append(job(w, work / f"{name}-{w}-{r}"))
                print(f"round {r + 1}: {name} on {w} worker(s): {rates[name, w][-1]:.1f} a minute",
                      file=sys.stderr, flush=True)
    out = {}
    for name in jobs:
        one, two = (statistics.median(rates[name, w]) for w in (1, 2))
        out[name] = {"per_min_1_worker": spread(rates[name, 1]), "per_min_2_workers": spread(rates[name, 2]),
                     "ratio": two / one}
    emit(out, args.out)


if __name__ == "__main__":
    main()
