"""Tests of stlqp.core.expr: safe expression parsing, derivatives and NumPy functions."""

from __future__ import annotations

import ast
import builtins
import pickle
import sys
import warnings

import numpy as np
import pytest
import sympy
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import stlqp.core.expr as expr_module
import stlqp.core.expr_parse as expr_parse_module
from stlqp.core.expr import (
    ExpressionError,
    ExpressionFunction,
    compile_jacobian,
    compile_matrix,
    compile_scalar_with_gradient,
    compile_vector,
    make_symbols,
    parse_expression,
)

NAMES = ("x", "y")
WHERE = "sets.S1.expr"
X, Y = make_symbols(NAMES)


def _refused(text, names=NAMES, where=WHERE) -> str:
    with pytest.raises(ExpressionError) as info:
        parse_expression(text, names, where=where)
    message = str(info.value)
    assert message.startswith(where + ": "), message
    assert isinstance(info.value, ValueError)
    return message


# ---------------------------------------------------------------------------
# parsing: accepted expressions
# ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text, expected",
    [
        ("x**2 + y**2 - 1", X**2 + Y**2 - 1),
        ("-y + x**2", X**2 - Y),
        ("x + y*tanh(y)", X + Y * sympy.tanh(Y)),
        ("+x - -y", X + Y),
        ("2*x/4", X / 2),
        ("x**-1", 1 / X),
        ("x**(1/2)", sympy.sqrt(X)),
        ("sqrt(x) * exp(y) / log(x)", sympy.sqrt(X) * sympy.exp(Y) / sympy.log(X)),
        ("sin(x) + cos(y) + tan(x)", sympy.sin(X) + sympy.cos(Y) + sympy.tan(X)),
        ("abs(x)", sympy.Abs(X)),
        ("pi * e", sympy.pi * sympy.E),
        ("e**x", sympy.exp(X)),
        ("sin(pi)", sympy.Integer(0)),
        ("max(1, 2.5)", sympy.Float(2.5)),
        ("x**100", X**100),
        ("2**x", 2**X),
        ("  x  ", X),
        ("0.5", sympy.Float(0.5)),
    ],
)
def test_accepted_expressions_build_the_expected_sympy(text, expected):
    got = parse_expression(text, NAMES)
    assert sympy.simplify(got - expected) == 0, (text, got)


def test_min_max_build_sympy_min_max():
    got = parse_expression("max(x, y, 0) + min(x, 2*y)", NAMES)
    assert got.has(sympy.Max) and got.has(sympy.Min)
    point = {X: 0.7, Y: -0.2}
    assert float(got.subs(point)) == pytest.approx(max(0.7, -0.2, 0) + min(0.7, -0.4))


def test_symbols_are_real_and_shared():
    got = parse_expression("x + y", NAMES)
    assert got.free_symbols == {X, Y}
    assert all(s.is_real for s in got.free_symbols)
    assert make_symbols(["x"]) == (sympy.Symbol("x", real=True),)


def test_long_flat_sum_is_not_mistaken_for_deep_nesting():
    text = " + ".join(f"{k}*x" for k in range(1, 200))
    assert len(text) <= expr_module.MAX_LENGTH
    assert parse_expression(text, NAMES) == sum(range(1, 200)) * X


def test_depth_limit_boundary():
    ok = "sin(" * expr_module.MAX_DEPTH + "x" + ")" * expr_module.MAX_DEPTH
    parse_expression(ok, NAMES)
    deep = "sin(" + ok + ")"
    assert "nested too deeply" in _refused(deep)


def test_node_limit(monkeypatch):
    monkeypatch.setattr(expr_parse_module, "MAX_NODES", 10)  # the parser reads its own limits
    parse_expression("x + y", NAMES)
    assert "too large" in _refused("+".join(["x"] * 11))


def test_redundant_parentheses_are_harmless():
    assert parse_expression("(" * 150 + "x" + ")" * 150, NAMES) == X


def test_unicode_identifiers_are_normalised_like_python():
    # Python reads the fullwidth letter as 'x' (NFKC); it is the declared x.
    assert parse_expression("\uff58 + 1", NAMES) == X + 1


# ---------------------------------------------------------------------------
# parsing: refused input
# ---------------------------------------------------------------------------

