"""Command-line interface ``auvsym`` (SPEC section 12).

It parses the arguments, calls the application layer (`auvsym.app`), prints
and maps errors to exit codes (`EXIT_CODES`): 0 done; 1 done but not
admissible; 2 bad input or usage (one message on stderr, no
traceback); 3 runtime failure; 128 + the signal on SIGINT / SIGTERM.
"""

import argparse
import os
import signal
import sys
import threading
import warnings

import numpy as np

from . import app, channel_load
from .errors import AuvsymError, AuvsymRuntimeError
from .files import json_text
from .validation import printable
from .integrators import INTEGRATORS
from .run_plan import DEFAULTS, ControllerSource
from .links import describe_links
from .plant_integration import describe_integration
from .summary import describe_actuators

__all__ = ["main", "EXIT_OK", "EXIT_FINDING", "EXIT_USAGE", "EXIT_RUNTIME"]

EXIT_OK, EXIT_FINDING, EXIT_USAGE, EXIT_RUNTIME = 0, 1, 2, 3
#: Exit status after SIGINT or SIGTERM: 128 + the signal's number, as shells do.
EXIT_SIGNAL = 128
#: Largest --samples accepted (the memory estimate may refuse fewer).
MAX_SAMPLES = 10 ** 8

EXIT_CODES = """exit codes:
  0    done (verify, report: admissible: eq. (28) with lambda_2, delta uniqueness, sampled-data
       stability at dt, P1, and eq. (54) under sampling and falsification; under
       [actuation] model = "vehicle" also full-actuation, certified-region, certified-start;
       tune: the best trial is admissible and holds on fresh Monte-Carlo draws)
  1    done, but not admissible (the paper's other findings are shown, not counted);
       tune: the best trial's proof fails, no trial is feasible, or --no-proof
  2    bad input or usage: one line on stderr naming the file, key and value
       (also: an output directory in use by another run, a run too large to fit in memory)
  3    runtime failure (no C compiler, integrator failure, divergence, disk full):
       partial results are kept, nothing poses as complete
  130  interrupted (SIGINT); 143 terminated (SIGTERM): temporaries removed, no result written
scenario and vehicle files are untrusted input: nothing in them is executed (see the README,
"Security and robustness")."""


class UsageError(AuvsymError):
    """Bad command-line usage."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise UsageError(f"{self.prog}: {message}")


def _scenario_arg(p):
    p.add_argument("scenario", nargs="?", default="paper",
                   help="built-in scenario name or path to a TOML file (default: paper)")


def build_parser():
    """The argument parser of ``auvsym``."""
    parser = _Parser(prog="auvsym", description=(
        "Adaptive formation tracking of AUVs under quantized measurements and inputs: "
        "model, verification of the paper's claims, C code generation, simulation, reports."),
        epilog=EXIT_CODES, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _add = sub.add_parser
    sub.add_parser = lambda *a, **kw: _add(*a, epilog=EXIT_CODES,
                                           formatter_class=argparse.RawDescriptionHelpFormatter, **kw)

    sub.add_parser("scenarios", help="list the built-in scenarios")

    p = sub.add_parser("show", help="print the resolved scenario (every default filled in)")
    _scenario_arg(p)
    p.add_argument("--json", action="store_true", help="print JSON instead of TOML")
    _add_verify(sub)
    _add_codegen(sub)
    _add_simulate(sub)

    p = sub.add_parser("report", help="the paper's claims next to verification and simulation (HTML)")
    _scenario_arg(p)
    p.add_argument("--out", help="output directory (default auvsym-out/<scenario>/)")
    _samples_arg(p)
    p.add_argument("--seed", type=_nonneg_int, default=DEFAULTS.seed, help="sampler seed")
    _falsify_arg(p)
    p.add_argument("--sweep-duration", type=_positive_float, default=DEFAULTS.sweep_duration,
                   help=f"horizon of each sweep simulation in s (default {DEFAULTS.sweep_duration:g})")

    _add_sweep(sub)
    _add_tune(sub)
    return parser


def _add_verify(sub):
    """The ``verify`` command's arguments."""
    p = sub.add_parser("verify", help="check the paper's claims on the scenario (the claims ledger)")
    _scenario_arg(p)
    _samples_arg(p)
    p.add_argument("--seed", type=_nonneg_int, default=DEFAULTS.seed,
                   help=f"sampler seed (default {DEFAULTS.seed}; one stream per check, the optimizer starts from "
                        f"the samples)")
    _falsify_arg(p)
    _controller_file_arg(p, "judge this controller instead of the paper's law")
    p.add_argument("--precision", choices=("double", "single"), default="double",
                   help="single: also compile the single-precision C controller, measure its error against "
                        "double on the samples and judge it (float32-robust); default double (float32-robust n/a)")
    p.add_argument("--json", action="store_true", help="print the ledger as one JSON object")


