"""The application layer: what each command of ``auvsym`` does, as a library.

The CLI, the benchmarks, the sweeps and notebooks call these functions; the
CLI only parses arguments, calls them, prints and maps errors to exit codes.
With ``auvsym/cli.py`` this is the only module of the core that ties the
packages above it together (``auvsym.verification``, ``auvsym.codegen``,
``auvsym.reports``); the rest of the core never imports them.

Every function takes a `auvsym.scenario.Scenario` (or a built-in name or
TOML path) and returns a typed result; files are written only where an
output directory is given, under that directory's lock
(`auvsym.files.output_dir`).
"""

import atexit
import dataclasses
import shutil
import tempfile
import time
from pathlib import Path

import casadi as ca

from .files import DEFAULT_ROOT, output_dir, remove
from .scenario import Scenario, load_scenario
from .simulation import DivergenceError, plan
from .simulation import simulate as _simulate
from .simulation_files import invalidate, write_outputs
from .user_controller import UserController, load_controller

__all__ = ["CompiledControllers", "CodegenResult", "ReportResult", "load", "default_out", "user_controller",
           "compile_controllers", "simulate", "verify", "codegen", "report", "sweep", "SIGMAS", "DELTAS"]

#: Sweep points of the report (sigma of eq. (7), delta of eq. (9)).
SIGMAS = (0.05, 0.15, 0.3, 0.45, 0.6, 0.8, 0.95)
DELTAS = (0.05, 0.1, 0.2, 0.4, 0.6, 0.8)


@dataclasses.dataclass(frozen=True)
class CompiledControllers:
    """The agents' controllers as compiled C, loaded with ``casadi.external``."""

    functions: tuple  #: one ca.Function per agent
    libraries: tuple  #: the distinct shared libraries (paths)
    per_agent: tuple  #: ``(prefix, library)`` per agent, to load them elsewhere


@dataclasses.dataclass(frozen=True)
class CodegenResult:
    """What `codegen` wrote."""

    generated: object  #: auvsym.codegen.GeneratedController
    library: Path | None  #: the shared library, if compiled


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


def load(scenario):
    """A `Scenario` from a Scenario, a built-in name or a TOML path."""
    return scenario if isinstance(scenario, Scenario) else load_scenario(scenario)


def user_controller(controller):
    """A `UserController` from one, or from a controller file's path
    (`auvsym.user_controller.load_controller`); None stays None."""
    if controller is None or isinstance(controller, UserController):
        return controller
    return load_controller(controller)


def default_out(scenario, kind=None):
    """``auvsym-out/<name>[/<kind>]``: the default output directory (a
    scenario name is never a path: it matches the name grammar)."""
    out = Path(DEFAULT_ROOT) / load(scenario).name
    return out / kind if kind else out


_SCRATCH = []


def _scratch_dir():
    """A private directory for this process, removed at exit."""
    if not _SCRATCH:
        _SCRATCH.append(tempfile.mkdtemp(prefix="auvsym-"))
        atexit.register(shutil.rmtree, _SCRATCH[0], True)
    return Path(_SCRATCH[0])


def compile_controllers(scenario, build_dir=None, controller=None):
    """Generate, compile and load the controller of each distinct vehicle,
    or a user's `controller` (one library for every agent).

    One library per vehicle, identified by its content
    (`auvsym.vehicle.Vehicle.digest`), never by its name: the directory and
    the C symbol are named by the digest, since ``dlopen`` caches libraries
    by path and a linker binds one symbol name to one library. A user's
    controller is named by its file's SHA-256 the same way. The libraries
    are loaded from the compile cache (`auvsym.toolchain.cached_library`), so
    a second run, in any process, compiles nothing. Each holds the generated
    controller function alone (``compile_shared(..., api=False)``): the same
    library, and the same compiled chunks linked to it, for every tuning.

    Parameters
    ----------
    build_dir : str or pathlib.Path, optional
        Where the code and a copy of each library go (default: a private
        directory of this process).
    controller : UserController or path, optional
        A user's controller file (`user_controller`).

    Returns
    -------
    CompiledControllers
    """
    from .codegen import compile_shared, generate
    scenario = load(scenario)
    controller = user_controller(controller)
    build = Path(build_dir) if build_dir is not None else _scratch_dir() / "controllers"
    functions, per_agent, libraries = [None] * scenario.n, [None] * scenario.n, []
    if controller is not None:
        groups = [(f"user-{controller.sha256[:24]}", f"auvsym_user_{controller.sha256[:12]}",
                   list(range(scenario.n)))]
    else:
        groups = [(digest[:24], f"auvsym_controller_{digest[:12]}", agents)
                  for digest, (_, agents) in scenario.vehicles.items()]
    for name, prefix, agents in groups:
        out = build / name
        with output_dir(out, "controller directory"):
            # one C symbol per vehicle: a chunk compiled against several libraries
            # would otherwise bind every agent to the first library's controller
            gen = generate(scenario, agent=agents[0], out_dir=out, prefix=prefix, controller=controller)
            # the controller function alone (no API, which carries the scenario's gains), at a stable path:
            # chunks linked to it are cached too, for every tuning
            so = str(compile_shared(gen, cached=True, api=False))
        f = ca.external(gen.prefix, so)
        libraries.append(so)
        for i in agents:
            functions[i], per_agent[i] = f, (gen.prefix, so)
    return CompiledControllers(tuple(functions), tuple(sorted(libraries)), tuple(per_agent))


