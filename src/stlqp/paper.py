"""Reproduction of the paper's simulation scenarios, with a table of its claims.

Problem solved
--------------
Garg and Panagou (CDC 2019), Section V, shows three scenarios as figures and
a few sentences of claims. This module re-runs each scenario, draws the
figures the paper shows, and checks every claim numerically, marking it
verified or not, for the paper's QP as written (``formulation = "paper"``)
and for stlqp's sound default. The details the paper leaves out are chosen
as recorded in ``docs/method.md`` and ``NOTES.md`` (items 7-9).

Scenario 2 (Lindemann and Dimarogonas 2019, Example 2): single integrator,
``F[5,15] |x - (10,0)| <= 5 & G[5,15] |x - (10,5)| <= 10``, box ``|u_i| <= 7``,
eight starts outside ``S1`` spread around it.

Scenario 3 (motion planning): single integrator, box ``|u_i| <= 7`` (the
paper's ``|u| <= 10`` "as in scenario 2"), ``G[0,8] Ss & F[0,2] C2 & F[2,4] C3
& F[4,6] C4 & F[6,8] C1`` with ``Ss = {|x|_inf <= 2} & {|x| >= 1}`` (the
paper's 1-norm square cannot contain the targets, NOTES item 5) and the
diamonds ``C_i``; three starts in ``C1``. Run twice: (a) the paper's
construction verbatim (its eight bridging sets and ``Sbar``, ``t_j = 1..8``),
verified on the exact ``C_i``; (b) stlqp's translation of the formula itself.

Scenario 1 (Section V, first example): the unstable system
``x1' = -x2 + x1^2 + x1 u``, ``x2' = x1 + x2 tanh(x2) + x2 u`` must reach the
unit disk ``S1`` within ``T = 10`` s and stay, while never leaving the
ellipse ``S2 = {x1^2/9^2 + x2^2/0.9^2 <= 1}``. No input bound; ``mu = 5``
(not given in the paper); four starts inside ``S2`` and outside ``S1``,
two near the ends of the ellipse.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from .controller import Controller, ControllerOptions, reach_and_stay
from .dynamics import ControlAffine
from .jsonsafe import jsonable
from .nonsmooth import Intersection, NormBall
from .plot import SetStyle, TaskLine, draw_set, draw_trajectories, overview_figure, run_colour, save
from .qp import InputPolytope
from .schedule import Schedule, build_schedule
from .sets import Ball, Complement, Ellipse, Set
from .simulate import Trajectory, simulate
from .verify import RunReport, verify_run

__all__ = ["Claim", "ScenarioResult", "scenario1", "scenario2", "scenario3", "run_scenarios", "format_claims"]


@dataclass(frozen=True)
class Claim:
    """One claim of the paper and whether the reproduction confirms it."""

    scenario: str
    text: str
    formulation: str
    verified: bool
    measured: str


@dataclass(frozen=True)
class ScenarioResult:
    """What one scenario produced: claims, the table rows, and the files written."""

    name: str
    claims: tuple[Claim, ...]
    rows: tuple[dict, ...]
    files: tuple[str, ...] = field(default_factory=tuple)


SCENARIO1_STARTS = ((-8.5, 0.1), (8.5, -0.1), (-4.0, 0.6), (3.0, -0.8))


def scenario_problem(number: str):
    """The packaged spec file of scenario ``number`` (``stlqp/scenarios``, = ``examples/``), loaded."""
    from .spec import load_spec, packaged_scenarios

    return load_spec(packaged_scenarios()[f"scenario{number}"])


def _with_options(problem, **changes):
    """``problem`` with some controller options changed."""
    import dataclasses

    return dataclasses.replace(problem, options=dataclasses.replace(problem.options, **changes))


def _paper_h2(x: np.ndarray) -> np.ndarray:
    """The paper's own ``h2 = x1^2/81 + x2^2/0.81 - 1`` (not distance-scaled)."""
    return x[..., 0] ** 2 / 81.0 + x[..., 1] ** 2 / 0.81 - 1.0


def _first_time(traj: Trajectory, mask: np.ndarray) -> float:
    idx = np.flatnonzero(mask)
    return float(traj.t[idx[0]]) if idx.size else math.inf


