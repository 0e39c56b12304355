"""The sampled-data step of the fleet as CasADi Functions (SPEC section 10).

At each control step ``t_k = k dt`` (zero-order hold):

1. the relative measurements ``e1i - e1j`` (plus measurement noise) pass the
   measurement quantizer and form each agent's consensus input;
2. each agent's controller -- the compiled C loaded with ``casadi.external``
   or the CasADi Function -- gives ``tau_i``;
3. each channel passes the input quantizer, its state carried, and becomes
   the applied force (`auvsym.closed_loop.applied_force`, where the actuator
   layer goes); running maxima, switch counts and peak forces are formed;
4. the plant of all agents is advanced over ``[t_k, t_k + dt]`` by a CasADi
   ``integrator`` with the force held;
5. the distributed observers, if used, take one Euler step of (19)-(22).

`FleetStep` composes the closed loop's per-agent and per-edge primitives
(`auvsym.closed_loop`) into Functions applied under ``map`` (its code does
not grow with the fleet), in two parts: the dynamics (1-5, which the next
state depends on) and the record (the Lyapunov functions, metrics, load
counters, V3's accounting and the saved records, which read the dynamics'
output and feed nothing back), so that a run can put them on two cores.
The state's layout is `auvsym.state_layout`'s; the chunks of many steps are
built with `auvsym.chaining`; running them is `auvsym.simulation`'s job.
"""

import functools
import shutil
import tempfile
import weakref
from pathlib import Path

import casadi as ca
import numpy as np

from .chaining import apply_grouped, chain
from .chaining import blocks as in_blocks
from .closed_loop import (FleetClosedLoop, agent_e1_dot, agent_errors, agent_lyapunov_terms,
                          applied_force, edge_terms)
from .control_law import GAIN
from .kinematics import PITCH_LIMIT
from .integrators import FIXED_STEP, INTEGRATOR_OPTIONS
from .links import LINK_SIZE, code, initial_link_state, link_step, opportunity
from .plant_integration import agent_rhs_function, plant_step
from .run_plan import JitMode, check_integrator, jit_mode
from . import channel_load, lyapunov_jumps
from .actuation import actuator_layers, padded_size
from .observers import ObserverNetwork
from .quantizers import HYSTERESIS_CONSTANTS, LOG_CONSTANTS
from .state_layout import PARAMS_BAND, PARAMS_GAINS, StateLayout
from .summary import METRICS, steady_state_start
from .toolchain import compile_function, compile_functions, compiler_available

__all__ = ["FleetStep", "SANITY", "PAIRWISE_MAX", "out_of_bounds"]

_DBL_MAX = float(np.finfo(float).max)
#: States beyond these are divergence: |e1_i| (m), |nu_i| (m/s, rad/s).
SANITY = {"e1": 1e4, "nu": 1e3}

#: Largest fleet whose pairwise formation error (eq. 4) is evaluated at every
#: step; beyond it (n (n - 1) / 2 pairs a step) it is evaluated on the saved
#: samples only (`FleetStep.formation_every_step`).
PAIRWISE_MAX = 64


def out_of_bounds(x, u, e1_norm):
    """1 where an agent's state left the `SANITY` bounds (a non-finite pose or
    velocity, a non-finite controller output `u` = ``(tau, e_v)``,
    ``|e1| > SANITY["e1"]``, ``|nu| > SANITY["nu"]``, or ``|pitch| >=
    PITCH_LIMIT``), else 0: the divergence test of `auvsym.simulation`,
    evaluated inside the step at every step."""
    # a NaN or an infinity anywhere makes the sum NaN or infinite, and then
    # |sum| <= DBL_MAX false: a comparison CasADi cannot fold (x - x == 0 it
    # folds to the constant 1, which would never flag a NaN)
    return ca.logic_or(ca.logic_or(_not_finite_sum(ca.sum1(x) + ca.sum1(u)), e1_norm > SANITY["e1"]),
                       ca.logic_or(ca.norm_2(x[6:12]) > SANITY["nu"], ca.fabs(x[4]) >= PITCH_LIMIT))


