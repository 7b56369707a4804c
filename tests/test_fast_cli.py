"""The fast command line (issue 14, item 4): what made it fast, each part checked against its direct definition.

* ``stlqp check`` and ``stlqp run`` of a spec without expressions import
  neither SymPy nor SciPy's optimiser, linear algebra or image filters;
* the verifier's sliding minimum/maximum equals the direct definition;
* a nilpotent zero-order-hold exponential is the finite series (equal to SciPy's ``expm``);
* a box polytope's emptiness and bounding box are read from its rows, without a linear program;
* the diagnosis's stall search and the solver statistics equal their step-by-step definitions;
* ``stlqp run`` steps many starts together on the batch path, with the loop's report.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from stlqp.cli import main
from stlqp.control.batch import BatchSteps
from stlqp.control.qp import InputPolytope
from stlqp.core.bounds import axis_bounds
from stlqp.data.runs import StepInfo, StepLog, Trajectory, step_stats
from stlqp.io.report import report_dict
from stlqp.io.spec import load_spec
from stlqp.logic import diagnosis
from stlqp.logic.stl_semantics import _sliding
from stlqp.pipeline import build, run
from stlqp.sets.nonsmooth import polytope_bounding_box
from stlqp.sim.integrate import _nilpotent_exp
from stlqp.sim.runs import BATCH_MIN_STATES

ROOT = Path(__file__).resolve().parents[1]

#: A spec without expressions (a single integrator, an input box, balls) and enough starts for the batch path.
MANY = """
name = "many starts"
[system]
model = "single_integrator"
state = ["x", "y"]
input = ["ux", "uy"]
[input_limits]
box = [[-3, 3], [-3, 3]]
[sets.arena]
ball = {{ center = [0, 0], radius = 4 }}
[sets.goal]
ball = {{ center = [2, 1], radius = 0.6 }}
[spec]
formula = "G[0,2.5] arena & F[0,2] goal"
[controller]
dt = 0.01
[simulation]
t_final = 2.5
x0 = {starts}
"""


def many_starts(tmp_path: Path, count: int) -> Path:
    rng = np.random.default_rng(7)
    starts = [[round(float(a), 3), round(float(b), 3)] for a, b in rng.uniform(-2.5, 0.5, size=(count, 2))]
    path = tmp_path / "many.toml"
    path.write_text(textwrap.dedent(MANY.format(starts=json.dumps(starts))))
    return path


def test_check_and_run_import_no_heavy_module(tmp_path):
    # a spec without expressions needs neither SymPy (expressions) nor SciPy's optimiser (depth searches,
    # polytopes), linear algebra (expm of a nilpotent hold) or image filters (the verifier's windows)
    spec = many_starts(tmp_path, 2)
    code = textwrap.dedent(
        f"""
        import contextlib, io, sys
        from stlqp.cli import main
        with contextlib.redirect_stdout(io.StringIO()):
            main(["check", {str(spec)!r}])
            main(["run", {str(spec)!r}, "--no-plot", "--out", {str(tmp_path / "out")!r}])
        heavy = ("sympy", "scipy.optimize", "scipy.linalg", "scipy.ndimage", "matplotlib")
        print(sorted(name for name in heavy if name in sys.modules))
        """
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert done.stdout.strip() == "[]", done.stdout + done.stderr
    assert json.loads((tmp_path / "out" / "report.json").read_text())["satisfied"]


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(-1e3, 1e3) | st.sampled_from([math.inf, -math.inf]), min_size=1, max_size=40),
    st.integers(1, 50),
    st.booleans(),
)
def test_sliding_extremum_is_the_direct_definition(values, width, use_min):
    x = np.array(values)
    op, fill = (np.minimum, math.inf) if use_min else (np.maximum, -math.inf)
    direct = [op.reduce(np.append(x[i : i + width], fill)) for i in range(len(x))]
    assert np.array_equal(_sliding(x, width, op, fill), direct)


@settings(max_examples=50, deadline=None)
@given(st.integers(1, 7), st.integers(0, 2**32 - 1), st.floats(1e-4, 2.0))
def test_a_nilpotent_exponential_is_its_finite_series(dim, seed, scale):
    N = np.triu(np.random.default_rng(seed).normal(size=(dim, dim)), 1) * scale  # strictly triangular
    E = _nilpotent_exp(N)
    assert E is not None
    np.testing.assert_allclose(E, expm(N), rtol=1e-13, atol=1e-15)


def test_an_exponential_that_is_not_nilpotent_goes_to_scipy():
    assert _nilpotent_exp(np.array([[0.0, 1.0], [-1.0, 0.0]])) is None  # a rotation
    # nilpotent although not triangular: N^2 = 0 exactly
    N = np.array([[1.0, 1.0], [-1.0, -1.0]])
    np.testing.assert_array_equal(_nilpotent_exp(N), np.eye(2) + N)


def test_input_polytope_emptiness_without_a_linear_program():
    InputPolytope.box([1.0, 2.0], [3.0, 4.0])  # does not contain 0, not empty
    InputPolytope(np.array([[2.0, 0.0], [-3.0, 0.0]]), np.array([-2.0, 3.5]))  # -7/6 <= u_1 <= -1
    with pytest.raises(ValueError, match="is empty"):
        InputPolytope(np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([-1.0, 0.5]))  # u_1 <= -1 and u_1 >= -0.5
    with pytest.raises(ValueError, match="is empty"):  # not a box: the linear program decides
        InputPolytope(np.array([[1.0, 1.0], [-1.0, -1.0]]), np.array([-1.0, 0.0]))


def test_a_box_polytope_is_bounded_by_its_rows():
    A = np.array([[1.0, 0.0], [-2.0, 0.0], [0.0, 0.5], [0.0, -1.0], [1.0, 0.0]])
    b = np.array([3.0, 2.0, 1.0, 4.0, 5.0])  # -1 <= x <= 3 (x <= 5 is looser), -4 <= y <= 2
    lower, upper = polytope_bounding_box(A, b)
    assert lower.tolist() == [-1.0, -4.0] and upper.tolist() == [3.0, 2.0]
    assert axis_bounds(A[:3], b[:3])[0].tolist() == [-1.0, -math.inf]
    assert polytope_bounding_box(A[:3], b[:3]) is None  # y unbounded below
    assert polytope_bounding_box(np.array([[1.0], [-1.0]]), np.array([-1.0, 0.0])) is None  # empty
    assert axis_bounds(np.array([[1.0, 1.0]]), np.array([1.0])) is None  # not a box: left to the linear program


def _stall_step_by_step(traj, labels):
    """The stall search written as its definition (``stlqp.logic.diagnosis``'s module docstring), step by step."""
    times = np.asarray(traj.control_times, dtype=float)
    if times.size < 2:
        return None, ()
    states = traj.x[np.minimum(np.searchsorted(traj.t, times), len(traj.t) - 1)]
    speed = []
    for k in range(1, len(times)):  # the step's speed, or the displacement over STALL_WINDOW when smaller
        j = next(i for i in range(k + 1) if times[i] >= times[k] - diagnosis.STALL_WINDOW - 1e-12)
        step = float(np.linalg.norm(states[k] - states[k - 1])) / traj.dt
        span = times[k] - times[j]
        speed.append(min(step, float(np.linalg.norm(states[k] - states[j])) / span) if span > 0 else step)
    top = np.maximum.accumulate(speed)
    start = None
    for k, info in enumerate(traj.steps[: len(speed)]):
        pending = info.phase >= 0 and info.slack.size > 0 and info.status != "optimal"  # a reach row relaxed
        n_keep = len(info.multipliers) - info.slack.size
        barrier = bool(np.any(np.asarray(info.multipliers[:n_keep]) > 1e-9))
        if speed[k] < max(diagnosis.STALL_SHARE * top[k], diagnosis.STALL_SPEED) and pending and barrier:
            start = times[k] if start is None else start
            if times[k] - start >= diagnosis.STALL_TIME:
                active = np.flatnonzero(np.asarray(info.multipliers[:n_keep]) > 1e-9)
                names = ()
                if labels is not None and 0 <= info.phase < len(labels):
                    names = tuple(dict.fromkeys(labels[info.phase][int(i)] for i in active))
                return float(start), names
        else:
            start = None
    return None, ()


@st.composite
def runs_with_stops(draw):
    """A run that moves and stops in stretches, with steps of random phases, slacks and multipliers."""
    count = draw(st.integers(2, 120))
    dt = 0.05
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    moving = rng.random(count) < draw(st.floats(0.0, 1.0))
    velocity = np.where(moving[:, None], rng.normal(0.0, 1.0, (count, 2)), rng.normal(0.0, 1e-4, (count, 2)))
    samples = np.vstack([np.zeros(2), np.cumsum(velocity * dt, axis=0)])[:count]
    substeps = 2
    t = dt / substeps * np.arange((count - 1) * substeps + 1)
    x = np.repeat(samples, substeps, axis=0)[: len(t)]
    steps = []
    for _ in range(draw(st.integers(count - 1, count))):  # as many steps as instants, or one fewer
        n_reach, n_keep = int(rng.integers(0, 3)), int(rng.integers(0, 3))
        multipliers = np.where(rng.random(n_keep + n_reach) < 0.5, 0.0, rng.random(n_keep + n_reach))
        slack = np.abs(rng.normal(0.0, 0.1, n_reach)) * (rng.random(n_reach) < 0.3)
        phase = int(rng.integers(-1, 2))
        status = str(rng.choice(["optimal", "relaxed", "fallback"]))
        steps.append(StepInfo(phase, status, "optimal", slack, slack, multipliers, (), float(rng.random())))
    labels = [["keep a", "keep b", "reach c", "reach d"]] * 2
    traj = Trajectory(t, x, np.zeros_like(x), dt * np.arange(count), tuple(steps), dt, 0.0)
    return traj, labels


@settings(max_examples=150, deadline=None)
@given(runs_with_stops(), st.booleans())
def test_the_stall_search_is_its_step_by_step_definition(case, named):
    traj, labels = case
    labels = labels if named else None
    assert diagnosis._stall(traj, labels) == _stall_step_by_step(traj, labels)


@settings(max_examples=100, deadline=None)
@given(runs_with_stops())
def test_the_largest_slack_is_the_largest_of_the_steps(case):
    traj, _ = case
    slacks = [float(s.slack.max()) for s in traj.steps if s.slack.size]
    assert step_stats(traj.steps).max_slack == (max(slacks) if slacks else 0.0)


def _stats_step_by_step(steps) -> tuple:
    """``step_stats``'s definitions, one step at a time (the reference of the columnar version)."""
    steps = list(steps)
    solved = [s for s in steps if s.phase >= 0 and s.solver_status != "no task rows"]
    times = np.array([s.solve_time for s in solved]) * 1e6
    slacks = [float(s.slack.max()) for s in steps if s.slack.size]
    conflicts: list[str] = []
    for s in steps:
        conflicts.extend(c for c in s.conflicting if c not in conflicts)
    return (
        int(times.size),
        sum(1 for s in steps if s.status == "fallback"),
        sum(1 for s in steps if s.status == "relaxed"),
        float(np.median(times)) if times.size else 0.0,
        float(times.max()) if times.size else 0.0,
        max(slacks) if slacks else 0.0,
        tuple(conflicts),
        sum(s.pruned for s in steps),
    )


def _random_steps(seed: int, count: int) -> list[StepInfo]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        phase = int(rng.integers(-1, 3))
        n_reach = 0 if phase < 0 else phase % 2 + 1  # one length per phase, as the controller's
        status = str(rng.choice(["optimal", "relaxed", "fallback"]))
        slack = np.abs(rng.normal(0.0, 0.1, n_reach)) * (rng.random(n_reach) < 0.4)
        conflicting = tuple(rng.choice(["a", "b", "c"], int(rng.integers(0, 3)))) if status == "fallback" else ()
        solver = str(rng.choice(["optimal", "no task rows", "infeasible"]))
        multipliers = rng.random(int(rng.integers(0, 4)))
        out.append(
            StepInfo(
                phase,
                status,
                solver,
                slack,
                slack + 1.0,
                multipliers,
                conflicting,
                float(rng.random()),
                int(rng.integers(0, 5)),
            )
        )
    return out


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 60))
def test_a_step_log_is_the_sequence_of_its_steps_and_its_statistics_their_definitions(seed, count):
    steps = _random_steps(seed, count)
    log = StepLog.from_steps(steps)
    assert len(log) == count
    assert list(log) == steps and all(type(s) is StepInfo for s in log)  # equal fields, arrays by identity
    assert [log[k] for k in range(count)] == steps
    assert list(log[2:7]) == steps[2:7]
    assert list(log[:3] + StepLog.from_steps(steps[3:])) == steps
    assert StepLog.from_steps(log) is log
    stats = step_stats(log)
    assert (
        stats.solves,
        stats.failures,
        stats.relaxed,
        stats.median_us,
        stats.max_us,
        stats.max_slack,
        stats.conflicts,
        stats.pruned_rows,
    ) == _stats_step_by_step(steps)


