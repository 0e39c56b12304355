"""Issue 6: the report -- structure, figures, and numbers that are the verify
and simulate commands' own."""

import base64
import html.parser
import io
import json
import re
import shutil
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from auvsym.app import DELTAS, SIGMAS
from auvsym.cli import main
from auvsym.reports import figures
from auvsym.reports.html import fmt, numbers
from auvsym.verification.ledger import CHECK_IDS

# its module fixtures are computed once: every test of the module on one xdist worker
pytestmark = [pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler"), pytest.mark.xdist_group("report")]
PAPER = (Path(__file__).parents[1] / "auvsym" / "data" / "scenarios" / "paper.toml").read_text()
#: The scenario's free-text description, shown on the page: markup in it must come out as text.
HOSTILE = '<script>alert(1)</script> "><img src=x onerror=alert(1)>'
#: The [tuning] table of the report's scenario: printable, so it loads, and markup in it must stay text.
STUDY, TUNED_DIR = "0123456789abcdef" * 4, '/tmp/tune "><img src=x onerror=alert(1)> dir'
SECTIONS = ("scenario", "verdicts", "slips", "figures", "bounds", "jumps", "load", "sweeps", "plausibility", "actuators",
            "stamp")


@pytest.fixture(scope="module")
def short_paper(tmp_path_factory):
    d = tmp_path_factory.mktemp("scen")
    path = d / "paper-short.toml"
    text = PAPER.replace("duration = 60.0", "duration = 2.0").replace('name = "paper"', 'name = "paper-short"')
    text = re.sub(r"(?m)^description = .*$", lambda _: f"description = '{HOSTILE}'", text)  # a TOML literal string
    # as `auvsym tune` marks a tuned.toml (the report links the study), a hostile directory included
    text += f"\n[tuning]\nstudy = \"{STUDY}\"\ntrial = 7\ndirectory = '{TUNED_DIR}'\n"
    path.write_text(text)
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
    assert len(list(out.glob("fig*.png"))) == 12
    # the side-by-side run with REMUS 100's own actuators (the scenario assumes ideal actuation)
    side = json.loads((out / "simulation-vehicle" / "summary.json").read_text())
    assert side["actuators"]["model"] == "vehicle" and side["duration"] == pytest.approx(0.3)


# ----- the page, parsed: a strict HTML checker and a small DOM -------------------

#: Elements without an end tag (WHATWG HTML, "void elements").
VOID = frozenset("area base br col embed hr img input link meta source track wbr".split())
#: Start tags before which a browser closes an open <p> (the "in body" insertion
#: mode): inside a <p> they are mis-nested, whatever the source's end tags say.
CLOSES_P = frozenset("address article aside blockquote details dialog div dl fieldset figcaption figure footer form "
                     "h1 h2 h3 h4 h5 h6 header hr main menu nav ol p pre section summary table ul".split())
#: Elements that may only sit directly inside one of the listed parents.
PARENTS = {"tr": {"table", "thead", "tbody", "tfoot"}, "td": {"tr"}, "th": {"tr"},
           "thead": {"table"}, "tbody": {"table"}, "tfoot": {"table"}, "li": {"ul", "ol"},
           "summary": {"details"}, "figcaption": {"figure"}, "head": {"html"}, "body": {"html"}}


class Node:
    """An element of the parsed page (``tag``, ``attrs``, ``children``: Nodes and strings)."""

    def __init__(self, tag, attrs, parent):
        self.tag, self.attrs, self.parent, self.children = tag, attrs, parent, []

    def iter(self):
        """This element and every element below it, in document order."""
        yield self
        for c in self.children:
            if isinstance(c, Node):
                yield from c.iter()

    def find_all(self, tag):
        return [n for n in self.iter() if n.tag == tag]

    def elements(self, tag=None):
        """The child elements (of `tag`)."""
        return [c for c in self.children if isinstance(c, Node) and (tag is None or c.tag == tag)]

    @property
    def text(self):
        """The text content: every text node below, in order."""
        return "".join(c if isinstance(c, str) else c.text for c in self.children)


class StrictHTML(html.parser.HTMLParser):
    """`html.parser` made strict: `errors` lists every non-void element left
    open or closed out of order, every stray end tag, end tags and
    self-closing syntax on the wrong kind of element, elements outside their
    parent (a td outside a tr, a table inside a p, ...), duplicate
    attributes and duplicate ids, with their line numbers."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.root = Node("#document", {}, None)
        self.stack, self.ids, self.errors, self.doctype = [self.root], {}, [], None

    def _error(self, what):
        self.errors.append(f"line {self.getpos()[0]}: {what}")

    def handle_decl(self, decl):
        self.doctype = decl

    def handle_starttag(self, tag, attrs):
        parent = self.stack[-1]
        names = [k for k, _ in attrs]
        if len(set(names)) != len(names):
            self._error(f"<{tag}> repeats an attribute: {names}")
        if parent.tag == "p" and tag in CLOSES_P:
            self._error(f"<{tag}> inside <p> (a browser closes the p before it)")
        if tag in PARENTS and parent.tag not in PARENTS[tag]:
            self._error(f"<{tag}> inside <{parent.tag}>, not in {sorted(PARENTS[tag])}")
        node = Node(tag, dict(attrs), parent)
        parent.children.append(node)
        if "id" in node.attrs:
            if node.attrs["id"] in self.ids:
                self._error(f"duplicate id {node.attrs['id']!r} (first on line {self.ids[node.attrs['id']]})")
            self.ids.setdefault(node.attrs["id"], self.getpos()[0])
        if tag not in VOID:
            self.stack.append(node)

    def handle_startendtag(self, tag, attrs):
        if tag not in VOID:
            self._error(f"<{tag}/>: self-closing syntax on a non-void element (it stays open)")
        self.handle_starttag(tag, attrs)

    def handle_endtag(self, tag):
        if tag in VOID:
            self._error(f"</{tag}>: end tag of a void element")
            return
        if self.stack[-1].tag == tag:
            self.stack.pop()
            return
        open_tags = [n.tag for n in self.stack[1:]]
        if tag not in open_tags:
            self._error(f"stray </{tag}> (open: {open_tags})")
            return
        k = len(open_tags) - open_tags[::-1].index(tag)   # the innermost open <tag>
        self._error(f"</{tag}> closes <{tag}> with {open_tags[k:]} still open inside it")
        del self.stack[k:]

    def handle_data(self, data):
        self.stack[-1].children.append(data)

    def close(self):
        super().close()
        if len(self.stack) > 1:
            self._error(f"unclosed at the end: {[n.tag for n in self.stack[1:]]}")


def parse_strict(text):
    """``(root, errors)`` of `text` by `StrictHTML`."""
    p = StrictHTML()
    p.feed(text)
    p.close()
    if p.doctype is None or p.doctype.lower() != "doctype html":
        p.errors.append(f"no <!DOCTYPE html> (found {p.doctype!r})")
    return p.root, p.errors


@pytest.mark.parametrize("snippet, fault", [
    ("<div><p>a</p></div>", None),
    ("<table><tr><td>a<br>b</td></tr></table><img src='x'>", None),
    ("<table><tr><td>a</td></tr>", "unclosed"),
    ("<table><tr><td>a</table>", "still open"),
    ("<div><span>a</div></span>", "still open"),
    ("<p>a</p></p>", "stray"),
    ("<p>a<table><tr><td>b</td></tr></table></p>", "inside <p>"),
    ("<table><td>a</td></table>", "inside <table>"),
    ("<p id='x'>a</p><div id='x'></div>", "duplicate id"),
    ("<br></br>", "void"),
    ("<div/>", "self-closing"),
    ("<html><body></body></html>", "DOCTYPE"),
    ("<!DOCTYPE html><html><body><p>a</body></html>", "still open"),
])
def test_the_strict_checker_finds_each_fault(snippet, fault):
    _, errors = parse_strict(snippet if snippet.startswith(("<html", "<!")) else "<!DOCTYPE html>" + snippet)
    if fault is None:
        assert errors == []
    else:
        assert errors and any(fault in e for e in errors), errors


@pytest.fixture(scope="module")
def page(report_run):
    """index.html parsed: ``(root, errors, report.json)``."""
    _, out = report_run
    root, errors = parse_strict((out / "index.html").read_text())
    return root, errors, json.loads((out / "report.json").read_text())


def by_id(root, element_id):
    found = [n for n in root.iter() if n.attrs.get("id") == element_id]
    assert len(found) == 1, (element_id, len(found))
    return found[0]


def test_the_page_is_well_formed(page):
    _, errors, _ = page
    assert errors == []


def test_every_section_present_in_order_and_nothing_external(page):
    root, _, _ = page
    assert [h.attrs.get("id") for h in root.find_all("h2")] == list(SECTIONS)
    # self-contained: no script, no stylesheet link, every src a data URI
    assert not root.find_all("script") and not root.find_all("link")
    sources = [n.attrs.get("src") or n.attrs.get("href") for n in root.iter() if "src" in n.attrs or "href" in n.attrs]
    study = Path(TUNED_DIR, "tune.json").as_uri()
    # the table of contents: an in-page link to each section, in order, and nothing else in-page
    anchors = [x for x in sources if x.startswith("#")]
    assert anchors == [f"#{sec}" for sec in SECTIONS]
    sources = [x for x in sources if not x.startswith("#")]
    # the one link out: the tuned scenario's study, percent-encoded (markup in the path is not markup)
    assert sources.count(study) == 1 and "<" not in study and '"' not in study
    (a,) = [n for n in root.iter() if n.attrs.get("href") == study]
    assert a.tag == "a" and a.attrs.get("class") == "study" and a.children == [study]
    sources.remove(study)
    assert sources and all(s.startswith("data:image/png;base64,") for s in sources), [s[:40] for s in sources]


def test_the_page_opens_with_its_verdict_why_and_three_numbers(page):
    root, _, report = page
    g, led = report["at_a_glance"], report["verify"]
    box = by_id(root, "at-a-glance")
    (verdict,) = box.elements("p")
    assert verdict.text.startswith("ADMISSIBLE: " if led["admissible"] else "NOT ADMISSIBLE: ")
    assert g["admissible"] == led["admissible"] and verdict.text.endswith(g["why"])
    assert all(b in g["why"] for b in led["blocking"])
    header, *rows = by_id(root, "glance-numbers").elements("tr")
    assert [tr.elements("td")[0].text for tr in rows] == [n["name"] for n in g["numbers"]]
    assert (g["numbers"][0]["value"], g["numbers"][0]["against"]) == (led["sigma"], led["sigma_max"])
    assert g["numbers"][1]["value"] == report["simulation"]["steady_state"]["position_error_max"]
    assert g["numbers"][2]["value"] == len(led["failed"])
    assert g["numbers"][2]["against"] == sum(c["verdict"] != "n/a" for c in led["checks"])


def test_a_tuned_scenario_says_so_and_links_its_study(page):
    root, _, report = page
    assert report["scenario"]["tuning"] == {"study": STUDY, "trial": 7, "directory": TUNED_DIR}
    (row,) = [tr for tr in root.find_all("tr") if tr.elements("td") and tr.elements("td")[0].text == "tuning"]
    assert row.elements("td")[1].text.startswith(f"tuned by auvsym tune: study {STUDY[:16]}, trial 7")


def test_the_ledger_rows_are_report_json_s_row_by_row(page):
    root, _, report = page
    table = by_id(root, "ledger")
    header, *rows = table.elements("tr")
    names = [th.text for th in header.elements("th")]
    col_id, col_verdict = names.index("id"), names.index("verdict")
    shown = [(tr.elements("td")[col_id].text, tr.elements("td")[col_verdict].text) for tr in rows]
    expected = [(c["id"], c["verdict"]) for c in report["verify"]["checks"]]
    assert [(i, v.lower()) for i, v in shown] == expected
    assert len(expected) == len(CHECK_IDS) and {v for _, v in expected} == {"holds", "fails", "n/a"}
    # each verdict cell carries its colour class (none for n/a)
    for tr, (_, verdict) in zip(rows, expected):
        (span,) = tr.elements("td")[col_verdict].elements("span")
        assert span.attrs["class"] == ("" if verdict == "n/a" else verdict)


def test_the_description_is_text_not_markup(page):
    root, _, report = page
    assert report["scenario"]["description"] == HOSTILE
    assert not root.find_all("script")
    assert not [n for n in root.iter() if any(k.startswith("on") for k in n.attrs)]  # no event handler anywhere
    assert all(img.attrs["src"].startswith("data:image/png;base64,") for img in root.find_all("img"))
    (p,) = [n for n in root.find_all("p") if "description" in n.attrs.get("class", "").split()]
    assert p.children == [HOSTILE]  # one text node, the original string


def test_every_image_decodes(page):
    root, _, _ = page
    images = root.find_all("img")
    assert len(images) == 12
    for img in images:
        data = base64.b64decode(img.attrs["src"].removeprefix("data:image/png;base64,"), validate=True)
        assert data.startswith(b"\x89PNG\r\n\x1a\n")
        pixels = matplotlib.image.imread(io.BytesIO(data), format="png")
        assert pixels.shape[0] > 100 and pixels.shape[1] > 100, img.attrs.get("alt")
        # the caption next to it is the figure's own
        assert img.parent.tag == "figure" and img.parent.elements("figcaption")


def test_every_number_of_report_json_is_in_the_page_s_text(page):
    # the text nodes only (attributes, the embedded images and the style sheet excluded)
    root, _, report = page
    text = "\n".join(c for n in root.iter() if n.tag != "style" for c in n.children if isinstance(c, str))
    # whole numbers, so that 0.5 is not found inside 10.5 or eq54 as 54
    shown = set(re.findall(r"(?<![\w.])-?\d+(?:\.\d+)?(?:e[-+]\d+)?(?![\w]|\.\d)", text))
    missing = [x for x in numbers(report) if fmt(x) not in shown]
    assert not missing, missing[:20]
    # the 500: regression pin: copied from auvsym's output, not an independent oracle
    assert sum(1 for _ in numbers(report)) > 500


def test_every_figure_has_a_caption(report_run):
    _, out = report_run
    report = json.loads((out / "report.json").read_text())
    assert set(report["figures"]) == {"graph", "paths", "coordination", "position", "attitude", "lyapunov",
                                      "sigma_sweep", "delta_sweep", "forces", "v3_jumps", "load", "actuators"}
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
    from auvsym.sweep_definition import Axis, SweepDefinition
    from auvsym.sweep_point import run_point
    bad = Path(short_paper).with_name("unstable.toml")
    bad.write_text(Path(short_paper).read_text().replace("dt = 1e-4", "dt = 2e-3"))
    from auvsym.scenario import load_scenario
    sc = load_scenario(str(bad))
    d = SweepDefinition(sc, (Axis("quantizer.measurement.sigma", (0.4,)),), duration=2.0)
    p = d.points()[0]
    row = run_point(sc, p, 0, 2.0, d.key(p)).to_dict()  # the row as points.jsonl holds it
    assert row["status"] == "diverged" and 0 < row["diverged_t"] < 2.0 and row["diverged_agent"] >= 1
    assert row["steady_position_error_max"] is None
    assert row["sampling_stable"] is False and row["spectral_radius"] > 1  # the admissibility check saw it coming


def test_every_sweep_point_of_the_report_ran(report_run):
    # the sigma and delta sweeps share one Dask cluster: no point may be lost between them
    _, out = report_run
    sweeps = json.loads((out / "report.json").read_text())["sweeps"]
    rows = sweeps["sigma"] + sweeps["delta"]
    assert len(rows) == len(SIGMAS) + len(DELTAS), len(rows)
    assert all(r["status"] == "ok" for r in rows), [r["reason"] for r in rows]


def test_the_actuators_section_is_the_side_by_side_run_in_words_and_a_figure(page, report_run):
    root, _, report = page
    _, out = report_run
    side = json.loads((out / "simulation-vehicle" / "summary.json").read_text())
    section = report["actuators"]
    assert section["main"] is False and "side-by-side" in section["statement"]
    # one line per agent, each naming how long its actuators were saturated (REMUS 100 cannot follow the paper's law)
    agents = side["actuators"]["agents"]
    assert len(section["lines"]) == len(agents) == 3
    for line, agent in zip(section["lines"], agents):
        assert line.startswith(f"actuators of agent {agent['agent']} (")
        assert "none saturated" not in line
    items = [li for li in root.find_all("li") if li.children and str(li.children[0]).startswith("actuators of agent")]
    assert [li.children[0] for li in items] == section["lines"]
    (fig,) = [f for f in root.find_all("figure") if f.attrs.get("id") == "fig_actuators"]
    assert fig.elements("figcaption")


@pytest.mark.slow
def test_the_report_of_an_acoustic_fleet_has_its_links_and_every_number(tmp_path):
    """``auvsym report bluerov2-acoustic``: the links section with the run's
    link, the sweep of slot x loss as a table and its figure, the page well
    formed and every number of report.json in its text."""
    out = tmp_path / "rep"
    assert main(["report", "bluerov2-acoustic", "--out", str(out)]) == 0
    root, errors = parse_strict((out / "index.html").read_text())
    report = json.loads((out / "report.json").read_text())
    assert errors == []
    section = by_id(root, "links")
    assert section.tag == "h2"
    table = by_id(root, "link-sweep")
    rows = [n for n in table.iter() if n.tag == "tr"][1:]
    assert len(rows) == 9 == len(report["links"]["sweep"])
    intervals = sorted({r["interval_s"] for r in report["links"]["sweep"]})
    assert intervals == pytest.approx([0.05, 0.1, 0.25])
    # the formation error grows with the slot at every loss: the link's cost, from the sweep itself
    for loss in (0.0, 0.1, 0.3):
        err = [r["steady_formation_error"] for r in sorted(report["links"]["sweep"], key=lambda r: r["interval_s"])
               if r["loss"] == loss]
        assert err == sorted(err), (loss, err)
    figure = by_id(root, "fig_links")
    assert figure.tag == "figure" and "Look at" in "".join(c for n in figure.iter() for c in n.children
                                                         if isinstance(c, str))
    text = "\n".join(c for n in root.iter() if n.tag != "style" for c in n.children if isinstance(c, str))
    shown = set(re.findall(r"(?<![\w.])-?\d+(?:\.\d+)?(?:e[-+]\d+)?(?![\w]|\.\d)", text))
    missing = [x for x in numbers(report) if fmt(x) not in shown]
    assert not missing, missing[:20]


# ----- the page in a real browser (Debian's chromium, driven by Playwright) -------------------

BROWSER_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                "--disable-background-networking", "--disable-component-update", "--disable-sync"]
VIEWPORT = {"width": 1280, "height": 900}


@pytest.fixture(scope="module")
def browser(report_run, tmp_path_factory):
    """index.html opened by headless Chromium: what the page logged and
    requested, what the DOM holds, and a screenshot."""
    from conftest import need
    need("chromium", "chromium")
    playwright = pytest.importorskip("playwright.sync_api")
    _, out = report_run
    shot = tmp_path_factory.mktemp("shot") / "page.png"
    seen = {"console": [], "requests": []}
    with playwright.sync_playwright() as p:
        b = p.chromium.launch(executable_path=shutil.which("chromium"), args=BROWSER_ARGS)
        try:
            pg = b.new_page(viewport=VIEWPORT)
            pg.on("console", lambda m: seen["console"].append((m.type, m.text)))
            pg.on("pageerror", lambda e: seen["console"].append(("pageerror", str(e))))
            pg.on("request", lambda r: seen["requests"].append(r.url))
            url = (out / "index.html").as_uri()
            pg.goto(url, wait_until="load")
            seen["url"] = url
            seen["images"] = pg.evaluate("Array.from(document.images, i => [i.complete, i.naturalWidth, "
                                         "i.naturalHeight, i.alt])")
            seen["ledger"] = pg.evaluate("Array.from(document.querySelectorAll('#ledger tr')).slice(1).map("
                                         "tr => [tr.cells[0].innerText, tr.cells[2].innerText])")
            seen["contents"] = pg.evaluate("Array.from(document.querySelectorAll('#contents a'), a => "
                                           "[a.getAttribute('href'), !!document.getElementById("
                                           "a.getAttribute('href').slice(1))])")
            seen["glance_bottom"] = pg.evaluate("document.getElementById('at-a-glance').getBoundingClientRect()"
                                                ".bottom")
            pg.screenshot(path=str(shot))
        finally:
            b.close()
    seen["shot"] = matplotlib.image.imread(str(shot))
    return seen


def test_in_the_browser_no_console_error_and_no_network_request(browser):
    assert [m for m in browser["console"] if m[0] in ("error", "pageerror")] == []
    assert browser["requests"] == [browser["url"]]  # the page itself; its figures are data URIs


def test_in_the_browser_every_image_decodes(browser, report_run):
    _, out = report_run
    report = json.loads((out / "report.json").read_text())
    assert len(browser["images"]) == len(report["figures"]) == 12
    for complete, width, height, alt in browser["images"]:
        assert complete and width > 100 and height > 100, alt


def test_in_the_browser_the_ledger_is_report_json_s(browser, report_run):
    _, out = report_run
    report = json.loads((out / "report.json").read_text())
    assert [(i, v.lower()) for i, v in browser["ledger"]] == [(c["id"], c["verdict"]) for c in report["verify"]["checks"]]


def test_in_the_browser_the_contents_lead_to_every_section_and_the_verdict_is_on_the_first_screen(browser):
    assert [href for href, _ in browser["contents"]] == [f"#{s}" for s in SECTIONS]
    assert all(found for _, found in browser["contents"])
    assert 0 < browser["glance_bottom"] <= VIEWPORT["height"]


def test_in_the_browser_the_screenshot_is_not_blank(browser):
    px = browser["shot"][..., :3]
    assert px.shape[:2] == (VIEWPORT["height"], VIEWPORT["width"])
    dark = (px.mean(axis=2) < 0.5).mean()  # text and table rules: a share of the screen, not none, not all
    assert 0.01 < dark < 0.5, dark
    assert len(np.unique((px * 255).astype(np.uint8).reshape(-1, 3), axis=0)) > 50  # text, colours, rules
