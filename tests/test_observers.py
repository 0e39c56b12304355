"""Eqs. (19)-(22): the distributed adaptive observers (SPEC section 7)."""

import casadi as ca
import numpy as np
import pytest

from auvsym.graph import Graph
from auvsym.observers import ObserverNetwork
from auvsym.reference import Reference


def run(network, reference, duration, dt):
    """Integrate the observers with a fixed Euler step (their right-hand side is
    discontinuous, as in a digital implementation) inside one CasADi mapaccum."""
    x, t = ca.SX.sym("x", network.state_size), ca.SX.sym("t")
    ref, _ = reference.function(t)
    x_dot, est = network.function(x, ref)
    err = ca.mmax(ca.fabs(est[0:6, :] - ca.repmat(ref[0:6], 1, network.graph.n)))
    step = ca.Function("step", [ca.vertcat(x, t)], [ca.vertcat(x + dt * x_dot, t + dt), err])
    n = int(round(duration / dt))
    X, E = step.mapaccum("run", n, [0], [0])(np.r_[network.initial_state(), 0.0])
    return np.array(E).ravel(), np.array(X)


def test_paper_graph_agent1_pinned_converges():
    g = Graph.from_edges(3, [(0, 1), (0, 2)])
    net = ObserverNetwork(g, (True, False, False), 1.0)
    ref = Reference(("2*sin(0.5*t)", "cos(0.3*t)", "0.5*sin(0.2*t)+1"), ("0", "0", "0"))
    dt = 1e-3
    err, X = run(net, ref, 20.0, dt)
    assert err[0] > 0.9  # starts far (estimates at zero)
    late = err[int(15 / dt):]
    assert late.max() < 1e-2, late.max()
    # adaptive weights are nondecreasing (eq. 20: k' = nu |.|_1 >= 0)
    k = X[:-1][net.weight_mask()]
    assert np.all(np.diff(k, axis=1) >= 0)
    # 2 edges x 2 agents x (kp, kv) = 8 edge weights and the pinned agent's 2 grow;
    # the unpinned agents' k_i (b_i = 0) stay 0
    assert (k[:, -1] > 0).sum() == 10 and (k[:, -1] == 0).sum() == 4


def test_unpinned_network_cannot_track():
    g = Graph.from_edges(3, [(0, 1), (0, 2)])
    net = ObserverNetwork(g, (False, False, False), 1.0)
    ref = Reference(("2*sin(0.5*t)", "cos(0.3*t)", "1"), ("0", "0", "0"))
    err, _ = run(net, ref, 5.0, 1e-3)
    assert err[-1] > 0.5  # nobody sees the reference: the estimates stay at 0


def test_state_layout():
    g = Graph.from_edges(3, [(0, 1), (0, 2)])
    net = ObserverNetwork(g, (True, False, False), 1.0)
    # agent 1 has 2 neighbours, agents 2 and 3 one each: 3*8 + 2*(2+1+1)
    assert net.state_size == 24 + 8
    f = net.function
    assert f.name_in() == ["x", "ref"] and f.size_out(1) == (9, 3)


def numpy_observers(graph, pinned, gain, x, ref):
    """Eqs. (19)-(22) written out in NumPy (SPEC section 7), with the state laid
    out agent after agent as ``[p_i, v_i, k_ij^p (per neighbour), k_ij^v, k_i^p, k_i^v]``:
    ``(x_dot, estimates (9, n))``, an estimate being ``[p_i, v_i, v_i']``."""
    offsets, o = [], 0
    for i in range(graph.n):
        offsets.append(o)
        o += 6 + 2 * len(graph.neighbors(i)) + 2
    out, est = [], []
    for i, o in enumerate(offsets):
        nbrs = graph.neighbors(i)
        deg = len(nbrs)
        p, v = x[o:o + 3], x[o + 3:o + 6]
        kp, kv = x[o + 6:o + 6 + deg], x[o + 6 + deg:o + 6 + 2 * deg]
        kp_i, kv_i = x[o + 6 + 2 * deg], x[o + 7 + 2 * deg]
        b = 1.0 if pinned[i] else 0.0
        dp = -kp_i * b * np.sign(p - ref[0:3])
        dv = -kv_i * b * np.sign(v - ref[3:6])
        dkp, dkv = [], []
        for m, (j, a) in enumerate(nbrs):
            pj, vj = x[offsets[j]:offsets[j] + 3], x[offsets[j] + 3:offsets[j] + 6]
            dp = dp - kp[m] * a * np.sign(p - pj)
            dv = dv - kv[m] * a * np.sign(v - vj)
            dkp.append(gain * np.abs(p - pj).sum())
            dkv.append(gain * np.abs(v - vj).sum())
        out += [dp, dv, dkp, dkv, [b * gain * np.abs(p - ref[0:3]).sum()], [b * gain * np.abs(v - ref[3:6]).sum()]]
        est.append(np.concatenate([p, v, dv]))
    return np.concatenate([np.ravel(part) for part in out]), np.array(est).T


@pytest.mark.parametrize("form", ["rhs", "mapped_rhs"])
def test_both_forms_of_the_observers_equal_eqs_19_to_22_written_out(form):
    g = Graph.from_edges(4, [(0, 1), (1, 2), (0, 3), (2, 3)], [0.7, 1.3, 2.0, 0.4])
    pinned, gain = (True, False, True, False), 0.37  # a gain nu != 1 and weights a_ij != 1 are seen
    net = ObserverNetwork(g, pinned, gain)
    if form == "rhs":
        f = net.function
    else:
        xm, rm = ca.MX.sym("x", net.state_size), ca.MX.sym("ref", 9)
        f = ca.Function("mapped", [xm, rm], list(net.mapped_rhs(xm, rm)))
    rng = np.random.default_rng(3)
    xv, rv = rng.normal(size=net.state_size) * 2, rng.normal(size=9)
    x_dot, est = (np.array(a) for a in f(xv, rv))
    expected, expected_est = numpy_observers(g, pinned, gain, xv, rv)
    np.testing.assert_allclose(x_dot.ravel(), expected, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(est, expected_est, rtol=1e-13, atol=1e-13)
