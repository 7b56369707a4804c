"""Reproduction of the paper's simulation scenarios, with a table of its claims.

Problem solved
--------------
Garg and Panagou (CDC 2019), Section V, shows three scenarios as figures and
a few sentences of claims. This module re-runs each scenario, draws the
figures the paper shows, and checks every claim numerically, marking it
verified or not, for the paper's QP as written (``formulation = "paper"``,
QP u P2) and for stlqp's sound default:

* scenario 1: the unstable ``x1' = -x2 + x1^2 + x1 u``,
  ``x2' = x1 + x2 tanh(x2) + x2 u`` reaches the unit disk ``S1`` within
  ``T = 10`` s and stays, never leaving the ellipse ``S2``; no input bound;
* scenario 2 (Lindemann and Dimarogonas 2019, Example 2): single integrator,
  ``F[5,15] S2 & G[5,15] S1`` over two disks, box ``|u_i| <= 7``;
* scenario 3: single integrator, ``G[0,8] Ss & F[0,2] C2 & F[2,4] C3 &
  F[4,6] C4 & F[6,8] C1`` in the square minus the unit disk, run (a) on the
  paper's own bridging sets and (b) on stlqp's translation of the formula.

A claim is *verified* when the runs have the property and no control
instant needed the least-violation fallback (else ``via fallback``); it
*counts* (`Claim.counts`) when it is stlqp's own guarantee, and
``stlqp paper`` exits 0 exactly when every counting claim is verified
([`deciding_claims`][stlqp.paper.deciding_claims]). See ``docs/method.md``, "Reproducing the paper"
and "Details the paper leaves out" (the choices where the paper is silent).
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from stlqp.control.controller import Controller
from stlqp.control.options import ControllerOptions
from stlqp.control.qp import InputPolytope
from stlqp.core.jsonsafe import jsonable
from stlqp.data.phases import reach_and_stay
from stlqp.data.runs import Trajectory
from stlqp.io.figures.paper import scenario1_figures, scenario2_figures, scenario3_figures
from stlqp.logic.schedule import Schedule, build_schedule
from stlqp.logic.verify import RunReport, verify_run
from stlqp.models.dynamics import ControlAffine
from stlqp.sets.base import Complement, Set
from stlqp.sets.nonsmooth import Intersection, NormBall
from stlqp.sets.smooth import Ball, Ellipse
from stlqp.sim.simulate import simulate

__all__ = [
    "Claim",
    "ScenarioResult",
    "scenario1",
    "scenario2",
    "scenario3",
    "run_scenarios",
    "format_claims",
    "deciding_claims",
    "VERDICTS",
]

#: The verdicts of a claim: the property holds and the QP under test produced every input;
#: it holds but only because the fallback produced the input where that QP was infeasible; it fails.
VERDICTS = ("verified", "via fallback", "NOT verified")


@dataclass(frozen=True)
class Claim:
    """One claim of the paper and whether the reproduction confirms it.

    Attributes
    ----------
    scenario : str
    text : str
        The claim, as the paper makes it.
    formulation : str
        Which controller the runs used (``"sound"``, ``"paper"``, or a scenario 3 variant).
    verified : bool
        ``verdict == "verified"``.
    measured : str
        What the runs showed.
    counts : bool
        This claim is stlqp's own guarantee and decides the exit code of ``stlqp paper``.
    verdict : str
        One of `VERDICTS`; derived from ``verified`` when omitted.
    """

    scenario: str
    text: str
    formulation: str
    verified: bool
    measured: str
    counts: bool
    verdict: str = ""

    def __post_init__(self) -> None:
        if not self.verdict:
            object.__setattr__(self, "verdict", VERDICTS[0] if self.verified else VERDICTS[2])
        if self.verdict not in VERDICTS or self.verified != (self.verdict == VERDICTS[0]):
            raise ValueError(f"verdict {self.verdict!r} does not agree with verified={self.verified}")

    @classmethod
    def judged(
        cls,
        scenario: str,
        text: str,
        formulation: str,
        holds: bool,
        measured: str,
        counts: bool,
        fallback: tuple[int, int] = (0, 0),
    ) -> Claim:
        """The claim with its verdict: ``holds`` on the runs, ``fallback = (fallback steps, QP steps)``.

        A property that holds while the fallback produced some inputs is ``"via fallback"``
        (``docs/method.md``, "Reproducing the paper"), and ``measured`` says at how many steps.
        """
        used, total = fallback
        if holds and used:
            share = 100.0 * used / total if total else math.nan
            measured += (
                f"; verified only thanks to the fallback (stlqp's least-violation input where the QP "
                f"was infeasible) at {used} of {total} steps ({share:.1f} %)"
            )
            return cls(scenario, text, formulation, False, measured, counts, VERDICTS[1])
        return cls(scenario, text, formulation, bool(holds), measured, counts)


@dataclass(frozen=True)
class ScenarioResult:
    """What one scenario produced: claims, the table rows, the run parameters, and the files written."""

    name: str
    claims: tuple[Claim, ...]
    rows: tuple[dict, ...]
    files: tuple[str, ...] = field(default_factory=tuple)
    parameters: dict = field(default_factory=dict)
    versions: dict = field(default_factory=dict)


def deciding_claims(results: list[ScenarioResult]) -> list[Claim]:
    """The claims that decide the exit code of ``stlqp paper``: those with ``counts``."""
    return [c for r in results for c in r.claims if c.counts]


def _fallback_steps(reports) -> tuple[int, int]:
    """``(steps where the fallback produced the input, steps with a QP)`` over runs
    ([`QPStats`][stlqp.data.runs.QPStats])."""
    return sum(r.qp.failures for r in reports), sum(r.qp.solves for r in reports)


def _options_parameters(options: ControllerOptions) -> dict:
    """The controller options of a run, for ``scenarioN.json``."""
    return asdict(options)


def _finish(result: ScenarioResult, out_dir: Path, stem: str, parameters: dict) -> ScenarioResult:
    """``result`` with its parameters and package versions, written to ``out_dir/stem.json``."""
    from stlqp.io.report import versions

    done = dataclasses.replace(result, parameters=parameters, versions=versions())
    path = out_dir / f"{stem}.json"
    path.write_text(json.dumps(jsonable(asdict(done)), indent=2))
    return dataclasses.replace(done, files=done.files + (str(path),))


def _progress(label: str, total: int):
    """The progress bar ``stlqp run`` draws (``io.progress.Progress``), on stderr if it is a terminal, shown at 0."""
    from stlqp.io.progress import Progress

    bar = Progress(sys.stderr, label, enabled=sys.stderr.isatty())
    bar(0, total)
    return bar


SCENARIO1_STARTS = ((-8.5, 0.1), (8.5, -0.1), (-4.0, 0.6), (3.0, -0.8))


def scenario_problem(number: str):
    """The packaged spec file of scenario ``number`` (``stlqp/scenarios``, = ``examples/``), loaded."""
    from stlqp.io.spec import load_spec, packaged_scenarios

    return load_spec(packaged_scenarios()[f"scenario{number}"])


def _with_options(problem, **changes):
    """``problem`` with some controller options changed."""
    return dataclasses.replace(problem, options=dataclasses.replace(problem.options, **changes))


def _paper_h2(x: np.ndarray) -> np.ndarray:
    """The paper's own ``h2 = x1^2/81 + x2^2/0.81 - 1`` (not distance-scaled)."""
    return x[..., 0] ** 2 / 81.0 + x[..., 1] ** 2 / 0.81 - 1.0


