"""Random specs that meet the method's assumptions are satisfied, and their safe sets never left.

Hypothesis draws whole spec files: a 2-D single integrator with a box input
``|u_i| <= 5``, an arena to stay in (a ball or a box, so also a smoothed set),
sometimes a rock to stay out of, and a chain of one to three targets in the
paper's form (``F[0,t1] A1 & G[t1,t2] A1 & F[t1,t2] A2 & ...``: reach the next
target while holding the current one, Problem 2), with every assumption met
by construction:

* consecutive targets overlap by at least 0.3 (closed form for two balls),
  all lie well inside the arena, the rock keeps a clearance of 1.5 from every
  target and from every straight leg of the mission, and ``x(0)`` is inside
  the arena and outside the rock;
* every window is at least ``1 + 2 d / 5`` s for a leg of length ``d``, twice
  what the box input needs at full speed.

Each spec is written as TOML, loaded with :func:`stlqp.io.spec.load_spec`,
translated (every assumption check must pass), simulated and verified on the
exact sets. The properties: every run satisfies the formula with positive
robustness, every always-conjunct (the arena, the outside of the rock) has
positive robustness, i.e. the safe sets are never left, and the input stays
in its box.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from stlqp.io.spec import load_spec
from stlqp.pipeline import build, run

SPEED = 5.0  # the box |u_i| <= 5 allows at least this speed in any direction


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance from ``p`` to the segment ``[a, b]``."""
    ab = b - a
    s = 0.0 if not ab.any() else float(np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + s * ab)))


def _chain(rng: np.random.Generator, n_targets: int) -> list[tuple[np.ndarray, float]]:
    """Balls (centre, radius) inside |c| + r <= 8, consecutive ones overlapping by >= 0.3."""
    while True:
        radius = float(rng.uniform(0.8, 2.0))
        centre = rng.uniform(-5.0, 5.0, 2)
        chain = [(centre, radius)]
        for _ in range(n_targets - 1):
            r_next = float(rng.uniform(0.8, 2.0))
            # depth of the overlap (r1 + r2 - d) / 2 >= 0.3  <=>  d <= r1 + r2 - 0.6
            d = float(rng.uniform(0.3, 1.0)) * (chain[-1][1] + r_next - 0.6)
            angle = float(rng.uniform(0.0, 2.0 * math.pi))
            chain.append((chain[-1][0] + d * np.array([math.cos(angle), math.sin(angle)]), r_next))
        if all(np.linalg.norm(c) + r <= 8.0 for c, r in chain):
            return chain


def _spec_text(seed: int, n_targets: int, arena_kind: str, with_rock: bool) -> tuple[str, bool]:
    rng = np.random.default_rng(seed)
    chain = _chain(rng, n_targets)
    x0 = rng.uniform(-7.0, 7.0, 2)
    while np.linalg.norm(x0) > 8.5:
        x0 = rng.uniform(-7.0, 7.0, 2)
    legs = [(x0, chain[0][0])] + [(chain[i][0], chain[i + 1][0]) for i in range(n_targets - 1)]
    rock = None
    if with_rock:  # a rock clear of every target and every leg, else none
        for _ in range(50):
            c, r = rng.uniform(-7.0, 7.0, 2), float(rng.uniform(0.4, 1.0))
            clear_targets = all(np.linalg.norm(c - ct) >= r + rt + 1.5 for ct, rt in chain)
            clear_legs = all(_segment_distance(c, a, b) >= r + 1.5 for a, b in legs)
            if clear_targets and clear_legs and np.linalg.norm(c) + r < 9.5:
                rock = (c, r)
                break
    times, t = [], 0.0
    for a, b in legs:
        t += 1.0 + 2.0 * float(np.linalg.norm(b - a)) / SPEED
        times.append(round(t, 3))
    conjuncts = ["G[0,inf) arena", f"F[0,{times[0]}] A1"]
    for i in range(1, n_targets):
        conjuncts += [f"G[{times[i - 1]},{times[i]}] A{i}", f"F[{times[i - 1]},{times[i]}] A{i + 1}"]
    lines = [
        'name = "fuzz"',
        "[system]",
        'model = "single_integrator"',
        'state = ["x", "y"]',
        "[input_limits]",
        "box = [[-5, 5], [-5, 5]]",
        "[sets.arena]",
        "ball = { center = [0, 0], radius = 10 }"
        if arena_kind == "ball"
        else "box = { lower = [-10, -10], upper = [10, 10] }",
    ]
    for i, (c, r) in enumerate(chain, start=1):
        lines += [f"[sets.A{i}]", f"ball = {{ center = [{float(c[0])!r}, {float(c[1])!r}], radius = {r!r} }}"]
    if rock is not None:
        (c, r) = rock
        lines += [
            "[sets.rock]",
            f"ball = {{ center = [{float(c[0])!r}, {float(c[1])!r}], radius = {r!r} }}",
            "[sets.free]",
            'outside = "rock"',
        ]
        conjuncts.insert(1, "G[0,inf) free")
    lines += [
        "[spec]",
        f'formula = "{" & ".join(conjuncts)}"',
        "[controller]",
        "dt = 0.01",
        "[simulation]",
        f"t_final = {times[-1] + 0.5}",
        f"x0 = [[{float(x0[0])!r}, {float(x0[1])!r}]]",
    ]
    return "\n".join(lines) + "\n", rock is not None


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    seed=st.integers(0, 2**32 - 1),
    n_targets=st.integers(1, 3),
    arena_kind=st.sampled_from(["ball", "box"]),
    with_rock=st.booleans(),
)
def test_random_specs_that_meet_the_assumptions_are_satisfied(seed, n_targets, arena_kind, with_rock, tmp_path):
    text, has_rock = _spec_text(seed, n_targets, arena_kind, with_rock)
    path = Path(tmp_path) / f"fuzz_{seed}.toml"
    path.write_text(text)
    problem = load_spec(path)
    _, schedule = build(problem)
    assert schedule.passed, [c.message for c in schedule.failed_checks]
    ((traj, report),) = run(problem, schedule=schedule)
    assert report.satisfied and report.robustness > 0, (text, report.robustness, report.conjuncts)
    for c in report.conjuncts:
        if c.text.startswith("G[0,inf)"):  # the safe sets are never left
            assert c.robustness > 0, (text, c)
    assert report.max_input <= 5.0 + 1e-9 and report.input_violation <= 1e-9
    event(f"{n_targets} target(s), {arena_kind} arena, " + ("with a rock" if has_rock else "no rock"))