def simulate(scenario, out=None, controller="c", duration=None, dt=None, integrator=None,
             save_every=None, jit=None, compiled=None, progress=None, notify=None):
    """Simulate the fleet in closed loop (SPEC section 10).

    Parameters
    ----------
    out : str or pathlib.Path, optional
        Write ``trajectory.npz``, ``trajectory.csv`` and ``summary.json`` there
        (holding its lock); by default nothing is written.
    controller : {"c", "casadi"}, UserController or path
        The paper's law as generated C, compiled and loaded with
        ``casadi.external``, or as the CasADi Function (the trajectories are
        bit for bit the same); or a user's controller file, run as its
        generated C (``summary.controller_file`` names it).
    duration, dt, integrator, save_every, jit :
        See `auvsym.simulation.simulate`.
    compiled : CompiledControllers, optional
        Controllers compiled before (C only).
    progress, notify : callable, optional
        ``progress(fraction, t, wall)`` after each chunk, ``notify(text)`` at
        each stage.

    Returns
    -------
    auvsym.summary.SimulationResult

    Raises
    ------
    auvsym.simulation.DivergenceError
        With the partial result (also written to `out`).
    """
    scenario = load(scenario)
    user = None
    if isinstance(controller, UserController) or controller not in ("c", "casadi"):
        user, controller = user_controller(controller), "c"
    plan(scenario, duration, dt, save_every, jit, compiled=controller == "c")  # refuse before any work
    run = dict(controller_label=controller, duration=duration, dt=dt, integrator=integrator,
               save_every=save_every, jit=jit, progress=progress, notify=notify)
    if out is None:
        return _labelled(_simulate(scenario, **run, **_controllers(scenario, controller, compiled, None, notify,
                                                                   user)), user)
    with output_dir(out) as out:
        invalidate(out)  # a complete result is marked by a new summary
        ctl = _controllers(scenario, controller, compiled, out / "controller", notify, user)
        try:
            result = _labelled(_simulate(scenario, **run, **ctl), user)
        except DivergenceError as exc:
            write_outputs(_labelled(exc.result, user), out)
            raise
        write_outputs(result, out)
        return result


def _labelled(result, user):
    """`result` with the user's controller file named in its summary."""
    if user is None:
        return result
    return dataclasses.replace(result, summary=dataclasses.replace(result.summary, controller_file=user.to_json()))


def _controllers(scenario, controller, compiled, build_dir, notify, user=None):
    if controller != "c":
        return {"controllers": None, "libraries": None}
    if compiled is None:
        if notify:
            notify("compiling the controllers" if user is None else f"compiling the controller ({user.label})")
        compiled = compile_controllers(scenario, build_dir, user)
    return {"controllers": list(compiled.functions), "libraries": list(compiled.libraries)}


def verify(scenario, samples=10_000, seed=0, progress=None, controller=None, falsify=None):
    """The claims ledger of `scenario` (`auvsym.verification.verify`), for
    the paper's controller or a user's (`controller`: a UserController or a
    controller file's path); `falsify` optimizer starts per attacked check
    (default `auvsym.budget.FALSIFY_STARTS`, 0: sampling only)."""
    from .budget import FALSIFY_STARTS
    from .verification import verify as _verify
    return _verify(load(scenario), samples=samples, seed=seed, progress=progress,
                   controller=user_controller(controller), falsify=FALSIFY_STARTS if falsify is None else falsify)


