"""The figures of ``stlqp run``: ``trajectories.png`` (a plane of the state) and ``signals.png``.

A control engineer expects to see the sets with the trajectories, the input
against its bound, and ``h(x(t))`` of every task with its window and
deadline. [`write_figures`][stlqp.io.figures.runs.write_figures] draws these from a
[`Problem`][stlqp.io.spec.Problem], its [`Schedule`][stlqp.logic.schedule.Schedule],
the ``(Trajectory, RunReport)`` pairs of [`stlqp.pipeline.run`][stlqp.pipeline.run] and,
optionally, the bridge chains of each run; the table, ``report.json`` and
``trajectories.npz`` are written by [`stlqp.io.report`][stlqp.io.report].
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from stlqp.core.text import format_time
from stlqp.data.runs import Trajectory
from stlqp.io.figures.bridges import draw_bridge
from stlqp.io.figures.common import SetStyle, draw_set, run_colour, set_colours
from stlqp.io.figures.spatial import (
    controller_shared_sets,
    draw_set_3d,
    plot_view,
    robot_colours,
    shared_sets,
    snapshot_figure,
    space_limits,
)
from stlqp.io.spec import Problem
from stlqp.io.spec_plot import PlotView
from stlqp.logic.schedule import Schedule
from stlqp.logic.verify import RunReport
from stlqp.sets.base import Complement
from stlqp.sets.separation import Separation
from stlqp.sets.smooth import Ball

__all__ = ["write_figures", "input_bound_view", "verdict"]

Results = Sequence[tuple[Trajectory, RunReport]]


def input_bound_view(problem: Problem) -> tuple[str, float | None, Any]:
    """How the input panel shows the input limits: ``(label, bound, values)``.

    * a box ``|u_i| <= c`` with the same ``c`` for every input: the largest
      ``|u_i(t)|`` against ``c``;
    * other limits ``A u <= b`` with every ``b_k > 0``: the load
      ``max_k (A u)_k / b_k`` against 1 (admissible while ``<= 1``);
    * no limits (or some ``b_k <= 0``): the Euclidean norm ``|u(t)|``, no bound.

    Returns
    -------
    label : str
    bound : float or None
    values : callable
        Maps an input array ``(N, m)`` to the plotted values ``(N,)``.
    """
    box = problem.input_box
    if box is not None:
        lo, hi = box
        c = float(hi[0])
        if np.allclose(hi, c) and np.allclose(lo, -c) and c > 0:
            return "max$_i$ |u$_i$(t)|", c, lambda u: np.abs(u).max(axis=1)
    A, b = problem.input_limits.A, problem.input_limits.b
    if A.shape[0] and np.all(b > 0):
        return "input load max$_k$ (A u)$_k$ / b$_k$", 1.0, lambda u: (u @ A.T / b).max(axis=1)
    return "|u(t)|", None, lambda u: np.linalg.norm(u, axis=1)


def verdict(results: Results) -> str:
    """``satisfied 3 of 4, least robustness 0.05``: what every figure of a run says about it."""
    n_ok = sum(1 for _, rep in results if rep.satisfied)
    least = min(rep.robustness for _, rep in results)
    return f"satisfied {n_ok} of {len(results)}, least robustness {least:.3g}"


#: Legend text lines per column beyond which the legend of a figure gets a second column.
LEGEND_LINES = 18
#: Height of one legend text line at font size 8, in inches (with its spacing).
LEGEND_LINE_HEIGHT = 0.19
#: Width added to a figure for the second legend column, in inches.
LEGEND_COLUMN_WIDTH = 3.4


def _legend_outside(ax, **kwargs) -> None:
    """The axes' legend to the right of them, in two columns when it is long, and the figure made tall
    enough for it (a mission with ten sets and eight runs lists some thirty entries)."""
    handles, labels = ax.get_legend_handles_labels()
    if not handles:
        return
    lines = sum(1 + label.count("\n") for label in labels)
    ncol = 1 if lines <= LEGEND_LINES else 2
    ax.legend(
        handles,
        labels,
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        fontsize=8,
        borderaxespad=0.0,
        ncol=ncol,
        **kwargs,
    )
    fig = ax.get_figure()
    if fig is None:
        return
    needed = LEGEND_LINE_HEIGHT * math.ceil(lines / ncol) + 1.0  # the title's and the axes' margins
    width, height = fig.get_size_inches()
    # the second column gets its own room: the axes (and the title above them) keep their width
    fig.set_size_inches(width + (LEGEND_COLUMN_WIDTH if ncol == 2 else 0.0), max(height, needed))


def _phase_marks(schedule: Schedule, t_end: float) -> list[float]:
    return sorted({p.start for p in schedule.phases if 0 < p.start < t_end})


def _draw_robots(ax, results: Results, view: PlotView, marks: Sequence[float]) -> None:
    """Every robot's trajectory of every run: start ``o``, end ``x``, a diamond at each phase switch."""
    robots = len(view.positions)
    styles = robot_colours(robots, len(results))
    for i, (traj, rep) in enumerate(results):
        for r, coordinates in enumerate(view.positions):
            colour, line = styles[i][r]
            p = traj.x[:, list(coordinates)]
            label: str | None
            if robots == 1:
                label = f"run {i}: x0 = (" + ", ".join(f"{v:g}" for v in rep.x0) + ")"
            else:
                label = (f"robot {r + 1}" if len(results) == 1 else f"run {i}, robot {r + 1}") if i < 2 else None
            ax.plot(*p.T, color=colour, ls=line, lw=1.5, label=label)
            ax.plot(*p[0], "o", color=colour, ms=6, mfc="white", mew=1.5)
            ax.plot(*p[-1], "x", color=colour, ms=7, mew=2)
            for t in marks:  # where the robot is at each phase switch
                k = min(int(np.searchsorted(traj.t, t)), len(traj.t) - 1)
                ax.plot(*p[k], "D", color=colour, ms=4.5, mec="k", mew=0.6)


