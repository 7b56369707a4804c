r"""Bridging sets: a chain of overlapping balls from a start to a target around obstacles.

Problem solved
--------------
The method of Garg and Panagou (CDC 2019) drives the state, phase by phase,
from a set it holds to the next set it must reach: on ``[t_i, t_{i+1})`` it
keeps ``S_i`` (a CBF row) and reaches ``S_{i+1}`` by ``t_{i+1}`` (a PT-CLF
row). Theorem 5 and the chain of Problem 2 assume ``S_i \cap S_{i+1} \neq
\emptyset`` (and that each meets the safe set ``S_s``; ``paper/NOTES.md`` item
10). When an obstacle stands between the state and the target this fails in
practice even when the sets do intersect: the CBF row of the obstacle and the
PT-CLF row of the target cancel at a point of the obstacle's boundary, a local
minimum of the QP where the state stalls (measured in ``tests/test_bridging.py``:
behind a wall, or on the axis of a disk). The paper builds *bridging sets*
``Sbar_1 .. Sbar_8`` by hand for scenario 3 (Section V). :func:`plan_bridge`
builds them automatically for any safe region ``S_s`` (a :class:`Set`, e.g.
``Intersection([Box(...), Complement(obstacle_1), ...])``) with convex or
non-convex obstacles, in any dimension (tested in 2-D and 3-D).

Construction, and why each property holds
-----------------------------------------
Write ``h_s`` for the safe set's function and ``depth(x) = -h_s(x)``.
``h_s`` is *distance-like* (:mod:`stlqp.sets.smooth`: ``|h_s(x)|`` never exceeds the
Euclidean distance from ``x`` to the boundary), so ``depth(x) >= d > 0``
implies that the open ball ``B(x, d)`` misses the complement of ``S_s``.

1. **Path.** A grid over the bounding box of ``S_s`` (or ``bounds``) is
   evaluated once. For a required depth ``D`` a node is usable when its depth
   is at least ``thr(p) = min(D, d_a + |p - a|/2, d_b + |p - b|/2)``, where
   ``a``, ``b`` are the start and goal points and ``d_a``, ``d_b`` their
   depths (the requirement relaxes near an endpoint that is itself shallow).
   Grid neighbours (all ``3^n - 1`` of them) are joined when samples of the
   segment meet the same threshold; the start and goal are joined to nearby
   usable nodes the same way. Dijkstra's algorithm
   (``scipy.sparse.csgraph.dijkstra``) gives the shortest such path, which is
   then shortcut greedily (from each kept vertex, jump to the farthest later
   vertex whose straight segment passes the check). The *bottleneck* depth
   (the largest ``D`` for which start and goal are connected) is found by
   bisection on connectivity; several ``D`` between ``clearance + 2 overlap``
   and it are tried (a deeper path allows larger balls, a shallower one is
   shorter). Everything is deterministic: no random numbers enter the path
   or the chain.
2. **Balls.** Centres ``c`` are points of the path, sampled densely, with
   radius ``r = depth(c) - clearance``. By the distance-like property every
   point of ``B(c, r)`` is at Euclidean distance at least ``clearance`` from
   the complement of ``S_s``: **each bridge ball lies in the safe set**, with
   that clearance (exactly, when ``h_s`` is the exact distance inside, as for
   boxes, norm balls, balls, their intersections and complements). This is
   re-checked by sampling each ball's surface; a violation means ``h_s`` is
   not distance-like and raises :class:`BridgeError`.
3. **Chain.** The first ball contains the start point at depth at least
   ``margin`` (or overlaps the start set, when a set is given). Each next
   ball is chosen greedily among later path points: among those whose ball
   overlaps the current one by depth at least ``overlap``, the one reaching
   farthest along the path (largest ``s + r``, ``s`` the arc length). For two
   balls at centre distance ``D`` the depth of the intersection (radius of
   the largest ball inside both) is ``min(r_1, r_2, (r_1 + r_2 - D)/2)``,
   attained on the segment between the centres; a *witness* point of that
   depth is stored. The chain ends with the target itself (its smooth inner
   approximation, :func:`stlqp.sets.smoothing.smooth_inner`, when it is not smooth)
   as soon as the current ball overlaps it by ``overlap``. So consecutive sets
   meet with a stated depth: the paper's assumption ``S_i \cap S_{i+1} \neq
   \emptyset`` of Theorem 5, with room for the margins of the controller
   (reach targets tightened by ``margin``, kept sets by ``margin / 2``,
   DESIGN.md "Mathematics"; ``overlap > margin`` keeps the witness strictly
   inside both tightened sets).
4. **No local minimum between consecutive balls.** In a phase the QP keeps
   ``B_1`` tightened by ``m / 2`` (radius ``r_1' = r_1 - m/2``) and reaches
   ``B_2`` tightened by ``m`` (radius ``r_2 - m``). Inside the held ball a
   small step towards ``c_2`` meets the keep row, so ``v = 0`` is not a
   solution there; on its boundary no input decreases ``h_2`` without
   increasing ``h_1`` only where the gradients ``(x - c_1)/|x - c_1|`` and
   ``(x - c_2)/|x - c_2|`` are opposite, i.e. at the point of the segment
   ``[c_1, c_2]`` at distance ``r_1'`` from ``c_1``. Its distance to ``c_2``
   is ``D - r_1' <= r_2 - 2 overlap + m/2 < r_2 - m`` (overlap depth
   ``(r_1 + r_2 - D)/2 >= overlap > 3m/4``), so that point already lies in
   the reach target: the deadlock of an obstacle cannot occur between two
   balls of the chain (the safe set's own row is slack there, the balls
   keeping ``clearance`` from its boundary).
5. **Time split.** Leg ``k`` (phase ``[d_{k-1}, d_k)``: hold ``S_{k-1}``,
   reach ``S_k``) starts where the previous phase delivers the state: the
   start point for ``k = 1`` (anywhere in a start set), else the part of the
   boundary of ``S_{k-1}`` (tightened by ``margin``) inside ``S_{k-2}``
   (tightened by ``margin / 2``), sampled, plus the previous witness. From
   each such ``x`` the straight line to the witness ``p_k`` stays in the
   (convex) held set and enters ``S_k`` tightened by ``margin`` before
   ``p_k``. Along it the speed is bounded by ``v``, the speed available in
   every direction, and, where the line goes outwards in the held set, by
   the CBF row of that set: ``dh/dt <= -lam h`` lets the depth fall at most
   at ``lam`` times itself, so the speed is at most ``lam depth / (grad h .
   direction)``. The leg time is the largest integral of ``ds / speed`` over
   the sampled starts (with ``cbf_gain = None``: ``l_k / v``, ``l_k`` the
   largest distance). Measured: with the speed term alone the controller
   reached intermediate sets 1 to 40 ms *after* their deadlines in the
   closed-loop tests (the approach to a thin lens is exponential in time);
   with the CBF term every set is reached before its deadline, even with no
   slack at all (window equal to the minimal time, six geometries). For a single integrator
   with inputs ``A u <= b`` the speed available in every direction is the
   radius of the largest ball centred at 0 inside the input polytope,
   ``v = min_i b_i / |a_i|`` (for the box ``|u_i| <= b``, ``v = b``,
   :func:`guaranteed_speed`); pass ``speed_bound`` for other models. The
   window ``[t0, t1]`` is split in proportion to the leg times (each leg gets
   its minimal time plus a proportional share of the slack); when their sum
   exceeds ``t1 - t0`` the plan is refused with :class:`BridgeError`, saying
   by how much the window is short. Among the tried depths and overlaps the
   chain with the least total time is used (the most slack).

Limits (stated, not hidden): the path is found on a grid, so passages
narrower than about two grid spacings plus ``2 clearance`` may be missed
(raise ``resolution``); the leg-time argument for a start *set* assumes it
is convex and inside the safe set; the guarantee that each ball lies in the
safe set rests on ``h_s`` being distance-like (checked by sampling).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.data.phases import KeepTask, Phase, ReachTask
from stlqp.control.qp import InputPolytope
from stlqp.sets.smooth import Ball
from stlqp.sets.base import Set
from stlqp.sets.smoothing import smooth_inner

__all__ = ["BridgeError", "BridgeNotApplicable", "Bridge", "plan_bridge", "guaranteed_speed", "ball_overlap_depth", "draw_bridge"]

#: Slope of the relaxed depth requirement near a shallow start or goal point.
_RELAX_SLOPE = 0.5

#: Fractions of the way from the least useful depth to the bottleneck depth tried for the path.
_DEPTH_FRACTIONS = (0.9, 0.7, 0.5, 0.3, 0.0)

#: Overlap depths tried (in units of the margin) when none is given.
_OVERLAP_FACTORS = (2.0, 4.0, 8.0)

#: Interior samples per grid edge when checking its depth.
_EDGE_SAMPLES = 3


class BridgeError(ValueError):
    """No bridge meeting the requirements exists (or none was found); the message says why."""


class BridgeNotApplicable(BridgeError):
    """Bridging does not apply to the model (it plans for a single integrator with a speed bound)."""


# --------------------------------------------------------------------- helpers
def guaranteed_speed(input_limits: InputPolytope) -> float:
    """Speed a single integrator ``x' = u`` can reach in every direction under ``A u <= b``.

    It is ``min over unit d of max {d . u : A u <= b}``, the distance from 0 to
    the boundary of the input polytope, ``min_i b_i / |a_i|`` (the radius of
    the largest ball centred at 0 inside it).

    Parameters
    ----------
    input_limits : InputPolytope
        The admissible inputs.

    Returns
    -------
    float
        ``inf`` without limits.

    Raises
    ------
    BridgeError
        When 0 is not an interior point of the input polytope (no guaranteed speed).
    """
    A, b = input_limits.A, input_limits.b
    if A.shape[0] == 0:
        return math.inf
    speed = float(np.min(b / np.linalg.norm(A, axis=1)))
    if not speed > 0.0:
        raise BridgeNotApplicable(
            f"the input polytope does not contain a ball around u = 0 (largest radius {speed:g}): no speed is "
            "available in every direction; pass speed_bound"
        )
    return speed


def ball_overlap_depth(c1: ArrayLike, r1: float, c2: ArrayLike, r2: float) -> tuple[float, NDArray[np.float64]]:
    """Depth of the intersection of two Euclidean balls, and a point of that depth.

    The depth is ``max_x min(r1 - |x - c1|, r2 - |x - c2|)``, the radius of the
    largest ball inside both (negative when they are apart). With ``D = |c1 -
    c2|`` it is ``min(r1, r2, (r1 + r2 - D) / 2)``. Upper bound, for every
    ``x``: the minimum is at most each term, so at most ``r1`` and ``r2``, and
    at most their average, ``(r1 + r2 - |x - c1| - |x - c2|)/2 <= (r1 + r2 -
    D)/2`` by the triangle inequality. Attained: on the segment, at distance
    ``a`` from ``c1``, the terms are ``r1 - a`` and ``r2 - D + a``; at ``a =
    clip((r1 - r2 + D)/2, 0, D)`` their minimum equals the bound (the clipped
    cases are those where one ball holds the other's centre that deeply).

    Parameters
    ----------
    c1, c2 : array_like, shape (n,)
        Centres.
    r1, r2 : float
        Radii.

    Returns
    -------
    depth : float
    witness : ndarray
        A point at that depth in both balls.
    """
    c1 = np.asarray(c1, dtype=float)
    c2 = np.asarray(c2, dtype=float)
    dvec = c2 - c1
    dist = float(np.linalg.norm(dvec))
    if dist == 0.0:
        return float(min(r1, r2)), c1.copy()
    a = min(max(0.5 * (r1 - r2 + dist), 0.0), dist)
    witness = c1 + (a / dist) * dvec
    return float(min(r1, r2, 0.5 * (r1 + r2 - dist))), witness


def _depth(safe: Set, x: NDArray[np.float64]) -> NDArray[np.float64]:
    return -np.asarray(safe.value(x), dtype=float)


def _sphere_points(dim: int, count: int) -> NDArray[np.float64]:
    """Deterministic, roughly uniform unit vectors in ``R^dim``."""
    if dim == 1:
        return np.array([[-1.0], [1.0]])
    if dim == 2:
        angles = np.linspace(0.0, 2.0 * math.pi, count, endpoint=False)
        return np.stack([np.cos(angles), np.sin(angles)], axis=1)
    if dim == 3:  # Fibonacci sphere
        i = np.arange(count) + 0.5
        z = 1.0 - 2.0 * i / count
        rho = np.sqrt(1.0 - z * z)
        phi = math.pi * (3.0 - math.sqrt(5.0)) * i
        return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)
    pts = np.random.default_rng(12345).standard_normal((count, dim))
    return pts / np.linalg.norm(pts, axis=1, keepdims=True)


def _grid(lower: NDArray, upper: NDArray, per_dim: int) -> tuple[NDArray, float, tuple[int, ...]]:
    axes = [np.linspace(lo, hi, per_dim) for lo, hi in zip(lower, upper)]
    mesh = np.meshgrid(*axes, indexing="ij")
    points = np.stack([m.reshape(-1) for m in mesh], axis=1)
    spacing = float(np.max((upper - lower) / (per_dim - 1)))
    return points, spacing, (per_dim,) * lower.shape[0]


def _cloud(set_: Set, lower: NDArray, upper: NDArray, count: int) -> tuple[NDArray, NDArray]:
    """Grid points of a box that lie in ``set_``, with their depth ``-h``."""
    dim = lower.shape[0]
    per_dim = max(3, int(round(count ** (1.0 / dim))))
    pts, _, _ = _grid(lower, upper, per_dim)
    depth = -np.asarray(set_.value(pts), dtype=float)
    keep = depth > 0.0
    return pts[keep], depth[keep]


def _set_centre(set_: Set) -> NDArray[np.float64] | None:
    centre = getattr(set_, "center", None)
    if centre is None:
        box = set_.bounding_box()
        if box is None:
            return None
        centre = 0.5 * (np.asarray(box[0], dtype=float) + np.asarray(box[1], dtype=float))
    return np.asarray(centre, dtype=float)


def _smooth(set_: Set) -> Set:
    """``set_`` if smooth, else its smooth inner approximation (inside the exact set)."""
    if set_.smooth:
        return set_
    return smooth_inner(set_).smooth


# ----------------------------------------------------------------- the result
@dataclass(frozen=True, eq=False)
class Bridge:
    """A chain of overlapping sets from a start to a target, with deadlines.

    Attributes
    ----------
    sets : tuple of Set
        ``S_0, ..., S_K``: bridge balls (:class:`stlqp.sets.smooth.Ball`) and, last,
        the target (its smooth inner approximation if the target is not
        smooth). ``S_0`` contains the start point (or is the smooth start set).
    deadlines : tuple of float
        ``d_0 = t0 < d_1 < ... < d_K = t1``, aligned with ``sets``: ``S_k`` is
        to be reached by ``d_k`` (``d_0``: the state is in ``S_0`` at ``t0``).
    path : ndarray, shape (P, n)
        Waypoints of the shortcut collision-free path, start to goal.
    length : float
        Length of ``path``.
    min_overlap : float
        Smallest depth of ``S_{k-1} \\cap S_k`` over the chain (certified by
        :attr:`witnesses`).
    min_clearance : float
        Smallest ``-h_safe`` found on sampled surface points of the bridge
        balls (the target excluded); at least ``clearance`` when ``h_safe``
        is the exact distance inside.
    overlaps : tuple of float
        Depth of each ``S_{k-1} \\cap S_k``.
    witnesses : ndarray, shape (K, n)
        ``witnesses[k-1]`` lies at depth ``overlaps[k-1]`` in ``S_{k-1}`` and ``S_k``.
    leg_lengths : tuple of float
        ``l_k``: largest distance from where leg ``k`` may start to its witness.
    leg_times : tuple of float
        Time bound of each leg (module docstring, step 5); the window is split
        in proportion to these.
    speed : float
        Speed available in every direction used for the time split (``inf``: none).
    cbf_gain : float or None
        CBF gain assumed in the leg-time bound (``None``: not used).
    start : ndarray
        The start point (for a start set: the interior point the path starts from).
    start_set : Set or None
        The exact start set, when one was given.
    target : Set
        The exact target.
    safe : Set
        The safe region the bridge was planned in.
    clearance, margin : float
        The values used (``margin``: the default of :meth:`phases`).
    window : tuple of float
        ``(t0, t1)``.
    """

    sets: tuple[Set, ...]
    deadlines: tuple[float, ...]
    path: NDArray[np.float64]
    length: float
    min_overlap: float
    min_clearance: float
    overlaps: tuple[float, ...]
    witnesses: NDArray[np.float64]
    leg_lengths: tuple[float, ...]
    leg_times: tuple[float, ...]
    speed: float
    cbf_gain: float | None
    start: NDArray[np.float64]
    start_set: Set | None
    target: Set
    safe: Set
    clearance: float
    margin: float
    window: tuple[float, float]

    @property
    def minimal_time(self) -> float:
        """Sum of the leg-time bounds: the least window the chain needs."""
        return float(sum(self.leg_times))

    def phases(
        self,
        keep: Sequence[KeepTask] = (),
        *,
        margin: float | None = None,
        label_prefix: str = "bridge",
        hold_until: float | None = None,
        check_keep: bool = True,
    ) -> tuple[Phase, ...]:
        """Controller phases of the chain (paper, Problem 2 and Theorem 5).

        On ``[d_{k-1}, d_k)``: keep the tasks ``keep`` (the always-sets) and
        ``S_{k-1}`` tightened by ``margin / 2``; reach ``S_k`` tightened by
        ``margin`` by ``d_k`` (DESIGN.md, "Mathematics": reach targets by the
        margin, keep sets by half of it).

        Parameters
        ----------
        keep : sequence of KeepTask
            Sets to keep throughout (smooth; e.g. the smooth safe region tightened by ``margin / 2``).
        margin : float, optional
            Default: the ``margin`` the bridge was planned with. Must be below
            :attr:`min_overlap` so that every witness stays strictly inside both
            tightened sets.
        label_prefix : str
            Labels are ``f"{label_prefix}{k}"`` for ``S_k`` (the last: ``f"{label_prefix}-target"``).
        hold_until : float, optional
            Add a phase ``[t1, hold_until)`` keeping the target (tightened by
            ``margin / 2``) and ``keep``.
        check_keep : bool
            Check, on sampled points, that every bridge ball tightened by
            ``margin / 2`` lies in every ``keep`` region (else the CBF rows of
            the chain and of the always-sets fight).

        Returns
        -------
        tuple of Phase

        Raises
        ------
        BridgeError
            For a margin that the chain cannot carry, or a bridge ball outside a keep region.
        """
        m = self.margin if margin is None else float(margin)
        if not (math.isfinite(m) and m > 0.0):
            raise BridgeError(f"margin must be a positive number, got {m}")
        if m >= self.min_overlap:
            raise BridgeError(
                f"margin {m:g} is not below the chain's smallest overlap {self.min_overlap:g}: the tightened "
                "consecutive sets might not meet; plan with a larger overlap"
            )
        if self.start_set is None and float(self.sets[0].value(self.start)) > -0.5 * m:
            depth = -float(self.sets[0].value(self.start))
            where = f"only {depth:.3g} inside" if depth >= 0 else f"{-depth:.3g} outside"
            raise BridgeError(f"the start is {where} the first bridge set; margin {m:g} needs {0.5 * m:g}")
        keep = tuple(keep)
        n_last = len(self.sets) - 1
        tightened = [s.tightened(m / 2.0) for s in self.sets]
        if check_keep and keep:
            directions = _sphere_points(self.start.shape[0], 256)
            for k, s in enumerate(self.sets[:-1]):
                if not isinstance(s, Ball):
                    continue
                pts = np.concatenate([s.center[None, :], s.center + (s.radius - m / 2.0) * directions])
                for task in keep:
                    worst = float(np.max(task.region.value(pts)))
                    if worst > 0.0:
                        raise BridgeError(
                            f"bridge set {k} ({s.describe()}) reaches h = {worst:.3g} > 0 of keep set "
                            f"{task.label!r}: plan with a larger clearance (at least the keep set's gap)"
                        )
        phases = []
        for k in range(1, n_last + 1):
            last = k == n_last
            label = f"{label_prefix}-target" if last else f"{label_prefix}{k}"
            reach = ReachTask(
                self.sets[k].tightened(m), self.deadlines[k], label, goal=self.target if last else self.sets[k]
            )
            held = KeepTask(tightened[k - 1], f"{label_prefix}{k - 1}" if k > 1 or self.start_set is None
                            else f"{label_prefix}-start")
            phases.append(Phase(self.deadlines[k - 1], self.deadlines[k], keep + (held,), (reach,)))
        if hold_until is not None:
            hold_until = float(hold_until)
            if not hold_until > self.deadlines[-1]:
                raise BridgeError(f"hold_until {hold_until} is not after the window end {self.deadlines[-1]}")
            phases.append(Phase(self.deadlines[-1], hold_until,
                                keep + (KeepTask(tightened[-1], f"{label_prefix}-target"),)))
        return tuple(phases)

    def describe(self) -> str:
        """The chain, one line per set: centre, radius, deadline, leg length, overlap."""
        t0, t1 = self.window
        speed = "unbounded" if math.isinf(self.speed) else f"{self.speed:g}"
        lines = [
            f"bridge of {len(self.sets)} sets over [{t0:g}, {t1:g}]: path length {self.length:.3f}, "
            f"minimal time {self.minimal_time:.3f} s at speed {speed}"
            + ("" if self.cbf_gain is None else f" and CBF gain {self.cbf_gain:g}")
            + f", min overlap {self.min_overlap:.3f}, "
            f"min clearance {self.min_clearance:.3f}"
        ]
        for k, (s, d) in enumerate(zip(self.sets, self.deadlines)):
            if isinstance(s, Ball):
                what = f"ball centre {np.round(s.center, 4).tolist()} radius {s.radius:.4f}"
            else:
                what = s.describe()
            if k == 0:
                when = f"held at t = {d:g} (start {np.round(self.start, 4).tolist()})"
            else:
                when = (f"reach by {d:.4f} (leg {self.leg_lengths[k - 1]:.3f} long, at least "
                        f"{self.leg_times[k - 1]:.3f} s; overlap {self.overlaps[k - 1]:.3f})")
            lines.append(f"  S_{k}: {what}; {when}")
        return "\n".join(lines)


# ---------------------------------------------------------------- the planner
@dataclass(frozen=True)
class _Problem:
    """Everything a planning attempt needs that does not depend on the required depth."""

    safe: Set
    nodes: NDArray[np.float64]
    node_depth: NDArray[np.float64]
    node_key: NDArray[np.float64]       # usable iff node_key >= required (inf: relaxed near start/goal)
    spacing: float
    edges: NDArray[np.int64]
    edge_key: NDArray[np.float64]       # usable iff edge_key >= required
    start: NDArray[np.float64]
    start_depth: float
    goal: NDArray[np.float64]
    goal_depth: float
    clearance: float
    overlap: float
    margin: float
    first: Set | None                   # smooth start set, or None for a start point
    first_cloud: tuple[NDArray, NDArray] | None
    target: Set                         # smooth target (last set of the chain)
    target_cloud: tuple[NDArray, NDArray] | None


def _threshold(pb: _Problem, pts: NDArray[np.float64], required: float) -> NDArray[np.float64]:
    """Depth required at ``pts``: ``min(required, d_a + |p - a|/2, d_b + |p - b|/2)`` (module docstring)."""
    ds = pb.start_depth + _RELAX_SLOPE * np.linalg.norm(pts - pb.start, axis=-1)
    dg = pb.goal_depth + _RELAX_SLOPE * np.linalg.norm(pts - pb.goal, axis=-1)
    return np.minimum(required, np.minimum(ds, dg))


def _segment_ok(pb: _Problem, a: NDArray, b: NDArray, required: float) -> bool:
    """Whether samples of ``[a, b]`` at half the grid spacing all meet the required depth."""
    length = float(np.linalg.norm(b - a))
    count = max(2, int(math.ceil(length / (0.5 * pb.spacing))) + 1)
    t = np.linspace(0.0, 1.0, count)[:, None]
    pts = a + t * (b - a)
    return bool(np.all(_depth(pb.safe, pts) >= _threshold(pb, pts, required) - 1e-12))


def _graph(pb: _Problem, required: float):
    """Sparse graph of the usable grid nodes and edges at ``required`` depth, plus start and goal nodes."""
    from scipy.sparse import coo_matrix

    nodes = pb.nodes
    n_nodes = nodes.shape[0]
    node_ok = pb.node_key >= required - 1e-12
    i, j = pb.edges[:, 0], pb.edges[:, 1]
    use = np.nonzero(pb.edge_key >= required - 1e-12)[0]
    rows = [i[use]]
    cols = [j[use]]
    weights = [np.linalg.norm(nodes[i[use]] - nodes[j[use]], axis=1)]
    s_id, g_id = n_nodes, n_nodes + 1
    dim = nodes.shape[1]
    for point, depth, pid in ((pb.start, pb.start_depth, s_id), (pb.goal, pb.goal_depth, g_id)):
        radius = pb.spacing * (math.sqrt(dim) + 1.0) + max(0.0, required - depth) / _RELAX_SLOPE
        dist = np.linalg.norm(nodes - point, axis=1)
        near = np.nonzero(node_ok & (dist <= radius))[0]
        near = near[np.argsort(dist[near], kind="stable")][:64]
        for q in near:
            if _segment_ok(pb, point, nodes[q], required):
                rows.append(np.array([pid]))
                cols.append(np.array([q]))
                weights.append(np.array([max(dist[q], 1e-12)]))
    if _segment_ok(pb, pb.start, pb.goal, required):
        rows.append(np.array([s_id]))
        cols.append(np.array([g_id]))
        weights.append(np.array([max(float(np.linalg.norm(pb.goal - pb.start)), 1e-12)]))
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    w = np.concatenate(weights)
    return coo_matrix((w, (r, c)), shape=(n_nodes + 2, n_nodes + 2)).tocsr()


def _connected(pb: _Problem, required: float) -> bool:
    """Whether the start and goal are joined in the graph at ``required`` depth."""
    from scipy.sparse.csgraph import connected_components

    _, labels = connected_components(_graph(pb, required), directed=False)
    return bool(labels[-1] == labels[-2])


def _bottleneck_depth(pb: _Problem, low: float, high: float, tol: float) -> float | None:
    """Largest required depth in ``[low, high]`` (to ``tol``) with a path; ``None`` if none at ``low``."""
    if not _connected(pb, low):
        return None
    if _connected(pb, high):
        return high
    while high - low > tol:
        mid = 0.5 * (low + high)
        if _connected(pb, mid):
            low = mid
        else:
            high = mid
    return low


def _find_path(pb: _Problem, required: float) -> NDArray[np.float64] | None:
    """Shortest grid path at the required depth, shortcut; ``None`` if there is none."""
    from scipy.sparse.csgraph import dijkstra

    graph = _graph(pb, required)
    n_nodes = pb.nodes.shape[0]
    s_id, g_id = n_nodes, n_nodes + 1
    nodes = pb.nodes
    dist, pred = dijkstra(graph, directed=False, indices=s_id, return_predecessors=True)
    if not np.isfinite(dist[g_id]):
        return None
    order = [g_id]
    while order[-1] != s_id:
        order.append(int(pred[order[-1]]))
    order.reverse()
    all_points = np.concatenate([nodes, pb.start[None, :], pb.goal[None, :]])
    raw = all_points[order]
    # greedy shortcut: from each kept vertex jump to the farthest visible later one
    out = [raw[0]]
    k = 0
    last = raw.shape[0] - 1
    while k < last:
        nxt = last
        while nxt > k + 1 and not _segment_ok(pb, raw[k], raw[nxt], required):
            nxt -= 1
        out.append(raw[nxt])
        k = nxt
    return np.array(out)


def _resample(path: NDArray[np.float64], step: float) -> tuple[NDArray, NDArray]:
    """Points along the polyline at spacing about ``step`` (vertices kept), and their arc length."""
    pts = [path[0]]
    arc = [0.0]
    for a, b in zip(path[:-1], path[1:]):
        length = float(np.linalg.norm(b - a))
        count = max(1, int(math.ceil(length / step)))
        for t in np.arange(1, count + 1) / count:
            pts.append(a + t * (b - a))
            arc.append(arc[-1] + length / count)
    return np.array(pts), np.array(arc)


def _set_overlap(cloud: tuple[NDArray, NDArray], centre: NDArray, radius: float) -> tuple[float, NDArray]:
    """Depth of ``set /\\ B(centre, radius)`` over the set's sample cloud, and the best point."""
    pts, depth = cloud
    both = np.minimum(depth, radius - np.linalg.norm(pts - centre, axis=1))
    best = int(np.argmax(both))
    return float(both[best]), pts[best]


def _overlap_with(pb: _Problem, which: str, centre: NDArray, radius: float) -> tuple[float, NDArray]:
    """Depth of the overlap of a ball with the start set or the target, certified by a witness."""
    s = pb.first if which == "start" else pb.target
    cloud = pb.first_cloud if which == "start" else pb.target_cloud
    if isinstance(s, Ball):
        return ball_overlap_depth(centre, radius, s.center, s.radius)
    depth, witness = _set_overlap(cloud, centre, radius)
    # certify at the witness with the set itself
    exact = min(float(-s.value(witness)), radius - float(np.linalg.norm(witness - centre)))
    return min(depth, exact), witness


@dataclass(frozen=True)
class _Chain:
    balls: tuple[Ball, ...]
    overlaps: tuple[float, ...]
    witnesses: NDArray[np.float64]


def _build_chain(pb: _Problem, path: NDArray[np.float64], max_sets: int) -> _Chain | str:
    """Greedy ball chain along the path (module docstring, steps 2-3), or the reason it failed."""
    step = min(0.5 * pb.spacing, 0.5 * pb.overlap)
    q, arc = _resample(path, step)
    radius = _depth(pb.safe, q) - pb.clearance
    usable = radius >= pb.overlap
    if pb.first is None:
        contains = np.linalg.norm(q - pb.start, axis=1) <= radius - pb.margin
        ok = np.nonzero(usable & contains)[0]
        if ok.size == 0:
            return (f"no ball of radius >= overlap {pb.overlap:g} around the path contains the start "
                    f"{pb.start.tolist()} at depth {pb.margin:g}")
    else:
        found = [(j, *_overlap_with(pb, "start", q[j], radius[j])) for j in np.nonzero(usable)[0]]
        found = [f for f in found if f[1] >= pb.overlap]
        if not found:
            return f"no ball along the path overlaps the start set by {pb.overlap:g}"
        ok = np.array([f[0] for f in found])
        by_index = {f[0]: (f[1], f[2]) for f in found}
    score = arc + radius
    cur = int(ok[np.argmax(score[ok])])  # first maximum: deterministic
    balls = [Ball(q[cur], float(radius[cur]))]
    overlaps: list[float] = []
    witnesses: list[NDArray] = []
    if pb.first is not None:
        ov, wit = by_index[cur]
        overlaps.append(ov)
        witnesses.append(wit)
    n_limit = max_sets - (2 if pb.first is not None else 1)  # balls allowed (start set, target)
    while True:
        ov, wit = _overlap_with(pb, "target", balls[-1].center, balls[-1].radius)
        if ov >= pb.overlap:
            overlaps.append(ov)
            witnesses.append(wit)
            break
        if len(balls) >= n_limit:
            return f"the chain needs more than max_sets = {max_sets} sets"
        later = np.arange(cur + 1, q.shape[0])
        later = later[usable[later]]
        if later.size == 0:
            return f"the path ends without a ball overlapping the target by {pb.overlap:g}"
        c = balls[-1].center
        r = balls[-1].radius
        dist = np.linalg.norm(q[later] - c, axis=1)
        depth = np.minimum(np.minimum(r, radius[later]), 0.5 * (r + radius[later] - dist))
        good = later[depth >= pb.overlap]
        if good.size == 0:
            return (f"the path is too narrow after {np.round(c, 3).tolist()}: no later ball overlaps "
                    f"by {pb.overlap:g} (clearance {pb.clearance:g})")
        nxt = int(good[np.argmax(score[good])])
        ov, wit = ball_overlap_depth(c, r, q[nxt], radius[nxt])
        overlaps.append(ov)
        witnesses.append(wit)
        balls.append(Ball(q[nxt], float(radius[nxt])))
        cur = nxt
    return _Chain(tuple(balls), tuple(overlaps), np.array(witnesses))


def _segment_time(kept: Set, m_half: float, x: NDArray, p: NDArray, speed: float, lam: float | None) -> float:
    """Time of the straight line ``x -> p`` at the fastest speed the input and the kept set's CBF allow.

    The speed is ``speed`` where the line goes inwards in ``kept`` (depth not
    decreasing) and ``min(speed, lam depth / rate)`` where it goes outwards:
    the CBF row ``dh/dt <= -lam h`` of ``kept`` tightened by ``m_half`` lets the
    depth decrease at most at ``lam depth`` (``rate = grad h . direction``).
    """
    length = float(np.linalg.norm(p - x))
    if length == 0.0:
        return 0.0
    count = max(16, min(400, int(math.ceil(length / 0.01))))
    t = (np.arange(count) + 0.5) / count
    pts = x + t[:, None] * (p - x)
    h, grad = kept.value_and_gradient(pts)
    depth = np.maximum(-(np.asarray(h, dtype=float) + m_half), 0.0)
    rate = np.asarray(grad, dtype=float) @ ((p - x) / length)
    v = np.full(count, speed)
    if lam is not None:
        outward = rate > 1e-12
        with np.errstate(divide="ignore"):
            limit = np.where(depth > 0.0, lam * depth / np.where(outward, rate, 1.0), 0.0)
        v = np.where(outward, np.minimum(v, limit), v)
    if np.any(v <= 0.0):
        return math.inf
    return float(np.sum((length / count) / v))


def _leg_times(
    pb: _Problem, sets: Sequence[Set], witnesses: NDArray, speed: float, lam: float | None
) -> tuple[list[float], list[float]]:
    """Per leg: the distance bound ``l_k`` and the time bound (module docstring, step 5)."""
    m = pb.margin
    dim = pb.start.shape[0]
    directions = _sphere_points(dim, 64 if dim <= 2 else 128)
    lengths: list[float] = []
    times: list[float] = []
    for k in range(1, len(sets)):
        p = witnesses[k - 1]
        prev = sets[k - 1]
        if k == 1 and pb.first is None:
            starts = pb.start[None, :]
        elif k == 1:  # anywhere in the start set (tightened by m/2)
            if isinstance(prev, Ball):
                starts = np.concatenate([prev.center[None, :], prev.center + (prev.radius - m / 2) * directions])
            else:
                pts, depth = pb.first_cloud
                deep = pts[depth >= m / 2]
                starts = deep[:: max(1, deep.shape[0] // 256)] if deep.shape[0] else pb.start[None, :]
        else:  # where the previous phase delivers the state: the cap of prev (tightened by m) in sets[k-2]
            cap = prev.center + (prev.radius - m) * directions
            inside = np.asarray(sets[k - 2].value(cap), dtype=float) + m / 2 <= 0.0
            starts = np.concatenate([witnesses[k - 2][None, :], cap[inside]])
        lengths.append(float(np.max(np.linalg.norm(starts - p, axis=1))))
        if math.isinf(speed) and lam is None:
            times.append(0.0)
            continue
        times.append(max(_segment_time(prev, m / 2, x, p, speed, lam) for x in starts))
    return lengths, times


def _bounding_box_of(smooth: Set, exact: Set | None) -> tuple[NDArray, NDArray]:
    for s in (exact, smooth):
        if s is not None:
            box = s.bounding_box()
            if box is not None:
                return np.asarray(box[0], dtype=float), np.asarray(box[1], dtype=float)
    raise BridgeError("the start set has no bounding box: cannot bound the first leg; give a start point")


def _forward_offsets(dim: int) -> NDArray[np.int64]:
    offs = np.array(np.meshgrid(*([[-1, 0, 1]] * dim), indexing="ij")).reshape(dim, -1).T
    # keep one of each +-pair: first nonzero entry positive
    keep = []
    for o in offs:
        nz = np.nonzero(o)[0]
        if nz.size and o[nz[0]] > 0:
            keep.append(o)
    return np.array(keep, dtype=np.int64)


def _grid_edges(shape: tuple[int, ...], usable: NDArray[np.bool_]) -> NDArray[np.int64]:
    dim = len(shape)
    index = np.arange(int(np.prod(shape))).reshape(shape)
    edges = []
    for off in _forward_offsets(dim):
        src = tuple(slice(max(0, -o), s - max(0, o)) for o, s in zip(off, shape))
        dst = tuple(slice(max(0, o), s - max(0, -o)) for o, s in zip(off, shape))
        a = index[src].reshape(-1)
        b = index[dst].reshape(-1)
        ok = usable[a] & usable[b]
        edges.append(np.stack([a[ok], b[ok]], axis=1))
    return np.concatenate(edges) if edges else np.zeros((0, 2), dtype=np.int64)


def plan_bridge(
    start: Set | ArrayLike,
    target: Set,
    safe: Set,
    *,
    window: tuple[float, float],
    input_limits: InputPolytope | None = None,
    speed_bound: float | None = None,
    clearance: float = 0.1,
    max_sets: int = 64,
    margin: float = 0.05,
    overlap: float | None = None,
    bounds: tuple[ArrayLike, ArrayLike] | None = None,
    resolution: int | None = None,
    cbf_gain: float | None = 1.0,
) -> Bridge:
    """Plan bridging sets from ``start`` to ``target`` inside ``safe`` over ``window``.

    The construction and why each property holds are in the module docstring.

    Parameters
    ----------
    start : Set or array_like
        The start point, or a start set (the chain then begins with the set
        itself, smoothed if needed, and the path starts from a deep interior
        point of it).
    target : Set
        The set to reach by ``window[1]`` (exact; smoothed for the chain if needed).
    safe : Set
        The safe region (exact), with a distance-like ``h``.
    window : (float, float)
        ``(t0, t1)``: the chain starts at ``t0`` and reaches the target by ``t1``.
    input_limits : InputPolytope, optional
        Inputs of a single integrator; gives the guaranteed speed
        (:func:`guaranteed_speed`) when ``speed_bound`` is not given.
    speed_bound : float, optional
        Speed available in every direction (overrides ``input_limits``).
        Neither given: no time constraint, the window is split by leg length.
    clearance : float, default 0.1
        Every bridge ball stays this far from the boundary of ``safe``.
        Choose it above the gap of the smooth safe set the controller keeps
        plus ``margin / 2``.
    max_sets : int, default 64
        Largest number of sets in the chain (start set or first ball ... target).
    margin : float, default 0.05
        The controller margin the chain must carry (reach targets tightened by
        it, kept sets by half); the start point must lie this deep in the first ball.
    overlap : float, optional
        Required depth of each consecutive intersection; must exceed
        ``margin``. Default: ``2, 4`` and ``8`` times ``margin`` are tried and
        the chain with the least minimal time is kept (a deeper overlap means
        a shorter CBF-limited approach to each lens, a shallower one fewer sets).
    bounds : (array_like, array_like), optional
        Box searched for the path; default the bounding box of ``safe`` (or,
        when it is unbounded, a padded box around the start and target).
    resolution : int, optional
        Grid points per dimension; default 81 in 2-D, 31 in 3-D.
    cbf_gain : float or None, default 1.0
        The controller's fixed CBF gain ``lam`` (``ControllerOptions.cbf_gain``),
        used in the leg-time bound: the keep row of the set being held lets the
        state approach its boundary at most at ``lam`` times its depth.
        ``None``: time bound from the speed alone.

    Returns
    -------
    Bridge

    Raises
    ------
    BridgeError
        No path, a chain that needs too many sets, a window shorter than the
        chain's minimal time (the message gives the shortfall), a start or
        target not deep enough in the safe set, or a safe set whose ``h`` is not
        distance-like.
    """
    if not isinstance(safe, Set) or not isinstance(target, Set):
        raise TypeError("plan_bridge: target and safe must be Set instances")
    dim = safe.dim
    if target.dim != dim:
        raise BridgeError(f"target has dimension {target.dim}, the safe set {dim}")
    try:
        t0, t1 = (float(v) for v in window)
    except (TypeError, ValueError):
        raise BridgeError(f"window must be a pair (t0, t1), got {window!r}") from None
    if not (math.isfinite(t0) and math.isfinite(t1) and t1 > t0):
        raise BridgeError(f"window ({t0}, {t1}) must be finite with t1 > t0")
    clearance = float(clearance)
    margin = float(margin)
    overlaps = tuple(f * margin for f in _OVERLAP_FACTORS) if overlap is None else (float(overlap),)
    overlap = min(overlaps)
    for name, value in (("clearance", clearance), ("margin", margin), ("overlap", overlap)):
        if not (math.isfinite(value) and value > 0.0):
            raise BridgeError(f"{name} must be a positive number, got {value}")
    if overlap <= margin:
        raise BridgeError(f"overlap {overlap:g} must exceed margin {margin:g}")
    if cbf_gain is not None and not (math.isfinite(cbf_gain) and cbf_gain > 0.0):
        raise BridgeError(f"cbf_gain must be a positive number or None, got {cbf_gain}")
    if isinstance(max_sets, bool) or int(max_sets) != max_sets or max_sets < 2:
        raise BridgeError(f"max_sets must be an integer >= 2, got {max_sets!r}")
    max_sets = int(max_sets)

    if speed_bound is not None:
        speed = float(speed_bound)
        if not (speed > 0.0):
            raise BridgeError(f"speed_bound must be positive, got {speed_bound}")
    elif input_limits is not None:
        if input_limits.input_dim != dim:
            raise BridgeNotApplicable(
                f"input_limits act on {input_limits.input_dim} inputs; a single integrator in R^{dim} needs "
                f"{dim} (give speed_bound for other models)"
            )
        speed = guaranteed_speed(input_limits)
    else:
        speed = math.inf

    # start
    start_set: Set | None = start if isinstance(start, Set) else None
    start_point = None if start_set is not None else np.asarray(start, dtype=float).reshape(-1)
    if start_set is not None and start_set.dim != dim:
        raise BridgeError(f"start set has dimension {start_set.dim}, the safe set {dim}")
    if start_point is not None:
        if start_point.shape[0] != dim or not np.all(np.isfinite(start_point)):
            raise BridgeError(f"start must be a finite point in R^{dim}, got {start_point.tolist()}")

    # search box and grid
    if bounds is not None:
        lower = np.asarray(bounds[0], dtype=float).reshape(-1)
        upper = np.asarray(bounds[1], dtype=float).reshape(-1)
    else:
        box = safe.bounding_box()
        if box is not None:
            lower, upper = (np.asarray(v, dtype=float) for v in box)
        else:
            pts = [start_point] if start_point is not None else []
            for s in (start_set, target):
                if s is None:
                    continue
                b = s.bounding_box()
                if b is None:
                    c = _set_centre(s)
                    if c is None:
                        raise BridgeError(f"cannot bound the search for {s.describe()}; pass bounds")
                    b = (c, c)
                pts.extend([np.asarray(b[0], dtype=float), np.asarray(b[1], dtype=float)])
            pts = np.array(pts)
            lower, upper = pts.min(axis=0), pts.max(axis=0)
            pad = max(1.0, 0.5 * float(np.max(upper - lower)))
            lower, upper = lower - pad, upper + pad
    if lower.shape[0] != dim or upper.shape[0] != dim or np.any(upper <= lower):
        raise BridgeError(f"bounds must be two points of R^{dim} with lower < upper")
    if resolution is None:
        resolution = {1: 401, 2: 81, 3: 31}.get(dim, max(5, int(round(20000 ** (1.0 / dim)))))
    if resolution < 5:
        raise BridgeError(f"resolution must be at least 5 grid points per dimension, got {resolution}")
    nodes, spacing, shape = _grid(lower, upper, int(resolution))
    node_depth = _depth(safe, nodes)

    # the smooth start set and target, with sample clouds for overlap depths
    cloud_count = {1: 400, 2: 4000, 3: 12000}.get(dim, 20000)
    first = _smooth(start_set) if start_set is not None else None
    first_cloud = None
    if first is not None and not isinstance(first, Ball):
        lo, hi = _bounding_box_of(first, start_set)
        first_cloud = _cloud(first, lo, hi, cloud_count)
    target_s = _smooth(target)
    target_cloud = None
    if not isinstance(target_s, Ball):
        tb = target_s.bounding_box() or target.bounding_box()
        lo, hi = (np.asarray(v, dtype=float) for v in tb) if tb is not None else (lower, upper)
        target_cloud = _cloud(target_s, np.maximum(lo, lower), np.minimum(hi, upper), cloud_count)
        if target_cloud[0].shape[0] == 0:
            raise BridgeError(f"no sampled point of the target {target.describe()} lies in the search box")

    def deep_point(s: Set, cloud, need: float, what: str) -> tuple[NDArray, float]:
        """Point maximising min(depth in s, depth in safe - clearance)."""
        cand = [nodes]
        centre = _set_centre(s)
        if centre is not None and centre.shape[0] == dim:
            cand.append(centre[None, :])
        if cloud is not None and cloud[0].shape[0]:
            cand.append(cloud[0])
        pts = np.concatenate(cand)
        score = np.minimum(-np.asarray(s.value(pts), dtype=float), _depth(safe, pts) - clearance)
        best = int(np.argmax(score))
        if score[best] < need:
            raise BridgeError(
                f"the {what} {s.describe()} does not meet the safe region deeply enough: the best point found, "
                f"{np.round(pts[best], 4).tolist()}, is {score[best]:.3g} deep in it and in the safe set less "
                f"the clearance {clearance:g}; the chain needs {need:g}"
            )
        return pts[best], float(score[best])

    if start_point is None:
        start_point, _ = deep_point(first, first_cloud, overlap, "start set")
    start_depth = float(_depth(safe, start_point))
    if start_set is None and start_depth < clearance + margin:
        where = f"only {start_depth:.3g} inside" if start_depth >= 0 else f"{-start_depth:.3g} outside"
        raise BridgeError(
            f"the start {start_point.tolist()} is {where} the safe set; a first bridge ball "
            f"must keep clearance {clearance:g} and hold the start {margin:g} deep: {clearance + margin:g} needed"
        )
    goal, _ = deep_point(target_s, target_cloud, overlap, "target")
    goal_depth = float(_depth(safe, goal))

    # grid edges with sampled interior depths, reduced once to the largest required depth each passes
    relaxed_nodes = np.minimum(start_depth + _RELAX_SLOPE * np.linalg.norm(nodes - start_point, axis=1),
                               goal_depth + _RELAX_SLOPE * np.linalg.norm(nodes - goal, axis=1))
    node_key = np.where(node_depth >= relaxed_nodes - 1e-12, np.inf, node_depth)
    floor_depth = min(clearance, start_depth, goal_depth)
    edges = _grid_edges(shape, node_depth >= floor_depth)
    t = (np.arange(1, _EDGE_SAMPLES + 1) / (_EDGE_SAMPLES + 1))[None, :, None]
    edge_key = np.minimum(node_key[edges[:, 0]], node_key[edges[:, 1]])
    for chunk in range(0, edges.shape[0], 50_000):
        e = edges[chunk : chunk + 50_000]
        a = nodes[e[:, 0]][:, None, :]
        samples = a + t * (nodes[e[:, 1]][:, None, :] - a)
        depth = _depth(safe, samples.reshape(-1, dim)).reshape(samples.shape[:2])
        relaxed = np.minimum(start_depth + _RELAX_SLOPE * np.linalg.norm(samples - start_point, axis=2),
                             goal_depth + _RELAX_SLOPE * np.linalg.norm(samples - goal, axis=2))
        key = np.where(depth >= relaxed - 1e-12, np.inf, depth).min(axis=1)
        edge_key[chunk : chunk + 50_000] = np.minimum(edge_key[chunk : chunk + 50_000], key)

    pb = _Problem(
        safe, nodes, node_depth, node_key, spacing, edges, edge_key, start_point, start_depth, goal, goal_depth,
        clearance, overlap, margin, first, first_cloud, target_s, target_cloud,
    )

    least = clearance + 2.0 * min(overlaps)
    failures: list[str] = []
    bottleneck = _bottleneck_depth(pb, least, max(least, float(node_depth.max())), 0.25 * spacing)
    if bottleneck is None:
        raise BridgeError(
            f"no collision-free path from {np.round(start_point, 4).tolist()} to the target {target.describe()} "
            f"keeps depth {least:g} (clearance {clearance:g} plus twice the overlap {min(overlaps):g}) in the safe "
            f"set on the grid of spacing {spacing:.3g}: the target is unreachable, or the passage is too narrow "
            "(try a smaller clearance or a finer resolution)"
        )
    best: tuple | None = None
    for fraction in _DEPTH_FRACTIONS:
        required = least + fraction * (bottleneck - least)
        path = _find_path(pb, required)
        if path is None:
            failures.append(f"depth {required:.3g}: no path")
            continue
        for ov in overlaps:
            attempt = replace(pb, overlap=ov)
            chain = _build_chain(attempt, path, max_sets)
            if isinstance(chain, str):
                failures.append(f"depth {required:.3g}, overlap {ov:g}: {chain}")
                continue
            sets: tuple[Set, ...] = ((first,) if first is not None else ()) + chain.balls + (target_s,)
            legs, times = _leg_times(attempt, sets, chain.witnesses, speed, cbf_gain)
            need = sum(times)
            key = (need, len(sets))
            if best is None or key < best[0]:
                best = (key, path, chain, sets, legs, times)
    if best is None:
        raise BridgeError(
            f"no bridge from {np.round(start_point, 4).tolist()} to {target.describe()} found at clearance "
            f"{clearance:g}, overlap {'/'.join(f'{v:g}' for v in overlaps)}, grid spacing {spacing:.3g} "
            f"({'; '.join(failures)}); try a smaller clearance or a finer resolution"
        )
    (need, _), path, chain, sets, legs, times = best
    if need > t1 - t0:
        raise BridgeError(
            f"the window [{t0:g}, {t1:g}] ({t1 - t0:.4g} s) is too short by {need - (t1 - t0):.4g} s: the fastest "
            f"bridge found ({len(sets)} sets, path length "
            f"{float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1))):.3f}) needs at least {need:.4g} s "
            f"at speed {speed:g}" + ("" if cbf_gain is None else f" with CBF gain {cbf_gain:g}")
        )
    # verify that every ball lies in the safe set (sampled surface, exact safe set)
    directions = _sphere_points(dim, 512 if dim <= 3 else 2048)
    worst = math.inf
    for ball in chain.balls:
        h = np.asarray(safe.value(ball.center + ball.radius * directions), dtype=float)
        if float(h.max()) > 0.0:
            raise BridgeError(
                f"bridge ball {ball.describe()} reaches h_safe = {float(h.max()):.3g} > 0 although its centre "
                f"is {float(_depth(safe, ball.center)):.3g} deep: the safe set's h is not distance-like"
            )
        worst = min(worst, float(-h.max()))
    # split the window: each leg its minimal time plus a share of the slack proportional to it
    weights = np.asarray(times if sum(times) > 0.0 else legs, dtype=float)
    if not np.sum(weights) > 0.0:
        weights = np.ones(len(legs))
    weights = np.maximum(weights, 1e-9 * float(np.sum(weights)))
    fractions = np.cumsum(weights) / np.sum(weights)
    deadlines = (t0,) + tuple(float(t0 + (t1 - t0) * f) for f in fractions[:-1]) + (t1,)
    return Bridge(
        sets=sets,
        deadlines=deadlines,
        path=path,
        length=float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1))),
        min_overlap=float(min(chain.overlaps)),
        min_clearance=worst,
        overlaps=chain.overlaps,
        witnesses=chain.witnesses,
        leg_lengths=tuple(legs),
        leg_times=tuple(times),
        speed=speed,
        cbf_gain=cbf_gain,
        start=start_point,
        start_set=start_set,
        target=target,
        safe=safe,
        clearance=clearance,
        margin=margin,
        window=(t0, t1),
    )


