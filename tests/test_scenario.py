"""SPEC section 11: scenario loading and validation, through the CLI (exit 2, one line)."""

import dataclasses
import json
import re
from pathlib import Path

import pytest

from auvsym.cli import main
from auvsym.errors import ScenarioError
from auvsym.scenario import (InputQuantizer, MeasurementQuantizer, builtin_scenarios, load_scenario,
                             scenario_to_toml)

PAPER = (Path(__file__).parents[1] / "auvsym" / "data" / "scenarios" / "paper.toml").read_text()


def test_builtin_paper_values(paper):
    assert paper.n == 3 and paper.sigma == 0.8 and paper.delta == 0.2 and paper.tau_min == 0.02
    assert [a.offset for a in paper.agents] == [(10, 10, 0), (10, -10, 0), (-10, 10, -10)]
    assert [a.eta0[:3] for a in paper.agents] == [(10, -12, 10), (26, -13, -20), (-11, -5, -10)]
    assert (paper.gains.k_e1, paper.gains.k_e2, paper.gains.k_ev) == (0.5, 1.0, 1000.0)
    assert paper.graph.laplacian.tolist() == [[2, -1, -1], [-1, 1, 0], [-1, 0, 1]]


def test_builtin_admissible_differs_only_in_sigma(paper):
    adm = load_scenario("paper-admissible")
    assert adm.sigma == 0.4
    assert adm.with_changes(measurement=paper.measurement, name="paper",
                            description=paper.description) == paper


def test_builtins_listed():
    names = [n for n, _ in builtin_scenarios()]
    assert {"paper", "paper-admissible"} <= set(names)


