"""Figures of the report: the paper's Figs. 4-7, bounds against simulation,
plausibility and sweeps. Each function writes one PNG and returns its caption.
"""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import casadi as ca  # noqa: E402

from auvsym.actuators import command_ranges  # noqa: E402
from auvsym.files import atomic_write  # noqa: E402
from auvsym.summary import BAND  # noqa: E402

from .claims import PAPER_CLAIMS  # noqa: E402

__all__ = ["graph_figure", "paths_figure", "coordination_figure", "position_error_figure",
           "attitude_error_figure", "lyapunov_figure", "force_figure", "sigma_sweep_figure",
           "delta_sweep_figure", "sweep_figures", "load_figure", "v3_jumps_figure", "actuators_figure", "SWEEP_METRICS"]

COLORS = plt.rcParams["axes.prop_cycle"].by_key()["color"]


def _save(fig, path, rect=None):
    fig.tight_layout(rect=rect)
    try:
        atomic_write(path, lambda f: fig.savefig(f, dpi=110, format="png"))
    finally:
        plt.close(fig)


def _axes(ax, xlabel, ylabel, title=None):
    """Labels, a log-friendly grid and the legend of one axes."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    if title:
        ax.set_title(title)


def graph_figure(scenario, path):
    """The communication graph, agents on a circle."""
    n, g = scenario.n, scenario.graph
    ang = 2 * np.pi * np.arange(n) / n + np.pi / 2
    pos = np.c_[np.cos(ang), np.sin(ang)]
    fig, ax = plt.subplots(figsize=(4.2, 4.0))
    for (i, j), w in zip(g.edges, g.weights):
        ax.plot(*pos[[i, j]].T, color="0.5", lw=1 + w, zorder=1, label=None)
        ax.text(*(pos[i] + pos[j]) / 2, f"{w:g}", fontsize=8, color="0.3")
    for i in range(n):
        pinned = scenario.agents[i].pinned
        ax.scatter(*pos[i], s=420, color=COLORS[i % 10], edgecolor="k" if pinned else "none", lw=2, zorder=2,
                   label="pinned (sees the reference)" if pinned and i == [a.pinned for a in scenario.agents].index(True) else None)
        ax.text(*pos[i], str(i + 1), ha="center", va="center", color="w", weight="bold", zorder=3)
    ax.set_xlim(-1.5, 1.5)
    ax.set_ylim(-1.5, 1.5)
    ax.set_aspect("equal")
    ax.set_xlabel("layout x (-)")
    ax.set_ylabel("layout y (-)")
    ax.set_title("communication graph\n(edge labels: weights a_ij)", fontsize=10)
    if any(a.pinned for a in scenario.agents):  # below the axes, clear of the nodes and the labels
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), fontsize=8, markerscale=0.5, frameon=False)
    _save(fig, path)
    return ("Communication graph of the scenario: agents as numbered nodes, edges with their weights "
            "a_ij. Look at which agents see the reference (outlined) and how many hops the others are away.")


def paths_figure(scenario, data, path, instants=4):
    """Fig. 4: 3-D paths with the formation polygon at several instants."""
    eta, t = data["eta"], data["t"]
    n = scenario.n
    fig = plt.figure(figsize=(6.4, 5.2))
    ax = fig.add_subplot(projection="3d")
    for i in range(n):
        ax.plot(eta[:, i, 0], eta[:, i, 1], eta[:, i, 2], color=COLORS[i % 10], lw=1, label=f"AUV {i + 1}")
        ax.scatter(*eta[0, i, :3], color=COLORS[i % 10], marker="o", s=20)
    ref, _ = scenario.reference.evaluate(t)
    ax.plot(ref[:, 0], ref[:, 1], ref[:, 2], "k--", lw=0.8, label="reference eta1d")
    for k in np.linspace(0, len(t) - 1, instants).astype(int):
        poly = np.vstack([eta[k, :, :3], eta[k, :1, :3]])
        ax.plot(poly[:, 0], poly[:, 1], poly[:, 2], color="0.4", lw=0.8)
    ax.plot([], [], color="0.4", lw=0.8, label=f"formation at {instants} instants")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m, down)")
    ax.invert_zaxis()
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title("paths of the AUVs (cf. the paper's Fig. 4)")
    _save(fig, path)
    return ("Paths of the AUVs from their initial poses (dots) with the formation polygon at evenly spaced "
            "instants and the reference (dashed). Look at whether the polygon settles to the prescribed "
            "shape and follows the reference.")


def _pairs(n):
    return [(i, j) for i in range(n) for j in range(i + 1, n)]


def coordination_figure(scenario, data, path):
    """Fig. 5: coordination errors eta1i - eta1j - (d_i - d_j)."""
    e1, t = data["e1"], data["t"]
    fig, axes = plt.subplots(3, 1, figsize=(6.4, 5.6), sharex=True)
    for c, ax in enumerate(axes):
        for k, (i, j) in enumerate(_pairs(scenario.n)):
            ax.plot(t, e1[:, i, c] - e1[:, j, c], color=COLORS[k % 10], lw=1, label=f"AUV {i + 1} - AUV {j + 1}")
        ax.set_ylabel(f"{'xyz'[c]} error (m)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, ncol=3)
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title("coordination errors eta1i - eta1j - (d_i - d_j) (cf. Fig. 5)")
    _save(fig, path)
    return ("Coordination errors of every pair, eq. (4): eta1i - eta1j - (d_i - d_j) = e1i - e1j. Look at how "
            "fast they reach zero and whether they stay there: this is the formation shape.")


def _error_components(data, key, labels, unit, title, path):
    x, t = data[key], data["t"]
    fig, axes = plt.subplots(3, 1, figsize=(6.4, 5.6), sharex=True)
    for c, ax in enumerate(axes):
        for i in range(x.shape[1]):
            ax.plot(t, x[:, i, c], color=COLORS[i % 10], lw=1, label=f"AUV {i + 1}")
        ax.set_ylabel(f"{labels[c]} ({unit})")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, ncol=3)
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title(title)
    _save(fig, path)


def position_error_figure(scenario, data, path):
    """Fig. 6: position errors e1i."""
    _error_components(data, "e1", ["e1 x", "e1 y", "e1 z"], "m", "position errors e1i = eta1i - eta1d - d_i (cf. Fig. 6)", path)
    return ("Position errors e1i of eq. (12), per component. Look at the convergence from tens of metres and "
            f"at the steady-state band, which the paper claims is below {PAPER_CLAIMS['position']:g} m.")


def attitude_error_figure(scenario, data, path):
    """Fig. 7: attitude errors e2i."""
    _error_components(data, "e2", ["roll error", "pitch error", "yaw error"], "rad",
                      "attitude errors e2i = eta2i - eta2d (cf. Fig. 7)", path)
    return ("Attitude errors e2i of eq. (13). Look at the steady-state band, which the paper claims is "
            f"below {PAPER_CLAIMS['attitude']:g} rad.")


def lyapunov_figure(theorem, data, path):
    """V3(t) from the simulation against the envelope of eq. (57)."""
    t, V3 = data["t"], data["V3"]
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    ax.semilogy(t, np.maximum(V3, 1e-300), lw=1, label="V3(t), simulation")
    env = theorem.envelope(t, V3[0])
    style = "-" if theorem.applicable else ":"
    note = "" if theorem.applicable else " (premise l < 0 violated: not a bound)"
    ax.semilogy(t, env, "k" + style, lw=1, label=f"eq. (57) envelope{note}")
    ax.axhline(theorem.kappa / theorem.beta, color="0.5", ls="--", lw=0.8, label="kappa / beta, eq. (58)")
    if theorem.repaired["premise"]:
        ax.semilogy(t, theorem.envelope(t, V3[0], repaired=True), color=COLORS[2], lw=1,
                    label="repaired Theorem 1: beta', kappa'")
        ax.axhline(theorem.repaired["kappa"] / theorem.repaired["beta"], color=COLORS[2], ls="--", lw=0.8,
                   label="kappa' / beta'")
    _axes(ax, "t (s)", "V3 = V1 (m^2) + V2 (rad^2) + kinetic (J)", "Lyapunov function V3 against the bound of Theorem 1")
    _save(fig, path)
    return ("V3 = V1 + V2 + sum e_v^T M e_v / 2 along the simulation, against the envelope "
            "e^{-beta t} V3(0) + kappa/beta (1 - e^{-beta t}) of eq. (57) and its limit kappa/beta. Look at "
            "whether V3 stays below the envelope; spikes are the jumps of alpha at consensus switches. "
            + ("The green curve is the same envelope with the repaired theorem's beta' and kappa' "
               "(docs/theorem1-repaired.md), which covers the consensus term the paper's proof drops. "
               if theorem.repaired["premise"] else
               f"The repaired theorem does not apply: {theorem.repaired['reason']}. ")
            + ("" if theorem.applicable else "Here l >= 0, so the envelope (dotted) is the paper's formula "
                                               "evaluated outside its premise."))


def v3_jumps_figure(data, jumps, path):
    """V3(t) with the samples after which it jumped, and the jumps' running
    total against the flow's."""
    t, V3, J, count = data["t"], data["V3"], data["V3_jump_total"], data["V3_jumps"]
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(6.4, 5.2), sharex=True)
    ax.semilogy(t, np.maximum(V3, 1e-300), lw=1, label="V3(t), simulation")
    marked = np.flatnonzero(np.diff(count, prepend=0) > 0)  # samples with a jump since the one before
    ax.semilogy(t[marked], np.maximum(V3[marked], 1e-300), "v", ms=4, color=COLORS[3],
                label=f"a jump since the last sample ({jumps['jumps']} jumps in all)")
    _axes(ax, "", "V3", "V3 and its jumps")
    flow = V3 - V3[0] - J if V3.size else V3
    ax2.plot(t, J, color=COLORS[3], label="sum of the jumps so far")
    ax2.plot(t, flow, color=COLORS[0], label="change by flow so far, V3(t) - V3(0) - jumps")
    ax2.axhline(0, color="0.5", lw=0.8)
    _axes(ax2, "t (s)", "change of V3")
    _save(fig, path)
    return ("Top: V3 along the run, a marker on each saved sample after which it jumped (the held consensus "
            "input, or the estimates, changed). Bottom: the running sum of the jumps against the change by flow. "
            "Look at whether the jumps' sum stays small beside the flow's decrease: Theorem 1's argument covers "
            "only the flow. " + jumps["sentence"])


