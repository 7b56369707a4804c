"""Reports of a run of a spec: the table, ``report.json`` and the trajectories.

Problem solved
--------------
``stlqp run`` (``docs/cli.md``) must show a person, in a terminal, whether
every initial condition met the formula and how (one table row per run),
and leave behind what a script or a later look needs: ``report.json``
(stable keys ``spec``, ``schedule``, ``runs``, ``versions``; ``docs/cli.md``,
"Output files") and the sampled trajectories (``trajectories.npz``). This
module builds each of these from a [`Problem`][stlqp.io.spec.Problem], its
[`Schedule`][stlqp.logic.schedule.Schedule] and the ``(Trajectory, RunReport)``
pairs of [`stlqp.pipeline.run`][stlqp.pipeline.run]; it does no simulation itself. What the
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

from stlqp.control.controller import Controller, RowOrders
from stlqp.control.guarantees import reach_guarantees
from stlqp.control.reachbound import leg_bounds, phase_states
from stlqp.control.reldeg import relative_degrees
from stlqp.core.jsonsafe import json_float
from stlqp.data.runs import Trajectory
from stlqp.io.spec import Problem
from stlqp.logic.diagnosis import diagnose, progress_coordinates
from stlqp.logic.schedule import Schedule
from stlqp.logic.verify import RunReport

__all__ = [
    "versions",
    "report_dict",
    "report_json",
    "format_table",
    "save_trajectories",
]

Results = Sequence[tuple[Trajectory, RunReport]]


# --------------------------------------------------------------------------
# report.json
# --------------------------------------------------------------------------


def versions() -> dict[str, str]:
    """Versions of stlqp, NumPy, SciPy, daqp and Python (``report.json``: ``versions``)."""
    from stlqp.core.version import __version__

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
        "prune": o.prune,
        "dt": dt,
        "slack_weight": o.slack_weight,
        "hocbf_gain": o.first_gain,
        "prediction_margin": o.prediction_margin,
        "approach_share": o.approach_share,
        "look_ahead": None
        if o.look_ahead is None
        else {
            "distance": o.look_ahead.distance,
            "position": [problem.state_names[i] for i in o.look_ahead.position],
            "heading": problem.state_names[o.look_ahead.heading],
        },
        "objective": o.objective_for(o.nominal is not None),
        "deep_gain": o.deep_gain,
        "deep_spread": o.deep_spread,
        "nominal": _nominal_text(o.nominal),
        "intersample_period": o.sample_period,
    }


def _nominal_text(policy: object) -> list[str] | str | None:
    """The nominal policy for ``report.json``: its expressions, or the name of a Python callable."""
    if policy is None:
        return None
    expressions = getattr(policy, "expressions", None)
    if expressions is not None:
        return list(expressions)
    return f"python callable {getattr(policy, '__qualname__', type(policy).__name__)}"


def _bridge_dict(phase_index: int, bridge) -> dict[str, Any]:
    """A bridge chain for ``report.json``: the balls and their deadlines."""
    balls = []
    for region, deadline in zip(bridge.sets, bridge.deadlines):
        centre = getattr(region, "center", None)
        radius = getattr(region, "radius", None)
        balls.append(
            {
                "center": None if centre is None else [float(v) for v in centre],
                "radius": None if radius is None else float(radius),
                "deadline": json_float(float(deadline)),
            }
        )
    return {
        "replaces_phase": phase_index,
        "length": float(bridge.length),
        "sets": balls,
        "cbf_shortfall": float(bridge.cbf_shortfall),
        "times_estimated": bool(bridge.times_estimated),
        "certified": bool(bridge.certified_time),
        "relative_degree": int(bridge.relative_degree),
        "leg_times": [json_float(float(t)) for t in bridge.leg_times],
        "not_certified_because": bridge.leg_note or None,
    }


def report_dict(
    problem: Problem,
    schedule: Schedule,
    results: Results,
    dt: float | None = None,
    plans=None,
    orders: RowOrders | None = None,
    controller: Controller | None = None,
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
    orders : RowOrders, optional
        Relative degrees known for ``problem.system`` (another controller's ``row_orders``).
    controller : Controller, optional
        The controller of ``schedule.phases`` ([`build`][stlqp.pipeline.build]'s, not stepped since), used
        instead of building it again (the report reads its rows and plans only).

    Returns
    -------
    dict
        JSON-safe (infinities as ``"inf"``): ``spec`` (``name``, ``formula``,
        ``source``, ``description``, ``state``, ``input``, ``t_final``,
        ``controller``), ``schedule`` ([`Schedule.to_dict`][stlqp.logic.schedule.Schedule.to_dict]: ``phases``
        with ``start``, ``end``, ``keep``, ``reach``; ``tasks``, ``checks``),
        ``runs`` ([`RunReport.to_dict`][stlqp.logic.verify.RunReport.to_dict] per run: ``x0``, ``satisfied``,
        ``robustness``, ``conjuncts``, ``reach_times``, ``max_input``,
        ``input_violation``, ``qp`` with ``solves``, ``failures``,
        ``median_us``, ``max_slack``; plus ``index``, ``wall_time`` and
        ``guarantees``, [`stlqp.control.guarantees.reach_guarantees`][stlqp.control.guarantees.reach_guarantees] per
        reach row, ``certified``, [`stlqp.control.reachbound.leg_bounds`][stlqp.control.reachbound.leg_bounds] from
        ``x0`` per reach row, and ``diagnosis``, [`stlqp.logic.diagnosis.diagnose`][stlqp.logic.diagnosis.diagnose]), ``satisfied``
        (every run) and ``versions``.
    """
    dt = problem.dt if dt is None else float(dt)
    runs = []
    controllers: dict[int, Controller] = {}  # per distinct phases: which reach rows have relative degree 2
    memos: dict[int, dict] = {}  # per controller: its legs' bounds, shared by its runs (leg_bounds)
    controllers[id(schedule.phases)] = controller or Controller(
        problem.system, schedule.phases, problem.input_limits, problem.options, orders=orders
    )
    rows = controllers[id(schedule.phases)].row_descriptions()
    for i, (traj, rep) in enumerate(results):
        entry = {"index": i, **rep.to_dict(), "wall_time": json_float(traj.wall_time)}
        phases = plans[i].phases if plans is not None else schedule.phases
        if traj.switch is not None:  # the run changed candidate: the phases it followed
            phases = traj.switch.phases
            entry["branch_switch"] = traj.switch.to_dict()
        if id(phases) not in controllers:
            controllers[id(phases)] = Controller(
                problem.system, phases, problem.input_limits, problem.options, orders=orders
            )
        controller = controllers[id(phases)]
        memo = memos.setdefault(id(phases), {})
        entry["certified"] = [leg.to_dict() for leg in leg_bounds(controller, traj.x[0], memo=memo)]
        guarantees = reach_guarantees(
            controller.phases,
            traj.columns,
            problem.options,
            traj.control_times,
            traj.dt,
            predicted=controller.predicted_sets(),
            states=(traj.t, traj.x),
            certified=leg_bounds(controller, traj.x[0], phase_states(controller.phases, traj), memo=memo),
        )
        entry["guarantees"] = [g.to_dict() for g in guarantees]
        labels = [controller.plan(k).labels for k in range(len(controller.phases))]
        moving = progress_coordinates(controller.phases, traj.x.shape[1])
        entry["diagnosis"] = diagnose(traj, rep, labels, moving).to_dict()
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
            "semantics": "continuous"
            if problem.sampled is None
            else {
                "kind": "sampled",
                "sample_every": problem.sample_every,
                "synthesised": str(problem.sampled.formula),
                "steps": list(problem.sampled.steps),
            },
        },
        "schedule": schedule.to_dict(),
        "relative_degrees": [
            {
                "task": label,
                "degree": d.degree,
                "inputs": [problem.input_names[c] for c in d.inputs],
                "method": d.method,
                "conclusive": d.conclusive,
                "mixed": [problem.input_names[c] for c in d.mixed],
                "rows": rows.get(label, "CBF / PT-CLF rows on h (paper)"),
            }
            for label, d in relative_degrees(schedule.phases, problem.system)
        ],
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
    for i, (_traj, rep) in enumerate(results):
        x0 = "(" + ", ".join(f"{v:g}" for v in rep.x0) + ")"
        reach = []
        for k in keys:
            t = rep.reach_times.get(k)
            if t is None:
                reach.append("-")
            else:
                late = not t <= rep.deadlines[k] + 1e-9
                reach.append(_num(t) + ("!" if late else ""))
        rows.append(
            [
                str(i),
                x0,
                "yes" if rep.satisfied else "NO",
                _num(rep.robustness),
                *reach,
                _num(rep.max_input),
                str(rep.qp.failures),
                f"{rep.qp.median_us:.1f}",
            ]
        )
    widths = [max(len(r[j]) for r in [header] + rows) for j in range(len(header))]
    left = {1}  # x0 left-aligned

    def line(cells: list[str]) -> str:
        return "  ".join(
            c.ljust(w) if j in left else c.rjust(w) for j, (c, w) in enumerate(zip(cells, widths))
        ).rstrip()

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
    continuous = [rep.continuous_robustness for _, rep in results if rep.continuous_robustness is not None]
    if problem.sample_every is not None and continuous:
        summary += (
            f' at the instants k {problem.sample_every:g} s (spec.semantics = "sampled"); in continuous time '
            f"the least robustness is {min(continuous):.4g}"
        )
    out.append(summary)
    return "\n".join(out)


# --------------------------------------------------------------------------
# Trajectories
# --------------------------------------------------------------------------


def save_trajectories(path: str | Path, problem: Problem, results: Results) -> Path:
    """Write every run to an (uncompressed) ``.npz`` file.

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
    # uncompressed: zlib took longer than the rest of the report (doubles compress little; numpy.load reads both)
    np.savez(path, allow_pickle=True, **arrays)  # the default, named: no key of arrays can stand for it
    return path
