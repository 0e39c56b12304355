"""SPEC section 6: the controller Function, eq. (49) solved exactly, alpha_dot."""

import casadi as ca
import numpy as np
import pytest

from auvsym.control_law import (DELTA_MAX, INPUTS, OUTPUTS, X_STAR, check_delta,
                                controller_function)
from auvsym.errors import InadmissibleError
from auvsym.graph import Graph
from auvsym.kinematics import euler_T, rotation

from conftest import random_controller_inputs


def test_interface_is_exactly_spec(remus):
    f = controller_function(remus)
    assert f.name_in() == ["eta", "nu", "consensus", "consensus_rate", "ref", "att_ref", "offset", "gains"]
    assert [f.size1_in(k) for k in range(8)] == [6, 6, 3, 3, 9, 9, 3, 6]
    assert f.name_out() == ["tau", "e_v", "alpha"]
    assert [f.size1_out(k) for k in range(3)] == [6, 6, 6]
    assert [n for n, *_ in INPUTS] == f.name_in() and [n for n, *_ in OUTPUTS] == f.name_out()


def test_x_star_and_delta_max():
    assert X_STAR * np.tanh(X_STAR) == pytest.approx(1, abs=1e-15)
    assert DELTA_MAX == pytest.approx(0.833557, abs=1e-6)


@pytest.mark.parametrize("seed", range(5))
def test_tau_solves_eq49(law_extended, seed):
    rng = np.random.default_rng(seed)
    n = 2000
    args = random_controller_inputs(rng, n)
    tau, e_v, _, _, A, _, _ = (np.array(o) for o in law_extended.map(n)(*args))
    eps, delta = args[7][3], args[7][4]
    lhs = tau * (1 + delta * np.tanh(e_v * tau / eps))
    rel = np.abs(lhs - A) / np.abs(A)
    assert rel.max() <= 1e-12, rel.max()


def test_tau_extreme_dimensionless_inputs(remus):
    # the scalar equation over |b| from 1e-12 to 1e9, delta up to 0.8335
    from auvsym.control_law import solve_tau
    A, ev = ca.SX.sym("A"), ca.SX.sym("ev")
    d = ca.SX.sym("d")
    f = ca.Function("s", [A, ev, d], [solve_tau(A, ev, 1.0, d)])
    rng = np.random.default_rng(9)
    n = 50_000
    As = rng.choice([-1, 1], n) * 10 ** rng.uniform(-6, 5, n)
    evs = rng.choice([-1, 1], n) * 10 ** rng.uniform(-6, 4, n)
    ds = np.r_[rng.uniform(0, 0.8335, n - 100), np.full(100, 0.8335)]
    tau = np.array(f.map(n)(As, evs, ds)).ravel()
    rel = np.abs(tau * (1 + ds * np.tanh(evs * tau)) - As) / np.abs(As)
    assert rel.max() <= 1e-12, rel.max()


def _scalar_solver(iterations=None):
    from auvsym.control_law import solve_tau
    b, d = ca.SX.sym("b"), ca.SX.sym("d")
    kw = {} if iterations is None else {"iterations": iterations}
    # A = b, e_v = epsilon = 1: the dimensionless equation y (1 + s d tanh y) = |b|
    return ca.Function("s", [b, d], [solve_tau(b, ca.SX(1), 1.0, d, **kw)])


def _hard_grid():
    # s = -1 with delta up to the last double below 1/x*, |b| around psi(x*) =
    # x* - delta, where the root of y (1 - delta tanh y) = |b| is nearly triple
    # (psi'(x*) = 1 - delta x* -> 0) and Newton's method crawls
    ds = np.r_[np.linspace(0.4, DELTA_MAX, 40, endpoint=False),
               DELTA_MAX * (1 - np.logspace(-16, -2, 60)), np.nextafter(DELTA_MAX, 0)]
    bs = np.r_[np.linspace(0.0, 1.5, 3000), np.linspace(0.35, 0.38, 1000)]
    D, B = np.meshgrid(ds, bs)
    return -B.ravel(), D.ravel()


