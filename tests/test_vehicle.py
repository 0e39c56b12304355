"""Eq. (3) and SPEC section 2: the REMUS 100 numbers, P1-P3, C skew, g."""

import numpy as np
import pytest

from auvsym.errors import VehicleError
from auvsym.vehicle import coriolis_from_mass, load_vehicle

SPEC = {  # SPEC section 2, table
    "mass": 31.029385, "inertia": [0.112016, 4.027769, 4.027769], "weight": 304.398267,
    "buoyancy": 304.398267, "r_g": [0, 0, 0.02], "r_b": [0, 0, 0],
    "added_mass": [0.838909, 29.437637, 29.437637, 0.033605, 3.426210, 3.426210],
    "linear_damping": [1.593415, 3.023351, 3.023351, 0.588519, 10.787267, 7.453979],
    "quadratic_damping": [6.108910, 186.783710, 186.783710, 0, 23.908315, 23.908315],
}
rng = np.random.default_rng(5)
NUS = [rng.normal(scale=s, size=6) for s in (1e-3, 0.1, 1, 10, 100) for _ in range(4)]


@pytest.mark.parametrize("key", sorted(SPEC))
def test_remus_matches_spec_table(remus, key):
    np.testing.assert_allclose(getattr(remus, key), SPEC[key], rtol=0, atol=1e-6)


def fossen_remus100():
    """The SPEC's derivation of the table (Fossen's remus100.py), independently."""
    rho, g, L, D, a, b = 1026, 9.81, 1.6, 0.19, 0.8, 0.095
    m = 4 / 3 * np.pi * rho * a * b ** 2
    Ix, Iy = 2 / 5 * m * b ** 2, m / 5 * (a ** 2 + b ** 2)
    e = np.sqrt(1 - (b / a) ** 2)
    alpha0 = 2 * (1 - e ** 2) / e ** 3 * (0.5 * np.log((1 + e) / (1 - e)) - e)
    beta0 = 1 / e ** 2 - (1 - e ** 2) / (2 * e ** 3) * np.log((1 + e) / (1 - e))
    k1, k2 = alpha0 / (2 - alpha0), beta0 / (2 - beta0)
    kp = e ** 4 * (beta0 - alpha0) / ((2 - e ** 2) * (2 * e ** 2 - (2 - e ** 2) * (beta0 - alpha0)))
    MA = np.array([m * k1, m * k2, m * k2, 0.3 * Ix, kp * Iy, kp * Iy])
    zg = 0.02
    Mdiag = np.array([m, m, m, Ix + m * zg ** 2, Iy + m * zg ** 2, Iy]) + MA
    W = m * g
    w4, w5 = np.sqrt(W * zg / Mdiag[3]), np.sqrt(W * zg / Mdiag[4])
    DL = np.array([Mdiag[0] / 20, Mdiag[1] / 20, Mdiag[2] / 20, 2 * 0.3 * w4 * Mdiag[3],
                   2 * 0.8 * w5 * Mdiag[4], Mdiag[5]])
    S = 0.7 * L * D
    CD0, Cd = 0.42 * np.pi * b ** 2 / S, 1.1977
    dQ = np.array([0.5 * rho * S * CD0, 0.5 * rho * D * Cd * L, 0.5 * rho * D * Cd * L,
                   0, 0.5 * rho * D * Cd * L ** 4 / 32, 0.5 * rho * D * Cd * L ** 4 / 32])
    return dict(mass=m, inertia=[Ix, Iy, Iy], weight=W, added_mass=MA,
                linear_damping=DL, quadratic_damping=dQ)


@pytest.mark.parametrize("key", ["mass", "inertia", "weight", "added_mass",
                                 "linear_damping", "quadratic_damping"])
def test_remus_table_follows_from_fossen_formulas(remus, key):
    # the table is rounded to 6 decimals: 1e-6 absolute is its resolution
    np.testing.assert_allclose(getattr(remus, key), fossen_remus100()[key], rtol=0, atol=1e-6)


def test_M_is_symmetric_positive_definite(remus):  # P1
    M = remus.M
    np.testing.assert_array_equal(M, M.T)
    assert np.linalg.eigvalsh(M).min() > 0.15  # smallest: roll, ~0.158 kg m^2 (regression pin of the data)


