"""Malformed and hostile spec files through the command line.

Every case must give exit code 2 and exactly one line on stderr that names
the file and the offending key, never a traceback, and must create no file
(the hostile ones try to run code that would create ``PWNED``). Most cases
run in-process through ``stlqp.cli.main``; a handful run the installed
``stlqp`` command as subprocesses, in parallel.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from stlqp.cli import EXIT_BAD_INPUT, EXIT_OK, main

STLQP = Path(sys.executable).with_name("stlqp")

BASE = textwrap.dedent("""
    name = "base"
    [system]
    model = "single_integrator"
    state = ["x", "y"]
    [input_limits]
    box = [[-2, 2], [-2, 2]]
    [sets.A]
    ball = { center = [1, 0], radius = 0.5 }
    [sets.B]
    ball = { center = [0, 0], radius = 3 }
    [spec]
    formula = "G[0,2] B & F[0,2] A"
    [controller]
    dt = 0.01
    [simulation]
    t_final = 2.5
    x0 = [[0, 0]]
""")

EXPR_SYSTEM = textwrap.dedent("""
    [system]
    state = ["x", "y"]
    f = ["0", "0"]
    g = [["1", "0"], ["0", "1"]]
""")


def replace(old: str, new: str, base: str = BASE) -> str:
    assert old in base, old
    return base.replace(old, new, 1)


def drop(section: str) -> str:
    """BASE without the table ``[section]`` (up to the next table)."""
    lines = BASE.splitlines()
    out, skipping = [], False
    for line in lines:
        if line.startswith("["):
            skipping = line.strip() == f"[{section}]"
        if not skipping:
            out.append(line)
    return "\n".join(out) + "\n"


def with_expr_system(base: str = BASE) -> str:
    return replace('[system]\nmodel = "single_integrator"\nstate = ["x", "y"]\n', EXPR_SYSTEM, base)


def add_set(body: str, formula: str | None = None) -> str:
    text = BASE + textwrap.dedent(body)
    if formula is not None:
        text = replace('formula = "G[0,2] B & F[0,2] A"', f'formula = "{formula}"', text)
    return text


PWN = "__import__('os').system('touch PWNED')"

# (id, spec text, key the message must name, hostile)
CASES = [
    # missing keys
    ("missing_system", drop("system"), "system", False),
    (
        "missing_sets",
        "\n".join(l for l in BASE.splitlines() if not l.startswith(("[sets", "ball"))) + "\n",
        "sets",
        False,
    ),
    ("missing_spec", drop("spec"), "spec", False),
    ("missing_formula", replace('formula = "G[0,2] B & F[0,2] A"', ""), "spec.formula", False),
    ("missing_state", replace('state = ["x", "y"]', ""), "system.state", False),
    (
        "missing_radius",
        replace("ball = { center = [1, 0], radius = 0.5 }", "ball = { center = [1, 0] }"),
        "sets.A.ball.radius",
        False,
    ),
    ("missing_g", replace('g = [["1", "0"], ["0", "1"]]', "", with_expr_system()), "system.g", False),
    ("missing_kind", replace("ball = { center = [1, 0], radius = 0.5 }", ""), "sets.A", False),
    # unknown keys (typos)
    ("typo_top", replace("[controller]", "[controler]"), "controler", False),
    ("typo_option", replace("dt = 0.01", 'dt = 0.01\ngain = "tight"'), "controller.gain", False),
    ("typo_field", replace("center = [1, 0]", "centre = [1, 0]"), "sets.A.ball.centre", False),
    (
        "typo_kind",
        replace("ball = { center = [1, 0], radius = 0.5 }", "circle = { center = [1, 0], radius = 0.5 }"),
        "sets.A.circle",
        False,
    ),
    (
        "two_kinds",
        replace("ball = { center = [1, 0], radius = 0.5 }", 'ball = { center = [1, 0], radius = 0.5 }\nexpr = "x"'),
        "sets.A",
        False,
    ),
    # wrong types
    ("radius_string", replace("radius = 0.5", 'radius = "one"'), "sets.A.ball.radius", False),
    ("radius_bool", replace("radius = 0.5", "radius = true"), "sets.A.ball.radius", False),
    ("mu_string", replace("dt = 0.01", 'dt = 0.01\nmu = "5"'), "controller.mu", False),
    ("strict_string", replace("dt = 0.01", 'dt = 0.01\nstrict = "yes"'), "controller.strict", False),
    ("state_not_list", replace('state = ["x", "y"]', 'state = "x, y"'), "system.state", False),
    (
        "system_not_table",
        replace('[system]\nmodel = "single_integrator"\nstate = ["x", "y"]\n', "system = 3\n"),
        "system",
        False,
    ),
    ("x0_flat", replace("x0 = [[0, 0]]", "x0 = [0, 0]"), "simulation.x0", False),
    # bad values and options
    ("negative_radius", replace("radius = 0.5", "radius = -1"), "sets.A.ball.radius", False),
    ("bad_formulation", replace("dt = 0.01", 'dt = 0.01\nformulation = "robust"'), "controller.formulation", False),
    ("mu_one", replace("dt = 0.01", "dt = 0.01\nmu = 1"), "controller.mu", False),
    ("dt_negative", replace("dt = 0.01", "dt = -0.01"), "controller.dt", False),
    ("dt_too_long", replace("dt = 0.01", "dt = 5"), "controller.dt", False),
    ("unknown_model", replace('model = "single_integrator"', 'model = "double_integrator"'), "system.model", False),
    ("model_and_f", replace('state = ["x", "y"]', 'state = ["x", "y"]\nf = ["0", "0"]'), "system.f", False),
    ("norm_p3", add_set("[sets.N]\nnorm_ball = { center = [0, 0], radius = 1, p = 3 }\n"), "sets.N.norm_ball.p", False),
    (
        "ellipse_axis",
        add_set("[sets.E]\nellipse = { center = [0, 0], semi_axes = [1, -2] }\n"),
        "sets.E.ellipse.semi_axes[1]",
        False,
    ),
    ("box_reversed", replace("box = [[-2, 2], [-2, 2]]", "box = [[2, -2], [-2, 2]]"), "input_limits.box[0]", False),
    ("halfspace_zero", add_set("[sets.H]\nhalfspace = { a = [0, 0], b = 1 }\n"), "sets.H.halfspace.a", False),
    ("reserved_name", add_set("[sets.G]\nball = { center = [0, 0], radius = 1 }\n"), "sets.G", False),
    (
        "empty_polytope",
        replace("box = [[-2, 2], [-2, 2]]", "A = [[1, 0], [-1, 0]]\nb = [-1, -1]"),
        "input_limits",
        False,
    ),
    (
        "limits_box_and_A",
        replace("box = [[-2, 2], [-2, 2]]", "box = [[-2, 2], [-2, 2]]\nA = [[1, 0]]\nb = [1]"),
        "input_limits.box",
        False,
    ),
    # dimension mismatches
    ("center_length", replace("center = [1, 0]", "center = [1, 0, 0]"), "sets.A.ball.center", False),
    (
        "g_rows",
        replace('g = [["1", "0"], ["0", "1"]]', 'g = [["1", "0"], ["0", "1"], ["1", "1"]]', with_expr_system()),
        "system.g",
        False,
    ),
    (
        "g_ragged",
        replace('g = [["1", "0"], ["0", "1"]]', 'g = [["1", "0"], ["0"]]', with_expr_system()),
        "system.g",
        False,
    ),
    ("f_length", replace('f = ["0", "0"]', 'f = ["0"]', with_expr_system()), "system.f", False),
    ("box_length", replace("box = [[-2, 2], [-2, 2]]", "box = [[-2, 2], [-2, 2], [-1, 1]]"), "input_limits.box", False),
    (
        "box_vs_g_inputs",
        replace("box = [[-2, 2], [-2, 2]]", "box = [[-2, 2]]", with_expr_system()),
        "input_limits.box",
        False,
    ),
    ("x0_length", replace("x0 = [[0, 0]]", "x0 = [[0, 0, 0]]"), "simulation.x0[0]", False),
    (
        "polytope_b_length",
        add_set("[sets.P]\npolytope = { A = [[1, 0], [0, 1]], b = [1] }\n"),
        "sets.P.polytope.b",
        False,
    ),
    # [disturbance] (issue 13 item 2)
    ("disturbance_negative", BASE + "[disturbance]\nbound = -0.1\n", "disturbance.bound", False),
    ("disturbance_kind", BASE + '[disturbance]\nbound = 0.1\nkind = "gusty"\n', "disturbance.kind", False),
    ("disturbance_norm", BASE + '[disturbance]\nbound = 0.1\nnorm = "l7"\n', "disturbance.norm", False),
    ("disturbance_no_bound", BASE + '[disturbance]\nkind = "uniform"\n', "disturbance.bound", False),
    ("disturbance_typo", BASE + "[disturbance]\nbound = 0.1\nbond = 1\n", "disturbance.bond", False),
    ("disturbance_seed", BASE + "[disturbance]\nbound = 0.1\nseed = -3\n", "disturbance.seed", False),
    (
        "disturbance_direction",
        BASE + "[disturbance]\nbound = 0.1\ndirection = [1, 0, 0]\n",
        "disturbance.direction",
        False,
    ),
    ("disturbance_robust", BASE + '[disturbance]\nbound = 0.1\nrobust = "yes"\n', "disturbance.robust", False),
    # NaN and inf
    ("nan_center", replace("center = [1, 0]", "center = [1, nan]"), "sets.A.ball.center[1]", False),
    ("inf_t_final", replace("t_final = 2.5", "t_final = inf"), "simulation.t_final", False),
    (
        "minus_inf_box",
        replace("box = [[-2, 2], [-2, 2]]", "box = [[-inf, 2], [-2, 2]]"),
        "input_limits.box[0][0]",
        False,
    ),
    ("nan_x0", replace("x0 = [[0, 0]]", "x0 = [[nan, 0]]"), "simulation.x0[0][0]", False),
    ("nan_mu", replace("dt = 0.01", "dt = 0.01\nmu = nan"), "controller.mu", False),
    # formulas
    ("empty_formula", replace('formula = "G[0,2] B & F[0,2] A"', 'formula = ""'), "spec.formula", False),
    ("blank_formula", replace('formula = "G[0,2] B & F[0,2] A"', 'formula = "   "'), "spec.formula", False),
    (
        "nested_formula",
        replace('formula = "G[0,2] B & F[0,2] A"', 'formula = "G[0,2] (A U[0,1] B)"'),
        "spec.formula",
        False,
    ),
    (
        "unbounded_patrol",
        replace('formula = "G[0,2] B & F[0,2] A"', 'formula = "G[0,inf) F[0,1] A"'),
        "spec.formula",
        False,
    ),
    ("negated_until", replace('formula = "G[0,2] B & F[0,2] A"', 'formula = "!(B U[0,2] A)"'), "spec.formula", False),
    (
        "eventually_unbounded",
        replace('formula = "G[0,2] B & F[0,2] A"', 'formula = "F[0,inf) A"'),
        "spec.formula",
        False,
    ),
    ("syntax_error", replace('formula = "G[0,2] B & F[0,2] A"', 'formula = "F[0,2 A"'), "spec.formula", False),
    ("formula_not_string", replace('formula = "G[0,2] B & F[0,2] A"', "formula = 3"), "spec.formula", False),
    ("unknown_set_formula", replace('formula = "G[0,2] B & F[0,2] A"', 'formula = "F[0,2] C"'), "spec.formula", False),
    ("unknown_set_outside", add_set('[sets.O]\noutside = "Nope"\n'), "sets.O.outside", False),
    ("unknown_set_all_of", add_set('[sets.O]\nall_of = ["A", "Bee"]\n'), "sets.O.all_of[1]", False),
    ("reference_cycle", add_set('[sets.P]\nall_of = ["A", "Q"]\n[sets.Q]\noutside = "P"\n'), "sets.Q.outside", False),
    ("nonsmooth_expr_used", add_set('[sets.E]\nexpr = "abs(x) + abs(y) - 1"\n', "F[0,2] E"), "sets.E", False),
    # unsafe expressions (hostile: would create PWNED)
    ("unsafe_f", replace('f = ["0", "0"]', f'f = ["{PWN}", "0"]', with_expr_system()), "system.f[0]", True),
    (
        "unsafe_g",
        replace(
            'g = [["1", "0"], ["0", "1"]]',
            'g = [["exec(\'open(\\"PWNED\\", \\"w\\")\')", "0"], ["0", "1"]]',
            with_expr_system(),
        ),
        "system.g[0][0]",
        True,
    ),
    ("unsafe_expr_set", add_set(f'[sets.E]\nexpr = "{PWN}"\n'), "sets.E.expr", True),
    ("unsafe_open", add_set("[sets.E]\nexpr = \"open('PWNED', 'w')\"\n"), "sets.E.expr", True),
    ("unsafe_dunder", add_set('[sets.E]\nexpr = "().__class__.__bases__[0].__subclasses__()"\n'), "sets.E.expr", True),
    (
        "unsafe_lambda",
        add_set("[sets.E]\nexpr = \"(lambda: __import__('os').system('touch PWNED'))()\"\n"),
        "sets.E.expr",
        True,
    ),
    ("unsafe_state_name", replace('state = ["x", "y"]', 'state = ["__import__", "y"]'), "system.state", True),
    ("huge_exponent", add_set('[sets.E]\nexpr = "9**9**9**9 + x"\n'), "sets.E.expr", True),
    ("unknown_name_expr", add_set('[sets.E]\nexpr = "x + z"\n'), "sets.E.expr", False),
    # values the method cannot take (found by an adversarial review)
    (
        "time_beyond_limit",
        replace('formula = "G[0,2] B & F[0,2] A"', 'formula = "F[0,1e300] A"'),
        "spec.formula",
        False,
    ),
    (
        "start_beyond_limit",
        replace('formula = "G[0,2] B & F[0,2] A"', 'formula = "G[1e300,inf) B"'),
        "spec.formula",
        False,
    ),
    ("time_overflows", replace('formula = "G[0,2] B & F[0,2] A"', 'formula = "F[0,1e400] A"'), "spec.formula", False),
    # sampled semantics (spec.semantics, spec.sample_every)
    (
        "semantics_unknown",
        replace('formula = "G[0,2] B & F[0,2] A"', 'formula = "G[0,2] B & F[0,2] A"\nsemantics = "discrete"'),
        "spec.semantics",
        False,
    ),
    (
        "sampled_without_period",
        replace('formula = "G[0,2] B & F[0,2] A"', 'formula = "G[0,2] B & F[0,2] A"\nsemantics = "sampled"'),
        "spec.semantics",
        False,
    ),
    (
        "period_without_sampled",
        replace('formula = "G[0,2] B & F[0,2] A"', 'formula = "G[0,2] B & F[0,2] A"\nsample_every = 1'),
        "spec.sample_every",
        False,
    ),
    (
        "period_off_the_control_grid",
        replace(
            'formula = "G[0,2] B & F[0,2] A"',
            'formula = "G[0,2] B & F[0,2] A"\nsemantics = "sampled"\nsample_every = 0.015',
        ),
        "spec.sample_every",
        False,
    ),
    (
        "period_negative",
        replace(
            'formula = "G[0,2] B & F[0,2] A"',
            'formula = "G[0,2] B & F[0,2] A"\nsemantics = "sampled"\nsample_every = -1',
        ),
        "spec.sample_every",
        False,
    ),
    (
        "sampled_nested_temporal",
        replace(
            'formula = "G[0,2] B & F[0,2] A"',
            'formula = "G[0,2] B & F[0,2] G[0,1] A"\nsemantics = "sampled"\nsample_every = 0.5',
        ),
        "spec.formula",
        False,
    ),
    (
        "sampled_no_instant_in_window",
        replace(
            'formula = "G[0,2] B & F[0,2] A"',
            'formula = "G[0,2] B & F[0.2,0.4] A"\nsemantics = "sampled"\nsample_every = 0.5',
        ),
        "spec.formula",
        False,
    ),
    (
        "sampled_double_integrator_not_at_rest",  # stepping paths of a double integrator start at rest
        (Path(__file__).resolve().parent.parent / "examples" / "stlpy_stepping_stones_di.toml")
        .read_text()
        .replace("x0 = [[2.0, 1.3, 0, 0]", "x0 = [[2.0, 1.3, 0.5, 0]"),
        "spec.formula",
        False,
    ),
    ("mu_huge", replace("dt = 0.01", "dt = 0.01\nmu = 1e308"), "controller", False),
    ("dt_tiny", replace("dt = 0.01", "dt = 1e-12"), "controller.dt", False),
    ("dt_subnormal", replace("dt = 0.01", "dt = 5e-324"), "controller.dt", False),
    ("t_final_huge", replace("t_final = 2.5", "t_final = 1e9"), "controller.dt", False),
    ("substeps_huge", replace("t_final = 2.5", "t_final = 2.5\nsubsteps = 1000000000"), "simulation.substeps", False),
    (
        "ellipse_subnormal",
        add_set("[sets.E]\nellipse = { center = [0, 0], semi_axes = [1e-320, 1] }\n", "F[0,2] E"),
        "sets.E.ellipse",
        False,
    ),
    (
        "ellipse_huge_ratio",
        add_set("[sets.E]\nellipse = { center = [0, 0], semi_axes = [1e200, 1e-200] }\n", "F[0,2] E"),
        "sets.E.ellipse",
        False,
    ),
    ("integer_5000_digits", replace("radius = 0.5", "radius = 1" + "0" * 5000), "file", False),
    # not TOML
    ("not_toml", BASE + "this is not = = toml\n", "line", False),
    ("not_toml_json", '{"system": {"model": "single_integrator"}}\n', "line", False),
    ("duplicate_table", BASE + '[system]\nmodel = "single_integrator"\n', "line", False),
]


def test_the_base_spec_is_valid(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "base.toml"
    path.write_text(BASE)
    assert main(["check", str(path)]) == EXIT_OK
    path.write_text(with_expr_system())
    assert main(["run", str(path), "--out", str(tmp_path / "o"), "--no-plot"]) == EXIT_OK
    capsys.readouterr()


def assert_one_clear_line(code: int, out: str, err: str, path: str, key: str) -> None:
    assert code == EXIT_BAD_INPUT, (code, out, err)
    assert "Traceback" not in out and "Traceback" not in err
    lines = err.splitlines()
    assert len(lines) == 1, err
    line = lines[0]
    assert line.startswith(f"stlqp: {path}: "), line
    assert f": {key}" in line, (key, line)
    assert out == ""


@pytest.mark.parametrize("case, text, key, hostile", CASES, ids=[c[0] for c in CASES])
def test_bad_spec_in_process(case, text, key, hostile, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / f"{case}.toml"
    path.write_text(text)
    code = main(["run", str(path)])
    captured = capsys.readouterr()
    assert_one_clear_line(code, captured.out, captured.err, str(path), key)
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]  # no PWNED, no out/
    if not key.startswith("line"):
        # check reads the file the same way
        assert main(["check", str(path)]) == EXIT_BAD_INPUT
        again = capsys.readouterr()
        assert again.err == captured.err and again.out == ""


def test_unknown_key_suggests_the_closest(tmp_path, capsys):
    path = tmp_path / "typo.toml"
    path.write_text(replace("radius = 0.5", "radus = 0.5"))
    assert main(["run", str(path)]) == EXIT_BAD_INPUT
    assert capsys.readouterr().err.strip() == f"stlqp: {path}: sets.A.ball.radus: unknown key; did you mean 'radius'?"


def test_messages_say_what_is_wrong(tmp_path, capsys):
    expected = {
        "negative_radius": "sets.A.ball.radius: must be a positive number, got -1",
        "center_length": "sets.A.ball.center: has 3 entries, expected 2 (one per state: x, y)",
        "nan_center": "sets.A.ball.center[1]: must be a finite number, got nan",
        "empty_formula": "spec.formula: must not be empty",
        "unknown_set_formula": "unknown set 'C'; known sets: A, B",
        "nested_formula": "G over until ('A U[0,1] B') is not planned",
        "unbounded_patrol": "unrolls into infinitely many visits; bound it",
        "negated_until": "a negated until '!(P U Q)' (a release) is not planned",
        "empty_polytope": "input_limits: the input polytope A u <= b is empty",
        "unsafe_f": "attribute access ('.') is not allowed",
        "typo_top": "controler: unknown key; did you mean 'controller'?",
        "x0_length": "simulation.x0[0]: has 3 entries, expected 2",
        "g_rows": "system.g: has 3 rows, the state has 2",
        "syntax_error": "spec.formula: syntax error at position",
        "reference_cycle": "reference cycle P -> Q -> P",
        "dt_too_long": "controller.dt: must be smaller than simulation.t_final",
    }
    table = {c[0]: c[1] for c in CASES}
    for case, message in expected.items():
        path = tmp_path / f"{case}.toml"
        path.write_text(table[case])
        assert main(["check", str(path)]) == EXIT_BAD_INPUT
        err = capsys.readouterr().err
        assert message in err, (case, err)


def test_bad_command_line_values(tmp_path, capsys):
    path = tmp_path / "base.toml"
    path.write_text(BASE)
    for args, key in [
        (["--x0", "1,2,3"], "--x0"),
        (["--x0", "1,zwei"], "--x0"),
        (["--x0", "1,nan"], "--x0"),
        (["--x0", "0,0", "--x0", "1"], "--x0 #2"),
        (["--dt", "0"], "--dt"),
        (["--dt", "-1"], "--dt"),
        (["--dt", "fast"], "--dt"),
        (["--dt", "100"], "--dt"),
    ]:
        code = main(["run", str(path), "--out", str(tmp_path / "o"), *args])
        captured = capsys.readouterr()
        assert_one_clear_line(code, captured.out, captured.err, str(path), key)
        assert not (tmp_path / "o").exists()
    no_x0 = tmp_path / "nox0.toml"
    no_x0.write_text(replace("x0 = [[0, 0]]", ""))
    code = main(["run", str(no_x0), "--out", str(tmp_path / "o")])
    captured = capsys.readouterr()
    assert_one_clear_line(code, captured.out, captured.err, str(no_x0), "simulation.x0")


def test_unreadable_files(tmp_path, capsys):
    cases = [
        (tmp_path / "missing.toml", "file: cannot read: No such file or directory"),
        (tmp_path, "file: is a directory, not a spec file"),
    ]
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b'name = "\xff\xfe"\n')
    cases.append((binary, "file: not UTF-8 text"))
    huge = tmp_path / "huge.toml"
    huge.write_text("# " + "x" * 1_000_001 + "\n")
    cases.append((huge, "file: larger than"))
    for path, message in cases:
        code = main(["run", str(path), "--out", str(tmp_path / "o")])
        captured = capsys.readouterr()
        assert_one_clear_line(code, captured.out, captured.err, str(path), "file")
        assert message in captured.err


def test_a_fifo_is_refused_without_blocking(tmp_path, capsys):
    fifo = tmp_path / "spec.toml"
    os.mkfifo(fifo)  # opening it for reading would block until a writer comes
    code = main(["check", str(fifo)])
    captured = capsys.readouterr()
    assert_one_clear_line(code, captured.out, captured.err, str(fifo), "file")
    assert "not a regular file" in captured.err


def test_a_byte_order_mark_is_accepted(tmp_path, capsys):
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + BASE.encode())
    assert main(["check", str(path)]) == EXIT_OK


def test_bad_output_folders_are_refused_before_any_work(tmp_path, capsys):
    path = tmp_path / "base.toml"
    path.write_text(BASE)
    regular = tmp_path / "a_file"
    regular.write_text("")
    for out in (regular, regular / "sub"):
        code = main(["run", str(path), "--out", str(out), "--no-plot"])
        captured = capsys.readouterr()
        assert_one_clear_line(code, captured.out, captured.err, str(path), "--out")


@pytest.mark.parametrize(
    "args, key",
    [(["--dt", "1e-12"], "--dt"), (["--dt", "5e-324"], "--dt")],
)
def test_too_many_control_steps_on_the_command_line(args, key, tmp_path, capsys):
    path = tmp_path / "base.toml"
    path.write_text(BASE)
    code = main(["run", str(path), "--out", str(tmp_path / "o"), *args])
    captured = capsys.readouterr()
    assert_one_clear_line(code, captured.out, captured.err, str(path), key)
    assert "control steps per run" in captured.err


@pytest.mark.parametrize(
    "name, text",
    [
        (
            "huge normal",
            add_set("[sets.H]\nhalfspace = { a = [1e200, 1e200], b = 1e200 }\n", "G[0,2] B & F[0,2] A & G[0,2] H"),
        ),
        (
            "tiny normal",
            add_set("[sets.H]\nhalfspace = { a = [1e-300, 0], b = 1e-300 }\n", "G[0,2] B & F[0,2] A & G[0,2] H"),
        ),
        (
            "distance-like expression at its centre",
            replace("ball = { center = [0, 0], radius = 3 }", 'expr = "sqrt(x**2 + y**2) - 3"'),
        ),
    ],
)
def test_badly_scaled_but_valid_sets_work(name, text, tmp_path, capsys):
    # x + y <= 1 written with huge or tiny numbers is still x + y <= 1 (norms without
    # overflow); the centre of sqrt(x^2 + y^2) - 3 has a 0/0 gradient, taken as 0
    path = tmp_path / "ok.toml"
    path.write_text(text)
    assert main(["run", str(path), "--out", str(tmp_path / "o"), "--no-plot"]) == EXIT_OK, name
    assert capsys.readouterr().err == ""


def test_nan_from_the_model_is_one_line_without_numpy_warnings(tmp_path, capsys):
    # undefined at the initial state: refused before any simulation (it used to diverge at t = 0, exit 1)
    text = replace('f = ["0", "0"]', 'f = ["sqrt(-1 - x**2)", "0"]', with_expr_system())
    path = tmp_path / "nan.toml"
    path.write_text(text)
    for command in (["check", str(path)], ["run", str(path), "--out", str(tmp_path / "o"), "--no-plot"]):
        code = main(command)
        err = capsys.readouterr().err
        assert code == EXIT_BAD_INPUT and err.count("\n") == 1 and "RuntimeWarning" not in err, err
        assert err.startswith(f"stlqp: {path}: system.f: is not finite at the initial state x0 = "), err


SUBPROCESS_CASES = ["unsafe_f", "unsafe_expr_set", "unsafe_lambda", "nan_center", "not_toml", "unknown_set_formula"]


def test_bad_specs_through_the_installed_command(tmp_path):
    table = {c[0]: (c[1], c[2]) for c in CASES}
    jobs = []
    for case in SUBPROCESS_CASES + ["missing"]:
        folder = tmp_path / case
        folder.mkdir()
        path = folder / f"{case}.toml"
        if case == "missing":
            key = "file"
        else:
            text, key = table[case]
            path.write_text(text)
        jobs.append((folder, path, key))

    def launch(job):
        folder, path, _ = job
        return subprocess.run([str(STLQP), "run", path.name], cwd=folder, capture_output=True, text=True, timeout=120)

    with ThreadPoolExecutor(max_workers=4) as pool:
        results = list(pool.map(launch, jobs))
    for (folder, path, key), proc in zip(jobs, results):
        assert_one_clear_line(proc.returncode, proc.stdout, proc.stderr, path.name, key)
        expected = [path.name] if path.exists() else []
        assert sorted(p.name for p in folder.iterdir()) == expected, list(folder.iterdir())