def _add_codegen(sub):
    """The ``codegen`` command's arguments."""
    p = sub.add_parser("codegen", help="write the controller of one agent as embedded C")
    _scenario_arg(p)
    p.add_argument("--agent", type=_positive_int, default=1, help="agent number, 1-based (default 1)")
    p.add_argument("--out", help="output directory (default auvsym-out/<scenario>/codegen/)")
    p.add_argument("--compile", action="store_true",
                   help="also build <prefix>.so with the system C compiler and load it with casadi.external")
    p.add_argument("--prefix", default="auvsym_controller", help="C symbol and file prefix")
    p.add_argument("--precision", choices=("double", "single"), default="double",
                   help="the C's reals: double (bit for bit the CasADi VM) or single (float arithmetic "
                        "throughout, for an FPU without double; default double)")
    p.add_argument("--target", choices=("cortex-m4f",),
                   help="also build the bare-metal bench for this target with arm-none-eabi-gcc, measure its "
                        "size, stack and heap, and run it on QEMU's Cortex-M4 board if qemu-system-arm is installed")
    p.add_argument("--fmu", action="store_true",
                   help="also write <prefix>.fmu (the controller as an FMI 2.0 Co-Simulation FMU) and, with a "
                        "fixed-step integrator, <prefix>_plant.fmu (the vehicle, with its actuators if it flies them)")
    _controller_file_arg(p, "export this controller instead of the paper's law")
    p.add_argument("--json", action="store_true", help="print the manifest as JSON")


def _add_simulate(sub):
    """The ``simulate`` command's arguments."""
    p = sub.add_parser("simulate", help="simulate the fleet in closed loop (generated C in the loop)")
    _scenario_arg(p)
    p.add_argument("--duration", type=_positive_float, help="horizon in s (default: the scenario's)")
    p.add_argument("--dt", type=_positive_float, help="control period in s (default: the scenario's)")
    p.add_argument("--integrator", choices=INTEGRATORS,
                   help="CasADi integrator plugin (default: the scenario's)")
    p.add_argument("--controller", default=DEFAULTS.controller.value,
                   metavar=f"{ControllerSource.C}|{ControllerSource.CASADI}|FILE",
                   help="c: the paper's law as generated C, compiled and loaded with casadi.external (default); "
                        "casadi: the paper's law as the CasADi Function; FILE: a user's controller (a CasADi "
                        "Function saved with Function.save, SPEC section 6's interface), run as its generated C")
    p.add_argument("--out", help="output directory (default auvsym-out/<scenario>/simulation/)")
    p.add_argument("--save-every", type=_positive_int, help=f"keep every k-th step (default: ~{1 / DEFAULTS.save_period:g} Hz)")
    p.add_argument("--no-jit", action="store_true", help="do not compile the step (slower, same result)")
    p.add_argument("--precision", choices=("double", "single"), default="double",
                   help="the C controllers' reals: double (default) or single (the float C in the loop)")
    p.add_argument("--json", action="store_true", help="print summary.json")