def test_a_closed_loop_keeps_no_step_objects_for_the_garbage_collector(tmp_path):
    """The steps of a run are kept as columns: no StepInfo survives the loop (each would be one more object
    for every full collection to scan), and each entry read back equals what the controller returned."""
    import gc

    from stlqp.control.controller import Controller
    from stlqp.sim.simulate import simulate

    problem = load_spec(Path(__file__).resolve().parent.parent / "examples" / "scenario2.toml")
    _, schedule = build(problem)
    controller = Controller(problem.system, schedule.phases, problem.input_limits, problem.options)
    gc.collect()
    before = sum(type(o) is StepInfo for o in gc.get_objects())  # constants, other tests' leftovers
    traj = simulate(controller, problem.system, problem.x0[0], 6.0, problem.dt, substeps=problem.substeps)
    gc.collect()
    assert sum(type(o) is StepInfo for o in gc.get_objects()) <= before  # not one per step (6,000)
    assert isinstance(traj.steps, StepLog) and len(traj.steps) == len(traj.control_times)
    replay = Controller(problem.system, schedule.phases, problem.input_limits, problem.options)
    states = traj.x[:: problem.substeps]
    for k, logged in enumerate(traj.steps):
        _, info = replay.step(float(traj.control_times[k]), states[k])
        assert type(logged) is StepInfo
        for a, b in zip(logged._replace(solve_time=0.0), info._replace(solve_time=0.0)):
            assert np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b
    assert step_stats(traj.steps) == traj.qp_stats()


