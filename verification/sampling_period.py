"""The sampling-period check: is the scenario's control period short enough?

The paper's analysis is in continuous time; a digital controller holds tau
over each period ``dt`` (zero-order hold, SPEC section 10). With
``k_ev = 1000`` on a 0.15 kg m^2 roll inertia the velocity loop is fast, so
``dt`` matters. We linearize the fleet closed loop at the formation on the
reference at ``t = 0`` (``e1 = e2 = e_v = 0``; quantizers replaced by the
identity, since they have no derivative; the time-varying reference frozen),
with CasADi Jacobians ``A = df/dx``, ``B = df/dtau``, ``K = dtau/dx``;
discretize the plant with zero-order hold (python-control ``c2d``, agent by
agent: the plant is block diagonal) and report the spectral radius of
``A_d + B_d K`` at ``dt`` and the largest stable ``dt`` (bisection). For a
fleet of one vehicle type the loop splits along the Laplacian's modes into n
12 x 12 problems (`SampledLinearization.modes`, checked on the numbers), so
the check costs the same per agent at n = 100 as at n = 3.
"""

import dataclasses
import functools

import casadi as ca
import control
import numpy as np
from scipy.linalg import block_diag

from auvsym.closed_loop import FleetClosedLoop
from auvsym.links import LinkSettings
from auvsym.scenario import MeasurementQuantizer

from .link_loop import LinkedLoop, link_schedule
from .results import CheckResult

__all__ = ["SampledLinearization", "check_sampling_period", "check_link_margin"]


@dataclasses.dataclass
class SampledLinearization:
    """Continuous-time linearization of the fleet loop at the formation."""

    A: np.ndarray  #: (12n, 12n) plant Jacobian df/dx
    B: np.ndarray  #: (12n, 6n) plant Jacobian df/dtau
    K: np.ndarray  #: (6n, 12n) controller Jacobian dtau/dx
    x0: np.ndarray  #: linearization point
    tau0: np.ndarray  #: control at the linearization point
    laplacian: np.ndarray  #: (n, n) the graph's L

    @classmethod
    def of(cls, scenario, t0=0.0, controller=None):
        """Linearize `scenario`'s fleet at the formation at time `t0`, with
        the paper's controller or `controller` (one Function per agent, as
        for `FleetClosedLoop`)."""
        # the links are not the plant's or the law's: off here (unquantized messages would not fit them)
        unq = scenario.with_changes(measurement=MeasurementQuantizer("none", 0.0, scenario.measurement.u0),
                                    links=LinkSettings())
        loop = FleetClosedLoop(unq, controller)
        n = scenario.n
        x, t = loop.x, loop.t
        tau = ca.vertcat(*loop.control(x, t)["tau"])
        q = ca.SX.sym("q", 6 * n)
        f = loop.plant(x, q)
        zeros = ca.DM.zeros(3 * n)
        x_star = ca.Function("xs", [t], [loop.state_from_errors(zeros, zeros, ca.DM.zeros(6 * n), t)])
        x0 = np.array(x_star(t0)).ravel()
        jac = ca.Function("loop_jacobians", [x, t, q], [ca.jacobian(f, x), ca.jacobian(f, q), ca.jacobian(tau, x), tau])
        tau0 = np.array(ca.Function("tau", [x, t], [tau])(x0, t0)).ravel()
        A, B, K, _ = (np.array(m) for m in jac(x0, t0, tau0))
        return cls(A=A, B=B, K=K, x0=x0, tau0=tau0, laplacian=np.asarray(scenario.graph.laplacian))

    @functools.cached_property
    def _blocks(self):
        """Each agent's ``(A_i, B_i)``: the plant of one agent depends on its
        own state and force only, so ``A`` and ``B`` are block diagonal."""
        n = self.B.shape[1] // 6
        return [(self.A[12 * i:12 * i + 12, 12 * i:12 * i + 12], self.B[12 * i:12 * i + 12, 6 * i:6 * i + 6])
                for i in range(n)]

    def discrete(self, dt):
        """``(A_d, B_d)`` of the zero-order-hold discretization at `dt`,
        agent by agent (the blocks of `A`, `B`; python-control ``c2d``)."""
        parts = [_c2d(a, b, dt) for a, b in self._blocks]
        return block_diag(*[a for a, _ in parts]), block_diag(*[b for _, b in parts])

    @functools.cached_property
    def modes(self):
        """The loop split along the graph's Laplacian modes, or None.

        For a fleet of one vehicle type linearized at the formation, every
        agent has the same ``(A_i, B_i)`` and the controller couples agents
        only through the consensus ``c = (L kron I) e1`` (and its rate), so
        ``K = I kron K_s + L kron K_c``. With ``L = U diag(lambda_k) U^T``
        the sampled loop ``A_d + B_d K`` is then similar to the block
        diagonal of ``A_d1 + B_d1 (K_s + lambda_k K_c)``: its spectrum is the
        union of n 12 x 12 spectra. The structure is checked on the numbers
        (to 1e-9 of the largest entry of K) before it is used; otherwise None
        and the whole matrix is used.

        Returns
        -------
        dict with ``A1``, ``B1`` and ``gains`` (``K_s + lambda_k K_c`` per
        mode), or None
        """
        n, L = self.B.shape[1] // 6, self.laplacian
        (A1, B1), scale = self._blocks[0], np.abs(self.K).max() or 1.0
        if n < 2 or any(not (np.array_equal(a, A1) and np.array_equal(b, B1)) for a, b in self._blocks):
            return None
        j = int(np.flatnonzero(L[0, 1:])[0]) + 1  # a neighbour of agent 1
        Kc = self.K[0:6, 12 * j:12 * j + 12] / L[0, j]
        Ks = self.K[0:6, 0:12] - L[0, 0] * Kc
        if np.abs(np.kron(np.eye(n), Ks) + np.kron(L, Kc) - self.K).max() > 1e-9 * scale:
            return None
        return {"A1": A1, "B1": B1, "gains": [Ks + lam * Kc for lam in np.linalg.eigvalsh(L)]}

    def spectral_radius(self, dt):
        """Spectral radius of the sampled closed loop ``A_d + B_d K`` (mode
        by mode where `modes` applies)."""
        m = self.modes
        if m is None:
            Ad, Bd = self.discrete(dt)
            return float(np.abs(np.linalg.eigvals(Ad + Bd @ self.K)).max())
        Ad, Bd = _c2d(m["A1"], m["B1"], dt)
        return max(float(np.abs(np.linalg.eigvals(Ad + Bd @ K)).max()) for K in m["gains"])

    @functools.cached_property
    def continuous_eigenvalues(self):
        """Eigenvalues of ``A + B K`` (the continuous-time closed loop)."""
        m = self.modes
        if m is None:
            return np.linalg.eigvals(self.A + self.B @ self.K)
        return np.concatenate([np.linalg.eigvals(m["A1"] + m["B1"] @ K) for K in m["gains"]])

    def largest_stable_dt(self, lo=1e-7, hi=1.0, rtol=1e-4):
        """Largest ``dt`` with spectral radius < 1, by a log scan then bisection.

        Returns ``nan`` if the loop is unstable already at `lo`, ``hi`` if
        stable up to `hi`.
        """
        if self.spectral_radius(lo) >= 1:
            return float("nan")
        grid = np.geomspace(lo, hi, 60)
        stable = lo
        for h in grid[1:]:
            if self.spectral_radius(h) >= 1:
                a, b = stable, h
                while b - a > rtol * a:
                    m = np.sqrt(a * b)
                    a, b = (m, b) if self.spectral_radius(m) < 1 else (a, m)
                return float(a)
            stable = h
        return float(hi)