def _kbit(bits_per_s):
    """A bit rate in kbit/s, as the captions write it."""
    return f"{bits_per_s / 1000:g} kbit/s"


def load_figure(rows, comm, path):
    """Steady-state accuracy against bits per second per link across the
    sigma sweep, periodic and send-on-change, with the float baselines and an
    acoustic modem's rate for scale; below, the bit rates against sigma."""
    from auvsym.channel_load import ACOUSTIC_MODEM_BPS
    ok = [r for r in rows if r.get("bits_periodic_per_link") and r.get("steady_position_error") is not None]
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(6.4, 6.6))
    sig = np.array([r["sigma"] for r in ok], dtype=float)
    y = np.array([r["steady_position_error"] for r in ok], dtype=float)
    for key, mark, label in (("bits_periodic_per_link", "o-", "periodic"),
                             ("bits_on_change_per_link", "s--", "send-on-change")):
        x = np.maximum(np.array([r[key] for r in ok], dtype=float), 1e-3)
        ax.plot(x, y, mark, label=f"{label}, one point per sigma")
        ax2.semilogy(sig, x, mark, label=label)
    for a in (ax, ax2):
        line = a.axvline if a is ax else a.axhline
        line(comm["float64_bits_per_s"], color="k", lw=1, label="unquantized, float64 every period")
        line(comm["float32_bits_per_s"], color="k", ls=":", lw=1, label="unquantized, float32 every period")
        line(ACOUSTIC_MODEM_BPS, color=COLORS[2], ls="-.", lw=1,
             label=f"acoustic modem, {_kbit(ACOUSTIC_MODEM_BPS)}")
        a.grid(alpha=0.3, which="both")
    ax.set_xscale("log")
    top = float(np.nanmax(y)) if y.size else 0.0
    ax.set_ylim(0, 1.15 * top if top > 0 else 1)  # from zero: small variations should look small
    ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 3))
    ax.set_xlabel("bits per second per link (mean over the links)")
    ax.set_ylabel("steady-state max |e1i| (m)")
    ax.set_title("what the measurement quantizer costs and buys")
    ax2.set_xlabel("sigma (-)")
    ax2.set_ylabel("bits per second per link")
    fig.legend(*ax.get_legend_handles_labels(), fontsize=7, loc="lower center", ncol=2)
    _save(fig, path, rect=(0, 0.09, 1, 1))
    return ("Top: steady-state position error against the bit rate one link needs, one point per sigma of the "
            "sweep, when each period's message is sent (periodic) and when only changed messages are "
            "(send-on-change); each component coded as sign, zero and level index over the levels the link "
            "produced. Bottom: the same bit rates against sigma. The lines are the unquantized baselines (three "
            f"floats every control period) and, for scale, a {_kbit(ACOUSTIC_MODEM_BPS)} acoustic modem. Look at which "
            "policy fits under the modem's line, and what accuracy each sigma costs.")