def scenario1(out_dir: str | Path, dt: float = 1e-3, margin: float = 0.05, t_final: float = 12.0) -> ScenarioResult:
    """Scenario 1, sound and paper formulations side by side.

    Parameters
    ----------
    out_dir : path
        Folder for ``scenario1.png``, ``scenario1_time.png``, ``scenario1.json``.
    dt : float
        Control period (input held in between).
    margin : float
        Tightening of the target ``S1`` in the controller.
    t_final : float
        Simulated horizon (the claim is checked on ``[10, t_final]``).
    """
    out_dir = Path(out_dir)
    problem = scenario_problem("1")
    system = problem.system
    s1, s2 = problem.sets["S1"], problem.sets["S2"]
    deadline = 10.0
    runs: dict[str, list[Trajectory]] = {}
    rows: list[dict] = []
    for formulation in ("sound", "paper"):
        options = ControllerOptions(
            mu=problem.options.mu, gains="tight" if formulation == "sound" else "paper", formulation=formulation
        )
        # the paper's QP u P1 with the safe-set row: the reach row stays on after T (Corollary 2),
        # as in the paper; the spec's formula G[0,inf) S2 & G[10,inf) S1 is what it is verified against
        controller = Controller(system, reach_and_stay(s1.tightened(margin), deadline, safe=s2, label="S1"), options=options)
        runs[formulation] = []
        for x0 in problem.x0:
            traj = simulate(controller, system, x0, t_final, dt)
            runs[formulation].append(traj)
            h1, h2 = s1.value(traj.x), s2.value(traj.x)
            reach = _first_time(traj, h1 <= 0.0)
            after = traj.t >= min(reach, deadline)
            stats = traj.qp_stats()
            rows.append(
                {
                    "formulation": formulation,
                    "x0": list(x0),
                    "reach_time_S1": reach,
                    "max_h1_after_reach": float(h1[after].max()) if np.any(after) else math.inf,
                    "max_h2": float(h2.max()),
                    "max_h2_paper_scale": float(_paper_h2(traj.x).max()),
                    "first_exit_S2": _first_time(traj, h2 > 0.0),
                    "max_abs_u": float(np.abs(traj.u).max()),
                    "qp_failures": stats.failures,
                    "qp_median_us": stats.median_us,
                }
            )
    claims = []
    for formulation in ("sound", "paper"):
        mine = [r for r in rows if r["formulation"] == formulation]
        worst_reach = max(r["reach_time_S1"] for r in mine)
        worst_stay = max(r["max_h1_after_reach"] for r in mine)
        worst_h2 = max(r["max_h2"] for r in mine)
        claims += [
            Claim("1", "trajectories reach S1 within the prescribed time T = 10 s", formulation,
                  worst_reach <= deadline, f"latest reach time {worst_reach:.3f} s"),
            Claim("1", "trajectories stay in S1 after reaching it", formulation,
                  worst_stay <= 0.0, f"largest h1 after reaching {worst_stay:.2e}"),
            Claim("1", "trajectories remain in S2 at all times", formulation,
                  worst_h2 <= 0.0, f"largest h2 {worst_h2:.4f} (distance-like; paper's scale "
                  f"{max(r['max_h2_paper_scale'] for r in mine):.4f})"),
        ]
    files = _scenario1_figures(out_dir, runs, s1, s2, deadline)
    result = ScenarioResult("scenario 1", tuple(claims), tuple(rows), files)
    path = out_dir / "scenario1.json"
    path.write_text(json.dumps(jsonable(asdict(result)), indent=2))
    return ScenarioResult(result.name, result.claims, result.rows, files + (str(path),))


