"""Users' own controllers (SPEC section 6): the interface check, and the same
file verified, simulated and exported; the mutation suite (issue 15): every
plausible slip in the law that breaks Theorem 1's conclusion is caught by
``auvsym verify paper-admissible --controller FILE`` at the default budget."""

import contextlib
import io
import json
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest

from auvsym import app
from auvsym.cli import main
from auvsym.control_law import INPUTS, OUTPUTS, controller_function
from auvsym.scenario import load_scenario
from auvsym.user_controller import ControllerFileError, load_controller

from mutants import MUTATIONS, law

# its module fixtures are computed once: every test of the module on one xdist worker
pytestmark = pytest.mark.xdist_group("user_controller")

#: Mutations that verify catches (exit 1, eq54 named). The others of
#: `MUTATIONS` are not caught, and rightly so on this scenario: their edit
#: adds a term linear in e_v that -k_ev |e_v|^2 (k_ev = 1000) dominates, and
#: eq. (54) holds for them on the samples and the optimizer's points
#: (README, "Your own controller"). Which ones are caught is a regression pin:
#: copied from auvsym's output, not an independent oracle.
CAUGHT = ("no-M-alpha-dot", "no-coriolis", "no-damping", "alpha-frame", "k-ev-sign", "k-ev-gain",
          "alpha-dot-frozen", "offset-ignored", "consensus-sign", "alpha-T-inverse", "tau-equals-A")


@pytest.fixture(scope="module")
def vehicle():
    return load_scenario("paper-admissible").agents[0].model


def _save(f, tmp_path, name):
    path = tmp_path / f"{name}.casadi"
    f.save(str(path))
    return path


def _interface(names=None, sizes=None, outputs=None):
    names = names or [n for n, *_ in INPUTS]
    sizes = sizes or [s for _, s, *_ in INPUTS]
    syms = [ca.SX.sym(n, s) for n, s in zip(names, sizes)]
    outs = outputs or [n for n, *_ in OUTPUTS]
    return ca.Function("f", syms, [ca.SX.zeros(6) + syms[0][0]] * len(outs), names, outs)


@pytest.mark.parametrize("make, words", [
    (lambda: _interface(names=["eta", "nu", "consensus", "consensus_rate", "ref", "att", "offset", "gains"]),
     ["input 5", "'att'", "'att_ref'"]),
    (lambda: _interface(sizes=[6, 6, 3, 3, 6, 9, 3, 6]), ["'ref'", "6x1", "9x1"]),
    (lambda: _interface(outputs=["tau", "e_v"]), ["2 outputs", "alpha(6)"]),
    (lambda: ca.Function("f", [ca.SX.sym("eta", 6)], [2 * ca.SX.sym("x", 6)], ["eta"], ["tau"],
                         {"allow_free": True}), ["1 inputs"]),
])
def test_a_controller_with_the_wrong_interface_is_refused_naming_it(tmp_path, make, words):
    path = _save(make(), tmp_path, "bad")
    with pytest.raises(ControllerFileError) as exc:
        load_controller(path)
    assert all(w in str(exc.value) for w in words), str(exc.value)
    assert str(path) in str(exc.value)


def test_free_symbols_missing_files_and_garbage_are_refused(tmp_path):
    syms = [ca.MX.sym(n, s) for n, s, *_ in INPUTS]
    free = ca.MX.sym("k_hidden")
    f = ca.Function("f", syms, [syms[0] * free] * 3, [n for n, *_ in INPUTS], [n for n, *_ in OUTPUTS],
                    {"allow_free": True})
    with pytest.raises(ControllerFileError, match="free symbols"):
        load_controller(_save(f, tmp_path, "free"))
    with pytest.raises(ControllerFileError, match="not found"):
        load_controller(tmp_path / "nothing.casadi")
    (tmp_path / "junk.casadi").write_text("not a function")
    with pytest.raises(ControllerFileError, match="not a CasADi Function"):
        load_controller(tmp_path / "junk.casadi")


