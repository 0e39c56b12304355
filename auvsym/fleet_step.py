"""The sampled-data step of the fleet as one CasADi Function (SPEC section 10).

At each control step ``t_k = k dt`` (zero-order hold):

1. the relative measurements ``e1i - e1j`` (plus measurement noise) pass the
   logarithmic quantizer and form each agent's consensus input (``measure``);
2. each agent's controller -- the compiled C loaded with ``casadi.external``
   or the CasADi Function -- gives ``tau_i``;
3. each channel passes the hysteresis quantizer, its state carried; running
   maxima, switch counts, peak forces and the records are formed
   (``actuate``);
4. the plant of all agents is advanced over ``[t_k, t_k + dt]`` by a CasADi
   ``integrator`` with the quantized force (plus any disturbance) held;
5. the distributed observers, if used, take one Euler step of (19)-(22).

`FleetStep` assembles the step and its ``mapaccum`` chunks; running them is
`auvsym.simulation`'s job.
"""

import shutil
import tempfile
import weakref
from pathlib import Path

import casadi as ca
import numpy as np

from .closed_loop import FleetClosedLoop, per_agent
from .errors import AuvsymError
from .integrators import FIXED_STEP, INTEGRATOR_OPTIONS
from .observers import ObserverNetwork
from .quantizers import hysteresis_step
from .summary import METRICS
from .toolchain import compile_function, compiler_available

__all__ = ["FleetStep"]


