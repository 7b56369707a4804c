"""The ``[plot]`` table of spec files: which state coordinates are positions, one pair or triple per robot.

Problem solved
--------------
The spatial figure of ``stlqp run`` needs to know where the robots are in
the state: a unicycle ``(px, py, th)``, a double integrator
``(px, py, vx, vy)`` or a team ``(x1, y1, x2, y2)`` has no plane to guess
from the dimension alone. ``position = [["x1", "y1"], ["x2", "y2"]]``
names the position of each robot (a pair for a plane, a triple for a 3-D
view), all of one length; ``position = ["px", "py"]`` is one robot. Without
``[plot]`` the figures take the first two coordinates the spatial sets are
given on ([`plane_coordinates`][stlqp.io.figures.common.plane_coordinates]).
Format: ``docs/spec-format.md``, "[plot]".
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from stlqp.io.spec_reader import Reader, suggest

__all__ = ["PlotView", "read_plot", "PLOT_KEYS"]

#: The keys of ``[plot]``.
PLOT_KEYS = ("position",)


@dataclass(frozen=True)
class PlotView:
    """The position coordinates of each robot, for the figures.

    Attributes
    ----------
    positions : tuple of tuple of int
        Per robot, the state coordinates of its position (2 or 3 of them, the same count for all).
    """

    positions: tuple[tuple[int, ...], ...]

    def __post_init__(self) -> None:
        sizes = {len(p) for p in self.positions}
        if not self.positions or len(sizes) != 1 or sizes.pop() not in (2, 3):
            raise ValueError(f"positions must be pairs or triples, all of one length, got {self.positions}")

    @property
    def dimension(self) -> int:
        """2 (a plane) or 3 (a 3-D view)."""
        return len(self.positions[0])

    @classmethod
    def of_names(cls, positions: Sequence[Sequence[str]], state_names: Sequence[str]) -> PlotView:
        """The view of positions given by state names (the API's form of ``[plot]``)."""
        return cls(tuple(tuple(list(state_names).index(n) for n in p) for p in positions))


def read_plot(r: Reader, raw: object, state: Sequence[str]) -> PlotView | None:
    """``[plot]`` of a spec, or ``None`` when it is absent (``FILE: plot.KEY: ...`` on bad input)."""
    if raw is None:
        return None
    table = r.table(raw, "plot")
    r.keys(table, "plot", PLOT_KEYS)
    if "position" not in table:
        return None
    value = table["position"]
    if isinstance(value, list) and value and all(isinstance(v, str) for v in value):
        value = [value]  # one robot
    if not isinstance(value, list) or not value or not all(isinstance(v, list) for v in value):
        r.fail("plot.position", 'must be a list of state names per robot, e.g. [["x1", "y1"], ["x2", "y2"]]')
    positions = []
    for i, entry in enumerate(value):
        key = f"plot.position[{i}]"
        names = r.names(entry, key)
        if len(names) not in (2, 3):
            r.fail(key, f"names {len(names)} coordinates; a position is a pair (a plane) or a triple (3-D)")
        for j, name in enumerate(names):
            if name not in state:
                r.fail(f"{key}[{j}]", f"unknown state name '{name}'" + suggest(name, tuple(state), "state names"))
        if len(set(names)) != len(names):
            r.fail(key, "names a coordinate twice")
        positions.append(tuple(state.index(n) for n in names))
    if len({len(p) for p in positions}) != 1:
        r.fail("plot.position", "every robot's position must have the same number of coordinates")
    return PlotView(tuple(positions))
