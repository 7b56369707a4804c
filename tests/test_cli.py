"""``stlqp run`` and ``stlqp check``: options, exit codes, report.json contract, files."""

from __future__ import annotations

import io
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import stlqp.pipeline
from stlqp.cli import EXIT_BAD_INPUT, EXIT_INTERNAL, EXIT_OK, EXIT_UNSATISFIED, build_parser, main
from stlqp.io.progress import Progress
from stlqp.io.spec import load_spec
from stlqp.pipeline import build
from stlqp.pipeline import run as run_problem

ROOT = Path(__file__).resolve().parents[1]
STLQP = Path(sys.executable).with_name("stlqp")

SMALL = """
name = "small"
[system]
model = "single_integrator"
state = ["x", "y"]
input = ["ux", "uy"]
[input_limits]
box = [[-3, 3], [-3, 3]]
[sets.arena]
box = { lower = [-4, -4], upper = [4, 4] }
[sets.goal]
ball = { center = [2, 1], radius = 0.6 }
[spec]
formula = "G[0,2.5] arena & F[0,2] goal"
[controller]
dt = 0.01
[simulation]
t_final = 2.5
x0 = [[-1, -0.5], [0, 1.5]]
"""

# three states: only the time figure is drawn
SMALL3 = """
[system]
model = "single_integrator"
state = ["x", "y", "z"]
[input_limits]
box = [[-2, 2], [-2, 2], [-2, 2]]
[sets.goal]
ball = { center = [1, 1, 1], radius = 0.5 }
[spec]
formula = "F[0,1.5] goal"
[controller]
dt = 0.01
[simulation]
x0 = [[0, 0, 0]]
"""

# the goal is 10 away, inputs at most 1, deadline 1 s: cannot be met
UNREACHABLE = """
[system]
model = "single_integrator"
state = ["x", "y"]
[input_limits]
box = [[-1, 1], [-1, 1]]
[sets.goal]
ball = { center = [10, 0], radius = 0.5 }
[spec]
formula = "F[0,1] goal"
[controller]
dt = 0.01
[simulation]
x0 = [[0, 0]]
"""

# x0 outside the set it must start in, and two targets that do not meet
FAILS_CHECKS = """
[system]
model = "single_integrator"
state = ["x", "y"]
[sets.safe]
ball = { center = [0, 0], radius = 1 }
[sets.far]
ball = { center = [5, 0], radius = 1 }
[spec]
formula = "G[0,2] safe & F[0,1] far"
[simulation]
x0 = [[3, 0]]
"""

# x' = x^2 with tiny inputs blows up before t = 1 from x = 5
DIVERGES = """
[system]
state = ["x", "y"]
f = ["x**2", "0"]
g = [["1", "0"], ["0", "1"]]
[input_limits]
box = [[-0.1, 0.1], [-0.1, 0.1]]
[sets.goal]
ball = { center = [0, 0], radius = 1 }
[spec]
formula = "F[0,2] goal"
[controller]
dt = 0.01
[simulation]
x0 = [[5, 0]]
"""

CONTRACT_RUN_KEYS = {"x0", "satisfied", "robustness", "conjuncts", "reach_times", "max_input", "input_violation", "qp"}
CONTRACT_QP_KEYS = {"solves", "failures", "median_us", "max_slack"}


