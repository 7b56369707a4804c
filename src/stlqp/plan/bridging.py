r"""Bridging sets: a chain of overlapping balls from a start to a target around obstacles.

Problem solved
--------------
On each phase ``[t_i, t_{i+1})`` the method of Garg and Panagou (CDC 2019)
keeps ``S_i`` (a CBF row) and reaches ``S_{i+1}`` by ``t_{i+1}`` (a PT-CLF
row); Theorem 5 assumes ``S_i \cap S_{i+1} \neq \emptyset`` and that each set
meets the safe set ``S_s`` (the paper checks both by hand). With an obstacle
between the state and the target the QP stalls even when the sets intersect:
the obstacle's CBF row and the target's PT-CLF row cancel on the obstacle's
boundary (shown in ``tests/test_bridging.py``). The paper builds the bridging
sets of scenario 3 by hand (Section V); [`plan_bridge`][stlqp.plan.bridging.plan_bridge] builds them for
any safe region with a distance-like ``h``, in any dimension.

Key idea
--------
A grid path keeping a required depth in ``S_s`` ([`stlqp.plan.gridsearch`][stlqp.plan.gridsearch])
is covered by balls of radius ``-h_s(c) - clearance``, which therefore lie in
``S_s``, consecutive sets meeting with a certified depth and the last being
the target ([`stlqp.plan.chain`][stlqp.plan.chain]); no deadlock can occur between two of
them. The window is split in proportion to a time bound each leg meets under
the input limits and the CBF row of the ball held.

Construction, proofs and limits: ``docs/bridging.md``; see docs/method.md (Bridging).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.control.qp import InputPolytope
from stlqp.core.grid import grid_points
from stlqp.data.phases import KeepTask, Phase, ReachTask
from stlqp.plan.chain import (
    Chain,
    ChainSpec,
    SampledSet,
    ball_overlap_depth,
    build_chain,
    leg_times,
    sample_cloud,
    sphere_points,
)
from stlqp.plan.gridsearch import SearchGrid, safe_depth
from stlqp.sets.base import Set
from stlqp.sets.smooth import Ball
from stlqp.sets.smoothing import smooth_inner

__all__ = [
    "Bridge",
    "BridgeError",
    "BridgeNotApplicable",
    "BridgeWindowError",
    "ball_overlap_depth",
    "guaranteed_speed",
    "plan_bridge",
]

#: Fractions of the way from the least useful depth to the bottleneck depth tried for the path.
_DEPTH_FRACTIONS = (0.9, 0.7, 0.5, 0.3, 0.0)

#: Overlap depths tried (in units of the margin) when none is given.
_OVERLAP_FACTORS = (2.0, 4.0, 8.0)


class BridgeError(ValueError):
    """No bridge meeting the requirements exists (or none was found); the message says why."""


class BridgeNotApplicable(BridgeError):
    """Bridging does not apply to the model (it plans for a single integrator with a speed bound)."""


class BridgeWindowError(BridgeError):
    """A chain was found, but the window is shorter than its leg-time bound (the message says by how much):
    ``need`` is the bound (seconds), ``available`` the window's length."""

    def __init__(self, message: str, need: float, available: float) -> None:
        super().__init__(message)
        self.need = need
        self.available = available


def guaranteed_speed(input_limits: InputPolytope) -> float:
    """Speed a single integrator ``x' = u`` can reach in every direction under ``A u <= b``.

    It is ``min over unit d of max {d . u : A u <= b}``, the distance from 0 to
    the boundary of the input polytope, ``min_i b_i / |a_i|``: the radius of
    the largest ball centred at 0 inside it (the ball ``{|u| <= r}`` lies in
    ``a_i . u <= b_i`` iff ``r |a_i| <= b_i``; Boyd and Vandenberghe, *Convex
    Optimization*, 2004, Section 8.5.1).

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


def _set_centre(set_: Set) -> NDArray[np.float64] | None:
    """The set's ``center`` if it has one, else the centre of its bounding box, else ``None``."""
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


