"""The fleet step: the same arithmetic as the monolithic construction
(tests/reference_step.py, the oracle), bit for bit, with generated code whose
size does not grow with the fleet."""

import dataclasses
import io
import re
import shutil
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from auvsym.app import compile_controllers
from auvsym.files import plain
from auvsym.fleet_step import PAIRWISE_MAX, FleetStep
from auvsym.graph import Graph
from auvsym.scenario import load_scenario
from auvsym.simulation import _BufferedRunner, _noise, simulate
from auvsym.summary import formation_error
from fleets import heterogeneous_toml
from reference_step import MonolithicFleetStep

DATA = Path(__file__).parents[1] / "auvsym" / "data"
PAPER = (DATA / "scenarios" / "paper.toml").read_text()
REMUS = (DATA / "vehicles" / "remus100.toml").read_text()
needs_cc = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")


def run_chunk(cls, sc, steps, controllers=None, libraries=None, jit=False, chunk=1000):
    """The final state and every record of `steps` steps of `cls`'s step, in
    chunks of `chunk` steps, with the scenario's noise stream."""
    sim = cls(sc, controllers, "c" if libraries else "casadi", jit=jit, libraries=libraries,
              duration=steps * sc.simulation.dt)
    run = _BufferedRunner(sim.chunk_runner(sim.step_function(), chunk))
    rng, z, records = np.random.default_rng(7), sim.initial_state(), []
    for _ in range(steps // chunk):
        z, rec = run(z, _noise(rng, sc, sim, chunk))
        z = z.copy()
        records.append(rec.copy())
    return z, np.hstack(records)


def heterogeneous(tmp_path):
    """5 agents of two vehicle types, a weighted graph with a cycle, disturbances with noise."""
    return load_scenario(str(heterogeneous_toml(tmp_path, PAPER, REMUS)))


def unquantized(sc):
    from auvsym.scenario import InputQuantizer, MeasurementQuantizer
    return sc.with_changes(measurement=MeasurementQuantizer("none", 0.0, 0.01), input=InputQuantizer("none", 0.0, 0.02))


def distributed(sc, pinned=(0,)):
    """`sc` with the distributed observers (19)-(22), the `pinned` agents (0-based) seeing the reference."""
    from auvsym.scenario import ObserverSettings
    agents = tuple(dataclasses.replace(a, pinned=i in pinned) for i, a in enumerate(sc.agents))
    return sc.with_changes(agents=agents, observer=ObserverSettings("distributed", 1.0))


@pytest.mark.parametrize("which", ["paper", "heterogeneous", "unquantized", "collocation", "distributed",
                                   "distributed-heterogeneous"])
def test_mapped_step_equals_the_monolithic_bit_for_bit(tmp_path, which):
    # array_equal compares values: with the distributed observers a zero may
    # differ in sign (0 + (-0) in the gathered sums, folded away in the
    # one-expression step; see ObserverNetwork.mapped_rhs)
    sc = {"paper": lambda: load_scenario("paper"), "heterogeneous": lambda: heterogeneous(tmp_path),
          "distributed": lambda: distributed(load_scenario("paper")),
          "distributed-heterogeneous": lambda: distributed(heterogeneous(tmp_path), pinned=(1, 3)),
          "unquantized": lambda: unquantized(load_scenario("paper")),
          "collocation": lambda: load_scenario("paper").with_changes(
              simulation=dataclasses.replace(load_scenario("paper").simulation, integrator="collocation"))}[which]()
    steps = 10_000 if which != "collocation" else 1000  # 1 s (0.1 s with collocation, 10x the cost)
    z1, r1 = run_chunk(MonolithicFleetStep, sc, steps)
    z2, r2 = run_chunk(FleetStep, sc, steps)
    assert np.array_equal(z1, z2) and np.array_equal(r1, r2)


@needs_cc
def test_mapped_step_with_the_compiled_c_equals_the_monolithic(tmp_path):
    sc = heterogeneous(tmp_path)
    c = compile_controllers(sc, tmp_path / "ctrl")
    z1, r1 = run_chunk(MonolithicFleetStep, sc, 10_000, list(c.functions), list(c.libraries))
    z2, r2 = run_chunk(FleetStep, sc, 10_000, list(c.functions), list(c.libraries), jit=True)
    assert np.array_equal(z1, z2) and np.array_equal(r1, r2)


def test_adaptive_integrator_agrees_to_its_tolerance():
    # cvodes' Newton iterations see a differently structured right-hand side, so
    # the two agree to its tolerances (abstol = reltol = 1e-10), not bit for bit
    sc = load_scenario("paper")
    sc = sc.with_changes(simulation=dataclasses.replace(sc.simulation, integrator="cvodes"))
    (z1, _), (z2, _) = run_chunk(MonolithicFleetStep, sc, 50, chunk=50), run_chunk(FleetStep, sc, 50, chunk=50)
    x = slice(0, 36)
    assert np.max(np.abs(z1[x] - z2[x]) / (1 + np.abs(z1[x]))) < 1e-8


def ring(n):
    base = load_scenario("paper")
    agents = tuple(dataclasses.replace(base.agents[0], eta0=(10 * np.cos(2 * np.pi * i / n),
                                                             10 * np.sin(2 * np.pi * i / n), 0, 0, 0, 0),
                                       offset=(0.0, 0.0, 0.0)) for i in range(n))
    return base.with_changes(agents=agents, graph=Graph.from_edges(n, [(i, (i + 1) % n) for i in range(n)],
                                                                      [1.0] * n))


def generated_code_size(n, tmp_path, blocks, observers=False):
    """Bytes of the generated C of a chunk of steps (`blocks`: as `simulate`
    runs it, else with a record every step), without its static data arrays
    (the graph's index lists and sparsity patterns, which are the graph
    itself and grow with it)."""
    sim = FleetStep(distributed(ring(n)) if observers else ring(n), jit=False)
    f = (sim.block_runner(3, 100, compiled=False) if blocks
         else sim.chunk_runner(sim.step_function(), 10, compiled=False))
    cg = ca.CodeGenerator(f"chunk{n}.c", {"with_header": False, "verbose": False})
    cg.add(f)
    cg.generate(str(tmp_path) + "/")
    text = (tmp_path / f"chunk{n}.c").read_text()
    data = re.findall(r"static const casadi_int casadi_s\d+\[\d+\] =\s*\{[^;]*;", text, re.S)
    return len(text) - sum(map(len, data))


@pytest.mark.parametrize("blocks, observers", [(True, False), (False, False), (True, True)])
def test_generated_code_does_not_grow_with_the_fleet(tmp_path, blocks, observers):
    small = generated_code_size(3, tmp_path, blocks, observers)
    large = generated_code_size(300, tmp_path, blocks, observers)
    # the only growth left is in the digits of work-vector offsets and map sizes
    assert abs(large - small) / small < 0.05, (small, large)


def test_formation_error_of_a_large_fleet_is_taken_on_the_saved_samples():
    n = PAIRWISE_MAX + 6
    r = simulate(ring(n), duration=0.01, jit=False, save_every=10)
    assert r.summary.formation_error_sampling == "saved samples"
    expected = formation_error(r.data["e1"])
    assert np.array_equal(r.data["formation_error_max"], expected) and expected.min() > 0
    assert r.summary.final.formation_error_max == expected[-1]


def test_formation_error_on_samples_is_the_pairwise_maximum():
    e1 = np.array([[[0, 0, 0], [3, 4, 0], [1, 0, 0]], [[0, 0, 0], [0, 0, 0], [0, 0, 2]]], dtype=float)
    assert formation_error(e1).tolist() == [5.0, 2.0]


@pytest.fixture
def compiler_log(tmp_path, monkeypatch):
    """$CC set to the real compiler with each call logged: the log file."""
    log = tmp_path / "calls.log"
    cc = tmp_path / "cc-logging"
    cc.write_text(f'#!/bin/sh\necho "$@" >> {log}\nexec {shutil.which("cc")} "$@"\n')
    cc.chmod(0o755)
    monkeypatch.setenv("CC", str(cc))
    log.write_text("")
    return log


@needs_cc
def test_a_second_compile_of_the_same_chunk_comes_from_the_cache(tmp_path, compiler_log):
    from auvsym.toolchain import compile_function
    log = compiler_log
    sim = FleetStep(load_scenario("paper"), jit=False)
    f = sim.chunk_runner(sim.step_function(), 10, compiled=False)
    for d in ("a", "b"):
        (tmp_path / d).mkdir()
    first = compile_function(f, tmp_path / "a")
    assert len(log.read_text().splitlines()) == 1
    second = compile_function(f, tmp_path / "b")
    assert len(log.read_text().splitlines()) == 1  # loaded from the cache, not compiled
    z, w = sim.initial_state(), np.zeros((sim.nw, 10))
    assert all(np.array_equal(np.array(a), np.array(b)) for a, b in zip(first(z, w), second(z, w)))
    compile_function(f, tmp_path / "b", cache=False)
    assert len(log.read_text().splitlines()) == 2


@needs_cc
def test_a_compiled_chunk_links_against_libraries_in_a_directory_with_a_comma(tmp_path, monkeypatch):
    monkeypatch.setenv("AUVSYM_CACHE", str(tmp_path / "a,b"))  # the controllers are loaded from the cache
    sc = load_scenario("paper")
    c = compile_controllers(sc, tmp_path / "ctrl")
    assert all("a,b" in lib for lib in c.libraries)
    z1, r1 = run_chunk(FleetStep, sc, 1000, list(c.functions), list(c.libraries), jit=True)
    z2, r2 = run_chunk(FleetStep, sc, 1000, list(c.functions), list(c.libraries), jit=False)
    assert np.array_equal(r1, r2)


@pytest.mark.parametrize("cls", [MonolithicFleetStep, FleetStep])
def test_blocks_give_the_records_of_their_first_steps_bit_for_bit(tmp_path, cls):
    # what simulate runs (a record every 100th step, the others without
    # records) against a record every step: same state, same saved records
    sc = heterogeneous(tmp_path)
    z1, r1 = run_chunk(cls, sc, 2000)
    sim = cls(sc, duration=2000 * sc.simulation.dt, jit=False)
    run = _BufferedRunner(sim.block_runner(10, 100, compiled=False))
    rng, z, records = np.random.default_rng(7), sim.initial_state(), []
    for _ in range(2):
        z, rec = run(z, _noise(rng, sc, sim, 1000))
        z = z.copy()
        records.append(rec.copy())
    assert np.array_equal(z1, z) and np.array_equal(r1[:, ::100], np.hstack(records))
    assert z[sim.slices["bad"]] == -1


def test_divergence_is_found_at_its_step_whatever_is_saved():
    # dt = 2e-3 is beyond the largest stable period: the step marks the first
    # step out of bounds, and the chunk is retraced step by step to it
    from auvsym.simulation import DivergenceError
    found = {}
    for save_every in (1, 64):
        with pytest.raises(DivergenceError) as exc:
            simulate(load_scenario("paper"), dt=2e-3, duration=5.0, save_every=save_every, jit=False)
        found[save_every] = exc.value.result
    every, sparse = found[1], found[64]
    assert every.summary.diverged == sparse.summary.diverged
    assert every.summary.diverged.t < 5.0
    # the saved samples of the sparse run are those of the dense one
    assert np.array_equal(every.data["eta"][::64], sparse.data["eta"])
    assert every.data["t"][-1] + 2e-3 == pytest.approx(every.summary.diverged.t)


@needs_cc
def test_a_second_compile_of_the_controllers_comes_from_the_cache(tmp_path, monkeypatch, compiler_log):
    log = compiler_log
    monkeypatch.setenv("AUVSYM_CACHE", str(tmp_path / "cache"))
    sc = heterogeneous(tmp_path)  # two vehicle types: two libraries
    first = compile_controllers(sc, tmp_path / "a")
    calls = len(log.read_text().splitlines())
    # per library: the controller's object and a link (no API: it carries the gains); the count of
    # compiler calls is a regression pin: copied from auvsym's output, not an independent oracle
    assert calls == 4
    second = compile_controllers(sc, tmp_path / "b")
    assert len(log.read_text().splitlines()) == calls
    assert first.libraries == second.libraries and len(set(first.libraries)) == 2
    assert all(str(tmp_path / "cache") in lib for lib in first.libraries)
    for d in ("a", "b"):  # each build directory still holds its libraries
        assert len(list((tmp_path / d).glob("*/*.so"))) == 2


# ----- the pipeline: dynamics and record on two threads ------------------------------

def _c_run(sc, tmp_path, **kw):
    c = compile_controllers(sc, tmp_path / "ctrl")
    return lambda jit: simulate(sc, list(c.functions), "c", libraries=list(c.libraries), jit=jit, **kw)


def _same_run(a, b):
    assert a.data.keys() == b.data.keys()
    for key in a.data:
        assert np.array_equal(a.data[key], b.data[key]), key
    da, db = plain(a.summary.to_dict()), plain(b.summary.to_dict())  # NaN as None: equal to itself
    for d in (da, db):
        d.pop("wall_time_s"), d.pop("jit")
    assert da == db


@needs_cc
@pytest.mark.parametrize("which", ["paper", "distributed-heterogeneous"])
def test_the_pipelined_run_equals_the_single_chain_bit_for_bit(tmp_path, which):
    # compiled, simulate runs the dynamics of a chunk while the record of the
    # one before (two threads); uncompiled, the one step in CasADi. 2 500
    # steps in chunks of 1 000: two full chunks through the pipeline, then a
    # tail of 500 through the single chain
    sc = load_scenario("paper") if which == "paper" else distributed(heterogeneous(tmp_path), pinned=(1, 3))
    run = _c_run(sc, tmp_path, duration=0.25, chunk=1000)
    piped, chain = run(True), run(False)
    assert piped.summary.jit == "chunk" and chain.summary.jit == "off"
    _same_run(piped, chain)
    assert piped.csv_body is not None and piped.csv_body.count("\n") == piped.data["t"].size


@needs_cc
def test_a_run_single_threaded_is_the_pipelined_run_bit_for_bit_on_one_thread(tmp_path):
    # a sweep's or a tune's worker (one per core) runs the compiled single chain on its own thread
    import threading
    from auvsym.simulation import single_threaded
    sc = load_scenario("paper")
    c = compile_controllers(sc, tmp_path / "ctrl")
    threads = []

    def run():
        return simulate(sc, list(c.functions), "c", libraries=list(c.libraries), jit=True, duration=0.25,
                        chunk=1000, progress=lambda *_: threads.append(threading.active_count()))
    before = threading.active_count()
    piped = run()
    assert max(threads) > before  # the pipeline's second thread ran beside this one
    threads.clear()
    with single_threaded():
        alone = run()
    assert threads and max(threads) == before
    assert alone.summary.jit == "chunk"
    _same_run(piped, alone)


@needs_cc
def test_a_divergence_in_the_pipeline_is_found_and_described_as_in_the_single_chain(tmp_path):
    # dt = 4e-4 s is past the largest stable period (3.03e-4 s): agent 1's
    # velocity leaves the bounds at step 13, in the third chunk of 5 steps,
    # with the second chunk's record still running on the other thread
    from auvsym.simulation import DivergenceError
    sc = load_scenario("paper")
    sc = sc.with_changes(simulation=dataclasses.replace(sc.simulation, dt=4e-4))
    run = _c_run(sc, tmp_path, duration=1.0, chunk=5, save_every=5)
    errors = []
    for jit in (True, False):
        with pytest.raises(DivergenceError) as exc:
            run(jit)
        errors.append(exc.value)
    # step 13, t = 0.0052 s, agent 1: regression pin: copied from auvsym's output, not an independent
    # oracle; that the two chains agree is the test
    assert str(errors[0]) == str(errors[1]) and "step 13 (t = 0.0052 s), agent 1" in str(errors[0])
    assert errors[0].result.summary.jit == "chunk"
    assert errors[0].result.data["t"].size == 3  # the samples of steps 0, 5 and 10
    _same_run(errors[0].result, errors[1].result)


def test_the_csv_written_from_the_run_is_savetxts(tmp_path):
    # the body formatted as the run went is what np.savetxt writes, character
    # for character, header included; and without it (a large fleet's
    # formation column is filled in afterwards) the same is formatted at writing
    from auvsym.simulation_files import write_outputs
    r = simulate(load_scenario("paper"), duration=0.05, jit=False, save_every=7)
    assert r.csv_body is not None
    (tmp_path / "a").mkdir(), (tmp_path / "b").mkdir()
    write_outputs(r, tmp_path / "a")
    write_outputs(dataclasses.replace(r, csv_body=None), tmp_path / "b")
    ours = (tmp_path / "a" / "trajectory.csv").read_text()
    assert ours == (tmp_path / "b" / "trajectory.csv").read_text()
    header = ours.split("\n", 1)[0]
    table = np.hstack([r.data[k].reshape(r.data["t"].size, -1) for k in r.data])  # t first, then in record order
    buf = io.StringIO()
    np.savetxt(buf, table, delimiter=",", header=header, comments="", fmt="%.10g")
    assert ours == buf.getvalue() and ours.count("\n") == r.data["t"].size + 1


SWEPT = [{"quantizer.measurement.sigma": 0.3}, {"quantizer.input.delta": 0.5},
         {"gains.k_ev": 250.0, "gains.epsilon": 0.1}, {"quantizer.input.u_min": 0.05, "quantizer.measurement.u0": 0.02}]


def _chunk_sources(sc, tmp_path):
    """The generated C of the compiled run's two chunks (`pipeline_runners`) of `sc`."""
    from auvsym.chaining import blocks, chain
    sim = FleetStep(sc, jit=False)
    dyn, record, record_state = sim._parts()
    out = []
    for f in (chain(dyn, 2000, "dynamics"), blocks(record, record_state, sim.nu, 20, 100, "record")):
        cg = ca.CodeGenerator(f"{f.name()}.c", {"with_header": False, "verbose": False})
        cg.add(f)
        cg.generate(str(tmp_path) + "/")
        out.append((tmp_path / f"{f.name()}.c").read_text())
    return out


@pytest.mark.parametrize("values", SWEPT, ids=lambda v: ",".join(v))
def test_the_swept_parameters_are_not_in_the_generated_code(tmp_path, values):
    # the numbers of PARAMS are read from the state: a sweep over them
    # generates, hence compiles, one code (on the generated source, not a timing)
    base = load_scenario("paper")
    assert _chunk_sources(base, tmp_path) == _chunk_sources(base.with_values(values), tmp_path)


@pytest.mark.parametrize("values", SWEPT[:2], ids=lambda v: ",".join(v))
def test_the_mapped_step_with_other_parameters_equals_the_monolithic(tmp_path, values):
    # the monolithic step has the parameters as constants in its code, the
    # mapped one reads them from its state (with the quantizers' derived
    # numbers computed once): bit for bit the same (0.05 s, the noise of the
    # heterogeneous fleet's disturbance)
    sc = heterogeneous(tmp_path).with_values(values)
    z_m, rec_m = run_chunk(FleetStep, sc, 500, chunk=250)
    z_f, rec_f = run_chunk(MonolithicFleetStep, sc, 500, chunk=250)
    assert np.array_equal(z_m, z_f) and np.array_equal(rec_m, rec_f)


@needs_cc
def test_a_sweep_compiles_its_chunks_once_and_each_point_runs_its_own_numbers(tmp_path, compiler_log):
    # the first point compiles the two chunks of the pipeline; a point with
    # other sigma, delta and k_ev loads them from the cache and still runs
    # with its own numbers: the same result as its uncompiled run, and not
    # the first point's
    base = load_scenario("paper")
    other = base.with_values({"quantizer.measurement.sigma": 0.3, "quantizer.input.delta": 0.5, "gains.k_ev": 250.0})
    first = simulate(base, jit=True, duration=0.2)
    compiles = len(compiler_log.read_text().splitlines())
    assert compiles == 2 and first.summary.jit == "chunk"
    piped = simulate(other, jit=True, duration=0.2)
    assert len(compiler_log.read_text().splitlines()) == compiles  # nothing compiled
    _same_run(piped, simulate(other, jit=False, duration=0.2))
    assert not np.array_equal(piped.data["tau"], first.data["tau"])


@needs_cc
def test_other_gains_share_the_controller_library_and_the_compiled_chunks(tmp_path, monkeypatch, compiler_log):
    # with the generated C controllers in the loop (what `auvsym sweep` runs):
    # a point with other delta and k_ev builds no controller library and no
    # chunk, and runs its own numbers
    monkeypatch.setenv("AUVSYM_CACHE", str(tmp_path / "cache"))
    base = load_scenario("paper")
    other = base.with_values({"quantizer.input.delta": 0.5, "gains.k_ev": 250.0})
    first = _c_run(base, tmp_path, duration=0.2)(True)
    compiles = len(compiler_log.read_text().splitlines())
    # the controller (an object and a link), then the two chunks (the count: regression pin: copied from
    # auvsym's output, not an independent oracle)
    assert compiles == 4
    c_other = compile_controllers(other, tmp_path / "other")
    assert c_other.libraries == compile_controllers(base, tmp_path / "base").libraries
    run = lambda jit: simulate(other, list(c_other.functions), "c", libraries=list(c_other.libraries),  # noqa: E731
                               jit=jit, duration=0.2)
    piped = run(True)
    assert len(compiler_log.read_text().splitlines()) == compiles  # nothing compiled
    _same_run(piped, run(False))
    assert not np.array_equal(piped.data["tau"], first.data["tau"])