def write(tmp_path, text, name="bad.toml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


BAD = [  # (edit of paper.toml, key in the message, value in the message)
    (lambda s: s.replace("k_e1 = 0.5", "k_e1 = 0.5\nk_e3 = 1.0"), "gains.k_e3", "1.0"),
    (lambda s: s + "\n[extra]\nx = 1\n", "extra", "{'x': 1}"),
    (lambda s: s.replace("k_e2 = 1.0", 'k_e2 = "one"'), "gains.k_e2", "'one'"),
    (lambda s: s.replace("k_ev = 1000.0", "k_ev = true"), "gains.k_ev", "True"),
    (lambda s: s.replace("sigma = 0.8", "sigma = 1.2"), "quantizer.measurement.sigma", "1.2"),
    (lambda s: s.replace("sigma = 0.8", "sigma = 0"), "quantizer.measurement.sigma", "0"),
    (lambda s: s.replace("delta = 0.2", "delta = 1.5"), "quantizer.input.delta", "1.5"),
    (lambda s: s.replace("delta = 0.2", "delta = 0.85"), "quantizer.input.delta", "0.85"),
    (lambda s: s.replace("k_e1 = 0.5", "k_e1 = -0.5"), "gains.k_e1", "-0.5"),
    (lambda s: s.replace("epsilon = 0.05", "epsilon = 0"), "gains.epsilon", "0"),
    (lambda s: s.replace("edges = [[1, 2], [1, 3]]", "edges = [[1, 2], [1, 4]]"), "graph.edges[1]", "[1, 4]"),
    (lambda s: s.replace("edges = [[1, 2], [1, 3]]", "edges = [[1, 2]]").replace("weights = [1.0, 1.0]", ""),
     "graph.edges", "[[1, 2]]"),
    (lambda s: s.replace('"0.05*t"]', '"__import__(\'os\').system(\'x\')"]'), "reference.position[2]",
     "__import__('os').system('x')"),
    (lambda s: s.replace('attitude = ["0", "0",', 'attitude = ["0", "1.6",'), "reference.attitude[1]", "1.6"),
    (lambda s: s.replace("eta0 = [10, -12, 10, 0, 0, 0]", "eta0 = [10, -12, 10, 0, 1.5702, 0]"),
     "agent[1].eta0[4]", "1.5702"),
    (lambda s: re.sub(r"offset = \[10, -10, 0\].*\n", "", s), "agent[2].offset", "None"),
    (lambda s: s.replace('kind = "logarithmic"', 'kind = "uniform"'), "quantizer.measurement.kind", "'uniform'"),
    (lambda s: s.replace('integrator = "rk"', 'integrator = "euler"'), "simulation.integrator", "'euler'"),
    (lambda s: s.replace("weights = [1.0, 1.0]", "weights = [1.0, -2.0]"), "graph.weights[1]", "-2.0"),
    (lambda s: re.sub(r'vehicle = "remus100".*', 'vehicle = "nautilus"', s, count=1),
     "agent[1].vehicle", "'nautilus'"),
    (lambda s: s.replace('mode = "exact"', 'mode = "distributed"').replace("pinned = true", ""),
     "agent.pinned", "False"),
    (lambda s: s.replace("dt = 1e-4", "dt = 100.0"), "simulation.dt", "100.0"),
    (lambda s: s.replace("[gains]", "[gains\n"), "<file>", "bad.toml"),
]


@pytest.mark.parametrize("edit,key,value", BAD, ids=[b[1] + ":" + b[2][:20] for b in BAD])
def test_bad_scenario_exits_2_with_file_key_value(tmp_path, capsys, edit, key, value, monkeypatch):
    path = write(tmp_path, edit(PAPER))
    monkeypatch.chdir(tmp_path)
    assert main(["show", path]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert "Traceback" not in captured.err
    assert path in lines[0] and key in lines[0] and value in lines[0], lines[0]


def test_unknown_scenario_and_missing_file(capsys):
    assert main(["show", "no-such-scenario"]) == 2
    assert "no-such-scenario" in capsys.readouterr().err
    assert main(["show", "/nonexistent/x.toml"]) == 2


def test_usage_error_exits_2(capsys):
    assert main(["frobnicate"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


@pytest.mark.parametrize("name", ["paper", "paper-admissible"])
def test_show_round_trip(tmp_path, capsys, name):
    assert main(["show", name]) == 0
    toml_text = capsys.readouterr().out
    path = write(tmp_path, toml_text, "resolved.toml")
    assert main(["show", name, "--json"]) == 0
    original = json.loads(capsys.readouterr().out)
    assert main(["show", path, "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == original
    assert load_scenario(path) == load_scenario(name)


def test_minimal_scenario_takes_defaults(tmp_path):
    path = write(tmp_path, """
[[agent]]
eta0 = [0, 0, 0, 0, 0, 0]
offset = [1, 0, 0]
[[agent]]
eta0 = [5, 0, 0, 0, 0, 0]
offset = [-1, 0, 0]
[graph]
edges = [[1, 2]]
[gains]
k_e1 = 1
k_e2 = 1
k_ev = 10
""", "min.toml")
    s = load_scenario(path)
    assert s.name == "min" and s.measurement.kind == "none" and s.input.kind == "none"
    assert s.sigma == 0 and s.delta == 0 and s.tau_min == 0
    assert s.simulation.dt == 1e-4 and s.gains.epsilon == 0.05 and s.agents[0].vehicle == "remus100"
    assert s.disturbance is None
    assert load_scenario(write(tmp_path, scenario_to_toml(s), "again.toml")) == s


def test_disturbance_table(tmp_path):
    text = PAPER + """
[disturbance]
force = [2.0, 1.0, 0.5, 0.0, 0.1, 0.1]
noise_bound = [0.5, 0.5, 0.5, 0.05, 0.05, 0.05]
measurement_noise = 0.01
seed = 3
"""
    s = load_scenario(write(tmp_path, text, "dist.toml"))
    assert s.disturbance.seed == 3
    assert s.disturbance.d_bar == pytest.approx((4 + 1 + 0.25 + 0.02) ** 0.5 + (0.75 + 0.0075) ** 0.5)


def test_digest_is_stable(paper):
    assert re.fullmatch(r"[0-9a-f]{64}", paper.digest)
    assert load_scenario("paper").digest == paper.digest


@pytest.mark.parametrize("change,key", [
    (lambda sc: {"measurement": MeasurementQuantizer("logarithmic", 5.0, 0.01)}, "quantizer.measurement.sigma"),
    (lambda sc: {"input": InputQuantizer("hysteresis", 0.9, 0.02)}, "quantizer.input.delta"),
    (lambda sc: {"name": "../x"}, "name"),
    (lambda sc: {"gains": dataclasses.replace(sc.gains, k_ev=-1.0)}, "gains.k_ev"),
    (lambda sc: {"simulation": dataclasses.replace(sc.simulation, dt=1e3)}, "simulation.dt"),
])
def test_with_changes_validates_like_a_file(paper, change, key):
    with pytest.raises(ScenarioError, match=re.escape(key + " = ")):
        paper.with_changes(**change(paper))


def test_with_changes_keeps_what_it_does_not_change(paper):
    other = paper.with_changes(measurement=MeasurementQuantizer("none", 0.0, 0.01))
    assert other.sigma == 0.0 and other.agents == paper.agents and other.graph == paper.graph
    assert [a.model for a in other.agents] == [a.model for a in paper.agents]