@dataclass(frozen=True, eq=False)
class Bridge:
    """A chain of overlapping sets from a start to a target, with deadlines.

    Attributes
    ----------
    sets : tuple of Set
        ``S_0, ..., S_K``: bridge balls ([`stlqp.sets.smooth.Ball`][stlqp.sets.smooth.Ball]) and, last,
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
        `witnesses`).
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
        Time bound of each leg (``docs/bridging.md``, step 5); the window is
        split in proportion to these.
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
        The values used (``margin``: the default of [`phases`][stlqp.plan.bridging.Bridge.phases]).
    window : tuple of float
        ``(t0, t1)``.
    cbf_shortfall : float
        0 when the window holds the leg-time bound with the CBF gain; else by how many seconds it
        is short of it, and the leg times (and the window's split) are those of the speed alone
        (``cbf_gain`` is then ``None``): the chain is used without that bound's certificate
        ([`plan_bridge`][stlqp.plan.bridging.plan_bridge], ``speed_fallback``).
    times_estimated : bool
        ``leg_times`` are estimates, not bounds: a double integrator's legs from rest to rest under its
        acceleration and kept speed (``docs/bridging.md``, Double integrators); not certified in time.
    leg_gains : tuple of float
        The CBF gain of each leg's phase (``docs/bridging.md``, step 5: large enough that the held ball's row
        does not slow the leg at the speed, at most ``leg_gain_cap``); empty: ``cbf_gain`` in every leg.
    relative_degree : int
        2 for a double integrator's chain (planned in its positions), else 1.
    leg_note : str
        Why a double integrator's chain is not certified in time (empty when it is, or for ``relative_degree`` 1).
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
    cbf_shortfall: float = 0.0
    times_estimated: bool = False
    leg_gains: tuple[float, ...] = ()
    relative_degree: int = 1
    leg_note: str = ""

    @property
    def certified_time(self) -> bool:
        """The window holds the legs' certified time bounds (``cbf_shortfall == 0``, not estimates)."""
        return self.cbf_shortfall <= 0.0 and not self.times_estimated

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
        ``margin`` by ``d_k`` (docs/method.md, Margins: reach targets are
        tightened by the margin, kept sets by half of it).

        Parameters
        ----------
        keep : sequence of KeepTask
            Sets to keep throughout (smooth; e.g. the smooth safe region tightened by ``margin / 2``).
        margin : float, optional
            Default: the ``margin`` the bridge was planned with. Must be below
            `min_overlap` so that every witness stays strictly inside both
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
        m = self._checked_margin(margin)
        keep = tuple(keep)
        tightened = [s.tightened(m / 2.0) for s in self.sets]
        if check_keep and keep:
            self._check_keep(keep, m)
        phases = self._chain_phases(keep, m, tightened, label_prefix)
        if hold_until is not None:
            phases.append(self._hold_phase(keep, tightened[-1], float(hold_until), label_prefix))
        return tuple(phases)

    def _checked_margin(self, margin: float | None) -> float:
        """The margin to use; it must be positive, below `min_overlap`, and a start point ``margin / 2`` deep."""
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
        return m

    def _check_keep(self, keep: tuple[KeepTask, ...], m: float) -> None:
        """Raise unless every bridge ball tightened by ``m / 2`` lies in every keep region (sampled)."""
        directions = sphere_points(self.start.shape[0], 256)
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

    def _chain_phases(
        self, keep: tuple[KeepTask, ...], m: float, tightened: Sequence[Set], label_prefix: str
    ) -> list[Phase]:
        """Phase ``k`` on ``[d_{k-1}, d_k)``: keep ``keep`` and ``S_{k-1}``, reach ``S_k`` tightened by ``m``."""
        n_last = len(self.sets) - 1
        phases = []
        for k in range(1, n_last + 1):
            last = k == n_last
            label = f"{label_prefix}-target" if last else f"{label_prefix}{k}"
            reach = ReachTask(
                self.sets[k].tightened(m), self.deadlines[k], label, goal=self.target if last else self.sets[k]
            )
            held = KeepTask(
                tightened[k - 1],
                f"{label_prefix}{k - 1}" if k > 1 or self.start_set is None else f"{label_prefix}-start",
            )
            gain = self.leg_gains[k - 1] if self.leg_gains else None
            phases.append(Phase(self.deadlines[k - 1], self.deadlines[k], keep + (held,), (reach,), gain))
        return phases

    def _hold_phase(self, keep: tuple[KeepTask, ...], target: Set, hold_until: float, label_prefix: str) -> Phase:
        """Phase ``[t1, hold_until)`` keeping ``keep`` and the tightened target."""
        if not hold_until > self.deadlines[-1]:
            raise BridgeError(f"hold_until {hold_until} is not after the window end {self.deadlines[-1]}")
        return Phase(self.deadlines[-1], hold_until, keep + (KeepTask(target, f"{label_prefix}-target"),))

    def describe(self) -> str:
        """The chain, one line per set: centre, radius, deadline, leg length, overlap."""
        t0, t1 = self.window
        speed = "unbounded" if math.isinf(self.speed) else f"{self.speed:g}"
        timing = (
            f"estimated time {self.minimal_time:.3f} s from rest to rest per leg at speed {speed}"
            if self.times_estimated
            else f"minimal time {self.minimal_time:.3f} s at speed {speed}"
        )
        lines = [
            f"bridge of {len(self.sets)} sets over [{t0:g}, {t1:g}]: path length {self.length:.3f}, "
            + timing
            + ("" if self.cbf_gain is None else f" and CBF gain {self.cbf_gain:g}")
            + ("" if not self.leg_gains else f" (per leg: {', '.join(f'{g:.3g}' for g in self.leg_gains)})")
            + f", min overlap {self.min_overlap:.3f}, "
            f"min clearance {self.min_clearance:.3f}"
        ]
        if self.relative_degree == 2:
            lines.append(
                "  certified in time: each leg's bound of relative degree 2 (docs/method.md, Leg times of relative "
                "degree 2) fits its window"
                if self.certified_time
                else f"  not certified in time: {self.leg_note or 'no leg-time bound'}; split by estimates"
            )
        elif not self.certified_time:
            lines.append(
                f"  not certified in time: the window is {self.cbf_shortfall:.3g} s shorter than the leg-time bound "
                "with the CBF gain; split by the times at the speed alone (the CBF rows of the held balls may make "
                "a leg late)"
            )
        for k, (s, d) in enumerate(zip(self.sets, self.deadlines)):
            if isinstance(s, Ball):
                what = f"ball centre {np.round(s.center, 4).tolist()} radius {s.radius:.4f}"
            else:
                what = s.describe()
            if k == 0:
                when = f"held at t = {d:g} (start {np.round(self.start, 4).tolist()})"
            else:
                how = "estimated" if self.times_estimated else "at least"
                when = (
                    f"reach by {d:.4f} (leg {self.leg_lengths[k - 1]:.3f} long, {how} "
                    f"{self.leg_times[k - 1]:.3f} s; overlap {self.overlaps[k - 1]:.3f})"
                )
            lines.append(f"  S_{k}: {what}; {when}")
        return "\n".join(lines)


