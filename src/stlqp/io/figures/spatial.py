"""Where the robots went, for any state: positions chosen by ``[plot]``, several robots, 3-D, time.

Problem solved
--------------
A spatial figure needs the position coordinates of each robot in the state
(``[plot] position``, [`PlotView`][stlqp.io.spec_plot.PlotView]; by default
a 2-D state, or the first two coordinates the spatial sets are given on). Every robot moves in the same space, so
each set given on one robot's coordinates is drawn in that shared space
([`view_of`][stlqp.io.figures.spatial.view_of]), and each robot's trajectory
over it: one colour per robot when there are several (runs then differ by
line style), one per run otherwise. Three coordinates give a 3-D view, the
sets drawn as points of their boundary on a grid. Time: the positions at
every phase switch are marked, and a mission with several windows (two
phase switches or more) or a team gets
[`snapshot_figure`][stlqp.io.figures.spatial.snapshot_figure], one panel per
window end, with every robot's position then and, for a team, a disc of
radius ``d / 2`` around each (discs that never overlap: never closer than ``d``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from stlqp.core.text import format_time
from stlqp.data.runs import Trajectory
from stlqp.io.figures.common import (
    SetStyle,
    controller_sets,
    draw_set,
    plane_coordinates,
    run_colour,
    run_style,
    set_colours,
)
from stlqp.io.spec import Problem
from stlqp.io.spec_plot import PlotView
from stlqp.logic.schedule import Schedule
from stlqp.sets.base import Complement, Set, Tightened
from stlqp.sets.composed import OnCoordinates
from stlqp.sets.nonsmooth import Intersection
from stlqp.sets.separation import Separation
from stlqp.sets.union import Union

__all__ = [
    "plot_view",
    "view_of",
    "shared_sets",
    "robot_colours",
    "space_limits",
    "draw_set_3d",
    "snapshot_times",
    "snapshot_figure",
    "controller_shared_sets",
]

#: At most this many snapshot panels (the last window ends are kept).
MAX_SNAPSHOTS = 6


def plot_view(problem: Problem) -> PlotView | None:
    """The positions to draw: ``problem.plot``, else a 2-D state, else the first two coordinates the sets
    are given on ([`plane_coordinates`][stlqp.io.figures.common.plane_coordinates]); a 3-D view only when
    ``[plot]`` names a triple."""
    if problem.plot is not None:
        return problem.plot
    n = problem.state_dim
    if n == 2:
        return PlotView(((0, 1),))
    plane = plane_coordinates(problem.used_sets().values(), n)
    return None if plane is None else PlotView((plane,))


def view_of(s: Set, coordinates: Sequence[int], state_dim: int) -> Set | None:
    """``s`` as a set of the space of ``coordinates``, or ``None`` when it depends on other coordinates.

    A set of the whole state is its own view when ``coordinates`` is the whole state in order; a set on
    some coordinates (``on = [...]``) is seen in the space of any robot whose position holds them.
    """
    coordinates = tuple(coordinates)
    if coordinates == tuple(range(state_dim)):
        return s
    if isinstance(s, OnCoordinates):
        if not set(s.coordinates) <= set(coordinates):
            return None
        if s.coordinates == coordinates:
            return s.inner
        return OnCoordinates(s.inner, tuple(coordinates.index(c) for c in s.coordinates), len(coordinates))
    if isinstance(s, Complement):
        inner = view_of(s.inner, coordinates, state_dim)
        return None if inner is None else Complement(inner)
    if isinstance(s, Tightened):
        base = view_of(s.base, coordinates, state_dim)
        return None if base is None else Tightened(base, s.margin)
    if isinstance(s, (Intersection, Union)):
        parts = [view_of(part, coordinates, state_dim) for part in s.parts]
        return None if any(p is None for p in parts) else type(s)(tuple(p for p in parts if p is not None))
    return None


def shared_sets(sets: Mapping[str, Set], view: PlotView, state_dim: int) -> dict[str, tuple[int, Set]]:
    """Per set name, ``(robot, the set in the robots' space)``: the first robot whose position it is on."""
    out: dict[str, tuple[int, Set]] = {}
    for name, s in sets.items():
        for r, coordinates in enumerate(view.positions):
            seen = view_of(s, coordinates, state_dim)
            if seen is not None:
                out[name] = (r, seen)
                break
    return out


def robot_colours(robots: int, runs: int) -> list[list[tuple[str, str]]]:
    """``[run][robot] -> (colour, line style)``: by robot for a team, by run for one robot."""
    if robots == 1:
        return [[(run_colour(i), run_style(i))] for i in range(runs)]
    return [[(run_colour(r), ("-", "--", "-.", ":")[i % 4]) for r in range(robots)] for i in range(runs)]


def space_limits(
    sets: Sequence[Set], trajectories: Sequence[Trajectory], view: PlotView, pad: float = 0.08
) -> tuple[tuple[float, float], ...]:
    """Per axis of the view, ``(low, high)`` containing the bounded sets and every robot's trajectory."""
    lows, highs = [], []
    for s in sets:
        box = s.bounding_box()
        if box is not None:
            lows.append(np.asarray(box[0], dtype=float))
            highs.append(np.asarray(box[1], dtype=float))
    for traj in trajectories:
        for coordinates in view.positions:
            p = traj.x[:, list(coordinates)]
            lows.append(p.min(axis=0))
            highs.append(p.max(axis=0))
    lo, hi = np.min(lows, axis=0), np.max(highs, axis=0)
    span = np.maximum(hi - lo, 1e-6)
    lo, hi = lo - pad * span, hi + pad * span
    return tuple((float(a), float(b)) for a, b in zip(lo, hi))


def draw_set_3d(ax: Any, region: Set, limits: Sequence[tuple[float, float]], colour: str, resolution: int = 36) -> bool:
    """Points of the boundary of a 3-D set on a grid (cells where ``h`` changes sign); whether any was drawn."""
    axes = [np.linspace(a, b, resolution) for a, b in limits]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    with np.errstate(all="ignore"):
        H = np.asarray(region.value(np.stack([X, Y, Z], axis=-1)), dtype=float)
    inside = H <= 0.0
    edge = np.zeros_like(inside)
    for axis in range(3):  # a grid point whose neighbour along some axis is on the other side
        change = np.diff(inside, axis=axis)
        index = [slice(None)] * 3
        index[axis] = slice(0, -1)
        edge[tuple(index)] |= change
    if not edge.any():
        return False
    # a set whose boundary spans most of the view (an arena) is drawn faint, so that what it holds shows
    points = np.stack([X[edge], Y[edge], Z[edge]], axis=-1)
    extent = (points.max(axis=0) - points.min(axis=0)) / np.maximum([b - a for a, b in limits], 1e-12)
    alpha = 0.05 if np.all(extent > 0.6) else 0.45
    ax.scatter(*points.T, s=3, color=colour, alpha=alpha, depthshade=False)
    return True


#: At least this many snapshot panels: times inside the first window are added to a mission of few windows.
MIN_SNAPSHOTS = 4


def snapshot_times(schedule: Schedule, t_end: float) -> list[float]:
    """The ends of the schedule's windows up to ``t_end`` (phase switches, then ``t_end``), at most `MAX_SNAPSHOTS`
    (the last ones); with fewer than `MIN_SNAPSHOTS`, evenly spaced times inside the first window complete them."""
    ends = sorted({p.end for p in schedule.phases if 0.0 < p.end < t_end} | {t_end})[-MAX_SNAPSHOTS:]
    missing = MIN_SNAPSHOTS - len(ends)
    if missing > 0:
        first = ends[0]
        ends = [float(round(first * k / (missing + 1), 3)) for k in range(1, missing + 1)] + ends
    return ends


def _separation_distance(problem: Problem) -> float | None:
    distances = [s.distance for s in problem.used_sets().values() if isinstance(s, Separation)]
    return min(distances) if distances else None


def _reached_at(schedule: Schedule, t: float) -> set[str]:
    """The sets whose reach deadline is ``t`` (emphasised in the snapshot at ``t``)."""
    return {task.label for phase in schedule.phases for task in phase.reach if abs(task.deadline - t) < 1e-9}


def snapshot_figure(
    problem: Problem, schedule: Schedule, trajectories: Sequence[Trajectory], view: PlotView, verdict: str
) -> Figure | None:
    """One panel per window end: the sets, every robot's way so far (faint) and its position then.

    ``None`` for a 3-D view, or a mission of fewer than two phase switches that is not a team.
    """
    t_end = max(float(tr.t[-1]) for tr in trajectories)
    switches = {p.start for p in schedule.phases if 0.0 < p.start < t_end}
    team = _separation_distance(problem) is not None
    if view.dimension != 2 or not (len(switches) >= 2 or team):
        return None
    times = snapshot_times(schedule, t_end)
    n = problem.state_dim
    used = problem.used_sets()
    shared = shared_sets(used, view, n)
    colours = set_colours(list(used))
    limits = space_limits([s for _, s in shared.values()], trajectories, view)
    lim = (*limits[0], *limits[1])
    styles = robot_colours(len(view.positions), len(trajectories))
    half = None if (d := _separation_distance(problem)) is None else d / 2.0
    panel = min(4.2, 20.0 / len(times))
    ratio = (limits[1][1] - limits[1][0]) / max(limits[0][1] - limits[0][0], 1e-12)
    fig = Figure(figsize=(panel * len(times) + 2.2, min(9.0, max(1.4, panel * ratio)) + 1.6), layout="constrained")
    axes = fig.subplots(1, len(times), squeeze=False)[0]
    for ax, t_snap in zip(axes, times):
        due = _reached_at(schedule, t_snap)
        for name, (_, region) in shared.items():
            obstacle = isinstance(region, Complement)
            style = SetStyle(
                colour=colours[name], alpha=0.35 if name in due else 0.10, label=name, invert=obstacle, fill=True
            )
            draw_set(ax, region, lim, style, resolution=200)
        for i, traj in enumerate(trajectories):
            upto = traj.t <= t_snap + 1e-9
            for r, coordinates in enumerate(view.positions):
                colour, line = styles[i][r]
                p = traj.x[upto][:, list(coordinates)]
                ax.plot(p[:, 0], p[:, 1], color=colour, ls=line, lw=1.0, alpha=0.45)
                ax.plot(p[-1, 0], p[-1, 1], "o", color=colour, ms=5)
                if half is not None:
                    ax.add_patch(Circle((p[-1, 0], p[-1, 1]), half, fill=False, color=colour, lw=0.9))
        ax.set_xlim(*limits[0])
        ax.set_ylim(*limits[1])
        ax.set_aspect("equal", adjustable="box")
        shown = ", ".join(sorted(due)) if len(due) <= 3 else f"{len(due)} sets"
        ax.set_title(f"t = {format_time(t_snap)} s" + (f" (due: {shown})" if due else ""), fontsize=9)
        ax.set_xlabel(", ".join(dict.fromkeys(problem.state_names[p[0]] for p in view.positions)))
        ax.grid(alpha=0.3)
    axes[0].set_ylabel(", ".join(dict.fromkeys(problem.state_names[p[1]] for p in view.positions)))
    note = (
        f"\ncircles: radius d/2 = {half:g} around each robot (never overlapping: never closer than d)" if half else ""
    )
    fig.suptitle(
        f"{problem.name}: {verdict}\nthe positions at each time (dot), the way so far (faint), "
        f"the sets due then shaded darker{note}",
        fontsize=10,
    )
    _shared_legend(fig, axes[0], view, problem, len(trajectories))
    return fig


def _shared_legend(fig: Figure, ax: Axes, view: PlotView, problem: Problem, runs: int) -> None:
    robots = len(view.positions)
    styles = robot_colours(robots, runs)
    if robots > 1:
        for r, coordinates in enumerate(view.positions):
            names = ", ".join(problem.state_names[c] for c in coordinates)
            ax.plot([], [], color=styles[0][r][0], lw=1.5, label=f"robot {r + 1} ({names})")
    handles, labels = ax.get_legend_handles_labels()
    unique = dict(zip(labels, handles))
    if unique:
        fig.legend(list(unique.values()), list(unique.keys()), loc="outside right upper", fontsize=8)


def controller_shared_sets(schedule: Schedule, view: PlotView, state_dim: int) -> dict[str, tuple[int, Set]]:
    """[`shared_sets`][stlqp.io.figures.spatial.shared_sets] of the smooth tightened sets the controller used."""
    return shared_sets(controller_sets(schedule), view, state_dim)
