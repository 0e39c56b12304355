"""The application layer: what each command of ``auvsym`` does, as a library.

The CLI, the benchmarks, the sweeps and notebooks call these functions; the
CLI only parses arguments, calls them, prints and maps errors to exit codes.
With `auvsym.runs` (one run: the controllers compiled, one simulation), which
it shares with the sweeps, and the sweep's modules, it is the layer of the
core that ties the packages above it together (``auvsym.verification``,
``auvsym.codegen``, ``auvsym.reports``); the rest of the core never imports
them.

Every function takes a `auvsym.scenario.Scenario` (or a built-in name or
TOML path) and returns a typed result; a simulation's settings are resolved
and checked once, into a `auvsym.run_plan.RunPlan` (`plan`), before any
work. Files are written only where an output directory is given, under that
directory's lock (`auvsym.files.output_dir`).
"""

import dataclasses
import time
import zlib
from pathlib import Path

import numpy as np

from . import runs
from .files import output_dir, remove
from .run_plan import DEFAULTS, RunPlan, make_plan
from .runs import CompiledControllers, compile_controllers, default_out, load, user_controller

__all__ = ["CompiledControllers", "CodegenResult", "ReportResult", "load", "default_out", "user_controller",
           "compile_controllers", "plan", "simulate", "verify", "codegen", "report", "sweep", "tune", "SIGMAS",
           "DELTAS"]

#: Sweep points of the report (sigma of eq. (7), delta of eq. (9)).
SIGMAS = (0.05, 0.15, 0.3, 0.45, 0.6, 0.8, 0.95)
DELTAS = (0.05, 0.1, 0.2, 0.4, 0.6, 0.8)
#: The report's link sweep under an acoustic link: the slot (or message period) times these, against these losses.
LINK_FACTORS = (1, 2, 5)
LINK_LOSSES = (0.0, 0.1, 0.3)


@dataclasses.dataclass(frozen=True)
class CodegenResult:
    """What `codegen` wrote."""

    generated: object  #: auvsym.codegen.GeneratedController
    library: Path | None  #: the shared library, if compiled
    target: dict | None = None  #: the manifest's ``target`` block (`auvsym.codegen.target`), if built
    fmus: dict = dataclasses.field(default_factory=dict)  #: ``{"controller": path, "plant": path}`` with ``fmu``


@dataclasses.dataclass(frozen=True)
class ReportResult:
    """What `report` wrote and found."""

    index: Path  #: the page, ``index.html``
    ledger: object  #: auvsym.verification.Ledger
    simulation: object  #: auvsym.summary.SimulationResult
    sweeps: dict  #: ``{"sigma": rows, "delta": rows, "duration": s, "note": str}``
    wall_time_s: float

    @property
    def exit_code(self):
        """The exit code of `auvsym report`: the ledger's (SPEC section 12)."""
        return self.ledger.exit_code


def plan(scenario, out=None, controller=DEFAULTS.controller, duration=None, dt=None, integrator=None,
         save_every=None, jit=None, precision="double"):
    """The plan of one simulation (`auvsym.run_plan.make_plan`), every
    setting checked before any work: pass it to `simulate`.

    Parameters
    ----------
    scenario : Scenario, built-in name or TOML path
    out, controller, duration, dt, integrator, save_every, jit, precision :
        See `simulate`.

    Returns
    -------
    auvsym.run_plan.RunPlan
    """
    return make_plan(load(scenario), duration, dt, integrator, controller, save_every, jit, out, precision)


def simulate(scenario, out=None, controller=DEFAULTS.controller, duration=None, dt=None, integrator=None,
             save_every=None, jit=None, compiled=None, progress=None, notify=None, precision="double"):
    """Simulate the fleet in closed loop (SPEC section 10).

    Parameters
    ----------
    scenario : Scenario, built-in name, TOML path or auvsym.run_plan.RunPlan
        A plan (`plan`) holds the settings below (none is then given); a
        scenario is planned here with them.
    out : str or pathlib.Path, optional
        Write ``trajectory.npz``, ``trajectory.csv`` and ``summary.json`` there
        (holding its lock); by default nothing is written.
    controller : {"c", "casadi"}, ControllerSource, UserController or path
        The paper's law as generated C, compiled and loaded with
        ``casadi.external``, or as the CasADi Function (the trajectories are
        bit for bit the same); or a user's controller file, run as its
        generated C (``summary.controller_file`` names it).
    duration, dt, integrator, save_every, jit, precision :
        See `auvsym.run_plan.make_plan` (``precision="single"``: the float C
        controllers in the loop, `auvsym.codegen.precision`).
    compiled, progress, notify :
        See `auvsym.runs.simulate`, which runs the plan (its result, or its
        `DivergenceError` with the partial result, written to `out`).
    """
    settings = (out, controller, duration, dt, integrator, save_every, jit, precision)
    if not isinstance(scenario, RunPlan):  # refused here, before any work
        scenario = plan(scenario, *settings)
    elif settings != (None, DEFAULTS.controller, None, None, None, None, None, "double"):
        raise TypeError("simulate: a RunPlan holds the run's settings; pass none beside it")
    return runs.simulate(scenario, compiled, progress, notify)