def _draw_shared_sets(ax, problem: Problem, schedule: Schedule, view: PlotView, limits) -> dict:
    """The exact sets (filled) and, in a plane, the controller's (dashed) in the robots' space; the exact ones drawn."""
    n = problem.state_dim
    used = problem.used_sets()
    shared = shared_sets(used, view, n)
    colours = set_colours(list(used))
    if view.dimension == 3:
        for name, (_, region) in shared.items():
            if draw_set_3d(ax, region, limits, colours[name]):
                ax.plot([], [], "o", color=colours[name], ms=4, label=f"{name} (boundary)")
        return shared
    lim = (limits[0][0], limits[0][1], limits[1][0], limits[1][1])
    for name, (_, region) in shared.items():
        obstacle = isinstance(region, Complement)
        label = f"{name}: outside the shaded region" if obstacle else name
        draw_set(ax, region, lim, SetStyle(colour=colours[name], alpha=0.16, label=label, invert=obstacle))
    controller = controller_shared_sets(schedule, view, n)
    for name, (_, region) in controller.items():
        draw_set(ax, region, lim, SetStyle(colour=colours.get(name, "0.3"), fill=False, linestyle="--"))
    if controller:
        ax.plot([], [], color="0.35", ls="--", lw=1.4, label="used by the controller\n(smooth, tightened)")
    return shared


