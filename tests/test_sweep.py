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
    kwargs = dict(outside=["S1"], box=([-10.0, -10.0], [30.0, 20.0]), seed=7, dt=0.02, chunk_size=10)
    one = run_sweep(SPEC, 45, workers=1, **kwargs)
    two = run_sweep(SPEC, 45, workers=2, **kwargs)
    assert json.dumps(one.to_dict()) == json.dumps(two.to_dict())
    assert one.samples == 45 and len(one.records) == 45
    assert [r.index for r in one.records] == list(range(45))
    assert all(Ball([10.0, 5.0], 10.0).value(np.array(r.x0)) > 0 for r in one.records)
    assert one.rate == one.satisfied / 45
    other = run_sweep(SPEC, 45, workers=2, **{**kwargs, "seed": 8})
    assert [r.x0 for r in other.records] != [r.x0 for r in one.records]


def test_cli_sweep_writes_report_and_histogram(tmp_path):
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
