"""The control period and the plant's step apart (auvsym.plant_integration):
the substeps against a NumPy Runge-Kutta transcription, cvodes and scipy's
DOP853, the ``[simulation] substeps`` key, and what a run reports."""

import json
import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from auvsym.cli import main
from auvsym.integrators import INTEGRATOR_OPTIONS
from auvsym.kinematics import rotation
from auvsym.plant_integration import (INTEGRATION_TOL, PLANT_STEP, default_substeps, integration_error,
                                      plant_step)
from auvsym.scenario import load_scenario, scenario_to_toml

DATA = Path(__file__).parents[1] / "auvsym" / "data" / "scenarios"
BLUEROV2 = (DATA / "bluerov2-formation.toml").read_text()


@pytest.mark.parametrize("dt, n", [(1e-4, 1), (5e-3, 1), (5.5e-3, 2), (0.025, 5), (0.05, 10), (0.1, 20)])
def test_default_substeps_is_the_ceiling_of_dt_over_the_plant_step(dt, n):
    assert PLANT_STEP == 5e-3
    assert default_substeps(dt) == n == max(1, math.ceil(round(dt / PLANT_STEP, 9)))


def _rhs(vehicle):
    f = vehicle.functions["dynamics"]
    return lambda x, u: np.concatenate([np.array(v).ravel() for v in f(x[:6], x[6:], u)])