def _first_time(traj: Trajectory, mask: np.ndarray) -> float:
    """First sample time of ``traj`` where ``mask`` holds; ``inf`` if never."""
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

    Returns
    -------
    ScenarioResult
        Claims for both formulations (only the sound ones count), one row per run, the run
        parameters and package versions; ``scenario1.json`` holds all of it.
    """
    out_dir = Path(out_dir)
    problem = scenario_problem("1")
    system = problem.system
    s1, s2 = problem.sets["S1"], problem.sets["S2"]
    deadline = 10.0
    runs: dict[str, list[Trajectory]] = {}
    rows: list[dict] = []
    options_of = {
        formulation: ControllerOptions(
            mu=problem.options.mu, gains="tight" if formulation == "sound" else "paper", formulation=formulation
        )
        for formulation in ("sound", "paper")
    }
    for formulation, options in options_of.items():
        # the paper's QP u P1 with the safe-set row: the reach row stays on after T (Corollary 2),
        # as in the paper; the spec's formula G[0,inf) S2 & G[10,inf) S1 is what it is verified against
        controller = Controller(
            system, reach_and_stay(s1.tightened(margin), deadline, safe=s2, label="S1"), options=options
        )
        runs[formulation] = []
        bar = _progress(f"scenario 1, {formulation} QP", len(problem.x0))
        for i, x0 in enumerate(problem.x0):
            traj = simulate(controller, system, x0, t_final, dt)
            runs[formulation].append(traj)
            bar(i + 1, len(problem.x0))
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
                    "qp_solves": stats.solves,
                    "qp_median_us": stats.median_us,
                }
            )
    claims = [c for formulation in options_of for c in _scenario1_claims(formulation, rows, deadline)]
    files = scenario1_figures(out_dir, runs, problem, deadline, dt)
    parameters = {
        "dt": dt,
        "t_final": t_final,
        "margin": margin,
        "deadline": deadline,
        "starts": [list(x) for x in problem.x0],
        "controllers": {name: _options_parameters(o) for name, o in options_of.items()},
    }
    return _finish(ScenarioResult("scenario 1", tuple(claims), tuple(rows), files), out_dir, "scenario1", parameters)


def _scenario1_claims(formulation: str, rows: list[dict], deadline: float) -> list[Claim]:
    """The three claims of scenario 1 (Section V: reach ``S1`` by ``T``, stay, never leave ``S2``) on ``rows``."""
    mine = [r for r in rows if r["formulation"] == formulation]
    worst_reach = max(r["reach_time_S1"] for r in mine)
    worst_stay = max(r["max_h1_after_reach"] for r in mine)
    worst_h2 = max(r["max_h2"] for r in mine)
    fallback = (sum(r["qp_failures"] for r in mine), sum(r["qp_solves"] for r in mine))
    counts = formulation == "sound"
    return [
        Claim.judged(
            "1",
            "trajectories reach S1 within the prescribed time T = 10 s",
            formulation,
            worst_reach <= deadline,
            f"latest reach time {worst_reach:.3f} s",
            counts,
            fallback,
        ),
        Claim.judged(
            "1",
            "trajectories stay in S1 after reaching it",
            formulation,
            worst_stay <= 0.0,
            f"largest h1 after reaching {worst_stay:.2e}",
            counts,
            fallback,
        ),
        Claim.judged(
            "1",
            "trajectories remain in S2 at all times",
            formulation,
            worst_h2 <= 0.0,
            f"largest h2 {worst_h2:.4f} (distance-like; paper's scale "
            f"{max(r['max_h2_paper_scale'] for r in mine):.4f})",
            counts,
            fallback,
        ),
    ]


@dataclass(frozen=True)
class _Batch:
    """Runs of one controller on one formula: the controller's schedule, trajectories, reports."""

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
    progress_label: str,
) -> _Batch:
    """Schedule ``control_formula``, simulate each start, verify ``verify_formula`` on exact sets.

    The reach times in the reports are those of ``verify_formula``'s own reach tasks (its
    schedule, built only for that: [`stlqp.logic.verify.verify_run`][stlqp.logic.verify.verify_run] reads the reach
    windows from a schedule), so a target of the verification formula that is never entered shows as ``inf``
    against its deadline even when the controller drove to other sets.
    """
    schedule = build_schedule(control_formula, sets, options, margin=margin, check=False, initial_states=starts)
    tasks = (
        schedule
        if control_formula == verify_formula
        else build_schedule(verify_formula, sets, options, margin=margin, check=False)
    )
    controller = Controller(system, schedule.phases, limits, options)
    trajs, reports = [], []
    bar = _progress(progress_label, len(starts))
    for i, x0 in enumerate(starts):
        traj = simulate(controller, system, x0, t_final, dt)
        trajs.append(traj)
        reports.append(verify_run(verify_formula, sets, traj, limits, tasks))
        bar(i + 1, len(starts))
    return _Batch(schedule, tuple(trajs), tuple(reports))


