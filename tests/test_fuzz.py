"""Fuzzing the untrusted inputs: seeded mutations of the built-in scenario and
vehicle files (byte flips, truncations, type swaps, extreme numbers, long
strings, Unicode, deleted and repeated lines). Each must give exit 0, 1, 2 or 3
from ``auvsym show`` and ``auvsym verify --samples 50``, never a traceback or an
internal error; exit 2 comes with exactly one line on stderr.

The mutations run in two worker processes (a module fixture); one test per
seed checks its outcome, so a failure names the seed and the mutation.
"""

import concurrent.futures
import contextlib
import io
import multiprocessing
import re
import tempfile
from pathlib import Path

import numpy as np
import pytest

# its module fixtures are computed once: every test of the module on one xdist worker
pytestmark = pytest.mark.xdist_group("fuzz")

DATA = Path(__file__).parents[1] / "auvsym" / "data"
SOURCES = {"paper": (DATA / "scenarios" / "paper.toml").read_text(),
           "paper-admissible": (DATA / "scenarios" / "paper-admissible.toml").read_text()}
VEHICLE = (DATA / "vehicles" / "remus100.toml").read_text()
FAST_SEEDS = range(180)  # about 16 s in the fast suite; the slow one runs 1 060 more
SLOW_SEEDS = range(180, 1240)

_NUMBER = re.compile(r"(?<![\w.\"])-?\d+(?:\.\d+)?(?:e-?\d+)?(?![\w\"])")
_STRING = re.compile(r'"[^"\n]*"')
_VALUE = re.compile(r"(?m)^(\s*[\w.]+\s*=\s*)(.+)$")
EXTREMES = ["nan", "inf", "-inf", "1e308", "-1e308", "5e-324", "0", "-0.0", "1e12", "1e13", "-1e12",
            "99999999999999999999999", "-1", "0.9999999", "0.83355", "0.8336", "1e-300", "1e300", "3"]
SWAPS = ['"text"', "true", "[1, 2]", "{a = 1}", "1", "1.5", "[]", '"0.05*t"', "[[1]]", '["t", "t"]',
         "1979-05-27", '"""multi\nline"""', "[1, 2, 3, 4, 5, 6]", "[0, 0, 0]"]
UNICODE = ["é", "Ω", "😀", "\u202e", "\ufeff", "\\u0000", '"""', "'''", "\x00", "\x1b[31m", "\\", "\u0301",
           "名前", "\U0010ffff"]


def _sub_one(rng, pattern, text, make):
    matches = list(pattern.finditer(text))
    if not matches:
        return text
    m = matches[rng.integers(len(matches))]
    return text[:m.start()] + make(m) + text[m.end():]


def _moderate(rng, m):
    """A number of the same sign and a nearby magnitude, or its negative."""
    x = float(m.group()) or 1.0
    return repr(float(x * rng.choice([-1.0, 1.0], p=[0.2, 0.8]) * 10 ** rng.uniform(-3, 3)))


def _text_op(rng, text):
    kind = rng.integers(9)
    if kind >= 7:
        return _sub_one(rng, _NUMBER, text, lambda m: _moderate(rng, m))
    if kind == 0:
        return _sub_one(rng, _NUMBER, text, lambda m: str(rng.choice(EXTREMES)))
    if kind == 1:
        return _sub_one(rng, _VALUE, text, lambda m: m.group(1) + str(rng.choice(SWAPS)))
    if kind == 2:
        long = rng.choice(["x" * int(rng.integers(100, 20000)), "t*" * 1000 + "t",
                           "sin(" * 300 + "t" + ")" * 300, "é" * 5000])
        return _sub_one(rng, _STRING, text, lambda m: f'"{long}"')
    if kind == 3:
        at = int(rng.integers(len(text) + 1))
        return text[:at] + str(rng.choice(UNICODE)) + text[at:]
    lines = text.split("\n")
    k = int(rng.integers(len(lines)))
    if kind == 4:
        del lines[k]
    elif kind == 5:
        lines.insert(k, lines[int(rng.integers(len(lines)))])
    else:
        lines[k], lines[-1 - k] = lines[-1 - k], lines[k]
    return "\n".join(lines)


def _byte_op(rng, data):
    data = bytearray(data)
    if rng.random() < 0.5 and data:
        for _ in range(int(rng.integers(1, 4))):
            data[int(rng.integers(len(data)))] ^= int(rng.integers(1, 256))
        return bytes(data)
    return bytes(data[:int(rng.integers(len(data) + 1))])


