"""Issue 29: the controller in single precision, measured, and on a
Cortex-M4F (built with arm-none-eabi-gcc, run on QEMU's mps2-an386).

The cross tools' tests skip where the Debian packages are missing, naming
them; `.ci/run` installs them and sets AUVSYM_REQUIRE_TOOLS=1, which turns
a skip into a failure (`conftest.need`)."""

import json
import os
import re
import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

from auvsym import app
from auvsym.cli import main
from auvsym.codegen import compile_shared, generate
from auvsym.codegen.precision import MATH_FUNCTIONS, SINGLE_FLAGS, SinglePrecisionError, to_single
from auvsym.control_law import OUTPUTS
from auvsym.scenario import load_scenario
from auvsym.verification.float32 import FLOAT32_MARGIN, check_float32_robust
from auvsym.verification.theorem import theorem1
from conftest import need

CC = shutil.which("cc") or shutil.which("gcc")
pytestmark = [pytest.mark.skipif(CC is None, reason="no C compiler"), pytest.mark.xdist_group("embedded")]
STRICT = ["-std=c99", "-O2", "-ffp-contract=off", "-Wall", "-Wextra", "-pedantic", "-Werror"]


# ----- the rewriter, against hand-written expectations ------------------------------

def test_to_single_rewrites_literals_and_math_calls_only():
    src = ('/* 1.5 tanh(x) in a comment */\n#define K 2.5\nstatic const char* s = "exp(1.0)";\n'
           'casadi_real f(casadi_real x) { casadi_real a = 3.1868294000000002e+01; int n = 10;\n'
           '  a = casadi_fabs(x) + fabs(x) + tanh(2.*x) + 1e-3 + .5 + sqrt(x) + fmax(a, 0.) + 7;\n'
           '  return a * (casadi_real)n + x1e5; }\n')
    out = to_single(src)
    assert out == ('/* 1.5 tanh(x) in a comment */\n#define K 2.5\nstatic const char* s = "exp(1.0)";\n'
                   'casadi_real f(casadi_real x) { casadi_real a = 3.1868294000000002e+01f; int n = 10;\n'
                   '  a = casadi_fabs(x) + fabsf(x) + tanhf(2.f*x) + 1e-3f + .5f + sqrtf(x) + fmaxf(a, 0.f) + 7;\n'
                   '  return a * (casadi_real)n + x1e5; }\n')


def test_to_single_refuses_a_constant_float_cannot_hold():
    with pytest.raises(SinglePrecisionError, match=r"line 2: the constant 1e-300"):
        to_single("int a;\nx = 1e-300;\n")
    with pytest.raises(SinglePrecisionError, match="1e40"):
        to_single("x = 1e40;")
    assert to_single("x = 1e-40;") == "x = 1e-40f;"  # a float subnormal: held, not zero


def test_every_math_function_has_a_float_form_in_libm():
    """The rename table against the C library itself: each ``name + f`` links."""
    calls = "\n".join(f"  s += (double){n}f({', '.join(['x'] * _arity(n))});" for n in sorted(MATH_FUNCTIONS))
    src = f"#include <math.h>\nint main(void) {{ volatile float x = 0.5f; double s = 0; \n{calls}\n return s > 1e300; }}\n"
    res = subprocess.run([CC, "-std=c99", "-x", "c", "-", "-o", "/dev/null", "-lm"], input=src, text=True,
                         capture_output=True)
    assert res.returncode == 0, res.stderr


def _arity(name):
    return 3 if name == "fma" else 2 if name in {"atan2", "copysign", "fdim", "fmax", "fmin", "fmod", "hypot",
                                                   "nextafter", "pow", "remainder"} else 1


# ----- single-precision C on the host ---------------------------------------------------

@pytest.fixture(scope="module", params=["paper-admissible", "bluerov2-formation"])
def single(request, tmp_path_factory):
    scenario = load_scenario(request.param)
    out = tmp_path_factory.mktemp(f"single-{request.param}")
    gen = generate(scenario, out_dir=out, precision="single")
    return scenario, gen