HOSTILE = [
    ("().__class__", "attribute access"),
    ("().__class__.__bases__[0].__subclasses__()", "attribute access"),
    ("x.real", "attribute access"),
    ("__import__('os')", "'__import__' is not an allowed function"),
    ("__import__('os').system('touch /tmp/stlqp_pwned')", "attribute access"),
    ("open('x')", "'open' is not an allowed function"),
    ("exec('1')", "'exec' is not an allowed function"),
    ("eval('1')", "'eval' is not an allowed function"),
    ("getattr(x, 'real')", "'getattr' is not an allowed function"),
    ("lambda: 1", "lambda"),
    ("(lambda: 1)()", "only the functions"),
    ("sin(x)(y)", "only the functions"),
    ("[x for x in ()]", "list comprehensions"),
    ("{x: 1 for x in ()}", "dict comprehensions"),
    ("{x for x in ()}", "set comprehensions"),
    ("(x for x in ())", "generator expressions"),
    ("'abc'", "strings"),
    ("f'{x}'", "f-strings"),
    ("b'abc'", "bytes"),
    ("x[0]", "subscripts"),
    ("max(*x)", "starred"),
    ("*x", "not a valid expression"),
    ("x if y else 1", "conditional expressions"),
    ("x and y", "boolean operators"),
    ("x or y", "boolean operators"),
    ("not x", "'not'"),
    ("x < y", "comparisons"),
    ("x == y", "comparisons"),
    ("(y := 1)", "':='"),
    ("z", "'z' is not a declared name (declared: x, y)"),
    ("os", "'os' is not a declared name (declared: x, y)"),
    ("__builtins__", "'__builtins__' is not a declared name"),
    ("__class__", "'__class__' is not a declared name"),
    ("max(x, y, key=1)", "keyword arguments"),
    ("sin(x=1)", "keyword arguments"),
    ("x**1000", "huge exponent"),
    ("x**-101", "huge exponent"),
    ("(x**100)**100", "huge exponent"),
    ("x**(y - y + 1000)", "huge exponent"),
    ("9**9**9**9", "huge exponent"),
    ("9**9**9", "huge exponent"),
    ("10**400", "huge exponent"),
    ("1" + "0" * 400, "too large"),
    ("1e999", "finite"),
    ("-1e999", "finite"),
    ("exp(1000)", "overflows"),
    ("exp(exp(exp(100)))", "overflows"),
    ("1e300 * 1e300", "overflows"),
    ("((1/3)**100)**100", "bits"),
    ("x/0", "division by zero"),
    ("x/(y - y)", "division by zero"),
    ("0**-1", "division by zero"),
    ("tan(pi/2)", "infinite or undefined"),
    ("(" * 10_000 + "x" + ")" * 10_000, "too long"),
    ("x" * 100_000, "too long"),
    ("x+" * 50_000 + "x", "too long"),
    ("(" * 300 + "x" + ")" * 300, "not a valid expression"),
    ("-" * 60 + "x", "nested too deeply"),
    ("sin(" * 60 + "x" + ")" * 60, "nested too deeply"),
    ("", "empty"),
    ("   \n\t ", "empty"),
    ("1j", "complex"),
    ("2 + 3j", "complex"),
    ("True", "booleans"),
    ("None", "None"),
    ("...", "Ellipsis"),
    ("[x, y]", "lists"),
    ("(x, y)", "tuples"),
    ("{x, y}", "sets"),
    ("{'a': 1}", "dicts"),
    ("x // y", "'//'"),
    ("x % y", "'%'"),
    ("x @ y", "'@'"),
    ("x ^ y", "'^'"),
    ("~x", "'~'"),
    ("sin(x, y)", "exactly 1 argument"),
    ("sqrt()", "exactly 1 argument"),
    ("max(x)", "at least 2 arguments"),
    ("sin", "is a function"),
    ("sin + x", "is a function"),
    ("import os", "not a valid expression"),
    ("x = 1", "not a valid expression"),
    ("x; y", "not a valid expression"),
    ("x\x00", "not a valid expression"),
    ("await x", "'await'"),
    ("(yield x)", "'yield'"),
    ("max(" + ", ".join(["x"] * 17) + ")", "too many min/max arguments"),
]


@pytest.mark.parametrize("text, fragment", HOSTILE, ids=[repr(t)[:40] for t, _ in HOSTILE])
def test_hostile_input_is_refused_quickly_with_a_clear_message(text, fragment):
    message = _refused(text)
    assert fragment in message, message


