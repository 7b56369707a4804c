"""Reports of a run of a spec: the table, ``report.json`` and the trajectories.

Problem solved
--------------
``stlqp run`` (``docs/cli.md``) must show a person, in a terminal, whether
every initial condition met the formula and how (one table row per run),
and leave behind what a script or a later look needs: ``report.json``
(stable keys ``spec``, ``schedule``, ``runs``, ``versions``; ``docs/cli.md``,
"Output files") and the sampled trajectories (``trajectories.npz``). This
module builds each of these from a :class:`~stlqp.io.spec.Problem`, its
:class:`~stlqp.logic.schedule.Schedule` and the ``(Trajectory, RunReport)``
pairs of :func:`stlqp.pipeline.run`; it does no simulation itself. What the
robustness and reach times mean: ``docs/method.md``, "Verification".
"""

from __future__ import annotations

import json
import math
import platform
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from stlqp.control.guarantees import reach_guarantees
from stlqp.logic.schedule import Schedule, format_time
from stlqp.core.jsonsafe import json_float
from stlqp.sets.base import Complement
from stlqp.sets.base import Set
from stlqp.data.runs import Trajectory
from stlqp.io.spec import Problem
from stlqp.logic.verify import RunReport

__all__ = [
    "versions",
    "report_dict",
    "report_json",
    "format_table",
    "save_trajectories",
    "write_figures",
    "input_bound_view",
]

Results = Sequence[tuple[Trajectory, RunReport]]

#: Colours of the sets in the figures (run colours come from :mod:`stlqp.io.plot`).
SET_COLOURS = ("#4c72b0", "#55a868", "#c44e52", "#8172b3", "#ccb974", "#64b5cd", "#937860", "#da8bc3")


# --------------------------------------------------------------------------
# report.json
# --------------------------------------------------------------------------


def versions() -> dict[str, str]:
    """Versions of stlqp, NumPy, SciPy, daqp and Python (``report.json``: ``versions``)."""
    from stlqp import __version__

    out = {"stlqp": __version__}
    for package in ("numpy", "scipy", "daqp"):
        try:
            out[package] = metadata.version(package)
        except metadata.PackageNotFoundError:  # pragma: no cover - installed with stlqp
            out[package] = "not installed"
    out["python"] = platform.python_version()
    return out


def _options_dict(problem: Problem, dt: float) -> dict[str, Any]:
    o = problem.options
    return {
        "mu": o.mu,
        "gains": o.gains,
        "formulation": o.formulation,
        "cbf_gain": o.cbf_gain,
        "margin": problem.margin,
        "strict": o.strict,
        "dt": dt,
        "slack_weight": o.slack_weight,
    }


def _bridge_dict(phase_index: int, bridge) -> dict[str, Any]:
    """A bridge chain for ``report.json``: the balls and their deadlines."""
    balls = []
    for region, deadline in zip(bridge.sets, bridge.deadlines):
        centre = getattr(region, "center", None)
        radius = getattr(region, "radius", None)
        balls.append({
            "center": None if centre is None else [float(v) for v in centre],
            "radius": None if radius is None else float(radius),
            "deadline": json_float(float(deadline)),
        })
    return {"replaces_phase": phase_index, "length": float(bridge.length), "sets": balls}