def force_figure(scenario, data, path):
    """|tau| of every agent and channel against the vehicle's actuation limits."""
    t, tau = data["t"], data["tau"]
    limits = {a.model.limits for a in scenario.agents}
    # the dashed capability lines only when every vehicle has the same limits
    lim = limits.pop() if len(limits) == 1 else None
    fig, axes = plt.subplots(2, 1, figsize=(6.4, 5.0), sharex=True)
    names = ["X", "Y", "Z", "K", "M", "N"]
    for half, ax in enumerate(axes):
        for c in range(3 * half, 3 * half + 3):
            ax.semilogy(t, np.maximum(np.abs(tau[:, :, c]).max(axis=1), 1e-6), lw=0.8,
                        label=f"|{names[c]}| max over AUVs")
        if lim is not None:
            bound = lim.force if half == 0 else lim.moment
            for c, b in enumerate(bound):
                ax.axhline(b, color=COLORS[c], ls="--", lw=0.8)
            ax.plot([], [], "k--", lw=0.8, label="vehicle capability")
        ax.set_ylabel("force (N)" if half == 0 else "moment (N m)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7, ncol=2)
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title("commanded generalized force |tau| (before the hysteresis quantizer)")
    _save(fig, path)
    return ("Commanded force and moment per channel (maximum over the AUVs, log scale) against what a vehicle "
            "of this class can produce (dashed). Look at the orders of magnitude between the two, and at the "
            "spikes where the quantized consensus switches.")


def actuators_figure(scenario, data, path, agent=0):
    """One agent's quantized command against the force its actuators apply,
    per channel, and its actuators' states against their limits."""
    t = data["t"]
    model = scenario.agents[agent].model
    acts = model.flown_actuators
    fig, axes = plt.subplots(3, 1, figsize=(6.4, 7.0), sharex=True)
    names = ["X", "Y", "Z", "K", "M", "N"]
    for half, ax in enumerate(axes[:2]):
        for c in range(3 * half, 3 * half + 3):
            ax.plot(t, data["q_tau"][:, agent, c], lw=0.8, color=COLORS[c % 3], label=f"q(tau) {names[c]}")
            ax.plot(t, data["force"][:, agent, c], lw=0.8, ls="--", color=COLORS[c % 3], label=f"applied {names[c]}")
        ax.set_yscale("symlog", linthresh=1.0)
        ax.set_ylabel("force (N)" if half == 0 else "moment (N m)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=6, ncol=3)
    lo, hi = _actuator_limits(acts, data["nu"][:, agent, :])
    u = data["u"][:, agent, :len(acts)]
    ax = axes[2]
    for k, a in enumerate(acts):
        ax.plot(t, (2 * u[:, k] - (hi[:, k] + lo[:, k])) / (hi[:, k] - lo[:, k]), lw=0.8, label=a.name)
    for y in (-1, 1):
        ax.axhline(y, color="k", ls="--", lw=0.8)
    ax.set_ylabel("actuator state\n(-1: min, 1: max)")
    ax.set_ylim(-1.1, 1.1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6, ncol=4)
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title(f"agent {agent + 1} ({model.name}): commanded against applied")
    _save(fig, path)
    return (f"Agent {agent + 1}: the quantized command q(tau) (solid) against the generalized force its actuators "
            f"apply (dashed), per channel (symmetric log scale), and each actuator's state between its limits "
            f"(-1 and 1, dashed; a propeller's limits move with the speed). Look at where a state sits on a limit: "
            f"the actuator is saturated there, and the applied force falls short of the command.")


def _actuator_limits(actuators, nu):
    """(N, m) lower and upper command limits along the velocities `nu` (N, 6)."""
    v = ca.MX.sym("nu", 6)
    lo, hi = command_ranges(actuators, v)
    f = ca.Function("ranges", [v], [lo, hi]).map(nu.shape[0])
    lo, hi = (np.array(x).T for x in f(nu.T))
    return lo, hi


def sigma_sweep_figure(rows, theorem, path):
    """Steady-state error and convergence time against sigma."""
    s = np.array([r["sigma"] for r in rows])
    ss = np.array([np.nan if r["steady_position_error"] is None else r["steady_position_error"] for r in rows])
    tc = np.array([np.nan if r["convergence_time"] is None else r["convergence_time"] for r in rows], dtype=float)
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    ax.plot(s, ss, "o-", label="steady-state max |e1i| (m)")
    ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 3))
    ax.set_xlabel("sigma (-)")
    ax.set_ylabel("steady-state max |e1i| (m)")
    ax2 = ax.twinx()
    ax2.plot(s, tc, "s--", color=COLORS[1], label=f"convergence time to {BAND:g} m (s)")
    ax2.set_ylabel("convergence time (s)")
    # both axes from zero: small variations should look small
    ax.set_ylim(0, 1.15 * np.nanmax(ss) if np.isfinite(ss).any() else 1)
    ax2.set_ylim(0, 1.15 * np.nanmax(tc) if np.isfinite(tc).any() else 1)
    ax.axvline(theorem.sigma_max, color="k", lw=1, label=f"eq. (28) limit sigma_max = {theorem.sigma_max:.4g}")
    ax.axvline(theorem.sigma_max_literal, color="k", ls=":", lw=1,
               label=f"eq. (28) literal k_e1/lambda_max = {theorem.sigma_max_literal:.4g}")
    lines = ax.get_legend_handles_labels()
    lines2 = ax2.get_legend_handles_labels()
    fig.legend(lines[0] + lines2[0], lines[1] + lines2[1], fontsize=7, loc="lower center", ncol=2)
    ax.grid(alpha=0.3, which="both")
    ax.set_title("measurement quantizer: sigma sweep")
    _save(fig, path, rect=(0, 0.14, 1, 1))
    return (f"Steady-state position error and time to enter the {BAND:g} m band against the log-quantizer "
            "parameter sigma, with the admissible limit of eq. (28) (solid) and its literal reading (dotted). "
            "Look at whether anything happens at the limits: Theorem 1 only covers sigma left of the solid line.")