def _scenario1_figures(out_dir: Path, runs, s1, s2, deadline) -> tuple[str, ...]:
    from matplotlib.figure import Figure

    from .plot import draw_set, draw_trajectories

    limits = (-9.8, 9.8, -1.6, 1.6)
    fig = Figure(figsize=(13, 7.5), layout="constrained")
    axes = fig.subplots(2, 1)
    for ax, formulation in zip(axes, ("sound", "paper")):
        draw_set(ax, s2, limits, SetStyle("#4c72b0", label="S2 (stay in, always)"))
        draw_set(ax, s1, limits, SetStyle("#dd8452", alpha=0.35, label="S1 (reach by T = 10 s, stay)"))
        draw_trajectories(ax, runs[formulation], [f"x0 = ({tr.x0[0]:g}, {tr.x0[1]:g})" for tr in runs[formulation]])
        exits = [tr for tr in runs[formulation] if s2.value(tr.x).max() > 0]
        for tr in exits:
            k = int(np.argmax(s2.value(tr.x)))
            ax.plot(*tr.x[k], "*", color="k", ms=11)
        if exits:
            ax.plot([], [], "*", color="k", ms=11, label="farthest outside S2")
        ax.set_xlim(limits[:2])
        ax.set_ylim(limits[2:])
        ax.set_xlabel("x1")
        ax.set_ylabel("x2")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
        title = {
            "sound": "stlqp sound QP (fixed CBF gain 1, tight PT-CLF gains): stays in S2",
            "paper": "paper's QP u P2 verbatim (free CBF gain lam): leaves S2 (NOTES item 1)",
        }[formulation]
        ax.set_title(title)
    fig.suptitle("Scenario 1: reach S1 by T = 10 s and stay, never leave S2 (dt = 1 ms, ZOH)")
    p1 = save(fig, out_dir / "scenario1.png")

    fig = Figure(figsize=(12, 7.5), layout="constrained")
    axes = fig.subplots(3, 2, sharex=True)
    for col, formulation in enumerate(("sound", "paper")):
        trajs = runs[formulation]
        for i, tr in enumerate(trajs):
            axes[0, col].plot(tr.t, s1.value(tr.x), color=run_colour(i), lw=1.2)
            axes[1, col].plot(tr.t, s2.value(tr.x), color=run_colour(i), lw=1.2)
            axes[2, col].plot(tr.t, np.abs(tr.u[:, 0]), color=run_colour(i), lw=1.0, drawstyle="steps-post")
        axes[0, col].axvline(deadline, color="#d62728", ls="--", label="deadline T = 10 s")
        axes[0, col].set_ylabel("h1 = |x| - 1")
        axes[1, col].set_ylabel("h2 (<= 0 required)")
        axes[2, col].set_ylabel("|u(t)|")
        axes[2, col].set_yscale("log")
        axes[2, col].set_xlabel("t [s]")
        axes[0, col].set_title(formulation)
        for r in range(3):
            axes[r, col].axhline(0.0, color="k", lw=0.8)
            axes[r, col].grid(alpha=0.3)
        axes[2, col].set_ylim(bottom=1e-4)
        axes[0, col].legend(fontsize=8)
        axes[1, col].set_xscale("symlog", linthresh=1.0)
    fig.suptitle("Scenario 1 over time (time axis linear to 1 s, then logarithmic)")
    p2 = save(fig, out_dir / "scenario1_time.png")
    return (str(p1), str(p2))


@dataclass(frozen=True)
class _Batch:
    """Runs of one controller on one formula: schedule, trajectories, reports."""

    schedule: Schedule
    trajectories: tuple[Trajectory, ...]
    reports: tuple[RunReport, ...]


def _run_formula(
    system: ControlAffine,
    sets: dict[str, Set],
    control_formula: str,
    verify_formula: str,
    limits: InputPolytope,
    options: ControllerOptions,
    starts,
    t_final: float,
    dt: float,
    margin: float,
) -> _Batch:
    """Schedule ``control_formula``, simulate each start, verify ``verify_formula`` on exact sets."""
    schedule = build_schedule(control_formula, sets, options, margin=margin, check=False, initial_states=starts)
    controller = Controller(system, schedule.phases, limits, options)
    trajs, reports = [], []
    for x0 in starts:
        traj = simulate(controller, system, x0, t_final, dt)
        trajs.append(traj)
        reports.append(verify_run(verify_formula, sets, traj, limits, schedule if control_formula == verify_formula else None))
    return _Batch(schedule, tuple(trajs), tuple(reports))


def _run_spec(problem, dt: float) -> _Batch:
    """``stlqp.spec.run`` on a problem (what ``stlqp run`` does), as a batch."""
    from .spec import build, run

    _, schedule = build(problem)
    results = run(problem, dt=dt, schedule=schedule)
    return _Batch(schedule, tuple(t for t, _ in results), tuple(r for _, r in results))


def _report_rows(formulation: str, batch: _Batch, extra: dict | None = None) -> list[dict]:
    rows = []
    for report in batch.reports:
        row = {"formulation": formulation, **report.to_dict()}
        if extra:
            row.update(extra)
        rows.append(row)
    return rows


#: The starts of ``scenarios/scenario2.toml`` (kept here for the benchmarks; a test checks they agree).
SCENARIO2_STARTS = (
    (-5.0, -5.0), (0.0, -8.0), (10.0, -12.0), (28.0, 2.0), (24.0, 18.0), (5.0, 22.0), (-8.0, 10.0), (20.0, -10.0),
)


