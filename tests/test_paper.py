"""The paper reproduction: every counting claim verified, the known failures of the paper shown."""

import json

import pytest

from stlqp import cli, paper
from stlqp.paper import (
    VARIANT_A,
    VARIANT_B,
    Claim,
    ScenarioResult,
    deciding_claims,
    format_claims,
    run_scenarios,
    scenario1,
    scenario2,
    scenario3,
)


def verdicts(result):
    return {(c.formulation, c.text): c.verified for c in result.claims}


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    return tmp_path_factory.mktemp("paper")


@pytest.fixture(scope="module")
def results(out):
    """The three scenarios at a coarse dt (the real runs, shortened)."""
    return [scenario1(out, dt=1e-2, t_final=11.0), scenario2(out, dt=1e-2), scenario3(out, dt=1e-2)]


def test_scenario1(results, out):
    res = results[0]
    v = verdicts(res)
    assert all(ok for (form, _), ok in v.items() if form == "sound")
    # docs/method.md, "The two formulations": the paper's QP leaves S2 in a sampled-data loop
    assert v[("paper", "trajectories remain in S2 at all times")] is False
    assert (out / "scenario1.png").stat().st_size > 10_000
    data = json.loads((out / "scenario1.json").read_text())
    assert len(data["rows"]) == 8


def test_scenario2(results):
    res = results[1]
    v = verdicts(res)
    assert all(ok for (form, _), ok in v.items() if form == "sound" and "explanation" not in _), format_claims([res])
    rows = [r for r in res.rows if r["formulation"] == "sound"]
    assert len(rows) >= 6
    assert all(r["satisfied"] and r["robustness"] > 0 for r in rows)
    assert all(r["max_input"] <= 7.0 + 1e-9 for r in rows)


def test_scenario2_paper_qp_is_verified_only_thanks_to_the_fallback(results, out):
    res = results[1]
    paper_rows = [r for r in res.rows if r["formulation"] == "paper"]
    used = sum(r["qp"]["failures"] for r in paper_rows)
    assert used > 0  # the paper's QP is infeasible at some control instants
    formula = next(c for c in res.claims if c.formulation == "paper" and c.text.startswith("trajectories"))
    assert (formula.verified, formula.verdict) == (False, "via fallback")
    assert f"at {used} of {sum(r['qp']['solves'] for r in paper_rows)} steps" in formula.measured
    data = json.loads((out / "scenario2.json").read_text())
    saved = next(c for c in data["claims"] if c["formulation"] == "paper" and c["text"] == formula.text)
    assert (saved["verified"], saved["verdict"], saved["counts"]) == (False, "via fallback", False)
    assert "via fallback" in format_claims([res])


def test_scenario2_jump_comes_from_the_phase_switch_not_from_reaching_s1(results):
    res = results[1]
    explanation = [c for c in res.claims if "explanation" in c.text]
    assert len(explanation) == 2 and not any(c.verified or c.counts for c in explanation)
    assert all("phase switch at t = 5 s" in c.measured for c in explanation)
    jump = next(c for c in res.claims if c.formulation == "sound" and c.text == "the control input jumps at t = 5 s")
    assert jump.verified and "jump sizes range from" in jump.measured and "across these runs" in jump.measured


def test_scenario3(results, out):
    res = results[2]
    v = verdicts(res)
    assert all(ok for (form, _), ok in v.items() if form == VARIANT_B), format_claims([res])
    # docs/method.md, "Details the paper leaves out": the paper's bridging sets bring the state to their
    # boundaries, not into C_i
    assert v[(VARIANT_A, "the robot visits C2, C3, C4 and C1 in their windows")] is False
    assert v[(VARIANT_A, "the robot always remains in the safe set S_s")] is True
    assert "sound QP" in VARIANT_A
    for name in (
        "scenario3_setting.png",
        "scenario3a_snapshots_1-4.png",
        "scenario3b_snapshots_5-8.png",
        "scenario3a_input.png",
    ):
        assert (out / name).exists()


def test_scenario3_a_reports_reach_times_of_the_verified_formula(results, out):
    data = json.loads((out / "scenario3.json").read_text())
    rows_a = [r for r in data["rows"] if r["formulation"] == VARIANT_A]
    assert rows_a
    for row in rows_a:
        assert row["deadlines"] == {"C2 by 2": 2.0, "C3 by 4": 4.0, "C4 by 6": 6.0, "C1 by 8": 8.0}
        # never in an exact C_i within its window: first entries are late or never ("inf")
        assert all(t == "inf" or t > row["deadlines"][k] for k, t in row["reach_times"].items())
    assert any(t == "inf" for row in rows_a for t in row["reach_times"].values())


