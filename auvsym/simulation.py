"""Sampled-data simulation of the fleet (SPEC section 10).

At each control step ``t_k = k dt`` (zero-order hold):

1. the relative measurements ``e1i - e1j`` (plus measurement noise) pass the
   logarithmic quantizer and form each agent's consensus input;
2. each agent's controller -- the compiled C loaded with ``casadi.external``
   or the CasADi Function -- gives ``tau_i``;
3. each channel passes the hysteresis quantizer (its state carried);
4. the plant of all agents is advanced over ``[t_k, t_k + dt]`` by a CasADi
   ``integrator`` with the quantized force (plus any disturbance) held;
5. the distributed observers, if used, take one Euler step of (19)-(22).

One CasADi step Function of the whole fleet runs with ``mapaccum`` in chunks;
Python only loops over chunks (progress, divergence checks). Running maxima,
switch counts and peak forces are accumulated inside the step, at every step,
so the summary does not depend on what is saved.
"""

import contextlib
import dataclasses
import json
import shutil
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np

from .budget import LONG_RUN_S, estimate_simulation
from .closed_loop import FleetClosedLoop
from .errors import AuvsymError, AuvsymRuntimeError
from .files import atomic_write, json_text, sha256_file
from .kinematics import PITCH_LIMIT
from .observers import ObserverNetwork
from .quantizers import hysteresis_levels, hysteresis_step
from .toolchain import compile_function, compiler_available

__all__ = ["INTEGRATOR_OPTIONS", "FleetSimulator", "SimulationResult", "DivergenceError",
           "RunPlan", "plan", "simulate", "write_outputs", "check_outputs", "METRICS", "OUTPUT_FILES"]

#: Options of each CasADi integrator plugin. ``rk`` and ``collocation`` take
#: one step per control period (dt is small against every time constant the
#: sampled loop can track; see the sampling-period check).
INTEGRATOR_OPTIONS = {
    "rk": {"number_of_finite_elements": 1},
    "collocation": {"number_of_finite_elements": 1, "interpolation_order": 3},
    "cvodes": {"abstol": 1e-10, "reltol": 1e-10},
    "idas": {"abstol": 1e-10, "reltol": 1e-10},
}
#: Below this many steps `simulate` does not compile (the compile would cost more than it saves).
JIT_MIN_STEPS = 60_000
#: Summary metrics (SPEC section 12), in the order of the accumulators.
METRICS = ("position_error_max", "attitude_error_max", "velocity_error_max",
           "formation_error_max", "centroid_error")
#: States beyond these are divergence: |e1_i| (m), |nu_i| (m/s, rad/s).
SANITY = {"e1": 1e4, "nu": 1e3}
#: The files a run writes before ``summary.json``, whose digests it records.
OUTPUT_FILES = ("trajectory.npz", "trajectory.csv")


class DivergenceError(AuvsymRuntimeError):
    """The simulation diverged; ``result`` holds what was simulated."""

    def __init__(self, message, result):
        super().__init__(message)
        self.result = result


@dataclasses.dataclass
class SimulationResult:
    """A simulated run: saved samples, summary, status."""

    scenario: object
    data: dict  #: arrays keyed as in trajectory.npz (t, eta, nu, tau, q_tau, e1, e2, e_v, V3, ...)
    summary: dict
    completed: bool


