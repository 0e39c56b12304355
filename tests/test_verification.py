"""Issue 3: the claims ledger -- verdicts on the built-in scenarios, and every
check shown able to fail on a deliberately broken input."""

import dataclasses
import json
import types

import casadi as ca
import numpy as np
import pytest

from auvsym import app
from auvsym.cli import main
from auvsym.closed_loop import FleetClosedLoop
from auvsym.control_law import controller_function, controller_symbols, virtual_control, INPUTS, OUTPUTS
from auvsym.quantizers import hysteresis_step, log_quantize
from auvsym.scenario import InputQuantizer, MeasurementQuantizer, SimulationSettings, load_scenario
from auvsym.verification import control_claims, properties, quantizer_claims, theorem1
from auvsym.verification.lyapunov import FleetLyapunov, lyapunov_checks
from auvsym.verification.sampled_check import LYAPUNOV_RTOL
from auvsym.verification.sampling_period import SampledLinearization, check_sampling_period

# its module fixtures are computed once: every test of the module on one xdist worker
pytestmark = pytest.mark.xdist_group("verification")

N = 3000  # samples for the break tests: enough to hit each failure many times


@pytest.fixture(scope="module")
def paper_json(capsys_module):
    return capsys_module("paper")


@pytest.fixture(scope="module")
def capsys_module():
    import contextlib
    import io
    cache = {}

    def run(name):
        if name not in cache:
            out, err = io.StringIO(), io.StringIO()
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                code = main(["verify", name, "--json"])
            cache[name] = (code, json.loads(out.getvalue()))
        return cache[name]
    return run


def by_id(ledger_json):
    return {c["id"]: c for c in ledger_json["checks"]}


def test_paper_verdicts(paper_json):
    code, d = paper_json
    assert code == 1
    assert d["admissible"] is False
    assert d["lambda_2"] == pytest.approx(1) and d["lambda_max"] == pytest.approx(3)
    assert d["sigma_max"] == pytest.approx(0.5) and d["sigma_max_literal"] == pytest.approx(1 / 6)
    checks = by_id(d)
    for cid in ("P2-printed", "eq8-printed"):
        assert checks[cid]["holds"] is False and checks[cid]["counterexample"]
        assert checks[cid]["violations"] > 0
    for cid in ("P1", "P2", "P3", "log-sector", "lemma1", "eq45", "tau-unique", "tau-residual"):
        assert checks[cid]["holds"] is True, (cid, checks[cid]["detail"])
    assert checks["eq28"]["holds"] is False and checks["eq28-literal"]["holds"] is False


def test_paper_json_has_spec_fields(paper_json):
    _, d = paper_json
    for key in ("scenario", "admissible", "lambda_2", "lambda_max", "sigma", "sigma_max",
                "sigma_max_literal", "delta", "l", "beta", "kappa", "bounds", "checks"):
        assert key in d
    for c in d["checks"]:
        assert {"id", "holds", "samples", "violations", "worst", "detail"} <= set(c)
    assert {c["id"] for c in d["checks"]} >= {"P1", "P2-printed", "P2", "P3", "eq8-printed", "log-sector",
                                              "lemma1", "eq45", "eq28", "eq28-literal", "tau-unique",
                                              "tau-residual", "eq30", "eq34", "eq54", "remark4",
                                              "sampling-period", "node-V"}


def test_admissible_scenario(capsys_module):
    code, d = capsys_module("paper-admissible")
    assert d["admissible"] is True and d["sigma"] == 0.4
    assert d["l"] == pytest.approx(-0.3) and d["bounds_applicable"] is True
    assert d["bounds"]["e_cc"] == pytest.approx(np.sqrt(2 * d["kappa"] / d["beta"]))
    # findings (eq30 among them) are shown, not counted: exit 0 iff nothing blocks
    # (regression pin: copied from auvsym's output, not an independent oracle: that eq30 fails here)
    assert code == 0 and d["blocking"] == [] and "eq30" in d["failed"]


#: Every verdict of the two built-in scenarios at the default budget and seed
#: (issue 15). paper-admissible differs from paper in eq28 and eq54 only.
#: Regression pin: copied from auvsym's output, not an independent oracle (the
#: sampled verdicts, eq30, eq54, remark4, ..., are what the code found; the
#: tests that drive each check both ways are the evidence that it can decide).
PINNED = {
    "P1": "holds", "P2-printed": "fails", "P2": "holds", "P3": "holds", "eq8-printed": "fails",
    "log-sector": "holds", "lemma1": "holds", "eq45": "holds", "eq28": "fails", "eq28-literal": "fails",
    "tau-unique": "holds", "tau-residual": "holds", "eq30": "fails", "eq34": "holds", "eq54": "fails",
    "eq54-repaired": "n/a",
    "eq66-printed": "n/a", "eq66": "n/a", "eq73": "n/a", "node-V": "holds", "remark4": "fails", "sampling-period": "holds",
    "full-actuation": "n/a", "certified-region": "n/a", "certified-start": "n/a",  # the paper's ideal actuation
    "link-margin": "n/a",  # the paper's ideal link
    "float32-robust": "n/a",  # measured only with --precision single (tests/test_embedded.py)
}


@pytest.mark.parametrize("name", ["paper", "paper-admissible"])
def test_every_headline_verdict_is_pinned(capsys_module, name):
    code, d = capsys_module(name)
    expected = dict(PINNED, **({"eq28": "holds", "eq54": "holds", "eq54-repaired": "holds"}
                               if name == "paper-admissible" else {}))
    assert {c["id"]: c["verdict"] for c in d["checks"]} == expected
    assert d["blocking"] == ([] if name == "paper-admissible" else ["eq28", "eq54"])
    assert code == (0 if name == "paper-admissible" else 1)
    assert d["falsify_starts"] == 8 and d["controller"] == {"source": "paper"}


def test_the_optimizer_goes_at_least_as_far_as_the_samples(capsys_module):
    # paper: a violation of eq54 at least as large; paper-admissible: a closest
    # approach at least as close; both reported with the optimizer's point
    # (which one violates: regression pin: copied from auvsym's output, not an independent oracle)
    for name, violates in (("paper", True), ("paper-admissible", False)):
        eq54 = by_id(capsys_module(name)[1])["eq54"]
        f = eq54["falsification"]
        assert f["violates"] is violates and f["best_margin"] <= eq54["worst"], (name, f, eq54["worst"])
        assert f["runs"] >= f["starts"] == 8 and set(f["point"]) >= {"e1", "e2", "e_v", "t", "margin"}
        if violates:
            assert f["best_margin"] < 0 and eq54["counterexample"]["margin"] < 0
        else:
            assert 0 < f["best_margin"] and eq54["violations"] == 0


