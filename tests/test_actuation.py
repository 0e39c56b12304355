"""Actuation in the loop (SPEC section 13): the scenario key, the actuator
layer in the simulation (against a NumPy transcription of the allocation,
lag and force, with scipy's ``lsq_linear`` as the allocation's oracle), the
run's records, and the ledger's full-actuation and certified-region."""

import json
import shutil
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import lsq_linear

from auvsym.actuation import ActuatorLayer
from auvsym.actuators import Fin, Propeller, effectiveness
from auvsym.cli import main
from auvsym.errors import ScenarioError
from auvsym.scenario import load_scenario
from auvsym.simulation import simulate
from auvsym.verification.actuation_claims import CertifiedRegion, check_certified_region, check_full_actuation
from auvsym.verification.ledger import verify

BLUEROV = "bluerov2-formation"
DATA = Path(__file__).resolve().parents[1] / "auvsym" / "data"


def _builtin(kind, name):
    return (DATA / kind / f"{name}.toml").read_text()


@pytest.fixture(scope="module")
def brov_formation():
    return load_scenario(BLUEROV)


def _with_actuation(tmp_path, base, extra):
    text = _builtin("scenarios", base)
    path = tmp_path / "s.toml"
    path.write_text(text + "\n" + extra)
    return path


# ----- the scenario key ----------------------------------------------------------

def test_the_paper_scenarios_keep_the_papers_ideal_actuation():
    for name in ("paper", "paper-admissible"):
        assert load_scenario(name).actuation.ideal


@pytest.mark.parametrize("table, key, value", [
    ('[actuation]\nmodel = "real"\n', "actuation.model", "real"),
    ('[actuation]\nmodel = "vehicle"\neps = 0\n', "actuation.eps", "0"),
    ('[actuation]\nmodel = "vehicle"\neps = 1e-320\n', "actuation.eps", "1e-320"),
    ('[actuation]\nmodel = "vehicle"\neps = 0.5\n', "actuation.eps", "0.5"),
    ('[actuation]\nmodel = "vehicle"\nweights = [1, 1, 1, 0, 1, 1]\n', "actuation.weights", "0"),
    ('[actuation]\nmodel = "vehicle"\nweights = [1e12, 1, 1, 1, 1, 1]\n', "actuation.weights", "1000000000000.0"),
    ('[actuation]\nmodel = "vehicle"\nweights = [1, 1, 1, 1, 1, -1]\n', "actuation.weights", "-1"),
    ('[actuation]\nmodel = "vehicle"\ngain = 2\n', "actuation.gain", "2"),
])
def test_a_bad_actuation_table_names_the_key_and_the_value(tmp_path, table, key, value):
    path = _with_actuation(tmp_path, "paper", table)
    with pytest.raises(ScenarioError) as err:
        load_scenario(str(path))
    text = str(err.value)
    assert key in text and value in text and str(path) in text


def test_a_vehicle_without_actuators_or_limits_cannot_be_flown(tmp_path):
    hull = (tmp_path / "bare.toml")
    text = _builtin("vehicles", "remus100")
    hull.write_text(text.split("[limits]")[0])  # remus100's hull: no [limits], no [[actuator]]
    scen = tmp_path / "s.toml"
    scen.write_text(_builtin("scenarios", "paper").replace('vehicle = "remus100"', 'vehicle = "bare.toml"')
                    + '\n[actuation]\nmodel = "vehicle"\n')
    with pytest.raises(ScenarioError) as err:
        load_scenario(str(scen))
    assert "actuation.model" in str(err.value) and "no [[actuator]] tables and no [limits]" in str(err.value)


# ----- the actuator layer against a NumPy transcription ---------------------------------

