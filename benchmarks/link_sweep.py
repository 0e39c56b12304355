"""A sweep over a real link: slot x loss x sending policy, Monte Carlo, on 2 local workers.

    python -m benchmarks.link_sweep [--draws N] [--duration T] [--workers K] [--out FILE]

`auvsym sweep` on the built-in ``bluerov2-acoustic`` unchanged: its TDMA
slot over 0.05, 0.1, 0.25 and 0.5 s, the loss over 0, 0.1, 0.2 and 0.3, the
three sending policies, and ``--draws`` Monte-Carlo draws of the initial
states each (default 5: 4 x 4 x 3 x 5 = 240 runs of the scenario's 60 s).
Prints a JSON object (wall time, points, their statuses, points a minute,
and the mean steady-state formation error per policy) and writes it to
``--out`` if given. The issue's bound: 200 points within 10 minutes on 2
workers.
"""

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

from auvsym import app
from benchmarks import emit

SLOTS = "0.05,0.1,0.25,0.5"
LOSSES = "0,0.1,0.2,0.3"
POLICIES = "periodic,on-change,on-change+heartbeat"


def _progress(done, total, failures, eta):
    print(f"{done}/{total} points, {failures} failed, ETA {eta:.0f} s", file=sys.stderr, flush=True)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--draws", type=int, default=5)
    p.add_argument("--duration", type=float, default=None)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out")
    args = p.parse_args(argv)
    out = Path(tempfile.mkdtemp(prefix="auvsym-bench-link-sweep-"))
    t0 = time.perf_counter()
    res = app.sweep("bluerov2-acoustic", sets=[f"links.slot={SLOTS}", f"links.loss={LOSSES}",
                                                f"links.policy={POLICIES}"],
                    monte_carlo=args.draws, duration=args.duration, workers=args.workers, out=out,
                    progress=_progress)
    wall = time.perf_counter() - t0
    summary = json.loads((out / "sweep.json").read_text())
    rows = [json.loads(line) for line in (out / "points.jsonl").read_text().splitlines()]
    by_policy = {}
    for r in rows:
        if r.get("steady_formation_error_max") is not None:
            by_policy.setdefault(r["links.policy"], []).append(r["steady_formation_error_max"])
    result = {"points": len(rows), "workers": args.workers, "wall_s": wall, "points_per_min": 60 * len(rows) / wall,
              "totals": summary["totals"], "duration_s": args.duration,
              "steady_formation_error_mean_m": {k: sum(v) / len(v) for k, v in by_policy.items()},
              "computed": res.computed}
    emit(result, args.out)


if __name__ == "__main__":
    main()
