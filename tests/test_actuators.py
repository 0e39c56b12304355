"""Actuators (SPEC section 13): the REMUS 100's propeller and fins against an
independent transcription of Fossen's formulas, ``B(nu)`` against finite
differences and a closed form, its rank, and the vehicle file's
``[[actuator]]`` validation."""

import dataclasses
import math

import numpy as np
import pytest

from auvsym.actuators import actuation_rank, effectiveness_function
from auvsym.errors import VehicleError
from auvsym.files import digest as content_digest
from auvsym.vehicle import load_vehicle

# ----- independent oracle: Fossen's remus100.py, written out in NumPy --------
# Python Vehicle Simulator (github.com/cybergalactic/PythonVehicleSimulator,
# commit c717e07), src/python_vehicle_simulator/vehicles/remus100.py,
# remus100.__init__ and remus100.dynamics, transcribed line by line.

RHO = 1026                               # line 83
L, A_HALF = 1.6, 0.8                     # lines 110, 139: a = L/2
N_MAX = 1525                             # line 127, rpm
DELTA_MAX = 15 * math.pi / 180           # lines 125-126
S_FIN = 0.00665                          # line 190
A_R, CL_R, X_R = 2 * S_FIN, 0.5, -A_HALF  # lines 193-195
A_S, CL_S, X_S = 2 * S_FIN, 0.7, -A_HALF  # lines 198-200


def fossen_X_prop(nu, n):
    """Lines 285-319: propeller thrust X_prop (N) at n rpm."""
    D_prop, n_rps = 0.14, n / 60
    U = math.sqrt(nu[0] ** 2 + nu[1] ** 2 + nu[2] ** 2)
    Va = 0.944 * U
    Ja_max, KT_0, KT_max = 0.6632, 0.4566, 0.1798
    if n_rps > 0:
        return RHO * D_prop ** 4 * (KT_0 * abs(n_rps) * n_rps + (KT_max - KT_0) / Ja_max * (Va / D_prop) * abs(n_rps))
    return RHO * D_prop ** 4 * KT_0 * abs(n_rps) * n_rps


def fossen_tau(nu, delta_r, delta_s, n):
    """Lines 359-380: the generalized force of the three actuators, without
    the propeller's roll moment (K_prop / 10, not modelled) and split into the
    part linear in the commands and the fins' drag (X_r + X_s)."""
    t_prop = 0.1
    U_rh = math.sqrt(nu[0] ** 2 + nu[1] ** 2)
    U_rv = math.sqrt(nu[0] ** 2 + nu[2] ** 2)
    X_r = -0.5 * RHO * U_rh ** 2 * A_R * CL_R * delta_r ** 2
    X_s = -0.5 * RHO * U_rv ** 2 * A_S * CL_S * delta_s ** 2
    Y_r = -0.5 * RHO * U_rh ** 2 * A_R * CL_R * delta_r
    Z_s = -0.5 * RHO * U_rv ** 2 * A_S * CL_S * delta_s
    linear = np.array([(1 - t_prop) * fossen_X_prop(nu, n), Y_r, Z_s, 0, -1 * X_S * Z_s, X_R * Y_r])
    return linear, X_r + X_s


REST = np.zeros(6)
CRUISE = np.array([2.5, 0, 0, 0, 0, 0.0])


@pytest.fixture(scope="module")
def actuators():
    return load_vehicle("remus100").actuators


def _vec(x):
    return np.asarray(x, dtype=float).reshape(-1)


# ----- the REMUS 100 against Fossen --------------------------------------------

def test_remus_has_fossens_three_actuators(actuators):
    assert [(a.kind, a.name) for a in actuators] == [("propeller", "propeller"), ("fin", "rudder"),
                                                      ("fin", "stern_plane")]
    prop, rudder, stern = actuators
    assert prop.rpm_max == N_MAX and prop.time_constant == 1.0          # lines 127, 129
    assert rudder.angle_max == stern.angle_max == DELTA_MAX            # lines 125-126
    assert rudder.time_constant == stern.time_constant == 0.1          # line 128


