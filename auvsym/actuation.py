"""The actuator layer: from the quantized command to the force the actuators
apply (SPEC section 13; beyond the paper, which assumes a free 6-vector).

Under a scenario's ``[actuation] model = "vehicle"``, each control period
and each agent:

1. **allocation** (`auvsym.allocation`): the commands
   ``u_cmd = argmin |W (B(nu) u - q(tau))|^2 + eps |u|^2`` within the
   actuators' limits at ``nu`` (`auvsym.actuators.command_ranges`), with
   ``B(nu)`` the vehicle's effectiveness (`auvsym.actuators.effectiveness`);
2. **actuator dynamics**: each actuator's state follows its command
   through a first-order lag of time constant ``T_k`` (the exact
   discretization of ``u_dot = (u_cmd - u) / T_k`` over the period with the
   command held: ``u+ = u_cmd + exp(-dt/T_k) (u - u_cmd)``; ``T_k = 0``: no
   lag), its change limited to ``rate_limit dt`` when a rate limit is
   given, and the result kept within the limits at ``nu``. A propeller's
   lag is on its thrust (Fossen's is on its rpm);
3. **applied force**: ``B(nu) u + `` the fins' drag
   (`auvsym.actuators.extra_force`), held over the period, the actuator
   state being that at the period's end (a lag of at most one period).

`ActuatorLayer` builds these as named CasADi Functions: ``actuator_step``
for the simulation (one agent, padded to a fleet-wide number of actuators)
and ``allocation`` for the exported controller; and the unconstrained
allocation ``u_free`` that `verification.actuation_claims` certifies
against the limits.
"""

import functools
import math

import casadi as ca
import numpy as np

from .actuators import command_ranges, effectiveness, extra_force
from .allocation import allocation_function, free_minimizer

__all__ = ["ActuatorLayer", "actuator_layers", "padded_size"]