def _add_tune(sub):
    """The ``tune`` command's arguments."""
    from .tune_definition import OBJECTIVES
    p = sub.add_parser("tune", help="search gains (any numbers of the scenario) a vehicle can fly, and prove the best")
    _scenario_arg(p)
    p.add_argument("--tune", action="append", metavar="KEY=RANGE", required=True,
                   help="a dotted scenario key and its range: a:b, log:a:b, or a list v1,v2,... (numbers or words); "
                        "repeated for several keys")
    p.add_argument("--objective", default="position", metavar="NAME[,NAME...]",
                   help=f"what to minimise, the mean over the draws: {', '.join(OBJECTIVES)} (default position); "
                        "several give a Pareto front")
    p.add_argument("--trials", type=_positive_int, default=50, help="trials of the study (default 50)")
    p.add_argument("--monte-carlo", type=_positive_int, default=3, metavar="M",
                   help="draws of the initial states each trial is simulated on, the same for every trial (default 3)")
    p.add_argument("--seed", type=_nonneg_int, default=DEFAULTS.seed,
                   help=f"seed of the draws and of the sampler (default {DEFAULTS.seed})")
    p.add_argument("--duration", type=_positive_float, help="simulated seconds of each draw (default: the scenario's)")
    p.add_argument("--max-saturated", type=float, default=0.0, metavar="F",
                   help="the largest fraction of steps an actuator may be commanded at a limit (default 0)")
    p.add_argument("--max-force", type=float, metavar="N",
                   help="the largest peak commanded |tau| component a draw may reach (N or N m; default: no limit)")
    p.add_argument("--fresh", type=_nonneg_int, default=20, metavar="F",
                   help="fresh draws the best trial is re-simulated on (default 20)")
    p.add_argument("--no-proof", action="store_true",
                   help="skip the best trial's re-verification and fresh draws (the exit code is then 1)")
    p.add_argument("--scheduler", default="local",
                   help="'local' (an embedded Dask LocalCluster, default) or a scheduler address tcp://host:port")
    p.add_argument("--workers", type=_positive_int, help="worker processes of the local cluster (default: one per core)")
    p.add_argument("--out", help="output directory (default auvsym-out/<scenario>/tune/)")
    p.add_argument("--json", action="store_true", help="print tune.json")


def _add_sweep(sub):
    """The ``sweep`` command's arguments."""
    p = sub.add_parser("sweep", help="a parameter sweep / Monte Carlo of simulations, on Dask")
    _scenario_arg(p)
    p.add_argument("--set", action="append", metavar="KEY=VALUES",
                   help="a dotted scenario key and its values: v1,v2,... or a:b:n (n points, ends included) "
                        "or log:a:b:n; several --set form the Cartesian product")
    p.add_argument("--monte-carlo", type=_nonneg_int, default=0, metavar="N",
                   help="N runs per grid point from perturbed initial states (default 0: one nominal run)")
    p.add_argument("--seed", type=_nonneg_int, default=DEFAULTS.seed,
                   help=f"seed of the Monte-Carlo draws (default {DEFAULTS.seed})")
    p.add_argument("--duration", type=_positive_float, help="simulated seconds of each run (default: the scenario's)")
    p.add_argument("--scheduler", default="local",
                   help="'local' (an embedded Dask LocalCluster, default) or a scheduler address tcp://host:port")
    p.add_argument("--workers", type=_positive_int, help="worker processes of the local cluster (default: one per core)")
    p.add_argument("--out", help="output directory (default auvsym-out/<scenario>/sweep/)")
    p.add_argument("--json", action="store_true", help="print sweep.json")


def _samples_arg(p):
    p.add_argument("--samples", type=_samples, default=DEFAULTS.samples,
                   help=f"samples per sampled check, 1..{MAX_SAMPLES} (default {DEFAULTS.samples})")


def _falsify_arg(p):
    p.add_argument("--falsify", type=_int_in(0, 10_000, "an integer from 0 to 10000"), default=DEFAULTS.falsify,
                   metavar="N", help=f"IPOPT starts per attacked inequality after sampling (default "
                                     f"{DEFAULTS.falsify}; 0: sampling only)")