class FleetStep:
    """The fleet's sampled-data step, built from per-agent and per-edge SX
    Functions applied with ``map(..., "serial")``.

    The generated code is a loop: its size and compile time do not grow with
    the fleet. Only the graph's own data (edge index lists, the sparse
    incidence) grows with it. Agents are grouped by vehicle content; each
    group's controller and plant are mapped over its agents; the distributed
    observers are mapped over the edges
    (`auvsym.observers.ObserverNetwork.mapped_rhs`).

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
        a fixed-step integrator the whole chunk loop is compiled
        (`auvsym.run_plan.JitMode` ``CHUNK``), linked against `libraries`
        when the controllers are ``casadi.external`` of them; otherwise the
        step runs in CasADi (``OFF``).
    libraries : list of str, optional
        Shared libraries that define the external controllers.
    allocations : dict, optional
        ``{vehicle digest: ca.Function}``: the exported controllers'
        allocations (`auvsym.actuation.ActuatorLayer.allocation_export`,
        the compiled C loaded with ``casadi.external`` from `libraries`)
        under ``[actuation] model = "vehicle"``; a vehicle without one
        allocates with the CasADi Function.
    """

    def __init__(self, scenario, controllers=None, controller_label="casadi", dt=None,
                 integrator=None, duration=None, jit=None, libraries=None, allocations=None):
        self.scenario = scenario
        self.n = n = scenario.n
        jit = compiler_available() if jit is None else bool(jit)
        self.libraries = [str(Path(p).resolve()) for p in (libraries or [])]
        self.dt = float(dt if dt is not None else scenario.simulation.dt)
        self.duration = float(duration if duration is not None else scenario.simulation.duration)
        self.integrator = integrator or scenario.simulation.integrator
        check_integrator(self.integrator)
        #: fixed plant steps per control period (`auvsym.plant_integration`); None under an adaptive plugin
        self.substeps = scenario.simulation.plant_substeps(self.dt) if self.integrator in FIXED_STEP else None
        self.jit = jit_mode(jit, self.integrator)  # the whole chunk, with or without C controllers
        self.controller_label = controller_label
        self.loop = FleetClosedLoop(scenario, controllers)
        self.distributed = scenario.observer.distributed
        self.observers = (ObserverNetwork(scenario.graph, tuple(a.pinned for a in scenario.agents),
                                          scenario.observer.nu) if self.distributed else None)
        self.n_obs = self.observers.state_size if self.distributed else 0
        # directed edges agent after agent, its neighbours in order: (i, j, a_ij), i receiving from j
        self.edges = list(scenario.graph.directed_edges)
        self.n_edges = m = len(self.edges)
        #: the offsets d_i as a (3, n) matrix
        self.offsets = ca.DM(np.array([a.offset for a in scenario.agents]).T.reshape(3, n))
        self.formation_every_step = n <= PAIRWISE_MAX
        # the links' counters exist under a quantizer of the measurements
        #: the actuator layer of each vehicle (`auvsym.actuation`), none under ideal actuation
        self.layers = actuator_layers(scenario)
        self.n_act = padded_size(scenario)
        self.allocations = dict(allocations or {})
        #: "c" where every vehicle's allocation is the compiled C, else "casadi" (None: ideal actuation)
        self.allocation_label = (None if not self.layers else
                                 "c" if set(self.layers) <= set(self.allocations) else "casadi")
        #: the links (`auvsym.links`): a state per directed edge unless ideal
        self.links = scenario.links
        self.n_links = 0 if self.links.ideal else m
        self.layout = lay = StateLayout(n, self.n_obs, m, m if self.loop.quantized else 0, self.distributed,
                                        self.n_act, LINK_SIZE * self.n_links)
        self.slices, self.nz, self.nu, self.u_slices = lay.slices, lay.nz, lay.nu, lay.u_slices
        self.dynamics_slices, self.record_slices, self.nzd, self.nzr = (lay.dynamics_slices, lay.record_slices,
                                                                         lay.nzd, lay.nzr)
        self.nw = 6 * n + 3 * m + self.n_links  # force noise, measurement noise per directed edge, loss draws
        rec = [("eta", 6), ("nu", 6), ("tau", 6), ("q_tau", 6), ("e1", 3), ("e2", 3), ("e_v", 6)]
        if self.distributed:
            rec.append(("estimate", 9))
        if self.n_act:
            rec += [("u_cmd", self.n_act), ("u", self.n_act), ("saturated", self.n_act), ("force", 6),
                    ("residual", 1)]
        self.record_fields = rec
        #: V3_jump_total and V3_jumps: the sum and the number of V3's jumps up to the sample
        self.record_scalars = ("V1", "V2", "V3") + METRICS + ("V3_jump_total", "V3_jumps")

    # ----- per-agent and per-edge Functions ---------------------------------------
    def _agent_errors(self):
        """``errors(x_i, ref, att, d_i) -> (e1_i, e2_i, e1_dot_i)``, eqs. (12)-(13).

        Under the logarithmic quantizer the consensus rate is 0 and ``e1_dot``
        is not used: the third output is then ``e1`` again, and the rotation
        it would cost (three sines and cosines an agent a step) is not formed."""
        x, d = ca.SX.sym("x", 12), ca.SX.sym("d", 3)
        ref, att = ca.SX.sym("ref", 9), ca.SX.sym("att", 9)
        eta, nu = x[0:6], x[6:12]
        e1, e2 = agent_errors(eta, ref, att, d)
        e1_dot = e1 if self.loop.quantized else agent_e1_dot(eta, nu, ref)
        return ca.Function("agent_errors", [x, ref, att, d], [e1, e2, e1_dot])

    def _edge(self):
        """``edge(e1_i, e1_j, w, e1dot_i, e1dot_j, a, quantizer) -> (a Q(e1_i - e1_j + w),
        a (e1dot_i - e1dot_j), Q(e1_i - e1_j + w))`` for one directed edge (eq. 23),
        `quantizer` its parameters ``(sigma, u0, log_constants...)`` (`auvsym.state_layout.PARAMS`)."""
        loop = self.loop
        ei, ej, w, di, dj = (ca.SX.sym(s, 3) for s in ("ei", "ej", "w", "di", "dj"))
        a, quantizer = ca.SX.sym("a"), ca.SX.sym("quantizer", 2 + len(LOG_CONSTANTS))
        sigma, u0, *constants = ca.vertsplit(quantizer)
        quantize = lambda u: self.scenario.measurement.symbolic(u, sigma, u0, constants)  # noqa: E731
        term, rate, sent = edge_terms(ei, ej, a, quantize, w, *(() if loop.quantized else (di, dj)))
        return ca.Function("edge", [ei, ej, w, di, dj, a, quantizer],
                           [term, ca.SX.zeros(3) if rate is None else rate, sent])

    def _actuation(self):
        """``actuation(tau_i, q_prev_i, wf_i, peak_i, sw_i, delta, u_min, constants) -> (force_i, q_i,
        peak_i, sw_i)``, the quantizer's parameters inputs (`auvsym.state_layout.PARAMS`).

        The input quantizer's ``lazy_step``
        (`auvsym.quantizers.InputQuantizer.lazy_step`: under the hysteresis
        quantizer a new level is computed only on the channels that leave
        their band, bit for bit its step), then the applied force
        (`auvsym.closed_loop.applied_force`, where the actuator layer goes)."""
        sc = self.scenario
        tau, q, q_prev, wf, peak, sw = (ca.SX.sym(s, 6) for s in ("tau", "q", "q_prev", "wf", "peak", "sw"))
        force = applied_force(q, wf, sc.disturbance)
        post = ca.Function("actuation_post", [tau, q, q_prev, wf, peak, sw],
                           [force, q, ca.fmax(peak, ca.fabs(tau)), sw + (q != q_prev)])
        Tau, Q_prev, Wf, Peak, Sw = (ca.MX.sym(s, 6) for s in ("tau", "q_prev", "wf", "peak", "sw"))
        Delta, U_min, Band = ca.MX.sym("delta"), ca.MX.sym("u_min"), ca.MX.sym("band", len(HYSTERESIS_CONSTANTS))
        Q = sc.input.lazy_step(Tau, Q_prev, Delta, U_min, Band)
        return ca.Function("actuation", [Tau, Q_prev, Wf, Peak, Sw, Delta, U_min, Band],
                           post(Tau, Q, Q_prev, Wf, Peak, Sw))

    def _actuators(self, X, Q, Wf, zd):
        """The actuator layer of every agent (`auvsym.actuation`): each
        vehicle's ``actuator_step`` mapped over its agents, then the applied
        force (`auvsym.closed_loop.applied_force`, the force noise `Wf` and
        the disturbance added) and the saturation counters. Returns the
        pieces of the next state (``act``, ``sat_count``, ``sat_run``,
        ``sat_longest``, ``residual_max``, ``unconverged``), of ``u``
        (``u_cmd``, ``u_act``, ``saturated``, ``residual``) and ``force`` (6, n)."""
        n, M, D = self.n, self.n_act, self.dynamics_slices
        agents = lambda name: ca.reshape(zd[D[name]], M, n)  # noqa: E731
        F, U_cmd, U, Res, Sat, Conv = self._group_apply(
            lambda v: self.layers[v.digest].step_function(self.dt, M, self.allocations.get(v.digest)),
            [X[6:12, :], Q, agents("act")])
        f, wf = ca.SX.sym("f", 6), ca.SX.sym("wf", 6)
        applied = ca.Function("agent_applied_force", [f, wf], [applied_force(f, wf, self.scenario.disturbance)])
        sat, count, run, longest = (ca.SX.sym(v, M) for v in ("sat", "count", "run", "longest"))
        res, res_max, conv, bad = (ca.SX.sym(v) for v in ("res", "res_max", "conv", "bad"))
        run_next = (run + 1) * sat
        counters = ca.Function("actuator_counters", [sat, count, run, longest, res, res_max, conv, bad],
                               [count + sat, run_next, ca.fmax(longest, run_next), ca.fmax(res_max, res),
                                bad + (1 - conv)]).map(n, "serial")
        count, run, longest, res_max, bad = counters(Sat, agents("sat_count"), agents("sat_run"),
                                                     agents("sat_longest"), Res,
                                                     ca.reshape(zd[D["residual_max"]], 1, n), Conv,
                                                     ca.reshape(zd[D["unconverged"]], 1, n))
        out = {"force": applied.map(n, "serial")(F, Wf), "act": U, "sat_count": count, "sat_run": run,
               "sat_longest": longest, "residual_max": res_max, "unconverged": bad,
               "u_cmd": U_cmd, "u_act": U, "saturated": Sat, "residual": Res}
        return {k: (v if k == "force" else ca.vec(v)) for k, v in out.items()}

    def _agent_plant(self, vehicle):
        """One agent's plant over one period: ``plant(x_i, force_i) -> x_i_next``
        (`auvsym.plant_integration.plant_step`, `substeps` fixed steps)."""
        return plant_step(vehicle, self.dt, self.integrator, self.substeps)

    def _plant_all(self, X, Force):
        """The fleet's states after one period, (12, n). Fixed-step plugins step
        each agent (the same arithmetic as one fleet step: the agents are
        decoupled); adaptive ones integrate the fleet at once, as their error
        control is over the whole state."""
        if self.integrator in FIXED_STEP:
            return self._group_apply(self._agent_plant, [X, Force])[0]
        xs, fs = ca.MX.sym("xs", 12 * self.n), ca.MX.sym("fs", 6 * self.n)
        rhs = self._group_apply(agent_rhs_function, [ca.reshape(xs, 12, self.n), ca.reshape(fs, 6, self.n)])[0]
        integ = ca.integrator("plant", self.integrator, {"x": xs, "p": fs, "ode": ca.vec(rhs)}, 0.0, self.dt,
                              dict(INTEGRATOR_OPTIONS[self.integrator]))
        return ca.reshape(integ(x0=ca.vec(X), p=ca.vec(Force))["xf"], 12, self.n)

    def _agent_norms(self, vehicle):
        """``norms(e1_i, e2_i, e_v_i) -> (|e1_i|, |e2_i|, |e_v_i|, e2_i.e2_i, e_v_i^T M e_v_i)``."""
        e1, e2, ev = ca.SX.sym("e1", 3), ca.SX.sym("e2", 3), ca.SX.sym("ev", 6)
        return ca.Function("agent_norms", [e1, e2, ev],
                           [ca.norm_2(e1), ca.norm_2(e2), ca.norm_2(ev), *agent_lyapunov_terms(e2, ev, vehicle.M)])

    # ----- the step: its dynamics and its record -----------------------------------------
    def _dynamics(self):
        """``fleet_dynamics(zd, w) -> (zd_next, u)``: the part of the step the
        next state of the motion depends on (measurements, consensus,
        observers, controllers, quantizers, plant, the divergence test), `zd`
        the `DYNAMICS` slices of the state; `u` what the record reads of the
        step (laid out by `u_slices`)."""
        sc, n, dt = self.scenario, self.n, self.dt
        D = self.dynamics_slices
        zd, w = ca.MX.sym("zd", self.nzd), ca.MX.sym("w", self.nw)
        X, k = ca.reshape(zd[D["x"]], 12, n), zd[D["k"]]
        # the shared reference as (9, n) once (a map would repeat a shared input at each call)
        ref1, att1 = sc.reference.function(k * dt)
        ref, att = (ca.densify(ca.repmat(v, 1, n)) for v in (ref1, att1))
        E1, _, E1dot = self._agent_errors().map(n, "serial")(X, ref, att, self.offsets)
        # the parameters as consecutive pieces of the state (`auvsym.state_layout.PARAMS`), each read in place
        p = zd[D["params"]]
        gains, quantizer, band = p[0:PARAMS_GAINS], p[PARAMS_GAINS:PARAMS_BAND], p[PARAMS_BAND:]
        m = len(self.edges)
        C, Crate, sent = self._consensus(E1, E1dot, ca.reshape(w[6 * n:6 * n + 3 * m], 3, m), quantizer)
        links_next = zd[D["links"]]
        if self.n_links:  # the consensus of the messages the receivers hold (`auvsym.links`)
            links_next, C = self._linked(zd[D["links"]], sent, X, k, w[6 * n + 3 * m:])
            Crate = ca.MX.zeros(3, n)
        obs_next, refs = zd[D["obs"]], ref
        if self.distributed:  # each controller gets its own estimates (19)-(22); one Euler step
            obs_dot, refs = self.observers.mapped_rhs(zd[D["obs"]], ref1)
            obs_next = zd[D["obs"]] + dt * obs_dot
        Tau, Ev = self._control(X, C, Crate, refs, att, gains)
        six = lambda v: ca.reshape(v, 6, n)  # noqa: E731
        Force, Q, Peak, Sw = self._actuation().map(n, "serial")(Tau, six(zd[D["q"]]), six(w[0:6 * n]),
                                                                six(zd[D["tau_peak"]]), six(zd[D["switches"]]),
                                                                gains[GAIN["delta"]], gains[GAIN["tau_min"]], band)
        act = self._actuators(X, Q, six(w[0:6 * n]), zd) if self.n_act else {}
        Force = act.get("force", Force)
        X_next = self._plant_all(X, Force)
        e1 = ca.SX.sym("e1", 3)
        # |e1_i| as the record's `_agent_norms` forms it (the same expression, the same bits)
        e1_norm = ca.Function("agent_e1_norm", [e1], [ca.norm_2(e1)]).map(n, "serial")(E1)
        flag = ca.mmax(self._sanity().map(n, "serial")(X, ca.vertcat(Tau, Ev), e1_norm))
        if self.n_act:  # a non-finite allocation is divergence too (its commands are clipped into the box)
            flag = ca.fmax(flag, _not_finite(ca.vertcat(act["u_cmd"], act["residual"])))
        zd_next = ca.vertcat(ca.vec(X_next), ca.vec(Q), obs_next, k + 1, ca.vec(Peak), ca.vec(Sw),
                             _first_flag(zd[D["bad"]], k, flag), zd[D["params"]],
                             *[act[name] for name in ("act", "sat_count", "sat_run", "sat_longest", "residual_max",
                                                      "unconverged") if self.n_act], links_next)
        u = {"k": k, "x": ca.vec(X), "q_prev": zd[D["q"]], "c": ca.vec(C),
             "refs": ca.vec(refs) if self.distributed else ca.MX(0, 1),
             "force": ca.vec(Force), "tau": ca.vec(Tau), "q": ca.vec(Q), "sent": ca.vec(sent), "e_v": ca.vec(Ev),
             "gains": gains, **{name: act.get(name, ca.MX(0, 1)) for name in ("u_cmd", "u_act", "saturated",
                                                                              "residual")}}
        return ca.Function("fleet_dynamics", [zd, w], [zd_next, ca.vertcat(*[u[name] for name in self.u_slices])],
                           ["zd", "w"], ["zd_next", "u"])

    def _record(self):
        """``(fleet_record(zr, u) -> (zr_next, record), fleet_record_state(zr, u)
        -> zr_next)``: the rest of the step, which nothing in `_dynamics`
        reads (the Lyapunov functions, the error metrics, the load counters,
        V3's accounting and the record), `zr` the other slices of the state
        (`record_slices`)."""
        n, dt = self.n, self.dt
        L, U = self.record_slices, self.u_slices
        zr, u = ca.MX.sym("zr", self.nzr), ca.MX.sym("u", self.nu)
        k = u[U["k"]]
        t = k * dt
        X = ca.reshape(u[U["x"]], 12, n)
        ref, att = self.scenario.reference.function(t)
        refs = ca.reshape(u[U["refs"]], 9, n) if self.distributed else ref
        E1, E2, _ = self._agent_errors().map(n, "serial")(X, ref, att, self.offsets)  # as in _dynamics, bit for bit
        six = lambda name: ca.reshape(u[U[name]], 6, n)  # noqa: E731
        C, Force, Tau, Q, Ev = ca.reshape(u[U["c"]], 3, n), six("force"), six("tau"), six("q"), six("e_v")
        scalars = self._scalars(t, E1, E2, Ev, zr[L["ss"]])
        before = {"k": k, "q": u[U["q_prev"]]}
        get = lambda name: before[name] if name in before else zr[L[name]]  # noqa: E731
        counters, extra = self._record_counters(get, X, C, refs, att, Force, Tau, Q,
                                                ca.reshape(u[U["sent"]], 3, self.n_edges),
                                                scalars["values"][0] + scalars["values"][1], u[U["gains"]])
        zr_next = ca.vertcat(scalars["ss"], counters)
        parts = {"eta": X[0:6, :], "nu": X[6:12, :], "tau": Tau, "q_tau": Q, "e1": E1, "e2": E2, "e_v": Ev,
                 "estimate": refs, "force": Force, "residual": u[U["residual"]]}
        if self.n_act:
            parts.update({name: ca.reshape(u[U[key]], self.n_act, n) for name, key in
                          (("u_cmd", "u_cmd"), ("u", "u_act"), ("saturated", "saturated"))})
        record = ca.vertcat(t, *[ca.vec(parts[name]) for name, _ in self.record_fields], scalars["values"], extra)
        return (ca.Function("fleet_record", [zr, u], [zr_next, record], ["zr", "u"], ["zr_next", "record"]),
                ca.Function("fleet_record_state", [zr, u], [zr_next], ["zr", "u"], ["zr_next"]))

    def _parts(self):
        """`_dynamics` and `_record`, built once."""
        if self._split is None:
            self._split = (self._dynamics(), *self._record())
        return self._split

    _split = None
    _step = _state_step = None

    def _build_step(self):
        """``ca.Function`` ``fleet_step(z, w) -> (z_next, record)``: `_dynamics`
        then `_record`, the state in `FleetStep`'s layout."""
        dyn, rec, rec_state = self._parts()
        z, w = ca.MX.sym("z", self.nz), ca.MX.sym("w", self.nw)
        zd_next, u = dyn(self.dynamics_state(z), w)
        zr = self.record_state(z)
        zr_next, record = rec(zr, u)
        self._state_step = ca.Function("fleet_state_step", [z, w], [self.join_state(zd_next, rec_state(zr, u))],
                                       ["z", "w"], ["z_next"])
        return ca.Function("fleet_step", [z, w], [self.join_state(zd_next, zr_next), record],
                           ["z", "w"], ["z_next", "record"])

    # ----- the state split between the two --------------------------------------------------
    def dynamics_state(self, z):
        """The `DYNAMICS` slices of a state `z` (MX or array), in order
        (`auvsym.state_layout.StateLayout.dynamics_state`)."""
        return self.layout.dynamics_state(z)

    def record_state(self, z):
        """The record's slices of a state `z` (MX or array), in order (`record_slices`)."""
        return self.layout.record_state(z)

    def join_state(self, zd, zr):
        """The state `z` of the dynamics part `zd` and the record part `zr` (MX or arrays)."""
        return self.layout.join_state(zd, zr)

    # ----- the two in a pipeline ----------------------------------------------------------------
    def pipeline_runners(self, blocks, length):
        """The compiled chunks of a run on two threads (`auvsym.simulation`):
        ``dynamics(zd, w (nw, K)) -> (zd after them, u (nu, K))`` over ``K =
        blocks length`` steps, and ``record(zr, u (nu, K)) -> (zr after them,
        records (nrec, blocks))`` with the record of each block's first step.

        The record of one chunk runs while the dynamics of the next: its
        inputs are all in `u`. The two compile side by side
        (`auvsym.toolchain.compile_functions`). Composed, they are
        `block_runner`, bit for bit.
        """
        dyn, rec, rec_state = self._parts()
        # the chain itself, not a Function calling it: that would copy u (nu x K doubles) once more
        dynamics = chain(dyn, blocks * length, f"fleet_chunk_dynamics_{blocks}x{length}")
        records = in_blocks(rec, rec_state, self.nu, blocks, length, "fleet_chunk_record")
        return compile_functions([(dynamics, self.libraries), (records, ())], self._jit_dir())

    def _sanity(self):
        """``sanity(x_i, (tau_i, e_v_i), |e1_i|) -> 0 or 1`` (`out_of_bounds`)."""
        x, u, e1n = ca.SX.sym("x", 12), ca.SX.sym("u", 12), ca.SX.sym("e1n")
        return ca.Function("agent_sanity", [x, u, e1n], [out_of_bounds(x, u, e1n)])

    def _consensus(self, E1, E1dot, W, quantizer):
        """``sum_j a_ij Q(e1i - e1j + w_ij)`` and its rate for every agent, (3, n) each:
        the edge Function mapped over the directed edges, then summed per agent
        in neighbour order (a sparse product with 0/1 entries); and what every
        edge carries, ``Q(e1i - e1j + w_ij)`` (3, edges)."""
        n, m = self.n, len(self.edges)
        if m == 0:
            return ca.MX.zeros(3, n), ca.MX.zeros(3, n), ca.MX.zeros(3, 0)
        src, dst, a, gather = self._edge_layout
        terms, rates, sent = self._edge().map(m, "serial")(E1[:, src], E1[:, dst], W, E1dot[:, src], E1dot[:, dst], a,
                                                           quantizer)
        return ca.mtimes(terms, gather), ca.mtimes(rates, gather), sent

    @functools.cached_property
    def _edge_layout(self):
        """``(receivers, senders, a (1 x edges), gather (edges x n))`` of the
        directed edges: gather sums a per-edge row into its receiver, in
        neighbour order (a sparse product with 0/1 entries)."""
        src = [i for i, _, _ in self.edges]
        gather = ca.DM(ca.Sparsity.triplet(len(self.edges), self.n, list(range(len(self.edges))), src), 1.0)
        return src, [j for _, j, _ in self.edges], ca.DM([[a for _, _, a in self.edges]]), gather

    def _linked(self, S, sent, X, k, draws):
        """``(links_next, C)``: every link over one period (`auvsym.links.link_step`),
        and ``sum_j a_ij held_ij`` for every agent, (3, n), from the messages
        the receivers hold (in neighbour order, as `_consensus` sums)."""
        n, m, dt = self.n, len(self.edges), self.dt
        src, dst, a, gather = self._edge_layout
        may = ca.horzcat(*[opportunity(self.links, k, j, n, dt) for j in dst])
        P = X[0:3, :]
        dist = ca.sqrt(ca.sum1((P[:, src] - P[:, dst]) ** 2))
        message = code(sent, self.links, self.scenario.measurement)
        S_next, held = link_step(self.links, dt).map(m, "serial")(ca.reshape(S, LINK_SIZE, m), message,
                                                                  ca.repmat(k * dt, 1, m), may, dist,
                                                                  ca.reshape(draws, 1, m))
        return ca.vec(S_next), ca.mtimes(held * ca.repmat(a, 3, 1), gather)

    def _control(self, X, C, Crate, ref, att, gains):
        """Each controller Function mapped over the agents that use it: ``(tau, e_v)``, (6, n) each."""
        groups = {}
        for i, f in enumerate(self.loop.controllers):
            groups.setdefault(id(f), (f, []))[1].append(i)
        Tau, Ev, _ = apply_grouped(list(groups.values()), [X[0:6, :], X[6:12, :], C, Crate, ref, att,
                                                            self.offsets, gains], self.n)
        return Tau, Ev

    def _scalars(self, t, E1, E2, Ev, ss_prev):
        """V1, V2, V3 (26), (32), (37) and the metrics, summed in agent order."""
        n = self.n
        # e_cc (26): the incidence as sparse data, each edge summed over its two agents in order
        ecc = ca.vec(ca.mtimes(E1, _sparse(self.scenario.graph.incidence)))
        V1 = 0.5 * ca.dot(ecc, ecc)
        n1, n2, nv, q2, qv = self._group_apply(self._agent_norms, [E1, E2, Ev])
        V2 = 0.5 * ca.sum2(q2)
        V3 = V1 + V2 + 0.5 * ca.sum2(qv)
        metrics = ca.vertcat(ca.mmax(n1), ca.mmax(n2), ca.mmax(nv), self._formation(E1),
                             ca.norm_2(ca.sum2(E1) / n))
        in_ss = t >= steady_state_start(self.duration, self.dt)
        ss = ca.if_else(in_ss, ca.fmax(ss_prev, metrics), ss_prev)
        return {"ss": ss, "values": ca.vertcat(V1, V2, V3, metrics), "e1_norms": n1}

    def _formation(self, E1):
        """max over pairs of |e1i - e1j| (eq. 4) every step while n <= `PAIRWISE_MAX`;
        beyond, 0 here and evaluated on the saved samples
        (`auvsym.summary.build_summary`)."""
        n = self.n
        if n < 2 or not self.formation_every_step:
            return ca.MX(0)
        pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
        a, b = ca.SX.sym("a", 3), ca.SX.sym("b", 3)
        dist = ca.Function("pair_distance", [a, b], [ca.norm_2(a - b)]).map(len(pairs), "serial")
        return ca.mmax(dist(E1[:, [i for i, _ in pairs]], E1[:, [j for _, j in pairs]]))

    # ----- the step and its chunks ---------------------------------------------------------
    def step_function(self):
        """``ca.Function`` ``fleet_step(z, w) -> (z_next, record)``, built once."""
        if self._step is None:
            self._step = self._build_step()
        return self._step

    def state_step_function(self):
        """``ca.Function`` ``fleet_state_step(z, w) -> z_next``: the step
        without its records (no Lyapunov functions, no record vector)."""
        self.step_function()
        return self._state_step

    #: Directory of the compiled chunks and their temporaries.
    jit_dir = None

    def _jit_dir(self):
        """Where compiled chunks go: `jit_dir` if set (`simulate` sets one and
        removes it), else a private directory removed with this object."""
        if self.jit_dir is None:
            self.jit_dir = tempfile.mkdtemp(prefix="auvsym-jit-")
            weakref.finalize(self, shutil.rmtree, self.jit_dir, True)
        return self.jit_dir

    def chunk_runner(self, step, k, compiled=True):
        """`k` steps of `step`: ``(z, w (nw, k)) -> (z after k steps, records (nrec, k))``.

        Compiled in ``CHUNK`` mode (when `compiled`); otherwise run by CasADi.
        """
        acc = step.mapaccum("fleet_chunk", k)
        z, w = ca.MX.sym("z", self.nz), ca.MX.sym("w", self.nw, k)
        zs, rec = acc(z, w)
        f = ca.Function(f"fleet_chunk_{k}", [z, w], [zs[:, -1], rec])
        if self.jit is JitMode.CHUNK and compiled:
            return compile_function(f, self._jit_dir(), self.libraries)
        return f

    def block_runner(self, blocks, length, compiled=True):
        """`blocks` blocks of `length` steps: ``(z, w (nw, blocks length)) ->
        (z after them, records (nrec, blocks))``, the record of each block's
        first step only.

        The other steps run `state_step_function` (no records), so a chunk
        computes and copies the records it keeps, not one per step. Compiled
        in ``CHUNK`` mode (when `compiled`); otherwise run by CasADi.
        """
        f = in_blocks(self.step_function(), self.state_step_function(), self.nw, blocks, length, "fleet_chunk")
        if self.jit is JitMode.CHUNK and compiled:
            return compile_function(f, self._jit_dir(), self.libraries)
        return f

    def _record_counters(self, get, X, C, refs, att, Force, Tau, Q, sent, v12, gains):
        """The load counters (`auvsym.channel_load`) and the accounting of V3's jumps
        (`auvsym.lyapunov_jumps`) after this step, in the order of their
        state slices, and the two record scalars of the jumps.

        `X` (12, n), `C` (3, n), `refs` (9, n, or 9 when shared), `Force`,
        `Tau`, `Q` (6, n), `sent` (3, edges): this step's states, consensus
        inputs, references, applied and commanded forces and quantized
        relative measurements; `v12` = V1 + V2 at this step; `gains` the
        controllers' (`auvsym.control_law.GAINS`); ``get(name)`` the state
        slice `name` before the step."""
        n, m = self.n, self.n_edges
        k = get("k")
        six = lambda name: ca.reshape(get(name), 6, n)  # noqa: E731
        out = []
        if self.loop.quantized and m:
            e, c3, s1 = ca.SX.sym("q", 3), ca.SX.sym("prev", 3), [ca.SX.sym(v) for v in ("count", "lo", "hi")]
            edge = ca.Function("link_load", [e, c3, *s1], list(channel_load.edge_update(e, c3, *s1))).map(m, "serial")
            row = lambda name: ca.reshape(get(name), 1, m)  # noqa: E731
            count, lo, hi = edge(sent, ca.reshape(get("msg_prev"), 3, m), row("msg_count"), row("msg_min"),
                                 row("msg_max"))
            out += [ca.vec(sent), ca.vec(count), ca.vec(lo), ca.vec(hi)]
        kk = ca.SX.sym("k")
        u = [ca.SX.sym(v, 6) for v in ("tau", "tau_prev", "q", "q_prev", "changes", "last", "longest")]
        channel = ca.Function("channel_load", [kk, *u], list(channel_load.channel_update(kk, *u))).map(n, "serial")
        changes, last, longest = channel(k, Tau, six("tau_prev"), Q, six("q"), six("tau_changes"), six("sw_last"),
                                         six("sw_longest"))
        out += [ca.vec(Tau), ca.vec(changes), ca.vec(last), ca.vec(longest)]
        # V3's jumps: K with this step's held inputs and with the last step's, at x_k
        refs_old = ca.reshape(get("refs_prev"), 9, n) if self.distributed else refs
        make = lambda v: lyapunov_jumps.kinetic_pair(v, not self.distributed)  # noqa: E731
        K_new, Kd_new, K_old, Kd_old = self._group_apply(
            make, [X, Force, C, refs, six("force_prev"), ca.reshape(get("c_prev"), 3, n), refs_old, att,
                   self.offsets, gains])
        changed = ca.mmax(ca.vec(C) != get("c_prev"))
        if self.distributed:
            changed = ca.fmax(changed, ca.mmax(ca.vec(refs) != get("refs_prev")))
        v3 = lyapunov_jumps.account(self.dt)(k, v12, ca.sum2(K_new), ca.sum2(Kd_new), ca.sum2(K_old),
                                              ca.sum2(Kd_old), changed, get("v3"))
        out += [ca.vec(C)] + ([ca.vec(refs)] if self.distributed else []) + [ca.vec(Force), v3]
        V = dict(zip(lyapunov_jumps.STATE, ca.vertsplit(v3)))
        return ca.vertcat(*out), ca.vertcat(V["jumps"], V["jump_count"])

    def _group_apply(self, make, inputs):
        """``make(vehicle)`` (a per-agent Function) mapped over each vehicle's
        agents; its outputs as (rows, n) matrices, agents in order."""
        return apply_grouped([(make(v), idx) for v, idx in self.scenario.vehicles.values()], inputs, self.n)

    def params(self):
        """The scenario's values of `auvsym.state_layout.PARAMS`, in order (0 for the parameters
        of a quantizer that is off)."""
        m, q = self.scenario.measurement, self.scenario.input
        return np.r_[self.scenario.gains_vector(), m.sigma, m.u0, m.constants(), q.constants()]

    def initial_state(self, x0=None):
        """``z(0)``: the scenario's initial poses and velocities (or `x0`),
        quantizer outputs 0, observer estimates at the reference at t = 0."""
        z = np.zeros(self.nz)
        z[self.slices["x"]] = self.loop.initial_state if x0 is None else np.asarray(x0, dtype=float)
        z[self.slices["bad"]] = -1
        z[self.slices["params"]] = self.params()
        z[self.slices["msg_min"]] = np.inf
        z[self.slices["v3"]] = lyapunov_jumps.initial_state()
        z[self.slices["links"]] = np.tile(initial_link_state(), self.n_links)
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


def _sparse(matrix):
    """A dense NumPy matrix as a sparse ``ca.DM`` of its nonzeros (what
    ``ca.sparsify(ca.DM(matrix))`` gives, without building the dense DM,
    which is slow for the incidence of a large fleet)."""
    cols, rows = np.nonzero(matrix.T)  # column-major, the order of a DM's nonzeros
    return ca.DM(ca.Sparsity.triplet(matrix.shape[0], matrix.shape[1], rows.tolist(), cols.tolist()),
                 matrix[rows, cols])


def _not_finite_sum(total):
    """1 where `total`, a sum, is NaN or infinite (some term was), else 0."""
    return ca.logic_not(ca.fabs(total) <= _DBL_MAX)


def _not_finite(v):
    """1 where the vector `v` holds a NaN or an infinity (`_not_finite_sum` of its sum), else 0."""
    return _not_finite_sum(ca.sum1(v))


def _first_flag(bad, k, flag):
    """The first step index out of bounds so far: `bad` if set (>= 0), else
    `k` where `flag`, else -1."""
    return ca.if_else(bad >= 0, bad, ca.if_else(flag, k, -1))
