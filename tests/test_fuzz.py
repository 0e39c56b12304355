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


def _outcomes(seeds):
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(2, mp_context=ctx) as pool:
        return dict(zip(seeds, pool.map(run_seed, seeds)))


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
    assert 10 <= loads <= 50, loads


def run_seed_show_only(seed):
    return _in_tmp(seed, [["show", "scenario.toml"]])[0][1]
