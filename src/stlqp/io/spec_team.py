"""The ``[team]`` shortcut of spec files: N copies of one robot, kept pairwise apart.

Problem solved
--------------
A team of N robots is one control-affine system on the stacked state
``(x_1, ..., x_N)`` with block-diagonal ``g`` and the input limits of each
robot, plus ``N (N - 1) / 2`` coupling sets ``|p_i - p_j| >= d`` between
their positions. Written by hand that is N copies of every name and
expression and one set per pair. [`expand_team`][stlqp.io.spec_team.expand_team]
turns the table

```toml
[team]
robots = 3                          # or names = ["a", "b", "c"]
state = ["x", "y"]                  # one robot's state: robot k's are x1, y1 (x_a, y_a with names)
input = ["ux", "uy"]
model = "single_integrator"         # or f and g in one robot's names
box = [[-1, 1], [-1, 1]]            # one robot's input limits (or A and b)
separation = { distance = 0.5, on = ["x", "y"] }
```

into the ``[system]`` and ``[input_limits]`` of the stacked system, one
[`Separation`][stlqp.sets.separation.Separation] set ``apart_i_j`` per pair,
``G[0,inf) apart_i_j`` for every pair appended to ``spec.formula``, and the
robots' positions as the default of ``plot.position``. Each robot's goals and
deadlines are ordinary sets on its own names (``on = ["x1", "y1"]``).
Format: ``docs/spec-format.md``, "Teams of robots".
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import Any

from stlqp.io.spec_reader import Reader
from stlqp.sets.base import Set
from stlqp.sets.separation import Separation

__all__ = ["TEAM_KEYS", "expand_team", "robot_names", "separation_name"]

#: The keys of ``[team]``.
TEAM_KEYS = ("robots", "names", "state", "input", "model", "f", "g", "box", "A", "b", "separation")

_SEPARATION_KEYS = ("distance", "on", "offset")

#: The default symmetry-breaking offset of the controller's separation sets, as a share of ``distance``.
DEFAULT_OFFSET_SHARE = 0.1

_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


def robot_names(r: Reader, team: Mapping[str, Any]) -> tuple[str, ...]:
    """The robots' suffixes: ``1 .. N`` for ``robots = N``, else ``names`` (each joined with ``_``)."""
    if ("robots" in team) == ("names" in team):
        r.fail("team.robots", "give either robots = N or names = [...], not both" if "names" in team else "missing")
    if "robots" in team:
        count = r.integer(team["robots"], "team.robots", minimum=2)
        if count > 100:
            r.fail("team.robots", f"at most 100 robots, got {count}")
        return tuple(str(k + 1) for k in range(count))
    names = r.names(team["names"], "team.names")
    if len(names) < 2:
        r.fail("team.names", "a team has at least 2 robots")
    if len(set(names)) != len(names):
        r.fail("team.names", "names a robot twice")
    return tuple(f"_{n}" for n in names)


def _renamed(text: str, names: Sequence[str], suffix: str) -> str:
    """``text`` with every one of ``names`` (whole identifiers) followed by ``suffix``."""
    if not names:
        return text
    pattern = re.compile(r"\b(" + "|".join(re.escape(n) for n in sorted(names, key=len, reverse=True)) + r")\b")
    return pattern.sub(lambda m: m.group(1) + suffix, text)


def separation_name(first: str, second: str) -> str:
    """``apart_1_2``: the name of the coupling set of two robots (by their suffixes)."""
    return f"apart_{first.lstrip('_')}_{second.lstrip('_')}"