def scenario2(out_dir: str | Path, dt: float = 1e-3) -> ScenarioResult:
    """Scenario 2 from ``scenarios/scenario2.toml``: sound and paper QPs (``stlqp.spec.run``)."""
    out_dir = Path(out_dir)
    problem = scenario_problem("2")
    sets = dict(problem.sets)
    batches = {
        "sound": _run_spec(problem, dt),
        "paper": _run_spec(_with_options(problem, formulation="paper", gains="paper"), dt),
    }
    rows, claims = [], []
    for formulation, batch in batches.items():
        jumps, still_to_go = [], []
        for traj in batch.trajectories:
            before = np.abs(traj.u[(traj.t >= 4.9) & (traj.t < 5.0)]).max(axis=1).mean()
            after = np.abs(traj.u[(traj.t >= 5.0) & (traj.t < 5.1)]).max(axis=1).mean()
            jumps.append(float(after - before))
            # a run whose way into S1 ended inside S2 already has nothing left to do at t = 5
            still_to_go.append(bool(sets["S2"].value(traj.x[np.searchsorted(traj.t, 5.0)]) > 0.0))
        rows += _report_rows(formulation, batch)
        for row, jump in zip(rows[-len(jumps):], jumps):
            row["input_jump_at_5s"] = jump
        reps = batch.reports
        worst = min(r.robustness for r in reps)
        late = [k for r in reps for k in r.late]
        biggest = max(r.max_input for r in reps)
        failures = sum(r.qp.failures for r in reps)
        claims += [
            Claim("2", "trajectories from outside S1 reach S1 by t = 5, stay in S1 on [5, 15] and reach S2 by t = 15",
                  formulation, all(r.satisfied for r in reps) and not late,
                  f"{sum(r.satisfied for r in reps)}/{len(reps)} runs satisfy the formula, least robustness "
                  f"{worst:.3f}, late: {late or 'none'}, QP fallbacks {failures}"),
            Claim("2", "the input satisfies |u_x|, |u_y| <= 7", formulation, biggest <= 7.0 + 1e-9,
                  f"largest |u_i| {biggest:.6f}"),
            Claim("2", "the control input jumps at t = 5 s, when the trajectories reach S1", formulation,
                  all(abs(j) > 0.5 for j, go in zip(jumps, still_to_go) if go),
                  f"{sum(abs(j) > 0.5 for j, go in zip(jumps, still_to_go) if go)} of the {sum(still_to_go)} runs "
                  f"not yet in S2 at t = 5 s jump (change of |u|_inf {min((j for j, go in zip(jumps, still_to_go) if go), default=0.0):.2f}"
                  f" to {max(jumps):.2f}); {len(jumps) - sum(still_to_go)} already in S2 need no jump"),
        ]
    files = []
    styles = {"S1": (sets["S1"], SetStyle("#4c72b0", label="S1 (reach by 5, hold on [5, 15])")),
              "S2": (sets["S2"], SetStyle("#dd8452", alpha=0.3, label="S2 (reach by 15)"))}
    tasks = [TaskLine("S1", sets["S1"], deadline=5.0, window=(5.0, 15.0)), TaskLine("S2", sets["S2"], deadline=15.0)]
    for formulation, batch in batches.items():
        fig = overview_figure(
            f"Scenario 2 ({formulation} QP): F[5,15] S2 & G[5,15] S1, |u_i| <= 7, dt = {dt:g} s",
            batch.trajectories, styles, tasks, input_bound=7.0, marks=(5.0,), input_norm="inf",
        )
        files.append(str(save(fig, out_dir / f"scenario2_{formulation}.png")))
    result = ScenarioResult("scenario 2", tuple(claims), tuple(rows), tuple(files))
    path = out_dir / "scenario2.json"
    path.write_text(json.dumps(jsonable(asdict(result)), indent=2))
    return ScenarioResult(result.name, result.claims, result.rows, result.files + (str(path),))


def scenario3_sets() -> dict[str, Set]:
    """Exact sets of scenario 3 (``Ss`` with the infinity-norm square, NOTES item 5)."""
    centres = {"C1": (-1.5, 1.5), "C2": (1.5, 1.5), "C3": (1.5, -1.5), "C4": (-1.5, -1.5)}
    sets: dict[str, Set] = {
        "Ss": Intersection((NormBall([0.0, 0.0], 2.0, math.inf), Complement(Ball([0.0, 0.0], 1.0)))),
    }
    sets.update({name: NormBall(c, 0.5, 1) for name, c in centres.items()})
    return sets


