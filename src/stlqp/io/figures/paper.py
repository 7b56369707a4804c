"""The figures of ``stlqp paper``: the paper's three scenarios, as the paper shows them.

* scenario 1: ``scenario1.png`` (the plane, both formulations) and ``scenario1_time.png``;
* scenario 2: ``scenario2_sound.png`` and ``scenario2_paper.png`` (plane, input norms, ``h``);
* scenario 3: ``scenario3_setting.png`` and, per variant ``a`` (the paper's sets) and ``b``
  (stlqp from the formula), ``scenario3<tag>_snapshots_1-4.png``, ``..._5-8.png`` and
  ``scenario3<tag>_input.png``.

Sets are coloured as ``stlqp run`` colours the same spec ([`set_colours`][stlqp.io.figures.common.set_colours]).
[`stlqp.paper`][stlqp.paper] runs the scenarios and passes the runs in (a [`Batch`][stlqp.io.figures.paper.Batch] per
controller); this module does no simulation and does not import it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MultipleLocator

from stlqp.data.runs import Trajectory
from stlqp.io.figures.common import (
    InputPanel,
    SetStyle,
    TaskLine,
    controller_sets,
    draw_set,
    draw_trajectories,
    input_figure,
    overview_figure,
    run_colour,
    save,
    set_colours,
)
from stlqp.sets.base import Set
from stlqp.sets.smooth import Ball, Ellipse

if TYPE_CHECKING:
    from stlqp.io.spec import Problem
    from stlqp.logic.schedule import Schedule
    from stlqp.logic.verify import RunReport

__all__ = ["Batch", "PAPER_INPUT_NORM_BOUND", "scenario1_figures", "scenario2_figures", "scenario3_figures"]

#: The paper's stated input bound ``|u| <= 10`` (Section V, scenarios 2 and 3), drawn for comparison.
PAPER_INPUT_NORM_BOUND = 10.0

#: Titles of variant (a), the paper's sets driven by stlqp's sound QP, and (b), stlqp from the formula.
_VARIANT_TITLES = {
    "a": "(a): the paper's sets $\\bar S_1..\\bar S_8$ driven by stlqp's sound QP "
    "(fixed CBF gain, slack), not the paper's QP u P2",
    "b": "(b): stlqp from the formula (smooth tightened targets inside the exact $C_i$)",
}
#: Window ``(xmin, xmax, ymin, ymax)`` of the scenario 3 plane views.
_LIMITS3 = (-2.6, 2.6, -2.6, 2.6)


class Batch(Protocol):
    """Runs of one controller on one formula: the controller's schedule, trajectories, reports."""

    @property
    def schedule(self) -> Schedule: ...

    @property
    def trajectories(self) -> Sequence[Trajectory]: ...

    @property
    def reports(self) -> Sequence[RunReport]: ...


def _set_palette(problem: Problem) -> dict[str, str]:
    """Set name -> colour, as ``stlqp run`` colours the sets of the same spec
    ([`set_colours`][stlqp.io.figures.common.set_colours])."""
    return set_colours(list(problem.used_sets()))


def _x0_label(x0) -> str:
    """``x0 = (a, b)`` for a legend."""
    return "x0 = (" + ", ".join(f"{v:g}" for v in x0) + ")"


def scenario1_figures(
    out_dir: Path, runs: Mapping[str, Sequence[Trajectory]], problem: Problem, deadline: float, dt: float
) -> tuple[str, ...]:
    """``scenario1.png`` (the plane, both formulations) and ``scenario1_time.png`` (h1, h2, |u| over time).

    Parameters
    ----------
    out_dir : Path
    runs : mapping of str to sequence of Trajectory
        The runs of the ``"sound"`` and of the ``"paper"`` formulation.
    problem : Problem
        The spec of scenario 1 (its sets ``S1`` and ``S2``).
    deadline : float
        The time ``T`` by which ``S1`` must be reached.
    dt : float
        Control period (titles).

    Returns
    -------
    tuple of str
        The files written.
    """
    colours = _set_palette(problem)
    p1 = save(_scenario1_plane(runs, problem.sets, colours, dt), out_dir / "scenario1.png")
    p2 = save(_scenario1_time(runs, problem.sets, deadline, dt), out_dir / "scenario1_time.png")
    return (str(p1), str(p2))


