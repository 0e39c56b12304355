"""Command-line interface ``auvsym`` (SPEC section 12).

Exit codes: 0 done; 1 done but inadmissible / a corrected claim fails; 2 bad
input or usage (one message on stderr, no traceback); 3 runtime failure.
This is the only module of ``auvsym`` that ties the core to the packages
above it (verification, codegen, reports).
"""

import argparse
import json
import sys
import time
from pathlib import Path

from .errors import AuvsymError, AuvsymRuntimeError

__all__ = ["main", "EXIT_OK", "EXIT_FINDING", "EXIT_USAGE", "EXIT_RUNTIME"]

EXIT_OK, EXIT_FINDING, EXIT_USAGE, EXIT_RUNTIME = 0, 1, 2, 3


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
        "model, verification of the paper's claims, C code generation, simulation, reports."))
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    sub.add_parser("scenarios", help="list the built-in scenarios")

    p = sub.add_parser("show", help="print the resolved scenario (every default filled in)")
    _scenario_arg(p)
    p.add_argument("--json", action="store_true", help="print JSON instead of TOML")
    p = sub.add_parser("verify", help="check the paper's claims on the scenario (the claims ledger)")
    _scenario_arg(p)
    p.add_argument("--samples", type=_positive_int, default=10_000,
                   help="samples per sampled check (default 10000)")
    p.add_argument("--seed", type=_nonneg_int, default=0, help="sampler seed (default 0)")
    p.add_argument("--json", action="store_true", help="print the ledger as one JSON object")

    p = sub.add_parser("codegen", help="write the controller of one agent as embedded C")
    _scenario_arg(p)
    p.add_argument("--agent", type=_positive_int, default=1, help="agent number, 1-based (default 1)")
    p.add_argument("--out", help="output directory (default auvsym-out/<scenario>/codegen/)")
    p.add_argument("--compile", action="store_true",
                   help="also build <prefix>.so with the system C compiler and load it with casadi.external")
    p.add_argument("--prefix", default="auvsym_controller", help="C symbol and file prefix")
    p.add_argument("--json", action="store_true", help="print the manifest as JSON")

    p = sub.add_parser("simulate", help="simulate the fleet in closed loop (generated C in the loop)")
    _scenario_arg(p)
    p.add_argument("--duration", type=_positive_float, help="horizon in s (default: the scenario's)")
    p.add_argument("--dt", type=_positive_float, help="control period in s (default: the scenario's)")
    p.add_argument("--integrator", choices=["rk", "cvodes", "idas", "collocation"],
                   help="CasADi integrator plugin (default: the scenario's)")
    p.add_argument("--controller", choices=["c", "casadi"], default="c",
                   help="c: the generated C, compiled and loaded with casadi.external (default); "
                        "casadi: the CasADi Function")
    p.add_argument("--out", help="output directory (default auvsym-out/<scenario>/simulation/)")
    p.add_argument("--save-every", type=_positive_int, help="keep every k-th step (default: ~100 Hz)")
    p.add_argument("--no-jit", action="store_true", help="do not compile the step (slower, same result)")
    p.add_argument("--json", action="store_true", help="print summary.json")

    p = sub.add_parser("report", help="the paper's claims next to verification and simulation (HTML)")
    _scenario_arg(p)
    p.add_argument("--out", help="output directory (default auvsym-out/<scenario>/)")
    p.add_argument("--samples", type=_positive_int, default=10_000, help="samples per sampled check")
    p.add_argument("--seed", type=_nonneg_int, default=0, help="sampler seed")
    p.add_argument("--sweep-duration", type=_positive_float, default=20.0,
                   help="horizon of each sweep simulation in s (default 20)")
    return parser


def _positive_float(text):
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def _int_at_least(minimum, what):
    """argparse type: an integer >= minimum."""
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < minimum:
            raise argparse.ArgumentTypeError(f"must be a {what} integer, got {text!r}")
        return value
    return parse


