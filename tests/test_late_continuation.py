"""A run late for a deadline whose formula has a phase from ``t_final`` on, and a sweep chunk whose continuation raises.

``G[0,inf) arena & F[0,1] goal & G[1,2] goal`` with ``t_final = 2``: the schedule's last phase starts at ``t = 2``.
After the missed deadline the reach row keeps running to ``t_final`` (issue 12 item 3); it was added to that last
phase too, whose start is its deadline, and ``stlqp run --force`` ended with "internal error: ValueError: reach
task 'goal (late)': deadline 2.0 is not after the phase start 2.0". In a sweep the same exception, raised while
a batch result was continued, lost the whole chunk (every start of it recorded as failed with robustness -inf:
200 of team_5_di's 1,000 disturbed runs).
"""

from __future__ import annotations

import json
import math

import numpy as np

from stlqp.cli import main

LATE = """
name = "late with a phase from t_final on"
[system]
model = "single_integrator"
state = ["x", "y"]
[input_limits]
box = [[-1, 1], [-1, 1]]
[sets.arena]
box = { lower = [-10, -10], upper = [10, 10] }
[sets.goal]
ball = { center = [5, 0], radius = 0.5 }
[spec]
formula = "G[0,inf) arena & F[0,1] goal & G[1,2] goal"
[controller]
dt = 0.01
[simulation]
t_final = 2.0
x0 = [[0, 0]]
"""


def test_a_late_run_with_a_phase_from_t_final_on_keeps_its_row_running(tmp_path, capsys):
    spec = tmp_path / "late.toml"
    spec.write_text(LATE)
    code = main(["run", str(spec), "--force", "--no-plot", "--out", str(tmp_path / "out")])
    out = capsys.readouterr()
    assert code == 1, out.err
    assert "internal error" not in out.err
    assert "'goal by 1' missed: its reach row keeps running after the deadline (to t = 2)" in out.out
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["runs"][0]["satisfied"] is False


def test_a_start_whose_continuation_raises_is_redone_alone_and_the_chunk_kept(tmp_path, monkeypatch):
    import stlqp.pipeline as pipeline
    from stlqp.sweep_chunk import ChunkJob, SpecContent, evaluate_chunk

    spec = tmp_path / "late.toml"
    spec.write_text(LATE.replace("F[0,1] goal & G[1,2] goal", "F[0,1.9] goal & G[1.9,2] goal"))
    real = pipeline.continued
    broken = (4.0, 0.0)  # 0.5 from the goal: satisfied; the other start, 5 from it, misses and is continued

    def continued(problem, schedule, phases, traj, report, rates=None):
        if tuple(traj.x[0]) != broken and not report.satisfied:
            raise RuntimeError("a continuation that raises")
        return real(problem, schedule, phases, traj, report, rates)

    monkeypatch.setattr(pipeline, "continued", continued)
    starts = np.array([broken, (-0.5, 0.0)])
    records = evaluate_chunk(ChunkJob(0, SpecContent.read(spec), 0.01, 0, 0, starts))
    near, far = records
    assert near.satisfied and near.robustness > 0 and not near.failed  # kept, not lost with the chunk
    assert far.failed and far.robustness == -math.inf and "a continuation that raises" in far.error