def _eq49_residual(y, b, d):
    return np.abs(y * (1 + d * np.tanh(y)) - b) / np.maximum(np.abs(b), 1e-300)


def _residual(f, b, d):
    return _eq49_residual(np.array(f.map(b.size)(b, d)).ravel(), b, d)


def test_tau_residual_where_the_root_is_nearly_triple():
    b, d = _hard_grid()
    rel = _residual(_scalar_solver(), b, d)
    assert rel.max() <= 1e-12, (rel.max(), b[rel.argmax()], d[rel.argmax()])


@pytest.mark.slow
def test_tau_residual_on_the_whole_range():
    # the figure quoted at SOLVE_ITERATIONS: 1.9e7 points, delta over [0, 1/x*)
    # (densest at 1/x*), |b| from 1e-300 to 1e300, both signs (about 35 s)
    f = _scalar_solver()
    ds = np.r_[np.linspace(0, DELTA_MAX, 1000, endpoint=False),
               np.minimum(DELTA_MAX * (1 - np.logspace(-16, -0.5, 1000)), np.nextafter(DELTA_MAX, 0))]
    bs = np.r_[np.linspace(0, 8, 2000), np.logspace(-300, 300, 666), np.logspace(-3, 3, 2000)]
    fm = f.map(bs.size)
    worst = 0.0
    for sign in (-1.0, 1.0):
        for d in ds:
            b = sign * bs
            rel = _eq49_residual(np.array(fm(b, d)).ravel(), b, d)
            assert np.all(np.isfinite(rel)), d
            worst = max(worst, rel.max())
    assert worst <= 1e-12, worst


@pytest.mark.slow
def test_tau_residual_survives_an_adversarial_search():
    # Nelder-Mead on -log10(residual) over (log10 |b|, -log10(1 - delta x*))
    # from the 20 worst of 6000 random starts per sign (a few seconds)
    from scipy.optimize import minimize
    f = _scalar_solver()
    rng = np.random.default_rng(11)

    def residual(x, sign):
        x = np.atleast_2d(x)
        b = sign * 10.0 ** x[:, 0]
        d = np.clip(DELTA_MAX * (1 - 10.0 ** -np.maximum(x[:, 1], 0)), 0, np.nextafter(DELTA_MAX, 0))
        return _residual(f, b, d)

    worst = 0.0
    for sign in (-1.0, 1.0):
        starts = np.c_[rng.uniform(-4, 4, 6000), rng.uniform(-0.5, 16, 6000)]
        for x0 in starts[np.argsort(-residual(starts, sign))[:20]]:
            m = minimize(lambda x: -np.log10(residual(x, sign)[0] + 1e-30), x0, method="Nelder-Mead",
                         options={"xatol": 1e-12, "fatol": 1e-8, "maxiter": 500})
            worst = max(worst, 10 ** -m.fun)
    assert worst <= 1e-12, worst


def test_hard_grid_defeats_a_weaker_solver():
    # the grid is hard enough to fail a solver one Halley step short (it leaves
    # 2.6e-5 at worst), so the test above can fail
    b, d = _hard_grid()
    assert _residual(_scalar_solver(iterations=2), b, d).max() > 1e-6


@pytest.mark.parametrize("seed", range(3))
def test_controller_function_is_control_law_bit_for_bit(remus, seed):
    # the MX controller (explicit part + solver stages, as generated to C) and
    # the inlined SX expression of control_law that the checks use
    from auvsym.control_law import control_law, controller_symbols
    syms = controller_symbols()
    out = control_law(remus, *syms)
    g = ca.Function("g", syms, [out["tau"], out["e_v"], out["alpha"]])
    f = controller_function(remus)
    rng = np.random.default_rng(seed)
    args = random_controller_inputs(rng, 500)
    args[7][4] = rng.uniform(0, DELTA_MAX, 500)
    for a, b in zip(f.map(500)(*args), g.map(500)(*args)):
        np.testing.assert_array_equal(np.array(a), np.array(b))