def test_at_least_25_hostile_inputs():
    assert len(HOSTILE) >= 25


@pytest.mark.parametrize("value", [5, 1.5, None, True, b"x", ["x"], ("x",), {"x": 1}, 1j])
def test_non_string_input_is_refused(value):
    message = _refused(value)
    assert "must be a string" in message


def test_error_names_the_offending_construct_and_its_column():
    message = _refused("x + ().__class__")
    assert "'().__class__'" in message and "column 5" in message


def test_without_where_the_message_has_no_prefix():
    with pytest.raises(ExpressionError, match=r"^'q' is not a declared name"):
        parse_expression("q", NAMES)


def test_hostile_code_is_never_run(tmp_path, monkeypatch):
    marker = tmp_path / "pwned"
    monkeypatch.chdir(tmp_path)
    for text in (
        f"__import__('os').system('touch {marker}')",
        "open('pwned', 'w')",
        "exec(\"open('pwned', 'w')\")",
    ):
        _refused(text)
    assert not marker.exists()
    assert not (tmp_path / "pwned").exists()


def test_text_never_reaches_eval_exec_sympify_or_parse_expr(monkeypatch):
    import importlib

    sympify_module = importlib.import_module("sympy.core.sympify")
    sympy_parser = importlib.import_module("sympy.parsing.sympy_parser")
    text = "x**2 + sin(y) * max(x, y)"
    fragments = (text, "sin(y) * max(x, y)")

    def forbidden(*args, **kwargs):
        raise AssertionError("text given to parse_expr")

    def contains_text(source):
        if isinstance(source, bytes):
            source = source.decode(errors="replace")
        return isinstance(source, str) and any(f in source for f in fragments)

    def guard_code(real, what):
        def guarded(source, globals_=None, locals_=None, /, *args, **kwargs):
            if contains_text(source):
                raise AssertionError(f"{what} called on the spec text {source!r}")
            if globals_ is None:  # run in the caller's namespace, as the builtin does
                frame = sys._getframe(1)
                globals_, locals_ = frame.f_globals, frame.f_locals
            return real(source, globals_, locals_, *args, **kwargs)

        return guarded

    def guard(real, what):
        def guarded(source, *args, **kwargs):
            if contains_text(source):
                raise AssertionError(f"{what} called on the spec text {source!r}")
            return real(source, *args, **kwargs)

        return guarded

    compile_scalar_with_gradient("sin(x)", NAMES)  # finish lazy imports first
    monkeypatch.setattr(builtins, "eval", guard_code(builtins.eval, "eval"))
    monkeypatch.setattr(builtins, "exec", guard_code(builtins.exec, "exec"))
    real_compile = builtins.compile

    def compile_to_ast_only(source, filename, mode, flags=0, *args, **kwargs):
        # ast.parse compiles to a syntax tree only; anything else is refused.
        if flags & ast.PyCF_ONLY_AST:
            return real_compile(source, filename, mode, flags, *args, **kwargs)
        return guard(real_compile, "compile")(source, filename, mode, flags, *args, **kwargs)

    monkeypatch.setattr(builtins, "compile", compile_to_ast_only)
    monkeypatch.setattr(sympy_parser, "parse_expr", forbidden)
    monkeypatch.setattr(sympify_module, "sympify", guard(sympify_module.sympify, "sympify"))
    monkeypatch.setattr(sympy, "sympify", guard(sympy.sympify, "sympify"))
    monkeypatch.setattr(sympy, "parse_expr", forbidden, raising=False)
    got = compile_scalar_with_gradient(text, NAMES, WHERE)
    assert got.value(np.array([1.0, 0.0])) == pytest.approx(1.0)
    # the guards do trip when the text is evaluated
    with pytest.raises(AssertionError):
        builtins.eval(text, {"x": 1, "y": 2, "sin": np.sin})


@pytest.mark.parametrize(
    "names, fragment",
    [
        ("xy", "list of strings"),
        (["x", "x"], "declared twice"),
        (["x", "1y"], "not a valid identifier"),
        (["lambda"], "not a valid identifier"),
        (["__x"], "must not start with '__'"),
        (["pi"], "reserved"),
        (["e"], "reserved"),
        (["sin"], "reserved"),
        ([3], "not a string"),
    ],
)
def test_bad_declared_names_are_refused(names, fragment):
    with pytest.raises(ExpressionError, match=r"^system\.state: ") as info:
        parse_expression("1", names, where="system.state")
    assert fragment in str(info.value)