def delta_sweep_figure(rows, path):
    """Hysteresis switching count and kappa against delta."""
    d = np.array([r["delta"] for r in rows])
    sw = np.array([np.nan if r["switches"] is None else r["switches"] for r in rows], dtype=float)
    kap = np.array([r["kappa"] for r in rows])
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    ax.semilogy(d, sw, "o-", label="hysteresis switches, all channels and AUVs")
    ax.set_xlabel("delta (-)")
    ax.set_ylabel("switches (-)")
    ax2 = ax.twinx()
    ax2.plot(d, kap, "s--", color=COLORS[1], label="kappa of eq. (51)")
    ax2.set_ylabel("kappa (-)")
    lines, lines2 = ax.get_legend_handles_labels(), ax2.get_legend_handles_labels()
    ax.legend(lines[0] + lines2[0], lines[1] + lines2[1], fontsize=7, loc="upper right")
    ax.grid(alpha=0.3, which="both")
    ax.set_title("input quantizer: delta sweep")
    _save(fig, path)
    return ("Number of hysteresis-quantizer switches (actuator wear, bandwidth) and the residual kappa of "
            "eq. (51) against the quantizer density delta. Look at the trade-off: coarser levels switch less "
            "but enlarge the theoretical residual.")


#: Metrics of a sweep's figures, with their labels.
SWEEP_METRICS = (("steady_position_error_max", "steady-state max |e1i| (m)"),
                 ("steady_formation_error_max", "steady-state formation error (m)"),
                 ("convergence_time", f"time to the {BAND:g} m band (s)"),
                 ("switches", "hysteresis switches (-)"))