def test_no_input_quantizer_gives_tau_equal_A(law_extended):
    rng = np.random.default_rng(1)
    args = random_controller_inputs(rng, 200)
    args[7][4] = 0.0  # delta
    args[7][5] = 0.0  # tau_min
    tau, _, _, _, A, _, _ = (np.array(o) for o in law_extended.map(200)(*args))
    np.testing.assert_array_equal(tau, A)


@pytest.mark.parametrize("delta", [DELTA_MAX, 0.8336, 0.9, 1.0, -0.1])
def test_delta_beyond_uniqueness_rejected(delta):
    with pytest.raises(InadmissibleError, match="unique"):
        check_delta(delta)


def test_delta_beyond_uniqueness_really_has_several_roots():
    # for delta > 1/x*, y(1 - delta tanh y) decreases near y = x*: three roots
    # of eq. (49) for some A. Shown on a grid, so the limit is not arbitrary.
    y = np.linspace(0, 5, 100_001)
    assert np.all(np.diff(y * (1 - 0.8335 * np.tanh(y))) > 0)
    assert np.any(np.diff(y * (1 - 0.84 * np.tanh(y))) < 0)


def trajectory(t):
    """A smooth pose curve eta(t) and its exact derivative."""
    eta = np.array([3 * np.sin(0.7 * t), 2 * np.cos(0.4 * t), 0.5 * t, 0.4 * np.sin(1.1 * t),
                    0.6 * np.cos(0.9 * t), 0.3 * t + 0.2 * np.sin(2 * t)])
    eta_dot = np.array([2.1 * np.cos(0.7 * t), -0.8 * np.sin(0.4 * t), 0.5, 0.44 * np.cos(1.1 * t),
                        -0.54 * np.sin(0.9 * t), 0.3 + 0.4 * np.cos(2 * t)])
    return eta, eta_dot


def inputs_along(t, ref_fn):
    """Controller inputs at time t with nu on the kinematics: nu = J^{-1} eta_dot."""
    eta, eta_dot = trajectory(t)
    R, T = np.array(rotation(eta[3:])), np.array(euler_T(eta[3:]))
    nu = np.r_[R.T @ eta_dot[:3], T @ eta_dot[3:]]
    cons = np.array([np.sin(t), np.cos(1.3 * t), t ** 2 / 10])
    cons_rate = np.array([np.cos(t), -1.3 * np.sin(1.3 * t), t / 5])
    ref, att = (np.array(x).ravel() for x in ref_fn(t))
    return [eta, nu, cons, cons_rate, ref, att, np.array([1.0, -2.0, 0.5]),
            np.array([0.5, 1.0, 1000.0, 0.05, 0.2, 0.02])]


@pytest.mark.parametrize("t", [0.3, 1.7, 4.2, 9.9])
def test_alpha_dot_is_time_derivative_of_alpha(law_extended, t):
    from auvsym.reference import Reference
    ref_fn = Reference(("40*sin(0.025*t)", "3*cos(0.5*t)", "0.05*t**2"),
                       ("0.1*sin(t)", "0.2*cos(0.3*t)", "0.025*t")).function
    alpha = lambda s: np.array(law_extended(*inputs_along(s, ref_fn))[2]).ravel()
    h = 1e-3
    # 6th-order central difference: truncation ~ h^6 |alpha^(7)| ~ 1e-17, roundoff ~ 1e-16/h
    fd = (-alpha(t - 3 * h) + 9 * alpha(t - 2 * h) - 45 * alpha(t - h)
          + 45 * alpha(t + h) - 9 * alpha(t + 2 * h) + alpha(t + 3 * h)) / (60 * h)
    alpha_dot = np.array(law_extended(*inputs_along(t, ref_fn))[3]).ravel()
    np.testing.assert_allclose(alpha_dot, fd, rtol=1e-9, atol=1e-9)


