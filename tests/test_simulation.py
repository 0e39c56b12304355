"""Issue 5: the sampled-data simulation of the fleet, with the generated C in the loop."""

import json
import shutil
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import expm

from auvsym import cli
from auvsym.app import compile_controllers
from auvsym.cli import main
from auvsym.closed_loop import FleetClosedLoop
from auvsym.scenario import (Disturbance, InputQuantizer, MeasurementQuantizer, SimulationSettings,
                             load_scenario)
from auvsym.simulation import simulate

# its module fixtures are computed once: every test of the module on one xdist worker
pytestmark = pytest.mark.xdist_group("simulation")

needs_cc = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")


@pytest.fixture(scope="module")
def c_controllers(tmp_path_factory):
    sc = load_scenario("paper")
    c = compile_controllers(sc, tmp_path_factory.mktemp("ctrl"))
    return list(c.functions), list(c.libraries), c.per_agent


def unquantized(sc, dt=1e-4):
    return sc.with_changes(measurement=MeasurementQuantizer("none", 0.0, 0.01),
                           input=InputQuantizer("none", 0.0, 0.02),
                           simulation=SimulationSettings(sc.simulation.duration, dt, "rk"))


def on_manifold(sc):
    """x(0) with the scenario's e1(0), e2 = 0 and e_v(0) = 0."""
    loop = FleetClosedLoop(sc)
    ref, att = sc.reference.evaluate(0.0)
    e1 = np.concatenate([np.array(a.eta0[:3]) - ref[0, :3] - a.offset for a in sc.agents])
    f = ca.Function("x0", [], [loop.state_from_errors(ca.DM(e1), ca.DM.zeros(3 * sc.n),
                                                      ca.DM.zeros(6 * sc.n), 0.0)])
    return np.array(f()["o0"]).ravel(), e1


@needs_cc
def test_unquantized_e1_matches_analytic_solution(c_controllers):
    sc = unquantized(load_scenario("paper"), dt=2e-4)
    x0, e1_0 = on_manifold(sc)
    ctrl, libs, _ = c_controllers
    r = simulate(sc, controllers=ctrl, controller_label="c", libraries=libs, duration=10.0, x0=x0,
                 save_every=50)
    L = sc.graph.laplacian
    A = -(sc.gains.k_e1 * np.eye(3 * sc.n) + np.kron(L, np.eye(3)))
    e1_sim = r.data["e1"].reshape(len(r.data["t"]), -1)
    e1_an = np.array([expm(A * t) @ e1_0 for t in r.data["t"]])
    rel = np.linalg.norm(e1_sim - e1_an, axis=1) / np.linalg.norm(e1_an, axis=1)
    # SPEC: the residual coupling through Xi / k_ev is of order 1e-3
    assert rel.max() < 1e-2, rel.max()
    assert r.data["t"][-1] == pytest.approx(10.0 - 50 * 2e-4)


@needs_cc
def test_c_and_casadi_controllers_give_the_same_trajectory(c_controllers):
    sc = load_scenario("paper")
    ctrl, libs, _ = c_controllers
    rc = simulate(sc, controllers=ctrl, controller_label="c", libraries=libs, duration=2.0)
    rv = simulate(sc, duration=2.0, jit=False)  # the CasADi Function in the CasADi VM
    for key in ("eta", "nu", "tau", "q_tau"):
        scale = np.abs(rv.data[key]).max()
        assert np.abs(rc.data[key] - rv.data[key]).max() <= 1e-9 * scale, key
    assert rc.summary.switches == rv.summary.switches


