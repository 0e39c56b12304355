"""The claims that actuation adds to the ledger (SPEC section 13; beyond the paper).

* ``full-actuation`` (implicit in eq. (3), which takes ``tau`` as a free
  6-vector): ``B(nu)`` has rank 6 over the operating envelope -- at rest and
  at the reference's body velocity over the horizon.
* ``certified-region``: a set of states, invariant under Theorem 1's
  bounds, on which every commanded force is realized by the actuators
  without saturating; it holds when that set contains the level Theorem 1
  returns V3 to.
* ``certified-start``: the scenario's initial state lies in it.

The region. SPEC section 13 asks for the sublevel set ``{V3 <= c*}``. That
set is empty of meaning: V3 (37) bounds the formation's *differences*
``e_cc`` but not its common displacement (every agent's ``e1i`` equal), and
the law's ``alpha_v1 = R^T (-k_e1 e1i - ...)`` (18) grows with it without
bound, so the commanded force saturates at states with ``V3 = 0`` and
``c* = 0`` for every scenario. The region here adds node-V's
``Vn = sum |e1i|^2 / 2``:

    Omega(c) = {V3 <= c  and  Vn <= c / (m_low k_e1^2)},

``m_low`` the smallest eigenvalue of the vehicles' M. It is forward
invariant whenever ``c >= V3_ult`` (Theorem 1's ultimate level
``kappa/beta``, or the repaired theorem's when that is the bound in force)
and no state in it saturates: on ``V3 = c``, eq. (54) gives ``V3_dot <=
-beta c + kappa <= 0``; on ``Vn = b``, node-V gives ``Vn_dot <= -2 k_e1 Vn +
sum_i e1i^T R_i e_v1i <= -2 k_e1 b + 2 sqrt(b V3 / m_low)`` (Cauchy-Schwarz,
``|e_v|^2 <= 2 V3 / m_low``), ``<= 0`` for ``b >= c / (m_low k_e1^2)``. So
``c*`` is the smallest gauge ``g(x) = max(V3, m_low k_e1^2 Vn)`` of a state
that saturates, at any time of the reference and for any error of the two
quantizers within their bounds, and Theorem 1's conclusion carries over to
the saturated vehicle from every state with ``g < c*`` -- as far as
Theorem 1's own argument goes (continuous time between the samples'
jumps, `auvsym.lyapunov_jumps`), and neither the actuators' lag nor the
allocation's eps bias is covered (the simulation shows what they do).

"Realized without saturating" is: the allocation's unconstrained minimizer
(`auvsym.actuation.ActuatorLayer.u_free`) lies strictly inside the limits;
the allocation then returns it, and ``B u = q(tau)`` up to the eps bias.
The quantizers' errors are decision variables within a superset of their
bounds: per channel ``|q(tau) - tau| <= delta |tau| + u_min`` (Lemma 1's
``max`` replaced by the sum), per component of an edge's relative
measurement ``|Q(u) - u| <= sigma |u| + omega`` (docs/theorem1-repaired.md,
(R3)).

``c*`` is found by multistart IPOPT (one problem per agent, actuator and
limit side: minimize the gauge subject to the unconstrained command at or
beyond that limit) and cross-checked by sampling inside ``Omega(c*)``; a
sample the optimizer missed lowers ``c*`` to its gauge and is reported.
"""

import functools
import math

import casadi as ca
import numpy as np

from auvsym.actuation import actuator_layers
from auvsym.actuators import actuation_rank
from auvsym.closed_loop import FleetClosedLoop, per_agent
from auvsym.kinematics import PITCH_LIMIT

from .results import CheckResult, Counterexample
from .samplers import log_uniform, random_direction

__all__ = ["check_full_actuation", "check_certified_region", "CertifiedRegion", "ENVELOPE_TIMES",
           "E2_MAX", "SMOOTH_ABS"]