def _scenario1_plane(runs, sets, colours, dt):
    """Trajectories of both formulations in the plane, with ``S1``, ``S2`` and the worst exits of ``S2``."""
    s1, s2 = sets["S1"], sets["S2"]
    limits = (-9.8, 9.8, -1.6, 1.6)
    fig = Figure(figsize=(13, 7.5), layout="constrained")
    axes = fig.subplots(2, 1)
    titles = {
        "sound": "stlqp sound QP (fixed CBF gain 1, tight PT-CLF gains): stays in S2",
        "paper": "paper's QP verbatim (free CBF gain lam: the safety row binds only exactly on the boundary, "
        "which the samples miss): leaves S2",
    }
    for ax, formulation in zip(axes, ("sound", "paper")):
        draw_set(ax, s2, limits, SetStyle(colours["S2"], label="S2 (stay in, always)"))
        draw_set(ax, s1, limits, SetStyle(colours["S1"], alpha=0.2, label="S1 = unit disk (reach by T = 10 s, stay)"))
        draw_trajectories(ax, runs[formulation], [_x0_label(tr.x0) for tr in runs[formulation]])
        exits = [tr for tr in runs[formulation] if s2.value(tr.x).max() > 0]
        for tr in exits:
            ax.plot(*tr.x[int(np.argmax(s2.value(tr.x)))], "*", color="k", ms=11)
        if exits:
            ax.plot([], [], "*", color="k", ms=11, label="farthest outside S2")
        ax.plot([], [], "o", color="0.3", mfc="white", label="start")
        ax.plot([], [], "x", color="0.3", mew=2, label="end")
        ax.set_xlim(limits[:2])
        ax.set_ylim(limits[2:])
        ax.set_xlabel("x1")
        ax.set_ylabel("x2")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
        ax.set_title(titles[formulation])
    fig.suptitle(
        f"Scenario 1: reach S1 by T = 10 s and stay, never leave S2 (dt = {dt:g} s, input held)\n"
        "axes not to scale: x2 is stretched, S1 is the unit disk"
    )
    return fig


def _scenario1_time(runs, sets, deadline, dt):
    """``h1``, ``h2`` and ``|u|`` over a linear time axis, one column per formulation, colours keyed to ``x0``."""
    s1, s2 = sets["S1"], sets["S2"]
    fig = Figure(figsize=(12, 8), layout="constrained")
    axes = fig.subplots(3, 2, sharex=True)
    for col, formulation in enumerate(("sound", "paper")):
        for i, tr in enumerate(runs[formulation]):
            axes[0, col].plot(tr.t, s1.value(tr.x), color=run_colour(i), lw=1.2, label=_x0_label(tr.x0))
            axes[1, col].plot(tr.t, s2.value(tr.x), color=run_colour(i), lw=1.2)
            axes[2, col].plot(tr.t, np.abs(tr.u[:, 0]), color=run_colour(i), lw=1.0, drawstyle="steps-post")
        axes[0, col].axvline(deadline, color="#d62728", ls="--", label=f"deadline T = {deadline:g} s")
        axes[0, col].set_ylabel("h1 = |x| - 1 (<= 0: in S1)")
        axes[1, col].set_ylabel("h2 (<= 0 required)")
        axes[2, col].set_ylabel("|u(t)|")
        axes[2, col].set_yscale("log")
        axes[2, col].set_ylim(bottom=1e-4)
        axes[2, col].set_xlabel("t [s]")
        axes[2, col].xaxis.set_major_locator(MultipleLocator(1.0))
        axes[2, col].set_xlim(0.0, max(tr.t[-1] for tr in runs[formulation]))
        axes[0, col].set_title({"sound": "stlqp sound QP", "paper": "paper's QP verbatim"}[formulation])
        for r in range(3):
            axes[r, col].axhline(0.0, color="k", lw=0.8)
            axes[r, col].grid(alpha=0.3)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), fontsize=9)
    fig.suptitle(f"Scenario 1 over time (dt = {dt:g} s, input held)")
    return fig


