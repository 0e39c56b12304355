"""Section 2.3 / SPEC section 5: Laplacian spectra against closed forms."""

import numpy as np
import pytest

from auvsym.errors import GraphError
from auvsym.graph import Graph

NS = [3, 4, 7, 12]


def path(n):
    return Graph.from_edges(n, [(k, k + 1) for k in range(n - 1)])


def star(n):
    return Graph.from_edges(n, [(0, k) for k in range(1, n)])


def ring(n):
    return Graph.from_edges(n, [(k, (k + 1) % n) for k in range(n)])


def complete(n):
    return Graph.from_edges(n, [(i, j) for i in range(n) for j in range(i + 1, n)])


CLOSED_FORMS = {
    path: lambda n: 2 - 2 * np.cos(np.pi * np.arange(n) / n),
    star: lambda n: np.r_[0, np.ones(n - 2), n],
    ring: lambda n: 2 - 2 * np.cos(2 * np.pi * np.arange(n) / n),
    complete: lambda n: np.r_[0, n * np.ones(n - 1)],
}


@pytest.mark.parametrize("n", NS)
@pytest.mark.parametrize("family", list(CLOSED_FORMS), ids=lambda f: f.__name__)
def test_spectrum_matches_closed_form(family, n):
    g = family(n)
    expected = np.sort(CLOSED_FORMS[family](n))
    np.testing.assert_allclose(g.eigenvalues, expected, atol=1e-12)
    assert g.lambda_2 == pytest.approx(expected[1], abs=1e-12)
    assert g.lambda_max == pytest.approx(expected[-1], abs=1e-12)


@pytest.mark.parametrize("n", NS)
def test_laplacian_identities(n):
    g = ring(n)
    A = g.adjacency
    np.testing.assert_allclose(g.laplacian, np.diag(A.sum(1)) - A, atol=1e-15)
    np.testing.assert_allclose(g.laplacian @ np.ones(n), 0, atol=1e-14)
    # nonzero spectrum of the edge Laplacian B^T B equals that of L
    ev_e = np.sort(np.linalg.eigvalsh(g.edge_laplacian))
    np.testing.assert_allclose(ev_e[ev_e > 1e-9], g.eigenvalues[1:], atol=1e-12)


def test_weights_scale_spectrum():
    g = Graph.from_edges(4, [(0, 1), (1, 2), (2, 3)], [2.5] * 3)
    np.testing.assert_allclose(g.eigenvalues, 2.5 * path(4).eigenvalues, atol=1e-12)


def test_paper_graph():
    g = Graph.from_edges(3, [(0, 1), (0, 2)])
    np.testing.assert_array_equal(g.laplacian, [[2, -1, -1], [-1, 1, 0], [-1, 0, 1]])
    np.testing.assert_array_equal(g.incidence, [[1, 1], [-1, 0], [0, -1]])  # the paper's D^T
    assert (g.lambda_2, g.lambda_max) == pytest.approx((1.0, 3.0))


@pytest.mark.parametrize("edges,weights,match", [
    ([(0, 1), (2, 3)], None, "not connected"),
    ([(0, 1)], None, "not connected"),
    ([(0, 0), (0, 1), (1, 2), (2, 3)], None, "self-loop"),
    ([(0, 1), (1, 0), (1, 2), (2, 3)], None, "twice"),
    ([(0, 1), (1, 2), (2, 4)], None, "outside"),
    ([(0, 1), (1, 2), (2, 3)], [1, 0, 1], "positive"),
])
def test_invalid_graphs_rejected(edges, weights, match):
    with pytest.raises(GraphError, match=match):
        Graph.from_edges(4, edges, weights)