@pytest.mark.parametrize("nu", [REST, CRUISE, np.array([1.2, 0.3, -0.2, 0.1, 0, 0.05])], ids=["rest", "2.5", "oblique"])
@pytest.mark.parametrize("n", [N_MAX, 700.0, 100.0, 0.0, -800.0, -N_MAX])
def test_propeller_thrust_is_fossens(actuators, nu, n):
    assert float(actuators[0].thrust(nu, n)) == pytest.approx(fossen_X_prop(nu, n), rel=1e-13, abs=1e-12)


def test_surge_force_at_max_rpm_at_rest_is_about_105_N(actuators):
    thrust = float(actuators[0].thrust(REST, N_MAX))
    surge = _vec(actuators[0].force(REST, thrust))[0]
    assert surge == pytest.approx(fossen_tau(REST, 0, 0, N_MAX)[0][0], rel=1e-13)
    assert 104 < surge < 105  # the "about 105 N": 0.9 x 116.26 N


def test_surge_force_at_max_rpm_at_2_5_m_s(actuators):
    thrust = float(actuators[0].thrust(CRUISE, N_MAX))
    assert _vec(actuators[0].force(CRUISE, thrust))[0] == pytest.approx(fossen_tau(CRUISE, 0, 0, N_MAX)[0][0],
                                                                         rel=1e-13)
    assert 41 < _vec(actuators[0].force(CRUISE, thrust))[0] < 42


@pytest.mark.parametrize("nu", [REST, CRUISE], ids=["rest", "2.5"])
def test_propeller_range_is_thrust_at_full_reverse_and_forward_rpm(actuators, nu):
    lo, hi = (float(x) for x in actuators[0].command_range(nu))
    assert (lo, hi) == pytest.approx((fossen_X_prop(nu, -N_MAX), fossen_X_prop(nu, N_MAX)), rel=1e-13)


@pytest.mark.parametrize("nu", [REST, CRUISE, np.array([1.5, 0.4, -0.3, 0, 0, 0])], ids=["rest", "2.5", "oblique"])
@pytest.mark.parametrize("fin, delta", [(1, DELTA_MAX), (1, -0.1), (2, DELTA_MAX), (2, 0.05)])
def test_fin_force_and_drag_are_fossens(actuators, nu, fin, delta):
    cmd = [0.0, 0.0]
    cmd[fin - 1] = delta
    linear, drag = fossen_tau(nu, cmd[0], cmd[1], 0.0)
    scale = max(1.0, np.abs(linear).max())
    np.testing.assert_allclose(_vec(actuators[fin].force(nu, delta)), linear, rtol=0, atol=1e-13 * scale)
    np.testing.assert_allclose(_vec(actuators[fin].drag(nu, delta)), [drag, 0, 0, 0, 0, 0], rtol=0, atol=1e-13)


def test_rudder_and_stern_plane_at_2_5_m_s_and_15_degrees(actuators):
    rudder = _vec(actuators[1].force(CRUISE, DELTA_MAX))
    stern = _vec(actuators[2].force(CRUISE, DELTA_MAX))
    assert rudder[1] == pytest.approx(-5.582, abs=1e-3) and rudder[5] == pytest.approx(4.466, abs=1e-3)
    assert stern[2] == pytest.approx(-7.815, abs=1e-3) and stern[4] == pytest.approx(-6.252, abs=1e-3)


@pytest.mark.parametrize("fin", [1, 2])
def test_fins_give_no_force_at_rest(actuators, fin):
    assert np.abs(_vec(actuators[fin].force(REST, DELTA_MAX))).max() == 0


# ----- B(nu) ---------------------------------------------------------------------

def _total_force(actuators, nu, u):
    return sum(_vec(a.force(nu, u[k])) for k, a in enumerate(actuators))