# -------------------------------------------------------------------- figures
def draw_bridge(ax, bridge: Bridge, *, color: str = "tab:purple", label: str | None = "bridge") -> list:
    """Draw a 2-D bridge on a Matplotlib Axes: balls dashed, path dotted, witnesses as dots.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        Target axes (object-oriented API; no pyplot state is touched).
    bridge : Bridge
        A bridge in ``R^2``.
    color : str
        Colour of the balls and the path.
    label : str or None
        Legend label of the path.

    Returns
    -------
    list
        The artists added.
    """
    from matplotlib.patches import Circle  # local import: no import-time cost or side effect

    if bridge.start.shape[0] != 2:
        raise ValueError(f"draw_bridge draws 2-D bridges; this one is {bridge.start.shape[0]}-D")
    artists = []
    for s in bridge.sets:
        if isinstance(s, Ball):
            patch = Circle(tuple(s.center), s.radius, fill=False, linestyle="--", linewidth=0.9, edgecolor=color)
            ax.add_patch(patch)
            artists.append(patch)
    (line,) = ax.plot(bridge.path[:, 0], bridge.path[:, 1], linestyle=":", color=color, linewidth=1.5, label=label)
    artists.append(line)
    if bridge.witnesses.size:
        (dots,) = ax.plot(bridge.witnesses[:, 0], bridge.witnesses[:, 1], linestyle="none", marker=".",
                          color=color, markersize=4)
        artists.append(dots)
    return artists