#: Times on the horizon at which the reference's body velocity enters the
#: operating envelope of ``full-actuation``.
ENVELOPE_TIMES = 201
#: rad: the search domain of the attitude errors (each component); ``c*``
#: is capped so that ``Omega(c*)`` lies inside it (``|e2| <= sqrt(2 V2)``).
E2_MAX = 1.0
#: Times of the reference (evenly over the horizon) at which `CertifiedRegion.minimize`
#: restarts IPOPT from the best point it found.
POLISH_TIMES = 9
#: ``|u| ~ sqrt(u^2 + SMOOTH_ABS^2)`` in the quantizers' bounds: larger than
#: ``|u|``, so the error set searched is a superset.
SMOOTH_ABS = 1e-9


def _ideal(cid, claim):
    return CheckResult(cid, claim, "beyond", "numeric", True, 0, 0, float("nan"), None,
                       "not applicable: ideal actuation, the paper's assumption (a free 6-vector tau, eq. (3)); "
                       "with [actuation] model = \"vehicle\" the vehicles' actuators are checked", applies=False)


def envelope(scenario):
    """The operating envelope's body velocities (rows): rest and the
    reference's body velocity ``J(eta_d)^-1 eta_d_dot`` at `ENVELOPE_TIMES`
    times over the horizon."""
    from auvsym.kinematics import J
    t = np.linspace(0.0, scenario.simulation.duration, ENVELOPE_TIMES)
    ref, att = scenario.reference.evaluate(t)
    rows = [np.zeros(6)]
    for k in range(t.size):
        eta = np.r_[ref[k, 0:3], att[k, 0:3]]
        eta_dot = np.r_[ref[k, 3:6], att[k, 3:6]]
        rows.append(np.linalg.solve(np.array(ca.DM(J(ca.DM(eta)))), eta_dot))
    return np.array(rows)


FULL_CLAIM = "full-actuation (implicit in eq. (3)): B(nu) has rank 6 over the operating envelope"


def check_full_actuation(scenario):
    """``full-actuation``: the rank of every vehicle's ``B(nu)`` over `envelope`.

    The evidence is the smallest rank found, where, and the singular values there."""
    if scenario.actuation.ideal:
        return _ideal("full-actuation", FULL_CLAIM)
    nus = envelope(scenario)
    worst = None
    for vehicle, _ in scenario.vehicles.values():
        for nu in nus:
            r = actuation_rank(vehicle.flown_actuators, nu)
            smallest = r.singular_values[5] if r.rank >= 6 else 0.0
            if worst is None or (r.rank, smallest) < (worst[1].rank, worst[2]):
                worst = (vehicle, r, smallest)
    vehicle, r, smallest = worst
    holds = r.rank == 6
    sv = ", ".join(f"{s:.4g}" for s in r.singular_values)
    detail = (f"{vehicle.label}, {len(vehicle.flown_actuators)} actuators: rank {r.rank} at nu = "
              f"{[round(x, 4) for x in r.nu]} (the lowest over {len(nus)} envelope velocities; singular values "
              f"{sv})" + ("" if holds else ": forces outside B's range are never produced"))
    cx = Counterexample(nu=np.array(r.nu), singular_values=np.array(r.singular_values), vehicle=vehicle.label)
    return CheckResult("full-actuation", FULL_CLAIM, "beyond", "numeric", holds, len(nus) * len(scenario.vehicles),
                       0 if holds else 1, float(smallest), cx, detail)


