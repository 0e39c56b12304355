"""Acceptance: .ci/run runs the README's test command and the slow suite, and
fails when a test fails."""

import os
import re
import stat
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]


def readme_test_command():
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```(?:sh|bash)?\n(.*?)```", text, re.S)
    return blocks[1].strip().splitlines()  # the second command of the README


def _normal(cmd):
    return " ".join(cmd.replace("python3 -m pip", "pip").replace("--quiet", "").split())


def test_ci_runs_the_readme_test_command():
    ci = [_normal(line) for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    for line in readme_test_command():
        for part in line.split("&&"):
            assert _normal(part) in ci, part


def test_ci_runs_the_slow_suite_too():
    ci = [_normal(line) for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert any(line.startswith("python3 -m pytest") and "-m slow" in line for line in ci)


@pytest.mark.parametrize("pytest_rc,expected", [(0, 0), (1, 1), (5, "nonzero")])
def test_ci_propagates_test_failure(tmp_path, pytest_rc, expected):
    # a stand-in python3 first on PATH: pip succeeds, pytest exits with pytest_rc
    fake = tmp_path / "python3"
    fake.write_text(f'#!/bin/sh\nif [ "$2" = "pytest" ]; then exit {pytest_rc}; fi\nexit 0\n')
    fake.chmod(fake.stat().st_mode | stat.S_IEXEC)
    env = dict(os.environ, PATH=f"{tmp_path}:{os.environ['PATH']}")
    rc = subprocess.run(["bash", str(ROOT / ".ci" / "run")], env=env, capture_output=True).returncode
    assert rc != 0 if expected == "nonzero" else rc == expected