def _run_spec(problem, dt: float, progress_label: str) -> _Batch:
    """``stlqp.pipeline.run`` on a problem (what ``stlqp run`` does), as a batch, with a progress bar."""
    from stlqp.pipeline import build, run

    _, schedule = build(problem)
    results = run(problem, dt=dt, schedule=schedule, progress=_progress(progress_label, len(problem.x0)))
    return _Batch(schedule, tuple(t for t, _ in results), tuple(r for _, r in results))


def _report_rows(formulation: str, batch: _Batch, extra: dict | None = None) -> list[dict]:
    """One row per run: the formulation and [`RunReport.to_dict`][stlqp.logic.verify.RunReport.to_dict], plus
    ``extra``."""
    rows = []
    for report in batch.reports:
        row = {"formulation": formulation, **report.to_dict()}
        if extra:
            row.update(extra)
        rows.append(row)
    return rows


#: The starts of ``scenarios/scenario2.toml`` (kept here for the benchmarks; a test checks they agree).
SCENARIO2_STARTS = (
    (-5.0, -5.0),
    (0.0, -8.0),
    (10.0, -12.0),
    (28.0, 2.0),
    (24.0, 18.0),
    (5.0, 22.0),
    (-8.0, 10.0),
    (20.0, -10.0),
)