def sweep_figures(keys, grid, out, sigma_max=None):
    """The figures of a sweep (`auvsym.sweep.run_sweep`): for one swept key a
    line per metric (Monte-Carlo mean, a band of +- one std, and the fraction
    of diverged runs); for two, a heatmap of each metric's mean; none for
    more. `sigma_max`, given only where sigma is swept, is drawn as the eq.
    (28) limit.

    Returns
    -------
    dict
        Figure id -> path.
    """
    from pathlib import Path
    out = Path(out)
    if len(keys) == 1:
        path = out / "sweep.png"
        _sweep_lines(keys[0], grid, path, sigma_max)
        return {"sweep": path}
    if len(keys) == 2:
        path = out / "sweep-heatmaps.png"
        _sweep_heatmaps(keys, grid, path, sigma_max)
        return {"sweep-heatmaps": path}
    return {}


def _stat(entry, metric, what):
    v = entry.get(metric)
    return np.nan if v is None else v[what]


def _tick(v):
    """An axis value as a tick label: a number in 3 digits, a word as it is."""
    return v if isinstance(v, str) else f"{v:.3g}"


def _sweep_lines(key, grid, path, sigma_max):
    values = [g[key] for g in grid]
    words = any(isinstance(v, str) for v in values)  # a word axis (links.policy): its values in grid order
    x = np.arange(len(values)) if words else np.array(values)
    fig, axes = plt.subplots(len(SWEEP_METRICS) + 1, 1, figsize=(6.4, 2.0 * (len(SWEEP_METRICS) + 1)), sharex=True)
    for ax, (metric, label) in zip(axes, SWEEP_METRICS):
        mean = np.array([_stat(g, metric, "mean") for g in grid])
        std = np.array([_stat(g, metric, "std") for g in grid])
        if words:  # categories: a point and its +- one std each, no line between them
            ax.errorbar(x, mean, yerr=std, fmt="o", ms=4, capsize=3)
        else:
            ax.plot(x, mean, "o-", ms=3)
            ax.fill_between(x, mean - std, mean + std, alpha=0.25, lw=0)
        if not np.isfinite(mean).any():
            ax.text(0.5, 0.5, "no run reached it within its horizon", transform=ax.transAxes, ha="center",
                    va="center", fontsize=8)
        ax.set_ylabel(label, fontsize=7)
        ax.grid(alpha=0.3)
    frac = np.array([np.nan if g["diverged_fraction"] is None else g["diverged_fraction"] for g in grid])
    axes[-1].plot(x, frac, "s" if words else "s-", ms=3, color=COLORS[3])
    axes[-1].set_ylim(-0.05, 1.05)
    axes[-1].set_ylabel("diverged fraction", fontsize=7)
    axes[-1].set_xlabel(key)
    if words:
        axes[-1].set_xticks(x, values, fontsize=7)
    title = f"sweep of {key}"
    if sigma_max is not None:  # given where sigma is the swept key
        for ax in axes:
            ax.axvline(sigma_max, color="k", lw=1)
        title += f" (line: eq. (28) limit sigma_max = {sigma_max:.4g})"
    axes[0].set_title(title, fontsize=8)
    _save(fig, path)


