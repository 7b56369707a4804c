"""Closing stlqp's loop on a MuJoCo model: a physics plant instead of the controller's own model.

Every other closed loop of stlqp integrates the controller's own model
``x' = f(x) + g(x) u``, so the model is exact by construction. Here the
controller still plans with that model, but the plant is a MuJoCo model
(Todorov, Erez and Tassa, IROS 2012) with what the model leaves out: joint
damping, dry friction (``frictionloss``), actuator force limits, MuJoCo's own
integrator. Each control period ``dt`` the controller's input is written to
``data.ctrl`` (MuJoCo clamps it to each actuator's ``ctrlrange``) and held for
``dt / timestep`` calls of ``mj_step``; the state after every call is kept,
so the verifier ([`stlqp.logic.verify.verify_run`][stlqp.logic.verify.verify_run]) sees MuJoCo's
trajectory at the physics rate.

The state of the spec is read from MuJoCo by name: its first half are the
names of 1-dof joints (slide or hinge), whose ``qpos`` they are, its second
half their velocities (``qvel``) in the same order; each input of the spec is
an actuator of the same name (``ctrl``). ``docs/mujoco.md`` shows a sliding
puck, the mismatch measured (robustness on MuJoCo against the model), and the
Gymnasium wrapper built on this ([`stlqp.sim.gym_env`][stlqp.sim.gym_env]). Needs ``pip install
'stlqp[mujoco]'``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.control.controller import Controller
from stlqp.core.errors import SpecError
from stlqp.data.runs import StepInfo, Trajectory
from stlqp.sim.simulate import control_grid, no_gc_pauses

__all__ = ["MujocoPlant", "load_plant", "simulate_mujoco", "PlantGap", "plant_gaps", "MUJOCO_MISSING"]

#: What to do when the ``mujoco`` package is absent.
MUJOCO_MISSING = "the MuJoCo plant needs the mujoco package: pip install 'stlqp[mujoco]'"


def _mujoco() -> Any:
    try:
        import mujoco
    except ImportError:
        raise ImportError(MUJOCO_MISSING) from None
    return mujoco


@dataclass(frozen=True)
class MujocoPlant:
    """A MuJoCo model and where the spec's state and inputs are in it.

    Attributes
    ----------
    model : mujoco.MjModel
    source : str
        The model file (for messages).
    qpos : tuple of int
        ``data.qpos`` index of each position coordinate of the state.
    qvel : tuple of int
        ``data.qvel`` index of each velocity coordinate (same joints, same order).
    ctrl : tuple of int
        ``data.ctrl`` index (actuator id) of each input.
    """

    model: Any
    source: str
    qpos: tuple[int, ...]
    qvel: tuple[int, ...]
    ctrl: tuple[int, ...]

    @property
    def timestep(self) -> float:
        """MuJoCo's physics step ``model.opt.timestep``."""
        return float(self.model.opt.timestep)

    def new_data(self, x0: ArrayLike) -> Any:
        """A fresh ``MjData`` at state ``x0`` (positions, then velocities), at rest otherwise."""
        mujoco = _mujoco()
        data = mujoco.MjData(self.model)
        x = np.asarray(x0, dtype=float).reshape(-1)
        k = len(self.qpos)
        data.qpos[list(self.qpos)] = x[:k]
        data.qvel[list(self.qvel)] = x[k:]
        mujoco.mj_forward(self.model, data)
        return data

    def state(self, data: Any) -> NDArray[np.float64]:
        """The spec's state in ``data``: ``(qpos of the joints, qvel of the joints)``."""
        return np.concatenate([data.qpos[list(self.qpos)], data.qvel[list(self.qvel)]])

    def applied(self, u: NDArray[np.float64]) -> NDArray[np.float64]:
        """The input MuJoCo applies for ``ctrl = u``: clamped to the ``ctrlrange`` of limited actuators."""
        ids = list(self.ctrl)
        limited = self.model.actuator_ctrllimited[ids].astype(bool)
        low, high = self.model.actuator_ctrlrange[ids].T
        return np.where(limited, np.clip(u, low, high), u)

    def describe(self) -> str:
        """One line: the model, its timestep, joints and actuators."""
        return (
            f"MuJoCo model {self.source}: timestep {self.timestep:g} s, "
            f"{len(self.qpos)} joint(s), {len(self.ctrl)} actuator(s)"
        )


def load_plant(path: str | Path, state_names: Sequence[str], input_names: Sequence[str]) -> MujocoPlant:
    """Load an MJCF file and find the spec's state and inputs in it by name (module docstring).

    Raises
    ------
    SpecError
        Naming the file: it cannot be read or parsed, the state is not
        positions and velocities of 1-dof joints of these names, or an input
        is not an actuator.
    ImportError
        Without the ``mujoco`` package.
    """
    mujoco = _mujoco()
    source = str(path)
    try:
        model = mujoco.MjModel.from_xml_path(source)
    except (ValueError, OSError) as exc:
        message = "; ".join(line.strip() for line in str(exc).splitlines() if line.strip())
        raise SpecError(source, "mujoco", f"cannot load the model: {message}") from None
    names = list(state_names)
    if len(names) % 2:
        raise SpecError(source, "system.state", f"{len(names)} states: expected joint positions, then velocities")
    k = len(names) // 2
    qpos, qvel = [], []
    for name in names[:k]:
        joint = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if joint < 0:
            raise SpecError(
                source, "system.state", f"{name!r} is not a joint of the model (the state's first half names joints)"
            )
        if int(model.jnt_type[joint]) not in (int(mujoco.mjtJoint.mjJNT_SLIDE), int(mujoco.mjtJoint.mjJNT_HINGE)):
            raise SpecError(source, "system.state", f"joint {name!r} is not a slide or hinge joint (one coordinate)")
        qpos.append(int(model.jnt_qposadr[joint]))
        qvel.append(int(model.jnt_dofadr[joint]))
    ctrl = []
    for name in input_names:
        actuator = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
        if actuator < 0:
            raise SpecError(source, "system.input", f"{name!r} is not an actuator of the model")
        ctrl.append(int(actuator))
    if model.nu != len(ctrl):
        raise SpecError(source, "system.input", f"the model has {model.nu} actuators, the spec {len(ctrl)} inputs")
    return MujocoPlant(model, source, tuple(qpos), tuple(qvel), tuple(ctrl))