#: The time of the input jump the paper reports for scenario 2 ("the control input jumps at t = 5 sec").
PAPER_JUMP_TIME = 5.0
#: Jump test: mean ``max_i |u_i|`` over this many seconds after ``PAPER_JUMP_TIME`` minus the mean
#: over as many seconds before (a window of samples, so one control step does not decide it) ...
JUMP_WINDOW = 0.1
#: ... counts as a jump above this size (1/14 of the box bound 7: the input sits near 0 before).
JUMP_THRESHOLD = 0.5


def scenario2(out_dir: str | Path, dt: float = 1e-3) -> ScenarioResult:
    """Scenario 2 from ``scenarios/scenario2.toml``: sound and paper QPs (``stlqp.pipeline.run``).

    Parameters
    ----------
    out_dir : path
        Folder for ``scenario2_sound.png``, ``scenario2_paper.png`` and ``scenario2.json``.
    dt : float
        Control period (input held in between).

    Returns
    -------
    ScenarioResult
        Four claims per formulation (only the sound ones count), one row per run, the run
        parameters and package versions.
    """
    out_dir = Path(out_dir)
    problem = scenario_problem("2")
    variants = {"sound": problem, "paper": _with_options(problem, formulation="paper", gains="paper")}
    batches = {name: _run_spec(p, dt, f"scenario 2, {name} QP") for name, p in variants.items()}
    rows, claims = [], []
    for formulation, batch in batches.items():
        jumps, still_to_go = _input_jumps(batch, problem.sets["S2"])
        batch_rows = _report_rows(formulation, batch)
        for row, jump in zip(batch_rows, jumps):
            row["input_jump_at_5s"] = jump
        rows += batch_rows
        claims += _scenario2_claims(formulation, batch, jumps, still_to_go, _box_bounds(problem)[0])
    files = scenario2_figures(out_dir, problem, batches, dt, _box_bounds(problem))
    parameters = {
        "dt": dt,
        "t_final": problem.t_final,
        "margin": problem.margin,
        "starts": [list(x) for x in problem.x0],
        "input_box": [list(map(float, b)) for b in problem.input_box],
        "jump_test": {"time": PAPER_JUMP_TIME, "window": JUMP_WINDOW, "threshold": JUMP_THRESHOLD},
        "controllers": {name: _options_parameters(p.options) for name, p in variants.items()},
    }
    return _finish(ScenarioResult("scenario 2", tuple(claims), tuple(rows), files), out_dir, "scenario2", parameters)


