"""The sampling-period check: is the scenario's control period short enough?

The paper's analysis is in continuous time; a digital controller holds tau
over each period ``dt`` (zero-order hold, SPEC section 10). With
``k_ev = 1000`` on a 0.15 kg m^2 roll inertia the velocity loop is fast, so
``dt`` matters. We linearize the fleet closed loop at the formation on the
reference at ``t = 0`` (``e1 = e2 = e_v = 0``; quantizers replaced by the
identity, since they have no derivative; the time-varying reference frozen),
with CasADi Jacobians ``A = df/dx``, ``B = df/dtau``, ``K = dtau/dx``;
discretize the plant with zero-order hold (python-control ``c2d``) and report
the spectral radius of ``A_d + B_d K`` at ``dt`` and the largest stable
``dt`` (bisection).
"""

import dataclasses
import functools

import casadi as ca
import control
import numpy as np

from auvsym.closed_loop import FleetClosedLoop
from auvsym.scenario import MeasurementQuantizer

from .results import CheckResult

__all__ = ["SampledLinearization", "check_sampling_period"]


@dataclasses.dataclass
class SampledLinearization:
    """Continuous-time linearization of the fleet loop at the formation."""

    A: np.ndarray  #: (12n, 12n) plant Jacobian df/dx
    B: np.ndarray  #: (12n, 6n) plant Jacobian df/dtau
    K: np.ndarray  #: (6n, 12n) controller Jacobian dtau/dx
    x0: np.ndarray  #: linearization point
    tau0: np.ndarray  #: control at the linearization point

    @classmethod
    def of(cls, scenario, t0=0.0):
        """Linearize `scenario`'s fleet at the formation at time `t0`."""
        unq = scenario.with_changes(measurement=MeasurementQuantizer("none", 0.0, scenario.measurement.u0))
        loop = FleetClosedLoop(unq)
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
        return cls(A=A, B=B, K=K, x0=x0, tau0=tau0)

    def discrete(self, dt):
        """``(A_d, B_d)`` of the zero-order-hold discretization at `dt`."""
        sys = control.c2d(control.ss(self.A, self.B, np.eye(self.A.shape[0]),
                                     np.zeros((self.A.shape[0], self.B.shape[1]))), dt, "zoh")
        return np.asarray(sys.A), np.asarray(sys.B)

    def spectral_radius(self, dt):
        """Spectral radius of the sampled closed loop ``A_d + B_d K``."""
        Ad, Bd = self.discrete(dt)
        return float(np.abs(np.linalg.eigvals(Ad + Bd @ self.K)).max())

    @functools.cached_property
    def continuous_eigenvalues(self):
        """Eigenvalues of ``A + B K`` (the continuous-time closed loop)."""
        return np.linalg.eigvals(self.A + self.B @ self.K)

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


def check_sampling_period(scenario):
    """``sampling-period``: the sampled-data loop is stable at the scenario's dt."""
    lin = SampledLinearization.of(scenario)
    dt = scenario.simulation.dt
    rho = lin.spectral_radius(dt)
    dt_max = lin.largest_stable_dt()
    lam = lin.continuous_eigenvalues
    fastest = lam[np.argmax(np.abs(lam))]
    holds = rho < 1
    return CheckResult(
        "sampling-period", "the sampled-data loop (ZOH, control period dt) is stable at the formation "
        "(beyond the paper, which is continuous-time)", "beyond", "numeric", holds, 0, int(not holds),
        1 - rho, None if holds else {"dt": dt, "spectral_radius": rho, "dt_max": dt_max},
        f"spectral radius {rho:.8f} at dt = {dt:g} s; largest stable dt = {dt_max:.4g} s "
        f"({dt_max / dt:.3g} x dt); fastest continuous eigenvalue {fastest.real:.4g}{fastest.imag:+.4g}j 1/s; "
        f"max Re(lambda) = {lam.real.max():.4g} 1/s")
