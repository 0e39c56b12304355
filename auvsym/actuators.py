"""Actuators of a vehicle and their effectiveness matrix ``B(nu)`` (SPEC section 13).

The paper assumes a free 6-vector ``tau`` (eq. (3)); a real vehicle has ``m``
actuators, each with a command ``u_k`` and limits. SPEC section 13 writes the
applied force as ``B(nu) u``, so each actuator's command is chosen so that
its generalized force (body frame, ``[X, Y, Z, K, M, N]``) is **linear in the
command**, and ``B(nu)`` (6 x m) is then exactly ``ca.jacobian`` of the
summed force with respect to the commands, independent of the command:

* `Thruster`: the command is its thrust ``T`` (N), force ``[T d; r x T d]``.
  Linear in the command.
* `Fin`: the command is its angle ``delta`` (rad); the lift
  ``-1/2 rho U^2 A C_L delta`` (Fossen's ``Y_r``, ``Z_s``) is linear in it.
  Fossen's induced drag ``-1/2 rho U^2 A C_L delta^2`` in surge is **not**
  (second order in ``delta``): it is `Fin.drag`, outside ``B``.
* `Propeller`: Fossen's thrust is **not** linear in the rpm ``n``
  (``|n| n`` and ``|n| V_a`` terms, `Propeller.thrust`), and at speed it is
  not even monotone in ``n``. Its command is therefore thrust-like: the
  open-water thrust ``T`` (N), force ``[(1 - t) T, 0, 0, 0, 0, 0]`` with the
  thrust deduction ``t``; its range at ``nu`` is
  ``[thrust(nu, -n_max), thrust(nu, n_max)]`` (every value in it is reached
  by some ``|n| <= n_max``, the thrust being continuous in ``n``).
  Fossen's propeller-induced roll moment (``K_prop / 10``) is not modelled.

The REMUS 100 numbers are those of Fossen's Python Vehicle Simulator,
``vehicles/remus100.py`` (``remus100.dynamics``); the built-in vehicle file
cites each one. A `Channel` is one generalized-force channel of the
``[limits]`` box (the *generalized-force surrogate*, `surrogate`): ``B = I``
on the channels with a positive limit.

`auvsym.actuation` puts them in the loop (allocation, lag, applied force)
under a scenario's ``[actuation] model = "vehicle"``.
"""

import dataclasses
import math

import casadi as ca
import numpy as np

__all__ = ["Actuator", "Thruster", "Propeller", "Fin", "Channel", "KINDS", "read_actuators", "surrogate",
           "effectiveness", "effectiveness_function", "command_ranges", "extra_force", "Actuation",
           "actuation_rank", "to_data"]

#: Density of sea water, kg/m^3 (Fossen's ``rho`` in ``remus100.py``).
RHO_SEA = 1026.0
#: How far from 1 the length of a direction in a vehicle file may be (it is
#: then normalized); farther is an error.
DIRECTION_TOLERANCE = 1e-3


def _expr(nu):
    """`nu` as a CasADi value (NumPy arrays and lists become ``DM``)."""
    return nu if isinstance(nu, (ca.SX, ca.MX, ca.DM)) else ca.DM(np.asarray(nu, dtype=float).reshape(-1))


def _wrench(r, f):
    """The 6-vector ``[f; r x f]`` of a force `f` applied at `r` (body frame)."""
    return ca.vertcat(f, ca.cross(ca.DM(r), f))


@dataclasses.dataclass(frozen=True)
class Actuator:
    """One actuator: its command, its generalized force and its limits.

    Subclasses give `force` (linear in the command) and `command_range`.
    """

    name: str
    time_constant: float  #: s, first-order lag: of the thrust (thruster), rpm (propeller), angle (fin)

    kind = ""

    def force(self, nu, u):
        """Generalized force of command `u` at body velocity `nu`, shape (6,)."""
        raise NotImplementedError

    def command_range(self, nu):
        """``(min, max)`` of the command at `nu` (expressions or floats)."""
        raise NotImplementedError


