"""The MuJoCo plant: state read by name, held inputs, closed forms, the closed loop, the command line.

Skipped as a whole when the ``mujoco`` package is absent (``pip install 'stlqp[mujoco]'``;
the ``test`` extra installs it).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from stlqp.cli import EXIT_BAD_INPUT, EXIT_OK, main  # noqa: E402
from stlqp.control.controller import Controller  # noqa: E402
from stlqp.core.errors import SpecError  # noqa: E402
from stlqp.io.spec import load_spec  # noqa: E402
from stlqp.logic.verify import verify_run  # noqa: E402
from stlqp.pipeline import build, run  # noqa: E402
from stlqp.sim.mujoco_plant import load_plant, plant_gaps, simulate_mujoco  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "examples" / "sliding_mass.toml"
MODEL = ROOT / "examples" / "sliding_mass.xml"


def puck(tmp_path: Path, damping: float = 0.0, friction: float = 0.0, timestep: float = 0.002, order=("px", "py")):
    """A 1 kg puck on two slide joints (written in ``order``), force actuators ax, ay limited to 2 N."""
    axes = {"px": "1 0 0", "py": "0 1 0"}
    joints = "\n".join(
        f'<joint name="{j}" type="slide" axis="{axes[j]}" damping="{damping}" frictionloss="{friction}"/>'
        for j in order
    )
    xml = f"""<mujoco><option timestep="{timestep}" integrator="implicitfast"/>
    <worldbody><body name="puck">{joints}
    <geom type="sphere" size="0.05" mass="1" contype="0" conaffinity="0"/></body></worldbody>
    <actuator><motor name="ay" joint="py" ctrllimited="true" ctrlrange="-2 2"/>
    <motor name="ax" joint="px" ctrllimited="true" ctrlrange="-2 2"/></actuator></mujoco>"""
    path = tmp_path / "puck.xml"
    path.write_text(xml)
    return load_plant(path, ["px", "py", "vx", "vy"], ["ax", "ay"])


class Constant:
    """A controller stand-in with Controller.step's signature: a constant input, no diagnostics."""

    def __init__(self, u):
        self.u = np.asarray(u, dtype=float)

    def step(self, t, x):
        return self.u.copy(), None


@pytest.mark.parametrize("order", [("px", "py"), ("py", "px")])
def test_a_frictionless_puck_follows_the_discrete_double_integrator(tmp_path, order):
    # semi-implicit Euler of x'' = u (no damping, no friction): v_n = u h n, x_n = u h^2 n (n + 1) / 2 exactly;
    # the state is read by joint name, whatever their order in the file
    plant = puck(tmp_path, order=order)
    h = plant.timestep
    traj = simulate_mujoco(Constant([1.0, -0.5]), plant, [0.3, 0.1, 0.0, 0.0], 0.5, 0.01)
    n = np.arange(traj.t.shape[0])
    for axis, (u, x0) in enumerate([(1.0, 0.3), (-0.5, 0.1)]):
        np.testing.assert_allclose(traj.x[:, 2 + axis], u * h * n, atol=1e-12)
        np.testing.assert_allclose(traj.x[:, axis], x0 + u * h**2 * n * (n + 1) / 2, atol=1e-12)
    np.testing.assert_allclose(traj.t[-1], 0.5)
    assert traj.x.shape == (251, 4) and np.all(traj.u[:-1] == [1.0, -0.5])


def test_damping_and_dry_friction_give_the_closed_form_speed(tmp_path):
    # m v' = F - b v - f_c for v > 0: v(t) = (F - f_c)/b (1 - exp(-b t / m)); MuJoCo's dry friction is a
    # soft constraint, so agreement is to about a percent
    plant = puck(tmp_path, damping=0.1, friction=0.05)
    traj = simulate_mujoco(Constant([1.0, 0.0]), plant, [0.0, 0.0, 0.0, 0.0], 2.0, 0.01)
    expected = (1.0 - 0.05) / 0.1 * (1.0 - np.exp(-0.1 * traj.t))
    np.testing.assert_allclose(traj.x[50:, 2], expected[50:], rtol=0.02)
    assert np.abs(traj.x[:, 3]).max() < 1e-9  # no force along y, friction holds it


