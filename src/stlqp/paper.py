"""Reproduction of the paper's simulation scenarios, with a table of its claims.

Problem solved
--------------
Garg and Panagou (CDC 2019), Section V, shows three scenarios as figures and
a few sentences of claims. This module re-runs each scenario, draws the
figures the paper shows, and checks every claim numerically, marking it
verified or not, for the paper's QP as written (``formulation = "paper"``)
and for stlqp's sound default. The details the paper leaves out are chosen
as recorded in ``docs/method.md`` and ``NOTES.md`` (items 7-9).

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
from .dynamics import paper_scenario1
from .plot import SetStyle, TaskLine, overview_figure, run_colour, save
from .sets import Ball, Ellipse
from .simulate import Trajectory, simulate

__all__ = ["Claim", "ScenarioResult", "scenario1", "run_scenarios", "format_claims"]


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
    system = paper_scenario1()
    s1, s2 = Ball([0.0, 0.0], 1.0), Ellipse([0.0, 0.0], [9.0, 0.9])
    deadline = 10.0
    runs: dict[str, list[Trajectory]] = {}
    rows: list[dict] = []
    for formulation in ("sound", "paper"):
        options = ControllerOptions(mu=5.0, gains="tight" if formulation == "sound" else "paper", formulation=formulation)
        controller = Controller(system, reach_and_stay(s1.tightened(margin), deadline, safe=s2, label="S1"), options=options)
        runs[formulation] = []
        for x0 in SCENARIO1_STARTS:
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
    path.write_text(json.dumps(_jsonable(asdict(result)), indent=2))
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


def _jsonable(obj):
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return "inf" if obj > 0 else "-inf" if obj < 0 else "nan"
    if isinstance(obj, (np.floating, np.integer)):
        return _jsonable(obj.item())
    return obj


SCENARIOS: dict[str, Callable[..., ScenarioResult]] = {"1": scenario1}


def run_scenarios(which: str, out_dir: str | Path) -> list[ScenarioResult]:
    """Run scenario ``which`` (``"1"``, ``"2"``, ``"3"`` or ``"all"``) into ``out_dir``."""
    names = sorted(SCENARIOS) if which == "all" else [which]
    unknown = [n for n in names if n not in SCENARIOS]
    if unknown:
        raise ValueError(f"unknown scenario {unknown[0]!r}; available: {', '.join(sorted(SCENARIOS))} or all")
    return [SCENARIOS[n](Path(out_dir)) for n in names]


def format_claims(results: list[ScenarioResult]) -> str:
    """The table of claims, one line each, marked verified or NOT verified."""
    lines = [f"{'scenario':<9} {'formulation':<12} {'verdict':<13} claim (measured)"]
    for res in results:
        for c in res.claims:
            verdict = "verified" if c.verified else "NOT verified"
            lines.append(f"{c.scenario:<9} {c.formulation:<12} {verdict:<13} {c.text} ({c.measured})")
    return "\n".join(lines)
