"""Bridge chains on an existing Axes: the balls dashed, the path dotted, the witnesses as dots.

A bridge ([`Bridge`][stlqp.plan.bridging.Bridge]) is a chain of overlapping
balls that leads a reach phase around an obstacle; ``trajectories.png`` of
``stlqp run`` draws every chain of every run with [`draw_bridge`][stlqp.io.figures.bridges.draw_bridge].
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from stlqp.sets.smooth import Ball

if TYPE_CHECKING:
    from matplotlib.artist import Artist
    from matplotlib.axes import Axes

    from stlqp.plan.bridging import Bridge

__all__ = ["draw_bridge"]


def draw_bridge(ax: Axes, bridge: Bridge, *, color: str = "tab:purple", label: str | None = "bridge") -> list[Artist]:
    """Draw a 2-D bridge on a Matplotlib Axes: balls dashed, path dotted, witnesses as dots.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        Target axes (object-oriented API; no pyplot state is touched).
    bridge : Bridge
        A bridge in ``R^2``.
    color : str
        Colour of the balls and the path.
    label : str or None
        Legend label of the path.

    Returns
    -------
    list
        The artists added.

    Raises
    ------
    ValueError
        If the bridge is not in ``R^2``.
    """
    from matplotlib.patches import Circle  # local import: no import-time cost or side effect

    if bridge.start.shape[0] != 2:
        raise ValueError(f"draw_bridge draws 2-D bridges; this one is {bridge.start.shape[0]}-D")
    artists: list[Artist] = []
    for s in bridge.sets:
        if isinstance(s, Ball):
            patch = Circle(tuple(s.center), s.radius, fill=False, linestyle="--", linewidth=0.9, edgecolor=color)
            ax.add_patch(patch)
            artists.append(patch)
    (line,) = ax.plot(bridge.path[:, 0], bridge.path[:, 1], linestyle=":", color=color, linewidth=1.5, label=label)
    artists.append(line)
    if bridge.witnesses.size:
        (dots,) = ax.plot(
            bridge.witnesses[:, 0], bridge.witnesses[:, 1], linestyle="none", marker=".", color=color, markersize=4
        )
        artists.append(dots)
    return artists
