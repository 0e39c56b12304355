"""Eqs. (19)-(22): the distributed adaptive observers (SPEC section 7)."""

import casadi as ca
import numpy as np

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
