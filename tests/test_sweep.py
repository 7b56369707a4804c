"""Monte Carlo sweeps on a local Dask cluster: reproducible whatever the number of workers."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed", reason="dask[distributed] runs the sweeps")

from stlqp.cli import main
from stlqp.sets.smooth import Ball
from stlqp.sweep import (
    CHUNK_LIMITS,
    CHUNK_MEMORY,
    default_chunk_size,
    run_sweep,
    sample_initial_states,
    wilson_interval,
)

SPEC = str(Path(__file__).resolve().parents[1] / "examples" / "scenario2.toml")


def test_wilson_interval_closed_form():
    # n = 10, 5 successes: centre (0.5 + 1.9208/10) / 1.38416 = 0.5, half-width 0.2662 (textbook value)
    low, high = wilson_interval(5, 10)
    assert (low, high) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson_interval(10, 10)[1] == 1.0 and wilson_interval(10, 10)[0] == pytest.approx(0.7225, abs=1e-4)
    assert wilson_interval(0, 10)[0] == 0.0


def test_sampler_respects_region_and_exclusions():
    rng = np.random.default_rng(0)
    region, hole = Ball([0.0, 0.0], 2.0), Ball([0.5, 0.0], 0.5)
    X = sample_initial_states(2000, rng, dim=2, region=region, outside=[hole])
    assert X.shape == (2000, 2)
    assert np.all(region.value(X) <= 0) and np.all(hole.value(X) > 0)
    # uniform: the fraction in the right half matches the area ratio
    area_right = (math.pi * 4 / 2 - math.pi * 0.25) / (math.pi * 4 - math.pi * 0.25)
    assert abs(np.mean(X[:, 0] > 0) - area_right) < 0.04
    with pytest.raises(ValueError, match="box"):
        sample_initial_states(10, rng, dim=2, region=None)


def test_same_seed_same_report_with_one_and_two_workers():
    # chunks of 10: several tasks, so that the two workers really share the work
    kwargs = dict(outside=["S1"], box=([-10.0, -10.0], [30.0, 20.0]), seed=7, dt=0.05, chunk_size=10)
    one = run_sweep(SPEC, 45, workers=1, **kwargs)
    two = run_sweep(SPEC, 45, workers=2, **kwargs)
    assert json.dumps(one.to_dict()) == json.dumps(two.to_dict())
    assert one.samples == 45 and len(one.records) == 45
    assert [r.index for r in one.records] == list(range(45))
    assert all(Ball([10.0, 5.0], 10.0).value(np.array(r.x0)) > 0 for r in one.records)
    assert one.rate == one.satisfied / 45
    # the starts are the seed's draws (another seed, other starts), made before the work is split
    box = (np.array([-10.0, -10.0]), np.array([30.0, 20.0]))
    s1 = Ball([10.0, 5.0], 10.0)
    drawn = sample_initial_states(45, np.random.default_rng(7), dim=2, outside=[s1], box=box)
    assert [r.x0 for r in one.records] == [tuple(x) for x in drawn.tolist()]
    other = sample_initial_states(45, np.random.default_rng(8), dim=2, outside=[s1], box=box)
    assert not np.array_equal(other, drawn)


def test_cli_sweep_writes_report_and_histogram(tmp_path, capsys):
    code = main(
        [
            "sweep",
            SPEC,
            "--samples",
            "20",
            "--outside",
            "S1",
            "--box",
            "-10,30,-10,20",
            "--workers",
            "2",
            "--dt",
            "0.02",
            "--out",
            str(tmp_path),
        ]
    )
    data = json.loads((tmp_path / "sweep.json").read_text())
    assert code == (0 if data["satisfied"] == 20 else 1)
    assert capsys.readouterr().err == ""  # no progress bar off a terminal, no warning from Dask
    assert {"rate", "rate_low", "rate_high", "worst", "qp_failures", "robustness_quantiles"} <= set(data)
    assert (tmp_path / "robustness_hist.png").stat().st_size > 5000
    assert main(["sweep", SPEC, "--samples", "5", "--region", "nowhere"]) == 2
    assert main(["sweep", SPEC, "--samples", "5", "--box", "1,2"]) == 2


def test_default_chunk_size_fits_the_memory_budget():
    # scenario 2 at dt = 1 ms: 16,000 steps, 4 substeps, n = m = 2:
    # 16 * 4 * 64,001 + 80 * 16,000 bytes = 5,376,064 per start -> 99 starts in 512 MiB
    assert default_chunk_size(2, 2, 16.0, 1e-3, 4) == CHUNK_MEMORY // (16 * 4 * 64001 + 80 * 16000) == 99
    assert default_chunk_size(2, 2, 16.0, 0.5, 4) == CHUNK_LIMITS[1]  # short runs: the upper limit
    assert default_chunk_size(6, 6, 1000.0, 1e-3, 4) == CHUNK_LIMITS[0]  # long runs: the lower limit
    # independent of anything but the spec and dt (never of the number of workers)
    assert default_chunk_size(2, 2, 16.0, 1e-3, 4) == default_chunk_size(2, 2, 16.0, 1e-3, 4)


def test_a_diverging_start_is_recorded_and_the_others_still_evaluated():
    # scenario 1's plant is unstable: from x = (1e5, 1e5) the closed loop leaves the float
    # range. That start is 'diverged'; the start inside S2 next to it is still verified.
    from stlqp.io.spec import packaged_scenarios
    from stlqp.sweep_chunk import ChunkJob, SpecContent, evaluate_chunk

    spec = SpecContent.read(packaged_scenarios()["scenario1"])
    records = evaluate_chunk(ChunkJob(0, spec, 0.01, 0, 10, np.array([[1e5, 1e5], [-4.0, 0.6]])))
    assert [r.index for r in records] == [10, 11]
    far, near = records
    assert far.diverged and not far.satisfied and far.robustness == -math.inf
    assert not near.diverged and near.satisfied and near.robustness > 0


def test_the_sweep_figure_maps_the_starts_by_robustness():
    # beside the histogram, the sampled starts on two coordinates, satisfied (o) and not (x), coloured by robustness
    from stlqp.io.figures.sweep import robustness_histogram

    starts = np.array([[0.0, 0.0, 1.0], [1.0, 2.0, 0.0], [2.0, -1.0, 0.5]])
    fig = robustness_histogram(
        [0.05, -1.0, float("-inf")], "s", 1, 3, (1 / 3, 0.06, 0.79), starts, (0, 2), ("x", "y", "z")
    )
    hist, where, _colorbar = fig.axes
    assert (where.get_xlabel(), where.get_ylabel()) == ("x", "z")
    labels = [t.get_text() for t in where.get_legend().get_texts()]
    assert labels == ["satisfied", "not satisfied", "diverged"]
    offsets = [c.get_offsets().tolist() for c in where.collections]
    assert offsets == [[[0.0, 1.0]], [[1.0, 0.0]], [[2.0, 0.5]]]
    only = robustness_histogram([0.05, 0.05], "s", 2, 2, (1.0, 0.3, 1.0))  # no starts: the histogram alone
    assert len(only.axes) == 1


def test_a_start_whose_evaluation_raises_is_recorded_failed_and_the_chunk_goes_on(monkeypatch):
    # the batch raises, so every start is redone alone; the one whose run raises is 'failed' with its
    # message, the others are evaluated as without the failure (the one-at-a-time path, equal to rounding)
    import stlqp.pipeline
    import stlqp.sim.batch
    from stlqp.sweep_chunk import ChunkJob, SpecContent, evaluate_chunk

    spec = SpecContent.read(SPEC)
    starts = np.array([[-5.0, -5.0], [0.0, -8.0], [28.0, 2.0]])
    expected = evaluate_chunk(ChunkJob(0, spec, 0.1, 2, 0, starts))
    real_run = stlqp.pipeline.run

    def run(problem, x0s, **kwargs):
        if list(x0s[0]) == [0.0, -8.0]:
            raise RuntimeError("the solver library crashed\non two lines")
        return real_run(problem, x0s=x0s, **kwargs)

    def batch(*args, **kwargs):
        raise MemoryError("no room for the batch")

    monkeypatch.setattr(stlqp.pipeline, "run", run)
    monkeypatch.setattr(stlqp.sim.batch, "simulate_batch", batch)
    records = evaluate_chunk(ChunkJob(0, spec, 0.1, 2, 0, starts))
    assert [r.index for r in records] == [0, 1, 2] and all(r.point == 2 for r in records)
    failed = records[1]
    assert failed.failed and not failed.satisfied and failed.robustness == -math.inf
    assert failed.error == "RuntimeError: the solver library crashed on two lines"
    for got, want in zip([records[0], records[2]], [expected[0], expected[2]]):
        assert not got.failed and got.satisfied == want.satisfied
        assert got.robustness == pytest.approx(want.robustness, abs=1e-9)


def test_a_parameter_sweep_reports_each_value_and_reaches_the_controller(tmp_path):
    # each point's runs are those of the spec file with the value written in by hand (an independent
    # way to change it), the same starts at every point, and the value changes the verdict's numbers
    from stlqp.sweep_chunk import ChunkJob, SpecContent, evaluate_chunk

    out = tmp_path / "margins"
    args = ["sweep", SPEC, "--samples", "4", "--outside", "S1", "--box", "-10,30,-10,20", "--dt", "0.1"]
    code = main([*args, "--param", "controller.margin=0.03,0.12", "--workers", "1", "--out", str(out)])
    data = json.loads((out / "sweep.json").read_text())
    assert code == (0 if data["satisfied"] == 8 else 1) and data["samples"] == 8
    assert [p["key"] for p in data["parameters"]] == ["controller.margin"]
    assert [p["values"] for p in data["points"]] == [{"controller.margin": 0.03}, {"controller.margin": 0.12}]
    by_point = [[r for r in data["records"] if r["point"] == k] for k in (0, 1)]
    assert [r["x0"] for r in by_point[0]] == [r["x0"] for r in by_point[1]]  # common random numbers
    for k, margin in enumerate((0.03, 0.12)):
        hand = tmp_path / f"margin{k}.toml"
        hand.write_text(Path(SPEC).read_text().replace("[controller]\n", f"[controller]\nmargin = {margin}\n"))
        alone = evaluate_chunk(ChunkJob(0, SpecContent.read(hand), 0.1, 0, 0, np.array([r["x0"] for r in by_point[k]])))
        assert [r.robustness for r in alone] == [r["robustness"] for r in by_point[k]]
        point = data["points"][k]
        assert point["samples"] == 4 and point["satisfied"] == sum(r.satisfied for r in alone)
        assert point["least_robustness"] == min(r.robustness for r in alone)
    assert [r["robustness"] for r in by_point[0]] != [r["robustness"] for r in by_point[1]]
    assert (out / "parameters.png").stat().st_size > 5000
    lines = (out / "sweep-records.jsonl").read_text().splitlines()
    assert sorted(json.loads(line)["controller.margin"] for line in lines) == [0.03] * 4 + [0.12] * 4


def test_a_parameter_value_the_spec_refuses_is_one_line_before_any_work(capsys):
    code = main(["sweep", SPEC, "--param", "controller.margin=0.05,-1"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err
    assert err.startswith(f"stlqp: {SPEC}: controller.margin (with --param controller.margin=-1.0): ")
    assert main(["sweep", SPEC, "--param", "controller.dt=0.05,0.1", "--dt", "0.1"]) == 2
    assert "either with --dt or with --param controller.dt" in capsys.readouterr().err
    assert main(["sweep", SPEC, "--box", "-10,30,-10,20"]) == 2  # neither --samples nor --param
    assert "give --samples N" in capsys.readouterr().err
    assert main(["sweep", SPEC, "--samples", "3", "--box", "-10,30,-10,20", "--param-random", "3"]) == 2
    assert "--param-random draws points from the --param ranges" in capsys.readouterr().err


def test_the_parameter_figure_draws_rate_and_least_robustness_per_value():
    from stlqp.io.figures.sweep import parameter_figure

    rates = [(1.0, 0.8, 1.0), (0.5, 0.3, 0.7), (0.0, 0.0, 0.2)]
    fig = parameter_figure("s", ["controller.margin"], [[0.3], [0.1], [0.2]], rates, [0.05, -0.2, -math.inf])
    rate_ax, least_ax = fig.axes
    assert least_ax.get_xlabel() == "controller.margin"
    rate_line = rate_ax.containers[0].lines[0]  # the error bar's data line
    assert list(rate_line.get_xdata()) == [0.1, 0.2, 0.3] and list(rate_line.get_ydata()) == [50.0, 0.0, 100.0]
    finite, lost = [line for line in least_ax.get_lines() if line.get_label() != "robustness 0"]
    assert list(finite.get_xdata()) == [0.1, 0.3] and list(finite.get_ydata()) == [-0.2, 0.05]
    assert list(lost.get_xdata()) == [0.2] and lost.get_ydata()[0] < -0.2  # -inf at the bottom
    values = [[a, b] for a in (1.0, 2.0) for b in (0.1, 0.2, 0.4)]
    grid = parameter_figure("s", ["t", "dt"], values, [(k / 5, 0, 1) for k in range(6)], [0.1] * 6, grid=True)
    rate_map = grid.axes[0].get_images()[0].get_array()
    assert rate_map.shape == (3, 2) and rate_map[2, 1] == 100.0 and rate_map[0, 1] == 60.0  # row: dt, column: t


def test_a_disturbance_bound_is_a_parameter_and_its_safety_exits_are_counted(tmp_path):
    # --param disturbance.bound: with the nominal rows an adversarial disturbance pushes runs out of
    # the kept S1 at 0.5 and none at 0; with the robust rows none leaves at 0.5 (docs/robustness.md)
    base = Path(SPEC).read_text() + '\n[disturbance]\nbound = 0.0\nkind = "adversarial"\nrobust = '
    exits = {}
    for robust in ("false", "true"):
        spec = tmp_path / f"robust_{robust}.toml"
        spec.write_text(base + robust + "\n")
        out = tmp_path / robust
        args = ["sweep", str(spec), "--samples", "6", "--region", "S1", "--dt", "0.02", "--workers", "1"]
        main([*args, "--param", "disturbance.bound=0,0.5", "--out", str(out)])
        data = json.loads((out / "sweep.json").read_text())
        assert [p["values"] for p in data["points"]] == [{"disturbance.bound": 0}, {"disturbance.bound": 0.5}]
        exits[robust] = [sum(r["safety_exit"] for r in data["records"] if r["point"] == k) for k in (0, 1)]
        assert data["safety_exits"] == sum(exits[robust])
    assert exits["false"][0] == 0 and exits["false"][1] > 0
    assert exits["true"] == [0, 0]
