"""Rigid-body and hydrodynamic model of one AUV, eq. (3) of the paper.

``M nu_dot + C(nu) nu + D(nu) nu + g(eta) = q(tau)`` with the structure of
SPEC section 2:

* ``M = M_RB + M_A``, ``M_RB = H(r_g)^T diag(m, m, m, Ix, Iy, Iz) H(r_g)``;
* ``C(nu)`` built from ``M`` by the momentum formula (skew by construction;
  because the formula is linear in the mass matrix, ``C_RB + C_A`` equals the
  formula applied to ``M`` once);
* ``D(nu) = D_L + diag(d_Q * |nu|)``;
* ``g(eta) = -[f_g + f_b; r_g x f_g + r_b x f_b]``, ``f_g = R^T [0, 0, W]``,
  ``f_b = -R^T [0, 0, B]``.

Vehicles are TOML data files; ``remus100`` and ``bluerov2-heavy`` are built in. A file may list
its actuators (``[[actuator]]``, `auvsym.actuators`); the ``[limits]`` box is
the *generalized-force surrogate* (``B = I``, limits per channel, SPEC
section 13).
"""

import dataclasses
import functools
import os
from pathlib import Path

import casadi as ca
import numpy as np

from .actuators import effectiveness, read_actuators, surrogate, to_data
from .errors import VehicleError
from .files import digest as content_digest
from .files import read_input
from .kinematics import J, rotation, skew
from .validation import TableReader, check_name

__all__ = ["Vehicle", "VehicleLimits", "load_vehicle", "builtin_vehicles",
           "coriolis_from_mass"]

_DATA = Path(__file__).parent / "data" / "vehicles"


@dataclasses.dataclass(frozen=True)
class VehicleLimits:
    """The *generalized-force surrogate* of the actuators (SPEC section 13):
    ``B = I`` with a limit per channel, what a vehicle of this class can
    physically produce (for plausibility statements only; the control law
    itself is unconstrained)."""

    force: tuple  #: N, max |X|, |Y|, |Z|
    moment: tuple  #: N m, max |K|, |M|, |N|
    speed: float  #: m/s, max surge speed


