"""Two robots at least a distance apart: the coupling set of a team, and its symmetry-breaking tightening.

For robots ``i`` and ``j`` with positions ``p_i = x[a]`` and ``p_j = x[b]``
(coordinate tuples of one length ``k``), write ``D = p_i - p_j``. The set
``{x | |D| >= d}`` has

``h(x) = (d - |D|) / sqrt(2)``,

the exact signed distance in the whole state: ``D = P x`` with
``P P^T = 2 I``, so changing ``|D|`` by ``delta`` moves ``x`` by at least
``delta / sqrt(2)``, attained by moving both robots half-way
(``docs/method.md``, "Teams of robots"). It is smooth wherever ``D != 0``, far inside
the forbidden region.

A head-on swap of two robots is symmetric: each reach row pulls along the
line ``D`` moves on, the barrier row pushes back along the same line, and
the QP's answer stays on it until both stop, ``d`` apart (a CBF deadlock,
Wang, Ames and Egerstedt, IEEE T-RO 2017, Sec. V). The controller keeps
instead the *offset* exclusion ``|D - e| >= d' + |e|`` with a fixed
``e = offset (cos 1, sin 1)`` (an angle no axis or diagonal has):
``|D| >= |D - e| - |e| >= d'`` makes it a subset of ``{|D| >= d'}``, so it
is sound for a keep row, while its barrier normal ``(D - e) / |D - e|`` has a
component across the line of a head-on approach, which slides the robots
past each other (each keeps to one side). [`Separation.tightened`][stlqp.sets.separation.Separation.tightened]
returns it; the verifier always checks the exact ``|D| >= d``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from stlqp.sets.base import Set, positive_number

__all__ = ["Separation", "OFFSET_ANGLE"]

#: Direction of the offset ``e``, in radians from the first position coordinate: 1 rad (57.3 degrees),
#: not an axis or a diagonal, where symmetric test missions put their robots.
OFFSET_ANGLE = 1.0


@dataclass(frozen=True, eq=False)
class Separation(Set):
    """``{x | |x[first] - x[second] - e| >= distance + |e|}``; ``e = 0`` is the exact separation ``|D| >= d``.

    Parameters
    ----------
    first, second : tuple of int
        The state coordinates of the two positions (same length, disjoint).
    distance : float
        ``d > 0``.
    state_dim : int
    offset : float, default 0
        ``|e|`` of this set's offset (module docstring); ``e`` lies in the
        plane of the first two position coordinates, at `OFFSET_ANGLE`.
    breaking : float, default 0
        The ``|e|`` that [`tightened`][stlqp.sets.separation.Separation.tightened] gives the controller's set
        (0: the exact set, shrunk, which can deadlock in a head-on swap).
    names : tuple of str, optional
        ``(robot i, robot j)``, for descriptions.
    """

    first: tuple[int, ...]
    second: tuple[int, ...]
    distance: float
    state_dim: int
    offset: float = 0.0
    breaking: float = 0.0
    names: tuple[str, ...] = field(default=(), compare=False)
    _shift: tuple[float, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        first, second = tuple(int(i) for i in self.first), tuple(int(i) for i in self.second)
        object.__setattr__(self, "first", first)
        object.__setattr__(self, "second", second)
        object.__setattr__(self, "distance", positive_number(self.distance, "separation distance"))
        if len(first) != len(second) or not first:
            raise ValueError(f"the two positions must have one length, got {list(first)} and {list(second)}")
        if set(first) & set(second) or len(set(first)) != len(first) or len(set(second)) != len(second):
            raise ValueError(f"the positions must be distinct coordinates, got {list(first)} and {list(second)}")
        if any(not 0 <= i < self.state_dim for i in first + second):
            raise ValueError(f"coordinates must be between 0 and {self.state_dim - 1}")
        for key in ("offset", "breaking"):
            value = float(getattr(self, key))
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"separation {key} must be a finite number >= 0, got {getattr(self, key)}")
            object.__setattr__(self, key, value)
        offset = self.offset
        shift = [0.0] * len(first)
        if offset > 0.0:
            if len(first) == 1:
                shift[0] = offset
            else:
                shift[0], shift[1] = offset * math.cos(OFFSET_ANGLE), offset * math.sin(OFFSET_ANGLE)
        object.__setattr__(self, "_shift", tuple(shift))

    #: |dh/dx| = |unit| (1 / sqrt 2) sqrt 2 = 1 (or 0 at D = e)
    gradient_bound = 1.0

    @property
    def dim(self) -> int:
        return self.state_dim

    def formula(self, ops, x):
        # h = (d + |e| - |D - e|) / sqrt(2), D = p_i - p_j (module docstring)
        D = [x[a] - x[b] - s for a, b, s in zip(self.first, self.second, self._shift)]
        norm = ops.hypot(D)
        unit = ops.divide_or_zero(D, norm)  # the gradient at D = e (deep in the forbidden region) taken as 0
        scale = 1.0 / math.sqrt(2.0)
        gradient: list = [0.0] * self.state_dim  # exact zeros: the other robots never enter h
        for a, b, v in zip(self.first, self.second, unit):
            gradient[a] = -scale * v
            gradient[b] = scale * v
        return (self.distance + self.offset - norm) * scale, gradient

    def tightened(self, margin: float) -> Set:
        """A subset of ``{h + margin <= 0} = {|D| >= d + sqrt(2) margin}``, offset by ``breaking``.

        ``|D - e| >= d + sqrt(2) margin + |e|`` with ``|e| = breaking`` (module docstring):
        sound for a keep row, and with ``breaking > 0`` it breaks the symmetry of a head-on approach.
        An offset set (``offset > 0``) is tightened as any set is.
        """
        margin = float(margin)
        if margin <= 0.0 or self.offset > 0.0:
            return super().tightened(margin)
        grow = math.sqrt(2.0) * margin
        return Separation(self.first, self.second, self.distance + grow, self.state_dim, self.breaking, 0.0, self.names)

    def describe(self) -> str:
        pair = self.names if len(self.names) == 2 else (str(list(self.first)), str(list(self.second)))
        text = f"{pair[0]} and {pair[1]} at least {self.distance:g} apart"
        if self.offset:
            text += f" around an offset of {self.offset:g} (symmetry breaking)"
        return text