def _switch_times(schedule: Schedule, t_end: float) -> list[float]:
    """Times in ``(0, t_end)`` where a phase of ``schedule`` starts or ends (the rows of the QP change)."""
    return sorted({t for p in schedule.phases for t in (p.start, p.end) if 0.0 < t < t_end})


def _fallback_times(traj: Trajectory) -> np.ndarray:
    """The control instants of ``traj`` where the fallback, not the QP, produced the input."""
    return np.array([t for t, step in zip(traj.control_times, traj.steps) if step.status == "fallback"])


def _input_panels(batch: Batch, box: tuple[float, float]) -> tuple[InputPanel, InputPanel]:
    """``|u|_2`` against the box's largest ``|u|_2`` (and the paper's ``|u| <= 10``), ``max_i |u_i|`` against the box.

    ``box`` is ``(largest max_i |u_i|, largest |u|_2)`` over the input box. Control instants where
    the fallback produced the input are ticked at the top of the first panel.
    """
    inf_bound, two_bound = box
    paper = ((PAPER_INPUT_NORM_BOUND, f"paper's |u| <= {PAPER_INPUT_NORM_BOUND:g}"),)
    events = tuple(_fallback_times(traj) for traj in batch.trajectories)
    return (
        InputPanel(
            "2",
            two_bound,
            paper,
            f"largest |u|_2 in the box: {inf_bound:g} sqrt(2) = {two_bound:.2f}"
            if np.isclose(two_bound, inf_bound * math.sqrt(2.0))
            else f"largest |u|_2 in the box: {two_bound:.2f}",
            events,
            "fallback input (QP infeasible)",
        ),
        InputPanel("inf", inf_bound, bound_label=f"box |u_i| <= {inf_bound:g}"),
    )


def scenario2_figures(
    out_dir: Path, problem: Problem, batches: Mapping[str, Batch], dt: float, box: tuple[float, float]
) -> tuple[str, ...]:
    """``scenario2_<formulation>.png``: plane, both input norms, ``h`` of ``S1`` and ``S2`` over time.

    Parameters
    ----------
    out_dir : Path
    problem : Problem
        The spec of scenario 2 (its sets ``S1`` and ``S2``, its formula).
    batches : mapping of str to Batch
        Per formulation (``"sound"``, ``"paper"``), its runs.
    dt : float
        Control period (titles).
    box : (float, float)
        The largest ``max_i |u_i|`` and the largest ``|u|_2`` over the input box.

    Returns
    -------
    tuple of str
        The files written.
    """
    sets, colours = problem.sets, _set_palette(problem)
    styles = {
        "S1": (sets["S1"], SetStyle(colours["S1"], label="S1 (reach by 5, hold on [5, 15])")),
        "S2": (sets["S2"], SetStyle(colours["S2"], alpha=0.3, label="S2 (reach by 15)")),
    }
    tasks = [TaskLine("S1", sets["S1"], deadline=5.0, window=(5.0, 15.0)), TaskLine("S2", sets["S2"], deadline=15.0)]
    files = []
    for formulation, batch in batches.items():
        used = sum(r.qp.failures for r in batch.reports)  # steps where the fallback produced the input
        total = sum(r.qp.solves for r in batch.reports)
        name = "stlqp sound QP" if formulation == "sound" else "paper's QP verbatim"
        note = (
            f"\nQP infeasible, fallback input at {used} of {total} steps = {100.0 * used / total:.1f} %" if used else ""
        )
        fig = overview_figure(
            f"Scenario 2, {name}: {problem.formula_text}, |u_i| <= {box[0]:g}, dt = {dt:g} s{note}",
            batch.trajectories,
            styles,
            tasks,
            marks=_switch_times(batch.schedule, problem.t_final),
            run_labels=[_x0_label(r.x0) for r in batch.reports],
            input_panels=_input_panels(batch, box),
        )
        files.append(str(save(fig, out_dir / f"scenario2_{formulation}.png")))
    return tuple(files)


