"""Assemble the report: the ledger, the simulation and the sweeps side by side.

`build_report` takes results computed elsewhere (the CLI runs ``verify`` and
``simulate`` exactly as those commands do), draws the figures and writes
``report.json``, the PNG figures and a self-contained ``index.html``. The
page is rendered from the JSON data; ``index.html`` is written last, under a
temporary name, so a run that fails leaves no page that looks complete.
"""

import datetime
import platform
from pathlib import Path

import casadi as ca
import numpy as np

import auvsym
from auvsym import channel_load
from auvsym.control_law import DELTA_MAX
from auvsym.files import LOCK_NAME, atomic_write, json_text, plain, remove
from auvsym.links import describe_links
from auvsym.summary import BAND, describe_actuators, steady_state_start

from . import figures
from .claims import PAPER_CLAIMS
from .html import render

__all__ = ["build_report", "MARKER", "check_out_dir", "prepare_out_dir", "PAPER_CLAIMS"]

#: File that marks a directory as an auvsym report directory.
MARKER = ".auvsym-report"
_CHANNELS = ["X (surge force)", "Y (sway force)", "Z (heave force)", "K (roll moment)",
             "M (pitch moment)", "N (yaw moment)"]


def check_out_dir(out):
    """Whether `out` may hold a report: it does not exist, or it is a report
    directory, or the default ``auvsym-out/<scenario>/`` holding only what
    ``auvsym simulate`` / ``codegen`` put there. Creates nothing."""
    out = Path(out)
    if not out.exists():
        return True
    if not out.is_dir():
        return False
    entries = {p.name for p in out.iterdir()}
    return MARKER in entries or entries <= {"simulation", "codegen", LOCK_NAME}


def prepare_out_dir(out):
    """Mark `out` as a report directory and remove the previous page and
    data (the caller holds its lock, `auvsym.files.output_dir`)."""
    out = Path(out)
    atomic_write(out / MARKER, "auvsym report directory\n")
    for name in ("index.html", "report.json"):
        remove(out / name)


def _edge_norm(scenario, e1):
    """(Sum over edges of |e1i - e1j|^2)^(1/2) with weights: |e_cc|, shape (N,)."""
    B = scenario.graph.incidence
    ecc = np.einsum("nk,tnc->tkc", B, e1)
    return np.sqrt((ecc ** 2).sum(axis=(1, 2)))


def _bound_rows(scenario, led, data, summary):
    b = led["bounds"] or {}
    ss_mask = data["t"] >= steady_state_start(summary.steady_state_window[1], summary.dt)

    def fin_ss(x):
        return float(x[-1]), float(x[ss_mask].max()) if ss_mask.any() else None

    ecc = _edge_norm(scenario, data["e1"])
    e2 = np.sqrt((data["e2"] ** 2).sum(axis=(1, 2)))
    ev = np.sqrt((data["e_v"] ** 2).sum(axis=(1, 2)))
    rows = []
    for name, arr, key in (("|e_cc| (m), eq. (60)", ecc, "e_cc"), ("(sum |e2i|^2)^1/2 (rad), eq. (61)", e2, "e2"),
                           ("(sum |e_vi|^2)^1/2 (m/s, rad/s), eq. (62)", ev, "e_v"),
                           ("V3, eq. (58)", data["V3"], "V3")):
        f, s = fin_ss(arr)
        rows.append({"quantity": name, "bound": b.get(key), "paper_claim": None, "final": f, "steady_state": s})
    rows.append({"quantity": "max_i |e1i| (m), section 4", "bound": None, "paper_claim": PAPER_CLAIMS["position"],
                 "final": summary.final.position_error_max,
                 "steady_state": summary.steady_state.position_error_max})
    rows.append({"quantity": "max_i |e2i| (rad), section 4", "bound": None, "paper_claim": PAPER_CLAIMS["attitude"],
                 "final": summary.final.attitude_error_max,
                 "steady_state": summary.steady_state.attitude_error_max})
    rows.append({"quantity": "formation error, eq. (4) (m)", "bound": b.get("delta_theorem"), "paper_claim": None,
                 "final": summary.final.formation_error_max,
                 "steady_state": summary.steady_state.formation_error_max})
    rows.append({"quantity": "centroid error, eq. (5) (m)", "bound": b.get("delta_theorem"), "paper_claim": None,
                 "final": summary.final.centroid_error, "steady_state": summary.steady_state.centroid_error})
    return rows