def rk4(vehicle, x, u, dt, n):
    """The classic fourth-order Runge-Kutta method, written out: `n` steps of ``dt / n``."""
    f, h = _rhs(vehicle), dt / n
    for _ in range(n):
        k1 = f(x, u)
        k2 = f(x + h / 2 * k1, u)
        k3 = f(x + h / 2 * k2, u)
        k4 = f(x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def reference_states(scenario, times):
    """Each agent on its place of the formation along the reference: the
    reference's pose plus the offset, its body velocity, and the force that
    holds it there (C nu + D nu + g), 20 % off per channel."""
    ref, att = scenario.reference.evaluate(np.asarray(times))
    rng = np.random.default_rng(7)
    X, F = [], []
    for k in range(len(times)):
        for a in scenario.agents:
            eta = np.r_[ref[k, 0:3] + np.asarray(a.offset), att[k, 0:3]]
            R = np.array(rotation(ca.DM(att[k, 0:3])))
            nu = np.r_[R.T @ ref[k, 3:6], 0.0, 0.0, 0.0]
            v = a.model
            hold = np.array(v.C(nu) @ nu + v.D(nu) @ nu + v.g(eta)).ravel()
            X.append(np.r_[eta, nu])
            F.append(hold * rng.uniform(0.8, 1.2, 6) + rng.normal(0.0, 1.0, 6))
    return np.array(X), np.array(F)


def test_the_substeps_are_runge_kutta_steps_of_dt_over_n():
    v = load_scenario("paper-admissible").agents[0].model
    rng = np.random.default_rng(1)
    for n in (1, 3, 50):
        step = plant_step(v, 0.05, "rk", n)
        for _ in range(5):
            x, u = np.r_[rng.normal(0, 5, 3), rng.normal(0, 0.2, 3), rng.normal(0, 0.5, 6)], rng.normal(0, 30, 6)
            ours, theirs = np.array(step(x, u)).ravel(), rk4(v, x, u, 0.05, n)
            np.testing.assert_allclose(ours, theirs, rtol=1e-12, atol=1e-12)


def test_one_substep_is_the_former_single_step_bit_for_bit():
    """A regression oracle: the construction the plant had before substeps
    (one CasADi rk step over dt, expanded), so today's runs are unchanged."""
    sc = load_scenario("paper")
    v = sc.agents[0].model
    xs, fs = ca.SX.sym("xs", 12), ca.SX.sym("fs", 6)
    rhs = plant_step.__globals__["agent_rhs_function"](v)
    old = ca.integrator("agent_plant", "rk", {"x": xs, "p": fs, "ode": rhs(xs, fs)}, 0.0, sc.simulation.dt,
                        dict(INTEGRATOR_OPTIONS["rk"], simplify=True)).expand()
    X, F = reference_states(sc, np.linspace(0, 60, 7))
    new = plant_step(v, sc.simulation.dt, "rk", 1)
    assert sc.simulation.plant_substeps() == 1
    assert np.array_equal(np.array(new.map(len(X))(X.T, F.T)), np.array(old.map(len(X))(x0=X.T, p=F.T)["xf"]))


def test_at_20_hz_the_default_substeps_agree_with_cvodes_and_dop853():
    """The issue's acceptance: paper-admissible at 20 Hz control, its agents
    along the reference with the forces that hold them there (and 20 % off):
    the plant over a period agrees with cvodes to 1e-8 at the default
    substeps, and with scipy's DOP853 as a second, independent reference;
    one step a period does not (so the check can fail)."""
    sc = load_scenario("paper-admissible")
    dt = 0.05
    n = default_substeps(dt)
    X, F = reference_states(sc, np.linspace(0, 60, 9))
    for digest, (v, agents) in sc.vehicles.items():
        err, _ = integration_error(v, dt, "rk", n, X, F)
        assert err <= INTEGRATION_TOL, err
        assert integration_error(v, dt, "rk", 1, X, F)[0] > 100 * INTEGRATION_TOL
        step, f = plant_step(v, dt, "rk", n), _rhs(v)
        for x, u in zip(X[::4], F[::4]):
            sol = solve_ivp(lambda t, y: f(y, u), (0, dt), x, method="DOP853", rtol=1e-13, atol=1e-13)
            assert np.max(np.abs(np.array(step(x, u)).ravel() - sol.y[:, -1])) <= INTEGRATION_TOL


def _write(tmp_path, text, name="fleet.toml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


@pytest.mark.parametrize("edit, value, words", [
    ('integrator = "rk"\nsubsteps = 0', "0", "must be in 1..10000"),
    ('integrator = "rk"\nsubsteps = 10001', "10001", "must be in 1..10000"),
    ('integrator = "rk"\nsubsteps = 2.5', "2.5", "must be an integer"),
    ('integrator = "rk"\nsubsteps = "4"', "'4'", "must be an integer"),
    ('integrator = "cvodes"\nsubsteps = 4', "4", "chooses its own steps"),
])
def test_a_bad_substeps_names_the_file_the_key_and_the_value(tmp_path, capsys, edit, value, words):
    path = _write(tmp_path, BLUEROV2.replace('integrator = "rk"', edit))
    assert main(["show", path]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and path in err[0] and "simulation.substeps" in err[0] and value in err[0], err
    assert words in err[0]


def test_the_digest_follows_the_substeps_run_not_how_they_were_written(tmp_path):
    base = load_scenario("bluerov2-formation")
    assert base.simulation.substeps is None and base.simulation.plant_substeps() == 1
    same = load_scenario(_write(tmp_path, BLUEROV2.replace('integrator = "rk"', 'integrator = "rk"\nsubsteps = 1')))
    other = load_scenario(_write(tmp_path, BLUEROV2.replace('integrator = "rk"', 'integrator = "rk"\nsubsteps = 7'),
                                 "seven.toml"))
    assert same.digest == base.digest and other.digest != base.digest and other.simulation.plant_substeps() == 7
    # the resolved file keeps what was given: absent stays absent (a sweep over dt re-derives it)
    assert "substeps" not in scenario_to_toml(base) and "substeps = 7" in scenario_to_toml(other)
    assert base.with_values({"simulation.dt": 0.05}).simulation.plant_substeps() == 10


def _fleet_at(tmp_path, dt, substeps=None, duration=5.0, spin=False):
    text = BLUEROV2.replace("dt = 0.005", f"dt = {dt}").replace("duration = 60.0", f"duration = {duration}")
    if substeps is not None:
        text = text.replace('integrator = "rk"', f'integrator = "rk"\nsubsteps = {substeps}')
    if spin:  # agent 1 starts at 1 m/s and 1 rad/s: a violent transient
        text = text.replace("nu0 = [-0.033889, 0.054444, 0.054444, 0, 0, 0.01]", "nu0 = [1.0, 0, 0, 0, 0, 1.0]")
    return _write(tmp_path, text, f"fleet-{dt}-{substeps}-{spin}.toml")


def test_a_run_reports_its_plant_against_cvodes_and_warns_when_the_substeps_are_too_few(tmp_path, capsys):
    """The BlueROV2 formation at 40 Hz control: the default 5 substeps are
    within the tolerance; one step a period, from a start at 1 m/s and 1
    rad/s, is not, and simulate says so on stderr (the run completes: the
    substeps are the user's choice)."""
    good = tmp_path / "good"
    assert main(["simulate", _fleet_at(tmp_path, 0.025), "--out", str(good)]) == 0
    out, err = capsys.readouterr()
    section = json.loads((good / "summary.json").read_text())["integration"]
    assert section["substeps"] == 5 and section["plant_step_s"] == pytest.approx(5e-3)
    assert section["within"] is True and 0 < section["error_vs_cvodes"] <= INTEGRATION_TOL
    assert section["checked"] == 8 * 3 and "5 steps of 0.005 s" in out and "warning" not in err
    bad = tmp_path / "bad"
    assert main(["simulate", _fleet_at(tmp_path, 0.025, substeps=1, spin=True), "--out", str(bad)]) == 0
    out, err = capsys.readouterr()
    section = json.loads((bad / "summary.json").read_text())["integration"]
    assert section["substeps"] == 1 and section["within"] is False
    assert section["error_vs_cvodes"] > 100 * INTEGRATION_TOL and section["worst"] == {"t": 0.0, "agent": 1}
    assert "substeps are too few" in err and "raise [simulation] substeps" in err and "above the tolerance" in out


def test_an_adaptive_plugin_reports_that_it_chooses_its_own_steps(tmp_path):
    text = BLUEROV2.replace('integrator = "rk"', 'integrator = "cvodes"').replace("duration = 60.0", "duration = 0.5")
    out = tmp_path / "cv"
    assert main(["simulate", _write(tmp_path, text, "cv.toml"), "--out", str(out)]) == 0
    section = json.loads((out / "summary.json").read_text())["integration"]
    assert section["integrator"] == "cvodes" and section["substeps"] is None and "own steps" in section["note"]


def test_collocation_substeps_agree_with_cvodes_and_with_its_own_finite_elements():
    """The other fixed-step plugin: its default substeps at 20 Hz agree with
    cvodes to 1e-8 (2.8e-12 measured), and a fold of one-element steps is
    CasADi's own collocation with that many finite elements over the period."""
    sc = load_scenario("paper-admissible")
    v, dt = sc.agents[0].model, 0.05
    n = default_substeps(dt)
    X, F = reference_states(sc, np.linspace(0, 60, 5))
    assert integration_error(v, dt, "collocation", n, X, F)[0] <= INTEGRATION_TOL
    xs, fs = ca.SX.sym("xs", 12), ca.SX.sym("fs", 6)
    rhs = plant_step.__globals__["agent_rhs_function"](v)
    own = ca.integrator("own", "collocation", {"x": xs, "p": fs, "ode": rhs(xs, fs)}, 0.0, dt,
                        dict(INTEGRATOR_OPTIONS["collocation"], number_of_finite_elements=n))
    ours = np.array(plant_step(v, dt, "collocation", n).map(len(X))(X.T, F.T))
    theirs = np.array(own.map(len(X))(x0=X.T, p=F.T)["xf"])
    np.testing.assert_allclose(ours, theirs, rtol=1e-10, atol=1e-10)
