"""Spec files (TOML) to a validated :class:`Problem` (:mod:`stlqp.pipeline` builds and runs it).

Problem solved
--------------
A user describes a mission in a TOML file (DESIGN.md, "Spec file (contract)";
every key is documented in ``docs/spec-format.md``): the control-affine model
``x' = f(x) + g(x) u``, the input polytope ``A_u u <= b_u``, named sets
``{x | h(x) <= 0}``, an STL formula over the set names, the controller's
options and the initial states to simulate. This module turns such a file
into a validated, immutable :class:`Problem` made of the library's own
objects (:class:`~stlqp.models.dynamics.ControlAffine`,
:class:`~stlqp.control.qp.InputPolytope`, :class:`~stlqp.sets.base.Set`,
:class:`~stlqp.logic.stl.Formula`, :class:`~stlqp.control.options.ControllerOptions`),
and offers :func:`build` (the schedule of phases and the controller) and
:func:`run` (simulate and verify every initial state), which the ``stlqp``
command uses, so that the command and the Python API give the same numbers.

A spec file is data: it can never run code. Expressions (``f``, ``g`` and
``expr`` sets) go through :mod:`stlqp.core.expr`, which parses them with a
whitelist and no ``eval``.

Errors
------
Everything wrong with a file raises :class:`SpecError` (a ``ValueError``)
whose text is exactly one line ``FILE: KEY: what is wrong``, for example
``bad.toml: sets.S3.ball.radius: must be a positive number, got -1``. ``KEY``
is the dotted path of the offending value (``[i]`` for list entries); for a
file that cannot be read it is ``file``, for a TOML syntax error ``line N``.
Unknown keys (typos) are refused with the closest known key suggested.

Defaults
--------
Every default lives in :data:`DEFAULTS` (and nowhere else); the docs list
the same table.
"""

from __future__ import annotations

import difflib
import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, NoReturn

import numpy as np
import sympy
from numpy.typing import ArrayLike, NDArray

from stlqp.control.options import ControllerOptions
from stlqp.models.dynamics import ControlAffine, paper_scenario1, single_integrator
from stlqp.core.errors import SpecError
from stlqp.core.expr import (
    ExpressionError,
    ExpressionFunction,
    ScalarWithGradient,
    compile_matrix,
    compile_scalar_with_gradient,
    compile_vector,
    make_symbols,
)
from stlqp.sets.nonsmooth import Box, Intersection, NormBall, Polytope
from stlqp.control.qp import InputPolytope
from stlqp.logic.schedule import FragmentError, UnknownSetError, fragment_tasks
from stlqp.sets.smooth import Ball, Ellipse, Halfspace
from stlqp.sets.base import Complement
from stlqp.sets.base import Set
from stlqp.logic.stl import RESERVED_WORDS, Formula, STLSyntaxError, parse

__all__ = [
    "DEFAULTS",
    "MODELS",
    "SET_KINDS",
    "SpecError",
    "ExpressionSet",
    "Problem",
    "load_spec",
    "parse_spec",
    "packaged_scenarios",
]

#: Every default of the spec format, by dotted key. ``simulation.t_final``
#: has no fixed value: it is the formula's last finite breakpoint (the
#: largest finite interval bound, or 0) plus :data:`T_FINAL_PAD` seconds.
DEFAULTS: Mapping[str, Any] = MappingProxyType({
    "name": "the file name without its extension",
    "description": "",
    "system.input": "u for one input, else u1, u2, ... (one per input)",
    "input_limits": "none (unbounded inputs)",
    "sets.NAME.norm_ball.p": 2,
    "controller.mu": 5.0,
    "controller.gains": "tight",
    "controller.formulation": "sound",
    "controller.cbf_gain": 1.0,
    "controller.margin": 0.05,
    "controller.strict": False,
    "controller.dt": 1e-3,
    "controller.slack_weight": 1000.0,
    "controller.bridging": "auto",
    "simulation.t_final": "last finite breakpoint of the formula + 1",
    "simulation.x0": "none (give --x0 to stlqp run)",
    "simulation.substeps": 4,
})

#: Seconds simulated after the formula's last finite breakpoint by default.
T_FINAL_PAD = 1.0

#: Ready models for ``system.model``: name -> what it is.
MODELS: Mapping[str, str] = MappingProxyType({
    "single_integrator": "x' = u, any dimension (inputs: one per state)",
    "paper_scenario1": "x1' = -x2 + x1^2 + x1 u, x2' = x1 + x2 tanh(x2) + x2 u (2 states, 1 input)",
})

#: The kinds of set a ``[sets.NAME]`` table may give (exactly one per set).
SET_KINDS: tuple[str, ...] = (
    "ball", "ellipse", "norm_ball", "box", "halfspace", "polytope", "expr", "outside", "all_of",
)

#: Largest spec file read, in bytes (a spec is a few kilobytes).
MAX_SPEC_BYTES = 1_000_000

#: Deepest chain of ``outside`` / ``all_of`` references.
MAX_REFERENCE_DEPTH = 32