def _box_bounds(problem) -> tuple[float, float]:
    """``(max_i |u_i|, max |u|_2)`` over the input box ``lo <= u <= hi``.

    Both are attained at a corner ``c`` with ``c_i = max(|lo_i|, |hi_i|)`` (a convex function is
    largest over a polytope at a vertex): ``max_i c_i`` and ``|c|_2`` (``7 sqrt 2`` for ``|u_i| <= 7``).
    """
    lo, hi = problem.input_box
    corner = np.maximum(np.abs(lo), np.abs(hi))
    return float(corner.max()), float(np.linalg.norm(corner))


def _input_jumps(batch: _Batch, s2: Set) -> tuple[list[float], list[bool]]:
    """Per run: the jump of ``max_i |u_i|`` at ``PAPER_JUMP_TIME``, and whether the run is still outside ``S2`` then.

    The jump is the mean over ``[t, t + JUMP_WINDOW)`` minus the mean over ``[t - JUMP_WINDOW, t)``.
    A run already in ``S2`` at ``t`` has nothing left to do, so no jump is expected of it.
    """
    t0, jumps, still_to_go = PAPER_JUMP_TIME, [], []
    for traj in batch.trajectories:
        inf_norm = np.abs(traj.u).max(axis=1)
        before = inf_norm[(traj.t >= t0 - JUMP_WINDOW) & (traj.t < t0)].mean()
        after = inf_norm[(traj.t >= t0) & (traj.t < t0 + JUMP_WINDOW)].mean()
        jumps.append(float(after - before))
        still_to_go.append(bool(s2.value(traj.x[np.searchsorted(traj.t, t0)]) > 0.0))
    return jumps, still_to_go


def _reach_times(batch: _Batch, set_name: str) -> list[float]:
    """Per run: the first time in the exact set ``set_name`` (its reach task of the schedule)."""
    key = next(t.reach_key for t in batch.schedule.reach_tasks() if t.set_name == set_name)
    if key is None:  # reach_tasks() yields only tasks with a reach window, hence a key
        raise ValueError(f"no reach task on {set_name}")
    return [r.reach_times[key] for r in batch.reports]


def _phase_switch(schedule: Schedule, t: float) -> str:
    """``"phase switch at t = 5 s to 'keep S1, reach S2'"`` for the phase of ``schedule`` starting at ``t``."""
    phase = next((p for p in schedule.phases if abs(p.start - t) < 1e-9), None)
    if phase is None:
        return f"no phase switch at t = {t:g} s"
    keep = ", ".join(k.label for k in phase.keep) or "nothing"
    reach = ", ".join(r.label for r in phase.reach) or "nothing"
    return f"the phase switch at t = {t:g} s (from then on: keep {keep}, reach {reach})"


def _scenario2_claims(formulation: str, batch: _Batch, jumps, still_to_go, box: float) -> list[Claim]:
    """The four claims of scenario 2 (Section V) on one batch of runs."""
    reps = batch.reports
    counts = formulation == "sound"
    fallback = _fallback_steps(reps)
    late = [k for r in reps for k in r.late]
    biggest = max(r.max_input for r in reps)
    moving = [j for j, go in zip(jumps, still_to_go) if go]
    jumped = [j for j in moving if abs(j) > JUMP_THRESHOLD]
    reach_s1 = _reach_times(batch, "S1")
    size = (
        f"jump sizes range from {min(moving):.2f} to {max(moving):.2f} across these runs"
        if moving
        else "no run to jump"
    )
    return [
        Claim.judged(
            "2",
            "trajectories from outside S1 reach S1 by t = 5, stay in S1 on [5, 15] and reach S2 by t = 15",
            formulation,
            all(r.satisfied for r in reps) and not late,
            f"{sum(r.satisfied for r in reps)}/{len(reps)} runs satisfy the formula, least robustness "
            f"{min(r.robustness for r in reps):.3f}, late: {late or 'none'}",
            counts,
            fallback,
        ),
        Claim.judged(
            "2",
            f"the input satisfies |u_x|, |u_y| <= {box:g}",
            formulation,
            biggest <= box + 1e-9,
            f"largest |u_i| {biggest:.6f}",
            counts,
            fallback,
        ),
        Claim.judged(
            "2",
            f"the control input jumps at t = {PAPER_JUMP_TIME:g} s",
            formulation,
            len(jumped) == len(moving),
            f"max_i |u_i| jumps (by more than {JUMP_THRESHOLD:g}) in {len(jumped)} of the {len(moving)} runs "
            f"not yet in S2 at t = {PAPER_JUMP_TIME:g} s; {size}; {len(jumps) - len(moving)} run(s) "
            f"already in S2 need no jump",
            counts,
            fallback,
        ),
        Claim.judged(
            "2",
            f"(the paper's explanation) the jump at t = {PAPER_JUMP_TIME:g} s happens when the trajectories reach S1",
            formulation,
            all(abs(t - PAPER_JUMP_TIME) <= JUMP_WINDOW for t in reach_s1),
            f"the runs reach S1 at {min(reach_s1):.2f}-{max(reach_s1):.2f} s and stay there; the jump comes "
            f"from {_phase_switch(batch.schedule, PAPER_JUMP_TIME)}",
            False,
            fallback,
        ),
    ]


