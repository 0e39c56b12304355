"""One run of the closed loop: its controllers compiled, its simulation run.

The job `auvsym.app` (``simulate``, ``report``) and a sweep's point
(`auvsym.sweep_point`, on a Dask worker) share: load a scenario, compile
the controllers of its vehicles (or a user's controller) and simulate one
planned run (`auvsym.run_plan.RunPlan`), writing its files where the plan
says. It stands below both, so that neither imports the other.

Like `auvsym.app`, it ties the core to ``auvsym.codegen`` (the generated C
controllers).
"""

import atexit
import dataclasses
import shutil
import tempfile
from pathlib import Path

import casadi as ca

from .files import DEFAULT_ROOT, output_dir
from .links import LinkSettings
from .scenario import Scenario, load_scenario
from .simulation import DivergenceError
from .simulation import simulate as simulate_plan
from .simulation_files import invalidate, write_outputs
from .user_controller import UserController, load_controller

__all__ = ["CompiledControllers", "load", "user_controller", "default_out", "compile_controllers", "simulate"]


@dataclasses.dataclass(frozen=True)
class CompiledControllers:
    """The agents' controllers as compiled C, loaded with ``casadi.external``."""

    functions: tuple  #: one ca.Function per agent
    libraries: tuple  #: the distinct shared libraries (paths)
    per_agent: tuple  #: ``(prefix, library)`` per agent, to load them elsewhere
    #: ``{vehicle digest: ca.Function}``: each vehicle's exported allocation, compiled, under
    #: ``[actuation] model = "vehicle"`` with the paper's law (empty otherwise)
    allocations: dict = dataclasses.field(default_factory=dict)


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


def compile_controllers(scenario, build_dir=None, controller=None, precision="double"):
    """Generate, compile and load the controller of each distinct vehicle,
    or a user's `controller` (one library for every agent), in `precision`
    (``"single"``: the float C, loaded through its ``_in_double`` adapter, under
    C names of their own so that both precisions can be loaded side by side).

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
    from .codegen import compile_shared, double_entry, generate
    scenario = load(scenario)
    tag = "" if precision == "double" else "_f32"
    controller = user_controller(controller)
    build = Path(build_dir) if build_dir is not None else _scratch_dir() / "controllers"
    functions, per_agent, libraries, allocations = [None] * scenario.n, [None] * scenario.n, [], {}
    if controller is not None:
        groups = [(f"user-{controller.sha256[:24]}{tag}", f"auvsym_user_{controller.sha256[:12]}{tag}",
                   list(range(scenario.n)))]
    else:
        groups = [(f"{digest[:24]}{tag}", f"auvsym_controller_{digest[:12]}{tag}", agents)
                  for digest, (_, agents) in scenario.vehicles.items()]
    for name, prefix, agents in groups:
        out = build / name
        with output_dir(out, "controller directory"):
            # one C symbol per vehicle: a chunk compiled against several libraries
            # would otherwise bind every agent to the first library's controller
            gen = generate(scenario, agent=agents[0], out_dir=out, prefix=prefix, controller=controller,
                           precision=precision)
            # the controller function alone (no API, which carries the scenario's gains), at a stable path:
            # chunks linked to it are cached too, for every tuning
            so = str(compile_shared(gen, cached=True, api=False))
        entry = double_entry(gen, gen.prefix)
        f = ca.external(entry, so)
        libraries.append(so)
        for i in agents:
            functions[i], per_agent[i] = f, (entry, so)
        if gen.allocation is not None and controller is None:  # the library holds the vehicle's allocation too
            allocations[scenario.agents[agents[0]].model.digest] = ca.external(
                double_entry(gen, gen.allocation.name()), so)
    return CompiledControllers(tuple(functions), tuple(sorted(libraries)), tuple(per_agent), allocations)


def simulate(plan, compiled=None, progress=None, notify=None):
    """Run the planned simulation `plan` (`auvsym.run_plan.RunPlan`), its
    controllers compiled first unless they run as CasADi Functions; its files
    written to ``plan.out`` (under its lock) if it names a directory.

    Parameters
    ----------
    compiled : CompiledControllers, optional
        Controllers compiled before (the C controllers only).
    progress, notify : callable, optional
        ``progress(fraction, t, wall)`` after each chunk, ``notify(text)`` at
        each stage.

    Returns
    -------
    auvsym.summary.SimulationResult

    Raises
    ------
    auvsym.simulation.DivergenceError
        With the partial result (also written to ``plan.out``).
    """
    run = dict(progress=progress, notify=notify)
    if plan.out is None:
        ctl = _controllers(plan, compiled, None, notify)
        return _versus_ideal_link(plan, _labelled(simulate_plan(plan, **run, **ctl), plan), ctl, notify)
    with output_dir(plan.out) as out:
        invalidate(out)  # a complete result is marked by a new summary
        ctl = _controllers(plan, compiled, out / "controller", notify)
        try:
            result = _versus_ideal_link(plan, _labelled(simulate_plan(plan, **run, **ctl), plan), ctl, notify)
        except DivergenceError as exc:
            write_outputs(_labelled(exc.result, plan), out)
            raise
        write_outputs(result, out)
        return result


def _versus_ideal_link(plan, result, ctl, notify):
    """`result` with, under an acoustic link, the same run over the ideal
    link beside it (``summary.links["ideal_link"]``: the same scenario,
    controllers and noise, every message at once): what the link costs."""
    if plan.scenario.links.ideal:
        return result
    if notify:
        notify("the same run over the ideal link, for comparison")
    ideal = dataclasses.replace(plan, scenario=plan.scenario.with_changes(links=LinkSettings()), out=None)
    try:
        s = simulate_plan(ideal, **ctl).summary
        versus = {"completed": True, "diverged_t": None, "steady_formation_error_max": s.steady_state.formation_error_max,
                  "final_formation_error_max": s.final.formation_error_max,
                  "steady_position_error_max": s.steady_state.position_error_max}
    except DivergenceError as exc:
        versus = {"completed": False, "diverged_t": exc.result.summary.diverged.t,
                  "steady_formation_error_max": None, "final_formation_error_max": None,
                  "steady_position_error_max": None}
    links = dict(result.summary.links, ideal_link=versus)
    return dataclasses.replace(result, summary=dataclasses.replace(result.summary, links=links))


def _labelled(result, plan):
    """`result` with the controllers' precision and the user's controller
    file (if one ran) in its summary."""
    changes = {"precision": plan.precision}
    if plan.user is not None:
        changes["controller_file"] = plan.user.to_json()
    return dataclasses.replace(result, summary=dataclasses.replace(result.summary, **changes))


def _controllers(plan, compiled, build_dir, notify):
    """The ``controllers`` and ``libraries`` arguments of the simulation of `plan`."""
    if not plan.compiled:
        return {"controllers": None, "libraries": None, "allocations": None}
    if compiled is None:
        if notify:
            notify("compiling the controllers" if plan.user is None
                   else f"compiling the controller ({plan.user.label})")
        compiled = compile_controllers(plan.scenario, build_dir, plan.user, plan.precision)
    return {"controllers": list(compiled.functions), "libraries": list(compiled.libraries),
            "allocations": compiled.allocations}