def scenario3_figures(
    out_dir: Path,
    problem: Problem,
    bridging: Mapping[str, Set],
    variants: Mapping[str, Batch],
    dt: float,
    box: tuple[float, float],
) -> tuple[str, ...]:
    """The setting, the snapshots at t = 1..8 and the input of each variant.

    Parameters
    ----------
    out_dir : Path
    problem : Problem
        The spec of scenario 3 (its exact sets ``Ss``, ``C1..C4``).
    bridging : mapping of str to Set
        The paper's ``Sbar`` (key ``Sbar_out``) and ``Sbar_1..Sbar_8`` (keys ``B1..B8``).
    variants : mapping of str to Batch
        The runs of variant ``"a"`` (the paper's sets) and ``"b"`` (stlqp from the formula),
        drawn in this order.
    dt : float
        Control period (titles).
    box : (float, float)
        The largest ``max_i |u_i|`` and the largest ``|u|_2`` over the input box.

    Returns
    -------
    tuple of str
        ``scenario3_setting.png``, then per variant ``scenario3<tag>_snapshots_1-4.png``,
        ``scenario3<tag>_snapshots_5-8.png`` and ``scenario3<tag>_input.png``.
    """
    colours = _set_palette(problem)
    files = [
        str(
            save(
                _scenario3_setting(problem, bridging, variants["b"].schedule, colours),
                out_dir / "scenario3_setting.png",
            )
        )
    ]
    for tag, batch in variants.items():
        for times in ((1, 2, 3, 4), (5, 6, 7, 8)):
            fig = _scenario3_snapshots(problem, tag, batch, times, colours)
            files.append(str(save(fig, out_dir / f"scenario3{tag}_snapshots_{times[0]}-{times[-1]}.png")))
        fig = input_figure(
            f"Scenario 3 {_VARIANT_TITLES[tag]}\ninput norms (dt = {dt:g} s; dotted: phase switches)",
            batch.trajectories,
            _input_panels(batch, box),
            _switch_times(batch.schedule, problem.t_final),
            [f"run {i}: {_x0_label(r.x0)}" for i, r in enumerate(batch.reports)],
        )
        files.append(str(save(fig, out_dir / f"scenario3{tag}_input.png")))
    return tuple(files)


def _draw_exact3(ax, problem, colours, limits=_LIMITS3, legend: bool = True) -> None:
    """The exact sets of scenario 3 (filled, solid edge), axes labelled, equal scale."""
    draw_set(ax, problem.sets["Ss"], limits, SetStyle(colours["Ss"], alpha=0.10, label="$S_s$" if legend else None))
    for name in ("C1", "C2", "C3", "C4"):
        draw_set(
            ax,
            problem.sets[name],
            limits,
            SetStyle(colours[name], alpha=0.35, label=f"${name[0]}_{name[1]}$" if legend else None),
        )
    ax.set_xlim(limits[:2])
    ax.set_ylim(limits[2:])
    ax.set_aspect("equal")
    ax.set_xlabel(problem.state_names[0])
    ax.set_ylabel(problem.state_names[1])
    ax.grid(alpha=0.3)


def _draw_paper_sets(ax, regions: dict[str, Set], label: str | None = None) -> None:
    """``Sbar_1..Sbar_8`` dashed grey and ``Sbar`` dotted (``regions``: keys ``B1..B8``, ``Sbar_out``)."""
    for name, region in regions.items():
        if name == "Sbar_out":
            draw_set(ax, region, _LIMITS3, SetStyle("#8c564b", fill=False, linestyle=":"))
        elif name.startswith("B"):
            draw_set(ax, region, _LIMITS3, SetStyle("0.35", fill=False, linestyle="--"))
    ax.plot([], [], color="0.35", ls="--", label=label or "$\\bar S_1..\\bar S_8$")
    ax.plot([], [], color="#8c564b", ls=":", label="$\\bar S$ = {|x| <= 1.5} (keep out)")


def _label_paper_sets(ax, bridging: Mapping[str, Set]) -> None:
    """Name each ``Sbar_k`` outward of its centre, off the dotted circle ``|x| = 1.5`` and the diamonds."""
    for k in range(1, 9):
        region = bridging[f"B{k}"]
        if not isinstance(region, (Ball, Ellipse)):  # the paper's Sbar_k are balls and ellipses
            raise TypeError(f"B{k} must be a Ball or an Ellipse, got {region.describe()}")
        centre = np.asarray(region.center, dtype=float)
        # ellipses (even k) sit on the circle |x| = 1.5: label 0.3 further out; balls: outside the square's corner
        pos = centre * (1.0 + (0.3 if k % 2 == 0 else 0.85) / np.linalg.norm(centre))
        ax.annotate(
            f"$\\bar S_{k}$",
            pos,
            fontsize=9,
            ha="center",
            va="center",
            bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.8),
        )