def scenario3_sets() -> dict[str, Set]:
    """Exact sets of scenario 3 (``Ss`` with the infinity-norm square, ``docs/method.md``)."""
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
        "B1": Ball([-1.5, 1.5], 1.0),
        "B2": Ellipse([0.0, 1.5], p1),
        "B3": Ball([1.5, 1.5], 1.0),
        "B4": Ellipse([1.5, 0.0], p2),
        "B5": Ball([1.5, -1.5], 1.0),
        "B6": Ellipse([0.0, -1.5], p1),
        "B7": Ball([-1.5, -1.5], 1.0),
        "B8": Ellipse([-1.5, 0.0], p2),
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


#: Scenario 3, variant (a): the paper's bridging sets, driven by stlqp's sound QP (not the paper's QP u P2).
VARIANT_A = "(a) paper's sets, sound QP"
#: Scenario 3, variant (b): stlqp's translation of the formula itself (what ``stlqp run`` does).
VARIANT_B = "(b) stlqp from the formula"


def scenario3(out_dir: str | Path, dt: float = 1e-3) -> ScenarioResult:
    """Scenario 3 from ``scenarios/scenario3.toml`` twice: (a) the paper's sets, (b) the formula.

    Both variants run stlqp's sound QP (the options of the spec: fixed CBF gain, slack on the
    PT-CLF rows); (a) drives it through the paper's ``Sbar``, ``Sbar_1..Sbar_8``, (b) through
    stlqp's smooth tightened inner approximations of the ``C_i``. Both are verified on the
    exact sets against the spec's formula.

    Parameters
    ----------
    out_dir : path
        Folder for the figures and ``scenario3.json``.
    dt : float
        Control period (input held in between).

    Returns
    -------
    ScenarioResult
        Three claims per variant (only those of (b) count), one row per run, the run parameters
        and package versions.
    """
    out_dir = Path(out_dir)
    problem = scenario_problem("3")
    exact = dict(problem.sets)
    bridging = paper_bridging_sets()
    control_a = _paper_construction_formula()
    variants = {
        VARIANT_A: _run_formula(
            problem.system,
            {**exact, **bridging},
            control_a,
            problem.formula_text,
            problem.input_limits,
            problem.options,
            problem.x0,
            problem.t_final,
            dt,
            problem.margin,
            "scenario 3 (a)",
        ),
        # what `stlqp run scenarios/scenario3.toml` does: the formula itself, automatic bridging
        VARIANT_B: _run_spec(problem, dt, "scenario 3 (b)"),
    }
    rows, claims = [], []
    for name, batch in variants.items():
        rows += _report_rows(name, batch)
        claims += _scenario3_claims(name, batch, _box_bounds(problem)[0])
    files = scenario3_figures(
        out_dir, problem, bridging, {"a": variants[VARIANT_A], "b": variants[VARIANT_B]}, dt, _box_bounds(problem)
    )
    parameters = {
        "dt": dt,
        "t_final": problem.t_final,
        "margin": problem.margin,
        "starts": [list(x) for x in problem.x0],
        "input_box": [list(map(float, b)) for b in problem.input_box],
        "verified_formula": problem.formula_text,
        "controllers": {
            VARIANT_A: {**_options_parameters(problem.options), "control_formula": control_a},
            VARIANT_B: {**_options_parameters(problem.options), "control_formula": problem.formula_text},
        },
    }
    return _finish(ScenarioResult("scenario 3", tuple(claims), tuple(rows), files), out_dir, "scenario3", parameters)