@dataclass(frozen=True)
class _Request:
    """The checked arguments of [`plan_bridge`][stlqp.plan.bridging.plan_bridge] that every step uses."""

    dim: int
    window: tuple[float, float]
    clearance: float
    margin: float
    overlaps: tuple[float, ...]  # the overlap depths tried
    cbf_gain: float | None
    max_sets: int
    leg_gain_cap: float | None = None
    first_leg_gain: bool = True  # False: the first leg keeps cbf_gain (its start is not certain)
    max_radius: float = math.inf  # the largest ball (ChainSpec.max_radius)

    @property
    def overlap(self) -> float:
        """The smallest overlap depth tried."""
        return min(self.overlaps)


@dataclass(frozen=True, eq=False)
class _Candidate:
    """A chain found along one path at one overlap depth, with its leg bounds."""

    path: NDArray[np.float64]
    chain: Chain
    sets: tuple[Set, ...]
    legs: tuple[float, ...]
    times: tuple[float, ...]
    need: float  # sum of the leg times: the least window the chain needs
    gains: tuple[float, ...] = ()  # per-leg CBF gains (empty: req.cbf_gain)

    @property
    def key(self) -> tuple[float, int]:
        """Order of preference: least minimal time, then fewest sets."""
        return (self.need, len(self.sets))


def _path_length(path: NDArray[np.float64]) -> float:
    """Length of a polyline: the sum of its segment lengths."""
    return float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))


def _checked_window(window) -> tuple[float, float]:
    """``(t0, t1)`` as floats, finite, with ``t1 > t0``."""
    try:
        t0, t1 = (float(v) for v in window)
    except (TypeError, ValueError):
        raise BridgeError(f"window must be a pair (t0, t1), got {window!r}") from None
    if not (math.isfinite(t0) and math.isfinite(t1) and t1 > t0):
        raise BridgeError(f"window ({t0}, {t1}) must be finite with t1 > t0")
    return t0, t1


