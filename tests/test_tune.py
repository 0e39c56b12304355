"""`auvsym tune`: definitions, bad input, a known optimum, the proof, resumption,
and real clusters (a local one, and a `dask scheduler` with two workers over tcp)."""

import csv
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from auvsym import app
from auvsym.cli import main
from auvsym.scenario import load_scenario
from auvsym.sweep_point import perturbed
from auvsym.tune import pareto_front
from auvsym.tune_definition import Param, TuneDefinition, parse_objectives
from auvsym.tune_trial import run_trial

needs_cc = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
BUILTIN = Path(app.__file__).parent / "data" / "scenarios"


def one_rov(tmp_path, actuation="ideal", x0=0.5):
    """One BlueROV2 Heavy, pinned, on the built-in formation's slow circle,
    starting `x0` m off it; 10 s at 200 Hz."""
    text = (BUILTIN / "bluerov2-formation.toml").read_text()
    head, rest = text.split("[[agent]]", 1)
    first, *_, last = rest.split("[[agent]]")
    tail = "[graph]" + last.split("[graph]", 1)[1]
    text = (head + "[[agent]]" + first + tail).replace("edges = [[1, 2], [1, 3]]", "edges = []")
    text = (text.replace('name = "bluerov2-formation"', 'name = "one-rov"').replace("duration = 60.0", "duration = 10.0")
            .replace("eta0 = [0.05, 0.0, 0.0, 0, 0, 0]", f"eta0 = [{x0}, 0.0, 0.0, 0, 0, 0]")
            .replace('model = "vehicle"', f'model = "{actuation}"'))
    path = tmp_path / "one.toml"
    path.write_text(text)
    return path


# ----- definitions and bad input ---------------------------------------------------

def test_params_parse_ranges_log_ranges_lists_and_integers():
    sc = load_scenario("bluerov2-acoustic")
    p = Param.parse("gains.k_ev=log:5:50", sc)
    assert (p.low, p.high, p.log, p.integer) == (5.0, 50.0, True, False)
    assert Param.parse("gains.k_e1 = 0.2:2", sc).log is False
    assert Param.parse("links.policy=periodic,on-change", sc).choices == ("periodic", "on-change")
    assert Param.parse("links.header_bits=0:16", sc).integer
    assert parse_objectives("position, force") == ("position", "force")