@dataclasses.dataclass(frozen=True)
class Vehicle:
    """Parameters of one AUV (SI units, body frame).

    Use `load_vehicle` to build one from a TOML file or a built-in name.
    A vehicle's identity is its numbers (`digest`): two vehicles with the
    same numbers compare equal whatever their names, and two with the same
    name but other numbers do not.
    """

    name: str = dataclasses.field(compare=False)
    description: str = dataclasses.field(compare=False)
    mass: float  #: kg
    inertia: tuple  #: kg m^2, (Ix, Iy, Iz) about the CG
    r_g: tuple  #: m, centre of gravity
    r_b: tuple  #: m, centre of buoyancy
    weight: float  #: N, W
    buoyancy: float  #: N, B
    added_mass: tuple  #: diag of M_A (kg, kg m^2)
    linear_damping: tuple  #: diag of D_L
    quadratic_damping: tuple  #: d_Q, ``D = D_L + diag(d_Q |nu|)``
    limits: VehicleLimits | None = None
    #: The vehicle file's actuators (`auvsym.actuators`), in file order; part
    #: of `digest` and of equality (a scenario's ``[actuation] model =
    #: "vehicle"`` flies them).
    actuators: tuple = ()
    source: str = dataclasses.field(default="<memory>", compare=False)

    @functools.cached_property
    def digest(self):
        """SHA-256 of the vehicle's numbers (canonical JSON): its identity in
        caches, verification and reports."""
        numbers = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.compare}
        numbers["limits"] = dataclasses.asdict(self.limits) if self.limits else None
        if self.actuators:  # absent when empty: the digests of vehicles without actuators stay as they were
            numbers["actuators"] = [to_data(a) for a in self.actuators]
        else:
            numbers.pop("actuators")
        return content_digest(numbers)

    @functools.cached_property
    def flown_actuators(self):
        """What ``[actuation] model = "vehicle"`` flies: the file's actuators,
        else the generalized-force surrogate of its ``[limits]`` box
        (`auvsym.actuators.surrogate`), else ``()`` (it cannot be flown)."""
        if self.actuators:
            return self.actuators
        return surrogate(self.limits) if self.limits else ()

    @property
    def label(self):
        """``name`` and the first 12 hex digits of `digest`, as shown to users."""
        return f"{self.name} ({self.digest[:12]})"

    # ----- constant matrices (NumPy) -------------------------------------
    @functools.cached_property
    def M_RB(self):
        """Rigid-body inertia matrix, shape (6, 6)."""
        m = self.mass
        Ix, Iy, Iz = self.inertia
        H = np.block([[np.eye(3), _skew_np(self.r_g).T],
                      [np.zeros((3, 3)), np.eye(3)]])
        return H.T @ np.diag([m, m, m, Ix, Iy, Iz]) @ H

    @functools.cached_property
    def M_A(self):
        """Added-mass matrix, shape (6, 6)."""
        return np.diag(self.added_mass)

    @functools.cached_property
    def M(self):
        """Total inertia matrix ``M_RB + M_A``, shape (6, 6)."""
        return self.M_RB + self.M_A

    @functools.cached_property
    def D_L(self):
        """Linear damping matrix, shape (6, 6)."""
        return np.diag(self.linear_damping)

    # ----- symbolic terms (accept SX/MX/DM/NumPy) -------------------------
    def B(self, nu):
        """Effectiveness matrix of the actuators at ``nu``, shape (6, m)
        (`auvsym.actuators.effectiveness`)."""
        return effectiveness(self.actuators, nu)

    def C(self, nu):
        """Coriolis-centripetal matrix ``C(nu) = C_RB(nu) + C_A(nu)``, shape (6, 6)."""
        return coriolis_from_mass(self.M, nu)

    def D(self, nu):
        """Damping matrix ``D_L + diag(d_Q * |nu|)``, shape (6, 6)."""
        return ca.DM(self.D_L) + ca.diag(ca.DM(self.quadratic_damping) * ca.fabs(nu))

    def g(self, eta):
        """Restoring forces ``g(eta)``, shape (6,)."""
        Rt = rotation(eta[3:6]).T
        f_g = ca.mtimes(Rt, ca.DM([0, 0, self.weight]))
        f_b = -ca.mtimes(Rt, ca.DM([0, 0, self.buoyancy]))
        r_g, r_b = ca.DM(self.r_g), ca.DM(self.r_b)
        return -ca.vertcat(f_g + f_b, ca.cross(r_g, f_g) + ca.cross(r_b, f_b))

    def nu_dot(self, eta, nu, force):
        """Acceleration from eq. (3): ``M^{-1} (force - C nu - D nu - g)``.

        ``force`` is the applied generalized force (``q(tau)`` plus any
        disturbance), shape (6,).
        """
        rhs = force - ca.mtimes(self.C(nu), nu) - ca.mtimes(self.D(nu), nu) - self.g(eta)
        return ca.mtimes(ca.DM(np.linalg.inv(self.M)), rhs)

    # ----- named CasADi Functions and numeric evaluation -----------------
    @functools.cached_property
    def functions(self):
        """Named ``ca.Function`` objects: ``C``, ``D``, ``g``, ``dynamics``.

        ``dynamics(eta, nu, force) -> (eta_dot, nu_dot)`` is the 12-state
        plant of eqs. (1) and (3).
        """
        eta, nu, f = ca.SX.sym("eta", 6), ca.SX.sym("nu", 6), ca.SX.sym("force", 6)
        return {
            "C": ca.Function("vehicle_C", [nu], [self.C(nu)], ["nu"], ["C"]),
            "D": ca.Function("vehicle_D", [nu], [self.D(nu)], ["nu"], ["D"]),
            "g": ca.Function("vehicle_g", [eta], [self.g(eta)], ["eta"], ["g"]),
            "dynamics": ca.Function(
                "vehicle_dynamics", [eta, nu, f],
                [ca.mtimes(J(eta), nu), self.nu_dot(eta, nu, f)],
                ["eta", "nu", "force"], ["eta_dot", "nu_dot"]),
        }

    def evaluate(self, term, *args):
        """Evaluate ``term`` (``"C"``, ``"D"``, ``"g"``) on NumPy input.

        Returns
        -------
        numpy.ndarray
        """
        out = self.functions[term](*[np.asarray(a, dtype=float) for a in args])
        return np.asarray(out, dtype=float).squeeze() if term == "g" else np.asarray(out)


