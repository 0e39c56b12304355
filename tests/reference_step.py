"""The oracle of the fleet step: the monolithic construction.

`MonolithicFleetStep` builds the step of `auvsym.fleet_step.FleetStep` as
one expression of the fleet, from `auvsym.closed_loop.FleetClosedLoop`
(errors, consensus, Lyapunov functions and plant written for the whole
fleet at once) instead of per-agent and per-edge Functions under ``map``.
tests/test_fleet_step.py compares the two bit for bit. It is a reference
for the tests only: no production code uses it. Its jit modes are "off",
"parts" (the SX parts compiled, the controllers run as given) and "chunk"
(with the controllers' `libraries` and a fixed-step integrator).
"""

import casadi as ca

from auvsym.closed_loop import per_agent
from auvsym.fleet_step import FleetStep, _first_flag, out_of_bounds
from auvsym.integrators import FIXED_STEP, INTEGRATOR_OPTIONS
from auvsym.summary import METRICS
from auvsym.toolchain import compile_function, compiler_available

__all__ = ["MonolithicFleetStep"]


class MonolithicFleetStep(FleetStep):
    """The fleet's sampled-data step as one CasADi expression of the fleet
    (same parameters, state, inputs and records as `FleetStep`)."""

    def __init__(self, scenario, controllers=None, controller_label="casadi", dt=None,
                 integrator=None, duration=None, jit=None, libraries=None):
        jit = compiler_available() if jit is None else bool(jit)
        super().__init__(scenario, controllers, controller_label, dt, integrator, duration, jit, libraries)
        if not jit:
            self.jit = "off"
        elif self.libraries and self.integrator in FIXED_STEP:
            self.jit = "chunk"   # the whole chunk in C, linked with the controllers' libraries
        else:
            self.jit = "parts"   # measurements, quantizer, integrator step in C

    def _build_step(self):
        """``ca.Function`` ``fleet_step(z, w) -> (z_next, record)``: `_measure`
        -> the controllers (C or CasADi) -> `_actuate` -> `_plant`."""
        sc, n, S, dt = self.scenario, self.n, self.slices, self.dt
        measure, actuate, plant = self._measure(), self._actuate(), self._plant()
        z, w = ca.MX.sym("z", self.nz), ca.MX.sym("w", self.nw)
        xz, kz = z[S["x"]], z[S["k"]]
        tz = kz * dt
        c_all, cr_all, refs_all, att_z, obs_n, sent = measure(xz, tz, z[S["obs"]], w[6 * n:])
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
        states = self.loop.split(xz)
        flags = [out_of_bounds(x_i, ca.vertcat(tau_i, ev_i), ca.norm_2(e)) for x_i, tau_i, ev_i, e in
                 zip(per_agent(xz, 12, n), taus, evs, per_agent(e1_z, 3, n))]
        counters, extra = self._record_counters(lambda name: z[S[name]], ca.reshape(xz, 12, n), ca.reshape(c_all, 3, n),
                                      ca.reshape(refs_all, 9, n), att_z, ca.reshape(force_z, 6, n),
                                      ca.reshape(ca.vertcat(*taus), 6, n), ca.reshape(q_z, 6, n),
                                      ca.reshape(sent, 3, self.n_edges), scalars[0] + scalars[1], gains)
        z_next = ca.vertcat(plant(xz, force_z), q_z, obs_n, kz + 1, acc_next,
                            _first_flag(z[S["bad"]], kz, ca.mmax(ca.vertcat(*flags))), z[S["params"]], counters)
        parts = {"eta": [eta for eta, _ in states], "nu": [nu for _, nu in states],
                 "tau": taus, "q_tau": per_agent(q_z, 6, n), "e1": per_agent(e1_z, 3, n),
                 "e2": per_agent(e2_z, 3, n), "e_v": evs, "estimate": per_agent(refs_all, 9, n)}
        record = ca.vertcat(tz, *[ca.vertcat(*parts[name]) for name, _ in self.record_fields], scalars, extra)
        return self._functions(z, w, z_next, record)

    def _functions(self, z, w, z_next, record):
        """The step, and its state part alone (``fleet_state_step(z, w) ->
        z_next``, without the records), from the same expressions."""
        self._state_step = ca.Function("fleet_state_step", [z, w], [z_next], ["z", "w"], ["z_next"])
        return ca.Function("fleet_step", [z, w], [z_next, record], ["z", "w"], ["z_next", "record"])

    def _measure(self):
        """SX part before the controllers: measurements, consensus, references,
        observers. ``measure(x, t, obs, wm) -> (c, c_rate, refs, att, obs_next, sent)``,
        `sent` the quantized relative measurement of every directed edge."""
        sc, n, loop = self.scenario, self.n, self.loop
        x, t = ca.SX.sym("x", 12 * n), ca.SX.sym("t")
        obs = ca.SX.sym("obs", self.n_obs)
        wm = ca.SX.sym("wm", 3 * self.n_edges)
        e1, _ = loop.errors(x, t)
        noise, k = [], 0
        for i in range(n):
            noise.append([wm[3 * (k + m):3 * (k + m) + 3] for m in range(len(sc.graph.neighbors(i)))])
            k += len(sc.graph.neighbors(i))
        sent = []
        c, c_rate = loop.consensus(e1, loop.e1_dot(x, t), noise, sent)
        ref, att = loop.reference(t)
        if self.distributed:
            obs_dot, est = self.observers.rhs(obs, ref)
            refs, obs_next = est, obs + self.dt * obs_dot
        else:
            refs, obs_next = [ref] * n, obs
        return self._compiled_part(ca.Function(
            "measure", [x, t, obs, wm],
            [ca.vertcat(*c), ca.vertcat(*c_rate), ca.vertcat(*refs), att, obs_next, ca.vertcat(*sent)]))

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
        q = sc.input.step(tau, q_prev)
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
        if fixed:  # the plugin's own finite elements over the period, one per substep
            opts.update(simplify=True, number_of_finite_elements=self.substeps)
        integ = ca.integrator("plant", self.integrator, {"x": xs, "p": fs, "ode": self.loop.plant(xs, fs)},
                              0.0, self.dt, opts)
        if not fixed:
            return lambda x0, p: integ(x0=x0, p=p)["xf"]
        integ = integ.expand()
        plant_fn = self._compiled_part(ca.Function("plant_step", [xs, fs], [integ(x0=xs, p=fs)["xf"]]))
        return lambda x0, p: plant_fn(x0, p)

    def _compiled_part(self, f):
        """An SX part of the step, compiled in "parts" mode only."""
        return compile_function(f, self._jit_dir()) if self.jit == "parts" else f
