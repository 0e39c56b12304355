"""Running the fleet's sampled-data step (SPEC section 10): the runner.

`simulate` runs a plan (`auvsym.run_plan.RunPlan`: settings resolved, cost
estimated, absurd runs refused before any work), assembles the step (`auvsym.fleet_step`) and
runs it under ``mapaccum`` in chunks through ``Function.buffer()``: Python
only loops over chunks (progress, divergence checks). Compiled, the chunks run
on two threads, the step's record beside its dynamics (`_Pipeline`), except
`single_threaded` (a sweep's or a tune's worker, one per core: a second
thread would only take the other worker's core). Running maxima, switch
counts and peak forces are accumulated inside the step, at every step, so the
summary (`auvsym.summary`) does not depend on what is saved. Writing the
files is `auvsym.simulation_files`'.
"""

import concurrent.futures
import contextlib
import contextvars
import shutil
import tempfile
import time

import numpy as np

from .budget import LONG_RUN_S
from .errors import AuvsymRuntimeError
from .evaluation import Buffered
from .chaining import block_length
from .fleet_step import SANITY, FleetStep
from .summary import ACCUMULATORS
from .kinematics import PITCH_LIMIT
from .run_plan import JIT_MIN_STEPS, ControllerSource, JitMode, RunPlan, make_plan
from .simulation_files import OUTPUT_FILES, check_outputs, csv_rows, write_outputs
from .summary import Divergence, SimulationResult, build_summary

__all__ = ["simulate", "DivergenceError", "SimulationResult", "JIT_MIN_STEPS",
           "SANITY", "write_outputs", "check_outputs", "OUTPUT_FILES", "single_threaded"]

#: Doubles a chunk of steps may hold (its records, states and work): 16 MiB.
#: A chunk's cost grows with the fleet, so large fleets step fewer steps per
#: chunk; the Python overhead per chunk stays negligible against its work.
CHUNK_DOUBLES = 2 ** 21


_ONE_THREAD = contextvars.ContextVar("auvsym_one_thread", default=False)


@contextlib.contextmanager
def single_threaded():
    """Within it, a compiled run's chunks run on this thread alone (the
    single chain `auvsym.fleet_step.FleetStep.block_runner`, bit for bit the
    pipeline's result): what a sweep's or a tune's worker runs, one worker
    per core."""
    token = _ONE_THREAD.set(True)
    try:
        yield
    finally:
        _ONE_THREAD.reset(token)


class DivergenceError(AuvsymRuntimeError):
    """The simulation diverged; ``result`` holds what was simulated."""

    def __init__(self, message, result):
        super().__init__(message)
        self.result = result




def simulate(scenario, controllers=None, controller_label="casadi", duration=None, dt=None,
             integrator=None, save_every=None, chunk=2000, x0=None, progress=None, jit=None,
             libraries=None, notify=None, allocations=None):
    """Simulate `scenario` (SPEC section 10).

    Parameters
    ----------
    scenario : auvsym.scenario.Scenario or auvsym.run_plan.RunPlan
        A plan (`auvsym.run_plan.make_plan`, as `auvsym.app` makes one) is
        run as planned; a scenario is planned here from `duration`, `dt`,
        `integrator`, `save_every` and `jit` (the C controllers if
        `libraries` are given, else the CasADi Functions).
    controllers : list of ca.Function, optional
        One per agent (default: the CasADi Functions); `auvsym.runs` passes
        the compiled C loaded with ``casadi.external``.
    controller_label : str
        The summary's ``controller`` for a scenario (a plan's is its own).
    duration, dt, integrator :
        Override the scenario's ``[simulation]`` values.
    save_every : int, optional
        Keep every k-th step (default: about 100 Hz,
        `auvsym.run_plan.default_save_every`).
    chunk : int
        Most steps per ``mapaccum`` call; fewer for large fleets, so that a
        chunk's buffers stay near `CHUNK_DOUBLES`.
    x0 : array-like (12 n,), optional
        Initial fleet state instead of the scenario's.
    progress : callable, optional
        ``progress(fraction, t, wall)`` after each chunk.
    jit, libraries :
        See `auvsym.fleet_step.FleetStep`; ``jit=None`` compiles when there is a compiler and
        at least `JIT_MIN_STEPS` steps.
    notify : callable, optional
        ``notify(text)`` for stage messages and the up-front estimate of a
        long run (e.g. to stderr).
    allocations : dict, optional
        See `auvsym.fleet_step.FleetStep` (the compiled allocations).

    Returns
    -------
    SimulationResult

    Raises
    ------
    DivergenceError
        NaN or a state beyond `SANITY`, or pitch at the singularity; its
        ``result`` holds the samples up to there.
    auvsym.budget.BudgetError
        The run would need more memory than the machine has (refused before
        any work).
    """
    say = notify or (lambda _: None)
    run, controller_label = _plan_of(scenario, controller_label, duration, dt, integrator, save_every, jit,
                                     libraries)
    if run.estimate.seconds > LONG_RUN_S:
        say(f"long run ahead: {run.estimate.describe()}")
    scenario = run.scenario
    say(f"building the closed-loop step of {scenario.n} agents")
    with _private_dir("auvsym-jit-") as jit_dir:
        sim = FleetStep(scenario, controllers, controller_label, run.dt, run.integrator, run.duration,
                        run.jit is not JitMode.OFF, libraries, allocations)
        sim.jit_dir = jit_dir
        try:
            return _run(sim, scenario, run.steps, run.dt, run.save_every, chunk, x0, progress)
        except RuntimeError as exc:
            if isinstance(exc, AuvsymRuntimeError) or "Function::operator()" not in str(exc):
                raise
            # an adaptive integrator that gives up (CVODES' CV_TOO_MUCH_WORK, IDAS'): its own last words
            reason = str(exc).strip().splitlines()[-1].rsplit(": ", 1)[-1]
            raise AuvsymRuntimeError(f"the plant's integrator {sim.integrator} failed: {reason[:300]} (shorter "
                                     f"control period, or the fixed-step rk)") from None