_positive_int = _int_at_least(1, "positive")
_nonneg_int = _int_at_least(0, "non-negative")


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
    from .scenario import load_scenario, scenario_to_toml
    scenario = load_scenario(args.scenario)
    if args.json:
        print(json.dumps(scenario.to_dict(), indent=2))
    else:
        print(scenario_to_toml(scenario), end="")
    return EXIT_OK


def cmd_verify(args):
    from verification import verify
    from .scenario import load_scenario
    scenario = load_scenario(args.scenario)
    ledger = verify(scenario, samples=args.samples, seed=args.seed, progress=_progress)
    if args.json:
        print(json.dumps(ledger.to_json(), indent=1, allow_nan=False, default=str))
    else:
        print(ledger.table())
    return ledger.exit_code


def cmd_codegen(args):
    from codegen import compile_shared, generate
    from .scenario import load_scenario
    scenario = load_scenario(args.scenario)
    gen = generate(scenario, agent=args.agent - 1, out_dir=args.out, prefix=args.prefix)
    so = compile_shared(gen) if args.compile else None
    if args.json:
        print(json.dumps(gen.manifest, indent=2, sort_keys=True))
    else:
        m = gen.manifest
        print(f"controller of agent {args.agent} ({m['vehicle']['name']}) of scenario {scenario.name}: "
              f"{m['instructions']} operations, CasADi {m['casadi_version']}")
        for path in gen.files.values():
            print(f"  {path}")
        if so is not None:
            print(f"  {so}  (loaded with casadi.external and checked against the CasADi Function)")
        print(f"build and test without Python: make -C {gen.out_dir} && "
              f"{gen.out_dir}/{gen.prefix}_testbench inputs.csv")
    return EXIT_OK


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


def compiled_controllers(scenario, build_dir):
    """The agents' controllers as generated C, compiled and loaded with
    casadi.external (one library per vehicle type).

    Returns
    -------
    functions : list of ca.Function, one per agent
    libraries : list of str, the shared libraries
    per_agent : list of (prefix, library) per agent (to load them elsewhere)
    """
    import casadi as ca
    from codegen import compile_shared, generate
    by_vehicle, functions, per_agent = {}, [], []
    for i, agent in enumerate(scenario.agents):
        name = agent.model.name
        if name not in by_vehicle:
            gen = generate(scenario, agent=i, out_dir=Path(build_dir) / name)
            so = str(compile_shared(gen))
            by_vehicle[name] = (ca.external(gen.prefix, so), gen.prefix, so)
        functions.append(by_vehicle[name][0])
        per_agent.append(by_vehicle[name][1:])
    return functions, sorted({so for *_, so in by_vehicle.values()}), per_agent


def run_simulation(scenario, out, duration=None, dt=None, integrator=None, controller="c",
                   save_every=None, jit=None, label="simulating", compiled=None):
    """Simulate and write the outputs; shared by simulate and report."""
    from .simulation import DivergenceError, simulate, write_outputs
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").unlink(missing_ok=True)  # a complete result is marked by a new summary
    if controller == "c":
        controllers, libraries, _ = compiled or compiled_controllers(scenario, out / "controller")
    else:
        controllers, libraries = None, None
    try:
        result = simulate(scenario, controllers=controllers, controller_label=controller,
                          duration=duration, dt=dt, integrator=integrator, save_every=save_every,
                          jit=jit, libraries=libraries, progress=_Progress(label))
    except DivergenceError as exc:
        write_outputs(exc.result, out)
        raise
    write_outputs(result, out)
    return result