def paper_bridging_sets() -> dict[str, Set]:
    """The paper's ``Sbar`` and ``Sbar_1..Sbar_8`` (Section V, Fig. "Construction of sets")."""
    p1, p2 = (1.2, 0.5), (0.5, 1.2)
    return {
        "Sbar_out": Complement(Ball([0.0, 0.0], 1.5)),
        "B1": Ball([-1.5, 1.5], 1.0), "B2": Ellipse([0.0, 1.5], p1),
        "B3": Ball([1.5, 1.5], 1.0), "B4": Ellipse([1.5, 0.0], p2),
        "B5": Ball([1.5, -1.5], 1.0), "B6": Ellipse([0.0, -1.5], p1),
        "B7": Ball([-1.5, -1.5], 1.0), "B8": Ellipse([-1.5, 0.0], p2),
    }


SCENARIO3_FORMULA = "G[0,8] Ss & F[0,2] C2 & F[2,4] C3 & F[4,6] C4 & F[6,8] C1"
#: The starts of ``scenarios/scenario3.toml`` (kept here for the benchmarks; a test checks they agree).
SCENARIO3_STARTS = ((-1.5, 1.5), (-1.7, 1.6), (-1.35, 1.3))


def _paper_construction_formula() -> str:
    """Eq. (robot STL req) with ``t_j = j + 1``: hold ``Sbar_i`` on ``[t_{i-1}, t_i]``, reach ``Sbar_{i+1}``."""
    parts = ["G[0,8] Ss", "G[0,8] Sbar_out", "G[0,1] B1", "F[0,1] B2"]
    chain = [2, 3, 4, 5, 6, 7, 8, 1]
    for k in range(1, 8):
        held, nxt = chain[k - 1], chain[k]
        parts += [f"G[{k},{k + 1}] B{held}", f"F[{k},{k + 1}] B{nxt}"]
    return " & ".join(parts)


def scenario3(out_dir: str | Path, dt: float = 1e-3) -> ScenarioResult:
    """Scenario 3 from ``scenarios/scenario3.toml`` twice: (a) the paper's construction, (b) the formula."""
    out_dir = Path(out_dir)
    problem = scenario_problem("3")
    exact = dict(problem.sets)
    bridging = paper_bridging_sets()
    variants = {
        "(a) paper construction": _run_formula(
            problem.system, {**exact, **bridging}, _paper_construction_formula(), problem.formula_text,
            problem.input_limits, problem.options, problem.x0, problem.t_final, dt, problem.margin,
        ),
        # what `stlqp run scenarios/scenario3.toml` does: the formula itself, automatic bridging
        "(b) stlqp from the formula": _run_spec(problem, dt),
    }
    rows, claims = [], []
    for name, batch in variants.items():
        rows += _report_rows(name, batch)
        reps = batch.reports
        per_target = {}
        for conj in reps[0].conjuncts:
            per_target[conj.text] = min(r.conjuncts[[c.text for c in r.conjuncts].index(conj.text)].robustness for r in reps)
        safe_text = "G[0,8] Ss"
        visits = {k: v for k, v in per_target.items() if k != safe_text}
        claims += [
            Claim("3", "the robot always remains in the safe set S_s", name, per_target[safe_text] > 0,
                  f"least robustness of {safe_text}: {per_target[safe_text]:.3f}"),
            Claim("3", "the robot visits C2, C3, C4 and C1 in their windows", name, all(v > 0 for v in visits.values()),
                  ", ".join(f"{k}: {v:.3f}" for k, v in visits.items())),
            Claim("3", "the input constraint is satisfied at all times", name,
                  max(r.max_input for r in reps) <= 7.0 + 1e-9, f"largest |u_i| {max(r.max_input for r in reps):.6f}"),
        ]
    files = list(_scenario3_figures(out_dir, exact, bridging, variants, dt))
    result = ScenarioResult("scenario 3", tuple(claims), tuple(rows), tuple(files))
    path = out_dir / "scenario3.json"
    path.write_text(json.dumps(jsonable(asdict(result)), indent=2))
    return ScenarioResult(result.name, result.claims, result.rows, result.files + (str(path),))


