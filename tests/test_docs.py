"""The documentation's examples run: every ``python`` block of the README and
of docs/api.md, in a fresh working directory."""

import re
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


@pytest.mark.parametrize("doc,k,code", [pytest.param(d, k, c, marks=_marks(c), id=f"{d}[{k}]") for d, k, c in BLOCKS])
def test_example_runs(tmp_path, monkeypatch, capsys, doc, k, code):
    monkeypatch.chdir(tmp_path)
    exec(compile(code, f"{doc} block {k}", "exec"), {"__name__": "__example__"})
    assert capsys.readouterr().out.strip()  # it shows its results
    if "app.report(" in code:
        summary = tmp_path / "out" / "simulation" / "summary.json"
        assert summary.exists() and (tmp_path / "out" / "report" / "index.html").exists()
    if ".save(" in code:  # a controller file, with the interface `--controller` checks
        from auvsym.user_controller import load_controller
        for path in tmp_path.glob("*.casadi"):
            load_controller(path)