@pytest.mark.parametrize("index, stem", [(0, "scenario1"), (1, "scenario2"), (2, "scenario3")])
def test_json_records_parameters_and_versions(results, out, index, stem):
    data = json.loads((out / f"{stem}.json").read_text())
    assert data["parameters"]["dt"] == 1e-2
    assert "margin" in data["parameters"]
    for options in data["parameters"]["controllers"].values():
        assert {"mu", "gains", "formulation", "cbf_gain"} <= set(options)
    assert {"stlqp", "numpy", "scipy", "daqp", "python"} <= set(data["versions"])
    assert all("counts" in c and "verdict" in c for c in data["claims"])


def test_counting_claims_are_stlqps_own_guarantees(results):
    for claim in (c for r in results for c in r.claims):
        own = claim.formulation in ("sound", VARIANT_B) and "explanation" not in claim.text
        assert claim.counts == own, claim
    assert deciding_claims(results) == [c for r in results for c in r.claims if c.counts]


def _fake(*claims):
    return ScenarioResult("fake", tuple(claims), ())


def _exit_code(monkeypatch, tmp_path, results):
    monkeypatch.setattr(paper, "run_scenarios", lambda which, out_dir: results)
    return cli.main(["paper", "1", "--out", str(tmp_path)])


def test_exit_code_depends_on_exactly_the_counting_claims(monkeypatch, tmp_path, capsys):
    def claim(counts, verified, verdict=""):
        return Claim("x", "a claim", "f", verified, "m", counts, verdict)

    failing_paper = [claim(False, False), claim(False, False, "via fallback")]
    assert _exit_code(monkeypatch, tmp_path, [_fake(claim(True, True), *failing_paper)]) == cli.EXIT_OK
    assert (
        _exit_code(monkeypatch, tmp_path, [_fake(claim(True, True)), _fake(claim(True, False))]) == cli.EXIT_UNSATISFIED
    )
    assert _exit_code(monkeypatch, tmp_path, [_fake(claim(True, False, "via fallback"))]) == cli.EXIT_UNSATISFIED
    assert "via fallback" in capsys.readouterr().out


def test_exit_code_of_the_real_runs(monkeypatch, tmp_path, results, capsys):
    # scenario 3 (b) counts: the exit code is not decided by the formulation "sound" alone
    assert any(c.formulation == VARIANT_B for c in deciding_claims(results))
    assert _exit_code(monkeypatch, tmp_path, results) == cli.EXIT_OK
    broken = Claim("3", "x", VARIANT_B, False, "m", True)
    tampered = results[:2] + [ScenarioResult("s3", results[2].claims + (broken,), ())]
    assert _exit_code(monkeypatch, tmp_path, tampered) == cli.EXIT_UNSATISFIED


def test_claim_verdict_must_agree_with_verified():
    with pytest.raises(ValueError):
        Claim("1", "t", "sound", True, "m", True, "via fallback")
    assert Claim.judged("1", "t", "paper", True, "m", False, (3, 40)).verdict == "via fallback"
    assert "at 3 of 40 steps (7.5 %)" in Claim.judged("1", "t", "paper", True, "m", False, (3, 40)).measured
    assert Claim.judged("1", "t", "paper", False, "m", False, (3, 40)).verdict == "NOT verified"


def test_run_scenarios_writes_the_claims_table(monkeypatch, tmp_path):
    fake = _fake(Claim("1", "a claim", "sound", True, "measured", True))
    monkeypatch.setattr(paper, "SCENARIOS", {"1": lambda out_dir: fake})
    got = run_scenarios("1", tmp_path)
    text = (tmp_path / "claims.md").read_text()
    assert format_claims([fake]) in text
    assert got[-1].files[-1] == str(tmp_path / "claims.md")


def test_python_constants_agree_with_the_packaged_specs():
    import numpy as np

    from stlqp.paper import (
        SCENARIO1_STARTS,
        SCENARIO2_STARTS,
        SCENARIO3_FORMULA,
        SCENARIO3_STARTS,
        scenario3_sets,
        scenario_problem,
    )

    assert scenario_problem("1").x0 == SCENARIO1_STARTS
    assert scenario_problem("2").x0 == SCENARIO2_STARTS
    p3 = scenario_problem("3")
    assert p3.x0 == SCENARIO3_STARTS and p3.formula_text == SCENARIO3_FORMULA
    X = np.random.default_rng(0).uniform(-2.5, 2.5, (5000, 2))
    for name, exact in scenario3_sets().items():
        np.testing.assert_allclose(p3.sets[name].value(X), exact.value(X), atol=1e-12)
