"""Sweeps and Monte Carlo on Dask: definitions, files, and real clusters
(a `dask scheduler` and `dask worker` processes on localhost)."""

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
from auvsym.errors import AuvsymError, ScenarioError
from auvsym.scenario import load_scenario
from auvsym.sweep_definition import BOX, Axis, SweepDefinition, parse_values
from auvsym.sweep_files import METRIC_COLUMNS, STATUSES, RowStatus, SweepFiles, SweepRow, aggregate
from auvsym.sweep_point import perturbed

needs_cc = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")



@pytest.mark.parametrize("text, values", [("0.1,0.2,0.4", (0.1, 0.2, 0.4)), ("0:1:5", (0, 0.25, 0.5, 0.75, 1)),
                                          ("log:10:1000:3", (10, 100, 1000)), ("7", (7,))])
def test_values_lists_ranges_and_log_ranges(text, values):
    assert np.allclose(parse_values(text), values, rtol=1e-15, atol=0)


def test_words_are_values_of_a_key_that_takes_one():
    assert parse_values("periodic, on-change,on-change+heartbeat") == ("periodic", "on-change", "on-change+heartbeat")


@pytest.mark.parametrize("text", ["", "a,1", "On", "a;rm", "1:2", "log:0:1:3", "1:2:0", "nan", "1,inf", "0:1:1000001"])
def test_bad_values_are_refused_naming_the_text(text):
    with pytest.raises(AuvsymError, match="--set"):
        parse_values(text)


