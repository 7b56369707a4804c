r"""A chain of overlapping balls along a path, and the time each leg needs (steps 2, 3 and 5 of a bridge).

Problem solved
--------------
Cover a collision-free path by Euclidean balls inside the safe set, from a
start (point or set) to a target, consecutive sets meeting with a certified
depth: the assumption ``S_i \cap S_{i+1} \neq \emptyset`` of Theorem 5 of
Garg and Panagou (CDC 2019), with room for the controller's margins. Then
bound, for a single integrator, the time each leg of the chain needs.

Key idea
--------
A ball centred at ``c`` with radius ``-h_safe(c) - clearance`` lies in the
safe set because ``h_safe`` is distance-like (docs/method.md, Conventions).
The next ball is the one reaching farthest along the path among those whose
lens with the current ball is at least ``overlap`` deep
([`ball_overlap_depth`][stlqp.plan.chain.ball_overlap_depth]). A leg's time is the integral of ``ds / speed``
along straight lines to its witness, the speed bounded by the input and by
the CBF row of the ball being held.

The construction and the proofs are in ``docs/bridging.md`` (steps 2 to 5);
see docs/method.md (Bridging).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.core.grid import grid_points
from stlqp.plan.gridsearch import safe_depth
from stlqp.sets.base import Set
from stlqp.sets.smooth import Ball

__all__ = [
    "Chain",
    "ChainSpec",
    "SampledSet",
    "ball_overlap_depth",
    "build_chain",
    "leg_times",
    "sample_cloud",
    "segment_times",
    "sphere_points",
]


def ball_overlap_depth(c1: ArrayLike, r1: float, c2: ArrayLike, r2: float) -> tuple[float, NDArray[np.float64]]:
    """Depth of the intersection of two Euclidean balls, and a point of that depth.

    The depth is ``max_x min(r1 - |x - c1|, r2 - |x - c2|)``, the radius of the
    largest ball inside both (negative when they are apart). With ``D = |c1 -
    c2|`` it is ``min(r1, r2, (r1 + r2 - D) / 2)``. Proof (elementary). Upper
    bound, for every ``x``: the minimum is at most each term, so at most ``r1``
    and ``r2``, and at most their average, ``(r1 + r2 - |x - c1| - |x -
    c2|)/2 <= (r1 + r2 - D)/2`` by the triangle inequality. Attained: on the
    segment, at distance ``a`` from ``c1``, the terms are ``r1 - a`` and ``r2
    - D + a``; at ``a = clip((r1 - r2 + D)/2, 0, D)`` their minimum equals the
    bound (the clipped cases are those where one ball holds the other's
    centre that deeply).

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


def sphere_points(dim: int, count: int) -> NDArray[np.float64]:
    """Deterministic, roughly uniform unit vectors in ``R^dim``.

    Parameters
    ----------
    dim : int
        Dimension.
    count : int
        Number of vectors (ignored in 1-D, where they are ``-1`` and ``1``).

    Returns
    -------
    ndarray, shape (count, dim)
        Equally spaced angles in 2-D; in 3-D the Fibonacci lattice (golden
        angle ``pi (3 - sqrt 5)``, heights uniform in ``[-1, 1]``; Gonzalez,
        "Measurement of areas on a sphere using Fibonacci and latitude-longitude
        lattices", Math. Geosci. 42, 2010); above, normalised Gaussian samples
        of a fixed seed.
    """
    if dim == 1:
        return np.array([[-1.0], [1.0]])
    if dim == 2:
        angles = np.linspace(0.0, 2.0 * math.pi, count, endpoint=False)
        return np.stack([np.cos(angles), np.sin(angles)], axis=1)
    if dim == 3:
        i = np.arange(count) + 0.5
        z = 1.0 - 2.0 * i / count
        rho = np.sqrt(1.0 - z * z)
        phi = math.pi * (3.0 - math.sqrt(5.0)) * i
        return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)
    pts = np.random.default_rng(12345).standard_normal((count, dim))
    return pts / np.linalg.norm(pts, axis=1, keepdims=True)