def _c2d(A, B, dt):
    """Zero-order-hold discretization ``(A_d, B_d)`` (python-control ``c2d``)."""
    sys = control.c2d(control.ss(A, B, np.eye(A.shape[0]), np.zeros((A.shape[0], B.shape[1]))), dt, "zoh")
    return np.asarray(sys.A), np.asarray(sys.B)


def check_sampling_period(scenario, controller=None, lin=None):
    """``sampling-period``: the sampled-data loop is stable at the scenario's
    dt (with the paper's controller, or `controller`, one per agent); `lin`
    its `SampledLinearization` if the caller has it."""
    lin = lin or SampledLinearization.of(scenario, controller=controller)
    dt = scenario.simulation.dt
    claim = ("the sampled-data loop (ZOH, control period dt) is stable at the formation (beyond the paper, "
             "which is continuous-time)")
    bad = [name for name, m in (("A", lin.A), ("B", lin.B), ("K", lin.K), ("tau", lin.tau0))
           if not np.isfinite(m).all()]
    if bad:  # a controller (a user's file) that is not finite at the formation: a violation, not a crash
        return CheckResult("sampling-period", claim, "beyond", "numeric", False, 0, 1, float("nan"),
                           {"dt": dt, "tau": lin.tau0, "nonfinite": ", ".join(bad)},
                           f"the loop's linearization at the formation is not finite ({', '.join(bad)} hold "
                           f"NaN or inf; tau = {np.array2string(lin.tau0, precision=4)}): no stable period")
    rho = lin.spectral_radius(dt)
    dt_max = lin.largest_stable_dt()
    lam = lin.continuous_eigenvalues
    fastest = lam[np.argmax(np.abs(lam))]
    ideal = (f"spectral radius {rho:.8f} at dt = {dt:g} s; largest stable dt = {dt_max:.4g} s "
             f"({dt_max / dt:.3g} x dt); fastest continuous eigenvalue {fastest.real:.4g}{fastest.imag:+.4g}j 1/s; "
             f"max Re(lambda) = {lam.real.max():.4g} 1/s")
    if not scenario.links.ideal:  # the real link decides (SPEC section 14)
        linked = LinkedLoop.of(scenario, lin, dt, scenario.links, controller)
        r = linked.spectral_radius()
        holds = r < 1
        over = " (a delay of at least the cycle: every message is replaced before it arrives)" if linked.overrun else ""
        return CheckResult(
            "sampling-period", claim + ", over the scenario's link (held, delayed messages; loss-free)", "beyond",
            "numeric", holds, 0, int(not holds), 1 - r,
            None if holds else {"dt": dt, "spectral_radius": r, "ideal_spectral_radius": rho},
            f"over the {scenario.links.medium} link ({scenario.links.schedule}, a cycle of {linked.N} periods, "
            f"delays of {min(linked.delays)}-{max(linked.delays)} periods): spectral radius {r:.8f} a period"
            f"{over}; with the ideal link: {ideal}")
    holds = rho < 1
    return CheckResult(
        "sampling-period", claim, "beyond", "numeric", holds, 0, int(not holds),
        1 - rho, None if holds else {"dt": dt, "spectral_radius": rho, "dt_max": dt_max}, ideal)


