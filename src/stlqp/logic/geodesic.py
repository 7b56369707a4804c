r"""Distances inside what the state must keep: the length of the way around the obstacles.

Problem solved
--------------
The ordering of visits ([`stlqp.logic.visits`][stlqp.logic.visits]) splits a window over the
legs in proportion to their estimated lengths. A straight-line distance does not see the
obstacles: in stlpy's DoorPuzzle the goal is 5.2 from the start in a straight line and 18.5
along the maze, so the ordering that visits it first, by 7.7 s, looked the best and could not
be met. [`KeptDistances`][stlqp.logic.geodesic.KeptDistances] measures a leg as the shortest way
that stays in the sets kept throughout (the obstacles' outsides, an arena).

Method. A regular grid over a box around the starts and the bounded sets
([`stlqp.core.grid`][stlqp.core.grid]; 81 points per axis in 2-D, 25 in 3-D); a node is free
when every kept set has ``h <= 0`` there; neighbouring free nodes are joined by edges of their
Euclidean length (all ``3^n - 1`` directions) and Dijkstra's algorithm gives the distance from
the free node nearest to a source point to every node. The distance to a set is the least
distance of a free node inside it, plus the distances from the points to their nodes. An
estimate: it is within about one grid spacing per corner of the way, can miss passages
narrower than a spacing, and is used only to split windows; the schedule's checks and the run
decide whether the split works. Where no free node is near a source or none lies in the target,
the straight-line distance is used instead (``None`` here); where the free nodes near the source do
not lead to the target (a goal behind a closed door), the leg is ``UNREACHABLE`` long.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.core.grid import GridGraph, grid_edges, grid_points
from stlqp.sets.base import Complement, Set, Tightened
from stlqp.sets.dependencies import coordinate_groups, restricted, set_dependencies

__all__ = ["KeptDistances", "ProjectedDistances", "POINTS_PER_AXIS", "UNREACHABLE", "GRID_STRETCH", "segment_clearance"]

#: Largest ratio of a grid way to the straight segment it follows, by dimension (2-D: the octile
#: metric's ``sqrt(4 - 2 sqrt 2)``; 3-D: a bound for the 26 directions).
GRID_STRETCH = {2: math.sqrt(4.0 - 2.0 * math.sqrt(2.0)), 3: 1.15}

#: The length of a leg no free way joins (finite, so that a window split by it is merely infeasible).
UNREACHABLE = 1e12

#: Grid points per axis, by the dimension of the state (higher dimensions are not gridded).
POINTS_PER_AXIS = {2: 81, 3: 25}


class KeptDistances:
    """Shortest distances on a grid of the region every set in ``kept`` holds (module docstring).

    Parameters
    ----------
    kept : sequence of Set
        The sets held along every leg (``h <= 0`` at a free node).
    box : (ndarray, ndarray)
        ``(lower, upper)``: the gridded box (around the starts and the sets the legs join).
    """

    def __init__(self, kept: Sequence[Set], box: tuple[NDArray[np.float64], NDArray[np.float64]]) -> None:
        self.kept = tuple(kept)
        self.box = tuple(np.asarray(v, dtype=float) for v in box)
        self._grid: tuple[NDArray[np.float64], float, NDArray[np.bool_], GridGraph] | None = None
        self._from: dict[bytes, tuple[NDArray[np.float64], float] | None] = {}
        self._inside: dict[Set, NDArray[np.bool_]] = {}
        # answers by their arguments (sets hash by value): the orderings of one formula's candidates ask the
        # same legs of one field again and again (stlpy's MultiTarget: 1,280 detours, 118 different)
        self._clear: dict[tuple[bytes, bytes, int], bool] = {}
        self._detours: dict[tuple[bytes, Set, bytes, bytes | None], float | None] = {}

    def _built(self) -> tuple[NDArray[np.float64], float, NDArray[np.bool_], GridGraph]:
        """``(nodes, spacing, free, graph)``, made on first use (a leg whose straight way is clear needs none)."""
        if self._grid is None:
            lower, upper = self.box
            nodes, spacing, shape = grid_points(lower, upper, POINTS_PER_AXIS[lower.shape[0]])
            free = np.ones(nodes.shape[0], dtype=bool)
            with np.errstate(all="ignore"):
                for region in self.kept:
                    free &= np.asarray(region.value(nodes), dtype=float).reshape(-1) <= 0.0
            edges = grid_edges(shape, free)
            length = np.linalg.norm(nodes[edges[:, 0]] - nodes[edges[:, 1]], axis=1)
            self._grid = (nodes, spacing, free, GridGraph.of(nodes.shape[0], edges, length))
        return self._grid

    @property
    def spacing(self) -> float:
        """The grid's largest spacing."""
        return self._built()[1]

    def clear(self, a: NDArray[np.float64], b: NDArray[np.float64], samples: int = 64) -> bool:
        """Whether the straight segment from ``a`` to ``b`` stays in every kept set (sampled, no grid)."""
        key = (np.asarray(a, dtype=float).tobytes(), np.asarray(b, dtype=float).tobytes(), int(samples))
        if key not in self._clear:
            with np.errstate(all="ignore"):
                self._clear[key] = all(segment_clearance(k, a, b, samples) >= 0.0 for k in self.kept)
        return self._clear[key]

    @classmethod
    def around(cls, kept: Sequence[Set], points: NDArray[np.float64], joined: Sequence[Set]) -> KeptDistances | None:
        """The grid over the box of ``points``, the bounded sets of ``joined`` and the bounded kept sets'
        complements' boxes (padded by a tenth), or ``None`` for a dimension that is not gridded."""
        dim = points.shape[1] if points.size else (joined[0].dim if joined else 0)
        if not kept:
            return None
        if dim not in POINTS_PER_AXIS:  # the coordinates the kept sets depend on, if few (positions)
            return ProjectedDistances.around_positions(kept, points, joined, dim)
        corners = [points] if points.size else []
        for region in list(joined) + [_inner_of(k) for k in kept]:
            bbox = region.bounding_box() if region is not None else None
            if bbox is not None and np.all(np.isfinite(bbox[0])) and np.all(np.isfinite(bbox[1])):
                corners.append(np.stack([np.asarray(bbox[0], float), np.asarray(bbox[1], float)]))
        if not corners:
            return None
        every = np.concatenate(corners)
        lower, upper = every.min(axis=0), every.max(axis=0)
        pad = 0.1 * np.maximum(upper - lower, 1e-9)
        return cls(kept, (lower - pad, upper + pad))

    def _distances(self, point: NDArray[np.float64]) -> tuple[NDArray[np.float64], float] | None:
        """Distances of every node from the free node nearest ``point``, and ``point``'s distance to it."""
        key = np.asarray(point, dtype=float).tobytes()
        if key not in self._from:
            nodes, spacing, free, graph = self._built()
            gap = np.linalg.norm(nodes - point, axis=1)
            gap[~free] = np.inf
            source = int(np.argmin(gap))
            if not math.isfinite(float(gap[source])) or gap[source] > 2.0 * spacing:
                self._from[key] = None
            else:
                self._from[key] = (graph.distances(source), float(gap[source]))
        return self._from[key]

    def to_set(self, point: NDArray[np.float64], target: Set) -> float | None:
        """The grid distance from ``point`` to ``target`` (0 inside it; ``UNREACHABLE`` when no free way leads
        there); ``None`` when the grid cannot tell (no free node near ``point``, none inside ``target``)."""
        with np.errstate(all="ignore"):
            if float(np.asarray(target.value(point)).reshape(-1)[0]) <= 0.0:
                return 0.0
            if target not in self._inside:  # sets compare and hash by value
                nodes, _, free, _ = self._built()
                self._inside[target] = free & (np.asarray(target.value(nodes), dtype=float).reshape(-1) <= 0.0)
            inside = self._inside[target]
        found = self._distances(point)
        if found is None or not inside.any():
            return None
        distances, offset = found
        best = float(np.min(distances[inside]))
        return best + offset if math.isfinite(best) else UNREACHABLE

    def detour(
        self, point: NDArray[np.float64], target: Set, straight: float, toward: NDArray[np.float64] | None = None
    ) -> float | None:
        """The length of the way from ``point`` to ``target``: ``straight`` (the straight-line estimate) unless
        the grid's way is longer than the grid's own error explains (then the grid's way: the leg must go
        around something); ``None`` when the grid cannot tell. With ``toward`` (a point of ``target``, its
        centre) and a clear straight segment to it, ``straight`` without the grid.

        A grid of neighbours in all ``3^n - 1`` directions overestimates a free straight segment by at most
        the factor ``GRID_STRETCH[n]`` (the octile metric in 2-D: ``sqrt(4 - 2 sqrt 2) = 1.0824``), plus the
        steps from the ends to their nodes (at most a spacing each, per coordinate).
        """
        key = (
            np.asarray(point, dtype=float).tobytes(),
            target,
            np.float64(straight).tobytes(),  # by its bits: a -0.0 is answered as itself
            None if toward is None else np.asarray(toward, dtype=float).tobytes(),
        )
        if key not in self._detours:
            self._detours[key] = self._detour(point, target, straight, toward)
        return self._detours[key]

    def _detour(
        self, point: NDArray[np.float64], target: Set, straight: float, toward: NDArray[np.float64] | None
    ) -> float | None:
        if toward is not None and self.clear(point, toward):
            return straight
        way = self.to_set(point, target)
        if way is None:
            return None
        dim = point.shape[0]
        explained = GRID_STRETCH[dim] * straight + 2.0 * self.spacing * math.sqrt(dim)
        return way if way > explained else straight


