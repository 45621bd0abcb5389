"""Modified Highly Connected Subgraphs clustering (§5.3, Algorithms 6 and 7).

Hartuv and Shamir (2000) split a graph recursively along minimum cuts until
every part is highly connected: edge connectivity ``k > n / 2``. The seed's
modification for weighted similarity graphs replaces the minimum cut by
EDGECUT, which removes the lowest-weight edges until the component falls
apart, and keeps a component whole (undoing the cut) when the cut would
isolate a single object: every category has more than one object.

Plain numpy: the graphs have at most a few hundred nodes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["HCSResult", "HCSStep", "attach_singletons", "edge_connectivity", "edge_cut", "modified_hcs"]


@dataclass
class HCSStep:
    """A snapshot of the whole graph during the recursion (for Fig. 6.11 to 6.14).

    Attributes:
        event: "initial", "cut" (an EDGECUT accepted), "restored" (a cut undone
            because it isolated a node) or "final".
        edges: (E, 2) int node pairs i < j of the edges present after the event.
        component: (m,) nodes of the component the event acted on (all nodes
            for "initial" and "final").
    """

    event: str
    edges: np.ndarray
    component: np.ndarray


@dataclass
class HCSResult:
    """Output of ``modified_hcs``.

    Attributes:
        labels: (n,) int cluster labels, numbered in order of each cluster's
            smallest node index.
        history: the graph before, during (one step per EDGECUT) and after.
    """

    labels: np.ndarray
    history: list[HCSStep] = field(default_factory=list)


def _as_weights(weights) -> np.ndarray:
    w = weights.detach().cpu().numpy() if hasattr(weights, "detach") else np.asarray(weights)
    w = w.astype(np.float64)
    if w.ndim != 2 or w.shape[0] != w.shape[1]:
        raise ValueError(f"weights: expected a square (n, n) matrix, got shape {w.shape}")
    if np.isnan(w).any():
        raise ValueError("weights: contains NaN")
    if not np.allclose(w, w.T, equal_nan=False, rtol=1e-6, atol=1e-9):
        raise ValueError("weights: expected a symmetric matrix")
    return w


def _components(adj: np.ndarray, nodes: np.ndarray) -> list[np.ndarray]:
    """Connected components of the subgraph on ``nodes`` (sorted), each a sorted array."""
    sub = adj[np.ix_(nodes, nodes)]
    seen = np.zeros(len(nodes), dtype=bool)
    out = []
    for start in range(len(nodes)):
        if seen[start]:
            continue
        frontier = np.zeros(len(nodes), dtype=bool)
        frontier[start] = seen[start] = True
        members = frontier.copy()
        while frontier.any():
            frontier = sub[frontier].any(0) & ~seen
            seen |= frontier
            members |= frontier
        out.append(nodes[members])
    return out


def edge_connectivity(adj: np.ndarray) -> int:
    """Edge connectivity of an unweighted graph by Stoer and Wagner's minimum cut.

    Args:
        adj: (n, n) bool symmetric adjacency (diagonal ignored).
    Returns:
        the smallest number of edges whose removal disconnects the graph
        (0 if it is disconnected; 0 for n < 2 by convention).
    """
    a = np.asarray(adj, dtype=np.float64).copy()
    n = a.shape[0]
    if n < 2:
        return 0
    np.fill_diagonal(a, 0.0)
    alive = np.ones(n, dtype=bool)
    best = np.inf
    for _ in range(n - 1):
        # One phase: maximum-adjacency order; the last node's cut is a candidate.
        idx = np.flatnonzero(alive)
        attach = np.zeros(n)
        added = np.zeros(n, dtype=bool)
        prev = last = idx[0]
        added[last] = True
        attach += a[last]
        for _ in range(len(idx) - 1):
            cand = np.where(alive & ~added, attach, -np.inf)
            prev, last = last, int(np.argmax(cand))
            added[last] = True
            attach += a[last]
        best = min(best, a[last, alive].sum())
        # Merge the last two nodes of the phase.
        a[prev] += a[last]
        a[:, prev] += a[:, last]
        a[prev, prev] = 0.0
        alive[last] = False
        a[last] = 0.0
        a[:, last] = 0.0
    return int(round(best))


def _highly_connected(adj: np.ndarray, nodes: np.ndarray) -> bool:
    n = len(nodes)
    if n < 2:
        return True
    sub = adj[np.ix_(nodes, nodes)]
    # k <= min degree, so a low degree settles it without a min-cut computation.
    if sub.sum(1).min() <= n / 2:
        return False
    return edge_connectivity(sub) > n / 2


def edge_cut(adj: np.ndarray, weights: np.ndarray, nodes: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """EDGECUT (Algorithm 7) on the connected subgraph on ``nodes``.

    Removes edges in order of increasing weight (ties: by (i, j) index, so the
    result is deterministic) until the subgraph is disconnected. Rather than
    testing connectivity after every removal, the edges are added back in the
    reverse order with a union-find: the edge that first connects everything
    is the last one EDGECUT removes, and every edge after it stays.

    Args:
        adj: (n, n) bool adjacency of the whole graph.
        weights: (n, n) edge weights.
        nodes: (m,) sorted node indices of a connected component.
    Returns:
        (new adjacency of the whole graph, the two resulting components).
    """
    iu, ju = np.triu_indices(len(nodes), k=1)
    gi, gj = nodes[iu], nodes[ju]
    present = adj[gi, gj]
    gi, gj = gi[present], gj[present]
    order = np.lexsort((gj, gi, weights[gi, gj]))  # removal order: weight, then i, then j
    parent = {int(v): int(v) for v in nodes}

    def find(v: int) -> int:
        while parent[v] != v:
            parent[v] = parent[parent[v]]
            v = parent[v]
        return v

    groups = len(nodes)
    last = len(order)
    for pos in range(len(order) - 1, -1, -1):
        e = order[pos]
        a, b = find(int(gi[e])), find(int(gj[e]))
        if a != b:
            parent[a] = b
            groups -= 1
            if groups == 1:
                last = pos
                break
    new = adj.copy()
    removed = order[: last + 1]
    new[gi[removed], gj[removed]] = False
    new[gj[removed], gi[removed]] = False
    return new, _components(new, nodes)


def _edge_list(adj: np.ndarray) -> np.ndarray:
    i, j = np.nonzero(np.triu(adj, k=1))
    return np.stack((i, j), axis=1)


def modified_hcs(weights, threshold: float = 0.0) -> HCSResult:
    """Cluster objects with the modified HCS algorithm (Algorithm 6).

    The graph has an edge between i != j when ``weights[i, j] > threshold``.
    Each connected component that is not highly connected is cut by EDGECUT;
    if the cut isolates a single node the cut is undone and the component is
    returned as one cluster, otherwise both parts are clustered recursively.
    Edges removed by an accepted cut stay removed (as in the seed, Fig. 6.14).

    Args:
        weights: (n, n) symmetric weighted adjacency (numpy array or torch
            tensor), e.g. ``weighted_adjacency(s)``; the diagonal is ignored.
        threshold: edges are the entries strictly above it.
    Returns:
        HCSResult with labels (n,) and the graph history.
    """
    w = _as_weights(weights)
    n = w.shape[0]
    adj = w > threshold
    np.fill_diagonal(adj, False)
    all_nodes = np.arange(n)
    history = [HCSStep("initial", _edge_list(adj), all_nodes)]
    clusters: list[np.ndarray] = []

    def recurse(nodes: np.ndarray) -> None:
        nonlocal adj
        for comp in _components(adj, nodes):
            if _highly_connected(adj, comp):
                clusters.append(comp)
                continue
            cut_adj, parts = edge_cut(adj, w, comp)
            if min(len(part) for part in parts) == 1:
                history.append(HCSStep("restored", _edge_list(adj), comp))
                clusters.append(comp)
                continue
            adj = cut_adj
            history.append(HCSStep("cut", _edge_list(adj), comp))
            for part in parts:
                recurse(part)

    recurse(all_nodes)
    labels = np.empty(n, dtype=np.int64)
    for label, members in enumerate(sorted(clusters, key=lambda c: int(c.min()))):
        labels[members] = label
    history.append(HCSStep("final", _edge_list(adj), all_nodes))
    return HCSResult(labels, history)


def attach_singletons(labels, one_way) -> tuple[np.ndarray, np.ndarray]:
    """Every category has more than one object: an object HCS leaves alone joins the cluster it relates to
    one way.

    Modified HCS never cuts a single object off a component (Algorithm 7), so a singleton of its result is
    an object without any edge. Edges need both directions of a pair (Eq. 5.2); an object that differs
    from the rest of its category by one grasp type (skipped there, or shown on it alone) is explained one
    way only, by every other member's model or explaining every other member's data. Such an object joins
    the cluster (of two or more objects) with which it has a one-way edge, either direction, to more than
    half the members (HCS's own bar, k > n / 2); of several such clusters, the one with the highest mean
    one-way weight max(w_ij, w_ji) over its members (ties: the lowest label). Singletons are attached to
    the clusters of ``labels`` all at once (one never joins another singleton, nor a cluster another
    singleton joined). Two or more objects that share a difference form a cluster of their own: the data
    cannot tell them from a nested category.

    Args:
        labels: (n,) int cluster labels (``modified_hcs``).
        one_way: (n, n) weights of the single directions (``one_way_weights``), > 0 where the direction
            (model i, data j) alone would make an edge.
    Returns:
        labels: (n,) int, renumbered in order of each cluster's smallest node index, as ``modified_hcs``.
        attached: (n,) bool, the objects that joined a cluster.
    """
    labels = np.asarray(labels)
    w = one_way.detach().cpu().numpy() if hasattr(one_way, "detach") else np.asarray(one_way, dtype=np.float64)
    n = len(labels)
    if w.shape != (n, n):
        raise ValueError(f"one_way: expected shape ({n}, {n}), got {w.shape}")
    sizes = np.bincount(labels, minlength=int(labels.max()) + 1)
    either = np.maximum(w, w.T)  # (n, n) one-way weight of the pair, either direction
    out = labels.copy()
    attached = np.zeros(n, dtype=bool)
    for j in np.flatnonzero(sizes[labels] == 1):
        best, best_score = None, -np.inf
        for c in np.flatnonzero(sizes >= 2):
            members = np.flatnonzero(labels == c)
            support = int((either[j, members] > 0).sum())
            score = float(either[j, members].mean())
            if 2 * support > len(members) and score > best_score:
                best, best_score = c, score
        if best is not None:
            out[j], attached[j] = best, True
    _, first = np.unique(out, return_index=True)
    order = np.argsort(first)  # clusters by smallest node index
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return rank[np.searchsorted(np.unique(out), out)], attached
