"""A regular grid over a box and the graph of its neighbouring points.

Problem solved
--------------
Bridging searches a path on a grid of the safe set (``stlqp.plan.gridsearch``), and the
visits' leg lengths are distances on a grid of what the state must keep
(``stlqp.logic.geodesic``). Both need the grid's points, in C order of the index grid,
and the index pairs of grid neighbours in all ``3^n - 1`` directions, each pair once;
the visits' leg lengths also need the shortest distances along those edges
([`GridGraph`][stlqp.core.grid.GridGraph], Dijkstra's algorithm, without SciPy's sparse graphs,
whose import costs ``stlqp check`` more than the few searches it runs).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["grid_points", "forward_offsets", "grid_edges", "GridGraph"]


def grid_points(
    lower: NDArray[np.float64], upper: NDArray[np.float64], per_dim: int
) -> tuple[NDArray[np.float64], float, tuple[int, ...]]:
    """Regular grid over the box ``[lower, upper]``.

    Parameters
    ----------
    lower, upper : ndarray, shape (n,)
        Corners of the box.
    per_dim : int
        Points per dimension (both corners included).

    Returns
    -------
    points : ndarray, shape (per_dim**n, n)
        The grid points in C order of the index grid.
    spacing : float
        Largest spacing over the dimensions, ``max_i (upper_i - lower_i) / (per_dim - 1)``.
    shape : tuple of int
        ``(per_dim,) * n``.
    """
    axes = [np.linspace(lo, hi, per_dim) for lo, hi in zip(lower, upper)]
    mesh = np.meshgrid(*axes, indexing="ij")
    points = np.stack([m.reshape(-1) for m in mesh], axis=1)
    spacing = float(np.max((upper - lower) / (per_dim - 1)))
    return points, spacing, (per_dim,) * lower.shape[0]


def forward_offsets(dim: int) -> NDArray[np.int64]:
    """The ``(3^n - 1)/2`` neighbour offsets in ``{-1, 0, 1}^n`` whose first nonzero entry is positive."""
    offs = np.array(np.meshgrid(*([[-1, 0, 1]] * dim), indexing="ij")).reshape(dim, -1).T
    keep = []
    for o in offs:
        nz = np.nonzero(o)[0]
        if nz.size and o[nz[0]] > 0:
            keep.append(o)
    return np.array(keep, dtype=np.int64)


def grid_edges(shape: tuple[int, ...], usable: NDArray[np.bool_]) -> NDArray[np.int64]:
    """Index pairs of grid neighbours (all ``3^n - 1`` directions, each pair once) with both ends usable."""
    dim = len(shape)
    index = np.arange(int(np.prod(shape))).reshape(shape)
    edges = []
    for off in forward_offsets(dim):
        src = tuple(slice(max(0, -o), s - max(0, o)) for o, s in zip(off, shape))
        dst = tuple(slice(max(0, o), s - max(0, -o)) for o, s in zip(off, shape))
        a = index[src].reshape(-1)
        b = index[dst].reshape(-1)
        ok = usable[a] & usable[b]
        edges.append(np.stack([a[ok], b[ok]], axis=1))
    return np.concatenate(edges) if edges else np.zeros((0, 2), dtype=np.int64)


@dataclass(frozen=True)
class GridGraph:
    """An undirected graph with positive edge lengths, as lists of each node's neighbours (CSR order).

    Attributes
    ----------
    first : list of int
        Node ``u``'s neighbours are ``target[first[u]:first[u + 1]]``, at ``length[...]`` (``n + 1`` entries).
    target : list of int
    length : list of float
    """

    first: list[int]
    target: list[int]
    length: list[float]

    @classmethod
    def of(cls, n: int, edges: NDArray[np.int64], lengths: NDArray[np.float64]) -> GridGraph:
        """The graph of ``n`` nodes with the edges ``edges[k] = (a, b)`` of length ``lengths[k] > 0`` (each
        pair once, both directions)."""
        source = np.concatenate([edges[:, 0], edges[:, 1]])
        order = np.argsort(source, kind="stable")
        first = np.searchsorted(source[order], np.arange(n + 1))
        target = np.concatenate([edges[:, 1], edges[:, 0]])[order]
        length = np.concatenate([lengths, lengths])[order]
        return cls(first.tolist(), target.tolist(), [float(v) for v in length])

    def distances(self, source: int) -> NDArray[np.float64]:
        """Shortest distances from ``source`` to every node (``inf`` where no edge leads), Dijkstra's algorithm
        with a binary heap (Dijkstra 1959; Cormen et al., *Introduction to Algorithms*, Sec. 24.3).

        A node's distance is the least, over the ways to it, of the way's lengths added edge by edge from
        ``source``. With positive lengths that least sum is one number whatever order the nodes are settled
        in, in floating point too (adding a positive length never decreases a sum, and rounding is
        monotone), so any exact shortest-path search gives these numbers bit for bit (SciPy's
        ``csgraph.dijkstra`` on the same edges: ``tests/test_geodesic.py``).
        """
        first, target, length = self.first, self.target, self.length
        dist = [math.inf] * (len(first) - 1)
        dist[source] = 0.0
        settled = bytearray(len(dist))
        heap = [(0.0, source)]
        while heap:
            d, u = heapq.heappop(heap)
            if settled[u]:
                continue
            settled[u] = 1
            for k in range(first[u], first[u + 1]):
                v = target[k]
                via = d + length[k]
                if via < dist[v]:
                    dist[v] = via
                    heapq.heappush(heap, (via, v))
        return np.array(dist, dtype=float)