def _axis_values(grid, key):
    """The values of swept `key` over `grid`: numbers sorted, words in the order they were given."""
    values = list(dict.fromkeys(g[key] for g in grid))
    return values if any(isinstance(v, str) for v in values) else sorted(values)


def _sweep_heatmaps(keys, grid, path, sigma_max):
    xs, ys = (_axis_values(grid, k) for k in keys)
    fig, axes = plt.subplots(1, len(SWEEP_METRICS), figsize=(3.4 * len(SWEEP_METRICS), 3.2))
    for ax, (metric, label) in zip(axes, SWEEP_METRICS):
        z = np.full((len(ys), len(xs)), np.nan)
        for g in grid:
            z[ys.index(g[keys[1]]), xs.index(g[keys[0]])] = _stat(g, metric, "mean")
        im = ax.pcolormesh(range(len(xs) + 1), range(len(ys) + 1), z, shading="flat")
        if not np.isfinite(z).any():
            ax.text(0.5, 0.5, "no run reached it\nwithin its horizon", transform=ax.transAxes, ha="center",
                    va="center", fontsize=8)
        fig.colorbar(im, ax=ax)
        ax.set_xticks(np.arange(len(xs)) + 0.5, [_tick(v) for v in xs], fontsize=6, rotation=45)
        ax.set_yticks(np.arange(len(ys)) + 0.5, [_tick(v) for v in ys], fontsize=6)
        ax.set_xlabel(keys[0], fontsize=7)
        ax.set_ylabel(keys[1], fontsize=7)
        ax.set_title(label, fontsize=8)
        for axis, vals, k in ((ax.axvline, xs, keys[0]), (ax.axhline, ys, keys[1])):
            if sigma_max is not None and k == "quantizer.measurement.sigma":
                # the limit between grid cells, interpolated in index units
                axis(float(np.interp(sigma_max, vals, np.arange(len(vals)) + 0.5)), color="w", lw=1.5, ls="--")
    _save(fig, path)