def _slips(scenario, led, summary):
    checks = {c["id"]: c for c in led["checks"]}
    out = [
        {"where": "P2 (section 2.1)", "text": "x^T (M - 2C) x = 0 is false for every x != 0 (x^T M x > 0); the intended "
                                             "property is M_dot - 2C skew, i.e. C + C^T = 0 for constant M."},
        {"where": "eq. (8)", "text": "|Q(u) - u| <= sigma/2 is false; the log quantizer satisfies |Q(u) - u| <= sigma |u| "
                                     "outside its dead zone."},
        {"where": "eq. (9)", "text": "read literally (switching on sign(u_dot)) the hysteresis chatters on a noisy input; "
                                     "auvsym implements it as a state machine, with the zero band [0, u_min) so that "
                                     "Lemma 1 (10) also holds at |u| = u_min."},
        {"where": "eq. (28)", "text": "uses lambda_min(L), which is 0 for every graph; the derivation needs lambda_2(L). "
                                      f"Here sigma_max = {led['sigma_max']:.6g} (literal {led['sigma_max_literal']:.6g}), "
                                      f"sigma = {led['sigma']:.6g}."},
        {"where": "Theorem 1", "text": "kappa drops the factor 6 of eq. (51) on the tau_min term; the statement reuses delta "
                                       "for the ultimate bound and the quantizer parameter."},
        {"where": "eqs. (36), (49)", "text": "tau appears on both sides; it has a unique solution only for delta < 1/x* = "
                                             f"{DELTA_MAX:.6g} (x* tanh x* = 1), solved exactly here. (36) writes 1 with "
                                             "five ones."},
        {"where": "eq. (21)", "text": "the left-hand side is the derivative of the velocity estimate, not of the position "
                                      "estimate."},
        {"where": "section 4", "text": "the text gives d2 = [10, 110, 0] once and [10, -10, 0] once; the latter is used."},
        {"where": "eq. (5)", "text": "the centroid is compared with eta1d, but the offsets do not sum to zero: read literally "
                                     f"the centroid stays {summary.centroid_offset_literal:.4g} m away; auvsym reports "
                                     "|mean e1i| as the centroid error."},
        {"where": "eqs. (18)-(36)", "text": "under the logarithmic quantizer the consensus term jumps, so alpha is "
                                            "discontinuous and its derivative (used in (49)) has impulses the backstepping "
                                            "argument ignores; they appear as force spikes. "
                                            + summary.v3_jumps["sentence"]},
        {"where": "eqs. (50)-(54)", "text": "the controller's Xi cancels only the quantized cross term, so V3_dot keeps "
                                            "sum_i (g_i - c_i)^T Delta_i, which the proof drops, and (27) ignores the "
                                            "quantizer's dead zone; the repaired Theorem 1 (docs/theorem1-repaired.md, "
                                            "check eq54-repaired) bounds both: " + checks["eq54-repaired"]["detail"]},
    ]
    if not checks["eq30"]["holds"]:
        out.append({"where": "eqs. (27), (30)", "text": "the cross term is written Q(e1i - e1j)^T Delta_i, the exact derivative of "
                                                        "V1 has (e1i - e1j)^T Delta_i: " + checks["eq30"]["detail"]})
    if not checks["eq54"]["holds"]:
        out.append({"where": "eq. (54)", "text": checks["eq54"]["detail"]})
    if not checks["sampling-period"]["holds"]:
        out.append({"where": "sampled data", "text": checks["sampling-period"]["detail"]})
    out.append({"where": "continuous-time analysis", "text": "the proof is in continuous time; a digital controller "
                                                            "holds tau over dt. " + checks["sampling-period"]["detail"]})
    return out


