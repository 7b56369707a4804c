"""How deep the deepest common point of some sets lies.

Problem solved
--------------
The assumption checks of a schedule ([`stlqp.logic.checks`][stlqp.logic.checks]) ask whether
sets that must hold together share a point (paper, Section IV before
Problem 2: ``S_i`` meets ``S_{i+1}``), and the bridge planner
([`stlqp.plan.planning`][stlqp.plan.planning]) needs such a point.
[`intersection_depth`][stlqp.logic.depth.intersection_depth] answers with the depth
``max_x -max_i h_i(x)`` and a point attaining it: positive when the sets
intersect (the point is that deep in each), negative when they do not (no
point is within ``|depth|`` of all of them, as ``h_i(y) <= dist(y, S_i)``).

It is exact for one ball or ellipse and for two balls,
``min((r1 + r2 - |c1 - c2|)/2, r1, r2)``, read at the centre for one soft
1-ball (its ``h`` is least there), and numerical otherwise: SLSQP on
the epigraph form ``min t s.t. h_i(x) <= t`` from several starts, then a
Nelder-Mead polish of ``max_i h_i``; for many sets (a field of obstacles)
on a working set of those that bind, grown from the sets violated at the
point found (constraint generation). Its use in the checks: ``docs/method.md``,
"Spatio-temporal tasks" (assumption checks, item 2).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.sets.base import Complement, Set, Tightened, kept_value
from stlqp.sets.batch import values as batch_values
from stlqp.sets.composed import OnCoordinates
from stlqp.sets.dependencies import coordinate_groups, restricted, set_dependencies
from stlqp.sets.nonsmooth import Box, NormBall
from stlqp.sets.smooth import Ball, Ellipse
from stlqp.sets.smoothing import SoftL1Ball, SoftMaxAffine

__all__ = ["intersection_depth", "values_at"]


def _ball_params(s: Set) -> tuple[NDArray[np.float64], float] | None:
    """``(c, r)`` with ``h = |x - c| - r`` (``r`` may be <= 0), else None."""
    if isinstance(s, Ball):
        return s.center, float(s.radius)
    if isinstance(s, Tightened):
        inner = _ball_params(s.base)
        if inner is not None:
            return inner[0], inner[1] - float(s.margin)
    return None


def _single_closed(s: Set) -> tuple[float, NDArray[np.float64]] | None:
    """Depth ``max_x -h(x)`` of one ball, ellipse, box, 1- or infinity-norm ball or soft 1-ball (tightened or not).

    The soft 1-ball's ``h = (1/k) sum_j log(2 cosh(k z_j)) - r/sqrt(n) - shift``, ``z = (x - c)/sqrt(n)``
    ([`SoftL1Ball`][stlqp.sets.smoothing.SoftL1Ball]), is a sum of functions each even and convex in one
    ``z_j``, so least at ``z = 0``: its depth is ``-h(c)``, evaluated as the numerical search evaluates it.
    """
    shift = 0.0
    base = s
    while isinstance(base, Tightened):
        shift += float(base.margin)
        base = base.base
    if isinstance(base, Ball):
        return float(base.radius) - shift, base.center.copy()
    if isinstance(base, Ellipse):
        return float(base.semi_axes.min()) - shift, base.center.copy()
    if isinstance(base, Box):  # the exact signed distance: deepest at the centre, by half the smallest side
        lower, upper = np.asarray(base.lower, dtype=float), np.asarray(base.upper, dtype=float)
        return float(np.min(upper - lower)) / 2.0 - shift, (lower + upper) / 2.0
    if isinstance(base, NormBall) and base.p in (1.0, math.inf):  # the signed Euclidean distance: the inradius
        inradius = float(base.radius) if math.isinf(base.p) else float(base.radius) / math.sqrt(base.dim)
        return inradius - shift, np.asarray(base.center, dtype=float).copy()
    if isinstance(base, SoftL1Ball):  # least at its centre (docstring); -h of the whole set there, tightenings included
        x = base.center.copy()
        return -float(s.value_and_gradient_list(x.tolist())[0]), x
    if isinstance(base, SoftMaxAffine) and base.bounding_box() is not None:
        found = _soft_polytope_deepest(base)
        if found is not None:
            return found[0] - shift, found[1]
    if isinstance(base, OnCoordinates):  # a cylinder over the inner set: as deep as the inner set, anywhere else
        inner = _single_closed(base.inner)
        if inner is not None:
            x = np.zeros(base.state_dim)
            x[list(base.coordinates)] = inner[1]
            return inner[0] - shift, x
    return None


def _soft_polytope_deepest(region: SoftMaxAffine) -> tuple[float, NDArray[np.float64]] | None:
    """``max_x -h(x)`` of a bounded soft-max polytope and its point, by damped Newton steps.

    ``h = (1/k) log sum_i exp(k (a_i.x - b_i)) - shift`` is smooth and convex (Boyd and Vandenberghe 2004,
    Sec. 3.1.5), with gradient ``A' p`` and Hessian ``k (A' diag(p) A - A' p p' A)``, ``p`` the softmax
    weights; on a bounded polytope it has a minimiser, which Newton's method with a backtracking line
    search reaches (Boyd and Vandenberghe, Sec. 9.5). The depth is ``-h`` evaluated at the point found (a
    witness, like every answer of this module); ``None`` when the steps do not settle (the search decides).
    """
    A, b, k = region.normals, region.offsets, region.k
    lower, upper = region.bounding_box()  # type: ignore[misc]  # bounded: checked by the caller

    def value(x: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
        z = k * (A @ x - b)
        top = float(z.max())
        w = np.exp(z - top)
        total = float(w.sum())
        return (top + math.log(total)) / k - region.shift, w / total

    x = 0.5 * (np.asarray(lower, dtype=float) + np.asarray(upper, dtype=float))
    f, p = value(x)
    scale = 1.0 + float(np.max(np.asarray(upper) - np.asarray(lower)))
    for _ in range(200):
        g = A.T @ p
        if float(np.linalg.norm(g)) <= 1e-12:
            break
        H = k * ((A.T * p) @ A - np.outer(g, g))
        try:  # the Newton direction (a descent direction: H is positive semi-definite), at most `scale` long
            step = -np.linalg.solve(H + 1e-12 * np.eye(x.size), g)
        except np.linalg.LinAlgError:
            step = -g
        if not np.all(np.isfinite(step)):
            step = -g
        length = float(np.linalg.norm(step))
        if length > scale:
            step *= scale / length
        t = 1.0
        while t > 1e-12:
            trial = x + t * step
            f_trial, p_trial = value(trial)
            if f_trial <= f + 1e-4 * t * float(g @ step):
                break
            t *= 0.5
        else:
            break  # no descent along the step: as good as the arithmetic allows
        x, f, p = trial, f_trial, p_trial
    else:
        return None
    witness = float(np.asarray(region.value(x[None, :])).reshape(-1)[0])
    return -witness, x


#: How far beyond the obstacles' boxes (in multiples of their size) the outsides are measured to meet.
FAR = 1e13


def _far_apart_outsides(sets: Sequence[Set]) -> tuple[float, NDArray[np.float64]] | None:
    """The depth of outsides of bounded sets alone, at a point far from all of them (``None`` otherwise).

    Outsides of bounded sets always meet, far away, where the depth grows without bound; the search would
    chase it (``1e270`` and more). A point beyond every inner set's box by ``FAR`` times their size is
    returned with its depth, a witness (``-max_i h_i`` evaluated there; a lower bound of the unbounded
    depth, beyond what the checks report as unbounded for distance-like sets), when that depth is positive.
    """
    boxes = []
    for region in sets:
        base = region
        while isinstance(base, Tightened):
            base = base.base
        box = base.inner.bounding_box() if isinstance(base, Complement) else None
        if box is None or not (np.all(np.isfinite(box[0])) and np.all(np.isfinite(box[1]))):
            return None
        boxes.append(box)
    lower = np.min([np.asarray(bx[0], dtype=float) for bx in boxes], axis=0)
    upper = np.max([np.asarray(bx[1], dtype=float) for bx in boxes], axis=0)
    x = upper.copy()
    x[0] += FAR * (1.0 + float(np.max(upper - lower)))
    depth = -float(values_at(sets, x[None, :])[:, 0].max())
    return (depth, x) if depth > 0.0 else None


def _two_balls(p1, p2) -> tuple[float, NDArray[np.float64]]:
    """``max_x min(r1 - |x - c1|, r2 - |x - c2|) = min((r1 + r2 - d)/2, r1, r2)``.

    For any ``x``, ``|x - c1| + |x - c2| >= d`` gives the first bound; ``x`` on
    the segment at ``s = (d + r1 - r2)/2`` from ``c1`` attains it when
    ``d >= |r1 - r2|``; otherwise the smaller ball's centre gives its radius.
    """
    (c1, r1), (c2, r2) = p1, p2
    delta = c2 - c1
    d = float(np.linalg.norm(delta))
    depth = min(0.5 * (r1 + r2 - d), r1, r2)
    if d >= abs(r1 - r2) and d > 0.0:
        x = c1 + (0.5 * (d + r1 - r2) / d) * delta
    elif r1 >= r2:
        x = c2.copy()
    else:
        x = c1.copy()
    return float(depth), x


@dataclass(frozen=True)
class _Epigraph:
    """``min t`` s.t. ``h_i(x) <= t`` over ``z = (x, t)``: the depth problem for SLSQP.

    Attributes
    ----------
    sets : tuple of Set
        The sets ``S_i`` (all of one dimension).
    budget : int, optional
        The dimension the search's effort is chosen for (starts, iterations, polish; `POLISH_MAX_DIM`):
        the state's, when the search runs in the few coordinates the sets depend on; default ``dim``.
    """

    sets: tuple[Set, ...]
    budget: int | None = None

    @property
    def dim(self) -> int:
        """Dimension of ``x``."""
        return self.sets[0].dim

    @property
    def budget_dim(self) -> int:
        """``budget``, or ``dim`` without one."""
        return self.dim if self.budget is None else self.budget

    def max_h(self, x: NDArray[np.float64]) -> float:
        """``max_i h_i(x)``, ``inf`` when not finite (the function the depth is minus the minimum of)."""
        point = [float(v) for v in x]
        try:
            v = max(s.value_and_gradient_list(point)[0] for s in self.sets)
        except (ArithmeticError, ValueError):
            return math.inf
        return v if math.isfinite(v) else math.inf

    def objective(self, z: NDArray[np.float64]) -> float:
        """``t``."""
        return z[-1]

    def objective_jac(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        """Gradient of ``t`` in ``z``."""
        g = np.zeros(self.dim + 1)
        g[-1] = 1.0
        return g

    def constraint(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        """``t - h_i(x)`` for every set (``>= 0`` when feasible)."""
        x = [float(v) for v in z[:-1]]
        return z[-1] - np.array([s.value_and_gradient_list(x)[0] for s in self.sets])

    def constraint_jac(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        """Jacobian of ``constraint`` in ``z``."""
        x = [float(v) for v in z[:-1]]
        dim = self.dim
        J = np.empty((len(self.sets), dim + 1))
        for i, s in enumerate(self.sets):
            J[i, :dim] = -np.asarray(s.value_and_gradient_list(x)[1], dtype=float)
        J[:, dim] = 1.0
        return J


@dataclass(frozen=True)
class _SearchBox:
    """Where the numerical search samples starts (``[lo, hi]``) and may move (``span`` beyond it).

    Attributes
    ----------
    lo, hi : ndarray, shape (n,)
        The union of the sets' bounding boxes, or a box of half-width 10 around
        the mean of their centres when none has one.
    span : ndarray, shape (n,)
        ``max(hi - lo, 1)``: the search bounds are ``[lo - span, hi + span]``.
    """

    lo: NDArray[np.float64]
    hi: NDArray[np.float64]
    span: NDArray[np.float64]

    @property
    def bounds(self) -> list[tuple[float, float]]:
        """The search bounds per coordinate, ``[lo - span, hi + span]``."""
        return [(float(a), float(b)) for a, b in zip(self.lo - self.span, self.hi + self.span)]

    def clip(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """``x`` moved into the search bounds."""
        return np.clip(x, self.lo - self.span, self.hi + self.span)


@dataclass(frozen=True)
class _Best:
    """The lowest ``max_i h_i`` found so far and where."""

    value: float
    x: NDArray[np.float64]

    def improved(self, value: float, x: NDArray[np.float64]) -> _Best:
        """This, or ``(value, x)`` when ``value`` is strictly lower."""
        return _Best(value, x) if value < self.value else self


def _center_of(s: Set) -> NDArray[np.float64] | None:
    base = s
    while isinstance(base, Tightened):
        base = base.base
    c = getattr(base, "center", None)
    if c is None:
        return None
    c = np.asarray(c, dtype=float)
    return c if c.shape == (s.dim,) else None


def _partial_center(s: Set) -> tuple[tuple[int, ...], NDArray[np.float64]] | None:
    """``(coordinates, centre)`` of a set on some coordinates whose inner set has a centre (through tightenings);
    found once per set (every start of every search over a field of obstacles asks)."""
    return kept_value(s, "partial_center", lambda: _find_partial_center(s))


def _find_partial_center(s: Set) -> tuple[tuple[int, ...], NDArray[np.float64]] | None:
    base = s
    while isinstance(base, Tightened):
        base = base.base
    if not isinstance(base, OnCoordinates):
        return None
    c = _center_of(base.inner)
    return None if c is None else (base.coordinates, c)


def _composite_start(sets: Sequence[Set], around: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """One point that is at the centre of every set on some coordinates (the first one per coordinate),
    ``around`` elsewhere: each robot of a team at the centre of its goal."""
    x = np.array(around, dtype=float)
    taken: set[int] = set()
    for s in sets:
        found = _partial_center(s)
        if found is None:
            continue
        coordinates, centre = found
        if taken.isdisjoint(coordinates):
            x[list(coordinates)] = centre
            taken.update(coordinates)
    return x if taken else None


def _start_points(
    sets: Sequence[Set], seed: int, n_random: int, hints: Sequence[NDArray[np.float64]] = ()
) -> tuple[list[NDArray[np.float64]], _SearchBox]:
    """The starts of the search and its box.

    The starts are, in this order: the composite of the centres of the sets
    on some coordinates (each robot of a team at its goal's centre), every
    set's centre and bounding-box centre (set by set), ``n_random`` seeded
    uniform points of the box, the box centre.
    """
    dim = sets[0].dim
    starts: list[NDArray[np.float64]] = [np.asarray(h, dtype=float) for h in hints]
    lows, highs = [], []
    for s in sets:
        c = _center_of(s)
        if c is not None:
            starts.append(c)
        bb = s.bounding_box()
        if bb is not None:
            lo, hi = (np.asarray(v, dtype=float) for v in bb)
            lows.append(lo)
            highs.append(hi)
            starts.append(0.5 * (lo + hi))
    if lows:
        lo, hi = np.min(lows, axis=0), np.max(highs, axis=0)
    else:
        centre = np.mean(starts, axis=0) if starts else np.zeros(dim)
        lo, hi = centre - 10.0, centre + 10.0
    # the centres of the sets on some coordinates put into the box centre and into each hint
    for around in [0.5 * (lo + hi), *hints]:
        composite = _composite_start(sets, np.asarray(around, dtype=float))
        if composite is not None:
            lo, hi = np.minimum(lo, composite - 1.0), np.maximum(hi, composite + 1.0)
            starts.insert(0, composite)
    box = _SearchBox(lo, hi, np.maximum(hi - lo, 1.0))
    rng = np.random.default_rng(seed)
    starts.extend(rng.uniform(lo, hi, size=(n_random, dim)))
    starts.append(0.5 * (lo + hi))
    return starts, box


#: SLSQP iterations beyond `POLISH_MAX_DIM` coordinates (each costs much there; the witness is checked anyway).
HIGH_DIM_ITERATIONS = 25


def _slsqp_from(
    problem: _Epigraph, z0: NDArray[np.float64], box: _SearchBox, iterations: int = 200
) -> NDArray[np.float64] | None:
    """The ``x`` SLSQP reaches on the epigraph problem from ``z0``, or None when it raises."""
    from scipy.optimize import minimize

    try:
        res = minimize(
            problem.objective,
            z0,
            jac=problem.objective_jac,
            method="SLSQP",
            constraints=[{"type": "ineq", "fun": problem.constraint, "jac": problem.constraint_jac}],
            bounds=box.bounds + [(None, None)],
            options={"maxiter": iterations, "ftol": 1e-12},
        )
        return np.asarray(res.x[:-1], dtype=float)
    except (ValueError, FloatingPointError):  # pragma: no cover - defensive
        return None


def _slsqp_search(problem: _Epigraph, starts: Sequence[NDArray[np.float64]], box: _SearchBox) -> _Best:
    """The best of the first start and of SLSQP from the better half (at least 4) of the starts
    (beyond `POLISH_MAX_DIM` coordinates the best one, `HIGH_DIM_ITERATIONS` iterations, and none when
    that start is already inside every set: its depth is then reported, a certified lower bound)."""
    fmax = problem.max_h
    best = _Best(fmax(starts[0]), starts[0])
    scored = sorted(starts, key=fmax)
    # in a team's stacked state the starts are far apart and each run costs much: the two best only
    count = max(4, len(scored) // 2) if problem.budget_dim <= POLISH_MAX_DIM else 1
    for x0 in scored[:count]:
        x0 = box.clip(x0)
        v0 = fmax(x0)
        best = best.improved(v0, x0)
        if problem.budget_dim > POLISH_MAX_DIM and v0 < 0.0:  # a witness already: its depth is a certified lower bound
            break
        if not math.isfinite(v0):
            continue
        x = _slsqp_from(
            problem, np.append(x0, v0), box, 200 if problem.budget_dim <= POLISH_MAX_DIM else HIGH_DIM_ITERATIONS
        )
        if x is not None:
            best = best.improved(fmax(x), x)
    return best


def _nelder_mead_polish(problem: _Epigraph, best: _Best, box: _SearchBox) -> _Best:
    """Nelder-Mead on ``max_i h_i`` from ``best``: robust at its kinks (and at the kink of h at a ball centre)."""
    from scipy.optimize import minimize

    dim = problem.dim
    step = 0.05 * box.span
    simplex = np.vstack([best.x] + [best.x + step[i] * np.eye(dim)[i] for i in range(dim)])
    res = minimize(
        problem.max_h,
        best.x,
        method="Nelder-Mead",
        options={"initial_simplex": simplex, "xatol": 1e-10, "fatol": 1e-13, "maxiter": 400 * (dim + 1)},
    )
    x = np.asarray(res.x, dtype=float)
    return best.improved(problem.max_h(x), x)


def _plain_depth(
    sets: Sequence[Set], seed: int, n_random: int, hints: Sequence = (), budget: int | None = None
) -> tuple[float, NDArray[np.float64]]:
    """``max_x -max_i h_i(x)`` of a few sets: the closed forms where they apply, else the numerical search."""
    if len(sets) == 1:
        closed = _single_closed(sets[0])
        if closed is not None:
            return closed
    if len(sets) == 2:
        p1, p2 = _ball_params(sets[0]), _ball_params(sets[1])
        if p1 is not None and p2 is not None:
            return _two_balls(p1, p2)
    inside = _deepest_inside_the_others(sets)
    if inside is not None:
        return inside
    far = _far_apart_outsides(sets)
    if far is not None:
        return far
    return _numeric_depth(sets, seed, n_random, hints, budget)


def _deepest_inside_the_others(sets: Sequence[Set]) -> tuple[float, NDArray[np.float64]] | None:
    """The depth when the deepest point of one set (a closed form) is at least as deep in every other one.

    For any ``x``, ``-max_i h_i(x) <= -h_k(x) <= d_k``, the depth of set ``k`` alone; its deepest point
    ``x_k`` attains ``d_k`` when ``-h_i(x_k) >= d_k`` for every ``i`` (a goal ball inside an arena, away
    from the obstacles), so the depth is ``d_k`` there, exactly, without a search.
    """
    for region in sets:
        closed = _single_closed(region)
        if closed is None:
            continue
        depth, x = closed
        least = -float(values_at(sets, x[None, :])[:, 0].max())
        if least >= depth - 1e-12 * max(1.0, abs(depth)):
            return least, x
    return None


def _numeric_depth(
    sets: Sequence[Set], seed: int, n_random: int, hints: Sequence = (), budget: int | None = None
) -> tuple[float, NDArray[np.float64]]:
    """``max_x -max_i h_i(x)`` and a point attaining it, numerically (``intersection_depth``)."""
    problem = _Epigraph(tuple(sets), budget)
    starts, box = _start_points(sets, seed, n_random, hints)
    best = _slsqp_search(problem, starts, box)
    if problem.budget_dim <= POLISH_MAX_DIM:
        best = _nelder_mead_polish(problem, best, box)
    return -best.value, np.asarray(best.x, dtype=float)


#: The Nelder-Mead polish runs up to this dimension; beyond (a team's stacked state), the SLSQP point stands.
POLISH_MAX_DIM = 6


def values_at(sets: Sequence[Set], points: NDArray[np.float64]) -> NDArray[np.float64]:
    """``h_i(x_k)`` of every set at every point, shape ``(len(sets), len(points))``; ``inf`` where not finite.

    Each set is evaluated once, on all the points at once (its batch path), and a field of balls and
    their outsides in one expression ([`stlqp.sets.batch.values`][stlqp.sets.batch.values]).
    """
    points = np.atleast_2d(np.asarray(points, dtype=float))
    with np.errstate(all="ignore"):
        out = batch_values(sets, points)
    return np.where(np.isfinite(out), out, np.inf)


#: Up to this many sets the search runs on all of them; beyond, on a working set grown from the violated ones.
DIRECT_SETS = 8

#: Sets added to the working set per round (the most violated at the point found).
ADDED_PER_ROUND = 8


def _working_set_depth(
    sets: Sequence[Set], seed: int, n_random: int, hints: Sequence = (), budget: int | None = None
) -> tuple[float, NDArray[np.float64]]:
    """The depth of many sets by constraint generation (Kelley 1960; Blankenship and Falk 1976).

    The search runs on a working set: the bounded sets and the set that binds
    at each start; every set is then evaluated at the point found, the most
    violated ones (``h_i(x)`` above the working set's ``max``) join, and the
    search runs again, until none is violated or all sets are in. The depth
    returned is ``-max_i h_i`` over *all* sets at the best point found, so a
    positive answer is certain, as for the direct search; far from the point
    a set that never binds costs one evaluation per round.
    """
    every, box = _start_points(sets, seed, n_random, hints)
    # the working set's searches also start where the search over all sets would (its random points of
    # the whole box): a working set of few sets otherwise starts only around them and can settle in a
    # shallower pocket than the direct search finds
    hints = tuple(every)
    bounded = [s for s in sets if s.bounding_box() is not None] or list(sets)
    starts, _ = _start_points(bounded, seed, n_random, hints)
    first = values_at(sets, np.asarray([box.clip(x) for x in starts]))
    working = {i for i, s in enumerate(sets) if s.bounding_box() is not None}
    working.update(int(i) for i in np.argmax(first, axis=0))
    best_value, best_x = math.inf, np.asarray(starts[0], dtype=float)
    while True:
        chosen = sorted(working)
        _, x = _plain_depth([sets[i] for i in chosen], seed, n_random, hints, budget)
        h = values_at(sets, x[None, :])[:, 0]
        worst = float(h.max())
        if worst < best_value:
            best_value, best_x = worst, x
        inside = float(h[chosen].max())
        violated = [int(i) for i in np.argsort(-h) if int(i) not in working and h[i] > inside][:ADDED_PER_ROUND]
        if not violated:
            return -best_value, best_x
        working.update(violated)


def intersection_depth(
    sets: Sequence[Set], *, seed: int = 0, n_random: int = 8, hints: Sequence[ArrayLike] = ()
) -> tuple[float, NDArray[np.float64]]:
    """Depth of the deepest common point, ``max_x -max_i h_i(x)``, and that point.

    Positive: the sets intersect, and the returned point is at least that
    deep in each (in ``h``, a lower bound on the distance to each boundary
    for distance-like ``h``). Negative: no common point; no point is within
    ``|depth|`` of all sets (``h_i(y) <= dist(y, S_i)`` outside).

    Exact for one ball or ellipse and for two balls (tightened or not):
    ``min((r1 + r2 - |c1 - c2|)/2, r1, r2)``; a soft 1-ball's ``-h`` at its
    centre, where its ``h`` is least. Otherwise numerical: SLSQP on
    the epigraph form ``min t s.t. h_i(x) <= t`` from the sets' centres and
    bounding-box centres and ``n_random`` seeded random points of the union
    of their bounding boxes, then a Nelder-Mead polish of ``max_i h_i``.
    The point found is a witness, so a positive numerical depth is certain
    (``max_i h_i`` is evaluated there); a negative one could in principle be
    an optimiser miss. Beyond ``DIRECT_SETS`` sets (a field of obstacles)
    the search runs on a working set of the sets that bind, grown until no
    other set is violated at the point found; the depth is still evaluated
    over every set there.

    Parameters
    ----------
    sets : sequence of Set
        At least one set, all of one dimension.
    seed : int, default 0
        Seed of the random starts (the result is deterministic).
    n_random : int, default 8
        Number of random starts.
    hints : sequence of array_like, optional
        Points to start from first (the initial states, for the sets they must be in).

    Returns
    -------
    depth : float
    point : ndarray, shape (n,)
    """
    sets = list(sets)
    if not sets:
        raise ValueError("intersection_depth needs at least one set")
    dims = {s.dim for s in sets}
    if len(dims) != 1:
        raise ValueError(f"sets of different dimensions: {sorted(dims)}")
    points = tuple(np.asarray(h, dtype=float).reshape(-1) for h in hints)
    points = tuple(h for h in points if h.shape == (sets[0].dim,) and np.all(np.isfinite(h)))
    n = sets[0].dim
    # max_x min_i -h_i(x) over groups on disjoint coordinates: the least of the groups' own maxima, at
    # the point made of each group's deepest point on its coordinates (maxima over disjoint variables)
    blocks = coordinate_groups(sets, n)
    if len(blocks) > 1:  # sets on disjoint coordinates: each block on its own (a team's goals)
        x = points[0].copy() if points else np.zeros(n)
        depth = math.inf
        for coordinates, block in blocks:
            block_depth, y = intersection_depth(block, seed=seed, n_random=n_random, hints=points)
            x[sorted(coordinates)] = y[sorted(coordinates)]
            depth = min(depth, block_depth)
        return depth, x
    used = sorted({i for region in sets for i in set_dependencies(region, n)})
    if len(used) < n:  # the search in the coordinates the sets depend on; the others kept at a hint's
        rest = points[0].copy() if points else np.zeros(n)
        rest[used] = 0.0
        lifted = [restricted(region, tuple(used), rest) for region in sets]
        # the search's effort as for the whole state (a team's positions: the few starts of a large state)
        depth, y = _depth(lifted, seed, n_random, tuple(h[used] for h in points), n)
        x = rest.copy()
        x[used] = y
        return depth, x
    return _depth(sets, seed, n_random, points)


def _depth(
    sets: Sequence[Set], seed: int, n_random: int, points: Sequence, budget: int | None = None
) -> tuple[float, NDArray[np.float64]]:
    """[`intersection_depth`][stlqp.logic.depth.intersection_depth] of checked sets and hints (``budget``: the
    dimension the numerical search's effort is chosen for, ``_Epigraph``)."""
    if len(sets) <= DIRECT_SETS:
        return _plain_depth(sets, seed, n_random, points, budget)
    return _working_set_depth(sets, seed, n_random, points, budget)