@dataclasses.dataclass(frozen=True)
class Thruster(Actuator):
    """A thruster of fixed position and direction; command: its thrust (N)."""

    position: tuple = (0.0, 0.0, 0.0)  #: m, body frame
    direction: tuple = (1.0, 0.0, 0.0)  #: unit vector, body frame
    thrust: tuple = (0.0, 0.0)  #: N, (min, max); min < max, asymmetric allowed
    rate_limit: float | None = None  #: N/s, largest |dT/dt|, or None

    kind = "thruster"

    def force(self, nu, u):
        return _wrench(self.position, ca.DM(self.direction) * u)

    def command_range(self, nu):
        return self.thrust


@dataclasses.dataclass(frozen=True)
class Propeller(Actuator):
    """Fossen's REMUS 100 propeller (``remus100.dynamics``), on the body x axis.

    ``thrust(nu, n)`` is Fossen's ``X_prop``: with ``n`` in rps,
    ``V_a = (1 - w) U``, ``U = |nu[0:3]|``,
    ``rho D^4 (K_T0 |n| n + (K_Tmax - K_T0) / J_max (V_a / D) |n|)`` for
    ``n > 0`` and ``rho D^4 K_T0 |n| n`` otherwise. The command is that
    thrust (N); see the module docstring.
    """

    rpm_max: float = 1525.0  #: rpm, |n| <= rpm_max
    diameter: float = 0.14  #: m, D
    thrust_deduction: float = 0.1  #: t, the hull sees (1 - t) T
    wake_fraction: float = 0.056  #: w, V_a = (1 - w) U
    kt0: float = 0.4566  #: K_T at J = 0
    kt_max: float = 0.1798  #: K_T at J = ja_max
    ja_max: float = 0.6632  #: advance number of the linear K_T fit's end point
    density: float = RHO_SEA  #: kg/m^3

    kind = "propeller"

    def thrust(self, nu, n_rpm):
        """Fossen's open-water thrust ``X_prop`` (N) at rpm `n_rpm`."""
        nu, n = _expr(nu), n_rpm / 60.0
        Va = (1.0 - self.wake_fraction) * ca.norm_2(nu[0:3])
        base = self.density * self.diameter ** 4
        slope = (self.kt_max - self.kt0) / self.ja_max
        forward = base * (self.kt0 * ca.fabs(n) * n + slope * (Va / self.diameter) * ca.fabs(n))
        return ca.if_else(n > 0, forward, base * self.kt0 * ca.fabs(n) * n)

    def force(self, nu, u):
        return ca.vertcat((1.0 - self.thrust_deduction) * u, ca.DM.zeros(5, 1))

    def command_range(self, nu):
        return self.thrust(nu, -self.rpm_max), self.thrust(nu, self.rpm_max)


@dataclasses.dataclass(frozen=True)
class Fin(Actuator):
    """A control fin (Fossen's tail rudder / stern plane); command: its angle (rad).

    Lift ``f = -1/2 rho U^2 A C_L delta`` along `direction` at `position`,
    ``U^2 = u^2 + (direction . v)^2`` (the flow in the fin's plane: Fossen's
    ``U_rh`` for a rudder, ``U_rv`` for a stern plane).
    """

    position: tuple = (0.0, 0.0, 0.0)  #: m, body frame (Fossen: x = -L/2)
    direction: tuple = (0.0, 1.0, 0.0)  #: unit, normal to body x: the lift axis
    area: float = 0.0  #: m^2, A
    lift_coefficient: float = 0.0  #: 1/rad, C_L (Fossen's CL_delta)
    angle_max: float = math.radians(15)  #: rad, |delta| <= angle_max < pi/2
    density: float = RHO_SEA  #: kg/m^3

    kind = "fin"

    def _pressure(self, nu):
        """``1/2 rho U^2 A C_L`` (N/rad)."""
        nu = _expr(nu)
        v = ca.dot(ca.DM(self.direction), nu[0:3])
        return 0.5 * self.density * (nu[0] ** 2 + v ** 2) * self.area * self.lift_coefficient

    def force(self, nu, u):
        return _wrench(self.position, -self._pressure(nu) * u * ca.DM(self.direction))

    def drag(self, nu, u):
        """Fossen's fin drag ``-1/2 rho U^2 A C_L delta^2`` in surge (not in ``B``), shape (6,)."""
        return _wrench(self.position, ca.vertcat(-self._pressure(nu) * u ** 2, 0, 0))

    def command_range(self, nu):
        return -self.angle_max, self.angle_max