def compare_precision(scenario, duration=None, save_every=None, progress=None):
    """The closed loop with the single-precision C controllers against the
    same run with the double ones (same scenario, seed and plant): how far
    the trajectories part, the formation error of each, and how often the
    hysteresis quantizers' outputs differ.

    Returns
    -------
    dict
        ``position_difference_max`` (m), ``attitude_difference_max`` (rad),
        ``velocity_difference_max`` over the saved samples and
        ``first_difference_t`` (s, None if none); per run the steady and
        final formation errors and the switch count; ``q_tau_differs``: the
        fraction of saved (sample, agent, channel) whose quantized command
        differs, and the first time it did.
    """
    scenario = load(scenario)
    say = progress or (lambda _: None)
    runs_ = {}
    for precision in ("double", "single"):
        say(f"the closed loop with the {precision}-precision C controllers")
        runs_[precision] = simulate(scenario, duration=duration, save_every=save_every, precision=precision)
    d, s = runs_["double"], runs_["single"]
    t = d.data["t"]
    k = min(len(t), len(s.data["t"]))
    diff = {key: np.abs(s.data[key][:k] - d.data[key][:k]) for key in ("eta", "nu")}
    apart = np.flatnonzero((diff["eta"].reshape(k, -1) > 0).any(axis=1) | (diff["nu"].reshape(k, -1) > 0).any(axis=1))
    q = s.data["q_tau"][:k] != d.data["q_tau"][:k]
    q_rows = np.flatnonzero(q.reshape(k, -1).any(axis=1))

    def run(r):
        sm = r.summary
        return {"completed": r.completed, "steady_formation_error_max": sm.steady_state.formation_error_max,
                "final_formation_error_max": sm.final.formation_error_max,
                "steady_position_error_max": sm.steady_state.position_error_max,
                "switches": int(np.sum(sm.switches)), "wall_time_s": sm.wall_time_s}
    return {"scenario": scenario.name, "duration": float(d.summary.duration), "dt": float(d.summary.dt),
            "saved_samples": int(k), "save_every": int(round((t[1] - t[0]) / d.summary.dt)) if k > 1 else 1,
            "position_difference_max": float(diff["eta"][..., 0:3].max()),
            "attitude_difference_max": float(diff["eta"][..., 3:6].max()),
            "velocity_difference_max": float(diff["nu"].max()),
            "first_difference_t": float(t[apart[0]]) if apart.size else None,
            "q_tau_differs": {"fraction": float(q.mean()), "first_t": float(t[q_rows[0]]) if q_rows.size else None},
            "double": run(d), "single": run(s)}


def verify(scenario, samples=DEFAULTS.samples, seed=DEFAULTS.seed, progress=None, controller=None, falsify=None,
           precision="double"):
    """The claims ledger of `scenario` (`auvsym.verification.verify`), for
    the paper's controller or a user's (`controller`: a UserController or a
    controller file's path); `falsify` optimizer starts per attacked check
    (default `auvsym.run_plan.DEFAULTS`' ``falsify``, 0: sampling only).

    `precision` ``"single"`` also compiles the single-precision C controllers
    and measures their error against double on `samples` fleet samples
    (`auvsym.verification.float32`), which ``float32-robust`` judges."""
    from .codegen import check_precision
    from .verification import verify as _verify
    scenario, controller = load(scenario), user_controller(controller)
    error = None
    if check_precision(precision).value == "single":
        error = float32_error(scenario, samples, seed, controller, progress)
    return _verify(scenario, samples=samples, seed=seed, progress=progress,
                   controller=controller, falsify=DEFAULTS.falsify if falsify is None else falsify,
                   float32_error=error)