def _checked_request(target, safe, window, clearance, margin, overlap, cbf_gain, max_sets) -> _Request:
    """Check the arguments of [`plan_bridge`][stlqp.plan.bridging.plan_bridge] that do not concern the start, speed or
    grid, in that order."""
    if not isinstance(safe, Set) or not isinstance(target, Set):
        raise TypeError("plan_bridge: target and safe must be Set instances")
    dim = safe.dim
    if target.dim != dim:
        raise BridgeError(f"target has dimension {target.dim}, the safe set {dim}")
    t0, t1 = _checked_window(window)
    clearance = float(clearance)
    margin = float(margin)
    overlaps = tuple(f * margin for f in _OVERLAP_FACTORS) if overlap is None else (float(overlap),)
    for name, value in (("clearance", clearance), ("margin", margin), ("overlap", min(overlaps))):
        if not (math.isfinite(value) and value > 0.0):
            raise BridgeError(f"{name} must be a positive number, got {value}")
    if min(overlaps) <= margin:
        raise BridgeError(f"overlap {min(overlaps):g} must exceed margin {margin:g}")
    if cbf_gain is not None and not (math.isfinite(cbf_gain) and cbf_gain > 0.0):
        raise BridgeError(f"cbf_gain must be a positive number or None, got {cbf_gain}")
    if isinstance(max_sets, bool) or int(max_sets) != max_sets or max_sets < 2:
        raise BridgeError(f"max_sets must be an integer >= 2, got {max_sets!r}")
    return _Request(dim, (t0, t1), clearance, margin, overlaps, cbf_gain, int(max_sets))


def _speed(speed_bound: float | None, input_limits: InputPolytope | None, dim: int) -> float:
    """Speed available in every direction: ``speed_bound``, else that of the input polytope, else ``inf``."""
    if speed_bound is not None:
        speed = float(speed_bound)
        if not (speed > 0.0):
            raise BridgeError(f"speed_bound must be positive, got {speed_bound}")
        return speed
    if input_limits is not None:
        if input_limits.input_dim != dim:
            raise BridgeNotApplicable(
                f"input_limits act on {input_limits.input_dim} inputs; a single integrator in R^{dim} needs "
                f"{dim} (give speed_bound for other models)"
            )
        return guaranteed_speed(input_limits)
    return math.inf


def _start(start: Set | ArrayLike, dim: int) -> tuple[Set | None, NDArray[np.float64] | None]:
    """``(start_set, None)`` for a start set, ``(None, start_point)`` for a point; checked."""
    start_set: Set | None = start if isinstance(start, Set) else None
    start_point = None if start_set is not None else np.asarray(start, dtype=float).reshape(-1)
    if start_set is not None and start_set.dim != dim:
        raise BridgeError(f"start set has dimension {start_set.dim}, the safe set {dim}")
    if start_point is not None and (start_point.shape[0] != dim or not np.all(np.isfinite(start_point))):
        raise BridgeError(f"start must be a finite point in R^{dim}, got {start_point.tolist()}")
    return start_set, start_point


def _padded_box(start_point, start_set: Set | None, target: Set) -> tuple[NDArray, NDArray]:
    """Box around the start and the target, padded by ``max(1, half its largest side)``."""
    corners: list[NDArray] = [start_point] if start_point is not None else []
    for s in (start_set, target):
        if s is None:
            continue
        b = s.bounding_box()
        if b is None:
            c = _set_centre(s)
            if c is None:
                raise BridgeError(f"cannot bound the search for {s.describe()}; pass bounds")
            b = (c, c)
        corners.extend([np.asarray(b[0], dtype=float), np.asarray(b[1], dtype=float)])
    pts = np.array(corners)
    lower, upper = pts.min(axis=0), pts.max(axis=0)
    pad = max(1.0, 0.5 * float(np.max(upper - lower)))
    return lower - pad, upper + pad


def _search_box(
    bounds, safe: Set, start_point, start_set: Set | None, target: Set, dim: int
) -> tuple[NDArray, NDArray]:
    """``bounds``, else the bounding box of ``safe``, else `_padded_box`; checked."""
    if bounds is not None:
        lower = np.asarray(bounds[0], dtype=float).reshape(-1)
        upper = np.asarray(bounds[1], dtype=float).reshape(-1)
    else:
        box = safe.bounding_box()
        if box is not None:
            lower, upper = (np.asarray(v, dtype=float) for v in box)
        else:
            lower, upper = _padded_box(start_point, start_set, target)
    if lower.shape[0] != dim or upper.shape[0] != dim or np.any(upper <= lower):
        raise BridgeError(f"bounds must be two points of R^{dim} with lower < upper")
    return lower, upper


