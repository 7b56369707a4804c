"""Robust satisfaction under bounded disturbances and under model mismatch (issue 13 items 2 and 5).

Two tables, both with and without the robust rows (``docs/robustness.md``):

* **disturbance**: ``stlqp.sweep.run_sweep`` on each example of ``EXAMPLES`` (rows of relative
  degree 1, and of relative degree 2 with the robust high-order rows of ``control.highorder``) with a ``[disturbance]`` table appended (the example's ``bound`` or ``--bound``,
  ``--kinds``, ``robust = true`` and ``false``): the share of runs that satisfy the formula, the
  runs that leave a kept set (safety exits), QP fallbacks, the least robustness;
* **mismatch**: the controller plans with the spec's model ``x' = f + g u`` (scenarios 2 and 3,
  the river's expression model), the plant is ``x' = f - c x + (1 + delta) g u`` (an actuator gain
  off by ``delta``, unmodelled damping ``c``), stepped on the batch path; the robust rows take the
  mismatch as a disturbance, ``|w_i| = |delta (g u)_i - c x_i| <= |delta| max_i sum_j |g_ij| u_max_j
  + c x_max`` (``g`` constant, ``x_max`` of ``MISMATCH`` bounds ``|x_i|`` over the sets a run visits;
  the bound is stated with each row).

Not a timing benchmark: it counts. Run (the numbers in docs/robustness.md, one worker, ``--dt``
the control period of every example whose own is finer):
``python benchmarks/bench_disturbance.py --only disturbance --kinds adversarial --samples 1000
--nominal-samples 150 --dt 0.02 --examples scenario2,wall``;
``python benchmarks/bench_disturbance.py --only mismatch --samples 100 --dt 0.02``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from stlqp.io.spec import load_spec
from stlqp.models.dynamics import ControlAffine
from stlqp.pipeline import build
from stlqp.sim.batch import simulate_batch
from stlqp.sweep import run_sweep, sample_initial_states
from stlqp.sweep_chunk import safety_exit

ROOT = Path(__file__).resolve().parents[1]

#: The largest start speed per component of the examples of relative degree 2 (sampled starts nearly at rest).
V = 0.05
#: The spec's starts of team_5_di (a circle of radius 4).
_CIRCLE5 = ((4.0, 0.0), (1.236, 3.804), (-3.236, 2.351), (-3.236, -2.351), (1.236, -3.804))


def _team_di_box(positions, half: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """A box of half-width ``half`` around each robot's position, velocities within ``V`` (states ``x, y, vx, vy``)."""
    lower = [v for x, y in positions for v in (x - half, y - half, -V, -V)]
    upper = [v for x, y in positions for v in (x + half, y + half, V, V)]
    return tuple(lower), tuple(upper)