def float32_error(scenario, samples=DEFAULTS.samples, seed=DEFAULTS.seed, controller=None, progress=None):
    """The single-precision C controllers' error against double over
    `samples` fleet samples (`auvsym.verification.float32.measure`): compiled
    here, evaluated through their ``_in_double`` adapters."""
    from .verification.float32 import actuator_capacity, measure
    scenario = load(scenario)
    (progress or (lambda _: None))("float32 (compiling the single-precision C)")
    controller = user_controller(controller)
    compiled = runs.compile_controllers(scenario, controller=controller, precision="single")
    rng = np.random.default_rng([seed, zlib.crc32(b"float32-robust")])
    double = None if controller is None else [controller.function] * scenario.n
    return measure(scenario, list(compiled.functions), rng, samples, actuator_capacity(scenario), double)


def codegen(scenario, agent=0, out=None, prefix="auvsym_controller", compile=False, controller=None,
            precision="double", target=None, bench_rows=32, seed=DEFAULTS.seed, fmu=False):
    """Write the controller of agent `agent` (0-based) as embedded C: the
    paper's law, or a user's `controller` (a UserController or a controller
    file's path).

    Parameters
    ----------
    out : str or pathlib.Path, optional
        Default `default_out(scenario, "codegen")`.
    compile : bool
        Also build the shared library and check it against the CasADi Function.
    precision : {"double", "single"}
        The C's reals (`auvsym.codegen.precision`).
    target : {"cortex-m4f"}, optional
        Also write, build and measure the bare-metal bench for that target
        (`auvsym.codegen.target`): size, stack, no heap, and, where
        ``qemu-system-arm`` is installed, a run on QEMU's Cortex-M4 board
        (instructions per call, outputs against the x86 build in ulps), on
        `bench_rows` controller inputs of the verification's samplers
        (seeded by `seed`). The manifest gets a ``target`` block.
    fmu : bool
        Also write ``<prefix>.fmu`` (the controller, FMI 2.0 Co-Simulation;
        with the vehicles' actuators, their commands too) and, with a
        fixed-step integrator and no disturbance, ``<prefix>_plant.fmu`` (the
        vehicle, with its actuators, as the simulation steps it):
        `auvsym.codegen.fmu`. The paper's law in double precision only.

    Returns
    -------
    CodegenResult
    """
    from .codegen import CompilerError, check_precision, check_request, compile_shared, find_compiler, generate
    from .codegen.target import TARGETS
    scenario = load(scenario)
    controller = user_controller(controller)
    check_request(scenario, agent, prefix)
    precision = check_precision(precision)
    if target is not None and target not in TARGETS:
        from .codegen import CodegenError
        raise CodegenError(f"target {target!r}: must be one of {', '.join(TARGETS)}")
    if fmu and (controller is not None or precision.value != "double"):
        from .codegen import CodegenError
        raise CodegenError("--fmu exports the paper's law in double precision (not a controller file, not single)")
    out = Path(out) if out is not None else default_out(scenario, "codegen")
    with output_dir(out):  # held from generating to compiling
        gen = generate(scenario, agent=agent, out_dir=out, prefix=prefix, controller=controller,
                       precision=precision)
        if not compile and target is None and not fmu:
            return CodegenResult(gen, None)
        find_compiler()  # none: the sources and their manifest stay, for a machine that has one
        try:
            library = compile_shared(gen) if compile else None
            built = None if target is None else _target(scenario, agent, gen, bench_rows, seed)
            fmus = _fmus(scenario, agent, out, prefix) if fmu else {}
        except CompilerError:  # the compiler ran and failed: the manifest must not vouch for that code
            remove(gen.files["manifest"])
            raise
        return CodegenResult(gen, library, built, fmus)


def _fmus(scenario, agent, out, prefix):
    """The controller's FMU and, with a fixed-step integrator, the plant's (`auvsym.codegen.fmu`)."""
    from .codegen.fmu import controller_fmu, plant_fmu
    from .integrators import FIXED_STEP
    fmus = {"controller": controller_fmu(scenario, out / f"{prefix}.fmu", agent, prefix)}
    if scenario.simulation.integrator in FIXED_STEP and scenario.disturbance is None:
        fmus["plant"] = plant_fmu(scenario, out / f"{prefix}_plant.fmu", agent, f"{prefix}_plant")
    return fmus