def _verdicts(report: dict) -> list[tuple]:
    """What a run's verification says, without its timings."""
    return [
        (
            r["x0"],
            r["satisfied"],
            [(c["text"], c["satisfied"]) for c in r["conjuncts"]],
            r["reach_times"],
            r["qp"]["failures"],
            r["diagnosis"]["text"],
        )
        for r in report["runs"]
    ]


def test_run_steps_many_starts_together_with_the_loops_report(tmp_path, capsys):
    spec = many_starts(tmp_path, BATCH_MIN_STATES)
    problem = load_spec(spec)
    together = run(problem)
    alone = run(problem, batch=False)
    assert all(isinstance(traj.steps, BatchSteps) for traj, _ in together)  # the batch path was taken
    assert not any(isinstance(traj.steps, BatchSteps) for traj, _ in alone)
    for (a, ra), (b, rb) in zip(together, alone):
        np.testing.assert_allclose(a.x, b.x, atol=1e-9)
        assert ra.satisfied == rb.satisfied
        assert ra.robustness == pytest.approx(rb.robustness, abs=1e-9)
    _, schedule = build(problem)
    loop_report = report_dict(problem, schedule, alone)
    assert main(["run", str(spec), "--no-plot", "--json", "--out", str(tmp_path / "out")]) == 0
    cli_report = json.loads(capsys.readouterr().out)
    assert _verdicts(cli_report) == _verdicts(loop_report)
    for a, b in zip(cli_report["runs"], loop_report["runs"]):  # the batch path agrees to rounding
        assert a["robustness"] == pytest.approx(b["robustness"], abs=1e-9)
        for ca, cb in zip(a["conjuncts"], b["conjuncts"]):
            assert ca["robustness"] == pytest.approx(cb["robustness"], abs=1e-9)