def _spatial_figure(problem: Problem, schedule: Schedule, results: Results, view: PlotView, plans=None):
    """``trajectories.png``: the sets and every robot's trajectory in the robots' space (2-D or 3-D)."""
    trajs = [t for t, _ in results]
    n = problem.state_dim
    used = problem.used_sets()
    limits = space_limits([s for _, s in shared_sets(used, view, n).values()], trajs, view)
    three = view.dimension == 3
    if three:
        fig = Figure(figsize=(10.5, 8.0), layout="constrained")
        ax = fig.add_subplot(projection="3d")
        equal = False
    else:
        (x0, x1), (y0, y1) = limits
        ratio = (y1 - y0) / (x1 - x0) if x1 > x0 else 1.0
        equal = 0.2 <= ratio <= 5.0
        fig = Figure(figsize=(9.5, min(9.0, max(4.0, 6.2 * ratio)) if equal else 5.5), layout="constrained")
        ax = fig.add_subplot()
    shared = _draw_shared_sets(ax, problem, schedule, view, limits)
    # chains are planned in the plane of the state or of the positions (a double integrator's, a look-ahead
    # point's): drawn when the figure shows one robot's plane
    planar = n == 2 or (len(view.positions) == 1 and len(view.positions[0]) == 2)
    drawn = [b for plan in plans or () for _, b in plan.bridges if b.start.shape[0] == 2] if planar else []
    if drawn:
        for bridge in drawn:
            draw_bridge(ax, bridge, label=None)
        ax.plot(
            [], [], color="tab:purple", ls=":", lw=1.5, label="bridge chains (automatic):\nballs dashed, path dotted"
        )
    t_end = max(float(tr.t[-1]) for tr in trajs)
    marks = _phase_marks(schedule, t_end)
    _draw_robots(ax, results, view, marks)
    ax.plot([], [], "o", color="0.3", mfc="white", label="start")
    ax.plot([], [], "x", color="0.3", mew=2, label="end")
    if marks:
        times = ", ".join(format_time(t) for t in marks)
        ax.plot([], [], "D", color="0.3", ms=4.5, mec="k", mew=0.6, label=f"at t = {times}\n(phase switches)")
    _draw_switches(ax, trajs, view)
    names = problem.state_names
    ax.set_xlim(*limits[0])
    ax.set_ylim(*limits[1])
    ax.set_xlabel(", ".join(dict.fromkeys(names[p[0]] for p in view.positions)))
    ax.set_ylabel(", ".join(dict.fromkeys(names[p[1]] for p in view.positions)))
    if three:
        ax.set_zlim(*limits[2])
        ax.set_zlabel(", ".join(dict.fromkeys(names[p[2]] for p in view.positions)))
    elif equal:
        ax.set_aspect("equal", adjustable="box")
    ax.grid(alpha=0.3)
    scale = "" if equal or three else "  (axes not to scale)"
    hidden = sorted(set(used) - set(shared))
    separations = [h for h in hidden if isinstance(used[h], Separation)]
    others = [h for h in hidden if h not in separations]
    note = f"\nnot drawn (sets of other coordinates): {', '.join(others)}" if others else ""
    if separations:
        d = min(used[h].distance for h in separations)  # type: ignore[attr-defined]  # Separation sets
        note += f"\npairwise separation of {len(separations)} pair(s), d = {d:g}: see the snapshots and signals"
    if schedule.plan is not None:  # the planner's candidate that ran (stlqp.logic.planner)
        note += f"\nplanned as: {_wrapped(schedule.plan.kept.formula)}"
    ax.set_title(f"{problem.name}: {verdict(results)}\n{_wrapped(problem.formula_text)}{scale}{note}", fontsize=10)
    _legend_outside(ax)
    return fig


def _draw_switches(ax, trajs, view: PlotView) -> None:
    """A star where a run changed planned candidate or recovered from a stall (``Trajectory.switch``), on every
    robot's position; a recovery's retreat and chain balls dashed (a 2-D state)."""
    from matplotlib.patches import Circle  # local import: no import-time cost or side effect

    switched: list[str] = []
    recovered: list[str] = []
    chains = False
    for tr in trajs:
        if tr.switch is None:
            continue
        k = min(int(np.searchsorted(tr.t, tr.switch.time - 1e-12)), len(tr.t) - 1)
        for position in view.positions:
            ax.plot(*[[tr.x[k, c]] for c in position], "*", color="gold", ms=14, mec="k", mew=0.8, zorder=6)
        (recovered if tr.switch.recovery else switched).append(format_time(tr.switch.time))
        if not tr.switch.recovery or tr.x.shape[1] != 2 or tuple(view.positions) != ((0, 1),):
            continue
        for phase in tr.switch.phases:
            for task in phase.reach:
                if phase.start >= tr.switch.time and "-recovery" in task.label and isinstance(task.goal, Ball):
                    ball = task.goal
                    ax.add_patch(Circle(tuple(ball.center), ball.radius, fill=False, ls="--", lw=0.9, ec="tab:brown"))
                    chains = True
    if switched:
        ax.plot(
            [], [], "*", color="gold", ms=12, mec="k", mew=0.8, label=f"changed candidate at t = {', '.join(switched)}"
        )
    if recovered:
        ax.plot(
            [], [], "*", color="gold", ms=12, mec="k", mew=0.8, label=f"stall recovered at t = {', '.join(recovered)}"
        )
    if chains:
        ax.plot([], [], color="tab:brown", ls="--", lw=0.9, label="recovery: retreat and chain balls")