def _plan_of(scenario, label, duration, dt, integrator, save_every, jit, libraries):
    """``(RunPlan, controller label)`` of `simulate`'s arguments: a plan as
    given (no setting beside it), or a scenario planned here."""
    if not isinstance(scenario, RunPlan):
        source = ControllerSource.C if libraries else ControllerSource.CASADI
        return make_plan(scenario, duration, dt, integrator, source, save_every, jit), label
    if any(v is not None for v in (duration, dt, integrator, save_every, jit)):
        raise TypeError("simulate: a RunPlan holds the run's settings; pass none beside it")
    if bool(libraries) != scenario.compiled:  # the summary's label and the plan's jit are the plan's
        raise TypeError(f"simulate: a plan of the {scenario.controller.value} controllers runs "
                        f"{'with' if scenario.compiled else 'without'} their libraries (auvsym.runs.simulate "
                        f"compiles them)")
    return scenario, scenario.controller.label


@contextlib.contextmanager
def _private_dir(prefix):
    """A private temporary directory, removed on exit (also on an exception or
    an interrupt raised as one: the CLI turns SIGTERM into one)."""
    path = tempfile.mkdtemp(prefix=prefix)
    try:
        yield path
    finally:
        shutil.rmtree(path, ignore_errors=True)


def _run(sim, scenario, steps, dt, save_every, chunk, x0, progress):
    """The chunk loop of `simulate`.

    A chunk is a number of blocks (`FleetStep.block_runner`) whose first steps
    are the saved ones: the steps in between compute no records. The step
    itself marks the first step out of bounds (`auvsym.fleet_step.out_of_bounds`);
    a chunk so marked is run again from its start, step by step with every
    record, to find and describe that step exactly as the saved records would.

    Compiled, the full chunks run as a pipeline on two threads (`_Pipeline`):
    the step's record (records, load counters, V3's accounting) of one chunk
    while the dynamics of the next, bit for bit the single chain's result.
    """
    step = sim.step_function()
    length = block_length(save_every, sim.nw)
    # doubles a chunk holds per block (and the dynamics' output u of the pipeline)
    per_block = sim.nz + step.size1_out(1) + sim.nw * length + step.sz_w() + sim.nu * length
    blocks = max(1, min(-(-chunk // length), steps // length, CHUNK_DOUBLES // per_block))
    runners = {}
    rng = _Streams(scenario)
    z = sim.initial_state(x0)
    samples = _Samples(sim, steps, dt, save_every, length, progress)
    done, diverged = 0, None
    one_thread = _ONE_THREAD.get()
    if sim.jit is JitMode.CHUNK and steps >= blocks * length and not one_thread:
        z, done, diverged = _Pipeline(sim, blocks, length).run(z, steps, lambda k: _noise(rng, scenario, sim, k),
                                                               samples, step, save_every)
    while done < steps and diverged is None:  # the uncompiled loop, or the tail of the pipeline's
        k = min(blocks * length, steps - done)
        b = k // length if k % length == 0 else 0  # 0: a tail shorter than a block, step by step
        if (b, k) not in runners:
            # compiled, every full chunk went through the pipeline (or, on one thread, runs the compiled
            # chain); what is left runs in CasADi
            full = one_thread and sim.jit is JitMode.CHUNK and b == blocks
            f = (sim.block_runner(b, length, compiled=full) if b else sim.chunk_runner(step, k, compiled=False))
            runners[b, k] = _BufferedRunner(f)
        w = _noise(rng, scenario, sim, k)
        z_last, rec = runners[b, k](z, w)
        if z_last[sim.slices["bad"]][0] >= 0:
            diverged = _retrace(sim, step, z, w, done, int(z_last[sim.slices["bad"]][0]), save_every, samples.saved)
            break
        samples.keep(*samples.select(rec, done, b, k), done + k)
        z = z_last.copy()
        done += k
    records = np.hstack(samples.saved) if samples.saved else np.zeros((step.size1_out(1), 0))
    data = sim.unpack(records)
    wall = time.perf_counter() - samples.start
    acc = {name: z[sim.slices[name]] for name in ACCUMULATORS}
    if diverged is None:
        return SimulationResult(scenario, data, build_summary(scenario, sim, data, acc, steps, wall, True), True,
                                samples.csv_body())
    k_bad, col = diverged
    agent, what = _diagnose(sim, col)
    # the accumulators are those of the last complete chunk: so is the step count
    summary = build_summary(scenario, sim, data, acc, done, wall, False, Divergence(k_bad * dt, agent, what))
    who = f"agent {agent}" if agent else "the fleet"
    raise DivergenceError(f"simulation diverged at step {k_bad} (t = {k_bad * dt:.6g} s), {who}: {what}",
                          SimulationResult(scenario, data, summary, False))


class _Samples:
    """The saved records of a run as its chunks come, with their lines of
    ``trajectory.csv`` (`auvsym.simulation_files.csv_rows`; formatted on the
    pipeline's second thread), unless the summary fills in a column from
    the samples afterwards (the formation error of a large fleet)."""

    def __init__(self, sim, steps, dt, save_every, length, progress):
        self.steps, self.dt, self.save_every, self.length, self.progress = steps, dt, save_every, length, progress
        self.saved, self.start = [], time.perf_counter()
        self.texts = [] if sim.formation_every_step else None

    def select(self, rec, first_step, b, k):
        """The saved ones of a chunk's records (`b` blocks, or step by step
        if 0, of `k` steps from `first_step`), and their CSV lines."""
        first = np.arange(first_step, first_step + k, self.length if b else 1)  # the step of each record
        kept = rec[:, first % self.save_every == 0]
        return kept, (csv_rows(kept) if self.texts is not None else None)

    def keep(self, kept, text, upto):
        """Keep a chunk's `select` result; `upto` steps are done."""
        self.saved.append(kept)
        if self.texts is not None:
            self.texts.append(text)
        if self.progress:
            self.progress(upto / self.steps, upto * self.dt, time.perf_counter() - self.start)

    def csv_body(self):
        return "".join(self.texts) if self.texts is not None else None


class _Pipeline:
    """The full chunks of a compiled run on two threads.

    `auvsym.fleet_step.FleetStep.pipeline_runners` splits the step
    into its dynamics, which the next state of the motion depends on, and
    its record, which only reads the dynamics' output ``u``. This thread
    runs the dynamics of chunk ``j + 1`` while a second one runs the record
    of chunk ``j`` (both compiled calls release the GIL); two buffers of the
    dynamics alternate, so the ``u`` the record reads is never overwritten
    under it. On 2 cores the wall time is about the dynamics' alone.
    """

    def __init__(self, sim, blocks, length):
        self.sim, self.blocks, self.length = sim, blocks, length
        dynamics, record = sim.pipeline_runners(blocks, length)
        self.dynamics = [_BufferedRunner(dynamics), _BufferedRunner(dynamics)]
        self.record = _BufferedRunner(record)

    def _record(self, zr, u, samples, first_step):
        zr_end, rec = self.record(zr, u)
        return zr_end.copy(), *samples.select(rec.copy(), first_step, self.blocks, self.blocks * self.length)

    def run(self, z, steps, noise, samples, step, save_every):
        """Run the full chunks from `z` (the last ones before `steps`), their
        records into `samples` (`_Samples`; ``select`` on the second thread,
        ``keep`` on this one).

        Returns
        -------
        (z, done, diverged)
            The state after them, their step count, and `_retrace`'s result
            if one went out of bounds (`z`, `done` then those of its start).
        """
        sim = self.sim
        k = self.blocks * self.length
        zd, zr = sim.dynamics_state(z), sim.record_state(z)
        bad = sim.dynamics_slices["bad"].start
        done, pending, flip = 0, None, 0

        def collect():  # the running record's state after its chunk, its samples kept
            zr, kept, text = pending.result()
            samples.keep(kept, text, done)
            return zr

        # leaving the block (also on an exception or an interrupt) waits for a running record
        with concurrent.futures.ThreadPoolExecutor(1) as pool:
            while done + k <= steps:
                w = noise(k)
                zd_end, u = self.dynamics[flip](zd, w)
                if pending is not None:
                    zr, pending = collect(), None
                if zd_end[bad] >= 0:  # this chunk's record is not run: the step by step rerun records it
                    z = sim.join_state(zd, zr)
                    return z, done, _retrace(sim, step, z, w, done, int(zd_end[bad]), save_every, samples.saved)
                pending = pool.submit(self._record, zr, u, samples, done)
                zd = zd_end.copy()
                done += k
                flip ^= 1
            if pending is not None:
                zr = collect()
        return sim.join_state(zd, zr), done, None


def _retrace(sim, step, z, w, done, k_flag, save_every, saved):
    """Run a chunk that went out of bounds again from its start `z`, step by
    step up to the marked step `k_flag`, with every record (in CasADi: the
    same arithmetic as the compiled chunk). Appends the saved records before
    the bad step to `saved`; returns ``(bad step, its record column)``."""
    m = k_flag - done + 1
    _, rec = _BufferedRunner(sim.chunk_runner(step, m, compiled=False))(z, w[:, :m])
    keep = (np.arange(done, k_flag) % save_every) == 0
    saved.append(rec[:, :m - 1][:, keep])
    return k_flag, rec[:, m - 1]


class _BufferedRunner(Buffered):
    """A chunk Function ``(z, w (nw, k)) -> (z_end, records (nrec, r))``
    called through ``Function.buffer()`` (`auvsym.evaluation.Buffered`)."""

    def __call__(self, z, w):
        z_end, rec = super().__call__(z, w)
        return z_end[:, 0], rec


def _noise(rng, scenario, sim, k):
    """The step's random inputs for k steps, (nw, k): force noise then
    measurement noise (the disturbance's, from `rng`), then one uniform
    draw per link for its losses (`auvsym.links`, from the links' own
    generator, ``rng.links``, seeded by ``[links] seed``)."""
    dist, links = scenario.disturbance, sim.n_links
    nd = sim.nw - links
    if dist is None:
        w = np.zeros((nd, k))
    else:
        # one draw of (k, nd): step after step, so the stream does not depend on the chunking
        bound = np.r_[np.tile(dist.noise_bound, sim.n), np.full(nd - 6 * sim.n, dist.measurement_noise)]
        w = (rng.uniform(-1, 1, (k, nd)) * bound).T
    if not links:
        return w
    return np.vstack([w, rng.links.random((k, links)).T])


class _Streams:
    """The run's two random streams: the disturbance's (`uniform`) and the links' (`links`)."""

    def __init__(self, scenario):
        self.disturbance = np.random.default_rng(scenario.disturbance.seed if scenario.disturbance else 0)
        self.links = np.random.default_rng(scenario.links.seed)

    def uniform(self, *args):
        return self.disturbance.uniform(*args)


def _diagnose(sim, col):
    """``(agent number from 1, what happened)`` of the first bad agent of a
    record column (agent 0: no single agent; a fleet-level value)."""
    d = sim.unpack(col[:, None])
    with np.errstate(over="ignore", invalid="ignore"):
        for i in range(sim.n):
            if not (np.isfinite(d["eta"][0, i]).all() and np.isfinite(d["nu"][0, i]).all()):
                return i + 1, "its pose or velocity is no longer a finite number"
            if abs(d["eta"][0, i, 4]) >= PITCH_LIMIT:
                return i + 1, (f"its pitch reached {d['eta'][0, i, 4]:.6g} rad, the Euler-angle singularity "
                               f"|theta| >= pi/2 - 1e-3 where T(eta2) of eq. (2) is not invertible")
            e1 = np.linalg.norm(d["e1"][0, i])
            if e1 > SANITY["e1"]:
                return i + 1, (f"its position error |e1| = {e1:.3g} m exceeds the divergence limit of "
                               f"{SANITY['e1']:g} m")
            nu = np.linalg.norm(d["nu"][0, i])
            if nu > SANITY["nu"]:
                return i + 1, (f"its body velocity |nu| = {nu:.3g} exceeds the divergence limit of "
                               f"{SANITY['nu']:g} (m/s and rad/s)")
            tau = d["tau"][0, i]
            if not np.isfinite(tau).all():
                return i + 1, "its controller's force tau is no longer a finite number"
            if not np.isfinite(d["e_v"][0, i]).all():
                return i + 1, "its controller's output e_v is no longer a finite number"
            if "u_cmd" in d and not (np.isfinite(d["u_cmd"][0, i]).all() and np.isfinite(d["residual"][0, i]).all()):
                return i + 1, "the allocation of its quantized command to its actuators is no longer a finite number"
    return 0, "a recorded fleet quantity (a Lyapunov function or an error metric) is no longer finite"