class FleetStep:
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
        elif self.libraries and self.integrator in FIXED_STEP:
            self.jit = "chunk"   # the whole chunk in C, linked with the controllers' libraries
        else:
            self.jit = "parts"   # measurements, quantizer, integrator step in C
        if self.integrator not in INTEGRATOR_OPTIONS:
            raise AuvsymError(f"integrator {self.integrator!r}: must be one of "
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
        """``ca.Function`` ``fleet_step(z, w) -> (z_next, record)``: `_measure`
        -> the controllers (C or CasADi) -> `_actuate` -> `_plant`."""
        sc, n, S, dt = self.scenario, self.n, self.slices, self.dt
        measure, actuate, plant = self._measure(), self._actuate(), self._plant()
        z, w = ca.MX.sym("z", self.nz), ca.MX.sym("w", self.nw)
        xz, kz = z[S["x"]], z[S["k"]]
        tz = kz * dt
        c_all, cr_all, refs_all, att_z, obs_n = measure(xz, tz, z[S["obs"]], w[6 * n:])
        gains = ca.DM(sc.gains_vector())
        taus, evs = [], []
        inputs = zip(self.loop.controllers, self.loop.split(xz), per_agent(c_all, 3, n), per_agent(cr_all, 3, n),
                     per_agent(refs_all, 9, n), sc.agents)
        for f, (eta_i, nu_i), c_i, cr_i, ref_i, agent in inputs:
            tau_i, ev_i, _ = f(eta_i, nu_i, c_i, cr_i, ref_i, att_z, ca.DM(agent.offset), gains)
            taus.append(tau_i)
            evs.append(ev_i)
        acc_z = ca.vertcat(z[S["tau_peak"]], z[S["switches"]], z[S["ss"]])
        force_z, q_z, acc_next, scalars, e1_z, e2_z = actuate(xz, tz, ca.vertcat(*taus), ca.vertcat(*evs),
                                                             z[S["q"]], w[0:6 * n], acc_z)
        z_next = ca.vertcat(plant(xz, force_z), q_z, obs_n, kz + 1, acc_next)
        states = self.loop.split(xz)
        parts = {"eta": [eta for eta, _ in states], "nu": [nu for _, nu in states],
                 "tau": taus, "q_tau": per_agent(q_z, 6, n), "e1": per_agent(e1_z, 3, n),
                 "e2": per_agent(e2_z, 3, n), "e_v": evs, "estimate": per_agent(refs_all, 9, n)}
        record = ca.vertcat(tz, *[ca.vertcat(*parts[name]) for name, _ in self.record_fields], scalars)
        return ca.Function("fleet_step", [z, w], [z_next, record], ["z", "w"], ["z_next", "record"])

    def _measure(self):
        """SX part before the controllers: measurements, consensus, references,
        observers. ``measure(x, t, obs, wm) -> (c, c_rate, refs, att, obs_next)``."""
        sc, n, loop = self.scenario, self.n, self.loop
        x, t = ca.SX.sym("x", 12 * n), ca.SX.sym("t")
        obs = ca.SX.sym("obs", self.n_obs)
        wm = ca.SX.sym("wm", 3 * self.n_edges)
        e1, _ = loop.errors(x, t)
        noise, k = [], 0
        for i in range(n):
            noise.append([wm[3 * (k + m):3 * (k + m) + 3] for m in range(len(sc.graph.neighbors(i)))])
            k += len(sc.graph.neighbors(i))
        c, c_rate = loop.consensus(e1, loop.e1_dot(x, t), noise)
        ref, att = loop.reference(t)
        if self.distributed:
            obs_dot, est = self.observers.rhs(obs, ref)
            refs, obs_next = est, obs + self.dt * obs_dot
        else:
            refs, obs_next = [ref] * n, obs
        return self._compiled_part(ca.Function(
            "measure", [x, t, obs, wm], [ca.vertcat(*c), ca.vertcat(*c_rate), ca.vertcat(*refs), att, obs_next]))

    def _actuate(self):
        """SX part after the controllers: hysteresis quantizer, applied force,
        accumulators and records. ``actuate(x, t, tau, e_v, q_prev, wf, acc)
        -> (force, q, acc_next, scalars, e1, e2)``."""
        sc, n, loop = self.scenario, self.n, self.loop
        x, t = ca.SX.sym("x", 12 * n), ca.SX.sym("t")
        e1, e2 = loop.errors(x, t)
        tau, e_v = ca.SX.sym("tau", 6 * n), ca.SX.sym("e_v", 6 * n)
        q_prev, wf = ca.SX.sym("q_prev", 6 * n), ca.SX.sym("wf", 6 * n)
        acc = ca.SX.sym("acc", 12 * n + len(METRICS))
        inp = sc.input
        q = hysteresis_step(tau, q_prev, inp.delta, inp.u_min) if inp.kind == "hysteresis" else tau
        force = q + wf
        if sc.disturbance is not None:
            force = force + ca.repmat(ca.DM(sc.disturbance.force), n, 1)
        tau_peak = ca.fmax(acc[0:6 * n], ca.fabs(tau))
        switches = acc[6 * n:12 * n] + (q != q_prev)
        V = loop.lyapunov(e1, e2, per_agent(e_v, 6, n))
        metrics = ca.vertcat(
            ca.mmax(ca.vertcat(*[ca.norm_2(e) for e in e1])),
            ca.mmax(ca.vertcat(*[ca.norm_2(e) for e in e2])),
            ca.mmax(ca.vertcat(*[ca.norm_2(e) for e in per_agent(e_v, 6, n)])),
            ca.mmax(ca.vertcat(*[ca.norm_2(e1[i] - e1[j]) for i in range(n) for j in range(i + 1, n)]))
            if n > 1 else ca.SX(0),
            ca.norm_2(sum(e1, ca.SX.zeros(3)) / n))
        in_ss = t >= 0.9 * self.duration - 0.5 * self.dt
        ss = ca.if_else(in_ss, ca.fmax(acc[12 * n:], metrics), acc[12 * n:])
        return self._compiled_part(ca.Function(
            "actuate", [x, t, tau, e_v, q_prev, wf, acc],
            [force, q, ca.vertcat(tau_peak, switches, ss), ca.vertcat(V["V1"], V["V2"], V["V3"], metrics),
             ca.vertcat(*e1), ca.vertcat(*e2)]))

    def _plant(self):
        """The plant over one period: ``plant(x, force) -> x_next``. Fixed-step
        plugins are unrolled into one SX step ("simplify"), identical to the
        plugin's own stepping and compilable; adaptive ones (cvodes, idas) run
        in CasADi."""
        xs, fs = ca.SX.sym("xs", 12 * self.n), ca.SX.sym("fs", 6 * self.n)
        opts = dict(INTEGRATOR_OPTIONS[self.integrator])
        fixed = self.integrator in FIXED_STEP
        if fixed:
            opts["simplify"] = True
        integ = ca.integrator("plant", self.integrator, {"x": xs, "p": fs, "ode": self.loop.plant(xs, fs)},
                              0.0, self.dt, opts)
        if not fixed:
            return lambda x0, p: integ(x0=x0, p=p)["xf"]
        integ = integ.expand()
        plant_fn = self._compiled_part(ca.Function("plant_step", [xs, fs], [integ(x0=xs, p=fs)["xf"]]))
        return lambda x0, p: plant_fn(x0, p)

    #: Directory of the compiled parts and their temporaries.
    jit_dir = None

    def _compiled_part(self, f):
        """An SX part of the step, compiled in "parts" mode only."""
        return compile_function(f, self._jit_dir()) if self.jit == "parts" else f

    def _jit_dir(self):
        """Where compiled parts go: `jit_dir` if set (`simulate` sets one and
        removes it), else a private directory removed with this object."""
        if self.jit_dir is None:
            self.jit_dir = tempfile.mkdtemp(prefix="auvsym-jit-")
            weakref.finalize(self, shutil.rmtree, self.jit_dir, True)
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
