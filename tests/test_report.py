"""Issue 6: the report -- structure, figures, and numbers that are the verify
and simulate commands' own."""

import base64
import io
import json
import re
import shutil
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from auvsym.cli import main
from auvsym.reports import figures
from auvsym.reports.html import fmt, numbers

# its module fixtures are computed once: every test of the module on one xdist worker
pytestmark = [pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler"), pytest.mark.xdist_group("report")]
PAPER = (Path(__file__).parents[1] / "auvsym" / "data" / "scenarios" / "paper.toml").read_text()
SECTIONS = ("scenario", "verdicts", "slips", "figures", "bounds", "jumps", "load", "sweeps", "plausibility", "stamp")


@pytest.fixture(scope="module")
def short_paper(tmp_path_factory):
    d = tmp_path_factory.mktemp("scen")
    path = d / "paper-short.toml"
    path.write_text(PAPER.replace("duration = 60.0", "duration = 2.0").replace('name = "paper"', 'name = "paper-short"'))
    return str(path)


@pytest.fixture(scope="module")
def report_run(short_paper, tmp_path_factory):
    out = tmp_path_factory.mktemp("rep") / "report"
    code = main(["report", short_paper, "--out", str(out), "--samples", "500", "--falsify", "2",
                 "--sweep-duration", "0.3"])
    return code, out


def test_report_exit_code_follows_verify_and_writes_everything(report_run, short_paper, capsys):
    code, out = report_run
    # SPEC section 12: report exits as verify does; paper's sigma = 0.8 > sigma_max = 0.5
    assert code == main(["verify", short_paper, "--samples", "500", "--falsify", "2"]) == 1
    assert json.loads((out / "report.json").read_text())["verify"]["exit_code"] == 1
    assert (out / "index.html").exists() and (out / "report.json").exists()
    assert (out / "simulation" / "summary.json").exists()
    assert len(list(out.glob("fig*.png"))) == 11


def test_every_section_present(report_run):
    _, out = report_run
    page = (out / "index.html").read_text()
    for sec in SECTIONS:
        assert f"id='{sec}'" in page, sec
    assert "http://" not in page and "https://" not in page  # no external resources


def test_every_image_decodes(report_run):
    _, out = report_run
    page = (out / "index.html").read_text()
    images = re.findall(r"src='data:image/png;base64,([A-Za-z0-9+/=]+)'", page)
    assert len(images) == 11
    for b64 in images:
        img = matplotlib.image.imread(io.BytesIO(base64.b64decode(b64)), format="png")
        assert img.shape[0] > 100 and img.shape[1] > 100


def test_every_number_of_report_json_is_on_the_page(report_run):
    _, out = report_run
    page = (out / "index.html").read_text()
    report = json.loads((out / "report.json").read_text())
    missing = [x for x in numbers(report) if fmt(x) not in page]
    assert not missing, missing[:20]
    assert sum(1 for _ in numbers(report)) > 500


def test_every_figure_has_a_caption(report_run):
    _, out = report_run
    report = json.loads((out / "report.json").read_text())
    assert set(report["figures"]) == {"graph", "paths", "coordination", "position", "attitude", "lyapunov",
                                      "sigma_sweep", "delta_sweep", "forces", "v3_jumps", "load"}
    for f in report["figures"].values():
        assert len(f["caption"]) > 60 and "Look at" in f["caption"], f["file"]


def test_verdicts_are_the_verify_commands(report_run, short_paper, capsys):
    _, out = report_run
    report = json.loads((out / "report.json").read_text())
    capsys.readouterr()
    main(["verify", short_paper, "--json", "--samples", "500", "--falsify", "2"])
    direct = json.loads(capsys.readouterr().out)
    for d in (report["verify"], direct):
        d.pop("wall_time_s")
        for c in d["checks"]:  # timings: the rest must be equal
            if c["falsification"]:
                c["falsification"].pop("seconds")
    assert report["verify"] == json.loads(json.dumps(direct))


def test_simulation_numbers_are_the_simulate_commands(report_run, short_paper, capsys, tmp_path):
    _, out = report_run
    report = json.loads((out / "report.json").read_text())
    assert report["simulation"] == json.loads((out / "simulation" / "summary.json").read_text())
    capsys.readouterr()
    assert main(["simulate", short_paper, "--json", "--out", str(tmp_path / "sim")]) == 0
    direct = json.loads(capsys.readouterr().out)
    for d in (report["simulation"], direct):
        d.pop("wall_time_s")
    assert report["simulation"] == direct


def test_refuses_a_foreign_directory(tmp_path, short_paper, capsys):
    (tmp_path / "thesis.tex").write_text("precious")
    assert main(["report", short_paper, "--out", str(tmp_path)]) == 2
    assert "not an auvsym report directory" in capsys.readouterr().err
    assert (tmp_path / "thesis.tex").read_text() == "precious" and not (tmp_path / "index.html").exists()


def test_failed_run_leaves_no_page(tmp_path, short_paper, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(Path(short_paper).read_text().replace("dt = 1e-4", "dt = 2e-3"))  # unstable period
    out = tmp_path / "rep"
    assert main(["report", str(bad), "--out", str(out), "--samples", "200"]) == 3
    assert not (out / "index.html").exists() and not (out / "report.json").exists()


# ----- figure hygiene: labelled axes with units, legends ------------------------------

@pytest.fixture()
def captured(monkeypatch):
    figs = []
    monkeypatch.setattr(figures, "_save", lambda fig, path, rect=None: figs.append(fig))
    return figs


def fake_run(paper, n_t=50):
    t = np.linspace(0, 1, n_t)
    rng = np.random.default_rng(0)
    data = {"t": t, "eta": rng.normal(size=(n_t, 3, 6)), "nu": rng.normal(size=(n_t, 3, 6)),
            "tau": rng.normal(size=(n_t, 3, 6)), "e1": rng.normal(size=(n_t, 3, 3)),
            "e2": rng.normal(size=(n_t, 3, 3)), "V3": np.exp(-t) + 1e-3}
    return data


@pytest.mark.parametrize("name", ["graph", "paths", "coordination", "position", "attitude", "lyapunov", "force",
                                  "sigma", "delta"])
def test_figures_have_units_legends_captions(paper, captured, name, tmp_path):
    from auvsym.verification import theorem1
    data, th = fake_run(paper), theorem1(paper)
    rows_s = [{"sigma": s, "steady_position_error": 1e-3, "convergence_time": 10.0} for s in (0.1, 0.5)]
    rows_d = [{"delta": d, "switches": 100, "kappa": 0.05} for d in (0.1, 0.5)]
    call = {"graph": lambda: figures.graph_figure(paper, tmp_path / "f.png"),
            "paths": lambda: figures.paths_figure(paper, data, tmp_path / "f.png"),
            "coordination": lambda: figures.coordination_figure(paper, data, tmp_path / "f.png"),
            "position": lambda: figures.position_error_figure(paper, data, tmp_path / "f.png"),
            "attitude": lambda: figures.attitude_error_figure(paper, data, tmp_path / "f.png"),
            "lyapunov": lambda: figures.lyapunov_figure(th, data, tmp_path / "f.png"),
            "force": lambda: figures.force_figure(paper, data, tmp_path / "f.png"),
            "sigma": lambda: figures.sigma_sweep_figure(rows_s, th, tmp_path / "f.png"),
            "delta": lambda: figures.delta_sweep_figure(rows_d, tmp_path / "f.png")}[name]
    caption = call()
    assert "Look at" in caption
    fig = captured[-1]
    axes = [a for a in fig.axes if a.get_visible()]
    for ax in axes:
        # stacked panels and twin axes share x: the label (with unit) is on one of the group
        group = ax.get_shared_x_axes().get_siblings(ax)
        assert any(re.search(r"\(.+\)", a.get_xlabel()) for a in group), (name, "x")
        assert re.search(r"\(.+\)", ax.get_ylabel()), (name, "y", ax.get_ylabel())
    assert any(ax.get_legend() is not None for ax in axes) or fig.legends, name


def test_a_diverging_sweep_point_is_a_result(short_paper):
    # dt beyond the sampled loop's limit: the point diverges; the sweep reports it
    from auvsym.sweep import Axis, SweepDefinition, run_point
    bad = Path(short_paper).with_name("unstable.toml")
    bad.write_text(Path(short_paper).read_text().replace("dt = 1e-4", "dt = 2e-3"))
    from auvsym.scenario import load_scenario
    sc = load_scenario(str(bad))
    d = SweepDefinition(sc, (Axis("quantizer.measurement.sigma", (0.4,)),), duration=2.0)
    p = d.points()[0]
    row = run_point(sc, p, 0, 2.0, d.key(p))
    assert row["status"] == "diverged" and 0 < row["diverged_t"] < 2.0 and row["diverged_agent"] >= 1
    assert row["steady_position_error_max"] is None
    assert row["sampling_stable"] is False and row["spectral_radius"] > 1  # the admissibility check saw it coming


def test_every_sweep_point_of_the_report_ran(report_run):
    # the sigma and delta sweeps share one Dask cluster: no point may be lost between them
    _, out = report_run
    sweeps = json.loads((out / "report.json").read_text())["sweeps"]
    rows = sweeps["sigma"] + sweeps["delta"]
    assert len(rows) == 13 and all(r["status"] == "ok" for r in rows), [r["reason"] for r in rows]
