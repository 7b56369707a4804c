"""Spec files (TOML) to a validated [`Problem`][stlqp.io.spec.Problem]; [`stlqp.pipeline`][stlqp.pipeline] builds and
runs it.

Problem solved
--------------
A user describes a mission in a TOML file (every key is documented in the
spec format, docs/spec-format.md): the control-affine model
``x' = f(x) + g(x) u``, the input polytope ``A_u u <= b_u``, named sets
``{x | h(x) <= 0}``, an STL formula over the set names, the controller's
options and the initial states to simulate. [`load_spec`][stlqp.io.spec.load_spec] and
[`parse_spec`][stlqp.io.spec.parse_spec] turn such a file into an immutable [`Problem`][stlqp.io.spec.Problem] made
of the library's own objects; they only read and check, they build no
controller.

Key points
----------
* A spec file is data: it can never run code. Expressions (``f``, ``g``,
  ``expr`` sets) go through [`stlqp.core.expr`][stlqp.core.expr], a whitelist parser.
* Everything wrong raises [`SpecError`][stlqp.core.errors.SpecError] (a ``ValueError``) whose text is
  one line ``FILE: KEY: what is wrong``, ``KEY`` being the dotted path of the
  offending value (``file`` for an unreadable file, ``line N`` for bad TOML);
  unknown keys are refused with the closest known key suggested.
* Every default lives in `DEFAULTS` ([`stlqp.io.spec_format`][stlqp.io.spec_format]).
* The value checks are in [`stlqp.io.spec_reader`][stlqp.io.spec_reader], the ``[sets]``
  section in [`stlqp.io.spec_sets`][stlqp.io.spec_sets].
"""

from __future__ import annotations

import difflib
import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.control import formulations
from stlqp.control.intersample import IntersampleError, IntersampleMargin
from stlqp.control.objective import ExpressionPolicy
from stlqp.control.options import OBJECTIVES, ControllerOptions, LookAheadPoint
from stlqp.control.qp import InputPolytope
from stlqp.core.errors import SpecError
from stlqp.data.runs import Trajectory
from stlqp.io.spec_disturbance import read_disturbance
from stlqp.io.spec_format import DEFAULTS, MODELS, SET_KINDS, T_FINAL_PAD
from stlqp.io.spec_plot import PlotView, read_plot
from stlqp.io.spec_reader import Reader, counted, first_nonfinite, kind_name, show, suggest
from stlqp.io.spec_semantics import read_sample_every
from stlqp.io.spec_sets import has_nonsmooth_expression, read_sets
from stlqp.logic.planner import planned_sets
from stlqp.logic.rewrite import rewrite
from stlqp.logic.sampled import SampledPlan, sampled_strengthening
from stlqp.logic.schedule import FragmentError, Schedule, UnknownSetError
from stlqp.logic.stl import Formula, STLSyntaxError, parse
from stlqp.logic.verify import RunReport, verify_run
from stlqp.models.disturbance import Disturbance
from stlqp.models.dynamics import ControlAffine, paper_scenario1, single_integrator
from stlqp.models.expression import ExpressionModelError, expression_model
from stlqp.sets.base import Set
from stlqp.sets.expression import ExpressionSet  # re-exported: its home before stlqp.sets.expression

__all__ = [
    "DEFAULTS",
    "MODELS",
    "SET_KINDS",
    "MAX_CONTROL_STEPS",
    "SpecError",
    "ExpressionSet",
    "Problem",
    "load_spec",
    "parse_spec",
    "packaged_scenarios",
    "default_t_final",
    "simulation_size_problem",
]

#: Largest spec file read, in bytes (a spec is a few kilobytes).
MAX_SPEC_BYTES = 1_000_000

#: Most control steps (``t_final / dt``) and integration substeps per control
#: step a spec may ask for in one run: the limits turn a mistyped ``dt`` or
#: ``t_final`` (``1e-12``, ``1e9``) into a clear error instead of a run that
#: does not end or runs out of memory.
MAX_CONTROL_STEPS = 1_000_000
MAX_SUBSTEPS = 100