_TOP_KEYS = ("name", "description", "system", "input_limits", "sets", "spec", "controller", "simulation")
_SYSTEM_KEYS = ("state", "input", "model", "f", "g")
_LIMIT_KEYS = ("box", "A", "b")
_CONTROLLER_KEYS = ("mu", "gains", "formulation", "cbf_gain", "margin", "strict", "dt", "slack_weight", "bridging")
_SIMULATION_KEYS = ("t_final", "x0", "substeps")
_KIND_FIELDS: Mapping[str, tuple[tuple[str, ...], tuple[str, ...]]] = MappingProxyType({
    "ball": (("center", "radius"), ()),
    "ellipse": (("center", "semi_axes"), ()),
    "norm_ball": (("center", "radius"), ("p",)),
    "box": (("lower", "upper"), ()),
    "halfspace": (("a", "b"), ()),
    "polytope": (("A", "b"), ()),
})
_NAME_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


# --------------------------------------------------------------------------
# Errors
# --------------------------------------------------------------------------


def _join(key: str, sub: str | int) -> str:
    if isinstance(sub, int):
        return f"{key}[{sub}]"
    return f"{key}.{sub}" if key else str(sub)


def _kind_name(value: object) -> str:
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, (int, float)):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return "a list"
    return type(value).__name__


def _show(value: object) -> str:
    text = repr(value) if isinstance(value, str) else str(value)
    if isinstance(value, float) and value.is_integer():
        text = str(int(value))
    return text if len(text) <= 60 else text[:57] + "..."


def _suggest(word: str, options: Sequence[str], what: str = "expected one of") -> str:
    close = difflib.get_close_matches(word, list(options), n=1, cutoff=0.6)
    if close:
        return f"; did you mean '{close[0]}'?"
    return f"; {what}: " + ", ".join(options) if options else ""


def _count(k: int, noun: str) -> str:
    """``1 entry``, ``3 entries``: ``noun`` is the singular; plural by ``s``/``ies``."""
    if k == 1:
        return f"1 {noun}"
    plural = noun[:-1] + "ies" if noun.endswith("y") else noun + "s"
    return f"{k} {plural}"


