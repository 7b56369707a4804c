r"""Collision-free grid paths that keep a required depth in a safe set (step 1 of a bridge).

Problem solved
--------------
[`stlqp.plan.bridging.plan_bridge`][stlqp.plan.bridging.plan_bridge] needs a polyline from a start point
to a goal point along which the depth ``-h_safe`` of the safe set stays at
least a required value ``D``, and the largest ``D`` for which one exists
(the *bottleneck* depth).

Key idea
--------
A grid over the search box is evaluated once. Every node and every edge
between grid neighbours stores a *key*: the largest ``D`` it passes, or
``inf`` where it meets the relaxed requirement ``min(d_a + |p - a|/2,
d_b + |p - b|/2)`` near a shallow start ``a`` or goal ``b``. The graph for
any ``D`` is then a filter on the keys: Dijkstra's algorithm gives the
shortest path, a greedy shortcut straightens it, and bisection on
connectivity gives the bottleneck depth. No random numbers are used.

The construction and its limits are in ``docs/bridging.md`` (step 1); see
docs/method.md (Bridging).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stlqp.core.grid import grid_edges
from stlqp.sets.base import Set

__all__ = ["RELAX_SLOPE", "SearchGrid", "relaxed_depth", "safe_depth"]

#: Slope of the relaxed depth requirement near a shallow start or goal point
#: (``docs/bridging.md``, step 1).
RELAX_SLOPE = 0.5

#: Interior samples per grid edge when checking its depth.
_EDGE_SAMPLES = 3

#: Grid edges whose samples are evaluated in one batch (bounds the memory used).
_EDGE_BATCH = 50_000

#: Largest number of grid nodes the start or the goal is joined to.
_ENDPOINT_LINKS = 64

#: Tolerance of the depth comparisons (a node or edge exactly at the required depth is usable).
_TOL = 1e-12


def safe_depth(safe: Set, x: NDArray[np.float64]) -> NDArray[np.float64]:
    """Depth ``-h_safe(x)`` of points in the safe set.

    Parameters
    ----------
    safe : Set
        The safe region.
    x : ndarray, shape (..., n)
        Points.

    Returns
    -------
    ndarray, shape (...)
        ``-h(x)``; a lower bound of the distance to the boundary when ``h`` is
        distance-like (docs/method.md, Conventions).
    """
    return -np.asarray(safe.value(x), dtype=float)


def relaxed_depth(
    pts: NDArray[np.float64],
    start: NDArray[np.float64],
    start_depth: float,
    goal: NDArray[np.float64],
    goal_depth: float,
) -> NDArray[np.float64]:
    """Relaxed depth requirement ``min(d_a + |p - a|/2, d_b + |p - b|/2)`` (``docs/bridging.md``, step 1).

    Parameters
    ----------
    pts : ndarray, shape (..., n)
        Points ``p``.
    start, goal : ndarray, shape (n,)
        The path's ends ``a`` and ``b``.
    start_depth, goal_depth : float
        Their depths ``d_a`` and ``d_b`` in the safe set.

    Returns
    -------
    ndarray, shape (...)
    """
    ds = start_depth + RELAX_SLOPE * np.linalg.norm(pts - start, axis=-1)
    dg = goal_depth + RELAX_SLOPE * np.linalg.norm(pts - goal, axis=-1)
    return np.minimum(ds, dg)


def _key(depth: NDArray[np.float64], relaxed: NDArray[np.float64]) -> NDArray[np.float64]:
    """Largest required depth a point passes: ``inf`` where it meets the relaxed requirement, else its depth."""
    return np.where(depth >= relaxed - _TOL, np.inf, depth)


def _edge_keys(
    safe: Set,
    nodes: NDArray[np.float64],
    node_key: NDArray[np.float64],
    edges: NDArray[np.int64],
    ends: tuple[NDArray[np.float64], float, NDArray[np.float64], float],
) -> NDArray[np.float64]:
    """Key of each edge: the smallest key of its two nodes and of ``_EDGE_SAMPLES`` interior samples."""
    dim = nodes.shape[1]
    t = (np.arange(1, _EDGE_SAMPLES + 1) / (_EDGE_SAMPLES + 1))[None, :, None]
    edge_key = np.minimum(node_key[edges[:, 0]], node_key[edges[:, 1]])
    for chunk in range(0, edges.shape[0], _EDGE_BATCH):
        e = edges[chunk : chunk + _EDGE_BATCH]
        a = nodes[e[:, 0]][:, None, :]
        samples = a + t * (nodes[e[:, 1]][:, None, :] - a)
        depth = safe_depth(safe, samples.reshape(-1, dim)).reshape(samples.shape[:2])
        key = _key(depth, relaxed_depth(samples, *ends)).min(axis=1)
        edge_key[chunk : chunk + _EDGE_BATCH] = np.minimum(edge_key[chunk : chunk + _EDGE_BATCH], key)
    return edge_key


@dataclass(frozen=True)
class SearchGrid:
    """The evaluated grid of a safe set, with the keys that define its graph at any required depth.

    Attributes
    ----------
    safe : Set
        The safe region.
    nodes : ndarray, shape (N, n)
        Grid points.
    node_depth : ndarray, shape (N,)
        ``-h_safe`` at the nodes.
    node_key : ndarray, shape (N,)
        A node is usable at required depth ``D`` iff ``node_key >= D`` (``inf``: relaxed near start or goal).
    spacing : float
        Largest grid spacing.
    edges : ndarray, shape (E, 2)
        Index pairs of grid neighbours.
    edge_key : ndarray, shape (E,)
        An edge is usable at required depth ``D`` iff ``edge_key >= D``.
    start, goal : ndarray, shape (n,)
        The path's ends (graph nodes ``N`` and ``N + 1``).
    start_depth, goal_depth : float
        Their depths in the safe set.
    """

    safe: Set
    nodes: NDArray[np.float64]
    node_depth: NDArray[np.float64]
    node_key: NDArray[np.float64]
    spacing: float
    edges: NDArray[np.int64]
    edge_key: NDArray[np.float64]
    start: NDArray[np.float64]
    start_depth: float
    goal: NDArray[np.float64]
    goal_depth: float

    @classmethod
    def build(
        cls,
        safe: Set,
        nodes: NDArray[np.float64],
        node_depth: NDArray[np.float64],
        spacing: float,
        shape: tuple[int, ...],
        ends: tuple[NDArray[np.float64], float, NDArray[np.float64], float],
        clearance: float,
    ) -> SearchGrid:
        """Keys of the nodes and of the edges between nodes at least ``min(clearance, d_a, d_b)`` deep.

        Parameters
        ----------
        safe : Set
            The safe region.
        nodes, node_depth, spacing, shape
            The grid ([`grid_points`][stlqp.core.grid.grid_points]) and ``-h_safe`` at its nodes.
        ends : (ndarray, float, ndarray, float)
            ``(start, start_depth, goal, goal_depth)``.
        clearance : float
            Nodes shallower than ``min(clearance, start_depth, goal_depth)`` get no edges.

        Returns
        -------
        SearchGrid
        """
        start, start_depth, goal, goal_depth = ends
        node_key = _key(node_depth, relaxed_depth(nodes, *ends))
        edges = grid_edges(shape, node_depth >= min(clearance, start_depth, goal_depth))
        edge_key = _edge_keys(safe, nodes, node_key, edges, ends)
        return cls(safe, nodes, node_depth, node_key, spacing, edges, edge_key, start, start_depth, goal, goal_depth)

    def threshold(self, pts: NDArray[np.float64], required: float) -> NDArray[np.float64]:
        """Depth required at ``pts``: ``min(D, d_a + |p - a|/2, d_b + |p - b|/2)`` (``docs/bridging.md``, step 1)."""
        return np.minimum(required, relaxed_depth(pts, self.start, self.start_depth, self.goal, self.goal_depth))

    def segment_ok(self, a: NDArray[np.float64], b: NDArray[np.float64], required: float) -> bool:
        """Whether samples of ``[a, b]`` at half the grid spacing all meet the required depth."""
        return bool(self.segments_ok(a[None, :], b[None, :], required)[0])

    def segments_ok(self, a: NDArray[np.float64], b: NDArray[np.float64], required: float) -> NDArray[np.bool_]:
        """[`segment_ok`][stlqp.plan.gridsearch.SearchGrid.segment_ok] of the segments ``[a_i, b_i]`` (rows of
        ``a`` and ``b``), their samples evaluated in one call of the safe set (one call per segment costs
        the set's fixed overhead, a millisecond for a smoothed field of obstacles, each time)."""
        if not a.shape[0]:
            return np.zeros(0, dtype=bool)
        lengths = np.linalg.norm(b - a, axis=1)
        counts = np.maximum(2, np.ceil(lengths / (0.5 * self.spacing)).astype(np.int64) + 1)
        owner = np.repeat(np.arange(a.shape[0]), counts)
        first = np.concatenate([[0], np.cumsum(counts)[:-1]])
        t = ((np.arange(owner.size) - first[owner]) / (counts[owner] - 1))[:, None]  # linspace(0, 1, count) per segment
        pts = a[owner] + t * (b[owner] - a[owner])
        good = safe_depth(self.safe, pts) >= self.threshold(pts, required) - _TOL
        return np.logical_and.reduceat(good, first)

    def _endpoint_links(
        self, point: NDArray[np.float64], depth: float, pid: int, node_ok: NDArray[np.bool_], required: float
    ) -> tuple[list[NDArray], list[NDArray], list[NDArray]]:
        """Edges from the start or goal (graph node ``pid``) to the nearest usable nodes it sees."""
        dim = self.nodes.shape[1]
        radius = self.spacing * (math.sqrt(dim) + 1.0) + max(0.0, required - depth) / RELAX_SLOPE
        dist = np.linalg.norm(self.nodes - point, axis=1)
        near = np.nonzero(node_ok & (dist <= radius))[0]
        near = near[np.argsort(dist[near], kind="stable")][:_ENDPOINT_LINKS]
        if not near.size:
            return [], [], []
        seen = near[self.segments_ok(np.broadcast_to(point, (near.size, dim)), self.nodes[near], required)]
        return [np.full(seen.size, pid)], [seen], [np.maximum(dist[seen], 1e-12)]

    def graph(self, required: float):
        """Sparse graph of the usable nodes and edges at ``required`` depth; start and goal are the last two nodes."""
        from scipy.sparse import coo_matrix

        nodes = self.nodes
        n_nodes = nodes.shape[0]
        node_ok = self.node_key >= required - _TOL
        i, j = self.edges[:, 0], self.edges[:, 1]
        use = np.nonzero(self.edge_key >= required - _TOL)[0]
        rows = [i[use]]
        cols = [j[use]]
        weights = [np.linalg.norm(nodes[i[use]] - nodes[j[use]], axis=1)]
        for point, depth, pid in ((self.start, self.start_depth, n_nodes), (self.goal, self.goal_depth, n_nodes + 1)):
            more = self._endpoint_links(point, depth, pid, node_ok, required)
            for into, extra in zip((rows, cols, weights), more):
                into.extend(extra)
        if self.segment_ok(self.start, self.goal, required):
            rows.append(np.array([n_nodes]))
            cols.append(np.array([n_nodes + 1]))
            weights.append(np.array([max(float(np.linalg.norm(self.goal - self.start)), 1e-12)]))
        r = np.concatenate(rows)
        c = np.concatenate(cols)
        w = np.concatenate(weights)
        return coo_matrix((w, (r, c)), shape=(n_nodes + 2, n_nodes + 2)).tocsr()

    def connected(self, required: float) -> bool:
        """Whether the start and goal are joined in the graph at ``required`` depth."""
        from scipy.sparse.csgraph import connected_components

        _, labels = connected_components(self.graph(required), directed=False)
        return bool(labels[-1] == labels[-2])

    def bottleneck_depth(self, low: float, high: float, tol: float) -> float | None:
        """Largest required depth in ``[low, high]`` (to ``tol``, bisection) with a path; ``None``: none at ``low``."""
        if not self.connected(low):
            return None
        if self.connected(high):
            return high
        while high - low > tol:
            mid = 0.5 * (low + high)
            if self.connected(mid):
                low = mid
            else:
                high = mid
        return low

    def _route(self, required: float) -> NDArray[np.float64] | None:
        """Vertices of the shortest graph path from start to goal (Dijkstra), or ``None``."""
        from scipy.sparse.csgraph import dijkstra

        n_nodes = self.nodes.shape[0]
        s_id, g_id = n_nodes, n_nodes + 1
        dist, pred = dijkstra(self.graph(required), directed=False, indices=s_id, return_predecessors=True)
        if not np.isfinite(dist[g_id]):
            return None
        order = [g_id]
        while order[-1] != s_id:
            order.append(int(pred[order[-1]]))
        order.reverse()
        return np.concatenate([self.nodes, self.start[None, :], self.goal[None, :]])[order]

    def _shortcut(self, raw: NDArray[np.float64], required: float) -> NDArray[np.float64]:
        """Greedy shortcut: from each kept vertex jump to the farthest later vertex it sees."""
        out = [raw[0]]
        k = 0
        last = raw.shape[0] - 1
        while k < last:
            later = np.arange(k + 2, last + 1)  # k + 1 is taken when no farther vertex is seen
            ok = self.segments_ok(np.broadcast_to(raw[k], (later.size, raw.shape[1])), raw[later], required)
            nxt = int(later[ok][-1]) if ok.any() else k + 1
            out.append(raw[nxt])
            k = nxt
        return np.array(out)

    def find_path(self, required: float) -> NDArray[np.float64] | None:
        """Shortest grid path keeping the required depth, shortcut.

        Parameters
        ----------
        required : float
            The depth ``D`` (relaxed near the ends, [`threshold`][stlqp.plan.gridsearch.SearchGrid.threshold]).

        Returns
        -------
        ndarray, shape (P, n), or None
            Waypoints from start to goal; ``None`` when they are not connected.
        """
        raw = self._route(required)
        return None if raw is None else self._shortcut(raw, required)