def _task_panel(ax, problem: Problem, trajs: Sequence[Trajectory], task, marks: Sequence[float]) -> None:
    region = problem.sets[task.set_name]
    t_end = max(float(tr.t[-1]) for tr in trajs)
    for i, tr in enumerate(trajs):
        ax.plot(tr.t, np.asarray(region.value(tr.x), dtype=float), color=run_colour(i), lw=1.2)
    ax.axhline(0.0, color="k", lw=0.8)
    a, b = task.interval.start, task.interval.end
    shown_end = min(b, t_end)
    if task.kind == "G":
        if shown_end > a:
            ax.axvspan(a, shown_end, color="#2ca02c", alpha=0.10, label="must hold (h <= 0)")
        elif a == shown_end:
            ax.axvline(a, color="#2ca02c", lw=2.0, alpha=0.5, label="must hold (h <= 0)")
        if a > 0:
            ax.axvline(a, color="#d62728", ls="--", lw=1.2, label=f"in by {format_time(a)} s")
    else:
        if shown_end > a:
            ax.axvspan(a, shown_end, color="#1f77b4", alpha=0.08, label="h <= 0 at some time here")
        ax.axvline(b, color="#d62728", ls="--", lw=1.2, label=f"deadline {format_time(b)} s")
    for t in marks:
        ax.axvline(t, color="0.6", ls=":", lw=0.9)
    ax.set_ylabel(f"h {task.set_name}(x)")
    ax.set_title(task.text, fontsize=9, loc="left")
    ax.grid(alpha=0.3)
    _legend_outside(ax)


def _separation_panel(ax, problem: Problem, trajs: Sequence[Trajectory], tasks, marks: Sequence[float]) -> None:
    """The closest pair of robots over time: ``min over pairs |p_i - p_j|`` against the separation ``d``."""
    pairs = [s for s in (problem.sets[t.set_name] for t in tasks) if isinstance(s, Separation)]
    for i, tr in enumerate(trajs):
        closest = np.min(
            [np.linalg.norm(tr.x[:, list(s.first)] - tr.x[:, list(s.second)], axis=1) for s in pairs], axis=0
        )
        ax.plot(tr.t, closest, color=run_colour(i), lw=1.2, label=f"run {i}" if len(trajs) > 1 else None)
    d = min(s.distance for s in pairs)
    ax.axhline(d, color="#d62728", ls="--", lw=1.2, label=f"d = {d:g} (must stay above)")
    for t in marks:
        ax.axvline(t, color="0.6", ls=":", lw=0.9)
    ax.set_ylabel("closest pair")
    ax.set_title(
        f"distance of the closest of {len(pairs)} pair(s) of robots (G[0,inf) apart_i_j)", fontsize=9, loc="left"
    )
    ax.grid(alpha=0.3)
    _legend_outside(ax)


def _input_panel(ax, problem: Problem, results: Results, j: int, marks: Sequence[float], per_input: bool) -> None:
    """Panel ``j`` of the inputs: ``u_j(t)`` against its box limits, else the load of the polytope (or the
    aggregated view of [`input_bound_view`][stlqp.io.figures.runs.input_bound_view] for many inputs)."""
    if per_input and j < problem.input_dim:
        for i, (tr, _rep) in enumerate(results):
            ax.plot(tr.t, tr.u[:, j], color=run_colour(i), lw=1.1, drawstyle="steps-post", label=f"run {i}")
        if problem.input_box is not None:
            lo, hi = (float(v[j]) for v in problem.input_box)
            ax.axhline(hi, color="k", ls="--", lw=1.0, label="limits")
            ax.axhline(lo, color="k", ls="--", lw=1.0)
        ax.set_ylabel(problem.input_names[j])
        title = "inputs (dotted: phase switches)" if j == 0 else None
    else:
        label, bound, values = input_bound_view(problem)
        for i, (tr, _rep) in enumerate(results):
            ax.plot(tr.t, values(tr.u), color=run_colour(i), lw=1.1, drawstyle="steps-post", label=f"run {i}")
        if bound is not None:
            ax.axhline(bound, color="k", ls="--", lw=1.0, label=f"bound {bound:g}")
        ax.set_ylabel(label)
        title = "input limits (dotted: phase switches)"
    for t in marks:
        ax.axvline(t, color="0.6", ls=":", lw=0.9)
    if title:
        ax.set_title(title, fontsize=9, loc="left")
    ax.grid(alpha=0.3)
    if j == 0 or not per_input:
        _legend_outside(ax)


