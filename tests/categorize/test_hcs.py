"""Modified HCS (Algorithms 6, 7) on planted graphs; min cut against networkx."""

import itertools

import numpy as np
import pytest
import torch

from graspnet_affordance.categorize import edge_connectivity, edge_cut, modified_hcs


def cliques(sizes, strong=0.9, weak=0.1, links=(), rng=None):
    """Block graph: cliques of strong edges plus the given weak links (i, j)."""
    n = sum(sizes)
    w = np.zeros((n, n))
    start = 0
    for s in sizes:
        block = strong if rng is None else rng.uniform(0.7, 1.0, (s, s))
        w[start : start + s, start : start + s] = block
        start += s
    for i, j in links:
        w[i, j] = weak if rng is None else rng.uniform(0.05, 0.3)
    w = np.maximum(w, w.T)
    np.fill_diagonal(w, 0.0)
    return w


@pytest.mark.parametrize("seed", range(5))
def test_cliques_joined_by_weak_edges_are_separated(seed):
    rng = np.random.default_rng(seed)
    sizes = [5, 4, 6, 3]
    truth = np.repeat(np.arange(4), sizes)
    offsets = np.cumsum([0] + sizes)
    # Two weak links between every pair of consecutive cliques: not a clique's worth.
    links = [(int(offsets[a] + k), int(offsets[a + 1] + k)) for a in range(3) for k in range(2)]
    w = cliques(sizes, links=links, rng=rng)
    perm = rng.permutation(len(truth))
    result = modified_hcs(torch.tensor(w[np.ix_(perm, perm)]), threshold=0.0)
    found = result.labels
    # Same partition as the planted one, up to label names.
    same = found[:, None] == found[None, :]
    np.testing.assert_array_equal(same, truth[perm][:, None] == truth[perm][None, :])
    assert result.history[0].event == "initial" and result.history[-1].event == "final"
    assert sum(step.event == "cut" for step in result.history) >= 3


def test_threshold_drops_edges_below_it():
    w = cliques([3, 3], weak=0.4, links=[(0, 3), (1, 4), (2, 5)])
    # With the 0.4 links as edges the 6-node graph has min degree 3 = n/2: not highly connected.
    assert len(set(modified_hcs(w, threshold=0.5).labels)) == 2
    assert len(set(modified_hcs(w, threshold=0.0).labels)) == 2


def test_cut_that_isolates_a_node_is_undone():
    # A 4-clique and a pendant node hanging on one weak edge: EDGECUT would isolate
    # the pendant, so the whole component is kept as one cluster (Algorithm 6).
    w = cliques([4, 1], links=[(0, 4)])
    result = modified_hcs(w)
    assert len(set(result.labels)) == 1
    assert [s.event for s in result.history] == ["initial", "restored", "final"]
    # The restored component keeps its edges.
    assert len(result.history[-1].edges) == 7


def test_pair_and_singletons():
    w = np.zeros((3, 3))
    w[0, 1] = w[1, 0] = 1.0
    labels = modified_hcs(w).labels
    assert labels[0] == labels[1] != labels[2]
    np.testing.assert_array_equal(modified_hcs(np.zeros((4, 4))).labels, np.arange(4))


def brute_edge_cut(w, nodes):
    """Algorithm 7 literally: remove the lowest edge (ties by (i, j)) until disconnected."""
    adj = w > 0
    edges = sorted((w[i, j], i, j) for i, j in itertools.combinations(nodes, 2) if adj[i, j])
    for _, i, j in edges:
        adj[i, j] = adj[j, i] = False
        nx = pytest.importorskip("networkx")
        g = nx.Graph()
        g.add_nodes_from(nodes)
        g.add_edges_from((a, b) for a, b in itertools.combinations(nodes, 2) if adj[a, b])
        if not nx.is_connected(g):
            return adj


@pytest.mark.parametrize("seed", range(8))
def test_edge_cut_matches_literal_algorithm_including_ties(seed):
    rng = np.random.default_rng(seed)
    n = 9
    w = np.triu(rng.integers(1, 4, (n, n)).astype(float) * (rng.random((n, n)) < 0.6), 1)  # many ties
    w = w + w.T
    # Make it connected with a heavy path.
    for i in range(n - 1):
        w[i, i + 1] = w[i + 1, i] = max(w[i, i + 1], 1.0)
    nodes = np.arange(n)
    expect = brute_edge_cut(w, list(nodes))
    got, parts = edge_cut(w > 0, w, nodes)
    np.testing.assert_array_equal(got, expect)
    assert len(parts) == 2 and sorted(np.concatenate(parts)) == list(nodes)


def test_ties_are_deterministic():
    w = cliques([3, 3], strong=1.0, weak=1.0, links=[(0, 3)])  # every weight equal
    a = modified_hcs(w)
    b = modified_hcs(w.copy())
    np.testing.assert_array_equal(a.labels, b.labels)
    assert [len(s.edges) for s in a.history] == [len(s.edges) for s in b.history]


@pytest.mark.parametrize("seed", range(10))
def test_edge_connectivity_matches_networkx(seed):
    nx = pytest.importorskip("networkx")
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 14))
    a = np.triu(rng.random((n, n)) < rng.uniform(0.3, 0.9), 1)
    a = a | a.T
    g = nx.from_numpy_array(a.astype(int))
    assert edge_connectivity(a) == nx.edge_connectivity(g)


def test_bad_input_raises():
    with pytest.raises(ValueError, match="square"):
        modified_hcs(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="symmetric"):
        modified_hcs(np.array([[0.0, 1.0], [0.0, 0.0]]))