def mutate(seed):
    """``(scenario bytes, vehicle bytes or None, description)`` for `seed`."""
    rng = np.random.default_rng(seed)
    name = str(rng.choice(sorted(SOURCES)))
    on_vehicle = rng.random() < 0.25
    text = VEHICLE if on_vehicle else SOURCES[name]
    ops = []
    for _ in range(int(rng.choice([1, 2, 3], p=[0.7, 0.2, 0.1]))):
        if rng.random() < 0.2:
            data = _byte_op(rng, text.encode("utf-8", "surrogatepass"))
            text = data.decode("utf-8", "surrogateescape")
            ops.append("bytes")
        else:
            text = _text_op(rng, text)
            ops.append("text")
    data = text.encode("utf-8", "surrogateescape")
    what = f"{name}{' (vehicle file)' if on_vehicle else ''}: {'+'.join(ops)}"
    if on_vehicle:
        scenario = SOURCES[name].replace('vehicle = "remus100"', 'vehicle = "vehicle.toml"', 1).encode()
        return scenario, data, what
    return data, None, what


def _run_cli(argv):
    from auvsym.cli import main
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(argv)
    return code, err.getvalue()


def _in_tmp(seed, commands):
    """Write `seed`'s files into a fresh directory and run each command on them."""
    scenario, vehicle, _ = mutate(seed)
    with tempfile.TemporaryDirectory() as tmp, contextlib.chdir(tmp):
        Path("scenario.toml").write_bytes(scenario)
        if vehicle is not None:
            Path("vehicle.toml").write_bytes(vehicle)
        return [(argv[0], *_run_cli(argv)) for argv in commands]


def run_seed(seed):
    """Worker: the outcome of `seed`: ``[(command, exit code, stderr), ...]``."""
    # sampling only: the optimizer's robustness is tested on its own (test_verification)
    return _in_tmp(seed, [["show", "scenario.toml"], ["verify", "scenario.toml", "--samples", "50", "--falsify", "0"]])


def _outcomes(seeds, run=None):
    """``seed -> run(seed)`` (default `run_seed`) on two worker processes."""
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(2, mp_context=ctx) as pool:
        return dict(zip(seeds, pool.map(run or run_seed, seeds)))


@pytest.fixture(scope="module")
def fast_outcomes():
    return _outcomes(list(FAST_SEEDS))


@pytest.fixture(scope="module")
def slow_outcomes():
    return _outcomes(list(SLOW_SEEDS))


def check(outcome, seed):
    what = mutate(seed)[2]
    for command, code, err in outcome:
        assert code in (0, 1, 2, 3), (seed, what, command, code, err)
        assert "Traceback" not in err and "internal error" not in err, (seed, what, command, err)
        if code == 2:
            assert len(err.strip().splitlines()) == 1, (seed, what, command, err)


@pytest.mark.parametrize("seed", FAST_SEEDS)
def test_mutated_input_gives_a_clean_exit(fast_outcomes, seed):
    check(fast_outcomes[seed], seed)


@pytest.mark.slow
@pytest.mark.parametrize("seed", SLOW_SEEDS)
def test_more_mutated_inputs_give_a_clean_exit(slow_outcomes, seed):
    check(slow_outcomes[seed], seed)


def test_the_mutations_reach_verify():
    # a fuzzer whose inputs all fail to load would test only the loader
    loads = sum(run_seed_show_only(s) == 0 for s in range(60))
    # the band is set around the count auvsym gave (regression pin: copied from auvsym's output, not an
    # independent oracle)
    assert 10 <= loads <= 50, loads


def run_seed_show_only(seed):
    return _in_tmp(seed, [["show", "scenario.toml"]])[0][1]


# ----- planted links, NaN references, NaN controllers -------------------------------------------
# Seeded plants of what a hostile user or a broken controller brings; each with an oracle that does
# not ask auvsym: the planted target's bytes, where the NaN window of a reference falls, where a
# controller is NaN.

PLANT_FAST, PLANT_SLOW = range(24), range(24, 144)
PLANTS = ("lock-symlink", "lock-hardlink", "output-symlink", "dir-symlink", "nan-reference", "nan-controller")
PAPER_TEXT = SOURCES["paper"]


def plant(seed):
    """``(kind, parameters)`` of plant `seed`."""
    rng = np.random.default_rng([7, seed])
    kind = PLANTS[seed % len(PLANTS)]
    if kind == "nan-reference":
        dt, duration = float(rng.choice([5e-5, 1e-4, 2e-4])), float(rng.choice([0.0517, 0.1003, 0.5003]))
        w = float(10 ** rng.uniform(-7, -4))
        # half aimed at a control step (a window the loader's grid may miss), half anywhere
        t0 = (int(rng.integers(1, duration / dt)) * dt + float(rng.uniform(-0.5, 0.5)) * w if seed % 12 < 6
              else float(rng.uniform(0, duration)))
        return kind, {"t0": t0, "w": w, "dt": dt, "duration": duration}
    if kind == "nan-controller":
        return kind, {"threshold": float(10 ** rng.uniform(-4, -2)), "value": str(rng.choice(["nan", "inf"]))}
    name = str(rng.choice(["manifest.json", "Makefile", "auvsym_controller.c", "auvsym_controller_api.h"]))
    return kind, {"target": name}