def test_the_sampler_visits_the_consensus_manifold_with_or_without_quantizer(paper):
    from auvsym.verification.samplers import BOX_POSITION, fleet_samples
    for sc in (paper, unquantized(paper)):
        s = fleet_samples(np.random.default_rng(1), sc, 5000)
        rows = s["family"] == "consensus"
        assert 0.15 < rows.mean() < 0.25 and s["aim"][rows].mean() > 0.3
        e1 = s["e1"][rows].reshape(-1, sc.n, 3)
        common = e1.mean(axis=1, keepdims=True)
        spread = np.linalg.norm(e1 - common, axis=2).max(axis=1) / np.linalg.norm(common[:, 0], axis=1)
        assert spread.max() <= 0.2 and (spread == 0).mean() > 0.1   # every agent near the same error
        mags = np.linalg.norm(common[:, 0], axis=1)
        assert mags.min() < 1e-3 and mags.max() > 10 and np.linalg.norm(e1, axis=2).max() <= BOX_POSITION


def disturbed():
    from auvsym.scenario import Disturbance
    sc = load_scenario("paper-admissible")
    return sc.with_changes(disturbance=Disturbance((2.0, 1.0, 0.5, 0.0, 0.1, 0.1), (0.5, 0.5, 0.5, 0.05, 0.05, 0.05),
                                                   0.0, 1))


def test_eq73_holds_with_the_disturbance_and_fails_without_its_terms():
    sc = disturbed()
    th = theorem1(sc)
    d = th.disturbance
    assert d["d_bar"] == pytest.approx(np.linalg.norm([2, 1, 0.5, 0, 0.1, 0.1]) + np.linalg.norm([0.5] * 3 + [0.05] * 3))
    assert d["kappa_d"] == pytest.approx(th.kappa + sc.n * d["d_bar"] ** 2 / (2 * d["chi"]))
    ok = next(c for c in lyapunov_checks(sc, th, rng(), N, falsify=1) if c.id == "eq73")
    assert ok.id == "eq73" and ok.verdict == "holds" and ok.falsification["runs"] > 0, ok.detail
    # with kappa_d = 0 the worst disturbance d_bar |e_v| beats -k_ev |e_v|^2 near e_v = 0
    wrong = dataclasses.replace(th, disturbance=dict(d, kappa_d=0.0))
    bad = next(c for c in lyapunov_checks(sc, wrong, rng(), N) if c.id == "eq73")
    assert bad.verdict == "fails" and bad.violations > 0


def distributed(name):
    from auvsym.scenario import ObserverSettings
    return load_scenario(name).with_changes(observer=ObserverSettings("distributed", 1.0))


@pytest.mark.parametrize("name, printed", [("paper", "fails"),
                                           pytest.param("paper-admissible", "holds", marks=pytest.mark.slow)])
def test_eq66_holds_corrected_and_the_printed_one_fails_on_paper(name, printed):
    from auvsym.verification.observer_bound import observer_checks
    from auvsym.verification.samplers import fleet_samples
    from auvsym.verification.lyapunov import FleetLyapunov
    led = app.verify(distributed(name), falsify=0)  # the default samples and seed
    p, c = led["eq66-printed"], led["eq66"]
    assert c.verdict == "holds" and p.verdict == printed, (p.detail, c.detail)
    # every violation is an aimed sample: the cross term, short of lambda_max(L)
    # (regression pin: copied from auvsym's output, not an independent oracle)
    if printed == "fails":
        assert p.counterexample["lhs"] > p.counterexample["rhs"]
        assert f"{p.violations} of 10000 samples violate it ({p.violations} with Delta_o aimed" in p.detail
    # and the corrected bound fails with inflated constants (as eq54 does): the check can fail
    sc = distributed(name)
    wrong = theorem1(sc, beta=100 * theorem1(sc).beta, kappa=0.0)
    bad = observer_checks(FleetLyapunov(sc, wrong), rng(), fleet_samples(rng(), sc, N))[1]
    assert bad.verdict == "fails" and bad.violations > 0


def test_absolute_and_relative_worst_margins_come_from_their_own_samples():
    from auvsym.verification.sampled_check import verdict
    lhs = np.array([0.0, 0.0, 0.0])
    rhs = np.array([5.0, 0.1, 1.0])       # smallest absolute margin: sample 1
    scale = np.array([1e3, 1.0, 1.0])     # smallest relative margin: sample 0 (5e-3)
    samples = {"t": np.zeros(3), "e1": np.zeros((3, 3)), "e2": np.zeros((3, 3)), "e_v": np.zeros((3, 6))}
    r = verdict("x", "claim", "paper", lhs, rhs, scale, samples, {"x": np.zeros((3, 12))}, lambda b, k: "")
    assert r.worst == pytest.approx(0.1) and r.worst_relative == pytest.approx(5e-3) and r.holds


def test_checks_that_do_not_apply_say_n_a_and_do_not_count(paper):
    sc = unquantized(paper).with_changes(gains=dataclasses.replace(paper.gains, k_e1=2.0))
    led = app.verify(sc, samples=300, falsify=0)
    na = {c.id for c in led.checks if c.verdict == "n/a"}
    assert na == {"eq8-printed", "log-sector", "lemma1", "remark4", "eq73", "eq66-printed", "eq66", "full-actuation",
                  "certified-region", "certified-start", "link-margin", "float32-robust"}
    for cid in na:
        assert "not applicable" in led[cid].detail and led[cid].to_json()["verdict"] == "n/a"
    assert "n/a" in led.table()
    assert not set(na) & {c.id for c in led.failed + led.blocking}


def test_a_user_controller_makes_tau_residual_n_a(paper, tmp_path):
    path = tmp_path / "law.casadi"
    controller_function(paper.agents[0].model).save(str(path))
    led = app.verify(paper, samples=300, falsify=0, controller=path)
    assert led["tau-residual"].verdict == "n/a" and "user" in led["tau-residual"].detail
    assert led.controller["source"] == "file"


