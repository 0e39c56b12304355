"""The sampled loop over a real link: the held, delayed messages as extra states.

Theorem 1 is continuous-time and loss-free; `sampling_period` adds the
zero-order hold of a digital controller. Over an acoustic link
(`auvsym.links`) the consensus of eq. (23) uses held messages instead: each
link's message ``e1i - e1j`` (the quantizer replaced by the identity, as in
the sampling-period check) is sent at its sender's opportunity (its TDMA
slot, or the message period), arrives ``D`` control periods later (the
first sample at or after ``delay + delay_per_m |d_i - d_j|``, the distance
between the two slots of the formation), and is held until the next. With
each link's held value and the one in flight as extra states, one control
period is a linear map that depends on the period's phase in the cycle of
``N`` periods (the TDMA cycle or the message period); the loop is stable iff
the monodromy, the product of the ``N`` maps, has spectral radius below 1.
`LinkedLoop.spectral_radius` reports its ``N``-th root (per period, to
compare with the ideal link's).

Evaluated loss-free, every opportunity used: in the linear regime every
quantized message changes, so ``on-change`` sends at every opportunity too;
losses make the held messages older than this analysis assumes.
"""

import dataclasses
import math

import casadi as ca
import numpy as np

from auvsym.closed_loop import FleetClosedLoop
from auvsym.links import LinkSettings, steps_of
from auvsym.scenario import MeasurementQuantizer

__all__ = ["LinkedLoop", "delay_steps", "link_schedule"]


def delay_steps(delay, dt):
    """Control periods from a send to the sample that first holds it: ``ceil(delay / dt)`` (as `auvsym.links`)."""
    return max(0, math.ceil(delay / dt - 1e-6))


def link_schedule(settings, n, edges, offsets, dt):
    """``(N, phases, delays)``: the cycle in control periods, each link's send
    phase in it and its delay in periods (module docstring)."""
    if settings.schedule == "tdma":
        slot = steps_of(settings.slot, dt)
        N, phase = n * slot, [j * slot for _, j, _ in edges]
    else:
        N, phase = steps_of(settings.period, dt), [0] * len(edges)
    delays = [delay_steps(settings.delay + settings.delay_per_m * float(np.linalg.norm(np.subtract(offsets[i],
                                                                                                   offsets[j]))), dt)
              for i, j, _ in edges]
    return N, phase, delays


