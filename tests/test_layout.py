"""The package layout: one installed import name (auvsym), the import rules
between the core and the packages above it, no import circle, and short
functions in every module."""

import ast
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
UPPER = ("verification", "codegen", "reports")
#: The modules that may tie the packages above the core together: the
#: application layer (one run, which it shares with the sweeps; the sweep is
#: one of its commands, its points run on Dask workers by its cluster; the
#: tuner likewise, its trials on the sweep's cluster).
TIERS = {"auvsym.app", "auvsym.runs", "auvsym.sweep", "auvsym.sweep_point", "auvsym.sweep_cluster", "auvsym.tune",
         "auvsym.tune_trial"}
#: The command line, above the application layer: run by ``python -m auvsym``.
CLI = {"auvsym.cli", "auvsym.__main__"}
PACKAGES = {"auvsym": ROOT / "auvsym", **{f"auvsym.{p}": ROOT / p for p in UPPER}}
MODULES = {f"{pkg}.{path.stem}" if path.stem != "__init__" else pkg: path
           for pkg, folder in PACKAGES.items() for path in sorted(folder.glob("*.py"))}


def imported(module, source, package=None):
    """Absolute names of every module `source` (of `module`) imports, at any depth.

    `package` says whether `module` is a package (an ``__init__``); by
    default `MODULES` does."""
    if package is None:
        package = MODULES.get(module, Path()).stem == "__init__"
    return [name for names in _imports(module, source, package) for name in names]