LINK_CLAIM = ("link-margin (beyond the paper, which assumes every message at once): what the scenario's link "
              "costs the sampled loop, and how much more delay and a longer schedule it stands")
#: Longest schedule searched by `check_link_margin`, in control periods per slot (or message period).
LINK_STEPS_MAX = 40


def check_link_margin(scenario, controller=None, lin=None):
    """``link-margin`` (a finding): the sampled loop's spectral radius per
    period with the ideal link and over the scenario's, the largest fixed
    delay it stands (bisection below the cycle), and the longest slot (or
    message period) in whole control periods up to `LINK_STEPS_MAX`;
    holds iff the loop over the link is stable. n/a under the ideal link."""
    if scenario.links.ideal:
        return CheckResult("link-margin", LINK_CLAIM, "beyond", "numeric", True, 0, 0, float("nan"), None,
                           "not applicable: the ideal link, the paper's assumption (every message at once, every "
                           "period, none lost); with [links] medium = \"acoustic\" its margins are computed",
                           applies=False)
    dt, settings = scenario.simulation.dt, scenario.links
    lin = lin or SampledLinearization.of(scenario, controller=controller)
    base = LinkedLoop.of(scenario, lin, dt, settings, controller)
    edges = scenario.graph.directed_edges
    offsets = [a.offset for a in scenario.agents]

    def radius(s):
        N, phases, delays = link_schedule(s, scenario.n, edges, offsets, dt)
        return dataclasses.replace(base, N=N, phases=phases, delays=delays).spectral_radius()

    rho_ideal, rho = lin.spectral_radius(dt), base.spectral_radius()
    key = "slot" if settings.schedule == "tdma" else "period"
    cycle = settings.interval(scenario.n)
    lo, hi = 0.0, cycle
    if radius(dataclasses.replace(settings, delay=0.0)) >= 1:
        delay_max = float("nan")
    else:
        while hi - lo > 1e-3 * dt:
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if radius(dataclasses.replace(settings, delay=mid)) < 1 else (lo, mid)
        delay_max = lo
    stable = [k for k in range(1, LINK_STEPS_MAX + 1) if radius(dataclasses.replace(settings, **{key: k * dt})) < 1]
    longest = max(stable) * dt if stable else float("nan")
    holds = rho < 1
    detail = (f"spectral radius a period {rho_ideal:.8f} with the ideal link, {rho:.8f} over the scenario's "
              f"({settings.schedule} {key} {getattr(settings, key):g} s, delay {settings.delay:g} s + "
              f"{settings.delay_per_m:g} s/m); it stands a fixed delay up to {delay_max:.4g} s (the scenario's: "
              f"{settings.delay:g} s) and a {key} up to {longest:.4g} s ({LINK_STEPS_MAX} periods searched; the "
              f"scenario's: {getattr(settings, key):g} s); loss-free, every opportunity used")
    return CheckResult("link-margin", LINK_CLAIM, "beyond", "numeric", holds, len(stable), int(not holds), 1 - rho,
                       None if holds else {"spectral_radius": rho, "ideal_spectral_radius": rho_ideal,
                                           "delay_max": delay_max, f"{key}_max": longest}, detail)