def _team_box(count: int, half: float, radius: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """A box of half-width ``half`` around ``count`` robots evenly on a circle (single integrators)."""
    centres = [(radius * np.cos(2 * np.pi * k / count), radius * np.sin(2 * np.pi * k / count)) for k in range(count)]
    lower = [v for x, y in centres for v in (x - half, y - half)]
    upper = [v for x, y in centres for v in (x + half, y + half)]
    return tuple(lower), tuple(upper)


#: Per example: the sampling of the starts (region, box) as ``stlqp sweep`` takes them, and the
#: disturbance bound of its row (0.5, or less where the input box cannot cancel ``|dh/dx|_1 w_max``
#: and the rows of a reach would need more than the inputs: docs/robustness.md says which).
EXAMPLES = {
    "scenario1": {"region": "S2", "box": ((-9.0, -0.9), (9.0, 0.9)), "bound": 0.5},
    # scenario 1 with |u| <= 20 at dt = 0.02 and the inter-sample margin (nonlinear model, with w_max in its travel)
    "scenario1_sampled": {"region": "S2", "box": ((-9.0, -0.9), (9.0, 0.9)), "bound": 0.5},
    "scenario2": {"region": "S1", "box": ((-10.0, -15.0), (30.0, 25.0)), "bound": 0.5},
    "scenario3": {"region": "Ss", "box": ((-2.0, -2.0), (2.0, 2.0)), "bound": 0.5},
    "wall": {"region": "safe", "box": ((-5.0, -3.0), (-1.0, 3.0)), "bound": 0.5},
    "safety_filter": {"region": None, "box": ((-1.0, -1.0), (1.0, 1.0)), "bound": 0.5},
    "patrol": {"region": "arena", "box": ((-2.5, -1.5), (2.5, 1.5)), "bound": 0.5},
    "corridor": {"region": "hall", "box": ((-4.5, -0.6), (-3.0, 0.6)), "bound": 0.5},
    "river": {"region": "channel", "box": ((-2.5, -2.8), (2.5, -1.0)), "bound": 0.5},
    "unicycle": {"region": "free", "box": ((-0.2, -0.6, -3.0), (0.6, 1.1, 3.0)), "bound": 0.5},
    "visit3d": {"region": "safe", "box": ((-0.6, -0.7, -0.2), (0.3, 0.6, 1.1)), "bound": 0.5},
    "stlpy_reach_avoid": {"region": None, "box": ((0.5, 0.5), (2.5, 2.5)), "bound": 0.25},
    "stlpy_either_or": {"region": None, "box": ((2.0, 2.0), (3.0, 3.0)), "bound": 0.25},
    "team_2_headon": {"region": None, "box": ((-3.3, -0.3, 2.7, -0.3), (-2.7, 0.3, 3.3, 0.3)), "bound": 0.5},
    "sampled_arena": {"region": "arena", "box": ((-0.7, -0.7), (0.7, 0.7)), "bound": 0.5},
    "team_5_circle": {"region": None, "box": _team_box(5, 0.2, 4.0), "bound": 0.5},
    "team_10_circle": {"region": None, "box": _team_box(10, 0.2, 5.0), "bound": 0.5},
    "stlpy_narrow_passage": {"region": None, "box": ((2.0, 3.0), (3.0, 3.6)), "bound": 0.25},
    # relative degree 2 (positions of a double integrator, an arm's angle, a unicycle's axle): robust
    # high-order rows (control.highorder.robust_composite); starts nearly at rest (|v_i| <= V) near the spec's own;
    # the bound the largest of 0.25, 0.1, 0.05 whose robust rows did not fall back in probes of 2 runs (a thin
    # target's two facets need lam2 (width - 2 sigma1 / lam1) >= 2 |dpsi1/dx|_1 w_max: docs/robustness.md)
    "pendulum_arm": {"region": None, "box": ((-0.5, -0.05), (0.5, 0.05)), "bound": 0.05},
    "quadrotor_di": {"region": None, "box": ((0.0, -0.5, 0.3, -V, -V, -V), (0.5, 0.5, 1.0, V, V, V)), "bound": 0.1},
    "reach_avoid_di": {"region": None, "box": ((-0.5, -0.5, -V, -V), (0.5, 0.5, V, V)), "bound": 0.1},
    "sliding_mass": {"region": None, "box": ((-0.5, -0.5, -V, -V), (0.5, 0.5, V, V)), "bound": 0.1},
    "speed_limit_di": {"region": None, "box": ((-0.5, -0.5, -V, -V), (0.5, 0.5, V, V)), "bound": 0.25},
    "team_2_di": {"region": None, "box": _team_di_box(((3.0, 0.0), (-3.0, 0.0)), 0.3), "bound": 0.1},
    "team_5_di": {"region": None, "box": _team_di_box(_CIRCLE5, 0.2), "bound": 0.1},
    "unicycle_axle": {"region": None, "box": ((-0.2, -0.2, -0.5), (0.2, 0.2, 0.5)), "bound": 0.25},
}

#: Per example of the mismatch table: the sampling (as above) and ``x_max``, a bound of ``|x_i|`` over
#: every state a run visits (the kept set, the targets, the sampling box) for the damping ``c x``.
MISMATCH = {
    "scenario2": {"x_max": 30.0},
    "scenario3": {"x_max": 2.0},
    "river": {"x_max": 3.5},
}


#: Integration substeps per control period of the runs with ``--intersample`` (the state between samples).
INTERSAMPLE_SUBSTEPS = 20


def _disturbed_spec(source: Path, folder: Path, bound: float, kind: str, robust: bool, margin: bool = False) -> Path:
    """The example with a ``[disturbance]`` table; ``margin``: also ``controller.intersample = true`` (the
    inter-sample margin for the run's period) and ``INTERSAMPLE_SUBSTEPS`` substeps (the spec has both tables)."""
    text = source.read_text()
    if margin:
        text = text.replace("\n[controller]\n", "\n[controller]\nintersample = true\n", 1)
        text = text.replace("\n[simulation]\n", f"\n[simulation]\nsubsteps = {INTERSAMPLE_SUBSTEPS}\n", 1)
    text += f'\n[disturbance]\nbound = {bound!r}\nkind = "{kind}"\nrobust = {str(robust).lower()}\n'
    path = folder / f"{source.stem}-{kind}-{'robust' if robust else 'nominal'}{'-margin' if margin else ''}.toml"
    path.write_text(text)
    return path


def _period(spec: Path, dt: float | None) -> float | None:
    """The control period of a run: ``dt``, or the spec's own when that is coarser (or ``dt`` is ``None``)."""
    return None if dt is None or load_spec(spec).dt >= dt else dt


def kept_from_zero(spec: Path, records: Path, step: float | None) -> int:
    """How many of the sweep's flagged runs (``safety_exit``) left a set kept from ``t = 0``.

    The sweep's safety exits also count the conjuncts ``G[a,b] NAME`` with ``a > 0`` that keep a target
    after its deadline, which a run that misses the target leaves; the flagged starts are re-simulated
    (``stlqp.pipeline.run``, the spec's disturbance) and a run counts when a conjunct ``G[0,b] NAME`` (or
    ``!NAME``: an obstacle's outside, a separation, a speed limit) has negative robustness.
    """
    from stlqp.logic.stl import Always, Not, Predicate, conjuncts
    from stlqp.pipeline import run

    flagged = [json.loads(line) for line in records.read_text().splitlines() if line.strip()]
    starts = [tuple(r["x0"]) for r in flagged if r.get("safety_exit")]
    if not starts:
        return 0
    problem = load_spec(spec)
    parts = conjuncts(problem.formula)

    def from_zero(part) -> bool:
        child = part.child if isinstance(part, Always) else None
        kept = isinstance(child, Predicate) or (isinstance(child, Not) and isinstance(child.child, Predicate))
        return kept and part.interval.start == 0.0

    count = 0
    for _, report in run(problem, starts, dt=step):
        count += any(from_zero(part) and c.robustness < 0 for part, c in zip(parts, report.conjuncts))
    return count


def disturbance_table(
    names: list[str],
    samples: tuple[int, int],
    bound: float | None,
    kinds: list[str],
    workers: int,
    dt: float | None,
    kept: bool = False,
    seed: int = 0,
    margin: bool = False,
) -> None:
    """One row per example, kind and robust/nominal rows: ``samples = (robust runs, nominal runs)``.

    ``kept``: also the column of ``kept_from_zero`` (re-simulates the flagged runs). ``seed`` draws the starts
    (another seed: other starts, so that a long measurement can run in parts).
    ``margin``: the runs with the inter-sample margin (``_disturbed_spec``).
    """
    print(f"## disturbance, box norm; {samples[0]} runs with the robust rows, {samples[1]} without; dt {dt or 'spec'}")
    extra = " left a set kept from t = 0 |" if kept else ""
    print(
        "| example | w_max | dt | kind | robust rows | satisfied | safety exits |"
        + extra
        + " QP fallback steps (runs) "
        "| least robustness | wall s |"
    )
    print("| --- | ---: | ---: | --- | --- | ---: | ---: |" + (" ---: |" if kept else "") + " ---: | ---: | ---: |")
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            sampling = EXAMPLES[name]
            w_max = sampling["bound"] if bound is None else bound
            source = ROOT / "examples" / f"{name}.toml"
            step = _period(source, dt)
            for kind in kinds:
                for robust, n in zip((True, False), samples):
                    if n < 1:
                        continue
                    spec = _disturbed_spec(source, Path(tmp), w_max, kind, robust, margin)
                    start = time.perf_counter()
                    out = Path(tmp) / f"{spec.stem}-records"
                    report = run_sweep(
                        spec,
                        n,
                        region=sampling["region"],
                        box=sampling["box"],
                        workers=workers,
                        seed=seed,
                        dt=step,
                        out=out if kept else None,
                    )
                    column = f" {kept_from_zero(spec, out / 'sweep-records.jsonl', step)} |" if kept else ""
                    print(
                        f"| {name} | {w_max:g} | {step or load_spec(source).dt:g} | {kind} | {'yes' if robust else 'no'} "
                        f"| {report.satisfied}/{report.samples} | {report.safety_exits} |{column}"
                        f" {report.qp_failures} ({report.runs_with_failures}) "
                        f"| {report.robustness_quantiles['min']:+.4f} | {time.perf_counter() - start:.0f} |",
                        flush=True,
                    )


def _mismatched_plant(system: ControlAffine, delta: float, c: float) -> ControlAffine:
    """The plant ``x' = f(x) - c x + (1 + delta) g(x) u`` of the model ``x' = f(x) + g(x) u`` (module docstring)."""
    n, m = system.state_dim, system.input_dim
    linear = None
    if system.linear is not None:
        A, B = system.linear
        linear = (np.asarray(A) - c * np.eye(n), (1 + delta) * np.asarray(B))
    return ControlAffine(
        lambda x: system.drift(x) - c * np.asarray(x, dtype=float),
        lambda x: (1 + delta) * system.input_matrix(x),
        n,
        m,
        name=f"{system.name}, gain {1 + delta:g}, damping {c:g}",
        vectorized=True,
        linear=linear,
    )


def _box_limits(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``max |u_j|`` over an input box ``A u <= b`` (rows ``+-e_j``); raises for another polytope."""
    m = A.shape[1]
    u_max = np.zeros(m)
    for row, bound in zip(A, b):
        j = int(np.argmax(np.abs(row)))
        if np.count_nonzero(row) != 1 or abs(row[j]) != 1.0:
            raise ValueError("the mismatch bound is written for an input box")
        u_max[j] = max(u_max[j], abs(bound))
    return u_max


def mismatch_table(names: list[str], samples: int, cases: list[tuple[float, float]], dt: float | None) -> None:
    """One row per example, case ``(delta, c)`` and robust/nominal rows, ``samples`` starts each."""
    print(f"## model mismatch: plant x' = f - c x + (1 + delta) g u, model x' = f + g u; {samples} starts per row")
    print(
        "| example | delta | c | w_max (bound of the mismatch) | robust rows | satisfied | safety exits "
        "| QP fallback steps (runs) |"
    )
    print("| --- | ---: | ---: | ---: | --- | ---: | ---: | ---: |")
    for name in names:
        problem = load_spec(ROOT / "examples" / f"{name}.toml")
        step = problem.dt if dt is None else max(dt, problem.dt)
        sampling = EXAMPLES[name]
        region = problem.sets[sampling["region"]] if sampling["region"] else None
        box = tuple(np.asarray(b, dtype=float) for b in sampling["box"])
        X0 = sample_initial_states(samples, np.random.default_rng(0), dim=problem.state_dim, region=region, box=box)
        # |(g u)_i| <= sum_j |g_ij| |u_j|: g is constant in these examples (checked at the starts)
        G = np.abs(problem.system.input_matrix(X0))
        if not np.allclose(G, G[0]):
            raise ValueError(f"{name}: the mismatch bound is written for a constant g")
        u_max = _box_limits(problem.input_limits.A, problem.input_limits.b)
        gu_max = float(np.max(G[0] @ u_max))
        x_max = MISMATCH[name]["x_max"]
        for delta, c in cases:
            plant = _mismatched_plant(problem.system, delta, c)
            w_max = abs(delta) * gu_max + c * x_max
            for robust in (False, True):
                options = replace(problem.options, disturbance_bound=w_max if robust else 0.0)
                p = replace(problem, options=options)
                controller, schedule = build(p, initial_states=[tuple(x) for x in X0])
                trajs = simulate_batch(controller, plant, X0, p.t_final, step, substeps=p.substeps)
                reports = [p.verify_run(t, schedule) for t in trajs]
                satisfied = sum(r.satisfied for r in reports)
                exits = sum(safety_exit(p.formula, r) for r in reports)
                stats = [t.qp_stats() for t in trajs]
                fallbacks = sum(s.failures for s in stats)
                print(
                    f"| {name} | {delta:+.2f} | {c:g} | {w_max:.3g} | {'yes' if robust else 'no'} "
                    f"| {satisfied}/{samples} | {exits} | {fallbacks} ({sum(s.failures > 0 for s in stats)}) |",
                    flush=True,
                )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=100, help="runs per row with the robust rows")
    parser.add_argument("--nominal-samples", type=int, help="runs per row without them (default: --samples)")
    parser.add_argument("--bound", type=float, help="w_max of every example (default: each example's, EXAMPLES)")
    parser.add_argument("--kinds", default="adversarial,constant,uniform")
    parser.add_argument("--examples", default=",".join(EXAMPLES))
    parser.add_argument("--mismatch-examples", default=",".join(MISMATCH))
    parser.add_argument("--dt", type=float, help="control period (a spec's own when coarser; default: the spec's)")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--only", choices=("disturbance", "mismatch"))
    parser.add_argument("--seed", type=int, default=0, help="seed of the sampled starts (other seeds, other starts)")
    parser.add_argument(
        "--intersample",
        action="store_true",
        help=f"controller.intersample = true and {INTERSAMPLE_SUBSTEPS} substeps per period",
    )
    parser.add_argument(
        "--kept-from-zero",
        action="store_true",
        help="also count the flagged runs that left a set kept from t = 0 (re-simulated)",
    )
    args = parser.parse_args()
    nominal = args.samples if args.nominal_samples is None else args.nominal_samples
    if args.only != "mismatch":
        disturbance_table(
            args.examples.split(","),
            (args.samples, nominal),
            args.bound,
            args.kinds.split(","),
            args.workers,
            args.dt,
            args.kept_from_zero,
            args.seed,
            args.intersample,
        )
    if args.only != "disturbance":
        cases = [(-0.3, 0.0), (0.3, 0.0), (0.0, 0.1), (0.0, 0.3), (-0.3, 0.1), (0.3, 0.1)]
        mismatch_table(args.mismatch_examples.split(","), args.samples, cases, args.dt)


if __name__ == "__main__":
    main()
