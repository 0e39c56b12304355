"""Issue 30: the controller and the vehicle as FMI 2.0 Co-Simulation FMUs,
validated by FMPy and co-simulated by a small master loop over FMPy's FMI 2
slave API against `auvsym simulate` of the same single-agent scenario."""

import re
import shutil
import subprocess
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from auvsym import app
from auvsym.cli import main
from auvsym.closed_loop import FleetClosedLoop
from auvsym.control_law import controller_function
from auvsym.scenario import load_scenario

fmpy = pytest.importorskip("fmpy")
from fmpy import extract, read_model_description  # noqa: E402
from fmpy.fmi2 import FMU2Slave  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

CC = shutil.which("cc") or shutil.which("gcc")
pytestmark = [pytest.mark.skipif(CC is None, reason="no C compiler"), pytest.mark.xdist_group("fmu")]
#: FMI 2.0's structured names: an identifier, optionally with a 1-based index, or der(...) of one.
STRUCTURED = re.compile(r"(der\()?[A-Za-z_][A-Za-z0-9_]*(\[[1-9][0-9]*\])?\)?")


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    d = tmp_path_factory.mktemp("fmu")
    scenario = load_scenario("remus-alone")  # one REMUS 100, no neighbour: consensus 0
    res = app.codegen(scenario, out=d / "out", fmu=True)
    return scenario, res.fmus


def slave(path):
    md = read_model_description(str(path))
    s = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)), modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName=Path(path).stem)
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    return s, {v.name: v.valueReference for v in md.modelVariables}, md


def test_every_fmu_passes_fmpys_validator(fmus):
    _, paths = fmus
    assert set(paths) == {"controller", "plant"}
    for path in paths.values():
        assert validate_fmu(str(path)) == []


def test_names_are_structured_with_units_and_descriptions(fmus):
    _, paths = fmus
    for path in paths.values():
        root = ET.fromstring(zipfile.ZipFile(path).read("modelDescription.xml"))
        assert root.get("variableNamingConvention") == "structured" and root.get("fmiVersion") == "2.0"
        units = {u.get("name") for u in root.iter("Unit")}
        variables = list(root.iter("ScalarVariable"))
        refs = [int(v.get("valueReference")) for v in variables]
        assert len(set(refs)) == len(refs)  # no aliasing: each variable its own slot
        for v in variables:
            assert STRUCTURED.fullmatch(v.get("name")), v.get("name")
            assert v.get("description")
            unit = v.find("Real").get("unit")
            assert unit is None or unit in units
            if v.get("causality") != "parameter" or v.get("name").startswith(("eta0", "nu0")):
                assert unit is not None, v.get("name")


def test_the_sources_build_the_fmu_elsewhere(fmus, tmp_path):
    _, paths = fmus
    z = zipfile.ZipFile(paths["controller"])
    names = z.namelist()
    assert "binaries/linux64/auvsym_controller.so" in names
    z.extractall(tmp_path)
    src = tmp_path / "sources"
    so = tmp_path / "rebuilt.so"
    subprocess.run([CC, "-shared", "-fPIC", "-O2", "-ffp-contract=off", f"-I{src}", *map(str, src.glob("*.c")), "-o",
                    str(so), "-lm"], check=True, capture_output=True)
    syms = subprocess.run(["nm", "-D", "--defined-only", str(so)], capture_output=True, text=True, check=True).stdout
    assert {"fmi2Instantiate", "fmi2DoStep", "fmi2GetReal", "fmi2SetReal"} <= {ln.split()[-1] for ln in syms.splitlines()}


def test_the_gains_are_tunable_parameters(fmus):
    """tau from the FMU against the CasADi Function at the same inputs, with
    a gain changed through fmi2SetReal."""
    scenario, paths = fmus
    c, vr, _ = slave(paths["controller"])
    rng = np.random.default_rng(4)
    x = np.r_[rng.normal(size=6) * [5, 5, 5, 0.3, 0.3, 0.3], rng.normal(size=6), rng.normal(size=6) * 0.1,
              rng.normal(size=18) * 0.5, scenario.agents[0].offset]
    inputs = [vr[n] for n in (f"{k}[{i + 1}]" for k, m in (("eta", 6), ("nu", 6), ("consensus", 3),
                                                               ("consensus_rate", 3), ("ref", 9), ("att_ref", 9),
                                                               ("offset", 3)) for i in range(m))]
    gains = scenario.gains_vector().copy()
    gains[0] = 0.9
    c.setReal([vr["k_e1"]], [0.9])
    c.setReal(inputs, list(x))
    c.doStep(0.0, scenario.simulation.dt)
    got = np.array(c.getReal([vr[f"tau[{k + 1}]"] for k in range(6)]))
    split = np.split(x, np.cumsum([6, 6, 3, 3, 9, 9])[:6])
    want = np.array(controller_function(scenario.agents[0].model)(*split, gains)[0]).ravel()
    assert np.array_equal(got, want)  # the same C as the VM (SPEC section 10): bit for bit
    c.terminate()
    c.freeInstance()