def links_figure(rows, path):
    """The report's link sweep: the steady-state formation error and the
    oldest message used, over the slot (or message period) and the loss."""
    intervals = sorted({r["interval_s"] for r in rows})
    losses = sorted({r["loss"] for r in rows})
    grid = {(r["interval_s"], r["loss"]): r for r in rows}
    fig, axes = plt.subplots(1, 2, figsize=(9.6, 3.8))
    for ax, (key, label) in zip(axes, (("steady_formation_error", "steady-state formation error (m)"),
                                       ("message_age_max", "oldest message used (s)"))):
        z = np.array([[np.nan if grid[(i, q)][key] is None or grid[(i, q)]["diverged_at"] is not None
                       else grid[(i, q)][key] for i in intervals] for q in losses], dtype=float)
        im = ax.imshow(np.log10(np.where(z > 0, z, np.nan)), origin="lower", aspect="auto", cmap="viridis")
        ax.set_xticks(range(len(intervals)), [f"{i:g}" for i in intervals])
        ax.set_yticks(range(len(losses)), [f"{q:g}" for q in losses])
        for a, q in enumerate(losses):
            for b, i in enumerate(intervals):
                cell = grid[(i, q)]
                text = "diverged" if cell["diverged_at"] is not None else ("" if np.isnan(z[a, b]) else f"{z[a, b]:.3g}")
                ax.text(b, a, text, ha="center", va="center", color="w", fontsize=8)
        fig.colorbar(im, ax=ax, label=f"log10 {label}")
        ax.set_xlabel("slot or message period (s)")
        ax.set_ylabel("loss probability")
        ax.set_title(label)
    _save(fig, path)
    ideal = [r["ideal_link_formation_error"] for r in rows if r["ideal_link_formation_error"] is not None]
    return ("Left: the steady-state formation error of eq. (4) over the link's slot (or message period) and its "
            "loss, each run beside the same run over the ideal link "
            + (f"(whose error is {min(ideal):.3g} to {max(ideal):.3g} m). " if ideal else ". ")
            + "Right: the oldest message a receiver used. Look at where the error leaves the ideal link's: the "
              "slot and loss this fleet's formation stands; a cell marked diverged is a run that did.")