def _signals_figure(problem: Problem, schedule: Schedule, results: Results):
    trajs = [t for t, _ in results]
    n = problem.state_dim
    state_panels = 0 if n == 2 else (n if n <= 4 else 1)
    separations = [t for t in schedule.tasks if isinstance(problem.sets.get(t.set_name), Separation)]
    tasks = [t for t in schedule.tasks if t not in separations]
    m = problem.input_dim
    per_input = m <= 4  # each u_i(t) against its limits; many inputs: one panel of the aggregated view
    box = problem.input_box is not None
    input_panels = (m + (0 if box or problem.input_limits.A.shape[0] == 0 else 1)) if per_input else 1
    n_panels = state_panels + input_panels + len(tasks) + bool(separations)
    fig = Figure(figsize=(10.0, 1.9 * n_panels + 1.0), layout="constrained")
    axes = fig.subplots(n_panels, 1, sharex=True, squeeze=False)[:, 0]
    t_end = max(float(tr.t[-1]) for tr in trajs)
    marks = _phase_marks(schedule, t_end)
    k = 0
    if state_panels:
        for j in range(state_panels):
            ax = axes[k]
            k += 1
            per_component = n <= 4
            for i, tr in enumerate(trajs):
                if per_component:
                    ax.plot(tr.t, tr.x[:, j], color=run_colour(i), lw=1.2)
                else:  # many states: all in one panel, one line style per state
                    for jj in range(n):
                        ax.plot(tr.t, tr.x[:, jj], color=run_colour(i), lw=1.1, ls=("-", "--", ":", "-.")[jj % 4])
            ax.set_ylabel(problem.state_names[j] if per_component else "x(t)")
            ax.grid(alpha=0.3)
            for t in marks:
                ax.axvline(t, color="0.6", ls=":", lw=0.9)
    for j in range(input_panels):
        _input_panel(axes[k], problem, results, j, marks, per_input)
        k += 1
    for task in tasks:
        _task_panel(axes[k], problem, trajs, task, marks)
        k += 1
    if separations:
        _separation_panel(axes[k], problem, trajs, separations, marks)
    axes[-1].set_xlabel("t [s]")
    axes[-1].set_xlim(0.0, t_end)
    fig.suptitle(f"{problem.name}: inputs and h(x(t)) per task (h <= 0 inside)\n{verdict(results)}", fontsize=10)
    return fig


def _wrapped(formula: str, width: int = 70, max_lines: int = 4) -> str:
    """The formula broken after ``&`` into lines of at most about ``width`` characters (titles), at most
    ``max_lines`` of them (then ``...``)."""
    lines, line = [], ""
    for part in formula.split(" & "):
        candidate = part if not line else f"{line} & {part}"
        if line and len(candidate) > width:
            lines.append(line + " &")
            line = part
        else:
            line = candidate
    lines.append(line)
    if len(lines) > max_lines:
        lines = lines[:max_lines] + ["..."]
    return "\n".join(lines)


def write_figures(
    out_dir: str | Path, problem: Problem, schedule: Schedule, results: Results, plans=None, *, fmt: str = "png"
) -> list[Path]:
    """Draw the figures of a run into ``out_dir``.

    * ``trajectories.png`` (2-D states, or the first two coordinates the sets are given on with
      ``on = [...]``, e.g. the positions of a double integrator): the exact sets of the formula
      (filled, solid edge; the outside of an obstacle is shown by filling
      the obstacle), the smooth tightened sets the controller used (dashed),
      the trajectories with start ``o`` and end ``x``;
    * ``signals.png``: the states over time (other than 2-D states), each
      input ``u_i(t)`` against its box limits (and the load of a polytope of
      limits, [`input_bound_view`][stlqp.io.figures.runs.input_bound_view]), and ``h(x(t))`` on
      the exact set of every task with its window shaded and its deadline
      marked.

    Parameters
    ----------
    out_dir : str or Path
    problem : Problem
    schedule : Schedule
    results : sequence of (Trajectory, RunReport)
    plans : sequence of BridgedPlan, optional
        Per run, the bridge chains spliced into its schedule ([`stlqp.pipeline.plan_runs`][stlqp.pipeline.plan_runs]),
        drawn in ``trajectories.png``.
    fmt : {"png", "pdf", "svg"}
        The file format (``stlqp run --format``).

    Returns
    -------
    list of Path
        The files written (none without results).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    if not results:
        return written
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        view = plot_view(problem)
        if view is not None:
            fig = _spatial_figure(problem, schedule, results, view, plans)
            path = out / f"trajectories.{fmt}"
            fig.savefig(path, dpi=130)
            written.append(path)
            snapshots = snapshot_figure(problem, schedule, [t for t, _ in results], view, verdict(results))
            if snapshots is not None:
                path = out / f"snapshots.{fmt}"
                snapshots.savefig(path, dpi=110)
                written.append(path)
        fig = _signals_figure(problem, schedule, results)
        path = out / f"signals.{fmt}"
        fig.savefig(path, dpi=110)
        written.append(path)
    return written
