"""Distributed adaptive observers of the reference, eqs. (19)-(22) (SPEC section 7).

Each agent ``i`` keeps estimates ``p_i`` of ``eta1d`` and ``v_i`` of
``eta1d_dot`` and agent-local adaptive weights:

* (19) ``p_i' = -sum_j k_ij a_ij sign(p_i - p_j) - k_i b_i sign(p_i - eta1d)``
* (20) ``k_ij' = nu |p_i - p_j|_1``, ``k_i' = nu |p_i - eta1d|_1``
* (21)-(22) the same for ``v_i`` against ``eta1d_dot`` with weights of its own.

``b_i = 1`` for agents marked ``pinned`` (they see the reference). The paper's
(21) writes the left-hand side as the derivative of the position estimate; it
is the velocity estimate's. The estimate of ``eta1d_ddot`` an agent feeds its
controller is the right-hand side of its velocity observer (SPEC section 7).

The right-hand side is discontinuous (sign); integrate it with a fixed step
(the simulation's control period), as a digital implementation would.
"""

import dataclasses
import functools

import casadi as ca
import numpy as np

__all__ = ["ObserverNetwork"]


@dataclasses.dataclass(frozen=True)
class ObserverNetwork:
    """The fleet's observers on a graph.

    Parameters
    ----------
    graph : auvsym.graph.Graph
    pinned : tuple of bool, shape (n,)
        ``b_i``; at least one must be true for the estimates to converge.
    gain : float
        ``nu`` of eqs. (20), (22) (> 0).

    Notes
    -----
    State layout, agent after agent: ``[p_i(3), v_i(3), kp_ij(deg_i),
    kv_ij(deg_i), kp_i, kv_i]``.
    """

    graph: object
    pinned: tuple
    gain: float

    @functools.cached_property
    def _layout(self):
        offsets, k = [], 0
        for i in range(self.graph.n):
            offsets.append(k)
            k += 8 + 2 * len(self.graph.neighbors(i))
        return offsets, k

    @property
    def state_size(self):
        """Length of the stacked observer state."""
        return self._layout[1]

    def weight_mask(self):
        """Boolean mask of the adaptive weights ``k_ij, k_i`` in the state."""
        mask = np.zeros(self.state_size, dtype=bool)
        for i, o in enumerate(self._layout[0]):
            mask[o + 6:o + 8 + 2 * len(self.graph.neighbors(i))] = True
        return mask

    def initial_state(self, ref0=None):
        """Initial state: estimates ``ref0[:6]`` (default zero), weights zero."""
        x = np.zeros(self.state_size)
        if ref0 is not None:
            for off in self._layout[0]:
                x[off:off + 6] = np.asarray(ref0, dtype=float)[:6]
        return x

    def rhs(self, x, ref):
        """Right-hand side of (19)-(22) and the agents' reference estimates.

        Parameters
        ----------
        x : casadi SX, shape (state_size,)
        ref : casadi SX, shape (9,)
            The true ``[eta1d, eta1d_dot, eta1d_ddot]`` (seen by pinned
            agents only).

        Returns
        -------
        x_dot : casadi SX, shape (state_size,)
        estimates : list of casadi SX, shape (9,) each
            ``[p_i, v_i, v_i']`` for agent ``i``: what its controller gets as
            ``ref``.
        """
        offsets, _ = self._layout
        p = [x[o:o + 3] for o in offsets]
        v = [x[o + 3:o + 6] for o in offsets]
        x_dot, estimates = [], []
        for i, o in enumerate(offsets):
            nbrs = self.graph.neighbors(i)
            deg = len(nbrs)
            kp = x[o + 6:o + 6 + deg]
            kv = x[o + 6 + deg:o + 6 + 2 * deg]
            kp_i, kv_i = x[o + 6 + 2 * deg], x[o + 7 + 2 * deg]
            b = 1.0 if self.pinned[i] else 0.0
            dp, dv = -kp_i * b * ca.sign(p[i] - ref[0:3]), -kv_i * b * ca.sign(v[i] - ref[3:6])
            dkp, dkv = [], []
            for m, (j, a) in enumerate(nbrs):
                dp -= kp[m] * a * ca.sign(p[i] - p[j])
                dv -= kv[m] * a * ca.sign(v[i] - v[j])
                dkp.append(self.gain * ca.norm_1(p[i] - p[j]))
                dkv.append(self.gain * ca.norm_1(v[i] - v[j]))
            x_dot += [dp, dv, *dkp, *dkv,
                      b * self.gain * ca.norm_1(p[i] - ref[0:3]),
                      b * self.gain * ca.norm_1(v[i] - ref[3:6])]
            estimates.append(ca.vertcat(p[i], v[i], dv))
        return ca.vertcat(*x_dot), estimates

    def edges(self):
        """The directed edges ``(i, j, a_ij)`` in state order: agent after
        agent, its neighbours in order."""
        return list(self.graph.directed_edges)

    @functools.cached_property
    def indices(self):
        """Where each part of the state is: ``p`` and ``v`` (3 n each, agent
        after agent), ``kp_edge`` and ``kv_edge`` (one per directed edge of
        `edges`), ``kp`` and ``kv`` (``k_i``, one per agent)."""
        offsets, _ = self._layout
        idx = {name: [] for name in ("p", "v", "kp_edge", "kv_edge", "kp", "kv")}
        for i, o in enumerate(offsets):
            deg = len(self.graph.neighbors(i))
            idx["p"] += range(o, o + 3)
            idx["v"] += range(o + 3, o + 6)
            idx["kp_edge"] += range(o + 6, o + 6 + deg)
            idx["kv_edge"] += range(o + 6 + deg, o + 6 + 2 * deg)
            idx["kp"].append(o + 6 + 2 * deg)
            idx["kv"].append(o + 7 + 2 * deg)
        return idx

    def mapped_rhs(self, x, ref):
        """`rhs` on MX, as a per-edge and a per-pinned-agent Function under
        ``map`` with the sums gathered by a sparse product: generated code
        whose size does not grow with the fleet.

        The same arithmetic as `rhs`, every sum in the same order (the pinned
        term, then the edges in order), so the same values; only the sign of
        a zero may differ (``0 + (-0)`` is ``+0``, where `rhs` folds the
        zero away).

        Parameters
        ----------
        x : casadi MX, shape (state_size,)
        ref : casadi MX, shape (9,)

        Returns
        -------
        x_dot : casadi MX, shape (state_size,)
        estimates : casadi MX, shape (9, n)
        """
        n, idx, edges = self.graph.n, self.indices, self.edges()
        P, V = ca.reshape(x[idx["p"]], 3, n), ca.reshape(x[idx["v"]], 3, n)
        pinned = [i for i in range(n) if self.pinned[i]]
        src, dst = [i for i, _, _ in edges], [j for _, j, _ in edges]
        terms = []
        if pinned:
            tp, tv, dkp_pin, dkv_pin = self._pinned_term().map(len(pinned), "serial")(
                P[:, pinned], V[:, pinned], x[[idx["kp"][i] for i in pinned]].T,
                x[[idx["kv"][i] for i in pinned]].T, ref)
            terms.append((tp, tv))
        if edges:
            ep, ev, dkp_edge, dkv_edge = self._edge_term().map(len(edges), "serial")(
                P[:, src], P[:, dst], V[:, src], V[:, dst], x[idx["kp_edge"]].T, x[idx["kv_edge"]].T,
                ca.DM([[a for _, _, a in edges]]))
            terms.append((ep, ev))
        # column i of the gather sums agent i's pinned term, then its edges in order
        rows = list(range(len(pinned))) + [len(pinned) + e for e in range(len(edges))]
        gather = ca.DM(ca.Sparsity.triplet(len(rows), n, rows, pinned + src), 1.0)
        dP = ca.mtimes(ca.horzcat(*[t[0] for t in terms]), gather)
        dV = ca.mtimes(ca.horzcat(*[t[1] for t in terms]), gather)
        x_dot = ca.MX(self.state_size, 1)
        x_dot[idx["p"]] = ca.vec(dP)
        x_dot[idx["v"]] = ca.vec(dV)
        if edges:
            x_dot[idx["kp_edge"]] = dkp_edge.T
            x_dot[idx["kv_edge"]] = dkv_edge.T
        if pinned:
            x_dot[[idx["kp"][i] for i in pinned]] = dkp_pin.T
            x_dot[[idx["kv"][i] for i in pinned]] = dkv_pin.T
        return x_dot, ca.vertcat(P, V, dV)

    def _pinned_term(self):
        """``(p_i, v_i, k_i^p, k_i^v, ref) -> (-k_i^p sign(p_i - eta1d), -k_i^v sign(v_i - eta1d_dot),
        k_i^p', k_i^v')`` of a pinned agent (b_i = 1)."""
        p, v, r = ca.SX.sym("p", 3), ca.SX.sym("v", 3), ca.SX.sym("ref", 9)
        kp, kv = ca.SX.sym("kp"), ca.SX.sym("kv")
        return ca.Function("observer_pinned", [p, v, kp, kv, r],
                           [-kp * ca.sign(p - r[0:3]), -kv * ca.sign(v - r[3:6]),
                            self.gain * ca.norm_1(p - r[0:3]), self.gain * ca.norm_1(v - r[3:6])])

    def _edge_term(self):
        """``(p_i, p_j, v_i, v_j, k_ij^p, k_ij^v, a_ij) -> (-k_ij^p a_ij sign(p_i - p_j),
        -k_ij^v a_ij sign(v_i - v_j), k_ij^p', k_ij^v')`` of one directed edge."""
        pi, pj, vi, vj = (ca.SX.sym(s, 3) for s in ("pi", "pj", "vi", "vj"))
        kp, kv, a = ca.SX.sym("kp"), ca.SX.sym("kv"), ca.SX.sym("a")
        return ca.Function("observer_edge", [pi, pj, vi, vj, kp, kv, a],
                           [-(kp * a * ca.sign(pi - pj)), -(kv * a * ca.sign(vi - vj)),
                            self.gain * ca.norm_1(pi - pj), self.gain * ca.norm_1(vi - vj)])

    @functools.cached_property
    def function(self):
        """``ca.Function`` ``observers(x, ref) -> (x_dot, estimates)``;
        ``estimates`` is 9 x n (column ``i`` for agent ``i``)."""
        x, ref = ca.SX.sym("x", self.state_size), ca.SX.sym("ref", 9)
        x_dot, est = self.rhs(x, ref)
        return ca.Function("observers", [x, ref], [x_dot, ca.horzcat(*est)],
                           ["x", "ref"], ["x_dot", "estimates"])