def cmd_simulate(args):
    from .scenario import load_scenario
    scenario = load_scenario(args.scenario)
    out = Path(args.out) if args.out else Path("auvsym-out") / scenario.name / "simulation"
    result = run_simulation(scenario, out, args.duration, args.dt, args.integrator, args.controller,
                            args.save_every, False if args.no_jit else None)
    s = result.summary
    if args.json:
        print(json.dumps(s, indent=2))
    else:
        print(f"{scenario.name}: {s['steps']} steps of {s['dt']:g} s ({s['duration']:g} s), integrator "
              f"{s['integrator']}, controller {s['controller']} (jit {s['jit']}), {s['wall_time_s']:.1f} s wall")
        for key in ("final", "steady_state"):
            m = s[key]
            print(f"  {key:<13} |e1| <= {m['position_error_max']:.4g} m, |e2| <= {m['attitude_error_max']:.4g} rad,"
                  f" |e_v| <= {m['velocity_error_max']:.4g}, formation {m['formation_error_max']:.4g} m,"
                  f" centroid {m['centroid_error']:.4g} m")
        import numpy as np
        print(f"  peak |tau| per channel (max over agents): {np.array(s['tau_peak']).max(axis=0).round(2).tolist()}")
        print(f"  hysteresis switches per channel (sum over agents): {np.array(s['switches']).sum(axis=0).tolist()}")
        print(f"  written to {out}/ (trajectory.npz, trajectory.csv, summary.json)")
    return EXIT_OK


#: Sweep points of the report (sigma of eq. (7), delta of eq. (9)).
SIGMAS = (0.05, 0.15, 0.3, 0.45, 0.6, 0.8, 0.95)
DELTAS = (0.05, 0.1, 0.2, 0.4, 0.6, 0.8)


def cmd_report(args):
    from reports import MARKER, build_report, check_out_dir, delta_sweep, sigma_sweep
    from verification import theorem1, verify
    from .scenario import load_scenario
    scenario = load_scenario(args.scenario)
    out = Path(args.out) if args.out else Path("auvsym-out") / scenario.name
    if not check_out_dir(out):
        raise UsageError(f"--out {str(out)!r}: exists and is not an auvsym report directory (no {MARKER}); "
                         f"refusing to overwrite it")
    start = time.perf_counter()
    ledger = verify(scenario, samples=args.samples, seed=args.seed, progress=_progress)
    _progress("compiling the controllers")
    compiled = compiled_controllers(scenario, out / "simulation" / "controller")
    sim = run_simulation(scenario, out / "simulation", controller="c", compiled=compiled)
    _progress(f"sweeps ({len(SIGMAS)} sigma, {len(DELTAS)} delta points, 2 processes)")
    per_agent = compiled[2]
    sweeps = {"sigma": sigma_sweep(args.scenario, SIGMAS, args.sweep_duration, per_agent, _progress),
              "delta": delta_sweep(args.scenario, DELTAS, args.sweep_duration, per_agent,
                                   lambda s: theorem1(s).kappa, _progress),
              "duration": args.sweep_duration,
              "note": ("Each point is a simulation of the scenario with only sigma (first table) or delta "
                       "(second) changed, the generated C in the loop; steady state is the last 10 % of the horizon.")}
    index = build_report(scenario, ledger.to_json(), ledger.theorem, sim, sweeps, out, progress=_progress)
    print(f"report written to {index} ({time.perf_counter() - start:.0f} s); "
          f"verdicts: {len(ledger.failed)} corrected claim(s) fail ({', '.join(c.id for c in ledger.failed) or 'none'}), "
          f"admissible: {ledger.admissible}")
    return EXIT_OK


COMMANDS = {"scenarios": cmd_scenarios, "show": cmd_show, "verify": cmd_verify, "codegen": cmd_codegen,
            "simulate": cmd_simulate, "report": cmd_report}


def main(argv=None):
    """Entry point; returns the exit code."""
    try:
        args = build_parser().parse_args(argv)
        return COMMANDS[args.command](args)
    except AuvsymError as exc:
        print(f"auvsym: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except AuvsymRuntimeError as exc:
        print(f"auvsym: failed: {exc}", file=sys.stderr)
        return EXIT_RUNTIME
    except KeyboardInterrupt:
        print("\nauvsym: interrupted; no result was written", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