@dataclasses.dataclass(frozen=True)
class Channel(Actuator):
    """One channel of the generalized-force surrogate (`surrogate`): its
    command is the generalized force of that channel itself, within
    ``[-limit, limit]``; no lag (``time_constant = 0``)."""

    channel: int = 0  #: 0..5: X, Y, Z, K, M, N
    limit: float = 0.0  #: N or N m, > 0

    kind = "channel"

    def force(self, nu, u):
        e = ca.DM.zeros(6, 1)
        e[self.channel] = 1.0
        return e * u

    def command_range(self, nu):
        return -self.limit, self.limit


#: The actuator types of a vehicle file's ``[[actuator]]`` tables.
KINDS = {cls.kind: cls for cls in (Thruster, Propeller, Fin)}

_CHANNELS = ("X", "Y", "Z", "K", "M", "N")


def surrogate(limits):
    """The generalized-force surrogate of a vehicle's ``[limits]`` box
    (`auvsym.vehicle.VehicleLimits`): one `Channel` per channel with a
    positive limit (a zero limit is a channel the vehicle cannot actuate)."""
    bounds = tuple(limits.force) + tuple(limits.moment)
    return tuple(Channel(name=f"{_CHANNELS[k]}_surrogate", time_constant=0.0, channel=k, limit=float(b))
                 for k, b in enumerate(bounds) if b > 0)


def command_ranges(actuators, nu):
    """``(u_min, u_max)`` of the commands at `nu`, each (m,) (CasADi expressions)."""
    pairs = [a.command_range(nu) for a in actuators]
    return ca.vertcat(*[p[0] for p in pairs]), ca.vertcat(*[p[1] for p in pairs])


def extra_force(actuators, nu, u):
    """The part of the actuators' force that is not ``B(nu) u``: the fins'
    drag (`Fin.drag`), shape (6,). The allocation does not see it; the plant
    does."""
    total = ca.DM.zeros(6, 1)
    for k, a in enumerate(actuators):
        if isinstance(a, Fin):
            total = total + a.drag(nu, u[k])
    return total


def to_data(actuator):
    """An actuator as plain data (its kind and fields): the vehicle's digest
    and the codegen manifest."""
    return {"type": actuator.kind, **dataclasses.asdict(actuator)}


# ----- the effectiveness matrix -------------------------------------------------

def effectiveness(actuators, nu):
    """``B(nu)``, shape (6, m): ``ca.jacobian`` of the summed force of
    `actuators` with respect to their commands (SPEC section 13).

    Every actuator's force is linear in its command (module docstring), so
    ``B(nu) u`` is the applied force exactly and ``B`` does not depend on ``u``.
    """
    if not actuators:
        return ca.SX.zeros(6, 0) if isinstance(nu, ca.SX) else ca.DM.zeros(6, 0)
    u = ca.SX.sym("u", len(actuators))
    nu_s = ca.SX.sym("nu", 6)
    total = sum((a.force(nu_s, u[k]) for k, a in enumerate(actuators)), ca.SX.zeros(6, 1))
    B = ca.Function("B", [nu_s, u], [ca.jacobian(total, u)])
    return B(nu, ca.DM.zeros(len(actuators)))


def effectiveness_function(actuators):
    """The named Function ``actuator_B(nu) -> B``, ``B`` shape (6, m)."""
    nu = ca.SX.sym("nu", 6)
    return ca.Function("actuator_B", [nu], [effectiveness(actuators, nu)], ["nu"], ["B"])


@dataclasses.dataclass(frozen=True)
class Actuation:
    """Rank of ``B(nu)`` at one velocity: the evidence of ``full-actuation``."""

    nu: tuple  #: the body velocity, shape (6,)
    rank: int  #: numerical rank of B(nu)
    singular_values: tuple  #: of B(nu), descending (min(6, m) of them)
    tolerance: float  #: singular values above it count