def write(tmp_path: Path, text: str, name: str = "small.toml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def test_run_writes_report_trajectories_and_figures(tmp_path, capsys):
    spec = write(tmp_path, SMALL)
    out = tmp_path / "out"
    assert main(["run", str(spec), "--out", str(out)]) == EXIT_OK
    captured = capsys.readouterr()
    assert captured.err == ""  # not a terminal: no progress bar
    text = captured.out
    assert "run" in text and "satisfied" in text and "robustness" in text and "reach goal by 2" in text
    assert "2/2 runs satisfy G[0,2.5] arena & F[0,2] goal" in text
    lines = [ln for ln in text.splitlines() if ln.strip().startswith(("0 ", "1 "))]
    assert len(lines) == 2 and all(" yes " in ln for ln in lines)
    assert {p.name for p in out.iterdir()} == {"report.json", "trajectories.npz", "trajectories.png", "signals.png"}
    for name in ("report.json", "trajectories.npz", "trajectories.png", "signals.png"):
        assert f"wrote {out / name}" in text

    report = json.loads((out / "report.json").read_text())
    assert {"spec", "schedule", "runs", "versions"} <= set(report)
    assert report["spec"]["name"] == "small" and report["spec"]["formula"] == "G[0,2.5] arena & F[0,2] goal"
    phases = report["schedule"]["phases"]
    assert [(p["start"], p["end"], p["keep"]) for p in phases] == [(0.0, 2.0, ["arena"]), (2.0, 2.5, ["arena"])]
    assert phases[0]["reach"] == [{"set": "goal", "deadline": 2.0}] and phases[1]["reach"] == []
    assert set(report["versions"]) >= {"stlqp", "numpy", "scipy", "daqp", "python"}
    assert len(report["runs"]) == 2 and report["satisfied"] is True
    for run, x0 in zip(report["runs"], [[-1.0, -0.5], [0.0, 1.5]]):
        assert CONTRACT_RUN_KEYS <= set(run) and CONTRACT_QP_KEYS <= set(run["qp"])
        assert run["x0"] == x0 and run["satisfied"] is True and run["robustness"] > 0
        assert [c["text"] for c in run["conjuncts"]] == ["G[0,2.5] arena", "F[0,2] goal"]
        assert all(c["robustness"] > 0 for c in run["conjuncts"])
        assert 0 < run["reach_times"]["goal by 2"] <= 2
        assert 0 < run["max_input"] <= 3 + 1e-9 and run["input_violation"] <= 1e-9
        assert run["qp"]["solves"] == 250 and run["qp"]["failures"] == 0 and run["qp"]["median_us"] > 0

    npz = np.load(out / "trajectories.npz")
    assert set(npz.files) == {"state_names", "input_names", *(f"run{i}_{k}" for i in range(2) for k in "txu")}
    assert list(npz["state_names"]) == ["x", "y"] and list(npz["input_names"]) == ["ux", "uy"]
    n = 250 * 4 + 1  # control periods times substeps, plus the initial sample
    assert npz["run0_t"].shape == (n,) and npz["run0_x"].shape == (n, 2) and npz["run0_u"].shape == (n, 2)
    np.testing.assert_array_equal(npz["run1_x"][0], [0.0, 1.5])
    assert npz["run0_t"][-1] == pytest.approx(2.5)


def test_json_prints_the_report_and_nothing_else(tmp_path, capsys):
    spec = write(tmp_path, SMALL)
    out = tmp_path / "o"
    assert main(["run", str(spec), "--out", str(out), "--json", "--no-plot"]) == EXIT_OK
    captured = capsys.readouterr()
    assert captured.err == ""
    printed = json.loads(captured.out)
    assert printed == json.loads((out / "report.json").read_text())
    assert "NaN" not in captured.out and "Infinity" not in captured.out
    assert {p.name for p in out.iterdir()} == {"report.json", "trajectories.npz"}  # --no-plot


def test_x0_options_replace_the_spec_states(tmp_path, capsys):
    spec = write(tmp_path, SMALL)
    code = main(
        [
            "run",
            str(spec),
            "--out",
            str(tmp_path / "o"),
            "--json",
            "--no-plot",
            "--x0",
            "-1.5,0.25",
            "--x0=0.5, -0.5",
            "--x0",
            "1 1",
        ]
    )
    assert code == EXIT_OK
    runs = json.loads(capsys.readouterr().out)["runs"]
    assert [r["x0"] for r in runs] == [[-1.5, 0.25], [0.5, -0.5], [1.0, 1.0]]


def test_dt_option_sets_the_control_period(tmp_path, capsys):
    spec = write(tmp_path, SMALL)
    assert main(["run", str(spec), "--out", str(tmp_path / "o"), "--json", "--no-plot", "--dt", "0.05"]) == EXIT_OK
    report = json.loads(capsys.readouterr().out)
    assert report["spec"]["controller"]["dt"] == 0.05
    assert all(r["qp"]["solves"] == 50 for r in report["runs"])


def test_three_states_draw_the_time_figure_only(tmp_path, capsys):
    spec = write(tmp_path, SMALL3, "three.toml")
    out = tmp_path / "o3"
    assert main(["run", str(spec), "--out", str(out)]) == EXIT_OK
    assert {p.name for p in out.iterdir()} == {"report.json", "trajectories.npz", "signals.png"}
    assert (out / "signals.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("fmt, magic", [("svg", b"<?xml"), ("pdf", b"%PDF")])
def test_figures_in_another_format(tmp_path, capsys, fmt, magic):
    spec = write(tmp_path, SMALL)
    out = tmp_path / fmt
    assert main(["run", str(spec), "--out", str(out), "--format", fmt]) == EXIT_OK
    assert {p.name for p in out.iterdir()} == {
        "report.json",
        "trajectories.npz",
        f"trajectories.{fmt}",
        f"signals.{fmt}",
    }
    assert (out / f"signals.{fmt}").read_bytes()[: len(magic)] == magic


def test_the_signal_figure_has_each_input_against_its_limits_and_the_verdict(tmp_path):
    from stlqp.io.figures.runs import _signals_figure

    spec = write(tmp_path, SMALL)
    problem = load_spec(spec)
    _, schedule = build(problem)
    results = run_problem(problem, dt=0.05, schedule=schedule)
    fig = _signals_figure(problem, schedule, results)
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert [name in labels for name in problem.input_names] == [True] * problem.input_dim
    ax = fig.axes[labels.index(problem.input_names[0])]
    limits = sorted(line.get_ydata()[0] for line in ax.get_lines() if line.get_linestyle() == "--")
    lo, hi = problem.input_box
    assert limits == [float(lo[0]), float(hi[0])]
    assert f"satisfied {len(results)} of {len(results)}" in fig._suptitle.get_text()


def test_default_output_folder_is_out_slash_stem(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    spec = write(tmp_path, SMALL, "mission.toml")
    assert main(["run", str(spec), "--no-plot"]) == EXIT_OK
    assert (tmp_path / "out" / "mission" / "report.json").is_file()


def test_unsatisfied_run_exits_1(tmp_path, capsys):
    spec = write(tmp_path, UNREACHABLE, "far.toml")
    # refused without --force: the reach-time bound shows the deadline cannot be met (tests/test_feasibility.py)
    assert main(["run", str(spec), "--out", str(tmp_path / "o"), "--no-plot"]) == EXIT_BAD_INPUT
    capsys.readouterr()
    assert main(["run", str(spec), "--out", str(tmp_path / "o"), "--no-plot", "--force"]) == EXIT_UNSATISFIED
    out = capsys.readouterr().out
    assert " NO " in out and "0/1 runs satisfy" in out
    assert "inf!" in out  # the goal is never reached: reach time inf, after its deadline
    report = json.loads((tmp_path / "o" / "report.json").read_text())
    assert report["satisfied"] is False and report["runs"][0]["robustness"] < 0
    assert report["runs"][0]["reach_times"]["goal by 1"] == "inf"


def test_mixed_runs_exit_1(tmp_path, capsys):
    spec = write(tmp_path, SMALL)
    args = ["run", str(spec), "--out", str(tmp_path / "o"), "--json", "--no-plot", "--x0", "0,0", "--x0", "40,40"]
    assert main(args) == EXIT_BAD_INPUT  # (40, 40) is too far for the deadline at the input limits
    capsys.readouterr()
    code = main([*args, "--force"])
    assert code == EXIT_UNSATISFIED
    runs = json.loads(capsys.readouterr().out)["runs"]
    assert [r["satisfied"] for r in runs] == [True, False]


def test_diverging_run_exits_1_with_one_line(tmp_path, capsys):
    spec = write(tmp_path, DIVERGES, "div.toml")
    assert main(["run", str(spec), "--out", str(tmp_path / "o"), "--no-plot"]) == EXIT_UNSATISFIED
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "diverged" in err[0] and str(spec) in err[0]


def test_check_prints_phases_and_checks(tmp_path, capsys):
    spec = write(tmp_path, SMALL)
    assert main(["check", str(spec)]) == EXIT_OK
    out = capsys.readouterr().out
    assert "phase 1 [0, 2):" in out and "reach  goal by 2" in out and "keep   arena" in out
    assert "[ok] phase [0, 2): reach 'goal' (F[0,2] goal) meets keep 'arena' (G[0,2.5] arena)" in out
    assert "[ok] initial state (-1, -0.5) is inside 'arena'" in out
    assert "all " in out and " checks pass" in out
    assert not (tmp_path / "out").exists()  # check simulates nothing, writes nothing


def test_check_failing_exits_1(tmp_path, capsys):
    spec = write(tmp_path, FAILS_CHECKS, "fails.toml")
    assert main(["check", str(spec)]) == EXIT_UNSATISFIED
    out = capsys.readouterr().out
    assert "[FAIL] phase [0, 1): reach 'far' (F[0,1] far) does not meet keep 'safe'" in out
    assert "[FAIL] initial state (3, 0) is outside 'safe'" in out
    assert "checks FAIL" in out
    # --x0 replaces the spec's states: (0, 0) is inside, only the geometry fails
    assert main(["check", str(spec), "--x0", "0,0"]) == EXIT_UNSATISFIED
    out = capsys.readouterr().out
    assert "initial state (0, 0) is inside 'safe'" in out and "(3, 0)" not in out


def test_run_refuses_an_infeasible_schedule_before_simulating(tmp_path, capsys):
    # ISSUE 3: a chain whose sets do not meet is refused before any simulation, with
    # one line naming the file, the key, the conjuncts and the gap; --force runs anyway
    spec = write(tmp_path, FAILS_CHECKS, "fails.toml")
    out_dir = tmp_path / "o"
    code = main(["run", str(spec), "--out", str(out_dir), "--no-plot", "--dt", "0.01"])
    assert code == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"{spec}: spec.formula: cannot be met as translated: phase [0, 1): reach 'far' (F[0,1] far)" in err
    assert "a gap of" in err and "--force" in err
    assert not out_dir.exists()  # nothing was simulated
    code = main(["run", str(spec), "--out", str(out_dir), "--no-plot", "--dt", "0.01", "--force"])
    assert code == EXIT_UNSATISFIED
    err = capsys.readouterr().err
    assert "warning:" in err and "spec.formula" in err and "Traceback" not in err
    assert (out_dir / "report.json").exists()


class _Terminal(io.StringIO):
    """A text stream that says it is a terminal."""

    def isatty(self) -> bool:
        return True


def test_progress_bar_on_a_terminal_only():
    # a tqdm bar on a terminal, redrawn in place, its line ended when the work is done
    stream = _Terminal()
    bar = Progress(stream, "running", delay=0.0)
    assert bar.enabled
    for done in range(3):
        bar(done, 2)
    text = stream.getvalue()
    last = text.split("\r")[-1]
    assert text.startswith("\rrunning:") and "0/2" in text and "2/2" in last and "100%" in last
    assert text.endswith("\n") and text.count("\n") == 1  # one line, ended once
    # not a terminal (a file, a pipe, CI): nothing at all, whatever the work
    quiet = io.StringIO()
    silent = Progress(quiet, "running", delay=0.0)
    assert not silent.enabled
    for done in range(3):
        silent(done, 2)
    assert quiet.getvalue() == ""


def test_short_work_shows_no_bar():
    # the bar appears only after SHOW_AFTER_SECONDS: a quick command prints nothing extra
    stream = _Terminal()
    bar = Progress(stream, "running")
    for done in range(11):
        bar(done, 10)
    assert stream.getvalue() == ""


def test_internal_error_exits_3_with_one_line(tmp_path, capsys, monkeypatch):
    spec = write(tmp_path, SMALL)

    def broken(*args, **kwargs):
        raise RuntimeError("boom\nsecond line")

    monkeypatch.setattr(stlqp.pipeline, "run", broken)
    monkeypatch.delenv("STLQP_TRACEBACK", raising=False)
    assert main(["run", str(spec), "--out", str(tmp_path / "o")]) == EXIT_INTERNAL
    err = capsys.readouterr().err
    assert err == "stlqp: internal error: RuntimeError: boom; second line\n"


def test_an_undiagnosed_value_error_is_an_internal_error_not_bad_input(tmp_path, capsys, monkeypatch):
    # bad input is what stlqp diagnosed (SpecError: FILE: KEY: ...); a ValueError from
    # somewhere inside is a bug and must not be reported as the user's fault
    spec = write(tmp_path, SMALL)

    def broken(*args, **kwargs):
        raise ValueError("operands could not be broadcast together")

    monkeypatch.setattr(stlqp.pipeline, "run", broken)
    monkeypatch.delenv("STLQP_TRACEBACK", raising=False)
    assert main(["run", str(spec), "--out", str(tmp_path / "o")]) == EXIT_INTERNAL
    assert capsys.readouterr().err == "stlqp: internal error: ValueError: operands could not be broadcast together\n"


def test_usage_errors_exit_2(capsys):
    assert main(["run"]) == EXIT_BAD_INPUT
    assert main(["frobnicate"]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("stlqp: ") for line in err)


def test_paper_subcommand_is_unchanged():
    args = build_parser().parse_args(["paper", "2", "--out", "x"])
    assert (args.command, args.which, args.out) == ("paper", "2", "x")
    args = build_parser().parse_args(["paper"])
    assert (args.which, args.out) == ("all", "out")


def test_installed_entry_point(tmp_path):
    spec = write(tmp_path, SMALL)
    proc = subprocess.run([str(STLQP), "check", str(spec)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "all " in proc.stdout and proc.stderr == ""


ENCLOSED_TARGET = """
[system]
model = "single_integrator"
state = ["x", "y"]
[input_limits]
box = [[-4, 4], [-4, 4]]
[sets.arena]
box = { lower = [-6, -6], upper = [6, 6] }
[sets.ringout]
ball = { center = [3, 0], radius = 1.2 }
[sets.ringin]
ball = { center = [3, 0], radius = 0.8 }
[sets.ringhole]
outside = "ringin"
[sets.ring]
all_of = ["ringout", "ringhole"]
[sets.no_ring]
outside = "ring"
[sets.safe]
all_of = ["arena", "no_ring"]
[sets.T]
ball = { center = [3, 0], radius = 0.5 }
[spec]
formula = "G[0,10] safe & F[0,10] T"
[simulation]
x0 = [[-4, 0]]
"""


def test_check_warns_when_no_bridge_chain_reaches_the_target(tmp_path, capsys):
    # the target sits inside a closed ring: every check of the formula passes, but no
    # collision-free way exists from x0, which check must say, not hide
    spec = write(tmp_path, ENCLOSED_TARGET, "ring.toml")
    assert main(["check", str(spec)]) == EXIT_OK  # the checks themselves pass
    out = capsys.readouterr().out
    assert "warning: bridging failed for 1 of 1 initial state(s)" in out and "all " in out


@pytest.mark.parametrize("name", ["scenario1", "scenario2", "scenario3", "unicycle", "visit3d", "river", "wall"])
def test_every_example_passes_check(name, capsys):
    # bridging that does not apply to a model (scenario 1: one input) is information, not a failure
    spec = Path(__file__).resolve().parents[1] / "examples" / f"{name}.toml"
    assert main(["check", str(spec)]) == EXIT_OK
    out = capsys.readouterr().out
    assert "FAIL" not in out