def report_dict(
    problem: Problem, schedule: Schedule, results: Results, dt: float | None = None, plans=None
) -> dict[str, Any]:
    """The content of ``report.json``.

    Parameters
    ----------
    problem : Problem
    schedule : Schedule
    results : sequence of (Trajectory, RunReport)
    dt : float, optional
        The control period used (default ``problem.dt``).
    plans : sequence of BridgedPlan, optional
        Per run: the bridge chains used (``runs[i].bridges``).

    Returns
    -------
    dict
        JSON-safe (infinities as ``"inf"``): ``spec`` (``name``, ``formula``,
        ``source``, ``description``, ``state``, ``input``, ``t_final``,
        ``controller``), ``schedule`` (:meth:`Schedule.to_dict`: ``phases``
        with ``start``, ``end``, ``keep``, ``reach``; ``tasks``, ``checks``),
        ``runs`` (:meth:`RunReport.to_dict` per run: ``x0``, ``satisfied``,
        ``robustness``, ``conjuncts``, ``reach_times``, ``max_input``,
        ``input_violation``, ``qp`` with ``solves``, ``failures``,
        ``median_us``, ``max_slack``; plus ``index``, ``wall_time`` and
        ``guarantees``, :func:`stlqp.control.guarantees.reach_guarantees` per reach row),
        ``satisfied`` (every run) and ``versions``.
    """
    dt = problem.dt if dt is None else float(dt)
    runs = []
    for i, (traj, rep) in enumerate(results):
        entry = {"index": i, **rep.to_dict(), "wall_time": json_float(traj.wall_time)}
        phases = plans[i].phases if plans is not None else schedule.phases
        entry["guarantees"] = [
            g.to_dict() for g in reach_guarantees(phases, traj.steps, problem.options, traj.control_times, traj.dt)
        ]
        if plans is not None:
            entry["bridges"] = [_bridge_dict(k, bridge) for k, bridge in plans[i].bridges]
            if plans[i].note:
                entry["bridging_note"] = plans[i].note
        runs.append(entry)
    return {
        "spec": {
            "name": problem.name,
            "formula": problem.formula_text,
            "source": problem.source,
            "description": problem.description,
            "state": list(problem.state_names),
            "input": list(problem.input_names),
            "t_final": json_float(problem.t_final),
            "controller": _options_dict(problem, dt),
        },
        "schedule": schedule.to_dict(),
        "runs": runs,
        "satisfied": all(rep.satisfied for _, rep in results),
        "versions": versions(),
    }


def report_json(report: dict[str, Any]) -> str:
    """``report`` as indented, strictly valid JSON text (no NaN or Infinity literals)."""
    return json.dumps(report, indent=2, allow_nan=False) + "\n"


# --------------------------------------------------------------------------
# Table
# --------------------------------------------------------------------------


def _num(value: float, digits: int = 4) -> str:
    if math.isnan(value):
        return "nan"
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return f"{value:.{digits}g}"


def format_table(problem: Problem, results: Results) -> str:
    """One row per run: satisfied, robustness, reach times, largest input, QP failures, solve time.

    Parameters
    ----------
    problem : Problem
    results : sequence of (Trajectory, RunReport)

    Returns
    -------
    str
        The table and a summary line; a reach time after its deadline is
        marked ``!``.
    """
    keys: list[str] = []
    deadlines: dict[str, float] = {}
    for _, rep in results:
        for k in rep.reach_times:
            if k not in keys:
                keys.append(k)
                deadlines[k] = rep.deadlines[k]
    keys.sort(key=lambda k: deadlines[k])  # stable: formula order among equal deadlines
    header = ["run", "x0", "satisfied", "robustness", *[f"reach {k}" for k in keys], "max|u_i|", "QP fail", "median us"]
    rows = []
    for i, (traj, rep) in enumerate(results):
        x0 = "(" + ", ".join(f"{v:g}" for v in rep.x0) + ")"
        reach = []
        for k in keys:
            t = rep.reach_times.get(k)
            if t is None:
                reach.append("-")
            else:
                late = not t <= rep.deadlines[k] + 1e-9
                reach.append(_num(t) + ("!" if late else ""))
        rows.append([
            str(i), x0, "yes" if rep.satisfied else "NO", _num(rep.robustness), *reach,
            _num(rep.max_input), str(rep.qp.failures), f"{rep.qp.median_us:.1f}",
        ])
    widths = [max(len(r[j]) for r in [header] + rows) for j in range(len(header))]
    left = {1}  # x0 left-aligned

    def line(cells: list[str]) -> str:
        return "  ".join(c.ljust(w) if j in left else c.rjust(w) for j, (c, w) in enumerate(zip(cells, widths))).rstrip()

    out = [line(header), line(["-" * w for w in widths])]
    out.extend(line(r) for r in rows)
    n_ok = sum(1 for _, rep in results if rep.satisfied)
    summary = f"{n_ok}/{len(results)} runs satisfy {problem.formula_text}"
    violations = [rep.input_violation for _, rep in results if rep.input_violation > 1e-9]
    if violations:
        summary += f"; input limits exceeded by up to {max(violations):.3g}"
    incomplete = [i for i, (_, rep) in enumerate(results) if not rep.complete]
    if incomplete:
        summary += f" (checked up to t = {results[0][1].horizon:g}: the formula's horizon is longer)"
    out.append(summary)
    return "\n".join(out)