def actuation_rank(actuators, nu, rtol=1e-9):
    """Rank and singular values of ``B(nu)`` at the velocity `nu` (shape (6,)).

    A singular value counts when it exceeds ``rtol`` times the largest (and
    is positive); an empty or all-zero ``B`` has rank 0.
    """
    nu = np.asarray(nu, dtype=float).reshape(6)
    B = np.asarray(effectiveness_function(actuators)(nu), dtype=float).reshape(6, len(actuators))
    s = np.linalg.svd(B, compute_uv=False) if B.size else np.zeros(0)
    tol = rtol * (s.max() if s.size else 0.0)
    rank = int(np.sum(s > tol)) if s.size and s.max() > 0 else 0
    return Actuation(nu=tuple(float(x) for x in nu), rank=rank,
                     singular_values=tuple(float(x) for x in s), tolerance=float(tol))


# ----- reading a vehicle file's [[actuator]] tables ----------------------------

_POSITIVE = dict(check=lambda x: x > 0, reason="must be positive")


def _unit(t, key, default=None):
    """A direction of the file: a 3-vector of length 1 within
    `DIRECTION_TOLERANCE`, returned normalized."""
    d = t.vector(key, 3) if default is None else t.vector(key, 3, default=default)
    length = math.sqrt(sum(x * x for x in d))
    if abs(length - 1.0) > DIRECTION_TOLERANCE:
        raise t.error(key, list(d), f"must be a unit vector (length {length:.6g}, "
                                    f"tolerance {DIRECTION_TOLERANCE:g})")
    return tuple(x / length for x in d)


def _read_thruster(t, name):
    lo, hi = t.vector("thrust", 2)
    if not lo < hi:
        raise t.error("thrust", [lo, hi], "must be [min, max] with min < max")
    rate = t.number("rate_limit", **_POSITIVE) if t.has("rate_limit") else None
    return Thruster(name=name, time_constant=t.number("time_constant", **_POSITIVE),
                    position=t.vector("position", 3), direction=_unit(t, "direction"),
                    thrust=(lo, hi), rate_limit=rate)


def _read_propeller(t, name):
    fraction = dict(check=lambda x: 0 <= x < 1, reason="must be in [0, 1)")
    kw = {key: t.number(key, **_POSITIVE) for key in ("rpm_max", "diameter", "kt0", "ja_max")}
    kw["kt_max"] = t.number("kt_max")
    kw.update({key: t.number(key, **fraction) for key in ("thrust_deduction", "wake_fraction")})
    kw["density"] = t.number("density", RHO_SEA, **_POSITIVE)
    return Propeller(name=name, time_constant=t.number("time_constant", **_POSITIVE), **kw)


def _read_fin(t, name):
    direction = _unit(t, "direction")
    if abs(direction[0]) > DIRECTION_TOLERANCE:
        raise t.error("direction", list(direction), "a fin's lift axis must be normal to the body x axis")
    angle = t.number("angle_max", check=lambda x: 0 < x < math.pi / 2, reason="must be in (0, pi/2) rad")
    return Fin(name=name, time_constant=t.number("time_constant", **_POSITIVE),
               position=t.vector("position", 3), direction=direction,
               area=t.number("area", **_POSITIVE), lift_coefficient=t.number("lift_coefficient", **_POSITIVE),
               angle_max=angle, density=t.number("density", RHO_SEA, **_POSITIVE))


_READERS = {"thruster": _read_thruster, "propeller": _read_propeller, "fin": _read_fin}


def read_actuators(reader):
    """The ``[[actuator]]`` tables of a vehicle file, validated: a tuple of
    `Actuator` (empty without the key).

    Parameters
    ----------
    reader : auvsym.validation.TableReader
        The vehicle file's top-level table. A bad value raises its
        ``error_cls`` naming the file, the key (``actuator[2].direction``)
        and the value; unknown keys are refused.
    """
    if not reader.has("actuator"):
        return ()
    out = []
    for k, t in enumerate(reader.tables("actuator", "actuator")):
        kind = t.string("type", choices=tuple(_READERS))
        name = t.name("name", f"{kind}{k + 1}")
        if any(a.name == name for a in out):
            raise t.error("name", name, "another actuator of this vehicle has this name")
        out.append(_READERS[kind](t, name))
        t.finish()
    return tuple(out)
