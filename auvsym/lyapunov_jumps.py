"""The jumps of V3 along a run: what the proof's derivative argument misses.

Under the logarithmic quantizer the consensus input ``c_i`` is piecewise
constant, so ``alpha`` (18, 23) and ``e_v = nu - alpha`` jump whenever a
quantized difference changes level, and so does
``V3 = V1 + V2 + sum_i e_vi^T M_i e_vi / 2`` (37). Theorem 1's ``V3_dot``
covers only the flow between the jumps. In the sampled-data loop (SPEC
section 10) the controllers' held inputs -- the consensus and, with the
distributed observers, the estimates -- change at the samples ``t_k`` only, so

    V3(t_K) - V3(t_0) = sum_k [flow over (t_k, t_k+1)] + sum_k [jump at t_k]

with ``jump_k = K(x_k, held inputs of k) - K(x_k, held inputs of k - 1)``
(``K = sum_i e_vi^T M_i e_vi / 2``, the only part of V3 that depends on the
held inputs) and the flow the integral of ``dV3/dt`` with the inputs held:
the change of the continuous ``V1 + V2`` plus the trapezoidal integral of
``K_dot``, which `kinetic` derives with ``ca.jtimes`` along the plant's
``x_dot`` and the reference's derivatives. The identity is therefore a test
of the accounting: a jump missed, or a wrong derivative, leaves a residual
above the trapezoid's ``O(dt^2)``.

`kinetic_pair` and `account` are the per-step parts (`auvsym.fleet_step`);
`section` the ``v3_jumps`` part of ``summary.json``.
"""

import casadi as ca
import numpy as np

from .control_law import virtual_control

__all__ = ["kinetic", "kinetic_pair", "account", "initial_state", "section", "STATE", "NEGLIGIBLE"]

#: The accounting's state in the fleet step, in order: the previous step's
#: K_dot (at its own inputs) and V1 + V2, V3 at the first and the latest
#: step, the flow total, the jump total, the jumps' total increase, their
#: number and the largest single jump.
STATE = ("kdot_prev", "v12_prev", "v3_first", "v3_last", "flow", "jumps", "jump_increase", "jump_count",
         "jump_max")
#: The jumps are called negligible when their total increase is at most this
#: fraction of the flow's total decrease.
NEGLIGIBLE = 0.01


def kinetic(vehicle, reference_moves):
    """``kinetic(x_i, force_i, c_i, ref_i, att, d_i, gains) -> (K_i, K_i_dot)``.

    ``K_i = e_vi^T M_i e_vi / 2`` with the paper's ``e_v = nu - alpha``
    (`auvsym.control_law.virtual_control`, whatever controller runs) and its
    time derivative with `c_i` (and the estimates, when not
    `reference_moves`) held and the applied force `force_i`:
    ``ca.jtimes`` of ``K_i`` along ``x_dot`` of eqs. (1), (3) and the
    reference's own derivatives.
    """
    x, force, c = ca.SX.sym("x", 12), ca.SX.sym("force", 6), ca.SX.sym("c", 3)
    ref, att, d, gains = ca.SX.sym("ref", 9), ca.SX.sym("att", 9), ca.SX.sym("d", 3), ca.SX.sym("gains", 6)
    eta, nu = x[0:6], x[6:12]
    _, _, alpha = virtual_control(eta, c, ref, att, d, gains)
    e_v = nu - alpha
    K = 0.5 * ca.dot(e_v, ca.mtimes(ca.DM(vehicle.M), e_v))
    # what moves along the flow, with its rate: the state, the reference (unless held), the attitude reference
    moving = ([(x, ca.vertcat(*vehicle.functions["dynamics"](eta, nu, force)))]
              + ([(ref[0:6], ref[3:9])] if reference_moves else []) + [(att[0:6], att[3:9])])
    K_dot = ca.jtimes(K, ca.vertcat(*[v for v, _ in moving]), ca.vertcat(*[r for _, r in moving]))
    return ca.Function("agent_kinetic", [x, force, c, ref, att, d, gains], [K, K_dot])


def kinetic_pair(vehicle, reference_moves):
    """`kinetic` at one state with two sets of held inputs, as one Function
    with the common subexpressions shared (``ca.cse``: the rotation, the
    plant's ``C``, ``D``, ``g``; 650 instructions instead of 2 x 520):
    ``(x_i, force_new, c_new, ref_new, force_old, c_old, ref_old, att, d_i, gains)
    -> (K_new, K_new_dot, K_old, K_old_dot)``."""
    k = kinetic(vehicle, reference_moves)
    x, att, d, gains = ca.SX.sym("x", 12), ca.SX.sym("att", 9), ca.SX.sym("d", 3), ca.SX.sym("gains", 6)
    new = [ca.SX.sym(s, m) for s, m in (("force_new", 6), ("c_new", 3), ("ref_new", 9))]
    old = [ca.SX.sym(s, m) for s, m in (("force_old", 6), ("c_old", 3), ("ref_old", 9))]
    outs = [*k(x, *new, att, d, gains), *k(x, *old, att, d, gains)]
    return ca.Function("agent_kinetic_pair", [x, *new, *old, att, d, gains], ca.cse(outs))