@dataclasses.dataclass
class LinkedLoop:
    """One control period of the linearized fleet over its links, by phase.

    ``x+ = Ad x + Bd tau``, ``tau = Kx x + Kc c``, ``c = G held``; link l
    carries ``E_l x`` (its receiver's ``e1`` less its sender's), sent at
    phase ``phases[l]`` of a cycle of ``N`` periods and held ``delays[l]``
    periods later. Generic in the agents' state size, so that a test can
    give scalar agents (a closed form)."""

    Ad: np.ndarray  #: (nx, nx)
    Bd: np.ndarray  #: (nx, nu)
    Kx: np.ndarray  #: (nu, nx)
    Kc: np.ndarray  #: (nu, nc)
    G: np.ndarray  #: (nc, nm): the consensus of the held messages
    E: list  #: per link, (w, nx): its message as a linear function of x
    phases: list
    delays: list
    N: int

    @property
    def overrun(self):
        """Whether some link's delay is at least the cycle: each message is replaced before it arrives."""
        return any(d >= self.N for d in self.delays)

    def step(self, p):
        """The map of the period at phase `p` on ``z = [x, held, flight]``."""
        nx, w = self.Ad.shape[0], self.E[0].shape[0]
        m = len(self.E)
        nz = nx + 2 * m * w
        held = lambda l: slice(nx + l * w, nx + (l + 1) * w)  # noqa: E731
        flight = lambda l: slice(nx + (m + l) * w, nx + (m + l + 1) * w)  # noqa: E731
        T = np.eye(nz)
        for l in range(m):  # 1. due: the one in flight becomes the held one
            if self.delays[l] > 0 and p == (self.phases[l] + self.delays[l]) % self.N:
                S = np.eye(nz)
                S[held(l), :] = 0.0
                S[held(l), flight(l)] = np.eye(w)
                T = S @ T
        for l in range(m):  # 2. sent (and 3. held at once without delay)
            if p == self.phases[l]:
                S = np.eye(nz)
                S[flight(l), :] = 0.0
                S[flight(l), :nx] = self.E[l]
                if self.delays[l] == 0:
                    S[held(l), :] = 0.0
                    S[held(l), :nx] = self.E[l]
                T = S @ T
        P = np.eye(nz)
        P[:nx, :] = 0.0
        P[:nx, :nx] = self.Ad + self.Bd @ self.Kx
        P[:nx, nx:nx + m * w] = self.Bd @ self.Kc @ self.G
        return P @ T

    def monodromy(self):
        """The product of the ``N`` maps of a cycle. Between the phases where a
        link sends or delivers the map is the same (the plant with the held
        messages), so a run of them is one matrix power: the cost grows with
        the links, not with ``N`` (a slot of hours at a 20 Hz loop is cheap)."""
        events = sorted({p % self.N for p in self.phases}
                        | {(p + d) % self.N for p, d in zip(self.phases, self.delays) if d > 0})
        quiet = self.step(next(p for p in range(self.N + 1) if p not in events)) if len(events) < self.N else None
        M = np.eye(self.Ad.shape[0] + 2 * len(self.E) * self.E[0].shape[0])
        at = 0
        for p in events + [self.N]:
            if p > at:
                M = np.linalg.matrix_power(quiet, p - at) @ M
            if p < self.N:
                M = self.step(p) @ M
            at = p + 1
        return M

    def spectral_radius(self):
        """The monodromy's spectral radius to the power ``1 / N`` (per control period); inf on overrun."""
        if self.overrun:
            return math.inf
        return float(np.abs(np.linalg.eigvals(self.monodromy())).max()) ** (1.0 / self.N)

    @classmethod
    def of(cls, scenario, lin, dt, settings, controller=None):
        """The linked loop of `scenario` at control period `dt` over the link
        `settings`, from the ideal loop's linearization `lin`
        (`verification.sampling_period.SampledLinearization`)."""
        # the links are not the plant's or the law's: off here (unquantized messages would not fit them)
        unq = scenario.with_changes(measurement=MeasurementQuantizer("none", 0.0, scenario.measurement.u0),
                                    links=LinkSettings())
        loop = FleetClosedLoop(unq, controller)
        n = scenario.n
        x, t, c = loop.x, loop.t, ca.SX.sym("c", 3 * n)
        cs = [c[3 * i:3 * i + 3] for i in range(n)]
        tau = ca.vertcat(*loop.control(x, t, cs, [ca.SX.zeros(3)] * n)["tau"])
        e1 = ca.vertcat(*loop.errors(x, t)[0])
        jac = ca.Function("link_jacobians", [x, t, c], [ca.jacobian(tau, x), ca.jacobian(tau, c), ca.jacobian(e1, x)])
        Kx, Kc, E1 = (np.array(v) for v in jac(lin.x0, 0.0, np.zeros(3 * n)))
        edges = scenario.graph.directed_edges
        G = np.zeros((3 * n, 3 * len(edges)))
        for l, (i, _, a) in enumerate(edges):
            G[3 * i:3 * i + 3, 3 * l:3 * l + 3] = a * np.eye(3)
        E = [E1[3 * i:3 * i + 3] - E1[3 * j:3 * j + 3] for i, j, _ in edges]
        N, phases, delays = link_schedule(settings, n, edges, [a.offset for a in scenario.agents], dt)
        Ad, Bd = lin.discrete(dt)
        return cls(Ad=Ad, Bd=Bd, Kx=Kx, Kc=Kc, G=G, E=E, phases=phases, delays=delays, N=N)