def _controller_file_arg(p, what):
    p.add_argument("--controller", metavar="FILE", help=f"{what}: a CasADi Function saved with Function.save, "
                                                        f"with the interface of SPEC section 6 (trusted input: "
                                                        f"CasADi deserialises it)")


def _positive_float(text):
    try:
        value = float(text) if len(text) <= 60 else float("nan")
    except ValueError:
        value = float("nan")
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text[:60]!r}")
    return value


def _int_in(minimum, maximum, what):
    """argparse type: an integer in minimum..maximum."""
    def parse(text):
        try:
            value = int(text) if len(text) <= 30 else None
        except ValueError:
            value = None
        if value is None or not minimum <= value <= maximum:
            raise argparse.ArgumentTypeError(f"must be {what}, got {text[:60]!r}")
        return value
    return parse


_positive_int = _int_in(1, 2 ** 62, "a positive integer")
_nonneg_int = _int_in(0, 2 ** 63 - 1, "a non-negative integer")
_samples = _int_in(1, MAX_SAMPLES, f"an integer from 1 to {MAX_SAMPLES}")


def _progress(label):
    print(f"auvsym: {label} ...", file=sys.stderr, flush=True)


def cmd_scenarios(args):
    from .scenario import builtin_scenarios
    rows = builtin_scenarios()
    width = max(len(n) for n, _ in rows)
    for name, description in rows:
        print(f"{name:<{width}}  {description}")
    return EXIT_OK


def cmd_show(args):
    from .scenario import scenario_to_toml
    scenario = app.load(args.scenario)
    if args.json:
        print(json_text(scenario.to_dict()), end="")
    else:
        print(scenario_to_toml(scenario), end="")
    return EXIT_OK


def cmd_verify(args):
    ledger = app.verify(args.scenario, samples=args.samples, seed=args.seed, progress=_progress,
                        controller=args.controller, falsify=args.falsify, precision=args.precision)
    if args.json:
        print(json_text(ledger.to_json(), indent=1), end="")
    else:
        print(ledger.table())
    return ledger.exit_code


def cmd_codegen(args):
    scenario = app.load(args.scenario)
    res = app.codegen(scenario, agent=args.agent - 1, out=args.out, prefix=args.prefix, compile=args.compile,
                      controller=args.controller, precision=args.precision, target=args.target, fmu=args.fmu)
    gen = res.generated
    if args.json:
        print(json_text(gen.manifest, sort_keys=True), end="")
        return EXIT_OK
    m = gen.manifest
    which = "the paper's controller" if args.controller is None else f"the controller of {args.controller}"
    print(f"{which} for agent {args.agent} ({m['vehicle']['name']}) of scenario {scenario.name}: "
          f"{m['instructions']} operations, CasADi {m['casadi_version']}")
    for path in gen.files.values():
        print(f"  {path}")
    if res.library is not None:
        print(f"  {res.library}  (loaded with casadi.external and checked against the CasADi Function)")
    print(f"build and test without Python: make -C {gen.out_dir} && "
          f"{gen.out_dir}/{gen.prefix}_testbench inputs.csv")
    if res.target is not None:
        _print_target(res.target)
    for what, path in res.fmus.items():
        print(f"  {path}  (the {what} as an FMI 2.0 Co-Simulation FMU)")
    if res.fmus and "plant" not in res.fmus:
        print("  no plant FMU: it needs a fixed-step integrator (rk, collocation) and no [disturbance] (it applies none)")
    return EXIT_OK


