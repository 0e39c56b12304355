"""SPEC section 4: the logarithmic quantizer (7) and the hysteresis state machine (9), Lemma 1."""

import numpy as np
import pytest

from auvsym.quantizers import (hysteresis_levels, hysteresis_literal, log_levels,
                               numeric_hysteresis, numeric_log_quantize)

LOG_PARAMS = [(0.8, 0.01), (0.3, 0.2), (0.5, 1.0), (0.05, 1e-3), (0.95, 0.5)]
HYST_PARAMS = [(0.2, 0.02), (0.5, 1.0), (0.05, 0.1), (0.8, 0.003)]


def brute_force_Q(u, sigma, u0):
    """Eq. (7) by enumerating levels u_j = u0 rho1^(1-j) and testing each band."""
    rho1 = (1 - sigma) / (1 + sigma)
    a = abs(u)
    if a < u0 / (1 + sigma):
        return 0.0
    uj = u0
    while not (uj / (1 + sigma) <= a <= uj / (1 - sigma)):
        uj /= rho1
    return np.sign(u) * uj


def away_from_edges(u, sigma, u0, rel=1e-9):
    """Keep samples farther than `rel` (relative) from every band edge."""
    rho1 = (1 - sigma) / (1 + sigma)
    lg = np.log(np.abs(u) * (1 + sigma) / u0) / np.log(1 / rho1)  # edges at integers
    return u[np.abs(lg - np.round(lg)) > rel]


@pytest.mark.parametrize("sigma,u0", LOG_PARAMS)
def test_log_quantizer_equals_closed_form(sigma, u0):
    rng = np.random.default_rng(1)
    u = rng.choice([-1, 1], 4000) * u0 * 10 ** rng.uniform(-3, 6, 4000)
    u = away_from_edges(u, sigma, u0)
    Q = numeric_log_quantize(u, sigma, u0)
    # same level; values differ by rounding: u0*exp(n ln(1/rho1)) here against n
    # repeated divisions there, n < 60 levels of ~1 ulp each -> rtol 1e-13
    np.testing.assert_allclose(Q, [brute_force_Q(x, sigma, u0) for x in u], rtol=1e-13, atol=0)


@pytest.mark.parametrize("sigma,u0", LOG_PARAMS)
def test_log_quantizer_true_sector_bounds(sigma, u0):
    rng = np.random.default_rng(2)
    u = rng.choice([-1, 1], 20000) * u0 * 10 ** rng.uniform(-3, 6, 20000)
    Q = numeric_log_quantize(u, sigma, u0)
    outside = np.abs(u) >= u0 / (1 + sigma)
    # sector bound outside the dead zone; 4 ulps of slack for the division by (1 -+ sigma)
    assert np.all(np.abs(Q - u)[outside] <= sigma * np.abs(u[outside]) * (1 + 4e-16))
    assert np.all(Q[~outside] == 0)
    assert np.all(u * Q >= 0)
    np.testing.assert_array_equal(numeric_log_quantize(-u, sigma, u0), -Q)  # odd


@pytest.mark.parametrize("sigma,u0", LOG_PARAMS)
def test_log_quantizer_at_band_edges(sigma, u0):
    # exactly on an edge u_j/(1-sigma) = u_{j+1}/(1+sigma) the value is one of the two neighbours
    levels = log_levels(sigma, u0, 1e6 * u0)
    edges = levels / (1 - sigma)
    Q = numeric_log_quantize(edges, sigma, u0)
    nxt = np.r_[levels[1:], levels[-1] / ((1 - sigma) / (1 + sigma))]
    assert np.all(np.isclose(Q, levels, rtol=1e-12) | np.isclose(Q, nxt, rtol=1e-12))
    # dead-zone edge takes level u0 (paper's "<=")
    assert numeric_log_quantize(np.array([u0 / (1 + sigma)]), sigma, u0)[0] == u0


def test_eq8_as_printed_fails_spec_counterexample():
    # SPEC section 4: sigma = 0.3, u0 = 0.2, u = 6.3119 gives |Q - u| = 1.894 > sigma/2
    Q = numeric_log_quantize(np.array([6.3119]), 0.3, 0.2)[0]
    assert abs(Q - 6.3119) == pytest.approx(1.894, abs=1e-3)
    assert abs(Q - 6.3119) > 0.3 / 2


def random_input(rng, n, u_min):
    """A random walk over decades with jumps, sign changes and plateaus."""
    logmag = np.cumsum(rng.normal(scale=0.05, size=n)) + np.log(u_min)
    logmag += np.where(rng.random(n) < 0.01, rng.normal(scale=2, size=n), 0)
    sign = np.where(np.cumsum(rng.random(n) < 0.005) % 2 == 0, 1.0, -1.0)
    u = sign * np.exp(np.clip(logmag, np.log(u_min) - 5, np.log(u_min) + 12))
    u[rng.random(n) < 0.01] = 0.0
    return u