def tune_figures(records, objectives, pareto, importances, out):
    """The figures of a tune (`auvsym.tune.run_tune`): each objective over the
    trials (feasible, infeasible; the best so far), the Pareto front of the
    first two objectives (two or more), and the keys' importances (when
    Optuna could estimate them).

    Returns
    -------
    dict
        Figure id -> path.
    """
    from pathlib import Path
    out = Path(out)
    figures = {}
    done = [r for r in records if r["state"] == "complete"]
    if not done:
        return figures
    path = out / "tune-history.png"
    fig, axes = plt.subplots(len(objectives), 1, figsize=(6.4, 2.4 * len(objectives)), sharex=True, squeeze=False)
    for ax, name in zip(axes[:, 0], objectives):
        ok = [r for r in done if r["feasible"]]
        bad = [r for r in done if not r["feasible"]]
        ax.plot([r["number"] for r in ok], [r["objectives"][name] for r in ok], "o", ms=3, color=COLORS[0],
                label="feasible")
        ax.plot([r["number"] for r in bad], [r["objectives"][name] for r in bad], "x", ms=4, color=COLORS[3],
                label="over a limit (saturation, force)")
        if ok:
            order = sorted(ok, key=lambda r: r["number"])
            best = np.minimum.accumulate([r["objectives"][name] for r in order])
            ax.step([r["number"] for r in order], best, where="post", color="k", lw=1, label="best so far")
        ax.set_ylabel(name, fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    pruned = len(records) - len(done)
    axes[0, 0].set_title(f"objectives over the trials ({len(done)} simulated, {pruned} pruned or failed)", fontsize=8)
    axes[-1, 0].set_xlabel("trial")
    _save(fig, path)
    figures["tune-history"] = path
    if len(objectives) >= 2:
        path = out / "tune-pareto.png"
        fig, ax = plt.subplots(figsize=(5.6, 4.2))
        a, b = objectives[:2]
        ok = [r for r in done if r["feasible"]]
        ax.plot([r["objectives"][a] for r in ok], [r["objectives"][b] for r in ok], "o", ms=3, alpha=0.5,
                color=COLORS[0], label="feasible trials")
        front = sorted((r for r in ok if r["number"] in set(pareto)), key=lambda r: r["objectives"][a])
        ax.plot([r["objectives"][a] for r in front], [r["objectives"][b] for r in front], "s-", ms=4,
                color=COLORS[1], label="Pareto front")
        ax.set_xlabel(a)
        ax.set_ylabel(b)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        _save(fig, path)
        figures["tune-pareto"] = path
    if importances:
        path = out / "tune-importances.png"
        fig, axes = plt.subplots(1, len(importances), figsize=(4.2 * len(importances), 2.8), squeeze=False)
        for ax, (name, imp) in zip(axes[0], importances.items()):
            keys = list(imp)
            ax.barh(range(len(keys)), [imp[k] for k in keys], color=COLORS[2])
            ax.set_yticks(range(len(keys)), keys, fontsize=7)
            ax.set_xlabel(f"importance for {name} (PED-ANOVA)", fontsize=7)
            ax.invert_yaxis()
        _save(fig, path)
        figures["tune-importances"] = path
    return figures