# --------------------------------------------------------------------------
# Trajectories
# --------------------------------------------------------------------------


def save_trajectories(path: str | Path, problem: Problem, results: Results) -> Path:
    """Write every run to a compressed ``.npz`` file.

    Arrays: ``run{i}_t`` (shape ``(N,)``), ``run{i}_x`` (``(N, n)``),
    ``run{i}_u`` (``(N, m)``, the input held from each sample on) for run
    ``i = 0, 1, ...`` in the order of ``report.json``; ``state_names`` and
    ``input_names`` (string arrays).

    Parameters
    ----------
    path : str or Path
    problem : Problem
    results : sequence of (Trajectory, RunReport)

    Returns
    -------
    Path
    """
    path = Path(path)
    arrays: dict[str, np.ndarray] = {
        "state_names": np.array(problem.state_names),
        "input_names": np.array(problem.input_names),
    }
    for i, (traj, _) in enumerate(results):
        arrays[f"run{i}_t"] = traj.t
        arrays[f"run{i}_x"] = traj.x
        arrays[f"run{i}_u"] = traj.u
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)
    return path


# --------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------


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


def _legend_outside(ax, **kwargs) -> None:
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, borderaxespad=0.0, **kwargs)


def _phase_marks(schedule: Schedule, t_end: float) -> list[float]:
    return sorted({p.start for p in schedule.phases if 0 < p.start < t_end})


def set_colours(names: Sequence[str]) -> dict[str, str]:
    return {n: SET_COLOURS[i % len(SET_COLOURS)] for i, n in enumerate(names)}


def controller_sets(schedule: Schedule) -> dict[str, Set]:
    """Per set name, the smooth tightened set the controller drove to (reach) or kept."""
    out: dict[str, Set] = {}
    for phase in schedule.phases:
        for task in phase.reach:
            out.setdefault(task.label, task.target)
    for phase in schedule.phases:
        for task in phase.keep:
            out.setdefault(task.label, task.region)
    return out


def _plane_figure(problem: Problem, schedule: Schedule, results: Results, plans=None):
    from matplotlib.figure import Figure

    from stlqp.io.plot import SetStyle, draw_set, draw_trajectories, plane_limits

    trajs = [t for t, _ in results]
    used = problem.used_sets()
    colours = set_colours(list(used))
    lim = plane_limits(list(used.values()), trajs)
    width, height = lim[1] - lim[0], lim[3] - lim[2]
    ratio = height / width if width > 0 else 1.0
    equal = 0.2 <= ratio <= 5.0
    fig_w = 9.5
    fig_h = min(9.0, max(4.0, 6.2 * ratio)) if equal else 5.5
    fig = Figure(figsize=(fig_w, fig_h), layout="constrained")
    ax = fig.add_subplot()
    for name, region in used.items():
        obstacle = isinstance(region, Complement)
        label = f"{name}: outside the shaded region" if obstacle else name
        draw_set(ax, region, lim, SetStyle(colour=colours[name], alpha=0.16, label=label, invert=obstacle))
    controller = controller_sets(schedule)
    for name, region in controller.items():
        draw_set(ax, region, lim, SetStyle(colour=colours.get(name, "0.3"), fill=False, linestyle="--"))
    if controller:
        ax.plot([], [], color="0.35", ls="--", lw=1.4, label="used by the controller\n(smooth, tightened)")
    if plans is not None and any(plan.bridges for plan in plans):
        from stlqp.plan.bridging import draw_bridge

        for plan in plans:
            for _, bridge in plan.bridges:
                draw_bridge(ax, bridge, label=None)
        ax.plot([], [], color="tab:purple", ls=":", lw=1.5, label="bridge chains (automatic):\nballs dashed, path dotted")
    labels = [f"run {i}: x0 = (" + ", ".join(f"{v:g}" for v in rep.x0) + ")" for i, (_, rep) in enumerate(results)]
    draw_trajectories(ax, trajs, labels)
    ax.plot([], [], "o", color="0.3", mfc="white", label="start")
    ax.plot([], [], "x", color="0.3", mew=2, label="end")
    ax.set_xlim(lim[0], lim[1])
    ax.set_ylim(lim[2], lim[3])
    if equal:
        ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel(problem.state_names[0])
    ax.set_ylabel(problem.state_names[1])
    ax.grid(alpha=0.3)
    scale = "" if equal else "  (axes not to scale)"
    ax.set_title(f"{problem.name}\n{_wrapped(problem.formula_text)}{scale}", fontsize=10)
    _legend_outside(ax)
    return fig