class FleetSimulator:
    """The fleet's sampled-data step as one CasADi Function.

    Parameters
    ----------
    scenario : auvsym.scenario.Scenario
    controllers : list of ca.Function, optional
        One per agent, interface of SPEC section 6 (default: the CasADi
        controller Functions).
    controller_label : str
        ``"c"`` or ``"casadi"``, recorded in the summary.
    dt, integrator :
        Override the scenario's control period and integrator plugin.
    duration : float, optional
        Horizon, used for the steady-state window (last 10 %).
    jit : bool, optional
        Compile with the system C compiler (default: if one is found). With
        `libraries` (the controllers are ``casadi.external`` of those shared
        libraries) and a fixed-step integrator, the whole chunk loop is
        compiled and linked against them ("chunk"); otherwise only the SX
        parts of the step ("parts"), the controllers running as given.
    libraries : list of str, optional
        Shared libraries that define the external controllers.
    """

    def __init__(self, scenario, controllers=None, controller_label="casadi", dt=None,
                 integrator=None, duration=None, jit=None, libraries=None):
        self.scenario = scenario
        self.n = n = scenario.n
        jit = compiler_available() if jit is None else bool(jit)
        self.libraries = [str(Path(p).resolve()) for p in (libraries or [])]
        self.dt = float(dt if dt is not None else scenario.simulation.dt)
        self.duration = float(duration if duration is not None else scenario.simulation.duration)
        self.integrator = integrator or scenario.simulation.integrator
        if not jit:
            self.jit = "off"
        elif self.libraries and self.integrator in ("rk", "collocation"):
            self.jit = "chunk"   # the whole chunk in C, linked with the controllers' libraries
        else:
            self.jit = "parts"   # measurements, quantizer, integrator step in C
        if self.integrator not in INTEGRATOR_OPTIONS:
            raise AuvsymError(f"--integrator {self.integrator!r}: must be one of "
                              f"{', '.join(INTEGRATOR_OPTIONS)}")
        self.controller_label = controller_label
        self.loop = FleetClosedLoop(scenario, controllers)
        self.distributed = scenario.observer.mode == "distributed"
        self.observers = (ObserverNetwork(scenario.graph, tuple(a.pinned for a in scenario.agents),
                                          scenario.observer.nu) if self.distributed else None)
        self.n_obs = self.observers.state_size if self.distributed else 0
        self.n_edges = sum(len(scenario.graph.neighbors(i)) for i in range(n))
        # state z = [x (12n), q (6n), obs, k, tau_peak (6n), switches (6n), ss maxima (5)]
        sizes = [("x", 12 * n), ("q", 6 * n), ("obs", self.n_obs), ("k", 1), ("tau_peak", 6 * n),
                 ("switches", 6 * n), ("ss", len(METRICS))]
        self.slices, k = {}, 0
        for name, size in sizes:
            self.slices[name] = slice(k, k + size)
            k += size
        self.nz = k
        self.nw = 6 * n + 3 * self.n_edges  # force noise, measurement noise per directed edge
        rec = [("eta", 6), ("nu", 6), ("tau", 6), ("q_tau", 6), ("e1", 3), ("e2", 3), ("e_v", 6)]
        if self.distributed:
            rec.append(("estimate", 9))
        self.record_fields = rec
        self.record_scalars = ("V1", "V2", "V3") + METRICS

    # ----- the step ------------------------------------------------------------
    def step_function(self):
        """``ca.Function`` ``fleet_step(z, w) -> (z_next, record)``."""
        sc, n, loop, dt = self.scenario, self.n, self.loop, self.dt
        S = self.slices
        # --- SX part before the controllers: measurements, consensus, references
        x, t = ca.SX.sym("x", 12 * n), ca.SX.sym("t")
        obs = ca.SX.sym("obs", self.n_obs)
        wm = ca.SX.sym("wm", 3 * self.n_edges)
        e1, e2 = loop.errors(x, t)
        noise, k = [], 0
        for i in range(n):
            noise.append([wm[3 * (k + m):3 * (k + m) + 3] for m in range(len(sc.graph.neighbors(i)))])
            k += len(sc.graph.neighbors(i))
        c, c_rate = loop.consensus(e1, loop.e1_dot(x, t), noise)
        ref, att = loop.reference(t)
        if self.distributed:
            obs_dot, est = self.observers.rhs(obs, ref)
            refs, obs_next = est, obs + dt * obs_dot
        else:
            refs, obs_next = [ref] * n, obs
        pre = self._compiled_part(ca.Function(
            "measure", [x, t, obs, wm], [ca.vertcat(*c), ca.vertcat(*c_rate), ca.vertcat(*refs), att, obs_next]))

        # --- SX part after the controllers: quantizer, accumulators, records
        tau = ca.SX.sym("tau", 6 * n)
        e_v = ca.SX.sym("e_v", 6 * n)
        q_prev, wf = ca.SX.sym("q_prev", 6 * n), ca.SX.sym("wf", 6 * n)
        acc = ca.SX.sym("acc", 12 * n + len(METRICS))
        inp = sc.input
        q = hysteresis_step(tau, q_prev, inp.delta, inp.u_min) if inp.kind == "hysteresis" else tau
        force = q + wf
        if sc.disturbance is not None:
            force = force + ca.repmat(ca.DM(sc.disturbance.force), n, 1)
        tau_peak = ca.fmax(acc[0:6 * n], ca.fabs(tau))
        switches = acc[6 * n:12 * n] + (q != q_prev)
        V = loop.lyapunov(e1, e2, [e_v[6 * i:6 * i + 6] for i in range(n)])
        V1, V2, V3 = V["V1"], V["V2"], V["V3"]
        metrics = ca.vertcat(
            ca.mmax(ca.vertcat(*[ca.norm_2(e) for e in e1])),
            ca.mmax(ca.vertcat(*[ca.norm_2(e) for e in e2])),
            ca.mmax(ca.vertcat(*[ca.norm_2(e_v[6 * i:6 * i + 6]) for i in range(n)])),
            ca.mmax(ca.vertcat(*[ca.norm_2(e1[i] - e1[j]) for i in range(n) for j in range(i + 1, n)]))
            if n > 1 else ca.SX(0),
            ca.norm_2(sum(e1, ca.SX.zeros(3)) / n))
        in_ss = t >= 0.9 * self.duration - 0.5 * dt
        ss = ca.if_else(in_ss, ca.fmax(acc[12 * n:], metrics), acc[12 * n:])
        post = ca.Function("actuate", [x, t, tau, e_v, q_prev, wf, acc],
                           [force, q, ca.vertcat(tau_peak, switches, ss), ca.vertcat(V1, V2, V3, metrics),
                            ca.vertcat(*e1), ca.vertcat(*e2)])
        post = self._compiled_part(post)

        # --- the plant integrator. Fixed-step plugins are unrolled into one SX
        # step ("simplify"), identical to the plugin's own stepping and
        # compilable; adaptive ones (cvodes, idas) run in CasADi.
        xs, fs = ca.SX.sym("xs", 12 * n), ca.SX.sym("fs", 6 * n)
        opts = dict(INTEGRATOR_OPTIONS[self.integrator])
        fixed = self.integrator in ("rk", "collocation")
        if fixed:
            opts["simplify"] = True
        integ = ca.integrator("plant", self.integrator, {"x": xs, "p": fs, "ode": loop.plant(xs, fs)},
                              0.0, dt, opts)
        if fixed:
            integ = integ.expand()
            plant_fn = self._compiled_part(ca.Function("plant_step", [xs, fs], [integ(x0=xs, p=fs)["xf"]]))
            plant = lambda x0, p: {"xf": plant_fn(x0, p)}
        else:
            plant = integ

        # --- MX step: pre -> controllers (C or CasADi) -> post -> integrator
        z, w = ca.MX.sym("z", self.nz), ca.MX.sym("w", self.nw)
        xz, kz = z[S["x"]], z[S["k"]]
        tz = kz * dt
        c_all, cr_all, refs_all, att_z, obs_n = pre(xz, tz, z[S["obs"]], w[6 * n:])
        gains = ca.DM(sc.gains_vector())
        taus, evs = [], []
        for i, f in enumerate(loop.controllers):
            eta_i, nu_i = xz[12 * i:12 * i + 6], xz[12 * i + 6:12 * i + 12]
            tau_i, ev_i, _ = f(eta_i, nu_i, c_all[3 * i:3 * i + 3], cr_all[3 * i:3 * i + 3],
                               refs_all[9 * i:9 * i + 9], att_z, ca.DM(sc.agents[i].offset), gains)
            taus.append(tau_i)
            evs.append(ev_i)
        tau_z, ev_z = ca.vertcat(*taus), ca.vertcat(*evs)
        acc_z = ca.vertcat(z[S["tau_peak"]], z[S["switches"]], z[S["ss"]])
        force_z, q_z, acc_next, scalars, e1_z, e2_z = post(xz, tz, tau_z, ev_z, z[S["q"]], w[0:6 * n], acc_z)
        x_next = plant(x0=xz, p=force_z)["xf"]
        z_next = ca.vertcat(x_next, q_z, obs_n, kz + 1, acc_next)
        parts = {"eta": [xz[12 * i:12 * i + 6] for i in range(n)],
                 "nu": [xz[12 * i + 6:12 * i + 12] for i in range(n)],
                 "tau": taus, "q_tau": [q_z[6 * i:6 * i + 6] for i in range(n)],
                 "e1": [e1_z[3 * i:3 * i + 3] for i in range(n)],
                 "e2": [e2_z[3 * i:3 * i + 3] for i in range(n)], "e_v": evs,
                 "estimate": [refs_all[9 * i:9 * i + 9] for i in range(n)]}
        record = ca.vertcat(tz, *[ca.vertcat(*parts[name]) for name, _ in self.record_fields], scalars)
        return ca.Function("fleet_step", [z, w], [z_next, record], ["z", "w"], ["z_next", "record"])

    #: Directory of the JIT compiler's temporaries (set by `simulate`).
    jit_dir = None

    def _compiled_part(self, f):
        """An SX part of the step, compiled in "parts" mode only."""
        return compile_function(f, self._jit_dir()) if self.jit == "parts" else f

    def _jit_dir(self):
        if self.jit_dir is None:
            raise AuvsymError("FleetSimulator.jit_dir must name a directory for the compiled code")
        return self.jit_dir

    def chunk_runner(self, step, k, compiled=True):
        """`k` steps of `step`: ``(z, w (nw, k)) -> (z after k steps, records (nrec, k))``.

        Compiled in "chunk" mode (when `compiled`); otherwise run by CasADi.
        """
        acc = step.mapaccum("fleet_chunk", k)
        z, w = ca.MX.sym("z", self.nz), ca.MX.sym("w", self.nw, k)
        zs, rec = acc(z, w)
        f = ca.Function(f"fleet_chunk_{k}", [z, w], [zs[:, -1], rec])
        if self.jit == "chunk" and compiled:
            return compile_function(f, self._jit_dir(), self.libraries)
        return f

    def initial_state(self, x0=None):
        """``z(0)``: the scenario's initial poses and velocities (or `x0`),
        quantizer outputs 0, observer estimates at the reference at t = 0."""
        z = np.zeros(self.nz)
        z[self.slices["x"]] = self.loop.initial_state if x0 is None else np.asarray(x0, dtype=float)
        if self.distributed:
            z[self.slices["obs"]] = self.observers.initial_state()
        return z

    def unpack(self, records):
        """Split a (nrec, N) record block into named arrays shaped (N, n, k)."""
        out = {"t": records[0]}
        k = 1
        for name, size in self.record_fields:
            block = records[k:k + size * self.n]
            out[name] = block.T.reshape(-1, self.n, size)
            k += size * self.n
        for name in self.record_scalars:
            out[name] = records[k]
            k += 1
        return out