def test_single_precision_c_is_clean_under_the_strict_float_flags(single, tmp_path):
    _, gen = single
    flags = STRICT + SINGLE_FLAGS
    for role, extra in (("c", ["-Wno-unused-parameter"]), ("api_c", []), ("testbench", []), ("in_double", [])):
        res = subprocess.run([CC, *flags, *extra, "-c", str(gen.files[role]), "-o", str(tmp_path / f"{role}.o")],
                             capture_output=True, text=True)
        assert res.returncode == 0, (role, res.stderr)
    # no double function is called: the object's undefined symbols are float forms only
    res = subprocess.run(["nm", "-u", str(tmp_path / "c.o")], capture_output=True, text=True, check=True)
    called = {ln.split()[-1] for ln in res.stdout.splitlines() if ln.strip()}
    assert called and not (called & MATH_FUNCTIONS), called
    assert {c[:-1] for c in called if c.endswith("f")} <= MATH_FUNCTIONS | {"sincos"}
    assert gen.manifest["precision"]["real"] == "float"
    assert "-Wdouble-promotion" in gen.manifest["compile_flags"]["generated"]


def test_single_testbench_agrees_with_the_double_casadi_function(single, tmp_path):
    """The x86 float build on rows of the verification's samplers against the
    double CasADi Function: alpha (kinematics, no solve) within 1e-5 of its
    channel's scale, as float's 6e-8 rounding through a few dozen operations
    allows; e_v = nu - alpha within |nu| 2^-20."""
    from auvsym.verification.float32 import controller_inputs
    scenario, gen = single
    z, _ = controller_inputs(scenario, np.random.default_rng(3), 200)
    rows = np.asarray(z[:, 0, :], dtype=np.float32).astype(float)
    csv = tmp_path / "in.csv"
    csv.write_text("".join(",".join(repr(float(v)) for v in r) + "\n" for r in rows))
    bench = tmp_path / "tb"
    subprocess.run([CC, *STRICT, *SINGLE_FLAGS, "-Wno-unused-parameter", str(gen.files["c"]), str(gen.files["api_c"]),
                    str(gen.files["testbench"]), "-o", str(bench), "-lm"], check=True, capture_output=True)
    res = subprocess.run([str(bench), str(csv)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    got = np.array([[float(x) for x in ln.split(",")] for ln in res.stdout.splitlines()[1:]])
    assert got.shape[0] == 200 and got.shape[1] >= 19 and (got[:, 0] == 0).all()  # + the allocation's columns
    f = gen.function
    want = [np.array(v).T for v in f.map(200)(*np.split(rows.T, np.cumsum([6, 6, 3, 3, 9, 9, 3])[:7]))]
    alpha, e_v = got[:, 13:19], got[:, 7:13]
    assert np.abs(alpha - want[2]).max() <= 1e-5 * np.abs(want[2]).max()
    assert (np.abs(e_v - want[1]) <= 2.0 ** -20 * np.abs(rows[:, 6:12]).max(axis=1, keepdims=True) + 1e-30).all()


def test_the_in_double_adapter_is_the_float_controller(single):
    """casadi.external of the adapter against a NumPy float32 round trip of
    the inputs: the same inputs give the same outputs as the float bench."""
    _, gen = single
    so = compile_shared(gen, cache=False, api=False)
    ext = ca.external(f"{gen.prefix}_in_double", str(so))
    assert [ext.name_out(k) for k in range(ext.n_out())] == [n for n, *_ in OUTPUTS]
    rng = np.random.default_rng(0)
    args = [rng.normal(size=ext.size1_in(k)) for k in range(ext.n_in())]
    args[7] = np.array([0.5, 1.0, 1000.0, 0.05, 0.2, 0.02])
    a = [np.array(v).ravel() for v in ext(*args)]
    b = [np.array(v).ravel() for v in ext(*[np.float32(x).astype(float) for x in args])]
    assert all((x == y).all() for x, y in zip(a, b))  # the inputs are rounded to float first
    assert all(np.array_equal(np.float32(x).astype(float), x) for x in a)  # the outputs are floats


# ----- float32-robust ---------------------------------------------------------------------

@pytest.fixture(scope="module")
def measured():
    scenario = load_scenario("paper-admissible")
    return scenario, app.float32_error(scenario, samples=1500, seed=0)


def test_float32_error_is_measured_not_assumed(measured):
    scenario, e = measured
    assert e.samples == 1500 and e.non_finite == 0
    assert len(e.V3) == 1500 and len(e.p) == 1500
    # near e_v = 0 float cannot resolve e_v, and tau jumps by up to delta / (1 - delta) of itself
    delta = scenario.delta
    rel_tau = max(e.relative()["tau"])
    assert 0 < rel_tau <= 2 * delta / (1 - delta)
    assert max(e.relative()["alpha"]) < 1e-5


def test_float32_robust_holds_on_the_measured_error(measured):
    scenario, e = measured
    ledger = app.verify(scenario, samples=300, falsify=0)
    checks = {c.id: c for c in ledger.checks}
    c = check_float32_robust(scenario, theorem1(scenario), checks, e)
    assert c.verdict == "holds", c.detail
    assert 0 <= FLOAT32_MARGIN - c.worst <= FLOAT32_MARGIN


def test_float32_robust_fails_when_the_error_is_inflated(measured):
    scenario, e = measured
    ledger = app.verify(scenario, samples=300, falsify=0)
    checks = {c.id: c for c in ledger.checks}
    th = theorem1(scenario)
    c = check_float32_robust(scenario, th, checks, e, inflate=1e4)
    assert c.verdict == "fails" and c.counterexample is not None
    # the level it reports is the largest sampled V3 that float stops from decreasing (an oracle in NumPy)
    p = 1e4 * np.maximum(e.p, 0)
    stuck = th.beta * e.V3 <= th.kappa + p
    assert float(c.counterexample["V3"]) == pytest.approx(max(th.kappa / th.beta, e.V3[stuck].max()), rel=1e-12)
    assert ledger["float32-robust"].verdict == "n/a"  # not measured without --precision single


def test_verify_precision_single_puts_the_finding_in_the_ledger(tmp_path, capsys):
    assert main(["verify", "paper-admissible", "--precision", "single", "--samples", "300", "--falsify", "0",
                 "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    row = next(c for c in doc["checks"] if c["id"] == "float32-robust")
    assert row["verdict"] == "holds" and row["samples"] == 300


# ----- the Cortex-M4F ----------------------------------------------------------------------

@pytest.fixture(scope="module")
def m4f(tmp_path_factory):
    need("arm-none-eabi-gcc", "gcc-arm-none-eabi libnewlib-arm-none-eabi")
    need("qemu-system-arm", "qemu-system-arm")
    out = tmp_path_factory.mktemp("m4f")
    res = app.codegen("paper-admissible", out=out, precision="single", target="cortex-m4f")
    return out, res


def test_m4f_build_links_no_heap_and_fits(m4f):
    out, res = m4f
    t = res.target
    assert json.loads((out / "manifest.json").read_text())["target"] == json.loads(json.dumps(t))
    assert t["heap"]["forbidden_found"] == []
    assert t["size"]["controller_objects"]["text"] <= 16 * 1024
    assert t["stack"]["auvsym_controller_eval"]["bytes"] <= 1024
    assert t["stack"]["auvsym_controller_eval"]["unbounded"] == []


def test_m4f_static_stack_agrees_with_gcc_and_bounds_the_painted_stack(m4f):
    """Two independent oracles of the disassembly's stack analysis: gcc's
    -fstack-usage frames of the functions compiled here, and the deepest
    stack a real call used on QEMU (painted before, scanned after)."""
    _, res = m4f
    st = res.target["stack"]
    path = st["auvsym_controller_eval"]["path"]
    assert path[:2] == ["auvsym_controller_eval", "auvsym_controller"]
    used = res.target["qemu"]["stack_used_bytes"]
    assert 0 < used <= st["auvsym_controller_eval"]["bytes"]
    gcc, frames = st["gcc_stack_usage"], st["auvsym_controller_eval"]["frames"]
    for f in ("auvsym_controller_eval", "auvsym_controller"):
        assert frames[f] == gcc[f], (f, frames[f], gcc[f])  # the prologue's frame is gcc's own count
    assert sum(frames.values()) == st["auvsym_controller_eval"]["bytes"]


def test_m4f_run_on_qemu_counts_instructions_and_matches_x86(m4f):
    _, res = m4f
    q = res.target["qemu"]
    assert q["instructions_per_tick"] == 40.0  # 25 MHz SysTick under -icount shift=0 (1 instruction / ns)
    assert q["statuses"] == [0]
    e, f = q["eval"], q["function"]
    assert 1000 < e["instructions_min"] <= e["instructions_mean"] <= e["instructions_max"]
    # the generated function alone: the API's checks of 39 inputs and 18 outputs cost instructions on top
    assert f["calls"] == e["calls"] and 1000 < f["instructions_mean"] < e["instructions_mean"]
    u = q["ulp_vs_x86"]
    assert u["at_channel_scale"]["alpha"] <= u["bound"] and u["at_channel_scale"]["e_v"] <= u["bound"]
    assert u["tau_at_channel_scale_resolved"] <= u["bound"]
    assert u["tau_relative_unresolved"] <= u["tau_relative_allowed_unresolved"]


def test_codegen_target_refuses_without_the_cross_compiler(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("PATH", str(tmp_path))  # no arm-none-eabi-gcc on it (nor a host compiler)
    monkeypatch.setenv("CC", CC)
    assert main(["codegen", "paper-admissible", "--precision", "single", "--target", "cortex-m4f",
                 "--out", str(tmp_path / "o")]) == 3
    err = capsys.readouterr().err
    assert "gcc-arm-none-eabi" in err and "Traceback" not in err
    assert not (tmp_path / "o" / "manifest.json").exists()  # nothing vouches for an unbuilt target


def _cppcheck(d):
    """cppcheck's errors and warnings on every C file of `d`; none may remain
    but its one false positive: a scalar CasADi passes by address in res1[k]
    to the function it calls, which writes it (each reported one must be
    exactly that)."""
    files = sorted(str(p) for p in d.glob("*.c"))
    res = subprocess.run(["cppcheck", "--enable=warning,portability", "--std=c99", "-q", "-I", str(d), *files],
                         capture_output=True, text=True)
    found = [ln for ln in res.stderr.splitlines() if re.search(r": (error|warning|portability):", ln)]
    text = (d / "auvsym_controller.c").read_text()
    for ln in found:
        m = re.search(r"auvsym_controller\.c:\d+:\d+: error: Uninitialized variable: (w\d+) \[uninitvar\]", ln)
        assert m and re.search(rf"res1\[\d+\]=\(&{m.group(1)}\);", text), ln
    return found


def test_cppcheck_finds_no_error_in_the_generated_c(m4f):
    need("cppcheck", "cppcheck")
    out, _ = m4f
    assert _cppcheck(out) == []  # the paper's controller, its API, test bench, adapter and M4F bench


@pytest.mark.slow
def test_cppcheck_on_the_allocation_of_eight_thrusters(tmp_path):
    """The BlueROV2's controller with its allocation (6.5 minutes of cppcheck)."""
    need("cppcheck", "cppcheck")
    generate(load_scenario("bluerov2-formation"), out_dir=tmp_path, precision="single")
    _cppcheck(tmp_path)


# ----- the closed loop with the float C in it -----------------------------------------------

def test_the_closed_loop_with_the_float_controller_against_double():
    """`compare_precision` against NumPy on the two runs' own data, and the
    runs themselves: the summaries say which precision ran, the float loop
    parts from the double one only through the quantized command (the plant
    sees q(tau)), and the formation error stays within 1 mm of double's."""
    cmp = app.compare_precision("paper-admissible", duration=2.0, save_every=1)
    d = app.simulate("paper-admissible", duration=2.0, save_every=1)
    s = app.simulate("paper-admissible", duration=2.0, save_every=1, precision="single")
    assert (d.summary.precision, s.summary.precision) == ("double", "single")
    assert cmp["position_difference_max"] == np.abs(s.data["eta"][..., :3] - d.data["eta"][..., :3]).max()
    q = s.data["q_tau"] != d.data["q_tau"]
    assert cmp["q_tau_differs"]["fraction"] == q.mean() > 0
    first_q = d.data["t"][np.flatnonzero(q.reshape(len(q), -1).any(axis=1))[0]]
    assert cmp["q_tau_differs"]["first_t"] == first_q
    # before the first differing command the trajectories are the same to the bit
    before = d.data["t"] <= first_q
    assert (s.data["eta"][before] == d.data["eta"][before]).all()
    assert cmp["first_difference_t"] > first_q
    assert abs(cmp["single"]["steady_formation_error_max"] - cmp["double"]["steady_formation_error_max"]) < 1e-3


def test_single_precision_needs_the_c_controllers():
    with pytest.raises(Exception, match="needs the C controllers"):
        app.plan("paper-admissible", controller="casadi", precision="single")
    assert main(["simulate", "paper-admissible", "--controller", "casadi", "--precision", "single",
                 "--duration", "0.01"]) == 2


def test_a_failed_run_on_qemu_is_an_error_not_a_skip(tmp_path, monkeypatch, capsys):
    """A QEMU that starts and fails (a stand-in first on PATH, the real
    cross compiler behind it): codegen exits 3 and leaves no manifest; only
    a missing QEMU is recorded as not run."""
    need("arm-none-eabi-gcc", "gcc-arm-none-eabi libnewlib-arm-none-eabi")
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    fake = bin_dir / "qemu-system-arm"
    fake.write_text("#!/bin/sh\necho 'qemu: board lost' >&2\nexit 1\n")
    fake.chmod(0o755)
    monkeypatch.setenv("PATH", f"{bin_dir}:{os.environ['PATH']}")
    assert main(["codegen", "paper-admissible", "--precision", "single", "--target", "cortex-m4f",
                 "--out", str(tmp_path / "o")]) == 3
    err = capsys.readouterr().err
    assert "the bench on QEMU failed" in err and "board lost" in err
    assert not (tmp_path / "o" / "manifest.json").exists()


def test_without_qemu_the_target_is_built_and_measured_not_run(tmp_path, monkeypatch, capsys):
    need("arm-none-eabi-gcc", "gcc-arm-none-eabi libnewlib-arm-none-eabi")
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    # the cross tools and the host compiler's own (cc runs as and ld from PATH), no QEMU
    for tool in ("arm-none-eabi-gcc", "arm-none-eabi-size", "arm-none-eabi-nm", "arm-none-eabi-objdump", "as", "ld"):
        (bin_dir / tool).symlink_to(shutil.which(tool))
    monkeypatch.setenv("PATH", str(bin_dir))
    monkeypatch.setenv("CC", CC)
    assert main(["codegen", "paper-admissible", "--precision", "single", "--target", "cortex-m4f",
                 "--out", str(tmp_path / "o")]) == 0
    assert "not run on QEMU" in capsys.readouterr().out
    target = json.loads((tmp_path / "o" / "manifest.json").read_text())["target"]
    assert "qemu-system-arm" in target["qemu"]["skipped"] and target["heap"]["forbidden_found"] == []
    assert target["stack"]["auvsym_controller_eval"]["bytes"] > 0