@pytest.mark.parametrize("command", ["verify", "simulate", "codegen"])
def test_the_cli_exits_2_naming_the_input(tmp_path, capsys, command):
    path = _save(_interface(sizes=[6, 6, 3, 3, 9, 9, 3, 5]), tmp_path, "bad")
    assert main([command, "paper", "--controller", str(path)]) == 2
    err = capsys.readouterr().err
    assert "'gains'" in err and "6x1" in err and len(err.strip().splitlines()) == 1


def test_the_paper_law_as_a_file_simulates_bit_for_bit_like_the_builtin(tmp_path, vehicle):
    # the same Function saved and loaded: the same generated C, the same trajectory
    path = _save(controller_function(vehicle), tmp_path, "paper_law")
    sc = load_scenario("paper-admissible")
    mine = app.simulate(sc, controller=str(path), duration=0.05)
    builtin = app.simulate(sc, controller="c", duration=0.05)
    for k in ("eta", "nu", "tau", "q_tau"):
        assert np.array_equal(mine.data[k], builtin.data[k]), k
    assert mine.summary.controller_file["sha256"] == load_controller(path).sha256


def test_a_user_controller_exports_compiles_and_matches_its_function(tmp_path, vehicle):
    f = law(vehicle, "no-damping", name="my_law")
    path = _save(f, tmp_path, "my_law")
    res = app.codegen("paper-admissible", out=tmp_path / "cg", compile=True, controller=path)
    m = res.generated.manifest
    assert m["controller"] == {"source": "file", "sha256": load_controller(path).sha256, "function": "my_law"}
    assert str(tmp_path) not in (tmp_path / "cg" / "manifest.json").read_text()  # no paths in the files
    c = ca.external(res.generated.prefix, str(res.library))
    rng = np.random.default_rng(4)
    for _ in range(5):  # compiled C against the loaded Function, on random inputs
        args = [rng.normal(size=s) * (0.3 if name == "eta" else 1) for name, s, *_ in INPUTS]
        args[7] = np.array([0.5, 1.0, 1000.0, 0.05, 0.2, 0.02])
        for a, b in zip(c(*args), f(*args)):
            assert np.array(a) == pytest.approx(np.array(b), rel=1e-12, abs=1e-12)


def _verify_cli(path):
    r = subprocess.run([sys.executable, "-m", "auvsym", "verify", "paper-admissible", "--controller", str(path),
                        "--json"], capture_output=True, text=True)
    return r.returncode, json.loads(r.stdout)


def test_the_exact_law_passes_and_the_dropped_M_alpha_dot_is_caught(tmp_path, vehicle):
    # the slip the old sampler missed (1 violation in 40 000): caught now at the
    # default budget, by the consensus-manifold samples and the optimizer
    out, err = io.StringIO(), io.StringIO()
    codes = {}
    for name in (None, "no-M-alpha-dot"):
        path = _save(law(vehicle, name), tmp_path, name or "exact")
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            codes[name] = main(["verify", "paper-admissible", "--controller", str(path), "--json"])
        d = json.loads(out.getvalue())
        out.seek(0), out.truncate()
        eq54 = {c["id"]: c for c in d["checks"]}["eq54"]
        assert d["controller"]["source"] == "file"
        if name is None:
            assert codes[name] == 0 and d["blocking"] == [] and eq54["verdict"] == "holds"
        else:
            assert codes[name] == 1 and d["blocking"] == ["eq54"] and eq54["verdict"] == "fails"
            assert eq54["violations"] > 0 and eq54["falsification"]["violates"]


@pytest.mark.slow
@pytest.mark.parametrize("mutation", CAUGHT)
def test_every_mutation_is_caught_at_the_default_budget(tmp_path, vehicle, mutation):
    code, d = _verify_cli(_save(law(vehicle, mutation), tmp_path, mutation))
    assert code == 1 and "eq54" in d["blocking"], (mutation, d["blocking"])


def test_the_mutation_list_is_what_the_readme_says():
    from pathlib import Path
    readme = (Path(__file__).parents[1] / "README.md").read_text()
    assert set(CAUGHT) <= set(MUTATIONS) and len(CAUGHT) >= 8
    for mutation in MUTATIONS:
        assert f"`{mutation}`" in readme, mutation