def _system(r: Reader, team: Mapping[str, Any], suffixes: Sequence[str]) -> tuple[dict, list[str], list[str]]:
    """``[system]`` of the stacked model, the stacked state names and input names."""
    state = r.names(team["state"], "team.state")
    has_model, has_fg = "model" in team, ("f" in team or "g" in team)
    if has_model == has_fg:
        r.fail("team.model", 'give model = "single_integrator" or f and g (in one robot\'s names), not both')
    if has_model:
        model = r.choice(team["model"], "team.model", ("single_integrator",))
        inputs = r.names(team["input"], "team.input") if "input" in team else tuple(f"u{s}" for s in state)
        if len(inputs) != len(state):
            r.fail(
                "team.input", f"names {len(inputs)} inputs, a single integrator with {len(state)} states has as many"
            )
        m = len(inputs)
    else:
        for key in ("f", "g"):
            if key not in team:
                r.fail(f"team.{key}", "missing (required with the other of f and g)")
        f, g = team["f"], team["g"]
        if not isinstance(f, list) or len(f) != len(state) or not all(isinstance(e, str) for e in f):
            r.fail("team.f", f"must be a list of {len(state)} expressions (strings), one per state of one robot")
        if not isinstance(g, list) or len(g) != len(state) or not all(isinstance(row, list) and row for row in g):
            r.fail("team.g", f"must be {len(state)} rows of expressions, one per state of one robot")
        m = len(g[0])
        if any(len(row) != m or not all(isinstance(e, str) for e in row) for row in g):
            r.fail("team.g", "rows must be lists of expressions of one length (the inputs of one robot)")
        inputs = r.names(team["input"], "team.input") if "input" in team else tuple(f"u{i + 1}" for i in range(m))
        if len(inputs) != m:
            r.fail("team.input", f"names {len(inputs)} inputs, g has {m} columns")
    clash = [n for n in inputs if n in state]
    if clash:
        r.fail("team.input", f"name {clash[0]!r} is also a state name")
    names = list(state) + list(inputs)
    all_state = [f"{s}{k}" for k in suffixes for s in state]
    all_inputs = [f"{u}{k}" for k in suffixes for u in inputs]
    for joined in all_state + all_inputs:
        if not _NAME.match(joined):
            r.fail("team.names", f"{joined!r} is not a valid name")
    system: dict[str, Any] = {"state": all_state, "input": all_inputs}
    if has_model:
        system["model"] = model
        return system, all_state, all_inputs
    n = len(state)
    big_f: list[str] = []
    big_g: list[list[str]] = []
    for k, suffix in enumerate(suffixes):
        big_f.extend(_renamed(e, names, suffix) for e in team["f"])
        for row in team["g"]:
            line = ["0"] * (m * len(suffixes))
            for c, e in enumerate(row):
                line[k * m + c] = _renamed(e, names, suffix)
            big_g.append(line)
    assert len(big_f) == n * len(suffixes)
    system["f"], system["g"] = big_f, big_g
    return system, all_state, all_inputs


def _limits(r: Reader, team: Mapping[str, Any], robots: int, m: int) -> dict | None:
    """``[input_limits]`` of the stacked inputs: each robot's box, or its ``A u <= b`` block-diagonal."""
    if "box" in team:
        if "A" in team or "b" in team:
            r.fail("team.box", "give either box or A and b, not both")
        rows = r.matrix(team["box"], "team.box", 2, "a [lower, upper] pair per input of one robot")
        if rows.shape[0] != m:
            r.fail("team.box", f"has {rows.shape[0]} [lower, upper] pairs, a robot has {m} inputs")
        return {"box": rows.tolist() * robots}
    if "A" in team or "b" in team:
        for key in ("A", "b"):
            if key not in team:
                r.fail(f"team.{key}", "missing (A and b go together)")
        A = r.matrix(team["A"], "team.A", m, "one column per input of one robot")
        b = r.vector(team["b"], "team.b", A.shape[0], "one per row of A")
        big_A = []
        for k in range(robots):
            for row in A.tolist():
                big_A.append([0.0] * (k * m) + row + [0.0] * ((robots - k - 1) * m))
        return {"A": big_A, "b": b.tolist() * robots}
    return None