class CertifiedRegion:
    """The optimization and the samples behind ``certified-region`` (module docstring).

    Parameters
    ----------
    scenario : auvsym.scenario.Scenario
        Under ``[actuation] model = "vehicle"``, every vehicle of full rank.
    controller : list of ca.Function, optional
        One per agent (default: the paper's law).
    """

    def __init__(self, scenario, controller=None):
        self.scenario, self.n = scenario, scenario.n
        self.loop = FleetClosedLoop(scenario, controller)
        self.layers = actuator_layers(scenario)
        self.m_low = min(float(np.linalg.eigvalsh(a.model.M)[0]) for a in scenario.agents)
        self.node_weight = self.m_low * scenario.gains.k_e1 ** 2
        self.edges = list(scenario.graph.edges)
        self.horizon = scenario.simulation.duration

    @functools.cached_property
    def parts(self):
        """Symbols and expressions: ``z`` the decision vector ``[e1, e2, e_v, t,
        theta (3 per edge), phi (6 per agent)]``, ``V3``, ``Vn``, ``margins``
        (2 m per agent: ``u_max - u_free`` then ``u_free - u_min``) and
        ``tau_q`` (6 per agent: the command with the input quantizer's error)."""
        sc, n, loop = self.scenario, self.n, self.loop
        e1, e2, ev = ca.SX.sym("e1", 3 * n), ca.SX.sym("e2", 3 * n), ca.SX.sym("e_v", 6 * n)
        t = ca.SX.sym("t")
        theta, phi = ca.SX.sym("theta", 3 * len(self.edges)), ca.SX.sym("phi", 6 * n)
        e1l = per_agent(e1, 3, n)
        c = self._consensus(e1l, theta)
        x = loop.state_from_errors(e1, e2, ev, t, ca.vertcat(*c))
        rates = [ca.SX.zeros(3)] * n
        if not loop.quantized:
            _, rates = loop.consensus(loop.errors(x, t)[0], loop.e1_dot(x, t))
        tau = loop.control(x, t, c, rates)["tau"]
        margins, commands = [], []
        inp = sc.input
        for i, ((_, nu), agent) in enumerate(zip(loop.split(x), sc.agents)):
            layer = self.layers[agent.model.digest]
            bound = (inp.delta * _smooth_abs(tau[i]) + inp.u_min) if inp.quantized else ca.SX.zeros(6)
            tau_q = tau[i] + phi[6 * i:6 * i + 6] * bound
            commands.append(tau_q)
            u = layer.u_free(nu, tau_q)
            lo, hi = layer.ranges(nu)
            margins += [hi - u, u - lo]
        V = loop.lyapunov(e1l, per_agent(e2, 3, n), per_agent(ev, 6, n))
        z = ca.vertcat(e1, e2, ev, t, theta, phi)
        return {"z": z, "V3": V["V3"], "Vn": V["Vn"], "margins": ca.vertcat(*margins),
                "tau_q": ca.vertcat(*commands)}

    def _consensus(self, e1, theta):
        """``c_i = sum_j a_ij (u_ij + r_ij)``, ``r`` an edge's quantizer error
        ``theta (sigma |u| + omega)`` (odd: ``r_ji = -r_ij``), theta in [-1, 1]."""
        sc = self.scenario
        meas = sc.measurement
        c = [ca.SX.zeros(3) for _ in range(self.n)]
        for k, ((i, j), a) in enumerate(zip(self.edges, sc.graph.weights)):
            u = e1[i] - e1[j]
            r = theta[3 * k:3 * k + 3] * (meas.sigma * _smooth_abs(u) + meas.omega) if meas.quantized else 0
            c[i] = c[i] + a * (u + r)
            c[j] = c[j] - a * (u + r)
        return c

    @functools.cached_property
    def functions(self):
        """``gauge(z) -> (g, V3, Vn)`` and ``margins(z) -> margins``."""
        p = self.parts
        g = ca.fmax(p["V3"], self.node_weight * p["Vn"])
        return (ca.Function("gauge", [p["z"]], [g, p["V3"], p["Vn"]]),
                ca.Function("margins", [p["z"]], [p["margins"]]))

    @functools.cached_property
    def _both(self):
        """``gauge_and_margins(z) -> (g, margins)``: one evaluation of the closed loop for both."""
        p = self.parts
        return ca.Function("gauge_and_margins", [p["z"]],
                           [ca.fmax(p["V3"], self.node_weight * p["Vn"]), p["margins"]])

    def bounds(self):
        """``(lbz, ubz)``: t on the horizon, theta and phi in [-1, 1], the
        attitude errors within `e2_max`, the rest free."""
        n, E = self.n, len(self.edges)
        lo = np.r_[np.full(3 * n, -np.inf), np.full(3 * n, -self.e2_max), np.full(6 * n, -np.inf), 0.0,
                   -np.ones(3 * E + 6 * n)]
        return lo, np.r_[-lo[:12 * n], self.horizon, np.ones(3 * E + 6 * n)]

    @functools.cached_property
    def e2_max(self):
        """The attitude errors searched: `E2_MAX`, less so that the pitch stays
        inside `auvsym.kinematics.PITCH_LIMIT` at every time of the reference."""
        _, att = self.scenario.reference.evaluate(np.linspace(0, self.horizon, ENVELOPE_TIMES))
        return float(min(E2_MAX, PITCH_LIMIT - np.abs(att[:, 1]).max() - 0.05))

    @functools.cached_property
    def solver(self):
        """IPOPT: ``min s`` s.t. ``s >= V3``, ``s >= w Vn``, ``sel . margins <= 0``
        (parameters: `sel` one-hot, the agent, actuator and side; `scale`,
        the start's gauge inverted, so that the gauge is of order 1)."""
        p = self.parts
        s, sel, scale = ca.SX.sym("s"), ca.SX.sym("sel", p["margins"].numel()), ca.SX.sym("scale")
        # the gauge in units of the start's (`scale` = 1 / its gauge): IPOPT's tolerances are absolute
        g = ca.vertcat(scale * (s - p["V3"]), scale * (s - self.node_weight * p["Vn"]), ca.dot(sel, p["margins"]))
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": 150,
                "ipopt.tol": 1e-10, "ipopt.acceptable_tol": 1e-8}
        return ca.nlpsol("certified_region", "ipopt", {"x": ca.vertcat(p["z"], s), "p": ca.vertcat(sel, scale),
                                                         "f": scale * s, "g": g}, opts)

    def start(self, rng, scale, common=False):
        """A random decision vector with errors of size about `scale`; with
        `common`, on the consensus manifold: every agent's e1 the same, e2 and
        e_v zero (the formation displaced whole, which V3 does not see)."""
        n, E = self.n, len(self.edges)
        e = random_direction(rng, 1, 12 * n)[0] * scale
        if common:
            e[:3 * n] = np.tile(e[:3], n)
            e[3 * n:] = 0.0
        e[3 * n:6 * n] = np.clip(e[3 * n:6 * n], -0.9 * self.e2_max, 0.9 * self.e2_max)
        return np.r_[e, rng.uniform(0, self.horizon), rng.uniform(-1, 1, 3 * E + 6 * n)]

    def minimize(self, rng, starts, samples):
        """The smallest gauge of a saturating state found: ``(c, z, which, solves)``,
        `which` the index of the margin (agent, actuator, side) that is 0 at
        `z`. First `samples` random states with gauges up to the domain's
        (`samples`), then IPOPT from the saturating ones of smallest gauge,
        up to `starts` for each margin that samples break first, plus two
        random starts per margin (one on the consensus manifold, `start`),
        then the polish: the best point so far at `POLISH_TIMES` times of the
        reference."""
        k = self.parts["margins"].numel()
        pts = self.samples(rng, 0.5 * self.e2_max ** 2, samples)
        g, m = self.evaluate(pts)
        best = (math.inf, None, None)
        jobs = []
        broken = np.flatnonzero(~(m.min(axis=1) > 0))  # NaN saturates: never a pass
        for idx in broken[np.argsort(g[broken])]:
            which = int(np.argmin(m[idx]))
            if sum(1 for w, _ in jobs if w == which) < starts:
                jobs.append((which, pts[idx]))
            if g[idx] < best[0]:
                best = (float(g[idx]), pts[idx], which)
        jobs += [(which, self.start(rng, scale, common)) for common in (False, True)
                 for which, scale in enumerate(log_uniform(rng, 1e-2, 1e1, k))]
        for which, z0 in jobs:
            best = min(best, self._solve(which, z0), key=lambda b: b[0])
        # the polish: the best point at other times of the reference (the vehicles at other headings
        # relative to the errors), where the search above, local in t, leaves lower minima (seeds 0
        # and 1 of the BlueROV2 formation stopped 7 % and 1 % above the lowest one found)
        polish = []
        if best[1] is not None:
            for t in np.linspace(0.0, self.horizon, POLISH_TIMES):
                z0 = best[1].copy()
                z0[12 * self.n] = t
                polish.append((best[2], z0))
        for which, z0 in polish:
            best = min(best, self._solve(which, z0), key=lambda b: b[0])
        return (*best, len(jobs) + len(polish))

    def level(self, rng, starts, samples):
        """``c*``, as ``certified-region`` finds it: `minimize` (`starts` IPOPT
        starts per broken margin, at least 1), capped by the attitude domain,
        then `samples` states inside that level, the smallest gauge of any
        that saturates lowering it (the optimizer missed it).

        Returns
        -------
        dict
            ``c_star``, ``z`` and ``which`` (the saturating state and its
            margin, or None), ``found_by`` (in words), ``bad`` (samples
            inside the optimizer's level that saturate), ``c_opt`` (the
            optimizer's level), ``cap`` and ``solves``.
        """
        c_opt, z_opt, which, solves = self.minimize(rng, max(1, starts), samples)
        cap = 0.5 * self.e2_max ** 2
        c_star, found_by = ((c_opt, f"the search: {samples} samples, {solves} IPOPT runs") if c_opt < cap else
                            (cap, "the attitude domain searched"))
        pts = self.samples(rng, c_star, samples)
        g, m = self.evaluate(pts)
        bad = np.flatnonzero(~(np.min(m, axis=1) > 0))  # a NaN margin is a violation
        if bad.size:  # the optimizer missed these: the smallest gauge among them bounds c*
            k = bad[np.argmin(g[bad])]
            c_star, z_opt, which = float(g[k]), pts[k], int(np.argmin(m[k]))
            found_by = "a sample the optimizer missed"
        return {"c_star": float(c_star), "z": z_opt, "which": which, "found_by": found_by, "bad": int(bad.size),
                "c_opt": c_opt, "cap": cap, "solves": solves}

    def upper_bound(self, rng, samples, solves):
        """A cheap upper bound of ``c*``: the smallest gauge of a saturating
        state among `samples` random states (gauges up to the domain's), then
        IPOPT from the `solves` lowest of them: ``(c, z, which)``, ``(inf,
        None, None)`` if none saturates. A start whose gauge is at least `c`
        lies outside ``Omega(c*)`` for sure (`auvsym.tune_trial` prunes by
        it); below `c` it may still be outside: `minimize` decides."""
        pts = self.samples(rng, 0.5 * self.e2_max ** 2, samples)
        g, m = self.evaluate(pts)
        broken = np.flatnonzero(~(m.min(axis=1) > 0))  # NaN saturates: never a pass
        best = (math.inf, None, None)
        for idx in broken[np.argsort(g[broken])][:solves]:
            which = int(np.argmin(m[idx]))
            best = min(best, (float(g[idx]), pts[idx], which), self._solve(which, pts[idx]), key=lambda b: b[0])
        return best

    def _solve(self, which, z0):
        """IPOPT from `z0` for margin `which`: ``(gauge, z, margin index)`` of the
        saturating point it ends at (`_outward`), or ``(inf, None, None)``."""
        gauge, margins = self.functions
        lbz, ubz = self.bounds()
        sel = np.zeros(self.parts["margins"].numel())
        sel[which] = 1.0
        g0 = max(float(gauge(z0)[0]), 1e-300)
        sol = self.solver(x0=np.r_[z0, g0], p=np.r_[sel, 1.0 / g0], lbx=np.r_[lbz, -np.inf],
                          ubx=np.r_[ubz, np.inf], lbg=[0, 0, -np.inf], ubg=[np.inf, np.inf, 0])
        z = self._outward(np.clip(np.array(sol["x"]).reshape(-1)[:-1], lbz, ubz), which)
        if z is None:
            return (math.inf, None, None)
        gz, mz = float(gauge(z)[0]), np.array(margins(z)).reshape(-1)
        return (gz, z, int(np.argmin(mz))) if not mz.min() > 0 else (math.inf, None, None)

    def _outward(self, z, which):
        """`z` with its errors scaled out by the least factor ``lam >= 1``
        that brings margin `which` to 0 or below (IPOPT stops a constraint
        tolerance inside it): bracketed by ``1 + 1e-12, 1e-11, ..., 1e-4``,
        then bisected; None when no factor up to ``1 + 1e-4`` does: a point is
        kept only where it saturates."""
        _, margins = self.functions
        n = 12 * self.n

        def scaled(lam):
            out = z.copy()
            out[:n] *= lam
            return out, float(np.array(margins(out)).reshape(-1)[which])

        if not scaled(1.0)[1] > 0:
            return z
        lo = 1.0
        for step in 10.0 ** np.arange(-12, -3):
            if not scaled(1 + step)[1] > 0:
                hi = 1 + step
                for _ in range(40):
                    mid = 0.5 * (lo + hi)
                    lo, hi = (lo, mid) if not scaled(mid)[1] > 0 else (mid, hi)
                return scaled(hi)[0]
            lo = 1 + step
        return None

    def evaluate(self, pts):
        """``(gauge (N,), margins (N, 2 m n))`` of decision vectors `pts` (N rows)."""
        g, m = self._both.map(pts.shape[0], "thread", 2)(pts.T)
        return np.array(g).reshape(-1), np.array(m).T

    def samples(self, rng, c, size):
        """`size` decision vectors with gauge in (0, c]: random errors scaled so
        that ``g = c u``, ``u`` log-uniform in [1e-6, 1] (the gauge is
        quadratic in the errors), the quantizer errors at their bounds' corners
        half the time."""
        n = self.n
        lbz, ubz = self.bounds()
        out = np.array([self.start(rng, 1.0) for _ in range(size)])
        corner = rng.random(out.shape[0]) < 0.5
        out[corner, 12 * n + 1:] = np.sign(out[corner, 12 * n + 1:])
        g = self.evaluate(out)[0]
        target = c * log_uniform(rng, 1e-6, 1.0, size)
        out[:, :12 * n] *= np.sqrt(target / g)[:, None]
        return np.clip(out, lbz, ubz)

    def gauge_of(self, x0):
        """``(g, V3, Vn)`` of the fleet state `x0` at t = 0 (the paper's alpha, the quantized consensus)."""
        loop = self.loop
        x, t = loop.x, loop.t
        e1, e2 = loop.errors(x, t)
        c, _ = loop.consensus(e1)
        ev = [nu - a for (_, nu), a in zip(loop.split(x), loop.paper_alpha(x, t, c))]
        V = loop.lyapunov(e1, e2, ev)
        f = ca.Function("start_gauge", [x, t], [ca.fmax(V["V3"], self.node_weight * V["Vn"]), V["V3"], V["Vn"]])
        return tuple(float(v) for v in f(x0, 0.0))

    def describe(self, which):
        """``(agent from 1, actuator name, "max" or "min")`` of margin index `which`."""
        k = 0
        for i, agent in enumerate(self.scenario.agents):
            layer = self.layers[agent.model.digest]
            for side in ("max", "min"):
                for name in layer.names:
                    if k == which:
                        return i + 1, name, side
                    k += 1
        raise IndexError(which)