def coriolis_from_mass(Mx, nu):
    """Coriolis matrix of a 6x6 mass matrix by the momentum formula (SPEC section 2).

    ``p1 = Mx11 nu1 + Mx12 nu2``, ``p2 = Mx21 nu1 + Mx22 nu2``,
    ``C = [[0, -S(p1)], [-S(p1), -S(p2)]]``: skew-symmetric for every ``nu``
    whatever ``Mx`` is, and linear in ``Mx``.
    """
    Mx = ca.DM(Mx) if isinstance(Mx, np.ndarray) else Mx
    nu1, nu2 = nu[0:3], nu[3:6]
    p1 = ca.mtimes(Mx[0:3, 0:3], nu1) + ca.mtimes(Mx[0:3, 3:6], nu2)
    p2 = ca.mtimes(Mx[3:6, 0:3], nu1) + ca.mtimes(Mx[3:6, 3:6], nu2)
    Z = ca.DM.zeros(3, 3)
    return ca.vertcat(ca.horzcat(Z, -skew(p1)), ca.horzcat(-skew(p1), -skew(p2)))


def _skew_np(a):
    a = np.asarray(a, dtype=float)
    return np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])


# ----- loading ------------------------------------------------------------

_VECTORS = {"inertia": 3, "r_g": 3, "r_b": 3, "added_mass": 6,
            "linear_damping": 6, "quadratic_damping": 6}
_SCALARS = ("mass", "weight", "buoyancy")


def builtin_vehicles():
    """Names of the built-in vehicles."""
    return sorted(p.stem for p in _DATA.glob("*.toml"))


def resolve_vehicle(name_or_path, base_dir=None):
    """The file a vehicle reference names: ``(path, src)``, where `src` is
    how messages name it. A built-in name wins over a file of that name."""
    text = str(name_or_path)
    if check_name(text) is None and not text.endswith(".toml") and (_DATA / f"{text}.toml").is_file():
        return _DATA / f"{text}.toml", f"<built-in vehicle {text}>"
    path = Path(text)
    if base_dir is not None and not path.is_absolute():
        path = Path(base_dir) / path
    return path, str(path)


def load_vehicle(name_or_path, base_dir=None):
    """Load a vehicle from a built-in name or a TOML file (untrusted input).

    Parameters
    ----------
    name_or_path : str
        A built-in name (see `builtin_vehicles`) or a path to a TOML file.
    base_dir : str, optional
        Directory relative paths are resolved against (the scenario's).

    Raises
    ------
    VehicleError
        Unknown name, unreadable file, missing/unknown key, bad value, or an
        inertia matrix that is not symmetric positive definite.
    """
    path, src = resolve_vehicle(name_or_path, base_dir)
    if not os.path.lexists(path):
        raise VehicleError(src, "vehicle", str(name_or_path),
                           f"no such built-in vehicle or file (built-in: {', '.join(builtin_vehicles())})")
    r = TableReader(src, read_input(path, src, VehicleError), VehicleError)
    pos = dict(check=lambda x: x > 0, reason="must be positive")
    kw = {"name": r.name("name", path.stem), "description": r.string("description", "")}
    for key in _SCALARS:
        kw[key] = r.number(key, **pos)
    for key, n in _VECTORS.items():
        kw[key] = r.vector(key, n, nonneg=key not in ("r_g", "r_b"))
    if any(v <= 0 for v in kw["inertia"]):
        raise r.error("inertia", list(kw["inertia"]), "moments of inertia must be positive")
    if r.has("limits"):
        lt = r.table("limits")
        kw["limits"] = VehicleLimits(force=lt.vector("force", 3, nonneg=True),
                                     moment=lt.vector("moment", 3, nonneg=True),
                                     speed=lt.number("speed", **pos))
        lt.finish()
    kw["actuators"] = read_actuators(r)
    r.finish()
    vehicle = Vehicle(source=src, **kw)
    M = vehicle.M
    if not np.allclose(M, M.T) or np.linalg.eigvalsh(M).min() <= 0:
        raise VehicleError(src, "mass", kw["mass"], "M = M_RB + M_A is not symmetric positive definite")
    return vehicle