def account(dt):
    """``account(k, v12, K_new, Kdot_new, K_old, Kdot_old, changed, state) -> state``.

    One step of the accounting at step `k`: ``v12 = V1 + V2`` at ``x_k``;
    ``K_new``, ``Kdot_new`` at ``x_k`` with step k's held inputs and force;
    ``K_old``, ``Kdot_old`` at ``x_k`` with step k - 1's (the end of the last
    interval); ``changed`` whether the held inputs changed at ``t_k``;
    `state` in the order of `STATE`. At ``k = 0`` it only sets the start.
    """
    k, v12, K_new, Kd_new, K_old, Kd_old, changed = (ca.SX.sym(s) for s in
                                                    ("k", "v12", "K_new", "Kd_new", "K_old", "Kd_old", "changed"))
    s = ca.SX.sym("state", len(STATE))
    S = dict(zip(STATE, ca.vertsplit(s)))
    started = k > 0
    jump = ca.if_else(started, K_new - K_old, 0)
    flow = (v12 - S["v12_prev"]) + 0.5 * dt * (S["kdot_prev"] + Kd_old)
    v3 = v12 + K_new
    new = {"kdot_prev": Kd_new, "v12_prev": v12, "v3_first": ca.if_else(started, S["v3_first"], v3),
           "v3_last": v3, "flow": S["flow"] + ca.if_else(started, flow, 0), "jumps": S["jumps"] + jump,
           "jump_increase": S["jump_increase"] + ca.fmax(jump, 0),
           "jump_count": S["jump_count"] + ca.logic_and(started, changed),
           "jump_max": ca.if_else(started, ca.fmax(S["jump_max"], jump), S["jump_max"])}
    return ca.Function("v3_account", [k, v12, K_new, Kd_new, K_old, Kd_old, changed, s],
                       [ca.vertcat(*[new[name] for name in STATE])])


def initial_state():
    """The accounting's state before step 0 (`STATE` order)."""
    z = np.zeros(len(STATE))
    z[STATE.index("jump_max")] = -np.inf
    return z


def section(state):
    """The ``v3_jumps`` section of ``summary.json`` from the final accounting state.

    Keys: ``V3_start``, ``V3_end``; ``flow_change`` (the integral of V3_dot
    between the jumps) and ``jump_change`` (the sum of the jumps), whose sum
    is ``V3_end - V3_start`` up to ``residual``; ``jump_increase`` (the
    jumps' total increase), ``jumps`` (samples at which the held inputs
    changed), ``largest_jump``; ``negligible`` (``jump_increase`` at most
    `NEGLIGIBLE` of the flow's decrease) and ``sentence``, that in words.
    """
    S = dict(zip(STATE, (float(v) for v in state)))
    count = int(S["jump_count"])
    out = {"V3_start": S["v3_first"], "V3_end": S["v3_last"], "flow_change": S["flow"], "jump_change": S["jumps"],
           "jump_increase": S["jump_increase"], "jumps": count,
           "largest_jump": S["jump_max"] if np.isfinite(S["jump_max"]) else None,
           "residual": S["v3_last"] - S["v3_first"] - S["flow"] - S["jumps"]}
    decrease = max(-S["flow"], 0.0)
    out["negligible"] = bool(S["jump_increase"] <= NEGLIGIBLE * decrease) if decrease > 0 else S["jump_increase"] == 0
    share = f"{100 * S['jump_increase'] / decrease:.3g} %" if decrease > 0 else "undefined (the flow did not decrease V3)"
    out["sentence"] = (
        f"V3 went from {S['v3_first']:.4g} to {S['v3_last']:.4g}: the flow between jumps changed it by "
        f"{S['flow']:.4g} and {count} jumps by {S['jumps']:.4g} (total increase {S['jump_increase']:.4g}, "
        f"largest {out['largest_jump'] if out['largest_jump'] is not None else 0:.3g}), i.e. the jumps' increase is "
        f"{share} of the flow's decrease: "
        + ("negligible here." if out["negligible"] else
           f"not negligible here (more than {100 * NEGLIGIBLE:g} %): the proof's flow argument does not cover "
           "this run."))
    return out