def test_M_RB_coupling_structure(remus):
    # r_g = [0, 0, zg]: M_RB[0, 4] = m zg, M_RB[1, 3] = -m zg (Fossen eq. 3.44)
    m, zg = remus.mass, 0.02
    assert remus.M_RB[0, 4] == pytest.approx(m * zg)
    assert remus.M_RB[1, 3] == pytest.approx(-m * zg)


@pytest.mark.parametrize("nu", NUS)
def test_C_is_skew_symmetric(remus, nu):  # P2, corrected reading
    C = remus.evaluate("C", nu)
    scale = np.abs(C).max() + 1e-300
    assert np.abs(C + C.T).max() <= 1e-15 * scale


@pytest.mark.parametrize("nu", NUS)
def test_C_of_RB_plus_A_equals_C_of_M(remus, nu):
    C_sum = np.array(coriolis_from_mass(remus.M_RB, nu)) + np.array(coriolis_from_mass(remus.M_A, nu))
    np.testing.assert_allclose(remus.evaluate("C", nu), C_sum, rtol=1e-13, atol=1e-13 * np.abs(C_sum).max())


@pytest.mark.parametrize("nu", NUS)
def test_D_plus_DT_positive_definite(remus, nu):  # P3
    D = remus.evaluate("D", nu)
    assert np.linalg.eigvalsh(D + D.T).min() > 0


@pytest.mark.parametrize("nu", NUS[:5])
def test_C_does_no_work(remus, nu):
    # nu^T C(nu) nu = 0: the Coriolis force is workless
    C = remus.evaluate("C", nu)
    assert abs(nu @ C @ nu) <= 1e-13 * np.abs(C).max() * nu @ nu


def test_g_level_and_tilted(remus):
    np.testing.assert_allclose(remus.evaluate("g", np.zeros(6)), 0, atol=1e-12)
    # roll phi: restoring moment K = zg W sin(phi) (W = B, r_b = 0)
    phi = 0.3
    g = remus.evaluate("g", [0, 0, 0, phi, 0, 0])
    np.testing.assert_allclose(g, [0, 0, 0, 0.02 * remus.weight * np.sin(phi), 0, 0], atol=1e-12)


def test_dynamics_function_named(remus):
    f = remus.functions["dynamics"]
    assert f.name_in() == ["eta", "nu", "force"] and f.name_out() == ["eta_dot", "nu_dot"]
    # at rest, level, no force: no motion
    ed, nd = f(np.zeros(6), np.zeros(6), np.zeros(6))
    assert np.abs(np.array(ed)).max() == 0 and np.abs(np.array(nd)).max() < 1e-12


def test_vehicle_file_errors(tmp_path):
    good = (tmp_path / "v.toml")
    base = "\n".join(f"{k} = {v!r}" for k, v in SPEC.items())
    good.write_text(base)
    assert load_vehicle(str(good)).mass == SPEC["mass"]
    bad = tmp_path / "bad.toml"
    bad.write_text(base.replace("mass = 31.029385", "mass = -1"))
    with pytest.raises(VehicleError, match=r"mass = -1.*positive"):
        load_vehicle(str(bad))
    bad.write_text(base + "\nwings = 2")
    with pytest.raises(VehicleError, match="wings.*unknown key"):
        load_vehicle(str(bad))


# ----- independent oracles: Fossen (2011), written out in NumPy --------------