def _numpy_step(layer, nu, q, u_prev, dt):
    """Allocation (scipy's lsq_linear on the stacked regularized problem),
    lag, rate limit, clipping and force, written out independently."""
    B = np.array(effectiveness(layer.actuators, nu), dtype=float)
    lo = np.array([float(ca.DM(a.command_range(nu)[0])) for a in layer.actuators])
    hi = np.array([float(ca.DM(a.command_range(nu)[1])) for a in layer.actuators])
    W = np.diag(layer.weights)
    A = np.vstack([W @ B, np.sqrt(layer.eps) * np.eye(layer.m)])
    u_cmd = lsq_linear(A, np.r_[W @ q, np.zeros(layer.m)], bounds=(lo, hi), tol=1e-14, lsmr_tol=1e-14,
                       method="bvls").x
    T = np.array([a.time_constant for a in layer.actuators])
    u = u_prev + (1 - np.exp(-dt / T)) * (u_cmd - u_prev)
    u = np.clip(u, lo, hi)
    drag = np.zeros(6)
    U = np.hypot
    for k, a in enumerate(layer.actuators):
        if isinstance(a, Fin):  # Fossen: -1/2 rho U^2 A C_L delta^2 in surge
            v = float(np.dot(a.direction, nu[0:3]))
            drag[0] -= 0.5 * a.density * U(nu[0], v) ** 2 * a.area * a.lift_coefficient * u[k] ** 2
    return u_cmd, u, B @ u + drag


@pytest.mark.parametrize("vehicle, nu", [("bluerov2-heavy", np.zeros(6)), ("bluerov2-heavy", [0.3, -0.1, 0.05, 0, 0, 0.1]),
                                         ("remus100", [2.5, 0.1, -0.05, 0, 0, 0]), ("remus100", [1.0, 0, 0, 0, 0, 0])])
@pytest.mark.parametrize("q", [[20.0, -15.0, 10.0, 2.0, -1.0, 3.0], [400.0, 300.0, -250.0, 50.0, 40.0, -30.0]])
def test_the_actuator_step_is_allocation_lag_and_force_as_written_out(vehicle, nu, q):
    scen = load_scenario("paper")
    model = load_scenario(BLUEROV).agents[0].model if vehicle == "bluerov2-heavy" else scen.agents[0].model
    layer = ActuatorLayer(model, scen.actuation)
    nu, q = np.asarray(nu, dtype=float), np.asarray(q, dtype=float)
    rng = np.random.default_rng(3)
    lo, hi = (np.array(v, dtype=float).reshape(-1) for v in layer.ranges(ca.DM(nu)))
    u_prev = lo + (hi - lo) * rng.random(layer.m)
    dt = 0.01
    f = layer.step_function(dt, layer.m + 2)
    force, u_cmd, u, residual, saturated, converged = (np.array(v, dtype=float).reshape(-1)
                                                       for v in f(nu, q, np.r_[u_prev, 0, 0]))
    ref_cmd, ref_u, ref_force = _numpy_step(layer, nu, q, u_prev, dt)
    scale = np.abs(hi - lo).max()
    assert converged == 1
    assert np.abs(u_cmd[:layer.m] - ref_cmd).max() <= 1e-8 * scale
    assert np.abs(u[:layer.m] - ref_u).max() <= 1e-8 * scale
    assert np.abs(force - ref_force).max() <= 1e-7 * (1 + np.abs(ref_force).max())
    assert np.all(u[layer.m:] == 0) and np.all(u_cmd[layer.m:] == 0)
    B = np.array(effectiveness(layer.actuators, nu), dtype=float)
    assert residual == pytest.approx(np.linalg.norm(B @ u_cmd[:layer.m] - q), rel=1e-9, abs=1e-12)
    at_limit = (u_cmd[:layer.m] <= lo) | (u_cmd[:layer.m] >= hi)
    assert np.array_equal(saturated[:layer.m].astype(bool), at_limit)


def test_a_rate_limit_bounds_the_change_per_period():
    from auvsym.actuators import Thruster
    import dataclasses
    model = load_scenario(BLUEROV).agents[0].model
    limited = dataclasses.replace(model, actuators=tuple(dataclasses.replace(a, rate_limit=100.0)
                                                        for a in model.actuators))
    layer = ActuatorLayer(limited, load_scenario("paper").actuation)
    f = layer.step_function(0.01, layer.m)
    u = np.array(f(np.zeros(6), [200, 0, 0, 0, 0, 0], np.zeros(layer.m))[2]).reshape(-1)
    assert np.abs(u).max() == pytest.approx(1.0)  # 100 N/s over 0.01 s
    assert isinstance(limited.actuators[0], Thruster)