def _scenario3_figures(out_dir: Path, exact, bridging, variants, dt) -> list[str]:
    from matplotlib.figure import Figure

    limits = (-2.6, 2.6, -2.6, 2.6)
    colours = {"C1": "#d62728", "C2": "#2ca02c", "C3": "#9467bd", "C4": "#ff7f0e"}
    path_colours = ("#000000", "#1f3b99", "#7f4f24")  # dark, distinct from the targets

    def setting(ax):
        draw_set(ax, exact["Ss"], limits, SetStyle("#4c72b0", alpha=0.12, label="S_s"))
        for name in ("C1", "C2", "C3", "C4"):
            draw_set(ax, exact[name], limits, SetStyle(colours[name], alpha=0.45, label=name))
        ax.set_xlim(limits[:2])
        ax.set_ylim(limits[2:])
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)

    files = []
    fig = Figure(figsize=(12, 5.6), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    setting(ax1)
    ax1.set_title("problem setting: stay in S_s, visit C2, C3, C4, C1 by t = 2, 4, 6, 8")
    ax1.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    setting(ax2)
    for name, region in bridging.items():
        style = SetStyle("#555555", fill=False, linestyle="--") if name != "Sbar_out" else SetStyle("#8c564b", fill=False, linestyle=":")
        draw_set(ax2, region, limits, style)
    for k, name in enumerate(["B1", "B2", "B3", "B4", "B5", "B6", "B7", "B8"]):
        region = bridging[name]
        ax2.annotate(f"Sbar_{k + 1}", region.center, fontsize=8, ha="center")
    ax2.set_title("paper's construction: Sbar_1..Sbar_8 (dashed), Sbar (dotted)")
    files.append(str(save(fig, out_dir / "scenario3_setting.png")))

    for name, batch in variants.items():
        tag = "a" if name.startswith("(a)") else "b"
        for half, times in (("1-4", (1, 2, 3, 4)), ("5-8", (5, 6, 7, 8))):
            fig = Figure(figsize=(12, 3.6), layout="constrained")
            axes = fig.subplots(1, 4)
            for ax, t_snap in zip(axes, times):
                setting(ax)
                for i, traj in enumerate(batch.trajectories):
                    upto = traj.t <= t_snap + 1e-9
                    colour = path_colours[i % len(path_colours)]
                    ax.plot(traj.x[upto, 0], traj.x[upto, 1], color=colour, lw=1.2)
                    ax.plot(*traj.x[upto][-1], "o", color=colour, ms=5)
                ax.set_title(f"t = {t_snap} s", fontsize=10)
            fig.suptitle(f"Scenario 3 {name}: snapshots at t = {half} s")
            files.append(str(save(fig, out_dir / f"scenario3{tag}_snapshots_{half}.png")))
        fig = Figure(figsize=(12, 3.6), layout="constrained")
        ax = fig.subplots(1, 1)
        from .plot import draw_input_norm

        draw_input_norm(ax, batch.trajectories, 7.0, marks=(2, 4, 6), norm="inf")
        ax.set_title(f"Scenario 3 {name}: |u(t)|_inf with the bound 7 (dt = {dt:g} s)")
        files.append(str(save(fig, out_dir / f"scenario3{tag}_input.png")))
    return files


SCENARIOS: dict[str, Callable[..., ScenarioResult]] = {"1": scenario1, "2": scenario2, "3": scenario3}


def run_scenarios(which: str, out_dir: str | Path) -> list[ScenarioResult]:
    """Run scenario ``which`` (``"1"``, ``"2"``, ``"3"`` or ``"all"``) into ``out_dir``."""
    names = sorted(SCENARIOS) if which == "all" else [which]
    unknown = [n for n in names if n not in SCENARIOS]
    if unknown:
        raise ValueError(f"unknown scenario {unknown[0]!r}; available: {', '.join(sorted(SCENARIOS))} or all")
    return [SCENARIOS[n](Path(out_dir)) for n in names]


def format_claims(results: list[ScenarioResult]) -> str:
    """The table of claims, one line each, marked verified or NOT verified."""
    lines = [f"{'scenario':<9} {'formulation':<27} {'verdict':<13} claim (measured)"]
    for res in results:
        for c in res.claims:
            verdict = "verified" if c.verified else "NOT verified"
            lines.append(f"{c.scenario:<9} {c.formulation:<27} {verdict:<13} {c.text} ({c.measured})")
    return "\n".join(lines)