_TOP_KEYS = (
    "name",
    "description",
    "system",
    "input_limits",
    "sets",
    "spec",
    "controller",
    "simulation",
    "team",
    "plot",
    "disturbance",
)
_SYSTEM_KEYS = ("state", "input", "model", "f", "g")
_LIMIT_KEYS = ("box", "A", "b")
_CONTROLLER_KEYS = (
    "mu",
    "gains",
    "formulation",
    "cbf_gain",
    "margin",
    "strict",
    "dt",
    "slack_weight",
    "bridging",
    "leg_gains",
    "hocbf_gain",
    "prediction_margin",
    "approach_share",
    "look_ahead",
    "objective",
    "deep_gain",
    "deep_spread",
    "nominal",
    "intersample",
    "prune",
)
_SIMULATION_KEYS = ("t_final", "x0", "substeps")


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
        The file it was read from (as given), or the ``source`` of [`parse_spec`][stlqp.io.spec.parse_spec].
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
    bridging : {"auto", "uncertified", "off"}
        ``controller.bridging``: splice bridge chains into reach phases whose
        straight way is blocked ([`stlqp.plan.planning`][stlqp.plan.planning]), per initial state.
    leg_gains : bool
        ``controller.leg_gains`` (default true): give each bridge leg its own CBF gain (at most ``0.5 / dt``), so that its
        leg-time bound is its travel time (docs/bridging.md, step 5).
    plot : PlotView or None
        ``[plot]``: the position coordinates of each robot in the figures (``None``: chosen from the sets).
    disturbance : Disturbance or None
        ``[disturbance]``: the plant is ``x' = f + g u + w``, ``|w| <= bound``; with ``robust``,
        ``options.disturbance_bound`` is its bound ([`stlqp.io.spec_disturbance`][stlqp.io.spec_disturbance]).
    sample_every : float or None
        ``spec.sample_every`` with ``spec.semantics = "sampled"``: the formula is verified at the instants
        ``k T`` only; ``None``: in continuous time.
    sampled : SampledPlan or None
        With ``sample_every``: the continuous-time strengthening the controller runs, planned for ``x0``
        ([`stlqp.logic.sampled.sampled_strengthening`][stlqp.logic.sampled.sampled_strengthening]); its
        waypoint sets are in ``sets``.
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
    leg_gains: bool = True
    plot: PlotView | None = None
    disturbance: Disturbance | None = None
    sample_every: float | None = None
    sampled: SampledPlan | None = None

    @property
    def synthesis_formula(self) -> Formula:
        """The formula the planner and the controller take: ``formula``, or its sampled strengthening."""
        return self.formula if self.sampled is None else self.sampled.formula

    @property
    def state_dim(self) -> int:
        """Number of states."""
        return self.system.state_dim

    @property
    def input_dim(self) -> int:
        """Number of inputs."""
        return self.system.input_dim

    def used_sets(self) -> dict[str, Set]:
        """The sets the formula names, in order of first use (of ``synthesis_formula``: with sampled semantics
        the waypoint boxes are among them).

        The names are planned once per problem (the planner's candidates of a formula of 1,000
        conjuncts take a tenth of a second, and ``stlqp check`` asks three times): a problem is
        frozen and its sets a read-only mapping, so the names cannot change; the cache is checked
        against the formula and the sets it was computed for all the same.
        """
        cached = self.__dict__.get("_used_names")
        formula = self.synthesis_formula  # with sampled semantics, the waypoints are among them
        if cached is None or cached[0] is not formula or cached[1] != self.sets:
            _, used = planned_sets(formula, self.sets)
            cached = (formula, dict(self.sets), used)
            object.__setattr__(self, "_used_names", cached)  # a cache, not a field: not compared or copied
        return {name: self.sets[name] for name in cached[2]}

    def verify_run(self, trajectory: Trajectory, schedule: Schedule | None = None) -> RunReport:
        """[`verify_run`][stlqp.logic.verify.verify_run] of a run against this problem: its formula as written,
        its exact sets, its input limits, and its semantics (``sample_every``)."""
        return verify_run(
            self.formula, self.sets, trajectory, self.input_limits, schedule, sample_every=self.sample_every
        )

    def check_x0(self, x0: ArrayLike, key: str = "x0") -> tuple[float, ...]:
        """``x0`` as a tuple of floats, or [`SpecError`][stlqp.core.errors.SpecError] (wrong length, not finite)."""
        arr = np.asarray(x0, dtype=float).reshape(-1)
        if arr.shape[0] != self.state_dim:
            raise SpecError(
                self.source,
                key,
                f"has {counted(arr.shape[0], 'entry')}, the state has {self.state_dim} ({', '.join(self.state_names)})",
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
    data = _toml(_read_bytes(p, source), source)
    return parse_spec(data, source, default_name=p.stem or source)


def _read_bytes(p: Path, source: str) -> bytes:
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
    return raw


def _toml(raw: bytes, source: str) -> dict[str, Any]:
    try:
        text = raw.decode("utf-8-sig")  # a leading byte-order mark is dropped
    except UnicodeDecodeError as exc:
        raise SpecError(source, "file", f"not UTF-8 text (byte {exc.start})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        message = str(exc)
        found = re.search(r"\(at line (\d+), column (\d+)\)", message)
        if found:
            plain = message[: found.start()].strip()
            raise SpecError(
                source, f"line {found.group(1)}", f"not valid TOML: {plain} (column {found.group(2)})"
            ) from None
        found = re.search(r"\(at end of document\)", message)
        where = "end of file" if found else "file"
        raise SpecError(source, where, f"not valid TOML: {message}") from None
    except RecursionError:
        raise SpecError(source, "file", "not valid TOML: nested too deeply") from None
    except ValueError as exc:  # e.g. an integer of thousands of digits (Python's int-string limit)
        raise SpecError(source, "file", f"not valid TOML: {exc}".split("; use sys.")[0]) from None


def parse_spec(data: Mapping[str, Any], source: str = "<spec>", *, default_name: str | None = None) -> Problem:
    """Validate a spec given as a dictionary (what `tomllib.loads` returns).

    Parameters
    ----------
    data : mapping
        The spec's tables and values.
    source : str, default "<spec>"
        Name used as ``FILE`` in error messages and as `Problem.source`.
    default_name : str, optional
        ``name`` when the spec gives none (default: ``source``).

    Returns
    -------
    Problem

    Raises
    ------
    SpecError
        As [`load_spec`][stlqp.io.spec.load_spec].
    """
    r = Reader(source)
    data = dict(r.table(data, ""))
    bad = first_nonfinite(data, "")
    if bad is not None:
        r.fail(bad[0], f"must be a finite number, got {bad[1]} (nan and inf are not allowed)")
    team_sets: dict[str, Set] = {}
    if "team" in data:  # N copies of one robot and their pairwise separation (stlqp.io.spec_team)
        from stlqp.io.spec_team import expand_team

        data, team_sets = expand_team(r, data)
    r.keys(data, "", _TOP_KEYS, ("system", "sets", "spec"))
    name = r.string(data["name"], "name") if "name" in data else (default_name or source)
    description = r.string(data["description"], "description", nonempty=False) if "description" in data else ""
    system, state_names, input_names = _system(r, r.table(data["system"], "system"))
    input_limits, input_box = _input_limits(r, data.get("input_limits"), system.input_dim, input_names)
    sets = read_sets(r, r.table(data["sets"], "sets"), state_names) | team_sets
    plot = read_plot(r, data.get("plot"), state_names)
    formula, formula_text, sets, used = _formula(r, r.table(data["spec"], "spec"), sets)
    controller = data.get("controller", {})
    options, margin, dt, bridging = _controller(r, controller, state_names, len(input_names))
    leg_gains = r.boolean(
        controller.get("leg_gains", DEFAULTS["controller.leg_gains"]) if isinstance(controller, dict) else True,
        "controller.leg_gains",
    )
    if options.sample_period is not None:  # the model and the inputs the inter-sample margin needs
        try:
            IntersampleMargin.build(options.sample_period, [], [], [], system, input_limits, options.cbf_gain)
        except IntersampleError as exc:
            r.fail("controller.intersample", str(exc))
    disturbance = read_disturbance(r, data.get("disturbance"), state_names)
    if disturbance is not None and disturbance.robust_bound > 0.0:
        options = replace(options, disturbance_bound=disturbance.bound, disturbance_norm=disturbance.norm)
    t_final, x0, substeps = _simulation(r, data.get("simulation", {}), formula, state_names)
    _check_run_size(r, dt, t_final, substeps)
    sample_every = read_sample_every(r, data["spec"], dt)
    sampled = None
    if sample_every is not None:
        sampled, sets, used = _sampled(r, formula, sets, sample_every, system, input_box, x0, margin, t_final)
    problem = Problem(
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
        leg_gains=leg_gains,
        plot=plot,
        disturbance=disturbance,
        sample_every=sample_every,
        sampled=sampled,
    )
    # the names the candidates use, planned above on the sets before their rewrites added theirs: the
    # same names (the rewrites name their sets deterministically; tests/test_spec.py compares), kept
    # for Problem.used_sets
    object.__setattr__(problem, "_used_names", (problem.synthesis_formula, dict(sets), used))
    return problem


# --------------------------------------------------------------------------
# System and input limits
# --------------------------------------------------------------------------


def _system(r: Reader, table: dict) -> tuple[ControlAffine, tuple[str, ...], tuple[str, ...]]:
    r.keys(table, "system", _SYSTEM_KEYS, ("state",))
    state = r.names(table["state"], "system.state")
    has_model = "model" in table
    has_fg = "f" in table or "g" in table
    if has_model and has_fg:
        r.fail("system.f" if "f" in table else "system.g", "give either model or f and g, not both")
    if not has_model and not has_fg:
        r.fail("system", 'give model = "single_integrator" or "paper_scenario1", or the expressions f and g')
    if not has_model:
        return _expression_system(r, table, state)
    system = _ready_model(r, table["model"], state)
    return system, state, _input_names(r, table, system.input_dim, state)


def _ready_model(r: Reader, raw: object, state: tuple[str, ...]) -> ControlAffine:
    model = r.choice(raw, "system.model", tuple(MODELS))
    if model == "paper_scenario1":
        if len(state) != 2:
            r.fail("system.state", f"the model paper_scenario1 has 2 states, got {len(state)}")
        return paper_scenario1()
    return single_integrator(len(state))


def _expression_system(
    r: Reader, table: dict, state: tuple[str, ...]
) -> tuple[ControlAffine, tuple[str, ...], tuple[str, ...]]:
    for k in ("f", "g"):
        if k not in table:
            r.fail(f"system.{k}", "missing (required with the other of f and g)")
    f_texts = _f_texts(r, table["f"], state)
    g_texts = _g_texts(r, table["g"], state)
    inputs = _input_names(r, table, len(g_texts[0]), state)
    try:
        system = expression_model(state, inputs, f_texts, g_texts, where="system")
    except ExpressionModelError as exc:
        r.fail(exc.key, exc.message)
    return system, state, inputs


def _f_texts(r: Reader, raw: object, state: tuple[str, ...]) -> list[str]:
    n = len(state)
    if not isinstance(raw, list) or not all(isinstance(e, str) for e in raw):
        r.fail("system.f", "must be a list of expressions (strings), one per state")
    if len(raw) != n:
        r.fail("system.f", f"has {counted(len(raw), 'expression')}, the state has {n} ({', '.join(state)})")
    return raw


def _g_texts(r: Reader, raw: object, state: tuple[str, ...]) -> list[list[str]]:
    n = len(state)
    if not isinstance(raw, list) or not all(isinstance(row, list) for row in raw):
        r.fail("system.g", "must be a list of rows (lists of expressions), one row per state")
    if len(raw) != n:
        r.fail("system.g", f"has {counted(len(raw), 'row')}, the state has {n}: g is n x m (states x inputs)")
    for i, row in enumerate(raw):
        if not row:
            r.fail(f"system.g[{i}]", "must not be empty")
        for j, e in enumerate(row):
            if not isinstance(e, str):
                r.fail(f"system.g[{i}][{j}]", f"must be an expression (a string), got {kind_name(e)}")
    widths = {len(row) for row in raw}
    if len(widths) != 1:
        r.fail("system.g", f"rows have different lengths {sorted(widths)}")
    return raw


def _input_names(r: Reader, table: dict, m: int, state: tuple[str, ...]) -> tuple[str, ...]:
    if "input" in table:
        inputs = r.names(table["input"], "system.input")
        if len(inputs) != m:
            r.fail("system.input", f"names {counted(len(inputs), 'input')}, the model has {m}")
    else:
        inputs = ("u",) if m == 1 else tuple(f"u{i + 1}" for i in range(m))
    clash = [x for x in inputs if x in state]
    if clash:
        r.fail("system.input", f"name {clash[0]!r} is also a state name")
    return inputs


_Box = tuple[NDArray[np.float64], NDArray[np.float64]]


def _input_limits(r: Reader, raw: object, m: int, input_names: tuple[str, ...]) -> tuple[InputPolytope, _Box | None]:
    if raw is None:
        return InputPolytope.unbounded(m), None
    table = r.table(raw, "input_limits")
    r.keys(table, "input_limits", _LIMIT_KEYS)
    if not table:
        return InputPolytope.unbounded(m), None
    if "box" in table:
        if "A" in table or "b" in table:
            r.fail("input_limits.box", "give either box or A and b, not both")
        return _input_box(r, table["box"], m, input_names)
    for k in ("A", "b"):
        if k not in table:
            r.fail(f"input_limits.{k}", "missing (A and b go together)")
    return _input_rows(r, table["A"], table["b"], m, input_names), None


def _input_box(r: Reader, raw: object, m: int, input_names: tuple[str, ...]) -> tuple[InputPolytope, _Box]:
    rows = r.matrix(raw, "input_limits.box", 2, "a [lower, upper] pair per input")
    if rows.shape[0] != m:
        r.fail(
            "input_limits.box",
            f"has {counted(rows.shape[0], '[lower, upper] pair')}, the system has {counted(m, 'input')} ({', '.join(input_names)})",
        )
    for i, (lo, hi) in enumerate(rows):
        if lo > hi:
            r.fail(f"input_limits.box[{i}]", f"lower {lo:g} exceeds upper {hi:g}")
    box = (rows[:, 0].copy(), rows[:, 1].copy())
    try:
        return InputPolytope.box(box[0], box[1]), box
    except ValueError as exc:
        r.fail("input_limits.box", str(exc).removeprefix("input_limits: "))


def _input_rows(r: Reader, raw_A: object, raw_b: object, m: int, input_names: tuple[str, ...]) -> InputPolytope:
    A = r.matrix(raw_A, "input_limits.A", m, f"one column per input: {', '.join(input_names)}")
    b = r.vector(raw_b, "input_limits.b", A.shape[0], "one per row of A")
    zero = np.flatnonzero(np.all(A == 0.0, axis=1))
    if zero.size:
        r.fail(f"input_limits.A[{int(zero[0])}]", "is a zero row")
    try:
        return InputPolytope(A, b)
    except ValueError as exc:
        r.fail("input_limits", str(exc).removeprefix("input_limits: "))


# --------------------------------------------------------------------------
# Formula, controller, simulation
# --------------------------------------------------------------------------


def _formula(r: Reader, table: dict, sets: Mapping[str, Set]) -> tuple[Formula, str, dict[str, Set], tuple[str, ...]]:
    r.keys(table, "spec", ("formula", "semantics", "sample_every"), ("formula",))
    text = r.string(table["formula"], "spec.formula")
    try:
        formula = parse(text)
    except STLSyntaxError as exc:
        r.fail("spec.formula", f"syntax error at {exc}")
    except RecursionError:
        r.fail("spec.formula", "nested too deeply")
    except (TypeError, ValueError) as exc:
        r.fail("spec.formula", str(exc))
    formula, sets = rewrite(formula, sets)  # exact: G over &, F over a conjunction of sets, !P, true
    try:
        # the planner's candidates (the formula itself when it is in the fragment), and the sets
        # their rewrites create (A_and_B, not_P), so that reports and figures can name them
        sets, used = planned_sets(formula, sets)
    except UnknownSetError as exc:
        close = difflib.get_close_matches(exc.name, list(sets), n=1, cutoff=0.6)
        r.fail("spec.formula", str(exc) + (f"; did you mean '{close[0]}'?" if close else ""))
    except FragmentError as exc:
        r.fail("spec.formula", str(exc))
    _check_smooth(r, used, sets)
    return formula, text, sets, used


def _sampled(
    r: Reader,
    formula: Formula,
    sets: dict[str, Set],
    period: float,
    system: ControlAffine,
    input_box: tuple[NDArray[np.float64], NDArray[np.float64]] | None,
    x0: tuple[tuple[float, ...], ...],
    margin: float,
    t_final: float,
) -> tuple[SampledPlan, dict[str, Set], tuple[str, ...]]:
    """The sampled strengthening of ``spec.semantics = "sampled"``, its sets added (``spec.formula`` on failure)."""
    if not x0:
        r.fail("simulation.x0", 'spec.semantics = "sampled" plans the instants from the initial states: give them')
    from stlqp.control.legbound import canonical_double_integrator  # local: only sampled specs need it

    try:
        plan = sampled_strengthening(
            formula,
            sets,
            period,
            initial_states=x0,
            input_box=input_box,
            single_integrator=system.identity_input and system.drift_free,
            double_integrator=canonical_double_integrator(system),
            margin=margin,
            horizon=t_final,
        )
        with_plan, used = planned_sets(plan.formula, {**sets, **plan.sets})
    except FragmentError as exc:
        r.fail("spec.formula", f"sampled every {period:g} s: {exc}")
    _check_smooth(r, used, with_plan)
    return plan, with_plan, used


def _check_smooth(r: Reader, used: Sequence[str], sets: Mapping[str, Set]) -> None:
    """The controller needs a smooth version of every set the formula uses."""
    from stlqp.sets.smoothing import smooth_inner  # local: only specs with non-smooth sets need it

    for name in used:
        s = sets[name]
        if s.smooth:
            continue
        try:
            smooth_inner(s)
        except (TypeError, ValueError) as exc:
            if has_nonsmooth_expression(s):
                r.fail(
                    f"sets.{name}",
                    "the controller cannot use this set: an expr set that uses abs, min or max "
                    "is not continuously differentiable and has no known smooth approximation",
                )
            r.fail(f"sets.{name}", f"the controller cannot use this set: {exc}")


def _controller(
    r: Reader, raw: object, state: tuple[str, ...], n_inputs: int
) -> tuple[ControllerOptions, float, float, str]:
    table = r.table(raw, "controller")
    r.keys(table, "controller", _CONTROLLER_KEYS)
    d = DEFAULTS
    mu = r.number(table.get("mu", d["controller.mu"]), "controller.mu", above=1.0)
    gains = r.choice(table.get("gains", d["controller.gains"]), "controller.gains", ("tight", "paper"))
    formulation = r.choice(
        table.get("formulation", d["controller.formulation"]), "controller.formulation", formulations.names()
    )
    cbf_gain = r.number(table.get("cbf_gain", d["controller.cbf_gain"]), "controller.cbf_gain", positive=True)
    margin = r.number(table.get("margin", d["controller.margin"]), "controller.margin", nonnegative=True)
    strict = r.boolean(table.get("strict", d["controller.strict"]), "controller.strict")
    prune = r.boolean(table.get("prune", d["controller.prune"]), "controller.prune")
    dt = r.number(table.get("dt", d["controller.dt"]), "controller.dt", positive=True)
    slack_weight = r.number(
        table.get("slack_weight", d["controller.slack_weight"]), "controller.slack_weight", positive=True
    )
    bridging = r.choice(
        table.get("bridging", d["controller.bridging"]), "controller.bridging", ("auto", "uncertified", "off")
    )
    optional = {
        name: r.number(table[name], f"controller.{name}", positive=True)
        for name in ("hocbf_gain", "prediction_margin")
        if name in table
    }
    if not 1e-6 <= optional.get("hocbf_gain", 1.0) <= 1e6:
        r.fail("controller.hocbf_gain", f"must be between 1e-6 and 1e6, got {show(optional['hocbf_gain'])}")
    if not optional.get("prediction_margin", 1.0) <= 1e100:
        r.fail("controller.prediction_margin", f"must be at most 1e100, got {show(optional['prediction_margin'])}")
    share = r.number(
        table.get("approach_share", d["controller.approach_share"]), "controller.approach_share", positive=True
    )
    if not 0.01 <= share <= 0.99:
        r.fail("controller.approach_share", f"must be a number between 0.01 and 0.99, got {show(share)}")
    look_ahead = _look_ahead(r, table["look_ahead"], state) if "look_ahead" in table else None
    objective = _objective(r, table, state, n_inputs, dt)
    try:
        options = ControllerOptions(
            mu=mu,
            gains=gains,
            formulation=formulation,
            cbf_gain=cbf_gain,
            slack_weight=slack_weight,
            strict=strict,
            prune=prune,
            approach_share=share,
            look_ahead=look_ahead,
            objective=objective["objective"],
            deep_gain=objective["deep_gain"],
            deep_spread=objective["deep_spread"],
            nominal=objective["nominal"],
            sample_period=objective["sample_period"],
            hocbf_gain=optional.get("hocbf_gain"),
            prediction_margin=optional.get("prediction_margin"),
        )
    except ValueError as exc:  # the paper formulation with objective / nominal / intersample
        r.fail("controller", str(exc))
    return options, margin, dt, bridging


def _objective(r: Reader, table: dict, state: tuple[str, ...], n_inputs: int, dt: float) -> dict:
    """``controller.objective``, ``deep_gain``, ``deep_spread``, ``nominal`` (expressions of ``t`` and the state,
    one per input) and ``intersample`` (``true``: the inter-sample margin for the period ``controller.dt``)."""
    default = ControllerOptions()
    objective = r.choice(table.get("objective", default.objective), "controller.objective", OBJECTIVES)
    gain = r.number(table.get("deep_gain", default.deep_gain), "controller.deep_gain", positive=True)
    spread = r.number(table.get("deep_spread", default.deep_spread), "controller.deep_spread", positive=True)
    nominal = None
    if "nominal" in table:
        texts = table["nominal"]
        if not isinstance(texts, list) or not all(isinstance(t, str) for t in texts):
            r.fail("controller.nominal", f"must be a list of expressions (one per input), got {show(texts)}")
        if len(texts) != n_inputs:
            r.fail("controller.nominal", f"has {len(texts)} expressions for {n_inputs} inputs")
        if "t" in state:
            r.fail("controller.nominal", "the name 't' is the time in these expressions; rename the state 't'")
        try:
            nominal = ExpressionPolicy(tuple(texts), state)
        except ValueError as exc:  # ExpressionError: names the entry
            r.fail("controller.nominal", str(exc))
    intersample = r.boolean(table.get("intersample", False), "controller.intersample")
    return {
        "objective": objective,
        "deep_gain": gain,
        "deep_spread": spread,
        "nominal": nominal,
        "sample_period": dt if intersample else None,
    }


def _look_ahead(r: Reader, raw: object, state: tuple[str, ...]) -> LookAheadPoint:
    """``controller.look_ahead = {distance, position = [x, y], heading}`` with state names."""
    key = "controller.look_ahead"
    table = r.table(raw, key)
    r.keys(table, key, ("distance", "position", "heading"), ("distance", "position", "heading"))
    distance = r.number(table["distance"], f"{key}.distance", positive=True)
    position = r.names(table["position"], f"{key}.position")
    if len(position) != 2:
        r.fail(f"{key}.position", f"must name the two position coordinates, got {len(position)}")
    heading = r.string(table["heading"], f"{key}.heading")
    coordinates = []
    for name, where in (
        (position[0], f"{key}.position[0]"),
        (position[1], f"{key}.position[1]"),
        (heading, f"{key}.heading"),
    ):
        if name not in state:
            r.fail(where, f"unknown state name '{name}'" + suggest(name, state, "state names"))
        coordinates.append(state.index(name))
    if len(set(coordinates)) != 3:
        r.fail(key, "position and heading must be three different state names")
    return LookAheadPoint(distance, (coordinates[0], coordinates[1]), coordinates[2])


def simulation_size_problem(t_final: float, dt: float, substeps: int) -> str | None:
    """What is wrong with a run of ``t_final / dt`` control steps of ``substeps`` substeps, or ``None``.

    Parameters
    ----------
    t_final : float
        Simulated time.
    dt : float
        Control period.
    substeps : int
        Integration steps per control period.

    Returns
    -------
    str or None
        The message (more than `MAX_SUBSTEPS` substeps or
        `MAX_CONTROL_STEPS` control steps), or ``None`` for a run of
        acceptable size.
    """
    if substeps > MAX_SUBSTEPS:
        return f"at most {MAX_SUBSTEPS} integration steps per control period, got {substeps}"
    steps = t_final / dt
    if not steps <= MAX_CONTROL_STEPS:  # also catches an overflow to inf
        return (
            f"t_final / dt = {t_final:g} / {dt:g} = {steps:.3g} control steps per run, "
            f"more than {MAX_CONTROL_STEPS:.0e}; use a larger dt or a shorter t_final"
        )
    return None


def _check_run_size(r: Reader, dt: float, t_final: float, substeps: int) -> None:
    if dt >= t_final:
        r.fail("controller.dt", f"must be smaller than simulation.t_final = {t_final:g}, got {dt:g}")
    size = simulation_size_problem(t_final, dt, substeps)
    if size is not None:
        r.fail("simulation.substeps" if substeps > MAX_SUBSTEPS else "controller.dt", size)


def default_t_final(formula: Formula) -> float:
    """The formula's last finite breakpoint plus `T_FINAL_PAD`.

    Breakpoints are 0 and every finite bound of the intervals of the
    top-level conjuncts (the phase boundaries of [`stlqp.logic.schedule`][stlqp.logic.schedule]).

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
    r: Reader, raw: object, formula: Formula, state: tuple[str, ...]
) -> tuple[float, tuple[tuple[float, ...], ...], int]:
    table = r.table(raw, "simulation")
    r.keys(table, "simulation", _SIMULATION_KEYS)
    if "t_final" in table:
        t_final = r.number(table["t_final"], "simulation.t_final", positive=True)
    else:
        t_final = default_t_final(formula)
    substeps = r.integer(table.get("substeps", DEFAULTS["simulation.substeps"]), "simulation.substeps", minimum=1)
    x0 = _initial_states(r, table["x0"], state) if "x0" in table else ()
    return t_final, x0, substeps


def _initial_states(r: Reader, raw: object, state: tuple[str, ...]) -> tuple[tuple[float, ...], ...]:
    n = len(state)
    if not isinstance(raw, list):
        r.fail("simulation.x0", f"must be a list of states (lists of {n} numbers), got {kind_name(raw)}")
    if raw and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in raw):
        example = "[[" + ", ".join(show(v) for v in raw) + "]]"
        r.fail("simulation.x0", f"must be a list of states, got a list of numbers; write {example} for one state")
    x0: list[tuple[float, ...]] = []
    for i, state_value in enumerate(raw):
        key = f"simulation.x0[{i}]"
        if not isinstance(state_value, list):
            r.fail(key, f"must be a state (a list of {n} numbers), got {kind_name(state_value)}")
        vec = r.vector(state_value, key, n, f"one per state: {', '.join(state)}")
        x0.append(tuple(float(v) for v in vec))
    return tuple(x0)


def packaged_scenarios() -> dict[str, Path]:
    """The spec files shipped in ``stlqp/scenarios`` (the paper's scenarios), by stem.

    Returns
    -------
    dict str -> Path
    """
    folder = Path(__file__).resolve().parent.parent / "scenarios"
    return {p.stem: p for p in sorted(folder.glob("*.toml"))}
