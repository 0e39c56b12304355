"""The documentation's examples run as a user runs them: every ``python``
block of the README and of docs/api.md saved as ``example.py`` in an empty
directory and run with ``python example.py``."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
BLOCKS = [(doc, k, code) for doc in ("README.md", "docs/api.md")
          for k, code in enumerate(re.findall(r"```python\n(.*?)```", (ROOT / doc).read_text(), re.S))]


def test_the_readme_has_a_python_example():
    assert any(doc == "README.md" for doc, _, _ in BLOCKS)


def _marks(code):
    # the example that writes a whole report (simulation, verification, 13 sweep runs) takes about
    # 40 s: slow; the fast suite has the report's own tests (tests/test_report.py)
    return pytest.mark.slow if "app.report(" in code else ()


def _run_script(directory, code, timeout=600):
    (directory / "example.py").write_text(code)
    return subprocess.run([sys.executable, "example.py"], cwd=directory, capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL)


@pytest.mark.parametrize("doc,k,code", [pytest.param(d, k, c, marks=_marks(c), id=f"{d}[{k}]") for d, k, c in BLOCKS])
def test_example_runs_as_a_script(tmp_path, doc, k, code):
    res = _run_script(tmp_path, code)
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stdout.strip()  # it shows its results
    if "app.report(" in code:
        summary = json.loads((tmp_path / "out" / "simulation" / "summary.json").read_text())
        assert summary["completed"] is True
        assert (tmp_path / "out" / "report" / "index.html").is_file()
        assert res.stdout.split()[-1] in ("0", "1")  # the report's exit code, printed last
    if ".save(" in code:  # a controller file, with the interface `--controller` checks
        from auvsym.user_controller import load_controller
        for path in tmp_path.glob("*.casadi"):
            load_controller(path)


def test_a_report_at_a_scripts_top_level_is_one_clear_line_and_writes_nothing(tmp_path):
    # the README's example without its guard: Dask's spawned workers would run the script again
    code = ("from auvsym import app\n\n"
            "sc = app.load('paper-admissible')\n"
            "print('started')\n"
            "app.report(sc, 'out/report', samples=200, falsify=0, sweep_duration=0.1)\n")
    res = _run_script(tmp_path, code, timeout=120)
    assert res.returncode == 1 and res.stdout.count("started") == 1  # never ran twice
    last = res.stderr.strip().splitlines()[-1]
    assert last.startswith("auvsym.errors.AuvsymError: ") and "example.py, line 5" in last
    assert "__main__" in last
    assert not (tmp_path / "out").exists()