# ----- in the loop ---------------------------------------------------------------------

def _limits_along(model, nu):
    """(N, m) lower and upper limits of the vehicle's actuators at each velocity of `nu` (N, 6)."""
    lo = np.zeros((len(nu), len(model.flown_actuators)))
    hi = np.zeros_like(lo)
    for k, a in enumerate(model.flown_actuators):
        for j, v in enumerate(nu):
            r = a.command_range(ca.DM(v))
            lo[j, k], hi[j, k] = float(ca.DM(r[0])), float(ca.DM(r[1]))
    return lo, hi


@pytest.fixture(scope="module")
def remus_vehicle_run(tmp_path_factory):
    path = tmp_path_factory.mktemp("remus") / "s.toml"
    path.write_text(_builtin("scenarios", "paper-admissible").replace(
        'name = "paper-admissible"', 'name = "remus-vehicle"') + '\n[actuation]\nmodel = "vehicle"\n')
    sc = load_scenario(str(path))
    return sc, simulate(sc, duration=0.5, dt=1e-3, save_every=1)


def test_no_actuator_ever_exceeds_its_limit_on_the_trajectory(remus_vehicle_run):
    sc, res = remus_vehicle_run
    d = res.data
    for i, agent in enumerate(sc.agents):
        lo, hi = _limits_along(agent.model, d["nu"][:, i, :])
        m = lo.shape[1]
        for key in ("u_cmd", "u"):
            assert np.all(d[key][:, i, :m] >= lo - 1e-12) and np.all(d[key][:, i, :m] <= hi + 1e-12), key
    # the paper's law asks for far more than REMUS 100 has: its actuators saturate, and the summary says so
    agents = res.summary.actuators["agents"]
    assert all(a["saturated_fraction"] > 0.5 for ag in agents for a in ag["actuators"])
    assert np.array_equal(d["saturated"][:, :, :3].astype(bool),
                          (d["u_cmd"][:, :, :3] <= np.stack([_limits_along(a.model, d["nu"][:, i])[0]
                                                             for i, a in enumerate(sc.agents)], 1))
                          | (d["u_cmd"][:, :, :3] >= np.stack([_limits_along(a.model, d["nu"][:, i])[1]
                                                               for i, a in enumerate(sc.agents)], 1)))


def test_the_applied_force_is_the_actuators_force_and_the_residual_what_they_miss(remus_vehicle_run):
    sc, res = remus_vehicle_run
    d = res.data
    model = sc.agents[0].model
    for j in (0, 100, 400):
        nu, u = d["nu"][j, 0], d["u"][j, 0, :3]
        B = np.array(effectiveness(model.flown_actuators, nu), dtype=float)
        assert np.allclose(d["force"][j, 0], B @ u + _fin_drag(model, nu, u), rtol=1e-9, atol=1e-9)
        residual = np.linalg.norm(B @ d["u_cmd"][j, 0, :3] - d["q_tau"][j, 0])
        assert d["residual"][j, 0, 0] == pytest.approx(residual, rel=1e-9)
    assert res.summary.actuators["agents"][0]["residual_max"] >= d["residual"][:, 0, 0].max() * (1 - 1e-12)


def _fin_drag(model, nu, u):
    out = np.zeros(6)
    for k, a in enumerate(model.flown_actuators):
        if isinstance(a, Fin):
            v = float(np.dot(a.direction, nu[0:3]))
            out[0] -= 0.5 * a.density * (nu[0] ** 2 + v ** 2) * a.area * a.lift_coefficient * u[k] ** 2
        assert isinstance(a, (Fin, Propeller))
    return out


