"""Shared drawing: set styles and colours, sets, trajectories, ``|u(t)|``, ``h(x(t))`` per task.

A control engineer checks a result by looking at it: where the trajectories
go relative to the sets, whether the input stays inside its bound, and
whether each task's ``h`` crosses zero before its deadline. These functions
draw exactly that with Matplotlib's object-oriented API (``Figure``, no
``pyplot``, so no global state and no display needed); the figures of
``stlqp run``, ``stlqp paper`` and ``stlqp sweep`` are built from them.

Sets are drawn from their ``h`` on a grid (the zero level set), so every
kind of set, smooth or not, is drawn the same way; exact sets are drawn as
filled regions with a solid edge, the smooth sets the controller used as
dashed outlines.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from stlqp.data.runs import Trajectory
from stlqp.sets.base import Complement, Set, Tightened
from stlqp.sets.composed import OnCoordinates
from stlqp.sets.nonsmooth import Intersection
from stlqp.sets.union import Union

if TYPE_CHECKING:
    from stlqp.logic.schedule import Schedule

__all__ = [
    "SET_COLOURS",
    "SetStyle",
    "TaskLine",
    "InputPanel",
    "run_colour",
    "run_style",
    "set_colours",
    "controller_sets",
    "draw_set",
    "draw_trajectories",
    "draw_input_norm",
    "draw_task_values",
    "plane_coordinates",
    "input_figure",
    "plane_limits",
    "overview_figure",
    "save",
]

#: Colours of the sets, given out in the order the sets are named
#: ([`set_colours`][stlqp.io.figures.common.set_colours]).
#: Colours of the sets (ColorBrewer Set2: muted, apart from the saturated run colours below).
#: ColorBrewer's Set2, then Dark2 (the same hues, darker: a ninth to sixteenth set stays distinct), then repeating.
SET_COLOURS = (
    "#66c2a5", "#8da0cb", "#fc8d62", "#e78ac3", "#a6d854", "#ffd92f", "#e5c494", "#b3b3b3",
    "#1b9e77", "#7570b3", "#d95f02", "#e7298a", "#66a61e", "#e6ab02", "#a6761d", "#666666",
)  # fmt: skip
_RUN_COLOURS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf"]
#: Line styles of runs 0-7, 8-15, ... (the colours repeat after eight runs).
_RUN_STYLES = ("-", "--", "-.", ":")


@dataclass(frozen=True)
class SetStyle:
    """How to draw one set."""

    colour: str = "#4c72b0"
    fill: bool = True
    alpha: float = 0.18
    linestyle: str = "-"
    label: str | None = None
    invert: bool = False  # fill the outside (for an obstacle given as a complement)


@dataclass(frozen=True)
class TaskLine:
    """One line of the ``h(x(t))`` panel: a set and, optionally, its deadline."""

    label: str
    region: Set
    deadline: float | None = None
    window: tuple[float, float] | None = None  # where the task must hold (shaded)
    colour: str = "#333333"


@dataclass(frozen=True)
class InputPanel:
    """One input panel: which norm of ``u(t)`` is drawn and against which lines.

    Attributes
    ----------
    norm : {"2", "inf"}
        Euclidean norm ``|u|_2`` or ``max_i |u_i|``.
    bound : float, optional
        The bound the controller enforces in this norm (thin dashed line).
    references : tuple of (float, str)
        Further levels to compare with, e.g. a bound stated in a paper (thin dash-dotted lines).
    bound_label : str, optional
        Legend text of ``bound`` (default ``"bound <value>"``).
    events : tuple of ndarray
        Per run, times to mark with ticks at the top of the panel (e.g. control instants where a
        fallback produced the input); labelled ``events_label``.
    events_label : str
    """

    norm: str = "2"
    bound: float | None = None
    references: tuple[tuple[float, str], ...] = ()
    bound_label: str | None = None
    events: tuple[np.ndarray, ...] = ()
    events_label: str = ""


def run_colour(i: int) -> str:
    """Colour of run ``i``.

    Parameters
    ----------
    i : int
        Index of the run (the colours repeat after eight runs).

    Returns
    -------
    str
        A Matplotlib colour.
    """
    return _RUN_COLOURS[i % len(_RUN_COLOURS)]


def run_style(i: int) -> str:
    """Line style of run ``i``: solid for the first eight runs, then dashed, dash-dotted, dotted (the colours repeat)."""
    return _RUN_STYLES[(i // len(_RUN_COLOURS)) % len(_RUN_STYLES)]


def set_colours(names: Sequence[str]) -> dict[str, str]:
    """Set name -> colour, from `SET_COLOURS` in the order of ``names`` (repeating).

    ``stlqp run`` and ``stlqp paper`` both colour the sets of a spec this way, in the order of
    ``Problem.used_sets()``, so one set has one colour in every figure of that spec.

    Parameters
    ----------
    names : sequence of str

    Returns
    -------
    dict of str to str
    """
    return {n: SET_COLOURS[i % len(SET_COLOURS)] for i, n in enumerate(names)}


def controller_sets(schedule: Schedule) -> dict[str, Set]:
    """Per set name, the smooth tightened set the controller drove to (reach) or kept.

    Parameters
    ----------
    schedule : Schedule

    Returns
    -------
    dict of str to Set
        The first reach target of each label over the phases, then the first kept region of
        each label not yet named.
    """
    out: dict[str, Set] = {}
    for phase in schedule.phases:
        for task in phase.reach:
            out.setdefault(task.label, task.target)
    for phase in schedule.phases:
        for kept in phase.keep:
            out.setdefault(kept.label, kept.region)
    return out


def draw_set(
    ax: Axes, region: Set, limits: tuple[float, float, float, float], style: SetStyle, resolution: int = 400
) -> None:
    """Draw ``{h <= 0}`` of a 2-D set as the zero level of ``h`` on a grid.

    Parameters
    ----------
    ax : Axes
    region : Set
        A set of ``R^2``.
    limits : (float, float, float, float)
        The window ``(xmin, xmax, ymin, ymax)`` of the grid.
    style : SetStyle
        Colour, fill and line style; its label goes into the legend when the set is visible.
    resolution : int
        Grid points per axis.
    """
    xs = np.linspace(limits[0], limits[1], resolution)
    ys = np.linspace(limits[2], limits[3], resolution)
    X, Y = np.meshgrid(xs, ys)
    H = region.value(np.stack([X, Y], axis=-1))
    if style.fill:
        levels = [0.0, np.inf] if style.invert else [-np.inf, 0.0]
        ax.contourf(X, Y, H, levels=levels, colors=[style.colour], alpha=style.alpha)
    cs = ax.contour(X, Y, H, levels=[0.0], colors=[style.colour], linestyles=style.linestyle, linewidths=1.4)
    if style.label and cs.allsegs and cs.allsegs[0]:
        ax.plot([], [], color=style.colour, linestyle=style.linestyle, label=style.label)


def draw_trajectories(
    ax: Axes,
    trajectories: Sequence[Trajectory],
    labels: Sequence[str] | None = None,
    plane: tuple[int, int] = (0, 1),
    marks: Sequence[float] = (),
) -> None:
    """Planar trajectories (the state coordinates ``plane``), start marked ``o`` and end marked ``x``.

    Parameters
    ----------
    ax : Axes
    trajectories : sequence of Trajectory
        Run ``i`` is drawn in [`run_colour`][stlqp.io.figures.common.run_colour] ``(i)``.
    labels : sequence of str, optional
        Legend text per run.
    plane : (int, int)
        The state coordinates drawn.
    marks : sequence of float
        Times at which each run's position is marked with a small diamond (the phase switches of a
        spatio-temporal mission: where each run was at each deadline).
    """
    a, b = plane
    for i, traj in enumerate(trajectories):
        c = run_colour(i)
        label = labels[i] if labels is not None else None
        style = _RUN_STYLES[(i // len(_RUN_COLOURS)) % len(_RUN_STYLES)]  # after the colours repeat
        ax.plot(traj.x[:, a], traj.x[:, b], color=c, lw=1.5, ls=style, label=label)
        ax.plot(traj.x[0, a], traj.x[0, b], "o", color=c, ms=6, mfc="white", mew=1.5)
        ax.plot(traj.x[-1, a], traj.x[-1, b], "x", color=c, ms=7, mew=2)
        for t in marks:  # where the run is at each marked time
            k = min(int(np.searchsorted(traj.t, t)), len(traj.t) - 1)
            ax.plot(traj.x[k, a], traj.x[k, b], "D", color=c, ms=4.5, mec="k", mew=0.6)


def _input_values(u: np.ndarray, norm: str) -> np.ndarray:
    """``max_i |u_i|`` (``norm="inf"``) or ``|u|_2`` (``norm="2"``) of each row of ``u``."""
    if norm == "inf":
        return np.abs(u).max(axis=1)
    if norm == "2":
        return np.linalg.norm(u, axis=1)
    raise ValueError(f"norm must be '2' or 'inf', got {norm!r}")


def draw_input_norm(
    ax: Axes,
    trajectories: Sequence[Trajectory],
    bound: float | None = None,
    marks: Iterable[float] = (),
    norm: str = "2",
    references: Sequence[tuple[float, str]] = (),
    labels: Sequence[str] | None = None,
    panel: InputPanel | None = None,
) -> None:
    """``|u(t)|`` per run against its bound, with the phase switches marked.

    Parameters
    ----------
    ax : Axes
    trajectories : sequence of Trajectory
    bound : float, optional
        Drawn as a thin dashed line above the curves, so that stretches saturated at the bound stay
        visible; the y-axis leaves 10 % headroom above the highest line.
    marks : iterable of float
        Times of phase switches (dotted vertical lines).
    norm : {"2", "inf"}
        Euclidean norm ``|u|_2`` or ``max_i |u_i|``.
    references : sequence of (float, str)
        Further levels (value, label), thin dash-dotted.
    labels : sequence of str, optional
        Legend text per run.
    panel : InputPanel, optional
        Overrides ``norm``, ``bound`` and ``references``, and adds its bound label and events.
    """
    if panel is not None:
        norm, bound, references = panel.norm, panel.bound, panel.references
    top = 0.0
    for i, traj in enumerate(trajectories):
        values = _input_values(traj.u, norm)
        top = max(top, float(values.max()))
        ax.plot(
            traj.t,
            values,
            color=run_colour(i),
            lw=1.2,
            drawstyle="steps-post",
            label=labels[i] if labels is not None else None,
        )
    name = "$\\max_i |u_i(t)|$" if norm == "inf" else "$\\|u(t)\\|_2$"
    if bound is not None:
        text = panel.bound_label if panel is not None and panel.bound_label else f"bound {bound:.4g}"
        ax.axhline(bound, color="k", ls=(0, (4, 3)), lw=0.8, zorder=5, label=text)
        top = max(top, bound)
    for value, label in references:
        ax.axhline(value, color="0.35", ls="-.", lw=0.8, zorder=5, label=label)
        top = max(top, value)
    for k, t in enumerate(marks):
        ax.axvline(t, color="0.5", ls=":", lw=1, label="phase switch" if k == 0 else None)
    if top > 0:
        ax.set_ylim(-0.03 * top, 1.1 * top)
    if panel is not None and panel.events:
        _draw_events(ax, panel.events, panel.events_label)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="center right", fontsize=8, framealpha=0.9)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(name)
    ax.grid(alpha=0.3)


def _draw_events(ax: Axes, events: Sequence[np.ndarray], label: str) -> None:
    """Per run, short ticks at the top of ``ax`` (in the headroom above the bounds) at the times ``events[i]``."""
    marked = False
    for i, times in enumerate(events):
        if len(times):
            ax.plot(
                times,
                np.full(len(times), 0.965 - 0.012 * i),
                "|",
                color=run_colour(i),
                ms=5,
                transform=ax.get_xaxis_transform(),
                label=None if marked else label,
            )
            marked = True


def input_figure(
    title: str,
    trajectories: Sequence[Trajectory],
    panels: Sequence[InputPanel],
    marks: Iterable[float] = (),
    labels: Sequence[str] | None = None,
) -> Figure:
    """One [`draw_input_norm`][stlqp.io.figures.common.draw_input_norm] panel per entry of ``panels``, stacked with a
    shared time axis.

    Parameters
    ----------
    title : str
    trajectories : sequence of Trajectory
    panels : sequence of InputPanel
    marks : iterable of float
        Times of phase switches (dotted vertical lines in every panel).
    labels : sequence of str, optional
        Legend text per run, in the legend of the first panel.

    Returns
    -------
    Figure
    """
    marks = tuple(marks)
    fig = Figure(figsize=(12, 1.2 + 2.4 * len(panels)), layout="constrained")
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    for k, (ax, panel) in enumerate(zip(axes, panels)):
        draw_input_norm(ax, trajectories, marks=marks, labels=labels if k == 0 else None, panel=panel)
    for ax in axes[:-1]:
        ax.set_xlabel("")
    fig.suptitle(title)
    return fig


def draw_task_values(ax: Axes, trajectories: Sequence[Trajectory], task: TaskLine) -> None:
    """``h(x(t))`` of one task for every run; zero line, deadline, and the hold window shaded.

    Parameters
    ----------
    ax : Axes
    trajectories : sequence of Trajectory
    task : TaskLine
    """
    for i, traj in enumerate(trajectories):
        ax.plot(traj.t, task.region.value(traj.x), color=run_colour(i), lw=1.2)
    ax.axhline(0.0, color="k", lw=0.8)
    if task.window is not None:
        end = min(task.window[1], max(tr.t[-1] for tr in trajectories))
        ax.axvspan(task.window[0], end, color="#2ca02c", alpha=0.08, label="must hold")
    if task.deadline is not None:
        ax.axvline(task.deadline, color="#d62728", ls="--", lw=1.2, label=f"deadline {task.deadline:g} s")
    ax.set_ylabel(f"h {task.label}")
    ax.set_xlabel("t [s]")
    ax.grid(alpha=0.3)
    if task.window is not None or task.deadline is not None:
        ax.legend(loc="upper right", fontsize=8)


def plane_coordinates(sets: Iterable[Set], state_dim: int) -> tuple[int, int] | None:
    """The two state coordinates of the spatial figure: ``(0, 1)`` for a 2-D state, else the first two
    coordinates named by the sets given on some coordinates (``on = [...]``), ``None`` if fewer."""
    if state_dim == 2:
        return (0, 1)
    found: list[int] = []
    for s in sets:
        for c in _coordinates_of(s):
            if c not in found:
                found.append(c)
    return (found[0], found[1]) if len(found) >= 2 else None


def _coordinates_of(s: Set) -> tuple[int, ...]:
    if isinstance(s, OnCoordinates):
        return s.coordinates
    if isinstance(s, (Complement, Tightened)):
        return _coordinates_of(s.inner if isinstance(s, Complement) else s.base)
    if isinstance(s, (Intersection, Union)):
        return tuple(c for part in s.parts for c in _coordinates_of(part))
    return ()


def plane_limits(
    sets: Iterable[Set], trajectories: Sequence[Trajectory], pad: float = 0.08, plane: tuple[int, int] = (0, 1)
) -> tuple[float, float, float, float]:
    """A window containing the bounded sets (of the plane) and the trajectories (coordinates ``plane``).

    Parameters
    ----------
    sets : iterable of Set
        Sets without a bounding box (e.g. complements) are left out.
    trajectories : sequence of Trajectory
    pad : float
        Margin on each side, as a fraction of the width (height) of the window.

    Returns
    -------
    (float, float, float, float)
        ``(xmin, xmax, ymin, ymax)``.
    """
    lows, highs = [], []
    for s in sets:
        box = s.bounding_box()
        if box is not None:
            lows.append(box[0][:2])
            highs.append(box[1][:2])
    for traj in trajectories:
        lows.append(traj.x[:, list(plane)].min(axis=0))
        highs.append(traj.x[:, list(plane)].max(axis=0))
    lo = np.min(lows, axis=0)
    hi = np.max(highs, axis=0)
    span = np.maximum(hi - lo, 1e-6)
    lo, hi = lo - pad * span, hi + pad * span
    return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])


def overview_figure(
    title: str,
    trajectories: Sequence[Trajectory],
    sets: Mapping[str, tuple[Set, SetStyle]],
    tasks: Sequence[TaskLine],
    input_bound: float | None = None,
    marks: Iterable[float] = (),
    limits: tuple[float, float, float, float] | None = None,
    run_labels: Sequence[str] | None = None,
    input_norm: str = "2",
    input_panels: Sequence[InputPanel] | None = None,
) -> Figure:
    """Plane view (2-D states) beside the input panels and one ``h(x(t))`` panel per task.

    Parameters
    ----------
    title : str
    trajectories : sequence of Trajectory
    sets : mapping of str to (Set, SetStyle)
        The sets of the plane view; a style without a label is labelled with the key.
    tasks : sequence of TaskLine
        One [`draw_task_values`][stlqp.io.figures.common.draw_task_values] panel each.
    input_bound : float, optional
        Bound of the default input panel.
    marks : iterable of float
        Times of phase switches.
    limits : (float, float, float, float), optional
        Window of the plane view (default [`plane_limits`][stlqp.io.figures.common.plane_limits]).
    run_labels : sequence of str, optional
        Legend text per run (plane view).
    input_norm : {"2", "inf"}
        Norm of the default input panel.
    input_panels : sequence of InputPanel, optional
        The input panels, drawn by [`draw_input_norm`][stlqp.io.figures.common.draw_input_norm]; default one panel of
        ``input_norm`` against ``input_bound``.

    Returns
    -------
    Figure
    """
    panels = tuple(input_panels) if input_panels is not None else (InputPanel(input_norm, input_bound),)
    n_right = len(panels) + len(tasks)
    planar = bool(trajectories) and trajectories[0].x.shape[1] == 2
    fig = Figure(figsize=(12, max(4.5, 2.0 * n_right)), layout="constrained")
    grid = fig.add_gridspec(n_right, 2, width_ratios=[1.15, 1.0])
    if planar:
        ax = fig.add_subplot(grid[:, 0])
        lim = limits or plane_limits([s for s, _ in sets.values()], trajectories)
        for name, (region, style) in sets.items():
            draw_set(ax, region, lim, style if style.label else SetStyle(**{**style.__dict__, "label": name}))
        draw_trajectories(ax, trajectories, run_labels)
        ax.set_xlim(lim[0], lim[1])
        ax.set_ylim(lim[2], lim[3])
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x1")
        ax.set_ylabel("x2")
        ax.legend(loc="best", fontsize=8)
        ax.grid(alpha=0.3)
        ax.set_title("trajectories (o start, x end)")
    marks = tuple(marks)
    ax_u = fig.add_subplot(grid[0, 1])
    right = []
    for k, panel in enumerate(panels):
        right.append(ax_u if k == 0 else fig.add_subplot(grid[k, 1], sharex=ax_u))
        draw_input_norm(right[-1], trajectories, marks=marks, panel=panel)
    for k, task in enumerate(tasks):
        right.append(fig.add_subplot(grid[len(panels) + k, 1], sharex=ax_u))
        draw_task_values(right[-1], trajectories, task)
    for ax in right[:-1]:
        ax.set_xlabel("")
    fig.suptitle(title)
    return fig


def save(fig: Figure, path: str | Path, dpi: int = 130) -> Path:
    """Write ``fig`` to ``path``, creating the folder.

    Parameters
    ----------
    fig : Figure
    path : str or Path
        The format follows the extension (``.png``).
    dpi : int

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path