def _resolution(resolution: int | None, dim: int) -> int:
    """Grid points per dimension: the given number (at least 5), or a default for the dimension."""
    if resolution is None:
        resolution = {1: 401, 2: 81, 3: 31}.get(dim, max(5, round(20000 ** (1.0 / dim))))
    if resolution < 5:
        raise BridgeError(f"resolution must be at least 5 grid points per dimension, got {resolution}")
    return int(resolution)


def _bounding_box_of(smooth: Set, exact: Set | None) -> tuple[NDArray, NDArray]:
    """Bounding box of the exact start set, else of its smooth approximation (where it is sampled)."""
    for s in (exact, smooth):
        if s is not None:
            box = s.bounding_box()
            if box is not None:
                return np.asarray(box[0], dtype=float), np.asarray(box[1], dtype=float)
    raise BridgeError("the start set has no bounding box: cannot bound the first leg; give a start point")


def _sampled_ends(
    start_set: Set | None, target: Set, lower: NDArray, upper: NDArray
) -> tuple[SampledSet | None, SampledSet]:
    """The smooth start set (``None`` for a start point) and target, sampled unless they are balls."""
    cloud_count = {1: 400, 2: 4000, 3: 12000}.get(lower.shape[0], 20000)
    first = None
    if start_set is not None:
        smooth_first = _smooth(start_set)
        first_cloud = None
        if not isinstance(smooth_first, Ball):
            lo, hi = _bounding_box_of(smooth_first, start_set)
            first_cloud = sample_cloud(smooth_first, lo, hi, cloud_count)
        first = SampledSet(smooth_first, first_cloud)
    target_s = _smooth(target)
    target_cloud = None
    if not isinstance(target_s, Ball):
        tb = target_s.bounding_box() or target.bounding_box()
        lo, hi = (np.asarray(v, dtype=float) for v in tb) if tb is not None else (lower, upper)
        target_cloud = sample_cloud(target_s, np.maximum(lo, lower), np.minimum(hi, upper), cloud_count)
        if target_cloud[0].shape[0] == 0:
            raise BridgeError(f"no sampled point of the target {target.describe()} lies in the search box")
    return first, SampledSet(target_s, target_cloud)


def _deep_point(
    end: SampledSet, need: float, what: str, safe: Set, nodes: NDArray, clearance: float
) -> tuple[NDArray, float]:
    """Point maximising ``min(-h_end, -h_safe - clearance)`` over the grid, the set's centre and its samples."""
    s = end.region
    cand = [nodes]
    centre = _set_centre(s)
    if centre is not None and centre.shape[0] == nodes.shape[1]:
        cand.append(centre[None, :])
    if end.cloud is not None and end.cloud[0].shape[0]:
        cand.append(end.cloud[0])
    pts = np.concatenate(cand)
    score = np.minimum(-np.asarray(s.value(pts), dtype=float), safe_depth(safe, pts) - clearance)
    best = int(np.argmax(score))
    if score[best] < need:
        raise BridgeError(
            f"the {what} {s.describe()} does not meet the safe region deeply enough: the best point found, "
            f"{np.round(pts[best], 4).tolist()}, is {score[best]:.3g} deep in it and in the safe set less "
            f"the clearance {clearance:g}; the chain needs {need:g}"
        )
    return pts[best], float(score[best])


def _path_ends(
    req: _Request, safe: Set, nodes: NDArray, start_point, first: SampledSet | None, target: SampledSet
) -> tuple[NDArray, float, NDArray, float]:
    """``(start, start_depth, goal, goal_depth)``: the path's ends and their depths in the safe set; checked."""
    if start_point is None:
        if first is None:  # _start gives a start point or a start set, never neither
            raise ValueError("a bridge needs a start point or a start set")
        start_point, _ = _deep_point(first, req.overlap, "start set", safe, nodes, req.clearance)
    start_depth = float(safe_depth(safe, start_point))
    if first is None and start_depth < req.clearance + req.margin:
        where = f"only {start_depth:.3g} inside" if start_depth >= 0 else f"{-start_depth:.3g} outside"
        raise BridgeError(
            f"the start {start_point.tolist()} is {where} the safe set; a first bridge ball must keep clearance "
            f"{req.clearance:g} and hold the start {req.margin:g} deep: {req.clearance + req.margin:g} needed"
        )
    goal, _ = _deep_point(target, req.overlap, "target", safe, nodes, req.clearance)
    return start_point, start_depth, goal, float(safe_depth(safe, goal))