def test_rk_and_cvodes_agree():
    # no input quantizer: a flipped hysteresis level would make the comparison
    # one of quantizer branches, not of integrators. RK4 with one step of
    # 1e-4 s has local error ~ (|lambda| h)^5 / 120 = 1e-3 relative on the
    # fastest (roll, 6600 1/s) mode, which the loop damps: over 0.1 s the
    # trajectories agree to 1e-6 relative (cvodes at 1e-10 tolerances).
    sc = load_scenario("paper").with_changes(input=InputQuantizer("none", 0.0, 0.02))
    a = simulate(sc, duration=0.1, integrator="rk", save_every=10)
    b = simulate(sc, duration=0.1, integrator="cvodes", save_every=10)
    for key in ("eta", "nu"):
        assert np.abs(a.data[key] - b.data[key]).max() <= 1e-6 * np.abs(b.data[key]).max(), key


def test_same_seed_same_result():
    sc = load_scenario("paper").with_changes(
        disturbance=Disturbance((2.0, 1.0, 0.5, 0.0, 0.1, 0.1), (0.5, 0.5, 0.5, 0.05, 0.05, 0.05), 0.01, 3))
    a = simulate(sc, duration=0.2, chunk=700)
    b = simulate(sc, duration=0.2, chunk=300)  # chunking does not change the noise stream
    for key in a.data:
        np.testing.assert_array_equal(a.data[key], b.data[key])
    c = simulate(sc.with_changes(disturbance=Disturbance(sc.disturbance.force, sc.disturbance.noise_bound,
                                                         0.01, 4)), duration=0.2)
    assert not np.array_equal(a.data["eta"], c.data["eta"])


def test_summary_fields():
    r = simulate(load_scenario("paper"), duration=0.05)
    s = r.summary
    d = s.to_dict()  # the keys of summary.json, SPEC section 12
    for key in ("steps", "dt", "duration", "integrator", "controller", "wall_time_s", "final",
                "steady_state", "tau_peak", "switches"):
        assert key in d
    for part in ("final", "steady_state"):
        assert set(d[part]) == {"position_error_max", "attitude_error_max", "velocity_error_max",
                                "formation_error_max", "centroid_error"}
    assert np.array(s.tau_peak).shape == (3, 6) and np.array(s.switches).shape == (3, 6)
    assert s.steps == 500 and r.data["eta"].shape[1:] == (3, 6)
    # the accumulated peak covers every step, the saved samples only some
    assert np.all(np.array(s.tau_peak) >= np.abs(r.data["tau"]).max(axis=0) - 1e-12)


def test_cli_writes_outputs(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "paper", "--duration", "0.05", "--controller", "casadi", "--out", str(out),
                 "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s == json.loads((out / "summary.json").read_text())
    npz = np.load(out / "trajectory.npz")
    for key, shape in (("eta", 6), ("nu", 6), ("tau", 6), ("q_tau", 6), ("e1", 3), ("e2", 3), ("e_v", 6)):
        assert npz[key].shape == (npz["t"].size, 3, shape)
    header = (out / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert header[0] == "t" and "eta_1_0" in header and "q_tau_3_5" in header


def test_divergence_exits_3_and_keeps_partial_results(tmp_path, capsys):
    # dt = 2e-3 is beyond the largest stable period (3.0e-4 s, sampling-period check)
    out = tmp_path / "div"
    assert main(["simulate", "paper", "--dt", "2e-3", "--duration", "5", "--controller", "casadi",
                 "--out", str(out)]) == 3
    err = capsys.readouterr().err
    assert "diverged at step" in err and "agent" in err
    s = json.loads((out / "summary.json").read_text())
    assert s["completed"] is False and s["diverged"]["t"] < 5 and 1 <= s["diverged"]["agent"] <= 3
    assert np.load(out / "trajectory.npz")["t"].size > 0


def test_interrupt_leaves_no_result(tmp_path, monkeypatch, capsys):
    def interrupt(self, fraction, t, wall):
        raise KeyboardInterrupt
    monkeypatch.setattr(cli._Progress, "__call__", interrupt)
    out = tmp_path / "int"
    assert main(["simulate", "paper", "--duration", "1", "--controller", "casadi", "--out", str(out)]) == 130
    assert not (out / "summary.json").exists() and not (out / "trajectory.npz").exists()
    assert "interrupted" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["--duration", "0"], ["--dt", "-1"], ["--integrator", "euler"],
                                  ["--controller", "python"], ["--save-every", "0"]])