def S(a):
    """Fossen's cross-product operator, S(a) b = a x b."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def fossen_M_RB(m, r_g, I_g):
    """Fossen eq. (3.44): M_RB = [[m I, -m S(r_g)], [m S(r_g), I_o]], with the
    parallel-axis inertia about the body origin I_o = I_g - m S(r_g)^2 (3.37)."""
    I_o = I_g - m * S(r_g) @ S(r_g)
    return np.block([[m * np.eye(3), -m * S(r_g)], [m * S(r_g), I_o]])


def fossen_C_RB(m, r_g, I_g, nu):
    """Fossen eq. (3.56): C_RB from m, r_g and I_o alone (no mass matrix)."""
    I_o = I_g - m * S(r_g) @ S(r_g)
    nu1, nu2 = nu[:3], nu[3:]
    top = -m * S(nu1) - m * S(S(nu2) @ r_g)
    return np.block([[np.zeros((3, 3)), top],
                     [top, m * S(S(nu1) @ r_g) - S(I_o @ nu2)]])


def fossen_C_RB_velocity_form(m, r_g, I_g, nu):
    """Fossen eq. (3.57), the linear-velocity-independent parametrisation: a
    different matrix from (3.56), the same force C_RB(nu) nu."""
    I_o = I_g - m * S(r_g) @ S(r_g)
    nu2 = nu[3:]
    return np.block([[m * S(nu2), -m * S(nu2) @ S(r_g)],
                     [m * S(r_g) @ S(nu2), -S(I_o @ nu2)]])


def fossen_C_A(M_A, nu):
    """Fossen eq. (6.43): C_A = [[0, -S(A11 nu1 + A12 nu2)],
    [-S(A11 nu1 + A12 nu2), -S(A21 nu1 + A22 nu2)]] from the blocks of M_A."""
    A11, A12, A21, A22 = M_A[:3, :3], M_A[:3, 3:], M_A[3:, :3], M_A[3:, 3:]
    nu1, nu2 = nu[:3], nu[3:]
    a1, a2 = A11 @ nu1 + A12 @ nu2, A21 @ nu1 + A22 @ nu2
    return np.block([[np.zeros((3, 3)), -S(a1)], [-S(a1), -S(a2)]])


def fossen_g(W, B, r_g, r_b, eta):
    """Fossen eq. (4.6): restoring forces of a submerged body, by components."""
    phi, theta = eta[3], eta[4]
    (xg, yg, zg), (xb, yb, zb) = r_g, r_b
    sth, cth, sph, cph = np.sin(theta), np.cos(theta), np.sin(phi), np.cos(phi)
    return np.array([
        (W - B) * sth,
        -(W - B) * cth * sph,
        -(W - B) * cth * cph,
        -(yg * W - yb * B) * cth * cph + (zg * W - zb * B) * cth * sph,
        (zg * W - zb * B) * sth + (xg * W - xb * B) * cth * cph,
        -(xg * W - xb * B) * cth * sph - (yg * W - yb * B) * sth,
    ])


def _random_vehicle(seed):
    """A vehicle with every coupling on: r_g, r_b off all axes, W != B."""
    from auvsym.vehicle import Vehicle
    rng = np.random.default_rng(seed)
    return Vehicle(name=f"random{seed}", description="", mass=float(rng.uniform(10, 100)),
                   inertia=tuple(rng.uniform(0.5, 10, 3)), r_g=tuple(rng.uniform(-0.2, 0.2, 3)),
                   r_b=tuple(rng.uniform(-0.2, 0.2, 3)), weight=float(rng.uniform(100, 500)),
                   buoyancy=float(rng.uniform(100, 500)), added_mass=tuple(rng.uniform(0.1, 30, 6)),
                   linear_damping=tuple(rng.uniform(0.1, 10, 6)), quadratic_damping=tuple(rng.uniform(0, 50, 6)))


VEHICLES = ["remus100", 0, 1, 2]


@pytest.fixture(params=VEHICLES, ids=lambda v: f"vehicle-{v}")
def vehicle(request, remus):
    return remus if request.param == "remus100" else _random_vehicle(request.param)


ORACLE_NUS = [np.random.default_rng(40 + k).normal(scale=s, size=6) for k, s in enumerate((0.01, 1, 3, 50))]


def _close(actual, expected):
    np.testing.assert_allclose(actual, expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())


def test_M_RB_is_fossen_344(vehicle):
    _close(vehicle.M_RB, fossen_M_RB(vehicle.mass, np.array(vehicle.r_g), np.diag(vehicle.inertia)))


@pytest.mark.parametrize("nu", ORACLE_NUS)
def test_rigid_body_coriolis_is_fossen_356(vehicle, nu):
    expected = fossen_C_RB(vehicle.mass, np.array(vehicle.r_g), np.diag(vehicle.inertia), nu)
    _close(np.array(coriolis_from_mass(vehicle.M_RB, nu)), expected)


@pytest.mark.parametrize("nu", ORACLE_NUS)
def test_added_mass_coriolis_is_fossen_643(vehicle, nu):
    _close(np.array(coriolis_from_mass(vehicle.M_A, nu)), fossen_C_A(np.diag(vehicle.added_mass), nu))


@pytest.mark.parametrize("seed", range(3))
def test_added_mass_coriolis_is_fossen_643_for_a_full_M_A(seed):
    # a symmetric M_A with off-diagonal blocks (A12 = A21^T != 0), which the
    # diagonal vehicles above do not exercise
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(6, 6))
    M_A, nu = X @ X.T + 6 * np.eye(6), rng.normal(size=6)
    _close(np.array(coriolis_from_mass(M_A, nu)), fossen_C_A(M_A, nu))


@pytest.mark.parametrize("nu", ORACLE_NUS)
def test_vehicle_C_is_fossen_C_RB_plus_C_A(vehicle, nu):
    # catches a slip in Vehicle.C itself (a sign, the wrong mass matrix)
    m, r_g, I_g = vehicle.mass, np.array(vehicle.r_g), np.diag(vehicle.inertia)
    expected = fossen_C_RB(m, r_g, I_g, nu) + fossen_C_A(np.diag(vehicle.added_mass), nu)
    _close(vehicle.evaluate("C", nu), expected)


@pytest.mark.parametrize("nu", ORACLE_NUS)
def test_coriolis_force_agrees_with_fossen_357(vehicle, nu):
    # (3.56) and (3.57) are different matrices with the same C_RB(nu) nu
    m, r_g, I_g = vehicle.mass, np.array(vehicle.r_g), np.diag(vehicle.inertia)
    expected = (fossen_C_RB_velocity_form(m, r_g, I_g, nu) + fossen_C_A(np.diag(vehicle.added_mass), nu)) @ nu
    np.testing.assert_allclose(vehicle.evaluate("C", nu) @ nu, expected, rtol=1e-11,
                               atol=1e-12 * np.abs(expected).max())


ORACLE_ETAS = [np.r_[np.random.default_rng(60 + k).normal(size=3), phi, theta, psi]
               for k, (phi, theta, psi) in enumerate([(0, 0, 0), (0.3, -0.2, 1.0), (-2.5, 1.2, -3.0),
                                                       (3.0, -1.4, 0.4), (1.1, 0.7, 2.2)])]


@pytest.mark.parametrize("eta", ORACLE_ETAS)
def test_g_is_fossen_46(vehicle, eta):
    expected = fossen_g(vehicle.weight, vehicle.buoyancy, vehicle.r_g, vehicle.r_b, eta)
    np.testing.assert_allclose(vehicle.evaluate("g", eta), expected, rtol=1e-12,
                               atol=1e-12 * max(vehicle.weight, vehicle.buoyancy))


@pytest.mark.parametrize("nu", ORACLE_NUS + [-ORACLE_NUS[2]])
def test_D_is_spec_section_2(vehicle, nu):
    expected = np.diag(vehicle.linear_damping) + np.diag(np.array(vehicle.quadratic_damping) * np.abs(nu))
    _close(vehicle.evaluate("D", nu), expected)


@pytest.mark.parametrize("seed", range(2))
def test_dynamics_is_eq3_with_the_fossen_terms(vehicle, seed):
    """nu_dot = M^-1 (force - C nu - D nu - g) and eta_dot = J nu, every term
    from the oracles above."""
    rng = np.random.default_rng(seed)
    eta, nu, force = ORACLE_ETAS[2 + seed], rng.normal(size=6), rng.normal(scale=50, size=6)
    m, r_g, I_g = vehicle.mass, np.array(vehicle.r_g), np.diag(vehicle.inertia)
    M = fossen_M_RB(m, r_g, I_g) + np.diag(vehicle.added_mass)
    C = fossen_C_RB(m, r_g, I_g, nu) + fossen_C_A(np.diag(vehicle.added_mass), nu)
    D = np.diag(vehicle.linear_damping) + np.diag(np.array(vehicle.quadratic_damping) * np.abs(nu))
    g = fossen_g(vehicle.weight, vehicle.buoyancy, vehicle.r_g, vehicle.r_b, eta)
    expected = np.linalg.solve(M, force - C @ nu - D @ nu - g)
    _, nd = vehicle.functions["dynamics"](eta, nu, force)
    np.testing.assert_allclose(np.array(nd).ravel(), expected, rtol=1e-10, atol=1e-10 * np.abs(expected).max())