def _smooth_abs(v):
    return ca.sqrt(v * v + SMOOTH_ABS ** 2)


REGION_CLAIM = ("certified-region (beyond the paper): no state of Omega(c*) = {V3 <= c*, Vn <= c*/(m_low k_e1^2)} "
                "saturates an actuator, and c* exceeds the level Theorem 1 returns V3 to, so Omega(c*) is invariant")
START_CLAIM = "certified-start (beyond the paper): the initial state lies in the certified region Omega(c*)"


def ultimate_level(theorem, checks):
    """``(V3_ult, which)``: the level the bound in force returns V3 to --
    Theorem 1's ``kappa/beta`` where eq54 holds, else the repaired theorem's
    where eq54-repaired holds -- or ``(None, why)``; `checks` the ledger's
    verdicts so far by id. node-V must hold too (the region's Vn face)."""
    if checks["node-V"].verdict == "fails":
        return None, "node-V fails, so the region's Vn face is not invariant"
    if theorem.applicable and checks["eq54"].verdict == "holds":
        return theorem.kappa / theorem.beta, "Theorem 1's kappa/beta (eq54 holds)"
    rep = theorem.repaired
    if rep["premise"] and checks["eq54-repaired"].verdict == "holds":
        return rep["kappa"] / rep["beta"], "the repaired theorem's kappa'/beta' (eq54-repaired holds)"
    return None, "neither eq54 nor eq54-repaired holds: no bound of Theorem 1 is in force"