def test_bad_arguments_exit_2(argv, capsys):
    assert main(["simulate", "paper", *argv]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


@needs_cc
def test_distributed_observers_in_the_loop(c_controllers):
    # observer.mode = "distributed": each agent's controller gets its own
    # estimates of eta1d and its rate (eqs. 19-22); only agent 1 is pinned.
    # With zero initial gains the estimates first fall behind the 1 m/s
    # reference (error ~2 at 3 s, as the observers alone do), then converge.
    from auvsym.scenario import ObserverSettings
    sc = load_scenario("paper").with_changes(observer=ObserverSettings("distributed", 1.0))
    ctrl, libs, _ = c_controllers
    r = simulate(sc, controllers=ctrl, controller_label="c", libraries=libs, duration=8.0, save_every=100)
    est = r.data["estimate"]  # (N, n, 9): [p_i, v_i, v_i']
    assert est.shape[1:] == (3, 9)
    ref, _ = sc.reference.evaluate(r.data["t"])
    err = np.abs(est[:, :, 0:6] - ref[:, None, 0:6]).max(axis=(1, 2))
    t = r.data["t"]
    assert err[0] > 0.9 and err[(t > 2.5) & (t < 3.5)].max() > 1.5
    assert err[t > 7.0].max() < 1e-2
    assert np.isfinite(r.data["eta"]).all()
    exact = simulate(sc.with_changes(observer=ObserverSettings("exact", 1.0)), controllers=ctrl,
                     controller_label="c", libraries=libs, duration=8.0, save_every=100)
    # the fleet still converges, later than with the exact reference
    assert r.summary.final.formation_error_max < 0.05
    assert r.summary.final.position_error_max > exact.summary.final.position_error_max


def test_cli_text_shows_the_load_and_the_jumps_and_docs_name_every_key(tmp_path, capsys):
    """The text output carries the load and V3's jumps (issue 16); every key
    of ``summary.json`` is documented in docs/summary.md."""
    out = tmp_path / "sim"
    assert main(["simulate", "paper", "--duration", "0.05", "--controller", "casadi", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    # float64: 3 coordinates x 64 bits every dt = 1e-4 s = 1.92 Mbit/s a link; the paper's graph has 4 directed links
    assert "bits per link (4 links" in text and "send-on-change" in text and "float64 1.92 Mbit/s" in text
    assert "longest hold" in text and "V3 jumps: V3 went from" in text
    summary = json.loads((out / "summary.json").read_text())
    doc = (Path(__file__).parents[1] / "docs" / "summary.md").read_text()
    keys = set(summary) | {f"{k}" for section in ("communication", "actuation", "v3_jumps", "integration")
                           for k in summary[section]}
    keys |= set(summary["communication"]["per_link"][0])
    missing = sorted(k for k in keys if f"`{k}`" not in doc)
    assert not missing, missing


def test_an_adaptive_integrator_that_gives_up_is_one_line_exit_3(tmp_path, capsys):
    # dt = 1e-3 is past the stable period: the state explodes and CVODES stops (CV_TOO_MUCH_WORK)
    assert main(["simulate", "paper-admissible", "--duration", "0.05", "--dt", "1e-3", "--integrator", "cvodes",
                 "--out", str(tmp_path / "o")]) == 3
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines[-1].startswith("auvsym: failed: the plant's integrator cvodes failed: CVode returned")
    assert "internal error" not in "\n".join(lines)


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler (Debian package gcc)")
def test_collocation_runs_in_the_compiled_chunk(tmp_path, capsys):
    # its rootfinder (fast_newton) generates C; CasADi's default newton does not, and the chunk did not build
    out = tmp_path / "o"
    assert main(["simulate", "paper-admissible", "--duration", "0.05", "--integrator", "collocation",
                 "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["integrator"] == "collocation" and summary["jit"] == "chunk" and summary["completed"]