@pytest.mark.parametrize("delta,u_min", HYST_PARAMS)
def test_hysteresis_lemma1(delta, u_min):
    rng = np.random.default_rng(3)
    u = random_input(rng, 100_000, u_min)
    q = numeric_hysteresis(u, delta, u_min)
    mu, a = np.abs(q - u), np.abs(u)
    big = a >= u_min  # eq. (10)
    # 4 ulps of slack for the divisions by (1 -+ delta) that define the bands
    assert np.all(mu[big] <= delta * a[big] * (1 + 4e-16))
    assert np.all(mu[~big] <= u_min)  # eq. (11)
    assert (q != 0).any() and (q == 0).any()


@pytest.mark.parametrize("delta,u_min", HYST_PARAMS)
def test_hysteresis_output_set(delta, u_min):
    rng = np.random.default_rng(4)
    u = random_input(rng, 20_000, u_min)
    q = numeric_hysteresis(u, delta, u_min)
    levels = hysteresis_levels(delta, u_min, np.abs(u).max())
    nearest = np.min(np.abs(np.abs(q)[:, None] - np.r_[0, levels][None, :]), axis=1)
    assert np.all(nearest <= 1e-12 * np.abs(q).max())
    assert np.all(q * u >= 0)  # never the wrong sign


@pytest.mark.parametrize("delta,u_min", HYST_PARAMS)
def test_hysteresis_at_dead_zone_edge(delta, u_min):
    # |u| = u_min exactly, coming from 0: the zero band is [0, u_min), so the
    # output is u_min and Lemma 1's (10) (|u| >= u_min) holds there too. With
    # SPEC's closed band [0, u_min] (and the paper's (9)) it would be 0, and
    # |q - u| = u_min > delta u_min.
    q = numeric_hysteresis(np.array([0.0, u_min, -u_min, np.nextafter(u_min, 0)]), delta, u_min)
    assert q[1] == pytest.approx(u_min, rel=1e-15) and q[2] == pytest.approx(-u_min, rel=1e-15)
    assert q[3] == 0.0  # sign change passes through 0; just below u_min it stays there


@pytest.mark.parametrize("delta,u_min", HYST_PARAMS)
def test_hysteresis_branches_bracket_the_state_machine(delta, u_min):
    import casadi as ca
    from auvsym.quantizers import hysteresis_branches
    u = ca.SX.sym("u")
    f = ca.Function("b", [u], list(hysteresis_branches(u, delta, u_min)))
    rng = np.random.default_rng(8)
    x = random_input(rng, 20_000, u_min)
    q = numeric_hysteresis(x, delta, u_min)
    lo, hi = (np.array(o).ravel() for o in f.map(x.size)(x))
    # every output of the state machine is one of the two branches
    assert np.all((q == lo) | (q == hi))
    assert np.all(np.abs(lo) <= np.abs(hi))
    assert np.any(lo != hi)


@pytest.mark.parametrize("delta,u_min", HYST_PARAMS)
def test_lazy_hysteresis_update_equals_the_step_bit_for_bit(delta, u_min):
    # the simulation's form (band test, then a new level only on leaving)
    # against hysteresis_step, run side by side through random walks and
    # every band edge u_i/(1 -+ delta) and u_i (1 + delta)/(1 -+ delta)
    # exactly, one ulp either side, from below and from above
    import casadi as ca
    from auvsym.quantizers import hysteresis_hold, hysteresis_step, hysteresis_update
    u, q = ca.SX.sym("u"), ca.SX.sym("q")
    leaving, up, a, w = hysteresis_hold(u, q, delta, u_min)
    U, Q = ca.MX.sym("u"), ca.MX.sym("q")
    hold = ca.Function("hold", [u, q], [leaving, up, a, w, ca.sign(u)])
    lv, lu, am, wm, sg = hold(U, Q)
    lazy = ca.Function("lazy", [Q, U], [sg * hysteresis_update(delta, u_min)(lv, am, lu, wm)])
    eager = ca.Function("eager", [q, u], [hysteresis_step(u, q, delta, u_min)])
    levels = hysteresis_levels(delta, u_min, 1e3 * u_min)
    edges = np.r_[u_min, levels / (1 - delta), levels / (1 + delta)]
    edges = np.r_[edges, np.nextafter(edges, 0), np.nextafter(edges, np.inf)]
    sweep = np.r_[np.sort(edges), np.sort(edges)[::-1], -np.sort(edges), 0.0]
    x = np.r_[sweep, random_input(np.random.default_rng(11), 20_000, u_min)]
    q_lazy, q_eager = (np.array(f.mapaccum(x.size)(0.0, x[None, :])).ravel() for f in (lazy, eager))
    assert np.array_equal(q_lazy, q_eager)
    assert np.count_nonzero(np.diff(q_eager)) > 100  # the walk does leave bands


@pytest.mark.parametrize("delta,u_min", HYST_PARAMS)
def test_hysteresis_holds_inside_band(delta, u_min):
    # from level u_2 (reached by an input just above u_2: the band of
    # u_1(1+delta) ends at u_2 inclusive), any |u| in its band keeps it
    u2 = u_min * (1 + delta) / (1 - delta)
    inside = np.linspace(u2 / (1 + delta) * (1 + 1e-9), u2 / (1 - delta) * (1 - 1e-9), 50)
    q = numeric_hysteresis(np.r_[u2 * (1 + 1e-9), inside], delta, u_min)
    assert np.all(q == q[0]) and q[0] == pytest.approx(u2)