def _victim(tmp):
    victim = Path(tmp) / "victim"
    victim.write_text("DATA\n")
    return victim


def run_plant(seed):
    """Worker: ``(kind, parameters, exit code, stderr, extra)`` of plant `seed`."""
    import os
    kind, p = plant(seed)
    with tempfile.TemporaryDirectory() as tmp, contextlib.chdir(tmp):
        extra = {}
        if kind in ("lock-symlink", "lock-hardlink", "output-symlink", "dir-symlink"):
            victim = _victim(tmp)
            out = Path("d")
            if kind == "dir-symlink":
                real = Path("real")
                real.mkdir()
                out.symlink_to(real)
            else:
                out.mkdir()
                where = out / (".auvsym.lock" if kind.startswith("lock") else p["target"])
                (os.link if kind == "lock-hardlink" else os.symlink)(victim.resolve(), where)
            code, err = _run_cli(["codegen", "paper", "--out", "d"])
            extra = {"victim": victim.read_text(), "real": sorted(os.listdir("real")) if kind == "dir-symlink" else []}
        elif kind == "nan-reference":
            expr = f"0.05*t + sqrt(abs(t-{p['t0']!r})-{p['w']!r})"
            text = (PAPER_TEXT.replace('"0.05*t"]', f'"{expr}"]')
                    .replace("duration = 60.0", f"duration = {p['duration']}").replace("dt = 1e-4", f"dt = {p['dt']!r}"))
            Path("s.toml").write_text(text)
            code, err = _run_cli(["simulate", "s.toml", "--controller", "casadi", "--out", "o"])
        else:
            from mutants import nan_controller_file
            nan_controller_file(Path("c.casadi"), p["threshold"], float(p["value"]))
            code, err = _run_cli(["verify", "paper-admissible", "--controller", "c.casadi", "--samples", "200",
                                  "--falsify", "0"])
            code_sim, err_sim = _run_cli(["simulate", "paper-admissible", "--controller", "c.casadi",
                                          "--duration", "0.01", "--out", "o"])
            extra = {"simulate": (code_sim, err_sim)}
        return kind, p, code, err, extra


@pytest.fixture(scope="module")
def plant_fast():
    return _outcomes(list(PLANT_FAST), run_plant)


@pytest.fixture(scope="module")
def plant_slow():
    return _outcomes(list(PLANT_SLOW), run_plant)


def _nan_window_hit(times, t0, w):
    """Whether a time of `times` is inside the reference's NaN window ``|t - t0| < w``."""
    return bool(np.any(np.abs(times - t0) < w))


def check_plant(outcome):
    kind, p, code, err, extra = outcome
    assert "Traceback" not in err and "internal error" not in err, (kind, p, err)
    if kind in ("lock-symlink", "lock-hardlink", "output-symlink", "dir-symlink"):
        assert extra["victim"] == "DATA\n", (kind, p)  # never written through
        assert extra["real"] == [], (kind, p)  # nothing written through the linked directory
        assert code == (0 if kind == "output-symlink" else 2), (kind, p, err)  # a planted output is replaced
    elif kind == "nan-reference":
        loader = np.linspace(0.0, p["duration"], 2001)  # the grid scenario loading checks (docs/scenario.md)
        steps = np.arange(int(round(p["duration"] / p["dt"]))) * p["dt"]
        if _nan_window_hit(loader, p["t0"], p["w"]):
            assert code == 2 and "is not finite" in err, (p, err)
        elif _nan_window_hit(steps, p["t0"], p["w"]):
            assert code == 3 and "no longer a finite number" in err, (p, err)
        else:
            assert code == 0, (p, err)
    else:
        assert code == 1, (p, err)  # a controller that is NaN or inf somewhere is never admissible
        code_sim, err_sim = extra["simulate"]
        assert code_sim == 3 and "diverged at step 0" in err_sim, (p, err_sim)  # |e_v| at t = 0 is beyond it


@pytest.mark.parametrize("seed", PLANT_FAST)
def test_planted_links_and_nans_are_refused_or_caught(plant_fast, seed):
    check_plant(plant_fast[seed])


@pytest.mark.slow
@pytest.mark.parametrize("seed", PLANT_SLOW)
def test_more_planted_links_and_nans_are_refused_or_caught(plant_slow, seed):
    check_plant(plant_slow[seed])


def test_the_nan_reference_plants_reach_each_outcome():
    # the oracle's three branches are all exercised by the fast seeds
    branches = set()
    for seed in PLANT_FAST:
        kind, p = plant(seed)
        if kind == "nan-reference":
            loader = np.linspace(0.0, p["duration"], 2001)
            steps = np.arange(int(round(p["duration"] / p["dt"]))) * p["dt"]
            branches.add(0 if _nan_window_hit(loader, p["t0"], p["w"]) else 1 if _nan_window_hit(steps, p["t0"], p["w"])
                         else 2)
    assert branches == {0, 1, 2}, branches