def _search_problem(
    req: _Request, safe: Set, start_set: Set | None, start_point, target: Set, bounds, resolution
) -> tuple[SearchGrid, ChainSpec]:
    """The evaluated grid (``docs/bridging.md``, step 1) and what the chain must satisfy (steps 2-3)."""
    lower, upper = _search_box(bounds, safe, start_point, start_set, target, req.dim)
    nodes, spacing, shape = grid_points(lower, upper, _resolution(resolution, req.dim))
    node_depth = safe_depth(safe, nodes)
    first, target_s = _sampled_ends(start_set, target, lower, upper)
    ends = _path_ends(req, safe, nodes, start_point, first, target_s)
    grid = SearchGrid.build(safe, nodes, node_depth, spacing, shape, ends, req.clearance)
    spec = ChainSpec(safe, ends[0], spacing, req.clearance, req.overlap, req.margin, first, target_s, req.max_radius)
    return grid, spec


def _bottleneck(grid: SearchGrid, req: _Request, target: Set) -> tuple[float, float]:
    """``(least, bottleneck)``: the least useful depth, ``clearance + 2 overlap``, and the largest with a path."""
    least = req.clearance + 2.0 * req.overlap
    bottleneck = grid.bottleneck_depth(least, max(least, float(grid.node_depth.max())), 0.25 * grid.spacing)
    if bottleneck is None:
        raise BridgeError(
            f"no collision-free path from {np.round(grid.start, 4).tolist()} to the target {target.describe()} "
            f"keeps depth {least:g} (clearance {req.clearance:g} plus twice the overlap {req.overlap:g}) in the safe "
            f"set on the grid of spacing {grid.spacing:.3g}: the target is unreachable, or the passage is too narrow "
            "(try a smaller clearance or a finer resolution)"
        )
    return least, bottleneck


def _chain_on(spec: ChainSpec, path: NDArray, req: _Request, speed: float) -> _Candidate | str:
    """The chain along ``path`` with its leg bounds (``docs/bridging.md``, steps 2, 3 and 5), or why none."""
    chain = build_chain(spec, path, req.max_sets)
    if isinstance(chain, str):
        return chain
    first: tuple[Set, ...] = (spec.first.region,) if spec.first is not None else ()
    sets = first + chain.balls + (spec.target.region,)
    gains = _leg_gains(chain.overlaps, req, speed)
    legs, times = leg_times(spec, sets, chain.witnesses, speed, gains or req.cbf_gain)
    return _Candidate(path, chain, sets, tuple(legs), tuple(times), sum(times), gains)


def _leg_gains(overlaps: Sequence[float], req: _Request, speed: float) -> tuple[float, ...]:
    """Per leg ``lam_k = min(cap, max(cbf_gain, speed / (overlap_k - margin / 2)))`` (``docs/bridging.md``,
    step 5): the held ball's row ``dh/dt <= -lam_k h`` then allows the speed wherever the depth is at least
    the witness's; empty without a cap, a CBF gain or a speed. Without ``req.first_leg_gain`` the first leg
    keeps ``cbf_gain``: a state that starts outside its held set (a later phase's chain starts from the
    previous target's deepest point, where the state may not be) is then asked to return at rate
    ``cbf_gain h``, not ``lam_1 h``, which the inputs may not have."""
    cap, base = req.leg_gain_cap, req.cbf_gain
    if cap is None or base is None or not math.isfinite(speed):
        return ()
    gains = [float(min(cap, max(base, speed / max(ov - 0.5 * req.margin, 1e-9)))) for ov in overlaps]
    if not req.first_leg_gain:
        gains[0] = float(base)
    return tuple(gains)


def _fastest_chain(grid: SearchGrid, spec: ChainSpec, req: _Request, speed: float, target: Set) -> _Candidate:
    """Among the tried depths and overlaps, the chain with the least minimal time (then the fewest sets)."""
    least, bottleneck = _bottleneck(grid, req, target)
    failures: list[str] = []
    best: _Candidate | None = None
    for fraction in _DEPTH_FRACTIONS:
        required = least + fraction * (bottleneck - least)
        path = grid.find_path(required)
        if path is None:
            failures.append(f"depth {required:.3g}: no path")
            continue
        for ov in req.overlaps:
            found = _chain_on(replace(spec, overlap=ov), path, req, speed)
            if isinstance(found, str):
                failures.append(f"depth {required:.3g}, overlap {ov:g}: {found}")
                continue
            if best is None or found.key < best.key:
                best = found
    if best is None:
        raise BridgeError(
            f"no bridge from {np.round(grid.start, 4).tolist()} to {target.describe()} found at clearance "
            f"{req.clearance:g}, overlap {'/'.join(f'{v:g}' for v in req.overlaps)}, grid spacing {grid.spacing:.3g} "
            f"({'; '.join(failures)}); try a smaller clearance or a finer resolution"
        )
    return best