def _task_panel(ax, problem: Problem, trajs: Sequence[Trajectory], task, marks: Sequence[float]) -> None:
    from stlqp.io.plot import run_colour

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


def _signals_figure(problem: Problem, schedule: Schedule, results: Results):
    from matplotlib.figure import Figure

    from stlqp.io.plot import run_colour

    trajs = [t for t, _ in results]
    n = problem.state_dim
    state_panels = 0 if n == 2 else (n if n <= 4 else 1)
    tasks = list(schedule.tasks)
    n_panels = state_panels + 1 + len(tasks)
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
    ax_u = axes[k]
    k += 1
    label, bound, values = input_bound_view(problem)
    for i, (tr, rep) in enumerate(results):
        ax_u.plot(tr.t, values(tr.u), color=run_colour(i), lw=1.1, drawstyle="steps-post",
                  label=f"run {i}")
    if bound is not None:
        ax_u.axhline(bound, color="k", ls="--", lw=1.0, label=f"bound {bound:g}")
    for t in marks:
        ax_u.axvline(t, color="0.6", ls=":", lw=0.9)
    ax_u.set_ylabel(label)
    ax_u.set_title("input (dotted: phase switches)", fontsize=9, loc="left")
    ax_u.grid(alpha=0.3)
    _legend_outside(ax_u)
    for task in tasks:
        _task_panel(axes[k], problem, trajs, task, marks)
        k += 1
    axes[-1].set_xlabel("t [s]")
    axes[-1].set_xlim(0.0, t_end)
    fig.suptitle(f"{problem.name}: input and h(x(t)) per task (h <= 0 inside)", fontsize=10)
    return fig


def _wrapped(formula: str, width: int = 70) -> str:
    """The formula broken after ``&`` into lines of at most about ``width`` characters (titles)."""
    lines, line = [], ""
    for part in formula.split(" & "):
        candidate = part if not line else f"{line} & {part}"
        if line and len(candidate) > width:
            lines.append(line + " &")
            line = part
        else:
            line = candidate
    lines.append(line)
    return "\n".join(lines)


def write_figures(
    out_dir: str | Path, problem: Problem, schedule: Schedule, results: Results, plans=None
) -> list[Path]:
    """Draw the figures of a run into ``out_dir``.

    * ``trajectories.png`` (2-D states only): the exact sets of the formula
      (filled, solid edge; the outside of an obstacle is shown by filling
      the obstacle), the smooth tightened sets the controller used (dashed),
      the trajectories with start ``o`` and end ``x``;
    * ``signals.png``: the states over time (other than 2-D states), the
      input against its bound (:func:`input_bound_view`), and ``h(x(t))`` on
      the exact set of every task with its window shaded and its deadline
      marked.

    Parameters
    ----------
    out_dir : str or Path
    problem : Problem
    schedule : Schedule
    results : sequence of (Trajectory, RunReport)

    Returns
    -------
    list of Path
        The files written.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    if not results:
        return written
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        if problem.state_dim == 2:
            fig = _plane_figure(problem, schedule, results, plans)
            path = out / "trajectories.png"
            fig.savefig(path, dpi=130)
            written.append(path)
        fig = _signals_figure(problem, schedule, results)
        path = out / "signals.png"
        fig.savefig(path, dpi=110)
        written.append(path)
    return written