def test_remark4_arbitrary_delta_is_false_and_the_check_could_say_so_otherwise(paper):
    from auvsym.control_law import DELTA_MAX
    from auvsym.verification.quantizer_claims import _three_roots
    r = quantizer_claims.check_remark4(paper, [100.0] * 6, "test")
    assert r.verdict == "fails"
    cex = r.counterexample
    roots, A, eps, d = cex["tau_roots"], cex["A"], cex["epsilon"], cex["delta"]
    assert len(roots) == 3 and d >= DELTA_MAX
    # each root solves eq. (49) to rounding: three distinct tau for one A
    assert np.all(np.abs(roots * (1 + d * np.tanh(-roots / eps)) - A) <= 1e-14 * abs(A))
    assert np.min(np.diff(np.sort(roots))) > 1e-3
    # below 1/x* the same construction finds one root: the check holds there
    assert len(_three_roots(0.8, eps, -1.0)[0]) == 1


def test_the_exit_code_counts_admissibility_only(paper):
    led = app.verify("paper-admissible", samples=300, falsify=0)
    assert led.exit_code == 0
    broken = lambda cid: dataclasses.replace(led, checks=tuple(  # noqa: E731
        dataclasses.replace(c, holds=False) if c.id == cid else c for c in led.checks))
    for cid in ("eq30", "eq34", "node-V", "lemma1", "log-sector", "remark4", "P2", "P3", "tau-residual"):
        assert broken(cid).exit_code == 0, cid  # a finding, shown
    for cid in ("eq28", "tau-unique", "sampling-period", "P1", "eq54"):
        assert broken(cid).exit_code == 1 and [c.id for c in broken(cid).blocking] == [cid]


def test_theorem_constants(paper):
    th = theorem1(paper)
    assert th.l == pytest.approx(-(0.5 + 1) + 0.8 * 3)
    # kappa of (51): 0.2785 eps (6 n tau_min) + 6 * 0.2785 delta eps n
    assert th.kappa == pytest.approx(0.2785 * 0.05 * 6 * 3 * 0.02 + 6 * 0.2785 * 0.2 * 0.05 * 3)
    assert th.beta == pytest.approx(min(2 * 0.9, 2 * 1.0, 2 * 1000 / th.m_bar))
    assert not th.applicable and "eq. (28)" in th.reason


def test_same_seed_same_ledger(capsys):
    outs = []
    for _ in range(2):
        assert main(["verify", "paper-admissible", "--json", "--samples", "500", "--seed", "7",
                     "--falsify", "2"]) in (0, 1)
        d = json.loads(capsys.readouterr().out)
        d.pop("wall_time_s")
        for c in d["checks"]:  # timings: the rest must be equal
            if c["falsification"]:
                c["falsification"].pop("seconds")
        outs.append(d)
    assert outs[0] == outs[1]


@pytest.mark.parametrize("argv", [["--samples", "0"], ["--samples", "-3"], ["--seed", "-1"],
                                  ["--samples", "many"]])
