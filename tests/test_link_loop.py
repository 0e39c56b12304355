"""The sampled loop over a link (verification/link_loop.py): its monodromy
against a closed form worked by hand, and its verdicts against simulation."""

import math
from pathlib import Path

import numpy as np
import pytest

from auvsym.scenario import load_scenario
from auvsym.simulation import DivergenceError, simulate
from auvsym.verification.link_loop import LinkedLoop, delay_steps
from auvsym.verification.sampling_period import check_link_margin, check_sampling_period

DATA = Path(__file__).parents[1] / "auvsym" / "data" / "scenarios"


def two_scalar_agents(r, g, N, D):
    """x_i+ = r x_i - g c_i, c_i = a held message of x_i - x_j, both links sent at phase 0 of a
    cycle of N periods and held D periods later."""
    E = [np.array([[1.0, -1.0]]), np.array([[-1.0, 1.0]])]  # link 0: agent 1 receives x1 - x2; link 1: agent 2
    return LinkedLoop(Ad=np.eye(2) * r, Bd=np.eye(2), Kx=np.zeros((2, 2)), Kc=-g * np.eye(2), G=np.eye(2), E=E,
                      phases=[0, 0], delays=[D, D], N=N)


def closed_form_radius(r, g, N, D):
    """By hand: the sum x1 + x2 feels no consensus (r^N a cycle); the difference y with h the value
    sent a cycle before: D periods y <- r y - 2 g h, then N - D periods y <- r y - 2 g y_0, so
    y_N = (r^N - 2 g S(N - D)) y_0 - 2 g r^(N - D) S(D) h, h_next = y_0, S(m) = 1 + r + ... + r^(m-1)."""
    S = lambda m: sum(r ** i for i in range(m))  # noqa: E731
    M = np.array([[r ** N - 2 * g * S(N - D), -2 * g * r ** (N - D) * S(D)], [1.0, 0.0]])
    rho = max(abs(r ** N), np.abs(np.linalg.eigvals(M)).max())
    return rho ** (1.0 / N)


@pytest.mark.parametrize("N, D", [(1, 0), (2, 0), (2, 1), (4, 3), (5, 2), (8, 7)])
def test_the_monodromy_equals_the_closed_form_of_two_scalar_agents(N, D):
    for r in (1.0, 0.97):
        for g in np.linspace(0.01, 1.2, 25):
            ours = two_scalar_agents(r, g, N, D).spectral_radius()
            assert ours == pytest.approx(closed_form_radius(r, g, N, D), rel=1e-9, abs=1e-12), (r, g)


def test_the_stability_boundary_without_delay_is_g_below_one_over_n():
    # D = 0, r = 1: y_N = (1 - 2 g N) y_0: stable iff 0 < g < 1/N (the sum mode is 1 a cycle: r < 1 here)
    for N in (1, 3, 6):
        edge = 1.0 / N
        assert two_scalar_agents(0.999, 0.98 * edge, N, 0).spectral_radius() < 1
        assert two_scalar_agents(0.999, 1.02 * edge, N, 0).spectral_radius() > 1


def test_a_delay_of_a_whole_cycle_never_delivers():
    assert math.isinf(two_scalar_agents(0.9, 0.1, 4, 4).spectral_radius())
    assert delay_steps(0.1, 0.05) == 2 and delay_steps(0.1000001, 0.05) == 3 and delay_steps(0.0, 0.05) == 0


def _acoustic(slot, tmp_path):
    text = (DATA / "bluerov2-acoustic.toml").read_text().replace('model = "vehicle"', 'model = "ideal"')
    text = text.replace("slot = 0.05", f"slot = {slot}").replace("loss = 0.1", "loss = 0.0")
    text = text.replace('policy = "on-change+heartbeat"', 'policy = "periodic"')
    path = tmp_path / f"acoustic-{slot}.toml"
    path.write_text(text)
    return load_scenario(str(path))


@pytest.mark.slow
def test_the_link_verdicts_agree_with_simulation(tmp_path):
    """The built-in acoustic fleet (ideal actuation, no loss, every opportunity used): a 50 ms slot
    is predicted stable and the run converges; a 250 ms slot (a 1 s cycle) is predicted unstable
    and the run diverges."""
    fast, slow = _acoustic(0.05, tmp_path), _acoustic(0.25, tmp_path)
    assert check_sampling_period(fast).holds and not check_sampling_period(slow).holds
    run = simulate(fast)
    assert run.summary.final.formation_error_max < 0.05
    with pytest.raises(DivergenceError):
        simulate(slow)


def test_the_link_margin_of_the_built_in_acoustic_fleet():
    sc = load_scenario("bluerov2-acoustic")
    period = check_sampling_period(sc)
    assert period.holds and "over the acoustic link" in period.detail
    margin = check_link_margin(sc)
    assert margin.holds and margin.applies
    # regression pins (copied from auvsym's output): the link costs the loop 0.0036 of spectral radius a period
    assert "0.98997103 with the ideal link, 0.99354201 over" in margin.detail
    assert "a slot up to 0.1 s" in margin.detail
    assert not check_link_margin(load_scenario("paper")).applies