class _Reader:
    """Validation helpers that raise :class:`SpecError` naming the file and key."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str, message: str) -> NoReturn:
        raise SpecError(self.source, key or "(top level)", message)

    def expression_error(self, exc: ExpressionError, key: str) -> NoReturn:
        text = str(exc)
        # ExpressionError texts start with the ``where`` prefix given by us.
        if text.startswith(key):
            where, _, message = text.partition(": ")
            self.fail(where, message)
        self.fail(key, text)

    def table(self, value: object, key: str) -> dict:
        if not isinstance(value, dict):
            self.fail(key, f"must be a table, got {_kind_name(value)}")
        return value

    def keys(self, table: dict, key: str, allowed: Sequence[str], required: Sequence[str] = ()) -> None:
        for k in table:
            if k not in allowed:
                self.fail(_join(key, k), "unknown key" + _suggest(k, allowed))
        for k in required:
            if k not in table:
                self.fail(_join(key, k), "missing (required)")

    def string(self, value: object, key: str, *, nonempty: bool = True) -> str:
        if not isinstance(value, str):
            self.fail(key, f"must be a string, got {_kind_name(value)}")
        if nonempty and not value.strip():
            self.fail(key, "must not be empty")
        return value

    def boolean(self, value: object, key: str) -> bool:
        if not isinstance(value, bool):
            self.fail(key, f"must be true or false, got {_kind_name(value)} {_show(value)}")
        return value

    def choice(self, value: object, key: str, options: Sequence[str]) -> str:
        text = self.string(value, key)
        if text not in options:
            quoted = " or ".join(f"'{o}'" for o in options)
            hint = difflib.get_close_matches(text, list(options), n=1, cutoff=0.5)
            self.fail(key, f"must be {quoted}, got {_show(text)}" + (f"; did you mean '{hint[0]}'?" if hint else ""))
        return text

    def number(
        self,
        value: object,
        key: str,
        *,
        positive: bool = False,
        nonnegative: bool = False,
        above: float | None = None,
    ) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(key, f"must be a number, got {_kind_name(value)} {_show(value)}")
        try:
            x = float(value)
        except OverflowError:
            self.fail(key, f"must be a finite number, got an integer too large for a float")
        if not math.isfinite(x):
            self.fail(key, f"must be a finite number, got {x}")
        if positive and not x > 0:
            self.fail(key, f"must be a positive number, got {_show(value)}")
        if nonnegative and not x >= 0:
            self.fail(key, f"must be a number >= 0, got {_show(value)}")
        if above is not None and not x > above:
            self.fail(key, f"must be a number > {above:g}, got {_show(value)}")
        return x

    def integer(self, value: object, key: str, *, minimum: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(key, f"must be an integer, got {_kind_name(value)} {_show(value)}")
        if value < minimum:
            self.fail(key, f"must be an integer >= {minimum}, got {value}")
        return int(value)

    def vector(self, value: object, key: str, length: int | None = None, what: str = "") -> NDArray[np.float64]:
        if not isinstance(value, list):
            self.fail(key, f"must be a list of numbers, got {_kind_name(value)}")
        if not value:
            self.fail(key, "must not be empty")
        out = np.array([self.number(v, _join(key, i)) for i, v in enumerate(value)], dtype=float)
        if length is not None and out.shape[0] != length:
            self.fail(key, f"has {_count(out.shape[0], 'entry')}, expected {length}" + (f" ({what})" if what else ""))
        return out

    def matrix(self, value: object, key: str, columns: int | None = None, what: str = "") -> NDArray[np.float64]:
        if not isinstance(value, list):
            self.fail(key, f"must be a list of rows (lists of numbers), got {_kind_name(value)}")
        if not value:
            self.fail(key, "must have at least one row")
        rows = []
        for i, row in enumerate(value):
            if not isinstance(row, list):
                self.fail(_join(key, i), f"must be a row (a list of numbers), got {_kind_name(row)}")
            rows.append(self.vector(row, _join(key, i)))
        width = rows[0].shape[0]
        for i, row in enumerate(rows):
            if row.shape[0] != width:
                self.fail(_join(key, i), f"has {_count(row.shape[0], 'entry')}, row 0 has {width}")
        if columns is not None and width != columns:
            self.fail(key, f"rows have {_count(width, 'entry')}, expected {columns}" + (f" ({what})" if what else ""))
        return np.array(rows, dtype=float)

    def names(self, value: object, key: str) -> tuple[str, ...]:
        if not isinstance(value, list):
            self.fail(key, f"must be a list of names (strings), got {_kind_name(value)}")
        if not value:
            self.fail(key, "must name at least one variable")
        for i, name in enumerate(value):
            if not isinstance(name, str):
                self.fail(_join(key, i), f"must be a name (a string), got {_kind_name(name)}")
        try:
            make_symbols(value, where=key)
        except ExpressionError as exc:
            self.expression_error(exc, key)
        return tuple(value)


def _first_nonfinite(value: object, key: str) -> tuple[str, float] | None:
    """Path and value of the first NaN or infinite float in a TOML tree."""
    stack: list[tuple[object, str]] = [(value, key)]
    while stack:
        item, where = stack.pop()
        if isinstance(item, float) and not math.isfinite(item):
            return where, item
        if isinstance(item, dict):
            stack.extend(reversed([(v, _join(where, k)) for k, v in item.items()]))
        elif isinstance(item, list):
            stack.extend(reversed([(v, _join(where, i)) for i, v in enumerate(item)]))
    return None


# --------------------------------------------------------------------------
# Expression sets
# --------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ExpressionSet(Set):
    """The set ``{x | h(x) <= 0}`` of a spec's ``expr = "..."``.

    ``h`` and its gradient are compiled by
    :func:`stlqp.core.expr.compile_scalar_with_gradient` (exact symbolic
    derivative). Unlike the other kinds, **this** ``h`` **is not
    distance-like** in general: ``h = x**2 + y**2 - 1`` is ``3`` at distance
    1 from the unit circle. Margins (``controller.margin``) and the verified
    robustness of a formula over such a set are therefore in units of ``h``,
    not of distance. Write a distance-like expression (``sqrt(x**2 + y**2) -
    1``) when margins should be distances.

    The set is flagged smooth unless the expression uses ``abs``, ``min`` or
    ``max``; a non-smooth expression set cannot be used by the controller.
    Where the derivative is ``0/0`` at a point where ``h`` is finite (the
    centre of ``sqrt(x**2 + y**2) - 1``, a single point where ``h`` is not
    differentiable), the gradient entry is taken as 0, as
    :class:`~stlqp.sets.smooth.Ball` does at its centre; an infinite derivative is
    kept (and refused by the controller).

    Parameters
    ----------
    text : str
        The expression.
    names : tuple of str
        The state names, in order.
    where : str, optional
        Prefix of error messages (the spec key).

    Raises
    ------
    stlqp.core.expr.ExpressionError
        For an expression that is refused.
    """

    text: str
    names: tuple[str, ...]
    where: str = field(default="", compare=False)
    _compiled: ScalarWithGradient = field(init=False, repr=False, compare=False)
    _smooth: bool = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        names = tuple(self.names)
        compiled = compile_scalar_with_gradient(self.text, names, self.where)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "_compiled", compiled)
        object.__setattr__(self, "_smooth", not compiled.expr.has(sympy.Abs, sympy.Min, sympy.Max))

    @property
    def smooth(self) -> bool:  # type: ignore[override]
        return self._smooth

    @property
    def dim(self) -> int:
        return len(self.names)

    @property
    def expression(self) -> sympy.Expr:
        """The SymPy expression of ``h``."""
        return self._compiled.expr

    def value(self, x: ArrayLike) -> NDArray[np.float64]:
        return self._compiled.value(x)

    def gradient(self, x: ArrayLike) -> NDArray[np.float64]:
        return self.value_and_gradient(x)[1]

    def value_and_gradient(self, x: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        with np.errstate(invalid="ignore", divide="ignore"):
            value, grad = self._compiled.value_and_gradient(x)
        undefined = np.isnan(grad) & np.isfinite(value)[..., None]
        if np.any(undefined):
            grad = np.where(undefined, 0.0, grad)
        return value, grad

    def value_and_gradient_list(self, x: list[float]) -> tuple[float, list[float]]:
        out = self._compiled.both.floats(x)  # plain math (expr.ExpressionFunction.floats)
        value, grad = out[0], out[1:]
        if math.isfinite(value) and not all(map(math.isfinite, grad)):
            grad = [0.0 if math.isnan(g) else g for g in grad]
        return value, grad

    def describe(self) -> str:
        return f"expression {self.text} <= 0"


# --------------------------------------------------------------------------
# Problem
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class Problem:
    """A validated spec: everything needed to build, run and verify a controller.

    Attributes
    ----------
    name : str
        ``name`` of the spec (default: the file stem).
    source : str
        The file it was read from (as given), or the ``source`` of :func:`parse_spec`.
    system : ControlAffine
        The model.
    state_names, input_names : tuple of str
        Names of the state and input components, in order.
    input_limits : InputPolytope
        ``A_u u <= b_u`` (no rows when unbounded).
    sets : mapping str -> Set
        The exact sets by name, in file order (read-only).
    formula : Formula
        The parsed formula.
    formula_text : str
        The formula as written.
    options : ControllerOptions
        From ``[controller]``.
    margin : float
        ``controller.margin``: reach targets are tightened by it, keep sets by half.
    dt : float
        ``controller.dt``: the control period.
    t_final : float
        ``simulation.t_final``.
    x0 : tuple of tuple of float
        ``simulation.x0`` (may be empty).
    substeps : int
        ``simulation.substeps``: integration steps per control period.
    description : str
        ``description`` of the spec.
    input_box : tuple of (lower, upper) arrays, or None
        The box when the limits were given as ``box``.
    bridging : {"auto", "off"}
        ``controller.bridging``: splice bridge chains into reach phases whose
        straight way is blocked (:mod:`stlqp.plan.planning`), per initial state.
    """

    name: str
    source: str
    system: ControlAffine
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    input_limits: InputPolytope
    sets: Mapping[str, Set]
    formula: Formula
    formula_text: str
    options: ControllerOptions
    margin: float
    dt: float
    t_final: float
    x0: tuple[tuple[float, ...], ...]
    substeps: int = 4
    description: str = ""
    input_box: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
    bridging: str = "auto"

    @property
    def state_dim(self) -> int:
        """Number of states."""
        return self.system.state_dim

    @property
    def input_dim(self) -> int:
        """Number of inputs."""
        return self.system.input_dim

    def used_sets(self) -> dict[str, Set]:
        """The sets the formula names, in order of first use."""
        out: dict[str, Set] = {}
        for task in fragment_tasks(self.formula, self.sets):
            out.setdefault(task.set_name, self.sets[task.set_name])
        return out

    def check_x0(self, x0: ArrayLike, key: str = "x0") -> tuple[float, ...]:
        """``x0`` as a tuple of floats, or :class:`SpecError` (wrong length, not finite)."""
        arr = np.asarray(x0, dtype=float).reshape(-1)
        if arr.shape[0] != self.state_dim:
            raise SpecError(
                self.source, key,
                f"has {_count(arr.shape[0], 'entry')}, the state has {self.state_dim} ({', '.join(self.state_names)})",
            )
        if not np.all(np.isfinite(arr)):
            raise SpecError(self.source, key, f"must be finite, got {arr.tolist()}")
        return tuple(float(v) for v in arr)


# --------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------


def load_spec(path: str | Path) -> Problem:
    """Read and validate a spec file.

    Parameters
    ----------
    path : str or Path
        The TOML file.

    Returns
    -------
    Problem

    Raises
    ------
    SpecError
        One line ``FILE: KEY: what is wrong`` for anything wrong: unreadable
        file, not TOML, missing, unknown or mistyped keys, dimension
        mismatches, non-finite numbers, unsafe expressions, a formula outside
        the fragment, unknown sets, an empty input polytope, bad options.
    """
    source = str(path)
    p = Path(path)
    if p.is_dir():
        raise SpecError(source, "file", "is a directory, not a spec file")
    if p.exists() and not p.is_file():  # a FIFO (reading it would block), a device
        raise SpecError(source, "file", "not a regular file")
    try:
        with p.open("rb") as fh:
            raw = fh.read(MAX_SPEC_BYTES + 1)
    except OSError as exc:
        reason = exc.strerror or exc.__class__.__name__
        raise SpecError(source, "file", f"cannot read: {reason}") from None
    if len(raw) > MAX_SPEC_BYTES:
        raise SpecError(source, "file", f"larger than {MAX_SPEC_BYTES} bytes; a spec file is a few kilobytes")
    try:
        text = raw.decode("utf-8-sig")  # a leading byte-order mark is dropped
    except UnicodeDecodeError as exc:
        raise SpecError(source, "file", f"not UTF-8 text (byte {exc.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        message = str(exc)
        found = re.search(r"\(at line (\d+), column (\d+)\)", message)
        if found:
            plain = message[: found.start()].strip()
            raise SpecError(source, f"line {found.group(1)}", f"not valid TOML: {plain} (column {found.group(2)})") from None
        found = re.search(r"\(at end of document\)", message)
        where = "end of file" if found else "file"
        raise SpecError(source, where, f"not valid TOML: {message}") from None
    except RecursionError:
        raise SpecError(source, "file", "not valid TOML: nested too deeply") from None
    except ValueError as exc:  # e.g. an integer of thousands of digits (Python's int-string limit)
        raise SpecError(source, "file", f"not valid TOML: {exc}".split("; use sys.")[0]) from None
    default_name = p.stem or source
    return parse_spec(data, source, default_name=default_name)


def parse_spec(data: Mapping[str, Any], source: str = "<spec>", *, default_name: str | None = None) -> Problem:
    """Validate a spec given as a dictionary (what :func:`tomllib.loads` returns).

    Parameters
    ----------
    data : mapping
        The spec's tables and values.
    source : str, default "<spec>"
        Name used as ``FILE`` in error messages and as :attr:`Problem.source`.
    default_name : str, optional
        ``name`` when the spec gives none (default: ``source``).

    Returns
    -------
    Problem

    Raises
    ------
    SpecError
        As :func:`load_spec`.
    """
    r = _Reader(source)
    data = dict(r.table(data, ""))
    bad = _first_nonfinite(data, "")
    if bad is not None:
        r.fail(bad[0], f"must be a finite number, got {bad[1]} (nan and inf are not allowed)")
    r.keys(data, "", _TOP_KEYS, ("system", "sets", "spec"))
    name = r.string(data["name"], "name") if "name" in data else (default_name or source)
    description = r.string(data["description"], "description", nonempty=False) if "description" in data else ""

    system, state_names, input_names = _system(r, r.table(data["system"], "system"))
    n, m = system.state_dim, system.input_dim
    input_limits, input_box = _input_limits(r, data.get("input_limits"), m, input_names)
    sets = _sets(r, r.table(data["sets"], "sets"), state_names)
    formula, formula_text = _formula(r, r.table(data["spec"], "spec"), sets)
    options, margin, dt, bridging = _controller(r, data.get("controller", {}))
    t_final, x0, substeps = _simulation(r, data.get("simulation", {}), formula, sets, n, state_names)
    if dt >= t_final:
        r.fail("controller.dt", f"must be smaller than simulation.t_final = {t_final:g}, got {dt:g}")
    size = simulation_size_problem(t_final, dt, substeps)
    if size is not None:
        r.fail("simulation.substeps" if substeps > MAX_SUBSTEPS else "controller.dt", size)
    return Problem(
        name=name,
        source=source,
        system=system,
        state_names=state_names,
        input_names=input_names,
        input_limits=input_limits,
        sets=MappingProxyType(sets),
        formula=formula,
        formula_text=formula_text,
        options=options,
        margin=margin,
        dt=dt,
        t_final=t_final,
        x0=x0,
        substeps=substeps,
        description=description,
        input_box=input_box,
        bridging=bridging,
    )


def _system(r: _Reader, table: dict) -> tuple[ControlAffine, tuple[str, ...], tuple[str, ...]]:
    r.keys(table, "system", _SYSTEM_KEYS, ("state",))
    state = r.names(table["state"], "system.state")
    n = len(state)
    has_model = "model" in table
    has_fg = "f" in table or "g" in table
    if has_model and has_fg:
        key = "system.f" if "f" in table else "system.g"
        r.fail(key, "give either model or f and g, not both")
    if not has_model and not has_fg:
        r.fail("system", "give model = \"single_integrator\" or \"paper_scenario1\", or the expressions f and g")
    if has_model:
        model = r.choice(table["model"], "system.model", tuple(MODELS))
        if model == "paper_scenario1":
            if n != 2:
                r.fail("system.state", f"the model paper_scenario1 has 2 states, got {n}")
            system = paper_scenario1()
        else:
            system = single_integrator(n)
        m = system.input_dim
        inputs = _input_names(r, table, m, state)
        return system, state, inputs
    for k in ("f", "g"):
        if k not in table:
            r.fail(f"system.{k}", "missing (required with the other of f and g)")
    f_raw, g_raw = table["f"], table["g"]
    if not isinstance(f_raw, list) or not all(isinstance(e, str) for e in f_raw):
        r.fail("system.f", "must be a list of expressions (strings), one per state")
    if len(f_raw) != n:
        r.fail("system.f", f"has {_count(len(f_raw), 'expression')}, the state has {n} ({', '.join(state)})")
    if not isinstance(g_raw, list) or not all(isinstance(row, list) for row in g_raw):
        r.fail("system.g", "must be a list of rows (lists of expressions), one row per state")
    if len(g_raw) != n:
        r.fail("system.g", f"has {_count(len(g_raw), 'row')}, the state has {n}: g is n x m (states x inputs)")
    for i, row in enumerate(g_raw):
        if not row:
            r.fail(f"system.g[{i}]", "must not be empty")
        for j, e in enumerate(row):
            if not isinstance(e, str):
                r.fail(f"system.g[{i}][{j}]", f"must be an expression (a string), got {_kind_name(e)}")
    widths = {len(row) for row in g_raw}
    if len(widths) != 1:
        r.fail("system.g", f"rows have different lengths {sorted(widths)}")
    m = widths.pop()
    inputs = _input_names(r, table, m, state)
    try:
        fc = compile_vector(f_raw, state, "system.f")
    except ExpressionError as exc:
        r.expression_error(exc, "system.f")
    try:
        gc = compile_matrix(g_raw, state, "system.g")
    except ExpressionError as exc:
        r.expression_error(exc, "system.g")
    symbols = make_symbols(state)
    jac = fc.expr.jacobian(list(symbols))
    linear = None
    at_zero = fc.expr.subs({s: 0 for s in symbols})
    if not jac.free_symbols and not gc.expr.free_symbols and all(v == 0 for v in at_zero):
        try:
            linear = (np.array(jac.tolist(), dtype=float), np.array(gc.expr.tolist(), dtype=float))
        except (TypeError, ValueError):  # pragma: no cover - constants that are not real numbers
            linear = None
        if linear is not None and not (np.all(np.isfinite(linear[0])) and np.all(np.isfinite(linear[1]))):
            linear = None
    try:
        system = ControlAffine(
            fc.function, gc.function, n, m, name="expression model", vectorized=True, linear=linear,
            fg_list=None if linear is not None else _ExpressionFG(fc.function, gc.function, m),
        )
    except (TypeError, ValueError) as exc:
        r.fail("system", str(exc))
    return system, state, inputs


@dataclass(frozen=True)
class _ExpressionFG:
    """``ControlAffine.fg_list`` of an expression model: ``f`` and ``g`` in plain floats.

    ``ExpressionFunction.floats`` (Python's ``math``, NumPy's values wherever
    the two would differ); picklable, unlike a closure.
    """

    f: ExpressionFunction
    g: ExpressionFunction
    input_dim: int

    def __call__(self, x: list[float]) -> tuple[list[float], list[list[float]]]:
        flat = self.g.floats(x)
        m = self.input_dim
        return self.f.floats(x), [flat[i : i + m] for i in range(0, len(flat), m)]


def _input_names(r: _Reader, table: dict, m: int, state: tuple[str, ...]) -> tuple[str, ...]:
    if "input" in table:
        inputs = r.names(table["input"], "system.input")
        if len(inputs) != m:
            r.fail("system.input", f"names {_count(len(inputs), 'input')}, the model has {m}")
    else:
        inputs = ("u",) if m == 1 else tuple(f"u{i + 1}" for i in range(m))
    clash = [x for x in inputs if x in state]
    if clash:
        r.fail("system.input", f"name {clash[0]!r} is also a state name")
    return inputs


def _input_limits(
    r: _Reader, raw: object, m: int, input_names: tuple[str, ...]
) -> tuple[InputPolytope, tuple[NDArray[np.float64], NDArray[np.float64]] | None]:
    if raw is None:
        return InputPolytope.unbounded(m), None
    table = r.table(raw, "input_limits")
    r.keys(table, "input_limits", _LIMIT_KEYS)
    if not table:
        return InputPolytope.unbounded(m), None
    box = None
    if "box" in table:
        if "A" in table or "b" in table:
            r.fail("input_limits.box", "give either box or A and b, not both")
        rows = r.matrix(table["box"], "input_limits.box", 2, "a [lower, upper] pair per input")
        if rows.shape[0] != m:
            r.fail("input_limits.box", f"has {_count(rows.shape[0], '[lower, upper] pair')}, the system has {_count(m, 'input')} ({', '.join(input_names)})")
        for i, (lo, hi) in enumerate(rows):
            if lo > hi:
                r.fail(f"input_limits.box[{i}]", f"lower {lo:g} exceeds upper {hi:g}")
        box = (rows[:, 0].copy(), rows[:, 1].copy())
        try:
            return InputPolytope.box(box[0], box[1]), box
        except ValueError as exc:
            r.fail("input_limits.box", str(exc).removeprefix("input_limits: "))
    for k in ("A", "b"):
        if k not in table:
            r.fail(f"input_limits.{k}", "missing (A and b go together)")
    A = r.matrix(table["A"], "input_limits.A", m, f"one column per input: {', '.join(input_names)}")
    b = r.vector(table["b"], "input_limits.b", A.shape[0], "one per row of A")
    zero = np.flatnonzero(np.all(A == 0.0, axis=1))
    if zero.size:
        r.fail(f"input_limits.A[{int(zero[0])}]", "is a zero row")
    try:
        return InputPolytope(A, b), None
    except ValueError as exc:
        r.fail("input_limits", str(exc).removeprefix("input_limits: "))


# --------------------------------------------------------------------------
# Sets
# --------------------------------------------------------------------------


def _sets(r: _Reader, table: dict, state: tuple[str, ...]) -> dict[str, Set]:
    if not table:
        r.fail("sets", "must define at least one set")
    n = len(state)
    kinds: dict[str, tuple[str, object]] = {}
    for name, body in table.items():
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
            if k not in SET_KINDS:
                r.fail(_join(key, k), "unknown key" + _suggest(k, SET_KINDS))
        if not present:
            r.fail(key, "missing the kind of set: give one of " + ", ".join(SET_KINDS))
        if len(present) > 1:
            r.fail(key, f"give exactly one kind of set, got {' and '.join(present)}")
        kinds[name] = (present[0], body[present[0]])

    built: dict[str, Set] = {}
    for name, (kind, value) in kinds.items():
        if kind not in ("outside", "all_of"):
            built[name] = _primitive(r, f"sets.{name}.{kind}", kind, value, state)

    def resolve(name: str, chain: tuple[str, ...]) -> Set:
        if name in built:
            return built[name]
        kind, value = kinds[name]
        key = f"sets.{name}.{kind}"
        if len(chain) > MAX_REFERENCE_DEPTH:
            r.fail(key, f"references nested deeper than {MAX_REFERENCE_DEPTH} sets")
        if kind == "outside":
            refs = [r.string(value, key)]
            keys = [key]
        else:
            if not isinstance(value, list) or not value:
                r.fail(key, "must be a non-empty list of set names")
            refs = [r.string(v, _join(key, i)) for i, v in enumerate(value)]
            keys = [_join(key, i) for i in range(len(refs))]
        parts = []
        for ref, ref_key in zip(refs, keys):
            if ref not in kinds:
                r.fail(ref_key, f"unknown set '{ref}'" + _suggest(ref, [k for k in kinds if k != name], "known sets"))
            if ref == name or ref in chain:
                cycle = " -> ".join(chain[chain.index(ref):] + (name, ref)) if ref in chain else f"{name} -> {name}"
                r.fail(ref_key, f"reference cycle {cycle}")
            parts.append(resolve(ref, chain + (name,)))
        result: Set = Complement(parts[0]) if kind == "outside" else Intersection(tuple(parts))
        built[name] = result
        return result

    out: dict[str, Set] = {}
    for name in kinds:
        out[name] = resolve(name, ())
    return out


def _primitive(r: _Reader, key: str, kind: str, value: object, state: tuple[str, ...]) -> Set:
    n = len(state)
    dim_text = f"one per state: {', '.join(state)}"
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
        if kind == "ball":
            center = r.vector(table["center"], f"{key}.center", n, dim_text)
            radius = r.number(table["radius"], f"{key}.radius", positive=True)
            return Ball(center, radius)
        if kind == "ellipse":
            center = r.vector(table["center"], f"{key}.center", n, dim_text)
            axes = r.vector(table["semi_axes"], f"{key}.semi_axes", n, dim_text)
            for i, a in enumerate(axes):
                if not a > 0:
                    r.fail(f"{key}.semi_axes[{i}]", f"must be a positive number, got {_show(float(a))}")
            return Ellipse(center, axes)
        if kind == "norm_ball":
            center = r.vector(table["center"], f"{key}.center", n, dim_text)
            radius = r.number(table["radius"], f"{key}.radius", positive=True)
            p = table.get("p", DEFAULTS["sets.NAME.norm_ball.p"])
            if isinstance(p, str):
                if p not in ("inf",):
                    r.fail(f"{key}.p", f"must be 1, 2 or \"inf\", got {_show(p)}")
                order = math.inf
            else:
                order = r.number(p, f"{key}.p")
                if order not in (1.0, 2.0):
                    r.fail(f"{key}.p", f"must be 1, 2 or \"inf\", got {_show(p)}")
            if order == 2.0:
                return Ball(center, radius)  # the same set; Ball has the controller's fast path
            return NormBall(center, radius, order)
        if kind == "box":
            lower = r.vector(table["lower"], f"{key}.lower", n, dim_text)
            upper = r.vector(table["upper"], f"{key}.upper", n, dim_text)
            for i, (lo, hi) in enumerate(zip(lower, upper)):
                if lo > hi:
                    r.fail(f"{key}.lower[{i}]", f"{lo:g} exceeds upper[{i}] = {hi:g}")
            return Box(lower, upper)
        if kind == "halfspace":
            a = r.vector(table["a"], f"{key}.a", n, dim_text)
            b = r.number(table["b"], f"{key}.b")
            if not np.any(a):
                r.fail(f"{key}.a", "must not be the zero vector")
            return Halfspace(a, b)
        # polytope
        A = r.matrix(table["A"], f"{key}.A", n, dim_text)
        b = r.vector(table["b"], f"{key}.b", A.shape[0], "one per row of A")
        zero = np.flatnonzero(np.all(A == 0.0, axis=1))
        if zero.size:
            r.fail(f"{key}.A[{int(zero[0])}]", "is a zero row")
        return Polytope(A, b)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, SpecError):
            raise
        r.fail(key, str(exc))


# --------------------------------------------------------------------------
# Formula, controller, simulation
# --------------------------------------------------------------------------


def _formula(r: _Reader, table: dict, sets: Mapping[str, Set]) -> tuple[Formula, str]:
    r.keys(table, "spec", ("formula",), ("formula",))
    text = r.string(table["formula"], "spec.formula")
    try:
        formula = parse(text)
    except STLSyntaxError as exc:
        r.fail("spec.formula", f"syntax error at {exc}")
    except RecursionError:
        r.fail("spec.formula", "nested too deeply")
    except (TypeError, ValueError) as exc:
        r.fail("spec.formula", str(exc))
    try:
        tasks = fragment_tasks(formula, sets)
    except UnknownSetError as exc:
        close = difflib.get_close_matches(exc.name, list(sets), n=1, cutoff=0.6)
        r.fail("spec.formula", str(exc) + (f"; did you mean '{close[0]}'?" if close else ""))
    except FragmentError as exc:
        r.fail("spec.formula", str(exc))
    # the controller needs a smooth version of every set the formula uses
    from stlqp.sets.smoothing import smooth_inner  # local: only specs with non-smooth sets need it

    seen: list[str] = []
    for task in tasks:
        name = task.set_name
        if name in seen:
            continue
        seen.append(name)
        s = sets[name]
        if s.smooth:
            continue
        try:
            smooth_inner(s)
        except (TypeError, ValueError) as exc:
            if _has_nonsmooth_expression(s):
                r.fail(f"sets.{name}", "the controller cannot use this set: an expr set that uses abs, min or max "
                       "is not continuously differentiable and has no known smooth approximation")
            r.fail(f"sets.{name}", f"the controller cannot use this set: {exc}")
    return formula, text


def _has_nonsmooth_expression(s: Set) -> bool:
    if isinstance(s, ExpressionSet):
        return not s.smooth
    if isinstance(s, Complement):
        return _has_nonsmooth_expression(s.inner)
    if isinstance(s, Intersection):
        return any(_has_nonsmooth_expression(p) for p in s.parts)
    return False


def _controller(r: _Reader, raw: object) -> tuple[ControllerOptions, float, float, str]:
    table = r.table(raw, "controller")
    r.keys(table, "controller", _CONTROLLER_KEYS)
    d = DEFAULTS
    mu = r.number(table.get("mu", d["controller.mu"]), "controller.mu", above=1.0)
    gains = r.choice(table.get("gains", d["controller.gains"]), "controller.gains", ("tight", "paper"))
    formulation = r.choice(table.get("formulation", d["controller.formulation"]), "controller.formulation", ("sound", "paper"))
    cbf_gain = r.number(table.get("cbf_gain", d["controller.cbf_gain"]), "controller.cbf_gain", positive=True)
    margin = r.number(table.get("margin", d["controller.margin"]), "controller.margin", nonnegative=True)
    strict = r.boolean(table.get("strict", d["controller.strict"]), "controller.strict")
    dt = r.number(table.get("dt", d["controller.dt"]), "controller.dt", positive=True)
    slack_weight = r.number(table.get("slack_weight", d["controller.slack_weight"]), "controller.slack_weight", positive=True)
    bridging = r.choice(table.get("bridging", d["controller.bridging"]), "controller.bridging", ("auto", "off"))
    try:
        options = ControllerOptions(
            mu=mu, gains=gains, formulation=formulation, cbf_gain=cbf_gain, slack_weight=slack_weight, strict=strict
        )
    except ValueError as exc:  # pragma: no cover - everything is checked above
        r.fail("controller", str(exc))
    return options, margin, dt, bridging


#: Most control steps (``t_final / dt``) and integration substeps per control
#: step a spec may ask for in one run. A million steps take 10-30 s per run
#: here; the limits turn a mistyped ``dt`` or ``t_final`` (``1e-12``, ``1e9``)
#: into a clear error instead of hours of work or an out-of-memory failure.
MAX_CONTROL_STEPS = 1_000_000
MAX_SUBSTEPS = 100


def simulation_size_problem(t_final: float, dt: float, substeps: int) -> str | None:
    """What is wrong with a run of ``t_final / dt`` control steps of ``substeps`` substeps, or ``None``."""
    if substeps > MAX_SUBSTEPS:
        return f"at most {MAX_SUBSTEPS} integration steps per control period, got {substeps}"
    steps = t_final / dt
    if not steps <= MAX_CONTROL_STEPS:  # also catches an overflow to inf
        return (f"t_final / dt = {t_final:g} / {dt:g} = {steps:.3g} control steps per run, "
                f"more than {MAX_CONTROL_STEPS:.0e}; use a larger dt or a shorter t_final")
    return None


def default_t_final(formula: Formula) -> float:
    """The formula's last finite breakpoint plus :data:`T_FINAL_PAD`.

    Breakpoints are 0 and every finite bound of the intervals of the
    top-level conjuncts (the phase boundaries of :mod:`stlqp.logic.schedule`).

    Parameters
    ----------
    formula : Formula

    Returns
    -------
    float
    """
    points = [0.0]
    stack = [formula]
    while stack:
        f = stack.pop()
        interval = getattr(f, "interval", None)
        if interval is not None:
            points.append(float(interval.start))
            if math.isfinite(interval.end):
                points.append(float(interval.end))
        stack.extend(f.children())
    return max(points) + T_FINAL_PAD


def _simulation(
    r: _Reader, raw: object, formula: Formula, sets: Mapping[str, Set], n: int, state: tuple[str, ...]
) -> tuple[float, tuple[tuple[float, ...], ...], int]:
    table = r.table(raw, "simulation")
    r.keys(table, "simulation", _SIMULATION_KEYS)
    if "t_final" in table:
        t_final = r.number(table["t_final"], "simulation.t_final", positive=True)
    else:
        t_final = default_t_final(formula)
    substeps = r.integer(table.get("substeps", DEFAULTS["simulation.substeps"]), "simulation.substeps", minimum=1)
    x0: list[tuple[float, ...]] = []
    if "x0" in table:
        raw_x0 = table["x0"]
        if not isinstance(raw_x0, list):
            r.fail("simulation.x0", f"must be a list of states (lists of {n} numbers), got {_kind_name(raw_x0)}")
        if raw_x0 and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in raw_x0):
            example = "[[" + ", ".join(_show(v) for v in raw_x0) + "]]"
            r.fail("simulation.x0", f"must be a list of states, got a list of numbers; write {example} for one state")
        for i, state_value in enumerate(raw_x0):
            key = f"simulation.x0[{i}]"
            if not isinstance(state_value, list):
                r.fail(key, f"must be a state (a list of {n} numbers), got {_kind_name(state_value)}")
            vec = r.vector(state_value, key, n, f"one per state: {', '.join(state)}")
            x0.append(tuple(float(v) for v in vec))
    return t_final, tuple(x0), substeps


def packaged_scenarios() -> dict[str, Path]:
    """The spec files shipped in ``stlqp/scenarios`` (the paper's scenarios), by stem.

    Returns
    -------
    dict str -> Path
    """
    folder = Path(__file__).resolve().parent.parent / "scenarios"
    return {p.stem: p for p in sorted(folder.glob("*.toml"))}