def _plausibility(scenario, data, summary):
    """Peak commanded force of each channel against the limits of the agent's
    own vehicle (each agent is judged by its vehicle, not agent 1's)."""
    peaks = np.array(summary.tau_peak)                          # (n, 6)
    chans = []
    for c, name in enumerate(_CHANNELS):
        rows = []
        for i, agent in enumerate(scenario.agents):
            lim = agent.model.limits
            limit = (list(lim.force) + list(lim.moment))[c] if lim else None
            rows.append((float(peaks[i, c] / limit) if limit else None, float(peaks[i, c]), limit, i))
        judged = [r for r in rows if r[0] is not None]
        ratio, peak, limit, i = max(judged) if judged else (None, max(r[1] for r in rows), None, None)
        chans.append({"channel": name, "peak": peak, "limit": limit, "ratio": ratio,
                      "agent": None if i is None else i + 1,
                      "vehicle": None if i is None else scenario.agents[i].model.label})
    surge = np.abs(data["nu"][:, :, 0]).max(axis=0)              # (n,)
    speeds = [a.model.limits.speed if a.model.limits else None for a in scenario.agents]
    worst = max((c for c in chans if c["ratio"]), key=lambda c: c["ratio"], default=None)
    if worst is None:
        statement = "The vehicle files give no actuation limits; peaks are listed without comparison."
    else:
        statement = (f"The controller commands up to {worst['peak']:.4g} in {worst['channel']} (agent {worst['agent']}), "
                     f"{worst['ratio']:.3g} times what its vehicle {worst['vehicle']} can produce ({worst['limit']:g}). "
                     f"The model is fully actuated and unconstrained, as in the paper: with k_ev = "
                     f"{scenario.gains.k_ev:g} and initial errors of tens of metres the commanded forces are not "
                     f"physical, so the simulated accuracy says nothing about a real vehicle of this class. Peak surge "
                     f"speed {float(surge.max()):.3g} m/s"
                     + (f" against {min(v for v in speeds if v):g} m/s." if any(speeds) else "."))
    return {"statement": statement, "channels": chans, "peak_surge_speed": float(surge.max()),
            "speed_limit": min((v for v in speeds if v), default=None)}


def _figures(scenario, theorem, sim, sweeps, out, actuated=None, link_sweep=None):
    """Draw every figure of the report into `out`, each once, with the verify
    run's `theorem` (not recomputed).

    Returns
    -------
    figs : dict
        ``{figure id: {"file", "title", "caption"}}``, in page order.
    paths : dict
        ``{file name: pathlib.Path}`` of the PNGs written.
    """
    data, summary = sim.data, sim.summary
    specs = {  # id: (file, title, drawing)
        "graph": ("fig_graph.png", "Communication graph", lambda p: figures.graph_figure(scenario, p)),
        "paths": ("fig4_paths.png", "Fig. 4: paths and formation",
                  lambda p: figures.paths_figure(scenario, data, p)),
        "coordination": ("fig5_coordination.png", "Fig. 5: coordination errors",
                         lambda p: figures.coordination_figure(scenario, data, p)),
        "position": ("fig6_position_errors.png", "Fig. 6: position errors",
                     lambda p: figures.position_error_figure(scenario, data, p)),
        "attitude": ("fig7_attitude_errors.png", "Fig. 7: attitude errors",
                     lambda p: figures.attitude_error_figure(scenario, data, p)),
        "lyapunov": ("fig_V3_envelope.png", "V3 against eq. (57)", lambda p: figures.lyapunov_figure(theorem, data, p)),
        "sigma_sweep": ("fig_sweep_sigma.png", "sigma sweep",
                        lambda p: figures.sigma_sweep_figure(sweeps["sigma"], theorem, p)),
        "delta_sweep": ("fig_sweep_delta.png", "delta sweep", lambda p: figures.delta_sweep_figure(sweeps["delta"], p)),
        "v3_jumps": ("fig_V3_jumps.png", "The jumps of V3",
                     lambda p: figures.v3_jumps_figure(data, summary.v3_jumps, p)),
        "load": ("fig_load.png", "Accuracy against bits per link",
                 lambda p: figures.load_figure(sweeps["sigma"], summary.communication, p)),
        "forces": ("fig_forces.png", "Commanded forces against capability",
                   lambda p: figures.force_figure(scenario, data, p)),
    }
    if actuated is not None:  # the run with the vehicles' actuators: this one, or the side-by-side one
        run_sc, run = actuated["scenario"], actuated["result"]
        specs["actuators"] = ("fig_actuators.png", "Commanded against applied, actuators against their limits",
                              lambda p: figures.actuators_figure(run_sc, run.data, p))
    if link_sweep is not None:
        specs["links"] = ("fig_links.png", "Formation error and message age over the link's slot and loss",
                          lambda p: figures.links_figure(link_sweep, p))
    figs, paths = {}, {}
    for fig_id, (name, title, draw) in specs.items():
        paths[name] = out / name
        figs[fig_id] = {"file": name, "title": title, "caption": draw(paths[name])}
    return figs, paths


