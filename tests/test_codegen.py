"""Issue 4: the controller as embedded C -- compiled strictly, no heap, and
numerically the same as the CasADi Function."""

import csv
import filecmp
import json
import re
import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

from auvsym.cli import main
from auvsym.control_law import INPUTS, SOLVE_ITERATIONS, controller_function
from auvsym.codegen import compile_shared, generate
from auvsym.files import LOCK_NAME

CC = shutil.which("cc") or shutil.which("gcc")
# its module fixtures are computed once: every test of the module on one xdist worker
pytestmark = [pytest.mark.skipif(CC is None, reason="no C compiler"), pytest.mark.xdist_group("codegen")]
STRICT = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-ffp-contract=off"]


@pytest.fixture(scope="module")
def built(tmp_path_factory, paper):
    out = tmp_path_factory.mktemp("codegen")
    gen = generate(paper, agent=0, out_dir=out)
    so = compile_shared(gen)
    bench = out / "testbench"
    subprocess.run([CC, *STRICT, str(gen.files["testbench"]), str(gen.files["api_c"]), str(gen.files["c"]),
                    "-Wno-unused-parameter", "-o", str(bench), "-lm"], check=True, capture_output=True)
    return gen, so, bench


def compile_only(src, flags, tmp_path):
    res = subprocess.run([CC, *flags, "-c", str(src), "-o", str(tmp_path / (src.stem + ".o"))],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


def test_generated_c_compiles_with_strict_flags(built, tmp_path):
    gen, _, _ = built
    compile_only(gen.files["c"], STRICT + ["-Wno-unused-parameter"], tmp_path)


@pytest.mark.parametrize("role", ["api_c", "testbench"])
def test_hand_written_c_compiles_without_unused_parameter_exemption(built, tmp_path, role):
    gen, _, _ = built
    compile_only(gen.files[role], STRICT, tmp_path)  # includes both headers


def test_no_heap_anywhere(built):
    gen, _, _ = built
    for role in ("c", "h", "api_c", "api_h", "testbench"):
        text = gen.files[role].read_text()
        assert not re.search(r"\b(malloc|calloc|realloc|free)\s*\(", text), role


def test_no_mutable_static_state(built):
    gen, _, _ = built
    for role in ("c", "api_c"):
        for line in gen.files[role].read_text().splitlines():
            if re.match(r"\s*static\b", line):
                # static functions and static const data only
                assert "(" in line or "const" in line, line


def random_inputs(rng, n):
    """n valid controller inputs, magnitudes over decades, shape (n, 45)."""
    rows = []
    for name, size, *_ in INPUTS:
        x = rng.choice([-1, 1], (n, size)) * 10 ** rng.uniform(-3, 1.5, (n, size))
        if name == "eta":
            x[:, 3:6] = rng.uniform(-3, 3, (n, 3))
            x[:, 4] = rng.uniform(-1.4, 1.4, n)
        if name == "att_ref":
            x[:, 1] = rng.uniform(-1.4, 1.4, n)
        if name == "gains":
            x = np.column_stack([10 ** rng.uniform(-2, 1, n), 10 ** rng.uniform(-2, 1, n),
                                 10 ** rng.uniform(0, 3.5, n), 10 ** rng.uniform(-3, 0, n),
                                 rng.uniform(0, 0.83, n), 10 ** rng.uniform(-3, 0, n)])
        rows.append(x)
    return np.hstack(rows)


def split(row_block):
    out, k = [], 0
    for _, size, *_ in INPUTS:
        out.append(row_block[:, k:k + size].T)
        k += size
    return out


def run_testbench(bench, X, tmp_path):
    inp, outp = tmp_path / "in.csv", tmp_path / "out.csv"
    with open(inp, "w") as f:
        f.write("# " + ",".join(f"{n}_{i}" for n, s, *_ in INPUTS for i in range(s)) + "\n")
        for row in X:
            f.write(",".join(repr(float(v)) for v in row) + "\n")
    res = subprocess.run([str(bench), str(inp), str(outp)], capture_output=True, text=True)
    with open(outp) as f:
        rows = list(csv.reader(f))[1:]
    return res.returncode, np.array([[float(v) for v in r] for r in rows])


def test_so_testbench_and_casadi_agree_on_1000_inputs(built, remus, tmp_path):
    gen, so, bench = built
    X = random_inputs(np.random.default_rng(2024), 1000)
    f = controller_function(remus)
    ref = np.vstack([np.array(o) for o in f.map(1000)(*split(X))]).T          # (1000, 18)
    ext = ca.external(gen.prefix, str(so))
    via_so = np.vstack([np.array(o) for o in ext.map(1000)(*split(X))]).T
    rc, tb = run_testbench(bench, X, tmp_path)
    assert rc == 0 and np.all(tb[:, 0] == 0)
    scale = np.maximum(np.abs(ref), 1e-300)
    # 1e-12 relative is the acceptance bound; with -ffp-contract=off they are in fact identical
    assert np.max(np.abs(via_so - ref) / scale) <= 1e-12
    assert np.max(np.abs(tb[:, 1:] - ref) / scale) <= 1e-12
    assert np.array_equal(via_so, ref) and np.array_equal(tb[:, 1:], ref)


@pytest.mark.parametrize("edit,status", [
    (lambda r: r.__setitem__(4, 1.6), 3),         # pitch beyond pi/2 - 1e-3
    (lambda r: r.__setitem__(28, -1.571), 3),     # theta_d
    (lambda r: r.__setitem__(43, 0.9), 4),        # delta >= 1/x*
    (lambda r: r.__setitem__(39, 0.0), 4),        # k_e1 = 0
    (lambda r: r.__setitem__(7, float("nan")), 2),
    (lambda r: r.__setitem__(20, float("inf")), 2),
])
def test_api_status_codes(built, tmp_path, edit, status):
    _, _, bench = built
    row = random_inputs(np.random.default_rng(1), 1)[0]
    edit(row)
    rc, tb = run_testbench(bench, row[None, :], tmp_path)
    assert rc == 1 and tb[0, 0] == status


def test_generation_is_deterministic(paper, tmp_path):
    a, b = generate(paper, out_dir=tmp_path / "a"), generate(paper, out_dir=tmp_path / "b")
    # the directory's lock file holds the writer's pid: not generated content
    names = sorted(p.name for p in a.out_dir.iterdir() if p.name != LOCK_NAME)
    assert names == sorted(p.name for p in b.out_dir.iterdir() if p.name != LOCK_NAME)
    match, mismatch, errors = filecmp.cmpfiles(a.out_dir, b.out_dir, names, shallow=False)
    assert not mismatch and not errors and len(match) == 7  # the 7 files generate() documents


def test_manifest_matches_function(built):
    gen, _, _ = built
    m = json.loads(gen.files["manifest"].read_text())
    f = gen.function
    assert m["function"] == f.name() == "auvsym_controller"
    assert [i["name"] for i in m["inputs"]] == f.name_in()
    assert [i["size"] for i in m["inputs"]] == [f.numel_in(k) for k in range(f.n_in())]
    assert [o["name"] for o in m["outputs"]] == f.name_out()
    assert [o["size"] for o in m["outputs"]] == [f.numel_out(k) for k in range(f.n_out())]
    assert m["casadi_version"] == ca.__version__
    # elementary operations: the SX stages the MX controller calls, each call counted
    calls = [f.instruction_MX(k).which_function() for k in range(f.n_instructions())
             if f.instruction_MX(k).is_call()]
    assert m["instructions"] == sum(g.n_instructions() for g in calls) > 1000
    assert m["tau_solver"]["iterations"] == SOLVE_ITERATIONS
    assert sum(g.name() == "tau_halley" for g in calls) == SOLVE_ITERATIONS
    assert m["scenario"]["name"] == "paper" and m["vehicle"]["name"] == "remus100"
    assert all(i["unit"] for i in m["inputs"] + m["outputs"])


def test_custom_prefix_builds_and_loads(paper, tmp_path):
    gen = generate(paper, agent=2, out_dir=tmp_path, prefix="remus_ctrl")
    so = compile_shared(gen)
    assert so.name == "remus_ctrl.so" and ca.external("remus_ctrl", str(so)).name_out() == ["tau", "e_v", "alpha"]


@pytest.mark.parametrize("argv", [["--agent", "4"], ["--agent", "0"], ["--prefix", "9x"],
                                  ["--prefix", "a-b"], ["--prefix", "int"], ["--prefix", "a__b"],
                                  ["--out", "/proc/no/such/dir"]])
def test_codegen_bad_input_exits_2(capsys, tmp_path, argv):
    args = ["codegen", "paper", *argv]
    if "--out" not in argv:
        args += ["--out", str(tmp_path)]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_codegen_without_compiler_exits_3(capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("CC", "no-such-compiler-xyz")
    assert main(["codegen", "paper", "--compile", "--out", str(tmp_path)]) == 3
    assert "no C compiler" in capsys.readouterr().err
    assert (tmp_path / "manifest.json").exists()  # the generated sources are kept


GOOD_ROW = ",".join(["0.1"] * 39 + ["0.5", "1", "1000", "0.05", "0.2", "0.02"])
MALFORMED = {
    "a 46th value": GOOD_ROW + ",1",
    "44 values": GOOD_ROW.rsplit(",", 1)[0],
    "trailing text": GOOD_ROW + " x",
    "an empty field": GOOD_ROW.replace(",0.1,", ",,", 1),
    "a text field": GOOD_ROW.replace("0.1", "abc", 1),
    "a semicolon": GOOD_ROW.replace(",", ";", 1),
    "a line longer than the buffer": "0" * 9000 + GOOD_ROW,
    "a NUL byte": GOOD_ROW[:10] + "\0" + GOOD_ROW[10:],
}


@pytest.mark.parametrize("what", MALFORMED)
def test_testbench_rejects_a_malformed_row(built, tmp_path, what):
    _, _, bench = built
    inp = tmp_path / "in.csv"
    inp.write_bytes(f"# header\n{GOOD_ROW}\n{MALFORMED[what]}\n{GOOD_ROW}\n".encode())
    res = subprocess.run([str(bench), str(inp)], capture_output=True, text=True)
    assert res.returncode == 2 and "line 3" in res.stderr, (res.returncode, res.stderr)


@pytest.mark.parametrize("row", [GOOD_ROW, GOOD_ROW + "\r", " " + GOOD_ROW.replace(",", " , ") + "\t"])
def test_testbench_accepts_well_formed_rows(built, tmp_path, row):
    _, _, bench = built
    inp = tmp_path / "in.csv"
    inp.write_text(f"# header\n{row}\n{GOOD_ROW}")  # the last line without a newline
    res = subprocess.run([str(bench), str(inp)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert [r.split(",")[0] for r in res.stdout.splitlines()[1:]] == ["0", "0"]


# ----- every status code of the C API, through a small C driver --------------

DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "@PREFIX@_api.h"

/* usage: driver MODE FIELD INDEX VALUE; MODE is ok, null_in or null_out.
 * Prints the status and whether *out was left untouched. */
int main(int argc, char** argv) {
    @PREFIX@_input in;
    @PREFIX@_output out;
    double* fields[8];
    const char* names[8] = {"eta", "nu", "consensus", "consensus_rate", "ref", "att_ref", "offset", "gains"};
    int k, status, untouched = 1;
    if (argc != 5) {
        return 2;
    }
    memset(&in, 0, sizeof in);
    in.eta[0] = 1.0; in.eta[3] = 0.1; in.eta[4] = -0.2; in.eta[5] = 0.3;
    in.nu[0] = 0.5; in.nu[4] = 0.01;
    in.consensus[1] = 0.2; in.ref[0] = 0.5; in.ref[3] = 0.3; in.att_ref[5] = 0.02; in.offset[2] = -1.0;
    memcpy(in.gains, @PREFIX@_scenario_gains, sizeof in.gains);
    fields[0] = in.eta; fields[1] = in.nu; fields[2] = in.consensus; fields[3] = in.consensus_rate;
    fields[4] = in.ref; fields[5] = in.att_ref; fields[6] = in.offset; fields[7] = in.gains;
    for (k = 0; k < 8; ++k) {
        if (strcmp(argv[2], names[k]) == 0) {
            fields[k][atoi(argv[3])] = strtod(argv[4], NULL);
        }
    }
    for (k = 0; k < 6; ++k) {
        out.tau[k] = out.e_v[k] = out.alpha[k] = 12345.0;
    }
    status = @PREFIX@_eval(strcmp(argv[1], "null_in") == 0 ? NULL : &in,
                           strcmp(argv[1], "null_out") == 0 ? NULL : &out);
    for (k = 0; k < 6; ++k) {
        untouched = untouched && out.tau[k] == 12345.0 && out.e_v[k] == 12345.0 && out.alpha[k] == 12345.0;
    }
    printf("%d %d\n", status, untouched);
    return 0;
}
"""


@pytest.fixture(scope="module")
def driver(built):
    gen, _, _ = built
    src = gen.out_dir / "status_driver.c"
    src.write_text(DRIVER.replace("@PREFIX@", gen.prefix))
    exe = gen.out_dir / "status_driver"
    subprocess.run([CC, *STRICT, f"-I{gen.out_dir}", str(src), str(gen.files["api_c"]), str(gen.files["c"]),
                    "-Wno-unused-parameter", "-o", str(exe), "-lm"], check=True, capture_output=True)
    return exe, gen.manifest["api"]["status"]


def _pitch_limit():
    from auvsym.kinematics import PITCH_LIMIT
    return float(PITCH_LIMIT)


def _delta_max():
    from auvsym.control_law import DELTA_MAX
    return float(DELTA_MAX)


# (mode, field, index, value, status). E_EVAL (5) is unreachable from any
# input: the generated CasADi function returns nonzero only if a function it
# calls does, and every function it calls is an SX function, which always
# returns 0; the check in api.c guards against future plugins.
STATUS_CASES = [
    ("ok", "eta", 0, "1.0", "OK"),
    ("ok", "gains", 4, "0", "OK"),                                   # delta = 0 is admissible
    ("ok", "gains", 5, "0", "OK"),                                   # tau_min = 0 is admissible
    ("ok", "gains", 4, repr(np.nextafter(_delta_max(), 0)), "OK"),   # delta just below 1/x*
    ("ok", "eta", 4, repr(np.nextafter(_pitch_limit(), 0)), "OK"),   # pitch just inside the limit
    ("null_in", "eta", 0, "0", "E_NULL"),
    ("null_out", "eta", 0, "0", "E_NULL"),
    *[("ok", f, 0, v, "E_NONFINITE_INPUT") for f in ("eta", "nu", "consensus", "consensus_rate", "ref",
                                                     "att_ref", "offset", "gains") for v in ("nan", "inf")],
    ("ok", "att_ref", 8, "-inf", "E_NONFINITE_INPUT"),
    ("ok", "eta", 4, repr(_pitch_limit()), "E_PITCH"),               # |theta| >= limit: the edge itself
    ("ok", "eta", 4, repr(-_pitch_limit()), "E_PITCH"),
    ("ok", "att_ref", 1, repr(_pitch_limit()), "E_PITCH"),
    ("ok", "att_ref", 1, "-3.0", "E_PITCH"),
    ("ok", "gains", 0, "0", "E_GAINS"),                              # k_e1 <= 0
    ("ok", "gains", 1, "-1", "E_GAINS"),                             # k_e2 <= 0
    ("ok", "gains", 2, "0", "E_GAINS"),                              # k_ev <= 0
    ("ok", "gains", 3, "0", "E_GAINS"),                              # epsilon <= 0 (a division by 0)
    ("ok", "gains", 3, "-0.05", "E_GAINS"),                          # epsilon < 0 (finite outputs)
    ("ok", "gains", 4, "-1e-300", "E_GAINS"),                        # delta < 0
    ("ok", "gains", 4, repr(_delta_max()), "E_GAINS"),               # delta >= 1/x*
    ("ok", "gains", 5, "-1e-300", "E_GAINS"),                        # tau_min < 0
    ("ok", "gains", 5, "-1", "E_GAINS"),
    ("ok", "nu", 0, "1e200", "E_NONFINITE_OUTPUT"),                  # C(nu) nu overflows
]


@pytest.mark.parametrize("mode,field,index,value,status", STATUS_CASES,
                         ids=[f"{s}-{m}-{f}{i}={v}" for m, f, i, v, s in STATUS_CASES])
def test_api_returns_each_status_code(driver, mode, field, index, value, status):
    exe, codes = driver
    res = subprocess.run([str(exe), mode, field, str(index), value], capture_output=True, text=True, check=True)
    got, untouched = (int(t) for t in res.stdout.split())
    assert got == codes[status], (got, status)
    # on error *out is untouched, except for E_NONFINITE_OUTPUT (api.h)
    if mode != "null_out":
        assert untouched == (status not in ("OK", "E_NONFINITE_OUTPUT"))


def test_manifest_lists_every_status_of_the_header(built):
    gen, _, _ = built
    header = dict(re.findall(rf"#define {gen.prefix.upper()}_(OK|E_\w+) (\d+)", gen.files["api_h"].read_text()))
    assert {k: int(v) for k, v in header.items()} == gen.manifest["api"]["status"]
    covered = {s for *_, s in STATUS_CASES}
    assert set(gen.manifest["api"]["status"]) - covered == {"E_EVAL"}  # unreachable, see STATUS_CASES