def _check_window(best: _Candidate, req: _Request, speed: float) -> None:
    """Refuse a window shorter than the chain's minimal time, saying by how much."""
    (t0, t1), need = req.window, best.need
    if need > t1 - t0:
        raise BridgeWindowError(
            f"the window [{t0:g}, {t1:g}] ({t1 - t0:.4g} s) is too short by {need - (t1 - t0):.4g} s: the fastest "
            f"bridge found ({len(best.sets)} sets, path length {_path_length(best.path):.3f}) needs at least "
            f"{need:.4g} s at speed {speed:g}"
            + ("" if req.cbf_gain is None else f" with CBF gain {req.cbf_gain:g}")
            + ("" if req.leg_gain_cap is None else f" (raised per leg, up to {req.leg_gain_cap:g})"),
            need,
            t1 - t0,
        )


def _checked_clearance(balls: Sequence[Ball], safe: Set) -> float:
    """Smallest ``-h_safe`` on sampled ball surfaces; raise if a ball leaves the safe set (``h`` not distance-like)."""
    dim = safe.dim
    directions = sphere_points(dim, 512 if dim <= 3 else 2048)
    worst = math.inf
    for ball in balls:
        h = np.asarray(safe.value(ball.center + ball.radius * directions), dtype=float)
        if float(h.max()) > 0.0:
            raise BridgeError(
                f"bridge ball {ball.describe()} reaches h_safe = {float(h.max()):.3g} > 0 although its centre "
                f"is {float(safe_depth(safe, ball.center)):.3g} deep: the safe set's h is not distance-like"
            )
        worst = min(worst, float(-h.max()))
    return worst


def _deadlines(times: Sequence[float], legs: Sequence[float], window: tuple[float, float]) -> tuple[float, ...]:
    """Split the window: each leg its minimal time plus a share of the slack proportional to it.

    Without time bounds (no speed, no CBF gain) the split is in proportion to the leg lengths.
    """
    t0, t1 = window
    weights = np.asarray(times if sum(times) > 0.0 else legs, dtype=float)
    if not np.sum(weights) > 0.0:
        weights = np.ones(len(legs))
    weights = np.maximum(weights, 1e-9 * float(np.sum(weights)))
    fractions = np.cumsum(weights) / np.sum(weights)
    return (t0,) + tuple(float(t0 + (t1 - t0) * f) for f in fractions[:-1]) + (t1,)