def _imports(module, source, package):
    """Per import statement of `source` (at any depth, in functions too), the
    absolute names it imports: ``import a.b`` gives ``[a.b]``, ``from a
    import b, c`` gives ``[a, a.b, a.c]`` (``a.b`` may be a module or a name
    of ``a``)."""
    home = module if package else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield [a.name]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = home.split(".")[:len(home.split(".")) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            yield [base] + [f"{base}.{a.name}" for a in node.names]


def import_graph(sources, packages=()):
    """``{module: set of the modules of `sources` it imports}``: the package's
    own import graph, from `sources` (``{module: source}``; `packages` names
    the ones that are packages). ``from a import b`` is an edge to the module
    ``a.b`` if there is one, else to ``a`` (a name defined in ``a``); the
    implicit import of a module's parent packages is no edge (Python runs
    them first, whoever imports)."""
    graph = {}
    for module, source in sources.items():
        edges = set()
        for names in _imports(module, source, module in packages):
            base, *members = names
            targets = [m for m in members if m in sources]
            if len(targets) < len(members) or not members:
                targets.append(base)
            edges.update(t for t in targets if t in sources and t != module)
        graph[module] = edges
    return graph


def circles(graph):
    """Every import circle of `graph`: the strongly connected components of
    more than one module (Tarjan), each as a sorted list."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def violations(module, source):
    """Each import of `module` that breaks the layering, with the rule it breaks."""
    out = []
    own = module.split(".")[1] if module.count(".") >= 1 else None
    for name in imported(module, source):
        top = name.split(".")[0]
        above = next((m for m in TIERS | CLI if name == m or name.startswith(m + ".")), None)
        if above == "auvsym.cli" and module != "auvsym.__main__":
            out.append(f"{name}: only python -m auvsym (auvsym.__main__) runs the CLI")
        elif above and module not in TIERS | CLI:
            out.append(f"{name}: the application layer ({above}) stands above {module}")
        upper = name.split(".")[1] if name.startswith("auvsym.") and name.count(".") >= 1 else None
        if top in UPPER:
            out.append(f"{name}: the packages install as auvsym.{top}")
        elif upper in UPPER and upper != own and module not in TIERS:
            if own in UPPER:
                out.append(f"{name}: auvsym.{own} may import only the core")
            elif module == "auvsym.cli":
                out.append(f"{name}: the CLI reaches the packages through auvsym.app")
            else:
                out.append(f"{name}: the core never imports the packages above it")
    return out


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_follow_the_layering(module):
    assert violations(module, MODULES[module].read_text()) == []


@pytest.mark.parametrize("module,source", [
    ("auvsym.kinematics", "from auvsym.codegen import generate"),
    ("auvsym.kinematics", "def f():\n    from .verification import verify"),
    ("auvsym.cli", "from auvsym.reports import build_report"),
    ("auvsym.reports.html", "from auvsym.verification import theorem1"),
    ("auvsym.reports.html", "from ..codegen import generate"),
    ("auvsym.app", "import codegen"),
    ("auvsym.summary", "from .app import load"),
    ("auvsym.verification.ledger", "def f():\n    from auvsym import sweep"),
    ("auvsym.reports.report", "from auvsym.sweep import run_report_sweeps"),
    ("auvsym.app", "from .cli import main"),
    ("auvsym.sweep", "import auvsym.cli"),
])
def test_the_layering_check_catches_a_bad_import(module, source):
    assert violations(module, source)


def test_the_application_module_may_tie_the_packages():
    assert violations("auvsym.app", "from .codegen import generate\nfrom .verification import verify") == []


def _python(code, cwd):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True, text=True)


def test_installed_names(tmp_path):
    # run outside the repository, so only what is installed can be imported
    res = _python("import auvsym, auvsym.verification, auvsym.codegen, auvsym.reports; "
                  "print(auvsym.codegen.generate.__module__)", tmp_path)
    assert res.returncode == 0 and res.stdout.strip() == "auvsym.codegen.generate", res.stderr


@pytest.mark.parametrize("name", UPPER)
def test_no_other_top_level_name_is_installed(tmp_path, name):
    res = _python(f"import {name}", tmp_path)
    assert res.returncode != 0 and "ModuleNotFoundError" in res.stderr


def test_the_wheel_holds_only_auvsym(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q",
                    "-w", str(tmp_path), str(ROOT)], check=True, capture_output=True)
    wheel, = tmp_path.glob("auvsym-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert {n.split("/")[0] for n in names} == {"auvsym", wheel.name.split("-py")[0] + ".dist-info"}
    for needed in ("auvsym/codegen/templates/api.h", "auvsym/data/scenarios/paper.toml",
                   "auvsym/data/vehicles/remus100.toml", "auvsym/verification/ledger.py",
                   "auvsym/reports/html.py"):
        assert needed in names


#: Lines of code a function may have after its docstring.
MAX_FUNCTION_LINES = 60


def function_lengths(source):
    """``(name, lines of code after the docstring)`` of every function of
    `source` (methods and nested functions too)."""
    tree = ast.parse(source)
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body[1:] if ast.get_docstring(node) else node.body
            yield node.name, body[-1].end_lineno - body[0].lineno + 1 if body else 0


@pytest.mark.parametrize("module", sorted(MODULES))
def test_functions_are_short(module):
    long = [(name, n) for name, n in function_lengths(MODULES[module].read_text()) if n > MAX_FUNCTION_LINES]
    assert long == []


def _function(lines, docstring=True):
    """The source of a function with `lines` lines of code after its docstring."""
    doc = ['    """A docstring', '    of two lines."""'] if docstring else []
    return "\n".join(["def f(x):", *doc, *(["    x += 1"] * (lines - 1)), "    return x", ""])


@pytest.mark.parametrize("lines,docstring", [(61, True), (61, False), (200, True)])
def test_the_length_check_catches_a_long_function(lines, docstring):
    assert dict(function_lengths(_function(lines, docstring))) == {"f": lines}
    # nested in a class, as a method
    method = "class C:\n" + "\n".join("    " + line for line in _function(lines, docstring).splitlines())
    assert [n for _, n in function_lengths(method) if n > MAX_FUNCTION_LINES] == [lines]


def test_the_length_check_counts_no_docstring():
    assert dict(function_lengths(_function(MAX_FUNCTION_LINES))) == {"f": MAX_FUNCTION_LINES}


SOURCES = {module: path.read_text() for module, path in MODULES.items()}
PACKAGE_MODULES = {module for module, path in MODULES.items() if path.stem == "__init__"}


def test_no_import_circle():
    # imports inside functions count: they run as soon as the function does
    assert circles(import_graph(SOURCES, PACKAGE_MODULES)) == []


@pytest.mark.parametrize("sources,circle", [
    ({"auvsym.a": "from .b import f", "auvsym.b": "from .a import g"}, ["auvsym.a", "auvsym.b"]),
    ({"auvsym.a": "from . import b", "auvsym.b": "def f():\n    from .c import g",
      "auvsym.c": "import auvsym.a as a", "auvsym.d": "from .a import h"}, ["auvsym.a", "auvsym.b", "auvsym.c"]),
    ({"auvsym.p": "from .m import f", "auvsym.p.m": "from auvsym.p import g"}, ["auvsym.p", "auvsym.p.m"]),
    ({"auvsym.p.x": "from ..q import f", "auvsym.q": "def g():\n    from .p.x import h"},
     ["auvsym.p.x", "auvsym.q"]),
])
def test_the_circle_check_catches_a_circle(sources, circle):
    assert circles(import_graph(sources, {"auvsym.p"})) == [circle]


def test_importing_a_submodule_is_no_edge_to_its_package():
    # `from . import b` needs the package only as the parent of b, which
    # Python runs first whoever imports b: no circle with the package's __init__
    sources = {"auvsym": "from .a import f", "auvsym.a": "from . import b\nfrom auvsym import c", "auvsym.b": "",
               "auvsym.c": ""}
    assert import_graph(sources, {"auvsym"}) == {"auvsym": {"auvsym.a"}, "auvsym.a": {"auvsym.b", "auvsym.c"},
                                                 "auvsym.b": set(), "auvsym.c": set()}
    assert circles(import_graph(sources, {"auvsym"})) == []