# ---------------------------------------------------------------------------
# constants and the real line
# ---------------------------------------------------------------------------


def test_log_of_non_positive_constant_gives_numpy_values_at_run_time():
    minus_inf = compile_scalar_with_gradient("log(0) + 0*x", NAMES)
    with np.errstate(all="ignore"):
        assert minus_inf.value(np.array([1.0, 2.0])) == -np.inf
    nan = compile_scalar_with_gradient("x + log(-1)", NAMES)
    assert np.isnan(nan.value(np.array([1.0, 2.0])))
    assert np.isnan(compile_scalar_with_gradient("sqrt(-4) * y", NAMES).value(np.array([1.0, 2.0])))
    assert np.isnan(compile_scalar_with_gradient("(-8)**(1/3) + x", NAMES).value(np.array([1.0, 2.0])))


def test_constants_are_exact():
    assert parse_expression("8**(1/3)", NAMES) == 2
    assert parse_expression("2**-3", NAMES) == sympy.Rational(1, 8)
    assert parse_expression("9**9", NAMES) == 387420489
    fn = compile_vector(["0.1*x", "x*0.3333333333333333", "x/3"], NAMES).function
    out = fn(np.array([1.0, 0.0]))
    assert out[0] == 0.1
    assert out[1] == 0.3333333333333333
    assert out[2] == 1.0 / 3.0


def test_runtime_domain_errors_follow_numpy():
    s = compile_scalar_with_gradient("sqrt(x) + log(y)", NAMES)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        v = s.value(np.array([[-1.0, 1.0], [1.0, 0.0], [4.0, 1.0]]))
    assert np.isnan(v[0]) and v[1] == -np.inf and v[2] == 2.0


# ---------------------------------------------------------------------------
# compiled functions: values, shapes and broadcasting
# ---------------------------------------------------------------------------

rng_points = st.tuples(
    st.floats(-3, 3, allow_nan=False, allow_infinity=False),
    st.floats(-3, 3, allow_nan=False, allow_infinity=False),
)