def test_kinematic_closed_loop_is_exact_consensus(law_extended):
    # quantizers off, e_v = 0 (nu = alpha): e1_dot = -k_e1 e1 - sum_j a_ij (e1i - e1j)
    g = Graph.from_edges(4, [(0, 1), (1, 2), (2, 3), (0, 2)], [1.0, 2.0, 0.5, 1.5])
    rng = np.random.default_rng(4)
    k_e1 = 0.7
    gains = np.array([k_e1, 1.0, 1000.0, 0.05, 0.0, 0.0])
    ref = rng.normal(size=9)
    att = rng.normal(size=9)
    eta = [np.r_[rng.normal(scale=10, size=3), rng.uniform(-1, 1, 3)] for _ in range(4)]
    d = [rng.normal(size=3) for _ in range(4)]
    e1 = np.array([eta[i][:3] - ref[:3] - d[i] for i in range(4)])
    cons = g.laplacian @ e1  # sum_j a_ij (e1i - e1j), unquantized
    e1_dot = []
    for i in range(4):
        args = [eta[i], np.zeros(6), cons[i], np.zeros(3), ref, att, d[i], gains]
        alpha = np.array(law_extended(*args)[2]).ravel()
        R = np.array(rotation(eta[i][3:]))
        e1_dot.append(R @ alpha[:3] - ref[3:6])  # eta1_dot = R nu1 with nu = alpha
    np.testing.assert_allclose(np.array(e1_dot), -k_e1 * e1 - g.laplacian @ e1, rtol=1e-13, atol=1e-12)


# ----- an independent transcription of A (SPEC section 6) in NumPy ----------
# The vehicle terms are Fossen's (tests/test_vehicle.py), not the model's
# momentum formula; alpha_dot is the complex-step derivative of a NumPy alpha
# along z_dot = (J nu, consensus_rate, ref', att'), not CasADi's jtimes.

from test_vehicle import fossen_C_A, fossen_C_RB, fossen_g, fossen_M_RB  # noqa: E402


def np_R(eta2):
    """Rz(psi) Ry(theta) Rx(phi), body to earth (SPEC section 1); complex-safe."""
    phi, theta, psi = eta2
    c, s = np.cos, np.sin
    Rz = np.array([[c(psi), -s(psi), 0], [s(psi), c(psi), 0], [0, 0, 1]])
    Ry = np.array([[c(theta), 0, s(theta)], [0, 1, 0], [-s(theta), 0, c(theta)]])
    Rx = np.array([[1, 0, 0], [0, c(phi), -s(phi)], [0, s(phi), c(phi)]])
    return Rz @ Ry @ Rx


def np_T(eta2):
    """Eq. (2): nu2 = T eta2_dot; complex-safe."""
    phi, theta = eta2[0], eta2[1]
    c, s = np.cos, np.sin
    return np.array([[1, 0, -s(theta)], [0, c(phi), c(theta) * s(phi)], [0, -s(phi), c(theta) * c(phi)]])


def np_alpha(eta, c, ref, att, d, k1, k2):
    R, T = np_R(eta[3:]), np_T(eta[3:])
    e1, e2 = eta[:3] - ref[:3] - d, eta[3:] - att[:3]
    return np.r_[R.T @ (-k1 * e1 - c + ref[3:6]), T @ (-k2 * e2 + att[3:6])], e1, e2