def _print_target(t):
    """The Cortex-M4F build's measurements (`auvsym.codegen.target`)."""
    size, own = t["size"]["controller_image"], t["size"]["controller_objects"]
    print(f"cortex-m4f ({t['compiler']}): controller text {own['text']} B (with libm and start-up: "
          f"{size['text']} B text, {size['data']} B data, {size['bss']} B bss)")
    for entry, s in t["stack"].items():
        if isinstance(s, dict) and "bytes" in s:
            print(f"  worst-case stack of {entry}: {s['bytes']} B (via {' -> '.join(s['path'])})"
                  + (f"; unbounded through {', '.join(s['unbounded'])}" if s["unbounded"] else ""))
    heap = t["heap"]["forbidden_found"]
    print("  no heap and no stdio linked" if not heap else f"  LINKED: {', '.join(heap)}")
    q = t["qemu"]
    if q is None or "skipped" in q:
        print(f"  not run on QEMU: {q['skipped'] if q else 'no run'}")
        return
    e = q["eval"]
    print(f"  on {q['board']}: {e['instructions_mean']:.0f} instructions a call on average "
          f"({e['instructions_min']:.0f} to {e['instructions_max']:.0f}, {e['calls']} calls), "
          f"stack used {q['stack_used_bytes']} B; the generated function alone "
          f"{q['function']['instructions_mean']:.0f} ({q['function']['instructions_max']:.0f} at most)")
    if "allocate" in q:
        a = q["allocate"]
        print(f"  allocation: {a['instructions_mean']:.0f} instructions on average (up to {a['instructions_max']:.0f}), "
              f"stack used {a['stack_used_bytes']} B")
    if "ulp_vs_x86" in q:
        u = q["ulp_vs_x86"]
        print(f"  against the x86 build: {u['rows_bit_equal']} of {u['rows']} rows bit-equal; ulps at the channel "
              f"scale: " + ", ".join(f"{k} {v:g}" for k, v in u["at_channel_scale"].items()))


class _Progress:
    """Progress of a long run on stderr: one updating line on a terminal,
    a line per 10 % otherwise."""

    def __init__(self, label):
        self.label, self.tty, self.next = label, sys.stderr.isatty(), 0.1

    def __call__(self, fraction, t, wall):
        text = f"auvsym: {self.label}: {100 * fraction:5.1f} % (t = {t:.2f} s, {wall:.1f} s wall)"
        if self.tty:
            print("\r" + text, end="\n" if fraction >= 1 else "", file=sys.stderr, flush=True)
        elif fraction >= self.next or fraction >= 1:
            print(text, file=sys.stderr, flush=True)
            while self.next <= fraction:
                self.next += 0.1


def cmd_simulate(args):
    scenario = app.load(args.scenario)
    plan = app.plan(scenario, args.out or app.default_out(scenario, "simulation"), controller=args.controller,
                    duration=args.duration, dt=args.dt, integrator=args.integrator, save_every=args.save_every,
                    jit=False if args.no_jit else None, precision=args.precision)
    result = app.simulate(plan, progress=_Progress("simulating"), notify=_progress)
    s = result.summary
    if args.json:
        print(json_text(s.to_dict()), end="")
        return EXIT_OK
    print(f"{scenario.name}: {s.steps} steps of {s.dt:g} s ({s.duration:g} s), integrator "
          f"{s.integrator}, controller {s.controller}{' in single precision' if s.precision == 'single' else ''} "
          f"(jit {s.jit}), {s.wall_time_s:.1f} s wall")
    for key, m in (("final", s.final), ("steady_state", s.steady_state)):
        print(f"  {key:<13} |e1| <= {m.position_error_max:.4g} m, |e2| <= {m.attitude_error_max:.4g} rad,"
              f" |e_v| <= {m.velocity_error_max:.4g}, formation {m.formation_error_max:.4g} m,"
              f" centroid {m.centroid_error:.4g} m")
    print(f"  peak |tau| per channel (max over agents): {np.max(s.tau_peak, axis=0).round(2).tolist()}")
    print(f"  hysteresis switches per channel (sum over agents): {np.sum(s.switches, axis=0).tolist()}")
    if s.communication is not None:
        for line in channel_load.describe(s.communication, s.actuation):
            print(f"  {line}")
        print(f"  V3 jumps: {s.v3_jumps['sentence']}")
    for line in (describe_integration(s.integration) + describe_actuators(s.actuators)
                 + (describe_links(s.links) if s.links is not None else [])):
        print(f"  {line}")
    if s.integration is not None and s.integration.get("within") is False:
        print(f"auvsym: warning: {describe_integration(s.integration)[0]}", file=sys.stderr)
    print(f"  written to {plan.out}/ (trajectory.npz, trajectory.csv, summary.json)")
    return EXIT_OK