def _target(scenario, agent, gen, rows, seed):
    """Write, build and run the Cortex-M4F bench of `gen` (`auvsym.codegen.target`)."""
    import shutil

    from .codegen import CompilerError
    from .codegen.generate import fill_template
    from .codegen.target import (build_target, manifest_with_target, run_target, target_tools, write_target,
                                 x86_testbench)
    from .verification.float32 import controller_inputs
    z, _ = controller_inputs(scenario, np.random.default_rng([seed, zlib.crc32(b"m4f-bench")]), rows)
    inputs = z[:, agent, :]
    write_target(gen, inputs, fill_template)
    build = build_target(gen)
    try:
        host = x86_testbench(gen, build.work)
        try:
            target_tools(run=True)
        except CompilerError as exc:  # no QEMU: built and measured, not run (a failed run raises below)
            run = {"skipped": str(exc)}
        else:
            run = run_target(gen, build, host, np.asarray(inputs, dtype=np.float32))
        return manifest_with_target(gen, build, run)["target"]
    finally:
        shutil.rmtree(build.work, ignore_errors=True)


def report(scenario, out=None, samples=DEFAULTS.samples, seed=DEFAULTS.seed, sweep_duration=DEFAULTS.sweep_duration,
           progress=None, notify=None, falsify=None):
    """The report: the ledger, the simulation with the C in the loop, the
    bounds and the sigma and delta sweeps, as ``index.html``.

    Parameters
    ----------
    out : str or pathlib.Path, optional
        Default `default_out(scenario)`; an existing directory must be a
        report directory (or hold only ``simulation``/``codegen``).
    samples, seed, falsify :
        The ledger's budget, as for `verify`.
    progress, notify : callable, optional
        As for `simulate`; `notify` also gets each stage of the report.

    Returns
    -------
    ReportResult

    Raises
    ------
    auvsym.errors.OutputError
        `out` exists and is not a report directory.
    auvsym.errors.AuvsymError
        `sweep_duration` shorter than one control period, or past the
        reference's domain.
    """
    from .errors import OutputError
    from .reports import MARKER, check_out_dir, prepare_out_dir
    from .sweep_cluster import check_main_guard
    from .sweep_definition import SweepDefinition
    check_main_guard()  # its sweeps start a local cluster: refused before anything is written
    scenario = load(scenario)
    SweepDefinition(scenario, duration=sweep_duration)  # the sweeps' horizon, checked before any work
    out = Path(out) if out is not None else default_out(scenario)
    if not check_out_dir(out):
        raise OutputError(f"output directory {str(out)!r}: exists and is not an auvsym report directory "
                          f"(no {MARKER}); refusing to overwrite it")
    with output_dir(out):
        prepare_out_dir(out)
        return _report(scenario, out, samples, seed, sweep_duration, progress, notify or (lambda _: None), falsify)


def sweep(scenario, sets=(), monte_carlo=0, seed=DEFAULTS.seed, duration=None, scheduler="local", workers=None,
          out=None, progress=None, notify=None):
    """A parameter sweep / Monte Carlo on Dask (`auvsym.sweep.run_sweep`).

    Parameters
    ----------
    sets : sequence of str or auvsym.sweep_definition.Axis
        ``"KEY=VALUES"`` each (``gains.k_ev=250,500,1000``,
        ``quantizer.measurement.sigma=0.05:0.95:10``, ``log:10:1000:5``);
        several form the Cartesian product.
    monte_carlo, seed, duration :
        See `auvsym.sweep_definition.SweepDefinition`.
    scheduler, workers, out, progress, notify :
        See `auvsym.sweep.run_sweep`.

    Returns
    -------
    auvsym.sweep.SweepResult
    """
    from .sweep import run_sweep
    from .sweep_cluster import check_main_guard
    from .sweep_definition import Axis, SweepDefinition
    if scheduler == "local":
        check_main_guard()
    axes = tuple(a if isinstance(a, Axis) else Axis.parse(a) for a in sets)
    definition = SweepDefinition(load(scenario), axes, monte_carlo, seed, duration)
    return run_sweep(definition, out, scheduler, workers, progress, notify)


