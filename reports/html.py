"""The report page, rendered from the report's JSON data (one source for both).

Every number on the page goes through `fmt`, and every number of
``report.json`` is shown, so the two cannot disagree.
"""

import base64
import html
import re

__all__ = ["fmt", "render", "numbers"]

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1100px;margin:2em auto;
padding:0 1em;color:#222;line-height:1.45}
h1{font-size:1.6em}#at-a-glance{border:1px solid #ccc;padding:.4em .9em;background:#fafafa}
.glance{font-size:1.15em}nav#contents ol{columns:2;margin:.3em 0}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:2em}
table{border-collapse:collapse;margin:.6em 0;font-size:.9em}td,th{border:1px solid #ddd;padding:.25em .5em;
vertical-align:top;text-align:left}th{background:#f4f4f4}.holds{color:#176c2d;font-weight:bold}
.fails{color:#b3261e;font-weight:bold}figure{margin:1.5em 0}figcaption{font-size:.9em;color:#444;max-width:760px}
img{max-width:100%;border:1px solid #eee}code{background:#f4f4f4;padding:0 .2em}details{margin:.3em 0}
.note{background:#fff8e1;border-left:4px solid #f0b400;padding:.5em 1em}
"""


def fmt(x):
    """The one number format of the report."""
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        return f"{x:.6g}"
    if isinstance(x, (list, tuple)):
        return "[" + ", ".join(fmt(v) for v in x) + "]"
    if x is None:
        return "n/a"
    return str(x)


def numbers(obj):
    """Every number (not bool) in a JSON-like object."""
    if isinstance(obj, bool) or obj is None:
        return
    if isinstance(obj, (int, float)):
        yield obj
    elif isinstance(obj, dict):
        for v in obj.values():
            yield from numbers(v)
    elif isinstance(obj, (list, tuple)):
        for v in obj:
            yield from numbers(v)


def _e(text):
    return html.escape(str(text))


def _table(header, rows, table_id=None):
    out = [("<table>" if table_id is None else f"<table id='{_e(table_id)}'>") + "<tr>" + "".join(f"<th>{_e(h)}</th>" for h in header) + "</tr>"]
    for row in rows:
        out.append("<tr>" + "".join(f"<td>{cell}</td>" for cell in row) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def _kv(d):
    return _table(["key", "value"], [[_e(k), _e(fmt(v))] for k, v in d.items()])


def render(report, figure_paths):
    """The self-contained HTML page of `report` (figures embedded as data URIs)."""
    r = report
    body = []
    for section in _SECTIONS:
        body += section(r, figure_paths)
    body.append("<h2 id='stamp'>Reproducibility</h2>")
    body.append(_kv(r["stamp"]))
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{_e(r['title'])}</title>"
             f"<style>{CSS}</style></head><body>", f"<h1>{_e(r['title'])}</h1>",
             _glance(r["at_a_glance"]), f"<p>{_e(r['summary'])}</p>", _contents(body), *body, "</body></html>"]
    return "\n".join(parts)


def _glance(g):
    """The one-screen summary: the verdict, why, and three numbers."""
    rows = [[_e(n["name"]), _e(fmt(n["value"])) + (f" {_e(n['unit'])}" if n["unit"] else ""),
             _e(fmt(n["against"])) + (f" {_e(n['unit'])}" if n["unit"] else ""), _e(n["reading"])]
            for n in g["numbers"]]
    verdict = "admissible" if g["admissible"] else "not admissible"
    return (f"<div id='at-a-glance'><p class='glance {'holds' if g['admissible'] else 'fails'}'>"
            f"{_e(verdict.upper())}: {_e(g['why'])}</p>"
            + _table(["at a glance", "value", "against", "reading"], rows, "glance-numbers") + "</div>")


_H2 = re.compile(r"<h2 id='([a-z0-9-]+)'>(.*?)</h2>")


def _contents(body):
    """The table of contents: a link to every section's anchor, in order
    (the headings are this module's own, their text already escaped)."""
    items = [f"<li><a href='#{m.group(1)}'>{m.group(2)}</a></li>" for part in body for m in _H2.finditer(part)]
    return "<nav id='contents'><p>Contents</p><ol>" + "".join(items) + "</ol></nav>"


def _scenario(r, figure_paths):
    """The scenario at a glance: its description, the agents, each section's settings, the graph figure."""
    sc = r["scenario"]
    parts = []
    parts.append("<h2 id='scenario'>The scenario at a glance</h2>")
    parts.append(f"<p class='description'>{_e(sc['description'])}</p>")
    parts.append(_table(["AUV", "vehicle", "eta0 (m, rad)", "nu0", "offset d_i (m)", "pinned"],
                        [[str(k + 1), _e(a["vehicle"]), fmt(a["eta0"]), fmt(a["nu0"]), fmt(a["offset"]),
                          fmt(a["pinned"])] for k, a in enumerate(sc["agent"])]))
    parts.append(_table(["section", "values"], [
        ["graph", _e(f"edges {fmt(sc['graph']['edges'])}, weights {fmt(sc['graph']['weights'])}")],
        ["gains", _e(", ".join(f"{k} = {fmt(v)}" for k, v in sc["gains"].items()))],
        ["measurement quantizer", _e(", ".join(f"{k} = {fmt(v)}" for k, v in sc["quantizer"]["measurement"].items()))],
        ["input quantizer", _e(", ".join(f"{k} = {fmt(v)}" for k, v in sc["quantizer"]["input"].items()))],
        ["reference", _e(f"position {sc['reference']['position']}, attitude {sc['reference']['attitude']}")],
        ["observer", _e(", ".join(f"{k} = {fmt(v)}" for k, v in sc["observer"].items()))],
        ["simulation", _e(", ".join(f"{k} = {fmt(v)}" for k, v in sc["simulation"].items()))],
        ["actuation", _e(", ".join(f"{k} = {fmt(v)}" for k, v in sc["actuation"].items())
                         + ("; ideal: the paper's assumption, q(tau) applied without actuator limits"
                            if sc["actuation"]["model"] == "ideal" else ""))],
        ["links", _e(", ".join(f"{k} = {fmt(v)}" for k, v in sc["links"].items())
                     + ("; ideal: the paper's assumption, every message at once, every period, none lost"
                        if sc["links"]["medium"] == "ideal" else ""))],
    ] + ([["disturbance", _e(", ".join(f"{k} = {fmt(v)}" for k, v in sc["disturbance"].items()))]]
         if "disturbance" in sc else [])
      + ([["tuning", _tuning(sc["tuning"])]] if "tuning" in sc else [])))
    parts.append(_figure(r["figures"]["graph"], figure_paths))
    return parts


def _tuning(t):
    """The [tuning] row: the study it was found in, linked to its ``tune.json``."""
    text = _e(f"tuned by auvsym tune: study {t['study'][:16]}, trial {fmt(t['trial'])}")
    if not t["directory"]:
        return text
    from pathlib import Path
    uri = Path(t["directory"], "tune.json").as_uri()  # percent-encoded: nothing of the path is markup
    return f"{text}; the study: <a class='study' href=\"{html.escape(uri, quote=True)}\">{_e(uri)}</a>"


def _verdicts(r, figure_paths):
    """The claims ledger: the verify run's constants and one row per check with its evidence."""
    sc, led = r["scenario"], r["verify"]
    parts = []
    parts.append("<h2 id='verdicts'>Verdicts: the claims ledger</h2>")
    parts.append(f"<p>These are the verdicts of <code>auvsym verify {_e(sc['name'])}</code> (seed {fmt(led['seed'])}, "
                 f"{fmt(led['samples'])} samples per sampled check). lambda_2 = {fmt(led['lambda_2'])}, "
                 f"lambda_max = {fmt(led['lambda_max'])}, sigma = {fmt(led['sigma'])}, sigma_max = "
                 f"{fmt(led['sigma_max'])} (literal eq. (28): {fmt(led['sigma_max_literal'])}), delta = "
                 f"{fmt(led['delta'])}, l = {fmt(led['l'])}, beta = {fmt(led['beta'])}, kappa = "
                 f"{fmt(led['kappa'])} (Theorem 1's statement: {fmt(led['kappa_statement'])}), m_bar = "
                 f"{fmt(led['m_bar'])}, m_low = {fmt(led['m_low'])}. "
                 f"<b>{'Admissible' if led['admissible'] else 'Not admissible'}</b>; exit code "
                 f"{fmt(led['exit_code'])}; wall time {fmt(led['wall_time_s'])} s. Controller: "
                 f"{_e(', '.join(f'{k} = {v}' for k, v in led['controller'].items()))}; "
                 f"{fmt(led['falsify_starts'])} IPOPT starts per attacked inequality.</p>"
                 f"<p>Admissibility (the exit code) is decided by {_e(', '.join(led['admissibility_checks']))}"
                 f"{': blocked by ' + _e(', '.join(led['blocking'])) if led['blocking'] else ''}; every other "
                 f"check is a finding, shown and not counted. Worst margins: the smallest absolute and the "
                 f"smallest relative margin over the samples; the optimizer's are its own.</p>")
    rows = []
    for c in led["checks"]:
        cls = {"holds": "holds", "fails": "fails"}.get(c["verdict"], "")
        cex = ""
        if c["counterexample"]:
            cex = ("<details><summary>counterexample</summary>"
                   + _e("; ".join(f"{k} = {fmt(v)}" for k, v in c["counterexample"].items())) + "</details>")
        opt = ""
        if c["falsification"]:
            f = c["falsification"]
            opt = (f"<br>optimizer: {fmt(f['starts'])} starts, {fmt(f['rounds'])} rounds, {fmt(f['runs'])} IPOPT runs "
                   f"({fmt(f['converged'])} converged, {fmt(f['improved'])} improved on their start, "
                   f"{fmt(f['seconds'])} s): best margin {_e(fmt(f['best_margin']))} (relative "
                   f"{_e(fmt(f['best_relative']))}), {'a counterexample' if f['violates'] else 'no violation'}"
                   "<details><summary>the optimizer's point</summary>"
                   + _e("; ".join(f"{k} = {fmt(v)}" for k, v in f["point"].items())) + "</details>")
        rows.append([f"<code>{_e(c['id'])}</code>", _e(c["claim"]),
                     f"<span class='{cls}'>{c['verdict'].upper() if c['verdict'] == 'fails' else c['verdict']}</span>",
                     _e(c["reading"]) + " / " + _e(c["method"]),
                     f"samples {fmt(c['samples'])}, violations {fmt(c['violations'])}, worst margin {_e(fmt(c['worst']))}"
                     + (f" (relative {_e(fmt(c['worst_relative']))})" if isinstance(c["worst_relative"], float) else "")
                     + f"<br>{_e(c['detail'])}{opt}{cex}"])
    parts.append(_table(["id", "the paper's claim", "verdict", "reading / method", "evidence"], rows, "ledger"))
    if led["bounds"]:
        parts.append("<p>Ultimate bounds: " + _e(", ".join(f"{k} = {fmt(v)}" for k, v in _flat(led["bounds"]))) + "</p>")
    parts.append(f"<p>{_e(led['bounds_reason'])}</p>")
    return parts


def _slips(r, figure_paths):
    """The paper's slips, one item each."""
    parts = []
    parts.append("<h2 id='slips'>The paper's slips</h2><ul>")
    for s in r["slips"]:
        parts.append(f"<li><b>{_e(s['where'])}</b>: {_e(s['text'])}</li>")
    parts.append("</ul>")
    return parts


def _figures(r, figure_paths):
    """The simulation's settings and the figures like the paper's Figs. 4-7."""
    sim = r["simulation"]
    parts = []
    parts.append("<h2 id='figures'>Figures like the paper's</h2>")
    parts.append(f"<p>Simulation: {fmt(sim['steps'])} steps of dt = {fmt(sim['dt'])} s ({fmt(sim['duration'])} s), "
                 f"integrator {_e(sim['integrator'])}, controller {_e(sim['controller'])} (jit {_e(sim['jit'])}), "
                 f"{fmt(sim['wall_time_s'])} s wall, {fmt(sim['saved_samples'])} saved samples; completed: "
                 f"{fmt(sim['completed'])}; steady-state window {fmt(sim['steady_state_window'])} s.</p>")
    for f in (r["figures"][k] for k in ("paths", "coordination", "position", "attitude")):
        parts.append(_figure(f, figure_paths))
    return parts


def _bounds(r, figure_paths):
    """Theorem 1 and the repaired one against the simulation: constants, bounds, the V3 figure."""
    led, sim = r["verify"], r["simulation"]
    parts = []
    parts.append("<h2 id='bounds'>Bounds against simulation</h2>")
    parts.append(_figure(r["figures"]["lyapunov"], figure_paths))
    rep = led["repaired"]
    parts.append("<p>The paper's Theorem 1 and the repaired one (docs/theorem1-repaired.md: the consensus term "
                 "sum_i (g_i - c_i)^T Delta_i that the proof drops, bounded with the quantizer's sector and dead "
                 f"zone). Repaired premise: {'holds' if rep['premise'] else 'fails'}: {_e(rep['reason'])}; "
                 f"omega = {fmt(rep['omega'])}, omega_bar = {fmt(rep['omega_bar'])}, Young's weights theta = "
                 f"{fmt(rep['theta'])}.</p>")
    pb, rb = led["bounds"] or {}, rep["bounds"] or {}
    parts.append(_table(["constant", "paper (with the slips of SPEC section 8 fixed)", "repaired"],
                        [[_e(name), _e(fmt(p)), _e(fmt(q))] for name, p, q in (
                            ("l", led["l"], rep["l"]), ("k_ev", r["scenario"]["gains"]["k_ev"], rep["k_ev"]),
                            ("beta", led["beta"], rep["beta"]), ("kappa", led["kappa"], rep["kappa"]))]
                        + [[_e(f"bound on {k}"), _e(fmt(pb.get(k))), _e(fmt(rb.get(k)))]
                           for k in ("V3", "e_cc", "e2", "e_v", "delta_theorem")]))
    parts.append(_table(["quantity", "Theorem 1 bound", "the paper's claim", "simulated (final)", "simulated (steady state)"],
                        [[_e(b["quantity"]), _e(fmt(b["bound"])), _e(fmt(b["paper_claim"])), _e(fmt(b["final"])),
                          _e(fmt(b["steady_state"]))] for b in r["bounds"]]))
    parts.append(f"<p class='note'>{_e(r['bounds_note'])}</p>")
    parts.append("<p>Peak |tau| per AUV and channel: " + _e(fmt(sim["tau_peak"])) + "; hysteresis switches: "
                 + _e(fmt(sim["switches"])) + "; levels used (Remark 4): " + _e(fmt(sim["levels_used"]))
                 + "; final metrics: " + _e(", ".join(f"{k} = {fmt(v)}" for k, v in sim["final"].items()))
                 + "; steady-state metrics: " + _e(", ".join(f"{k} = {fmt(v)}" for k, v in sim["steady_state"].items()))
                 + f"; centroid offset of eq. (5) read literally: {fmt(sim['centroid_offset_literal'])} m.</p>")
    if sim.get("integration"):
        parts.append("<p>The plant between control samples, and its difference from cvodes over one period at "
                     "samples of this run (summary.json's integration):</p>")
        parts.append(_kv(dict(_flat(sim["integration"]))))
    return parts


def _jumps(r, figure_paths):
    """The jumps of V3 along the simulation."""
    sim = r["simulation"]
    parts = []
    parts.append("<h2 id='jumps'>The jumps of V3</h2>")
    jumps = sim["v3_jumps"]
    parts.append(f"<p class='note'>{_e(jumps['sentence'])}</p>")
    parts.append(_kv({k: v for k, v in jumps.items() if k != "sentence"}))
    parts.append(_figure(r["figures"]["v3_jumps"], figure_paths))
    return parts


def _load(r, figure_paths):
    """The communication and actuation load of quantization."""
    sim = r["simulation"]
    parts = []
    parts.append("<h2 id='load'>What quantization buys: bits on the links, changes at the actuators</h2>")
    parts.append("<ul>" + "".join(f"<li>{_e(line)}</li>" for line in r["load"]) + "</ul>")
    comm, act = sim["communication"], sim["actuation"]
    parts.append(_kv(dict(_flat({k: v for k, v in comm.items() if k != "per_link"}))))
    if comm["per_link"]:
        parts.append(_table(["link", "levels used", "bits per message", "messages (send-on-change)",
                             "periodic (bit/s)", "send-on-change (bit/s)"],
                            [[_e(f"{x['from']} -> {x['to']}"), fmt(x["levels"]), fmt(x["bits_per_message"]),
                              fmt(x["messages_on_change"]), fmt(x["periodic_bits_per_s"]),
                              fmt(x["on_change_bits_per_s"])] for x in comm["per_link"]]))
    parts.append(_table(["AUV", "quantized command changes per s (6 channels)", "unquantized changes per s",
                         "longest hold of the quantized command (s)"],
                        [[str(i + 1), fmt(act["quantized_changes_per_s"][i] if act["quantized_changes_per_s"] else None),
                          fmt(act["unquantized_changes_per_s"][i]),
                          fmt(act["longest_hold_s"][i] if act["longest_hold_s"] else None)]
                         for i in range(len(act["unquantized_changes_per_s"]))]))
    parts.append(_figure(r["figures"]["load"], figure_paths))
    return parts


def _sweeps(r, figure_paths):
    """The sigma and delta sweeps: figures and tables."""
    parts = []
    parts.append("<h2 id='sweeps'>Sweeps</h2>")
    sw = r["sweeps"]
    parts.append(f"<p>{_e(sw['note'])} Horizon {fmt(sw['duration'])} s each.</p>")
    parts.append(_figure(r["figures"]["sigma_sweep"], figure_paths))
    parts.append(_table(["sigma", "steady max |e1| (m)", "steady max |e2| (rad)", "convergence time (s)", "switches",
                         "peak |tau|", "bit/s per link, periodic", "bit/s per link, send-on-change",
                         "bit/s per link, float64", "diverged at (s)"],
                        [[fmt(x["sigma"]), fmt(x["steady_position_error"]), fmt(x["steady_attitude_error"]),
                          fmt(x["convergence_time"]), fmt(x["switches"]), fmt(x["tau_peak"]),
                          fmt(x["bits_periodic_per_link"]), fmt(x["bits_on_change_per_link"]),
                          fmt(x["bits_float64_per_link"]), fmt(x["diverged_at"])]
                         for x in sw["sigma"]]))
    parts.append(_figure(r["figures"]["delta_sweep"], figure_paths))
    parts.append(_table(["delta", "kappa", "switches", "steady max |e1| (m)", "steady max |e2| (rad)",
                         "convergence time (s)", "peak |tau|", "diverged at (s)"],
                        [[fmt(x["delta"]), fmt(x["kappa"]), fmt(x["switches"]), fmt(x["steady_position_error"]),
                          fmt(x["steady_attitude_error"]), fmt(x["convergence_time"]), fmt(x["tau_peak"]),
                          fmt(x["diverged_at"])] for x in sw["delta"]]))
    return parts


def _plausibility(r, figure_paths):
    """The commanded forces against the vehicles' capability."""
    parts = []
    parts.append("<h2 id='plausibility'>Physical plausibility</h2>")
    pl = r["plausibility"]
    parts.append(f"<p class='note'>{_e(pl['statement'])}</p>")
    parts.append(_table(["channel", "peak |tau| (worst agent against its own vehicle)", "agent", "vehicle",
                         "vehicle capability", "ratio"],
                        [[_e(c["channel"]), fmt(c["peak"]), fmt(c["agent"]), _e(c["vehicle"] or "-"), fmt(c["limit"]),
                          fmt(c["ratio"])] for c in pl["channels"]]))
    parts.append(f"<p>Peak surge speed {fmt(pl['peak_surge_speed'])} m/s against {fmt(pl['speed_limit'])} m/s.</p>")
    parts.append(_figure(r["figures"]["forces"], figure_paths))
    return parts


#: The sections of the page, in order (the stamp closes it).
def _actuators(r, figure_paths):
    """The actuators: what the run with the vehicles' own actuators did (SPEC section 13)."""
    a = r.get("actuators")
    if a is None:
        return []
    parts = ["<h2 id='actuators'>The vehicles' own actuators</h2>",
             f"<p>{_e(a['statement'])} Horizon {fmt(a['duration'])} s"
             + (f"; {_e(a['diverged'])}" if a["diverged"] else "") + ".</p>"]
    parts.append("<ul>" + "".join(f"<li>{_e(line)}</li>" for line in a["lines"]) + "</ul>")
    sec = r["simulation"]["actuators"]  # the main run's: its numbers in full when it flew the actuators
    if sec is not None and sec["model"] != "ideal":
        parts.append(_kv({k: v for k, v in sec.items() if k != "agents"}))
        parts.append(_table(["AUV", "vehicle", "actuator", "type", "saturated (fraction of steps)",
                             "longest saturated (s)", "allocation residual max (N)", "unconverged allocations"],
                            [[fmt(g["agent"]), _e(g["vehicle"]), _e(x["name"]), _e(x["type"]),
                              fmt(x["saturated_fraction"]), fmt(x["longest_saturated_s"]), fmt(g["residual_max"]),
                              fmt(g["unconverged_steps"])] for g in sec["agents"] for x in g["actuators"]]))
    parts.append(_figure(r["figures"]["actuators"], figure_paths))
    return parts


def _links(r, figure_paths):
    """The links: what the acoustic channel did in the run, and the sweep of its slot and loss (SPEC section 14)."""
    a = r.get("links")
    if a is None:
        return []
    parts = ["<h2 id='links'>The links between the vehicles</h2>",
             "<ul>" + "".join(f"<li>{_e(line)}</li>" for line in a["lines"]) + "</ul>"]
    sec = r["simulation"]["links"]  # the run's (summary.json's links)
    parts.append(_kv(dict(_flat({k: v for k, v in sec.items() if k != "per_link"}))))
    parts.append(_table(["link", "sent", "lost", "overruns", "delivered", "oldest used (s)", "mean age at use (s)",
                         "bit/s"],
                        [[_e(f"{x['from']} -> {x['to']}"), fmt(x["sent"]), fmt(x["lost"]), fmt(x["overruns"]),
                          fmt(x["delivered"]), fmt(x["age_at_use_max_s"]), fmt(x["age_at_use_mean_s"]),
                          fmt(x["bits_per_s"])] for x in sec["per_link"]]))
    if a["sweep"]:
        parts.append(f"<p class='note'>{_e(a['note'])}</p>")
        parts.append(_table(["slot or period (s)", "loss", "steady formation error (m)", "over the ideal link (m)",
                             "oldest message used (s)", "lost", "diverged at (s)"],
                            [[fmt(x["interval_s"]), fmt(x["loss"]), fmt(x["steady_formation_error"]),
                              fmt(x["ideal_link_formation_error"]), fmt(x["message_age_max"]),
                              fmt(x["lost_fraction"]), fmt(x["diverged_at"])] for x in a["sweep"]], "link-sweep"))
        parts.append(_figure(r["figures"]["links"], figure_paths))
    return parts


_SECTIONS = (_scenario, _verdicts, _slips, _figures, _bounds, _jumps, _load, _sweeps, _plausibility, _actuators,
             _links)


def _flat(d, prefix=""):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _flat(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}", v


def _figure(f, paths):
    data = base64.b64encode(paths[f["file"]].read_bytes()).decode()
    return (f"<figure id='{_e(f['file'].rsplit('.', 1)[0])}'><img alt='{_e(f['title'])}' "
            f"src='data:image/png;base64,{data}'><figcaption><b>{_e(f['title'])}.</b> {_e(f['caption'])}"
            f"</figcaption></figure>")
