"""The paper reproduction: every sound claim verified, the known failures of the paper shown."""

import json

import pytest

from stlqp.paper import format_claims, scenario1, scenario2, scenario3


def verdicts(result):
    return {(c.formulation, c.text): c.verified for c in result.claims}


def test_scenario1(tmp_path):
    res = scenario1(tmp_path, dt=1e-2, t_final=11.0)
    v = verdicts(res)
    assert all(ok for (form, _), ok in v.items() if form == "sound")
    # NOTES item 1: the paper's QP leaves S2 in a sampled-data loop
    assert v[("paper", "trajectories remain in S2 at all times")] is False
    assert (tmp_path / "scenario1.png").stat().st_size > 10_000
    data = json.loads((tmp_path / "scenario1.json").read_text())
    assert len(data["rows"]) == 8


def test_scenario2(tmp_path):
    res = scenario2(tmp_path, dt=1e-2)
    v = verdicts(res)
    assert all(ok for (form, _), ok in v.items() if form == "sound"), format_claims([res])
    rows = [r for r in res.rows if r["formulation"] == "sound"]
    assert len(rows) >= 6
    assert all(r["satisfied"] and r["robustness"] > 0 for r in rows)
    assert all(r["max_input"] <= 7.0 + 1e-9 for r in rows)


def test_scenario3(tmp_path):
    res = scenario3(tmp_path, dt=1e-2)
    v = verdicts(res)
    ours = "(b) stlqp from the formula"
    assert all(ok for (form, _), ok in v.items() if form == ours), format_claims([res])
    # NOTES item 6: the paper's bridging sets bring the state to their boundaries, not into C_i
    assert v[("(a) paper construction", "the robot visits C2, C3, C4 and C1 in their windows")] is False
    assert v[("(a) paper construction", "the robot always remains in the safe set S_s")] is True
    for name in ("scenario3_setting.png", "scenario3a_snapshots_1-4.png", "scenario3b_snapshots_5-8.png"):
        assert (tmp_path / name).exists()


def test_python_constants_agree_with_the_packaged_specs():
    import numpy as np

    from stlqp.paper import (
        SCENARIO1_STARTS, SCENARIO2_STARTS, SCENARIO3_FORMULA, SCENARIO3_STARTS, scenario3_sets, scenario_problem,
    )

    assert scenario_problem("1").x0 == SCENARIO1_STARTS
    assert scenario_problem("2").x0 == SCENARIO2_STARTS
    p3 = scenario_problem("3")
    assert p3.x0 == SCENARIO3_STARTS and p3.formula_text == SCENARIO3_FORMULA
    X = np.random.default_rng(0).uniform(-2.5, 2.5, (5000, 2))
    for name, exact in scenario3_sets().items():
        np.testing.assert_allclose(p3.sets[name].value(X), exact.value(X), atol=1e-12)
