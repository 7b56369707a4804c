"""stlpy's benchmark formulas as stlqp specs (examples/stlpy_*.toml, benchmarks/bench_stlpy.py).

Each example is stlpy's formula over stlpy's boxes (one step of stlpy = 1 s) for a single
integrator: planned, satisfied from stlpy's start with positive robustness (every start:
tests/test_spec.py), and never inside an obstacle, also between the control instants. The
``*_di`` examples are six of them for a double integrator (relative degree 2, the velocity kept
in a box), satisfied from their first start (stlpy's, except for EitherOr, whose goal from stlpy's
start is reached late around the obstacle's corner). The benchmark's specs (those stlqp does
not meet yet included) parse, and their stlpy form has the structure of stlpy's formulas.
"""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import numpy as np
import pytest

from stlqp.io.spec import load_spec
from stlqp.pipeline import build, run

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = sorted((ROOT / "examples").glob("stlpy_*.toml"))

#: ``G[a,b] !NAME`` and ``G[a,b] (!A & !B ...)``: the obstacles a formula must never touch.
OBSTACLES = re.compile(r"!(\w+)\b(?!\s*U\[)")  # a set kept out of, not the held side of an until (a door)


def _bench():
    spec = importlib.util.spec_from_file_location("bench_stlpy", ROOT / "benchmarks" / "bench_stlpy.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_examples_are_there():
    names = {p.stem for p in EXAMPLES}
    assert {
        "stlpy_reach_avoid",
        "stlpy_either_or",
        "stlpy_narrow_passage",
        "stlpy_multitarget",
        "stlpy_random_multitarget",
        "stlpy_door_puzzle",
        "stlpy_reach_avoid_di",
        "stlpy_either_or_di",
        "stlpy_narrow_passage_di",
        "stlpy_random_multitarget_di",
        "stlpy_multitarget_di",
        "stlpy_door_puzzle_di",
    } <= names


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
def test_stlpy_example_is_satisfied_and_never_touches_an_obstacle(path):
    problem = load_spec(path)
    _, schedule = build(problem)
    assert schedule.passed, schedule.failed_checks
    assert len(problem.x0) >= 3
    # stlpy's own start (the first); tests/test_spec.py runs every start at dt = 0.01
    results = run(problem, x0s=problem.x0[:1], dt=0.02, schedule=schedule)
    obstacles = set(OBSTACLES.findall(problem.formula_text))
    assert obstacles or problem.sample_every is not None  # SteppingStones: stones at the instants, no obstacle
    for traj, rep in results:
        assert rep.satisfied and rep.robustness > 0, (path.stem, rep.x0, rep.conjuncts)
        assert rep.qp.failures == 0
        assert rep.input_violation <= 1e-9
        for name in obstacles:  # h <= 0 inside: never inside, at every substep
            assert np.min(problem.sets[name].value(traj.x)) >= 0.0, (path.stem, rep.x0, name)


def test_benchmark_specs_parse_and_keep_stlpys_structure():
    bench = _bench()
    assert list(bench.BENCHMARKS) == [
        "ReachAvoid",
        "EitherOr",
        "NarrowPassage",
        "MultiTarget",
        "RandomMultitarget",
        "DoorPuzzle",
        "SteppingStones",
    ]
    heads, jobs = {}, {}
    for name in bench.BENCHMARKS:  # each spec read once: the reader runs the planner
        job = jobs[name] = bench.stlpy_job(name, 1.0)
        assert len(job["x0"]) >= 3
        assert job["tree"][0] == "and"
        heads[name] = sorted(part[0] for part in job["tree"][1:])
        for lo_hi in job["boxes"].values():  # stlpy's rectangles (xmin, xmax, ymin, ymax)
            assert lo_hi[0] < lo_hi[1] and lo_hi[2] < lo_hi[3]
    assert heads["ReachAvoid"] == ["F", "G"]
    assert heads["EitherOr"] == ["F", "F", "G"]
    assert heads["MultiTarget"] == ["F"] * 5 + ["G"]
    assert heads["RandomMultitarget"] == ["F"] * 3 + ["G"]
    assert heads["DoorPuzzle"] == ["F", "G", "U", "U"]
    assert heads["SteppingStones"] == ["F", "G"]
    # the regions are the draws of stlpy's RandomMultitarget and SteppingStones at their seeds
    np.testing.assert_allclose(_boxes(jobs["MultiTarget"]), _draws(0, [2] + [1] * 10), atol=1e-4)
    np.testing.assert_allclose(_boxes(jobs["RandomMultitarget"]), _draws(1, [2] * 3 + [1] * 6), atol=1e-4)
    np.testing.assert_allclose(_boxes(jobs["SteppingStones"]), _draws(1, [1] * 15), atol=1e-4)


def _draws(seed: int, sizes: list[int]) -> list[list[float]]:
    """Rectangles as stlpy draws them: lower corner uniform in [0, 9]^2, in order."""
    np.random.seed(seed)
    out = []
    for size in sizes:
        x, y = np.random.uniform(0, 9), np.random.uniform(0, 9)
        out.append([x, x + size, y, y + size])
    return out


def _boxes(job: dict) -> list[list[float]]:
    """The boxes of a benchmark in stlpy's order: obstacles O1.., then targets T1a, T1b, .. or S1.."""
    boxes = job["boxes"]

    def key(n: str) -> tuple:
        return (n[0] != "O", int(re.sub(r"\D", "", n)), n)

    return [boxes[n] for n in sorted(boxes, key=key)]
