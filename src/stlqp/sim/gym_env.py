"""A Gymnasium environment in which stlqp is the safety filter around a learning agent's actions.

A reinforcement-learning user has a policy (being trained) and a mission
written as an STL spec. [`SafetyFilterEnv`][stlqp.sim.gym_env.SafetyFilterEnv] is a ``gymnasium.Env``
over a MuJoCo plant ([`stlqp.sim.mujoco_plant`][stlqp.sim.mujoco_plant]): the agent's action is the
*nominal* input ``u_nom`` of stlqp's controller (``Controller(..., nominal=...)``,
``docs/method.md``), which applies the input closest to it that keeps the
spec's CBF rows and PT-CLF rows (``min 1/2 |u - u_nom|^2`` under the rows and
the input limits, the paper's QP with a nominal cost). So every action the
agent proposes is filtered, on the spec's model, before MuJoCo integrates it
for one control period; ``info`` says how much the filter changed it. At the
end of an episode (``t_final`` of the spec: ``truncated``) the formula is
verified on MuJoCo's trajectory and ``info`` carries its robustness and
verdict; a ``reward`` function of the user's is called on every step
(default 0: the task reward is the user's, the safety is the filter's).

The observation is the state with the time appended, ``(x_1..x_n, t)``: the
filter's rows depend on the time left before each deadline, so without ``t``
the observation would not be Markov. Needs ``pip install 'stlqp[gym]'``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import gymnasium
import numpy as np
from numpy.typing import NDArray

from stlqp.control.controller import Controller
from stlqp.data.runs import StepInfo, Trajectory
from stlqp.logic.schedule import Schedule
from stlqp.logic.verify import RunReport
from stlqp.sim.mujoco_plant import MujocoPlant
from stlqp.sim.simulate import control_grid

if TYPE_CHECKING:  # a spec file's problem; the environment only reads its fields
    from stlqp.io.spec import Problem

__all__ = ["SafetyFilterEnv", "Reward"]

#: ``reward(t, x, u_filtered, u_proposed) -> float``, called after each control period.
Reward = Callable[[float, NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]], float]


class SafetyFilterEnv(gymnasium.Env):
    """MuJoCo plant, the spec's formula, and stlqp's controller filtering every action.

    Parameters
    ----------
    problem : Problem
        The spec ([`stlqp.io.spec.load_spec`][stlqp.io.spec.load_spec]): model, sets, formula, input
        limits (the action space), ``dt``, ``t_final`` and the initial states
        ``reset`` draws from.
    schedule : Schedule
        The spec's phases ([`stlqp.pipeline.build`][stlqp.pipeline.build]).
    plant : MujocoPlant
        The physics ([`stlqp.sim.mujoco_plant.load_plant`][stlqp.sim.mujoco_plant.load_plant]).
    reward : callable, optional
        ``reward(t, x, u_filtered, u_proposed)`` after each period (default 0).

    Notes
    -----
    ``reset(seed=..., options={"x0": [...]})`` starts at a given state; without
    it, at one of ``problem.x0`` drawn with the environment's generator.
    ``step`` returns ``info`` with ``proposed`` and ``applied`` (the filtered
    input, as MuJoCo applies it), ``intervention`` (``|applied - proposed|``),
    ``status`` (the QP's: ``optimal``, ``relaxed`` or ``fallback``) and, on
    the last step, ``robustness``, ``satisfied`` and ``report`` (the
    [`RunReport`][stlqp.logic.verify.RunReport]) of the episode on MuJoCo.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, problem: Problem, schedule: Schedule, plant: MujocoPlant, reward: Reward | None = None) -> None:
        import mujoco

        if not problem.x0:
            raise ValueError(f"{problem.source}: simulation.x0: the environment draws its starts from it; none given")
        if problem.input_box is None:
            raise ValueError(f"{problem.source}: input_limits: the action space needs a box of input limits")
        self.problem, self.schedule, self.plant = problem, schedule, plant
        self.reward_function = reward
        self._mujoco = mujoco
        low, high = (np.asarray(b, dtype=np.float64) for b in problem.input_box)
        self.action_space = gymnasium.spaces.Box(low, high, dtype=np.float64)
        n = problem.state_dim
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, shape=(n + 1,), dtype=np.float64)
        h = plant.timestep
        self.substeps = round(problem.dt / h)
        if self.substeps < 1 or abs(self.substeps * h - problem.dt) > 1e-9 * problem.dt:
            raise ValueError(f"{plant.source}: option.timestep: {h:g} s does not divide dt = {problem.dt:g} s")
        self.n_steps, _ = control_grid(problem.dt, 0.0, problem.t_final, self.substeps)
        self._proposed = np.zeros(problem.input_dim)
        self._controller: Controller | None = None
        self._data: Any = None
        self._k = 0
        self._xs: NDArray[np.float64] = np.empty((0, n))
        self._us: NDArray[np.float64] = np.empty((0, problem.input_dim))
        self._steps: list[StepInfo] = []

    # the agent's current action, read by the controller as its nominal input
    def _nominal(self, t: float, x: NDArray[np.float64]) -> NDArray[np.float64]:
        return self._proposed

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float64], dict[str, Any]]:
        """Start an episode (Gymnasium's ``reset``); returns ``(observation, info)``."""
        super().reset(seed=seed)
        problem = self.problem
        if options is not None and "x0" in options:
            x0 = problem.check_x0(options["x0"], "options['x0']")
        else:
            x0 = problem.x0[int(self.np_random.integers(len(problem.x0)))]
        # the schedule's phases as they are: bridge chains are planned for single integrators only,
        # and a physics plant is at least second order
        self._controller = Controller(
            problem.system, self.schedule.phases, problem.input_limits, problem.options, nominal=self._nominal
        )
        self._data = self.plant.new_data(x0)
        self._k = 0
        total = self.n_steps * self.substeps + 1
        self._xs = np.empty((total, problem.state_dim))
        self._us = np.empty((total, problem.input_dim))
        self._xs[0] = self.plant.state(self._data)
        self._steps = []
        return self._observation(0.0), {"x0": tuple(float(v) for v in x0)}

    def step(self, action: Any) -> tuple[NDArray[np.float64], float, bool, bool, dict[str, Any]]:
        """One control period: filter ``action``, hold it on MuJoCo for ``dt``; Gymnasium's 5-tuple."""
        if self._controller is None:
            raise RuntimeError("call reset() before step()")
        if self._k >= self.n_steps:
            raise RuntimeError("the episode is over (truncated at t_final): call reset()")
        proposed = np.asarray(action, dtype=np.float64).reshape(self.problem.input_dim)
        if not np.all(np.isfinite(proposed)):
            raise ValueError(f"the action must be finite, got {proposed.tolist()}")
        self._proposed = proposed
        k, dt, s = self._k, self.problem.dt, self.substeps
        tk = k * dt
        u, info = self._controller.step(tk, self._xs[k * s])
        self._steps.append(info)
        data = self._data
        data.ctrl[list(self.plant.ctrl)] = u
        applied = self.plant.applied(np.asarray(u, dtype=np.float64))
        for i in range(1, s + 1):
            self._mujoco.mj_step(self.plant.model, data)
            self._xs[k * s + i] = self.plant.state(data)
        self._us[k * s : (k + 1) * s] = applied
        self._k = k + 1
        x = self._xs[(k + 1) * s]
        if not np.all(np.isfinite(x)):
            raise FloatingPointError(f"MuJoCo's state diverged between t = {tk} and t = {tk + dt}")
        reward = 0.0 if self.reward_function is None else float(self.reward_function(tk + dt, x, applied, proposed))
        out: dict[str, Any] = {
            "proposed": proposed,
            "applied": applied,
            "intervention": float(np.linalg.norm(applied - proposed)),
            "status": info.status,
        }
        truncated = self._k == self.n_steps
        if truncated:
            report = self.episode_report()
            out.update(robustness=report.robustness, satisfied=report.satisfied, report=report)
        return self._observation(tk + dt), reward, False, truncated, out

    def episode_trajectory(self) -> Trajectory:
        """MuJoCo's trajectory of the episode so far (every physics step)."""
        n = self._k * self.substeps + 1
        dt = self.problem.dt
        xs, us = self._xs[:n].copy(), self._us[:n].copy()
        us[-1] = us[-2] if n > 1 else 0.0
        t = self.plant.timestep * np.arange(n, dtype=float)
        return Trajectory(t, xs, us, dt * np.arange(self._k, dtype=float), tuple(self._steps), float(dt), 0.0)

    def episode_report(self) -> RunReport:
        """The formula verified on the episode so far ([`stlqp.logic.verify.verify_run`][stlqp.logic.verify.verify_run])."""
        problem = self.problem
        return problem.verify_run(self.episode_trajectory(), self.schedule)

    def _observation(self, t: float) -> NDArray[np.float64]:
        return np.append(self._xs[self._k * self.substeps], t)