def test_an_unknown_key_exits_2_naming_it_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "s"
    assert main(["sweep", "paper", "--set", "gains.nope=1,2", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "gains.nope" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
    for argv in (["--set", "gains.k_ev"], ["--set", "gains.k_ev=1", "--set", "gains.k_ev=2"],
                 ["--scheduler", "http://x:1"], ["--set", "graph.edges=1"]):
        assert main(["sweep", "paper", *argv, "--out", str(out)]) == 2
    assert not out.exists()


@pytest.mark.parametrize("value, what", [("sometimes", "must be one of 'periodic', 'on-change'"),
                                         ("0.5", "links.policy takes words"), ("periodic,0.5", "or w1,w2,... (words)")])
def test_a_word_key_takes_only_its_words(tmp_path, capsys, value, what):
    out = tmp_path / "s"
    assert main(["sweep", "bluerov2-acoustic", "--set", f"links.policy={value}", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert what in err and len(err.strip().splitlines()) == 1 and not out.exists()
    assert main(["sweep", "bluerov2-acoustic", "--set", "links.loss=periodic", "--out", str(out)]) == 2
    assert "links.loss takes numbers" in capsys.readouterr().err and not out.exists()
    with pytest.raises(ScenarioError, match="a word"):
        load_scenario("bluerov2-acoustic").with_values({"links.policy": 1.0})
    with pytest.raises(ScenarioError, match="a word of lower-case"):
        load_scenario("bluerov2-acoustic").with_values({"links.policy": "periodic\x1b[2J"})


@needs_cc
def test_a_sweep_over_the_sending_policy_equals_plain_simulations(tmp_path):
    # issue 27: period x loss x policy; a word axis is a column like a number's, its CSV cell the word
    out = tmp_path / "policy"
    policies = ("periodic", "on-change", "on-change+heartbeat")
    d = SweepDefinition(load_scenario("bluerov2-acoustic"), (Axis("links.policy", policies),
                                                             Axis("links.loss", (0.3,))), duration=3.0)
    from auvsym.sweep import run_sweep
    run_sweep(d, out, workers=1)
    rows = sorted(rows_of(out), key=lambda r: r["grid"])
    assert [r["links.policy"] for r in rows] == list(policies) and all(r["status"] == "ok" for r in rows)
    with (out / "points.csv").open(newline="") as f:
        assert [r["links.policy"] for r in sorted(csv.DictReader(f), key=lambda r: int(r["grid"]))] == list(policies)
    base = load_scenario("bluerov2-acoustic")
    for r in rows:
        s = app.simulate(base.with_values({"links.policy": r["links.policy"], "links.loss": 0.3}), duration=3.0,
                         jit=False).summary
        per_link = s.links["per_link"]
        assert r["link_bits_per_s"] == pytest.approx(sum(x["bits_per_s"] for x in per_link), rel=1e-12)
        assert r["steady_formation_error_max"] == pytest.approx(s.steady_state.formation_error_max, rel=1e-12)
    bits = [r["link_bits_per_s"] for r in rows]
    assert bits[1] < bits[2] < bits[0]  # on-change sends least, the heartbeat adds refreshes, periodic sends most
    summary = json.loads((out / "sweep.json").read_text())
    assert [g["links.policy"] for g in summary["grid"]] == list(policies)
    assert (out / "sweep-heatmaps.png").stat().st_size > 0


def test_definition_points_and_digest():
    sc = load_scenario("paper")
    d = SweepDefinition(sc, (Axis("quantizer.measurement.sigma", (0.2, 0.4)), Axis("gains.k_ev", (500.0, 1000.0, 2000.0))),
                        monte_carlo=3, seed=1)
    pts = d.points()
    assert len(d.grid()) == 6 and len(pts) == 18
    assert len({d.key(p) for p in pts}) == 18
    assert d.grid()[1] == (("quantizer.measurement.sigma", 0.2), ("gains.k_ev", 1000.0))
    other = SweepDefinition(sc, d.axes, monte_carlo=3, seed=2)
    assert other.digest != d.digest and not {d.key(p) for p in pts} & {other.key(p) for p in other.points()}
    with pytest.raises(AuvsymError, match="points"):
        SweepDefinition(sc, (Axis("gains.k_ev", tuple(range(1, 1001))),), monte_carlo=1000)


def test_monte_carlo_draws_are_reproducible_and_inside_the_box():
    sc = load_scenario("paper")
    a, b, c = perturbed(sc, 5, 0), perturbed(sc, 5, 0), perturbed(sc, 5, 1)
    assert [x.eta0 for x in a.agents] == [x.eta0 for x in b.agents]
    assert [x.eta0 for x in a.agents] != [x.eta0 for x in c.agents]
    for base, moved in zip(sc.agents, a.agents):
        d = np.subtract(moved.eta0, base.eta0)
        assert np.all(np.abs(d[:3]) <= BOX["position"]) and np.all(np.abs(d[3:]) <= BOX["attitude"])
        assert np.all(np.abs(np.subtract(moved.nu0, base.nu0)) <= BOX["velocity"])
        assert np.any(d != 0)


def test_with_values_validates_like_a_file():
    sc = load_scenario("paper")
    assert sc.with_values({"gains.k_ev": 500.0}).gains.k_ev == 500.0
    with pytest.raises(ScenarioError, match="quantizer.measurement.sigma"):
        sc.with_values({"quantizer.measurement.sigma": 1.5})


def test_aggregate_of_monte_carlo_rows():
    grid = [(("k", 1.0),), (("k", 2.0),)]
    rows = [{"grid": 0, "status": "ok", "m": 1.0}, {"grid": 0, "status": "ok", "m": 3.0},
            {"grid": 0, "status": "diverged", "m": None}, {"grid": 1, "status": "failed", "m": None}]
    g0, g1 = aggregate(rows, grid, ["m"])
    assert g0["runs"] == 3 and g0["diverged_fraction"] == pytest.approx(1 / 3)
    assert g0["m"] == {"mean": 2.0, "std": 1.0, "max": 3.0}
    assert g1["m"] is None and g1["failed"] == 1 and g1["k"] == 2.0


def test_a_row_that_reached_its_run_has_every_column_in_csv_order_and_one_refused_before_only_its_identity():
    keys = ["gains.k_ev"]
    head = dict(key="k", grid=0, draw=None, seed=None, values=(("gains.k_ev", 500.0),))
    full = SweepRow(**head, reached=True, metrics={"tau_peak": 3.0}).to_dict()
    assert list(full) == SweepRow.columns(keys) and full["tau_peak"] == 3.0 and full["switches"] is None
    assert full["status"] == "ok" and full["gains.k_ev"] == 500.0
    refused = SweepRow(**head, status=RowStatus.INADMISSIBLE, reason="why").to_dict()
    assert list(refused) == ["key", "grid", "draw", "seed", "gains.k_ev", "status", "reason", "wall_time_s"]
    assert refused["status"] == "inadmissible" and refused["status"] in STATUSES


def test_files_resume_drop_a_torn_line_and_never_mix_definitions(tmp_path):
    cols = ["key", "grid", "status"]
    points = {"p1": (0, None), "p2": (1, None), "p3": (2, None)}
    f = SweepFiles(tmp_path, {"d": 1}, "a" * 64, cols, points)
    f.append({"key": "p1", "grid": 0, "draw": None, "status": "ok"})
    f.append({"key": "p2", "grid": 1, "draw": None, "status": "diverged"})
    with open(tmp_path / "points.jsonl", "a") as h:
        h.write('{"key": "p3", "gri')  # a run killed mid-write
    again = SweepFiles(tmp_path, {"d": 1}, "a" * 64, cols, points)
    assert again.done == {"p1", "p2"}
    assert (tmp_path / "points.csv").read_text().splitlines() == ["key,grid,status", "p1,0,ok", "p2,1,diverged"]
    new = SweepFiles(tmp_path, {"d": 2}, "b" * 64, cols, points, notify=lambda _: None)
    assert new.done == set() and (tmp_path / "points.jsonl").read_text() == ""
    old = tmp_path / "previous" / ("a" * 16)
    assert len((old / "points.jsonl").read_text().splitlines()) == 2  # kept, the torn line dropped


# ----- real clusters ----------------------------------------------------------------

def rows_of(out):
    return [json.loads(line) for line in (out / "points.jsonl").read_text().splitlines()]


SIX = ["--set", "quantizer.measurement.sigma=0.2,0.4,0.6", "--set", "quantizer.input.delta=0.1,0.2"]


@needs_cc
def test_a_sweep_on_a_tcp_cluster_equals_plain_simulations(cluster, tmp_path, capsys):
    address, _ = cluster
    out = tmp_path / "sweep"
    assert main(["sweep", "paper", *SIX, "--duration", "0.3", "--scheduler", address, "--out", str(out)]) == 0
    rows = rows_of(out)
    assert len(rows) == 6 and len({r["key"] for r in rows}) == 6
    assert all(r["status"] == "ok" for r in rows)
    summary = json.loads((out / "sweep.json").read_text())
    assert summary["totals"]["ok"] == 6 and summary["scheduler"] == address
    assert (out / "sweep-heatmaps.png").stat().st_size > 0
    base = load_scenario("paper")
    for r in rows:
        sc = base.with_values({"quantizer.measurement.sigma": r["quantizer.measurement.sigma"],
                               "quantizer.input.delta": r["quantizer.input.delta"]})
        # the chunk in the CasADi VM: bit for bit the compiled one (test_fleet_step), without a compile per point
        s = app.simulate(sc, duration=0.3, jit=False).summary
        expected = {**{f"steady_{m}": getattr(s.steady_state, m) for m in ("position_error_max", "centroid_error")},
                    **{f"final_{m}": getattr(s.final, m) for m in ("position_error_max", "formation_error_max")},
                    "tau_peak": float(np.max(s.tau_peak)), "switches": int(np.sum(s.switches)),
                    # issue 16: the load and V3's jumps of the same run
                    "bits_periodic_per_link": s.communication["periodic_bits_per_s"]["mean"],
                    "bits_on_change_per_link": s.communication["on_change_bits_per_s"]["mean"],
                    "command_changes_per_s": float(np.mean(s.actuation["quantized_changes_per_s"])),
                    "v3_jump_increase": s.v3_jumps["jump_increase"], "v3_jumps": s.v3_jumps["jumps"]}
        for k, v in expected.items():
            assert r[k] == pytest.approx(v, rel=1e-12, abs=0), k
    assert set(METRIC_COLUMNS) <= set((out / "points.csv").read_text().splitlines()[0].split(","))


@pytest.mark.slow  # 20 s
@needs_cc
def test_a_sweep_survives_a_worker_killed_mid_point(cluster, tmp_path):
    address, workers = cluster
    out = tmp_path / "sweep"
    proc = subprocess.Popen([sys.executable, "-m", "auvsym", "sweep", "paper", *SIX, "--duration", "1.0",
                             "--scheduler", address, "--out", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and not (out / "points.jsonl").exists() or not rows_of(out):
        time.sleep(0.2)
        assert time.time() < deadline and proc.poll() is None
    os.killpg(workers[0].pid, signal.SIGKILL)  # while it runs its next point
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr
    rows = rows_of(out)
    assert len(rows) == 6 and len({r["key"] for r in rows}) == 6 and all(r["status"] == "ok" for r in rows)


@pytest.mark.slow  # 22 s; the fast suite has the resume logic on files (test_files_resume_...)
@needs_cc
def test_an_interrupted_sweep_resumes_without_recomputing(tmp_path):
    out = tmp_path / "sweep"
    argv = [sys.executable, "-m", "auvsym", "sweep", "paper", "--set", "gains.k_ev=600,800,1000,1200",
            "--duration", "0.3", "--workers", "1", "--out", str(out)]
    # an empty compile cache: each point compiles (about a second), so the sweep is still running at the signal
    env = dict(os.environ, AUVSYM_CACHE=str(tmp_path / "cache"))
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 120
    while not ((out / "points.jsonl").exists() and rows_of(out)):
        time.sleep(0.1)
        assert time.time() < deadline and proc.poll() is None
    proc.send_signal(signal.SIGINT)
    proc.communicate(timeout=60)
    assert proc.returncode == 130
    first = rows_of(out)
    assert 1 <= len(first) < 4
    res = subprocess.run(argv, capture_output=True, text=True, timeout=300, env=env)
    assert res.returncode == 0, res.stderr
    rows = rows_of(out)
    assert len(rows) == 4 and len({r["key"] for r in rows}) == 4
    assert rows[:len(first)] == first  # the finished points were kept, not run again
    assert f"{4 - len(first)} run now, {len(first)} done before" in res.stdout


@needs_cc
def test_monte_carlo_rows_and_their_aggregates(tmp_path, capsys):
    out = tmp_path / "mc"
    assert main(["sweep", "paper", "--set", "gains.k_ev=1000", "--monte-carlo", "3", "--seed", "4",
                 "--duration", "0.2", "--workers", "1", "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    rows = sorted(rows_of(out), key=lambda r: r["draw"])
    assert [r["draw"] for r in rows] == [0, 1, 2] and all(r["seed"] == 4 for r in rows)
    finals = np.array([r["final_position_error_max"] for r in rows])
    assert len(set(finals)) == 3  # three different initial states
    (g,) = summary["grid"]
    assert g["runs"] == 3 and g["diverged_fraction"] == 0.0
    assert g["final_position_error_max"] == pytest.approx({"mean": finals.mean(), "std": finals.std(),
                                                           "max": finals.max()}, rel=1e-15)
    assert summary == json.loads((out / "sweep.json").read_text())


def test_a_point_beyond_delta_uniqueness_is_an_inadmissible_row():
    # eq. (49) has a unique tau only for delta < 1/x* = 0.8336: the point is a row with the reason
    from auvsym.sweep_point import run_point
    sc = load_scenario("paper")
    d = SweepDefinition(sc, (Axis("quantizer.input.delta", (0.9,)),))
    p = d.points()[0]
    row = run_point(sc, p, 0, 0.1, d.key(p)).to_dict()  # the row as points.jsonl holds it
    assert row["status"] == "inadmissible" and "1/x*" in row["reason"] and "quantizer.input.delta" in row["reason"]


def test_a_sweep_json_that_is_not_ours_is_moved_aside_never_followed(tmp_path):
    # sweep.json names the directory an older sweep is moved to: only a hex
    # digest is used as a path; anything else is "unidentified", and nothing is lost
    out = tmp_path / "out"
    out.mkdir()
    (out / "sweep.json").write_text(json.dumps({"digest": "../../escaped"}))
    (out / "points.jsonl").write_text('{"key": "x", "grid": 0}\n')
    SweepFiles(out, {"d": 1}, "c" * 64, ["key"], {})
    assert not (tmp_path / "escaped").exists() and not list(tmp_path.glob("*scaped*"))
    assert (out / "previous" / "unidentified" / "points.jsonl").read_text() == '{"key": "x", "grid": 0}\n'
    (out / "sweep.json").write_text(json.dumps({"digest": "../../escaped"}))
    SweepFiles(out, {"d": 1}, "c" * 64, ["key"], {})  # a second time: a directory of its own
    assert (out / "previous" / "unidentified-2" / "sweep.json").exists()


@pytest.mark.parametrize("duration,what", [(40.0, "reference.position[2]"), (1e-5, "shorter than one control period")])
def test_a_sweep_duration_is_checked_once_before_any_point_runs(tmp_path, duration, what):
    # the reference over --duration, as --set simulation.duration= checks it, and the horizon's one rule
    text = (Path(app.__file__).parent / "data" / "scenarios" / "paper.toml").read_text()
    path = tmp_path / "dom.toml"
    path.write_text(text.replace('"0.05*t"]', '"0.05*t + sqrt(30-t)"]').replace("duration = 60.0", "duration = 1.0"))
    with pytest.raises(AuvsymError, match=re.escape(what)):
        SweepDefinition(load_scenario(str(path)), (Axis("gains.k_ev", (500.0,)),), duration=duration)


def test_a_sweep_duration_is_not_held_to_the_scenarios_dt_when_dt_is_swept():
    # each point's own dt decides (its plan checks it); the scenario's 1e-4 s must not refuse 5e-5 s
    sc = load_scenario("paper")
    SweepDefinition(sc, (Axis("simulation.dt", (1e-5, 2e-5)),), duration=5e-5)
    with pytest.raises(AuvsymError, match="shorter than one control period"):
        SweepDefinition(sc, (Axis("gains.k_ev", (500.0,)),), duration=5e-5)


def test_a_nominal_row_has_no_seed_and_a_draw_has_the_sweeps():
    from auvsym.sweep_definition import Point
    from auvsym.sweep_point import row_head
    nominal, draw = Point(0, (("gains.k_ev", 500.0),), None), Point(0, (("gains.k_ev", 500.0),), 2)
    assert row_head(nominal, 7, "k").to_dict()["seed"] is None
    assert row_head(draw, 7, "k").to_dict()["seed"] == 7