def cmd_sweep(args):
    res = app.sweep(args.scenario, sets=args.set or (), monte_carlo=args.monte_carlo, seed=args.seed,
                    duration=args.duration, scheduler=args.scheduler, workers=args.workers, out=args.out,
                    progress=_sweep_progress, notify=_progress)
    if args.json:
        print(json_text(res.summary), end="")
        return EXIT_OK
    t = res.summary["totals"]
    print(f"sweep of {t['points']} points in {res.out}/ ({res.computed} run now, {t['points'] - res.computed} "
          f"done before): {t['ok']} ok, {t['diverged']} diverged, {t['inadmissible']} inadmissible, "
          f"{t['failed']} failed; {res.summary['wall_time_s']:.1f} s wall")
    print(f"  rows: {res.out / 'points.csv'}, {res.out / 'points.jsonl'}; summary: {res.out / 'sweep.json'}")
    for path in res.figures.values():
        print(f"  figure: {path}")
    return EXIT_OK


def cmd_tune(args):
    res = app.tune(args.scenario, args.tune, objectives=args.objective, trials=args.trials,
                   monte_carlo=args.monte_carlo, seed=args.seed, duration=args.duration,
                   max_saturated=args.max_saturated, fresh=args.fresh, max_force=args.max_force,
                   scheduler=args.scheduler,
                   workers=args.workers, out=args.out, prove=not args.no_proof, progress=_tune_progress,
                   notify=_progress)
    if args.json:
        print(json_text(res.summary), end="")
        return res.exit_code
    t = res.summary["totals"]
    pruned = ", ".join(f"{n} {k}" for k, n in t["pruned_by"].items() if n)
    print(f"tune of {t['trials']} trials in {res.out}/ ({res.computed} run now): {t['feasible']} feasible, "
          f"{t['complete'] - t['feasible']} over a limit, {t['pruned']} pruned"
          f"{f' ({pruned})' if pruned else ''}, {t['failed']} failed; {res.summary['wall_time_s']:.1f} s wall")
    if t["certified"]:
        print(f"  {t['certified']} candidate bests certified (their start inside the certified region): "
              f"{t['certified_holds']} inside")
    if res.best is None:
        print("  no feasible trial: nothing to prove, no tuned.toml")
        return res.exit_code
    values = ", ".join(f"{k} = {v if isinstance(v, str) else format(v, '.6g')}" for k, v in res.best["params"].items())
    objs = ", ".join(f"{k} {v:.4g}" for k, v in res.best["objectives"].items())
    print(f"  best: trial {res.best['number']}: {values}; {objs}")
    if len(res.pareto) > 1:
        print(f"  Pareto front: {len(res.pareto)} trials ({res.out / 'pareto.csv'})")
    proof = res.proof
    if proof is None:
        print("  not proved (--no-proof)")
    else:
        print(f"  proof: {'holds' if proof['holds'] else 'FAILS'}: verify exit {proof['verify']['exit_code']}; "
              f"{len(proof['fresh']['draws'])} fresh draws: {proof['fresh']['diverged']} diverged, "
              f"{proof['fresh']['over_limits']} over a limit")
        for why in proof["why"]:  # a reason may quote an error's text: escaped for the terminal
            print(f"    {printable(why)}")
        box = proof["certified_box"]
        if box is not None:
            print(f"    fresh draws starting inside the certified region Omega(c* = {box['c_star']:.4g}): "
                  f"{box['inside']} of {box['draws']} (largest gauge {box['gauge_max']:.4g})")
    print(f"  tuned scenario: {res.out / 'tuned.toml'}; trials: {res.out / 'trials.csv'}; summary: "
          f"{res.out / 'tune.json'}")
    for path in res.figures.values():
        print(f"  figure: {path}")
    return res.exit_code