def simulate(scenario, controllers=None, controller_label="casadi", duration=None, dt=None,
             integrator=None, save_every=None, chunk=2000, x0=None, progress=None, jit=None,
             libraries=None, notify=None):
    """Simulate `scenario` (SPEC section 10).

    Parameters
    ----------
    controllers : list of ca.Function, optional
        One per agent (default: the CasADi Functions). The CLI passes the
        compiled C loaded with ``casadi.external``.
    duration, dt, integrator :
        Override the scenario's ``[simulation]`` values.
    save_every : int, optional
        Keep every k-th step (default: about 100 Hz, ``round(0.01/dt)``).
    chunk : int
        Steps per ``mapaccum`` call.
    x0 : array-like (12 n,), optional
        Initial fleet state instead of the scenario's.
    progress : callable, optional
        ``progress(fraction, t, wall)`` after each chunk.
    jit, libraries :
        See `FleetSimulator`; ``jit=None`` compiles when there is a compiler and
        at least `JIT_MIN_STEPS` steps.
    notify : callable, optional
        ``notify(text)`` for stage messages and the up-front estimate of a
        long run (e.g. to stderr).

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
    run = plan(scenario, duration, dt, save_every, jit, compiled=bool(libraries))
    if run.estimate.seconds > LONG_RUN_S:
        say(f"long run ahead: {run.estimate.describe()}")
    steps, dt, duration, save_every, jit = run.steps, run.dt, run.duration, run.save_every, run.jit
    say(f"building the closed-loop step of {scenario.n} agents")
    with _private_dir("auvsym-jit-") as jit_dir:
        sim = FleetSimulator(scenario, controllers, controller_label, dt, integrator, duration, jit,
                             libraries)
        sim.jit_dir = jit_dir
        return _run(sim, scenario, steps, dt, save_every, chunk, x0, progress)


@dataclasses.dataclass(frozen=True)
class RunPlan:
    """What `simulate` will do, decided before any work (see `plan`)."""

    steps: int
    dt: float  #: s
    duration: float  #: s
    save_every: int
    jit: bool
    estimate: object  #: auvsym.budget.Estimate


def plan(scenario, duration=None, dt=None, save_every=None, jit=None, compiled=False):
    """Resolve a run's settings and estimate its cost, refusing it up front if
    it cannot fit in memory.

    Parameters
    ----------
    compiled : bool
        Whether the chunk loop will be compiled (controllers given as shared
        libraries).

    Returns
    -------
    RunPlan

    Raises
    ------
    auvsym.errors.AuvsymError
        Shorter than one control period.
    auvsym.budget.BudgetError
        More memory than the machine has.
    """
    dt = float(dt if dt is not None else scenario.simulation.dt)
    duration = float(duration if duration is not None else scenario.simulation.duration)
    steps_exact = duration / dt
    if not steps_exact >= 0.5:
        raise AuvsymError(f"duration {duration!r} s is shorter than one control period dt = {dt!r} s")
    save_every = save_every or max(1, int(round(0.01 / dt)))
    if jit is None:  # compiling costs ~2.5 s and saves ~40 us a step: worth it from ~60k steps
        jit = steps_exact >= JIT_MIN_STEPS and compiler_available()
    estimate = estimate_simulation(scenario.n, steps_exact, save_every, bool(jit) and compiled,
                                   key=f"duration {duration:g} s at dt {dt:g} s")
    return RunPlan(int(round(steps_exact)), dt, duration, save_every, bool(jit), estimate)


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
    """The chunk loop of `simulate`."""
    chunk = max(1, min(chunk, steps))
    step = sim.step_function()
    runners = {}
    rng = np.random.default_rng(scenario.disturbance.seed if scenario.disturbance else 0)
    z = sim.initial_state(x0)
    saved, done, start = [], 0, time.perf_counter()
    diverged = None
    while done < steps:
        k = min(chunk, steps - done)
        if k not in runners:
            # only the full chunk size is compiled; a shorter last chunk runs in CasADi
            runners[k] = _BufferedRunner(sim.chunk_runner(step, k, compiled=k == chunk), sim, k)
        z_last, rec = runners[k](z, _noise(rng, scenario, sim, k))
        bad = _first_bad(sim, rec)
        keep = np.arange(done, done + k) % save_every == 0
        if bad is not None:
            keep[bad:] = False
            saved.append(rec[:, keep])
            diverged = (done + bad, rec, bad)
            break
        saved.append(rec[:, keep])
        z = z_last.copy()
        done += k
        if progress:
            progress(done / steps, done * dt, time.perf_counter() - start)
    records = np.hstack(saved) if saved else np.zeros((step.size1_out(1), 0))
    data = sim.unpack(records)
    wall = time.perf_counter() - start
    if diverged is not None:
        k_bad, rec, j = diverged
        agent, what = _diagnose(sim, rec[:, j])
        summary = _summary(sim, data, z, done if done else 0, wall, completed=False)
        summary["diverged"] = {"t": k_bad * dt, "agent": agent, "what": what}
        result = SimulationResult(scenario, data, summary, completed=False)
        who = f"agent {agent}" if agent else "the fleet"
        raise DivergenceError(f"simulation diverged at t = {k_bad * dt:.6g} s, {who}: {what}", result)
    summary = _summary(sim, data, z, steps, wall, completed=True)
    return SimulationResult(scenario, data, summary, completed=True)


class _BufferedRunner:
    """Calls a chunk Function through ``Function.buffer()``: CasADi reads and
    writes NumPy memory directly, no conversion per chunk."""

    def __init__(self, f, sim, k):
        self.buf, self.trigger = f.buffer()
        self.z = np.zeros(sim.nz)
        self.w = np.zeros((k, sim.nw))          # column-major (nw, k)
        self.z_out = np.zeros(sim.nz)
        self.rec = np.zeros((k, f.size1_out(1)))  # column-major (nrec, k)
        self.buf.set_arg(0, memoryview(self.z))
        self.buf.set_arg(1, memoryview(self.w))
        self.buf.set_res(0, memoryview(self.z_out))
        self.buf.set_res(1, memoryview(self.rec))

    def __call__(self, z, w):
        self.z[:] = z
        self.w[:] = w.T
        self.trigger()
        return self.z_out, self.rec.T


def _noise(rng, scenario, sim, k):
    """Disturbance noise for k steps, (nw, k): force noise then measurement noise."""
    dist = scenario.disturbance
    if dist is None:
        return np.zeros((sim.nw, k))
    # one draw of (k, nw): step after step, so the stream does not depend on the chunking
    bound = np.r_[np.tile(dist.noise_bound, sim.n), np.full(sim.nw - 6 * sim.n, dist.measurement_noise)]
    return (rng.uniform(-1, 1, (k, sim.nw)) * bound).T


def _first_bad(sim, rec):
    """Index of the first record beyond the sanity bounds, or None."""
    d = sim.unpack(rec)
    with np.errstate(over="ignore", invalid="ignore"):  # diverged states overflow the norms
        bad = ~np.isfinite(rec).all(axis=0)
        bad |= (np.linalg.norm(d["e1"], axis=2) > SANITY["e1"]).any(axis=1)
        bad |= (np.linalg.norm(d["nu"], axis=2) > SANITY["nu"]).any(axis=1)
        bad |= (np.abs(d["eta"][:, :, 4]) >= PITCH_LIMIT).any(axis=1)
    idx = np.flatnonzero(bad)
    return int(idx[0]) if idx.size else None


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
    return 0, "a recorded fleet quantity (a Lyapunov function or an error metric) is no longer finite"


def _summary(sim, data, z, steps, wall, completed):
    n, S = sim.n, sim.slices
    final = {name: float(data[name][-1]) if data["t"].size else float("nan") for name in METRICS}
    sc = sim.scenario
    centroid_literal = (float(np.linalg.norm(np.mean(data["eta"][-1, :, 0:3], axis=0)
                                             - sc.reference.evaluate(data["t"][-1])[0][0, 0:3]))
                        if data["t"].size else float("nan"))
    return {
        "scenario": sc.name, "scenario_digest": sc.digest, "completed": completed,
        "steps": int(steps), "dt": sim.dt, "duration": steps * sim.dt, "integrator": sim.integrator,
        "controller": sim.controller_label, "jit": sim.jit, "wall_time_s": wall,
        "saved_samples": int(data["t"].size),
        "final": final,
        "steady_state": dict(zip(METRICS, (float(v) for v in z[S["ss"]]))),
        "steady_state_window": [0.9 * sim.duration, sim.duration],
        "centroid_offset_literal": centroid_literal,
        "tau_peak": z[S["tau_peak"]].reshape(n, 6).tolist(),
        "switches": z[S["switches"]].reshape(n, 6).astype(int).tolist(),
        "levels_used": _levels_used(sc, z[S["tau_peak"]].reshape(n, 6)),
    }


def _levels_used(scenario, tau_peak):
    """Remark 4: positive hysteresis levels reachable with |tau_k| <= peak, (n, 6)."""
    inp = scenario.input
    if inp.kind != "hysteresis":
        return None
    return [[int(hysteresis_levels(inp.delta, inp.u_min, float(v)).size) for v in row] for row in tau_peak]


def write_outputs(result, out_dir):
    """Write ``trajectory.npz``, ``trajectory.csv`` and ``summary.json``.

    Each file is written atomically (`auvsym.files.atomic_write`), and
    ``summary.json`` last, holding the SHA-256 of the files it vouches for
    (``"files"``): a run that fails leaves no summary, and a summary next to
    files of another run is detected by `check_outputs`. The caller holds the
    directory's lock (`auvsym.files.output_dir`).

    Raises
    ------
    auvsym.errors.AuvsymRuntimeError
        Writing failed (disk full, read-only directory); no summary is left.
    """
    out = Path(out_dir)
    (out / "summary.json").unlink(missing_ok=True)  # it must never describe the new files
    data = result.data
    atomic_write(out / "trajectory.npz", lambda f: np.savez_compressed(f, **data))
    cols, blocks = ["t"], [data["t"][:, None]]
    for name in [k for k in data if k != "t"]:
        arr = data[name]
        if arr.ndim == 1:
            cols.append(name)
            blocks.append(arr[:, None])
        else:
            cols += [f"{name}_{i + 1}_{c}" for i in range(arr.shape[1]) for c in range(arr.shape[2])]
            blocks.append(arr.reshape(arr.shape[0], -1))
    atomic_write(out / "trajectory.csv",
                 lambda f: np.savetxt(f, np.hstack(blocks), delimiter=",", header=",".join(cols),
                                      comments="", fmt="%.10g"))
    result.summary["files"] = {name: sha256_file(out / name) for name in OUTPUT_FILES}
    atomic_write(out / "summary.json", json_text(result.summary))
    return out


def check_outputs(out_dir):
    """Check that a run directory's files are the ones its summary vouches for.

    Returns
    -------
    list of str
        Problems found (empty: ``summary.json`` exists, says the run
        completed, and every file it lists has the recorded SHA-256).
    """
    out = Path(out_dir)
    try:
        summary = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError) as exc:
        return [f"{out / 'summary.json'}: unreadable ({exc})"]
    problems = [] if summary.get("completed") else ["summary.json: the run did not complete"]
    files = summary.get("files") or {}
    for name in OUTPUT_FILES:
        if name not in files:
            problems.append(f"summary.json records no digest of {name}")
        elif not (out / name).is_file():
            problems.append(f"{name}: missing")
        elif sha256_file(out / name) != files[name]:
            problems.append(f"{name}: not the file this summary describes (SHA-256 differs)")
    return problems
