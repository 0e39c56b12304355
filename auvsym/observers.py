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

    @functools.cached_property
    def function(self):
        """``ca.Function`` ``observers(x, ref) -> (x_dot, estimates)``;
        ``estimates`` is 9 x n (column ``i`` for agent ``i``)."""
        x, ref = ca.SX.sym("x", self.state_size), ca.SX.sym("ref", 9)
        x_dot, est = self.rhs(x, ref)
        return ca.Function("observers", [x, ref], [x_dot, ca.horzcat(*est)],
                           ["x", "ref"], ["x_dot", "estimates"])
