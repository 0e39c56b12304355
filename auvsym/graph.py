"""Communication graph of the fleet (section 2.3 of the paper, SPEC section 5).

Undirected, connected, weighted (``a_ij = a_ji > 0``). The paper's ``D^T`` is
the oriented incidence matrix ``B`` here (one column per edge, entries
``+-sqrt(a_ij)``), so that ``L = B B^T`` and ``e_cc = (B^T kron I3) e1``.
"""

import dataclasses
import functools

import numpy as np

from .errors import GraphError

__all__ = ["Graph"]


@dataclasses.dataclass(frozen=True)
class Graph:
    """An undirected weighted graph on agents ``0 .. n-1``.

    Parameters
    ----------
    n : int
        Number of agents.
    edges : tuple of (int, int)
        0-based endpoints; each undirected edge once, oriented ``i -> j``.
    weights : tuple of float
        ``a_ij > 0`` per edge.

    Raises
    ------
    GraphError
        Self-loops, duplicate edges, endpoints out of range, non-positive
        weights, or a graph that is not connected.
    """

    n: int
    edges: tuple
    weights: tuple

    def __post_init__(self):
        if len(self.weights) != len(self.edges):
            raise GraphError(f"{len(self.edges)} edges but {len(self.weights)} weights")
        seen = set()
        for (i, j), w in zip(self.edges, self.weights):
            if not (0 <= i < self.n and 0 <= j < self.n):
                raise GraphError(f"edge ({i + 1}, {j + 1}) names an agent outside 1..{self.n}")
            if i == j:
                raise GraphError(f"edge ({i + 1}, {j + 1}) is a self-loop")
            key = (min(i, j), max(i, j))
            if key in seen:
                raise GraphError(f"edge ({i + 1}, {j + 1}) is given twice")
            seen.add(key)
            if not (np.isfinite(w) and w > 0):
                raise GraphError(f"edge ({i + 1}, {j + 1}) has weight {w!r}; weights must be positive")
        labels = _components(self.n, self.edges)
        count = len(set(labels))
        if count > 1:
            cut = [k + 1 for k in range(self.n) if labels[k] != labels[0]]
            raise GraphError(f"graph is not connected ({count} components; "
                             f"agents {cut} are not reachable from agent 1)")

    @classmethod
    def from_edges(cls, n, edges, weights=None):
        """Build from 0-based ``edges`` and optional ``weights`` (default 1)."""
        edges = tuple((int(i), int(j)) for i, j in edges)
        weights = tuple(float(w) for w in (weights if weights is not None else [1.0] * len(edges)))
        return cls(n, edges, weights)

    @functools.cached_property
    def adjacency(self):
        """Weighted adjacency ``A = [a_ij]``, shape (n, n)."""
        A = np.zeros((self.n, self.n))
        for (i, j), w in zip(self.edges, self.weights):
            A[i, j] = A[j, i] = w
        return A

    @functools.cached_property
    def incidence(self):
        """Oriented incidence ``B`` (the paper's ``D^T``), shape (n, m)."""
        B = np.zeros((self.n, len(self.edges)))
        for k, ((i, j), w) in enumerate(zip(self.edges, self.weights)):
            B[i, k], B[j, k] = np.sqrt(w), -np.sqrt(w)
        return B

    @functools.cached_property
    def laplacian(self):
        """``L = B B^T = diag(A 1) - A``, shape (n, n)."""
        return self.incidence @ self.incidence.T

    @functools.cached_property
    def edge_laplacian(self):
        """``L_e = B^T B``, shape (m, m); its nonzero spectrum is that of ``L``."""
        return self.incidence.T @ self.incidence

    @functools.cached_property
    def eigenvalues(self):
        """Eigenvalues of ``L`` in increasing order, shape (n,)."""
        return np.linalg.eigvalsh(self.laplacian)

    @property
    def lambda_2(self):
        """Algebraic connectivity (second-smallest eigenvalue of ``L``)."""
        return float(self.eigenvalues[1]) if self.n > 1 else 0.0

    @property
    def lambda_max(self):
        """Largest eigenvalue of ``L``."""
        return float(self.eigenvalues[-1])

    @functools.cached_property
    def directed_edges(self):
        """Every directed edge ``(i, j, a_ij)``, agent i receiving from its
        neighbour j: agent after agent, its neighbours in `neighbors` order
        (the order of the consensus terms, the links and the observers' state)."""
        return tuple((i, j, a) for i in range(self.n) for j, a in self.neighbors(i))

    def neighbors(self, i):
        """Neighbours of agent ``i`` as ``[(j, a_ij), ...]`` in edge order."""
        out = []
        for (a, b), w in zip(self.edges, self.weights):
            if a == i:
                out.append((b, w))
            elif b == i:
                out.append((a, w))
        return out


def _components(n, edges):
    """The connected component of each agent (the smallest agent index in it),
    by union-find with path halving: O(m alpha(n)), and no SciPy import on
    the path of every command (SciPy's import is a visible part of a short
    `auvsym simulate`)."""
    parent = list(range(n))

    def root(k):
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    for i, j in edges:
        a, b = root(i), root(j)
        if a != b:
            parent[max(a, b)] = min(a, b)
    return [root(k) for k in range(n)]
