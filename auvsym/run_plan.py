"""The run plan: a simulation's settings resolved and checked once.

The application boundary (`auvsym.app`, the CLI through it, a sweep's
point, the report) turns what a user asked for (``--duration``, ``--dt``,
``--integrator``, ``--controller``, ``--save-every``, ``--no-jit``, an output
directory) into one immutable `RunPlan` with `make_plan` and passes it down:
nothing below re-reads the scenario's ``[simulation]`` table or re-decides
a setting. Every check runs here, before anything is compiled or written:
the integrator plugin, the horizon (one rule, `auvsym.scenario.spans_a_period`,
and the reference over the horizon whichever way the duration was given),
the step count and the memory estimate (`auvsym.budget`).

The defaults of the commands are one table, `DEFAULTS`; the modes are enums
(`ControllerSource`, `JitMode`).
"""

import dataclasses
import enum
import math
import numbers
from pathlib import Path

from .budget import FALSIFY_STARTS, MAX_STEPS, BudgetError, estimate_simulation
from .errors import AuvsymError
from .integrators import FIXED_STEP, INTEGRATOR_OPTIONS
from .scenario import check_horizon, spans_a_period
from .toolchain import compiler_available
from .user_controller import UserController, load_controller

__all__ = ["ControllerSource", "JitMode", "Defaults", "DEFAULTS", "RunPlan", "make_plan", "controller_source",
           "check_integrator", "jit_mode", "default_save_every", "JIT_MIN_STEPS", "PRECISIONS"]

#: The C controllers' precisions (`auvsym.codegen.precision.Precision`, which the core does not import).
PRECISIONS = ("double", "single")
#: Below this many steps a run with the CasADi controllers does not compile
#: (the compile would cost more than it saves).
JIT_MIN_STEPS = 60_000


class ControllerSource(enum.StrEnum):
    """Which controller runs in the loop."""

    C = "c"  #: the paper's law as generated C, compiled and loaded with ``casadi.external``
    CASADI = "casadi"  #: the paper's law as the CasADi Function
    FILE = "file"  #: a user's controller file (`auvsym.user_controller`), run as its generated C

    @property
    def compiled(self):
        """Whether the controllers run as compiled C (shared libraries)."""
        return self is not ControllerSource.CASADI

    @property
    def label(self):
        """The summary's ``controller``: ``"c"`` or ``"casadi"`` (a user's file runs as C)."""
        return ControllerSource.CASADI.value if self is ControllerSource.CASADI else ControllerSource.C.value


class JitMode(enum.StrEnum):
    """What of the fleet step is compiled with the system C compiler."""

    OFF = "off"  #: nothing: the CasADi VM runs the step
    CHUNK = "chunk"  #: the whole chunk loop, linked with the controllers' libraries if any


@dataclasses.dataclass(frozen=True)
class Defaults:
    """The defaults of the commands and of `auvsym.app`: the one table the
    CLI's arguments and help texts, the application layer and the
    verification read."""

    samples: int = 10_000  #: samples per sampled check (``verify``, ``report``)
    falsify: int = FALSIFY_STARTS  #: optimizer starts per attacked inequality
    seed: int = 0  #: sampler and Monte-Carlo seed
    controller: ControllerSource = ControllerSource.C  #: of ``simulate``
    save_period: float = 0.01  #: s between saved samples (about 100 Hz; `default_save_every`)
    sweep_duration: float = 20.0  #: s, horizon of each of the report's sweep runs
    report_workers: int = 2  #: worker processes of the report's local Dask cluster


#: The defaults (`Defaults`).
DEFAULTS = Defaults()


def default_save_every(dt):
    """Steps per saved sample at control period `dt`: about one per
    `Defaults.save_period`, at least one."""
    return max(1, int(round(DEFAULTS.save_period / dt)))


def controller_source(controller):
    """``(ControllerSource, UserController or None)`` of ``"c"``,
    ``"casadi"``, a `ControllerSource`, a UserController or a controller
    file's path (loaded and checked here, `auvsym.user_controller.load_controller`)."""
    if isinstance(controller, UserController):
        return ControllerSource.FILE, controller
    if isinstance(controller, ControllerSource) and controller is not ControllerSource.FILE:
        return controller, None
    if isinstance(controller, str) and controller in (ControllerSource.C, ControllerSource.CASADI):
        return ControllerSource(controller), None
    return ControllerSource.FILE, load_controller(controller)


def check_integrator(integrator):
    """Raise `AuvsymError` unless `integrator` is a plugin of `auvsym.integrators`."""
    if integrator not in INTEGRATOR_OPTIONS:
        raise AuvsymError(f"integrator {integrator!r}: must be one of {', '.join(INTEGRATOR_OPTIONS)}")
    return integrator