def test_bad_arguments_exit_2(capsys, argv):
    assert main(["verify", "paper", *argv]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_unknown_scenario_exits_2(capsys):
    assert main(["verify", "no-such-scenario"]) == 2
    assert "no-such-scenario" in capsys.readouterr().err


# ----- every sampled check can fail ----------------------------------------------

def rng():
    return np.random.default_rng(0)


def wrap_controller(edit):
    """A controller factory whose outputs are edited: edit(syms, tau, e_v, alpha)."""
    def make(vehicle):
        syms = controller_symbols()
        tau, e_v, alpha = controller_function(vehicle)(*syms)
        return ca.Function("broken", syms, list(edit(syms, tau, e_v, alpha)),
                           [n for n, *_ in INPUTS], [n for n, *_ in OUTPUTS])
    return make


def test_P2_fails_for_non_skew_C(paper):
    def C(vehicle):
        nu = ca.SX.sym("nu", 6)
        return ca.Function("C_bad", [nu], [vehicle.C(nu) + ca.diag(nu)])
    r = properties.check_P2(paper, rng(), N, C=C)
    assert not r.holds and r.violations > 0


def test_P3_fails_for_negative_damping(paper):
    def D(vehicle):
        nu = ca.SX.sym("nu", 6)
        return ca.Function("D_bad", [nu], [vehicle.D(nu) - ca.DM.eye(6) * 5])
    r = properties.check_P3(paper, rng(), N, D=D)
    assert not r.holds and r.counterexample["lambda_min"] < 0


# ----- both sides of the exact checks and the printed readings ------------------

def fleet_of(paper, vehicle):
    """`paper` with every agent on `vehicle`, built without the validation a
    file goes through (which would refuse a vehicle that breaks P1)."""
    return dataclasses.replace(paper, agents=tuple(dataclasses.replace(a, model=vehicle) for a in paper.agents))


def vehicle_like(label, M, C=None):
    """A hand-built stand-in for a Vehicle with the attributes the P checks
    read: ``label``, ``M`` and ``functions["C"]`` (default: the momentum
    formula of SPEC section 2 on this M)."""
    from auvsym.vehicle import coriolis_from_mass
    nu = ca.SX.sym("nu", 6)
    C = coriolis_from_mass(M, nu) if C is None else C
    return types.SimpleNamespace(label=label, M=np.asarray(M, dtype=float),
                                 functions={"C": ca.Function("C", [nu], [C])})


def fleet_like(vehicle):
    """A stand-in for a Scenario with one vehicle (what `properties._vehicles` reads)."""
    return types.SimpleNamespace(vehicles={"stand-in": (vehicle, [0])})


def asymmetric_M(remus):
    M = remus.M.copy()
    M[0, 1] += 1.0
    return M


@pytest.mark.parametrize("make, verdict, why", [
    (lambda paper: paper, "holds", None),
    # surge added mass of -2 m: M_11 < 0, a file's validation would refuse it
    (lambda paper: fleet_of(paper, dataclasses.replace(paper.agents[0].model,
                                                       added_mass=(-2 * paper.agents[0].model.mass,
                                                                   *paper.agents[0].model.added_mass[1:]))),
     "fails", "lambda_min"),
    # M = M_RB + M_A is symmetric by construction: an asymmetric one needs a stand-in
    (lambda paper: fleet_like(vehicle_like("asymmetric", asymmetric_M(paper.agents[0].model))), "fails", "asymmetry"),
], ids=["remus100", "negative-added-mass", "asymmetric"])
def test_P1_holds_for_remus_and_fails_for_an_M_that_is_not_symmetric_positive_definite(paper, make, verdict, why):
    sc = make(paper)
    M = next(iter(sc.vehicles.values()))[0].M
    r = properties.check_P1(sc)
    assert r.verdict == verdict, r.detail
    lam, asym = np.linalg.eigvalsh((M + M.T) / 2).min(), np.abs(M - M.T).max()
    if verdict == "holds":
        assert r.violations == 0 and r.counterexample is None and r.worst == pytest.approx(lam) and lam > 0
    else:
        assert r.violations == 1 and r.worst <= 0
        if why == "lambda_min":
            assert r.counterexample["lambda_min"] < 0 and lam < 0
        else:
            assert r.counterexample["asymmetry"] == asym > 0


@pytest.mark.parametrize("mass", [31.029385, 45.0], ids=["remus100", "heavier"])
def test_P2_printed_fails_for_every_vehicle_with_P1_on_every_sample(paper, mass):
    # P2 as printed, x^T (M - 2C) x = 0, is x^T M x = 0 because C is skew: false
    # for every x != 0 whenever M > 0 (P1). It has no holding side on any
    # vehicle of the model class: every sample is a violation, and the
    # counterexample's value is x^T M x, recomputed here from its own x.
    vehicle = dataclasses.replace(paper.agents[0].model, mass=mass)
    r = properties.check_P2_printed(fleet_of(paper, vehicle), rng(), N)
    assert r.verdict == "fails" and r.reading == "printed" and r.violations == r.samples == N
    x = r.counterexample["x"]
    assert r.counterexample["xT(M-2C)x"] == pytest.approx(x @ vehicle.M @ x, rel=1e-9) and x @ vehicle.M @ x > 0


def test_P2_printed_reads_the_numbers_it_judges():
    # the printed reading holds only where x^T M x = 0 for every x, i.e. M = 0,
    # outside P1: a massless stand-in shows the verdict is computed, not fixed
    r = properties.check_P2_printed(fleet_like(vehicle_like("massless", np.zeros((6, 6)))), rng(), N)
    assert r.verdict == "holds" and r.violations == 0 and r.samples == N


def x_star():
    """``x* tanh x* = 1``, solved here (not the toolkit's constant)."""
    from scipy.optimize import brentq
    return brentq(lambda x: x * np.tanh(x) - 1, 0.5, 2.0, xtol=1e-15)


@pytest.mark.parametrize("delta, verdict", [(0.2, "holds"), (0.83, "holds"), ("1/x*", "fails"), (0.834, "fails"),
                                            (0.9, "fails")])
def test_tau_unique_holds_below_one_over_x_star_and_fails_from_there_on(paper, delta, verdict):
    # y (1 - delta tanh y)' = 1 - delta (tanh y + y sech^2 y), and tanh y + y sech^2 y
    # peaks at y = x* with the value x*: eq. (49) is monotone (one tau) iff delta x* < 1
    from auvsym.control_law import DELTA_MAX
    assert DELTA_MAX == pytest.approx(1 / x_star(), rel=1e-12) and DELTA_MAX == pytest.approx(0.833557, abs=1e-6)
    delta = DELTA_MAX if delta == "1/x*" else delta
    # the scenario's validation refuses delta >= 1/x*: built without it
    sc = dataclasses.replace(paper, input=InputQuantizer("hysteresis", delta, paper.input.u_min))
    r = control_claims.check_tau_unique(sc)
    assert r.verdict == verdict and r.worst == pytest.approx(DELTA_MAX - delta, abs=1e-15)
    y = np.append(np.linspace(0, 20, 20_001), x_star())  # the slope's minimum is at x*
    slope = 1 - delta * (np.tanh(y) + y / np.cosh(y) ** 2)
    if verdict == "holds":
        assert r.violations == 0 and r.counterexample is None and slope.min() > 0
    else:
        assert r.violations == 1 and r.counterexample == {"delta": delta} and slope.min() <= 1e-12


@pytest.mark.parametrize("sigma, verdict", [(0.1, "holds"), (0.16, "holds"), (0.3, "fails"), (0.8, "fails")])
def test_eq28_literal_holds_below_k_e1_over_lambda_max_and_fails_above(paper, sigma, verdict):
    # paper's graph, edges 1-2 and 1-3: L = [[2, -1, -1], [-1, 1, 0], [-1, 0, 1]], spectrum {0, 1, 3};
    # the literal bound is k_e1 / lambda_max = 0.5 / 3 (sigma = 0.3 satisfies eq28, 0.5, not the literal one)
    L = np.array([[2, -1, -1], [-1, 1, 0], [-1, 0, 1]], dtype=float)
    bound = paper.gains.k_e1 / np.linalg.eigvalsh(L).max()
    assert bound == pytest.approx(1 / 6)
    sc = paper.with_changes(measurement=MeasurementQuantizer("logarithmic", sigma, paper.measurement.u0))
    r = control_claims.check_eq28_literal(theorem1(sc))
    assert r.verdict == verdict and r.worst == pytest.approx(bound - sigma, abs=1e-12), r.detail
    if verdict == "holds":
        assert r.violations == 0 and r.counterexample is None
    else:
        assert r.violations == 1 and r.counterexample["sigma"] == sigma
        assert r.counterexample["sigma_max_literal"] == pytest.approx(bound)


def test_eq28_literal_is_strict_at_its_bound(paper):
    th = theorem1(paper)
    r = control_claims.check_eq28_literal(dataclasses.replace(th, sigma=th.sigma_max_literal))
    assert r.verdict == "fails" and r.worst == 0 and r.counterexample["sigma"] == th.sigma_max_literal


@pytest.mark.parametrize("name, verdict", [("paper-admissible", "holds"), ("paper", "fails")])
def test_eq66_printed_holds_on_paper_admissible_and_fails_on_paper_with_distributed_observers(name, verdict):
    from auvsym.verification.observer_bound import observer_checks
    from auvsym.verification.samplers import fleet_samples
    sc = distributed(name)
    th = theorem1(sc)
    printed, corrected = observer_checks(FleetLyapunov(sc, th), rng(), fleet_samples(rng(), sc, N))
    assert printed.id == "eq66-printed" and printed.samples == N
    assert printed.verdict == verdict and corrected.verdict == "holds", (printed.detail, corrected.detail)
    if verdict == "holds":
        assert printed.violations == 0 and printed.counterexample is None
        assert printed.worst_relative >= -LYAPUNOV_RTOL
    else:
        cex = printed.counterexample
        assert printed.violations > 0 and cex["lhs"] > cex["rhs"]
        # the printed right-hand side at the counterexample, from its own p, v and V3 (mu = beta/2):
        # -(beta - mu) V3 + kappa + |v - k_e1 p|^2 / (2 mu), and the corrected one holds there
        mu, k_e1, lmax = th.beta / 2, sc.gains.k_e1, sc.graph.lambda_max
        base = -(th.beta - mu) * cex["V3"] + th.kappa
        assert cex["rhs"] == pytest.approx(base + np.sum((cex["v"] - k_e1 * cex["p"]) ** 2) / (2 * mu), rel=1e-9)
        assert cex["lhs"] <= base + lmax * np.sum((cex["v"] + k_e1 * cex["p"]) ** 2) / (2 * mu)
        assert np.any(cex["v"] != 0)  # an observer error: without one (66) is eq54 with beta/2


def test_log_sector_fails_for_a_wrong_level(paper):
    m = paper.measurement
    bad = lambda u: ca.if_else(ca.fabs(u) > 1, 1.9, 1) * log_quantize(u, m.sigma, m.u0)
    r = quantizer_claims.check_log_sector(paper, rng(), N, quantize=bad)
    assert not r.holds and abs(r.counterexample["u"]) > 1


def test_eq8_printed_can_hold(paper):
    r = quantizer_claims.check_eq8_printed(paper, rng(), N, quantize=lambda u: u)
    assert r.holds  # Q = identity meets |Q - u| <= sigma/2: the check is not rigged to fail


def test_lemma1_fails_for_a_wrong_level(paper):
    inp = paper.input
    bad = lambda u, q: 1.5 * hysteresis_step(u, q, inp.delta, inp.u_min)
    r = quantizer_claims.check_lemma1(paper, rng(), N, step=bad)
    assert not r.holds and r.violations > 0


def test_lemma1_fails_for_spec_closed_zero_band(paper):
    # the SPEC's [0, u_min] zero band: output 0 at |u| = u_min from 0; the
    # sampler probes that point, so the check finds it
    inp = paper.input

    def closed(u, q):
        out = hysteresis_step(u, q, inp.delta, inp.u_min)
        return ca.if_else(ca.logic_and(ca.fabs(u) == inp.u_min, q == 0), 0, out)
    r = quantizer_claims.check_lemma1(paper, rng(), N, step=closed)
    assert not r.holds and abs(r.counterexample["u"]) == inp.u_min


def test_eq45_fails_for_a_too_small_constant():
    assert control_claims.check_eq45(rng(), N).holds
    assert not control_claims.check_eq45(rng(), N, constant=0.27).holds


def test_tau_residual_fails_with_too_few_iterations(paper):
    r = control_claims.check_tau_residual(paper, rng(), N, iterations=1)
    assert not r.holds and r.counterexample["residual"] > 1e-12


def test_tau_residual_finds_the_nearly_triple_root(paper):
    # one step short, the solver still converges for the paper's delta but not
    # near delta = 1/x*: the check's aimed samples must find that
    r = control_claims.check_tau_residual(paper, rng(), N, iterations=2)
    assert not r.holds and r.counterexample["delta"] > 0.8 and r.counterexample["b"] < 0


def unquantized(scenario):
    return scenario.with_changes(measurement=MeasurementQuantizer("none", 0.0, 0.01),
                                 input=InputQuantizer("none", 0.0, 0.02))


def test_eq30_holds_without_quantizer_and_fails_with_wrong_l(paper):
    sc = unquantized(paper)
    th = theorem1(sc)
    ok = lyapunov_checks(sc, th, rng(), N)[0]
    assert ok.id == "eq30" and ok.holds, ok.detail
    bad = lyapunov_checks(sc, th, rng(), N, l=th.l - 2.0)[0]
    assert not bad.holds and bad.violations > 0


def test_eq34_fails_for_wrong_sign_of_alpha_v2(paper):
    # eq. (34) is an identity of the paper's alpha_v2 (31): a wrong one breaks it
    def virtual(*args):
        e1, e2, alpha = virtual_control(*args)
        return e1, e2, ca.vertcat(alpha[0:3], -alpha[3:6])
    r = lyapunov_checks(paper, theorem1(paper), rng(), N, virtual=virtual)[1]
    assert r.id == "eq34" and not r.holds


def admissible():
    return load_scenario("paper-admissible")


@pytest.fixture(scope="module")
def admissible_lyapunov():
    """The Lyapunov checks on paper-admissible (N samples, seed 0), with
    Theorem 1's constants (``"own"``) and with inflated ones (``"inflated"``:
    beta and beta' times 100, kappa = kappa' = 0), each computed once on first
    use: ``{which: (Theorem1, {check id: CheckResult})}``."""
    sc, cache = admissible(), {}

    def get(which):
        if which not in cache:
            th = theorem1(sc)
            if which == "inflated":
                rep = th.repaired
                th = dataclasses.replace(theorem1(sc, beta=100 * th.beta, kappa=0.0),
                                         repaired=dict(rep, beta=100 * rep["beta"], kappa=0.0))
            cache[which] = th, {c.id: c for c in lyapunov_checks(sc, th, rng(), N)}
        return cache[which]
    return get


@pytest.mark.parametrize("cid", ["eq54", "eq54-repaired"])
@pytest.mark.parametrize("constants, verdict", [("own", "holds"), ("inflated", "fails")])
def test_eq54_and_the_repaired_one_hold_with_their_constants_and_fail_with_inflated_ones(admissible_lyapunov, cid,
                                                                                      constants, verdict):
    """V3_dot <= -beta V3 + kappa on paper-admissible: it holds with the
    constants of (51), (55) (eq54) and of the repaired Theorem 1
    (eq54-repaired), and fails when beta is 100 times too large and kappa 0
    (then near V3 = 0 nothing is left to absorb V3_dot's positive part)."""
    th, checks = admissible_lyapunov(constants)
    r = checks[cid]
    assert r.verdict == verdict and r.samples == N, r.detail
    beta, kappa = (th.beta, th.kappa) if cid == "eq54" else (th.repaired["beta"], th.repaired["kappa"])
    if verdict == "holds":
        assert r.violations == 0 and r.counterexample is None and r.worst_relative >= -LYAPUNOV_RTOL
    else:
        cex = r.counterexample
        assert r.violations > 0 and cex["lhs"] > cex["rhs"] and cex["margin"] < 0
        # the right-hand side judged is the one of these constants, at the counterexample's V3
        assert cex["rhs"] == pytest.approx(-beta * cex["V3"] + kappa, rel=1e-9, abs=1e-12)


def test_eq54_fails_for_wrong_sign_of_tau():
    sc = admissible()
    edit = lambda s, tau, e_v, a: (-tau, e_v, a)
    r = lyapunov_checks(sc, theorem1(sc), rng(), N, controller=wrap_controller(edit))[2]
    # the tenth: regression pin: copied from auvsym's output, not an independent oracle
    assert not r.holds and r.violations > N / 10


def test_node_V_fails_for_a_non_dissipative_quantizer(paper):
    m = paper.measurement
    r = lyapunov_checks(paper, theorem1(paper), rng(), N,
                        quantize=lambda u: -log_quantize(u, m.sigma, m.u0))[3]
    assert r.id == "node-V" and not r.holds


def test_remark4_fails_for_unbounded_tau(paper):
    assert not quantizer_claims.check_remark4(paper, [np.inf] * 6, "test").holds


def test_sampling_period_fails_for_long_dt(paper):
    slow = paper.with_changes(simulation=SimulationSettings(60.0, 1e-3, "rk"))
    r = check_sampling_period(slow)
    assert not r.holds and r.counterexample["spectral_radius"] > 1


# ----- sampling-period against a direct simulation --------------------------------

@pytest.fixture(scope="module")
def linearization():
    sc = unquantized(load_scenario("paper"))
    lin = SampledLinearization.of(sc)
    return sc, lin, lin.largest_stable_dt()


def sampled_loop(sc, dt):
    """One step of the nonlinear sampled-data loop (ZOH): x_k -> x_{k+1}, |e_v|."""
    loop = FleetClosedLoop(sc)
    x, t, q = loop.x, loop.t, ca.SX.sym("q", 6 * sc.n)
    F = ca.integrator("F", "rk", {"x": x, "p": q, "ode": loop.plant(x, q)}, 0.0, dt,
                      {"number_of_finite_elements": 8})
    ctrl = loop.control(x, t)
    tau, ev = ca.vertcat(*ctrl["tau"]), ca.norm_2(ca.vertcat(*ctrl["e_v"]))
    return ca.Function("step", [x, t], [F(x0=x, p=tau)["xf"], ev])


def test_sampling_period_decay_below_dt_max(linearization):
    # at 0.5 dt_max a perturbation of the sampled loop dies out: compare the
    # velocity errors of a perturbed run with the nominal one (the nominal keeps
    # an O(dt) ZOH error of its own). The slowest velocity loops are sway and
    # heave, k_ev / M22 = 1000 / 60.5 ~ 16.5 1/s: over 2000 steps (0.30 s) the
    # predicted decay is e^-4.96 = 7e-3; we ask for 1e-2 and a monotone decay
    sc, lin, dt_max = linearization
    assert 1e-4 < dt_max < 1e-3
    h = 0.5 * dt_max
    step = sampled_loop(sc, h)
    z = ca.SX.sym("z", lin.x0.size + 1)
    xn, ev = step(z[:-1], z[-1])
    loop = FleetClosedLoop(sc)
    e_v = ca.vertcat(*loop.control(z[:-1], z[-1])["e_v"])
    run = ca.Function("run", [z], [ca.vertcat(xn, z[-1] + h), e_v]).mapaccum("runs", 2000, [0], [0])
    xp = lin.x0.copy()
    xp[6:12] += 1e-3
    _, ev_n = run(np.r_[lin.x0, 0.0])
    _, ev_p = run(np.r_[xp, 0.0])
    diff = np.linalg.norm(np.array(ev_p) - np.array(ev_n), axis=0)
    assert np.isfinite(diff).all()
    checkpoints = diff[[0, 250, 500, 1000, 1500, 1999]]
    assert np.all(np.diff(checkpoints) < 0), checkpoints
    assert diff[-1] < 1e-2 * diff[0], (diff[0], diff[-1])


def test_sampling_period_growth_above_dt_max(linearization):
    sc, lin, dt_max = linearization
    step = sampled_loop(sc, 2.0 * dt_max)
    x = lin.x0.copy()
    x[6:12] += 1e-6
    ev0 = None
    for k in range(400):
        x_next, ev = step(x, k * 2.0 * dt_max)
        ev = float(ev)
        ev0 = ev if ev0 is None else ev0
        if not np.isfinite(ev) or ev > 1e4 * ev0:
            break
        x = np.array(x_next).ravel()
    assert ev > 1e4 * ev0 or not np.isfinite(ev)
    assert k < 399  # it diverged within the horizon


def test_disturbance_bound_eq76():
    from auvsym.scenario import Disturbance
    sc = load_scenario("paper-admissible").with_changes(
        disturbance=Disturbance((2.0, 1.0, 0.5, 0.0, 0.1, 0.1), (0.5, 0.5, 0.5, 0.05, 0.05, 0.05), 0.0, 1))
    th = theorem1(sc)
    d = th.bounds["disturbance"]
    assert d["d_bar"] == pytest.approx(sc.disturbance.d_bar)
    assert 0 < d["chi"] < 2 * sc.gains.k_ev
    # (74)-(75) recomputed at the chosen chi; (76) is kappa_d / beta_d and exceeds the undisturbed (58)
    beta_d = min(2 * abs(th.l), 2 * sc.gains.k_e2, 2 * (sc.gains.k_ev - d["chi"] / 2) / th.m_bar)
    kappa_d = th.kappa + sc.n * d["d_bar"] ** 2 / (2 * d["chi"])
    assert d["beta_d"] == pytest.approx(beta_d) and d["kappa_d"] == pytest.approx(kappa_d)
    assert d["V3"] == pytest.approx(kappa_d / beta_d) and d["V3"] > th.bounds["V3"]
    # chi minimizes the bound: a change either way within (0, 2 k_ev) does not improve it
    for chi in (0.9 * d["chi"], min(1.1 * d["chi"], 2 * sc.gains.k_ev * (1 - 1e-9))):
        b = min(2 * abs(th.l), 2 * sc.gains.k_e2, 2 * (sc.gains.k_ev - chi / 2) / th.m_bar)
        assert (th.kappa + sc.n * d["d_bar"] ** 2 / (2 * chi)) / b >= d["V3"] * (1 - 1e-6)


def dense_spectral_radius(lin, dt):
    """The sampled loop's spectral radius from the whole fleet at once (python-control c2d of A, B)."""
    import control
    sys = control.c2d(control.ss(lin.A, lin.B, np.eye(lin.A.shape[0]), np.zeros((lin.A.shape[0], lin.B.shape[1]))),
                      dt, "zoh")
    return np.abs(np.linalg.eigvals(np.asarray(sys.A) + np.asarray(sys.B) @ lin.K)).max()


def two_vehicle_fleet(tmp_path):
    """The paper's fleet with agent 3 a heavier vehicle."""
    from pathlib import Path
    data = Path(__file__).parents[1] / "auvsym" / "data"
    (tmp_path / "heavy.toml").write_text((data / "vehicles" / "remus100.toml").read_text()
                                         .replace('name = "remus100"', 'name = "heavy"')
                                         .replace("mass = 31.029385", "mass = 45.0"))
    text = (data / "scenarios" / "paper.toml").read_text()
    head, tail = text.rsplit("[[agent]]", 1)
    path = tmp_path / "two.toml"
    path.write_text(head + "[[agent]]" + tail.replace('vehicle = "remus100"', 'vehicle = "heavy.toml"', 1))
    return load_scenario(str(path))


@pytest.mark.parametrize("fleet", ["paper", "ring", "two vehicles"])
def test_sampled_loop_by_laplacian_modes_equals_the_whole_fleet(fleet, tmp_path):
    # the modal split is used only where K = I kron Ks + L kron Kc holds on
    # the numbers; either way the spectral radius is that of the whole matrix
    # (to rounding of eigenvalues of norm ~1: 1e-10)
    from auvsym.graph import Graph
    sc = load_scenario("paper")
    if fleet == "ring":  # 6 agents on a weighted ring
        import dataclasses
        agents = tuple(dataclasses.replace(sc.agents[0], eta0=(5.0 * i, 0, 0, 0, 0, 0), offset=(2.0 * i, 0, 0))
                       for i in range(6))
        sc = sc.with_changes(agents=agents, graph=Graph.from_edges(6, [(i, (i + 1) % 6) for i in range(6)],
                                                                   [1.0, 2.0, 0.5, 1.0, 1.5, 0.7]))
    elif fleet == "two vehicles":
        sc = two_vehicle_fleet(tmp_path)
    lin = SampledLinearization.of(sc)
    assert (lin.modes is None) == (fleet == "two vehicles")
    for dt in (1e-4, 3e-4, 3.1e-4, 1e-3):
        assert abs(lin.spectral_radius(dt) - dense_spectral_radius(lin, dt)) < 1e-10
    full = np.linalg.eigvals(lin.A + lin.B @ lin.K)
    assert abs(np.abs(full).max() - np.abs(lin.continuous_eigenvalues).max()) < 1e-9 * np.abs(full).max()
    assert abs(full.real.max() - lin.continuous_eigenvalues.real.max()) < 1e-6


@pytest.mark.skipif(__import__("shutil").which("cc") is None, reason="no C compiler")
def test_compiled_fleet_lyapunov_functions_equal_the_virtual_machine_bit_for_bit():
    # verify evaluates them compiled from 1 000 samples on: the verdicts must
    # not depend on it
    from auvsym.verification.lyapunov import _OUT, FleetLyapunov
    from auvsym.verification.samplers import fleet_samples
    sc = load_scenario("paper")
    fl = FleetLyapunov(sc, theorem1(sc))
    assert fl.compiled is not None
    s = fleet_samples(np.random.default_rng(3), sc, 1000)
    compiled = fl.evaluate(s)
    vm = fl.function.map(1000)(s["e1"].T, s["e2"].T, s["e_v"].T, s["t"].reshape(1, -1))
    for name, v in zip(_OUT, vm):
        v = np.array(v).T
        assert np.array_equal(compiled[name], v if name == "x" else v[:, 0], equal_nan=True), name


def graph_scenario(tmp_path, graph, sigma):
    """A REMUS fleet on a named graph (ring4, star5, path4, weighted ring4)
    with measurement sigma and delta = min(sigma, 0.8)."""
    edges = {"ring4": [[1, 2], [2, 3], [3, 4], [4, 1]], "star5": [[1, 2], [1, 3], [1, 4], [1, 5]],
             "path4": [[1, 2], [2, 3], [3, 4]], "weighted4": [[1, 2], [2, 3], [3, 4], [4, 1]]}[graph]
    n = max(max(e) for e in edges)
    agents = "".join(f"[[agent]]\neta0 = [{5 * k}, {-3 * k}, 2, 0, 0, 0]\noffset = [{4 * k}, 0, 0]\n"
                     for k in range(n))
    weights = "weights = [1.0, 2.5, 0.5, 1.5]\n" if graph == "weighted4" else ""
    path = tmp_path / f"{graph}-{sigma}.toml"
    path.write_text(f'name = "{graph}"\n{agents}[graph]\nedges = {edges}\n{weights}[gains]\nk_e1 = 2.0\n'
                    f'k_e2 = 1.0\nk_ev = 1000.0\nepsilon = 0.05\n'
                    f'[quantizer.measurement]\nkind = "logarithmic"\nsigma = {sigma}\n'
                    f'[quantizer.input]\nkind = "hysteresis"\ndelta = {min(sigma, 0.8)}\n')
    return load_scenario(str(path))


#: Checks that hold on every scenario (identities, properties of the model and
#: of the quantizers): any "fails" among them would be a false alarm.
ALWAYS = ("P1", "P2", "P3", "log-sector", "lemma1", "eq45", "tau-unique", "tau-residual", "eq34", "node-V")


GRID = [(g, s) for g in ("ring4", "star5", "path4", "weighted4") for s in (0.05, 0.1, 0.3, 0.6, 0.9)]
#: the fast suite: every sigma on the star, every graph at the smallest sigma (where the false alarm was)
FAST_GRID = [(g, s) for g, s in GRID if g == "star5" or s == 0.05]


@pytest.mark.parametrize("graph, sigma", [pytest.param(g, s, marks=() if (g, s) in FAST_GRID else pytest.mark.slow)
                                          for g, s in GRID])
def test_no_false_alarm_for_any_sigma_on_several_graphs(tmp_path, graph, sigma):
    led = app.verify(graph_scenario(tmp_path, graph, sigma), samples=400, falsify=0)
    # the repaired Theorem 1 holds wherever its premise (R9) does; with k_ev = 1000 that is where
    # eq. (28) holds (star5 from sigma = 0.6 on, path4 and the rings never fail it)
    assert led.theorem.repaired["premise"] is led.theorem.admissible
    holding = ALWAYS + (("eq54-repaired",) if led.theorem.admissible else ())
    assert {cid: led[cid].verdict for cid in holding} == dict.fromkeys(holding, "holds"), \
        [(c.id, c.detail) for c in led.failed]
    assert led["eq54-repaired"].verdict == ("holds" if led.theorem.admissible else "n/a")


@pytest.mark.slow
@pytest.mark.parametrize("graph", ["ring4", "star5", "path4", "weighted4"])
@pytest.mark.parametrize("sigma", [0.05, 0.3, 0.9])
def test_no_false_alarm_under_falsification(tmp_path, graph, sigma):
    led = app.verify(graph_scenario(tmp_path, graph, sigma))  # the default budget: 10 000 samples, 8 starts
    premise = led.theorem.repaired["premise"]
    holding = ALWAYS + (("eq54-repaired",) if premise else ())
    assert {cid: led[cid].verdict for cid in holding} == dict.fromkeys(holding, "holds")
    attacked = ("eq30", "eq34", "eq54", "node-V") + (("eq54-repaired",) if premise else ())
    assert all(led[cid].falsification["runs"] > 0 for cid in attacked)


@pytest.mark.parametrize("sigma", [0.05, 0.1, 0.3, 0.6, 0.9])
def test_quantizer_bounds_hold_at_their_band_edges_for_every_sigma(sigma):
    # at a band edge the bound holds with equality; the computed margin is a
    # rounding of a few ulps of |u|, which is many ulps of sigma |u| for small
    # sigma: no false "fails" (it said fails at sigma = 0.05 and 0.1 before)
    sc = load_scenario("paper")
    sc = sc.with_changes(measurement=MeasurementQuantizer("logarithmic", sigma, sc.measurement.u0),
                         input=InputQuantizer("hysteresis", min(sigma, 0.8), sc.input.u_min))
    for check in (quantizer_claims.check_log_sector, quantizer_claims.check_lemma1):
        r = check(sc, np.random.default_rng(0), 10_000)
        assert r.holds and r.violations == 0, (check.__name__, r.worst, r.counterexample)


@pytest.mark.parametrize("sigma", [0.05, 0.6])
def test_log_sector_still_catches_a_quantizer_off_by_one_part_in_a_billion(sigma):
    # the rounding allowance is ulps: a real error of 1e-9 relative is far beyond it
    sc = load_scenario("paper")
    m = MeasurementQuantizer("logarithmic", sigma, sc.measurement.u0)
    sc = sc.with_changes(measurement=m)
    off = lambda u: log_quantize(u, m.sigma, m.u0) * (1 + 1e-9)  # noqa: E731
    r = quantizer_claims.check_log_sector(sc, np.random.default_rng(0), 10_000, quantize=off)
    assert not r.holds and r.violations > 0


def _closed_loop_field(scenario):
    """``(x, t) -> x_dot`` of the fleet under the paper's law, ideal actuation."""
    loop = FleetClosedLoop(scenario)
    tau = loop.control(loop.x, loop.t)["tau"]
    return ca.Function("field", [loop.x, loop.t], [loop.plant(loop.x, tau)])


def test_the_law_cancels_the_damping_so_P3_is_not_a_condition_of_theorem_1():
    """Why P3 is a finding, not part of admissibility (verification/ledger.py):
    with the input unquantized, the closed loop of the cited BlueROV2 (zero
    linear sway, roll and yaw damping: P3 fails at rest) and of the same fleet
    with any other damping, here a positive definite one and a negative one,
    is the same vector field: eq. (49) cancels D(nu) nu, so no step of the
    proof depends on D."""
    sc = load_scenario("bluerov2-formation")
    sc = sc.with_changes(input=InputQuantizer("none", 0.0, sc.input.u_min))
    rng = np.random.default_rng(3)

    def with_damping(linear, quadratic):
        agents = tuple(dataclasses.replace(a, model=dataclasses.replace(a.model, linear_damping=linear,
                                                                          quadratic_damping=quadratic))
                       for a in sc.agents)
        return sc.with_changes(agents=agents)
    fields = [_closed_loop_field(s) for s in (
        sc, with_damping((50.0, 60.0, 70.0, 5.0, 6.0, 7.0), (0.0,) * 6),
        with_damping((-20.0, -1.0, -3.0, -0.5, -0.5, -0.5), (300.0, 0.0, 10.0, 2.0, 0.0, 9.0)))]
    x0 = FleetClosedLoop(sc).initial_state
    worst = 0.0
    for _ in range(50):
        x, t = x0 + rng.normal(0.0, 0.3, x0.size), rng.uniform(0.0, 100.0)
        ref = np.array(fields[0](x, t)).ravel()
        assert np.all(np.isfinite(ref))
        for f in fields[1:]:
            other = np.array(f(x, t)).ravel()
            worst = max(worst, np.max(np.abs(other - ref)) / (1.0 + np.max(np.abs(ref))))
    assert worst < 1e-12, worst  # measured 3.5e-16: rounding
    # the damping does act on the plant: the same force gives another acceleration
    force = np.ones(6)
    nu_dot = [v.nu_dot(np.zeros(6), np.full(6, 0.2), force) for v in (sc.agents[0].model, with_damping(
        (50.0, 60.0, 70.0, 5.0, 6.0, 7.0), (0.0,) * 6).agents[0].model)]
    assert np.max(np.abs(np.array(nu_dot[0]) - np.array(nu_dot[1]))) > 1.0