def _assemble(
    best: _Candidate,
    req: _Request,
    speed: float,
    cbf_gain: float | None,
    min_clearance: float,
    start: NDArray[np.float64],
    start_set: Set | None,
    target: Set,
    safe: Set,
    cbf_shortfall: float = 0.0,
) -> Bridge:
    """The [`Bridge`][stlqp.plan.bridging.Bridge] of the chosen chain, its window split by `_deadlines`."""
    return Bridge(
        sets=best.sets,
        deadlines=_deadlines(best.times, best.legs, req.window),
        path=best.path,
        length=_path_length(best.path),
        min_overlap=float(min(best.chain.overlaps)),
        min_clearance=min_clearance,
        overlaps=best.chain.overlaps,
        witnesses=best.chain.witnesses,
        leg_lengths=best.legs,
        leg_times=best.times,
        speed=speed,
        cbf_gain=cbf_gain,
        start=start,
        start_set=start_set,
        target=target,
        safe=safe,
        clearance=req.clearance,
        margin=req.margin,
        window=req.window,
        cbf_shortfall=cbf_shortfall,
        leg_gains=best.gains,
    )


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
    speed_fallback: bool = False,
    leg_gain_cap: float | None = None,
    first_leg_gain: bool = True,
    max_radius: float | None = None,
) -> Bridge:
    """Plan bridging sets from ``start`` to ``target`` inside ``safe`` over ``window``.

    Parameters
    ----------
    start : Set or array_like
        The start point, or a start set (the chain then begins with it,
        smoothed if needed; the path starts from a deep interior point).
    target : Set
        The set to reach by ``window[1]`` (exact; smoothed for the chain if needed).
    safe : Set
        The safe region (exact), with a distance-like ``h``.
    window : (float, float)
        ``(t0, t1)``: the chain starts at ``t0`` and reaches the target by ``t1``.
    input_limits : InputPolytope, optional
        Inputs of a single integrator; give the speed ([`guaranteed_speed`][stlqp.plan.bridging.guaranteed_speed]).
    speed_bound : float, optional
        Speed available in every direction (overrides ``input_limits``).
        Neither given: no time constraint, the window is split by leg length.
    clearance : float, default 0.1
        Distance kept by every ball from the boundary of ``safe``; above the
        gap of the smooth safe set the controller keeps plus ``margin / 2``.
    max_sets : int, default 64
        Largest number of sets in the chain (start set or first ball ... target).
    margin : float, default 0.05
        The controller margin the chain must carry (docs/method.md, Margins);
        a start point must lie this deep in the first ball.
    overlap : float, optional
        Depth of each consecutive intersection, above ``margin``. Default: 2,
        4 and 8 times ``margin`` are tried, the fastest chain is kept.
    bounds : (array_like, array_like), optional
        Box searched; default the bounding box of ``safe``, else a padded box around start and target.
    resolution : int, optional
        Grid points per dimension; default 81 in 2-D, 31 in 3-D.
    cbf_gain : float or None, default 1.0
        The controller's CBF gain (``ControllerOptions.cbf_gain``) in the leg times; ``None``: speed alone.
    speed_fallback : bool, default False
        When the window is shorter than the fastest chain's leg-time bound with the CBF gain but holds
        its times at the speed alone, return that chain with the window split by those times and
        ``cbf_shortfall`` saying by how much the CBF-aware bound was missed, instead of refusing. The
        CBF-aware bound is conservative (2.8-3.4 times the travel time on stlpy's MultiTarget, whose
        closed loops meet every leg with such a chain); a chain used so is not certified in time.
    leg_gain_cap : float, optional
        Give each leg's phase its own CBF gain, ``speed / (overlap - margin / 2)`` (at least ``cbf_gain``, at
        most this cap): the held ball's row no longer slows the leg, whose bound approaches its length over the
        speed (``docs/bridging.md``, step 5). ``None``: ``cbf_gain`` in every leg.
    first_leg_gain : bool, default True
        False: the first leg keeps ``cbf_gain`` (for a chain whose start point is a plan, not the state).
    max_radius : float, optional
        The largest radius of a ball (default: each ball as deep as the safe set allows, less the clearance).

    Returns
    -------
    Bridge
        The chain; its construction, and why each property holds: ``docs/bridging.md``.

    Raises
    ------
    BridgeError
        No path, too many sets, a window shorter than the chain's minimal time
        (the message gives the shortfall), a start or target not deep enough in
        the safe set, or a safe set whose ``h`` is not distance-like.
    """
    req = _checked_request(target, safe, window, clearance, margin, overlap, cbf_gain, max_sets)
    if leg_gain_cap is not None:
        if not (math.isfinite(leg_gain_cap) and leg_gain_cap > 0.0):
            raise BridgeError(f"leg_gain_cap must be a positive number, got {leg_gain_cap}")
        req = replace(req, leg_gain_cap=float(leg_gain_cap), first_leg_gain=bool(first_leg_gain))
    if max_radius is not None:  # a cap below the overlap leaves no usable ball: the chain says so
        req = replace(req, max_radius=float(max_radius))
    speed = _speed(speed_bound, input_limits, req.dim)
    start_set, start_point = _start(start, req.dim)
    grid, spec = _search_problem(req, safe, start_set, start_point, target, bounds, resolution)
    best = _fastest_chain(grid, spec, req, speed, target)
    window_length = req.window[1] - req.window[0]
    shortfall, gain = 0.0, cbf_gain
    if speed_fallback and req.cbf_gain is not None and best.need > window_length:
        legs, times = leg_times(spec, best.sets, best.chain.witnesses, speed, None)
        if sum(times) <= window_length:  # the speed alone fits: use the chain, uncertified in time
            shortfall, gain = best.need - window_length, None
            best = replace(best, legs=tuple(legs), times=tuple(times), need=float(sum(times)))
    _check_window(best, req, speed)
    min_clearance = _checked_clearance(best.chain.balls, safe)
    return _assemble(best, req, speed, gain, min_clearance, spec.start, start_set, target, safe, shortfall)