def _verdict(scenario, led, summary):
    """The report's first paragraph: admissibility, eq. (28), the failing
    findings and the simulated steady state against the paper's claims."""
    ss = summary.steady_state
    eq28 = next(c for c in led["checks"] if c["id"] == "eq28")
    findings = [f for f in led["failed"] if f not in led["blocking"]]
    return (f"Scenario {scenario.name}: "
            f"{'admissible' if led['admissible'] else 'not admissible (' + ', '.join(led['blocking']) + ')'}; "
            f"eq. (28) {'holds' if eq28['holds'] else 'fails'} (sigma = {led['sigma']:.6g}, sigma_max = "
            f"{led['sigma_max']:.6g}); {len(findings)} other claim(s) fail, shown and not counted "
            f"({', '.join(findings) or 'none'}). "
            f"In simulation the steady-state errors are {ss.position_error_max:.4g} m and "
            f"{ss.attitude_error_max:.4g} rad against the paper's {PAPER_CLAIMS['position']} m and "
            f"{PAPER_CLAIMS['attitude']} rad (band {BAND} m for convergence times).")


def _at_a_glance(led, summary, theorem):
    """The one-screen summary at the top: admissible or not, why, and the
    three numbers a reviewer asks for first: eq. (28)'s margin, the
    simulated steady-state position error against Theorem 1's bound (or the
    paper's number where the theorem does not apply), and how many of the
    paper's claims fail."""
    ss = summary.steady_state
    why = (f"every admissibility check holds ({', '.join(led['admissibility_checks'])})" if led["admissible"] else
           f"{', '.join(led['blocking'])} fail{'s' if len(led['blocking']) == 1 else ''}")
    bound = theorem.bounds.get("e_cc") if theorem.applicable else None
    applying = [c for c in led["checks"] if c["verdict"] != "n/a"]
    return {
        "admissible": led["admissible"], "why": why,
        "numbers": [
            {"name": "eq. (28): sigma against sigma_max", "value": led["sigma"], "against": led["sigma_max"],
             "unit": "", "reading": "holds" if led["sigma"] < led["sigma_max"] else "fails"},
            {"name": "steady-state position error (simulation) against "
                     + ("Theorem 1's bound |e_cc| (60)" if bound is not None else "the paper's claim"),
             "value": ss.position_error_max, "against": bound if bound is not None else PAPER_CLAIMS["position"],
             "unit": "m", "reading": "within" if ss.position_error_max is not None and ss.position_error_max <= (
                 bound if bound is not None else PAPER_CLAIMS["position"]) else "beyond"},
            {"name": "claims that fail, of those that apply", "value": len(led["failed"]),
             "against": len(applying), "unit": "", "reading": ", ".join(led["failed"]) or "none"},
        ]}