class ProjectedDistances(KeptDistances):
    """[`KeptDistances`][stlqp.logic.geodesic.KeptDistances] in the few coordinates ``used`` that the kept
    sets depend on (the positions of a double integrator): points are projected on them, sets
    restricted to them ([`stlqp.sets.dependencies`][stlqp.sets.dependencies]); a target that depends on
    other coordinates too gets no answer (``None``: the straight estimate)."""

    def __init__(self, inner: KeptDistances, used: tuple[int, ...], dim: int) -> None:
        super().__init__(inner.kept, (inner.box[0], inner.box[1]))
        self.inner, self.used, self.dim = inner, used, dim

    @classmethod
    def around_positions(
        cls, kept: Sequence[Set], points: NDArray[np.float64], joined: Sequence[Set], dim: int
    ) -> KeptDistances | None:
        """The projected grid, or ``None`` when no group of kept sets lives on few enough coordinates.

        The kept sets are grouped by the coordinates they depend on (groups sharing none); the region
        they keep is the product of the groups' regions, so its projection on a group's coordinates is
        that group's region (the others being nonempty). The group on two or three coordinates that the
        most sets of ``joined`` (the legs' ends) live on is gridded: the positions, not a velocity box.
        """
        groups = coordinate_groups(kept, dim)

        def ends_on(coordinates: set[int]) -> int:
            return sum(1 for j in joined if set(set_dependencies(j, dim)) <= coordinates)

        usable = [g for g in groups if len(g[0]) in POINTS_PER_AXIS and len(g[0]) < dim and ends_on(g[0])]
        if not usable:
            return None
        chosen = max(usable, key=lambda g: ends_on(g[0]))
        used = tuple(sorted(chosen[0]))
        rest = np.zeros(dim)
        inner = KeptDistances.around(
            [restricted(k, used, rest) for k in chosen[1]],
            points[:, list(used)] if points.size else np.zeros((0, len(used))),
            [restricted(j, used, rest) for j in joined if set(set_dependencies(j, dim)) <= set(used)],
        )
        return None if inner is None else cls(inner, used, dim)

    def _target(self, target: Set) -> Set | None:
        if not set(set_dependencies(target, self.dim)) <= set(self.used):
            return None
        return restricted(target, self.used, np.zeros(self.dim))

    @property
    def spacing(self) -> float:
        return self.inner.spacing

    def clear(self, a: NDArray[np.float64], b: NDArray[np.float64], samples: int = 64) -> bool:
        return self.inner.clear(np.asarray(a)[list(self.used)], np.asarray(b)[list(self.used)], samples)

    def to_set(self, point: NDArray[np.float64], target: Set) -> float | None:
        region = self._target(target)
        return None if region is None else self.inner.to_set(np.asarray(point)[list(self.used)], region)

    def detour(
        self, point: NDArray[np.float64], target: Set, straight: float, toward: NDArray[np.float64] | None = None
    ) -> float | None:
        region = self._target(target)
        if region is None:
            return None
        projected = None if toward is None else np.asarray(toward)[list(self.used)]
        return self.inner.detour(np.asarray(point)[list(self.used)], region, straight, projected)


def segment_clearance(region: Set, start: ArrayLike, end: ArrayLike, samples: int = 200) -> float:
    """Smallest depth ``-h`` of ``region`` along the segment from ``start`` to ``end``.

    Parameters
    ----------
    region : Set
        The region (distance-like ``h``: the depth bounds the distance to its
        boundary, docs/method.md, Conventions).
    start, end : array_like, shape (n,)
        The segment's ends.
    samples : int, default 200
        Equally spaced points checked, both ends included.

    Returns
    -------
    float
        ``min_s -h(start + s (end - start))`` over the samples; negative when
        the segment leaves the region.
    """
    start, end = np.asarray(start, float), np.asarray(end, float)
    s = np.linspace(0.0, 1.0, samples)[:, None]
    return float(-region.value(start + s * (end - start)).max())


def _inner_of(region: Set) -> Set | None:
    """The bounded set whose outside ``region`` is (an obstacle), for the gridded box; else ``region``."""
    while isinstance(region, Tightened):
        region = region.base
    return region.inner if isinstance(region, Complement) else region
