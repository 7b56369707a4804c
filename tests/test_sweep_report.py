"""The report of a sweep depends on its records only, in whatever order they come back."""

import json
import math
import random

from hypothesis import given, settings
from hypothesis import strategies as st

from stlqp.sweep_chunk import SweepRecord
from stlqp.sweep_report import summarise, wilson_interval

POINTS = ({"controller.margin": 0.02}, {"controller.margin": 0.1}, {"controller.margin": 0.2})


@st.composite
def sweeps(draw):
    """Records of a sweep of 3 parameter points with the same number of starts each."""
    starts = draw(st.integers(1, 12))
    records = []
    for point in range(len(POINTS)):
        for index in range(starts):
            kind = draw(st.sampled_from(["run", "run", "run", "diverged", "failed"]))
            x0 = (float(index), float(point))
            if kind == "run":
                rob = draw(st.floats(-5, 5))
                records.append(SweepRecord(index, x0, rob > 0, rob, draw(st.integers(0, 3)), 0.0, point=point))
            elif kind == "diverged":
                records.append(SweepRecord(index, x0, False, -math.inf, 0, 0.0, diverged=True, point=point))
            else:
                records.append(SweepRecord(index, x0, False, -math.inf, 0, 0.0, point=point, failed=True, error="E: x"))
    return records


def _report(records):
    return summarise(
        records,
        spec="s",
        sampler="box",
        seed=1,
        dt=None,
        worst=4,
        parameters=[{"key": "controller.margin"}],
        points=POINTS,
    )


@settings(max_examples=100, deadline=None)
@given(records=sweeps(), order=st.randoms(use_true_random=False))
def test_the_report_is_the_same_in_any_order_of_arrival(records, order: random.Random):
    shuffled = list(records)
    order.shuffle(shuffled)
    assert json.dumps(_report(shuffled).to_dict()) == json.dumps(_report(records).to_dict())


@settings(max_examples=100, deadline=None)
@given(records=sweeps())
def test_each_point_counts_its_own_runs(records):
    report = _report(records)
    assert report.samples == len(records) and len(report.points) == 3
    assert [(r.point, r.index) for r in report.records] == sorted((r.point, r.index) for r in records)
    for summary in report.points:
        mine = [r for r in records if r.point == summary.point]
        satisfied = sum(r.satisfied for r in mine)
        assert summary.values == POINTS[summary.point] and summary.samples == len(mine)
        assert summary.satisfied == satisfied and summary.rate == satisfied / len(mine)
        assert (summary.rate_low, summary.rate_high) == wilson_interval(satisfied, len(mine))
        assert summary.least_robustness == min(r.robustness for r in mine)
        assert summary.diverged == sum(r.diverged for r in mine) and summary.failed == sum(r.failed for r in mine)
    assert report.failed == sum(p.failed for p in report.points)
    assert [r.robustness for r in report.worst] == sorted(r.robustness for r in records)[:4]
    text = report.summary("spec.toml")
    assert "per parameter point:" in text and ("failed evaluations" in text) == (report.failed > 0)
    json.dumps(report.to_dict(), allow_nan=False)  # strict JSON: infinities as strings
    # quantiles are never NaN, also between runs of robustness -inf; they are sample values or between two
    values = sorted(r.robustness for r in records)
    for q in [*report.robustness_quantiles.values(), *(p.median_robustness for p in report.points)]:
        assert not math.isnan(q) and values[0] <= q <= values[-1]
