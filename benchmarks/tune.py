"""`auvsym tune` on the built-in fully actuated formation against the naive baseline, side by side in one run.

    python -m benchmarks.tune [--trials N] [--monte-carlo M] [--fresh F] [--duration T] [--out FILE]

On ``bluerov2-formation`` (3 BlueROV2 Heavy on their 8 thrusters each):

* **the tune**: `auvsym.app.tune` over ``gains.k_e1``, ``k_e2``, ``k_ev``
  and ``epsilon`` (log ranges), minimising the steady-state position error
  on ``M`` Monte-Carlo draws with no actuator ever commanded at a limit
  (``--max-saturated 0``), ``N`` trials on 2 local workers, then its proof
  (`auvsym verify` at the default budget, ``F`` fresh draws);
* **the naive baseline**: the scenario's gains ``k_e1``, ``k_e2``, ``k_ev``
  all scaled by one factor ``s``, the largest that does not saturate on the
  same ``M`` draws (a bisection in ``log s`` to 1 %), simulated on the same
  ``F`` fresh draws.

Prints a JSON object (the best gains and the baseline's, their fresh-draw
steady-state position errors and the ratio baseline / tuned, the proof, the
wall times) and writes it to ``--out`` if given.
"""

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

from auvsym import app
from auvsym.files import plain
from benchmarks import emit
from auvsym.scenario import load_scenario
from auvsym.sweep_cluster import cluster
from auvsym.tune_trial import merged_draws, model_checks, objective_values

SCENARIO = "bluerov2-formation"
KEYS = ("gains.k_e1=log:0.05:2", "gains.k_e2=log:0.1:5", "gains.k_ev=log:1:60", "gains.epsilon=log:0.001:0.05")
SCALED = ("k_e1", "k_e2", "k_ev")


def _say(text):
    print(text, file=sys.stderr, flush=True)


def _draws(client, sc, seed, draws, duration):
    """The draws on the cluster, merged (`auvsym.tune_trial.merged_draws`, no limit on the force)."""
    return merged_draws(client, sc, seed, draws, duration, 0.0)


def _scaled(sc, s):
    g = sc.gains
    return sc.with_values({f"gains.{k}": float(getattr(g, k) * s) for k in SCALED})


def baseline(client, sc, seed, draws, duration):
    """The largest ``s`` (to 1 %) with no draw of `draws` saturating, and the evaluations it took."""
    def ok(s):
        try:
            r = _draws(client, _scaled(sc, s), seed, draws, duration)
        except ValueError:  # a scale the scenario's validation refuses (eq. (28) is checked later)
            return False
        _say(f"baseline: s = {s:.4g}: {'no saturation' if not r['over'] and not r['diverged'] else 'saturates'}")
        return not r["over"] and not r["diverged"] and not r["failed"]
    lo, hi, evals = None, None, 0
    s = 1.0
    while evals < 20 and (lo is None or hi is None):
        evals += 1
        if ok(s):
            lo, s = s, s * 4
        else:
            hi, s = s, s / 4
    while hi / lo > 1.01 and evals < 40:
        mid = math.sqrt(lo * hi)
        evals += 1
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo, evals


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=200)
    p.add_argument("--monte-carlo", type=int, default=3)
    p.add_argument("--fresh", type=int, default=20)
    p.add_argument("--duration", type=float, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out")
    args = p.parse_args(argv)
    sc = load_scenario(SCENARIO)
    work = Path(tempfile.mkdtemp(prefix="auvsym-bench-tune-"))
    t0 = time.perf_counter()
    res = app.tune(sc, KEYS, objectives="position", trials=args.trials, monte_carlo=args.monte_carlo,
                   seed=args.seed, duration=args.duration, fresh=args.fresh, workers=2, out=work / "tune",
                   notify=_say, progress=lambda d, n, eta: _say(f"tune: {d}/{n}, ETA {eta:.0f} s"))
    tune_wall = time.perf_counter() - t0
    horizon = args.duration or sc.simulation.duration
    fresh = range(args.monte_carlo, args.monte_carlo + args.fresh)
    t0 = time.perf_counter()
    with cluster("local", 2) as client:
        s, evals = baseline(client, sc, args.seed, range(args.monte_carlo), args.duration)
        base = _scaled(sc, s)
        base_fresh = _draws(client, base, args.seed, fresh, args.duration)
    base_wall = time.perf_counter() - t0
    base_obj = objective_values(base_fresh["metrics"], ("position",), horizon, 0)["position"]
    proof = res.proof
    tuned_obj = proof["fresh"]["objectives"]["position"] if proof and proof["fresh"]["objectives"] else None
    out = {"scenario": SCENARIO, "trials": args.trials, "monte_carlo": args.monte_carlo, "fresh": args.fresh,
           "duration_s": horizon, "keys": list(KEYS),
           "tune": {"wall_s": tune_wall, "exit_code": res.exit_code, "totals": res.summary["totals"],
                    "best": res.best and {"number": res.best["number"], "params": res.best["params"],
                                          "search_objective": res.best["objectives"]["position"]},
                    "proof": proof, "trials_per_min": 60 * res.computed / tune_wall},
           "baseline": {"scale": s, "evaluations": evals, "wall_s": base_wall,
                        "gains": {k: getattr(base.gains, k) for k in (*SCALED, "epsilon")},
                        "fresh_saturated_max": base_fresh["saturated_max"], "fresh_over": len(base_fresh["over"]),
                        "fresh_diverged": len(base_fresh["diverged"]),
                        # the model-level checks the tune prunes by (eq. (28), ...): None when they all hold
                        "model_check_failing": (model_checks(base)[0] or [None])[0]},
           "fresh_steady_position_error_m": {"tuned": tuned_obj, "baseline": base_obj},
           "ratio_baseline_over_tuned": (base_obj / tuned_obj) if tuned_obj else None}
    emit(plain(out), args.out)


if __name__ == "__main__":
    main()
