"""The Gymnasium environment: Gymnasium's own checks, the filter keeps a reckless agent safe, leaves a safe one alone.

Skipped when ``gymnasium`` or ``mujoco`` is absent (``pip install 'stlqp[gym]'``; the ``test`` extra has both).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from stlqp.control.controller import Controller  # noqa: E402
from stlqp.io.spec import load_spec  # noqa: E402
from stlqp.pipeline import build  # noqa: E402
from stlqp.sim.gym_env import SafetyFilterEnv  # noqa: E402
from stlqp.sim.mujoco_plant import load_plant  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "examples" / "sliding_mass.toml"
MODEL = ROOT / "examples" / "sliding_mass.xml"


@pytest.fixture(scope="module")
def parts():
    problem = load_spec(SPEC)
    _, schedule = build(problem)
    plant = load_plant(MODEL, problem.state_names, problem.input_names)
    return problem, schedule, plant


def episode(env, policy, x0):
    obs, _ = env.reset(seed=0, options={"x0": x0})
    infos = []
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        infos.append(info)
        assert not terminated and np.isfinite(obs).all()
        if truncated:
            return obs, infos


# the checker recommends actions normalised to [-1, 1] and a finite observation box; the actions here are
# the spec's physical input limits and the state is unbounded, on purpose
@pytest.mark.filterwarnings("ignore::UserWarning")
def test_gymnasiums_own_checker_passes(parts):
    check_env(SafetyFilterEnv(*parts), skip_render_check=True)


@pytest.mark.parametrize("agent", ["straight through the obstacle", "at random"])
def test_a_reckless_agent_is_kept_out_of_the_obstacle_and_still_completes_the_mission(parts, agent):
    # the agent pushes at full force along the diagonal, through the obstacle to the goal, or at random;
    # the filter's rows hold on MuJoCo's trajectory: never inside the obstacle, the goal reached in time
    problem, schedule, plant = parts
    env = SafetyFilterEnv(problem, schedule, plant)
    rng = np.random.default_rng(7)

    def reckless(obs):
        return np.array([2.0, 2.0]) if agent.startswith("straight") else rng.uniform(-2.0, 2.0, size=2)

    obs, infos = episode(env, reckless, [0.0, 0.0, 0.0, 0.0])
    assert obs[-1] == pytest.approx(problem.t_final)
    last = infos[-1]
    assert last["satisfied"] and last["robustness"] > 0
    assert last["robustness"] == last["report"].robustness == env.episode_report().robustness
    xs = env.episode_trajectory().x
    assert np.all(problem.sets["obstacle"].value(xs) > 0)  # exact box, every physics step
    assert max(i["intervention"] for i in infos) > 1.0  # it did have to step in
    assert all(np.all(np.abs(i["applied"]) <= 2.0 + 1e-12) for i in infos)


def test_an_action_that_keeps_every_row_passes_unchanged(parts):
    # the filter is min |u - u_nom|^2 under the rows: a nominal input that already meets them comes back as it is.
    # The plain controller's input (no nominal) meets them wherever its step is 'optimal' (no slack)
    problem, schedule, plant = parts
    env = SafetyFilterEnv(problem, schedule, plant)
    plain = Controller(problem.system, schedule.phases, problem.input_limits, problem.options)
    statuses = []

    def safe(obs):
        u, info = plain.step(float(obs[-1]), obs[:-1])
        statuses.append(info.status)
        return u

    _, infos = episode(env, safe, [0.0, 6.0, 0.0, 0.0])
    optimal = [i for s, i in zip(statuses, infos) if s == "optimal" and i["status"] == "optimal"]
    assert len(optimal) > len(infos) // 2
    assert max(i["intervention"] for i in optimal) < 1e-6
    assert infos[-1]["satisfied"]


def test_reset_draws_the_specs_starts_and_step_after_the_end_is_refused(parts):
    env = SafetyFilterEnv(*parts, reward=lambda t, x, u, proposed: -float(np.sum((u - proposed) ** 2)))
    starts = {tuple(env.reset(seed=s)[0][:4]) for s in range(12)}
    assert starts <= {tuple(map(float, x)) for x in parts[0].x0} and len(starts) > 1
    with pytest.raises(RuntimeError, match="reset"):
        SafetyFilterEnv(*parts).step([0.0, 0.0])
    obs, info = env.reset(options={"x0": [0, 0, 0, 0]})
    assert obs.tolist() == [0, 0, 0, 0, 0.0] and info["x0"] == (0, 0, 0, 0)
    _, reward, _, _, info = env.step([2.0, 2.0])
    assert reward == pytest.approx(-(info["intervention"] ** 2))