def tune(scenario, tunes, objectives=("position",), trials=50, monte_carlo=3, seed=DEFAULTS.seed, duration=None,
         max_saturated=0.0, fresh=20, max_force=None, scheduler="local", workers=None, out=None, prove=True,
         progress=None, notify=None):
    """Search scenario keys for the gains (and quantizer numbers) that minimise
    `objectives` and prove the best (`auvsym.tune.run_tune`).

    Parameters
    ----------
    tunes : sequence of str or auvsym.tune_definition.Param
        ``"KEY=RANGE"`` each: ``gains.k_ev=5:50``, ``gains.k_ev=log:5:50`` or
        ``links.policy=periodic,on-change``.
    objectives : str or sequence of str
        Names of `auvsym.tune_definition.OBJECTIVES` (``"position,force"``).
    trials, monte_carlo, seed, duration, max_saturated, fresh, max_force :
        See `auvsym.tune_definition.TuneDefinition`.
    scheduler, workers, out, prove, progress, notify :
        See `auvsym.tune.run_tune`.

    Returns
    -------
    auvsym.tune.TuneResult

    Raises
    ------
    AuvsymError
        Bad input (an unknown key or objective, an empty range, a range end
        the scenario refuses), before anything is written.
    """
    from .sweep_cluster import check_main_guard
    from .tune import run_tune
    from .tune_definition import Param, TuneDefinition, parse_objectives
    if scheduler == "local":
        check_main_guard()
    sc = load(scenario)
    params = tuple(t if isinstance(t, Param) else Param.parse(t, sc) for t in tunes)
    names = parse_objectives(objectives if isinstance(objectives, str) else ",".join(objectives))
    definition = TuneDefinition(sc, params, names, trials, monte_carlo, seed, duration, max_saturated, fresh,
                                max_force)
    return run_tune(definition, out, scheduler, workers, progress, notify, prove)


def _report(scenario, out, samples, seed, sweep_duration, progress, say, falsify=None):
    from .reports import build_report
    from .sweep import report_sweeps
    start = time.perf_counter()
    ledger = verify(scenario, samples=samples, seed=seed, progress=say, falsify=falsify)
    run = plan(scenario, out / "simulation")  # before anything is compiled
    say("compiling the controllers")
    compiled = compile_controllers(scenario, out / "simulation" / "controller")
    sim = simulate(run, compiled=compiled, progress=progress, notify=say)
    workers = DEFAULTS.report_workers
    say(f"sweeps ({len(SIGMAS)} sigma, {len(DELTAS)} delta points, a local Dask cluster of {workers} workers)")
    sweeps = {**report_sweeps(scenario, SIGMAS, DELTAS, sweep_duration, workers=workers, progress=say),
              "duration": sweep_duration,
              "note": ("Each point is a simulation of the scenario with only sigma (first table) or delta "
                       "(second) changed, the generated C in the loop; steady state is the last 10 % of the "
                       "horizon.")}
    actuated = _actuated_run(scenario, sim, out, sweep_duration, progress, say)
    link_sweep = None
    if not scenario.links.ideal:
        from .sweep import report_link_sweep
        say(f"the link sweep ({len(LINK_FACTORS)} slots x {len(LINK_LOSSES)} losses)")
        link_sweep = report_link_sweep(scenario, LINK_FACTORS, LINK_LOSSES, sweep_duration, workers=workers,
                                       progress=say)
    index = build_report(scenario, ledger, sim, sweeps, out, progress=say, actuated=actuated, link_sweep=link_sweep)
    return ReportResult(index, ledger, sim, sweeps, time.perf_counter() - start)


def _actuated_run(scenario, sim, out, duration, progress, say):
    """The report's run with the vehicles' own actuators: the main run under
    ``[actuation] model = "vehicle"``; under the paper's ideal actuation a
    side-by-side run of the same fleet flown by its actuators over the
    sweeps' horizon (None when a vehicle has no actuators to fly), kept
    whether or not it diverges."""
    from .scenario import ActuationSettings
    from .simulation import DivergenceError
    if not scenario.actuation.ideal:
        return {"scenario": scenario, "result": sim, "main": True}
    if not all(a.model.flown_actuators for a in scenario.agents):
        return None
    flown = scenario.with_changes(actuation=ActuationSettings(model="vehicle"))
    run = plan(flown, out / "simulation-vehicle", duration=min(duration, scenario.simulation.duration))
    say("the side-by-side run with the vehicles' actuators")
    compiled = compile_controllers(flown, out / "simulation-vehicle" / "controller")
    try:
        result = simulate(run, compiled=compiled, progress=progress, notify=say)
    except DivergenceError as exc:
        result = exc.result
    return {"scenario": flown, "result": result, "main": False}