def _draw_stlqp_targets(ax, schedule: Schedule, colours, limits=_LIMITS3) -> None:
    """The smooth tightened sets stlqp's controller used (dashed outlines in each set's colour)."""
    for name, region in controller_sets(schedule).items():
        draw_set(ax, region, limits, SetStyle(colours.get(name, "0.3"), fill=False, linestyle="--"))
    ax.plot([], [], color="0.3", ls="--", label="used by the controller\n(smooth, tightened)")


def _scenario3_setting(problem, bridging, schedule_b: Schedule, colours):
    """Setting, the paper's construction, stlqp's targets, and a zoom on ``C2`` of the latter."""
    fig = Figure(figsize=(13.5, 10), layout="constrained")
    (ax1, ax2), (ax3, ax4) = fig.subplots(2, 2)
    _draw_exact3(ax1, problem, colours)
    ax1.set_title("problem: stay in $S_s$, visit $C_2, C_3, C_4, C_1$ by t = 2, 4, 6, 8 s", fontsize=10)
    _draw_exact3(ax2, problem, colours, legend=False)
    _draw_paper_sets(ax2, bridging)
    _label_paper_sets(ax2, bridging)
    ax2.set_title("the paper's construction: $\\bar S_1..\\bar S_8$ (dashed), $\\bar S$ (dotted)", fontsize=10)
    _draw_exact3(ax3, problem, colours, legend=False)
    _draw_stlqp_targets(ax3, schedule_b, colours)
    ax3.set_title("(b) stlqp: exact sets filled, the controller's targets dashed", fontsize=10)
    zoom = problem.sets["C2"].bounding_box()
    pad = 0.15
    lim = (zoom[0][0] - pad, zoom[1][0] + pad, zoom[0][1] - pad, zoom[1][1] + pad)
    _draw_exact3(ax4, problem, colours, lim, legend=False)
    _draw_stlqp_targets(ax4, schedule_b, colours, lim)
    ax4.set_title("(b) zoom on $C_2$: the target is a smooth inner approximation, tightened", fontsize=10)
    for ax in (ax1, ax2, ax3):
        ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    fig.suptitle("Scenario 3: setting (outer set read as |x|_inf <= 2, docs/method.md)")
    return fig


def _scenario3_snapshots(problem, tag: str, batch: Batch, times, colours):
    """Variant ``tag``: the runs up to each time in ``times``, over the exact sets and the sets the controller used."""
    fig = Figure(figsize=(15, 4.4), layout="constrained")
    axes = fig.subplots(1, len(times))
    for ax, t_snap in zip(axes, times):
        _draw_exact3(ax, problem, colours)
        if tag == "a":
            _draw_paper_sets(ax, controller_sets(batch.schedule), "$\\bar S_i$ used by the controller")
        else:
            _draw_stlqp_targets(ax, batch.schedule, colours)
        for i, (traj, rep) in enumerate(zip(batch.trajectories, batch.reports)):
            upto = traj.t <= t_snap + 1e-9
            # the runs nearly coincide: each later run drawn thinner on top, so all stay visible
            ax.plot(
                traj.x[upto, 0],
                traj.x[upto, 1],
                color=run_colour(i),
                lw=max(0.8, 2.8 - 0.9 * i),
                label=f"run {i}: {_x0_label(rep.x0)}",
            )
            ax.plot(*traj.x[upto][-1], "o", color=run_colour(i), ms=5)
        ax.set_title(f"t = {t_snap} s", fontsize=10)
    axes[0].plot([], [], "o", color="0.3", ms=5, label="position at t")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside right upper", fontsize=8)
    fig.suptitle(f"Scenario 3 {_VARIANT_TITLES[tag]}: snapshots", fontsize=10)
    return fig