def test_a_lag_of_one_time_constant_reaches_63_percent_of_a_held_command(tmp_path):
    """A thruster's state under a held command follows 1 - exp(-t/T) (closed form)."""
    sc = load_scenario(BLUEROV)
    layer = ActuatorLayer(sc.agents[0].model, sc.actuation)
    T = layer.actuators[0].time_constant
    dt = T / 50
    f = layer.step_function(dt, layer.m)
    u = np.zeros(layer.m)
    q = [10.0, 0, 0, 0, 0, 0]
    target = np.array(f(np.zeros(6), q, u)[1]).reshape(-1)
    for _ in range(50):
        u = np.array(f(np.zeros(6), q, u)[2]).reshape(-1)
    assert np.allclose(u, target * (1 - np.exp(-1.0)), rtol=1e-12, atol=1e-12)


def test_simulate_text_and_summary_name_the_actuation_model(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["simulate", "paper", "--duration", "0.002", "--controller", "casadi", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "actuators: ideal actuation, the paper's assumption" in text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["actuators"]["model"] == "ideal"


# ----- the ledger --------------------------------------------------------------------

def test_full_actuation_fails_on_remus100_and_holds_on_bluerov2(tmp_path, brov_formation):
    path = _with_actuation(tmp_path, "paper", '[actuation]\nmodel = "vehicle"\n')
    remus = check_full_actuation(load_scenario(str(path)))
    assert remus.verdict == "fails" and "rank 1 at nu = [0.0, 0.0, 0.0" in remus.detail
    assert remus.counterexample["singular_values"].size == 3
    brov = check_full_actuation(brov_formation)
    assert brov.verdict == "holds" and "rank 6" in brov.detail
    sv = brov.counterexample["singular_values"]
    B = np.array(effectiveness(brov_formation.agents[0].model.actuators, np.zeros(6)), dtype=float)
    assert np.allclose(sv, np.linalg.svd(B, compute_uv=False), rtol=1e-12)


def test_the_actuation_checks_do_not_apply_under_ideal_actuation():
    sc = load_scenario("paper")
    assert check_full_actuation(sc).verdict == "n/a"
    assert [c.verdict for c in check_certified_region(sc, None, {}, None, 10, 1)] == ["n/a", "n/a"]


@pytest.fixture(scope="module")
def brov_ledger(brov_formation):
    return verify(brov_formation, samples=4000, falsify=4)


@pytest.mark.slow
def test_the_bluerov2_formation_is_certified_and_starts_inside(brov_ledger):
    region, start = brov_ledger["certified-region"], brov_ledger["certified-start"]
    assert brov_ledger["full-actuation"].verdict == "holds"
    assert region.verdict == "holds" and start.verdict == "holds", (region.detail, start.detail)
    # admissible: nothing blocks; P3 fails (zero linear sway, roll and yaw damping at rest), a
    # finding that Theorem 1 does not use (verification/ledger.py, ADMISSIBILITY)
    assert brov_ledger.blocking == [] and brov_ledger.exit_code == 0
    assert brov_ledger["P3"].verdict == "fails" and brov_ledger["P3"].counterexample["lambda_min"] <= 0


@pytest.mark.slow
def test_verify_bluerov2_formation_exits_0_at_the_default_budget(capsys):
    """The issue's acceptance as a user runs it: ``auvsym verify bluerov2-formation --json``."""
    assert main(["verify", "bluerov2-formation", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    verdicts = {c["id"]: c["verdict"] for c in out["checks"]}
    assert out["admissible"] is True
    assert {k: verdicts[k] for k in ("full-actuation", "certified-region", "certified-start", "P3")} == {
        "full-actuation": "holds", "certified-region": "holds", "certified-start": "holds", "P3": "fails"}


def _c_star(ledger):
    return float(ledger["certified-region"].counterexample["c_star"])


@pytest.mark.slow
def test_states_inside_the_certified_region_are_realized_by_an_independent_allocation(brov_ledger, brov_formation):
    """10^4 states with gauge <= c*: the law's command (each quantizer error at
    a random point or a corner of its bound) allocated by scipy's lsq_linear
    within the T200 limits leaves every thruster off its limits and the force exact."""
    c_star = _c_star(brov_ledger)
    region = CertifiedRegion(brov_formation)
    pts = region.samples(np.random.default_rng(11), c_star, 10_000)
    p = region.parts
    layer = region.layers[brov_formation.agents[0].model.digest]
    n = brov_formation.n
    # tau_q of each agent as the check forms it, then allocated by scipy
    tq = ca.Function("tq", [p["z"]], [p["tau_q"]]).map(len(pts), "thread", 2)
    taus = np.array(tq(pts.T)).T.reshape(len(pts), n, 6)
    B = np.array(layer.B(ca.DM.zeros(6)), dtype=float)
    lo, hi = (np.array(v, dtype=float).reshape(-1) for v in layer.ranges(ca.DM.zeros(6)))
    A = np.vstack([B, np.sqrt(layer.eps) * np.eye(layer.m)])
    worst = np.inf
    for k in range(0, len(pts), 97):  # lsq_linear is slow: every 97th sample, ~100 of them
        for i in range(n):
            u = lsq_linear(A, np.r_[taus[k, i], np.zeros(layer.m)], bounds=(lo, hi), method="bvls").x
            worst = min(worst, np.min(hi - u), np.min(u - lo))
    assert worst > 0
    g, m = region.evaluate(pts)
    assert np.all(g <= c_star * (1 + 1e-12)) and np.all(m.min(axis=1) > 0)


@pytest.mark.slow
def test_the_boundary_point_just_outside_c_star_saturates(brov_ledger, brov_formation):
    region = CertifiedRegion(brov_formation)
    z = np.array(brov_ledger["certified-region"].counterexample["z"], dtype=float)
    c_star = _c_star(brov_ledger)
    g0, _ = region.evaluate(z[None])
    assert g0[0] == pytest.approx(c_star, rel=1e-9)
    out = z.copy()
    out[:12 * brov_formation.n] *= np.sqrt(1 + 1e-3)
    g, m = region.evaluate(out[None])
    assert g[0] == pytest.approx(c_star * (1 + 1e-3), rel=1e-9) and m.min() < 0


@pytest.mark.slow
def test_the_bluerov2_formation_flies_its_whole_run_without_saturating(brov_formation):
    res = simulate(brov_formation, save_every=20)
    assert res.completed
    assert np.all(res.data["saturated"] == 0)
    for agent in res.summary.actuators["agents"]:
        assert all(a["saturated_fraction"] == 0 for a in agent["actuators"]) and agent["unconverged_steps"] == 0
    lo, hi = _limits_along(brov_formation.agents[0].model, np.zeros((1, 6)))
    assert np.all(res.data["u_cmd"] > lo) and np.all(res.data["u_cmd"] < hi)


# ----- the exported controller's allocation (C API, test bench, manifest) ----------------

needs_cc = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler (cc) on PATH")


@pytest.fixture(scope="module", params=["bluerov2-formation", "remus-vehicle"])
def exported(request, tmp_path_factory):
    from auvsym.codegen import compile_shared, generate
    tmp = tmp_path_factory.mktemp("export")
    if request.param == "remus-vehicle":
        path = tmp / "s.toml"
        path.write_text(_builtin("scenarios", "paper-admissible") + '\n[actuation]\nmodel = "vehicle"\n')
        sc = load_scenario(str(path))
    else:
        sc = load_scenario(request.param)
    gen = generate(sc, 0, tmp / "code")
    so = compile_shared(gen) if shutil.which("cc") else None
    return sc, gen, so


def test_the_manifest_lists_the_actuators_in_order_with_their_limits(exported):
    sc, gen, _ = exported
    act = gen.manifest["actuation"]
    model = sc.agents[0].model
    assert act["model"] == "vehicle" and [a["name"] for a in act["actuators"]] == [a.name for a in model.actuators]
    assert act["allocation"]["api"] == "auvsym_controller_allocate"
    for entry, a in zip(act["actuators"], model.actuators):
        assert entry["type"] == a.kind and entry["time_constant_s"] == a.time_constant
        if a.kind == "thruster":
            assert entry["range"] == f"[{a.thrust[0]!r}, {a.thrust[1]!r}]"
        elif a.kind == "fin":
            assert entry["range"] == f"[{-a.angle_max!r}, {a.angle_max!r}]"
    header = gen.files["api_h"].read_text()
    assert f"#define AUVSYM_CONTROLLER_N_ACTUATORS {len(model.actuators)}" in header


def test_an_ideal_scenario_exports_no_allocation(tmp_path):
    from auvsym.codegen import generate
    gen = generate(load_scenario("paper"), 0, tmp_path / "code")
    assert gen.allocation is None and gen.manifest["actuation"]["model"] == "ideal"
    assert "allocate" not in gen.files["api_h"].read_text()


@needs_cc
def test_the_exported_allocation_in_c_equals_the_vm_bit_for_bit(exported):
    sc, gen, so = exported
    rng = np.random.default_rng(7)
    n = 10_000
    nu = rng.normal(size=(6, n)) * np.array([1.5, 0.5, 0.5, 0.3, 0.3, 0.3])[:, None]
    tau = rng.normal(size=(6, n)) * np.array([60, 40, 40, 10, 10, 10.0])[:, None] * rng.uniform(0, 2, n)
    c = ca.external("auvsym_controller_allocation", str(so))
    vm, via_c = gen.allocation.map(n)(nu, tau), c.map(n)(nu, tau)
    assert 0.05 < np.mean(np.array(vm[2]).max(axis=0)) < 1  # saturating and unsaturated calls both
    for a, b in zip(vm, via_c):
        assert np.array_equal(np.array(a), np.array(b))


@needs_cc
def test_the_test_bench_allocates_each_rows_command(exported, tmp_path):
    """The C test bench, no Python: its allocation columns equal the VM's
    allocation of the VM controller's tau."""
    import csv
    import subprocess
    sc, gen, _ = exported
    subprocess.run(["make", "-s", "-C", str(gen.out_dir)], check=True, capture_output=True)
    rng = np.random.default_rng(5)
    rows = []
    for _ in range(50):
        eta = np.r_[rng.normal(size=3), rng.normal(size=3) * 0.2]
        nu = rng.normal(size=6) * 0.3
        rows.append(np.r_[eta, nu, rng.normal(size=6) * 0.1, rng.normal(size=9), np.zeros(9), np.zeros(3),
                          sc.gains_vector()])
    path = tmp_path / "in.csv"
    path.write_text("\n".join(",".join(repr(float(v)) for v in r) for r in rows) + "\n")
    run = subprocess.run([str(gen.out_dir / "auvsym_controller_testbench"), str(path)], capture_output=True, text=True)
    table = list(csv.DictReader(run.stdout.splitlines()))
    names = [a.name for a in sc.agents[0].model.actuators]
    for r, out in zip(rows, table):
        tau = np.array(gen.function(*np.split(r, np.cumsum([6, 6, 3, 3, 9, 9, 3]))[:8])[0]).reshape(-1)
        u, applied, sat, res, conv = (np.array(v).reshape(-1) for v in gen.allocation(r[6:12], tau))
        assert [float(out[f"u_{k}"]) for k in names] == u.tolist()
        assert [float(out[f"tau_applied_{k}"]) for k in range(6)] == applied.tolist()
        assert [float(out[f"saturated_{k}"]) for k in names] == sat.tolist()
        assert float(out["residual"]) == res[0] and int(out["allocation_status"]) == (0 if conv[0] == 1 else 7)


@needs_cc
def test_the_exported_allocation_has_no_heap(exported):
    import re
    import subprocess
    _, gen, so = exported
    for role in ("c", "api_c"):
        assert not re.search(r"\b(malloc|calloc|realloc|free)\s*\(", gen.files[role].read_text()), role
    undefined = subprocess.run(["nm", "-u", str(so)], capture_output=True, text=True, check=True).stdout
    assert not re.search(r"\b(malloc|calloc|realloc|free)\b", undefined), undefined


@pytest.mark.slow
def test_a_sweep_row_carries_the_actuators_columns(tmp_path, capsys):
    import csv
    assert main(["sweep", BLUEROV, "--set", "actuation.eps=1e-6,1e-3", "--duration", "0.5", "--workers", "1",
                 "--out", str(tmp_path / "s"), "--json"]) == 0
    rows = list(csv.DictReader((tmp_path / "s" / "points.csv").read_text().splitlines()))
    assert len(rows) == 2 and all(r["status"] == "ok" for r in rows)
    residual = {float(r["actuation.eps"]): float(r["allocation_residual_max"]) for r in rows}
    assert all(float(r["saturated_fraction_max"]) == 0.0 for r in rows)
    assert residual[1e-3] > residual[1e-6] > 0  # the eps bias grows with eps


# ----- certified-region against a closed form -------------------------------------------

SPHERE = """name = "sphere"
mass = {m}
inertia = [{I}, {I}, {I}]
r_g = [0.0, 0.0, 0.0]
r_b = [0.0, 0.0, 0.0]
weight = 100.0
buoyancy = 100.0
added_mass = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
linear_damping = [{d}, {d}, {d}, {d}, {d}, {d}]
quadratic_damping = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
[limits]
force = [{L}, 1e6, 1e6]
moment = [1e6, 1e6, 1e6]
speed = 1.0
"""

ALONE = """name = "alone"
[[agent]]
vehicle = "sphere.toml"
eta0 = [0, 0, 0, 0, 0, 0]
offset = [0, 0, 0]
[gains]
k_e1 = {k_e1}
k_e2 = 1.0
k_ev = {k_ev}
[quantizer.measurement]
kind = "none"
[quantizer.input]
kind = "none"
[reference]
position = ["0", "0", "0"]
attitude = ["0", "0", "0"]
[simulation]
duration = 1.0
dt = 0.001
[actuation]
model = "vehicle"
eps = 1e-12
"""


def _closed_form_c_star(m, I, d, k_e1, k_ev, L):
    """c* of one vehicle ``M = diag(m, m, m, I, I, I)``, ``g = 0``, linear
    damping ``d``, at rest on a fixed reference, quantizers off, only surge
    limited (|X| <= L), linearized at zero error (derived by hand):
    ``alpha_v1 = -k_e1 e1`` (18), ``alpha_dot_v1 = -k_e1 nu1``, ``C(nu) nu`` is
    second order, so ``X = a e1_x + b e_vx`` with ``a = m k_e1^2 - d k_e1``,
    ``b = d - m k_e1 - k_ev``. On ``Omega(c)``, ``|e1| <= sqrt(2 c / w)``
    (``w = min(m, I) k_e1^2``) and ``|e_vx| <= sqrt(2 c / m)``, independently:
    ``max |X| = (|a| / sqrt(w) + |b| / sqrt(m)) sqrt(2 c)``, which is L at
    ``c* = L^2 / (2 (|a| / sqrt(w) + |b| / sqrt(m))^2)``."""
    a, b = m * k_e1 ** 2 - d * k_e1, d - m * k_e1 - k_ev
    w = min(m, I) * k_e1 ** 2
    return L ** 2 / (2 * (abs(a) / np.sqrt(w) + abs(b) / np.sqrt(m)) ** 2)


@pytest.mark.parametrize("L", [1e-1, 1e-2, 1e-3])
def test_c_star_of_a_hand_built_vehicle_is_its_closed_form(tmp_path, L):
    """The optimizer's c* against the closed form. The linearization drops
    terms of second order in the errors (|error| <= 2e-2 at L = 0.1), whose
    relative size is below 1e-5 here; 1e-4 leaves room for the optimizer's
    tolerance on the boundary (bisected to 1e-12 relative)."""
    m, I, d, k_e1, k_ev = 10.0, 2.0, 3.0, 0.5, 4.0
    (tmp_path / "sphere.toml").write_text(SPHERE.format(m=m, I=I, d=d, L=L))
    (tmp_path / "alone.toml").write_text(ALONE.format(k_e1=k_e1, k_ev=k_ev))
    sc = load_scenario(str(tmp_path / "alone.toml"))
    region = CertifiedRegion(sc)
    c_star, z, which, _ = region.minimize(np.random.default_rng(1), 4, 2000)
    expected = _closed_form_c_star(m, I, d, k_e1, k_ev, L)
    assert region.describe(which)[1] == "X_surrogate"
    assert abs(c_star / expected - 1) <= 1e-4, (c_star, expected)


@pytest.mark.slow
def test_a_run_started_at_99_percent_of_c_star_never_saturates(brov_ledger, brov_formation):
    """The scenario's start, its formation errors scaled so that the gauge
    is 0.99 c* (V1 and Vn are quadratic in them), on the slow manifold
    (nu0 = alpha(x0)): its 60 s run never drives a thruster to a limit."""
    import casadi as ca
    from auvsym.closed_loop import FleetClosedLoop
    c_star = _c_star(brov_ledger)
    region = CertifiedRegion(brov_formation)
    loop = FleetClosedLoop(brov_formation)
    x0 = loop.initial_state.reshape(-1, 12).copy()
    slots = np.array([a.offset for a in brov_formation.agents])  # the reference is at the origin at t = 0
    e1 = x0[:, 0:3] - slots
    g0 = region.gauge_of(loop.initial_state)[0]
    x0[:, 0:3] = slots + e1 * np.sqrt(0.99 * c_star / g0)
    x, t = loop.x, loop.t
    c, _ = loop.consensus(loop.errors(x, t)[0])
    alpha = ca.Function("alpha", [x, t], [ca.vertcat(*loop.paper_alpha(x, t, c))])
    x0[:, 6:12] = np.array(alpha(x0.reshape(-1), 0.0)).reshape(-1, 6)
    g, V3, Vn = region.gauge_of(x0.reshape(-1))
    assert g == pytest.approx(0.99 * c_star, rel=1e-6)  # the scenario's own e_v(0) ~ 1e-7 is not scaled
    res = simulate(brov_formation, x0=x0.reshape(-1), save_every=20)
    assert res.completed and np.all(res.data["saturated"] == 0)
    assert all(a["saturated_fraction"] == 0 for agent in res.summary.actuators["agents"] for a in agent["actuators"])


@needs_cc
def test_the_loop_flies_the_exported_c_allocation_and_it_gives_the_same_run(brov_formation):
    from auvsym import runs
    compiled = runs.compile_controllers(brov_formation)
    assert set(compiled.allocations) == {a.model.digest for a in brov_formation.agents}
    common = dict(controllers=list(compiled.functions), libraries=list(compiled.libraries), controller_label="c",
                  duration=0.5, save_every=1)
    with_c = simulate(brov_formation, allocations=compiled.allocations, **common)
    with_vm = simulate(brov_formation, jit=False, **common)
    assert with_c.summary.actuators["allocation"] == "c" and with_vm.summary.actuators["allocation"] == "casadi"
    for key in ("u_cmd", "u", "force", "nu", "residual"):
        assert np.array_equal(with_c.data[key], with_vm.data[key]), key


def test_an_allocation_that_is_not_finite_is_divergence_never_a_quiet_run(brov_formation):
    """Weights a file may not give (validation refuses them) make the
    factorization NaN; a Scenario built in Python skips that validation, and
    the run then diverges at step 0 naming the allocation, instead of
    flying clipped NaN commands and reporting no saturation."""
    import dataclasses
    from auvsym.scenario import ActuationSettings
    from auvsym.simulation import DivergenceError
    bad = dataclasses.replace(brov_formation, actuation=ActuationSettings("vehicle", (1e12, 1, 1, 1, 1, 1), 1e-6))
    with pytest.raises(DivergenceError) as err:
        simulate(bad, duration=0.05)
    d = err.value.result.summary.diverged
    assert d.t == 0.0 and d.agent == 1 and "allocation" in d.what