def _actuators(actuated):
    """The report's ``actuators`` entry: which run flew the actuators, and what they did, in words."""
    if actuated is None:
        return None
    s = actuated["result"].summary
    what = ("This scenario flies its vehicles' actuators ([actuation] model = \"vehicle\")." if actuated["main"] else
            "The scenario assumes the paper's ideal actuation; this side-by-side run flies the same fleet with its "
            "vehicles' own actuators ([actuation] model = \"vehicle\": allocation within their limits, their lag), "
            "the rest unchanged.")
    return {"main": actuated["main"], "statement": what, "duration": s.duration,
            "diverged": None if s.diverged is None else f"diverged at t = {s.diverged.t:g} s: {s.diverged.what}",
            "lines": describe_actuators(s.actuators)}


def build_report(scenario, ledger, sim, sweeps, out_dir, progress=None, actuated=None, link_sweep=None):
    """Write ``report.json``, the figures and ``index.html`` into `out_dir`.

    Parameters
    ----------
    ledger : auvsym.verification.Ledger
        The verify run (not recomputed); its Theorem 1 gives the envelope of
        eq. (57).
    sim : auvsym.summary.SimulationResult
    sweeps : dict
        ``{"sigma": rows, "delta": rows, "duration": s, "note": str}``.
    actuated : dict, optional
        The run with the vehicles' actuators: ``{"scenario", "result"
        (SimulationResult), "main" (True: it is `sim`; False: a side-by-side
        run of a scenario under ideal actuation)}``.
    link_sweep : list of dict, optional
        Under an acoustic link, the sweep of its slot (or period) and loss
        (`auvsym.sweep.report_link_sweep`).

    Returns
    -------
    pathlib.Path
        The ``index.html`` written.
    """
    out = Path(out_dir)
    say = progress or (lambda _: None)
    data, summary, theorem = sim.data, sim.summary, ledger.theorem
    say("figures")
    figs, paths = _figures(scenario, theorem, sim, sweeps, out, actuated, link_sweep)
    led = plain(ledger.to_json())
    report = {
        "title": f"auvsym report: {scenario.name}",
        "summary": _verdict(scenario, led, summary),
        "at_a_glance": _at_a_glance(led, summary, theorem),
        "scenario": scenario.to_dict(),
        "verify": led,
        "simulation": summary.to_dict(),
        "bounds": _bound_rows(scenario, led, data, summary),
        "bounds_note": ("Theorem 1's bounds (60)-(62) apply: compare them with the simulated values." if theorem.applicable
                        else f"Theorem 1's bounds do not apply: {theorem.reason}. Only the paper's numeric claims are "
                             f"compared."),
        "slips": _slips(scenario, led, summary),
        "sweeps": sweeps,
        "load": channel_load.describe(summary.communication, summary.actuation),
        "plausibility": _plausibility(scenario, data, summary),
        "actuators": _actuators(actuated),
        "links": None if summary.links is None else {
            "lines": describe_links(summary.links), "sweep": link_sweep,
            "note": ("Each point of the table is a simulation of the scenario with only the link's slot (or message "
                     "period) and its loss changed, the generated C in the loop, beside the same run over the ideal "
                     "link; steady state is the last 10 % of the horizon.")},
        "figures": figs,
        "stamp": {"auvsym": auvsym.__version__, "casadi": ca.__version__, "numpy": np.__version__,
                  "python": platform.python_version(), "scenario": scenario.name,
                  "scenario_digest": scenario.digest, "seed": led["seed"], "samples": led["samples"],
                  "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")},
    }
    report = plain(report)  # the page is rendered from exactly what report.json holds
    atomic_write(out / "report.json", json_text(report, indent=1))
    say("index.html")
    atomic_write(out / "index.html", render(report, paths))
    return out / "index.html"