class ActuatorLayer:
    """The actuator layer of one vehicle (module docstring).

    Parameters
    ----------
    vehicle : auvsym.vehicle.Vehicle
        Flies ``vehicle.flown_actuators`` (its actuators, or the
        generalized-force surrogate of its ``[limits]``).
    settings : auvsym.scenario.ActuationSettings
        The allocation's weights and eps.
    """

    def __init__(self, vehicle, settings):
        self.vehicle = vehicle
        self.actuators = vehicle.flown_actuators
        self.m = len(self.actuators)
        self.weights = tuple(float(w) for w in settings.weights)
        self.eps = float(settings.eps)
        nu = ca.SX.sym("nu", 6)
        B = effectiveness(self.actuators, nu)
        #: ``B`` when it does not depend on ``nu`` (thrusters), else None
        self.constant_B = None if ca.depends_on(B, nu) else np.array(ca.evalf(B))
        self._allocation = allocation_function(self.m, self.weights, self.eps, name="allocate", B=self.constant_B)

    @property
    def names(self):
        """The actuators' names, in order."""
        return tuple(a.name for a in self.actuators)

    def B(self, nu):
        """``B(nu)`` (6 x m)."""
        return effectiveness(self.actuators, nu)

    def ranges(self, nu):
        """``(u_min, u_max)`` at `nu`, (m,) each."""
        return command_ranges(self.actuators, nu)

    def allocate(self, nu, tau_q):
        """``(u, residual, saturated, converged)`` of the allocation at `nu` (`auvsym.allocation`)."""
        return self._within(nu, tau_q, *self.ranges(nu))

    def _within(self, nu, tau_q, lo, hi):
        """`allocate` within the ranges `lo`, `hi` at `nu` computed by the caller."""
        if self.constant_B is not None:  # folded into the allocation's code
            return self._allocation(tau_q, lo, hi)
        return self._allocation(self.B(nu), tau_q, lo, hi)

    def u_free(self, nu, tau_q):
        """The allocation's minimizer without limits (`auvsym.allocation.free_minimizer`),
        (m,), for SX `nu` and `tau_q`: its result whenever it lies strictly inside the limits."""
        return free_minimizer(self.B(nu), tau_q, self.weights, self.eps)

    def force(self, nu, u):
        """The generalized force of the actuator state `u` at `nu`: ``B(nu) u`` plus the fins' drag, (6,)."""
        return self.B(nu) @ u + extra_force(self.actuators, nu, u)

    def lag(self, dt):
        """``(a, r)``, (m,) each: ``u+ = u + clip(a (u_cmd - u), -r, r)``, with
        ``a = 1 - exp(-dt/T)`` (1 without lag) and ``r = rate_limit dt`` (inf without one)."""
        a = [1.0 if x.time_constant == 0 else -math.expm1(-dt / x.time_constant) for x in self.actuators]
        r = [math.inf if getattr(x, "rate_limit", None) is None else x.rate_limit * dt for x in self.actuators]
        return np.array(a), np.array(r)

    def step_function(self, dt, size, allocation=None):
        """``actuator_step(nu, q, u_prev) -> (force, u_cmd, u, residual, saturated, converged)``:
        one agent's allocation, actuator dynamics and applied force over one
        period `dt` (module docstring), the actuator vectors padded with
        zeros to `size` >= m entries (a fleet of several vehicles keeps one
        layout). `allocation`: the exported controller's allocation
        (`allocation_export`, e.g. its compiled C loaded with
        ``casadi.external``) instead of the CasADi one."""
        m = self.m
        # MX, so that the allocation's branch (`auvsym.allocation`) stays a branch
        nu, q, u_prev = ca.MX.sym("nu", 6), ca.MX.sym("q", 6), ca.MX.sym("u_prev", size)
        lo, hi = self.ranges(nu)
        if allocation is None:
            u_cmd, residual, saturated, converged = self._within(nu, q, lo, hi)
        else:
            u_cmd, _, saturated, residual, converged = allocation(nu, q)
        u = self._respond(dt, nu, u_cmd, u_prev[0:m], lo, hi)
        pad = lambda v: ca.vertcat(v, ca.MX.zeros(size - m))  # noqa: E731
        return ca.Function("actuator_step", [nu, q, u_prev],
                           [self.force(nu, u), pad(u_cmd), pad(u), residual, pad(saturated), converged],
                           ["nu", "q", "u_prev"], ["force", "u_cmd", "u", "residual", "saturated", "converged"])

    def _respond(self, dt, nu, u_cmd, old, lo, hi):
        """The actuators' state after one period `dt` from `old` towards the
        commands `u_cmd` (first-order lag, rate limit), within their limits
        `lo`, `hi` at `nu`: the one definition `step_function` and
        `response_function` share."""
        a, r = self.lag(dt)
        change = ca.DM(a) * (u_cmd - old)
        if np.isfinite(r).any():  # an infinite r clips nothing
            change = ca.fmin(ca.fmax(change, -ca.DM(r)), ca.DM(r))
        return ca.fmin(ca.fmax(old + change, lo), hi)

    def response_function(self, dt):
        """``actuator_response(nu, u_cmd, u_prev) -> (force, u)``: the
        actuators' part of `step_function` without the allocation (the plant
        FMU's, whose commands come from the controller's allocation)."""
        nu, u_cmd, u_prev = ca.MX.sym("nu", 6), ca.MX.sym("u_cmd", self.m), ca.MX.sym("u_prev", self.m)
        lo, hi = self.ranges(nu)
        u = self._respond(dt, nu, u_cmd, u_prev, lo, hi)
        return ca.Function("actuator_response", [nu, u_cmd, u_prev], [self.force(nu, u), u],
                           ["nu", "u_cmd", "u_prev"], ["force", "u"])

    def allocation_export(self, name="allocation"):
        """The allocation as the exported controller has it (`auvsym.codegen`):
        ``allocation(nu, tau_q) -> (u, tau_applied, saturated, residual, converged)``,
        ``tau_applied = B(nu) u`` the force the commands produce once the
        actuators have reached them (without the fins' drag, which the
        allocation does not model)."""
        nu, tau_q = ca.MX.sym("nu", 6), ca.MX.sym("tau_q", 6)
        u, residual, saturated, converged = self.allocate(nu, tau_q)
        # dense: the C API's structs hold every entry (a vehicle's B has structural zeros, e.g. REMUS's roll row)
        outs = [ca.densify(v) for v in (u, self.B(nu) @ u, saturated, residual, converged)]
        return ca.Function(name, [nu, tau_q], outs,
                           ["nu", "tau_q"], ["u", "tau_applied", "saturated", "residual", "converged"])


def actuator_layers(scenario):
    """``{vehicle digest: ActuatorLayer}`` of the fleet's vehicles, or ``{}``
    under the paper's ideal actuation."""
    if scenario.actuation.ideal:
        return {}
    return {d: _layer(v, scenario.actuation) for d, (v, _) in scenario.vehicles.items()}


@functools.lru_cache(maxsize=64)
def _layer(vehicle, settings):
    """One `ActuatorLayer` per vehicle and settings (its allocation Function is
    built once: a run, its code and its checks ask for it several times)."""
    return ActuatorLayer(vehicle, settings)


def padded_size(scenario):
    """The fleet-wide number of actuator entries per agent: the most any of its
    vehicles flies (0 under ideal actuation)."""
    layers = actuator_layers(scenario)
    return max((layer.m for layer in layers.values()), default=0)