@pytest.mark.parametrize("argv, what", [
    (["--tune", "gains.nope=1:2"], "gains.nope"),
    (["--tune", "gains.k_ev=5:5"], "an empty range"),
    (["--tune", "gains.k_ev=50:5"], "an empty range"),
    (["--tune", "gains.k_ev=log:0:5"], "positive ends"),
    (["--tune", "quantizer.measurement.sigma=0.1:1.5"], "refused by the scenario's validation"),
    (["--tune", "links.policy=periodic,sometimes"], "refused by the scenario's validation"),
    (["--tune", "gains.k_ev=5:50", "--objective", "speed"], "--objective speed: unknown"),
    (["--tune", "gains.k_ev=5:50", "--objective", "position,position"], "given twice"),
    (["--tune", "gains.k_ev=5:50", "--tune", "gains.k_ev=1:2"], "given twice"),
    (["--tune", "links.header_bits=0.5:3"], "whole-number ends"),
    (["--tune", "gains.k_ev=5:50", "--max-saturated", "1.5"], "--max-saturated"),
    (["--tune", "gains.k_ev=5:50", "--max-force", "nan"], "--max-force"),
    (["--tune", "gains.k_ev"], "expected KEY=RANGE"),
    ([], "--tune"),
])
def test_bad_input_is_one_line_exit_2_and_nothing_written(tmp_path, capsys, argv, what):
    out = tmp_path / "t"
    assert main(["tune", "bluerov2-acoustic", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert what in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()


def test_the_digest_names_the_search_not_its_budget():
    sc = load_scenario("bluerov2-acoustic")
    p = (Param.parse("gains.k_ev=5:50", sc),)
    a, b = TuneDefinition(sc, p, trials=10), TuneDefinition(sc, p, trials=20, fresh=3)
    assert a.digest == b.digest  # more trials continue the same study
    assert TuneDefinition(sc, p, monte_carlo=4).digest != a.digest
    assert TuneDefinition(sc, (Param.parse("gains.k_ev=5:60", sc),)).digest != a.digest


def test_the_pareto_front_is_optunas(tmp_path):
    # the front of feasible records against Optuna's own best_trials on the same values
    import optuna
    rng = np.random.default_rng(3)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(directions=["minimize", "minimize"])
    records = []
    for k in range(60):
        a, b = rng.random(2)
        b = round(b, 1)  # ties: one dominates another only if strictly better somewhere
        t = study.ask()
        study.tell(t, [a, b])
        records.append({"number": t.number, "feasible": True, "objectives": {"x": a, "y": b}})
    records.append({"number": 99, "feasible": False, "objectives": {"x": -1.0, "y": -1.0}})  # infeasible: never on it
    ours = [r["number"] for r in pareto_front(records, ("x", "y"))]
    assert ours == sorted(t.number for t in study.best_trials)


@pytest.mark.parametrize("table, what", [
    ('study = "xyz"\ntrial = 1', "tuning.study"), ('study = "' + "a" * 16 + '"\ntrial = -1', "tuning.trial"),
    ('study = "' + "a" * 16 + '"\ntrial = 1\ndirectory = "relative/dir"', "tuning.directory"),
    ('study = "' + "a" * 16 + '"\ntrial = 1\ndirectory = "/tmp/a\\u001b[2Jb"', "tuning.directory"),
    ('study = "' + "a" * 16 + '"\ntrial = 1\nextra = 2', "tuning.extra"),
])
def test_a_tuning_table_is_checked_like_every_table(tmp_path, table, what):
    from auvsym.errors import ScenarioError
    path = tmp_path / "t.toml"
    path.write_text((BUILTIN / "paper.toml").read_text() + f"\n[tuning]\n{table}\n")
    with pytest.raises(ScenarioError, match=re.escape(what)):
        load_scenario(str(path))


def test_a_tuning_table_is_provenance_not_a_setting(tmp_path):
    path = tmp_path / "t.toml"
    path.write_text((BUILTIN / "paper.toml").read_text() + '\n[tuning]\nstudy = "' + "ab" * 32
                    + '"\ntrial = 3\ndirectory = "/tmp/x"\n')
    sc = load_scenario(str(path))
    assert sc.tuning.trial == 3 and sc.digest == load_scenario("paper").digest  # the same run
    with pytest.raises(Exception, match="not a number or word"):
        sc.number("tuning.trial")
    assert load_scenario(str(_written(tmp_path, sc))).tuning == sc.tuning  # `show`'s TOML keeps it


def _written(tmp_path, sc):
    from auvsym.scenario import scenario_to_toml
    path = tmp_path / "again.toml"
    path.write_text(scenario_to_toml(sc))
    return path


def test_a_journal_edited_by_hand_gives_no_trial_it_did_not_hold(tmp_path):
    # records read back from study.journal are checked: a forged one is dropped, feasibility is recomputed
    from auvsym.tune import _finished, _open_study
    sc = load_scenario("bluerov2-acoustic")
    d = TuneDefinition(sc, (Param.parse("gains.k_ev=5:50", sc),))
    study = _open_study(d, tmp_path)
    good = {"number": 0, "params": {"gains.k_ev": 7.0}, "state": "complete", "pruned_by": None, "reason": None,
            "objectives": {"position": 0.1}, "constraints": {"saturation": 0.5}, "draws": 3, "readings": None,
            "wall_time_s": 1.0, "feasible": True}  # claims feasible, its constraint says not
    forged = [{**good, "params": {"gains.k_ev": "=cmd()"}}, {**good, "params": {"gains.other": 1.0}},
              {**good, "objectives": {"position": float("nan")}}, {**good, "state": "won"}, "not a dict"]
    for k, record in enumerate([good, *forged]):
        t = study.ask()
        t.set_user_attr("record", {**record, "number": t.number} if isinstance(record, dict) else record)
        study.tell(t, 0.0)
    (kept,) = _finished(study, d)
    assert kept["number"] == 0 and kept["feasible"] is False


# ----- trials ----------------------------------------------------------------------

@needs_cc
def test_a_trial_is_pruned_by_the_first_model_check_that_fails_before_any_simulation():
    sc = load_scenario("bluerov2-formation")
    # sigma = 0.4 needs (k_e1 + lambda_2) / lambda_max > 0.4: k_e1 = 0.1 fails eq. (28)
    rec = run_trial(sc, 0, {"gains.k_e1": 0.1}, ("position",), 2, 0, 1.0, 0.0)
    assert rec["state"] == "pruned" and rec["pruned_by"] == "eq28" and rec["draws"] == 0
    assert "sigma_max" in rec["reason"] and rec["objectives"] is None
    # a delta beyond the uniqueness of eq. (49)'s tau: the scenario's validation refuses it first
    rec = run_trial(sc, 1, {"quantizer.input.delta": 0.9}, ("position",), 2, 0, 1.0, 0.0)
    assert rec["state"] == "pruned" and rec["pruned_by"] == "validation" and "quantizer.input.delta" in rec["reason"]
    # a control period the sampled loop cannot hold: 0.5 s with k_ev = 20
    rec = run_trial(sc, 2, {"simulation.dt": 0.5}, ("position",), 1, 0, 1.0, 0.0)
    assert rec["state"] == "pruned" and rec["pruned_by"] == "sampling-period" and rec["readings"]["spectral_radius"] >= 1


@needs_cc
def test_a_trial_over_the_force_limit_is_infeasible_with_its_measured_force(tmp_path):
    sc = load_scenario(str(one_rov(tmp_path)))
    # the oracle: the same draw simulated directly
    peak = float(np.max(app.simulate(perturbed(sc.with_values({"gains.k_e1": 1.0}), 0, 0), jit=False).summary.tau_peak))
    low = run_trial(sc, 0, {"gains.k_e1": 1.0}, ("position", "force"), 1, 0, None, 0.0, max_force=1.01 * peak)
    high = run_trial(sc, 1, {"gains.k_e1": 1.0}, ("position", "force"), 1, 0, None, 0.0, max_force=0.99 * peak)
    assert low["feasible"] and not high["feasible"] and high["state"] == "complete"
    assert low["objectives"]["force"] == pytest.approx(peak, rel=1e-12)
    assert high["constraints"]["force"] == pytest.approx(0.01 * peak, rel=1e-9)
    assert "commanded |tau|" in high["reason"]


#: Gains off the built-in formation's slow manifold (its nu0 is alpha(x0) for k_e1 = 0.5): the start's V3 is 40x.
OFF_MANIFOLD = {"gains.k_e1": 2.0, "gains.k_e2": 0.25, "gains.k_ev": 4.6, "gains.epsilon": 0.001}


@pytest.mark.slow  # 90 s: the ledger's certified region, twice
@needs_cc
def test_a_start_outside_the_certified_region_is_pruned_as_the_ledger_finds_it():
    # the oracle: the ledger's own certified-region search (IPOPT from every margin), through `auvsym verify`
    from auvsym.tune_trial import start_outside_region
    base = load_scenario("bluerov2-formation")
    for values, outside in ((OFF_MANIFOLD, True), ({}, False)):
        sc = base.with_values(values)
        found, readings = start_outside_region(sc, 0)
        assert (found is not None) == outside, (found, readings)
        ledger = app.verify(sc, samples=1000, falsify=1)
        c_star = float(ledger["certified-region"].counterexample["c_star"])
        assert ledger["certified-start"].holds == (not outside)
        assert readings["region_bound"] >= c_star * (1 - 1e-9) or readings["start_gauge"] >= c_star
    rec = run_trial(base, 0, OFF_MANIFOLD, ("position",), 1, 0, 1.0, 0.0)
    assert rec["state"] == "pruned" and rec["pruned_by"] == "certified-start" and rec["draws"] == 0
    assert "outside Omega(c*)" in rec["reason"]


@pytest.mark.slow  # 90 s
@needs_cc
def test_a_candidate_best_is_certified_as_the_ledger_certifies_its_start():
    # near the region's edge: the best of a 200-trial tune of the formation, whose start's gauge (0.0229) lies
    # between c* (0.0165) and what the cheap bound may find (0.018 to 0.025, by its draws); the oracle is
    # `auvsym verify`'s certified-start
    from auvsym.tune_trial import certify_start
    base = load_scenario("bluerov2-formation")
    edge = {"gains.k_e1": 0.94422, "gains.k_e2": 0.20570, "gains.k_ev": 7.9205, "gains.epsilon": 0.0010150}
    for values, inside in ((edge, False), ({}, True)):
        cert = certify_start(base, values, 0)
        ledger = app.verify(base.with_values(values), samples=1000, falsify=1)
        assert cert["holds"] == ledger["certified-start"].holds == inside, (values, cert)


# ----- a known optimum -------------------------------------------------------------

K0 = 0.6  # the gain whose peak force is the limit


@pytest.mark.slow  # 40 s
@needs_cc
def test_tune_finds_the_largest_gain_within_the_force_limit(tmp_path, capsys):
    # One agent, one gain k_e1, the steady-state position error to minimise under a limit on the commanded
    # force. The oracle, by direct simulations of the same draw (no Optuna, no Dask, no trial code): the error
    # falls and the peak force rises with k_e1 over the range, so the optimum is the gain whose peak is the
    # limit, K0 (the limit is set from it).
    path = one_rov(tmp_path)
    sc = load_scenario(str(path))

    def run(k):
        s = app.simulate(perturbed(sc.with_values({"gains.k_e1": k}), 0, 0), jit=False).summary
        return float(np.max(s.tau_peak)), s.steady_state.position_error_max
    # (above about 0.8 the error reaches the quantizers' floor, under a millimetre, and stops falling:
    # K0 is below it)
    grid = np.r_[np.geomspace(0.2, 0.5, 5), np.linspace(0.52, K0, 5)]
    peaks, errors = np.array([run(k) for k in grid]).T
    assert np.all(np.diff(peaks) > 0) and np.all(np.diff(errors) < 0)  # the premise, checked
    limit = peaks[-1]
    out = tmp_path / "tune"
    assert main(["tune", str(path), "--tune", "gains.k_e1=log:0.2:3", "--objective", "position",
                 "--max-force", repr(float(limit)), "--trials", "24", "--monte-carlo", "1", "--workers", "2",
                 "--no-proof", "--out", str(out), "--json"]) == 1  # 1: not proved (--no-proof)
    summary = json.loads(capsys.readouterr().out)
    best = summary["best"]["params"]["gains.k_e1"]
    # 24 trials on a log range of 15x: within 10 % below the optimum
    assert 0.9 * K0 <= best <= K0 * (1 + 1e-9), best
    with (out / "trials.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 24 and sorted(int(r["number"]) for r in rows) == list(range(24))
    for r in rows:  # the force constraint is the measured peak against the limit
        k = float(r["gains.k_e1"])
        if r["state"] == "complete":
            assert (r["feasible"] == "True") == (k <= K0 * (1 + 1e-9)) or abs(k - K0) < 0.01, r
    assert load_scenario(str(out / "tuned.toml")).gains.k_e1 == best
    assert (out / "tune-history.png").stat().st_size > 0


@pytest.mark.slow  # 60 s
@needs_cc
def test_the_proof_reverifies_the_best_and_simulates_fresh_draws(tmp_path, capsys):
    path = one_rov(tmp_path)
    out = tmp_path / "tune"
    code = main(["tune", str(path), "--tune", "gains.k_e1=0.5:1.5", "--trials", "4", "--monte-carlo", "1",
                 "--fresh", "3", "--workers", "2", "--out", str(out)])
    text = capsys.readouterr().out
    summary = json.loads((out / "tune.json").read_text())
    proof = summary["proof"]
    assert proof["fresh"]["draws"] == [1, 2, 3]  # draw 0 is the search's
    assert code == 0 and proof["holds"] and proof["verify"]["exit_code"] == 0, proof
    # the oracle: `auvsym verify` of the tuned file, run as a user would
    assert main(["verify", str(out / "tuned.toml"), "--samples", "300"]) == 0
    assert "proof: holds" in text
    head = (out / "tuned.toml").read_text().splitlines()[:6]
    assert any("proof holds" in line for line in head)
    tuned = load_scenario(str(out / "tuned.toml"))
    assert tuned.tuning.study == summary["digest"] and tuned.tuning.trial == summary["best"]["number"]
    assert Path(tuned.tuning.directory) == out.resolve()
    # a limit the best cannot keep on fresh draws: the proof fails, exit 1, and says why
    fresh_force = proof["fresh"]["force_max"]
    out2 = tmp_path / "tune2"
    code = main(["tune", str(path), "--tune", "gains.k_e1=0.5:1.5", "--trials", "4", "--monte-carlo", "1",
                 "--fresh", "3", "--workers", "2", "--out", str(out2), "--max-force", repr(0.2 * float(fresh_force))])
    assert code == 1
    summary = json.loads((out2 / "tune.json").read_text())
    assert summary["best"] is None or not summary["proof"]["holds"]


# ----- resumption and clusters -----------------------------------------------------

def trials_of(out):
    return [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()]


@pytest.mark.slow  # 60 s
@needs_cc
def test_an_interrupted_tune_resumes_without_repeating_a_trial(tmp_path):
    path = one_rov(tmp_path)
    out = tmp_path / "tune"
    argv = [sys.executable, "-m", "auvsym", "tune", str(path), "--tune", "gains.k_e1=0.3:1.5", "--tune",
            "gains.k_ev=log:5:40", "--trials", "10", "--monte-carlo", "1", "--workers", "1", "--no-proof",
            "--out", str(out)]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 180
    while time.time() < deadline and "3/10 trials" not in (err := _read_some(proc)):
        assert proc.poll() is None, err
    os.kill(proc.pid, signal.SIGINT)
    proc.communicate(timeout=60)
    assert proc.returncode == 130
    summary = json.loads((out / "tune.json").read_text())
    assert summary["state"] == "running"  # nothing poses as complete
    res = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert res.returncode == 1, res.stderr  # 1: not proved (--no-proof)
    trials = trials_of(out)
    numbers = [t["number"] for t in trials]
    assert len(trials) == 10 and len(set(numbers)) == 10
    values = [tuple(sorted(t["params"].items())) for t in trials]
    assert len(set(values)) == 10  # no finished trial ran twice (a resumed sampler draws anew)
    summary = json.loads((out / "tune.json").read_text())
    assert summary["state"] == "complete" and summary["totals"]["trials"] == 10
    assert summary["totals"]["interrupted"] <= 1  # at most the trial in flight, asked again with its values


_READERS = {}


def _read_some(proc):
    """What the process wrote on stderr so far (a thread reads it line by line)."""
    import threading
    if proc.pid not in _READERS:
        lines = []
        threading.Thread(target=lambda: lines.extend(iter(proc.stderr.readline, "")), daemon=True).start()
        _READERS[proc.pid] = lines
    time.sleep(0.2)
    return "".join(_READERS[proc.pid])


@pytest.mark.slow  # 60 s
@needs_cc
def test_a_tune_on_a_tcp_cluster_survives_a_worker_killed(cluster, tmp_path):
    address, workers = cluster
    path = one_rov(tmp_path)
    out = tmp_path / "tune"
    proc = subprocess.Popen([sys.executable, "-m", "auvsym", "tune", str(path), "--tune", "gains.k_e1=0.3:1.5",
                             "--trials", "8", "--monte-carlo", "1", "--no-proof", "--scheduler", address,
                             "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 180
    while time.time() < deadline and "2/8 trials" not in (err := _read_some(proc)):
        assert proc.poll() is None, err
    os.killpg(workers[0].pid, signal.SIGKILL)  # while it runs its next trial
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 1, stderr  # 1: not proved (--no-proof)
    trials = trials_of(out)
    assert len(trials) == 8 and len({t["number"] for t in trials}) == 8
    assert all(t["state"] == "complete" for t in trials)
    summary = json.loads((out / "tune.json").read_text())
    assert summary["scheduler"] == address and summary["totals"]["trials"] == 8
