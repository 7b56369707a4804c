"""The ``[sets]`` section of a spec file: named sets, their kinds and their references.

Problem solved
--------------
Each ``[sets.NAME]`` table gives exactly one kind (`SET_KINDS`, the
spec format, docs/spec-format.md): a primitive (``ball``, ``ellipse``,
``norm_ball``, ``box``, ``halfspace``, ``polytope``, ``expr``) or a
reference to other sets (``outside = "NAME"``, ``all_of = [...]``, ``any_of = [...]``).
[`read_sets`][stlqp.io.spec_sets.read_sets] checks the names and fields, builds the primitives, then
resolves the references in any order, refusing unknown names, cycles and
chains deeper than `MAX_REFERENCE_DEPTH`. Errors are
[`SpecError`][stlqp.core.errors.SpecError] lines naming the key.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from types import MappingProxyType

import numpy as np

from stlqp.core.errors import SpecError
from stlqp.core.expr_names import ExpressionError
from stlqp.io.spec_format import DEFAULTS, SET_KINDS
from stlqp.io.spec_reader import Reader, join_key, show, suggest
from stlqp.logic.stl import RESERVED_WORDS
from stlqp.sets.base import Complement, Set
from stlqp.sets.composed import OnCoordinates
from stlqp.sets.expression import ExpressionSet
from stlqp.sets.nonsmooth import Box, Intersection, NormBall, Polytope
from stlqp.sets.smooth import Ball, Ellipse, Halfspace
from stlqp.sets.union import Union

__all__ = ["MAX_REFERENCE_DEPTH", "has_nonsmooth_expression", "read_sets"]

#: Deepest chain of ``outside`` / ``all_of`` references.
MAX_REFERENCE_DEPTH = 32

#: Required and optional fields of each primitive kind given as a table.
_KIND_FIELDS: Mapping[str, tuple[tuple[str, ...], tuple[str, ...]]] = MappingProxyType(
    {
        "ball": (("center", "radius"), ()),
        "ellipse": (("center", "semi_axes"), ()),
        "norm_ball": (("center", "radius"), ("p",)),
        "box": (("lower", "upper"), ()),
        "halfspace": (("a", "b"), ()),
        "polytope": (("A", "b"), ()),
    }
)
_NAME_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_REFERENCES = ("outside", "all_of", "any_of")


def read_sets(r: Reader, table: dict, state: tuple[str, ...]) -> dict[str, Set]:
    """The sets of a ``[sets]`` table, by name in file order.

    Parameters
    ----------
    r : Reader
        Raises the errors, naming the file.
    table : dict
        The ``[sets]`` table.
    state : tuple of str
        The state names (a set may not reuse one).

    Returns
    -------
    dict str -> Set

    Raises
    ------
    SpecError
        For a bad name, kind or field, an unknown reference or a cycle.
    """
    if not table:
        r.fail("sets", "must define at least one set")
    kinds = {name: _kind_of(r, name, body, state) for name, body in table.items()}
    built: dict[str, Set] = {}
    for name, (kind, value) in kinds.items():
        on = _coordinates(r, name, table[name], kind, state)
        if kind not in _REFERENCES:
            if on is None:
                built[name] = _primitive(r, f"sets.{name}.{kind}", kind, value, state)
            else:  # a set of some coordinates: the cylinder over them
                names = tuple(state[i] for i in on)
                inner = _primitive(r, f"sets.{name}.{kind}", kind, value, names)
                built[name] = OnCoordinates(inner, on, len(state), names)
    return {name: _resolve(r, name, (), kinds, built) for name in kinds}


def _coordinates(r: Reader, name: str, body: dict, kind: str, state: tuple[str, ...]) -> tuple[int, ...] | None:
    """The state coordinates of ``on = [...]`` in ``[sets.NAME]``, or ``None`` (the whole state)."""
    if "on" not in body:
        return None
    key = f"sets.{name}.on"
    if kind in _REFERENCES:
        r.fail(key, f"an '{kind}' set takes the coordinates of the sets it names; give 'on' to those")
    names = r.names(body["on"], key)
    for i, entry in enumerate(names):
        if entry not in state:
            r.fail(join_key(key, i), f"unknown state name '{entry}'" + suggest(entry, state, "state names"))
    if len(set(names)) != len(names):
        r.fail(key, "names a coordinate twice")
    return tuple(state.index(entry) for entry in names)


def _kind_of(r: Reader, name: str, body: object, state: tuple[str, ...]) -> tuple[str, object]:
    """``(kind, value)`` of the table ``[sets.NAME]``, after checking the name."""
    key = f"sets.{name}"
    if not _NAME_RE.fullmatch(name):
        r.fail(key, "a set name must be letters, digits and '_', not starting with a digit")
    if name in RESERVED_WORDS:
        r.fail(key, f"'{name}' is a reserved word of formulas; choose another name")
    if name in state:
        r.fail(key, f"'{name}' is also a state name; choose another name")
    body = r.table(body, key)
    present = [k for k in body if k in SET_KINDS]
    for k in body:
        if k not in SET_KINDS and k != "on":
            r.fail(join_key(key, k), "unknown key" + suggest(k, (*SET_KINDS, "on")))
    if not present:
        r.fail(key, "missing the kind of set: give one of " + ", ".join(SET_KINDS))
    if len(present) > 1:
        r.fail(key, f"give exactly one kind of set, got {' and '.join(present)}")
    return present[0], body[present[0]]


def _references(r: Reader, key: str, kind: str, value: object) -> list[tuple[str, str]]:
    """``(name, key)`` of each set an ``outside``, ``all_of`` or ``any_of`` entry names."""
    if kind == "outside":
        return [(r.string(value, key), key)]
    if not isinstance(value, list) or not value:
        r.fail(key, "must be a non-empty list of set names")
    return [(r.string(v, join_key(key, i)), join_key(key, i)) for i, v in enumerate(value)]


def _resolve(
    r: Reader,
    name: str,
    chain: tuple[str, ...],
    kinds: Mapping[str, tuple[str, object]],
    built: dict[str, Set],
) -> Set:
    """The set ``name``, building the sets it references first (``chain``: the names leading here)."""
    if name in built:
        return built[name]
    kind, value = kinds[name]
    key = f"sets.{name}.{kind}"
    if len(chain) > MAX_REFERENCE_DEPTH:
        r.fail(key, f"references nested deeper than {MAX_REFERENCE_DEPTH} sets")
    parts = []
    for ref, ref_key in _references(r, key, kind, value):
        if ref not in kinds:
            r.fail(ref_key, f"unknown set '{ref}'" + suggest(ref, [k for k in kinds if k != name], "known sets"))
        if ref == name or ref in chain:
            cycle = " -> ".join(chain[chain.index(ref) :] + (name, ref)) if ref in chain else f"{name} -> {name}"
            r.fail(ref_key, f"reference cycle {cycle}")
        parts.append(_resolve(r, ref, chain + (name,), kinds, built))
    result: Set
    if kind == "outside":
        result = Complement(parts[0])
    else:
        result = Intersection(tuple(parts)) if kind == "all_of" else Union(tuple(parts))
    built[name] = result
    return result


def has_nonsmooth_expression(s: Set) -> bool:
    """``s`` is, or is built from, an ``expr`` set using ``abs``, ``min`` or ``max``."""
    if isinstance(s, ExpressionSet):
        return not s.smooth
    if isinstance(s, Complement):
        return has_nonsmooth_expression(s.inner)
    if isinstance(s, (Intersection, Union)):
        return any(has_nonsmooth_expression(p) for p in s.parts)
    return False


# --------------------------------------------------------------------------
# Primitive kinds: one reader per kind, (r, key, table, n, dim_text) -> Set
# --------------------------------------------------------------------------


def _primitive(r: Reader, key: str, kind: str, value: object, state: tuple[str, ...]) -> Set:
    if kind == "expr":
        text = r.string(value, key)
        try:
            return ExpressionSet(text, state, key)
        except ExpressionError as exc:
            r.expression_error(exc, key)
    table = r.table(value, key)
    required, optional = _KIND_FIELDS[kind]
    r.keys(table, key, required + optional, required)
    try:
        return _PRIMITIVES[kind](r, key, table, len(state), f"one per state: {', '.join(state)}")
    except (TypeError, ValueError) as exc:
        if isinstance(exc, SpecError):
            raise
        r.fail(key, str(exc))


def _ball(r: Reader, key: str, table: dict, n: int, dim_text: str) -> Set:
    center = r.vector(table["center"], f"{key}.center", n, dim_text)
    radius = r.number(table["radius"], f"{key}.radius", positive=True)
    return Ball(center, radius)


def _ellipse(r: Reader, key: str, table: dict, n: int, dim_text: str) -> Set:
    center = r.vector(table["center"], f"{key}.center", n, dim_text)
    axes = r.vector(table["semi_axes"], f"{key}.semi_axes", n, dim_text)
    for i, a in enumerate(axes):
        if not a > 0:
            r.fail(f"{key}.semi_axes[{i}]", f"must be a positive number, got {show(float(a))}")
    return Ellipse(center, axes)


def _norm_ball(r: Reader, key: str, table: dict, n: int, dim_text: str) -> Set:
    center = r.vector(table["center"], f"{key}.center", n, dim_text)
    radius = r.number(table["radius"], f"{key}.radius", positive=True)
    p = table.get("p", DEFAULTS["sets.NAME.norm_ball.p"])
    if isinstance(p, str):
        if p not in ("inf",):
            r.fail(f"{key}.p", f'must be 1, 2 or "inf", got {show(p)}')
        order = math.inf
    else:
        order = r.number(p, f"{key}.p")
        if order not in (1.0, 2.0):
            r.fail(f"{key}.p", f'must be 1, 2 or "inf", got {show(p)}')
    if order == 2.0:
        return Ball(center, radius)  # the same set; Ball has the controller's fast path
    return NormBall(center, radius, order)


def _box(r: Reader, key: str, table: dict, n: int, dim_text: str) -> Set:
    lower = r.vector(table["lower"], f"{key}.lower", n, dim_text)
    upper = r.vector(table["upper"], f"{key}.upper", n, dim_text)
    for i, (lo, hi) in enumerate(zip(lower, upper)):
        if lo > hi:
            r.fail(f"{key}.lower[{i}]", f"{lo:g} exceeds upper[{i}] = {hi:g}")
    return Box(lower, upper)


def _halfspace(r: Reader, key: str, table: dict, n: int, dim_text: str) -> Set:
    a = r.vector(table["a"], f"{key}.a", n, dim_text)
    b = r.number(table["b"], f"{key}.b")
    if not np.any(a):
        r.fail(f"{key}.a", "must not be the zero vector")
    return Halfspace(a, b)


def _polytope(r: Reader, key: str, table: dict, n: int, dim_text: str) -> Set:
    A = r.matrix(table["A"], f"{key}.A", n, dim_text)
    b = r.vector(table["b"], f"{key}.b", A.shape[0], "one per row of A")
    zero = np.flatnonzero(np.all(A == 0.0, axis=1))
    if zero.size:
        r.fail(f"{key}.A[{int(zero[0])}]", "is a zero row")
    return Polytope(A, b)


_PRIMITIVES: Mapping[str, Callable[[Reader, str, dict, int, str], Set]] = MappingProxyType(
    {
        "ball": _ball,
        "ellipse": _ellipse,
        "norm_ball": _norm_ball,
        "box": _box,
        "halfspace": _halfspace,
        "polytope": _polytope,
    }
)