def _tune_progress(done, total, eta):
    """Trials done / total and ETA on stderr."""
    print(f"auvsym: tune: {done}/{total} trials, ETA {eta:.0f} s", file=sys.stderr, flush=True)


def _sweep_progress(done, total, failures, eta):
    """Points done / total, failures and ETA on stderr."""
    print(f"auvsym: sweep: {done}/{total} points, {failures} failed, ETA {eta:.0f} s", file=sys.stderr, flush=True)


def cmd_report(args):
    res = app.report(args.scenario, out=args.out, samples=args.samples, seed=args.seed,
                     sweep_duration=args.sweep_duration, progress=_Progress("simulating"), notify=_progress,
                     falsify=args.falsify)
    led = res.ledger
    blocking = [c.id for c in led.blocking]
    findings = [c.id for c in led.failed if c.id not in blocking]
    print(f"report written to {res.index} ({res.wall_time_s:.0f} s); "
          f"{'not admissible: ' + ', '.join(blocking) if blocking else 'admissible'}; "
          f"failing findings: {', '.join(findings) or 'none'}")
    return res.exit_code


COMMANDS = {"scenarios": cmd_scenarios, "show": cmd_show, "verify": cmd_verify, "codegen": cmd_codegen,
            "simulate": cmd_simulate, "report": cmd_report, "sweep": cmd_sweep, "tune": cmd_tune}


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so that cleanups run."""


def _on_sigterm(signum, frame):
    raise _Terminated()


def _warning_line(message, category, filename, lineno, line=None):
    """A warning as one line on stderr, without the source line Python shows
    (a NumPy RuntimeWarning would print auvsym's code to the user)."""
    return f"auvsym: warning: {category.__name__}: {printable(' '.join(str(message).split()))}\n"


def main(argv=None):
    """Entry point; returns the exit code."""
    in_main = threading.current_thread() is threading.main_thread()  # signals go to the main thread only
    previous = signal.signal(signal.SIGTERM, _on_sigterm) if in_main else None
    command = None
    formatter, warnings.formatwarning = warnings.formatwarning, _warning_line
    try:
        args = build_parser().parse_args(argv)
        command = args.command
        return COMMANDS[command](args)
    except AuvsymError as exc:
        print(f"auvsym: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except AuvsymRuntimeError as exc:
        print(f"auvsym: failed: {printable(exc, newlines=True)}", file=sys.stderr)
        return EXIT_RUNTIME
    except KeyboardInterrupt as exc:
        sig = signal.SIGTERM if isinstance(exc, _Terminated) else signal.SIGINT
        kept = ("the finished points are kept in points.jsonl: rerun the same command to resume"
                if command == "sweep" else
                "the finished trials are kept in study.journal: rerun the same command to resume"
                if command == "tune" else "no result was written")
        print(f"\nauvsym: {'terminated' if sig == signal.SIGTERM else 'interrupted'}; "
              f"temporaries removed, {kept}", file=sys.stderr)
        return EXIT_SIGNAL + sig
    except MemoryError:
        print("auvsym: failed: out of memory", file=sys.stderr)
        return EXIT_RUNTIME
    except Exception as exc:  # a bug: say so in one line; AUVSYM_DEBUG=1 shows the traceback
        if os.environ.get("AUVSYM_DEBUG"):
            raise
        print(f"auvsym: internal error: {type(exc).__name__}: {_one_line(exc)} "
              f"(a bug in auvsym; rerun with AUVSYM_DEBUG=1 for the traceback)", file=sys.stderr)
        return EXIT_RUNTIME
    finally:
        warnings.formatwarning = formatter
        if in_main:
            signal.signal(signal.SIGTERM, previous)


def _one_line(exc):
    """The message on one line, safe for a terminal (`auvsym.validation.printable`)."""
    return printable(" ".join(str(exc).split()))


if __name__ == "__main__":
    sys.exit(main())