@settings(max_examples=60, deadline=None)
@given(rng_points)
def test_vector_and_jacobian_match_closed_forms(point):
    x, y = point
    f = compile_vector(["-y + x**2", "x + y*tanh(y)"], NAMES, "system.f").function
    jac = compile_jacobian(["-y + x**2", "x + y*tanh(y)"], NAMES, "system.f").function
    np.testing.assert_allclose(f(np.array([x, y])), [-y + x**2, x + y * np.tanh(y)], rtol=1e-12, atol=1e-12)
    t = np.tanh(y)
    expected = [[2 * x, -1.0], [1.0, t + y * (1 - t**2)]]
    np.testing.assert_allclose(jac(np.array([x, y])), expected, rtol=1e-12, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(rng_points)
def test_scalar_value_and_gradient_match_closed_forms(point):
    x, y = point
    circle = compile_scalar_with_gradient("x**2 + y**2 - 1", NAMES, WHERE)
    state = np.array([x, y])
    assert circle.value(state) == pytest.approx(x**2 + y**2 - 1, rel=1e-12, abs=1e-12)
    np.testing.assert_allclose(circle.gradient(state), [2 * x, 2 * y], rtol=1e-12)
    wave = compile_scalar_with_gradient("sin(x)*exp(y/2) - sqrt(1 + x**2)", NAMES, WHERE)
    r = np.sqrt(1 + x**2)
    assert wave.value(state) == pytest.approx(np.sin(x) * np.exp(y / 2) - r, rel=1e-12, abs=1e-12)
    np.testing.assert_allclose(
        wave.gradient(state),
        [np.cos(x) * np.exp(y / 2) - x / r, 0.5 * np.sin(x) * np.exp(y / 2)],
        rtol=1e-10,
        atol=1e-12,
    )
    v, g = wave.value_and_gradient(state)
    assert v == pytest.approx(wave.value(state), rel=1e-14, abs=1e-14)
    np.testing.assert_allclose(g, wave.gradient(state), rtol=1e-14, atol=1e-14)


def test_matrix_function_values_and_shapes():
    g = compile_matrix([["x", "0"], ["1", "x*y"], ["cos(y)", "2"]], NAMES, "system.g")
    assert g.expr.shape == (3, 2)
    one = g.function(np.array([2.0, 3.0]))
    np.testing.assert_array_equal(one, [[2.0, 0.0], [1.0, 6.0], [np.cos(3.0), 2.0]])
    batch = np.arange(24, dtype=float).reshape(4, 3, 2)
    many = g.function(batch)
    assert many.shape == (4, 3, 3, 2)
    for idx in np.ndindex(4, 3):
        np.testing.assert_allclose(many[idx], g.function(batch[idx]), rtol=1e-15)


@pytest.mark.parametrize("batch", [(), (1,), (7,), (3, 4)])
def test_constant_entries_broadcast_to_the_batch_shape(batch):
    x = np.ones(batch + (2,))
    f = compile_vector(["0", "1"], NAMES).function
    out = f(x)
    assert out.shape == batch + (2,) and out.dtype == np.float64
    assert np.all(out[..., 0] == 0.0) and np.all(out[..., 1] == 1.0)
    g = compile_matrix([["1", "0"], ["0", "x"]], NAMES).function
    assert g(2 * x).shape == batch + (2, 2)
    assert np.all(g(2 * x)[..., 1, 1] == 2.0) and np.all(g(2 * x)[..., 0, 0] == 1.0)
    h = compile_scalar_with_gradient("1", NAMES)
    assert np.shape(h.value(x)) == batch and np.all(h.value(x) == 1.0)
    assert h.gradient(x).shape == batch + (2,) and np.all(h.gradient(x) == 0.0)
    v, dv = h.value_and_gradient(x)
    assert np.shape(v) == batch and dv.shape == batch + (2,)
    lin = compile_scalar_with_gradient("2*x - y", NAMES)
    np.testing.assert_array_equal(lin.gradient(x), np.broadcast_to([2.0, -1.0], batch + (2,)))
    jac = compile_jacobian(["y", "-x"], NAMES).function
    np.testing.assert_array_equal(jac(x), np.broadcast_to([[0.0, 1.0], [-1.0, 0.0]], batch + (2, 2)))


def test_single_state_scalar_is_a_numpy_float():
    h = compile_scalar_with_gradient("x*y", NAMES)
    v = h.value([2, 3])
    assert isinstance(v, np.float64) and v == 6.0
    assert h.gradient([2, 3]).shape == (2,)


def test_batch_results_agree_with_single_states():
    h = compile_scalar_with_gradient("tanh(x*y) + max(x, 0.5) - abs(y)", NAMES)
    pts = np.random.default_rng(1).uniform(-2, 2, size=(50, 2))
    values, grads = h.value(pts), h.gradient(pts)
    for i, p in enumerate(pts):
        assert values[i] == pytest.approx(h.value(p), rel=1e-14, abs=1e-14)
        np.testing.assert_allclose(grads[i], h.gradient(p), rtol=1e-14, atol=1e-14)


def test_min_max_abs_values_and_gradients():
    h = compile_scalar_with_gradient("max(x, y, 0) + min(x, 2*y) + abs(x - 1)", NAMES)
    cases = {
        (2.0, 1.5): (2.0 + 2.0 + 1.0, [1.0 + 1.0 + 1.0, 0.0]),
        (-1.0, -2.0): (0.0 - 4.0 + 2.0, [0.0 + 0.0 - 1.0, 0.0 + 2.0]),
        (0.5, 3.0): (3.0 + 0.5 + 0.5, [0.0 + 1.0 - 1.0, 1.0 + 0.0]),
    }
    for (x, y), (value, grad) in cases.items():
        assert h.value(np.array([x, y])) == pytest.approx(value)
        np.testing.assert_allclose(h.gradient(np.array([x, y])), grad)


def test_min_max_gradient_at_a_tie_is_the_average():
    h = compile_scalar_with_gradient("max(x, y)", NAMES)
    np.testing.assert_allclose(h.gradient(np.array([1.0, 1.0])), [0.5, 0.5])
    np.testing.assert_allclose(h.gradient(np.array([[1.0, 0.0], [0.0, 1.0]])), [[1.0, 0.0], [0.0, 1.0]])


def test_wrong_state_dimension_is_a_value_error():
    f = compile_vector(["x", "y"], NAMES, "system.f").function
    with pytest.raises(ValueError, match=r"^system\.f: expected states of shape \(\.\.\., 2\)"):
        f(np.zeros(3))
    with pytest.raises(ValueError):
        f(1.0)


def test_state_names_like_cse_temporaries_do_not_clash():
    names = ("x0", "x1", "x2")
    h = compile_scalar_with_gradient("sin(x0 + x1)**2 + sin(x0 + x1) * x2 + x2**2", names)
    p = np.array([0.3, 0.5, -1.2])
    s = np.sin(0.8)
    assert h.value(p) == pytest.approx(s**2 + s * -1.2 + 1.44, rel=1e-13)
    c = np.cos(0.8)
    np.testing.assert_allclose(h.gradient(p), [2 * s * c - 1.2 * c, 2 * s * c - 1.2 * c, s - 2.4], rtol=1e-12)


def test_compile_errors_name_the_entry():
    with pytest.raises(ExpressionError, match=r"^system\.f\[1\]: 'os' is not a declared name"):
        compile_vector(["x", "os"], NAMES, "system.f")
    with pytest.raises(ExpressionError, match=r"^system\.g\[1\]\[0\]: attribute access"):
        compile_matrix([["1", "0"], ["x.y", "0"]], NAMES, "system.g")
    with pytest.raises(ExpressionError, match=r"^system\.g: row 1 has 1 entries"):
        compile_matrix([["1", "0"], ["x"]], NAMES, "system.g")
    with pytest.raises(ExpressionError, match=r"^system\.f: the expressions must be a list"):
        compile_vector("x", NAMES, "system.f")
    with pytest.raises(ExpressionError, match="must not be empty"):
        compile_vector([], NAMES, "system.f")
    with pytest.raises(ExpressionError, match=r"^system\.g\[0\]: row 0 must be a list"):
        compile_matrix(["x"], NAMES, "system.g")
    with pytest.raises(ExpressionError, match=r"^sets\.S1\.expr: 'z' is not a declared name"):
        compile_scalar_with_gradient("z", NAMES, WHERE)


def test_expression_function_pickles_and_compares():
    compiled = compile_scalar_with_gradient("exp(-x**2) * y", NAMES, WHERE)
    for fn in (compiled.value, compiled.gradient, compiled.both):
        copy = pickle.loads(pickle.dumps(fn))
        assert copy == fn
        pts = np.random.default_rng(2).normal(size=(5, 2))
        np.testing.assert_array_equal(copy(pts), fn(pts))


def test_expression_function_from_sympy():
    fn = ExpressionFunction(sympy.Matrix([[X, Y], [X * Y, 1]]), (X, Y))
    assert fn.shape == (2, 2) and fn.names == ("x", "y")
    np.testing.assert_array_equal(fn(np.array([2.0, 3.0])), [[2.0, 3.0], [6.0, 1.0]])
    with pytest.raises(ValueError):
        ExpressionFunction(sympy.Matrix([X, Y]), (X, Y), shape=(3,))


# ---------------------------------------------------------------------------
# random expressions against an independent NumPy evaluation
# ---------------------------------------------------------------------------


def _leaf():
    return st.one_of(
        st.just(("x", lambda x, y: x)),
        st.just(("y", lambda x, y: y)),
        st.floats(-2, 2, allow_nan=False, allow_infinity=False).map(
            lambda c: (f"({c!r})", lambda x, y, c=c: c + 0.0 * x)
        ),
    )


def _extend(children):
    def unary(name, fn):
        return children.map(lambda a: (f"{name}({a[0]})", lambda x, y, a=a[1]: fn(a(x, y))))

    def binary(fmt, fn):
        return st.tuples(children, children).map(
            lambda p: (fmt.format(p[0][0], p[1][0]), lambda x, y, a=p[0][1], b=p[1][1]: fn(a(x, y), b(x, y)))
        )

    return st.one_of(
        binary("({}) + ({})", lambda a, b: a + b),
        binary("({}) - ({})", lambda a, b: a - b),
        binary("({}) * ({})", lambda a, b: a * b),
        binary("({}) / (1 + ({})**2)", lambda a, b: a / (1 + b**2)),
        unary("sin", np.sin),
        unary("cos", np.cos),
        unary("tanh", np.tanh),
        children.map(lambda a: (f"exp(sin({a[0]}))", lambda x, y, a=a[1]: np.exp(np.sin(a(x, y))))),
        children.map(lambda a: (f"sqrt(1 + ({a[0]})**2)", lambda x, y, a=a[1]: np.sqrt(1 + a(x, y) ** 2))),
        children.map(lambda a: (f"log(2 + cos({a[0]}))", lambda x, y, a=a[1]: np.log(2 + np.cos(a(x, y))))),
        children.map(lambda a: (f"({a[0]})**3", lambda x, y, a=a[1]: a(x, y) ** 3)),
        children.map(lambda a: (f"-({a[0]})", lambda x, y, a=a[1]: -a(x, y))),
    )


def _complex_step_gradient(reference, pts):
    """Gradient of the NumPy reference by the complex step (Squire and Trapp, SIAM Rev. 1998).

    ``df/dx_j = Im f(x + i s e_j) / s`` has no subtractive cancellation, so with
    ``s = 1e-30`` it is exact to rounding even where ``f`` varies fast. Central finite
    differences are not: their truncation error grows with the third derivative, which
    made an earlier version of these tests fail on ``sin(sqrt(1 + x**2)**9)`` at x = 3.
    Every reference function here (``+ - * /``, powers, sin, cos, tanh, exp, sqrt, log
    of a positive argument) is analytic on the real axis, so the step is valid, and the
    reference is independent of SymPy.
    """
    step = 1e-30
    pts = np.asarray(pts, dtype=float)
    out = np.empty_like(pts)
    for j in range(pts.shape[1]):
        shifted = pts.astype(complex)
        shifted[:, j] += 1j * step
        out[:, j] = np.imag(reference(shifted[:, 0], shifted[:, 1])) / step
    return out


def _well_conditioned(reference, pts):
    """Whether rounding-level changes of the inputs leave value and gradient within tolerance.

    The random expressions can nest powers and trigonometric functions (``cos(y**27)``
    at ``y = 2.6`` has an argument near 1.5e11), where any two correct evaluation orders
    (SymPy's simplified form and the plain NumPy reference) legitimately differ far more
    than 1e-9. Such cases say nothing about correctness, so they are filtered out: the
    inputs are moved by 1e-13 (relative and absolute) and the case is kept only if value
    and complex-step gradient move by less than a hundredth of the test's tolerance.
    """
    pts = np.asarray(pts, dtype=float)
    base_value = reference(pts[:, 0], pts[:, 1]) + 0.0 * pts[:, 0]
    base_grad = _complex_step_gradient(reference, pts)
    for sign in (-1.0, 1.0):
        moved = pts + sign * 1e-13 * (1.0 + np.abs(pts))
        value = reference(moved[:, 0], moved[:, 1]) + 0.0 * moved[:, 0]
        grad = _complex_step_gradient(reference, moved)
        if not np.all(np.isfinite(value)) or not np.all(np.isfinite(grad)):
            return False
        if np.any(np.abs(value - base_value) > 1e-11 * (1.0 + np.abs(base_value).max())):
            return False
        if np.any(np.abs(grad - base_grad) > 1e-11 * (1.0 + np.abs(base_grad).max())):
            return False
    return True


smooth_expressions = st.recursive(_leaf(), _extend, max_leaves=8)
points = st.lists(rng_points, min_size=1, max_size=6).map(lambda p: np.array(p, dtype=float))


@settings(max_examples=80, deadline=None)
@given(smooth_expressions, points)
def test_random_expressions_match_numpy_and_complex_step(case, pts):
    text, reference = case
    assume(_well_conditioned(reference, pts))
    compiled = compile_scalar_with_gradient(text, NAMES, WHERE)
    expected = reference(pts[:, 0], pts[:, 1])
    values = compiled.value(pts)
    assert values.shape == (len(pts),)
    scale = 1.0 + np.abs(expected)
    np.testing.assert_allclose(values, expected, rtol=1e-9, atol=1e-9 * scale.max())
    grads = compiled.gradient(pts)
    exact = _complex_step_gradient(reference, pts)
    np.testing.assert_allclose(grads, exact, rtol=1e-9, atol=1e-9 * (1.0 + np.abs(exact).max()))
    v, g = compiled.value_and_gradient(pts)
    np.testing.assert_allclose(v, values, rtol=1e-12, atol=1e-12 * scale.max())
    np.testing.assert_allclose(g, grads, rtol=1e-12, atol=1e-12 * (1 + np.abs(grads).max()))
    # the plain-math path (ExpressionFunction.floats) gives the same numbers
    floats = np.array([compiled.both.floats(p.tolist()) for p in pts], dtype=float)
    np.testing.assert_allclose(floats[:, 0], expected, rtol=1e-9, atol=1e-9 * scale.max())
    np.testing.assert_allclose(floats[:, 1:], exact, rtol=1e-9, atol=1e-9 * (1.0 + np.abs(exact).max()))


@settings(max_examples=40, deadline=None)
@given(smooth_expressions, smooth_expressions, rng_points)
def test_random_jacobian_matches_complex_step(first, second, point):
    p = np.array(point)
    assume(_well_conditioned(first[1], p[None, :]) and _well_conditioned(second[1], p[None, :]))
    compiled = compile_jacobian([first[0], second[0]], NAMES)
    f = compile_vector([first[0], second[0]], NAMES).function
    jac = compiled.function(p)
    assert jac.shape == (2, 2)
    exact = np.vstack([_complex_step_gradient(ref, p[None, :])[0] for ref in (first[1], second[1])])
    np.testing.assert_allclose(jac, exact, rtol=1e-9, atol=1e-9 * (1.0 + np.abs(exact).max()))
    expected = np.array([first[1](*p), second[1](*p)])
    np.testing.assert_allclose(f(p), expected, rtol=1e-9, atol=1e-9 * (1.0 + np.abs(expected).max()))


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize(
    "text, point",
    [
        ("sqrt(x)", [-1.0, 0.0]),  # math: ValueError; NumPy: nan
        ("log(x)", [0.0, 0.0]),  # math: ValueError; NumPy: -inf
        ("exp(x)", [1000.0, 0.0]),  # math: OverflowError; NumPy: inf
        ("1/x", [0.0, 1.0]),  # math: ZeroDivisionError; NumPy: inf
        ("x**(1/3)", [-8.0, 0.0]),  # Python: a complex number; NumPy: nan
        ("x**2.5 + y", [-2.0, 1.0]),  # the same with a float exponent
        ("max(x, y) + abs(x - y)", [1.0, 1.0]),  # ties: Heaviside(0) = 1/2 and sign(0) = 0 in the gradient
        ("min(x, 2*y) * tanh(x)", [-0.5, 0.3]),
        ("x*y + 3", [2.0, -1.5]),
        ("max(-1, 1e300*x**2 - 1e300*y**2)", [1e5, 1e5]),  # inf - inf = nan: Python's max would drop it
        ("min(x, y) + max(x, -y)", [1.0, 1.0]),
    ],
)
def test_float_path_equals_numpy_path_everywhere(text, point):
    # ExpressionFunction.floats answers with NumPy's values wherever math would differ
    compiled = compile_scalar_with_gradient(text, NAMES, WHERE)
    reference = compiled.both(np.array(point))
    floats = compiled.both.floats(point)
    assert all(isinstance(v, (int, float)) for v in floats)
    np.testing.assert_allclose(np.array(floats, dtype=float), reference, rtol=1e-14, atol=0, equal_nan=True)


def test_float_path_with_a_wrong_number_of_values_is_a_clear_error():
    compiled = compile_scalar_with_gradient("x + y", NAMES, WHERE)
    with pytest.raises(ValueError, match=r"expected states of shape \(\.\.\., 2\)"):
        compiled.both.floats([1.0, 2.0, 3.0])


#: Every public name stlqp.core.expr defined before the parser moved to stlqp.core.expr_parse.
EXPR_NAMES = (
    "CONSTANTS Compiled ExpressionError ExpressionFunction FUNCTIONS MAX_CONSTANT_BITS MAX_DEPTH MAX_EXPONENT "
    "MAX_LENGTH MAX_MINMAX_ARGS MAX_NODES ScalarWithGradient compile_jacobian compile_matrix "
    "compile_scalar_with_gradient compile_vector make_symbols parse_expression"
).split()


def test_the_old_module_path_offers_every_name_of_the_parser():
    assert sorted(expr_module.__all__) == sorted(EXPR_NAMES)
    for name in EXPR_NAMES:
        value = getattr(expr_module, name)
        if name in expr_parse_module.__all__:
            assert value is getattr(expr_parse_module, name), name