def _scenario3_claims(name: str, batch: _Batch, box: float) -> list[Claim]:
    """The three claims of scenario 3 (Section V: safe, visits in order, input bound) on one variant."""
    reps = batch.reports
    per_target = {c.text: min(r.conjuncts[k].robustness for r in reps) for k, c in enumerate(reps[0].conjuncts)}
    safe_text = "G[0,8] Ss"
    visits = {k: v for k, v in per_target.items() if k != safe_text}
    latest = {key: max(r.reach_times[key] for r in reps) for key in reps[0].reach_times}
    entries = ", ".join(f"{key}: {'never' if math.isinf(t) else f'{t:.2f} s'}" for key, t in latest.items())
    counts, fallback = name == VARIANT_B, _fallback_steps(reps)
    return [
        Claim.judged(
            "3",
            "the robot always remains in the safe set S_s",
            name,
            per_target[safe_text] > 0,
            f"least robustness of {safe_text}: {per_target[safe_text]:.3f}",
            counts,
            fallback,
        ),
        Claim.judged(
            "3",
            "the robot visits C2, C3, C4 and C1 in their windows",
            name,
            all(v > 0 for v in visits.values()),
            "least robustness "
            + ", ".join(f"{k}: {v:.3f}" for k, v in visits.items())
            + f"; first entry, latest over runs: {entries}",
            counts,
            fallback,
        ),
        Claim.judged(
            "3",
            "the input constraint is satisfied at all times",
            name,
            max(r.max_input for r in reps) <= box + 1e-9,
            f"largest |u_i| {max(r.max_input for r in reps):.6f} (box {box:g})",
            counts,
            fallback,
        ),
    ]


SCENARIOS: dict[str, Callable[..., ScenarioResult]] = {"1": scenario1, "2": scenario2, "3": scenario3}


def run_scenarios(which: str, out_dir: str | Path) -> list[ScenarioResult]:
    """Run scenario ``which`` (``"1"``, ``"2"``, ``"3"`` or ``"all"``) into ``out_dir``.

    Besides each scenario's figures and ``scenarioN.json``, writes ``out_dir/claims.md``: the
    table of [`format_claims`][stlqp.paper.format_claims]; its path is the last entry of the last result's ``files``.

    Returns
    -------
    list of ScenarioResult
    """
    names = sorted(SCENARIOS) if which == "all" else [which]
    unknown = [n for n in names if n not in SCENARIOS]
    if unknown:
        raise ValueError(f"unknown scenario {unknown[0]!r}; available: {', '.join(sorted(SCENARIOS))} or all")
    results = [SCENARIOS[n](Path(out_dir)) for n in names]
    path = Path(out_dir) / "claims.md"
    path.write_text(
        "# Claims of Garg and Panagou (CDC 2019), checked by `stlqp paper`\n\n"
        "Only the claims marked `counts` (stlqp's own guarantees) decide the exit code.\n\n"
        f"```text\n{format_claims(results)}\n```\n"
    )
    return results[:-1] + [dataclasses.replace(results[-1], files=results[-1].files + (str(path),))]


def format_claims(results: list[ScenarioResult]) -> str:
    """The table of claims, one line each: its verdict (`VERDICTS`) and whether it counts."""
    lines = [f"{'scenario':<9} {'formulation':<27} {'counts':<7} {'verdict':<13} claim (measured)"]
    for res in results:
        for c in res.claims:
            counts = "yes" if c.counts else "no"
            lines.append(f"{c.scenario:<9} {c.formulation:<27} {counts:<7} {c.verdict:<13} {c.text} ({c.measured})")
    return "\n".join(lines)