def sample_cloud(
    set_: Set, lower: NDArray[np.float64], upper: NDArray[np.float64], count: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Grid points of a box that lie in ``set_``, with their depth ``-h``.

    Parameters
    ----------
    set_ : Set
        The set sampled.
    lower, upper : ndarray, shape (n,)
        The box.
    count : int
        About this many grid points (at least 3 per dimension).

    Returns
    -------
    points : ndarray, shape (M, n)
    depth : ndarray, shape (M,)
        ``-h > 0`` at the points.
    """
    dim = lower.shape[0]
    per_dim = max(3, round(count ** (1.0 / dim)))
    pts, _, _ = grid_points(lower, upper, per_dim)
    depth = -np.asarray(set_.value(pts), dtype=float)
    keep = depth > 0.0
    return pts[keep], depth[keep]


@dataclass(frozen=True, eq=False)
class SampledSet:
    """An end of the chain (smooth start set or target), with samples of its interior unless it is a ball.

    Attributes
    ----------
    region : Set
        The smooth set.
    cloud : (ndarray, ndarray) or None
        ``(points, depth)`` from [`sample_cloud`][stlqp.plan.chain.sample_cloud]; ``None`` for a
        [`Ball`][stlqp.sets.smooth.Ball].
    """

    region: Set
    cloud: tuple[NDArray[np.float64], NDArray[np.float64]] | None

    def overlap(self, centre: NDArray[np.float64], radius: float) -> tuple[float, NDArray[np.float64]]:
        """Depth of ``region /\\ B(centre, radius)``, certified at a witness point.

        Parameters
        ----------
        centre : ndarray, shape (n,)
        radius : float

        Returns
        -------
        depth : float
            Exact for a ball ([`ball_overlap_depth`][stlqp.plan.chain.ball_overlap_depth]); otherwise the best
            over the cloud, lowered to what the exact ``h`` of ``region`` gives
            at the witness.
        witness : ndarray, shape (n,)
        """
        s = self.region
        if isinstance(s, Ball):
            return ball_overlap_depth(centre, radius, s.center, s.radius)
        if self.cloud is None:  # only a Ball goes unsampled
            raise ValueError(f"{s.describe()} is not a ball and has no samples")
        pts, depth = self.cloud
        both = np.minimum(depth, radius - np.linalg.norm(pts - centre, axis=1))
        best = int(np.argmax(both))
        witness = pts[best]
        exact = min(float(-s.value(witness)), radius - float(np.linalg.norm(witness - centre)))
        return min(float(both[best]), exact), witness


@dataclass(frozen=True)
class ChainSpec:
    """What a chain along a path must satisfy.

    Attributes
    ----------
    safe : Set
        The safe region (distance-like ``h``).
    start : ndarray, shape (n,)
        The start point (for a start set: the interior point the path starts from).
    spacing : float
        Grid spacing of the path search; the path is sampled at ``min(spacing, overlap) / 2``.
    clearance : float
        Every ball keeps this distance from the boundary of ``safe``.
    overlap : float
        Required depth of each consecutive intersection.
    margin : float
        The controller margin (a start point must lie this deep in the first ball).
    first : SampledSet or None
        The smooth start set; ``None`` for a start point.
    target : SampledSet
        The smooth target, the last set of the chain.
    max_radius : float
        The largest radius of a ball (``inf``: ``depth - clearance``). A smaller ball ``B(c, min(r, rho))``
        lies in ``B(c, r)``, so it keeps the clearance too; a double integrator's chain is certified with
        small balls where large ones are not (docs/method.md, Leg times of relative degree 2).
    """

    safe: Set
    start: NDArray[np.float64]
    spacing: float
    clearance: float
    overlap: float
    margin: float
    first: SampledSet | None
    target: SampledSet
    max_radius: float = math.inf


@dataclass(frozen=True)
class Chain:
    """The balls between the start and the target, and how consecutive sets meet.

    Attributes
    ----------
    balls : tuple of Ball
        The bridge balls in order (start set and target excluded).
    overlaps : tuple of float
        Depth of each consecutive intersection (start set or first ball ... target).
    witnesses : ndarray, shape (K, n)
        A point of each intersection at that depth.
    """

    balls: tuple[Ball, ...]
    overlaps: tuple[float, ...]
    witnesses: NDArray[np.float64]


@dataclass(frozen=True)
class _Candidates:
    """Sampled path points as candidate ball centres (``docs/bridging.md``, step 2)."""

    centres: NDArray[np.float64]
    radius: NDArray[np.float64]  # depth of the centre less the clearance
    usable: NDArray[np.bool_]  # radius at least the overlap
    score: NDArray[np.float64]  # arc length plus radius: how far along the path a ball reaches


def _resample(path: NDArray[np.float64], step: float) -> tuple[NDArray, NDArray]:
    """Points along the polyline at spacing about ``step`` (vertices kept), and their arc length."""
    pts = [path[0]]
    arc = [0.0]
    for a, b in itertools.pairwise(path):
        length = float(np.linalg.norm(b - a))
        count = max(1, math.ceil(length / step))
        for t in np.arange(1, count + 1) / count:
            pts.append(a + t * (b - a))
            arc.append(arc[-1] + length / count)
    return np.array(pts), np.array(arc)


def _candidates(spec: ChainSpec, path: NDArray[np.float64]) -> _Candidates:
    q, arc = _resample(path, min(0.5 * spec.spacing, 0.5 * spec.overlap))
    radius = np.minimum(safe_depth(spec.safe, q) - spec.clearance, spec.max_radius)
    return _Candidates(q, radius, radius >= spec.overlap, arc + radius)


def _first_ball(spec: ChainSpec, cand: _Candidates) -> tuple[int, tuple[float, NDArray] | None] | str:
    """Index of the first ball, and its overlap with the start set (if any); or why there is none.

    For a start point: the ball must hold it ``margin`` deep. For a start set:
    the ball must overlap it by ``overlap``. Among those, the one reaching
    farthest along the path (first maximum: deterministic).
    """
    q, radius = cand.centres, cand.radius
    if spec.first is None:
        contains = np.linalg.norm(q - spec.start, axis=1) <= radius - spec.margin
        ok = np.nonzero(cand.usable & contains)[0]
        if ok.size == 0:
            return (
                f"no ball of radius >= overlap {spec.overlap:g} around the path contains the start "
                f"{spec.start.tolist()} at depth {spec.margin:g}"
            )
        return int(ok[np.argmax(cand.score[ok])]), None
    found = [(int(j), *spec.first.overlap(q[j], radius[j])) for j in np.nonzero(cand.usable)[0]]
    found = [f for f in found if f[1] >= spec.overlap]
    if not found:
        return f"no ball along the path overlaps the start set by {spec.overlap:g}"
    ok = np.array([f[0] for f in found])
    by_index = {f[0]: (f[1], f[2]) for f in found}
    cur = int(ok[np.argmax(cand.score[ok])])
    return cur, by_index[cur]


def _next_ball(spec: ChainSpec, cand: _Candidates, cur: int, ball: Ball) -> int | str:
    """Index of the later candidate reaching farthest among those overlapping ``ball`` by ``overlap``.

    The lens depth is ``min(r_1, r_2, (r_1 + r_2 - D)/2)``
    ([`ball_overlap_depth`][stlqp.plan.chain.ball_overlap_depth]).
    """
    later = np.arange(cur + 1, cand.centres.shape[0])
    later = later[cand.usable[later]]
    if later.size == 0:
        return f"the path ends without a ball overlapping the target by {spec.overlap:g}"
    c, r = ball.center, ball.radius
    dist = np.linalg.norm(cand.centres[later] - c, axis=1)
    depth = np.minimum(np.minimum(r, cand.radius[later]), 0.5 * (r + cand.radius[later] - dist))
    good = later[depth >= spec.overlap]
    if good.size == 0:
        return (
            f"the path is too narrow after {np.round(c, 3).tolist()}: no later ball overlaps "
            f"by {spec.overlap:g} (clearance {spec.clearance:g})"
        )
    return int(good[np.argmax(cand.score[good])])


def build_chain(spec: ChainSpec, path: NDArray[np.float64], max_sets: int) -> Chain | str:
    """Greedy ball chain along the path (``docs/bridging.md``, steps 2 and 3), or the reason it failed.

    Parameters
    ----------
    spec : ChainSpec
        The requirements.
    path : ndarray, shape (P, n)
        Waypoints from the start to the goal.
    max_sets : int
        Largest number of sets (start set or first ball ... target).

    Returns
    -------
    Chain or str
        The chain, or a sentence saying why none was built along this path.
    """
    cand = _candidates(spec, path)
    first = _first_ball(spec, cand)
    if isinstance(first, str):
        return first
    cur, start_link = first
    balls = [Ball(cand.centres[cur], float(cand.radius[cur]))]
    links = [] if start_link is None else [start_link]
    n_limit = max_sets - (2 if spec.first is not None else 1)  # balls allowed (start set, target)
    while True:
        ov, wit = spec.target.overlap(balls[-1].center, balls[-1].radius)
        if ov >= spec.overlap:
            links.append((ov, wit))
            break
        if len(balls) >= n_limit:
            return f"the chain needs more than max_sets = {max_sets} sets"
        nxt = _next_ball(spec, cand, cur, balls[-1])
        if isinstance(nxt, str):
            return nxt
        links.append(ball_overlap_depth(balls[-1].center, balls[-1].radius, cand.centres[nxt], cand.radius[nxt]))
        balls.append(Ball(cand.centres[nxt], float(cand.radius[nxt])))
        cur = nxt
    return Chain(tuple(balls), tuple(ov for ov, _ in links), np.array([wit for _, wit in links]))


def segment_times(
    kept: Set, m_half: float, starts: NDArray, p: NDArray, speed: float, lam: float | None
) -> NDArray[np.float64]:
    """Time of each straight line ``x -> p`` (``x`` a row of ``starts``) at the fastest speed the input and
    the kept set's CBF allow.

    The speed is ``speed`` where the line goes inwards in ``kept`` (depth not
    decreasing) and ``min(speed, lam depth / rate)`` where it goes outwards:
    the CBF row ``dh/dt <= -lam h`` (paper, QP u P2, with the fixed gain
    ``lam`` of docs/method.md, "The two formulations") of ``kept`` tightened by
    ``m_half`` lets the depth decrease at most at ``lam depth`` (``rate =
    grad h . direction``). The time is the midpoint rule for ``int ds / v``
    over ``max(16, min(400, ceil(length / 0.01)))`` cells per line; the samples of
    all lines are evaluated in one call of ``kept`` (one call per line costs the set's fixed
    overhead each time).
    """
    starts = np.atleast_2d(np.asarray(starts, dtype=float))
    delta = p - starts
    lengths = np.linalg.norm(delta, axis=1)
    out = np.zeros(starts.shape[0])
    moving = np.flatnonzero(lengths > 0.0)
    if not moving.size:
        return out
    counts = np.maximum(16, np.minimum(400, np.ceil(lengths[moving] / 0.01))).astype(np.int64)
    owner = np.repeat(np.arange(moving.size), counts)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    t = (np.arange(owner.size) - first[owner] + 0.5) / counts[owner]
    line = moving[owner]
    pts = starts[line] + t[:, None] * delta[line]
    h, grad = kept.value_and_gradient(pts)
    depth = np.maximum(-(np.asarray(h, dtype=float) + m_half), 0.0)
    direction = delta[line] / lengths[line][:, None]
    rate = np.einsum("ij,ij->i", np.broadcast_to(np.asarray(grad, dtype=float), pts.shape), direction)
    v = np.full(owner.size, speed)
    if lam is not None:
        outward = rate > 1e-12
        with np.errstate(divide="ignore"):
            limit = np.where(depth > 0.0, lam * depth / np.where(outward, rate, 1.0), 0.0)
        v = np.where(outward, np.minimum(v, limit), v)
    with np.errstate(divide="ignore"):
        cell = np.where(v > 0.0, (lengths[line] / counts[owner]) / np.where(v > 0.0, v, 1.0), np.inf)
    out[moving] = np.add.reduceat(cell, first)
    return out


def _leg_starts(
    spec: ChainSpec, sets: Sequence[Set], witnesses: NDArray, k: int, directions: NDArray
) -> NDArray[np.float64]:
    """Points where leg ``k`` may start (``docs/bridging.md``, step 5).

    Leg 1: the start point, or samples of the start set tightened by
    ``margin / 2``. Leg ``k > 1``: where the previous phase delivers the
    state, the previous witness and the cap of ``S_{k-1}`` tightened by
    ``margin`` that lies in ``S_{k-2}`` tightened by ``margin / 2``.
    """
    m = spec.margin
    prev = sets[k - 1]
    first = spec.first
    if k == 1:
        if first is None:
            return spec.start[None, :]
        if isinstance(prev, Ball):
            return np.concatenate([prev.center[None, :], prev.center + (prev.radius - m / 2) * directions])
        if first.cloud is None:  # only a Ball goes unsampled
            raise ValueError(f"the start set {prev.describe()} is not a ball and has no samples")
        pts, depth = first.cloud
        deep = pts[depth >= m / 2]
        return deep[:: max(1, deep.shape[0] // 256)] if deep.shape[0] else spec.start[None, :]
    if not isinstance(prev, Ball):  # S_1 ... S_{K-1} are the chain's balls
        raise TypeError(f"set {k - 1} of a chain must be a Ball, got {prev.describe()}")
    cap = prev.center + (prev.radius - m) * directions
    inside = np.asarray(sets[k - 2].value(cap), dtype=float) + m / 2 <= 0.0
    return np.concatenate([witnesses[k - 2][None, :], cap[inside]])


def leg_times(
    spec: ChainSpec, sets: Sequence[Set], witnesses: NDArray, speed: float, lam: float | Sequence[float] | None
) -> tuple[list[float], list[float]]:
    """Per leg: the distance bound ``l_k`` and the time bound (``docs/bridging.md``, step 5).

    Parameters
    ----------
    spec : ChainSpec
        The chain's requirements (start, margin, start set).
    sets : sequence of Set
        ``S_0, ..., S_K``.
    witnesses : ndarray, shape (K, n)
        ``witnesses[k-1]`` in ``S_{k-1}`` and ``S_k``: the end of leg ``k``.
    speed : float
        Speed available in every direction (``inf``: none).
    lam : float, sequence of float, or None
        CBF gain of the held sets, or one per leg (``None``: speed alone).

    Returns
    -------
    lengths : list of float
        Largest distance from a start of leg ``k`` to its witness.
    times : list of float
        Largest time over those starts (0 with neither speed nor gain).
    """
    dim = spec.start.shape[0]
    directions = sphere_points(dim, 64 if dim <= 2 else 128)
    lengths: list[float] = []
    times: list[float] = []
    for k in range(1, len(sets)):
        p = witnesses[k - 1]
        starts = _leg_starts(spec, sets, witnesses, k, directions)
        lengths.append(float(np.max(np.linalg.norm(starts - p, axis=1))))
        if math.isinf(speed) and lam is None:
            times.append(0.0)
            continue
        gain = lam[k - 1] if isinstance(lam, Sequence) else lam
        times.append(float(segment_times(sets[k - 1], spec.margin / 2, starts, p, speed, gain).max()))
    return lengths, times