def jit_mode(jit, integrator):
    """The step's `JitMode` for a request to compile (`jit`) and its
    integrator: the step (`auvsym.fleet_step.FleetStep`) compiles its whole
    chunk or nothing, and only a fixed-step plugin
    (`auvsym.integrators.FIXED_STEP`) unrolls into SX that compiles."""
    return JitMode.CHUNK if jit and integrator in FIXED_STEP else JitMode.OFF


@dataclasses.dataclass(frozen=True)
class RunPlan:
    """One simulation, decided before any work (`make_plan`)."""

    scenario: object  #: auvsym.scenario.Scenario
    duration: float  #: s, the horizon
    dt: float  #: s, the control period
    integrator: str  #: CasADi integrator plugin (`auvsym.integrators`)
    controller: ControllerSource
    user: UserController | None  #: the user's controller of `ControllerSource.FILE`
    jit: JitMode  #: of the mapped step
    save_every: int  #: steps per saved sample
    steps: int  #: control steps, ``round(duration / dt)``
    estimate: object  #: auvsym.budget.Estimate
    out: Path | None = None  #: where the run's files go (None: nowhere)
    #: the C controllers' reals: "double" (bit for bit the CasADi VM) or "single" (`auvsym.codegen.precision`)
    precision: str = "double"

    @property
    def compiled(self):
        """Whether the controllers run as compiled C (`ControllerSource.compiled`)."""
        return self.controller.compiled


def make_plan(scenario, duration=None, dt=None, integrator=None, controller=DEFAULTS.controller, save_every=None,
              jit=None, out=None, precision="double"):
    """Resolve a run's settings against `scenario` and check them once.

    Parameters
    ----------
    scenario : auvsym.scenario.Scenario
    duration, dt, integrator : optional
        Override the scenario's ``[simulation]`` values.
    controller : ControllerSource, {"c", "casadi"}, UserController or path
        See `controller_source`.
    save_every : int, optional
        Default `default_save_every`.
    jit : bool, optional
        Compile the step (default: the C controllers always, the CasADi ones
        from `JIT_MIN_STEPS` steps, when there is a compiler).
    out : str or pathlib.Path, optional
        The run's output directory.
    precision : {"double", "single"}
        The C controllers' reals; single needs compiled controllers (``c``
        or a controller file).

    Returns
    -------
    RunPlan

    Raises
    ------
    auvsym.errors.AuvsymError
        A controller file that does not load, an unknown integrator, a
        horizon shorter than one control period, or a reference that
        leaves its domain over the horizon (`auvsym.scenario.check_horizon`).
    auvsym.budget.BudgetError
        More control steps than supported, or more memory than the machine has.
    """
    source, user = controller_source(controller)
    if precision not in PRECISIONS:
        raise AuvsymError(f"precision {precision!r}: must be one of {', '.join(PRECISIONS)}")
    if precision != "double" and not source.compiled:
        raise AuvsymError(f"precision {precision!r} is that of the generated C: it needs the C controllers "
                          f"(--controller c or a controller file), not the CasADi Functions")
    integrator = check_integrator(integrator or scenario.simulation.integrator)
    dt = float(dt if dt is not None else scenario.simulation.dt)
    duration = float(duration if duration is not None else scenario.simulation.duration)
    steps_exact = _steps(duration, dt)
    check_horizon(scenario, duration)
    if save_every is not None and (isinstance(save_every, bool) or not isinstance(save_every, numbers.Integral)
                                   or save_every < 0):
        raise AuvsymError(f"save_every {save_every!r}: must be a positive integer (steps per saved sample)")
    save_every = save_every or default_save_every(dt)
    if jit is None:  # the compiled C controllers: always (the chunk's compile is short beside a run);
        # the CasADi Functions: from JIT_MIN_STEPS, where compiling pays for itself
        jit = (source.compiled or steps_exact >= JIT_MIN_STEPS) and compiler_available()
    estimate = estimate_simulation(scenario.n, steps_exact, save_every, bool(jit) and source.compiled,
                                   key=f"duration {duration:g} s at dt {dt:g} s")
    return RunPlan(scenario, duration, dt, integrator, source, user, jit_mode(jit, integrator), save_every,
                   int(round(steps_exact)), estimate, Path(out) if out is not None else None, precision)


def _steps(duration, dt):
    """``duration / dt`` once the control period is a positive number, the
    horizon spans a period and the steps are at most `MAX_STEPS`."""
    if not (0 < dt < math.inf):  # a file's dt is checked when it loads; an argument's here
        raise AuvsymError(f"dt {dt!r} s: the control period must be a positive number of seconds")
    if not spans_a_period(duration, dt):
        raise AuvsymError(f"duration {duration!r} s is shorter than one control period dt = {dt!r} s")
    steps_exact = duration / dt
    if not steps_exact <= MAX_STEPS:
        raise BudgetError(f"duration {duration:g} s at dt {dt:g} s: {steps_exact:.4g} control steps; at most "
                          f"{MAX_STEPS:.0e} are supported. Refused before starting: shorten the run or lengthen "
                          f"the control period")
    return steps_exact