def test_inputs_beyond_the_actuator_range_are_clamped_and_recorded_so(tmp_path):
    plant = puck(tmp_path)
    traj = simulate_mujoco(Constant([5.0, -9.0]), plant, [0.0, 0.0, 0.0, 0.0], 0.2, 0.01)
    assert np.all(traj.u == [2.0, -2.0])
    np.testing.assert_allclose(traj.x[-1, 2:], [2.0 * 0.2, -2.0 * 0.2], atol=1e-12)


def test_the_plant_and_the_model_agree_when_the_plant_is_the_model(tmp_path):
    # a frictionless MuJoCo puck at a fine timestep is the spec's double integrator: same robustness
    problem = load_spec(SPEC)
    plant = puck(tmp_path, timestep=0.0005)
    _, schedule = build(problem)
    x0 = problem.x0[1]
    controller = Controller(problem.system, schedule.phases, problem.input_limits, problem.options)
    on_plant = simulate_mujoco(controller, plant, x0, problem.t_final, problem.dt)
    plant_run = (on_plant, verify_run(problem.formula, problem.sets, on_plant, problem.input_limits, schedule))
    model_run = run(problem, [x0], schedule=schedule)[0]
    (gap,) = plant_gaps([plant_run], [model_run])
    assert gap.satisfied and gap.model_satisfied
    # the same robustness; the states differ by the integrators (MuJoCo's semi-implicit Euler at 0.5 ms, the
    # model's exact hold) through the closed loop: far less than the 0.5-2.7 of the puck with friction
    assert abs(gap.robustness_gap) < 0.01 and gap.max_state_gap < 0.2
    assert gap.to_dict()["robustness_gap"] == gap.robustness - gap.model_robustness


def test_stlqp_run_on_mujoco_verifies_mujocos_trajectory_and_reports_the_gap(tmp_path, capsys):
    out = tmp_path / "out"
    code = main(["run", str(SPEC), "--mujoco", str(MODEL), "--x0=0,6,0,0", "--out", str(out), "--no-plot"])
    text = capsys.readouterr().out
    assert code == EXIT_OK
    assert "on MuJoCo model" in text and "on the model (gap" in text
    report = json.loads((out / "report.json").read_text())
    (entry,) = report["plant"]["runs"]
    assert report["plant"]["kind"] == "mujoco" and report["plant"]["timestep"] == 0.002
    assert entry["robustness"] == report["runs"][0]["robustness"]  # the runs are MuJoCo's
    assert entry["satisfied"] and entry["model_satisfied"] and entry["robustness"] > 0
    assert math.isclose(entry["robustness_gap"], entry["robustness"] - entry["model_robustness"])
    saved = np.load(out / "trajectories.npz")
    assert np.allclose(np.diff(saved["run0_t"]), 0.002)  # MuJoCo's timestep, not the model's substeps


def test_a_model_that_does_not_fit_the_spec_is_one_line_naming_the_file(tmp_path, capsys):
    bad = tmp_path / "bad.xml"
    bad.write_text(MODEL.read_text().replace('"py"', '"y"'))
    assert main(["run", str(SPEC), "--mujoco", str(bad), "--no-plot", "--out", str(tmp_path / "o")]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{bad}: system.state: 'py' is not a joint" in err
    with pytest.raises(SpecError, match="system.input: 'ux' is not an actuator"):
        load_plant(MODEL, ["px", "py", "vx", "vy"], ["ux", "ay"])
    broken = tmp_path / "broken.xml"
    broken.write_text("<mujoco><worldbody><nonsense/></worldbody></mujoco>")
    with pytest.raises(SpecError, match="mujoco: cannot load the model"):
        load_plant(broken, ["px", "py", "vx", "vy"], ["ax", "ay"])
    assert main(["run", str(SPEC), "--mujoco", str(tmp_path / "none.xml"), "--no-plot"]) == EXIT_BAD_INPUT
    assert "none.xml: --mujoco: no such file" in capsys.readouterr().err
    assert main(["run", str(SPEC), "--mujoco", str(MODEL), "--dt", "0.003", "--no-plot"]) == EXIT_BAD_INPUT
    assert "does not divide the control period dt = 0.003" in capsys.readouterr().err