def codegen(scenario, agent=0, out=None, prefix="auvsym_controller", compile=False, controller=None):
    """Write the controller of agent `agent` (0-based) as embedded C: the
    paper's law, or a user's `controller` (a UserController or a controller
    file's path).

    Parameters
    ----------
    out : str or pathlib.Path, optional
        Default `default_out(scenario, "codegen")`.
    compile : bool
        Also build the shared library and check it against the CasADi Function.

    Returns
    -------
    CodegenResult
    """
    from .codegen import CompilerError, check_request, compile_shared, find_compiler, generate
    scenario = load(scenario)
    controller = user_controller(controller)
    check_request(scenario, agent, prefix)
    out = Path(out) if out is not None else default_out(scenario, "codegen")
    with output_dir(out):  # held from generating to compiling
        gen = generate(scenario, agent=agent, out_dir=out, prefix=prefix, controller=controller)
        if not compile:
            return CodegenResult(gen, None)
        find_compiler()  # none: the sources and their manifest stay, for a machine that has one
        try:
            return CodegenResult(gen, compile_shared(gen))
        except CompilerError:  # the compiler ran and failed: the manifest must not vouch for that code
            remove(gen.files["manifest"])
            raise


def report(scenario, out=None, samples=10_000, seed=0, sweep_duration=20.0, progress=None, notify=None,
           falsify=None):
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
    """
    from .errors import OutputError
    from .reports import MARKER, check_out_dir, prepare_out_dir
    from .sweep import check_main_guard
    check_main_guard()  # its sweeps start a local cluster: refused before anything is written
    scenario = load(scenario)
    out = Path(out) if out is not None else default_out(scenario)
    if not check_out_dir(out):
        raise OutputError(f"output directory {str(out)!r}: exists and is not an auvsym report directory "
                          f"(no {MARKER}); refusing to overwrite it")
    with output_dir(out):
        prepare_out_dir(out)
        return _report(scenario, out, samples, seed, sweep_duration, progress, notify or (lambda _: None), falsify)


def sweep(scenario, sets=(), monte_carlo=0, seed=0, duration=None, scheduler="local", workers=None, out=None,
          progress=None, notify=None):
    """A parameter sweep / Monte Carlo on Dask (`auvsym.sweep.run_sweep`).

    Parameters
    ----------
    sets : sequence of str or auvsym.sweep.Axis
        ``"KEY=VALUES"`` each (``gains.k_ev=250,500,1000``,
        ``quantizer.measurement.sigma=0.05:0.95:10``, ``log:10:1000:5``);
        several form the Cartesian product.
    monte_carlo, seed, duration :
        See `auvsym.sweep.SweepDefinition`.
    scheduler, workers, out, progress, notify :
        See `auvsym.sweep.run_sweep`.

    Returns
    -------
    auvsym.sweep.SweepResult
    """
    from .sweep import Axis, SweepDefinition, check_main_guard, run_sweep
    if scheduler == "local":
        check_main_guard()
    axes = tuple(a if isinstance(a, Axis) else Axis.parse(a) for a in sets)
    definition = SweepDefinition(load(scenario), axes, monte_carlo, seed, duration)
    return run_sweep(definition, out, scheduler, workers, progress, notify)


def _report(scenario, out, samples, seed, sweep_duration, progress, say, falsify=None):
    from .reports import build_report
    from .sweep import report_sweeps
    start = time.perf_counter()
    ledger = verify(scenario, samples=samples, seed=seed, progress=say, falsify=falsify)
    say("compiling the controllers")
    compiled = compile_controllers(scenario, out / "simulation" / "controller")
    sim = simulate(scenario, out / "simulation", compiled=compiled, progress=progress, notify=say)
    say(f"sweeps ({len(SIGMAS)} sigma, {len(DELTAS)} delta points, a local Dask cluster of 2 workers)")
    sweeps = {**report_sweeps(scenario, SIGMAS, DELTAS, sweep_duration, progress=say),
              "duration": sweep_duration,
              "note": ("Each point is a simulation of the scenario with only sigma (first table) or delta "
                       "(second) changed, the generated C in the loop; steady state is the last 10 % of the "
                       "horizon.")}
    index = build_report(scenario, ledger, sim, sweeps, out, progress=say)
    return ReportResult(index, ledger, sim, sweeps, time.perf_counter() - start)
