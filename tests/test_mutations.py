"""The tests catch slips on their own: each one-line slip of the source in
`SLIPS` is applied to a copy of the source tree, and the test file of its
module, run against the mutated copy, must fail. A control run of the same
test files on the unmutated copy passes, so a failure is the slip's doing.
docs/mutations.md lists the table.

Each mutant runs in a child process from the copy's root, where the copy's
``auvsym/`` holds ``verification/``, ``codegen/`` and ``reports/`` as the
installed package does (setuptools' package-dir mapping), so every
``auvsym.*`` import resolves inside the copy; the child checks that first.
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
SUBPACKAGES = ("verification", "codegen", "reports")  # -> auvsym.<name>

# Selections of the catching test files (the tests of that module that can
# see the slip; the whole file where it is quick).
VEHICLE = ("tests/test_vehicle.py", "fossen or _is_ or spec_section")
KINEMATICS = ("tests/test_kinematics.py", None)
LAW = ("tests/test_control_law.py", "transcription or visible or alpha_dot or interface")
QUANT = ("tests/test_quantizers.py", "every_band or sign_change or lemma1 or closed_form")
THEOREM = ("tests/test_theorem_repaired.py", "closed_form or admissible")
LOAD = ("tests/test_channel_load.py", "not run")  # the synthetic signals: no simulation to compile
CODEGEN = ("tests/test_codegen.py", "status")
OBSERVERS = ("tests/test_observers.py", None)
VERIFICATION = ("tests/test_verification.py", "P1_holds_for_remus_and_fails")
REPORT = ("tests/test_report.py", "well_formed or ledger_rows or description_is_text or every_image or in_the_browser")

#: (id, file, original text (occurs exactly once), replacement, what it gets wrong, catcher)
SLIPS = [
    ("C-negated", "auvsym/vehicle.py", "return coriolis_from_mass(self.M, nu)",
     "return -coriolis_from_mass(self.M, nu)", "C(nu) negated", VEHICLE),
    ("C-without-added-mass", "auvsym/vehicle.py", "return coriolis_from_mass(self.M, nu)",
     "return coriolis_from_mass(self.M_RB, nu)", "C = C_RB only (C_A dropped)", VEHICLE),
    ("C-p2-wrong-block", "auvsym/vehicle.py", "p2 = ca.mtimes(Mx[3:6, 0:3], nu1)",
     "p2 = ca.mtimes(Mx[0:3, 3:6], nu1)", "p2 of the momentum formula with M12 for M21", VEHICLE),
    ("g-buoyancy-sign", "auvsym/vehicle.py", "f_b = -ca.mtimes(Rt,", "f_b = ca.mtimes(Rt,",
     "buoyancy pointing down in g(eta)", VEHICLE),
    ("g-earth-frame", "auvsym/vehicle.py", "Rt = rotation(eta[3:6]).T", "Rt = rotation(eta[3:6])",
     "g(eta) with R instead of R^T", VEHICLE),
    ("D-no-abs", "auvsym/vehicle.py", "* ca.fabs(nu))", "* nu)", "D(nu) = D_L + diag(d_Q nu) (no |nu|)",
     VEHICLE),
    ("M_RB-H-transposed", "auvsym/vehicle.py", "_skew_np(self.r_g).T],", "_skew_np(self.r_g)],",
     "H(r_g) with S(r_g) for S(r_g)^T", VEHICLE),
    ("R-order", "auvsym/kinematics.py", "ca.mtimes([Rz, Ry, Rx])", "ca.mtimes([Rx, Ry, Rz])",
     "R = Rx Ry Rz instead of Rz Ry Rx", KINEMATICS),
    ("T-sign", "auvsym/kinematics.py", "ca.horzcat(0, -sph, cth * cph),", "ca.horzcat(0, sph, cth * cph),",
     "a sign of T(eta2)", KINEMATICS),
    ("law-no-g", "auvsym/control_law.py", "+ vehicle.g(eta) - Xi", "- Xi", "g(eta) dropped from A", LAW),
    ("law-Xi-R", "auvsym/control_law.py", "Xi = ca.vertcat(ca.mtimes(R.T, consensus)",
     "Xi = ca.vertcat(ca.mtimes(R, consensus)", "Xi built with R instead of R^T", LAW),
    ("law-Xi-sign", "auvsym/control_law.py", "- Xi - k_ev * e_v", "+ Xi - k_ev * e_v", "+Xi in A", LAW),
    ("law-no-C", "auvsym/control_law.py", "ca.mtimes(M, alpha_dot) + ca.mtimes(vehicle.C(nu), nu) + ",
     "ca.mtimes(M, alpha_dot) + ", "C(nu) nu dropped from A", LAW),
    ("law-tanh-epsilon", "auvsym/control_law.py", "ca.tanh(e_v * (1 / epsilon))", "ca.tanh(e_v * epsilon)",
     "tanh(e_v epsilon) for tanh(e_v / epsilon)", LAW),
    ("law-alpha2-T-inverse", "auvsym/control_law.py", "alpha_v2 = ca.mtimes(euler_T(eta2),",
     "alpha_v2 = ca.mtimes(euler_T_inv(eta2),", "alpha_v2 with T^-1 instead of T", LAW),
    ("log-upper-edge", "auvsym/quantizers.py", "v = ca.if_else(a > v / (1 - sigma)",
     "v = ca.if_else(a >= v / (1 - sigma)", "log quantizer's upper band edge > -> >=", QUANT),
    ("log-dead-zone-edge", "auvsym/quantizers.py", "ca.if_else(a < dead, 0", "ca.if_else(a <= dead, 0",
     "log quantizer's dead-zone edge taken by 0", QUANT),
    ("hyst-lower-edge", "auvsym/quantizers.py", "a <= w / (1 + delta))", "a < w / (1 + delta))",
     "hysteresis lower edge <= -> <", QUANT),
    ("hyst-upper-edge", "auvsym/quantizers.py", "a > w / (1 - delta), a >= u_min)",
     "a > w * (1 + delta), a >= u_min)", "hysteresis upper edge w/(1-delta) -> w(1+delta)", QUANT),
    ("hyst-zero-band-closed", "auvsym/quantizers.py", "a >= u_min)", "a > u_min)",
     "hysteresis zero band [0, u_min] (closed, the paper's)", QUANT),
    ("load-per-step", "auvsym/channel_load.py", "3 * b * int(n_changes) / horizon", "3 * b * int(n_changes) / steps",
     "send-on-change rate per step instead of per second", LOAD),
    ("load-bits", "auvsym/channel_load.py", "return math.ceil(math.log2(2 * (hi - lo + 1) + 1))",
     "return math.ceil(math.log2(2 * (hi - lo + 1)))", "bits per component without the zero code", LOAD),
    ("theorem-no-sqrt3", "verification/theorem.py", "float(np.sqrt(3) * omega *", "float(omega *",
     "sqrt(3) dropped from omega_bar", THEOREM),
    ("theorem-kappa-prime", "verification/theorem.py", "(lmax / (2 * t1) + 1 / (2 * t3))",
     "(lmax / (2 * t1) + 1 / t3)", "kappa' with 1/theta_3 for 1/(2 theta_3)", THEOREM),
    ("theorem-l-prime", "verification/theorem.py", "lp = l + (t1 + t2) / 2", "lp = l + (t1 + t2) / 4",
     "l' with (theta_1 + theta_2)/4", THEOREM),
    ("P1-vacuous", "verification/properties.py", "if asym > 0 or lam <= 0:", "if False:",
     "P1 can never fail", VERIFICATION),
    ("api-epsilon-guard", "codegen/templates/api.c", "&& g[@GUARD@_GAIN_EPSILON] > 0.0 ", "",
     "the C API's epsilon guard removed", CODEGEN),
    ("api-tau-min-guard", "codegen/templates/api.c", "\n          && g[@GUARD@_GAIN_TAU_MIN] >= 0.0)) {",
     ")) {", "the C API's tau_min guard removed", CODEGEN),
    ("observer-consensus-sign", "auvsym/observers.py", "dp -= kp[m] * a * ca.sign(p[i] - p[j])",
     "dp += kp[m] * a * ca.sign(p[i] - p[j])", "observer consensus term of (19) with the wrong sign", OBSERVERS),
    ("observer-mapped-sign", "auvsym/observers.py", "[-(kp * a * ca.sign(pi - pj))", "[(kp * a * ca.sign(pi - pj))",
     "the mapped observer's consensus term of (19) with the wrong sign", OBSERVERS),
    ("observer-rate-dropped", "auvsym/observers.py", "dkv.append(self.gain * ca.norm_1(v[i] - v[j]))",
     "dkv.append(ca.norm_1(v[i] - v[j]))", "the adaptation rate nu dropped from (22) on the edges", OBSERVERS),
    ("report-table-unclosed", "reports/html.py", 'out.append("</table>")', 'out.append("")',
     "tables left unclosed", REPORT),
    ("report-no-escape", "reports/html.py", "return html.escape(str(text))", "return str(text)",
     "html.escape removed", REPORT),
    ("report-all-holds", "reports/html.py",
     "f\"<span class='{cls}'>{c['verdict'].upper() if c['verdict'] == 'fails' else c['verdict']}</span>\"",
     "\"<span class='holds'>holds</span>\"", "every verdict shown as holds", REPORT),
]


def _ignore(_, names):
    return {n for n in names if n in (".git", "__pycache__", ".pytest_cache") or n.endswith(".egg-info")}


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    """The source tree, copied once."""
    dst = tmp_path_factory.mktemp("pristine") / "src"
    shutil.copytree(ROOT, dst, ignore=_ignore)
    return dst


def _tree(pristine, tmp_path, slip=None):
    """A copy of the tree with `slip` applied, laid out as the installed package."""
    root = tmp_path / "tree"
    shutil.copytree(pristine, root)
    if slip is not None:
        _, rel, old, new, *_ = slip
        path = root / rel
        text = path.read_text()
        assert text.count(old) == 1, f"{rel}: the original text occurs {text.count(old)} times"
        path.write_text(text.replace(old, new))
    for sub in SUBPACKAGES:
        shutil.copytree(root / sub, root / "auvsym" / sub)
    return root


def _run(root, catcher, tmp_path):
    test_file, select = catcher
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTEST_ADDOPTS")}
    env.update(PYTHONPATH=str(root), AUVSYM_CACHE=str(tmp_path / "cache"), PYTHONDONTWRITEBYTECODE="1")
    args = [test_file, "-x", "-q", "-m", "not slow", "-p", "no:cacheprovider"] + (["-k", select] if select else [])
    # one child: check that every auvsym import resolves inside the copy, then run pytest (exit 3 if not)
    code = ("import sys, pathlib, pytest, auvsym, auvsym.verification, auvsym.codegen, auvsym.reports\n"
            f"root = pathlib.Path({str(root.resolve())!r})\n"
            "mods = (auvsym, auvsym.verification, auvsym.codegen, auvsym.reports)\n"
            "outside = [m.__file__ for m in mods if not pathlib.Path(m.__file__).resolve().is_relative_to(root)]\n"
            "if outside:\n    print('imports outside the copy:', outside)\n    sys.exit(3)\n"
            f"sys.exit(pytest.main({args!r}))\n")
    cmd = [sys.executable, "-c", code]
    return subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, timeout=600)


CATCHERS = sorted({s[-1] for s in SLIPS}, key=str)


@pytest.mark.parametrize("catcher", CATCHERS, ids=[c[0].split("/")[-1] for c in CATCHERS])
def test_unmutated_tree_passes(pristine, tmp_path, catcher):
    res = _run(_tree(pristine, tmp_path), catcher, tmp_path)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-2000:]


@pytest.mark.parametrize("slip", SLIPS, ids=[s[0] for s in SLIPS])
def test_slip_is_caught(pristine, tmp_path, slip):
    res = _run(_tree(pristine, tmp_path, slip), slip[-1], tmp_path)
    # 1: tests failed. 2-5 would be an interrupted run, a usage error (or imports outside the copy: 3)
    # or no tests collected
    assert res.returncode == 1, (f"slip {slip[0]} ({slip[4]}) survived {slip[-1][0]}: exit {res.returncode}\n"
                                 + res.stdout[-2000:] + res.stderr[-2000:])


def test_the_table_is_large_enough():
    assert len(SLIPS) >= 20
    assert len({s[0] for s in SLIPS}) == len(SLIPS)