def check_certified_region(scenario, theorem, checks, rng, samples, starts, controller=None):
    """``certified-region`` and ``certified-start`` (module docstring).

    Parameters
    ----------
    theorem : verification.theorem.Theorem1
    checks : dict
        The ledger's verdicts by id so far: ``full-actuation``, ``eq54``,
        ``eq54-repaired``, ``node-V``.
    samples : int
        Samples of the cross-check inside ``Omega(c*)``.
    starts : int
        IPOPT starts per agent, actuator and side (at least 1).

    Returns
    -------
    list of CheckResult
        ``certified-region``, then ``certified-start``.
    """
    if scenario.actuation.ideal:
        return [_ideal("certified-region", REGION_CLAIM), _ideal("certified-start", START_CLAIM)]
    level, why = ultimate_level(theorem, checks)
    if checks["full-actuation"].verdict == "fails":
        reason = f"no region: {checks['full-actuation'].detail}; c* = 0"
        return [_region_fails(reason, level), _start_fails(reason)]
    region = CertifiedRegion(scenario, controller)
    lv = region.level(rng, starts, samples)
    c_star, z_opt, which, found_by, bad, c_opt, cap = (lv[k] for k in ("c_star", "z", "which", "found_by", "bad",
                                                                           "c_opt", "cap"))
    gauge, _ = region.functions
    missed = f"; {bad} of {samples} samples inside the optimizer's level saturate" if bad else ""
    g0, V3_0, Vn_0 = region.gauge_of(region.loop.initial_state)
    base = (f"c* = {c_star:.6g} (by {found_by}), {samples} samples inside: {'all' if not bad else 'not all'} "
            f"realizable{missed}")
    if z_opt is not None:
        agent, name, side = region.describe(which)
        where = "at c*" if c_star < cap else f"at the nearest saturating state found (gauge {c_opt:.6g})"
        base += f"; {where} agent {agent}'s {name} reaches its {side}imum"
    cx = Counterexample(c_star=c_star, V3_ult=float("nan") if level is None else level,
                        **({} if z_opt is None else {"z": z_opt, "gauge": float(gauge(z_opt)[0])}))
    if level is None:
        region_result = _region_fails(f"{base}; {why}", None, c_star, cx)
    else:
        holds = c_star > level
        region_result = CheckResult(
            "certified-region", REGION_CLAIM, "beyond", "numeric", holds, samples, bad, c_star - level, cx,
            f"{base}; V3_ult = {level:.6g} ({why}): c* {'>' if holds else '<='} V3_ult")
    inside = g0 < c_star
    start = CheckResult(
        "certified-start", START_CLAIM, "beyond", "numeric", bool(inside and region_result.holds), 1,
        int(not inside), c_star - g0, Counterexample(V3=V3_0, Vn=Vn_0, gauge=g0),
        f"the initial state's gauge max(V3, m_low k_e1^2 Vn) = {g0:.6g} (V3 = {V3_0:.6g}, Vn = {Vn_0:.6g}) "
        f"{'<' if inside else '>='} c* = {c_star:.6g}" + ("" if region_result.holds else "; the region is not certified"))
    return [region_result, start]


def _region_fails(reason, level, c_star=0.0, cx=None):
    return CheckResult("certified-region", REGION_CLAIM, "beyond", "numeric", False, 0, 1,
                       c_star - (level or 0.0), cx, reason)


def _start_fails(reason):
    return CheckResult("certified-start", START_CLAIM, "beyond", "numeric", False, 0, 1, float("nan"), None, reason)