def transcribed_terms(veh, eta, nu, c, c_rate, ref, att, d, gains):
    """The seven terms of A = M alpha_dot + C nu + D nu + g - Xi - k_ev e_v
    - tau_min tanh(e_v / epsilon), each on its own."""
    k1, k2, kev, eps, _, tau_min = gains
    R, T = np_R(eta[3:]), np_T(eta[3:])
    alpha, e1, e2 = np_alpha(eta, c, ref, att, d, k1, k2)
    e_v = nu - alpha
    eta_dot = np.r_[R @ nu[:3], np.linalg.solve(T, nu[3:])]
    h = 1e-40  # complex step: exact to rounding, no subtraction
    alpha_dot = np_alpha(eta + 1j * h * eta_dot, c + 1j * h * c_rate,
                         np.r_[ref[:6] + 1j * h * ref[3:9], ref[6:]],
                         np.r_[att[:6] + 1j * h * att[3:9], att[6:]], d, k1, k2)[0].imag / h
    m, r_g, I_g = veh.mass, np.array(veh.r_g), np.diag(veh.inertia)
    M_A = np.diag(veh.added_mass)
    M = fossen_M_RB(m, r_g, I_g) + M_A
    C = fossen_C_RB(m, r_g, I_g, nu) + fossen_C_A(M_A, nu)
    D = np.diag(veh.linear_damping) + np.diag(np.array(veh.quadratic_damping) * np.abs(nu))
    Xi = np.r_[R.T @ c, np.linalg.inv(T).T @ e2]                     # (40)
    terms = {"M alpha_dot": M @ alpha_dot, "C nu": C @ nu, "D nu": D @ nu,
             "g": fossen_g(veh.weight, veh.buoyancy, veh.r_g, veh.r_b, eta), "-Xi": -Xi,
             "-k_ev e_v": -kev * e_v, "-tau_min tanh": -tau_min * np.tanh(e_v / eps)}
    return terms, {"alpha": alpha, "alpha_dot": alpha_dot, "e_v": e_v, "e1": e1, "e2": e2}


TERMS = ["M alpha_dot", "C nu", "D nu", "g", "-Xi", "-k_ev e_v", "-tau_min tanh"]
N_LAW = 300


@pytest.fixture(scope="module")
def law_vs_transcription(law_extended, remus):
    rng = np.random.default_rng(77)
    args = random_controller_inputs(rng, N_LAW)
    names = law_extended.name_out()
    out = dict(zip(names, (np.array(o) for o in law_extended.map(N_LAW)(*args))))
    rows = [transcribed_terms(remus, *(a[:, k] for a in args)) for k in range(N_LAW)]
    terms = {t: np.array([r[0][t] for r in rows]).T for t in TERMS}
    parts = {p: np.array([r[1][p] for r in rows]).T for p in rows[0][1]}
    # rounding of the sum is relative to its largest terms, not to A (which may cancel)
    scale = sum(np.abs(v) for v in terms.values()) + 1e-300
    return args, out, terms, parts, scale


@pytest.mark.parametrize("name", ["alpha", "alpha_dot", "e_v", "e1", "e2"])
def test_law_internals_match_the_transcription(law_vs_transcription, name):
    _, out, _, parts, _ = law_vs_transcription
    ref = parts[name]
    np.testing.assert_allclose(out[name], ref, rtol=1e-10, atol=1e-10 * np.abs(ref).max())


def test_A_matches_the_transcription(law_vs_transcription):
    _, out, terms, _, scale = law_vs_transcription
    A = sum(terms.values())
    err = np.abs(out["A"] - A) / scale
    assert err.max() <= 1e-10, err.max()


@pytest.mark.parametrize("term", TERMS)
def test_each_term_of_A_is_visible_to_the_comparison(law_vs_transcription, term):
    """The comparison above would fail with this term dropped (or its sign
    flipped) on most samples: no term is too small on these inputs to be seen."""
    _, out, terms, _, scale = law_vs_transcription
    without = sum(v for k, v in terms.items() if k != term)
    seen = np.any(np.abs(out["A"] - without) / scale > 1e-8, axis=0)
    assert seen.mean() > 0.5, seen.mean()


def test_tau_solves_eq49_with_the_transcribed_A(law_vs_transcription):
    args, out, terms, _, scale = law_vs_transcription
    A, e_v, tau = sum(terms.values()), out["e_v"], out["tau"]
    eps, delta = args[7][3], args[7][4]
    lhs = tau * (1 + delta * np.tanh(e_v * tau / eps))
    err = np.abs(lhs - A) / scale
    assert err.max() <= 1e-10, err.max()