def cosimulate(scenario, paths, duration):
    """A master loop over the two slaves: at each period the controller reads
    the plant's state, the reference and the offset, and its quantized
    command drives the plant over the period (SPEC section 10's order)."""
    c, cv, _ = slave(paths["controller"])
    p, pv, _ = slave(paths["plant"])
    loop = FleetClosedLoop(scenario)
    t = ca.SX.sym("t")
    reference = ca.Function("reference", [t], list(loop.reference(t)))
    inputs = [cv[f"{k}[{i + 1}]"] for k, m in (("eta", 6), ("nu", 6), ("consensus", 3), ("consensus_rate", 3),
                                                ("ref", 9), ("att_ref", 9), ("offset", 3)) for i in range(m)]
    state = [pv[f"eta[{k + 1}]"] for k in range(6)] + [pv[f"nu[{k + 1}]"] for k in range(6)]
    # the paper's ideal actuation: q(tau) is the force; with actuators, the controller's commands drive the plant's
    m = sum(1 for name in pv if name.startswith("u_cmd["))
    drive = [pv[f"u_cmd[{k + 1}]"] for k in range(m)] or [pv[f"force[{k + 1}]"] for k in range(6)]
    command = [cv[f"u_cmd[{k + 1}]"] for k in range(m)] or [cv[f"q_tau[{k + 1}]"] for k in range(6)]
    dt = scenario.simulation.dt
    xs = []
    for k in range(int(round(duration / dt))):
        x = np.array(p.getReal(state))
        xs.append(x)
        ref, att = (np.array(v).ravel() for v in reference(k * dt))
        c.setReal(inputs, list(np.r_[x, np.zeros(6), ref, att, scenario.agents[0].offset]))
        c.doStep(k * dt, dt)
        p.setReal(drive, c.getReal(command))
        p.doStep(k * dt, dt)
    for s in (c, p):
        s.terminate()
        s.freeInstance()
    return np.array(xs)


def test_the_two_fmus_co_simulated_equal_auvsym_simulate(fmus):
    scenario, paths = fmus
    duration = 0.5
    xs = cosimulate(scenario, paths, duration)
    run = app.simulate(scenario, duration=duration, save_every=1)
    eta, nu = run.data["eta"][:, 0, :], run.data["nu"][:, 0, :]
    assert xs.shape == (len(run.data["t"]), 12) == (5000, 12)
    assert np.abs(xs[:, :6] - eta).max() <= 1e-9 and np.abs(xs[:, 6:] - nu).max() <= 1e-9
    assert np.abs(eta[-1] - eta[0]).max() > 1e-3  # the vehicle moved: a trajectory, not a fixed point


def one_rov(tmp_path):
    """One BlueROV2 Heavy of the built-in formation on its 8 thrusters, alone, 0.5 m off its place."""
    text = (Path(app.__file__).parent / "data" / "scenarios" / "bluerov2-formation.toml").read_text()
    head, rest = text.split("[[agent]]", 1)
    first, *_, last = rest.split("[[agent]]")
    text = head + "[[agent]]" + first + "[graph]" + last.split("[graph]", 1)[1]
    text = (text.replace("edges = [[1, 2], [1, 3]]", "edges = []").replace('name = "bluerov2-formation"', 'name = "rov"')
            .replace("eta0 = [0.05, 0.0, 0.0, 0, 0, 0]", "eta0 = [0.5, 0.0, 0.0, 0, 0, 0]"))
    path = tmp_path / "rov.toml"
    path.write_text(text)
    return load_scenario(str(path))


def test_with_thrusters_the_fmus_carry_the_allocation_and_the_actuators(tmp_path):
    """The BlueROV2 on its 8 thrusters: the controller FMU outputs their
    commands, the plant FMU keeps their lag and limits; co-simulated, they
    equal auvsym simulate under [actuation] model = "vehicle"."""
    scenario = one_rov(tmp_path)
    assert not scenario.actuation.ideal
    paths = app.codegen(scenario, out=tmp_path / "out", fmu=True).fmus
    for path in paths.values():
        assert validate_fmu(str(path)) == []
    _, cv, _ = slave(paths["controller"])
    assert sum(1 for name in cv if name.startswith("u_cmd[")) == 8
    duration = 2.0
    xs = cosimulate(scenario, paths, duration)
    run = app.simulate(scenario, duration=duration, save_every=1)
    assert xs.shape == (len(run.data["t"]), 12) == (400, 12)
    assert np.abs(xs[:, :6] - run.data["eta"][:, 0, :]).max() <= 1e-9
    assert np.abs(xs[:, 6:] - run.data["nu"][:, 0, :]).max() <= 1e-9
    assert np.abs(run.data["eta"][-1, 0] - run.data["eta"][0, 0]).max() > 1e-2  # it moved


def test_fmu_refuses_what_it_does_not_cover(tmp_path, capsys):
    assert main(["codegen", "paper-admissible", "--fmu", "--precision", "single", "--out", str(tmp_path / "o")]) == 2
    assert "double precision" in capsys.readouterr().err
    # a disturbance the plant FMU would not apply: the controller's FMU only, and the reason said
    text = (Path(app.__file__).parent / "data" / "scenarios" / "remus-alone.toml").read_text()
    path = tmp_path / "dist.toml"
    path.write_text(text + "\n[disturbance]\nforce = [2.0, 1.0, 0.5, 0.0, 0.1, 0.1]\n")
    assert main(["codegen", str(path), "--fmu", "--out", str(tmp_path / "d")]) == 0
    assert "no plant FMU" in capsys.readouterr().out
    assert (tmp_path / "d" / "auvsym_controller.fmu").is_file()
    assert not (tmp_path / "d" / "auvsym_controller_plant.fmu").exists()
