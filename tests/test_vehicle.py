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
    assert np.linalg.eigvalsh(M).min() > 0.15  # smallest: roll, ~0.158 kg m^2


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