def _separations(
    r: Reader, team: Mapping[str, Any], state: Sequence[str], suffixes: Sequence[str], n_state: int
) -> tuple[dict[str, Set], list[list[str]]]:
    """The coupling sets ``apart_i_j`` and the robots' position names (for ``plot.position``)."""
    own_state = r.names(team["state"], "team.state")
    if "separation" not in team:
        return {}, [[f"{s}{k}" for s in own_state[:2]] for k in suffixes] if len(own_state) >= 2 else []
    body = r.table(team["separation"], "team.separation")
    r.keys(body, "team.separation", _SEPARATION_KEYS, ("distance",))
    distance = r.number(body["distance"], "team.separation.distance", positive=True)
    on = r.names(body["on"], "team.separation.on") if "on" in body else tuple(own_state)
    for i, entry in enumerate(on):
        if entry not in own_state:
            r.fail(f"team.separation.on[{i}]", f"unknown state name '{entry}' of one robot ({', '.join(own_state)})")
    if len(set(on)) != len(on):
        r.fail("team.separation.on", "names a coordinate twice")
    offset = DEFAULT_OFFSET_SHARE * distance
    if "offset" in body:
        offset = r.number(body["offset"], "team.separation.offset", nonnegative=True)
    positions = [[f"{s}{k}" for s in on] for k in suffixes]
    sets: dict[str, Set] = {}
    for i, a in enumerate(suffixes):
        for b in suffixes[i + 1 :]:
            first = tuple(state.index(f"{s}{a}") for s in on)
            second = tuple(state.index(f"{s}{b}") for s in on)
            names = (f"robot {a.lstrip('_')}", f"robot {b.lstrip('_')}")
            sets[separation_name(a, b)] = Separation(first, second, distance, n_state, 0.0, offset, names)
    return sets, positions


def expand_team(r: Reader, data: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Set]]:
    """The spec ``data`` with ``[team]`` replaced by what it stands for, and the generated coupling sets.

    Parameters
    ----------
    r : Reader
        Names the file in errors (``FILE: team.KEY: what is wrong``).
    data : mapping
        The spec's tables; must have ``team``, may not have ``system`` or ``input_limits``.

    Returns
    -------
    data : dict
        With ``system`` and ``input_limits`` of the stacked model, ``spec.formula``
        followed by ``& G[0,inf) apart_i_j`` for every pair, and ``plot.position``
        (the robots' positions) unless the spec gives it.
    sets : dict of str to Set
        The [`Separation`][stlqp.sets.separation.Separation] set of every pair, by name.
    """
    team = r.table(data["team"], "team")
    r.keys(team, "team", TEAM_KEYS, ("state",))
    for key in ("system", "input_limits"):
        if key in data:
            r.fail(key, "a spec with [team] builds its system and input limits from it: give one or the other")
    suffixes = robot_names(r, team)
    system, state, inputs = _system(r, team, suffixes)
    m = len(inputs) // len(suffixes)
    out = {k: v for k, v in data.items() if k != "team"}
    out["system"] = system
    limits = _limits(r, team, len(suffixes), m)
    if limits is not None:
        out["input_limits"] = limits
    sets, positions = _separations(r, team, state, suffixes, len(state))
    user_sets = data.get("sets", {})
    if isinstance(user_sets, Mapping):
        for name in sets:
            if name in user_sets:
                r.fail(f"sets.{name}", "this name is taken by the team's separation of that pair")
    spec = data.get("spec")
    if sets and isinstance(spec, Mapping) and isinstance(spec.get("formula"), str):
        coupling = " & ".join(f"G[0,inf) {name}" for name in sets)
        out["spec"] = {**spec, "formula": f"({spec['formula']}) & {coupling}"}
    plot = data.get("plot")
    if positions and (plot is None or (isinstance(plot, Mapping) and "position" not in plot)):
        out["plot"] = {**(plot or {}), "position": positions}
    return out, sets