@pytest.mark.parametrize("delta,u_min", HYST_PARAMS)
def test_hysteresis_no_chatter_versus_literal_reading(delta, u_min):
    rng = np.random.default_rng(6)
    u_i = u_min * ((1 + delta) / (1 - delta)) ** 2     # the threshold u_3
    u = u_i * (1 + 0.3 * delta * rng.uniform(-1, 1, 10_000))
    q_sm = numeric_hysteresis(u, delta, u_min)
    q_lit = hysteresis_literal(u, delta, u_min)
    switches_sm = int(np.count_nonzero(np.diff(q_sm)))
    switches_lit = int(np.count_nonzero(np.diff(q_lit)))
    assert switches_sm <= 3, switches_sm
    assert switches_lit >= 1000, switches_lit


def test_hysteresis_sign_change_passes_through_zero():
    q = numeric_hysteresis(np.array([1.0, -1.0]), 0.2, 0.02)
    assert q[0] > 0 and q[1] < 0
    assert abs(q[1] + 1.0) <= 0.2


def test_hysteresis_levels_finite_for_bounded_input():  # Remark 4
    lv = hysteresis_levels(0.2, 0.02, 100.0)
    assert 0 < lv.size < 100 and np.all(np.diff(lv) > 0)


@pytest.mark.parametrize("sigma,u0", LOG_PARAMS)
def test_log_quantizer_with_its_parameters_as_inputs_is_bit_for_bit_the_constant_one(sigma, u0):
    # the compiled fleet step reads sigma, u0 and their log_constants from
    # its state (one code for a whole sweep): the same doubles as the
    # constant-folded quantizer, at every band edge (exactly and one ulp
    # either side) and on random inputs of both signs
    import casadi as ca
    from auvsym.quantizers import LOG_CONSTANTS, log_constants, log_quantize
    u, s, z, c = ca.SX.sym("u"), ca.SX.sym("sigma"), ca.SX.sym("u0"), ca.SX.sym("c", len(LOG_CONSTANTS))
    fixed = ca.Function("fixed", [u], [log_quantize(u, sigma, u0)])
    given = ca.Function("given", [u, s, z, c], [log_quantize(u, s, z, ca.vertsplit(c))])
    levels = log_levels(sigma, u0, 1e4 * u0)
    edges = np.r_[levels / (1 - sigma), levels / (1 + sigma)]
    edges = np.r_[edges, np.nextafter(edges, 0), np.nextafter(edges, np.inf)]
    x = np.r_[edges, -edges, 0.0, np.random.default_rng(5).normal(size=5000) * 10 * u0]
    constants = [float(v) for v in log_constants(sigma, u0)]
    a = np.array(fixed.map(x.size)(x[None, :])).ravel()
    b = np.array(given.map(x.size)(x[None, :], sigma, u0, constants)).ravel()
    assert np.array_equal(a, b)
    assert np.unique(np.abs(a)).size >= levels.size  # every level was met (and 0)


@pytest.mark.parametrize("delta,u_min", HYST_PARAMS)
def test_hysteresis_update_with_its_parameters_as_inputs_is_bit_for_bit_the_constant_one(delta, u_min):
    # as the fleet step calls it: delta, u_min and hysteresis_constants as
    # inputs, against the constant-folded update, over every band edge and
    # a random walk, with the band test of the constant quantizer
    import casadi as ca
    from auvsym.quantizers import hysteresis_constants, hysteresis_hold, hysteresis_update
    u, q = ca.SX.sym("u"), ca.SX.sym("q")
    leaving, up, a, w = hysteresis_hold(u, q, delta, u_min)
    hold = ca.Function("hold", [u, q], [leaving, up, a, w, ca.sign(u)])
    U, Q = ca.MX.sym("u"), ca.MX.sym("q")
    lv, lu, am, wm, sg = hold(U, Q)
    band = [float(v) for v in hysteresis_constants(delta)]
    fixed = ca.Function("fixed", [Q, U], [sg * hysteresis_update(delta, u_min)(lv, am, lu, wm)])
    given = ca.Function("given", [Q, U], [sg * hysteresis_update()(lv, am, lu, wm, delta, u_min, band)])
    levels = hysteresis_levels(delta, u_min, 1e3 * u_min)
    edges = np.r_[u_min, levels / (1 - delta), levels / (1 + delta)]
    edges = np.r_[edges, np.nextafter(edges, 0), np.nextafter(edges, np.inf)]
    x = np.r_[np.sort(edges), np.sort(edges)[::-1], -np.sort(edges), random_input(np.random.default_rng(13), 20_000, u_min)]
    q_fixed, q_given = (np.array(f.mapaccum(x.size)(0.0, x[None, :])).ravel() for f in (fixed, given))
    assert np.array_equal(q_fixed, q_given)
    assert np.count_nonzero(np.diff(q_fixed)) > 100  # the walk does leave bands