@pytest.mark.parametrize("seed", range(4))
def test_B_is_the_finite_difference_of_the_force(actuators, seed):
    rng = np.random.default_rng(seed)
    nu = rng.normal(scale=[1.5, 0.5, 0.5, 0.2, 0.2, 0.2])
    u0 = rng.normal(scale=[50, 0.2, 0.2])
    B = np.asarray(effectiveness_function(actuators)(nu))
    h = np.array([1e-3, 1e-6, 1e-6])
    fd = np.column_stack([(_total_force(actuators, nu, u0 + h[k] * np.eye(3)[k])
                           - _total_force(actuators, nu, u0 - h[k] * np.eye(3)[k])) / (2 * h[k]) for k in range(3)])
    np.testing.assert_allclose(B, fd, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(B @ u0, _total_force(actuators, nu, u0), rtol=1e-12, atol=1e-12)


def test_B_is_the_vehicles_B(actuators):
    v = load_vehicle("remus100")
    np.testing.assert_array_equal(np.asarray(v.B(CRUISE)), np.asarray(effectiveness_function(actuators)(CRUISE)))


@pytest.mark.parametrize("nu, rank", [(CRUISE, 3), (REST, 1)], ids=["2.5", "rest"])
def test_remus_rank(actuators, nu, rank):
    result = actuation_rank(actuators, nu)
    assert result.rank == rank and len(result.singular_values) == 3
    assert result.singular_values[0] >= result.singular_values[1] >= result.singular_values[2] >= 0


def test_remus_is_not_fully_actuated_anywhere(actuators):
    rng = np.random.default_rng(1)
    assert max(actuation_rank(actuators, rng.normal(size=6)).rank for _ in range(20)) <= 3


# ----- a thruster vehicle with B in closed form ----------------------------------

HULL = """
mass = 10.0
inertia = [1.0, 1.0, 1.0]
r_g = [0.0, 0.0, 0.0]
r_b = [0.0, 0.0, 0.0]
weight = 98.1
buoyancy = 98.1
added_mass = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
linear_damping = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
quadratic_damping = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
"""

# four horizontal thrusters at (+-a, +-b, 0), at +-45 degrees, and four
# vertical ones at (+-a, +-b, 0) (the BlueROV2 Heavy's vectored layout)
A, B_ARM, S2 = 0.3, 0.2, math.sqrt(0.5)
THRUSTERS = [((A, B_ARM, 0), (S2, -S2, 0)), ((A, -B_ARM, 0), (S2, S2, 0)),
             ((-A, B_ARM, 0), (S2, S2, 0)), ((-A, -B_ARM, 0), (S2, -S2, 0)),
             ((A, B_ARM, 0), (0, 0, 1)), ((A, -B_ARM, 0), (0, 0, 1)),
             ((-A, B_ARM, 0), (0, 0, 1)), ((-A, -B_ARM, 0), (0, 0, -1))]


def _thruster_table(position, direction, thrust=(-40.0, 50.0), extra=""):
    return (f'\n[[actuator]]\ntype = "thruster"\nposition = {list(position)}\ndirection = {list(direction)}\n'
            f"thrust = {list(thrust)}\ntime_constant = 0.05\n{extra}")


def closed_form_B():
    """Column k = [d_k; r_k x d_k], written out component by component."""
    cols = []
    for (x, y, z), (dx, dy, dz) in THRUSTERS:
        cols.append([dx, dy, dz, y * dz - z * dy, z * dx - x * dz, x * dy - y * dx])
    return np.array(cols, dtype=float).T


@pytest.fixture(scope="module")
def eight_thrusters(tmp_path_factory):
    path = tmp_path_factory.mktemp("thr") / "eight.toml"
    path.write_text(HULL + "".join(_thruster_table(p, d) for p, d in THRUSTERS))
    return load_vehicle(str(path))


@pytest.mark.parametrize("nu", [REST, CRUISE, np.array([0.3, -1, 2, 0.5, -0.5, 1])], ids=["rest", "2.5", "any"])
def test_thruster_B_is_the_closed_form(eight_thrusters, nu):
    np.testing.assert_allclose(np.asarray(eight_thrusters.B(nu)), closed_form_B(), rtol=0, atol=1e-15)


def test_thruster_vehicle_rank(eight_thrusters):
    result = actuation_rank(eight_thrusters.actuators, REST)
    np.testing.assert_allclose(result.singular_values, np.linalg.svd(closed_form_B(), compute_uv=False), rtol=1e-12)
    assert result.rank == np.linalg.matrix_rank(closed_form_B()) == 6


def test_dropping_the_vertical_thrusters_loses_roll_pitch_and_heave(eight_thrusters):
    assert actuation_rank(eight_thrusters.actuators[:4], REST).rank == 3


def test_thruster_keys_are_read(eight_thrusters):
    t = eight_thrusters.actuators[0]
    assert (t.kind, t.name, t.thrust, t.time_constant, t.rate_limit) == ("thruster", "thruster1", (-40.0, 50.0),
                                                                          0.05, None)
    assert t.command_range(REST) == (-40.0, 50.0)


def test_a_nearly_unit_direction_is_normalized(tmp_path):
    path = tmp_path / "v.toml"
    path.write_text(HULL + _thruster_table((0, 0, 0), (1.0005, 0, 0), extra="rate_limit = 200.0\n"))
    t = load_vehicle(str(path)).actuators[0]
    assert t.direction == (1.0, 0.0, 0.0) and t.rate_limit == 200.0


def test_actuators_are_part_of_the_vehicles_identity(tmp_path, eight_thrusters):
    """The vehicle model flies them: another thruster limit is another vehicle,
    and a hull without actuators keeps the digest it had before actuators existed."""
    path = tmp_path / "bare.toml"
    path.write_text(HULL)
    bare = load_vehicle(str(path))
    assert bare.digest != eight_thrusters.digest and bare != eight_thrusters
    other = dataclasses.replace(eight_thrusters, actuators=(
        dataclasses.replace(eight_thrusters.actuators[0], thrust=(-40.0, 51.0)),) + eight_thrusters.actuators[1:])
    assert other.digest != eight_thrusters.digest and other != eight_thrusters
    numbers = {f.name: getattr(bare, f.name) for f in dataclasses.fields(bare) if f.compare and f.name != "actuators"}
    numbers["limits"] = None
    assert bare.digest == content_digest(numbers)


# ----- validation: each bad value names the file, the key and the value ----------

FIN = ('\n[[actuator]]\ntype = "fin"\nposition = [-0.8, 0.0, 0.0]\ndirection = [0.0, 1.0, 0.0]\narea = 0.0133\n'
       'lift_coefficient = 0.5\nangle_max = 0.26\ntime_constant = 0.1\n')
PROPELLER = ('\n[[actuator]]\ntype = "propeller"\nrpm_max = 1525.0\ntime_constant = 1.0\ndiameter = 0.14\n'
             'thrust_deduction = 0.1\nwake_fraction = 0.056\nja_max = 0.6632\nkt0 = 0.4566\nkt_max = 0.1798\n')
BAD = {
    "bad-type": (FIN.replace('"fin"', '"jet"'), r"actuator\[1\]\.type = 'jet': must be one of"),
    "type-not-string": (FIN.replace('"fin"', "3"), r"actuator\[1\]\.type = 3: must be a string"),
    "direction-length-2": (_thruster_table((0, 0, 0), (2.0, 0, 0)),
                           r"actuator\[1\]\.direction = \[2\.0, 0\.0, 0\.0\]: must be a unit vector \(length 2"),
    "direction-zero": (_thruster_table((0, 0, 0), (0, 0, 0)), r"actuator\[1\]\.direction = .*must be a unit vector"),
    "direction-2-components": (_thruster_table((0, 0, 0), (1, 0)), r"actuator\[1\]\.direction = \[1, 0\]: must be a list of 3"),
    "min-equals-max": (_thruster_table((0, 0, 0), (1, 0, 0), thrust=(5.0, 5.0)),
                       r"actuator\[1\]\.thrust = \[5\.0, 5\.0\]: must be \[min, max\] with min < max"),
    "min-above-max": (_thruster_table((0, 0, 0), (1, 0, 0), thrust=(6.0, -5.0)),
                      r"actuator\[1\]\.thrust = \[6\.0, -5\.0\]: must be \[min, max\]"),
    "negative-time-constant": (FIN.replace("time_constant = 0.1", "time_constant = -0.1"),
                               r"actuator\[1\]\.time_constant = -0\.1: must be positive"),
    "zero-time-constant": (PROPELLER.replace("time_constant = 1.0", "time_constant = 0.0"),
                           r"actuator\[1\]\.time_constant = 0\.0: must be positive"),
    "negative-rate-limit": (_thruster_table((0, 0, 0), (1, 0, 0), extra="rate_limit = -3.0\n"),
                            r"actuator\[1\]\.rate_limit = -3\.0: must be positive"),
    "unknown-key": (PROPELLER + "pitch = 0.3\n", r"actuator\[1\]\.pitch = 0\.3: unknown key"),
    "fin-angle-above-pi-2": (FIN.replace("angle_max = 0.26", "angle_max = 1.6"),
                             r"actuator\[1\]\.angle_max = 1\.6: must be in \(0, pi/2\)"),
    "fin-angle-zero": (FIN.replace("angle_max = 0.26", "angle_max = 0.0"), r"actuator\[1\]\.angle_max = 0\.0: must be in"),
    "fin-lift-along-x": (FIN.replace("[0.0, 1.0, 0.0]", "[1.0, 0.0, 0.0]"),
                         r"actuator\[1\]\.direction = .*normal to the body x axis"),
    "missing-key": (FIN.replace("area = 0.0133\n", ""), r"actuator\[1\]\.area = None: missing required key"),
    "wake-fraction-1": (PROPELLER.replace("wake_fraction = 0.056", "wake_fraction = 1.0"),
                        r"actuator\[1\]\.wake_fraction = 1\.0: must be in \[0, 1\)"),
    "second-table-named": (FIN + FIN.replace("area = 0.0133", 'area = "big"'),
                           r"actuator\[2\]\.area = 'big': must be a finite number"),
    "same-name-twice": (FIN + 'name = "a"\n' + FIN + 'name = "a"\n', r"actuator\[2\]\.name = 'a': another actuator"),
    "bad-name": (FIN + 'name = "../x"\n', r"actuator\[1\]\.name = '\.\./x': has a character outside"),
    "not-a-table-array": ("\nactuator = 3\n", r"actuator = 3: must be one or more \[\[actuator\]\] tables"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_actuator_errors_name_file_key_and_value(tmp_path, case):
    text, message = BAD[case]
    path = tmp_path / "bad.toml"
    path.write_text(HULL + text)
    with pytest.raises(VehicleError, match=message) as err:
        load_vehicle(str(path))
    assert str(err.value).startswith(str(path) + ": ")


def test_default_names_are_type_and_position(tmp_path):
    path = tmp_path / "v.toml"
    path.write_text(HULL + FIN + PROPELLER + FIN)
    assert [a.name for a in load_vehicle(str(path)).actuators] == ["fin1", "propeller2", "fin3"]


def test_a_terminal_escape_in_a_key_is_escaped(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(HULL + FIN + '"\\u001b[31m" = 1\n')
    with pytest.raises(VehicleError) as err:
        load_vehicle(str(path))
    assert "\x1b" not in str(err.value) and "\\x1b" in str(err.value)