def simulate_mujoco(controller: Controller, plant: MujocoPlant, x0: ArrayLike, t_final: float, dt: float) -> Trajectory:
    """The sampled-data loop of ``controller`` on ``plant`` from ``x0`` over ``[0, t_final]``.

    Parameters
    ----------
    controller : Controller
        Built on the spec's model (the approximation of the plant).
    plant : MujocoPlant
    x0 : array_like
        Initial state (positions, velocities).
    t_final, dt : float
        End time and control period; ``dt`` must be a whole number of
        MuJoCo timesteps.

    Returns
    -------
    Trajectory
        MuJoCo's states after every physics step, the input MuJoCo applied
        (after clamping), the controller's diagnostics per control period.

    Raises
    ------
    ValueError
        For a ``dt`` that is not a multiple of the model's timestep.
    FloatingPointError
        When MuJoCo's state stops being finite.
    """
    mujoco = _mujoco()
    h = plant.timestep
    substeps = round(dt / h)
    if substeps < 1 or not math.isclose(substeps * h, dt, rel_tol=1e-9):
        raise ValueError(f"dt = {dt:g} is not a whole number of MuJoCo timesteps ({h:g} s)")
    n_steps, _ = control_grid(dt, 0.0, t_final, substeps)
    data = plant.new_data(x0)
    n, m = 2 * len(plant.qpos), len(plant.ctrl)
    xs = np.empty((n_steps * substeps + 1, n))
    us = np.empty((n_steps * substeps + 1, m))
    xs[0] = plant.state(data)
    control_times = dt * np.arange(n_steps, dtype=float)
    steps: list[StepInfo] = []
    ctrl = list(plant.ctrl)
    model = plant.model
    start = time.perf_counter()
    with no_gc_pauses():
        for k, tk in enumerate(control_times.tolist()):
            u, info = controller.step(tk, xs[k * substeps])
            steps.append(info)
            data.ctrl[ctrl] = u
            applied = plant.applied(np.asarray(u, dtype=float))
            base = k * substeps
            for i in range(1, substeps + 1):
                mujoco.mj_step(model, data)
                xs[base + i] = plant.state(data)
            if not math.isfinite(xs[base + 1 : base + substeps + 1].sum()):
                raise FloatingPointError(f"MuJoCo's state diverged between t = {tk} and t = {tk + dt}")
            us[base : base + substeps] = applied
    us[-1] = us[-2]
    wall = time.perf_counter() - start
    t = h * np.arange(n_steps * substeps + 1, dtype=float)
    return Trajectory(t, xs, us, control_times, tuple(steps), float(dt), wall)


@dataclass(frozen=True)
class PlantGap:
    """One run on the plant against the same start on the controller's model.

    Attributes
    ----------
    robustness, model_robustness : float
        STL robustness of the formula on MuJoCo's trajectory and on the model's.
    satisfied, model_satisfied : bool
    max_state_gap : float
        ``max_k |x_plant(t_k) - x_model(t_k)|`` (Euclidean, at the control instants).
    """

    robustness: float
    model_robustness: float
    satisfied: bool
    model_satisfied: bool
    max_state_gap: float

    @property
    def robustness_gap(self) -> float:
        """``robustness - model_robustness`` (negative: the plant does worse than the model predicts)."""
        return self.robustness - self.model_robustness

    def to_dict(self) -> dict[str, float | bool]:
        """The entry of ``report.json``'s ``plant.runs``."""
        return {
            "robustness": self.robustness,
            "model_robustness": self.model_robustness,
            "robustness_gap": self.robustness_gap,
            "satisfied": self.satisfied,
            "model_satisfied": self.model_satisfied,
            "max_state_gap": self.max_state_gap,
        }


def plant_gaps(
    plant_runs: Sequence[tuple[Trajectory, Any]], model_runs: Sequence[tuple[Trajectory, Any]]
) -> list[PlantGap]:
    """The mismatch of each run: robustness and states on the plant against the model, same start, same controller."""
    out = []
    for (plant_traj, plant_report), (model_traj, model_report) in zip(plant_runs, model_runs):
        n = min(len(plant_traj.control_times), len(model_traj.control_times))
        a = _at_control_instants(plant_traj)[:n]
        b = _at_control_instants(model_traj)[:n]
        gap = float(np.max(np.linalg.norm(a - b, axis=1))) if n else 0.0
        out.append(
            PlantGap(
                float(plant_report.robustness),
                float(model_report.robustness),
                bool(plant_report.satisfied),
                bool(model_report.satisfied),
                gap,
            )
        )
    return out


def _at_control_instants(traj: Trajectory) -> NDArray[np.float64]:
    """The states at ``traj.control_times`` (the trajectory's samples fall on them: a whole number per period)."""
    per_period = max(1, round(traj.dt / float(traj.t[1] - traj.t[0]))) if traj.t.shape[0] > 1 else 1
    return traj.x[::per_period][: len(traj.control_times)]
